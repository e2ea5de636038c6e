"""tune's options on a plan-only objective (no MJX: fast): what is frozen stays, ranges hold,
clipping is per element, and via points move only inside their range."""

import types

import numpy as np
import optax
import pytest
from plan_objective import PlanCost

import lspb_jax
from mjx_hand.tune import tune

START_DURATIONS = np.array([[0.9, 1.0], [0.8, 0.7]], np.float32)
START_ACCELS = np.full((2, 3, 3), 20.0, np.float32)
QUIET = dict(progress=False)


def test_frozen_accels_keep_their_parameters():
    objective = PlanCost()
    points = np.broadcast_to(objective.points, START_ACCELS.shape)
    start = lspb_jax.accels_to_params(points, START_DURATIONS, START_ACCELS)
    result = tune(objective, START_DURATIONS, START_ACCELS, steps=5, tune_accels=False, **QUIET)
    np.testing.assert_array_equal(result.params["accel"], np.asarray(start, np.float32))
    assert not np.allclose(result.durations, START_DURATIONS)  # durations did move


@pytest.mark.parametrize("init_noise", [0.0, 0.5])
def test_frozen_durations_stay(init_noise):
    """Frozen durations keep their start, with random restarts too (init_noise perturbed
    them: 0.4 s became 0.29 s)."""
    objective = PlanCost()
    result = tune(
        objective, START_DURATIONS, START_ACCELS, steps=5, tune_durations=False,
        init_noise=init_noise, **QUIET,
    )  # fmt: skip
    np.testing.assert_allclose(result.durations, START_DURATIONS, rtol=1e-6)
    assert not np.allclose(result.accels, START_ACCELS)  # accelerations did move


def test_init_noise_leaves_frozen_accel_parameters_alone():
    objective = PlanCost()
    points = np.broadcast_to(objective.points, START_ACCELS.shape)
    start = lspb_jax.accels_to_params(points, START_DURATIONS, START_ACCELS)
    result = tune(
        objective, START_DURATIONS, START_ACCELS, steps=3, tune_accels=False, init_noise=0.5,
        **QUIET,
    )  # fmt: skip
    np.testing.assert_array_equal(result.params["accel"], np.asarray(start, np.float32))


@pytest.mark.parametrize("weight, bound", [(50.0, "low"), (-50.0, "high")])
def test_duration_range_holds_against_a_cost_pushing_out(weight, bound):
    low, high = 0.8, 1.2
    objective = PlanCost(duration_weight=weight, effort=0.0)
    result = tune(
        objective, START_DURATIONS, START_ACCELS, steps=60, duration_range=(low, high),
        optimizer=optax.adam(0.5), clip_norm=None, **QUIET,
    )  # fmt: skip
    ratio = result.durations / START_DURATIONS
    assert np.all(ratio >= low * (1 - 1e-6)) and np.all(ratio <= high * (1 + 1e-6)), ratio
    limit = low if bound == "low" else high
    np.testing.assert_allclose(ratio, limit, rtol=2e-2)  # pushed to the bound, not past it


def test_clipping_is_per_element():
    """Element 1's iterates do not depend on element 0, whose gradient is clipped."""
    objective = PlanCost(effort=1.0)
    runs = []
    for first_accel in (20.0, 400.0):  # element 0: mild, then a huge effort gradient
        accels = START_ACCELS.copy()
        accels[0] = first_accel
        runs.append(tune(objective, START_DURATIONS, accels, steps=4, clip_norm=1.0, **QUIET))
    assert np.all(runs[1].history["grad_norm"][:, 0] > 1.0)  # element 0 was clipped
    for name in ("total", "grad_norm"):
        np.testing.assert_array_equal(runs[0].history[name][:, 1], runs[1].history[name][:, 1])
    np.testing.assert_array_equal(runs[0].accels[1], runs[1].accels[1])
    assert not np.array_equal(runs[0].history["total"][:, 0], runs[1].history["total"][:, 0])


def test_tune_points_moves_only_interior_points_within_range():
    point_range = 0.05
    objective = PlanCost(effort=0.0, goal_offset=1.0)  # the goal lies far outside the range
    result = tune(
        objective, START_DURATIONS, START_ACCELS, steps=40, tune_points=True,
        point_range=point_range, optimizer=optax.adam(0.3), **QUIET,
    )  # fmt: skip
    offset = result.points - objective.points
    np.testing.assert_array_equal(offset[:, [0, -1]], 0.0)  # the end points stay
    assert np.all(np.abs(offset[:, 1:-1]) <= point_range * (1 + 1e-6))
    assert np.all(offset[:, 1:-1] > 0.9 * point_range)  # pulled towards the goal, to the edge
    assert np.all(lspb_jax.plan(result.points, result.durations, result.accels).feasible)


