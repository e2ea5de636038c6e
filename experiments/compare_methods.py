"""Gradient tuning vs a grid sweep vs random search vs the cross-entropy method, at equal budgets.

Each method gets ``--budget`` rollouts of the default grasp:

- grid: a k x k grid (k = floor(sqrt(budget))) over the two blend-acceleration
  factors of sweep_accelerations.py, in [1, 4];
- random: ``budget`` uniform (log-space) points over the same two factors;
- CEM: a Gaussian over the two log-factors, ``--population`` samples per
  generation, refitted to the best quarter;
- gradient: :func:`mjx_hand.tune` on every blend acceleration and duration
  (per via point and joint), batch 1 from factors (2, 2), ``budget`` steps
  (each step one rollout with its backward pass).

Reported: best cost so far against rollouts and against wall-clock (compile
excluded: each program is compiled before its clock starts), how many
rollouts gradient tuning needed to reach the grid's best cost, and how often
a gradient step lowered the cost.

Output in results/compare_methods/<timestamp>/: config.json, env.json,
metrics.json, curves.npz, cost_vs_rollouts.png.

    python experiments/compare_methods.py --quick      # budget 16
    python experiments/compare_methods.py --budget 4096 --population 256   # GPU
"""

from __future__ import annotations

import dataclasses
import os
import time

import _common
import numpy as np


def main(argv=None):
    p = _common.parser(__doc__, "compare_methods")
    p.add_argument(
        "--budget", type=int, default=None, help="rollouts per method (default 256; quick 16)"
    )
    p.add_argument("--population", type=int, default=None, help="CEM samples per generation")
    p.add_argument(
        "--gradient-budget", type=int, default=None,
        help="rollouts for gradient tuning, if fewer than --budget (it stops there)",
    )  # fmt: skip
    p.add_argument("--learning-rate", type=float, default=0.05)
    args = p.parse_args(argv)
    folder = _common.start(args)
    clock = _common.Clock()
    metrics = run(args, folder)
    print(f"wall time {clock():.1f} s; results in {folder}")
    return metrics


