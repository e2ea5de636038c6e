"""Forward rollouts on C MuJoCo threads: the ``"mujoco"`` backend.

The same control law as :func:`mjx_hand.rollout` (:mod:`mjx_hand.control`),
on the CPU model, with no compile and no gradient:

- the reference at every control tick comes from one batched
  :func:`lspb_jax.evaluate_numpy` over the ticks' start times (the arithmetic of
  :func:`lspb_jax.evaluate`, in NumPy: nothing to compile);
- the actuator targets (with velocity feed-forward where it is on) and the
  palm's lift (a mocap trajectory) become open-loop controls, held over each
  tick's substeps;
- :func:`mujoco.rollout.rollout` runs the physics, every batch element on a
  thread pool, and returns each step's state and sensors.

It records what :class:`~mjx_hand.Rollout` holds, at the same frames and in
the same sense as the MJX rollout: joints and the object's pose after the
frame's last physics step; fingertip sites, the palm, the fingertip-object
normal forces and the actuator forces as computed inside that step (from
sensors added to a copy of the hand's spec: ``framepos``, ``actuatorfrc``
and one ``contact`` sensor per fingertip body and the object). A contact
sensor sums its fingertip's strongest :data:`CONTACT_SLOTS` contacts; where
a recorded frame has more (a fingertip of several geoms, box against box),
the batch is simulated again with as many slots as the most found, and the
hand keeps that width for later calls, so every contact is summed, as on MJX.

Divergence: an element whose state turns non-finite, whose speed exceeds
``max_speed``, or that MuJoCo resets after an instability (its time jumps
back), is flagged from that tick on and its recorded frames hold the last
good tick, as in the MJX rollout.

Dimensions: ``B`` batch, ``K`` recorded frames, ``J`` actuated joints, ``F``
fingertips.
"""

from __future__ import annotations

import atexit
import collections
import concurrent.futures
import functools
import os
import threading
from typing import NamedTuple

import mujoco
import mujoco.rollout
import numpy as np

import lspb_jax
from mjx_hand import _checks, control
from mjx_hand.model import Hand
from mjx_hand.objects import Objects, check_variants, object_models, start_qpos
from mjx_hand.rollout import Rollout

CONTACT_SLOTS = 4
"""Contacts per fingertip that the force sensor sums at first (the strongest ones);
widened for a hand whose fingertips make more (see the module doc)."""
_CONDATA = 4  # a contact slot's values: found (the count of all matches), then the force (3)
_REDUCE_MAXFORCE = 2  # a contact sensor's reduce="maxforce" (none 0, mindist 1, netforce 3)


class _Recorder(NamedTuple):
    """The hand's CPU model with recording sensors, and where they sit in ``sensordata``."""

    model: mujoco.MjModel
    spec: mujoco.MjSpec
    """The spec ``model`` was compiled from (object variants are edits of it)."""
    fingertips: slice
    palm: slice
    actuator_force: slice
    contacts: slice
    contact_tips: tuple
    """The fingertip each contact sensor counts for (one per pair of a fingertip's and the
    object's rigid parts' bodies: :func:`_contact_pairs`)."""


class _Pool(NamedTuple):
    """A persistent ``mujoco.rollout`` thread pool, used under ``lock``: its threads start
    once, not at every call (the pool does not depend on the model)."""

    rollout: mujoco.rollout.Rollout
    lock: threading.Lock


_POOLS: dict = {}  # threads -> _Pool; closed at exit
_DATAS: collections.OrderedDict = collections.OrderedDict()  # (signature, threads) -> [MjData]
_KEPT_DATAS = 2  # sets of MjData kept between calls (the latest models' sizes)
_POOLS_LOCK, _DATAS_LOCK = threading.Lock(), threading.Lock()


def _pool(num_threads: int) -> _Pool:
    with _POOLS_LOCK:
        if num_threads not in _POOLS:
            _POOLS[num_threads] = _Pool(
                mujoco.rollout.Rollout(nthread=num_threads), threading.Lock()
            )
        return _POOLS[num_threads]


