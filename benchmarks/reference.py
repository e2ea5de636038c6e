"""An independent float64 NumPy reference for LSPB planning and sampling.

Written from docs/ERRATA.md's equations literally, one joint at a time, in Craig's
signed form (a_1 = SGN(q_2 - q_1)|a_1|, a_n = SGN(q_(n-1) - q_n)|a_n|,
t_1 = td - sqrt(td^2 - 2 dq / a_1), ...), without the library's rationalized
roots or anchors. Segment start positions and velocities are *integrated*
forward from the start point, so agreement with the library also shows that
the method ends exactly at the last point. Slow on purpose: plain loops.
"""

from __future__ import annotations

import math

import numpy as np


def sgn(x: float) -> float:
    return float(np.sign(x))


def plan_joint(q, td, accel):
    """One joint: q (n,), td (n-1,), accel (n,) magnitudes.

    Returns dict with blend_times (n,), linear_times (n-1,), velocities (n-1,),
    feasible, segments [(start, duration, q0, v0, a)] in time order.
    """
    n = len(q)
    blend = np.zeros(n)
    vel = np.zeros(n - 1)
    acc = np.zeros(n)
    feasible = True
    if n == 2:
        dq = q[1] - q[0]
        a0, a1 = abs(accel[0]), abs(accel[1])
        c = 1 / (2 * a0) + 1 / (2 * a1)
        disc = td[0] ** 2 - 4 * c * abs(dq)
        if disc < -1e-12 * td[0] ** 2:
            feasible = False
        v = (td[0] - math.sqrt(max(disc, 0.0))) / (2 * c)
        blend[:] = v / a0, v / a1
        vel[0] = sgn(dq) * v
        acc[:] = sgn(dq) * a0, -sgn(dq) * a1
        linear = np.array([td[0] - blend[0] - blend[1]])
    else:
        # first segment
        dq = q[1] - q[0]
        a = sgn(dq) * abs(accel[0])
        acc[0] = a
        if dq == 0:
            blend[0] = 0.0
        else:
            arg = td[0] ** 2 - 2 * dq / a
            if arg < -1e-12 * td[0] ** 2:
                feasible = False
            blend[0] = td[0] - math.sqrt(max(arg, 0.0))
        vel[0] = dq / (td[0] - blend[0] / 2)
        # last segment
        dq = q[-1] - q[-2]
        a = sgn(q[-2] - q[-1]) * abs(accel[-1])
        acc[-1] = a
        if dq == 0:
            blend[-1] = 0.0
        else:
            arg = td[-1] ** 2 + 2 * dq / a
            if arg < -1e-12 * td[-1] ** 2:
                feasible = False
            blend[-1] = td[-1] - math.sqrt(max(arg, 0.0))
        vel[-1] = dq / (td[-1] - blend[-1] / 2)
        for k in range(1, n - 2):
            vel[k] = (q[k + 1] - q[k]) / td[k]
        for k in range(1, n - 1):
            dv = vel[k] - vel[k - 1]
            a = sgn(dv) * abs(accel[k])
            acc[k] = a
            blend[k] = 0.0 if dv == 0 else dv / a
        linear = np.zeros(n - 1)
        for k in range(n - 1):
            before = blend[k] if k == 0 else blend[k] / 2
            after = blend[k + 1] if k + 1 == n - 1 else blend[k + 1] / 2
            linear[k] = td[k] - before - after
    if np.any(linear < -1e-12 * td):
        feasible = False
    # Segments in time order, integrated forward from rest at q[0].
    segments = []
    time, pos, v = 0.0, float(q[0]), 0.0
    for k in range(n):
        pieces = [(blend[k], acc[k])]
        if k < n - 1:
            pieces.append((max(linear[k], 0.0), 0.0))
        for dur, a in pieces:
            segments.append((time, dur, pos, v, a))
            pos += v * dur + 0.5 * a * dur * dur
            v += a * dur
            time += dur
    return dict(
        blend_times=blend,
        linear_times=linear,
        velocities=vel,
        accels=acc,
        feasible=feasible,
        segments=segments,
        duration=float(np.sum(td)),
        end=(pos, v),
    )


