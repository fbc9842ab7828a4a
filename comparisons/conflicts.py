"""State-based conflict detection by linear projection, vectorized over directed pairs.

Both UAVs of a pair are projected along straight lines at their current velocities, as BlueSky's
state-based detector does it (``bluesky/traffic/asas/statebased.py`` in TUDelft-CNS-ATM/bluesky;
docs/references.md, "BlueSky"). With the horizontal relative position ``d = p_dst - p_src`` and the
relative velocity ``dv = v_dst - v_src`` of a pair (src is the ownship, dst the intruder):

* time of the closest point of approach ``t_cpa = -(d . dv) / |dv|^2`` and the horizontal miss
  distance ``d_cpa^2 = |d|^2 - t_cpa^2 |dv|^2``;
* a horizontal conflict when ``d_cpa < R``; the horizontal window is
  ``t_cpa -/+ sqrt(R^2 - d_cpa^2) / |dv|``;
* the vertical window is the interval in which ``|dh + dvs t| < H``, i.e. between
  ``(-H - dh) / dvs`` and ``(H - dh) / dvs`` (BlueSky's ``(dalt +/- H) / -dvs`` with the
  opposite sign convention for dh and dvs);
* a conflict when the horizontal test holds, the combined window ``[t_in, t_out]`` (the
  intersection of both windows) is not empty, ``t_out > 0`` and ``t_in < lookahead``. A pair
  that is already inside the zone is therefore a conflict too (``t_in < 0 < t_out``), as in BlueSky.

Degenerate cases, which BlueSky handles by clamping ``|dv|^2`` and ``dvs`` to 1e-6, are handled
exactly here: with zero horizontal relative velocity the distance never changes, so ``t_cpa = 0``,
``d_cpa = |d|`` and the horizontal window is the whole time axis when ``|d| < R`` (empty
otherwise); with zero vertical relative speed the vertical window is the whole time axis when
``|dh| < H`` and empty otherwise. Whole-axis windows use ``-inf`` / ``+inf``; empty windows are
``t_in = +inf``, ``t_out = -inf``.

Pairs are directed: give the simulator's :class:`~fieldctl.neighbours.NeighbourGraph` edges
(``src`` senses ``dst``) with their heard states for decentralized detection, or :func:`all_pairs`
for an offline check of a logged run. Every array in a :class:`ConflictSet` has one entry per given pair; nothing here
builds an N x N array.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

ZERO_SPEED = 1e-9
"""Relative speeds [m/s] below this are treated as exactly zero (no projection possible)."""


@dataclass(frozen=True)
class ConflictSet:
    """State-based conflict detection over a list of directed pairs (one entry per pair).

    Attributes
    ----------
    src, dst : ndarray of int, (E,)
        Ownship and intruder indices of each pair.
    conflict : ndarray of bool, (E,)
        The projection enters the protected zone within the look-ahead (or is inside it now).
    los : ndarray of bool, (E,)
        Loss of separation now: horizontal distance < R and vertical distance < H.
    t_cpa : ndarray, (E,)
        Time to the horizontal closest point of approach [s]; negative once past it; 0 when the
        horizontal relative velocity is zero.
    d_cpa : ndarray, (E,)
        Horizontal distance at the closest point of approach [m].
    t_in, t_out : ndarray, (E,)
        Entry and exit times of the combined (horizontal and vertical) conflict window [s];
        ``+inf`` / ``-inf`` where there is no window, ``-inf`` / ``+inf`` for a window that lasts
        forever (zero relative velocity inside the zone).
    dist : ndarray, (E,)
        Horizontal distance now [m].
    rel_pos, rel_vel : ndarray, (E, 2)
        Horizontal relative position ``p_dst - p_src`` and velocity ``v_dst - v_src``.
    dh, dvs : ndarray, (E,)
        Vertical relative position ``h_dst - h_src`` [m] and speed ``hdot_dst - hdot_src`` [m/s].
    radius, height, lookahead : float
        The protected zone (R, H) and the look-ahead time used.
    """

    src: np.ndarray
    dst: np.ndarray
    conflict: np.ndarray
    los: np.ndarray
    t_cpa: np.ndarray
    d_cpa: np.ndarray
    t_in: np.ndarray
    t_out: np.ndarray
    dist: np.ndarray
    rel_pos: np.ndarray
    rel_vel: np.ndarray
    dh: np.ndarray
    dvs: np.ndarray
    radius: float
    height: float
    lookahead: float

    @property
    def count(self) -> int:
        """Number of pairs examined."""
        return len(self.src)

    @property
    def miss_vector(self) -> np.ndarray:
        """Horizontal relative position at the closest point of approach, ``d + dv t_cpa`` (E, 2)."""
        return self.rel_pos + self.rel_vel * self.t_cpa[:, None]

    @property
    def dh_cpa(self) -> np.ndarray:
        """Vertical relative position at the horizontal closest point of approach, ``dh + dvs t_cpa``."""
        return self.dh + self.dvs * self.t_cpa

    def select(self, mask) -> "ConflictSet":
        """The pairs where ``mask`` holds, as a new :class:`ConflictSet`."""
        m = np.asarray(mask)
        arrays = {k: getattr(self, k)[m] for k in ("src", "dst", "conflict", "los", "t_cpa", "d_cpa", "t_in",
                                                   "t_out", "dist", "rel_pos", "rel_vel", "dh", "dvs")}
        return ConflictSet(**arrays, radius=self.radius, height=self.height, lookahead=self.lookahead)


def vertical_window(dh, dvs, height):
    """Times between which ``|dh + dvs t| < height`` (straight-line vertical projection).

    Returns ``(t_lo, t_hi)``; for ``dvs = 0`` the window is ``(-inf, inf)`` when ``|dh| < height``
    and empty (``(inf, -inf)``) otherwise.
    """
    dh = np.asarray(dh, float)
    dvs = np.asarray(dvs, float)
    moving = np.abs(dvs) > ZERO_SPEED
    safe = np.where(moving, dvs, 1.0)
    a = (-height - dh) / safe
    b = (height - dh) / safe
    inside = np.abs(dh) < height
    t_lo = np.where(moving, np.minimum(a, b), np.where(inside, -np.inf, np.inf))
    t_hi = np.where(moving, np.maximum(a, b), np.where(inside, np.inf, -np.inf))
    return t_lo, t_hi


def detect_conflicts(positions, velocities, src, dst, radius: float, height: float, lookahead: float, *,
                     heard_positions=None, heard_velocities=None) -> ConflictSet:
    """Detect conflicts between the directed pairs ``(src[k], dst[k])`` by linear projection.

    Parameters
    ----------
    positions, velocities : array_like, (N, 3)
        Inertial positions (x, y, h) [m] and velocities [m/s] of all UAVs; the ownship ``src``
        is read from them.
    src, dst : array_like of int, (E,)
        The pairs to examine: ownship ``src[k]`` against intruder ``dst[k]`` (for instance the
        edges of :class:`~fieldctl.neighbours.NeighbourGraph`, or :func:`all_pairs`).
    radius, height : float
        Horizontal radius R and vertical half-height H of the protected zone [m].
    lookahead : float
        Look-ahead time [s]; a conflict must begin before it.
    heard_positions, heard_velocities : array_like, (E, 3), optional
        Per pair, the intruder's position and velocity as the ownship heard it, aligned with
        ``src``/``dst`` (a decentralized controller passes its sensing edges' messages,
        ``view.neighbours.heard``, which may be delayed, carried over drops or noisy). Given
        together. Default: ``positions[dst]`` and ``velocities[dst]`` (an offline check on true
        states).

    Returns
    -------
    ConflictSet
        One entry per pair (see the module docstring for the equations, after BlueSky's
        ``statebased.py``).
    """
    if not (np.isfinite(radius) and radius > 0):
        raise ValueError(f"radius: must be a finite number > 0, got {radius!r}")
    if not (np.isfinite(height) and height > 0):
        raise ValueError(f"height: must be a finite number > 0, got {height!r}")
    if not lookahead > 0:
        raise ValueError(f"lookahead: must be > 0, got {lookahead!r}")
    pos = np.asarray(positions, float)
    vel = np.asarray(velocities, float)
    src = np.asarray(src, dtype=np.intp).reshape(-1)
    dst = np.asarray(dst, dtype=np.intp).reshape(-1)
    if pos.ndim != 2 or pos.shape[1] != 3 or vel.shape != pos.shape:
        raise ValueError(f"positions and velocities: must both be (N, 3) arrays, got {pos.shape} and {vel.shape}")
    if src.shape != dst.shape:
        raise ValueError(f"src and dst: must have the same length, got {src.shape} and {dst.shape}")
    if (heard_positions is None) != (heard_velocities is None):
        raise ValueError("heard_positions and heard_velocities: give both or neither")
    if heard_positions is None:
        pos_j, vel_j = pos[dst], vel[dst]
    else:
        pos_j = np.asarray(heard_positions, float)
        vel_j = np.asarray(heard_velocities, float)
        if pos_j.shape != (len(src), 3) or vel_j.shape != pos_j.shape:
            raise ValueError(f"heard_positions and heard_velocities: must be ({len(src)}, 3) arrays, one row "
                             f"per pair, got {pos_j.shape} and {vel_j.shape}")

    d = pos_j[:, :2] - pos[src, :2]
    dv = vel_j[:, :2] - vel[src, :2]
    dh = pos_j[:, 2] - pos[src, 2]
    dvs = vel_j[:, 2] - vel[src, 2]

    dv2 = np.einsum("ij,ij->i", dv, dv)
    dist2 = np.einsum("ij,ij->i", d, d)
    dist = np.sqrt(dist2)
    moving = dv2 > ZERO_SPEED**2
    dv2_safe = np.where(moving, dv2, 1.0)
    t_cpa = np.where(moving, -np.einsum("ij,ij->i", d, dv) / dv2_safe, 0.0)
    # |d|^2 - t^2 |dv|^2 can round slightly negative for a collision course
    d_cpa2 = np.where(moving, np.maximum(dist2 - t_cpa**2 * dv2, 0.0), dist2)
    d_cpa = np.sqrt(d_cpa2)

    r2 = radius * radius
    hor = d_cpa2 < r2
    half = np.sqrt(np.maximum(r2 - d_cpa2, 0.0)) / np.sqrt(dv2_safe)
    t_in_h = np.where(hor, np.where(moving, t_cpa - half, -np.inf), np.inf)
    t_out_h = np.where(hor, np.where(moving, t_cpa + half, np.inf), -np.inf)

    t_in_v, t_out_v = vertical_window(dh, dvs, height)
    t_in = np.maximum(t_in_h, t_in_v)
    t_out = np.minimum(t_out_h, t_out_v)
    conflict = hor & (t_in <= t_out) & (t_out > 0.0) & (t_in < lookahead)
    los = (dist < radius) & (np.abs(dh) < height)
    return ConflictSet(src=src, dst=dst, conflict=conflict, los=los, t_cpa=t_cpa, d_cpa=d_cpa, t_in=t_in,
                       t_out=t_out, dist=dist, rel_pos=d, rel_vel=dv, dh=dh, dvs=dvs,
                       radius=float(radius), height=float(height), lookahead=float(lookahead))


def all_pairs(n: int, directed: bool = False) -> tuple[np.ndarray, np.ndarray]:
    """Every pair of ``n`` UAVs, for offline checks of a logged run (not for per-step code).

    Parameters
    ----------
    n : int
        Number of UAVs.
    directed : bool
        ``False`` (default): each unordered pair once, ``src < dst`` (the detection is symmetric
        in the pair, so this is what pair counts need). ``True``: both directions, ``src != dst``,
        as a sensing graph with unlimited range would give.

    Returns
    -------
    src, dst : ndarray of int
    """
    if isinstance(n, bool) or int(n) != n or n < 0:
        raise ValueError(f"n: must be a whole number >= 0, got {n!r}")
    src, dst = np.triu_indices(int(n), k=1)
    if directed:
        src, dst = np.concatenate((src, dst)), np.concatenate((dst, src))
    return src.astype(np.intp), dst.astype(np.intp)


def pair_keys(src, dst, n: int) -> np.ndarray:
    """One int64 key per directed pair (``src * n + dst``), to match pairs across steps."""
    return np.asarray(src, np.int64) * int(n) + np.asarray(dst, np.int64)


__all__ = ["ConflictSet", "detect_conflicts", "all_pairs", "vertical_window", "pair_keys", "ZERO_SPEED"]
