"""Batch sweeps of blend accelerations and segment durations.

A sweep scales a base setting (the task's durations and accelerations) by
factors along named :class:`Axis` objects: an acceleration axis multiplies
the blend accelerations of some via points and joints, a duration axis the
durations of some segments. The settings are a grid, uniform random, or
scrambled Sobol points (``scipy.stats.qmc``) over the axes' ranges; each is
planned, rolled out and scored by an :class:`~mjx_hand.objective.Objective`,
thousands at once, in chunks sized to a memory budget, sharded over the
visible devices.

With ``out=`` the tidy table (one row per setting: its index, every axis
value, the total cost, every cost term, the flags) is written to a CSV file
after each chunk, atomically, with its configuration beside it
(``<out>.json``). Calling again with the same configuration continues where
an interrupted sweep stopped, recomputing nothing that finished; a different
configuration is refused.
"""

from __future__ import annotations

import csv
import dataclasses
import io
import json
import os
from typing import NamedTuple

import numpy as np

from lspb_jax import _validate
from lspb_jax.io import atomic_write
from mjx_hand import _checks, _sharding
from mjx_hand.cost import TERMS
from mjx_hand.objective import Objective, array_digest, mismatch

METHODS = ("grid", "random", "sobol")
FLAGS = ("feasible", "diverged")


@dataclasses.dataclass(frozen=True)
class Axis:
    """A swept factor on the base accelerations or durations."""

    name: str
    low: float
    high: float
    target: str = "accel"
    """``"accel"`` (blend accelerations) or ``"duration"`` (segment durations)."""
    points: tuple[int, ...] | None = None
    """Via points (``accel``) or segments (``duration``) it scales; None: all."""
    joints: tuple[int, ...] | None = None
    """Joints it scales (``accel`` only); None: all."""
    log: bool = True
    """Space the values logarithmically."""

    def __post_init__(self):
        # NumPy scalars and arrays in, plain floats and tuples of ints out (JSON-able, hashable).
        where = f"axis {self.name!r}"
        for field in ("low", "high"):
            value = getattr(self, field)
            if isinstance(value, bool) or not isinstance(value, (int, float, np.number)):
                raise ValueError(f"{where}: {field} = {value!r} must be a real number")
            object.__setattr__(self, field, float(value))
        for field in ("points", "joints"):
            value = getattr(self, field)
            if value is None:
                continue
            items = np.atleast_1d(np.asarray(value))
            if items.ndim != 1 or not (np.issubdtype(items.dtype, np.integer) or items.size == 0):
                raise ValueError(
                    f"{where}: {field} = {value!r} must be a sequence of integer indices"
                )
            object.__setattr__(self, field, tuple(int(i) for i in items))

    def values(self, unit: np.ndarray) -> np.ndarray:
        """Map ``unit`` in [0, 1] to the axis range."""
        if self.log:
            return self.low * (self.high / self.low) ** unit
        return self.low + (self.high - self.low) * unit

    def mask(self, num_points: int, num_joints: int) -> np.ndarray:
        """Where the factor applies: (n, J) for accelerations, (n-1,) for durations."""
        if self.target == "accel":
            mask = np.zeros((num_points, num_joints), bool)
            points = range(num_points) if self.points is None else self.points
            joints = range(num_joints) if self.joints is None else self.joints
            mask[np.ix_(list(points), list(joints))] = True
            return mask
        mask = np.zeros(num_points - 1, bool)
        mask[list(range(num_points - 1) if self.points is None else self.points)] = True
        return mask

    def check(self, num_points: int, num_joints: int) -> None:
        where = f"axis {self.name!r}"
        if self.target not in ("accel", "duration"):
            raise ValueError(f"{where}: target = {self.target!r}; expected 'accel' or 'duration'")
        if not (np.isfinite(self.low) and np.isfinite(self.high) and self.low < self.high):
            raise ValueError(f"{where}: needs finite low < high, got [{self.low}, {self.high}]")
        if self.log and self.low <= 0:
            raise ValueError(f"{where}: a log axis needs low > 0, got {self.low}")
        if self.low <= 0:
            raise ValueError(
                f"{where}: {self.target} factors must be positive, got low = {self.low}"
            )
        for field in ("points", "joints"):
            if getattr(self, field) is not None and len(getattr(self, field)) == 0:
                raise ValueError(f"{where}: {field} = () scales nothing; pass None for all")
        if self.target == "duration" and self.joints is not None:
            raise ValueError(f"{where}: joints= applies to acceleration axes only")
        count = num_points if self.target == "accel" else num_points - 1
        what = "points" if self.target == "accel" else "segments"
        for i, p in enumerate(self.points or ()):
            if not 0 <= p < count:
                raise ValueError(f"{where}: points[{i}] = {p} is outside [0, {count}) ({what})")
        for i, j in enumerate(self.joints or ()):
            if not 0 <= j < num_joints:
                raise ValueError(f"{where}: joints[{i}] = {j} is outside [0, {num_joints})")


