"""Render the default grasp on the hand: key frames (PNG), an animated GIF and, if possible, an MP4.

1. The default task (IK via points pre-grasp -> approach -> grasp) and its
   LSPB plan, as in ``experiments/demo.py``.
2. The rollout replayed in CPU MuJoCo (``mj_step``) with the control law of
   :func:`mjx_hand.rollout`: every ``ctrl_dt`` tick the position actuators get
   the plan's reference, and the palm (a mocap body) lifts with the same
   smooth profile; the initial state is the rollout's (``hand.full_qpos``).
3. ``mujoco.Renderer`` draws every k-th tick headless: EGL (a GPU, or Mesa's
   llvmpipe on a CPU machine) or OSMesa. With ``MUJOCO_GL`` unset the script
   probes ``egl`` then ``osmesa`` and uses the first that renders.

Output, in ``<out>/<name>/`` (``name`` defaults to a timestamp; an existing
folder is refused): config.json, metrics.json, env.json, frame_start.png,
frame_contact.png, frame_lifted.png, grasp.gif and grasp.mp4 (only when
``imageio-ffmpeg`` is installed).

    python experiments/render_grasp.py [--quick] [--width 640 --height 480] [--fps 25]
"""

from __future__ import annotations

import argparse
import os
import shutil
import sys
import time
import warnings

import _common
from _images import gl_renderer_name, save_gif, save_mp4, save_png, select_backend

# The test suite's compilation cache (tests/conftest.py), shared with it.
JAX_CACHE = _common.JAX_CACHE


# ---------------------------------------------------------------------------------------------
# the rollout, replayed in CPU MuJoCo


def fingertip_forces(hand, m, d) -> list[float]:
    """Normal contact force [N] between each fingertip's body and the object."""
    import mujoco
    import numpy as np

    tips = [int(b) for b in hand.fingertip_body_ids]
    forces = [0.0] * len(tips)
    wrench = np.zeros(6)
    for i in range(d.ncon):
        contact = d.contact[i]
        if contact.efc_address < 0:
            continue
        bodies = (int(m.geom_bodyid[contact.geom1]), int(m.geom_bodyid[contact.geom2]))
        if hand.object_body_id not in bodies:
            continue
        other = bodies[1] if bodies[0] == hand.object_body_id else bodies[0]
        if other in tips:
            mujoco.mj_contactForce(m, d, i, wrench)
            forces[tips.index(other)] += float(wrench[0])
    return forces


def make_camera(m, d, hand, args):
    """The camera: a free one looking at the object (default), or one of the model's."""
    import mujoco

    if args.camera == "free":
        camera = mujoco.MjvCamera()
        mujoco.mjv_defaultFreeCamera(m, camera)
        camera.type = mujoco.mjtCamera.mjCAMERA_FREE
        if hand.object_body_id is not None:
            lookat = d.xpos[hand.object_body_id].copy()
        else:
            lookat = d.xpos[hand.palm_body_id].copy()
        lookat[2] += 0.5 * args.lift_height + 0.06  # frame the object before and after the lift
        camera.lookat[:] = lookat
        camera.distance = args.distance
        camera.azimuth = args.azimuth
        camera.elevation = args.elevation
        return camera
    return model_camera(m, args.camera)


def model_camera(m, camera: str) -> int:
    """The id of the model's camera named (or numbered) ``camera``."""
    import mujoco

    try:
        camera_id = int(camera)
    except ValueError:
        camera_id = mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_CAMERA, camera)
    if not 0 <= camera_id < m.ncam:
        names = [mujoco.mj_id2name(m, mujoco.mjtObj.mjOBJ_CAMERA, i) for i in range(m.ncam)]
        raise ValueError(
            f"--camera {camera!r} is neither 'free' nor a camera of the model "
            f"(cameras: {names or 'none'})"
        )
    return camera_id


