"""The independent float64 NumPy reference; it lives in ``benchmarks/reference.py``, which the benchmarks use too."""

from benchmarks.reference import *  # noqa: F403
