"""Gradient tuning against grid, random search and CEM on a pick-and-lift task where timing matters.

The task (:func:`mjx_hand.pick_task`): reach, close and lift in one plan (the
lift is the plan's last segment), every setting rolled out on ``--objects``
randomized objects (radius +-20%, mass x0.5-2, friction 0.4-1.0, placement
+-1 cm) and scored by the smooth cost (``smooth=True``, the ``reach`` term).
Every method searches the same box (:class:`mjx_hand.search.Space`), in two
regimes:

- ``2d``: one time scale for all segments and one factor for all blends (grid,
  random, CEM, gradient);
- ``full``: every duration and every blend acceleration (random, CEM, gradient).

Budget: forward-rollout equivalents (FRE). A forward evaluation of one
setting is ``objects`` rollouts; a gradient step of one start costs
``ratio * objects``, ``ratio`` the measured time of ``value_and_grad`` over a
forward pass on MJX at the same batch, in this run (or ``--ratio``). Compile
time is reported apart. ``--seeds`` seeds per method; the median and a 95%
bootstrap interval of best-so-far against FRE and seconds; regret against the
best known cost (a Sobol sweep plus a long CEM run, or the lowest any method
found if lower); FRE to come within 1% of
it. Then the success rate on ``--held-out`` objects never used in tuning, for
the task's default timing, the 2-D grid's best and the tuned timing.

Output in results/compare_methods/<timestamp>/: config.json, env.json,
metrics.json, curves.npz (per regime and method: ``_best`` best-so-far (seeds,
evaluations), ``_seconds``, and ``_best_u`` each seed's best setting in the
space's unit coordinates), best_so_far_<regime>.png.

    python experiments/compare_methods.py --quick
    python experiments/compare_methods.py --seeds 10 --budget 512 --objects 16 --held-out 256  # GPU
"""

from __future__ import annotations

import json
import os
import time

import _common
import numpy as np

METHODS = {
    "2d": ("grid", "random", "cem", "gradient"),
    "3d": ("random", "cem", "gradient"),
    "full": ("random", "cem", "gradient"),
}


def main(argv=None):
    p = _common.parser(__doc__, "compare_methods")
    p.add_argument("--seeds", type=int, default=10)
    p.add_argument("--budget", type=int, default=None,
                   help="setting evaluations per seed and method (FRE / objects; default 48, GPU 512)")  # fmt: skip
    p.add_argument("--objects", type=int, default=None, help="training objects (default 4; 16)")
    p.add_argument("--held-out", type=int, default=None, help="held-out objects (default 64; 256)")
    p.add_argument("--regimes", default="2d,full")
    p.add_argument("--methods", default="grid,random,cem,gradient")
    p.add_argument("--population", type=int, default=8,
                   help="CEM samples per generation, and random search's per round (per seed)")  # fmt: skip
    p.add_argument("--starts", type=int, default=1, help="gradient starts per seed")
    p.add_argument("--learning-rate", type=float, default=0.3)
    p.add_argument("--optimizer", choices=("adam", "lbfgs"), default="adam",
                   help="the gradient method's optimizer (lbfgs: per element, with a line search)")  # fmt: skip
    p.add_argument("--soften", type=float, default=1.0,
                   help="gradient: contacts this many times softer at the first step, annealed "
                        "to the model as it is by 3/4 of the steps; every step scored unsoftened "
                        "(1: off)")  # fmt: skip
    p.add_argument("--perturbations", type=int, default=0,
                   help="gradient: average each step's gradient over this many (even) antithetic "
                        "perturbations of width --sigma in logit(u); a step costs that many plain "
                        "ones (0: off)")  # fmt: skip
    p.add_argument("--sigma", type=float, default=0.25,
                   help="the perturbations' standard deviation in logit(u)")  # fmt: skip
    p.add_argument("--ratio", type=float, default=None,
                   help="FRE of one plain gradient step per start and object (default: measured "
                        "here, perturbations included)")  # fmt: skip
    p.add_argument("--reference", type=int, default=None,
                   help="settings for the best known cost: Sobol and CEM (default 128; 2048)")  # fmt: skip
    p.add_argument("--best-known-from", default=None,
                   help="a metrics.json of an earlier run with the same task, objects, seed and "
                        "--reference: take each regime's best known (reference) from it instead "
                        "of running the reference again (to split methods over several runs)")  # fmt: skip
    p.add_argument("--directions", type=int, default=2,
                   help="random directions of the gradient-vs-central-difference probe (0: off)")  # fmt: skip
    _common.add_grasp_argument(p)
    args = p.parse_args(argv)
    _common.check_gradient_options(p, args)
    folder = _common.start(args)
    clock = _common.Clock()
    metrics = run(args, folder)
    metrics["wall_seconds"] = clock()
    _common.write_json(os.path.join(folder, "metrics.json"), metrics)
    print(f"wall time {metrics['wall_seconds']:.1f} s; results in {folder}")
    return metrics