def sample_joint(joint, q_first, q_last, t):
    """Position, velocity, acceleration of one planned joint at time t."""
    if t < 0:
        return q_first, 0.0, 0.0
    if t >= joint["duration"]:
        return q_last, 0.0, 0.0
    current = joint["segments"][0]
    for segment in joint["segments"]:
        if segment[0] <= t:
            current = segment
    start, _, pos, v, a = current
    u = t - start
    return pos + v * u + 0.5 * a * u * u, v + a * u, a


def plan(points, durations, accels):
    """Batched wrapper: points (..., n, J), durations (..., n-1), accels broadcastable."""
    points = np.asarray(points, np.float64)
    durations = np.asarray(durations, np.float64)
    batch = np.broadcast_shapes(points.shape[:-2], durations.shape[:-1])
    n, joints = points.shape[-2:]
    points = np.broadcast_to(points, (*batch, n, joints))
    durations = np.broadcast_to(durations, (*batch, n - 1))
    accels = np.broadcast_to(np.asarray(accels, np.float64), (*batch, n, joints))
    out = np.empty(batch + (joints,), dtype=object)
    for index in np.ndindex(*batch):
        for j in range(joints):
            out[index + (j,)] = plan_joint(
                points[index][:, j], durations[index], accels[index][:, j]
            )
    return out, points


def evaluate(planned, points, t):
    """Samples (..., T, J) of q, qd, qdd; t is (T,)."""
    batch, joints = planned.shape[:-1], planned.shape[-1]
    out = np.zeros((3, *batch, len(t), joints))
    for index in np.ndindex(*batch):
        for j in range(joints):
            joint = planned[index + (j,)]
            for i, time in enumerate(t):
                out[(slice(None), *index, i, j)] = sample_joint(
                    joint, points[index][0, j], points[index][-1, j], float(time)
                )
    return out


def field(planned, name):
    """Stack one per-joint array field into (..., k, J)."""
    batch, joints = planned.shape[:-1], planned.shape[-1]
    first = np.asarray(planned.reshape(-1)[0][name])
    out = np.zeros((*batch, *first.shape, joints))
    for index in np.ndindex(*batch):
        for j in range(joints):
            out[(*index, ..., j)] = planned[index + (j,)][name]
    return out


def feasible_accels(points, durations, factors, blend_fraction=0.5):
    """Accelerations guaranteed feasible: factors (>= 1) times sufficient bounds.

    Independent of the library: for n = 2 the bound 4|dq|/td^2; for n >= 3 the
    end blends at most rho*td long, the interior blends at most rho times the
    shorter neighbouring duration (given the end accelerations).
    """
    points = np.asarray(points, np.float64)
    durations = np.asarray(durations, np.float64)
    factors = np.broadcast_to(np.asarray(factors, np.float64), points.shape)
    out = np.zeros(points.shape)
    n = points.shape[-2]
    rho = blend_fraction
    for index in np.ndindex(*points.shape[:-2]):
        q, td, f = points[index], durations[index], factors[index]
        for j in range(points.shape[-1]):
            if n == 2:
                bound = 4 * abs(q[1, j] - q[0, j]) / td[0] ** 2
                out[index][:, j] = bound * f[:, j] + 1e-3
                continue
            a = np.zeros(n)
            for k, seg in ((0, 0), (n - 1, n - 2)):
                dq = abs(q[seg + 1, j] - q[seg, j])
                a[k] = 2 * dq / (td[seg] ** 2 * rho * (2 - rho)) * f[k, j] + 1e-3
            joint = plan_joint(q[:, j], td, np.where(a > 0, a, 1.0))
            v = joint["velocities"]
            for k in range(1, n - 1):
                a[k] = abs(v[k] - v[k - 1]) / (rho * min(td[k - 1], td[k])) * f[k, j] + 1e-3
            out[index][:, j] = a
    return out
