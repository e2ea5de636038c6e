"""Tune blend accelerations and segment durations by gradient, from a sweep's median and random starts.

1. A small acceleration sweep (or ``--from-sweep`` a folder written by
   sweep_accelerations.py) gives the median setting.
2. :func:`mjx_hand.tune` optimizes a batch at once: the median setting and
   ``--starts`` random starts (accelerations scaled by log-uniform factors in
   [1, 4] per via point, durations by [0.8, 1.2]), with Adam through the
   feasibility-preserving parametrization; every iterate is a valid plan.
3. Convergence curves per cost term; q, qd, qdd before and after.

Output in results/tune_timing/<timestamp>/: config.json, env.json,
metrics.json, history.csv, arrays.npz, tune.npz (checkpoint: pass
``--resume <folder>`` to continue it), convergence.png, before_after.png.

    python experiments/tune_timing.py --quick
    python experiments/tune_timing.py --steps 200 --starts 255     # GPU
"""

from __future__ import annotations

import csv
import io
import os

import _common
import numpy as np


def main(argv=None):
    p = _common.parser(__doc__, "tune_timing")
    p.add_argument("--steps", type=int, default=None, help="tuning steps (default 100; quick 10)")
    p.add_argument("--starts", type=int, default=None, help="random starts (default 7; quick 1)")
    p.add_argument("--learning-rate", type=float, default=0.05)
    p.add_argument("--clip-norm", type=float, default=1.0)
    p.add_argument("--patience", type=int, default=None)
    p.add_argument("--from-sweep", default=None, help="a sweep_accelerations.py results folder")
    p.add_argument("--sweep-grid", type=int, default=3, help="points per axis of the own sweep")
    p.add_argument("--resume", default=None, help="a tune_timing.py results folder to continue")
    args = p.parse_args(argv)
    if args.resume:
        args.name = args.name or os.path.basename(os.path.normpath(args.resume)) + "-resumed"
    folder = _common.start(args)
    clock = _common.Clock()
    metrics = run(args, folder, clock)
    print(f"wall time {clock():.1f} s; results in {folder}")
    return metrics


