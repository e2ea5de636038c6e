"""Saved plans and the dependency-free generator (lspb_runtime)."""

import json
import os
import subprocess
import sys

import jax
import numpy as np
import pytest
import reference

import lspb_jax
import lspb_runtime


def make_plan(batch=(3,), n=5, joints=12, seed=0, **options):
    rng = np.random.default_rng(seed)
    points = rng.uniform(-1, 1, (*batch, n, joints))
    durations = rng.uniform(0.2, 1.0, (*batch, n - 1))
    accels = reference.feasible_accels(points, durations, rng.uniform(1.2, 3, (*batch, n, joints)))
    if "initial_velocity" in options:
        accels = 3 * accels + 20.0  # room for the moving start
    return lspb_jax.plan(points, durations, accels, **options)


@pytest.mark.parametrize("suffix", [".json", ".npz"])
def test_round_trip(tmp_path, suffix):
    planned = make_plan()
    path = str(tmp_path / f"plan{suffix}")
    lspb_jax.save_plan(planned, path)
    assert os.listdir(tmp_path) == [f"plan{suffix}"]  # written atomically: no temporary left
    loaded = lspb_jax.load_plan(path)
    for name, a, b in zip(planned._fields, planned, loaded, strict=True):
        np.testing.assert_array_equal(a, b, err_msg=name)
    table = lspb_runtime.load(path)
    assert table["num_segments"] == 9 and table["batch_shape"] == [3]
    units = table["units"] if suffix == ".json" else json.loads(table["units"])
    assert units == {"time": "s", "position": "rad", "velocity": "rad/s", "acceleration": "rad/s^2"}


@pytest.mark.parametrize("suffix", [".json", ".npz"])
def test_a_float32_plan_loads_as_float32_with_x64_on(x64, tmp_path, suffix):
    """The saved dtype comes back (a float32 plan loaded as float64 with x64 on)."""
    planned = jax.tree.map(
        lambda x: x.astype(np.float32) if x.dtype == np.float64 else x, make_plan()
    )
    path = str(tmp_path / f"plan{suffix}")
    lspb_jax.save_plan(planned, path)
    loaded = lspb_jax.load_plan(path)
    assert loaded.points.dtype == np.float32 and loaded.durations.dtype == np.float32
    for name, a, b in zip(planned._fields, planned, loaded, strict=True):
        np.testing.assert_array_equal(a, b, err_msg=name)


@pytest.mark.parametrize("suffix", [".json", ".npz"])
def test_generator_reproduces_the_jax_stream(x64, tmp_path, suffix):
    planned = make_plan(initial_velocity=np.linspace(-0.5, 0.5, 12))  # a moving start too
    path = str(tmp_path / f"plan{suffix}")
    lspb_jax.save_plan(planned, path)
    dt, ticks = 1e-3, int(float(np.max(planned.duration)) / 1e-3) + 20
    stream = lspb_jax.realtime_stream(planned, dt, ticks)
    for b in range(3):
        generator = lspb_runtime.Generator(lspb_runtime.load(path), (b,))
        out = np.array([generator.step(k * dt) for k in range(ticks)])  # (T, 3, J)
        for i, field in enumerate(stream):
            np.testing.assert_allclose(out[:, i], np.asarray(field[b]), atol=1e-14, rtol=0)


def test_generator_matches_float32_plan_to_float32_rounding(tmp_path):
    planned = make_plan(batch=())
    path = str(tmp_path / "plan.json")
    lspb_jax.save_plan(planned, path)
    generator = lspb_runtime.Generator(lspb_runtime.load(path))
    times = np.arange(0, 4000) * np.float32(1e-3)
    stream = lspb_jax.realtime_stream(planned, np.float32(1e-3), 4000)
    out = np.array([generator.step(float(t)) for t in times])
    np.testing.assert_allclose(out[:, 0], stream.q, atol=2e-6)
    np.testing.assert_allclose(out[:, 1], stream.qd, atol=2e-5)
    generator.reset()
    assert generator.step(10.0)[0] == [float(x) for x in np.asarray(planned.points[-1])]


def test_runtime_does_not_import_jax(tmp_path):
    path = str(tmp_path / "plan.json")
    lspb_jax.save_plan(make_plan(batch=()), path)
    code = (
        "import sys, lspb_runtime\n"
        f"g = lspb_runtime.Generator(lspb_runtime.load({path!r}))\n"
        "q, qd, qdd = g.step(0.5)\n"
        "assert len(q) == 12\n"
        "assert 'jax' not in sys.modules and 'numpy' not in sys.modules, sorted(sys.modules)\n"
    )
    subprocess.run([sys.executable, "-c", code], check=True, timeout=60)


def test_bad_files(tmp_path):
    path = tmp_path / "other.json"
    path.write_text(json.dumps({"format": "something-else", "version": 1}))
    with pytest.raises(ValueError, match=r"not an lspb-plan v1 file"):
        lspb_runtime.load(str(path))
    with pytest.raises(ValueError, match=r"not an lspb-plan v1 file"):
        lspb_jax.load_plan(str(path))
    with pytest.raises(ValueError, match=r"must end in .npz or .json"):
        lspb_jax.save_plan(make_plan(batch=()), str(tmp_path / "plan.txt"))
    table = lspb_runtime.load(_saved(tmp_path))
    with pytest.raises(
        ValueError, match=r"batch_index \(3,\) is not an index into batch_shape \(3,\)"
    ):
        lspb_runtime.Generator(table, (3,))


def _saved(tmp_path):
    path = str(tmp_path / "plan.json")
    lspb_jax.save_plan(make_plan(), path)
    return path


def test_time_stepping_backwards_is_answered_for_its_own_time(x64, tmp_path):
    """Both generators, fed a clock that jitters and jumps back, match the reference at each time."""
    rng = np.random.default_rng(4)
    points = rng.uniform(-1, 1, (5, 3))
    durations = rng.uniform(0.2, 1.0, 4)
    accels = reference.feasible_accels(points, durations, rng.uniform(1.2, 3, (5, 3)))
    planned = lspb_jax.plan(points, durations, accels)
    path = str(tmp_path / "plan.npz")
    lspb_jax.save_plan(planned, path)
    generator = lspb_runtime.Generator(lspb_runtime.load(path))
    end = float(planned.duration)
    times = np.concatenate([
        np.linspace(0.0, end, 40),                # forward,
        [end * 0.9, end * 0.2, -0.1, end * 0.5],  # big jumps back, before the start,
        np.linspace(end * 0.5, end * 0.45, 6),    # a clock running backwards,
        rng.uniform(-0.05, end + 0.1, 40),        # and random order.
    ])  # fmt: skip
    joints, first = reference.plan(points, durations, accels)
    expected = reference.evaluate(joints, first, times)  # (3, T, J)
    state = lspb_jax.realtime_init(planned)
    for i, time in enumerate(times):
        sample, state = lspb_jax.realtime_step(planned, state, time)
        q, qd, _ = generator.step(float(time))
        for name, got in (
            ("jax q", sample.q),
            ("jax qd", sample.qd),
            ("runtime q", q),
            ("runtime qd", qd),
        ):
            want = expected[0 if name.endswith(" q") else 1, i]
            np.testing.assert_allclose(got, want, atol=1e-12, err_msg=f"{name}, t = {time}")
