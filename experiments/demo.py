"""The main demo: plan a grasp on the embedded three-finger hand and roll it out in MJX.

1. Inverse kinematics puts the fingertips on the object (the default task):
   via points pre-grasp -> approach -> grasp.
2. Craig's LSPB plan through them; a small batch of blend-acceleration
   settings (a mini sweep) rolled out at once in MJX, then the palm lifts.
3. Prints a table per setting (grasp cost terms, fingertip forces, whether the
   object was held) and saves plots to results/demo/<timestamp>/.

    python experiments/demo.py [--batch 4] [--out results/demo]
"""

from __future__ import annotations

import argparse
import datetime
import json
import os
import time
import warnings

import matplotlib

matplotlib.use("Agg")
import jax  # noqa: E402
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402

import lspb_jax  # noqa: E402
import mjx_hand  # noqa: E402


def main(argv=None):
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument(
        "--batch", type=int, default=4, help="acceleration settings rolled out at once"
    )
    parser.add_argument("--out", default=os.path.join("results", "demo"))
    args = parser.parse_args(argv)
    warnings.simplefilter("ignore")
    started = time.perf_counter()
    folder = os.path.join(args.out, datetime.datetime.now().strftime("%Y%m%d-%H%M%S"))
    os.makedirs(folder, exist_ok=True)

    hand = mjx_hand.Hand.load()
    task = mjx_hand.default_task(hand)
    print(
        f"IK residuals [mm]: approach {np.round(task.residual[0] * 1e3, 3)}, grasp {np.round(task.residual[1] * 1e3, 3)}"
    )
    scales = np.linspace(1.0, 3.0, args.batch, dtype=np.float32)  # blend accelerations x bound
    accels = task.accels[None] * scales[:, None, None]
    plan = lspb_jax.plan(
        task.points[None].repeat(args.batch, 0), task.durations[None].repeat(args.batch, 0), accels
    )
    lift_start = float(task.durations.sum()) + 0.2
    out = mjx_hand.rollout(
        hand,
        plan,
        ctrl_dt=0.01,
        stride=5,
        lift_height=0.06,
        lift_start=lift_start,
        lift_duration=0.4,
        horizon=lift_start + 0.6,
    )
    targets = np.broadcast_to(task.targets, (args.batch, *task.targets.shape))
    cost = mjx_hand.grasp_cost(plan, out, targets)
    time_axis = np.asarray(out.time)
    before_lift = np.argmin(np.abs(time_axis - lift_start))
    relative = np.asarray(out.object_pos - out.palm_pos)
    drift = np.linalg.norm(relative[:, -1] - relative[:, before_lift], axis=-1)
    rows = []
    print(
        "| accel x bound | total cost | arrival [mm] | forces at grasp [N] | object drift in hold [mm] | held |"
    )
    print("|---|---|---|---|---|---|")
    for b in range(args.batch):
        force = np.asarray(out.contact_force[b, before_lift])
        held = bool(drift[b] < 5e-3 and np.all(np.asarray(out.contact_force[b, -1]) > 0.1))
        rows.append(
            dict(
                scale=float(scales[b]),
                total=float(cost.total[b]),
                forces=force.tolist(),
                drift=float(drift[b]),
                held=held,
                **{k: float(v[b]) for k, v in cost.terms.items()},
            )
        )
        print(
            f"| {scales[b]:.2f} | {float(cost.total[b]):.3f} | {np.sqrt(float(cost.terms['arrival'][b])) * 1e3:.2f} "
            f"| {np.round(force, 2).tolist()} | {drift[b] * 1e3:.2f} | {held} |"
        )
    with open(os.path.join(folder, "metrics.json"), "w") as f:
        json.dump(
            {"rows": rows, "jax": jax.__version__, "device": str(jax.devices()[0])}, f, indent=2
        )

    fig, axes = plt.subplots(3, 1, sharex=True, figsize=(8, 7))
    t = np.linspace(0, float(plan.duration[0]) + 0.1, 400, dtype=np.float32)
    sample = lspb_jax.evaluate(jax.tree.map(lambda x: x[0], plan), t)
    for ax, values, label in zip(
        axes, sample, ("q [rad]", "qd [rad/s]", "qdd [rad/s$^2$]"), strict=True
    ):
        ax.plot(t, np.asarray(values))
        ax.set_ylabel(label)
    axes[0].set_title("LSPB plan of the 12 joints (pre-grasp -> approach -> grasp)")
    axes[-1].set_xlabel("t [s]")
    fig.tight_layout()
    fig.savefig(os.path.join(folder, "plan.png"), dpi=110)
    fig, axes = plt.subplots(2, 1, sharex=True, figsize=(8, 5))
    for b in range(args.batch):
        axes[0].plot(
            time_axis, np.asarray(out.contact_force[b]).sum(-1), label=f"accel x{scales[b]:.2f}"
        )
        axes[1].plot(time_axis, np.asarray(out.object_pos[b, :, 2]) * 1e3)
    axes[0].set_ylabel("fingertip force [N]")
    axes[1].set_ylabel("object height [mm]")
    axes[1].set_xlabel("t [s]")
    axes[0].legend()
    fig.tight_layout()
    fig.savefig(os.path.join(folder, "rollout.png"), dpi=110)
    print(f"wall time {time.perf_counter() - started:.1f} s; plots and metrics in {folder}")


if __name__ == "__main__":
    main()
