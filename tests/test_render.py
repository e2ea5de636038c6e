"""experiments/render_grasp.py renders the default grasp headless (EGL or OSMesa).

No skip when no OpenGL backend works: the script then fails, and so does this
test, with the script's message naming both backends and the system packages
to install (see the script's GL_PACKAGES).
"""

import json
import os
import subprocess
import sys

import numpy as np
import pytest
from PIL import Image, ImageSequence

ROOT = os.path.join(os.path.dirname(__file__), "..")
SCRIPT = os.path.join(ROOT, "experiments", "render_grasp.py")


def _run(*args, timeout=300):
    return subprocess.run(
        [sys.executable, SCRIPT, *args],
        cwd=ROOT,
        capture_output=True,
        text=True,
        timeout=timeout,
        check=False,
    )


@pytest.fixture(scope="module")
def quick_run(tmp_path_factory):
    out = tmp_path_factory.mktemp("render")
    result = _run("--quick", "--out", str(out), "--name", "quick")
    assert result.returncode == 0, (
        f"render_grasp.py --quick failed (status {result.returncode}):\n"
        f"{result.stderr[-4000:]}\n{result.stdout[-2000:]}"
    )
    return out / "quick", result


def _gif_frames(path):
    with Image.open(path) as gif:
        return [
            np.asarray(frame.convert("RGB"), np.float32) for frame in ImageSequence.Iterator(gif)
        ]


def test_help():
    result = _run("--help", timeout=60)
    assert result.returncode == 0, result.stderr
    for flag in ("--quick", "--width", "--height", "--fps", "--lift-height", "--model", "--out"):
        assert flag in result.stdout
    assert "--camera" in result.stdout


def test_quick_render_gif(quick_run):
    folder, _ = quick_run
    for name in (
        "config.json",
        "metrics.json",
        "env.json",
        "grasp.gif",
        "frame_start.png",
        "frame_contact.png",
        "frame_lifted.png",
    ):
        assert (folder / name).is_file(), name
    assert not [p.name for p in folder.iterdir() if ".tmp" in p.name]  # atomic writes cleaned up
    metrics = json.loads((folder / "metrics.json").read_text())
    assert metrics["backend"] in ("egl", "osmesa", os.environ.get("MUJOCO_GL"))
    frames = _gif_frames(folder / "grasp.gif")
    assert len(frames) > 1
    assert len(frames) == metrics["frames"]
    assert frames[0].shape == (metrics["height"], metrics["width"], 3)
    # Not blank: the table, the hand and the object make a varied picture.
    for frame in (frames[0], frames[len(frames) // 2], frames[-1]):
        assert frame.std() > 10.0
    # The hand closes and lifts: the last frame is not the first.
    assert np.abs(frames[-1] - frames[0]).mean() > 2.0
    for name in ("start", "contact", "lifted"):
        with Image.open(folder / f"frame_{name}.png") as image:
            assert np.asarray(image, np.float32).std() > 10.0
    env = json.loads((folder / "env.json").read_text())
    assert env["packages"]["mujoco"] and env["python"] and env["mujoco_gl"] == metrics["backend"]


def test_existing_folder_is_refused(quick_run):
    folder, _ = quick_run
    gif = (folder / "grasp.gif").read_bytes()
    names = sorted(p.name for p in folder.iterdir())
    result = _run("--quick", "--out", str(folder.parent), "--name", folder.name, timeout=120)
    assert result.returncode != 0
    assert str(folder) in result.stderr
    assert f"results folder {folder} exists" in result.stderr
    assert (folder / "grasp.gif").read_bytes() == gif
    assert sorted(p.name for p in folder.iterdir()) == names
