"""lspb_jax: batched, jit-compiled, differentiable LSPB trajectories.

Linear segments with parabolic blends (Craig, *Introduction to Robotics*,
ch. 7): single segments, Craig's via-point method, evaluation at any time, a
real-time reference generator, and a feasibility-preserving parametrization
for gradient-based tuning. Everything is a pure function over pytrees and
works under ``jax.jit``, ``jax.vmap`` and ``jax.grad``. :func:`plan_numpy` and
:func:`evaluate_numpy` run the same arithmetic in NumPy (not under ``jit``), for
forward work where a compile would cost more than the plans.
"""

from lspb_jax import realtime, reparam
from lspb_jax._diagnose import InfeasiblePlanError
from lspb_jax.evaluate import evaluate, evaluate_numpy
from lspb_jax.exact import exact_via_points
from lspb_jax.io import load_plan, save_plan
from lspb_jax.limits import Timing, plan_with_limits, time_optimal, within_limits
from lspb_jax.realtime import RealtimeState
from lspb_jax.realtime import init as realtime_init
from lspb_jax.realtime import step as realtime_step
from lspb_jax.realtime import stream as realtime_stream
from lspb_jax.reparam import (
    accel_bounds,
    accel_bounds_numpy,
    accels_from_params,
    accels_to_params,
    durations_from_params,
    durations_to_params,
)
from lspb_jax.sample import Sample
from lspb_jax.segment import blend_time, lspb, min_accel
from lspb_jax.via import Plan, plan, plan_checked, plan_numpy

__all__ = [
    "InfeasiblePlanError",
    "Plan",
    "RealtimeState",
    "Sample",
    "Timing",
    "accel_bounds",
    "accel_bounds_numpy",
    "accels_from_params",
    "accels_to_params",
    "blend_time",
    "durations_from_params",
    "durations_to_params",
    "evaluate",
    "evaluate_numpy",
    "exact_via_points",
    "load_plan",
    "lspb",
    "min_accel",
    "plan",
    "plan_checked",
    "plan_numpy",
    "plan_with_limits",
    "realtime",
    "realtime_init",
    "realtime_step",
    "realtime_stream",
    "reparam",
    "save_plan",
    "time_optimal",
    "within_limits",
]

__version__ = "0.1.0"
