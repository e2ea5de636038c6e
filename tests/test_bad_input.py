"""mjx_hand's public API on bad input: a ValueError naming the argument, the index and the bound.

Everything here fails before any rollout or compile, except the two calls of
the C MuJoCo objective (one setting, unbatched and as a batch of one).
"""

import math
import re

import jax
import numpy as np
import pytest

import lspb_jax
import mjx_hand
from mjx_hand import search


@pytest.fixture(scope="module")
def setup():
    hand = mjx_hand.Hand.load()
    task = mjx_hand.default_task(hand)
    return hand, task, mjx_hand.Objective.create(hand, task, backend="mujoco")


def raises(match, fn, *args, **kwargs):
    with pytest.raises(ValueError, match=match):
        fn(*args, **kwargs)


def test_objective_weights_must_name_every_term(setup):
    hand, task, _ = setup
    raises(re.escape("weights lacks the terms ['disturbance', 'contact'"), mjx_hand.Objective,
           hand, task.points, task.targets, 1.05, {"arrival": 1e4}, backend="mujoco")  # fmt: skip


@pytest.mark.parametrize(
    "options, message",
    [
        ({"max_duration": -1.0}, "max_duration = -1.0 must be > 0.0 [s]"),
        ({"max_duration": math.nan}, "max_duration = nan must be finite [s]"),
        ({"stride": 0}, "stride = 0 must be >= 1"),
        ({"stride": 2.5}, "stride = 2.5 must be an integer"),
        ({"settle": -0.5}, "settle = -0.5 must be >= 0.0 [s]"),
        ({"hold": -5.0}, "hold = -5.0 must be >= 0.0 [s]"),
        ({"lift_height": 0.05, "lift_duration": -0.4}, "lift_duration = -0.4 must be > 0.0 [s]"),
        ({"lift_height": -0.05}, "lift_height = -0.05 must be >= 0.0 [m]"),
        ({"success_drift": -1.0}, "success_drift = -1.0 must be > 0.0 [m]"),
        ({"ctrl_dt": math.nan}, "ctrl_dt = nan must be finite [s]"),
        ({"ctrl_dt": 0.003}, "ctrl_dt = 0.003 must be a positive multiple of the timestep"),
        ({"weights": {"arrival": math.nan}}, "weights['arrival'] = nan must be finite"),
        ({"weights": {"hold": -1.0}}, "weights['hold'] = -1.0 must be >= 0.0"),
        ({"force_scale": 0.0}, "force_scale = 0.0 must be > 0.0"),
        ({"force_low": 10.0, "force_high": 1.0}, "force_high = 1.0 must be > 10.0 [N]"),
        ({"window": -0.1}, "window = -0.1 must be > 0.0"),
        ({"hold_scale": -0.02}, "hold_scale = -0.02 must be > 0.0 [m]"),
        ({"ctrl_dtt": 0.02}, "unknown options ['ctrl_dtt']: neither Objective fields"),
        ({"cost_options": (("arrival_time", 0.3),)}, "['arrival_time'] are set by the objective"),
        ({"cost_options": (("object_geom_pos", (0, 0, 0)),)},
         "['object_geom_pos'] are set by the objective"),
        ({"objects": mjx_hand.nominal_objects(0.8)._replace(friction=np.array([-0.1]))},
         "objects.friction[0] = -0.1 must be positive"),
        ({"smooth": "no"}, "smooth = 'no' must be True or False"),
        ({"points": np.full((3, 12), np.nan)}, "points[0, 0] = nan is not finite"),
        ({"targets": np.array([[0.0, 0.0, np.nan]] * 3)}, "targets[0, 2] = nan is not finite"),
        ({"targets": np.zeros((2, 3))}, "targets has shape (2, 3); expected (3, 3)"),
    ],
)  # fmt: skip
def test_objective_options_fail_when_built(setup, options, message):
    hand, task, _ = setup
    raises(re.escape(message), mjx_hand.Objective.create, hand, task, **options)


def test_objective_call_checks_shapes_and_values_and_takes_one_setting(setup):
    _, task, objective = setup
    durations = np.stack([task.durations, task.durations])
    accels = np.stack([task.accels, task.accels])
    swapped = np.swapaxes(accels, 1, 2)
    raises(r"shapes \(2, 2\), \(2, 12, 3\) do not fit the objective's 3 via points", objective,
           durations, swapped)  # fmt: skip
    bad = durations.copy()
    bad[1, 0] = np.nan
    raises(re.escape("durations[1, 0] = nan is not finite"), objective, bad, accels)
    bad = accels.copy()
    bad[0, 2, 5] = -1.0
    raises(re.escape("accels[0, 2, 5] = -1.0 must be positive"), objective, durations, bad)
    # One setting without a batch axis: the batch of one's result, without its axis.
    one = objective(task.durations, task.accels)
    batch = objective(task.durations[None], task.accels[None])
    assert np.shape(one.cost.total) == () and np.shape(batch.cost.total) == (1,)
    np.testing.assert_array_equal(one.cost.total, batch.cost.total[0])
    np.testing.assert_array_equal(one.success, batch.success[0])
    # With objects too, on both backends (MJX refused it: "takes one batch dimension").
    varied = objective.with_objects(mjx_hand.sample_objects(2, 0))
    one = varied(task.durations, task.accels)
    np.testing.assert_array_equal(
        one.cost.total, varied(task.durations[None], task.accels[None]).cost.total[0]
    )
    on_mjx = jax.eval_shape(varied.with_backend("mjx"), task.durations, task.accels)  # traced only
    assert on_mjx.cost.total.shape == () and on_mjx.success.shape == ()


