"""Gradient tuning, and the experiment scripts end to end, on the small test gripper.

Everything here shares one objective and so one compiled gradient program
(batch 1): the scripts run in-process (their ``main(argv)``) on a short task
(``--durations 0.1 0.1 --hold 0.05``), ``experiments/_common.setup`` caches
the hand, task and objective per process, and the tuning tests take theirs
from it too. Tuning runs that differ only in the learning rate share the
compiled step (the rate is optimizer state). Forward sweeps and the sampling
baselines run on the default backend, C MuJoCo on this CPU.
"""

import argparse
import contextlib
import importlib.util
import io
import json
import os
import sys

import jax
import numpy as np
import pytest

import lspb_jax
import mjx_hand
from mjx_hand.tune import tune

pytestmark = pytest.mark.timeout(1500)

ROOT = os.path.join(os.path.dirname(__file__), "..")
EXPERIMENTS = os.path.join(ROOT, "experiments")
GRIPPER = os.path.join(os.path.dirname(__file__), "models", "two_finger_gripper.xml")
SCRIPTS = ("demo", "sweep_accelerations", "tune_timing", "compare_methods", "render_grasp")
SHORT = ["--model", GRIPPER, "--durations", "0.1", "0.1", "--hold", "0.05"]
if EXPERIMENTS not in sys.path:
    sys.path.insert(0, EXPERIMENTS)  # the scripts' `import _common`


def script(name):
    spec = importlib.util.spec_from_file_location(
        f"experiment_{name}", os.path.join(EXPERIMENTS, f"{name}.py")
    )
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module


def run(name, *args, capsys):
    """Run a script's main in this process: (its return value, its stdout)."""
    capsys.readouterr()
    returned = script(name).main(list(args))
    return returned, capsys.readouterr().out


def load(folder, name):
    with open(os.path.join(folder, name)) as f:
        return json.load(f)


def common_outputs(folder):
    assert load(folder, "config.json")["model"] == GRIPPER
    env = load(folder, "env.json")
    assert env["packages"]["jax"] and env["devices"]
    assert env["forward_backend"] == "mujoco"  # no GPU here: C MuJoCo threads
    return load(folder, "metrics.json")


@pytest.mark.parametrize("name", SCRIPTS)
def test_help(name, capsys):
    """Every script's parser, in-process (no interpreter start, no JAX backend)."""
    with pytest.raises(SystemExit) as exit_info:
        script(name).main(["--help"])
    assert exit_info.value.code == 0
    out = capsys.readouterr().out
    assert "--quick" in out and "--out" in out


# ---------------------------------------------------------------- tuning


COMPILES = []  # fun_name of every XLA compile while this module runs


def _count_compiles(event, duration, **metadata):
    if event == "/jax/core/compile/backend_compile_duration":
        COMPILES.append(metadata.get("fun_name"))


@pytest.fixture(scope="module")
def tuning():
    """The scripts' own objective (the same object: _common.setup's cache) and a start."""
    import _common

    jax.monitoring.register_event_duration_secs_listener(_count_compiles)

    args = argparse.Namespace(
        model=GRIPPER, lift_height=None, durations=[0.1, 0.1], hold=0.05, backend="auto"
    )
    _, task, objective = _common.setup(args)
    return objective, (task.durations[None], task.accels[None])


@pytest.fixture(scope="module")
def tuned(tuning):
    objective, start = tuning
    return tune(
        objective, *start, steps=6, learning_rate=0.1, init_noise=0.3, seed=1, progress=False
    )


def test_tuning_lowers_the_cost_and_stays_feasible(tuning, tuned):
    objective, _ = tuning
    history = tuned.history
    assert history["total"].shape == (6, 1)
    for name in ("total", *mjx_hand.TERMS, "grad_norm"):
        assert np.all(np.isfinite(history[name])), name
    assert np.all(history["feasible"]) and not np.any(history["diverged"])
    assert np.all(tuned.total < history["total"][0])  # improved on its start
    np.testing.assert_array_equal(tuned.total, np.min(history["total"], axis=0))
    assert np.all(history["grad_norm"] > 0) and np.all(history["grad_norm"] < 1e4)
    assert tuned.rollouts == 6 and tuned.steps == 6
    # The returned best setting is a valid plan, and scored again (on C MuJoCo, so not by the
    # program that tuned it) it costs what tuning reported for it.
    assert np.all(lspb_jax.plan(tuned.points, tuned.durations, tuned.accels).feasible)
    again = objective.with_backend("mujoco")(tuned.durations, tuned.accels, tuned.points)
    np.testing.assert_allclose(again.cost.total, tuned.total, rtol=1e-3)


