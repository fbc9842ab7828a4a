"""Autopilots: from a commanded velocity vector to the vehicle's controls, inside the envelope.

Every method in the toolkit commands a desired inertial velocity per UAV (the field's resultant
force direction and a speed, a resolution velocity, a plan's velocity). The autopilot turns it
into (V, chi, gamma) set-points (eqs. 2, 3, 20), protects the envelope in the set-points (speed
band with a margin, vertical-rate limits, altitude floor and ceiling) and closes the loop with
LQR gains designed by python-control on eq. 1 linearized about trimmed level flight, scheduled
over the speed band. Its output is the virtual control u = (V', chi', gamma') that the safety
filter may modify before :meth:`fieldctl.vehicle.FixedWing.controls_for_rates` inverts it.

The paper notes that its theory/simulation mismatch comes from missing stabilization laws; this
module is that layer.
"""

from __future__ import annotations

from dataclasses import dataclass

import functools

import numpy as np

from .vehicle import CHI, G0, GAMMA, H, V, FixedWing, clip, Particle, polar_from_velocity, velocity_vectors, wrap_angle


@dataclass(frozen=True)
class AutopilotGains:
    """LQR weights and envelope margins of the fixed-wing autopilot.

    ``q_speed``, ``q_gamma``, ``q_heading`` weight the (V, gamma, chi) errors and ``r_thrust``,
    ``r_load``, ``r_bank`` the (T, n, phi) deviations, in the units of eq. 1 (m/s, rad, N, g).
    ``speed_margin`` keeps speed set-points inside the band, ``rate_margin`` scales the vertical
    rate limits, ``altitude_margin`` and ``altitude_gain`` pull the set-point away from the
    altitude floor and ceiling.
    """

    q_speed: float = 1.0
    q_gamma: float = 200.0
    q_heading: float = 6.0
    r_thrust: float = 1.0
    r_load: float = 5.0
    r_bank: float = 1.0
    speed_margin: float = 0.6
    rate_margin: float = 0.9
    altitude_margin: float = 3.0
    altitude_gain: float = 0.5
    guard_gain: float = 2.0


def linearized_model(vehicle: FixedWing, speed: float):
    """State-space model of eq. 1 about trimmed level flight at ``speed``.

    States (dV, dgamma, dchi), inputs (dT, dn, dphi). At trim n = 1, phi = 0, gamma = 0, so
    gamma' and chi' do not depend on V or gamma to first order, and
    ``A = [[-D_V/m, -g, 0], [0, 0, 0], [0, 0, 0]]``,
    ``B = [[1/m, -D_n/m, 0], [0, g/V, 0], [0, 0, g/V]]``.
    """
    import control  # imported here: python-control costs about a second to import (scipy.signal)

    m = vehicle.airframe.mass
    d_v = float(vehicle.drag_speed_derivative(speed, 1.0))
    eps = 1e-4
    d_n = float((vehicle.drag(speed, 1.0 + eps) - vehicle.drag(speed, 1.0 - eps)) / (2 * eps))
    a = np.array([[-d_v / m, -G0, 0.0], [0.0, 0.0, 0.0], [0.0, 0.0, 0.0]])
    b = np.array([[1.0 / m, -d_n / m, 0.0], [0.0, G0 / speed, 0.0], [0.0, 0.0, G0 / speed]])
    return control.ss(a, b, np.eye(3), np.zeros((3, 3)))


@functools.lru_cache(maxsize=32)
def _lqr_schedule(airframe, envelope, gains: AutopilotGains, points: int) -> np.ndarray:
    """LQR gains (points, 3, 3) over the speed band, designed once per airframe/envelope/weights."""
    import control

    vehicle = FixedWing(airframe, envelope)
    q = np.diag([gains.q_speed, gains.q_gamma, gains.q_heading])
    r = np.diag([gains.r_thrust, gains.r_load, gains.r_bank])
    speeds = np.linspace(envelope.v_min, envelope.v_max, points)
    return np.stack([control.lqr(linearized_model(vehicle, s), q, r)[0] for s in speeds])


