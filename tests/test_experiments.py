"""The experiment scripts run end to end (on the small test gripper) and write what they promise.

The scripts share their programs (IK, a forward batch of 4 settings, a gradient
at batch 1) with each other and the other test processes through the session's
persistent compilation cache (tests/conftest.py).
"""

import importlib.util
import json
import os
import subprocess
import sys

import numpy as np
import pytest

pytestmark = pytest.mark.timeout(1500)

ROOT = os.path.join(os.path.dirname(__file__), "..")
GRIPPER = os.path.join(os.path.dirname(__file__), "models", "two_finger_gripper.xml")
SCRIPTS = ("demo", "sweep_accelerations", "tune_timing", "compare_methods", "render_grasp")


def run(script, *args, check=True):
    env = dict(os.environ)
    result = subprocess.run(
        [sys.executable, f"experiments/{script}.py", *args], cwd=ROOT, env=env,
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
def test_help(script, capsys, monkeypatch):
    """Every script's parser, in-process (no interpreter start, no JAX backend)."""
    monkeypatch.syspath_prepend(os.path.join(ROOT, "experiments"))  # their `import _common`
    spec = importlib.util.spec_from_file_location(
        f"experiment_{script}", os.path.join(ROOT, "experiments", f"{script}.py")
    )
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    with pytest.raises(SystemExit) as exit_info:
        module.main(["--help"])
    assert exit_info.value.code == 0
    out = capsys.readouterr().out
    assert "--quick" in out and "--out" in out


@pytest.fixture(scope="module")
def swept(tmp_path_factory):
    """sweep_accelerations --grid 2, run once: (its arguments, folder, stdout)."""
    out = tmp_path_factory.mktemp("sweep")
    args = ["--model", GRIPPER, "--grid", "2", "--out", str(out), "--name", "a"]
    return args, out / "a", run("sweep_accelerations", *args).stdout


def test_sweep_accelerations(swept):
    args, folder, table = swept
    metrics = common_outputs(folder)
    assert metrics["settings"] == 4 and metrics["feasible"] == 4
    assert "| best |" in table
    rows = (folder / "sweep.csv").read_text().strip().splitlines()
    assert len(rows) == 5 and rows[0].startswith("index,start_blend,later_blends,total,arrival")
    csv_total = np.array([float(row.split(",")[3]) for row in rows[1:]])
    # The grid's four settings are distinct and give distinct costs on this gripper.
    factors = {tuple(row.split(",")[1:3]) for row in rows[1:]}
    assert len(factors) == 4 and len(np.unique(csv_total)) == 4
    with np.load(folder / "arrays.npz") as f:
        np.testing.assert_allclose(f["total"], csv_total, rtol=1e-6)  # two writers agree
    assert metrics["best"]["total"] == pytest.approx(np.min(csv_total))
    assert metrics["worst"]["total"] == pytest.approx(np.max(csv_total))
    for png in ("heatmap.png", "best_worst.png"):
        assert (folder / png).stat().st_size > 10_000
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
    with np.load(folder / "arrays.npz") as f:
        total = f["history_total"][:, 0]
    # A small first step along the negative gradient lowers the cost; a wrong
    # gradient (sign, scale, a cut path) would not.
    assert total[1] < total[0], total
    assert metrics["start_cost"][0] == pytest.approx(total[0])
    for png in ("convergence.png", "before_after.png"):
        assert (folder / png).stat().st_size > 10_000
    assert len((folder / "history.csv").read_text().strip().splitlines()) == 1 + 2
    with np.load(folder / "tune.npz") as f:  # the checkpoint --resume continues from
        assert int(f["step"]) == 2


def test_compare_methods(tmp_path, swept):
    args = ["--model", GRIPPER, "--budget", "4", "--population", "4"]
    table = run("compare_methods", *args, "--out", str(tmp_path), "--name", "c").stdout
    metrics = common_outputs(tmp_path / "c")
    for method in ("grid", "random", "cem", "gradient"):
        assert metrics[method]["rollouts"] == 4, method
        assert metrics[method]["best"] > 0
        assert f"| {method} |" in table
    with np.load(tmp_path / "c" / "curves.npz") as f:
        curves = {k: f[k] for k in f.files}
    # Random search and CEM draw distinct settings (a broken sampler repeats one).
    for method in ("random", "cem"):
        assert len(np.unique(curves[f"{method}_cost"])) == 4, (method, curves[f"{method}_cost"])
    # The 2 x 2 grid is the same four settings sweep_accelerations --grid 2 scores
    # through mjx_hand.sweep: the two code paths must agree on every cost.
    with np.load(swept[1] / "arrays.npz") as f:
        np.testing.assert_allclose(np.sort(curves["grid_cost"]), np.sort(f["total"]), rtol=1e-5)
    assert (tmp_path / "c" / "cost_vs_rollouts.png").stat().st_size > 10_000