def test_tune_points_stay_inside_the_joints_ranges():
    """Point 1's joint 0 sits 0.02 below its range's upper bound (Hand.joint_ranges), and
    the cost pulls it up: it stops at the bound, where a box of +-point_range around it
    let it pass (MuJoCo would have clamped the command); joint 1, far from its bounds,
    reaches the box's edge as before."""

    class Bounded(PlanCost):
        hand = types.SimpleNamespace(
            num_joints=3, joint_ranges=np.array([[-1.0, 0.52], [-1.0, 1.0], [-1.0, 1.0]])
        )

    objective = Bounded(effort=0.0, goal_offset=1.0)
    result = tune(
        objective, START_DURATIONS, START_ACCELS, steps=40, tune_points=True,
        point_range=0.05, optimizer=optax.adam(0.3), **QUIET,
    )  # fmt: skip
    assert np.all(result.points[:, 1, 0] <= np.float32(0.52))
    assert np.all(result.points[:, 1, 0] > 0.51)  # pulled to the bound
    assert np.all(result.points[:, 1, 1] - objective.points[1, 1] > 0.9 * 0.05)


def test_tune_points_moves_only_what_the_objective_allows():
    """An objective's movable_points mask is obeyed: here only joint 0 of point 1."""

    class OneCoordinate(PlanCost):
        def movable_points(self):
            mask = np.zeros(self.points.shape, bool)
            mask[1, 0] = True
            return mask

    objective = OneCoordinate(effort=0.0, goal_offset=1.0)
    result = tune(
        objective, START_DURATIONS, START_ACCELS, steps=20, tune_points=True,
        point_range=0.05, optimizer=optax.adam(0.3), init_noise=0.3, **QUIET,
    )  # fmt: skip
    offset = result.points - objective.points
    assert np.all(offset[:, 1, 0] > 0.04)  # pulled towards the goal
    offset[:, 1, 0] = 0.0
    np.testing.assert_array_equal(offset, 0.0)  # nothing else moved


def test_the_tuning_step_is_traced_once():
    """Five steps, one trace of the step (objective.evaluate runs in Python only when traced).

    The optimizer state used to start unplaced while the step returned it split
    over the batch mesh, so the second step traced and compiled everything again.
    """

    class Counting(PlanCost):
        traces = 0

        def evaluate(self, durations, accels, points):
            Counting.traces += 1
            return super().evaluate(durations, accels, points)

    tune(Counting(), START_DURATIONS, START_ACCELS, steps=5, **QUIET)
    assert Counting.traces == 1


class RippleCost(PlanCost):
    """PlanCost plus a ripple in the total duration whose slope (1.26) is steeper than the
    duration term's (1): a local minimum every 0.2 s."""

    def evaluate(self, durations, accels, points):
        import jax.numpy as jnp

        evaluation = super().evaluate(durations, accels, points)
        ripple = 0.04 * jnp.sin(2 * np.pi / 0.2 * jnp.sum(durations, axis=-1))
        return evaluation._replace(
            cost=evaluation.cost._replace(total=evaluation.cost.total + ripple)
        )

    def fingerprint(self):
        return {**super().fingerprint(), "ripple": True}