def simulate_and_render(hand, plan, args, timing):
    """Replay the rollout's control loop in CPU MuJoCo and render every ``stride`` ticks.

    Returns:
      (frames: list of (H, W, 3) uint8, frame_times [s], info dict).
    """
    import jax
    import mujoco
    import numpy as np

    import lspb_jax

    m = hand.mj_model
    m.vis.global_.offwidth = max(int(m.vis.global_.offwidth), args.width)
    m.vis.global_.offheight = max(int(m.vis.global_.offheight), args.height)
    # The rollout's control law and schedule (mjx_hand.control), one tick per frame stride.
    from mjx_hand import control

    plan_end = float(np.max(np.asarray(plan.duration)))
    lift_start = plan_end + args.lift_delay
    config = control.make_config(
        hand, plan_end, ctrl_dt=args.ctrl_dt, horizon=lift_start + args.lift_duration + args.hold,
        stride=1, velocity_feedforward=False, lift_height=args.lift_height,
        lift_start=lift_start, lift_duration=args.lift_duration, remat=False,
        differentiable=False, max_speed=np.inf,
    )  # fmt: skip
    substeps, num_ticks = config.substeps, config.num_ticks
    stride = max(1, int(round(1.0 / (args.fps * args.ctrl_dt))))

    # The plan's reference at every tick's start, in one call (the rollout's
    # real-time generator gives the same samples tick by tick).
    one = jax.tree.map(lambda x: x[0], plan)
    ticks = control.tick_times(config, np.float32)
    q_ref = np.asarray(lspb_jax.evaluate(one, ticks).q, np.float64)
    lift = control.lift(ticks.astype(np.float64), config, float(one.duration))  # (ticks,) rise [m]

    # Initial state as in mjx_hand.rollout: the model's qpos0, the actuated
    # joints at the plan's first point (coupled joints following), ctrl there too.
    d = mujoco.MjData(m)
    d.qpos[:] = np.asarray(hand.full_qpos(np.asarray(one.points[0]), hand.qpos0))
    d.mocap_pos[:], d.mocap_quat[:] = hand.mocap_pos0, hand.mocap_quat0  # keyframe 0's
    d.ctrl[:] = hand.ctrl0
    d.ctrl[hand.actuator_ids] = np.asarray(one.points[0])
    mujoco.mj_forward(m, d)
    mocap0 = d.mocap_pos.copy()
    object_z0 = None if hand.object_body_id is None else float(d.xpos[hand.object_body_id][2])

    camera = make_camera(m, d, hand, args)
    started = time.perf_counter()
    renderer = mujoco.Renderer(m, height=args.height, width=args.width)
    gl_renderer = gl_renderer_name(renderer)
    timing["renderer_init"] = time.perf_counter() - started

    def draw():
        t0 = time.perf_counter()
        renderer.update_scene(d, camera=camera)
        image = renderer.render().copy()
        timing["render"] += time.perf_counter() - t0
        return image

    timing["render"] = 0.0
    frames, frame_times = [draw()], [0.0]
    contact_time = None
    contact_frame = None
    max_force = 0.0
    t0 = time.perf_counter()
    for index in range(num_ticks):
        now = index * args.ctrl_dt
        d.ctrl[hand.actuator_ids] = q_ref[index]
        if hand.palm_mocap_id is not None and args.lift_height:
            d.mocap_pos[:] = mocap0
            d.mocap_pos[hand.palm_mocap_id, 2] += lift[index]
        for _ in range(substeps):
            mujoco.mj_step(m, d)
        if not (np.all(np.isfinite(d.qpos)) and np.all(np.isfinite(d.qvel))):
            raise RuntimeError(f"the simulation diverged at t = {now + args.ctrl_dt:.3f} s")
        if hand.object_body_id is not None:
            forces = fingertip_forces(hand, m, d)
            max_force = max(max_force, sum(forces))
            if contact_time is None and min(forces) > args.contact_force:
                contact_time = (index + 1) * args.ctrl_dt
        if (index + 1) % stride == 0 or index == num_ticks - 1:
            frames.append(draw())
            frame_times.append((index + 1) * args.ctrl_dt)
            if contact_time is not None and contact_frame is None:
                contact_frame = len(frames) - 1
    timing["simulate_and_render"] = time.perf_counter() - t0
    renderer.close()
    if contact_frame is None:  # no full contact: the frame at the end of the plan
        contact_frame = int(np.argmin(np.abs(np.asarray(frame_times) - plan_end)))
    info = dict(
        substeps=substeps,
        num_ticks=num_ticks,
        frame_stride_ticks=stride,
        frame_period=stride * args.ctrl_dt,
        plan_duration=plan_end,
        lift_start=lift_start,
        horizon=num_ticks * args.ctrl_dt,
        contact_time=contact_time,
        contact_frame=contact_frame,
        max_fingertip_force_sum=max_force,
        gl_renderer=gl_renderer,
    )
    if object_z0 is not None:
        rise = float(d.xpos[hand.object_body_id][2]) - object_z0
        info["object_rise"] = rise
        info["held"] = bool(args.lift_height > 0 and rise > 0.5 * args.lift_height)
    return frames, frame_times, info


