"""Static and moving obstacles: vertical cylinders with a height, spheres, polygonal prisms.

Every obstacle answers one question, vectorized over points: the signed distance from each point
to the obstacle's *boundary* (negative inside) and the outward unit normal there (the gradient of
the signed distance). The field controller repels from the boundary, not the centre
(docs/design.md, "The field"); the safety filter's keep-out barrier and the metrics use the same
function, so the three can never disagree about where an obstacle is.

A moving obstacle (a drifting bad-weather cell, another swarm's zone) translates with a constant
``velocity``; its geometry at time ``t`` is its geometry at 0 shifted by ``velocity * t``.
A non-cooperative manned aircraft on a straight level track is a moving cylinder too: its own
protection zone (radius r_pr, from ``h - h_pr`` to ``h + h_pr``), labelled ``manned-K``; it does
not react to anyone, so the UAVs carry the whole responsibility for the separation.
"""

from __future__ import annotations

import functools
from dataclasses import dataclass, field

import numpy as np


def _extrude(q_r, e_r, h, base, top):
    """Signed distance and normal of vertical extrusions, from the footprints' 2-D distances.

    ``q_r`` (...,) is the signed horizontal distance to a footprint, ``e_r`` (..., 2) its outward
    unit gradient, ``h`` the altitude broadcast against ``q_r``. The solid spans
    ``base <= h <= top``. Outside, the distance is the Euclidean distance to the closest point
    of the solid; inside, minus the distance to the nearest face.
    """
    return _extrude_about(q_r, e_r, h, 0.5 * (base + top), 0.5 * (top - base))


def _extrude_about(q_r, e_r, h, mid, half):
    """:func:`_extrude` with the solids' mid-height and half-height given."""
    dv = h - mid
    q_v = np.abs(dv) - half
    e_v = np.where(dv >= 0.0, 1.0, -1.0)
    out_r = np.maximum(q_r, 0.0)
    out_v = np.maximum(q_v, 0.0)
    outside = np.hypot(out_r, out_v)
    if outside.size and outside.min() > 0.0:
        # every point outside (the common case): the distance is ``outside`` and the normal the
        # direction to the closest point of the solid; the same numbers as the general branch
        dist = outside
        inv = 1.0 / outside
        w_r, w_v = out_r * inv, out_v * inv
    else:
        dist = outside + np.minimum(np.maximum(q_r, q_v), 0.0)
        is_out = outside > 0.0
        inv = np.where(is_out, 1.0 / np.where(is_out, outside, 1.0), 0.0)
        side_face = ~is_out & (q_r >= q_v)
        w_r = np.where(side_face, 1.0, out_r * inv)
        w_v = np.where(~is_out & ~side_face, 1.0, out_v * inv)
    normal = np.empty(dist.shape + (3,))
    normal[..., :2] = w_r[..., None] * e_r
    normal[..., 2] = w_v * e_v
    return dist, normal


def _radial(points_xy, centers):
    """Horizontal distance (N, K) and unit direction (N, K, 2) from K centres to N points."""
    rel = points_xy[:, None, :] - centers[None, :, :]
    rho = np.hypot(rel[..., 0], rel[..., 1])
    return rho, _unit(rel, rho)


def _unit(rel, rho):
    """``rel / rho``, and (1, 0) where rho vanishes (a point on a centre's vertical)."""
    if rho.size and rho.min() > 1e-12:  # the common case: no special point
        return rel / rho[..., None]
    ok = rho > 1e-12
    return np.where(ok[..., None], rel / np.where(ok, rho, 1.0)[..., None], np.array([1.0, 0.0]))


@dataclass(frozen=True)
class Cylinder:
    """A vertical cylinder from ``base`` to ``height`` (a building, a bad-weather cell)."""

    center: tuple[float, float]
    radius: float
    height: float = 1.0e4
    base: float = 0.0
    velocity: tuple[float, float] = (0.0, 0.0)
    label: str = ""
    kind: str = field(default="cylinder", init=False)

    def center_at(self, t: float) -> np.ndarray:
        return np.asarray(self.center, float) + np.asarray(self.velocity, float) * t

    def signed_distance(self, points: np.ndarray, t: float = 0.0):
        rho, e_r = _radial(points[:, :2], self.center_at(t)[None, :])
        d, n = _extrude(rho[:, 0] - self.radius, e_r[:, 0], points[:, 2], self.base, self.height)
        return d, n

    def to_dict(self) -> dict:
        return {"type": "cylinder", "center": list(self.center), "radius": self.radius,
                "height": self.height, "base": self.base, "velocity": list(self.velocity), "label": self.label}


