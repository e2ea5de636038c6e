"""Headless OpenGL for the experiments that render, and the image writers.

:func:`select_backend` picks ``MUJOCO_GL``: the environment's, else the first
of EGL and OSMesa that renders a one-sphere model in a fresh interpreter (run
it before anything imports mujoco). PNG and GIF are written with Pillow, MP4
with imageio-ffmpeg when it is installed; every file atomically.
"""

from __future__ import annotations

import os
import subprocess
import sys
import warnings

from lspb_jax.io import atomic_write

BACKENDS = ("egl", "osmesa")
GL_PACKAGES = (
    "EGL: Debian/Ubuntu packages libegl1 libgl1 libgl1-mesa-dri (Mesa llvmpipe on a CPU; "
    "the NVIDIA driver's libEGL on a GPU); OSMesa: libosmesa6"
)
# A renderer on a one-sphere model: does this backend draw anything here?
_PROBE = """
import mujoco, numpy as np
m = mujoco.MjModel.from_xml_string(
    "<mujoco><worldbody><light pos='0 0 1'/><geom type='sphere' size='.1'/></worldbody></mujoco>")
d = mujoco.MjData(m)
mujoco.mj_forward(m, d)
r = mujoco.Renderer(m, 32, 32)
r.update_scene(d)
image = r.render()
r.close()
assert image.std() > 1.0, "the probe image is blank"
"""


def probe_backend(backend: str, timeout: float = 120.0) -> str | None:
    """None if ``MUJOCO_GL=backend`` renders in a fresh interpreter, else the reason."""
    env = dict(os.environ, MUJOCO_GL=backend)
    env.pop("PYOPENGL_PLATFORM", None)  # mujoco sets it to match MUJOCO_GL
    try:
        result = subprocess.run(
            [sys.executable, "-c", _PROBE],
            env=env,
            capture_output=True,
            text=True,
            timeout=timeout,
            check=False,
        )
    except subprocess.TimeoutExpired:
        return f"the probe timed out after {timeout:.0f} s"
    if result.returncode == 0:
        return None
    lines = [line for line in result.stderr.strip().splitlines() if line.strip()]
    return lines[-1] if lines else f"the probe exited with status {result.returncode}"


def select_backend() -> tuple[str, dict]:
    """The OpenGL backend to use: ``MUJOCO_GL`` if set, else the first of egl, osmesa that works.

    Sets ``MUJOCO_GL`` (and clears a conflicting ``PYOPENGL_PLATFORM``) in this
    process; call it before anything imports mujoco.

    Returns:
      (backend, {backend: reason it failed} for the probed backends that failed).

    Raises:
      RuntimeError: neither backend works, naming both and why.
    """
    requested = os.environ.get("MUJOCO_GL", "").strip()
    if requested:
        return requested, {}
    if "mujoco" in sys.modules:
        raise RuntimeError("select_backend() must run before mujoco is imported")
    failures = {}
    for backend in BACKENDS:
        reason = probe_backend(backend)
        if reason is None:
            os.environ["MUJOCO_GL"] = backend
            os.environ.pop("PYOPENGL_PLATFORM", None)
            return backend, failures
        failures[backend] = reason
    detail = "; ".join(f"MUJOCO_GL={b}: {r}" for b, r in failures.items())
    raise RuntimeError(
        f"no headless OpenGL backend works on this machine ({detail}). Install one of them "
        f"({GL_PACKAGES}), or set MUJOCO_GL to a backend that works."
    )


def gl_renderer_name(renderer) -> str | None:
    """GL_RENDERER of the renderer's context (e.g. 'llvmpipe ...' on a CPU), if readable."""
    try:
        renderer._gl_context.make_current()
        from OpenGL import GL

        name = GL.glGetString(GL.GL_RENDERER)
        return name.decode() if isinstance(name, bytes) else str(name)
    except Exception:  # noqa: BLE001 - informational only
        return None


def save_png(path: str, image) -> None:
    from PIL import Image

    atomic_write(path, lambda f: Image.fromarray(image).save(f, format="PNG"), binary=True)


def save_gif(path: str, frames, fps: float) -> None:
    from PIL import Image

    images = [Image.fromarray(f) for f in frames]
    duration = max(20, int(round(1000.0 / fps)))  # [ms]; browsers clamp below 20 ms

    def write(f):
        images[0].save(
            f,
            format="GIF",
            save_all=True,
            append_images=images[1:],
            duration=duration,
            loop=0,
            disposal=1,
        )

    atomic_write(path, write, binary=True)


def save_mp4(path: str, frames, fps: float) -> str | None:
    """Write an H.264 MP4 with imageio-ffmpeg; None on success, else why it was skipped."""
    try:
        import imageio_ffmpeg
    except ImportError:
        return "imageio-ffmpeg is not installed"
    height, width = frames[0].shape[:2]

    def write(tmp):
        writer = imageio_ffmpeg.write_frames(
            tmp,
            (width, height),
            fps=fps,
            codec="libx264",
            pix_fmt_out="yuv420p",
            macro_block_size=2,  # yuv420p needs even sizes; odd ones are rescaled
            quality=7,
            ffmpeg_log_level="error",
        )
        writer.send(None)
        for frame in frames:
            writer.send(frame)
        writer.close()

    try:
        with warnings.catch_warnings():
            # ffmpeg runs in a subprocess (fork + exec at once): JAX's fork warning does not apply.
            warnings.filterwarnings("ignore", message=r"os\.fork\(\) was called")
            _replace_path(write, path)
    except Exception as err:  # noqa: BLE001 - the MP4 is optional
        return f"imageio-ffmpeg failed: {err}"
    return None


def _replace_path(write, path: str) -> None:
    """``write(tmp_path)`` for writers that take a path, then move the file onto ``path``."""
    folder, base = os.path.split(path)
    stem, ext = os.path.splitext(base)
    tmp = os.path.join(folder, f".{stem}.{os.getpid()}.tmp{ext}")  # same extension: same format
    try:
        write(tmp)
        os.replace(tmp, path)
    except BaseException:
        if os.path.exists(tmp):
            os.remove(tmp)
        raise