def environment(backend: str, gl_renderer: str | None) -> dict:
    env = _common.environment(_common.PACKAGES + ("pillow", "PyOpenGL", "imageio-ffmpeg"))
    return dict(env, mujoco_gl=backend, gl_renderer=gl_renderer)


# ---------------------------------------------------------------------------------------------


def parse_args(argv=None):
    parser = argparse.ArgumentParser(
        description=__doc__.split("\n")[0],
        formatter_class=argparse.ArgumentDefaultsHelpFormatter,
    )
    parser.add_argument(
        "--quick", action="store_true", help="few small frames (smoke test: 160x120 at 8 fps)"
    )
    parser.add_argument("--width", type=int, default=None, help="image width [px] (default 640)")
    parser.add_argument("--height", type=int, default=None, help="image height [px] (default 480)")
    parser.add_argument(
        "--fps", type=float, default=None, help="frames per simulated second (default 25)"
    )
    parser.add_argument("--lift-height", type=float, default=0.06, help="palm lift [m]")
    parser.add_argument("--lift-duration", type=float, default=0.4, help="lift time [s]")
    parser.add_argument(
        "--lift-delay", type=float, default=0.2, help="pause between plan end and lift [s]"
    )
    parser.add_argument("--hold", type=float, default=0.3, help="simulated time after the lift [s]")
    parser.add_argument("--ctrl-dt", type=float, default=0.01, help="control period [s]")
    parser.add_argument(
        "--contact-force",
        type=float,
        default=0.05,
        help="'contact' key frame: first frame with every fingertip pushing this hard [N]",
    )
    parser.add_argument(
        "--model", default=None, help="MJCF file of the hand (default: the embedded hand)"
    )
    parser.add_argument("--out", default=os.path.join("results", "render_grasp"))
    parser.add_argument(
        "--name", default=None, help="results subfolder name (default: a timestamp)"
    )
    parser.add_argument(
        "--camera",
        default="free",
        help="'free' (a free camera looking at the object), or a camera name or id of the model",
    )
    parser.add_argument("--distance", type=float, default=0.45, help="free camera distance [m]")
    parser.add_argument("--azimuth", type=float, default=135.0, help="free camera azimuth [deg]")
    parser.add_argument(
        "--elevation", type=float, default=-15.0, help="free camera elevation [deg]"
    )
    parser.add_argument(
        "--jax-cache",
        default=JAX_CACHE,
        help="persistent JAX compilation cache folder ('' to disable)",
    )
    args = parser.parse_args(argv)
    defaults = (160, 120, 8.0) if args.quick else (640, 480, 25.0)
    for key, default in zip(("width", "height", "fps"), defaults, strict=True):
        if getattr(args, key) is None:
            setattr(args, key, default)
    if args.width < 8 or args.height < 8:
        parser.error("--width and --height must be at least 8 px")
    if args.fps <= 0 or args.ctrl_dt <= 0 or args.lift_duration <= 0:
        parser.error("--fps, --ctrl-dt and --lift-duration must be positive")
    if args.lift_height < 0 or args.hold < 0 or args.lift_delay < 0:
        parser.error("--lift-height, --lift-delay and --hold must be non-negative")
    return args


