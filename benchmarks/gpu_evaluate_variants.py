"""Formulations of evaluate on an accelerator, against the card's copy bandwidth, one run.

Measures the device copy bandwidth (``x * 1.0001`` over 2 GiB, read + write,
as in gpu_evaluate.py), then for each variant and each B (J = 12, n = 5,
T = 1000, float32) the best-of-10 run time, the write bandwidth of the three
outputs (3 B T J 4 bytes), its fraction of the copy bandwidth, the max
|difference| against the library's evaluate, and the shape of the compiled
program: how many kernels (fusions and other non-trivial ops) the entry
computation launches, and how many of them write the (B, T, J) outputs.

Variants (all take the same ``Plan`` and a ``(T,)`` grid):

* ``library``: ``lspb_jax.evaluate`` as shipped (a select chain per output).
* ``index_where``: the active row index computed once as an int32, then the
  coefficients picked by a select chain on that integer.
* ``index_gather``: the same index, the coefficients gathered with
  ``take_along_axis`` from ``(S + 2, J)`` tables (fewest loads per sample, if
  the backend fuses the gathers).
* ``reduce``: one variadic add-reduce over the ``S + 2`` rows (before the
  start, each segment, after the end) writing q, qd and qdd together: exactly
  one row is active at each time, the others contribute exact zeros, so it is
  a single multi-output kernel by construction.
* ``reduce_barrier``: ``reduce`` with the ``(S + 2, J)`` tables put behind an
  optimization barrier (materialized once instead of rebuilt per sample).
* ``stacked``: diagnostic, not API-compatible: the library's arithmetic with
  q, qd, qdd stacked into one ``(3, B, T, J)`` output (one kernel).

    python -m benchmarks.gpu_evaluate_variants [--sizes 16384,65536] [--variants a,b]
    python -m benchmarks.gpu_evaluate_variants --sizes 64   # quick check on CPU
"""

from __future__ import annotations

import argparse
import re

import jax
import jax.numpy as jnp

import lspb_jax
from benchmarks import bench_evaluate
from benchmarks.timing import best_time, timed
from lspb_jax.sample import Sample


def best_of(fn, *args, repeats=10):
    return best_time(lambda: fn(*args), repeats)


def _grid(plan, t):
    """(T,) -> (1, ..., 1, T, 1), broadcasting against (..., 1, J)."""
    return t.reshape((1,) * len(plan.batch_shape) + t.shape)[..., :, None]


def _row(x, s):
    return x[..., s : s + 1, :]


def _index(plan, t):
    """int32 (..., T, J): 0 before the start, s + 1 on segment s, S + 1 from the end."""
    S = plan.num_segments
    shape = jnp.broadcast_shapes(t.shape, plan.points[..., :1, :].shape)
    k = jnp.zeros(shape, jnp.int32)
    for s in range(S):
        k = jnp.where(t >= _row(plan.segment_start_times, s), s + 1, k)
    return jnp.where(t >= plan.duration[..., None, None], S + 1, k)


def _tables(plan):
    """(..., S + 2, J) tables; row r is active on [starts_r, ends_r).

    Row 0 holds the first point (before any segment starts), rows 1..S are the
    segments, row S + 1 the last point from ``duration`` on. ``ends_r`` is the
    minimum of ``duration`` and every later start, so the active row is the
    last one whose start is <= t (zero-length segments are never active) and
    exactly one row is active at every time.
    """
    first, last = plan.points[..., :1, :], plan.points[..., -1:, :]
    zero = jnp.zeros_like(first)
    duration = jnp.broadcast_to(plan.duration[..., None, None], first.shape).astype(first.dtype)

    def cat(*parts):
        return jnp.concatenate(parts, axis=-2)

    starts = plan.segment_start_times
    later = jax.lax.cummin(cat(starts, duration), axis=starts.ndim - 2, reverse=True)
    return (
        cat(jnp.full_like(first, -jnp.inf), starts, duration),
        cat(jnp.minimum(later, duration), jnp.full_like(first, jnp.inf)),
        cat(zero, plan.anchor_times, zero),
        cat(first, plan.anchor_positions, last),
        cat(zero, plan.anchor_velocities, zero),
        cat(zero, plan.segment_accels, zero),
    )


def _quadratic(t, anchor, position, velocity, accel):
    u = t - anchor
    return Sample(position + u * (velocity + 0.5 * accel * u), velocity + accel * u, accel)


@jax.jit
def index_where(plan, t):
    t = _grid(plan, t)
    k = _index(plan, t)
    S = plan.num_segments
    zero = jnp.zeros((), plan.points.dtype)

    def pick(x, before, after):
        out = jnp.broadcast_to(before, k.shape)
        for s in range(S):
            out = jnp.where(k == s + 1, _row(x, s), out)
        return jnp.where(k == S + 1, after, out)

    return _quadratic(
        t,
        pick(plan.anchor_times, zero, zero),
        pick(plan.anchor_positions, plan.points[..., :1, :], plan.points[..., -1:, :]),
        pick(plan.anchor_velocities, zero, zero),
        pick(plan.segment_accels, zero, zero),
    )


@jax.jit
def index_gather(plan, t):
    t = _grid(plan, t)
    k = _index(plan, t)
    _, _, *coefficients = _tables(plan)

    def gather(x):
        x = jnp.broadcast_to(x, k.shape[:-2] + x.shape[-2:])
        return jnp.take_along_axis(x, k, axis=-2, mode="clip")

    return _quadratic(t, *(gather(x) for x in coefficients))


