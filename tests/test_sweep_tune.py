"""Sweeps and gradient tuning on the two-finger test gripper (small batches and horizons).

The objective, sweep and tuning programs are compiled once per module; the
sharding test runs in a subprocess with four forced host devices.
"""

import json
import os
import subprocess
import sys

import jax
import jax.numpy as jnp
import numpy as np
import pytest

import mjx_hand
from mjx_hand.objective import Objective
from mjx_hand.sweep import Axis, sample_unit, settings, sweep
from mjx_hand.tune import tune
from tests.conftest import x64_enabled

pytestmark = pytest.mark.timeout(1500)

GRIPPER = os.path.join(os.path.dirname(__file__), "models", "two_finger_gripper.xml")
ROOT = os.path.join(os.path.dirname(__file__), "..")
AXES = (Axis("start", 1.0, 3.0, points=(0,)), Axis("rest", 1.0, 3.0, points=(1, 2)))


@pytest.fixture(scope="module")
def setup():
    hand = mjx_hand.Hand.load(GRIPPER)
    task = mjx_hand.default_task(hand, durations=(0.1, 0.1))
    objective = Objective.create(hand, task, hold=0.05, differentiable=False, backend="mjx")
    return hand, task, objective


@pytest.fixture(scope="module")
def swept(setup, tmp_path_factory):
    _, task, objective = setup
    out = str(tmp_path_factory.mktemp("sweep") / "sweep.csv")
    result = sweep(
        objective, AXES, num=6, method="sobol", durations=task.durations, accels=task.accels,
        chunk_size=4, out=out, progress=False,
    )  # fmt: skip
    return result, out


# ---------------------------------------------------------------- sampling and settings


@pytest.mark.parametrize("method", ["grid", "random", "sobol"])
def test_unit_samples_cover_the_cube_reproducibly(method):
    unit = sample_unit(method, 16, 2, seed=3)
    assert unit.shape == (16, 2) and np.all((unit >= 0) & (unit <= 1))
    np.testing.assert_array_equal(unit, sample_unit(method, 16, 2, seed=3))
    if method == "grid":
        assert sorted(set(unit[:, 0])) == pytest.approx([0, 1 / 3, 2 / 3, 1])
        assert len({tuple(row) for row in unit}) == 16
    else:
        assert not np.array_equal(unit, sample_unit(method, 16, 2, seed=4))
        # Each axis is spread over its range: every quarter holds at least one point.
        for d in range(2):
            assert len(set(np.floor(unit[:, d] * 4).astype(int))) == 4


def test_settings_scale_the_masked_entries():
    durations = np.array([0.4, 0.3])
    accels = np.arange(1.0, 13.0).reshape(3, 4)
    axes = (
        Axis("a", 1.0, 4.0, points=(1,), joints=(0, 2)),
        Axis("d", 0.5, 1.5, target="duration", points=(1,), log=False),
        Axis("all", 1.0, 2.0),
    )
    unit = np.array([[0.0, 0.0, 1.0], [0.5, 1.0, 0.0], [1.0, 0.5, 0.5]])
    values, got_durations, got_accels = settings(axes, durations, accels, unit)
    for i in range(3):
        a = values[i, 0]
        assert a == pytest.approx(4.0 ** unit[i, 0])
        assert values[i, 1] == pytest.approx(0.5 + unit[i, 1])
        assert values[i, 2] == pytest.approx(2.0 ** unit[i, 2])
        expected = accels * values[i, 2]
        for j in (0, 2):
            expected[1, j] *= a
        np.testing.assert_allclose(got_accels[i], expected, rtol=1e-6)
        np.testing.assert_allclose(got_durations[i], [0.4, 0.3 * values[i, 1]], rtol=1e-6)


def test_bad_axes_and_grids_are_named():
    with pytest.raises(ValueError, match=r"axis 'x': points\[1\] = 5 is outside \[0, 3\)"):
        Axis("x", 1, 2, points=(0, 5)).check(3, 4)
    with pytest.raises(ValueError, match=r"axis 'x': joints\[0\] = 4 is outside \[0, 4\)"):
        Axis("x", 1, 2, joints=(4,)).check(3, 4)
    with pytest.raises(ValueError, match="log axis needs low > 0"):
        Axis("x", 0, 2).check(3, 4)
    with pytest.raises(ValueError, match=r"needs finite low < high, got \[2, 1\]"):
        Axis("x", 2, 1).check(3, 4)
    with pytest.raises(ValueError, match=r"num = 10 is not \(nearest: 9 or 16\)"):
        sample_unit("grid", 10, 2)
    with pytest.raises(ValueError, match="method = 'halton'"):
        sample_unit("halton", 10, 2)


