"""The vehicle models: the 3-D point-mass fixed-wing of the paper's eq. 1, and the paper's particle.

This module is the one place where the equations of motion, the flight envelope and the
kinematics that the safety filter differentiates live. Every other package imports them. The
fixed-wing model is written once, per UAV, as compiled (numba) functions: :func:`eq1` (eq. 1),
:func:`drag_polar`, :func:`controls_for_rates_row`, :func:`rate_bounds_row`; the array methods of
:class:`FixedWing` and the autopilot's kernel evaluate those.

State layout (one row per UAV, SI units, radians), shared by both vehicles so that the simulator,
the log and the metrics do not need to know which vehicle flies:

========  =====================================================================
column    meaning
========  =====================================================================
``X``     x, east / down range [m]
``Y``     y, north / cross range [m]
``H``     h, altitude [m]
``V``     ground speed [m/s]
``GAMMA`` flight-path angle gamma [rad], positive up
``CHI``   heading chi [rad], from +x counter-clockwise (tan chi = dy/dx, eq. 2)
========  =====================================================================

The particle stores its velocity in the same polar form (V, gamma, chi), so a particle at rest
has V = 0 and its heading is kept from the last motion.

Control saturation and roll dynamics: :class:`SaturationTally` flies a run's virtual controls
(:func:`demand_for_rates_row`, clipped), rate-limits the bank when the envelope sets
``roll_rate_max_deg`` (:func:`roll_limit`; the flown bank is carried there, not in the state rows)
and counts every command that had to be saturated.
"""

from __future__ import annotations

import functools
import math
from dataclasses import dataclass

import numpy as np
from numba import njit, vectorize

G0 = 9.80665
"""Standard gravity [m/s^2]."""

X, Y, H, V, GAMMA, CHI = range(6)
STATE_DIM = 6
STATE_NAMES = ("x", "y", "h", "V", "gamma", "chi")
PHI, N_LOAD, THRUST = range(3)
CONTROL_NAMES = ("phi", "n", "T")

SATURATION_LIMITS = ("phi", "n", "T", "roll_rate")
"""The limits the vehicle saturates, in the column order of :class:`SaturationTally`."""
SATURATION_UNITS = ("rad", "g", "N", "rad/s")
"""Units of the demanded excess of each of :data:`SATURATION_LIMITS`."""
ENVELOPE_TOLERANCE = 1e-6
"""Relative tolerance of the envelope checks (of ``max(1, |limit|)``): rounding is neither a
violation nor a saturation (``comparisons.metrics`` uses the same value)."""

MARGIN_NEAR_FRACTION = 0.1
"""A margin to a limit below this fraction of the limit's range counts as near the limit
(``comparisons.metrics`` ``margin_<limit>_time_near_s``, the near band of ``margins.png``)."""


@dataclass(frozen=True)
class Airframe:
    """Mass and aerodynamic data of one fixed-wing UAV (drag polar of eq. 1).

    Drag ``D = 1/2 rho V^2 S (CD0 + K CL^2)`` with ``CL = 2 n m g / (rho V^2 S)``.
    The defaults describe a 1 kg UAV (the paper's mass) with a 0.25 m^2 wing.
    """

    mass: float = 1.0
    wing_area: float = 0.25
    cd0: float = 0.03
    induced_drag_k: float = 0.05
    air_density: float = 1.225


@dataclass(frozen=True)
class Envelope:
    """The flight envelope: bounds on speed, altitude, load factor, thrust, bank and vertical rate.

    Degrees appear only here at the user-facing edge (``bank_max_deg``); the model uses radians.
    ``roll_rate_max_deg`` is optional (``None``: bank changes instantly, as in eq. 1); set, the
    simulator rate-limits the flown bank to it (:class:`SaturationTally`, :func:`roll_limit`).
    """

    v_min: float = 10.0
    v_max: float = 25.0
    h_min: float = 5.0
    h_max: float = 400.0
    n_min: float = 0.3
    n_max: float = 2.0
    thrust_max: float = 6.0
    bank_max_deg: float = 30.0
    climb_rate_max: float = 3.0
    descent_rate_max: float = 3.0
    roll_rate_max_deg: float | None = None

    @property
    def bank_max(self) -> float:
        return float(np.radians(self.bank_max_deg))

    @property
    def roll_rate_max(self) -> float | None:
        return None if self.roll_rate_max_deg is None else float(np.radians(self.roll_rate_max_deg))

    def min_turn_radius(self, speed: float | None = None) -> float:
        """Radius of the tightest level turn at ``speed`` (default ``v_min``): V^2 / (g tan phi_max)."""
        v = self.v_min if speed is None else speed
        return float(v**2 / (G0 * np.tan(self.bank_max)))


def clip(x, lo, hi):
    """``np.clip`` without its dispatch overhead (a measurable share of a small swarm's step)."""
    return np.minimum(np.maximum(x, lo), hi)


def wrap_angle(angle):
    """Wrap angles to [-pi, pi)."""
    return (np.asarray(angle) + np.pi) % (2.0 * np.pi) - np.pi