def run(args, folder):
    import jax

    from mjx_hand import search

    quick = args.quick
    budget = args.budget or (48 if quick else 512)
    count = args.objects or (4 if quick else 16)
    held_count = args.held_out or (64 if quick else 256)
    reference_budget = args.reference or (128 if quick else 2048)
    regimes = [r.strip() for r in args.regimes.split(",") if r.strip()]
    chosen = {m.strip() for m in args.methods.split(",")}
    _, task, objective, held_objective = _common.pick_setup(args, count, held_count)
    print(f"task: pick and lift, {objective.num_steps} physics steps per rollout, {count} objects")
    metrics = {
        "budget_settings_per_seed": budget, "objects": count, "held_out": held_count,
        "seeds": args.seeds, "weights": objective.weights, "grasp": _common.grasp_label(args), "regimes": {},
        "gradient_optimizer": args.optimizer,
        "gradient_soften": args.soften,
        "gradient_perturbations": args.perturbations,
        "gradient_sigma": args.sigma,
        "device": str(jax.devices()[0].device_kind),
    }  # fmt: skip
    arrays = {}
    S = args.seeds * args.starts

    forwards = {}

    def decode_jit(space, u):
        return forwards[space.kind].decode(u)

    for regime in regimes:
        space = search.Space(task.points, task.durations, regime)
        space.check()
        forward = forwards[regime] = _common.UnitForward(objective, space)
        print(f"\n## regime {regime}: {space.dims} dimensions", flush=True)
        out = {"dims": space.dims}
        reference = (
            best_known(forward, space, reference_budget, args)
            if args.best_known_from is None
            else earlier_best_known(
                args.best_known_from,
                regime,
                reference_budget,
                count,
                _common.grasp_label(args),
                objective.weights,
            )
        )
        out["best_known"] = reference
        results, walls = {}, {}
        for method in METHODS[regime]:
            if method not in chosen:
                continue
            begin = time.perf_counter()
            if method == "grid":
                result = search.grid(forward, space, budget)
            elif method == "random":
                result = search.random_search(
                    forward, space, args.seeds, budget, batch=args.population, seed=args.seed
                )
            elif method == "cem":
                result = search.cross_entropy(
                    forward, space, args.seeds, budget, population=args.population, seed=args.seed
                )
            else:
                result, ratio = gradient(args, objective, space, S, budget, args.ratio, forward)
                out["gradient_step_fre_ratio"] = ratio
            results[method], walls[method] = result, time.perf_counter() - begin
            print(
                f"# {method}: best {np.median(result.best[:, -1]):.5g} (median over seeds)",
                flush=True,
            )
            # Written as each method ends, so a run cut short keeps what it finished.
            out[method] = summarize(result, reference["best"], count)
            out[method]["wall_seconds_with_compile"] = walls[method]
            metrics["regimes"][regime] = {**out, "partial": True}
            _common.write_json(os.path.join(folder, "metrics.json"), metrics)
        # Best known: the reference runs, or anything a method found below them.
        best = min([reference["best"]] + [float(np.min(r.best)) for r in results.values()])
        out["best_known_all"] = best
        print("| method | FRE | best (median [95% CI]) | regret | FRE to 1% (reached) | seconds |")
        print("|---|---|---|---|---|---|")
        for method, result in results.items():
            out[method] = summarize(result, best, count)
            out[method]["wall_seconds_with_compile"] = walls[method]
            print(line(method, out[method]), flush=True)
            arrays[f"{regime}_{method}_best"] = result.best
            arrays[f"{regime}_{method}_seconds"] = result.seconds
            arrays[f"{regime}_{method}_best_u"] = result.best_u  # (seeds, dims) unit coordinates
        if "gradient" in out and "cem" in out:
            g, c = out["gradient"]["fre_to_1pct"], out["cem"]["fre_to_1pct"]
            out["gradient_fre_over_cem_fre_to_1pct"] = (
                None if g["median"] is None or c["median"] is None else g["median"] / c["median"]
            )
        metrics["regimes"][regime] = out
        _common.write_json(os.path.join(folder, "metrics.json"), metrics)
        plot(folder, regime, results, best, count)
    metrics["held_out_success"] = held_out_table(
        held_objective, task, metrics["regimes"], decode_jit
    )
    _common.save_arrays(os.path.join(folder, "curves.npz"), **arrays)
    return metrics