def test_rollout_and_sweep_counts_and_physical_options(setup):
    hand, task, objective = setup
    plan = lspb_jax.plan(task.points, task.durations, task.accels)
    for options, message in [
        ({"chunk_size": -1}, "chunk_size = -1 must be >= 1"),
        ({"num_threads": 0}, "num_threads = 0 must be >= 1"),
        ({"horizon": 0.0}, "horizon = 0.0 must be > 0.0 [s]"),
        ({"max_speed": math.nan}, "max_speed = nan must be finite"),
    ]:
        raises(re.escape(message), mjx_hand.cpu_rollout, hand, plan, **options)
    # An unbatched plan: the batch of one's rollout, without its axis.
    one = mjx_hand.cpu_rollout(hand, plan, horizon=0.3)
    batch = mjx_hand.cpu_rollout(hand, jax.tree.map(lambda x: x[None], plan), horizon=0.3)
    assert one.q.shape == batch.q.shape[1:] and one.diverged.shape == ()
    np.testing.assert_array_equal(one.object_pos, batch.object_pos[0])
    axis = mjx_hand.Axis("a", 0.5, 2.0)
    base = dict(durations=task.durations, accels=task.accels, progress=False)
    raises(re.escape("chunk_size = -2 must be >= 1"), mjx_hand.sweep, objective, [axis], num=4,
           chunk_size=-2, **base)  # fmt: skip
    for bad_axis, message in [
        (mjx_hand.Axis("a", 0.1, 10.0, points=()), "points = () scales nothing"),
        (
            mjx_hand.Axis("a", -1.0, 1.0, log=False),
            "accel factors must be positive, got low = -1.0",
        ),
    ]:
        raises(re.escape(message), mjx_hand.sweep, objective, [bad_axis], num=2, **base)
    durations = task.durations.copy()
    durations[1] = -0.3
    raises(re.escape("durations[1] = -0.3"), mjx_hand.sweep, objective, [axis], num=2,
           **{**base, "durations": durations})  # fmt: skip
    # NumPy scalars and arrays make the same axis (they failed with a raw TypeError from JSON).
    n = task.points.shape[0]
    plain = mjx_hand.Axis("later", 1.0, 2.0, points=tuple(range(1, n)))
    for numpy_axis in (
        mjx_hand.Axis("later", np.float32(1.0), np.float64(2.0), points=tuple(np.arange(1, n))),
        mjx_hand.Axis("later", 1, 2, points=np.arange(1, n)),
    ):
        assert numpy_axis == plain
    swept = mjx_hand.sweep(objective, [numpy_axis], num=2, **base)
    np.testing.assert_array_equal(
        swept.total, mjx_hand.sweep(objective, [plain], num=2, **base).total
    )
    for kwargs, message in [
        ({"points": (1.5,)}, "points = (1.5,) must be a sequence of integer indices"),
        ({"low": "1"}, "low = '1' must be a real number"),
    ]:
        raises(re.escape(message), mjx_hand.Axis, "a", **{"low": 1.0, "high": 2.0, **kwargs})