def velocity_vectors(state: np.ndarray) -> np.ndarray:
    """Inertial velocity (N, 3) from the polar state: the kinematic rows of eq. 1."""
    v = state[:, V]
    cos, sin = np.cos(state[:, GAMMA:CHI + 1]), np.sin(state[:, GAMMA:CHI + 1])  # (gamma, chi) in one pass
    vcg = v * cos[:, 0]
    out = np.empty((len(state), 3))
    out[:, 0] = vcg * cos[:, 1]
    out[:, 1] = vcg * sin[:, 1]
    out[:, 2] = v * sin[:, 0]
    return out


def row_norm(a: np.ndarray) -> np.ndarray:
    """Euclidean norm of each row of ``a`` (cheaper than ``np.linalg.norm(a, axis=1)`` on small arrays)."""
    return np.sqrt(np.einsum("ij,ij->i", a, a))


def polar_from_velocity(vel: np.ndarray, chi_default: np.ndarray | None = None):
    """Speed, flight-path angle and heading of inertial velocity vectors (eqs. 2, 3, 20).

    Where the horizontal speed is zero the heading is undefined; ``chi_default`` is kept there.
    Evaluated by :func:`polar_row`.
    """
    vel = _rows(vel)
    n = len(vel)
    if chi_default is None:
        chi0 = _NO_DEFAULT
    else:
        chi0 = np.ascontiguousarray(np.broadcast_to(np.asarray(chi_default, np.float64), (n,)))
    out = np.empty((3, n))
    _polar_kernel(vel, chi0, chi_default is not None, out)
    return out[0], out[1], out[2]


# -- the compiled fixed-wing model ----------------------------------------------------------
# Eq. 1, the drag polar, the inverse of the dynamic rows and the admissible rate box are written
# once, per UAV, as the scalar functions below; :class:`FixedWing`'s methods loop them over the
# rows (one compiled call per method instead of some dozens of numpy passes), and the
# autopilot's compiled kernel calls the same functions. Numpy's floating-point error model (a
# division by zero gives inf or nan, as the array code did); compiled once per machine and cached
# on disk (numba does not see edits to a *called* function in another module: after editing
# these, delete ``fieldctl/__pycache__/*.nb[ci]``; ``tests/fieldctl/test_vehicle.py`` checks the
# autopilot against these functions).
_JIT = dict(cache=True, error_model="numpy", nogil=True)

# Layout of FixedWing._coef, the per-vehicle constants the kernels read.
C_MASS, C_WING, C_CD0, C_K, C_RHO = 0, 1, 2, 3, 4
C_PARASITE = 5       # rho S CD0 / (2 m): parasite drag per unit mass over V^2
C_INDUCED_DEN = 6    # rho S m / 2: induced drag per unit mass is K (n m g)^2 / (this V^2)
C_HALF_RHO_S = 7     # rho S / 2
C_BANK_MAX, C_TAN_BANK_MAX, C_N_MIN, C_N_MAX, C_THRUST_MAX = 8, 9, 10, 11, 12
N_COEF = 13


@njit(**_JIT)
def fmax(a, b):
    """``np.maximum`` of two floats (a nan in either gives nan)."""
    return a if (a >= b or a != a) else b


@njit(**_JIT)
def fmin(a, b):
    """``np.minimum`` of two floats (a nan in either gives nan)."""
    return a if (a <= b or a != a) else b


@njit(**_JIT)
def fclip(x, lo, hi):
    """:func:`clip` of one float."""
    return fmin(fmax(x, lo), hi)


@njit(**_JIT)
def fwrap(angle):
    """:func:`wrap_angle` of one float."""
    return (angle + math.pi) % (2.0 * math.pi) - math.pi


@njit(**_JIT)
def polar_row(vx, vy, vz, chi_default, has_default):
    """Speed, flight-path angle and heading of one velocity vector (eqs. 2, 3, 20).

    ``V = |v|``, ``gamma = atan2(v_z, v_h)``, ``chi = atan2(v_y, v_x)`` with ``v_h`` the horizontal
    speed; with ``has_default``, ``chi_default`` where ``v_h <= 1e-9`` (no heading).
    """
    vh = math.hypot(vx, vy)
    chi = math.atan2(vy, vx) if (vh > 1e-9 or not has_default) else chi_default
    return math.sqrt(vh**2 + vz**2), math.atan2(vz, vh), chi


@njit(**_JIT)
def _polar_kernel(vel, chi_default, has_default, out):
    for i in range(vel.shape[0]):
        out[0, i], out[1, i], out[2, i] = polar_row(vel[i, 0], vel[i, 1], vel[i, 2],
                                                    chi_default[i] if has_default else 0.0, has_default)


_NO_DEFAULT = np.zeros(1)  # chi_default of polar_from_velocity without one (never read)


def _drag_scalar(speed, load_factor, mass, wing_area, cd0, induced_drag_k, air_density):
    # D = q S (CD0 + K CL^2), CL = n m g / (q S), with q S = rho V^2 S / 2 (V floored at 1 mm/s)
    qs = 0.5 * air_density * fmax(speed, 1e-3) ** 2 * wing_area
    cl = load_factor * mass * G0 / qs
    return qs * (cd0 + induced_drag_k * cl**2)


# One source, two compilations: a scalar function for the kernels, a ufunc for the array API
# (built on first use: an eager ufunc would cost every import of this module its loading).
drag_polar = njit(**_JIT)(_drag_scalar)