def main(argv=None) -> int:
    args = parse_args(argv)
    started = time.perf_counter()
    try:
        folder = _common.results_folder(args.out, args.name)
    except FileExistsError as err:
        print(f"error: {err}", file=sys.stderr)
        return 2
    try:
        return _run(args, folder, started)
    except BaseException as err:
        # This run made the folder: take its partial results away with it.
        shutil.rmtree(folder, ignore_errors=True)
        if isinstance(err, (RuntimeError, ValueError)):
            print(f"error: {err}", file=sys.stderr)
            return 1
        raise


def _run(args, folder: str, started: float) -> int:
    timing = {}
    t0 = time.perf_counter()
    backend, probe_failures = select_backend()  # before anything imports mujoco
    timing["backend_probe"] = time.perf_counter() - t0
    print(f"OpenGL backend: MUJOCO_GL={backend}", flush=True)

    import jax
    import numpy as np

    if args.jax_cache:
        # The plan's evaluation compiles once; the persistent cache skips it later.
        jax.config.update("jax_compilation_cache_dir", os.path.abspath(args.jax_cache))
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        import lspb_jax
        import mjx_hand

    t0 = time.perf_counter()
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        hand = _common.load_hand(args.model)
        if args.camera != "free":
            model_camera(hand.mj_model, args.camera)  # fail before the slow IK
        if args.lift_height and hand.palm_mocap_id is None:
            raise ValueError("--lift-height needs a hand whose palm is a mocap body (pass 0)")
        task = mjx_hand.default_task(hand)
        plan = lspb_jax.plan(task.points[None], task.durations[None], task.accels[None])
    if not bool(np.all(np.asarray(plan.feasible))):
        raise RuntimeError("the default task's plan is infeasible")
    timing["load_and_plan"] = time.perf_counter() - t0

    config = dict(
        vars(args),
        model=args.model or mjx_hand.DEFAULT_MODEL,
        backend=backend,
        joint_names=list(hand.joint_names),
        via_points=task.points.tolist(),
        durations=task.durations.tolist(),
        accels=task.accels.tolist(),
    )
    _common.write_json(os.path.join(folder, "config.json"), config)

    frames, frame_times, info = simulate_and_render(hand, plan, args, timing)
    playback_fps = 1.0 / info["frame_period"]  # real time
    key = {"start": 0, "contact": info["contact_frame"], "lifted": len(frames) - 1}
    for label, index in key.items():
        save_png(os.path.join(folder, f"frame_{label}.png"), frames[index])
    t0 = time.perf_counter()
    save_gif(os.path.join(folder, "grasp.gif"), frames, playback_fps)
    mp4_skipped = save_mp4(os.path.join(folder, "grasp.mp4"), frames, playback_fps)
    timing["encode"] = time.perf_counter() - t0
    if mp4_skipped:
        print(f"no MP4: {mp4_skipped}", flush=True)

    images = np.stack(frames).astype(np.float32)
    metrics = dict(
        frames=len(frames),
        width=args.width,
        height=args.height,
        playback_fps=playback_fps,
        simulated_seconds=info["horizon"],
        key_frames={k: dict(index=i, time=frame_times[i]) for k, i in key.items()},
        pixel_std_first=float(images[0].std()),
        pixel_std_last=float(images[-1].std()),
        mean_abs_diff_first_last=float(np.abs(images[-1] - images[0]).mean()),
        backend=backend,
        backend_probe_failures=probe_failures,
        mp4=None if mp4_skipped else "grasp.mp4",
        mp4_skipped=mp4_skipped,
        timing=timing,
        **info,
    )
    metrics["seconds"] = time.perf_counter() - started
    _common.write_json(os.path.join(folder, "metrics.json"), metrics)
    _common.write_json(os.path.join(folder, "env.json"), environment(backend, info["gl_renderer"]))
    rise = info.get("object_rise")
    print(
        f"{len(frames)} frames {args.width}x{args.height} ({info['gl_renderer'] or backend}); "
        + (f"object rose {rise * 1e3:.1f} mm, held: {info['held']}; " if rise is not None else "")
        + f"wall time {metrics['seconds']:.1f} s; results in {folder}",
        flush=True,
    )
    return 0


if __name__ == "__main__":
    sys.exit(main())
