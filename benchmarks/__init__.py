"""Benchmarks of lspb_jax and mjx_hand (a package: run as ``python -m benchmarks.NAME``)."""