@functools.cache
def _drag_ufunc():
    return vectorize(["float64(float64, float64, float64, float64, float64, float64, float64)"],
                     cache=True)(_drag_scalar)


@njit(**_JIT)
def drag_of(speed, load_factor, c):
    """Drag D(V, n) [N] of the quadratic polar of eq. 1, with the airframe constants ``c``."""
    return drag_polar(speed, load_factor, c[C_MASS], c[C_WING], c[C_CD0], c[C_K], c[C_RHO])


@njit(**_JIT)
def control_terms(phi, n, thrust, c):
    """Per-UAV constants of eq. 1 under held controls: (g n cos phi, g n sin phi, T/m, induced).

    ``induced`` is the induced drag per unit mass times V^2: ``K CL^2 q S / m = K (n m g)^2 / (q S m)``.
    """
    gn = G0 * n
    induced = c[C_K] * (n * c[C_MASS] * G0) ** 2 / c[C_INDUCED_DEN]
    return gn * math.cos(phi), gn * math.sin(phi), thrust / c[C_MASS], induced


@njit(**_JIT)
def eq1(speed, gam, chi, gn_cos, gn_sin, thrust_per_mass, induced, c):
    """Eq. 1 for one UAV: (x', y', h', V', gamma', chi') under the control terms of :func:`control_terms`.

    ``x' = V cos(gamma) cos(chi)``, ``y' = V cos(gamma) sin(chi)``, ``h' = V sin(gamma)``,
    ``V' = (T - D(V, n)) / m - g sin(gamma)``, ``gamma' = g (n cos(phi) - cos(gamma)) / V``,
    ``chi' = g n sin(phi) / (V cos(gamma))`` (V floored at 1 mm/s).
    """
    v = fmax(speed, 1e-3)
    cg, sg = math.cos(gam), math.sin(gam)
    vcg = v * cg
    v2 = v * v
    v_dot = thrust_per_mass - c[C_PARASITE] * v2 - induced / v2 - G0 * sg
    return vcg * math.cos(chi), vcg * math.sin(chi), v * sg, v_dot, (gn_cos - G0 * cg) / v, gn_sin / vcg


@njit(**_JIT)
def clip_control_row(phi, n, thrust, c):
    """(phi, n, T) clipped to the envelope's control limits."""
    return (fclip(phi, -c[C_BANK_MAX], c[C_BANK_MAX]), fclip(n, c[C_N_MIN], c[C_N_MAX]),
            fclip(thrust, 0.0, c[C_THRUST_MAX]))


@njit(**_JIT)
def rate_bounds_row(speed, gam, pushover, c):
    """The admissible box of virtual controls of one UAV (see :meth:`FixedWing.rate_bounds`).

    Returns ``(V'_lo, V'_hi, chi'_max, gamma'_lo, gamma'_hi)``; chi' spans ``[-chi'_max, chi'_max]``.
    """
    m = c[C_MASS]
    v = fmax(speed, 1e-3)
    cg = math.cos(gam)
    a_lo = fmin(fmax(c[C_N_MIN], cg - pushover), cg)
    b_max = a_lo * c[C_TAN_BANK_MAX]
    a_hi = math.sqrt(fmax(c[C_N_MAX] ** 2 - b_max**2, a_lo**2))
    chi_rate = G0 * b_max / (v * cg)
    gam_lo = G0 * (a_lo - cg) / v
    gam_hi = G0 * (a_hi - cg) / v
    # D(V, n) = q S CD0 + K (n m g)^2 / (q S): one q S for both bounds
    qs = c[C_HALF_RHO_S] * v * v
    induced = c[C_K] * (m * G0) ** 2 / qs
    parasite = qs * c[C_CD0]
    d_lo = parasite + induced * a_lo**2
    d_hi = parasite + induced * (a_hi**2 + b_max**2)
    g_sin = G0 * math.sin(gam)
    return -d_lo / m - g_sin, (c[C_THRUST_MAX] - d_hi) / m - g_sin, chi_rate, gam_lo, gam_hi


@njit(**_JIT)
def demand_for_rates_row(speed, gam, vdot, chi_dot, gam_dot, c):
    """Exact inverse of eq. 1's dynamic rows for one UAV, *not* clipped: the demanded (phi, n, T).

    ``n cos(phi) = V gamma'/g + cos(gamma)``, ``n sin(phi) = V cos(gamma) chi'/g`` (phi from
    ``atan2``, its cosine part floored at 1e-6), ``T = m (V' + g sin(gamma)) + D(V, n)``.
    """
    v = fmax(speed, 1e-3)
    cg = math.cos(gam)
    a = v * gam_dot / G0 + cg
    b = v * cg * chi_dot / G0
    n = math.hypot(a, b)
    phi = math.atan2(b, fmax(a, 1e-6))
    thrust = c[C_MASS] * (vdot + G0 * math.sin(gam)) + drag_of(v, n, c)
    return phi, n, thrust


@njit(**_JIT)
def controls_for_rates_row(speed, gam, vdot, chi_dot, gam_dot, c):
    """Exact inverse of eq. 1's dynamic rows for one UAV, clipped (see :meth:`FixedWing.controls_for_rates`)."""
    phi, n, thrust = demand_for_rates_row(speed, gam, vdot, chi_dot, gam_dot, c)
    return clip_control_row(phi, n, thrust, c)


