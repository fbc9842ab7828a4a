"""The named structures the kernels take: parameters, inputs and the filter's scratch.

Every structure is a :class:`typing.NamedTuple`, which numba compiles as a typed named tuple:
a kernel reads ``params.separation_gain`` or ``rows.value`` as it would a local, at no cost.
Parameters are scalars fixed at the filter's reset (or per step, for the bank's codes); inputs
are the step's arrays; the scratch groups (:class:`Scratch`) are the arrays the kernels write,
one group per kind of entry (per UAV, per barrier row, per sensing edge, per QP, per report).
"""

from __future__ import annotations

from typing import NamedTuple

import numpy as np

_JIT = dict(cache=True, error_model="numpy", nogil=True)
_INLINE = dict(_JIT, inline="always")
"""The stages and helpers of a kernel: inlined into the kernel that calls them (numba's IR inlining),
which is then compiled as one function, as the single kernels they were split from. Compiled on
their own, each with its CPython wrapper unboxing the structures it takes, they cost about 40 %
more compile time. A function reads each field of a structure once, into a local (every read
of a field is a reference taken and dropped: fewer of them compile faster), and one that takes
structures is not called inside a loop (binding a structure takes a reference to each of its
arrays: per UAV, that doubled the run time of ``settle``); helpers called per UAV or per edge
take arrays."""


def plain(*args):
    """``args`` (as a list) with every named tuple as a plain tuple: what a compiled kernel is called with (``*``).

    numba types a plain tuple of arrays in its compiled dispatcher, but a named tuple in Python,
    at some 1 us per field and call (40 us per call for the scratch groups); the kernels take
    plain tuples and name them again inside (:func:`safety_filter.kernels.rows.uav_rows`).
    """
    return [tuple(a) if isinstance(a, tuple) else a for a in args]   # a list: a third faster than a generator


INF = 1.0e30
"""OSQP's infinity (``OSQP_INFTY``); bounds beyond it are clipped to it (``safety_filter.qp.INF``)."""
N_QP_VARS = 5
"""Variables of every filter QP (``safety_filter.qp.N_VARS``): a compile-time constant in the kernels."""

ENV_SPEED_MIN, ENV_SPEED_MAX, ENV_CLIMB, ENV_DESCENT, ENV_FLOOR, ENV_CEILING = range(6)
"""The envelope barriers of :func:`envelope_row`, in the filter's row order (``ENV_NAMES``)."""
N_ENV = 6
"""Envelope rows per UAV (rows ``0 .. N_ENV - 1`` of every UAV's QP, one per ``ENV_*`` code)."""
NO_CONFLICT = 1.0e9
"""Added to the urgency [s] of a neighbour not in conflict (``RowParams.conflicts_only``): beyond
twice any look-ahead, so it is not held, and after every conflict under the row cap."""


# ------------------------------------------------------------------------------------------
# parameters
class RowParams(NamedTuple):
    """The scalars of the row stages (:func:`safety_filter.kernels.rows.uav_rows`)."""

    pull_up: float
    """Guaranteed pull-up acceleration of the altitude floor's braking distance [m/s^2]."""
    push_over: float
    """Guaranteed push-over acceleration of the altitude ceiling's braking distance [m/s^2]."""
    envelope_gain: float
    """Class-K gain ``k`` of the envelope rows [1/s]."""
    separation_gain: float
    """Class-K gain ``k`` of the separation rows [1/s]."""
    vertical_scale: float
    """``s`` of the separation ellipsoid as a ball in ``(x, y, s h)``."""
    sep_radius: float
    """Radius of that ball (margins included) [m]."""
    sep_offset: float
    """The right-hand-rule offset of the ball's centre [m]."""
    look_ahead: float
    """Conflict look-ahead [s] of the phase-in (``<= 0``: none)."""
    speed_floor: float
    """Speed [m/s] below which a UAV flies the fallback."""
    age_accel: float
    """Acceleration bound [m/s^2] of a neighbour in the ball's coordinates that widens the ball
    with the message's age (``max(1, s) a_max``)."""
    turn_rate: float
    """Common turn rate [rad/s] of the separation certificate (:func:`turn_row`; ``0``: the cone)."""
    conflicts_only: bool = False
    """Hold only the pairs in conflict (``separation_hold = "conflicts"``): a neighbour whose
    straight relative path misses the keep-out is ranked after every conflict and not held."""


class EnvelopeBounds(NamedTuple):
    """The envelope rows' bounds with their sampled-data margins (in ``ENV_*`` order)."""

    speed_min: float
    """``v_min + m_V`` [m/s]."""
    speed_max: float
    """``v_max - m_V`` [m/s]."""
    climb: float
    """Climb-rate limit ``climb - m_w`` [m/s]."""
    descent: float
    """Descent-rate limit ``descent - m_w`` [m/s]."""
    floor: float
    """Altitude floor ``h_min + m_h`` [m]."""
    ceiling: float
    """Altitude ceiling ``h_max - m_h`` [m]."""


