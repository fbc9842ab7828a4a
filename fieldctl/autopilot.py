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

import functools
import math
from dataclasses import dataclass

import numpy as np
from numba import njit

from .vehicle import (C_BANK_MAX, C_MASS, CHI, G0, GAMMA, H, V, FixedWing, Particle, clip_control_row,
                      control_terms, demand_excess_row, drag_of, eq1, fclip, fmax, fmin, fwrap, polar_row,
                      rate_bounds_row, velocity_vectors)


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


_JIT = dict(cache=True, error_model="numpy", nogil=True)  # as fieldctl.vehicle's kernels

# Layout of the set-point and guard constants (FixedWingAutopilot._pilot_coef).
P_V_LO, P_V_HI, P_CLIMB, P_DESCENT, P_ALT_GAIN, P_FLOOR, P_CEILING = 0, 1, 2, 3, 4, 5, 6
P_GUARD, P_V_MIN, P_V_MAX, P_CLIMB_MAX, P_DESCENT_MAX = 7, 8, 9, 10, 11
N_PILOT = 12


# The autopilot's laws, one UAV at a time: compiled (numba, as the vehicle model they call), so
# that a step costs one call instead of some hundred numpy passes over 8 rows. The array methods
# of FixedWingAutopilot loop these functions; their docstrings give the laws.
@njit(**_JIT)
def _setpoint_row(vx, vy, vz, h, chi, p):
    """(V, gamma, chi) set-points of one desired velocity (eqs. 2, 3, 20), envelope protected."""
    v_c, gam_c, chi_c = polar_row(vx, vy, vz, chi, True)  # no horizontal velocity: keep the heading
    v_c = fclip(v_c, p[P_V_LO], p[P_V_HI])
    hdot = fclip(v_c * math.sin(gam_c), -p[P_DESCENT], p[P_CLIMB])
    hdot = fmax(hdot, p[P_ALT_GAIN] * (p[P_FLOOR] - h))
    hdot = fmin(hdot, p[P_ALT_GAIN] * (p[P_CEILING] - h))
    hdot = fclip(hdot, -p[P_DESCENT], p[P_CLIMB])
    return v_c, math.asin(fclip(hdot / v_c, -1.0, 1.0)), chi_c


@njit(**_JIT)
def _gain_index(speed, table_v0, table_dv, last):
    """Row of the gain table nearest ``speed`` (clipped to the table; nan -> 0)."""
    j = np.rint((speed - table_v0) / table_dv)
    if not j > 0.0:
        return 0
    return last if j > last else int(j)


@njit(**_JIT)
def _demand_row(v_s, gam, chi, v_c, gam_c, chi_c, table, table_v0, table_dv, c):
    """(phi, n, T) of one UAV as the LQR demands them, before the envelope clips them: the bank
    ``delta_3``, the load factor and thrust of the bank-clipped trim plus the correction."""
    e0, e1, e2 = v_c - v_s, gam_c - gam, fwrap(chi_c - chi)
    k = _gain_index(v_s, table_v0, table_dv, table.shape[0] - 1)
    d0 = table[k, 0, 0] * e0 + table[k, 0, 1] * e1 + table[k, 0, 2] * e2
    d1 = table[k, 1, 0] * e0 + table[k, 1, 1] * e1 + table[k, 1, 2] * e2
    d2 = table[k, 2, 0] * e0 + table[k, 2, 1] * e1 + table[k, 2, 2] * e2
    phi = fclip(d2, -c[C_BANK_MAX], c[C_BANK_MAX])
    n = math.cos(gam) / math.cos(phi) + d1
    thrust = drag_of(v_s, n, c) + c[C_MASS] * G0 * math.sin(gam) + d0
    return d2, n, thrust


@njit(**_JIT)
def _control_row(v_s, gam, chi, v_c, gam_c, chi_c, table, table_v0, table_dv, c):
    """(phi, n, T) of one UAV: trim plus the scheduled LQR correction, clipped to the envelope."""
    phi, n, thrust = _demand_row(v_s, gam, chi, v_c, gam_c, chi_c, table, table_v0, table_dv, c)
    return clip_control_row(phi, n, thrust, c)


