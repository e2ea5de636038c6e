"""Plans as plain arrays and files: ``to_numpy``, ``save_plan``, ``load_plan``.

The saved segment table is what a controller needs to run the plan without
JAX (see :mod:`lspb_runtime`). Two formats, chosen by the file extension:
``.npz`` (NumPy, no pickle) and ``.json``, with this schema (version 1)::

    {
      "format": "lspb-plan", "version": 1,
      "units": {"time": "s", "position": "rad", "velocity": "rad/s",
                "acceleration": "rad/s^2"},
      "batch_shape": [...], "num_points": n, "num_joints": J, "num_segments": S,
      "duration": (...),               "points": (..., n, J),
      "durations": (..., n-1),         "initial_velocity": (..., J),
      "feasible": (..., J),
      "segment_start_times": (..., S, J), "anchor_times": (..., S, J),
      "anchor_positions": (..., S, J),    "anchor_velocities": (..., S, J),
      "segment_accels": (..., S, J),
      "blend_times": (..., n, J), "blend_accels": (..., n, J),
      "linear_times": (..., n-1, J), "linear_velocities": (..., n-1, J)
    }

(shapes of nested lists). Files are written atomically (a temporary file,
then a rename).
"""

from __future__ import annotations

import json
import os
import tempfile

import jax.numpy as jnp
import numpy as np

from lspb_jax.types import FORMAT, UNITS, VERSION, Plan  # noqa: F401  (UNITS: re-exported)


def to_numpy(plan: Plan) -> dict:
    """The plan's fields as NumPy arrays, plus the schema's metadata."""
    return plan.to_numpy()


def save_plan(plan: Plan, path: str) -> None:
    """Write the plan to ``path`` (``.npz`` or ``.json``), atomically."""
    table = {**to_numpy(plan), "dtype": str(np.asarray(plan.points).dtype)}
    if path.endswith(".npz"):
        payload = {k: (json.dumps(v) if k == "units" else np.asarray(v)) for k, v in table.items()}
        atomic_write(path, lambda f: np.savez(f, **payload), binary=True)
    elif path.endswith(".json"):
        payload = {k: (v.tolist() if isinstance(v, np.ndarray) else v) for k, v in table.items()}
        atomic_write(path, lambda f: json.dump(payload, f), binary=False)
    else:
        raise ValueError(f"path {path!r} must end in .npz or .json")


def load_plan(path: str) -> Plan:
    """Read a plan written by :func:`save_plan` back into a JAX :class:`Plan`, in the dtype it
    was saved in (float64 only with ``jax_enable_x64``; files without a dtype field: the
    arrays' own dtype for ``.npz``, JAX's default float for ``.json``)."""
    if path.endswith(".npz"):
        with np.load(path, allow_pickle=False) as data:
            table = {key: data[key] for key in data.files}
        meta = {k: table[k].item() for k in ("format", "version")}
    elif path.endswith(".json"):
        with open(path, encoding="utf-8") as f:
            table = json.load(f)
        meta = {k: table[k] for k in ("format", "version")}
    else:
        raise ValueError(f"path {path!r} must end in .npz or .json")
    if meta["format"] != FORMAT or meta["version"] != VERSION:
        raise ValueError(f"{path} is not an {FORMAT} v{VERSION} file: {meta}")
    missing = [name for name in Plan._fields if name not in table]
    if missing:
        raise ValueError(f"{path} lacks the fields {missing}")
    # The saved dtype (float32 or float64), as JAX can hold it: float64 needs jax_enable_x64.
    saved = table.get("dtype")
    saved = str(np.asarray(saved).item()) if saved is not None else None
    if saved is None and path.endswith(".npz"):
        saved = str(np.asarray(table["points"]).dtype)
    dtype = jnp.result_type(saved) if saved in ("float32", "float64") else jnp.result_type(float)
    return Plan(
        **{
            name: jnp.asarray(table[name], dtype=bool if name == "feasible" else dtype)
            for name in Plan._fields
        }
    )


def atomic_write(path: str, write, binary: bool) -> None:
    """Call ``write(f)`` on a temporary file beside ``path``, then rename it to ``path``."""
    directory = os.path.dirname(os.path.abspath(path))
    fd, temporary = tempfile.mkstemp(
        dir=directory, prefix=".tmp-", suffix=os.path.splitext(path)[1]
    )
    try:
        with os.fdopen(
            fd, "wb" if binary else "w", **({} if binary else {"encoding": "utf-8"})
        ) as f:
            write(f)
        os.replace(temporary, path)
    except BaseException:
        os.unlink(temporary)
        raise
