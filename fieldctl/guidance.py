"""Go-to-goal guidance shared by every method: straight to the destination, loiter once there.

A fixed-wing UAV cannot hover, so a UAV that has reached its destination zone holds a left-hand
loiter circle round the destination centre (radius ``loiter_radius``, at the destination's
altitude). The field scales this to its pull P; the baselines fly it at their cruise speed.

Pure pursuit of a point by a vehicle with a minimum turn radius R orbits the point at about R
when it arrives off the nose; a destination zone smaller than R is then never entered. The
baselines therefore slow down on the final approach (``approach_radius``): the autopilot clamps
the commanded speed to V_min, where R is smallest.
"""

from __future__ import annotations

import numpy as np

from .vehicle import clip, row_norm


APPROACH_RADIUS = 60.0
"""Final-approach distance [m] within which the go-to-goal command slows down."""


def goal_velocity(positions: np.ndarray, destinations: np.ndarray, arrived: np.ndarray, speed,
                  loiter_radius: float = 30.0, approach_radius: float | None = APPROACH_RADIUS) -> np.ndarray:
    """Velocity (N, 3) of magnitude ``speed`` towards each destination, or round its loiter circle.

    With ``approach_radius`` the magnitude shrinks as ``speed * dist / approach_radius`` inside
    that distance of the destination (not once arrived).
    """
    to_dest = destinations - positions
    dist = np.maximum(row_norm(to_dest), 1e-9)[:, None]
    v = to_dest / dist
    arrived = np.asarray(arrived)
    if approach_radius is not None:
        v = v * np.where(arrived[:, None], 1.0, np.minimum(1.0, dist / approach_radius))
    if np.count_nonzero(arrived):
        rel = positions - destinations
        rel[:, 2] = 0.0
        rho = np.maximum(np.linalg.norm(rel, axis=1, keepdims=True), 1e-9)
        radial = rel / rho
        tangent = np.stack((-radial[:, 1], radial[:, 0], np.zeros(len(rel))), axis=1)
        loiter = tangent + clip((loiter_radius - rho) / loiter_radius, -1.0, 1.0) * radial
        loiter[:, 2] = clip(to_dest[:, 2] / 10.0, -1.0, 1.0)
        loiter /= np.maximum(np.linalg.norm(loiter, axis=1, keepdims=True), 1e-9)
        v = np.where(arrived[:, None], loiter, v)
    return v * np.reshape(speed, (-1, 1)) if np.ndim(speed) else v * speed


CRUISE_BAND_FRACTION = 0.4
"""Where the default cruise speed lies in the speed band: 40 % of the way up from its bottom."""


def band_cruise_speed(v_lo: float, v_hi: float) -> float:
    """The default cruise speed of a speed band [v_lo, v_hi]: 40 % of the way up it."""
    return v_lo + CRUISE_BAND_FRACTION * (v_hi - v_lo)


def cruise_speed(scenario) -> float:
    """The scenario-wide default cruise speed (a scalar): :meth:`Scenario.default_cruise_speed`.

    A method flies :meth:`Scenario.cruise_speeds`, the per-UAV values (N,): a ``[[uavs]]`` entry
    may give its own. This scalar is for code that needs one nominal speed (the encounter
    sampler, the benchmarks' similarity factors).
    """
    return scenario.default_cruise_speed()