@njit(**_JIT)
def _guarded_rates_row(v_s, gam, chi, phi, n, thrust, p, pushover, c):
    """The rates (V', chi', gamma') that (phi, n, T) produce by eq. 1, through the envelope guard
    and the admissible rate box."""
    gc, gs, tpm, ind = control_terms(phi, n, thrust, c)
    d = eq1(v_s, gam, chi, gc, gs, tpm, ind, c)
    u0, u1, u2 = d[V], d[CHI], d[GAMMA]
    kg = p[P_GUARD]
    v = fmax(v_s, 1e-3)
    u0 = fclip(u0, kg * (p[P_V_MIN] - v), kg * (p[P_V_MAX] - v))
    # Vertical rate hdot = V sin(gamma); with b = limit -/+ hdot, require b' >= -k b, given V'.
    # 0.98: margin for the sampled-data effect of holding u over one step.
    cg, sg = math.cos(gam), math.sin(gam)
    hdot = v * sg
    vc = v * cg
    vdot_sg = u0 * sg
    gam_rate_hi = (kg * (0.98 * p[P_CLIMB_MAX] - hdot) - vdot_sg) / vc
    gam_rate_lo = (-kg * (0.98 * p[P_DESCENT_MAX] + hdot) - vdot_sg) / vc
    u2 = fclip(u2, gam_rate_lo, fmax(gam_rate_hi, gam_rate_lo))
    vd_lo, vd_hi, chi_rate, g_lo, g_hi = rate_bounds_row(v_s, gam, pushover, c)
    return fclip(u0, vd_lo, vd_hi), fclip(u1, -chi_rate, chi_rate), fclip(u2, g_lo, g_hi)


@njit(**_JIT)
def _setpoints_kernel(state, v_des, p, out):
    for i in range(state.shape[0]):
        out[0, i], out[1, i], out[2, i] = _setpoint_row(v_des[i, 0], v_des[i, 1], v_des[i, 2],
                                                        state[i, H], state[i, CHI], p)


@njit(**_JIT)
def _controls_kernel(state, v_des, table, table_v0, table_dv, p, c, out):
    for i in range(state.shape[0]):
        v_s, gam, chi = state[i, V], state[i, GAMMA], state[i, CHI]
        v_c, gam_c, chi_c = _setpoint_row(v_des[i, 0], v_des[i, 1], v_des[i, 2], state[i, H], chi, p)
        out[i, 0], out[i, 1], out[i, 2] = _control_row(v_s, gam, chi, v_c, gam_c, chi_c, table, table_v0,
                                                       table_dv, c)


@njit(**_JIT)
def _rates_kernel(state, v_des, table, table_v0, table_dv, p, pushover, c, out, excess):
    for i in range(state.shape[0]):
        v_s, gam, chi = state[i, V], state[i, GAMMA], state[i, CHI]
        v_c, gam_c, chi_c = _setpoint_row(v_des[i, 0], v_des[i, 1], v_des[i, 2], state[i, H], chi, p)
        phi, n, thrust = _demand_row(v_s, gam, chi, v_c, gam_c, chi_c, table, table_v0, table_dv, c)
        excess[i, 0], excess[i, 1], excess[i, 2] = demand_excess_row(phi, n, thrust, c)
        phi, n, thrust = clip_control_row(phi, n, thrust, c)
        out[i, 0], out[i, 1], out[i, 2] = _guarded_rates_row(v_s, gam, chi, phi, n, thrust, p, pushover, c)