def test_bad_sweep_arguments(setup, tmp_path):
    _, task, objective = setup
    base = dict(durations=task.durations, accels=task.accels, progress=False)
    with pytest.raises(ValueError, match="too small to hold one chunk"):
        sweep(objective, AXES, num=4, memory_budget=1e3, **base)
    # chunk_size from the memory budget: 2.5 rollouts' worth holds 2 settings.
    from mjx_hand.sweep import chunk_size_for

    assert chunk_size_for(objective, 6, 2.5 * objective.bytes_per_element()) == 2
    with pytest.raises(ValueError, match=r"duplicated \['start'\]"):
        sweep(objective, (AXES[0], AXES[0]), num=4, **base)
    with pytest.raises(ValueError, match=r"reserved \['total'\]"):
        sweep(objective, (Axis("total", 1, 2),), num=4, **base)
    with pytest.raises(ValueError, match=r"must be \(2,\) and \(3, 4\)"):
        sweep(objective, AXES, num=4, durations=task.durations[:1], accels=task.accels)
    with pytest.raises(ValueError, match=r"unknown cost terms \['grip'\]"):
        Objective.create(objective.hand, task, weights={"grip": 1.0})


# ---------------------------------------------------------------- the sweep


def evaluate_in_fours(objective, durations, accels):
    """The objective on the sweep's own program (batches of 4 on the batch mesh)."""
    from mjx_hand import _sharding

    mesh = _sharding.batch_mesh()
    pieces = []
    for begin in range(0, len(durations), 4):
        index = np.arange(begin, begin + 4).clip(max=len(durations) - 1)
        out = objective(*_sharding.shard_batch((durations[index], accels[index]), mesh))
        count = min(4, len(durations) - begin)
        pieces.append(jax.tree.map(lambda x, count=count: np.asarray(x)[:count], out))
    return jax.tree.map(lambda *x: np.concatenate(x), *pieces)


def test_sweep_matches_direct_evaluation(setup, swept):
    _, task, objective = setup
    result, _ = swept
    evaluation = evaluate_in_fours(objective, result.durations, result.accels)
    np.testing.assert_allclose(result.total, np.asarray(evaluation.cost.total), rtol=1e-6)
    for name in mjx_hand.TERMS:
        np.testing.assert_allclose(
            result.terms[name], np.asarray(evaluation.cost.terms[name]), rtol=1e-5, atol=1e-12
        )
    assert np.all(result.feasible) and not np.any(result.diverged)
    assert 0 <= result.best < 6 and result.total[result.best] == np.min(result.total)
    valid = np.sort(result.total)
    assert result.total[result.median] == valid[3]