def _datas(m: mujoco.MjModel, num_threads: int) -> list:
    """An ``MjData`` per thread for models of ``m``'s size signature (call under the pool's
    lock): the latest few sets are kept, so a repeated call allocates none."""
    key = (int(m.signature), num_threads)
    with _DATAS_LOCK:
        if key in _DATAS:
            _DATAS.move_to_end(key)
        else:
            _DATAS[key] = [mujoco.MjData(m) for _ in range(num_threads)]
            while len(_DATAS) > _KEPT_DATAS:
                _DATAS.popitem(last=False)
        return _DATAS[key]


@atexit.register
def _close_pools() -> None:
    with _POOLS_LOCK:
        for pool in _POOLS.values():
            with pool.lock:
                pool.rollout.close()
        _POOLS.clear()
    with _DATAS_LOCK:
        _DATAS.clear()


def threads() -> int:
    """Threads the ``"mujoco"`` backend runs on: the CPUs this process may use."""
    try:
        return len(os.sched_getaffinity(0))
    except AttributeError:  # not Linux
        return os.cpu_count() or 1


def cpu_rollout(
    hand: Hand,
    plan: lspb_jax.Plan,
    *,
    ctrl_dt: float = 0.01,
    horizon: float | None = None,
    stride: int = 1,
    velocity_feedforward: bool = False,
    lift_height: float = 0.0,
    lift_start: float | None = None,
    lift_duration: float = 0.5,
    max_speed: float = 100.0,
    qpos=None,
    chunk_size: int | None = None,
    num_threads: int | None = None,
    reference=None,
    objects: Objects | None = None,
    planned_lift: bool = False,
) -> Rollout:
    """Roll out a batch of plans on C MuJoCo (arguments as :func:`mjx_hand.rollout`).

    Args:
      chunk_size: elements per call of ``mujoco.rollout`` (default: what
        128 MiB of recorded steps holds); the next chunk runs while the last
        one is recorded.
      num_threads: threads (default :func:`threads`).
      reference: optional ``(q, qd)``, each ``(..., ticks, J)``: the plan
        evaluated at every tick's start (:func:`mjx_hand.control.tick_times`),
        when the caller has it already (default: computed here).

    Returns:
      :class:`~mjx_hand.Rollout` of NumPy float64 arrays.

    Raises:
      ValueError: as :func:`mjx_hand.rollout`, and for a hand without its spec
        (made by ``Hand.from_model`` without ``spec=``).
    """
    control.check_plan(hand, plan.num_joints, planned_lift)
    control.check_points(hand, plan.points)
    if objects is not None and qpos is not None:
        raise ValueError("pass qpos or objects, not both (each variant has its own qpos0)")
    durations = np.asarray(plan.duration)
    config = control.make_config(
        hand,
        float(np.max(durations)),
        ctrl_dt=ctrl_dt,
        horizon=horizon,
        stride=stride,
        velocity_feedforward=velocity_feedforward,
        lift_height=lift_height,
        lift_start=lift_start,
        lift_duration=lift_duration,
        remat=False,
        differentiable=False,
        max_speed=max_speed,
        planned_lift=planned_lift,
    )
    batch = plan.batch_shape
    flat = lspb_jax.Plan(*(np.asarray(x).reshape(-1, *x.shape[len(batch) :]) for x in plan))
    count = flat.points.shape[0]
    if reference is not None:
        reference = tuple(np.asarray(x).reshape(count, config.num_ticks, -1) for x in reference)
    num_threads = threads() if num_threads is None else _checks.integer("num_threads", num_threads)
    if chunk_size is not None:
        chunk_size = _checks.integer("chunk_size", chunk_size)
    slots = _contact_slots(hand)
    while True:
        records = _simulate(
            hand, flat, config, qpos, reference, objects, slots, num_threads, chunk_size
        )
        if records.max_found <= slots:
            break
        # A recorded frame's fingertip touched the object at more points than the
        # sensors hold: simulate again, with room for all (the physics is the same).
        slots = _widen_contact_slots(hand, records.max_found)
    out = records.as_rollout(config)
    return Rollout(out.time, *(x.reshape((*batch, *x.shape[1:])) for x in out[1:]))


