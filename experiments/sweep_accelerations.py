"""Sweep two blend-acceleration factors on the default grasp: a heatmap of the grasp cost.

The factors scale the task's blend accelerations (each a feasible 2x the
sufficient bound): ``start_blend`` the blend leaving the pre-grasp pose,
``later_blends`` every later one. Every setting is planned, rolled out in MJX
(closing, then a palm lift and hold) and scored by the grasp cost; the best
and worst trajectories are plotted.

Output in results/sweep_accelerations/<timestamp>/: config.json, env.json,
metrics.json, sweep.csv (one row per setting: factors, total, every term),
arrays.npz, heatmap.png, best_worst.png.

    python experiments/sweep_accelerations.py --quick          # 4 x 4 grid, CPU
    python experiments/sweep_accelerations.py --grid 64        # 4096 settings, GPU
"""

from __future__ import annotations

import os

import _common
import numpy as np


def main(argv=None):
    p = _common.parser(__doc__, "sweep_accelerations")
    p.add_argument("--grid", type=int, default=None, help="points per axis (default 16; quick 4)")
    p.add_argument("--method", default="grid", choices=["grid", "sobol", "random"])
    p.add_argument("--num", type=int, default=None, help="settings for sobol/random")
    p.add_argument("--low", type=float, default=1.0, help="smallest factor")
    p.add_argument("--high", type=float, default=4.0, help="largest factor")
    p.add_argument("--memory-budget", type=float, default=4e9, help="bytes per chunk")
    args = p.parse_args(argv)
    folder = _common.start(args)
    clock = _common.Clock()
    metrics = run(args, folder, clock)
    print(f"wall time {clock():.1f} s; results in {folder}")
    return metrics


def run(args, folder, clock):
    import jax

    import lspb_jax
    from mjx_hand.sweep import sweep

    hand, task, objective = _common.setup(args, differentiable=False)
    axes = _common.acceleration_axes(task, args.low, args.high)
    side = args.grid or (4 if args.quick else 16)
    num = side**2 if args.method == "grid" else (args.num or side**2)
    setup_s = clock()
    result = sweep(
        objective, axes, num=num, method=args.method, seed=args.seed, durations=task.durations,
        accels=task.accels, memory_budget=args.memory_budget,
        out=os.path.join(folder, "sweep.csv"),
    )  # fmt: skip
    sweep_s = clock() - setup_s
    best, worst = result.best, int(np.argmax(np.where(result.feasible, result.total, -np.inf)))
    metrics = {
        "settings": num,
        "rollouts": num,
        "physics_steps_per_rollout": objective.num_steps,
        "sweep_seconds_including_compile": sweep_s,
        "setup_seconds": setup_s,
        "feasible": int(result.feasible.sum()),
        "diverged": int(result.diverged.sum()),
        "device": str(jax.devices()[0].device_kind),
    }
    for label, index in (("best", best), ("median", result.median), ("worst", worst)):
        metrics[label] = {
            "index": index,
            **{axis.name: float(result.values[index, d]) for d, axis in enumerate(axes)},
            "total": float(result.total[index]),
            "terms": {k: float(v[index]) for k, v in result.terms.items()},
        }
    _common.write_json(os.path.join(folder, "metrics.json"), metrics)
    _common.save_arrays(
        os.path.join(folder, "arrays.npz"), values=result.values, durations=result.durations,
        accels=result.accels, total=result.total, feasible=result.feasible,
        diverged=result.diverged, **{f"term_{k}": v for k, v in result.terms.items()},
    )  # fmt: skip
    plot(folder, result, axes, args.method, task, best, worst, lspb_jax)
    print(f"| setting | {axes[0].name} | {axes[1].name} | total cost |")
    print("|---|---|---|---|")
    for label in ("best", "median", "worst"):
        m = metrics[label]
        print(f"| {label} | {m[axes[0].name]:.3g} | {m[axes[1].name]:.3g} | {m['total']:.4g} |")
    print(
        f"{num} rollouts of {objective.num_steps} physics steps in {sweep_s:.1f} s (with compile)"
    )
    return metrics


def plot(folder, result, axes, method, task, best, worst, lspb_jax):
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, ax = plt.subplots(figsize=(6, 5))
    x, y = result.values[:, 0], result.values[:, 1]
    if method == "grid":
        side = int(round(np.sqrt(len(x))))
        grid = result.total.reshape(side, side).T  # rows: later_blends
        mesh = ax.pcolormesh(
            np.unique(x), np.unique(y), grid, shading="nearest", cmap="viridis",
            norm=matplotlib.colors.LogNorm(vmin=np.min(grid), vmax=np.max(grid)),
        )  # fmt: skip
    else:
        mesh = ax.scatter(x, y, c=result.total, cmap="viridis", norm=matplotlib.colors.LogNorm())
    fig.colorbar(mesh, label="grasp cost")
    ax.plot(x[best], y[best], "w*", ms=14, label="best")
    ax.plot(x[worst], y[worst], "rx", ms=10, label="worst")
    ax.set_xscale("log")
    ax.set_yscale("log")
    ax.set_xlabel(f"{axes[0].name} factor")
    ax.set_ylabel(f"{axes[1].name} factor")
    ax.legend(loc="upper right")
    fig.tight_layout()
    fig.savefig(os.path.join(folder, "heatmap.png"), dpi=110)
    plt.close(fig)
    plans = {
        f"{label} (cost {result.total[i]:.3g})": lspb_jax.plan(
            task.points, result.durations[i], result.accels[i]
        )
        for label, i in (("best", best), ("worst", worst))
    }
    _common.plot_profiles(os.path.join(folder, "best_worst.png"), plans, "best and worst setting")


if __name__ == "__main__":
    main()
