"""Fingertips found the way hand authors write them, and a site at each.

The rest of the package tracks a fingertip by a *site* (its position is
``site_xpos``) on the fingertip's *body* (whose geoms make its contacts).
Hand models mark their fingertips in one of three ways, tried in this order:

1. sites whose name contains "tip" (the embedded three-finger hand);
2. else bodies whose name contains "tip" (Allegro-type models: ``ff_tip``, ...),
   the deepest ones where tip bodies are nested;
3. else geoms whose name contains "tip" (LEAP-type models: ``if_tip``, ...),
   one fingertip per body.

Or the caller names them: each name is looked up as a site, then a body, then
a geom. For a body or geom fingertip, :func:`add_sites` adds a site named like
it at the fingertip's *far end*: the point of its collision geoms (or of the
named geom) farthest along the direction from the body's origin to those geoms'
centre (where the geoms are centred on the body's origin: the direction from
the parent body's origin to this body's), so the model downstream is unchanged.
"""

from __future__ import annotations

from collections.abc import Sequence
from typing import NamedTuple

import mujoco
import numpy as np

_SITE, _BODY, _GEOM = mujoco.mjtObj.mjOBJ_SITE, mujoco.mjtObj.mjOBJ_BODY, mujoco.mjtObj.mjOBJ_GEOM
_MAX_LISTED = 24


class Fingertip(NamedTuple):
    """One fingertip as the model marks it."""

    name: str
    """The site, body or geom name (the site added for it gets the same name)."""
    kind: str
    """"site", "body" or "geom"."""
    body: int
    """The body the fingertip is on (the site's body, the tip body, the geom's body)."""
    site: int | None
    """Site id, for ``kind == "site"``."""
    geoms: tuple[int, ...]
    """Geoms whose far end is the fingertip point (empty for a site)."""


def find(m: mujoco.MjModel, names: Sequence[str] | None = None) -> list[Fingertip]:
    """The fingertips of a compiled model (see the module docstring).

    Raises:
      ValueError: no fingertip found, or a named one is in the model as none
        of site, body, geom; the message lists the candidates seen.
    """
    if names is not None:
        if isinstance(names, str):
            raise ValueError(f"fingertips must be a sequence of names, not the string {names!r}")
        return [_named(m, element) for element in names]
    sites = [s for s in range(m.nsite) if "tip" in _name(m, _SITE, s).lower()]
    if sites:
        return [_site_tip(m, s) for s in sites]
    bodies = [b for b in range(1, m.nbody) if "tip" in _name(m, _BODY, b).lower()]
    # Nested tip bodies (a "tip" body with a "tip_pad" child): keep the deepest.
    bodies = [b for b in bodies if not _has_tip_descendant(m, b, bodies)]
    if bodies:
        return [_body_tip(m, b) for b in bodies]
    geoms = [g for g in range(m.ngeom) if "tip" in _name(m, _GEOM, g).lower()]
    if geoms:
        by_body: dict[int, list[int]] = {}
        for g in geoms:
            by_body.setdefault(int(m.geom_bodyid[g]), []).append(g)
        return [
            Fingertip(_name(m, _GEOM, gs[0]), "geom", body, None, tuple(gs))
            for body, gs in by_body.items()
        ]
    raise ValueError(
        "no fingertip sites found (and no body or geom has 'tip' in its name either): "
        "pass fingertips=(names of sites, bodies or geoms). " + candidates(m)
    )


def candidates(m: mujoco.MjModel) -> str:
    """A line listing the model's named sites, leaf bodies and named geoms."""
    leaves = [b for b in range(1, m.nbody) if not np.any(m.body_parentid[1:] == b)]
    parts = []
    for label, kind, ids in (
        ("sites", _SITE, range(m.nsite)),
        ("leaf bodies", _BODY, leaves),
        ("geoms", _GEOM, range(m.ngeom)),
    ):
        named = [n for n in (_name(m, kind, i) for i in ids) if n]
        listed = ", ".join(named[:_MAX_LISTED])
        more = f", ... ({len(named) - _MAX_LISTED} more)" if len(named) > _MAX_LISTED else ""
        parts.append(f"{label}: [{listed}{more}]")
    return "Candidates seen: " + "; ".join(parts)


def far_end(m: mujoco.MjModel, tip: Fingertip) -> np.ndarray:
    """(3,) the fingertip point in its body's frame [m] (see the module docstring)."""
    if tip.kind == "site":
        return m.site_pos[tip.site].copy()
    direction = np.mean([m.geom_pos[g] for g in tip.geoms], axis=0)
    if np.linalg.norm(direction) < 1e-9:
        # Geoms centred on the body's origin: away from the parent, in this body's frame.
        direction = _matrix(m.body_quat[tip.body]).T @ m.body_pos[tip.body]
    if np.linalg.norm(direction) < 1e-9:
        raise ValueError(
            f"fingertip {tip.name!r}: cannot tell which way its far end is "
            "(its geoms are centred on its body, which sits on its parent's origin); "
            "add a site named *tip* at the fingertip"
        )
    direction = direction / np.linalg.norm(direction)
    points = [_support(m, g, direction) for g in tip.geoms]
    return points[int(np.argmax([p @ direction for p in points]))]