class QPParams(NamedTuple):
    """The scalars of :func:`safety_filter.kernels.qp_data.qp_rows`."""

    weight_speed: float
    """``sqrt(w_V)``: the weight of ``V'`` in the QP's coordinates ``z``."""
    weight_turn: float
    """``sqrt(w_chi)``: the weight of the lateral acceleration ``V cos(g) chi'``."""
    weight_climb: float
    """``sqrt(w_g)``: the weight of the normal acceleration ``V gamma'``."""
    speed_floor: float
    """Speed [m/s] below which the weights use the floor instead of ``V``."""
    slack_linear: float
    """The separation slack's linear price (``q[3]``); the envelope's is ``envelope_priority`` times it."""
    envelope_priority: float
    """How much dearer the envelope's slack is than separation's."""
    n_env: int
    """Envelope rows (the rows after them are the keep-out rows)."""
    osqp_values: bool
    """Write OSQP's CSC values of ``A`` (else the rows ``rows_z`` themselves)."""


class SettleParams(NamedTuple):
    """The tolerances and the bank's status codes of :func:`safety_filter.kernels.solve.settle`."""

    intervention_tol: float
    """Change of the weighted acceleration [m/s^2] that counts as an intervention."""
    slack_tol: float
    """Slack [m/s^2] above which a step counts as infeasible."""
    active_tol: float
    """Relative tolerance within which a row or a box bound counts as active."""
    n_env: int
    """Envelope rows (the rows after them are the keep-out rows: separation, obstacles, geofence)."""
    ok_codes: np.ndarray
    """The solver's status codes of a usable solution."""
    exact_codes: np.ndarray
    """The status codes whose solution is the exact optimum (may be empty)."""


# ------------------------------------------------------------------------------------------
# inputs of one step
class UavInputs(NamedTuple):
    """What the filter receives per UAV."""

    state: np.ndarray
    """(N, 6): the UAVs' own states (row ``i`` is read for UAV ``i`` only)."""
    u_ref: np.ndarray
    """(N, 3): the reference commands."""
    active: np.ndarray
    """(N,) bool."""
    cooperative: np.ndarray
    """(N,) bool."""


class Messages(NamedTuple):
    """The sensing graph's edges and their messages (``src`` senses ``dst``)."""

    src: np.ndarray
    """(E,) int."""
    dst: np.ndarray
    """(E,) int."""
    heard: np.ndarray
    """(E, 6): the state of ``dst[e]`` as last heard by ``src[e]``."""
    age: np.ndarray
    """(E,): seconds since that message was sent."""
    mutual: np.ndarray
    """(E,) bool: the reverse edge ``dst[e] -> src[e]`` exists this step."""


class Solutions(NamedTuple):
    """The bank's answers for the M UAVs solved."""

    x: np.ndarray
    """(M, 5): the solutions ``(z, slack_sep, slack_env)``."""
    status: np.ndarray
    """(M,): the solver's status codes."""
    times: np.ndarray
    """(M,): the solve times [s]."""


class Fallback(NamedTuple):
    """The UAVs flying the fallback and their commands."""

    idx: np.ndarray
    """(F,) int: the UAVs."""
    u: np.ndarray
    """(F, 3): their commands."""


# ------------------------------------------------------------------------------------------
# the scratch the kernels write (every entry, each step)
class UavScratch(NamedTuple):
    """Per UAV."""

    st: np.ndarray
    """(N, 6): the states with every non-finite row replaced by level flight at 1 m/s at the origin."""
    finite: np.ndarray
    """(N,) bool: whether a state is finite."""
    filtered: np.ndarray
    """(N,) bool: whether a UAV is filtered (active and cooperative)."""
    fr: np.ndarray
    """(N, 8): the velocity frames ``(V, cos g, sin g, cos chi, sin chi, vx, vy, vz)`` (:func:`frames`)."""
    fb_code: np.ndarray
    """(N,) int: a forced fallback: 1 a neighbour ``fb_arg`` reports a non-finite state, 2 a neighbour
    at the same position; 0 none (the first reason found, in edge order, wins)."""
    fb_arg: np.ndarray
    """(N,) int: the neighbour of ``fb_code``."""
    force_fb: np.ndarray
    """(N,) bool: filtered UAVs that fly the fallback (below the speed floor, or ``fb_code > 0``)."""
    solve: np.ndarray
    """(N,) int: in its first M entries, the filtered UAVs whose QP is to be solved."""
    rows_dropped: np.ndarray
    """(N,) int: kept edges left out by the row cap."""
    one_way: np.ndarray
    """(N,) int: rows to a cooperative neighbour that has no row for this UAV this step
    (responsibility 1 instead of 1/2)."""


