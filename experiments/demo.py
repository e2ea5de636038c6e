"""The main demo: tune a pick-and-lift plan's timing, and test it on objects it never saw.

1. The task (:func:`mjx_hand.pick_task`): pre-grasp -> approach -> grasp ->
   lifted grasp, one LSPB plan whose 13th coordinate is the palm's rise, so
   the lift's blends set how hard the held object is accelerated. Inverse
   kinematics in C MuJoCo (no compile).
2. Randomized objects (radius +-20%, mass x0.5-2, friction 0.4-1.0, placement
   +-1 cm), each met with its own grasp (``--grasp perceived``, the default:
   :func:`mjx_hand.object_grasps`, the task solved again for the object's
   size with the palm over it, as a grasp planned from a measured object; its
   mass and friction stay unknown). ``--grasp nominal`` gives every object the
   nominal object's grasp, which holds under half of them whatever the timing
   (BENCHMARKS.md section 12).
3. Tuning on ``--objects`` training objects, over ``--space``: ``2d`` (the
   default: one time scale for every duration, one blend factor for every
   acceleration) or ``full`` (every duration and blend acceleration, 55
   coordinates on the embedded hand, which fits the training objects and
   loses held-out ones at this budget: BENCHMARKS.md section 15), by
   ``--method``:

   - ``cem`` (default): the cross-entropy method on forward rollouts, which
     reached lower costs than gradient descent for the same budget on this
     task (BENCHMARKS.md section 11);
   - ``gradient``: batched Adam through the differentiable MJX rollout
     (:func:`mjx_hand.search.gradient_descent`); its ``value_and_grad``
     compiles for about 6-10 minutes on a 2-core CPU.

4. The default timing (the task's durations, blends at twice the sufficient
   bound) and the tuned one on ``--held-out`` objects (256) never used in
   tuning: success (the object still held after the lift, drift <= 5 mm) with
   its 95% Wilson interval, the share lifted (risen with the palm, held within
   5 mm or not), cost, duration. 256, because a success rate is a
   binomial sample: at 94% the interval is about +-3 points at 256 objects and
   +-6 at 64, wider than the few points timing moves it (BENCHMARKS.md
   section 16).

Output in results/demo/<timestamp>/: metrics.json, tuning.png (best cost
against rollouts), plans.png (the two plans' q, qd, qdd).

    python experiments/demo.py [--method cem|gradient] [--space 2d|full] [--budget 192]
                               [--objects 16] [--held-out 256] [--grasp perceived|where-it-lies|nominal]
"""

from __future__ import annotations

import os

import _common
import numpy as np