def add_sites(spec: mujoco.MjSpec, m: mujoco.MjModel, tips: list[Fingertip]) -> tuple[str, ...]:
    """Add a site at every body or geom fingertip's far end; the fingertip site names."""
    for tip in tips:
        if tip.kind == "site":
            continue
        body_name = _name(m, _BODY, tip.body)
        body = spec.body(body_name) if body_name else None
        if body is None:
            raise ValueError(f"fingertip {tip.name!r} is on an unnamed body: name its body")
        if spec.site(tip.name) is not None:
            raise ValueError(
                f"fingertip {tip.name!r}: a site of that name exists already; pass it in fingertips=(...)"
            )
        body.add_site(name=tip.name, pos=far_end(m, tip), size=[0.003, 0.003, 0.003], group=4)
    return tuple(tip.name for tip in tips)


def _named(m: mujoco.MjModel, element: str) -> Fingertip:
    site = mujoco.mj_name2id(m, _SITE, element)
    if site >= 0:
        return _site_tip(m, site)
    body = mujoco.mj_name2id(m, _BODY, element)
    if body >= 0:
        return _body_tip(m, body)
    geom = mujoco.mj_name2id(m, _GEOM, element)
    if geom >= 0:
        return Fingertip(element, "geom", int(m.geom_bodyid[geom]), None, (geom,))
    raise ValueError(
        f"fingertip site {element!r} is not in the model, nor a body or geom of that name. "
        + candidates(m)
    )


def _site_tip(m: mujoco.MjModel, site: int) -> Fingertip:
    return Fingertip(_name(m, _SITE, site), "site", int(m.site_bodyid[site]), site, ())


def _body_tip(m: mujoco.MjModel, body: int) -> Fingertip:
    geoms = [g for g in range(m.ngeom) if m.geom_bodyid[g] == body]
    colliding = [g for g in geoms if m.geom_contype[g] or m.geom_conaffinity[g]]
    if not (colliding or geoms):
        raise ValueError(
            f"fingertip body {_name(m, _BODY, body)!r} has no geoms: name a site or geom instead"
        )
    return Fingertip(_name(m, _BODY, body), "body", body, None, tuple(colliding or geoms))


def _has_tip_descendant(m: mujoco.MjModel, body: int, tips: list[int]) -> bool:
    """Whether another of ``tips`` lies below ``body``."""
    for other in tips:
        b = int(m.body_parentid[other])
        while b != 0:
            if b == body:
                return True
            b = int(m.body_parentid[b])
    return False


def _name(m: mujoco.MjModel, kind, index: int) -> str:
    return mujoco.mj_id2name(m, kind, index) or ""


def _matrix(quat) -> np.ndarray:
    out = np.zeros(9)
    mujoco.mju_quat2Mat(out, np.asarray(quat, float))
    return out.reshape(3, 3)


def _support(m: mujoco.MjModel, geom: int, direction: np.ndarray) -> np.ndarray:
    """(3,) the geom's point farthest along ``direction`` (its body's frame)."""
    rotation = _matrix(m.geom_quat[geom])
    local = rotation.T @ direction  # in the geom's frame
    size = m.geom_size[geom]
    kind = m.geom_type[geom]
    G = mujoco.mjtGeom
    if kind == G.mjGEOM_SPHERE:
        point = size[0] * local
    elif kind == G.mjGEOM_CAPSULE:
        point = np.array([0.0, 0.0, np.copysign(size[1], local[2])]) + size[0] * local
    elif kind == G.mjGEOM_CYLINDER:
        radial = np.array([local[0], local[1], 0.0])
        norm = np.linalg.norm(radial)
        radial = radial / norm if norm > 1e-12 else radial  # end-on: the cap's centre
        point = size[0] * radial + np.array([0.0, 0.0, np.copysign(size[1], local[2])])
    elif kind == G.mjGEOM_BOX:
        point = np.where(local >= 0, 1.0, -1.0) * size
    elif kind == G.mjGEOM_ELLIPSOID:
        scaled = size * local
        point = size * scaled / np.linalg.norm(scaled)
    elif kind == G.mjGEOM_MESH:
        mesh = int(m.geom_dataid[geom])
        start, count = int(m.mesh_vertadr[mesh]), int(m.mesh_vertnum[mesh])
        vertices = m.mesh_vert[start : start + count]
        point = vertices[int(np.argmax(vertices @ local))]
    else:
        point = np.zeros(3)  # planes, height fields: their centre
    return m.geom_pos[geom] + rotation @ point