class RowScratch(NamedTuple):
    """Per UAV and barrier row (N, R[, 3]): envelope rows 0..5, then separation, obstacles, geofence."""

    value: np.ndarray
    """(N, R): the barrier value ``h``."""
    gain: np.ndarray
    """(N, R, 3): ``dh/du``."""
    b: np.ndarray
    """(N, R): the bound of ``gain . u >= b`` (``-w (k h + drift)``)."""
    used: np.ndarray
    """(N, R) bool: whether the row is in use."""
    ids: np.ndarray
    """(N, R) int: the neighbour (or obstacle) id of a keep-out row."""
    relax: np.ndarray
    """(N, R): the look-ahead phase in [0, 1] of a separation row."""
    priority: np.ndarray
    """(N, R): the norm of a row in the QP's coordinates (its slack's price)."""
    certified: np.ndarray
    """(N, R) bool: rows of certified obstacle pieces (written by :mod:`safety_filter.obstacle_rows`)."""


class EdgeScratch(NamedTuple):
    """Per sensing edge (E, ...)."""

    kept: np.ndarray
    """(E,) bool: the edge was used (filtered source, active neighbour with a finite message)."""
    scaled: np.ndarray
    """(E,): the scaled distance ``|(dx, dy, s dh)|`` to the dead-reckoned neighbour."""
    order: np.ndarray
    """(E,) int: the kept edges grouped by source (stable)."""
    nb: np.ndarray
    """(E, 6): the dead-reckoned neighbour of a kept edge: position ``p + v age`` and velocity ``v``."""
    radius: np.ndarray
    """(E,): the keep-out ball's radius of a kept edge, widened with its message's age."""
    row: np.ndarray
    """(E,) bool: a kept edge got a separation row (it survived its source's row cap)."""


class QPScratch(NamedTuple):
    """The rows in the QP's weighted coordinates ``z = scale * u``, and the QPs of the UAVs solved."""

    lo: np.ndarray
    """(N, 3): the rate box's lower bounds (input)."""
    hi: np.ndarray
    """(N, 3): its upper bounds (input)."""
    scale: np.ndarray
    """(N, 3): ``z = scale * u``."""
    rows_z: np.ndarray
    """(N, R, 3): the rows ``a`` of ``a . z >= b_hat``, of norm ``priority``."""
    b_hat: np.ndarray
    """(N, R): their bounds."""
    b_req: np.ndarray
    """(N, R): the bounds phased in by the look-ahead (what the report judges)."""
    b_qp: np.ndarray
    """(N, R): those bounds capped at what the box can reach (what the QP gets)."""
    keep_row: np.ndarray
    """(N, R) bool: rows not implied by the box nor fully relaxed."""
    capped: np.ndarray
    """(N, R) bool: rows capped at what the box can reach."""
    uncontrollable: np.ndarray
    """(N, R) bool: rows without control authority while violated."""
    z_lo: np.ndarray
    """(N, 3): the box in ``z``."""
    z_hi: np.ndarray
    """(N, 3)."""
    z_ref: np.ndarray
    """(N, 3): the reference clipped into the box, in ``z``."""
    q: np.ndarray
    """(N, 5): rows 0..M-1 the linear cost of the UAVs solved."""
    lower: np.ndarray
    """(N, 5 + R): rows 0..M-1 the QPs' lower bounds (:class:`safety_filter.qp.QPLayout`)."""
    upper: np.ndarray
    """(N, 5 + R): their upper bounds."""


class ReportScratch(NamedTuple):
    """The commands and the report's figures (:func:`safety_filter.kernels.solve.settle`)."""

    ok: np.ndarray
    """(M,) bool: the solution of the k-th UAV solved is usable."""
    solve_time: np.ndarray
    """(N,): solve time [s] (0 where not solved)."""
    codes: np.ndarray
    """(N,) int: the solver's status code (0 where not solved)."""
    u: np.ndarray
    """(N, 3): the commands."""
    z: np.ndarray
    """(N, 3): the commands in ``z``."""
    slack: np.ndarray
    """(N,): the largest deficit of a row, or the slack variable [m/s^2]."""
    infeasible: np.ndarray
    """(N,) bool."""
    intervened: np.ndarray
    """(N,) bool."""
    tight: np.ndarray
    """(N, R) bool: rows tight at the command."""
    violated: np.ndarray
    """(N, R) bool."""
    box_tight: np.ndarray
    """(N, 3) bool: the box bounds tight at the command."""
    deficit: np.ndarray
    """(N, R): the rows' deficits [m/s^2]."""
    nonfinite: np.ndarray
    """(N,) bool: a command came out non-finite."""
    suspect: np.ndarray
    """(N,) bool: an infeasible verdict that rests on the solver alone (for the exact re-solve)."""
    relaxed: np.ndarray
    """(N,) bool: a keep-out row missed, capped or uncontrollable, or the fallback flown."""


class Scratch(NamedTuple):
    """The filter's scratch of one step: one group per kind of entry.

    The kernels take the groups they read or write, not the whole (the QP's ``data``, whose
    type depends on the bank, is kept apart so that only :func:`qp_rows` compiles twice).
    """

    uav: UavScratch
    rows: RowScratch
    edges: EdgeScratch
    qp: QPScratch
    report: ReportScratch
