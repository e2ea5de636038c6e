"""What the experiment scripts share: arguments, results folders, the environment, files.

Every script writes to ``<out>/<name>/`` (``name`` defaults to a timestamp):
``config.json`` (its arguments), ``metrics.json``, ``env.json`` (package
versions, device), arrays (npz/CSV) and plots (PNG). An existing folder is
refused, so nothing is overwritten; files are written atomically.
"""

from __future__ import annotations

import argparse
import datetime
import functools
import importlib.metadata
import json
import os
import platform
import sys
import time
import warnings

import numpy as np

ROOT = os.path.join(os.path.dirname(os.path.abspath(__file__)), "..")
sys.path.insert(0, ROOT)
# A persistent compilation cache: repeated runs skip MJX compiles. JAX's own
# JAX_COMPILATION_CACHE_DIR wins where it is set (the test session sets one).
JAX_CACHE = os.environ.get("JAX_COMPILATION_CACHE_DIR") or os.path.join(ROOT, ".jax_cache")

from lspb_jax.io import atomic_write  # noqa: E402


def parser(doc: str, experiment: str) -> argparse.ArgumentParser:
    """The arguments every experiment takes."""
    p = argparse.ArgumentParser(
        description=doc, formatter_class=argparse.RawDescriptionHelpFormatter
    )
    p.add_argument(
        "--quick", action="store_true", help="small sizes: a few minutes on a 2-core CPU"
    )
    p.add_argument("--model", default=None, help="MJCF hand (default: the embedded hand)")
    p.add_argument("--out", default=os.path.join("results", experiment), help="results root")
    p.add_argument("--name", default=None, help="results subfolder (default: a timestamp)")
    p.add_argument("--seed", type=int, default=0)
    p.add_argument(
        "--lift-height",
        type=float,
        default=None,
        help="palm lift [m] (default 0.06 with a mocap palm)",
    )
    p.add_argument(
        "--durations",
        type=float,
        nargs="+",
        default=None,
        help="the task's segment durations [s] (default: mjx_hand.default_task's)",
    )
    p.add_argument("--hold", type=float, default=None, help="simulated hold after the lift [s]")
    p.add_argument(
        "--backend",
        choices=("auto", "mjx", "mujoco"),
        default="auto",
        help="forward rollouts (sweeps, sampling baselines) on MJX or C MuJoCo threads; "
        "auto: MJX with a GPU, else C MuJoCo. Gradients always use MJX",
    )
    p.add_argument("--jax-cache", default=JAX_CACHE, help="compilation cache ('' for none)")
    return p


def results_folder(out: str, name: str | None = None) -> str:
    """Create and return ``out/<name>`` (default name: a timestamp).

    Raises:
      FileExistsError: the folder exists (nothing in it is touched).
    """
    name = name or datetime.datetime.now().strftime("%Y%m%d-%H%M%S")
    folder = os.path.join(out, name)
    os.makedirs(out, exist_ok=True)
    try:
        os.mkdir(folder)  # atomic: two runs cannot claim the same folder
    except FileExistsError:
        raise FileExistsError(
            f"results folder {folder} exists; pass another --name or --out"
        ) from None
    return folder


def check_gradient_options(parser, args) -> None:
    """Refuse bad ``--perturbations``/``--sigma`` (and L-BFGS with perturbations) before
    anything runs, as argparse refuses a bad flag."""
    from mjx_hand.tune import check_perturbations

    try:
        K, _ = check_perturbations(args.perturbations, args.sigma)
    except ValueError as err:
        parser.error(f"{err} (--perturbations, --sigma)")
    if K and getattr(args, "optimizer", "adam") != "adam":
        parser.error("--perturbations needs --optimizer adam (L-BFGS's line search is unsmoothed)")


