"""lspb_runtime: run a saved LSPB plan in a robot's control loop, without JAX.

Plain Python (the standard library only; NumPy only to read ``.npz`` files).
A plan saved by ``lspb_jax.save_plan`` is a segment table; the generator
reproduces ``lspb_jax.realtime_step`` / ``lspb_jax.evaluate`` to float
rounding::

    import lspb_runtime
    table = lspb_runtime.load("plan.json")          # or .npz
    generator = lspb_runtime.Generator(table)        # batch_index=(i,) for a batch
    q, qd, qdd = generator.step(0.001)               # lists of J floats

This module must not import JAX: it is meant for controllers that do not
carry it.
"""

from lspb_runtime.generator import FORMAT, VERSION, Generator, load

__all__ = ["FORMAT", "VERSION", "Generator", "load"]