def run(args, folder):
    import jax

    from mjx_hand.sweep import sample_unit, settings
    from mjx_hand.tune import tune

    hand, task, objective = _common.setup(args)
    forward = dataclasses.replace(objective, differentiable=False)
    budget = args.budget or (16 if args.quick else 256)
    population = args.population or max(4, min(64, budget // 4))
    axes = _common.acceleration_axes(task, 1.0, 4.0)
    curves = {}

    def evaluate(unit):
        _, durations, accels = settings(axes, task.durations, task.accels, unit)
        out = forward(durations, accels)
        return np.asarray(out.cost.total)

    def timed_batches(units):
        """Evaluate batches of unit points: costs, and the wall time after each batch."""
        evaluate(units[0])  # compile (each batch size once)
        costs, times, elapsed = [], [], 0.0
        for unit in units:
            start = time.perf_counter()
            costs.append(evaluate(unit))
            elapsed += time.perf_counter() - start
            times += [elapsed] * len(unit)
        return np.concatenate(costs), np.asarray(times)

    side = int(np.floor(np.sqrt(budget)))
    grid = sample_unit("grid", side**2, 2)
    chunk = min(len(grid), population)
    cost, times = timed_batches(np.array_split(grid, -(-len(grid) // chunk)))
    curves["grid"] = (cost, times)
    report("grid", curves)
    rng = np.random.default_rng(args.seed)
    cost, times = timed_batches(np.array_split(rng.uniform(size=(budget, 2)), -(-budget // chunk)))
    curves["random"] = (cost, times)
    report("random", curves)
    curves["cem"] = cem(evaluate, budget, population, args.seed)
    report("cem", curves)

    start_unit = np.full((1, 2), 0.5)  # factors (2, 2): the middle of the log range
    _, durations, accels = settings(axes, task.durations, task.accels, start_unit)
    tune(objective, durations, accels, steps=1, progress=False)  # compile
    stamps = []
    begin = time.perf_counter()
    result = tune(
        objective, durations, accels, steps=min(budget, args.gradient_budget or budget),
        learning_rate=args.learning_rate,
        seed=args.seed, progress=False,
        callback=lambda k, row: stamps.append(time.perf_counter() - begin),
    )  # fmt: skip
    curves["gradient"] = (result.history["total"][:, 0], np.asarray(stamps))
    report("gradient", curves)

    grid_best = float(np.min(curves["grid"][0]))
    metrics = {"budget": budget, "population": population, "grid_side": side}
    for name, (cost, times) in curves.items():
        best = np.minimum.accumulate(cost)
        reached = np.flatnonzero(best <= grid_best)
        metrics[name] = {
            "rollouts": len(cost),
            "best": float(best[-1]),
            "seconds_excluding_compile": float(times[-1]),
            "rollouts_to_reach_grid_best": int(reached[0]) + 1 if len(reached) else None,
        }
    lowered = np.diff(curves["gradient"][0]) < 0
    metrics["gradient"]["fraction_of_steps_that_lowered_the_cost"] = float(lowered.mean())
    metrics["gradient"]["all_iterates_feasible"] = bool(np.all(result.history["feasible"]))
    needed = metrics["gradient"]["rollouts_to_reach_grid_best"]
    metrics["gradient_rollouts_to_reach_grid_best_over_grid_rollouts"] = (
        None if needed is None else needed / len(curves["grid"][0])
    )
    metrics["device"] = str(jax.devices()[0].device_kind)
    _common.write_json(os.path.join(folder, "metrics.json"), metrics)
    _common.save_arrays(
        os.path.join(folder, "curves.npz"),
        **{f"{k}_cost": v[0] for k, v in curves.items()},
        **{f"{k}_seconds": v[1] for k, v in curves.items()},
    )
    plot(folder, curves, grid_best)
    print(
        "| method | rollouts | best cost | seconds (no compile) | rollouts to reach the grid's best |"
    )
    print("|---|---|---|---|---|")
    for name in curves:
        m = metrics[name]
        print(
            f"| {name} | {m['rollouts']} | {m['best']:.4g} | {m['seconds_excluding_compile']:.2f} "
            f"| {m['rollouts_to_reach_grid_best']} |"
        )
    print(
        f"gradient steps that lowered the cost: "
        f"{metrics['gradient']['fraction_of_steps_that_lowered_the_cost']:.0%}"
    )
    return metrics


def report(name, curves):
    cost, times = curves[name]
    print(f"# {name}: {len(cost)} rollouts, best {np.min(cost):.5g}, {times[-1]:.2f} s", flush=True)


def cem(evaluate, budget, population, seed, elite_fraction=0.25):
    """The cross-entropy method in the unit square: costs and times of every sample."""
    rng = np.random.default_rng(seed + 1)
    mean, std = np.full(2, 0.5), np.full(2, 0.3)
    evaluate(np.full((population, 2), 0.5))  # compile
    costs, times, elapsed = [], [], 0.0
    while sum(len(c) for c in costs) < budget:
        count = min(population, budget - sum(len(c) for c in costs))
        unit = np.clip(rng.normal(mean, std, (population, 2)), 0.0, 1.0)
        start = time.perf_counter()
        cost = evaluate(unit)[:count]
        elapsed += time.perf_counter() - start
        costs.append(cost)
        times += [elapsed] * count
        elite = unit[:count][np.argsort(cost)[: max(2, int(elite_fraction * count))]]
        mean, std = elite.mean(axis=0), elite.std(axis=0) + 0.02
    return np.concatenate(costs), np.asarray(times)


def plot(folder, curves, grid_best):
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, axes = plt.subplots(1, 2, figsize=(11, 4.5), sharey=True)
    for name, (cost, times) in curves.items():
        best = np.minimum.accumulate(cost)
        axes[0].plot(np.arange(1, len(best) + 1), best, label=name)
        axes[1].plot(times, best, label=name)
    for ax in axes:
        ax.axhline(grid_best, color="0.5", ls=":", lw=1)
        ax.set_yscale("log")
    axes[0].set_xscale("log")
    axes[0].set_xlabel("rollouts")
    axes[1].set_xlabel("wall-clock [s] (compile excluded)")
    axes[0].set_ylabel("best cost so far")
    axes[0].legend()
    fig.tight_layout()
    fig.savefig(os.path.join(folder, "cost_vs_rollouts.png"), dpi=110)
    plt.close(fig)


if __name__ == "__main__":
    main()
