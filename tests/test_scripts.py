"""The experiment and benchmark scripts run as they are (smoke sizes)."""

import os
import subprocess
import sys

ROOT = os.path.join(os.path.dirname(__file__), "..")


def run(*args):
    result = subprocess.run(
        [sys.executable, *args], cwd=ROOT, capture_output=True, text=True, timeout=300, check=False
    )
    assert result.returncode == 0, result.stderr
    return result.stdout


def test_plot_profile(tmp_path):
    out = tmp_path / "profile.png"
    run("experiments/plot_profile.py", "--out", str(out))
    with open(out, "rb") as f:
        assert f.read(8) == b"\x89PNG\r\n\x1a\n"
    assert out.stat().st_size > 20_000  # three panels, not an empty canvas


def test_benchmarks_smoke():
    table = run("-m", "benchmarks.bench_evaluate", "--smoke")
    assert "| lspb_jax.evaluate" in table and "vectorized NumPy" in table
    assert "max |JAX - NumPy| over q, qd" in table
    agreement = float(table.rsplit(":", 1)[1])
    assert agreement < 1e-5
    assert "| jitted realtime_step" in run("-m", "benchmarks.bench_realtime", "--smoke")