def start(args) -> str:
    """Set up JAX and warnings, and create the results folder (refusing an existing one)."""
    warnings.simplefilter("ignore")
    # mjx_hand first: its CPU XLA setting (mjx_hand/_xla.py) holds only if set before JAX
    # starts a backend, which environment() below does; without it MJX can deadlock.
    import jax

    import mjx_hand  # noqa: F401

    if args.jax_cache:
        jax.config.update("jax_compilation_cache_dir", args.jax_cache)
    try:
        folder = results_folder(args.out, args.name)
    except FileExistsError as err:
        raise SystemExit(f"error: {err}") from None
    write_json(os.path.join(folder, "config.json"), vars(args))
    env = environment()
    if hasattr(args, "backend"):
        from mjx_hand.backend import resolve_backend
        from mjx_hand.cpu_rollout import threads

        # A --model hand MJX cannot simulate runs on C MuJoCo whatever the device.
        hand = load_hand(args.model) if getattr(args, "model", None) else None
        env["forward_backend"] = resolve_backend(args.backend, hand)
        where = (
            f"C MuJoCo, {threads()} threads"
            if env["forward_backend"] == "mujoco"
            else f"MJX on {jax.devices()[0].device_kind}"
        )
        print(f"forward rollouts: {env['forward_backend']} ({where}; --backend {args.backend})")
    write_json(os.path.join(folder, "env.json"), env)
    return folder


PACKAGES = ("jax", "jaxlib", "mujoco", "mujoco-mjx", "numpy", "optax", "scipy", "lspb-jax")


def environment(packages: tuple[str, ...] = PACKAGES) -> dict:
    """Python, platform, JAX devices and the versions of ``packages`` (None: not installed)."""
    import jax

    versions = {}
    for package in packages:
        try:
            versions[package] = importlib.metadata.version(package)
        except importlib.metadata.PackageNotFoundError:
            versions[package] = None
    return {
        "python": sys.version.split()[0],
        "platform": platform.platform(),
        "cpu_count": os.cpu_count(),
        "devices": [f"{d.platform}:{d.device_kind}" for d in jax.devices()],
        "packages": versions,
        "date": datetime.datetime.now().isoformat(timespec="seconds"),
    }


def write_json(path: str, data) -> None:
    atomic_write(path, lambda f: json.dump(_plain(data), f, indent=2), binary=False)


def save_arrays(path: str, **arrays) -> None:
    atomic_write(path, lambda f: np.savez(f, **{k: np.asarray(v) for k, v in arrays.items()}), True)


def _plain(x):
    if isinstance(x, dict):
        return {str(k): _plain(v) for k, v in x.items()}
    if isinstance(x, (list, tuple)):
        return [_plain(v) for v in x]
    if isinstance(x, np.ndarray):
        return _plain(x.tolist())
    if isinstance(x, (np.floating, float)):
        return float(x) if np.isfinite(x) else str(float(x))
    if isinstance(x, (np.integer,)):
        return int(x)
    if isinstance(x, np.bool_):
        return bool(x)
    return x


def setup(args, *, differentiable: bool = True):
    """The hand, its default task and the objective (lift when the palm is a mocap body).

    Cached per process and arguments: scripts run one after another in one process
    (the tests, a notebook) share the objects, and so the programs compiled for them.
    """
    return _setup(
        args.model,
        args.lift_height,
        tuple(args.durations) if getattr(args, "durations", None) else None,
        getattr(args, "hold", None),
        getattr(args, "backend", "auto"),
        differentiable,
    )


@functools.lru_cache(maxsize=4)
def _setup(model, lift, durations, hold, backend, differentiable):
    from mjx_hand.objective import Objective

    hand, task = _hand_and_task(model, durations)
    if lift is None:
        lift = 0.06 if hand.palm_mocap_id is not None else 0.0
    options = {} if hold is None else {"hold": hold}
    objective = Objective.create(
        hand, task, lift_height=lift, differentiable=differentiable, backend=backend, **options
    )
    return hand, task, objective


@functools.lru_cache(maxsize=4)
def load_hand(model: str | None):
    """The hand of ``--model``: as given where it has a free object, else a bare hand (as
    its authors ship it) placed in :func:`mjx_hand.scene`'s default scene: a table, a
    sphere and a mocap mount."""
    import mjx_hand

    hand = mjx_hand.Hand.load(model)
    if model is None or hand.object_body_id is not None:
        return hand
    print(f"{model} has no free object: it goes into mjx_hand.scene's default scene "
          "(a table, a sphere, a mocap mount)", flush=True)  # fmt: skip
    return mjx_hand.Hand.load(mjx_hand.scene(model))


@functools.lru_cache(maxsize=4)
def _hand_and_task(model, durations):
    import mjx_hand

    hand = load_hand(model)
    task = mjx_hand.default_task(hand, **({} if durations is None else {"durations": durations}))
    return hand, task