def test_tuning_is_reproducible_and_resumes_exactly(tuning, tuned, tmp_path):
    objective, start = tuning
    path = str(tmp_path / "tune.npz")
    kwargs = dict(learning_rate=0.1, init_noise=0.3, seed=1, progress=False, checkpoint=path)
    first = tune(objective, *start, steps=3, checkpoint_every=1, **kwargs)
    assert first.steps == 3 and os.path.exists(path)
    resumed = tune(objective, *start, steps=6, **kwargs)
    assert resumed.steps == 6
    # Same iterates as the uninterrupted run: same seed, same optimizer state.
    for name, values in tuned.history.items():
        np.testing.assert_array_equal(resumed.history[name], values, err_msg=name)
    np.testing.assert_array_equal(resumed.accels, tuned.accels)
    # Another seed starts elsewhere; a checkpoint from another configuration is refused.
    with pytest.raises(ValueError, match=r"different tuning configuration \(differs in: seed\)"):
        tune(objective, *start, steps=6, **{**kwargs, "seed": 2})
    with pytest.raises(FileExistsError):
        tune(objective, *start, steps=6, **kwargs, resume=False)
    with np.load(path) as f:
        assert not any(f[key].dtype == object for key in f.files)  # no pickles


def test_early_stopping_and_one_compiled_step(tuning):
    objective, start = tuning
    # Requiring a 100% improvement: nothing after step 0 counts, so patience 2 stops at step 3.
    kwargs = dict(learning_rate=0.05, init_noise=0.3, seed=1, progress=False)
    result = tune(objective, *start, steps=20, patience=2, min_delta=1.0, **kwargs)
    assert result.stopped_early and result.steps == 3
    # The best iterate is still tracked (any improvement counts for it).
    np.testing.assert_array_equal(result.total, np.min(result.history["total"], axis=0))
    # Every run of this module so far, at learning rates 0.1 and 0.05, resumed or not,
    # compiled the tuning step once.
    assert COMPILES.count("jit(step)") == 1, COMPILES


def test_bad_tuning_arguments(tuning):
    objective, (durations, accels) = tuning
    with pytest.raises(ValueError, match="beyond the objective's max_duration"):
        tune(objective, durations, accels, duration_range=(0.5, 10.0), steps=1)
    with pytest.raises(ValueError, match="nothing to tune"):
        tune(objective, durations, accels, tune_accels=False, tune_durations=False)
    with pytest.raises(ValueError, match=r"accels \(1, 2\) and points"):
        tune(objective, durations, accels[:, 0, :2])
    bad = accels.copy()
    bad[0, 1, 2] = 1e-3
    with pytest.raises(ValueError, match=r"accels\[0, 1, 2\] = 0.001 is below the minimum"):
        tune(objective, durations, bad)
    with pytest.raises(ValueError, match="the batch B = 1 is not a multiple of the 3 devices"):
        tune(objective, durations, accels, devices=[jax.devices()[0]] * 3)
    with pytest.raises(ValueError, match="clip_norm = 0.0 must be positive"):
        tune(objective, durations, accels, clip_norm=0.0)


# ---------------------------------------------------------------- the scripts


@pytest.fixture(scope="module")
def swept(tmp_path_factory):
    """sweep_accelerations --grid 2, run once: (its arguments, folder, stdout)."""
    out = tmp_path_factory.mktemp("sweep")
    args = [*SHORT, "--grid", "2", "--out", str(out), "--name", "a"]
    text = io.StringIO()
    with contextlib.redirect_stdout(text):  # capsys is function-scoped
        script("sweep_accelerations").main(args)
    return args, out / "a", text.getvalue()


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
    with pytest.raises(SystemExit, match=f"results folder {folder} exists"):
        script("sweep_accelerations").main(args)
    assert len((folder / "sweep.csv").read_text().strip().splitlines()) == 5


def test_tune_timing(tmp_path, capsys):
    args = [*SHORT, "--steps", "2", "--starts", "0", "--sweep-grid", "2"]
    run("tune_timing", *args, "--out", str(tmp_path), "--name", "t", capsys=capsys)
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