def _simulate(hand, flat, config, qpos, reference, objects, slots, num_threads, chunk_size):
    """:func:`cpu_rollout`'s physics and recording of a flat batch, with contact sensors
    of ``slots`` slots; the ``_Records``."""
    recorder = _recorder(hand, slots)
    m = recorder.model
    count = flat.points.shape[0]
    models = variant_models(hand, objects, count, slots)
    initial, controls, spec, q_ref = open_loop_inputs(
        hand, flat, config, qpos, reference, models=None if objects is None else models
    )
    nstep = config.num_ticks * config.substeps
    if chunk_size is None:  # two chunks are alive at once: one recorded, one running
        values = cpu_values_per_step(hand, slots)
        chunk_size = max(num_threads, int(2**27 // (8 * nstep * values)))
    records = _Records.empty(hand, config, count)
    pool = _pool(num_threads)
    chunks = [(begin, min(begin + chunk_size, count)) for begin in range(0, count, chunk_size)]

    def physics(begin, end):
        steps = np.repeat(controls[begin:end], config.substeps, axis=1)
        with pool.lock:
            return pool.rollout.rollout(
                models[begin:end],
                _datas(models[begin], num_threads),
                initial[begin:end],
                steps,
                control_spec=spec,
                initial_warmstart=np.zeros((end - begin, m.nv)),
            )

    # mujoco.rollout releases the GIL: the next chunk's physics runs on the pool while
    # this thread records the last one, so the threads do not wait for the recording.
    with concurrent.futures.ThreadPoolExecutor(max_workers=1) as runner:
        pending = runner.submit(physics, *chunks[0]) if chunks else None
        for k, (begin, end) in enumerate(chunks):
            state, sensors = pending.result()
            if k + 1 < len(chunks):
                pending = runner.submit(physics, *chunks[k + 1])
            records.fill(
                slice(begin, end),
                hand,
                recorder,
                config,
                initial[begin:end],
                flat.points[begin:end, 0, : hand.num_joints],
                state,
                sensors,
                q_ref[begin:end],
                models[begin:end],
            )
            del state, sensors
    return records


class OpenLoop(NamedTuple):
    """What ``mujoco.rollout`` is given for a flat batch of ``B`` plans."""

    initial: np.ndarray
    """(B, nstate) full physics states: the plans' first points, at rest."""
    controls: np.ndarray
    """(B, ticks, ncontrol) each tick's ctrl (nu), mocap positions (3 nmocap), then mocap
    orientations (4 nmocap: keyframe 0's)."""
    control_spec: int
    """The mjtState bits of a control vector."""
    q_ref: np.ndarray
    """(B, ticks, J) the joints' reference at every tick's start [rad]."""


def open_loop_inputs(
    hand: Hand,
    plan: lspb_jax.Plan,
    config: control.Config,
    qpos=None,
    reference=None,
    models=None,
) -> OpenLoop:
    """The control law as open-loop inputs, for a plan with one batch dimension
    (``reference``: its ``(q, qd)`` at the ticks, if already evaluated; ``models``:
    each element's model, started as :func:`~mjx_hand.objects.start_qpos` says, default the hand's)."""
    m = hand.mj_model
    J = hand.num_joints
    B = plan.points.shape[0]
    ticks = control.tick_times(config, plan.points.dtype)
    if reference is None:  # the reference at every tick's start, for the whole batch at once
        host = lspb_jax.Plan(*(np.asarray(x) for x in plan))
        sample = lspb_jax.evaluate_numpy(host, ticks)
        reference = (sample.q, sample.qd)
    planned = np.asarray(reference[0], np.float64)  # (B, ticks, J [+ 1])
    q_ref = planned[..., :J]
    target = control.actuator_target(
        q_ref,
        np.asarray(reference[1], np.float64)[..., :J],
        tuple(np.asarray(g, np.float64) for g in control.position_gains(hand)),
        config.velocity_feedforward,
    )
    spec = int(mujoco.mjtState.mjSTATE_CTRL)
    if m.nmocap:  # mocap poses are not in the physics state: mujoco.rollout resets them
        spec |= int(mujoco.mjtState.mjSTATE_MOCAP_POS) | int(mujoco.mjtState.mjSTATE_MOCAP_QUAT)
    controls = np.zeros((B, config.num_ticks, m.nu + 7 * m.nmocap))
    controls[..., : m.nu] = hand.ctrl0  # what the plan does not drive holds keyframe 0's
    controls[..., hand.actuator_ids] = target
    if m.nmocap:
        mocap = np.broadcast_to(hand.mocap_pos0, (B, config.num_ticks, m.nmocap, 3)).copy()
        if config.planned_lift:
            mocap[..., hand.palm_mocap_id, 2] += planned[..., J]
        elif hand.palm_mocap_id is not None and config.lift_height:
            mocap[..., hand.palm_mocap_id, 2] += control.lift(
                ticks.astype(np.float64)[None],
                config,
                np.asarray(plan.duration, np.float64)[:, None],
            )
        controls[..., m.nu : m.nu + 3 * m.nmocap] = mocap.reshape(B, config.num_ticks, -1)
        controls[..., m.nu + 3 * m.nmocap :] = np.reshape(hand.mocap_quat0, -1)
    if models is None:
        base = np.asarray(hand.qpos0 if qpos is None else qpos, np.float64)[None]
    else:
        base = np.stack([start_qpos(hand, model) for model in models])
    initial = _initial_states(hand, m, np.asarray(plan.points)[:, 0, :J], base)
    return OpenLoop(initial, controls, spec, q_ref)


def cpu_values_per_step(hand: Hand, slots: int | None = None) -> int:
    """Float64 values one element keeps per physics step: state, sensors and controls
    (``slots``: the contact sensors' width, default the hand's now)."""
    m = _recorder(hand, _contact_slots(hand) if slots is None else slots).model
    state = mujoco.mj_stateSize(m, mujoco.mjtState.mjSTATE_FULLPHYSICS)
    return int(state + m.nsensordata + m.nu + 7 * m.nmocap)


class _Records:
    """Recorded frames of a batch, filled chunk by chunk."""

    def __init__(self, arrays: dict, diverged: np.ndarray):
        self.arrays = arrays
        self.diverged = diverged
        self.max_found = 0
        """The most contacts one contact sensor (a fingertip's body and an object's) found
        in a recorded frame."""

    @classmethod
    def empty(cls, hand: Hand, config: control.Config, count: int) -> _Records:
        K, J, F = config.num_frames, hand.num_joints, hand.num_fingertips
        shapes = {
            "q": (J,),
            "qd": (J,),
            "q_ref": (J,),
            "fingertips": (F, 3),
            "object_pos": (3,),
            "object_quat": (4,),
            "palm_pos": (3,),
            "contact_force": (F,),
            "tracking_error": (),
            "effort": (),
        }
        arrays = {name: np.zeros((count, K, *shape)) for name, shape in shapes.items()}
        return cls(arrays, np.zeros(count, bool))

    def fill(
        self, rows, hand, recorder, config, initial, first_points, state, sensors, q_ref, models
    ):
        """Record one chunk: ``state`` (b, steps, nstate), ``sensors`` (b, steps, nsensordata),
        from ``initial`` (b, nstate) states at the plans' ``first_points`` (b, J)."""
        m = recorder.model
        size = functools.partial(mujoco.mj_stateSize, m)
        qpos_at = size(mujoco.mjtState.mjSTATE_TIME)
        qvel_at = qpos_at + m.nq
        # Only each tick's last step is read: views of those steps (no copy).
        last = slice(config.substeps - 1, None, config.substeps)
        tick_state, tick_sensors = state[:, last], sensors[:, last]  # (b, ticks, ...)
        qpos = tick_state[..., qpos_at:qvel_at]
        qvel = tick_state[..., qvel_at : qvel_at + m.nv]

        # A tick is bad when its last step's state is non-finite or too fast, or
        # when the time went back (MuJoCo reset the data after an instability).
        expected = (np.arange(config.num_ticks) + 1) * config.substeps * m.opt.timestep
        finite = np.all(np.isfinite(qpos), -1) & np.all(np.isfinite(qvel), -1)
        fast = np.max(np.abs(qvel), axis=-1) > config.max_speed  # NaN: not finite, above
        reset = np.abs(tick_state[..., 0] - expected) > 0.5 * m.opt.timestep
        bad = ~finite | fast | reset  # (b, ticks)
        first_bad = np.where(bad.any(-1), bad.argmax(-1), config.num_ticks)
        self.diverged[rows] = bad.any(-1)

        # Each frame's last tick, or the last good tick before the first bad one.
        frame_ticks = (np.arange(config.num_frames) + 1) * config.stride - 1  # (K,)
        good_tick = np.minimum(frame_ticks[None, :], first_bad[:, None] - 1)  # (b, K), -1: none
        at = (np.arange(len(good_tick))[:, None], np.maximum(good_tick, 0))
        frame_state, frame_sensors = tick_state[at], tick_sensors[at]  # (b, K, ...)
        frame_qpos = frame_state[..., qpos_at:qvel_at]
        frame_qvel = frame_state[..., qvel_at : qvel_at + m.nv]
        if np.any(good_tick < 0):  # bad from the first tick: the initial state's record
            frame_qpos, frame_qvel, frame_sensors = _initial_records(
                models,
                hand,
                initial,
                first_points,
                good_tick < 0,
                (frame_qpos, frame_qvel, frame_sensors),
            )

        a = self.arrays
        a["q"][rows] = frame_qpos[..., hand.qpos_ids]
        a["qd"][rows] = frame_qvel[..., hand.dof_ids]
        a["q_ref"][rows] = q_ref[:, frame_ticks]
        F = hand.num_fingertips
        a["fingertips"][rows] = frame_sensors[..., recorder.fingertips].reshape(
            *good_tick.shape, F, 3
        )
        a["palm_pos"][rows] = frame_sensors[..., recorder.palm]
        if hand.object_qpos_address is not None:
            o = hand.object_qpos_address
            a["object_pos"][rows] = frame_qpos[..., o : o + 3]
            a["object_quat"][rows] = frame_qpos[..., o + 3 : o + 7]
        else:
            a["object_quat"][rows, ..., 0] = 1.0
        if recorder.contacts.stop > recorder.contacts.start:  # else no object: zeros
            P = len(recorder.contact_tips)
            slots = (recorder.contacts.stop - recorder.contacts.start) // (P * _CONDATA)
            contacts = frame_sensors[..., recorder.contacts].reshape(
                *good_tick.shape, P, slots, _CONDATA
            )
            normal = contacts[..., 1].sum(-1)  # (found, normal, t1, t2) per slot: (b, K, P)
            force = np.zeros((*good_tick.shape, F))
            for p, f in enumerate(recorder.contact_tips):  # each fingertip's pairs
                force[..., f] += normal[..., p]
            a["contact_force"][rows] = force
            self.max_found = max(self.max_found, int(contacts[..., 0, 0].max(initial=0)))
        a["tracking_error"][rows] = np.max(np.abs(a["q"][rows] - a["q_ref"][rows]), axis=-1)
        a["effort"][rows] = np.sum(np.square(frame_sensors[..., recorder.actuator_force]), axis=-1)

    def as_rollout(self, config: control.Config) -> Rollout:
        a = self.arrays
        return Rollout(
            config.frame_times(),
            a["q"],
            a["qd"],
            a["q_ref"],
            a["fingertips"],
            a["object_pos"],
            a["object_quat"],
            a["palm_pos"],
            a["contact_force"],
            a["tracking_error"],
            a["effort"],
            self.diverged.copy(),
        )


def _initial_states(hand: Hand, m: mujoco.MjModel, first_points, base) -> np.ndarray:
    """(B, nstate) full physics states: the plan's first point, at rest (as the MJX rollout),
    from ``base`` (1 or B, nq) configurations."""
    # hand.full_qpos in NumPy (no JAX dispatch here): coupled joints follow their drivers.
    full = np.broadcast_to(base, (len(first_points), base.shape[-1])).copy()  # (B, nq)
    full[:, hand.qpos_ids] = first_points
    hand.follow_couplings(full)
    d = mujoco.MjData(m)
    d.mocap_pos[:], d.mocap_quat[:] = hand.mocap_pos0, hand.mocap_quat0
    spec = mujoco.mjtState.mjSTATE_FULLPHYSICS
    template = np.zeros(mujoco.mj_stateSize(m, spec))
    mujoco.mj_getState(m, d, template, spec)
    states = np.broadcast_to(template, (len(full), len(template))).copy()
    at = mujoco.mj_stateSize(m, mujoco.mjtState.mjSTATE_TIME)
    states[:, at : at + m.nq] = full
    return states


def _initial_records(models, hand, initial, first_points, none_good, frames):
    """Frames of elements bad from their first tick: the initial state's forward pass
    (qpos at the plan's first point, at rest, actuators at that point), as in MJX."""
    spec = mujoco.mjtState.mjSTATE_FULLPHYSICS
    frame_qpos, frame_qvel, frame_sensors = (x.copy() for x in frames)
    for b in np.flatnonzero(none_good.any(-1)):
        m = models[b]
        d = mujoco.MjData(m)
        mujoco.mj_resetData(m, d)
        mujoco.mj_setState(m, d, initial[b], spec)
        d.ctrl[:] = hand.ctrl0  # as the MJX rollout starts
        d.ctrl[hand.actuator_ids] = first_points[b]
        d.mocap_pos[:], d.mocap_quat[:] = hand.mocap_pos0, hand.mocap_quat0
        mujoco.mj_forward(m, d)
        mask = none_good[b]
        frame_qpos[b, mask] = d.qpos
        frame_qvel[b, mask] = d.qvel
        frame_sensors[b, mask] = d.sensordata
    return frame_qpos, frame_qvel, frame_sensors


_WIDER_SLOTS: dict = {}  # hand -> its contact sensors' width, where CONTACT_SLOTS was too few


def _contact_slots(hand: Hand) -> int:
    return _WIDER_SLOTS.get(hand, CONTACT_SLOTS)


def _widen_contact_slots(hand: Hand, found: int) -> int:
    """Remember that ``hand``'s fingertips need ``found`` slots (a few hands at most)."""
    if len(_WIDER_SLOTS) >= 8:
        _WIDER_SLOTS.pop(next(iter(_WIDER_SLOTS)))
    _WIDER_SLOTS[hand] = found
    return found


def _sensor_target_name(spec: mujoco.MjSpec, kind: mujoco.mjtObj, i: int) -> str:
    """The name of ``spec``'s element ``i`` of ``kind`` (site, body or actuator), which a
    sensor needs: one is given to an unnamed element (its id makes it unique)."""
    elements = {
        mujoco.mjtObj.mjOBJ_SITE: spec.sites,
        mujoco.mjtObj.mjOBJ_BODY: spec.bodies,
        mujoco.mjtObj.mjOBJ_ACTUATOR: spec.actuators,
    }[kind]
    element = next(e for e in elements if e.id == i)
    if not element.name:
        element.name = f"mjx_hand_recorded_{kind.name[6:].lower()}_{i}"
    return element.name


@functools.lru_cache(maxsize=8)
def _recorder(hand: Hand, slots: int) -> _Recorder:
    """The hand's model with the sensors the recording reads (physics unchanged), each
    contact sensor summing up to ``slots`` contacts."""
    if hand.spec is None:
        raise ValueError(
            "the 'mujoco' backend adds recording sensors to the hand's MjSpec, and this hand "
            "has none (made by Hand.from_model without spec=): load it with Hand.load(...)"
        )
    _check_fingertip_flexes(hand)
    spec = hand.spec.copy()
    m0 = hand.mj_model
    name = functools.partial(_sensor_target_name, spec)
    start = m0.nsensordata
    for s in hand.fingertip_site_ids:
        spec.add_sensor(
            type=mujoco.mjtSensor.mjSENS_FRAMEPOS,
            objtype=mujoco.mjtObj.mjOBJ_SITE,
            objname=name(mujoco.mjtObj.mjOBJ_SITE, int(s)),
        )
    spec.add_sensor(
        type=mujoco.mjtSensor.mjSENS_FRAMEPOS,
        objtype=mujoco.mjtObj.mjOBJ_XBODY,
        objname=name(mujoco.mjtObj.mjOBJ_BODY, hand.palm_body_id),
    )
    for a in range(m0.nu):
        spec.add_sensor(
            type=mujoco.mjtSensor.mjSENS_ACTUATORFRC,
            objtype=mujoco.mjtObj.mjOBJ_ACTUATOR,
            objname=name(mujoco.mjtObj.mjOBJ_ACTUATOR, a),
        )
    # Contact with the object only (none without an object: zeros, as on MJX).
    pairs = _contact_pairs(m0, hand) if hand.object_body_id is not None else []
    for _, tip_body, object_body in pairs:
        sensor = spec.add_sensor(
            type=mujoco.mjtSensor.mjSENS_CONTACT,
            objtype=mujoco.mjtObj.mjOBJ_BODY,
            objname=name(mujoco.mjtObj.mjOBJ_BODY, tip_body),
        )
        sensor.reftype = mujoco.mjtObj.mjOBJ_BODY
        sensor.refname = name(mujoco.mjtObj.mjOBJ_BODY, object_body)
        # data = found | force (bits of mjtConDataField), the strongest ``slots`` contacts.
        sensor.intprm[0] = (1 << int(mujoco.mjtConDataField.mjCONDATA_FOUND)) | (
            1 << int(mujoco.mjtConDataField.mjCONDATA_FORCE)
        )
        sensor.intprm[1] = _REDUCE_MAXFORCE
        sensor.intprm[2] = slots
    m = spec.compile()
    F, nu = hand.num_fingertips, m0.nu
    fingertips = slice(start, start + 3 * F)
    palm = slice(fingertips.stop, fingertips.stop + 3)
    actuator_force = slice(palm.stop, palm.stop + nu)
    contacts = slice(actuator_force.stop, actuator_force.stop + _CONDATA * slots * len(pairs))
    if contacts.stop != m.nsensordata:
        raise RuntimeError(
            f"recording sensors take {m.nsensordata - start} values, expected {contacts.stop - start}"
        )
    contact_tips = tuple(f for f, _, _ in pairs)
    return _Recorder(m, spec, fingertips, palm, actuator_force, contacts, contact_tips)


def _check_fingertip_flexes(hand: Hand) -> None:
    """A ValueError for a flex on a fingertip's rigid part (a vertex on a body welded to the
    fingertip's) that can touch the object: a flex's contacts have no geom, and the contact
    sensors that record a fingertip's force read bodies' geoms only, so they would be
    left out."""
    m = hand.mj_model
    if not m.nflex or hand.object_body_id is None:
        return
    weld = m.body_weldid
    object_geoms = np.flatnonzero(weld[m.geom_bodyid] == weld[hand.object_body_id])
    for f in range(m.nflex):
        first = int(m.flex_vertadr[f])
        bodies = {int(weld[b]) for b in m.flex_vertbodyid[first : first + m.flex_vertnum[f]]}
        tips = [i for i, b in enumerate(hand.fingertip_body_ids) if int(weld[b]) in bodies]
        touches = any(
            (m.flex_contype[f] & m.geom_conaffinity[g])
            or (m.geom_contype[g] & m.flex_conaffinity[f])
            for g in object_geoms
        )
        if tips and touches:
            flex = mujoco.mj_id2name(m, mujoco.mjtObj.mjOBJ_FLEX, f) or f"#{f}"
            raise ValueError(
                f"flex {flex!r} is on fingertip {hand.fingertip_names[tips[0]]!r} and can touch "
                "the object: C MuJoCo's recording reads the contacts of the fingertip's geoms "
                "only, so a fingertip force would leave the flex's out; give the flex "
                '<contact contype="0" conaffinity="0"/>, or grasp with geoms'
            )


def _contact_pairs(m: mujoco.MjModel, hand: Hand) -> list[tuple[int, int, int]]:
    """``(fingertip, body, object body)`` for each pair of bodies whose contacts count for a
    fingertip: a body of the fingertip body's rigid part (the bodies welded to it, MuJoCo's
    ``body_weldid``) and one of the object's, each with geoms (as the MJX rollout counts)."""
    weld = m.body_weldid
    has_geoms = np.bincount(m.geom_bodyid, minlength=m.nbody) > 0
    part = lambda b: [int(x) for x in np.flatnonzero((weld == weld[b]) & has_geoms)]  # noqa: E731
    object_parts = part(hand.object_body_id)
    return [
        (f, tip, obj)
        for f, b in enumerate(hand.fingertip_body_ids)
        for tip in part(int(b))
        for obj in object_parts
    ]


@functools.lru_cache(maxsize=8)
def _variant_models(hand: Hand, key, slots: int) -> tuple:
    """The recording model of each object variant (``key``: the variants' arrays as bytes)."""
    return tuple(object_models(hand, Objects.from_key(key), spec=_recorder(hand, slots).spec))


def variant_models(hand: Hand, objects: Objects | None, count: int, slots: int) -> list:
    """``count`` recording models (contact sensors of ``slots`` slots): the hand's, or
    element ``b``'s variant ``b % M``."""
    if objects is None:
        return [_recorder(hand, slots).model] * count
    check_variants(objects, count)
    models = _variant_models(hand, objects.key(), slots)
    return list(models) * (count // objects.count)