def best_known(forward, space, settings, args) -> dict:
    """The best cost found by a Sobol sweep of ``settings`` points and a CEM run as long."""
    from mjx_hand import search
    from mjx_hand.sweep import sample_unit

    begin = time.perf_counter()
    u = sample_unit("sobol", settings, space.dims, seed=args.seed + 101)
    values = np.concatenate([forward(chunk) for chunk in np.array_split(u, max(1, settings // 32))])
    cem = search.cross_entropy(
        forward, space, 1, settings, population=max(8, settings // 16), seed=args.seed + 202,
        start=u[int(np.nanargmin(values))],
    )  # fmt: skip
    sobol_best = float(np.nanmin(values))
    best = min(sobol_best, float(cem.best[0, -1]))
    print(f"best known: {best:.5g} (Sobol {sobol_best:.5g}, CEM {cem.best[0, -1]:.5g}; "
          f"{time.perf_counter() - begin:.0f} s)", flush=True)  # fmt: skip
    return {"best": best, "sobol": sobol_best, "cem": float(cem.best[0, -1]), "settings": 2 * settings,
            "best_u": (cem.best_u[0] if cem.best[0, -1] <= sobol_best else u[int(np.nanargmin(values))]).tolist()}  # fmt: skip


def earlier_best_known(
    path: str, regime: str, settings: int, objects: int, grasp: str, weights: dict
) -> dict:
    """The reference of ``regime`` in an earlier run's metrics.json; a ValueError unless it
    was run there with as many settings and training objects, the same grasp and weights."""
    with open(path, encoding="utf-8") as f:
        metrics = json.load(f)
    # Runs before --grasp gave every object the nominal grasp.
    earlier_grasp = metrics.get("grasp", "nominal")
    if earlier_grasp != grasp or metrics.get("weights") != weights:
        raise ValueError(
            f"{path} was run with --grasp {earlier_grasp} and weights {metrics.get('weights')}; "
            f"this run has --grasp {grasp} and weights {weights}: its best known does not apply"
        )
    earlier = metrics["regimes"].get(regime, {}).get("best_known")
    if earlier is None or earlier["settings"] != 2 * settings or metrics["objects"] != objects:
        found = None if earlier is None else (earlier["settings"] // 2, metrics["objects"])
        raise ValueError(
            f"{path} has no best known for regime {regime!r} from --reference {settings} on "
            f"{objects} objects (found: settings, objects = {found})"
        )
    print(f"best known: {earlier['best']:.5g}, from {path}", flush=True)
    return {**earlier, "from": path}


def gradient(args, objective, space, S, budget, ratio, forward):
    """Batched multi-start Adam or L-BFGS (``--optimizer``) from the start (plus noise per seed),
    within the budget."""
    from mjx_hand import search

    starts = search.perturbed_starts(space, S, seed=args.seed)  # the first at the start itself
    loss = _common.mjx_loss(objective)
    forward_seconds = None
    if ratio is None:
        # At the batch a step evaluates (K copies of the starts with perturbations): on a GPU
        # a batch K times larger takes less than K times as long.
        forward_seconds = forward_time(
            objective, space, np.repeat(starts, max(args.perturbations, 1), 0)
        )
        steps = budget  # an upper bound: the run stops when the measured cost reaches the budget
    else:
        # A step with K perturbations costs K plain ones; with softening every step is
        # also scored unsoftened: one forward evaluation more.
        ratio = ratio * max(args.perturbations, 1)
        steps = max(1, int(budget // ((ratio + (args.soften > 1)) * args.starts)))
    softening = None
    if args.soften > 1:
        softening = search.annealed_softening(args.soften)
    result = search.gradient_descent(
        loss, space, starts, steps, learning_rate=args.learning_rate, rollouts_per_step=ratio,
        directions=args.directions, forward=forward if args.directions or softening else None,
        forward_seconds=forward_seconds, budget=budget / args.starts, method=args.optimizer,
        softening=softening, perturbations=args.perturbations, sigma=args.sigma, seed=args.seed,
    )  # fmt: skip
    ratio = result.rollouts_per_evaluation
    print(f"gradient: {result.best.shape[1]} steps of {S} starts; a step costs {ratio:.2f} forward "
          f"evaluations per start (compile {result.extra['compile_seconds']:.0f} s)", flush=True)  # fmt: skip
    # Per seed: the best over its starts at each step, and the setting it came from.
    per_start = result.best.reshape(args.seeds, args.starts, -1)
    best = per_start.min(1)
    best_u = result.best_u.reshape(args.seeds, args.starts, -1)[
        np.arange(args.seeds), np.argmin(per_start[:, :, -1], axis=1)
    ]
    # The curve is the gradient's own scoring (MJX, float32, or with softening `forward`'s);
    # the sampling methods and the reference are scored by `forward` (C MuJoCo on a CPU).
    # Each seed's best, scored by `forward` too, shows how far the two differ on these settings.
    rescored = np.asarray(forward(best_u), np.float64)
    extra = dict(result.extra or {}, best_rescored_by_forward=rescored)
    print(f"gradient: each seed's best scored by the forward backend: median "
          f"{np.median(rescored):.5g} (its own scoring: {np.median(best[:, -1]):.5g})", flush=True)  # fmt: skip
    return result._replace(best=best, best_u=best_u, extra=extra), ratio


_FORWARD = {}


def forward_time(objective, space, starts) -> float:
    """Seconds of one forward pass of the objective on MJX at the gradient's batch (warm)."""
    import jax
    import jax.numpy as jnp

    mjx = objective.with_backend("mjx")
    durations, accels = space.decode(jnp.asarray(starts, jnp.float32))
    points = jnp.broadcast_to(jnp.asarray(objective.points), accels.shape)
    key = (durations.shape, accels.shape)
    if key not in _FORWARD:  # one compile for both regimes (same shapes)
        begin = time.perf_counter()
        program = jax.jit(lambda d, a: mjx.evaluate(d, a, points).cost.total)
        _FORWARD[key] = program.lower(durations, accels).compile()
        print(f"forward MJX program compiled in {time.perf_counter() - begin:.0f} s", flush=True)
    fn = _FORWARD[key]
    jax.block_until_ready(fn(durations, accels))
    begin = time.perf_counter()
    jax.block_until_ready(fn(durations, accels))
    seconds = time.perf_counter() - begin
    print(f"forward on MJX, batch {len(starts)} x {objective.num_variants} objects: {seconds:.2f} s",
          flush=True)  # fmt: skip
    return seconds


def summarize(result, best: float, objects: int) -> dict:
    """Best-so-far and regret at the end, FRE to within 1% of the best known, with intervals."""
    from mjx_hand.search import bootstrap_median

    def interval(values) -> dict:  # median and 95% bootstrap interval over seeds
        median, low, high = (float(x) for x in bootstrap_median(np.asarray(values)))
        return {"median": median, "ci95": [low, high]}

    fre = (np.arange(result.best.shape[1]) + 1) * result.rollouts_per_evaluation * objects
    final = result.best[:, -1]
    within = result.best <= best + 0.01 * abs(best)
    first = np.where(within.any(1), fre[np.argmax(within, axis=1)], np.inf)
    reached = np.isfinite(first)
    fre_median = float(np.median(first)) if reached.mean() > 0.5 else None
    out = {}
    rescored = (result.extra or {}).get("best_rescored_by_forward")
    if rescored is not None:  # the gradient's per-seed best as the sampling methods score it
        out["best_rescored_by_forward"] = interval(rescored)
        out["regret_rescored_by_forward"] = interval((np.asarray(rescored) - best) / abs(best))
    return out | {
        "fre": float(fre[-1]),
        "evaluations": int(result.best.shape[1]),
        "seconds_no_compile": float(result.seconds[-1]),
        "best": interval(final),
        "regret": interval((final - best) / abs(best)),
        "fre_to_1pct": {
            "median": fre_median,
            "reached_fraction": float(reached.mean()),
            "per_seed": [None if not np.isfinite(x) else float(x) for x in first],
        },  # fmt: skip
        "best_u_of_best_seed": np.asarray(result.best_u[int(np.argmin(final))]).tolist(),
        "extra": {k: np.asarray(v).tolist() for k, v in (result.extra or {}).items()},
    }


def line(method, m) -> str:
    b, r, f = m["best"], m["regret"], m["fre_to_1pct"]
    return (
        f"| {method} | {m['fre']:.0f} | {b['median']:.4g} [{b['ci95'][0]:.4g}, {b['ci95'][1]:.4g}] "
        f"| {100 * r['median']:.1f}% [{100 * r['ci95'][0]:.1f}, {100 * r['ci95'][1]:.1f}] "
        f"| {f['median'] if f['median'] is not None else '-'} ({f['reached_fraction']:.0%}) "
        f"| {m['seconds_no_compile']:.1f} |"
    )


def held_out_table(held, task, regimes, decode_jit) -> dict:
    """Success rate (with its 95% Wilson interval) and cost on the held-out objects: default,
    grid best, tuned timings."""
    from mjx_hand import search

    candidates = {"default": (task.durations[None], task.accels[None])}
    for regime, out in regimes.items():
        space = search.Space(task.points, task.durations, regime)
        for method in ("grid", "gradient", "cem"):
            if method in out:
                # The best seed's setting (the seed whose run ended lowest).
                best_u = np.asarray(out[method].get("best_u_of_best_seed") or [])
                if best_u.size:
                    candidates[f"{regime}_{method}"] = decode_jit(space, best_u[None])
    table = {}
    for name, (durations, accels) in candidates.items():
        evaluation = held(np.asarray(durations), np.asarray(accels))
        count = held.num_variants
        success = float(evaluation.success[0])
        kept = int(round(success * count))  # objects still held
        table[name] = {
            "success": success,
            "held": kept,
            "success_ci95": _common.success_interval(kept, count),
            "lifted": float(evaluation.lifted[0]),
            "cost": float(evaluation.cost.total[0]),
            "duration": float(np.sum(durations)),
        }
        low, high = table[name]["success_ci95"]
        print(f"held-out ({count} objects) {name}: success {success:.1%} [{low:.1%}, {high:.1%}], "
              f"lifted {table[name]['lifted']:.1%}, cost {table[name]['cost']:.4g}", flush=True)  # fmt: skip
    return table


def plot(folder, regime, results, best, objects):
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    from mjx_hand.search import bootstrap_median

    fig, axes = plt.subplots(1, 2, figsize=(11, 4.5), sharey=True)
    for name, result in results.items():
        fre = (np.arange(result.best.shape[1]) + 1) * result.rollouts_per_evaluation * objects
        regret = np.maximum((result.best - best) / abs(best), 1e-5)
        median, low, high = bootstrap_median(regret, resamples=500)
        for ax, x in ((axes[0], fre), (axes[1], result.seconds)):
            ax.plot(x, median, label=name)
            ax.fill_between(x, low, high, alpha=0.2)
    for ax in axes:
        ax.axhline(0.01, color="0.5", ls=":", lw=1)
        ax.set_yscale("log")
    axes[0].set_xlabel("forward-rollout equivalents")
    axes[1].set_xlabel("seconds (compile excluded)")
    axes[0].set_ylabel("regret of best so far (median, 95% CI)")
    axes[0].set_title(f"regime {regime}")
    axes[0].legend()
    fig.tight_layout()
    fig.savefig(os.path.join(folder, f"best_so_far_{regime}.png"), dpi=110)
    plt.close(fig)


if __name__ == "__main__":
    main()