@dataclass(frozen=True)
class Sphere:
    """A sphere (a point threat with a keep-out radius)."""

    center: tuple[float, float, float]
    radius: float
    velocity: tuple[float, float, float] = (0.0, 0.0, 0.0)
    label: str = ""
    kind: str = field(default="sphere", init=False)

    def center_at(self, t: float) -> np.ndarray:
        return np.asarray(self.center, float) + np.asarray(self.velocity, float) * t

    def signed_distance(self, points: np.ndarray, t: float = 0.0):
        rel = points[:, :3] - self.center_at(t)
        r = np.linalg.norm(rel, axis=1)
        safe = np.where(r > 1e-12, r, 1.0)
        normal = np.where(r[:, None] > 1e-12, rel / safe[:, None], np.array([1.0, 0.0, 0.0]))
        return r - self.radius, normal

    def to_dict(self) -> dict:
        return {"type": "sphere", "center": list(self.center), "radius": self.radius,
                "velocity": list(self.velocity), "label": self.label}


@dataclass(frozen=True)
class Prism:
    """A polygonal prism from ``base`` to ``height`` (a restricted area). Vertices in order."""

    vertices: tuple[tuple[float, float], ...]
    height: float = 1.0e4
    base: float = 0.0
    velocity: tuple[float, float] = (0.0, 0.0)
    label: str = ""
    kind: str = field(default="prism", init=False)

    @property
    def center(self) -> tuple[float, float]:
        """Vertex centroid (what the ``center`` key of ``scenario.json`` reports)."""
        v = np.asarray(self.vertices, float)
        return tuple(v.mean(axis=0).tolist())

    @property
    def radius(self) -> float:
        """Circumscribed radius about :attr:`center`."""
        v = np.asarray(self.vertices, float)
        return float(np.max(np.linalg.norm(v - np.asarray(self.center), axis=1)))

    def center_at(self, t: float) -> np.ndarray:
        return np.asarray(self.center, float) + np.asarray(self.velocity, float) * t

    def signed_distance(self, points: np.ndarray, t: float = 0.0):
        verts = np.asarray(self.vertices, float) + np.asarray(self.velocity, float) * t
        a = verts
        b = np.roll(verts, -1, axis=0)
        p = points[:, None, :2]
        ab = b - a
        tt = np.clip(np.einsum("nek,ek->ne", p - a, ab) / np.einsum("ek,ek->e", ab, ab), 0.0, 1.0)
        closest = a + tt[..., None] * ab
        diff = p - closest
        d2 = np.einsum("nek,nek->ne", diff, diff)
        k = np.argmin(d2, axis=1)
        idx = np.arange(len(points))
        dist = np.sqrt(d2[idx, k])
        vec = diff[idx, k]
        # Even-odd rule for inside; the gradient points away from the closest boundary point.
        py, px = points[:, None, 1], points[:, None, 0]
        crosses = ((a[:, 1] > py) != (b[:, 1] > py)) & (
            px < (b[:, 0] - a[:, 0]) * (py - a[:, 1]) / np.where(ab[:, 1] == 0, 1e-300, ab[:, 1]) + a[:, 0]
        )
        inside = np.count_nonzero(crosses, axis=1) % 2 == 1
        sign = np.where(inside, -1.0, 1.0)
        safe = np.where(dist > 1e-12, dist, 1.0)
        e_r = np.where(dist[:, None] > 1e-12, sign[:, None] * vec / safe[:, None], np.array([1.0, 0.0]))
        return _extrude(sign * dist, e_r, points[:, 2], self.base, self.height)

    def to_dict(self) -> dict:
        return {"type": "prism", "vertices": [list(v) for v in self.vertices],
                "center": list(self.center), "radius": self.radius,
                "height": self.height, "base": self.base, "velocity": list(self.velocity), "label": self.label}


Obstacle = Cylinder | Sphere | Prism


