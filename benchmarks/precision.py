"""Float32 error of plan + evaluate over a 10 s trajectory, against float64.

Random 12-joint plans through 11 via points (10 segments of 1 s, |q| <= 1.5
rad), sampled at 1 kHz; the same inputs planned and evaluated in float64
(JAX with x64) are the reference.

    python -m benchmarks.precision [--smoke]
"""

from __future__ import annotations

import argparse

import jax
import numpy as np

import lspb_jax
from benchmarks import reference


def main(argv=None):
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("--smoke", action="store_true", help="4 plans instead of 64 (CI)")
    args = parser.parse_args(argv)
    rng = np.random.default_rng(0)
    batch, n, joints = (4 if args.smoke else 64), 11, 12
    points = rng.uniform(-1.5, 1.5, (batch, n, joints))
    durations = np.ones((batch, n - 1))
    accels = reference.feasible_accels(points, durations, rng.uniform(1.2, 3.0, (batch, n, joints)))
    t = np.arange(0, 10001) * 1e-3
    p32 = lspb_jax.plan(
        points.astype(np.float32), durations.astype(np.float32), accels.astype(np.float32)
    )
    s32 = lspb_jax.evaluate(p32, t.astype(np.float32))
    s32 = [np.asarray(x, np.float64) for x in s32]
    jax.config.update("jax_enable_x64", True)
    s64 = lspb_jax.evaluate(lspb_jax.plan(points, durations, accels), t)
    vmax = float(np.max(np.abs(s64.qd)))
    print(
        f"# float32 vs float64, {batch} plans x {joints} joints, 10 s at 1 kHz, |q| <= 1.5 rad, "
        f"max |qd| {vmax:.2f} rad/s"
    )
    for name, a, b in zip(("q [rad]", "qd [rad/s]"), s32, s64, strict=False):
        err = np.abs(a - np.asarray(b))
        print(f"{name}: max error {err.max():.2e}, median {np.median(err):.2e}")
    ends = np.abs(s32[0][..., -1, :] - points[..., -1, :].astype(np.float32))
    print(f"end point error (float32 vs its own float32 input): {ends.max():.1e}")


if __name__ == "__main__":
    main()