def test_demo_tunes_the_pick_task_and_scores_held_out_objects(tmp_path, capsys):
    """The main demo at --quick size (the embedded hand's pick task on C MuJoCo, CEM)."""
    metrics, out = run("demo", "--quick", "--out", str(tmp_path), "--name", "d", capsys=capsys)
    assert load(tmp_path / "d", "env.json")["forward_backend"] == "mujoco"
    default, tuned = metrics["rows"]["default"], metrics["rows"]["tuned"]
    assert metrics["settings_evaluated"] == 32 and metrics["training_rollouts"] == 64
    assert metrics["grasp"] == "perceived" and metrics["space"] == "2d"
    assert "pick task: 2 timing coordinates" in out
    # The 2-D space scales every duration by one factor, within its duration_range; and the
    # tuned row, evaluated again in another batch, reproduces the best cost the search reported.
    ratio = np.asarray(tuned["durations"]) / np.asarray(default["durations"])
    np.testing.assert_allclose(ratio, ratio[0], rtol=1e-6)
    assert 0.5 <= ratio[0] <= 1.5
    assert f"best training cost {tuned['training_cost']:.4g}" in out
    for row in (default, tuned):
        assert row["feasible"] and row["held_out_held"] == row["held_out_success"] * 8
        low, high = row["held_out_success_ci"]
        assert 0.0 <= low <= row["held_out_success"] <= high <= 1.0
        assert f"| {row['held_out_held']}/8, " in out
        assert row["held_out_success"] <= row["held_out_lifted"] <= 1.0  # held implies lifted
    assert default["duration"] == pytest.approx(1.1)  # the task's 0.4 + 0.3 + 0.4 s
    for name in ("tuning.png", "plans.png"):
        assert (tmp_path / "d" / name).stat().st_size > 10_000


@pytest.mark.parametrize("held, count", [(245, 256), (0, 64), (64, 64), (1, 8)])
def test_success_interval_is_the_wilson_interval(held, count):
    """The held-out success interval against the Wilson score formula written out here."""
    z = 1.959963984540054  # the normal distribution's 97.5% quantile
    p = held / count
    centre = (p + z**2 / (2 * count)) / (1 + z**2 / count)
    half = z * np.sqrt(p * (1 - p) / count + z**2 / (4 * count**2)) / (1 + z**2 / count)
    import _common

    low, high = _common.success_interval(held, count)
    np.testing.assert_allclose([low, high], [centre - half, centre + half], rtol=1e-9, atol=1e-12)


@pytest.mark.parametrize("name", ["allegro_style", "leap_style"])
def test_demo_on_a_bare_four_finger_hand(tmp_path, capsys, name):
    """``--model`` of a hand as its authors ship it (no object, table or mount): the demo puts
    it in mjx_hand.scene's default scene and tunes its pick task (16 joints and the rise)."""
    path = os.path.join(os.path.dirname(__file__), "hands", f"{name}.xml")
    metrics, out = run("demo", "--quick", "--model", path, "--space", "full", "--out",
                       str(tmp_path), "--name", "d", capsys=capsys)  # fmt: skip
    assert "has no free object: it goes into mjx_hand.scene's default scene" in out
    assert "71 timing coordinates" in out  # 3 durations + 4 via points x 17 coordinates
    assert load(tmp_path / "d", "config.json")["model"] == path
    default, tuned = metrics["rows"]["default"], metrics["rows"]["tuned"]
    assert default["feasible"] and tuned["feasible"]
    assert tuned["training_cost"] < default["training_cost"]


def test_pick_setup_plans_each_grasp_from_a_noisy_measurement():
    """``--size-error``/``--place-error``: training and held-out objects are measured apart
    (``mjx_hand.perceive``, seeds 2 seed and 2 seed + 1) and met at their offsets less the
    measured ones; the results record the errors; a nominal grasp with errors is refused."""
    import _common

    options = dict(model=None, lift_height=None, seed=3, backend="mujoco", hold=None)
    exact = argparse.Namespace(**options, grasp="perceived")
    noisy = argparse.Namespace(**options, grasp="perceived", size_error=0.05, place_error=0.002)
    _, _, objective, held = _common.pick_setup(noisy, 2, 3)
    training = mjx_hand.sample_objects(2, seed=3)
    held_out = mjx_hand.held_out_objects(3, seed=3)
    for got, objects, seed in ((objective, training, 6), (held, held_out, 7)):
        seen = mjx_hand.perceive(objects, size_error=0.05, place_error=0.002, seed=seed)
        np.testing.assert_array_equal(got.grasps.objects.offset, objects.offset - seen.offset)
        np.testing.assert_array_equal(got.grasps.objects.radius_scale, objects.radius_scale)
        planned = mjx_hand.object_grasps(mjx_hand.Hand.load(), seen)
        np.testing.assert_array_equal(got.grasps.targets, planned.targets)
    _, _, plain, _ = _common.pick_setup(exact, 2, 3)
    np.testing.assert_array_equal(plain.grasps.objects.offset, 0.0)
    assert _common.grasp_label(exact) == "perceived"
    assert _common.grasp_label(noisy) == "perceived (size error 0.05, place error 0.002 m)"
    nominal = argparse.Namespace(**options, grasp="nominal", size_error=0.0, place_error=0.01)
    with pytest.raises(ValueError, match="--grasp nominal plans for none"):
        _common.pick_setup(nominal, 2, 3)