def median_setting(args, task, objective, folder):
    """Durations and accelerations of the sweep's median setting."""
    from mjx_hand.sweep import sweep

    if args.from_sweep:
        with np.load(os.path.join(args.from_sweep, "arrays.npz")) as f:
            total, feasible, diverged = f["total"], f["feasible"], f["diverged"]
            durations, accels = f["durations"], f["accels"]
        valid = np.flatnonzero(feasible & ~diverged)
        index = valid[np.argsort(total[valid], kind="stable")][len(valid) // 2]
        return durations[index], accels[index], float(total[index]), len(total)
    import dataclasses

    axes = _common.acceleration_axes(task, 1.0, 4.0)
    forward = dataclasses.replace(objective, differentiable=False)
    result = sweep(
        forward, axes, num=args.sweep_grid**2, method="grid", durations=task.durations,
        accels=task.accels, out=os.path.join(folder, "sweep.csv"),
    )  # fmt: skip
    i = result.median
    return result.durations[i], result.accels[i], float(result.total[i]), len(result.total)


def random_starts(rng, durations, accels, count):
    n = accels.shape[0]
    accel_factor = np.exp(rng.uniform(0, np.log(4.0), (count, n, 1)))
    duration_factor = rng.uniform(0.8, 1.2, (count, n - 1))
    return (durations * duration_factor).astype(np.float32), (accels * accel_factor).astype(
        np.float32
    )


def run(args, folder, clock):
    import jax

    import lspb_jax
    from mjx_hand.tune import tune

    hand, task, objective = _common.setup(args)
    durations, accels, median_cost, swept = median_setting(args, task, objective, folder)
    starts = args.starts if args.starts is not None else (1 if args.quick else 7)
    steps = args.steps or (10 if args.quick else 100)
    rng = np.random.default_rng(args.seed)
    extra = random_starts(rng, durations, accels, starts)
    batch_durations = np.concatenate([durations[None], extra[0]])
    batch_accels = np.concatenate([accels[None], extra[1]])
    checkpoint = os.path.join(folder, "tune.npz")
    if args.resume:
        import shutil

        shutil.copyfile(os.path.join(args.resume, "tune.npz"), checkpoint)
    before = clock()
    result = tune(
        objective, batch_durations, batch_accels, steps=steps, learning_rate=args.learning_rate,
        clip_norm=args.clip_norm, patience=args.patience, seed=args.seed, checkpoint=checkpoint,
    )  # fmt: skip
    tune_s = clock() - before
    history = result.history
    first, best = history["total"][0], result.total
    lowered = np.diff(history["total"], axis=0) < 0
    metrics = {
        "median_setting_cost_in_sweep": median_cost,
        "sweep_rollouts": swept,
        "batch": len(batch_durations),
        "steps": result.steps,
        "rollouts": result.rollouts,
        "tune_seconds_including_compile": tune_s,
        "stopped_early": result.stopped_early,
        "start_cost": first.tolist(),
        "best_cost": best.tolist(),
        "best_step": result.best_step.tolist(),
        "fraction_of_steps_that_lowered_the_cost": float(lowered.mean()) if lowered.size else None,
        "all_iterates_feasible": bool(np.all(history["feasible"])),
        "diverged_iterates": int(np.sum(history["diverged"])),
        "from_median": {
            "start": float(first[0]),
            "best": float(best[0]),
            "terms_start": {k: float(history[k][0, 0]) for k in objective.weights},
            "terms_best": {k: float(history[k][result.best_step[0], 0]) for k in objective.weights},
            "durations_start": durations.tolist(),
            "durations_best": result.durations[0].tolist(),
        },
        "device": str(jax.devices()[0].device_kind),
    }
    _common.write_json(os.path.join(folder, "metrics.json"), metrics)
    _common.save_arrays(
        os.path.join(folder, "arrays.npz"), start_durations=batch_durations,
        start_accels=batch_accels, best_durations=result.durations, best_accels=result.accels,
        best_total=result.total, **{f"history_{k}": v for k, v in history.items()},
    )  # fmt: skip
    write_history(os.path.join(folder, "history.csv"), history)
    plot(folder, history, objective, task, (durations, accels), result, lspb_jax)
    print("| start | cost at start | best cost | best step |")
    print("|---|---|---|---|")
    for b in range(len(best)):
        label = "sweep median" if b == 0 else f"random {b}"
        print(f"| {label} | {first[b]:.4g} | {best[b]:.4g} | {result.best_step[b]} |")
    print(f"{result.rollouts} rollouts (forward + backward) in {tune_s:.1f} s (with compile)")
    return metrics


def write_history(path, history):
    names = list(history)
    steps, batch = history["total"].shape
    text = io.StringIO()
    writer = csv.writer(text, lineterminator="\n")
    writer.writerow(["step", "element", *names])
    for k in range(steps):
        for b in range(batch):
            writer.writerow([k, b, *(repr(float(history[n][k, b])) for n in names)])
    _common.atomic_write(path, lambda f: f.write(text.getvalue()), binary=False)


def plot(folder, history, objective, task, start, result, lspb_jax):
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, ax = plt.subplots(figsize=(8, 5))
    steps = np.arange(len(history["total"]))
    ax.plot(steps, history["total"][:, 0], "k", lw=2, label="total (sweep median start)")
    for name, weight in objective.weights.items():
        contribution = weight * history[name][:, 0]
        if np.any(contribution > 0):
            ax.plot(steps, contribution, lw=1, label=f"{weight:g} x {name}")
    if history["total"].shape[1] > 1:
        ax.plot(steps, history["total"][:, 1:], color="0.6", lw=0.7)
        ax.plot([], [], color="0.6", lw=0.7, label="total (random starts)")
    ax.set_yscale("log")
    ax.set_xlabel("step")
    ax.set_ylabel("cost")
    ax.legend(fontsize=8)
    fig.tight_layout()
    fig.savefig(os.path.join(folder, "convergence.png"), dpi=110)
    plt.close(fig)
    plans = {
        "before (sweep median)": lspb_jax.plan(task.points, *start),
        "after tuning": lspb_jax.plan(result.points[0], result.durations[0], result.accels[0]),
    }
    _common.plot_profiles(os.path.join(folder, "before_after.png"), plans, "q, qd, qdd")


if __name__ == "__main__":
    main()
