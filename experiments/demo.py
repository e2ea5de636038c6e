"""The main demo: sweep blend accelerations on the embedded hand, then tune from the sweep's median.

1. Inverse kinematics puts the fingertips on the object (the default task):
   via points pre-grasp -> approach -> grasp, an LSPB plan through them.
2. A small sweep: a 3 x 3 grid of two blend-acceleration factors, every
   setting rolled out at once in MJX (closing, palm lift, hold) and scored
   by the grasp cost.
3. A short gradient tuning of every blend acceleration and segment duration
   from the sweep's median setting (Adam, feasible at every step).
4. A summary table; plots and metrics in results/demo/<timestamp>/.

    python experiments/demo.py [--grid 3] [--steps 8]
"""

from __future__ import annotations

import dataclasses
import os

import _common
import numpy as np


def main(argv=None):
    p = _common.parser(__doc__, "demo")
    p.add_argument("--grid", type=int, default=3, help="sweep points per axis")
    p.add_argument("--steps", type=int, default=8, help="tuning steps")
    p.add_argument("--learning-rate", type=float, default=0.05)
    args = p.parse_args(argv)
    folder = _common.start(args)
    clock = _common.Clock()

    import jax

    import lspb_jax
    from mjx_hand.sweep import sweep
    from mjx_hand.tune import tune

    hand, task, objective = _common.setup(args)
    residual = np.round(task.residual * 1e3, 2)
    print(f"IK residuals [mm]: approach {residual[0].tolist()}, grasp {residual[1].tolist()}")
    axes = _common.acceleration_axes(task, 1.0, 4.0)
    forward = dataclasses.replace(objective, differentiable=False)
    started = clock()
    swept = sweep(
        forward, axes, num=args.grid**2, method="grid", durations=task.durations,
        accels=task.accels, out=os.path.join(folder, "sweep.csv"),
    )  # fmt: skip
    sweep_s = clock() - started
    median = swept.median
    started = clock()
    tuned = tune(
        objective, swept.durations[median][None], swept.accels[median][None], steps=args.steps,
        learning_rate=args.learning_rate, checkpoint=os.path.join(folder, "tune.npz"),
    )  # fmt: skip
    tune_s = clock() - started
    history = tuned.history
    best_step = int(tuned.best_step[0])

    rows = []
    for label, index in (("sweep best", swept.best), ("sweep median", median)):
        rows.append(
            (label, swept.values[index], swept.durations[index], swept.total[index],
             {k: v[index] for k, v in swept.terms.items()})
        )  # fmt: skip
    rows.append(
        (f"tuned from median ({args.steps} steps)", None, tuned.durations[0], tuned.total[0],
         {k: history[k][best_step, 0] for k in objective.weights})
    )  # fmt: skip
    print()
    print(
        "| setting | accel factors (start, later) | durations [s] | total cost | arrival [mm] | contact | object drift in hold beyond 5 mm [mm] | duration [s] |"
    )
    print("|---|---|---|---|---|---|---|---|")
    table = []
    for label, values, durations, total, terms in rows:
        factors = "-" if values is None else f"{values[0]:.2f}, {values[1]:.2f}"
        drift = np.sqrt(terms["hold"]) * 1e3
        print(
            f"| {label} | {factors} | {np.round(durations, 3).tolist()} | {total:.4g} "
            f"| {np.sqrt(terms['arrival']) * 1e3:.2f} | {terms['contact']:.3f} "
            f"| {drift:.2f} | {terms['duration']:.3f} |"
        )
        table.append({"setting": label, "total": total, "durations": durations, **terms})
    wall = clock()
    metrics = {
        "rows": table,
        "sweep_settings": len(swept.total),
        "sweep_seconds_including_compile": sweep_s,
        "tune_steps": tuned.steps,
        "tune_seconds_including_compile": tune_s,
        "tuning_lowered_the_median_cost_by": float(history["total"][0, 0] - tuned.total[0]),
        "wall_seconds": wall,
        "device": str(jax.devices()[0].device_kind),
    }
    _common.write_json(os.path.join(folder, "metrics.json"), metrics)
    plot(folder, swept, axes, history, objective, task, tuned, median, lspb_jax)
    print(
        f"\nsweep {sweep_s:.1f} s, tuning {tune_s:.1f} s (both with compile); wall time {wall:.1f} s"
    )
    print(f"plots (sweep_and_tuning.png, plans.png) and metrics in {folder}")


def plot(folder, swept, axes, history, objective, task, tuned, median, lspb_jax):
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, (left, right) = plt.subplots(1, 2, figsize=(11, 4.5))
    side = int(round(np.sqrt(len(swept.total))))
    grid = swept.total.reshape(side, side).T
    mesh = left.pcolormesh(
        np.unique(swept.values[:, 0]), np.unique(swept.values[:, 1]), grid, shading="nearest"
    )
    fig.colorbar(mesh, ax=left, label="grasp cost")
    left.set_xlabel(f"{axes[0].name} factor")
    left.set_ylabel(f"{axes[1].name} factor")
    left.set_title("sweep")
    steps = np.arange(len(history["total"]))
    right.plot(steps, history["total"][:, 0], "k", lw=2, label="total")
    for name, weight in objective.weights.items():
        if np.any(history[name][:, 0] > 0):
            right.plot(steps, weight * history[name][:, 0], lw=1, label=f"{weight:g} x {name}")
    right.set_yscale("log")
    right.set_xlabel("tuning step")
    right.set_title("tuning from the sweep's median")
    right.legend(fontsize=7)
    fig.tight_layout()
    fig.savefig(os.path.join(folder, "sweep_and_tuning.png"), dpi=110)
    plt.close(fig)
    plans = {
        "sweep median": lspb_jax.plan(task.points, swept.durations[median], swept.accels[median]),
        "tuned": lspb_jax.plan(tuned.points[0], tuned.durations[0], tuned.accels[0]),
    }
    _common.plot_profiles(os.path.join(folder, "plans.png"), plans, "q, qd, qdd of the 12 joints")


if __name__ == "__main__":
    main()