def test_compare_methods_sampling_methods(tmp_path, capsys):
    """The comparison's sampling side end to end (the default hand's pick task on C MuJoCo;
    its gradient side is mjx_hand.search.gradient_descent, tested in test_pick.py)."""
    args = ["--seeds", "3", "--budget", "8", "--objects", "2", "--held-out", "2",
            "--reference", "8", "--population", "4", "--methods", "grid,random,cem"]  # fmt: skip
    _, table = run("compare_methods", *args, "--out", str(tmp_path), "--name", "c", capsys=capsys)
    metrics = load(tmp_path / "c", "metrics.json")
    assert load(tmp_path / "c", "env.json")["forward_backend"] == "mujoco"
    import _common  # the objective the script built, made again from its arguments

    from mjx_hand import search

    options = argparse.Namespace(model=None, lift_height=None, seed=0, backend="mujoco", hold=None)
    _, task, objective, _ = _common.pick_setup(options, 2, 2)
    with np.load(tmp_path / "c" / "curves.npz") as f:
        curves = {k: f[k] for k in f.files}
    for regime, methods in (("2d", ("grid", "random", "cem")), ("full", ("random", "cem"))):
        out = metrics["regimes"][regime]
        best = out["best_known_all"]
        for method in methods:
            m = out[method]
            curve = curves[f"{regime}_{method}_best"]
            assert m["fre"] == curve.shape[1] * 2  # 2 objects: two rollouts per setting
            # Each seed's best, scored again by a fresh objective, is the cost it reported.
            forward = _common.UnitForward(objective, search.Space(
                task.points, task.durations, regime))  # fmt: skip
            best_u = curves[f"{regime}_{method}_best_u"]
            np.testing.assert_allclose(forward(best_u), curve[:, -1], rtol=1e-6)
            assert f"| {method} |" in table
        found = min(float(np.min(curves[f"{regime}_{m}_best"])) for m in methods)
        assert best == min(out["best_known"]["best"], found)
        # Seeds differ: random search's three seeds do not find one and the same cost.
        assert len(np.unique(curves[f"{regime}_random_best"][:, -1])) == 3
    assert out["dims"] == 4 * 13 + 3  # every blend of 13 coordinates at 4 via points, 3 durations
    held = metrics["held_out_success"]
    assert set(held) >= {"default", "2d_grid", "2d_cem", "full_cem"}
    for row in held.values():
        assert row["success"] in (0.0, 0.5, 1.0)  # 2 held-out objects
        assert row["held"] == 2 * row["success"]
        assert 0.0 <= row["success_ci95"][0] <= row["success"] <= row["success_ci95"][1] <= 1.0
        assert row["lifted"] in (0.0, 0.5, 1.0)
    assert (tmp_path / "c" / "best_so_far_full.png").stat().st_size > 10_000
    # A second run takes the first's reference instead of running it, and refuses a mismatch.
    earlier = str(tmp_path / "c" / "metrics.json")
    again = [*args[:-1], "random", "--regimes", "full", "--best-known-from", earlier]
    run("compare_methods", *again, "--out", str(tmp_path), "--name", "r", capsys=capsys)
    reused = load(tmp_path / "r", "metrics.json")["regimes"]["full"]["best_known"]
    assert reused["best"] == out["best_known"]["best"] and reused["from"] == earlier
    with pytest.raises(ValueError, match="no best known for regime 'full' from --reference 16"):
        run("compare_methods", *again, "--reference", "16", "--out", str(tmp_path), "--name", "x",
            capsys=capsys)  # fmt: skip
    with pytest.raises(
        ValueError, match="was run with --grasp perceived .* this run has --grasp nominal"
    ):
        run("compare_methods", *again, "--grasp", "nominal", "--out", str(tmp_path), "--name", "g",
            capsys=capsys)  # fmt: skip


def test_compare_methods_summary_reports_the_rescored_gradient():
    """Where a method's curve was scored by another backend, its per-seed best as `forward`
    scores it is summarized beside it: median of the values given, regret against the best."""
    from mjx_hand.search import SearchResult

    compare = script("compare_methods")
    curve = np.array([[3.0, 2.5], [3.2, 2.9], [2.8, 2.8]])
    rescored = np.array([2.6, 3.4, 2.7])
    result = SearchResult(curve, np.zeros((3, 2)), np.array([1.0, 2.0]), 4.0,
                          {"best_rescored_by_forward": rescored})  # fmt: skip
    summary = compare.summarize(result, 2.0, objects=2)
    assert summary["best"]["median"] == 2.8  # the curve's own finals: 2.5, 2.9, 2.8
    assert summary["best_rescored_by_forward"]["median"] == 2.7
    assert summary["regret_rescored_by_forward"]["median"] == pytest.approx(0.35)
    assert summary["fre"] == 2 * 4.0 * 2
    plain = compare.summarize(result._replace(extra=None), 2.0, objects=2)
    assert "best_rescored_by_forward" not in plain