def _make_reduce(barrier):
    def reduce(plan, t):
        t = _grid(plan, t)[..., None]  # (..., T, 1, 1)
        tables = _tables(plan)
        if barrier:
            tables = jax.lax.optimization_barrier(tables)
        starts, ends, *coefficients = (x[..., None, :, :] for x in tables)  # (..., 1, S+2, J)
        active = (t >= starts) & (t < ends)
        rows = _quadratic(t, *coefficients)
        shape = jnp.broadcast_shapes(active.shape, rows.q.shape)
        zero = jnp.zeros((), rows.q.dtype)
        operands = tuple(jnp.broadcast_to(jnp.where(active, x, zero), shape) for x in rows)

        def add(x, y):
            return tuple(a + b for a, b in zip(x, y, strict=True))

        return Sample(*jax.lax.reduce(operands, (zero,) * 3, add, (len(shape) - 2,)))

    return jax.jit(reduce)


@jax.jit
def stacked(plan, t):
    return jnp.stack(lspb_jax.evaluate(plan, t), axis=0)


VARIANTS = {
    "library": jax.jit(lspb_jax.evaluate),
    "index_where": index_where,
    "index_gather": index_gather,
    "reduce": _make_reduce(False),
    "reduce_barrier": _make_reduce(True),
    "stacked": stacked,
}

_TRIVIAL = {"parameter", "tuple", "get-tuple-element", "bitcast", "constant", "copy-start"}


def kernels(compiled, out_shape):
    """(kernels launched by the entry computation, kernels writing an output-shaped array)."""
    text = compiled.as_text()
    entry = text[text.index("\nENTRY") :].split("\n}\n")[0]
    dims = ",".join(str(d) for d in out_shape)
    launched = writers = 0
    for line in entry.splitlines()[1:]:
        match = re.match(r"\s*(ROOT\s+)?%\S+\s*=\s*(.*?)\s+([\w-]+)\(", line)
        if not match or match.group(3) in _TRIVIAL:
            continue
        launched += 1
        writers += f"[{dims}]" in match.group(2) or f"[3,{dims}]" in match.group(2)
    return launched, writers


def main(argv=None):
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("--sizes", default="16384,65536")
    parser.add_argument("--samples", type=int, default=1000)
    parser.add_argument(
        "--variants", default=",".join(VARIANTS), help="library always runs (first)"
    )
    parser.add_argument("--repeats", type=int, default=10)
    parser.add_argument(
        "--copy-gib", type=float, default=None, help="copy size [GiB] (2 on GPU, 0.25 on CPU)"
    )
    parser.add_argument("--smoke", action="store_true", help="tiny sizes (runs on CPU too)")
    args = parser.parse_args(argv)
    if args.smoke:
        args.sizes, args.samples, args.repeats, args.copy_gib = "2", 100, 1, 1 / 64
    device = jax.devices()[0]
    copy_gib = args.copy_gib or (0.25 if device.platform == "cpu" else 2.0)
    print(f"# {device.device_kind} ({device.platform}), jax {jax.__version__}")
    x = jnp.ones((int(copy_gib * 2**28),), jnp.float32)
    copy_s = best_of(jax.jit(lambda x: x * 1.0001), x, repeats=args.repeats)
    copy_bw = 2 * x.nbytes / copy_s
    del x
    print(f"# device copy x*1.0001 over {copy_gib:g} GiB: {copy_bw / 1e9:.0f} GB/s (read + write)")
    T, n, J = args.samples, 5, 12
    print(
        f"# J={J} n={n} T={T} float32, best of {args.repeats}; kernels: launched / writing outputs"
    )
    print(
        "| variant | B | compile [s] | run [ms] | write GB/s | fraction of copy bandwidth "
        "| kernels | max abs diff vs library |"
    )
    print("|---|---|---|---|---|---|---|---|")
    # The library runs first: the others are compared with its output.
    names = ["library"] + [name for name in args.variants.split(",") if name != "library"]
    for B in (int(s) for s in args.sizes.split(",")):
        planned = jax.device_put(lspb_jax.plan(*bench_evaluate.make_plan(B, n, J)))
        t = jnp.linspace(0.0, 6.0, T, dtype=jnp.float32)
        written = 3 * B * T * J * 4
        reference = None
        for name in names:
            try:
                compiled, compile_s = timed(
                    lambda f=VARIANTS[name], p=planned, t=t: f.lower(p, t).compile()
                )
                run_s = best_of(compiled, planned, t, repeats=args.repeats)
                launched, writers = kernels(compiled, (B, T, J))
                out = compiled(planned, t)
                if reference is None:
                    reference = out
                diff = max(
                    float(jnp.max(jnp.abs(a - b))) for a, b in zip(out, reference, strict=True)
                )
                del out
            except Exception as error:  # noqa: BLE001 (report and go on to the next variant)
                print(f"| {name} | {B} | failed: {type(error).__name__}: {str(error)[:120]} |")
                continue
            print(
                f"| {name} | {B} | {compile_s:.2f} | {run_s * 1e3:.3f} | {written / run_s / 1e9:.0f} "
                f"| {written / run_s / copy_bw:.2f} | {launched} / {writers} | {diff:.1e} |",
                flush=True,
            )
        del reference


if __name__ == "__main__":
    main()