class SweepResult(NamedTuple):
    """Every setting of a sweep and its cost."""

    axes: tuple[Axis, ...]
    values: np.ndarray
    """(N, D) each setting's factor per axis."""
    durations: np.ndarray
    """(N, n-1) the segment durations [s]."""
    accels: np.ndarray
    """(N, n, J) the blend accelerations [rad/s^2]."""
    total: np.ndarray
    """(N,) total cost, the mean over the objective's object variants (a diverged rollout's
    total is the cost's ``diverged_penalty``); ``infeasible_penalty`` where infeasible."""
    terms: dict
    """name -> (N,) each cost term, unweighted."""
    feasible: np.ndarray
    """(N,) bool."""
    diverged: np.ndarray
    """(N,) bool."""

    @property
    def best(self) -> int:
        """Index of the lowest total cost."""
        return int(np.argmin(self.total))

    @property
    def median(self) -> int:
        """Index of the setting whose cost is the median of the valid settings'."""
        valid = np.flatnonzero(self.feasible & ~self.diverged)
        if not len(valid):
            valid = np.arange(len(self.total))
        order = valid[np.argsort(self.total[valid], kind="stable")]
        return int(order[len(order) // 2])

    def table(self) -> dict:
        """The tidy table: column name -> (N,) array."""
        columns = {"index": np.arange(len(self.total))}
        for d, axis in enumerate(self.axes):
            columns[axis.name] = self.values[:, d]
        columns["total"] = self.total
        for name in TERMS:
            columns[name] = self.terms[name]
        columns["feasible"] = self.feasible
        columns["diverged"] = self.diverged
        return columns

    def to_csv(self, path: str) -> None:
        """Write :meth:`table` as CSV (atomically)."""
        _write_csv(path, self.table())


def sample_unit(method: str, num: int, dims: int, seed: int = 0) -> np.ndarray:
    """(num, dims) points in [0, 1]: a full grid (``num = k**dims``), uniform random, or Sobol."""
    if method not in METHODS:
        raise ValueError(f"method = {method!r}; expected one of {list(METHODS)}")
    if num < 1:
        raise ValueError(f"num = {num} must be at least 1")
    if method == "grid":
        side = int(round(num ** (1.0 / dims)))
        if side**dims != num:
            lower = max(int(np.floor(num ** (1.0 / dims))), 1)
            raise ValueError(
                f"a grid over {dims} axes needs num = k**{dims} settings; num = {num} is not "
                f"(nearest: {lower**dims} or {(lower + 1) ** dims})"
            )
        line = np.linspace(0.0, 1.0, side) if side > 1 else np.array([0.5])
        mesh = np.meshgrid(*([line] * dims), indexing="ij")
        return np.stack([m.reshape(-1) for m in mesh], axis=-1)
    if method == "random":
        return np.random.default_rng(seed).uniform(size=(num, dims))
    import warnings

    from scipy.stats import qmc

    with warnings.catch_warnings():  # balance is best at powers of 2; any num is allowed
        warnings.simplefilter("ignore", UserWarning)
        return qmc.Sobol(dims, scramble=True, seed=seed).random(num)


def settings(
    axes, base_durations, base_accels, unit: np.ndarray
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Factor values (N, D), durations (N, n-1) and accelerations (N, n, J) of unit points."""
    base_durations = np.asarray(base_durations, np.float64)
    base_accels = np.asarray(base_accels, np.float64)
    n, J = base_accels.shape
    values = np.stack([axis.values(unit[:, d]) for d, axis in enumerate(axes)], axis=-1)
    durations = np.broadcast_to(base_durations, (len(unit), n - 1)).copy()
    accels = np.broadcast_to(base_accels, (len(unit), n, J)).copy()
    for d, axis in enumerate(axes):
        mask = axis.mask(n, J)
        factor = np.where(mask, values[:, d].reshape(-1, *([1] * mask.ndim)), 1.0)
        if axis.target == "accel":
            accels *= factor
        else:
            durations *= factor
    return values, durations.astype(np.float32), accels.astype(np.float32)


def chunk_size_for(objective: Objective, num: int, memory_budget: float, mesh=None) -> int:
    """Settings per chunk: as many rollouts as ``memory_budget`` [bytes] holds, a multiple
    of the mesh's devices, at most ``num`` (rounded up to the devices).

    Raises:
      ValueError: the budget cannot hold one rollout per device.
    """
    mesh = _sharding.batch_mesh() if mesh is None else mesh
    per_element = objective.bytes_per_element()
    fits = int(memory_budget // per_element)
    fits -= fits % mesh.size
    if fits < mesh.size:
        raise ValueError(
            f"memory_budget = {memory_budget:.3g} bytes is too small to hold one chunk: "
            f"one rollout needs about {per_element:.3g} bytes, and a chunk spans the "
            f"{mesh.size} device(s), so at least {per_element * mesh.size:.3g} bytes"
        )
    return min(fits, -(-num // mesh.size) * mesh.size)


def sweep(
    objective: Objective,
    axes,
    *,
    num: int,
    method: str = "sobol",
    seed: int = 0,
    durations=None,
    accels=None,
    memory_budget: float = 2**30,
    chunk_size: int | None = None,
    out: str | None = None,
    resume: bool = True,
    devices=None,
    progress: bool = True,
    backend: str | None = None,
) -> SweepResult:
    """Evaluate ``num`` settings over ``axes`` (see the module doc).

    Args:
      objective: the :class:`~mjx_hand.objective.Objective` (hand, task, rollout,
        weights), or any object with its ``points``, ``__call__(durations,
        accels) -> Evaluation``, ``bytes_per_element()`` and ``fingerprint()``.
      axes: the :class:`Axis` objects, names unique.
      num: number of settings (a grid needs ``k**len(axes)``).
      method: ``"grid"``, ``"random"`` or ``"sobol"``.
      seed: for ``random`` and ``sobol``.
      durations: (n-1,) the base segment durations [s] (for example ``task.durations``).
      accels: (n, J) the base blend accelerations [rad/s^2] (for example ``task.accels``).
      memory_budget: device memory a chunk may use [bytes] (estimated with
        :meth:`Objective.bytes_per_element`).
      chunk_size: settings per chunk (default: as many as the budget holds,
        at most ``num``), rounded to a multiple of the device count.
      out: CSV path for the tidy table (and resume); None keeps results in memory only.
      resume: continue an interrupted sweep at ``out``; False refuses an existing file.
      devices: devices to shard each chunk over (default all visible).
      progress: show a progress bar (tqdm, on stderr).
      backend: ``"mjx"``, ``"mujoco"`` or ``"auto"``: run the objective on
        this backend (:meth:`Objective.with_backend`); None keeps the
        objective's own.

    Raises:
      ValueError: bad axes (the message names the axis, index and bound), a
        grid ``num`` that is not a power, a budget too small for one chunk, or
        an ``out`` written by a different configuration.
      FileExistsError: ``out`` exists and ``resume`` is False.
    """
    axes = tuple(axes)
    if backend is not None:
        objective = objective.with_backend(backend)
    if durations is None or accels is None:
        raise ValueError("durations= (n-1,) and accels= (n, J), the base setting, are required")
    base_durations = np.asarray(durations, np.float32)
    base_accels = np.asarray(accels, np.float32)
    n, J = objective.points.shape
    if base_durations.shape != (n - 1,) or base_accels.shape != (n, J):
        raise ValueError(
            f"durations {base_durations.shape} and accels {base_accels.shape} must be "
            f"({n - 1},) and ({n}, {J}) for the objective's {n} via points and {J} joints"
        )
    for name, value in (("durations", base_durations), ("accels", base_accels)):
        _validate.check_finite(name, value)
        _validate.check_positive(name, value, "the base setting's " + name[:-1])
    if not axes:
        raise ValueError("axes is empty")
    names = [axis.name for axis in axes]
    duplicated = sorted({name for name in names if names.count(name) > 1})
    reserved = sorted(set(names) & ({"index", "total", *TERMS, *FLAGS}))
    if duplicated or reserved:
        raise ValueError(
            f"axis names must be unique and not table columns: duplicated {duplicated}, reserved {reserved}"
        )
    for axis in axes:
        axis.check(n, J)

    mesh = _sharding.batch_mesh(devices)
    if chunk_size is None:
        chunk_size = chunk_size_for(objective, num, memory_budget, mesh)
    chunk_size = _checks.integer("chunk_size", chunk_size)
    _sharding.check_divisible(chunk_size, mesh, "chunk_size")

    unit = sample_unit(method, num, len(axes), seed)
    values, all_durations, all_accels = settings(axes, base_durations, base_accels, unit)
    config = {
        "objective": objective.fingerprint(),
        "axes": [dataclasses.asdict(axis) for axis in axes],
        "num": int(num),
        "method": method,
        "seed": int(seed),
        "durations_sha256": array_digest(base_durations),
        "accels_sha256": array_digest(base_accels),
    }
    config = json.loads(json.dumps(config))  # tuples -> lists, as read back
    done = _resume(out, config, resume, len(axes))

    total = np.full(num, np.nan)
    terms = {name: np.full(num, np.nan) for name in TERMS}
    feasible = np.zeros(num, bool)
    diverged = np.zeros(num, bool)
    for column, rows in done.items():
        target = {"total": total, "feasible": feasible, "diverged": diverged}.get(column)
        target = terms.get(column, target)
        if target is not None:
            target[: len(rows)] = rows
    start = len(done.get("total", ()))
    bar = _progress(num, start, progress)
    try:
        for begin in range(start, num, chunk_size):
            end = min(begin + chunk_size, num)
            index = np.arange(begin, begin + chunk_size).clip(max=num - 1)  # pad with the last
            batch = _sharding.shard_batch((all_durations[index], all_accels[index]), mesh)
            evaluation = objective(*batch)
            count = end - begin
            total[begin:end] = np.asarray(evaluation.cost.total)[:count]
            for name in TERMS:
                terms[name][begin:end] = np.asarray(evaluation.cost.terms[name])[:count]
            feasible[begin:end] = np.asarray(evaluation.feasible)[:count]
            diverged[begin:end] = np.asarray(evaluation.diverged)[:count]
            result = SweepResult(
                axes, values, all_durations, all_accels, total, terms, feasible, diverged
            )
            if out is not None:
                _write_csv(out, {k: v[:end] for k, v in result.table().items()})
            bar.update(count)
    finally:
        bar.close()
    return SweepResult(axes, values, all_durations, all_accels, total, terms, feasible, diverged)


def _resume(out, config, resume, dims) -> dict:
    """Rows already computed at ``out`` (column -> array), after checking its configuration."""
    if out is None:
        return {}
    meta = _meta_path(out)
    if os.path.exists(out) or os.path.exists(meta):
        if not resume:
            raise FileExistsError(f"{out} exists; pass resume=True to continue it, or another path")
        try:
            with open(meta, encoding="utf-8") as f:
                found = json.load(f)
        except FileNotFoundError:
            raise ValueError(
                f"{out} exists without its configuration {meta}; not resuming (move it away)"
            ) from None
        differ = mismatch(config, found)
        if differ:
            raise ValueError(
                f"{out} was written by a different sweep configuration (differs in: "
                f"{', '.join(differ)}); nothing was overwritten"
            )
        return _read_csv(out) if os.path.exists(out) else {}
    directory = os.path.dirname(os.path.abspath(out))
    os.makedirs(directory, exist_ok=True)
    atomic_write(meta, lambda f: json.dump(config, f, indent=1), binary=False)
    return {}


def _meta_path(out: str) -> str:
    return os.path.splitext(out)[0] + ".json"


def _write_csv(path: str, columns: dict) -> None:
    names = list(columns)
    text = io.StringIO()
    writer = csv.writer(text, lineterminator="\n")
    writer.writerow(names)
    for row in zip(*(columns[name] for name in names), strict=True):
        writer.writerow([_format(x) for x in row])
    atomic_write(path, lambda f: f.write(text.getvalue()), binary=False)


def _format(x) -> str:
    if isinstance(x, (bool, np.bool_)):
        return str(int(x))
    if isinstance(x, (int, np.integer)):
        return str(int(x))
    return repr(float(x))


def _read_csv(path: str) -> dict:
    with open(path, encoding="utf-8", newline="") as f:
        rows = list(csv.reader(f))
    if not rows:
        return {}
    names, body = rows[0], rows[1:]
    columns = {}
    for c, name in enumerate(names):
        cells = [row[c] for row in body]
        if name in FLAGS:
            columns[name] = np.array([cell == "1" for cell in cells], bool)
        else:
            columns[name] = np.array([float(cell) for cell in cells])
    return columns


def _progress(total: int, initial: int, enabled: bool):
    from tqdm.auto import tqdm

    return tqdm(total=total, initial=initial, disable=not enabled, unit="setting", leave=False)
