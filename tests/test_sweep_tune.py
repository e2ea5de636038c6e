"""Sweeps on the two-finger test gripper (small batches and horizons), on both backends.

The objective's MJX program is compiled once per module (batch 4); the sharding
test runs in a subprocess with four forced host devices. Gradient tuning is
tested in tests/test_experiments.py, beside the scripts that share its program.
"""

import json
import os
import subprocess
import sys

import jax
import numpy as np
import pytest

import mjx_hand
from mjx_hand.objective import Objective
from mjx_hand.sweep import Axis, sample_unit, settings, sweep
from mjx_hand.tune import tune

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
    with pytest.raises(ValueError, match=r"needs finite low < high, got \[2.0, 1.0\]"):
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
for name, devices, K in (("one", jax.devices()[:1], 0), ("four", jax.devices(), 0),
                         ("one_perturbed", jax.devices()[:1], 4),
                         ("four_perturbed", jax.devices(), 4)):
    tuned = tune(PlanCost(), *start, steps=5, optimizer=optax.adam(0.05), devices=devices,
                 init_noise=0.2, perturbations=K, sigma=0.3, progress=False)
    runs[name] = tuned.history["total"].tolist()
print(json.dumps({"sweep": swept.total.tolist(), "tune": runs}))
"""


def test_sharded_over_devices_matches_one_device(swept):
    """A rollout sweep over 4 (forced host) devices against the fixture's one device, and
    tuning (of a plan-only objective, to keep the test fast) over 4 devices against one,
    plain and with perturbations (their copies of the batch split over the devices too)."""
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
    for suffix in ("", "_perturbed"):  # plain, and gradients averaged over 4 perturbations
        one = np.array(out["tune"]["one" + suffix])
        four = np.array(out["tune"]["four" + suffix])
        assert one.shape == (5, 8) and np.all(one[-1] < one[0])  # it tuned
        np.testing.assert_allclose(four, one, rtol=1e-6)
    assert not np.allclose(out["tune"]["one"], out["tune"]["one_perturbed"])