def test_flagged_settings_cost_the_penalty_and_are_skipped(setup):
    """A factor of 0.05 on the later blends is below their feasibility bound."""
    _, task, objective = setup
    axes = (AXES[0], Axis("rest", 0.05, 3.0, points=(1, 2)))
    result = sweep(
        objective, axes, num=4, method="grid", durations=task.durations, accels=task.accels,
        chunk_size=4, progress=False,
    )  # fmt: skip
    low = result.values[:, 1] < 0.1
    np.testing.assert_array_equal(result.feasible, ~low)
    np.testing.assert_array_equal(result.total[low], objective.infeasible_penalty)
    assert np.all(result.total[~low] < objective.infeasible_penalty)
    assert result.feasible[result.best] and result.feasible[result.median]
    valid = np.sort(result.total[~low])
    assert result.total[result.median] == valid[len(valid) // 2]


def test_sweep_table_round_trips_through_csv(swept, tmp_path):
    result, out = swept
    from mjx_hand.sweep import _read_csv

    table = _read_csv(out)
    assert list(table) == [
        "index",
        "start",
        "rest",
        "total",
        *mjx_hand.TERMS,
        "feasible",
        "diverged",
    ]
    for name, column in result.table().items():
        np.testing.assert_array_equal(table[name], column, err_msg=name)
    with open(os.path.splitext(out)[0] + ".json") as f:
        assert json.load(f)["num"] == 6


def test_sweep_resumes_without_recomputing(setup, swept, tmp_path, monkeypatch):
    _, task, objective = setup
    result, _ = swept
    out = str(tmp_path / "partial.csv")
    calls = []
    original = Objective.__call__

    class Interrupt(Exception):
        pass

    def counted(self, *args):
        calls.append(len(args[0]))
        if len(calls) == interrupt_at:
            raise Interrupt
        return original(self, *args)

    monkeypatch.setattr(Objective, "__call__", counted)
    kwargs = dict(
        num=6, method="sobol", durations=task.durations, accels=task.accels,
        chunk_size=4, out=out, progress=False,
    )  # fmt: skip
    interrupt_at = 2
    with pytest.raises(Interrupt):
        sweep(objective, AXES, **kwargs)
    from mjx_hand.sweep import _read_csv

    assert calls == [4, 4] and len(_read_csv(out)["total"]) == 4  # the first chunk was saved
    calls.clear()
    interrupt_at = None
    resumed = sweep(objective, AXES, **kwargs)
    assert calls == [4]  # only the chunk that had not finished
    np.testing.assert_allclose(resumed.total, result.total, rtol=1e-6)
    # Finished: a third call recomputes nothing.
    calls.clear()
    again = sweep(objective, AXES, **kwargs)
    assert calls == []
    np.testing.assert_array_equal(again.total, resumed.total)
    # A different configuration, or no resume: refused, the file untouched.
    with open(out) as f:
        before = f.read()
    with pytest.raises(ValueError, match=r"different sweep configuration \(differs in: seed\)"):
        sweep(objective, AXES, **{**kwargs, "seed": 1})
    with pytest.raises(FileExistsError, match="partial.csv exists"):
        sweep(objective, AXES, **kwargs, resume=False)
    with open(out) as f:
        assert f.read() == before


def test_sweep_on_the_mujoco_backend_agrees_and_is_recorded(setup, swept, tmp_path):
    """The same six settings on C MuJoCo threads: the same costs (the MJX sweep's to 1e-3),
    the backend in the sweep's configuration, and a resume on the other backend refused."""
    _, task, objective = setup
    result, _ = swept
    out = str(tmp_path / "cpu.csv")
    kwargs = dict(num=6, method="sobol", durations=task.durations, accels=task.accels,
                  out=out, progress=False)  # fmt: skip
    cpu = sweep(objective, AXES, backend="mujoco", **kwargs)
    np.testing.assert_allclose(cpu.total, result.total, rtol=1e-3)
    np.testing.assert_array_equal(cpu.feasible, result.feasible)
    np.testing.assert_array_equal(cpu.diverged, result.diverged)
    with open(os.path.splitext(out)[0] + ".json") as f:
        assert json.load(f)["objective"]["backend"] == "mujoco"
    with pytest.raises(ValueError, match=r"differs in: objective.backend"):
        sweep(objective, AXES, backend="mjx", **kwargs)


def test_backend_choice():
    from mjx_hand.backend import resolve_backend

    assert jax.default_backend() == "cpu" and mjx_hand.default_backend() == "mujoco"
    assert resolve_backend("auto") == "mujoco" and resolve_backend("mjx") == "mjx"
    with pytest.raises(ValueError, match=r"backend = 'warp'; expected 'auto' or one of"):
        resolve_backend("warp")


def test_objective_backend_is_checked_and_tune_refuses_mujoco(setup):
    hand, task, objective = setup
    with pytest.raises(ValueError, match=r"backend = 'gpu'"):
        Objective.create(hand, task, backend="gpu")
    cpu = objective.with_backend("mujoco")
    assert cpu.forward_backend == "mujoco" and objective.with_backend("mjx") is objective
    with pytest.raises(
        ValueError, match=r"tune needs gradients, and the objective's backend is 'mujoco'"
    ):
        tune(cpu, task.durations[None], task.accels[None], steps=1, progress=False)


# ---------------------------------------------------------------- tuning


@pytest.fixture(scope="module")
def tuning(setup):
    hand, task, _ = setup
    objective = Objective.create(hand, task, hold=0.05)
    B = 2
    start = (np.repeat(task.durations[None], B, 0), np.repeat(task.accels[None], B, 0))
    return objective, start


@pytest.fixture(scope="module")
def tuned(tuning):
    objective, start = tuning
    return tune(
        objective, *start, steps=6, learning_rate=0.1, init_noise=0.3, seed=1, progress=False
    )


def test_tuning_lowers_the_cost_and_stays_feasible(tuned):
    history = tuned.history
    assert history["total"].shape == (6, 2)
    for name in ("total", *mjx_hand.TERMS, "grad_norm"):
        assert np.all(np.isfinite(history[name])), name
    assert np.all(history["feasible"]) and not np.any(history["diverged"])
    assert np.all(tuned.total < history["total"][0])  # each element improved on its start
    np.testing.assert_array_equal(tuned.total, np.min(history["total"], axis=0))
    assert np.all(history["grad_norm"] > 0) and np.all(history["grad_norm"] < 1e4)
    assert tuned.rollouts == 12 and tuned.steps == 6
    # The returned best setting is a valid plan with the recorded cost.
    import lspb_jax

    assert np.all(lspb_jax.plan(tuned.points, tuned.durations, tuned.accels).feasible)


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


def test_early_stopping(tuning):
    objective, start = tuning
    # Requiring a 100% improvement: nothing after step 0 counts, so patience 2 stops at step 3.
    kwargs = dict(learning_rate=0.1, init_noise=0.3, seed=1, progress=False)
    result = tune(objective, *start, steps=20, patience=2, min_delta=1.0, **kwargs)
    assert result.stopped_early and result.steps == 3
    # The best iterate is still tracked (any improvement counts for it).
    np.testing.assert_array_equal(result.total, np.min(result.history["total"], axis=0))


def test_bad_tuning_arguments(tuning):
    objective, (durations, accels) = tuning
    with pytest.raises(ValueError, match="beyond the objective's max_duration"):
        tune(objective, durations, accels, duration_range=(0.5, 10.0), steps=1)
    with pytest.raises(ValueError, match="nothing to tune"):
        tune(objective, durations, accels, tune_accels=False, tune_durations=False)
    with pytest.raises(ValueError, match=r"accels \(2, 2\) and points"):
        tune(objective, durations, accels[:, 0, :2])
    bad = accels.copy()
    bad[0, 1, 2] = 1e-3
    with pytest.raises(ValueError, match=r"accels\[0, 1, 2\] = 0.001 is below the minimum"):
        tune(objective, durations, bad)
    with pytest.raises(ValueError, match="not a multiple of the 3 devices"):
        tune(objective, durations, accels, devices=[jax.devices()[0]] * 3)


# ---------------------------------------------------------------- honest gradients


def test_rollout_cost_gradient_matches_finite_differences(capsys):
    """Autodiff of the full rollout grasp cost against central differences, float64,
    through the parametrization tune optimizes (accelerations from ``theta`` by
    ``lspb_jax.accels_from_params``, which also depends on the durations).

    Checked: both durations, the two ``theta`` entries and the interior via-point
    coordinate with the largest gradients. One compiled value_and_grad serves the
    gradient and the differences. Measured on the 2-core CPU (2026-12-16, XLA -O0):
    relative differences 0.49% and 0.91% (durations), 1e-7 (theta), 5e-8 (points);
    the physics (contacts, a 4-iteration solver) is only piecewise smooth.
    """
    import lspb_jax

    with x64_enabled():
        hand = mjx_hand.Hand.load(GRIPPER)
        task = mjx_hand.default_task(hand, durations=(0.1, 0.1))
        objective = Objective.create(hand, task, hold=0.05)
        durations = jnp.asarray(task.durations, jnp.float64)[None]
        points = jnp.asarray(objective.points, jnp.float64)[None]
        accels = jnp.asarray(task.accels, jnp.float64)[None] * 1.3
        theta = lspb_jax.accels_to_params(points, durations, accels)
        args = [durations, theta, points]

        def total(durations, theta, points):
            accels = lspb_jax.accels_from_params(points, durations, theta)
            return jnp.sum(objective.evaluate(durations, accels, points).cost.total)

        value_and_grad = jax.jit(jax.value_and_grad(total, argnums=(0, 1, 2)))
        _, grads = value_and_grad(*args)
        theta_order = np.argsort(-np.abs(np.asarray(grads[1])).reshape(-1))[:2]
        point_grad = np.abs(np.asarray(grads[2]))
        point_grad[:, [0, -1]] = 0.0  # the interior point
        checks = [(0, (0, 0)), (0, (0, 1))]
        checks += [(1, np.unravel_index(i, theta.shape)) for i in theta_order]
        checks.append((2, np.unravel_index(np.argmax(point_grad), points.shape)))
        rows = []
        for arg, index in checks:
            index = tuple(int(i) for i in index)
            x = args[arg]
            h = 1e-6 * max(abs(float(x[index])), 1.0)
            plus, minus = list(args), list(args)
            plus[arg], minus[arg] = x.at[index].add(h), x.at[index].add(-h)
            fd = (float(value_and_grad(*plus)[0]) - float(value_and_grad(*minus)[0])) / (2 * h)
            name = ("durations", "theta", "points")[arg]
            rows.append((f"{name}{list(index)}", float(grads[arg][index]), fd))
        # A plan too long for the rollout (3x the task's, over max_duration = 1.5x): the
        # penalty, with a zero gradient, from the same compiled program.
        penalty, zero = value_and_grad(3.0 * durations, theta, points)
        assert float(penalty) == objective.infeasible_penalty
        for g in zero:
            np.testing.assert_array_equal(g, 0.0)
    with capsys.disabled():
        for name, g, fd in rows:
            print(
                f"\n  d cost / d {name}: autodiff {g:.6e}, "
                f"central FD {fd:.6e}, relative difference {abs(g - fd) / abs(fd):.2e}"
            )
    for name, g, fd in rows:
        assert np.isfinite(g) and abs(fd) > 1e-8, name
        # Measured at XLA -O0 (2026-12-16): durations 0.49% and 0.91%, theta 1e-7, points 5e-8.
        np.testing.assert_allclose(g, fd, rtol=1.5e-2, err_msg=name)


# ---------------------------------------------------------------- many devices

SHARDED = r"""
import json, os, sys
import jax, jax.numpy as jnp, numpy as np, optax
sys.path.insert(0, os.getcwd())
import lspb_jax, mjx_hand
from mjx_hand.cost import TERMS, Cost
from mjx_hand.objective import Evaluation, Objective
from mjx_hand.sweep import Axis, sweep
from mjx_hand.tune import tune
assert len(jax.devices()) == 4, jax.devices()
hand = mjx_hand.Hand.load(sys.argv[1])
task = mjx_hand.default_task(hand, durations=(0.1, 0.1))
axes = (Axis("start", 1.0, 3.0, points=(0,)), Axis("rest", 1.0, 3.0, points=(1, 2)))
objective = Objective.create(hand, task, hold=0.05, differentiable=False)
swept = sweep(objective, axes, num=6, durations=task.durations, accels=task.accels, chunk_size=4,
              progress=False)


class PlanCost:
    # Any objective with these members can be tuned: here a cost of the plan alone (no MJX).
    points = np.array([[0.0, 0.1, 0.0], [0.5, -0.2, 0.3], [1.0, 0.4, -0.2]], np.float32)
    max_duration = 3.0

    def evaluate(self, durations, accels, points):
        plan = lspb_jax.plan(points, durations, accels)
        s = lspb_jax.evaluate(plan, jnp.linspace(0.0, 3.0, 64))
        total = plan.duration + 1e-3 * jnp.mean(jnp.square(s.qdd), axis=(-1, -2))
        terms = {name: jnp.zeros_like(total) for name in TERMS}
        return Evaluation(Cost(total, terms), jnp.all(plan.feasible, -1), jnp.zeros(total.shape, bool))

    def fingerprint(self):
        return {"objective": "PlanCost"}


rng = np.random.default_rng(0)
start = (rng.uniform(0.8, 1.0, (8, 2)).astype(np.float32), np.full((8, 3, 3), 20.0, np.float32))
runs = {}
for name, devices in (("one", jax.devices()[:1]), ("four", jax.devices())):
    tuned = tune(PlanCost(), *start, steps=5, optimizer=optax.adam(0.05), devices=devices,
                 init_noise=0.2, progress=False)
    runs[name] = tuned.history["total"].tolist()
print(json.dumps({"sweep": swept.total.tolist(), "tune": runs}))
"""


def test_sharded_over_devices_matches_one_device(swept):
    """A rollout sweep over 4 (forced host) devices against the fixture's one device, and
    tuning (of a plan-only objective, to keep the test fast) over 4 devices against one."""
    # Added to the session's flags (conftest.py): other XLA settings give other rounding.
    flags = os.environ.get("XLA_FLAGS", "")
    env = dict(os.environ, XLA_FLAGS=f"{flags} --xla_force_host_platform_device_count=4")
    result = subprocess.run(
        [sys.executable, "-c", SHARDED, GRIPPER], cwd=ROOT, env=env, capture_output=True,
        text=True, timeout=1400, check=False,
    )  # fmt: skip
    assert result.returncode == 0, result.stderr[-3000:]
    out = json.loads(result.stdout.strip().splitlines()[-1])
    # 4 devices against 1 at XLA -O0 (the suite's setting): 1.04e-6 relative measured.
    np.testing.assert_allclose(out["sweep"], swept[0].total, rtol=1e-5)
    one, four = np.array(out["tune"]["one"]), np.array(out["tune"]["four"])
    assert one.shape == (5, 8) and np.all(one[-1] < one[0])  # it tuned
    np.testing.assert_allclose(four, one, rtol=1e-6)