def test_objects_tasks_loader_and_ik(setup):
    hand, task, _ = setup
    ones = np.ones(2)
    for objects, message in [
        (mjx_hand.Objects(ones, ones, ones, np.zeros(2)), "an (M, 2) offset, M >= 1; got"),
        (mjx_hand.Objects(ones, ones, ones, np.full((2, 2), np.nan)), "objects.offset[0, 0] = nan"),
        (mjx_hand.Objects(np.array([1.0, 0.0]), ones, ones, np.zeros((2, 2))),
         "objects.radius_scale[1] = 0.0 must be positive"),
    ]:  # fmt: skip
        raises(re.escape(message), mjx_hand.objects.object_models, hand, objects)
    raises(re.escape("count = 0 must be >= 1"), mjx_hand.nominal_objects, 0.8, 0)
    raises(re.escape("seed = 1.7 must be an integer"), mjx_hand.sample_objects, 4, 1.7)
    raises(re.escape("placement = nan must be finite [m]"), mjx_hand.sample_objects, 4,
           placement=math.nan)  # fmt: skip
    raises(re.escape("durations[0] = -0.4 must be positive"), mjx_hand.default_task, hand,
           durations=(-0.4, 0.3))  # fmt: skip
    raises(re.escape("expected 2 segment durations [s], got shape (3,)"), mjx_hand.default_task,
           hand, durations=(0.4, 0.3, 0.2))  # fmt: skip
    raises(re.escape("object_mass = nan must be finite [kg]"), mjx_hand.Hand.load,
           object_mass=math.nan)  # fmt: skip
    raises(re.escape("object_size (0.03, 0.05) must be 1 finite positive number(s) [m] for the "
                     "object's sphere"), mjx_hand.Hand.load, object_size=(0.03, 0.05))  # fmt: skip
    targets = np.array(task.targets, np.float64)
    targets[1, 2] = np.nan
    raises(re.escape("targets[1, 2] = nan is not finite"), mjx_hand.solve_ik, hand, targets,
           backend="mujoco")  # fmt: skip
    raises(re.escape("q_init has shape (5,); expected (..., 12)"), mjx_hand.solve_ik, hand,
           task.targets, q_init=np.zeros(5), backend="mujoco")  # fmt: skip
    nq = hand.mj_model.nq
    raises(re.escape(f"qpos has shape (5,); expected ({nq},)"), mjx_hand.solve_ik, hand,
           task.targets, qpos=np.zeros(5), backend="mujoco")  # fmt: skip
    raises(re.escape("qpos[0] = nan is not finite"), mjx_hand.solve_ik, hand, task.targets,
           qpos=np.full(nq, np.nan), backend="mujoco")  # fmt: skip
    raises(re.escape("lift_height = inf must be finite [m]"), mjx_hand.pick_task, hand,
           lift_height=math.inf)  # fmt: skip
    raises(re.escape("press = 0.05 m must be less than the object's depth 0.03 m along a finger"),
           mjx_hand.default_task, hand, press=0.05)  # fmt: skip


def test_search_entry_points(setup):
    _, task, _ = setup
    space = search.Space(task.points, task.durations, "full")
    evaluate = np.zeros  # never called: every case fails first
    raises(re.escape("budget = 0 must be >= 1"), search.random_search, evaluate, space, 2, 0)
    raises(re.escape("budget = 8 must be at least population = 16"), search.cross_entropy,
           evaluate, space, 2, 8)  # fmt: skip
    raises(re.escape("start has shape (2,); its last axis must be the space's 38 dims"),
           search.cross_entropy, evaluate, space, 2, 32, start=np.zeros(2))  # fmt: skip
    raises(re.escape("u has shape (4, 3); its last axis must be the 38 dims"), space.decode,
           np.zeros((4, 3)))  # fmt: skip
    outside = np.full((2, 38), 0.5)  # it decoded to NaN or to settings outside the box
    outside[1, 7], outside[1, 9] = 1.2, -0.5
    raises(re.escape("u[1, 7] = 1.2 must be a unit coordinate in [0, 1] (and 1 more)"),
           space.decode, outside)  # fmt: skip
    narrow = space._replace(accel_range=(1.0, 8.0))
    raises(re.escape("accel_range = (1.0, 8.0) must satisfy 1.05 < low < high"),
           search.random_search, evaluate, narrow, 2, 4)  # fmt: skip
    raises(re.escape("starts has shape (2,); expected (S, 38)"), search.gradient_descent,
           None, space, np.zeros(2), 4)  # fmt: skip
    raises(re.escape("steps = 0 must be >= 1"), search.gradient_descent, None, space,
           np.zeros((2, 38)), 0)  # fmt: skip
    # Starts are unit coordinates, and CEM's and Adam's settings are checked (NaN starts or
    # spreads ran to NaN bests of inf; elite 0 and learning_rate -1 ran silently).
    middle = np.full((2, 38), 0.5)
    for kwargs, message in [
        ({"start": np.full(38, np.nan)}, "start[0] = nan must be a unit coordinate in [0, 1]"),
        ({"start": np.full(38, 3.0)}, "start[0] = 3.0 must be a unit coordinate in [0, 1]"),
        ({"elite": 0.0}, "elite = 0.0 must be > 0.0"),
        ({"elite": 1.5}, "elite = 1.5 must be a fraction in (0, 1]"),
        ({"spread": float("nan")}, "spread = nan must be finite"),
    ]:
        raises(re.escape(message), search.cross_entropy, evaluate, space, 2, 32, **kwargs)
    starts = middle.copy()
    starts[1, 4] = 1.5
    raises(re.escape("starts[1, 4] = 1.5 must be a unit coordinate in [0, 1]"),
           search.gradient_descent, None, space, starts, 4)  # fmt: skip
    raises(re.escape("learning_rate = -1.0 must be > 0.0"), search.gradient_descent, None,
           space, middle, 4, learning_rate=-1.0)  # fmt: skip
