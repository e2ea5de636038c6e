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


def test_alternating_timing_takes_turns():
    """bench_backends' ratios come from rounds of one call of each: the calls must alternate,
    and each round's time must be its own call's (a slow call shows in its own slot only)."""
    import time

    from benchmarks.timing import alternating

    order = []

    def first():
        order.append("first")

    def second():
        order.append("second")
        if len(order) == 4:  # the second round's second call
            time.sleep(0.05)

    times_first, times_second = alternating(first, second, 3)
    assert order == ["first", "second"] * 3
    assert times_first.shape == times_second.shape == (3,)
    assert (
        times_second[1] >= 0.05 and times_first.max() < 0.05 and times_second[[0, 2]].max() < 0.05
    )