@njit(**_JIT)
def _gain_indices_kernel(speed, table_v0, table_dv, last, out):
    for i in range(speed.shape[0]):
        out[i] = _gain_index(speed[i], table_v0, table_dv, last)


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
        speed = np.asarray(speed, dtype=np.float64)
        idx = np.empty(speed.size, dtype=np.intp)
        _gain_indices_kernel(np.ascontiguousarray(speed.reshape(-1)), self._table_v0, self._table_dv,
                             len(self._gain_table) - 1, idx)
        return self._gain_table[idx.reshape(speed.shape)]

    def _tabulate(self, resolution: float = 0.01) -> None:
        grid = self.schedule_speeds
        self._table_v0, self._table_dv = float(grid[0]), resolution
        fine = np.arange(grid[0], grid[-1] + 0.5 * resolution, resolution)
        i = np.clip(np.searchsorted(grid, fine) - 1, 0, len(grid) - 2)
        w = ((fine - grid[i]) / (grid[i + 1] - grid[i]))[:, None, None]
        self._gain_table = np.ascontiguousarray((1.0 - w) * self.schedule_gains[i] + w * self.schedule_gains[i + 1])

    def _pilot_coef(self) -> np.ndarray:
        """The set-point and guard constants (layout ``P_*``), gathered again only when the gains
        or the envelope change."""
        env, g = self.vehicle.envelope, self.gains
        key = getattr(self, "_pilot_key", None)
        if key is None or key[0] is not env or key[1] is not g:  # (both frozen: identity suffices)
            key = (env, g)
            p = np.empty(N_PILOT)
            p[P_V_LO], p[P_V_HI] = env.v_min + g.speed_margin, env.v_max - g.speed_margin
            p[P_CLIMB], p[P_DESCENT] = g.rate_margin * env.climb_rate_max, g.rate_margin * env.descent_rate_max
            p[P_ALT_GAIN] = g.altitude_gain
            p[P_FLOOR], p[P_CEILING] = env.h_min + g.altitude_margin, env.h_max - g.altitude_margin
            p[P_GUARD], p[P_V_MIN], p[P_V_MAX] = g.guard_gain, env.v_min, env.v_max
            p[P_CLIMB_MAX], p[P_DESCENT_MAX] = env.climb_rate_max, env.descent_rate_max
            self._pilot_coef_arr, self._pilot_key = p, key
        return self._pilot_coef_arr

    def setpoints(self, state: np.ndarray, v_des: np.ndarray):
        """(V, gamma, chi) set-points from desired velocities, with the envelope protected.

        Speed, flight-path angle and heading of ``v_des`` (eqs. 2, 3, 20; the current heading
        where the desired velocity is vertical or zero); the speed clipped to
        ``[V_min + margin, V_max - margin]``; the vertical rate ``V_c sin(gamma_c)`` clipped to
        ``rate_margin`` times the climb and descent limits and pulled away from the altitude floor
        and ceiling (``altitude_gain * (h_min + altitude_margin - h)`` at least, and likewise below
        the ceiling); gamma_c from that vertical rate. Evaluated by :func:`_setpoint_row`.
        """
        state, v_des = _f64(state), _f64(v_des)
        out = np.empty((3, len(state)))
        _setpoints_kernel(state, v_des, self._pilot_coef(), out)
        return out[0], out[1], out[2]

    def controls(self, state: np.ndarray, v_des: np.ndarray) -> np.ndarray:
        """(phi, n, T) from desired velocities: trim plus the scheduled LQR correction.

        With the errors ``e = (V_c - V, gamma_c - gamma, wrap(chi_c - chi))`` of :meth:`setpoints`
        and ``delta = K(V) e`` (:meth:`gain_matrix`): ``phi = clip(delta_3, +-phi_max)``,
        ``n = cos(gamma) / cos(phi) + delta_2``, ``T = D(V, n) + m g sin(gamma) + delta_1``,
        clipped to the control limits. Evaluated by :func:`_control_row`.
        """
        state, v_des = _f64(state), _f64(v_des)
        out = np.empty((len(state), 3))
        _controls_kernel(state, v_des, self._gain_table, self._table_v0, self._table_dv, self._pilot_coef(),
                         self.vehicle._coef, out)
        return out

    def rates(self, state: np.ndarray, v_des: np.ndarray, excess: np.ndarray | None = None) -> np.ndarray:
        """The autopilot's virtual control u_ref = (V', chi', gamma'), the safety filter's input.

        The controls of :meth:`controls` give, through eq. 1, the LQR's rates. They pass an
        envelope guard, a first-order barrier on each state limit:
        ``k (V_min - V) <= V' <= k (V_max - V)`` and, for the vertical rate ``hdot = V sin(gamma)``
        with ``b = climb_max - hdot`` (and ``descent_max + hdot``), ``b' >= -k b`` solved for
        gamma' given V' (``b' = -V' sin(gamma) - V cos(gamma) gamma'``); then the admissible box of
        :meth:`~fieldctl.vehicle.FixedWing.rate_bounds`, so the result is always flyable.
        One compiled pass over the UAVs (:func:`_guarded_rates_row`).

        ``excess``, an (N, 3) float array, receives how far the LQR's demanded (phi, n, T)
        (:func:`_demand_row`, before the clipping of :meth:`controls`) lay beyond the control limits
        (:func:`fieldctl.vehicle.demand_excess_row`; <= 0: not saturated): the simulator's
        saturation count (:class:`fieldctl.vehicle.SaturationTally`) reads it.
        """
        state, v_des = _f64(state), _f64(v_des)
        veh = self.vehicle
        out = np.empty((len(state), 3))
        if excess is None:
            excess = np.empty((len(state), 3))
        _rates_kernel(state, v_des, self._gain_table, self._table_v0, self._table_dv, self._pilot_coef(),
                      float(veh.pushover), veh._coef, out, excess)
        return out


def _f64(a) -> np.ndarray:
    return np.ascontiguousarray(a, dtype=np.float64)


class ParticleAutopilot:
    """Velocity tracking for the particle: ``a = (v_des - v) / time_constant``, clipped."""

    def __init__(self, vehicle: Particle, time_constant: float = 2.0):
        self.vehicle = vehicle
        self.time_constant = time_constant

    def rates(self, state: np.ndarray, v_des: np.ndarray, excess: np.ndarray | None = None) -> np.ndarray:
        """The clipped acceleration; ``excess`` is ignored (the particle has no saturation count)."""
        sp = np.linalg.norm(v_des, axis=1, keepdims=True)
        v_des = v_des * np.minimum(1.0, self.vehicle.limits.speed_max / np.maximum(sp, 1e-12))
        return self.vehicle.clip_controls((v_des - velocity_vectors(state)) / self.time_constant)


def autopilot_for(vehicle, gains: AutopilotGains | None = None):
    """The autopilot that flies ``vehicle``."""
    if isinstance(vehicle, FixedWing):
        return FixedWingAutopilot(vehicle, gains)
    return ParticleAutopilot(vehicle)
