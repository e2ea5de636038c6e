"""The classic three-panel LSPB figure: q, qd, qdd against t through via points.

Plans one joint through five via points (Craig's method), marks the via points
at their nominal times and shades the parabolic blend regions, and saves a PNG.

    python experiments/plot_profile.py [--out results/plot_profile/profile.png]
"""

from __future__ import annotations

import argparse
import os

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402

import lspb_jax  # noqa: E402


def main(argv=None):
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("--out", default=os.path.join("results", "plot_profile", "profile.png"))
    parser.add_argument(
        "--accel", type=float, default=6.0, help="blend acceleration magnitude [rad/s^2]"
    )
    args = parser.parse_args(argv)

    points = np.array([[0.0], [0.9], [0.4], [1.2], [0.6]], np.float32)  # (n, J=1) [rad]
    durations = np.array([1.0, 0.8, 1.2, 1.0], np.float32)  # [s]
    planned = lspb_jax.plan(points, durations, args.accel)
    t = np.linspace(-0.2, float(planned.duration) + 0.3, 1500, dtype=np.float32)
    sample = lspb_jax.evaluate(planned, t)

    via_times = np.asarray(planned.via_times)
    starts = np.asarray(planned.segment_start_times)[:, 0]
    ends = np.asarray(planned.segment_end_times)[:, 0]
    fig, axes = plt.subplots(3, 1, sharex=True, figsize=(8, 7))
    labels = ("q [rad]", "qd [rad/s]", "qdd [rad/s$^2$]")
    for ax, values, label in zip(axes, sample, labels, strict=True):
        ax.plot(t, np.asarray(values)[:, 0], color="k", lw=1.5)
        for s in range(0, planned.num_segments, 2):  # even segments are blends
            ax.axvspan(starts[s], ends[s], color="tab:orange", alpha=0.25, lw=0)
        ax.set_ylabel(label)
        ax.grid(alpha=0.3)
    axes[0].plot(via_times, points[:, 0], "o", color="tab:blue", label="via points (nominal time)")
    axes[0].plot([], [], color="tab:orange", alpha=0.5, lw=8, label="parabolic blends")
    axes[0].legend(loc="lower right")
    axes[-1].set_xlabel("t [s]")
    axes[0].set_title(
        f"LSPB through {len(points)} via points, |a| = {args.accel} rad/s$^2$ (Craig, ch. 7)"
    )
    fig.tight_layout()
    os.makedirs(os.path.dirname(args.out) or ".", exist_ok=True)
    fig.savefig(args.out, dpi=120)
    print(f"saved {args.out}")


if __name__ == "__main__":
    main()