def main(argv=None):
    p = _common.parser(__doc__, "demo")
    p.add_argument("--method", choices=("cem", "gradient"), default="cem")
    p.add_argument("--budget", type=int, default=None,
                   help="settings evaluated in tuning (CEM; default 192, --quick 32)")  # fmt: skip
    p.add_argument("--population", type=int, default=16, help="CEM samples per generation")
    p.add_argument("--steps", type=int, default=8, help="gradient steps (--method gradient)")
    p.add_argument("--starts", type=int, default=4, help="gradient starts (--method gradient)")
    p.add_argument("--learning-rate", type=float, default=0.3)
    p.add_argument("--soften", type=float, default=1.0,
                   help="--method gradient: contacts this many times softer at the first step, "
                        "annealed to the model as it is by 3/4 of the steps (1: off)")  # fmt: skip
    p.add_argument("--optimizer", choices=("adam", "lbfgs"), default="adam",
                   help="--method gradient's optimizer (lbfgs: per element, with a line search)")  # fmt: skip
    p.add_argument("--perturbations", type=int, default=0,
                   help="--method gradient: average each step's gradient over this many (even) "
                        "antithetic perturbations of width --sigma in logit(u) (0: off)")  # fmt: skip
    p.add_argument("--sigma", type=float, default=0.25,
                   help="the perturbations' standard deviation in logit(u)")  # fmt: skip
    p.add_argument("--space", choices=("2d", "3d", "full"), default="2d",
                   help="what is tuned: 2d (default), one time scale and one blend factor for "
                        "all; 3d, the same with the lift's duration apart; full, every "
                        "duration and blend acceleration")  # fmt: skip
    p.add_argument("--objects", type=int, default=None, help="training objects (default 16; 2)")
    p.add_argument("--held-out", type=int, default=None, help="held-out objects (default 256; 8)")
    _common.add_grasp_argument(p)
    args = p.parse_args(argv)
    _common.check_gradient_options(p, args)
    folder = _common.start(args)
    clock = _common.Clock()

    from mjx_hand import search

    budget = args.budget or (32 if args.quick else 192)
    count = args.objects or (2 if args.quick else 16)
    held_count = args.held_out or (8 if args.quick else 256)
    _, task, objective, held_objective = _common.pick_setup(args, count, held_count)
    space = search.Space(task.points, task.durations, args.space)
    space.check()
    forward = _common.UnitForward(objective, space)
    setup_s = clock()
    print(f"pick task: {space.dims} timing coordinates, {objective.num_steps} physics steps per "
          f"rollout, {count} training objects; setup {setup_s:.1f} s", flush=True)  # fmt: skip

    started = clock()
    if args.method == "cem":
        result = search.cross_entropy(
            forward, space, 1, budget, population=args.population, seed=args.seed
        )
        rollouts = np.arange(1, result.best.shape[1] + 1) * count
    else:
        result = gradient(args, objective, space, forward)
        rollouts = None  # steps, not rollouts: a step's cost in rollouts is measured apart
    tune_s = clock() - started
    best = int(np.argmin(result.best[:, -1]))
    tuned_u = result.best_u[best]
    print(f"tuning ({args.method}): {tune_s:.1f} s, best training cost {result.best[best, -1]:.4g}",
          flush=True)  # fmt: skip

    started = clock()
    held = _common.UnitForward(held_objective, space)
    tuned = forward.decode(tuned_u[None])
    durations = np.concatenate([task.durations[None], tuned[0]])  # default, tuned
    accels = np.concatenate([task.accels[None], tuned[1]])
    train, test = forward.settings(durations, accels), held.settings(durations, accels)
    rows = {}
    for i, label in enumerate(("default", "tuned")):
        kept = int(round(float(test.success[i]) * held_count))  # objects still held
        interval = _common.success_interval(kept, held_count)
        rows[label] = {
            "duration": float(np.sum(durations[i])),
            "durations": [float(x) for x in durations[i]],
            "training_cost": float(train.cost.total[i]),
            "training_success": float(train.success[i]),
            "held_out_cost": float(test.cost.total[i]),
            "held_out_success": float(test.success[i]),
            "held_out_held": kept,
            "held_out_success_ci": interval,
            "held_out_lifted": float(test.lifted[i]),
            "feasible": bool(test.feasible[i]),
        }
    held_s = clock() - started

    print()
    print(f"| timing | duration [s] | training cost ({count} objects) | held-out cost "
          f"({held_count} objects) | held-out success [95% CI] | lifted |")  # fmt: skip
    print("|---|---|---|---|---|---|")
    for label, r in rows.items():
        print(f"| {label} | {r['duration']:.3f} | {r['training_cost']:.4g} "
              f"| {r['held_out_cost']:.4g} | {r['held_out_held']}/{held_count}, "
              f"{r['held_out_success']:.1%} [{r['held_out_success_ci'][0]:.1%}, "
              f"{r['held_out_success_ci'][1]:.1%}] | {r['held_out_lifted']:.1%} |")  # fmt: skip
    wall = clock()
    import jax

    metrics = {
        "method": args.method,
        "grasp": _common.grasp_label(args),
        "space": args.space,
        "rows": rows,
        "objects": count,
        "held_out": held_count,
        # A CEM generation's samples, or a gradient step's starts (times its perturbations).
        "settings_evaluated": int(result.best.shape[1])
        * (1 if args.method == "cem" else args.starts * max(args.perturbations, 1)),
        "perturbations": args.perturbations if args.method == "gradient" else None,
        "sigma": args.sigma if args.method == "gradient" and args.perturbations else None,
        "training_rollouts": None if rollouts is None else int(rollouts[-1]),
        "seconds": {"setup": setup_s, "tuning_with_compile": tune_s, "held_out": held_s},
        "wall_seconds": wall,
        "device": str(jax.devices()[0].device_kind),
        "forward_backend": objective.forward_backend,
    }
    if result.extra:
        metrics["gradient_compile_seconds"] = float(result.extra["compile_seconds"])
    _common.write_json(os.path.join(folder, "metrics.json"), metrics)
    plot(folder, result, best, rollouts, rows, task, forward, tuned_u)
    print(f"\nsetup {setup_s:.1f} s, tuning {tune_s:.1f} s (with compile), held-out "
          f"{held_s:.1f} s; wall time {wall:.1f} s")  # fmt: skip
    print(f"plots (tuning.png, plans.png) and metrics in {folder}")
    return metrics


def gradient(args, objective, space, forward):
    """Batched Adam or L-BFGS from the task's timing and ``starts - 1`` perturbed starts
    (with ``--soften``: on softened contacts, every step scored by ``forward`` unsoftened;
    with ``--perturbations``: each step's gradient averaged around the iterate)."""
    from mjx_hand import search

    starts = search.perturbed_starts(space, args.starts, seed=args.seed)
    softening = search.annealed_softening(args.soften) if args.soften > 1 else None
    return search.gradient_descent(
        _common.mjx_loss(objective),
        space,
        starts,
        args.steps,
        learning_rate=args.learning_rate,
        method=args.optimizer,
        forward=forward if softening else None,
        softening=softening,
        perturbations=args.perturbations,
        sigma=args.sigma,
        seed=args.seed,
    )


def plot(folder, result, best, rollouts, rows, task, forward, tuned_u):
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    import lspb_jax

    fig, ax = plt.subplots(figsize=(6, 4))
    x = rollouts if rollouts is not None else np.arange(1, result.best.shape[1] + 1)
    ax.plot(x, result.best[best], "k", lw=2, label="tuned: best so far")
    ax.axhline(rows["default"]["training_cost"], color="C1", ls="--", label="default timing")
    ax.set_yscale("log")
    ax.set_xlabel("training rollouts" if rollouts is not None else "gradient steps")
    ax.set_ylabel("cost on the training objects")
    ax.set_title(
        f"held-out success: default {rows['default']['held_out_success']:.0%}, "
        f"tuned {rows['tuned']['held_out_success']:.0%}"
    )
    ax.legend()
    fig.tight_layout()
    fig.savefig(os.path.join(folder, "tuning.png"), dpi=110)
    plt.close(fig)
    durations, accels = forward.decode(tuned_u[None])
    plans = {  # in NumPy: nothing to compile for the plot (both are feasible by construction)
        "default": lspb_jax.plan_numpy(task.points, task.durations, task.accels),
        "tuned": lspb_jax.plan_numpy(task.points, durations[0], accels[0]),
    }
    joints = task.points.shape[1] - 1
    _common.plot_profiles(
        os.path.join(folder, "plans.png"), plans,
        f"q, qd, qdd of the {joints} joints and the palm's rise",
    )  # fmt: skip


if __name__ == "__main__":
    main()