@functools.lru_cache(maxsize=64)
def _cylinder_arrays(cylinders: tuple):
    c = np.array([o.center for o in cylinders], float)
    v = np.array([o.velocity for o in cylinders], float)
    r = np.array([o.radius for o in cylinders], float)
    base = np.array([o.base for o in cylinders], float)
    top = np.array([o.height for o in cylinders], float)
    return c, v, r, 0.5 * (base + top), 0.5 * (top - base)


@dataclass(frozen=True)
class _Pack:
    """What the vectorized passes need of one tuple of obstacles, worked out once per tuple."""

    cylinders: tuple | None    # _cylinder_arrays (c, v, r, mid, half) when every obstacle is a cylinder
    static: bool               # no obstacle moves
    footprint: tuple           # (centres (K, 2), velocities (K, 2), radii (K,)): bounding circles


_PACKS: dict = {}


def _pack(obstacles) -> _Pack:
    """The :class:`_Pack` of ``obstacles``. A tuple (immutable, of frozen obstacles: the scenario's)
    is looked up by identity, which costs nothing per step; anything else is packed afresh."""
    key = id(obstacles)
    hit = _PACKS.get(key) if type(obstacles) is tuple else None
    if hit is not None and hit[0] is obstacles:
        return hit[1]
    obs = tuple(obstacles)
    cyl = _cylinder_arrays(obs) if obs and all(o.kind == "cylinder" for o in obs) else None
    centres = np.array([np.asarray(o.center, float)[:2] for o in obs]).reshape(len(obs), 2)
    vel = np.array([np.asarray(o.velocity, float)[:2] for o in obs]).reshape(len(obs), 2)
    radii = np.array([o.radius for o in obs], float)
    static = not any(np.any(np.asarray(o.velocity, float)) for o in obs)
    pack = _Pack(cyl, static, (centres, vel, radii))
    if type(obstacles) is tuple:
        if len(_PACKS) > 64:
            _PACKS.clear()
        _PACKS[key] = (obstacles, pack)  # the reference keeps the id from being reused
    return pack


def is_manned(obstacle) -> bool:
    """True for the moving zone of a non-cooperative manned aircraft (label ``manned-...``)."""
    return obstacle.label.startswith("manned")


def all_static(obstacles) -> bool:
    """True if no obstacle moves."""
    return _pack(obstacles).static


def obstacle_distances(obstacles, points: np.ndarray, t: float = 0.0):
    """Signed distances (N, K) and outward normals (N, K, 3) of N points to K obstacles.

    Cylinders, the common case, are evaluated together in one vectorized pass.
    """
    return _distances(obstacles, points, t, None)


def obstacle_distances_within(obstacles, points: np.ndarray, within: float, t: float = 0.0):
    """:func:`obstacle_distances`, or ``None`` when every point is farther than ``within`` from
    every obstacle (then nothing near needs them: most steps of a flight).

    For cylinders the test is on the horizontal distance to the boundary, which bounds the
    signed distance from below (1 um of margin against round-off); for other shapes on a circle
    round the footprint (a sphere's radius, a prism's circumscribed radius, 1 m of margin).
    """
    return _distances(obstacles, points, t, within)


def _distances(obstacles, points, t, within):
    n, k = len(points), len(obstacles)
    pack = _pack(obstacles) if k else None
    if pack is not None and pack.cylinders is not None:
        c, v, r, mid, half = pack.cylinders
        centres = c if pack.static else c + v * t
        rel = points[:, None, :2] - centres[None, :, :]
        rho = np.hypot(rel[..., 0], rel[..., 1])
        q_r = rho - r
        # the signed distance is at least q_r (outside the footprint nothing is nearer)
        if within is not None and (not n or q_r.min() > within + 1e-6):
            return None
        return _extrude_about(q_r, _unit(rel, rho), points[:, 2:3], mid, half)
    if within is not None:
        if pack is None or not n:
            return None
        centres, vel, radii = pack.footprint
        if t and not pack.static:
            centres = centres + vel * t
        rel = points[:, None, :2] - centres
        reach = radii + (within + 1.0)
        if (np.einsum("nkj,nkj->nk", rel, rel) > reach * reach).all():
            return None
    dist = np.full((n, k), np.inf)
    normal = np.zeros((n, k, 3))
    for j, ob in enumerate(obstacles):
        dist[:, j], normal[:, j] = ob.signed_distance(points, t)
    return dist, normal