PICK_WEIGHTS = {"reach": 1e4, "contact": 0.1}
"""The pick task's cost weights over the defaults (the rest as mjx_hand.DEFAULT_WEIGHTS):
the reach term on, and the contact term at a tenth, since with each object's own grasp its
force-band penalty varied most between timings and did not predict holding
(BENCHMARKS.md section 15)."""


GRASPS = ("perceived", "where-it-lies", "nominal")


def success_interval(held: int, count: int, level: float = 0.95) -> list:
    """The Wilson score interval of a success rate of ``held`` of ``count`` objects: a
    held-out figure is a binomial sample (at 94% of 256 objects, about +-3 points)."""
    from scipy.stats import binomtest

    ci = binomtest(held, count).proportion_ci(confidence_level=level, method="wilson")
    return [float(ci.low), float(ci.high)]


def add_grasp_argument(p) -> None:
    """``--grasp``: how the pick task's grasp meets each randomized object; ``--size-error``
    and ``--place-error``: how well it is measured."""
    p.add_argument("--grasp", choices=GRASPS, default="perceived",
                   help="perceived (default): each object's grasp planned for its size, the palm "
                        "over it (mjx_hand.object_grasps); where-it-lies: for its size and place, "
                        "from the palm's place; nominal: the one grasp of the nominal object")  # fmt: skip
    p.add_argument("--size-error", type=float, default=0.0,
                   help="perceived and where-it-lies grasps: each object's size measured with this "
                        "relative standard deviation (mjx_hand.perceive; default 0, exact)")  # fmt: skip
    p.add_argument(
        "--place-error",
        type=float,
        default=0.0,
        help="perceived and where-it-lies grasps: each object's place measured with this "
        "standard deviation per horizontal axis [m] (mjx_hand.perceive; default 0, exact)",
    )


def grasp_label(args) -> str:
    """The grasp as results record it: ``args.grasp``, with the measurement errors if any."""
    size, place = getattr(args, "size_error", 0.0), getattr(args, "place_error", 0.0)
    if not (size or place):
        return args.grasp
    return f"{args.grasp} (size error {size:g}, place error {place:g} m)"


def pick_setup(args, objects: int, held_out: int):
    """The hand, its pick task (:func:`mjx_hand.pick_task`), the objective on ``objects``
    training objects (smooth cost, ``PICK_WEIGHTS``) and the same objective on ``held_out``
    held-out objects, each object with its own grasp as ``args.grasp`` says, planned from
    its size and place as measured with ``args.size_error`` and ``args.place_error``."""
    import mjx_hand

    hand = load_hand(args.model)
    options = {} if not args.lift_height else {"lift_height": args.lift_height}
    task = mjx_hand.pick_task(hand, **options)
    training = mjx_hand.sample_objects(objects, seed=args.seed)
    held = mjx_hand.held_out_objects(held_out, seed=args.seed)
    grasp = getattr(args, "grasp", "perceived")
    errors = {"size_error": getattr(args, "size_error", 0.0),
              "place_error": getattr(args, "place_error", 0.0)}  # fmt: skip
    if grasp == "nominal" and any(errors.values()):
        raise ValueError(
            f"--size-error and --place-error are {errors['size_error']} and "
            f"{errors['place_error']}: they measure the objects a grasp is planned for, and "
            "--grasp nominal plans for none (use perceived or where-it-lies)"
        )

    def grasps(objects, stream):
        perceived = None  # measured exactly
        if any(errors.values()):  # training (stream 0) and held-out objects measured apart
            perceived = mjx_hand.perceive(objects, **errors, seed=2 * args.seed + stream)
        return mjx_hand.object_grasps(
            hand, objects, perceived=perceived, centre=grasp == "perceived", **options
        )

    on = {"objects": training} if grasp == "nominal" else {"grasps": grasps(training, 0)}
    objective = mjx_hand.Objective.create(
        hand, task, planned_lift=True, **on,
        smooth=True, weights=PICK_WEIGHTS,
        backend=args.backend,
        max_duration=1.5 * float(np.sum(task.durations)),
        **({} if args.hold is None else {"hold": args.hold}),
    )  # fmt: skip
    if grasp == "nominal":
        held_objective = objective.with_objects(held)
    else:
        held_objective = objective.with_grasps(grasps(held, 1))
    return hand, task, objective, held_objective


