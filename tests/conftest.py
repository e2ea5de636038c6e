"""Strict JAX settings for the whole suite, and an x64 switch for tests that need it."""

import contextlib
import importlib.metadata
import os
import re

import jax
import pytest
from hypothesis import HealthCheck, settings

ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
CONSTRAINTS = os.path.join(ROOT, "constraints.txt")


def pinned_versions(path: str = CONSTRAINTS) -> dict[str, str]:
    """{normalized name: version} of every ``name==version`` line of a constraints file."""
    pins = {}
    with open(path, encoding="utf-8") as f:
        for line in f:
            match = re.match(r"^\s*([A-Za-z0-9_.\-]+)==([^\s;#]+)", line)
            if match:
                pins[re.sub(r"[-_.]+", "-", match[1]).lower()] = match[2]
    return pins


def pin_mismatches(pins: dict[str, str]) -> list[str]:
    """One line per pinned package installed at another version, or missing."""
    problems = []
    for name, version in sorted(pins.items()):
        try:
            found = importlib.metadata.version(name)
        except importlib.metadata.PackageNotFoundError:
            problems.append(f"{name}: pinned {version}, not installed")
            continue
        if found != version:
            problems.append(f"{name}: pinned {version}, installed {found}")
    return problems


def pytest_sessionstart(session):
    """Under CI, stop at once unless the installed set is exactly constraints.txt."""
    if os.environ.get("CI") and os.path.exists(CONSTRAINTS):
        problems = pin_mismatches(pinned_versions())
        if problems:
            pytest.exit(
                "the installed packages differ from constraints.txt (what CI tested):\n  "
                + "\n  ".join(problems),
                returncode=3,
            )


jax.config.update("jax_numpy_rank_promotion", "raise")

# The modules that compile the big MJX programs, longest first. pytest-xdist hands
# whole modules to its workers in collection order (--dist loadfile with
# --no-loadscope-reorder, see pyproject.toml): these go out first, one per worker,
# and the many short modules fill in behind them.
HEAVY_FIRST = (
    "test_experiments.py",
    "test_differentiable.py",
    "test_sweep_tune.py",
    "test_default_hand.py",
    "test_hand.py",
)


def pytest_collection_modifyitems(session, config, items):
    def rank(item):
        name = os.path.basename(str(item.fspath))
        return HEAVY_FIRST.index(name) if name in HEAVY_FIRST else len(HEAVY_FIRST)

    items.sort(key=rank)  # stable: the order within a module is kept


def pytest_configure(config):
    """Settings every test process inherits: xdist workers and the scripts tests start.

    - One persistent compilation cache per test session (a fresh folder), so a
      program compiled by one process (the gripper's IK, a rollout) is loaded,
      not compiled again, by the next; it is deleted with the session's tmp.
    - XLA's CPU backend set to compile fast, since the tests' batches are small
      enough that run time does not matter:
      - optimization level 0: MJX programs compile about 20% faster
        (tests/test_hand.py: 261 -> 207 s on a 2-core CPU); LSPB_TEST_XLA_OPT
        overrides it (e.g. 2, XLA's default);
      - the older elemental emitters instead of the fusion emitters, and LLVM
        without its expensive passes: the gripper's float64 grasp-cost rollout
        (tests/test_differentiable.py) compiled in 19 s against 33 s, its
        value_and_grad in 121 s against 184 s (2-core CPU, jax 0.10.2, idle).
      Flags already in XLA_FLAGS are left as they are.
    """
    if "JAX_COMPILATION_CACHE_DIR" not in os.environ and not hasattr(config, "workerinput"):
        import tempfile

        os.environ["JAX_COMPILATION_CACHE_DIR"] = tempfile.mkdtemp(prefix="lspb-jax-cache-")
        config._lspb_cache_dir = os.environ["JAX_COMPILATION_CACHE_DIR"]
    os.environ.setdefault("JAX_PERSISTENT_CACHE_MIN_COMPILE_TIME_SECS", "2")
    fast_compile = {
        "xla_backend_optimization_level": os.environ.get("LSPB_TEST_XLA_OPT", "0"),
        "xla_cpu_use_fusion_emitters": "false",
        "xla_llvm_disable_expensive_passes": "true",
    }
    flags = os.environ.get("XLA_FLAGS", "")
    for name, value in fast_compile.items():
        if name not in flags:
            flags = f"{flags} --{name}={value}".strip()
    os.environ["XLA_FLAGS"] = flags
    jax.config.update("jax_compilation_cache_dir", os.environ["JAX_COMPILATION_CACHE_DIR"])
    jax.config.update("jax_persistent_cache_min_compile_time_secs", 2.0)


def pytest_unconfigure(config):
    folder = getattr(config, "_lspb_cache_dir", None)
    if folder is not None:
        import shutil

        shutil.rmtree(folder, ignore_errors=True)


settings.register_profile(
    "default",
    max_examples=25,
    deadline=None,
    derandomize=True,
    suppress_health_check=[
        HealthCheck.too_slow,
        HealthCheck.data_too_large,
        HealthCheck.function_scoped_fixture,  # the x64 fixture holds for all examples
    ],
)
# CI: the same examples per test, with plan shapes from a fixed set (tests/strategies.py).
settings.register_profile("ci", parent=settings.get_profile("default"))
settings.load_profile(
    os.environ.get("HYPOTHESIS_PROFILE", "ci" if os.environ.get("CI") else "default")
)


@contextlib.contextmanager
def x64_enabled(enabled: bool = True):
    previous = jax.config.jax_enable_x64
    jax.config.update("jax_enable_x64", enabled)
    try:
        yield
    finally:
        jax.config.update("jax_enable_x64", previous)


@pytest.fixture
def x64():
    """Run the test with float64 enabled, restoring the setting afterwards."""
    with x64_enabled(True):
        yield


@pytest.fixture(autouse=True, scope="module")
def _release_compiled_programs():
    """Free each module's compiled programs when it ends.

    MJX programs are large; a full run that kept every module's executables
    alive aborted inside XLA's CPU compiler late in the suite (twice, in the
    tuning test's compile), while each module alone passes.
    """
    yield
    import gc
    import sys

    # The modules (mjx_hand.rollout and mjx_hand.tune are also the functions' names).
    rollout = sys.modules.get("mjx_hand.rollout")
    if rollout is not None:
        rollout._compiled.cache_clear()
    ik = sys.modules.get("mjx_hand.ik")
    for cached in (getattr(ik, name) for name in dir(ik)) if ik is not None else ():
        if hasattr(cached, "cache_clear"):
            cached.cache_clear()
    tune = sys.modules.get("mjx_hand.tune")
    if tune is not None:
        tune._FUNCTIONS.clear()
    jax.clear_caches()
    gc.collect()