@njit(**_JIT)
def demand_excess_row(phi, n, thrust, c):
    """How far a demanded (phi, n, T) lies beyond the control limits: ``|phi| - phi_max`` [rad],
    ``max(n_min - n, n - n_max)`` [g], ``max(-T, T - T_max)`` [N] (<= 0: inside, no saturation)."""
    return (abs(phi) - c[C_BANK_MAX], fmax(c[C_N_MIN] - n, n - c[C_N_MAX]),
            fmax(-thrust, thrust - c[C_THRUST_MAX]))


@njit(**_JIT)
def roll_limit(bank, bank_cmd, max_step):
    """The flown bank after one step of the rate-limited roll: ``bank_cmd`` if it lies within
    ``max_step`` (= roll_rate_max * dt) of the flown ``bank``, else ``bank +- max_step`` towards it."""
    d = bank_cmd - bank
    if not abs(d) > max_step:  # (a nan command stays nan)
        return bank_cmd
    return bank + max_step if d > 0.0 else bank - max_step


@njit(**_JIT)
def _derivatives_kernel(state, controls, c, out):
    for i in range(state.shape[0]):
        gc, gs, tpm, ind = control_terms(controls[i, PHI], controls[i, N_LOAD], controls[i, THRUST], c)
        d = eq1(state[i, V], state[i, GAMMA], state[i, CHI], gc, gs, tpm, ind, c)
        for k in range(STATE_DIM):
            out[i, k] = d[k]


@njit(**_JIT)
def _rates_kernel(state, controls, c, out):
    for i in range(state.shape[0]):
        gc, gs, tpm, ind = control_terms(controls[i, PHI], controls[i, N_LOAD], controls[i, THRUST], c)
        d = eq1(state[i, V], state[i, GAMMA], state[i, CHI], gc, gs, tpm, ind, c)
        out[i, 0], out[i, 1], out[i, 2] = d[V], d[CHI], d[GAMMA]


@njit(**_JIT)
def _rk4_kernel(state, controls, c, dt, out):
    half, sixth = 0.5 * dt, dt / 6.0
    for i in range(state.shape[0]):
        phi, n, thrust = clip_control_row(controls[i, PHI], controls[i, N_LOAD], controls[i, THRUST], c)
        gc, gs, tpm, ind = control_terms(phi, n, thrust, c)
        v0, g0, c0 = state[i, V], state[i, GAMMA], state[i, CHI]
        # eq. 1 does not depend on position: the stages need only (V, gamma, chi)
        k1 = eq1(v0, g0, c0, gc, gs, tpm, ind, c)
        k2 = eq1(v0 + half * k1[V], g0 + half * k1[GAMMA], c0 + half * k1[CHI], gc, gs, tpm, ind, c)
        k3 = eq1(v0 + half * k2[V], g0 + half * k2[GAMMA], c0 + half * k2[CHI], gc, gs, tpm, ind, c)
        k4 = eq1(v0 + dt * k3[V], g0 + dt * k3[GAMMA], c0 + dt * k3[CHI], gc, gs, tpm, ind, c)
        for k in range(STATE_DIM):
            out[i, k] = state[i, k] + sixth * (k1[k] + 2.0 * k2[k] + 2.0 * k3[k] + k4[k])
        out[i, CHI] = fwrap(out[i, CHI])


@njit(**_JIT)
def _controls_for_rates_kernel(state, rates, c, out):
    for i in range(state.shape[0]):
        out[i, PHI], out[i, N_LOAD], out[i, THRUST] = controls_for_rates_row(
            state[i, V], state[i, GAMMA], rates[i, 0], rates[i, 1], rates[i, 2], c)


@njit(**_JIT)
def _tally(count, worst, i, k, excess, threshold):
    """Count one saturation of limit ``k`` for UAV ``i`` if ``excess`` passes ``threshold``; keep the worst."""
    if excess > worst[i, k]:  # (a nan excess is ignored)
        worst[i, k] = excess
    if excess > threshold:
        count[i, k] += 1
        return True
    return False