def mjx_loss(objective):
    """``(durations, accels[, softening]) -> (B,)`` total costs through MJX
    (``Objective.evaluate`` at the objective's via points, every contact ``softening``
    times softer), for :func:`mjx_hand.search.gradient_descent`."""
    import jax.numpy as jnp

    def loss(durations, accels, softening=1.0):
        points = jnp.broadcast_to(jnp.asarray(objective.points), accels.shape)
        return objective.evaluate(durations, accels, points, softening).cost.total

    return loss


class UnitForward:
    """``(N, D)`` unit coordinates of a :class:`mjx_hand.search.Space` -> ``(N,)`` total
    costs of ``objective``'s forward calls. Batches are padded to a power of two (at least
    8), so its plan and score programs compile for few shapes."""

    def __init__(self, objective, space):
        import jax

        self.objective, self.space = objective, space
        self._decode = jax.jit(space.decode)

    DECODE_CHUNK = 8

    def decode(self, u):
        """(N, D) -> (durations, accels) as NumPy arrays, decoded in padded chunks of
        ``DECODE_CHUNK`` rows: one program shape, so a row decodes to the same bits in any
        batch (XLA's CPU code rounds differently for different batch sizes, by up to 8e-6
        here, and the pick task's cost can jump on such a change)."""
        import jax
        import jax.numpy as jnp

        u = np.asarray(u, np.float32)
        count, chunk = len(u), self.DECODE_CHUNK
        padded = np.concatenate([u, np.repeat(u[:1], -count % chunk, 0)])
        parts = [
            jax.device_get(self._decode(jnp.asarray(padded[i : i + chunk])))
            for i in range(0, len(padded), chunk)
        ]
        return tuple(np.concatenate(x)[:count] for x in zip(*parts, strict=True))

    def settings(self, durations, accels):
        """The :class:`mjx_hand.Evaluation` of plan settings (N, n-1), (N, n, J), padded."""
        import jax

        count = len(durations)
        size = max(8, 1 << int(np.ceil(np.log2(max(count, 1)))))
        padded = [
            np.concatenate([x, np.repeat(x[:1], size - count, 0)]) for x in (durations, accels)
        ]
        evaluation = self.objective(*padded)
        return jax.tree.map(lambda x: np.asarray(x)[:count], evaluation)

    def __call__(self, u):
        return np.asarray(self.settings(*self.decode(u)).cost.total, float)


def acceleration_axes(task, low: float, high: float):
    """Two factors on the blend accelerations: the start blend, and every later blend."""
    from mjx_hand.sweep import Axis

    n = task.points.shape[0]
    return (
        Axis("start_blend", low, high, points=(0,)),
        Axis("later_blends", low, high, points=tuple(range(1, n))),
    )


class Clock:
    """Wall time since creation [s]."""

    def __init__(self):
        self.started = time.perf_counter()

    def __call__(self) -> float:
        return time.perf_counter() - self.started


def plot_profiles(path: str, plans: dict, title: str) -> None:
    """q, qd, qdd of one plan per label (a Plan without batch dimensions each), sampled in
    NumPy (``lspb_jax.evaluate_numpy``: nothing to compile for a plot)."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    import lspb_jax

    fig, axes = plt.subplots(3, len(plans), sharex=True, squeeze=False, figsize=(5 * len(plans), 7))
    for c, (label, plan) in enumerate(plans.items()):
        t = np.linspace(0, float(plan.duration) + 0.05, 300, dtype=np.float32)
        host = lspb_jax.Plan(*(np.asarray(x) for x in plan))
        sample = lspb_jax.evaluate_numpy(host, t.astype(host.points.dtype))
        for r, (values, unit) in enumerate(
            zip(sample, ("q [rad]", "qd [rad/s]", "qdd [rad/s$^2$]"), strict=True)
        ):
            axes[r, c].plot(t, values, lw=1)
            axes[r, c].set_ylabel(unit)
        axes[0, c].set_title(label)
        axes[-1, c].set_xlabel("t [s]")
    fig.suptitle(title)
    fig.tight_layout()
    fig.savefig(path, dpi=100)
    plt.close(fig)
