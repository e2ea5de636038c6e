"""evaluate on an accelerator: the Pallas kernel against a fill and the pure-JAX path, one run.

For each B (J = 12, n = 5, T = 1000, float32, one time grid for the batch):

- fill: one jitted ``jnp.full((3, B, T, J), v)`` (v traced), the same number
  of bytes as q, qd and qdd together: the write bandwidth the kernel is
  measured against;
- pure-JAX: ``lspb_jax.evaluate``'s select chain (the CPU path), jitted;
- kernel: ``lspb_jax.evaluate_kernel.evaluate_kernel`` for a few block sizes
  and warp counts; ``lspb_jax.evaluate`` (what users get: the kernel at its
  defaults on a CUDA GPU).

Times are the best of ``--repeats`` after one warm-up call; compile times
apart. The kernel's largest difference from the pure-JAX path is given in
units in the last place (ulp) and absolute. Also a device copy ``x * 1.0001``
over 2 GiB (read + write), as before.

    python -m benchmarks.gpu_evaluate [--sizes 16384,65536] [--smoke]
"""

# ruff: noqa: B023 (the timed closures run within their loop iteration)
from __future__ import annotations

import argparse
import datetime

import jax
import jax.numpy as jnp
from jax import lax

import lspb_jax
from benchmarks.bench_evaluate import make_plan
from benchmarks.timing import best_time, compiled
from lspb_jax.evaluate import select_chain as pure_jax_evaluate
from lspb_jax.evaluate_kernel import evaluate_kernel

# (samples per program, warps): the default first; on an H200 the smaller blocks were faster
# (BENCHMARKS.md section 9), so blocks below the default are tried too.
VARIANTS = ((128, 4), (64, 2), (64, 4), (128, 2), (256, 4), (256, 8))


def max_ulp(a: jax.Array, b: jax.Array) -> int:
    """Largest distance in units in the last place between same-shaped float32 arrays."""
    ia = lax.bitcast_convert_type(a, jnp.int32)
    ib = lax.bitcast_convert_type(b, jnp.int32)
    # Map the sign-magnitude bit patterns onto a monotone integer line (so -0 == +0).
    ia = jnp.where(ia < 0, jnp.int32(-(2**31)) - ia, ia)
    ib = jnp.where(ib < 0, jnp.int32(-(2**31)) - ib, ib)
    return int(jnp.max(jnp.abs(ia - ib)))


def main(argv=None):
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("--sizes", default="16384,65536")
    parser.add_argument("--samples", type=int, default=1000)
    parser.add_argument("--repeats", type=int, default=10)
    parser.add_argument(
        "--smoke", action="store_true", help="tiny sizes (runs on CPU too, interpreted)"
    )
    args = parser.parse_args(argv)
    copy_size = 2**29  # float32: 2 GiB
    variants = VARIANTS
    if args.smoke:
        args.sizes, args.samples, copy_size, args.repeats = "2", 100, 2**20, 1
        variants = VARIANTS[:1]
    interpret = jax.default_backend() == "cpu"
    device = jax.devices()[0]
    print(
        f"# {device.device_kind} ({device.platform}), jax {jax.__version__}; "
        f"{datetime.datetime.now().isoformat(timespec='seconds')}; J=12, n=5, T={args.samples}, "
        f"float32, one shared grid; best of {args.repeats} after one warm-up call"
        + ("; kernel INTERPRETED (no GPU)" if interpret else "")
    )
    x = jnp.ones((copy_size,), jnp.float32)
    copy = jax.jit(lambda x: x * 1.0001)
    copy_bw = 2 * x.nbytes / best_time(lambda: copy(x), args.repeats)
    print(
        f"# device copy x*1.0001 over {copy_size * 4 / 2**30:.3g} GiB: {copy_bw / 1e9:.0f} GB/s (read + write)"
    )
    print(
        "| B | path | compile [s] | run [ms] | G joint-samples/s | write GB/s | fraction of fill | "
        "speed-up over pure-JAX | max ulp vs pure-JAX (q, qd, qdd) | max abs diff |"
    )
    print("|---|---|---|---|---|---|---|---|---|---|")
    T, n, J = args.samples, 5, 12
    for B in (int(s) for s in args.sizes.split(",")):
        planned = jax.device_put(lspb_jax.plan(*make_plan(B, n, J)))
        t = jnp.linspace(0.0, 6.0, T, dtype=jnp.float32)
        written = 3 * B * T * J * 4
        value = jnp.float32(1.0)
        fill, _, fill_compile = compiled(lambda v: jnp.full((3, B, T, J), v), value)
        fill_s = best_time(lambda: fill(value), args.repeats)

        def row(name, compile_s, run_s, ulp="-", diff="-", reference_s=None):
            speed = "-" if reference_s is None else f"{reference_s / run_s:.2f}x"
            print(
                f"| {B} | {name} | {compile_s:.2f} | {run_s * 1e3:.3f} | {B * T * J / run_s / 1e9:.2f} | "
                f"{written / run_s / 1e9:.0f} | "
                f"{fill_s / run_s:.2f} | {speed} | {ulp} | {diff} |",
                flush=True,
            )

        row("fill jnp.full((3, B, T, J))", fill_compile, fill_s)
        pure, lower_s, compile_s = compiled(pure_jax_evaluate, planned, t[None])
        pure_s = best_time(lambda: pure(planned, t[None]), args.repeats)
        reference = pure(planned, t[None])
        row("pure-JAX select chain", lower_s + compile_s, pure_s, reference_s=pure_s)

        def compare(out):
            ulps = ", ".join(str(max_ulp(a, b)) for a, b in zip(out, reference, strict=True))
            diff = max(float(jnp.max(jnp.abs(a - b))) for a, b in zip(out, reference, strict=True))
            return ulps, f"{diff:.1e}"

        for block, warps in variants:
            kernel, lower_s, compile_s = compiled(
                lambda p, t, block=block, warps=warps: evaluate_kernel(
                    p, t, block_samples=block, num_warps=warps, interpret=interpret
                ),
                planned,
                t,
            )
            run_s = best_time(lambda: kernel(planned, t), args.repeats)
            row(
                f"Pallas kernel, {block} samples x {warps} warps",
                lower_s + compile_s,
                run_s,
                *compare(kernel(planned, t)),
                reference_s=pure_s,
            )
        public, lower_s, compile_s = compiled(lspb_jax.evaluate, planned, t)
        run_s = best_time(lambda: public(planned, t), args.repeats)
        row(
            "lspb_jax.evaluate (as dispatched)",
            lower_s + compile_s,
            run_s,
            *compare(public(planned, t)),
            reference_s=pure_s,
        )


if __name__ == "__main__":
    main()