def test_perturbations_average_the_gradient_over_a_ripple(tmp_path):
    """Plain Adam stays in the ripple's trough by its start; with perturbations wider than the
    ripple the averaged gradient is the duration term's, and the durations fall towards their
    lower bound. The best returned is a setting that was evaluated (the objective, called
    again, gives its total), and a resumed run draws the same perturbations."""
    objective = RippleCost(effort=0.0)
    options = dict(steps=100, optimizer=optax.adam(0.03), **QUIET)
    plain = tune(objective, START_DURATIONS, START_ACCELS, **options)
    smoothed = tune(objective, START_DURATIONS, START_ACCELS, perturbations=4, sigma=0.6, **options)
    start_sum = START_DURATIONS.sum(-1)
    assert np.all(np.abs(plain.durations.sum(-1) - start_sum) < 0.1)  # within its trough
    assert np.all(smoothed.durations.sum(-1) < start_sum - 0.6)  # lower bound: 0.5 x start
    assert np.all(smoothed.total < plain.total - 0.5)
    again = objective.evaluate(smoothed.durations, smoothed.accels, smoothed.points)
    np.testing.assert_allclose(np.asarray(again.cost.total), smoothed.total, rtol=1e-5)
    assert smoothed.rollouts == 4 * plain.rollouts

    path = str(tmp_path / "ripple.npz")
    kw = dict(perturbations=4, sigma=0.6, checkpoint=path, checkpoint_every=50, **options)
    tune(objective, START_DURATIONS, START_ACCELS, **{**kw, "steps": 50})
    resumed = tune(objective, START_DURATIONS, START_ACCELS, **kw)
    np.testing.assert_array_equal(resumed.history["total"], smoothed.history["total"])
    np.testing.assert_array_equal(resumed.durations, smoothed.durations)
    with pytest.raises(ValueError, match=r"perturbations = 3 must be even"):
        tune(objective, START_DURATIONS, START_ACCELS, perturbations=3, **options)
    with pytest.raises(ValueError, match=r"sigma = -1.0 must be > 0"):
        tune(objective, START_DURATIONS, START_ACCELS, perturbations=2, sigma=-1.0, **options)


class CliffCost(PlanCost):
    """PlanCost whose gradient is NaN (a finite value, ``0 * sqrt`` of a negative number)
    wherever the total duration is below ``edge``: the trap of ``jnp.where`` over sqrt."""

    edge = 1.6

    def evaluate(self, durations, accels, points):
        import jax.numpy as jnp

        evaluation = super().evaluate(durations, accels, points)
        excess = jnp.sum(durations, axis=-1) - self.edge
        trap = 0.0 * jnp.where(excess > 0, jnp.sqrt(excess), 0.0)
        return evaluation._replace(
            cost=evaluation.cost._replace(total=evaluation.cost.total + trap)
        )

    def fingerprint(self):
        return {**super().fingerprint(), "cliff": self.edge}


def test_perturbations_leave_out_a_non_finite_gradient():
    """A perturbation that lands where the cost's gradient is NaN is left out of its
    element's mean: the parameters stay finite and the durations still fall."""
    import jax
    import jax.numpy as jnp

    objective = CliffCost(effort=0.0)
    points = np.broadcast_to(objective.points, START_ACCELS.shape)

    def total(durations):
        return jnp.sum(objective.evaluate(durations, START_ACCELS, points).cost.total)

    below = START_DURATIONS * 0.7  # total durations 1.33 and 1.05, below the edge
    assert not np.all(np.isfinite(np.asarray(jax.grad(total)(below))))  # the trap is there
    start = np.array([[0.9, 1.0], [0.9, 0.95]], np.float32)  # 1.9 and 1.85, above it
    result = tune(
        objective, start, START_ACCELS, steps=30, optimizer=optax.adam(0.05),
        perturbations=4, sigma=1.0, **QUIET,
    )  # fmt: skip
    for name in ("accel", "duration"):
        assert np.all(np.isfinite(result.params[name])), name
    assert np.all(np.isfinite(result.history["grad_norm"]))
    assert np.all(result.durations.sum(-1) < start.sum(-1) - 0.1)


def test_a_non_finite_gradient_without_perturbations_is_zeroed():
    """Without perturbations, an element whose gradient turns NaN (it reached the cliff)
    steps with a zero gradient: its parameters stay finite, and the other element's
    run is the same as alone."""
    objective = CliffCost(effort=0.0)
    start = np.array([[1.0, 1.0], [0.95, 0.75]], np.float32)  # 2.0 and 1.7: above the edge
    result = tune(
        objective, start, START_ACCELS, steps=40, optimizer=optax.adam(0.1), **QUIET
    )  # fmt: skip
    for name in ("accel", "duration"):
        assert np.all(np.isfinite(result.params[name])), name
    assert np.all(np.isfinite(result.history["total"]))
    grad_norm = np.asarray(result.history["grad_norm"])  # (steps, B)
    assert np.all(np.isfinite(grad_norm))
    assert np.any(grad_norm[:, 1] == 0.0)  # element 1 crossed the edge: zeroed there
    alone = tune(
        objective, start[:1], START_ACCELS[:1], steps=40, optimizer=optax.adam(0.1), **QUIET
    )  # fmt: skip
    np.testing.assert_allclose(alone.durations, result.durations[:1], rtol=1e-6)