class FixedWingAutopilot:
    """Velocity-vector autopilot for :class:`~fieldctl.vehicle.FixedWing` (gain-scheduled LQR).

    Parameters
    ----------
    vehicle : FixedWing
    gains : AutopilotGains, optional
    schedule_points : int
        Number of speeds across the band at which the LQR is solved; gains are interpolated
        linearly in speed between them.
    """

    def __init__(self, vehicle: FixedWing, gains: AutopilotGains | None = None, schedule_points: int = 6):
        self.vehicle = vehicle
        self.gains = gains or AutopilotGains()
        env = vehicle.envelope
        self.schedule_speeds = np.linspace(env.v_min, env.v_max, schedule_points)
        self.schedule_gains = _lqr_schedule(vehicle.airframe, vehicle.envelope, self.gains, schedule_points)
        self._tabulate()

    def gain_matrix(self, speed: np.ndarray) -> np.ndarray:
        """LQR gain K(V) per UAV, (N, 3, 3), interpolated linearly over the schedule.

        The interpolation is tabulated once at 0.01 m/s (:attr:`_gain_table`), so a step costs a
        lookup, not an interpolation.
        """
        i = np.rint((speed - self._table_v0) / self._table_dv).astype(np.intp)
        return self._gain_table[np.clip(i, 0, len(self._gain_table) - 1)]

    def _tabulate(self, resolution: float = 0.01) -> None:
        grid = self.schedule_speeds
        self._table_v0, self._table_dv = grid[0], resolution
        fine = np.arange(grid[0], grid[-1] + 0.5 * resolution, resolution)
        i = np.clip(np.searchsorted(grid, fine) - 1, 0, len(grid) - 2)
        w = ((fine - grid[i]) / (grid[i + 1] - grid[i]))[:, None, None]
        self._gain_table = (1.0 - w) * self.schedule_gains[i] + w * self.schedule_gains[i + 1]

    def setpoints(self, state: np.ndarray, v_des: np.ndarray):
        """(V, gamma, chi) set-points from desired velocities, with the envelope protected."""
        env, g = self.vehicle.envelope, self.gains
        v_c, gam_c, chi_c = polar_from_velocity(v_des, state[:, CHI])
        v_c = clip(v_c, env.v_min + g.speed_margin, env.v_max - g.speed_margin)
        climb = g.rate_margin * env.climb_rate_max
        descent = g.rate_margin * env.descent_rate_max
        hdot = clip(v_c * np.sin(gam_c), -descent, climb)
        h = state[:, H]
        hdot = np.maximum(hdot, g.altitude_gain * (env.h_min + g.altitude_margin - h))
        hdot = np.minimum(hdot, g.altitude_gain * (env.h_max - g.altitude_margin - h))
        hdot = clip(hdot, -descent, climb)
        gam_c = np.arcsin(clip(hdot / v_c, -1.0, 1.0))
        return v_c, gam_c, chi_c

    def controls(self, state: np.ndarray, v_des: np.ndarray) -> np.ndarray:
        """(phi, n, T) from desired velocities: trim plus the scheduled LQR correction."""
        return self._controls(state, v_des, np.cos(state[:, GAMMA]), np.sin(state[:, GAMMA]))

    def _controls(self, state, v_des, cos_gamma, sin_gamma):
        v_c, gam_c, chi_c = self.setpoints(state, v_des)
        err = np.empty((len(state), 3))
        err[:, 0] = v_c - state[:, V]
        err[:, 1] = gam_c - state[:, GAMMA]
        err[:, 2] = wrap_angle(chi_c - state[:, CHI])
        delta = np.einsum("nij,nj->ni", self.gain_matrix(state[:, V]), err)
        env = self.vehicle.envelope
        out = np.empty((len(state), 3))
        out[:, 0] = phi = clip(delta[:, 2], -env.bank_max, env.bank_max)
        out[:, 1] = n = cos_gamma / np.cos(phi) + delta[:, 1]
        out[:, 2] = self.vehicle.drag(state[:, V], n) + self.vehicle.airframe.mass * G0 * sin_gamma + delta[:, 0]
        return self.vehicle.clip_controls(out)

    def rates(self, state: np.ndarray, v_des: np.ndarray) -> np.ndarray:
        """The autopilot's virtual control u_ref = (V', chi', gamma'), the safety filter's input.

        The LQR's rates pass an envelope guard, a first-order barrier on each state limit:
        ``k (V_min - V) <= V' <= k (V_max - V)`` and, for the vertical rate ``hdot = V sin(gamma)``
        with ``b = climb_max - hdot`` (and ``descent_max + hdot``), ``b' >= -k b`` solved for
        gamma' given V' (``b' = -V' sin(gamma) - V cos(gamma) gamma'``); then the admissible box of
        :meth:`~fieldctl.vehicle.FixedWing.rate_bounds`, so the result is always flyable.
        """
        gam = state[:, GAMMA]
        cg, sg = np.cos(gam), np.sin(gam)
        u = self.vehicle.rates(state, self._controls(state, v_des, cg, sg))
        env, k = self.vehicle.envelope, self.gains.guard_gain
        v = np.maximum(state[:, V], 1e-3)
        u[:, 0] = clip(u[:, 0], k * (env.v_min - v), k * (env.v_max - v))
        # Vertical rate hdot = V sin(gamma); with b = limit -/+ hdot, require b' >= -k b, given V'.
        # 0.98: margin for the sampled-data effect of holding u over one step.
        hdot = v * sg
        vc = v * cg
        vdot_sg = u[:, 0] * sg
        gam_rate_hi = (k * (0.98 * env.climb_rate_max - hdot) - vdot_sg) / vc
        gam_rate_lo = (-k * (0.98 * env.descent_rate_max + hdot) - vdot_sg) / vc
        u[:, 2] = clip(u[:, 2], gam_rate_lo, np.maximum(gam_rate_hi, gam_rate_lo))
        lo, hi = self.vehicle.rate_bounds(state)
        return clip(u, lo, hi)


class ParticleAutopilot:
    """Velocity tracking for the particle: ``a = (v_des - v) / time_constant``, clipped."""

    def __init__(self, vehicle: Particle, time_constant: float = 2.0):
        self.vehicle = vehicle
        self.time_constant = time_constant

    def rates(self, state: np.ndarray, v_des: np.ndarray) -> np.ndarray:
        sp = np.linalg.norm(v_des, axis=1, keepdims=True)
        v_des = v_des * np.minimum(1.0, self.vehicle.limits.speed_max / np.maximum(sp, 1e-12))
        return self.vehicle.clip_controls((v_des - velocity_vectors(state)) / self.time_constant)


def autopilot_for(vehicle, gains: AutopilotGains | None = None):
    """The autopilot that flies ``vehicle``."""
    if isinstance(vehicle, FixedWing):
        return FixedWingAutopilot(vehicle, gains)
    return ParticleAutopilot(vehicle)
