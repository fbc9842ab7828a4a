"""The vehicle models: the 3-D point-mass fixed-wing of the paper's eq. 1, and the paper's particle.

This module is the one place where the equations of motion, the flight envelope and the
kinematics that the safety filter differentiates live. Every other package imports them.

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
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

G0 = 9.80665
"""Standard gravity [m/s^2]."""

X, Y, H, V, GAMMA, CHI = range(6)
STATE_DIM = 6
STATE_NAMES = ("x", "y", "h", "V", "gamma", "chi")
PHI, N_LOAD, THRUST = range(3)
CONTROL_NAMES = ("phi", "n", "T")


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
    ``roll_rate_max_deg`` is optional (``None``: bank changes instantly, as in eq. 1).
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
    v, gam, chi = state[:, V], state[:, GAMMA], state[:, CHI]
    vcg = v * np.cos(gam)
    out = np.empty((len(state), 3))
    out[:, 0] = vcg * np.cos(chi)
    out[:, 1] = vcg * np.sin(chi)
    out[:, 2] = v * np.sin(gam)
    return out


def row_norm(a: np.ndarray) -> np.ndarray:
    """Euclidean norm of each row of ``a`` (cheaper than ``np.linalg.norm(a, axis=1)`` on small arrays)."""
    return np.sqrt(np.einsum("ij,ij->i", a, a))


def polar_from_velocity(vel: np.ndarray, chi_default: np.ndarray | None = None):
    """Speed, flight-path angle and heading of inertial velocity vectors (eqs. 2, 3, 20).

    Where the horizontal speed is zero the heading is undefined; ``chi_default`` is kept there.
    """
    vh = np.hypot(vel[:, 0], vel[:, 1])
    speed = np.sqrt(vh**2 + vel[:, 2] ** 2)
    gam = np.arctan2(vel[:, 2], vh)
    chi = np.arctan2(vel[:, 1], vel[:, 0])
    if chi_default is not None:
        chi = np.where(vh > 1e-9, chi, chi_default)
    return speed, gam, chi


class FixedWing:
    """The point-mass fixed-wing model of the paper's eq. 1, vectorized over all UAVs.

    Controls are bank ``phi``, load factor ``n = L / (m g)`` and thrust ``T``, held constant over
    a step (zero-order hold) and integrated with fixed-step RK4. Controls are clipped to the
    envelope before they act, so the vehicle cannot leave its control limits; the state limits
    (speed, vertical rate, altitude) are protected by the autopilot and the safety filter, and
    any excursion is counted by the metrics.

    The safety filter works with the control-affine *virtual controls* u = (V', chi', gamma');
    :meth:`rates` and :meth:`controls_for_rates` map between them and (phi, n, T) exactly, and
    :meth:`rate_bounds` gives a box of virtual controls that is admissible everywhere inside it.
    """

    name = "fixed-wing"
    supports_rates = True
    pushover = 0.15

    def __init__(self, airframe: Airframe | None = None, envelope: Envelope | None = None):
        self.airframe = airframe or Airframe()
        self.envelope = envelope or Envelope()
        e = self.envelope
        self._control_lo = np.array([-e.bank_max, e.n_min, 0.0])
        self._control_hi = np.array([e.bank_max, e.n_max, e.thrust_max])

    # -- aerodynamics ---------------------------------------------------------------------
    def drag(self, speed, load_factor):
        """Drag D(V, n) of the quadratic polar (eq. 1 with CL from the load factor)."""
        a = self.airframe
        qs = 0.5 * a.air_density * np.maximum(speed, 1e-3) ** 2 * a.wing_area
        cl = load_factor * a.mass * G0 / qs
        return qs * (a.cd0 + a.induced_drag_k * cl**2)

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
        """Time derivative of the state under (phi, n, T): eq. 1, row for row."""
        return self._derivatives(state, *self._control_terms(controls))

    def _control_terms(self, controls):
        """Per-UAV constants of eq. 1 under held controls: (g n cos phi, g n sin phi, T/m, n^2 k_i)."""
        a = self.airframe
        n = controls[:, N_LOAD]
        gn = G0 * n
        # induced drag per unit mass: K CL^2 q S / m = K (n m g)^2 / (q S m)
        induced = a.induced_drag_k * (n * a.mass * G0) ** 2 / (0.5 * a.air_density * a.wing_area * a.mass)
        return gn * np.cos(controls[:, PHI]), gn * np.sin(controls[:, PHI]), controls[:, THRUST] / a.mass, induced

    def _derivatives(self, state, gn_cos, gn_sin, thrust_per_mass, induced):
        a = self.airframe
        v = np.maximum(state[:, V], 1e-3)
        gam, chi = state[:, GAMMA], state[:, CHI]
        cg, sg = np.cos(gam), np.sin(gam)
        vcg = v * cg
        v2 = v * v
        d = np.empty_like(state)
        d[:, X] = vcg * np.cos(chi)
        d[:, Y] = vcg * np.sin(chi)
        d[:, H] = v * sg
        parasite = (0.5 * a.air_density * a.wing_area * a.cd0 / a.mass) * v2
        d[:, V] = thrust_per_mass - parasite - induced / v2 - G0 * sg
        d[:, GAMMA] = (gn_cos - G0 * cg) / v
        d[:, CHI] = gn_sin / vcg
        return d

    def step(self, state: np.ndarray, controls: np.ndarray, dt: float) -> np.ndarray:
        """One RK4 step of eq. 1 with the (clipped) controls held over ``dt``."""
        terms = self._control_terms(self.clip_controls(controls))
        k1 = self._derivatives(state, *terms)
        k2 = self._derivatives(state + 0.5 * dt * k1, *terms)
        k3 = self._derivatives(state + 0.5 * dt * k2, *terms)
        k4 = self._derivatives(state + dt * k3, *terms)
        out = state + (dt / 6.0) * (k1 + 2.0 * k2 + 2.0 * k3 + k4)
        out[:, CHI] = wrap_angle(out[:, CHI])
        return out

    # -- virtual controls u = (V', chi', gamma') ------------------------------------------
    def rates(self, state: np.ndarray, controls: np.ndarray) -> np.ndarray:
        """Virtual controls (V', chi', gamma') produced by (phi, n, T): the last three rows of eq. 1."""
        gn_cos, gn_sin, thrust_per_mass, induced = self._control_terms(controls)
        a = self.airframe
        v = np.maximum(state[:, V], 1e-3)
        gam = state[:, GAMMA]
        cg = np.cos(gam)
        out = np.empty((len(state), 3))
        out[:, 0] = (thrust_per_mass - (0.5 * a.air_density * a.wing_area * a.cd0 / a.mass) * v * v
                     - induced / (v * v) - G0 * np.sin(gam))
        out[:, 1] = gn_sin / (v * cg)
        out[:, 2] = (gn_cos - G0 * cg) / v
        return out

    def controls_for_rates(self, state: np.ndarray, rates: np.ndarray) -> np.ndarray:
        """Exact inverse of eq. 1's dynamic rows: the (phi, n, T) that produce (V', chi', gamma').

        ``n cos(phi) = V gamma'/g + cos(gamma)``, ``n sin(phi) = V cos(gamma) chi'/g``, and
        ``T = m (V' + g sin(gamma)) + D(V, n)``. The result is clipped to the envelope; inside
        :meth:`rate_bounds` no clipping occurs.
        """
        m = self.airframe.mass
        v = np.maximum(state[:, V], 1e-3)
        gam = state[:, GAMMA]
        a = v * rates[:, 2] / G0 + np.cos(gam)
        b = v * np.cos(gam) * rates[:, 1] / G0
        n = np.hypot(a, b)
        phi = np.arctan2(b, np.maximum(a, 1e-6))
        out = np.empty((len(state), 3))
        out[:, PHI] = phi
        out[:, N_LOAD] = n
        out[:, THRUST] = m * (rates[:, 0] + G0 * np.sin(gam)) + self.drag(v, n)
        return self.clip_controls(out)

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
        minus ``g sin(gamma)``.
        """
        e = self.envelope
        m = self.airframe.mass
        v = np.maximum(state[:, V], 1e-3)
        gam = state[:, GAMMA]
        cg = np.cos(gam)
        a_lo = np.minimum(np.maximum(e.n_min, cg - self.pushover), cg)
        b_max = a_lo * np.tan(e.bank_max)
        a_hi = np.sqrt(np.maximum(e.n_max**2 - b_max**2, a_lo**2))
        chi_rate = G0 * b_max / (v * cg)
        gam_lo = G0 * (a_lo - cg) / v
        gam_hi = G0 * (a_hi - cg) / v
        # D(V, n) = q S CD0 + K (n m g)^2 / (q S): one q S for both bounds
        a = self.airframe
        qs = 0.5 * a.air_density * a.wing_area * v * v
        induced = a.induced_drag_k * (m * G0) ** 2 / qs
        parasite = qs * a.cd0
        d_lo = parasite + induced * a_lo**2
        d_hi = parasite + induced * (a_hi**2 + b_max**2)
        g_sin = G0 * np.sin(gam)
        vdot_lo = -d_lo / m - g_sin
        vdot_hi = (e.thrust_max - d_hi) / m - g_sin
        lower = np.empty((len(state), 3))
        upper = np.empty((len(state), 3))
        lower[:, 0], lower[:, 1], lower[:, 2] = vdot_lo, -chi_rate, gam_lo
        upper[:, 0], upper[:, 1], upper[:, 2] = vdot_hi, chi_rate, gam_hi
        return lower, upper

    def initial_state(self, positions, speeds, headings, gammas=None) -> np.ndarray:
        n = len(positions)
        s = np.zeros((n, STATE_DIM))
        s[:, :3] = positions
        s[:, V] = speeds
        s[:, CHI] = wrap_angle(headings)
        s[:, GAMMA] = 0.0 if gammas is None else gammas
        return s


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
]