@njit(**_JIT)
def _fly_kernel(state, rates, pilot, flying, bank, roll_step, dt, threshold, c, out, count, worst):
    """The flown (phi, n, T) of the virtual controls ``rates``, and the step's saturation tally.

    Per UAV: the demanded controls (:func:`demand_for_rates_row`), clipped to the control limits
    (:func:`clip_control_row`); with ``roll_step >= 0`` the flown ``bank`` moves towards the
    clipped bank by at most ``roll_step`` (:func:`roll_limit`) and is updated in place. For the
    UAVs ``flying``, each demanded excess (:func:`demand_excess_row` of phi, n, T; roll rate
    ``|bank_cmd - bank| / dt - roll_rate_max``) that passes its ``threshold[k]`` is counted in
    ``count[i, k]`` (k = 0..3) and its worst kept in ``worst[i, k]``; ``count[i, 4]`` counts the
    UAV-steps with any of them saturated, ``count[i, 5]`` the UAV-steps accounted. The
    autopilot's excess ``pilot`` (phi, n, T of its LQR law) is tallied alike in ``count[i, 6..8]``,
    ``worst[i, 4..6]`` and ``count[i, 9]`` (any), then consumed (reset to -inf).
    """
    roll = roll_step >= 0.0
    for i in range(state.shape[0]):
        phi_d, n_d, t_d = demand_for_rates_row(state[i, V], state[i, GAMMA], rates[i, 0], rates[i, 1], rates[i, 2], c)
        phi, n, thrust = clip_control_row(phi_d, n_d, t_d, c)
        e_phi, e_n, e_t = demand_excess_row(phi_d, n_d, t_d, c)
        e_roll = -math.inf
        if roll:
            e_roll = (abs(phi - bank[i]) - roll_step) / dt
            phi = roll_limit(bank[i], phi, roll_step)
            bank[i] = phi
        out[i, PHI], out[i, N_LOAD], out[i, THRUST] = phi, n, thrust
        if flying[i]:
            hit = _tally(count, worst, i, 0, e_phi, threshold[0])
            hit = _tally(count, worst, i, 1, e_n, threshold[1]) or hit
            hit = _tally(count, worst, i, 2, e_t, threshold[2]) or hit
            if roll:
                hit = _tally(count, worst, i, 3, e_roll, threshold[3]) or hit
            if hit:
                count[i, 4] += 1
            count[i, 5] += 1
            hit = False
            for k in range(3):
                if pilot[i, k] > worst[i, 4 + k]:
                    worst[i, 4 + k] = pilot[i, k]
                if pilot[i, k] > threshold[k]:
                    count[i, 6 + k] += 1
                    hit = True
            if hit:
                count[i, 9] += 1
        pilot[i, 0] = pilot[i, 1] = pilot[i, 2] = -math.inf


@njit(**_JIT)
def _rate_bounds_kernel(state, pushover, c, lower, upper):
    for i in range(state.shape[0]):
        vd_lo, vd_hi, chi_rate, gam_lo, gam_hi = rate_bounds_row(state[i, V], state[i, GAMMA], pushover, c)
        lower[i, 0], lower[i, 1], lower[i, 2] = vd_lo, -chi_rate, gam_lo
        upper[i, 0], upper[i, 1], upper[i, 2] = vd_hi, chi_rate, gam_hi


def _rows(a, n: int | None = None) -> np.ndarray:
    """``a`` as a C-contiguous float64 2-D array (what the kernels are compiled for), one row
    per UAV; a single row is broadcast to ``n`` rows, as the array code broadcast it."""
    a = np.ascontiguousarray(a, dtype=np.float64)
    if n is not None and a.shape[0] != n and a.shape[0] == 1:
        a = np.ascontiguousarray(np.broadcast_to(a, (n,) + a.shape[1:]))
    return a


