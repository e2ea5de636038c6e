"""The install's guards: the pins CI checks, and the XLA setting MJX needs on CPUs."""

import importlib.metadata
import os

import numpy as np
import pytest
from conftest import CONSTRAINTS, pin_mismatches, pinned_versions

from mjx_hand import _xla


def test_constraints_pin_mujoco_and_mjx_together_and_jax_with_jaxlib():
    pins = pinned_versions()
    assert pins["mujoco"] == pins["mujoco-mjx"] == pins["mujoco-core"] == pins["mujoco-studio"]
    assert pins["jax"] == pins["jaxlib"]
    with open(os.path.join(os.path.dirname(CONSTRAINTS), "pyproject.toml")) as f:
        project = f.read()
    assert (
        f'"mujoco=={pins["mujoco"]}"' in project
        and f'"mujoco-mjx=={pins["mujoco-mjx"]}"' in project
    )


def test_pin_check_names_the_package(tmp_path):
    numpy_version = importlib.metadata.version("numpy")
    path = tmp_path / "constraints.txt"
    path.write_text(
        f"# a comment\nnumpy=={numpy_version}\nNumPy_Extra==1.0\nscipy==0.0.1 ; python_version >= '3'\n"
    )
    pins = pinned_versions(str(path))
    assert pins == {"numpy": numpy_version, "numpy-extra": "1.0", "scipy": "0.0.1"}
    problems = pin_mismatches(pins)
    assert problems == [
        "numpy-extra: pinned 1.0, not installed",
        f"scipy: pinned 0.0.1, installed {importlib.metadata.version('scipy')}",
    ]


def test_xla_flag_is_added_unless_the_user_chose(monkeypatch):
    monkeypatch.setenv("XLA_FLAGS", "--xla_force_host_platform_device_count=2")
    monkeypatch.setattr(_xla, "_backend_started", lambda: False)
    assert _xla.apply()
    assert os.environ["XLA_FLAGS"] == (
        "--xla_force_host_platform_device_count=2 "
        "--xla_cpu_enable_concurrency_optimized_scheduler=false"
    )
    monkeypatch.setenv("XLA_FLAGS", "--xla_cpu_enable_concurrency_optimized_scheduler=true")
    assert _xla.apply()  # the user's choice stands
    assert os.environ["XLA_FLAGS"] == "--xla_cpu_enable_concurrency_optimized_scheduler=true"


def test_xla_flag_too_late_warns(monkeypatch):
    import jax.numpy as jnp

    np.asarray(jnp.ones(1))  # a backend is up
    monkeypatch.delenv("XLA_FLAGS", raising=False)
    with pytest.warns(RuntimeWarning, match="imported after JAX started its backends"):
        assert not _xla.apply()
