"""The experiment scripts run end to end (on the small test gripper) and write what they promise.

The three scripts share one forward program (a batch of 4 settings) and one
gradient program (batch 1) through the persistent compilation cache.
"""

import json
import os
import subprocess
import sys

import numpy as np
import pytest

pytestmark = pytest.mark.timeout(1500)

ROOT = os.path.join(os.path.dirname(__file__), "..")
GRIPPER = os.path.join(os.path.dirname(__file__), "models", "two_finger_gripper.xml")
# The scripts' own compilation cache, shared by them only (fresh per test session).
CACHE = os.path.join(ROOT, ".jax_cache", f"experiments-{os.getpid()}")
SCRIPTS = ("demo", "sweep_accelerations", "tune_timing", "compare_methods", "render_grasp")


def run(script, *args, check=True):
    env = dict(os.environ)
    result = subprocess.run(
        [sys.executable, f"experiments/{script}.py", *args, "--jax-cache", CACHE], cwd=ROOT, env=env,
        capture_output=True, text=True, timeout=1200, check=False,
    )  # fmt: skip
    if check:
        assert result.returncode == 0, result.stderr[-3000:]
    return result


def load(folder, name):
    with open(os.path.join(folder, name)) as f:
        return json.load(f)


def common_outputs(folder):
    assert load(folder, "config.json")["model"] == GRIPPER
    env = load(folder, "env.json")
    assert env["packages"]["jax"] and env["devices"]
    return load(folder, "metrics.json")


@pytest.mark.parametrize("script", SCRIPTS)
def test_help(script):
    result = subprocess.run(
        [sys.executable, f"experiments/{script}.py", "--help"], cwd=ROOT, capture_output=True,
        text=True, timeout=300, check=False,
    )  # fmt: skip
    assert result.returncode == 0, result.stderr[-2000:]
    out = result.stdout
    assert "--quick" in out and "--out" in out


def test_sweep_accelerations(tmp_path):
    args = ["--model", GRIPPER, "--grid", "2", "--out", str(tmp_path), "--name", "a"]
    table = run("sweep_accelerations", *args).stdout
    folder = tmp_path / "a"
    metrics = common_outputs(folder)
    assert metrics["settings"] == 4 and metrics["feasible"] == 4
    assert metrics["best"]["total"] <= metrics["median"]["total"] <= metrics["worst"]["total"]
    assert "| best |" in table
    with np.load(folder / "arrays.npz") as f:
        assert f["total"].shape == (4,) and np.isclose(np.min(f["total"]), metrics["best"]["total"])
    for png in ("heatmap.png", "best_worst.png"):
        assert (folder / png).stat().st_size > 10_000
    rows = (folder / "sweep.csv").read_text().strip().splitlines()
    assert len(rows) == 5 and rows[0].startswith("index,start_blend,later_blends,total,arrival")
    # An existing results folder is refused and left alone.
    again = run("sweep_accelerations", *args, check=False)
    assert again.returncode != 0 and f"results folder {folder} exists" in again.stderr
    assert len((folder / "sweep.csv").read_text().strip().splitlines()) == 5


def test_tune_timing(tmp_path):
    args = ["--model", GRIPPER, "--steps", "2", "--starts", "0", "--sweep-grid", "2"]
    run("tune_timing", *args, "--out", str(tmp_path), "--name", "t")
    folder = tmp_path / "t"
    metrics = common_outputs(folder)
    assert metrics["steps"] == 2 and metrics["rollouts"] == 2 and metrics["all_iterates_feasible"]
    assert metrics["best_cost"][0] <= metrics["start_cost"][0]
    for png in ("convergence.png", "before_after.png"):
        assert (folder / png).stat().st_size > 10_000
    assert len((folder / "history.csv").read_text().strip().splitlines()) == 1 + 2
    with np.load(folder / "tune.npz") as f:  # the checkpoint --resume continues from
        assert int(f["step"]) == 2


def test_compare_methods(tmp_path):
    args = ["--model", GRIPPER, "--budget", "4", "--population", "4"]
    table = run("compare_methods", *args, "--out", str(tmp_path), "--name", "c").stdout
    metrics = common_outputs(tmp_path / "c")
    for method in ("grid", "random", "cem", "gradient"):
        assert metrics[method]["rollouts"] == 4, method
        assert metrics[method]["best"] > 0
        assert f"| {method} |" in table
    assert metrics["grid"]["rollouts_to_reach_grid_best"] is not None
    assert 0.0 <= metrics["gradient"]["fraction_of_steps_that_lowered_the_cost"] <= 1.0
    assert (tmp_path / "c" / "cost_vs_rollouts.png").stat().st_size > 10_000
