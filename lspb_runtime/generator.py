"""A dependency-free real-time LSPB generator over a saved segment table.

Per joint, segment ``s`` is ``q = p_s + v_s u + a_s u^2 / 2`` with
``u = t - anchor_s``, active from its start time until the next segment's
(the last until ``duration``); before 0 the first point is held, from
``duration`` on the last point at rest. The generator keeps each joint's
current segment and advances across as many segments as one control period
skips, as ``lspb_jax.realtime_step`` does.
"""

from __future__ import annotations

import json
import os

FORMAT = "lspb-plan"
VERSION = 1
TABLE_FIELDS = (
    "segment_start_times",
    "anchor_times",
    "anchor_positions",
    "anchor_velocities",
    "segment_accels",
)


def load(path: str) -> dict:
    """Read a plan saved by ``lspb_jax.save_plan`` (``.json`` or ``.npz``) as nested lists."""
    if path.endswith(".npz"):
        import numpy as np  # only for the binary format

        with np.load(path, allow_pickle=False) as data:
            table = {key: data[key].tolist() for key in data.files}
        table["format"], table["version"] = str(table["format"]), int(table["version"])
    else:
        with open(path, encoding="utf-8") as f:
            table = json.load(f)
    if table.get("format") != FORMAT or table.get("version") != VERSION:
        raise ValueError(
            f"{os.path.basename(path)} is not an {FORMAT} v{VERSION} file "
            f"(format {table.get('format')!r}, version {table.get('version')!r})"
        )
    return table


def _select(value, index):
    for i in index:
        value = value[i]
    return value


class Generator:
    """The real-time generator for one trajectory of a saved plan.

    Args:
      table: what :func:`load` returns.
      batch_index: which trajectory of a batched plan (a tuple of ints).
    """

    def __init__(self, table: dict, batch_index: tuple[int, ...] = ()):
        batch_shape = tuple(table["batch_shape"])
        if len(batch_index) != len(batch_shape) or any(
            not 0 <= i < n for i, n in zip(batch_index, batch_shape, strict=True)
        ):
            raise ValueError(
                f"batch_index {batch_index} is not an index into batch_shape {batch_shape}"
            )
        self.num_joints = int(table["num_joints"])
        self.num_segments = int(table["num_segments"])
        self.duration = float(_select(table["duration"], batch_index))
        points = _select(table["points"], batch_index)
        self.first = [float(x) for x in points[0]]
        self.last = [float(x) for x in points[-1]]
        # Per joint, per segment (transposed from the (S, J) layout for the loop).
        columns = {}
        for name in TABLE_FIELDS:
            rows = _select(table[name], batch_index)  # (S, J)
            columns[name] = [
                [float(rows[s][j]) for s in range(self.num_segments)]
                for j in range(self.num_joints)
            ]
        self._starts = columns["segment_start_times"]
        self._ends = [starts[1:] + [self.duration] for starts in self._starts]
        self._anchor = columns["anchor_times"]
        self._position = columns["anchor_positions"]
        self._velocity = columns["anchor_velocities"]
        self._accel = columns["segment_accels"]
        self.reset()

    def reset(self) -> None:
        """Back to the start of the motion (segment 0 for every joint)."""
        self.segments = [0] * self.num_joints

    def step(self, time: float) -> tuple[list[float], list[float], list[float]]:
        """Reference ``(q, qd, qdd)`` at ``time`` since the start [s].

        Times normally increase from tick to tick (each step then costs O(1)
        amortized); a time that steps backwards rewinds to its own segment.
        """
        q, qd, qdd = [0.0] * self.num_joints, [0.0] * self.num_joints, [0.0] * self.num_joints
        last_segment = self.num_segments
        segments = self.segments
        for j in range(self.num_joints):
            s = segments[j]
            ends = self._ends[j]
            while s < last_segment and time >= ends[s]:
                s += 1
            while s > 0 and time < ends[s - 1]:  # time stepped backwards: rewind
                s -= 1
            segments[j] = s
            if s >= last_segment:
                q[j] = self.last[j]
            elif time < 0.0:
                q[j] = self.first[j]
            else:
                u = time - self._anchor[j][s]
                v = self._velocity[j][s]
                a = self._accel[j][s]
                q[j] = self._position[j][s] + u * (v + 0.5 * a * u)
                qd[j] = v + a * u
                qdd[j] = a
        return q, qd, qdd