class FixedWing:
    """The point-mass fixed-wing model of the paper's eq. 1, vectorized over all UAVs.

    Controls are bank ``phi``, load factor ``n = L / (m g)`` and thrust ``T``, held constant over
    a step (zero-order hold) and integrated with fixed-step RK4. Controls are clipped to the
    envelope before they act, so the vehicle cannot leave its control limits (the commands that
    had to be clipped are counted by :class:`SaturationTally`, which also rate-limits the bank
    when the envelope sets ``roll_rate_max_deg``); the state limits
    (speed, vertical rate, altitude) are protected by the autopilot and the safety filter, and
    any excursion is counted by the metrics.

    The safety filter works with the control-affine *virtual controls* u = (V', chi', gamma');
    :meth:`rates` and :meth:`controls_for_rates` map between them and (phi, n, T) exactly, and
    :meth:`rate_bounds` gives a box of virtual controls that is admissible everywhere inside it.

    Every method evaluates the compiled per-UAV functions of this module (:func:`eq1`,
    :func:`drag_polar`, ...), the one implementation of the model. The airframe and envelope
    constants are gathered once (:attr:`_coef`), when either is set.
    """

    name = "fixed-wing"
    supports_rates = True
    pushover = 0.15

    def __init__(self, airframe: Airframe | None = None, envelope: Envelope | None = None):
        self._airframe = airframe or Airframe()
        self.envelope = envelope or Envelope()

    @property
    def airframe(self) -> Airframe:
        return self._airframe

    @airframe.setter
    def airframe(self, value: Airframe) -> None:
        self._airframe = value
        self._gather()

    @property
    def envelope(self) -> Envelope:
        return self._envelope

    @envelope.setter
    def envelope(self, value: Envelope) -> None:
        self._envelope = value
        self._gather()

    def _gather(self) -> None:
        """The constants the kernels read (layout ``C_*``), computed as the array code computed them."""
        a, e = self._airframe, self._envelope
        c = np.empty(N_COEF)
        c[C_MASS], c[C_WING], c[C_CD0], c[C_K], c[C_RHO] = a.mass, a.wing_area, a.cd0, a.induced_drag_k, a.air_density
        c[C_PARASITE] = 0.5 * a.air_density * a.wing_area * a.cd0 / a.mass
        c[C_INDUCED_DEN] = 0.5 * a.air_density * a.wing_area * a.mass
        c[C_HALF_RHO_S] = 0.5 * a.air_density * a.wing_area
        c[C_BANK_MAX] = e.bank_max
        c[C_TAN_BANK_MAX] = np.tan(e.bank_max)
        c[C_N_MIN], c[C_N_MAX], c[C_THRUST_MAX] = e.n_min, e.n_max, e.thrust_max
        self._coef = c
        self._control_lo = np.array([-e.bank_max, e.n_min, 0.0])
        self._control_hi = np.array([e.bank_max, e.n_max, e.thrust_max])

    def acceleration_bound(self) -> float:
        """An upper bound [m/s^2] on ``|p''|``, the inertial acceleration, anywhere in the envelope.

        Along the velocity ``V' = (T - D)/m - g sin(gamma)``, so ``|V'| <= max(T_max, D_max)/m + g``
        with ``D_max`` the drag at ``v_max`` and ``n_max``; across it the lift ``g n`` and gravity's
        normal part ``g cos(gamma)`` give at most ``g (n_max + 1)``. The two are orthogonal, so
        ``|p''| <= sqrt(along^2 + across^2)``. Used to bound the error of interpolating a step
        linearly (:mod:`fieldctl.separation`).
        """
        e = self._envelope
        d_max = float(self.drag(e.v_max, e.n_max))
        along = max(e.thrust_max, d_max) / self._airframe.mass + G0
        across = G0 * (e.n_max + 1.0)
        return float(math.hypot(along, across))

    # -- aerodynamics ---------------------------------------------------------------------
    def drag(self, speed, load_factor):
        """Drag D(V, n) of the quadratic polar (eq. 1 with CL from the load factor); broadcasts like numpy."""
        a = self._airframe
        return _drag_ufunc()(speed, load_factor, a.mass, a.wing_area, a.cd0, a.induced_drag_k, a.air_density)

    def drag_speed_derivative(self, speed, load_factor):
        """dD/dV at fixed load factor (used by the linearization of the autopilot)."""
        a = self.airframe
        rho_s = 0.5 * a.air_density * a.wing_area
        w = load_factor * a.mass * G0
        v = np.maximum(speed, 1e-3)
        return 2.0 * rho_s * a.cd0 * v - 2.0 * a.induced_drag_k * w**2 / (rho_s * v**3)

    # -- equations of motion --------------------------------------------------------------
    def clip_controls(self, controls: np.ndarray) -> np.ndarray:
        return np.minimum(np.maximum(controls, self._control_lo), self._control_hi)

    def derivatives(self, state: np.ndarray, controls: np.ndarray) -> np.ndarray:
        """Time derivative of the state under (phi, n, T): eq. 1 (:func:`eq1`), row for row."""
        state = _rows(state)
        out = np.empty((len(state), STATE_DIM))
        _derivatives_kernel(state, _rows(controls, len(state)), self._coef, out)
        return out

    def step(self, state: np.ndarray, controls: np.ndarray, dt: float) -> np.ndarray:
        """One RK4 step of eq. 1 (:func:`eq1`) with the (clipped) controls held over ``dt``."""
        state = _rows(state)
        out = np.empty((len(state), STATE_DIM))
        _rk4_kernel(state, _rows(controls, len(state)), self._coef, float(dt), out)
        return out

    # -- virtual controls u = (V', chi', gamma') ------------------------------------------
    def rates(self, state: np.ndarray, controls: np.ndarray) -> np.ndarray:
        """Virtual controls (V', chi', gamma') produced by (phi, n, T): the last three rows of eq. 1."""
        state = _rows(state)
        out = np.empty((len(state), 3))
        _rates_kernel(state, _rows(controls, len(state)), self._coef, out)
        return out

    def controls_for_rates(self, state: np.ndarray, rates: np.ndarray) -> np.ndarray:
        """Exact inverse of eq. 1's dynamic rows: the (phi, n, T) that produce (V', chi', gamma').

        ``n cos(phi) = V gamma'/g + cos(gamma)``, ``n sin(phi) = V cos(gamma) chi'/g``, and
        ``T = m (V' + g sin(gamma)) + D(V, n)``. The result is clipped to the envelope; inside
        :meth:`rate_bounds` no clipping occurs.
        """
        state = _rows(state)
        out = np.empty((len(state), 3))
        _controls_for_rates_kernel(state, _rows(rates, len(state)), self._coef, out)
        return out

    def rate_bounds(self, state: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """A box of virtual controls that maps into the control limits, per UAV.

        Returns ``(lower, upper)``, each (N, 3) over (V', chi', gamma'). Construction, with
        ``A = n cos(phi)`` and ``B = n sin(phi)``: gamma' spans ``A`` in ``[a_lo, a_hi]``,
        chi' spans ``|B| <= a_lo tan(phi_max)`` so that the bank limit holds at every corner,
        ``a_hi = sqrt(n_max^2 - B_max^2)`` so that the load-factor limit holds at every corner,
        and ``a_lo = max(n_min, cos(gamma) - pushover)`` with ``pushover = 0.15`` g, which keeps 85 %
        of the level-turn rate while still allowing gamma' of -0.15 g / V.
        The turn-rate bound is therefore ``g a_lo tan(phi_max) / (V cos(gamma))``, which is the
        level-turn bound ``g n sin(phi_max)/(V cos(gamma))`` at ``n = a_lo / cos(phi_max)``.
        V' spans the thrust range minus the drag at the worst load factor in the box, and
        minus ``g sin(gamma)``. Evaluated by :func:`rate_bounds_row`.
        """
        state = _rows(state)
        lower = np.empty((len(state), 3))
        upper = np.empty((len(state), 3))
        _rate_bounds_kernel(state, float(self.pushover), self._coef, lower, upper)
        return lower, upper

    def initial_state(self, positions, speeds, headings, gammas=None) -> np.ndarray:
        n = len(positions)
        s = np.zeros((n, STATE_DIM))
        s[:, :3] = positions
        s[:, V] = speeds
        s[:, CHI] = wrap_angle(headings)
        s[:, GAMMA] = 0.0 if gammas is None else gammas
        return s


class SaturationTally:
    """What the vehicle did with the commands of one run: the flown bank and the saturations.

    The simulator keeps one per run (fixed-wing only) and flies every step through :meth:`fly`
    instead of :meth:`FixedWing.controls_for_rates`; :meth:`totals` is what the run hands to the
    metrics (``RunLog.extra["saturation"]``).

    Saturation accounting. At every simulation step (whatever ``[simulation] log_every`` keeps),
    for every UAV flying then, and for each of :data:`SATURATION_LIMITS`, the *demanded* value is
    compared with its limit, against what was flown:

    * bank ``phi`` [rad], load factor ``n`` [g], thrust ``T`` [N]: the demand is the unclipped
      inverse (:func:`demand_for_rates_row`) of the virtual controls the method or filter asked
      for (the u the simulator flies); the flown value is its clip to the control limits;
    * roll rate [rad/s] (only with ``roll_rate_max_deg``): the demand is ``|phi_cmd -
      phi_prev| / dt``, with ``phi_cmd`` the bank-clipped command and ``phi_prev`` the bank flown
      over the previous step; the flown roll rate is at most ``roll_rate_max``.

    A UAV-step whose demand lies beyond a limit by more than ``ENVELOPE_TOLERANCE * max(1,
    |limit|)`` is one saturation of that limit (it was flown clipped); the worst demanded excess
    is kept. Counts are per UAV-step: a step saturating bank and load factor counts once for
    each, and once in ``any_count``. The autopilot's box of virtual controls and the safety
    filter's QP keep their u inside the limits, so a saturation here means a method or filter
    asked for what the vehicle cannot fly, or a bank that it cannot roll to in one step.

    Separately, when the autopilot is handed :attr:`pilot_excess` (``FixedWingAutopilot.rates(...,
    excess=)``), the UAV-steps where its LQR law demanded (phi, n, T) beyond the limits before it
    clipped them are counted (``autopilot``): how hard the commanded velocities drive the tracking
    loop into its limits (a filter that acts on u directly bypasses this stage).

    Roll dynamics. With ``Envelope.roll_rate_max_deg`` set the bank is rate-limited: the flown
    bank moves towards the commanded (bank-clipped) one by at most ``roll_rate_max * dt`` per step
    (:func:`roll_limit`), and is held over the step like the other controls; load factor and
    thrust act as commanded (so while the bank lags, the lift's split between turn and climb
    differs from what the virtual controls asked for). The flown bank is carried here
    (:attr:`bank`, wings level at the start), not in the state rows, which stay (x, y, h, V,
    gamma, chi); methods do not see it. Unset, the bank is the command, as in eq. 1, and
    :meth:`fly` returns exactly :meth:`FixedWing.controls_for_rates`.
    """

    limits = SATURATION_LIMITS

    def __init__(self, vehicle: FixedWing, count: int, dt: float):
        env = vehicle.envelope
        self.vehicle = vehicle
        self.dt = float(dt)
        rr = env.roll_rate_max
        self.roll_rate_max = rr
        self.roll_step = -1.0 if rr is None else rr * self.dt
        self.bank = np.zeros(count)
        self.pilot_excess = np.full((count, 3), -np.inf)
        """The autopilot's demanded excess of (phi, n, T) this step (written by it, consumed by :meth:`fly`)."""
        self.count = np.zeros((count, 10), np.int64)
        self.worst = np.full((count, 7), -np.inf)
        scale = np.maximum(1.0, np.abs([env.bank_max, env.n_max, env.thrust_max, rr or 0.0]))
        self.threshold = ENVELOPE_TOLERANCE * scale
        self._everyone = np.ones(count, dtype=bool)

    def fly(self, state: np.ndarray, rates: np.ndarray, flying: np.ndarray | None = None) -> np.ndarray:
        """The (phi, n, T) flown for the virtual controls ``rates`` over the next step (clipped, and
        rate-limited in bank when the envelope says so); tallies the saturations of the UAVs
        ``flying`` (default: all) and advances the flown bank. Evaluated by :func:`_fly_kernel`."""
        state = _rows(state)
        n = len(state)
        out = np.empty((n, 3))
        _fly_kernel(state, _rows(rates, n), self.pilot_excess, self._everyone if flying is None else flying,
                    self.bank, self.roll_step, self.dt, self.threshold, self.vehicle._coef, out, self.count,
                    self.worst)
        return out

    def totals(self) -> dict:
        """The run's totals, a plain dict.

        ``count`` (saturated UAV-steps), ``time_s`` (``count * dt``, UAV-seconds) and
        ``demand_excess`` (worst demanded excess, in ``units``; 0 if never saturated; NaN for the
        roll rate when it is not modelled), ``demand_worst`` (the same signed, over every UAV-step
        accounted: negative is the tightest margin of a run that never saturated; NaN when no step
        was accounted or the limit is not modelled), each per limit of ``limits``; ``any_count`` (UAV-steps
        with any limit saturated), ``uav_steps`` (UAV-steps accounted), ``dt``, ``roll_rate_max``
        [rad/s] or None, ``per_uav_count`` (per limit, a list over the UAVs); ``autopilot``: the
        same ``count`` and ``demand_excess`` for the autopilot's LQR law (phi, n, T) and its
        ``any_count``.
        """
        c, w = self.count, self.worst
        out = {"limits": list(SATURATION_LIMITS), "units": dict(zip(SATURATION_LIMITS, SATURATION_UNITS)),
               "dt": self.dt, "roll_rate_max": self.roll_rate_max, "uav_steps": int(c[:, 5].sum()),
               "any_count": int(c[:, 4].sum()), "count": {}, "time_s": {}, "demand_excess": {},
               "demand_worst": {}, "per_uav_count": {},
               "autopilot": {"any_count": int(c[:, 9].sum()), "count": {}, "demand_excess": {}}}
        for k, lim in enumerate(SATURATION_LIMITS):
            cnt = int(c[:, k].sum())
            out["count"][lim] = cnt
            out["time_s"][lim] = cnt * self.dt
            out["per_uav_count"][lim] = c[:, k].tolist()
            worst = float(w[:, k].max()) if len(w) else -math.inf
            if lim == "roll_rate" and self.roll_rate_max is None:
                out["demand_excess"][lim] = out["demand_worst"][lim] = float("nan")
            else:
                out["demand_excess"][lim] = worst if cnt else 0.0
                out["demand_worst"][lim] = worst if math.isfinite(worst) else float("nan")
        for k, lim in enumerate(SATURATION_LIMITS[:3]):
            cnt = int(c[:, 6 + k].sum())
            out["autopilot"]["count"][lim] = cnt
            out["autopilot"]["demand_excess"][lim] = float(w[:, 4 + k].max()) if cnt else 0.0
        return out


@dataclass(frozen=True)
class ParticleLimits:
    """Limits of the paper's particle (a double integrator): speed and acceleration bounds."""

    speed_max: float = 25.0
    accel_max: float = 3.0


class Particle:
    """The paper's "virtual world" particle: a double integrator that may start from rest.

    ``p'' = a`` with ``|a| <= accel_max`` and ``|p'| <= speed_max``; the control is the
    acceleration vector. It exists to reproduce the published figures (particles of 1 kg that
    start at zero speed); everything else flies :class:`FixedWing`.
    """

    name = "particle"
    supports_rates = False

    def __init__(self, limits: ParticleLimits | None = None):
        self.limits = limits or ParticleLimits()

    def clip_controls(self, accel: np.ndarray) -> np.ndarray:
        norm = np.linalg.norm(accel, axis=1, keepdims=True)
        scale = np.minimum(1.0, self.limits.accel_max / np.maximum(norm, 1e-12))
        return accel * scale

    def acceleration_bound(self) -> float:
        """An upper bound [m/s^2] on ``|p''|``: the acceleration limit (the speed cap only shortens steps)."""
        return float(self.limits.accel_max)

    def controls_for_rates(self, state: np.ndarray, accel: np.ndarray) -> np.ndarray:
        """The particle's control is its acceleration: the identity, clipped to ``accel_max``."""
        return self.clip_controls(accel)

    def step(self, state: np.ndarray, controls: np.ndarray, dt: float) -> np.ndarray:
        """Exact step of the double integrator under constant acceleration, then the speed cap."""
        a = self.clip_controls(controls)
        vel = velocity_vectors(state)
        pos = state[:, :3] + vel * dt + 0.5 * a * dt**2
        vel = vel + a * dt
        speed = np.linalg.norm(vel, axis=1, keepdims=True)
        vel = vel * np.minimum(1.0, self.limits.speed_max / np.maximum(speed, 1e-12))
        out = np.empty_like(state)
        out[:, :3] = pos
        out[:, V], out[:, GAMMA], out[:, CHI] = polar_from_velocity(vel, state[:, CHI])
        return out

    def initial_state(self, positions, speeds, headings, gammas=None) -> np.ndarray:
        return FixedWing.initial_state(self, positions, speeds, headings, gammas)


__all__ = [
    "G0", "X", "Y", "H", "V", "GAMMA", "CHI", "STATE_DIM", "STATE_NAMES", "CONTROL_NAMES",
    "PHI", "N_LOAD", "THRUST", "Airframe", "Envelope", "FixedWing", "Particle", "ParticleLimits",
    "velocity_vectors", "polar_from_velocity", "wrap_angle", "clip", "row_norm",
    "SATURATION_LIMITS", "SATURATION_UNITS", "ENVELOPE_TOLERANCE", "SaturationTally",
]
