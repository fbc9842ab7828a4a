"""The simulator: flies a scenario with the controller (and optional safety filter) it is handed.

The simulator never imports a method. It is handed objects that follow two small protocols:

* a **controller**: ``reset(scenario, rng)`` and ``command(view) -> (N, 3)`` desired inertial
  velocities, one row per UAV (rows of inactive UAVs are ignored);
* optionally a **safety filter**: ``reset(scenario, vehicle)`` and
  ``filter(view, u_ref) -> (u, FilterStepReport)``, which receives the autopilot's virtual
  controls u_ref = (V', chi', gamma') and returns the ones to fly.

Each step: build the sensing graph (k-d tree), ask the controller, run the autopilot, let the
filter modify the virtual controls, invert them to (phi, n, T), integrate eq. 1 with RK4, latch
arrivals, log. The run stops when every active UAV has arrived or at the time limit. A non-finite
state stops the run with :class:`SimulationError` naming the UAV and the time.

The fixed-wing inversion goes through a :class:`fieldctl.vehicle.SaturationTally`: it clips the
demanded (phi, n, T), rate-limits the bank when the envelope sets ``roll_rate_max_deg`` (the flown
bank is carried there between steps; the state rows stay (x, y, h, V, gamma, chi)), and counts at
every step the commands that had to be saturated, and the autopilot's clipped LQR demands; its
totals are ``RunLog.extra["saturation"]`` (independent of ``log_every``). The logged controls are
the flown ones.

What a UAV hears (:class:`SwarmView`): the links are the directed edges of the graph built on the
true positions within the link range (``faults.comm_range``, else the sensing range) and
``max_neighbours``. Every UAV broadcasts its own state estimate; a link's message is that
broadcast ``faults.latency_s`` old (age = the latency). With ``faults.drop_probability`` each
directed link's message of the step is dropped independently (the faults' own random stream);
the receiver then keeps the last message it heard on that link, its age growing by ``dt`` per
step, while the age is at most ``faults.stale_after_s``; beyond that, or when the link was never
heard, the neighbour is absent. Without faults every in-range link hears the current own
estimates, age 0. The memory of messages is O(links) (sorted link keys, binary search).
"""

from __future__ import annotations

import math
import time
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from typing import Protocol

import numpy as np

from .autopilot import autopilot_for
from .errors import RunFailure
from .neighbours import NeighbourGraph, edge_keys, find_keys
from .scenario import Scenario
from .separation import SeparationMonitor, SeparationSummary, interpolation_error_bound
from .stream import FilterTally
from .vehicle import STATE_DIM, FixedWing, Particle, SaturationTally, row_norm, wrap_angle


class SimulationError(RunFailure):
    """A run that cannot go on (a non-finite state, a filter that returned garbage)."""


@dataclass(slots=True)
class SwarmView:
    """What the UAVs know at one step, handed to the controller and the filter.

    The rows of the arrays are the UAVs; row i is what UAV i knows of itself, for UAV i's own
    command only. A decentralized method knows its neighbours only as heard, through the edge
    table ``neighbours``.

    Attributes
    ----------
    t, dt : float
        Time and step [s].
    state : ndarray (N, 6)
        Rows (x, y, h, V, gamma, chi): each UAV's estimate of its **own** state (the true state
        unless sensor noise is injected). Row j is not what UAV i knows of UAV j: a method reads
        row i for UAV i's command and nothing else of it.
    neighbours : NeighbourGraph
        The links heard this step, with their messages: ``heard[k]`` is the state of
        ``dst[k]`` as last heard by ``src[k]``, ``age[k]`` seconds old (latency, plus the time it
        was carried over dropped messages); ``mutual[k]`` says ``dst[k]`` hears ``src[k]`` too.
    obstacles, destinations, destination_radius, arrived, active, scenario
        The scenario's obstacles, each UAV's destination zone, arrival and activity flags.
    global_state : ndarray (N, 6) or None
        Only for a controller that declares ``centralized = True`` (a class attribute): every
        UAV's own state estimate, gathered instantly and without loss or range limit (the
        centralized planners' assumption of a perfect communication picture; the true states
        unless sensor noise is injected). ``None`` for every other method.
    """

    t: float
    dt: float
    state: np.ndarray
    neighbours: NeighbourGraph
    obstacles: tuple
    destinations: np.ndarray
    destination_radius: np.ndarray
    arrived: np.ndarray
    active: np.ndarray
    scenario: Scenario
    global_state: np.ndarray | None = None


class _Messages:
    """What each UAV last heard on each directed link: the simulator's message memory.

    Kept as arrays sorted by the link key ``src * N + dst`` (:func:`~fieldctl.neighbours.edge_keys`)
    with the heard state and the step the message was sent, looked up by binary search: O(links),
    never N x N. A link's message is kept while its age ``(step - sent) dt`` is at most
    ``stale_after_s``; older ones are forgotten.
    """

    def __init__(self, n: int, dt: float, lag_steps: int, stale_after_s: float):
        self.n, self.dt, self.lag = n, dt, lag_steps
        self.max_age_steps = int(math.floor(stale_after_s / dt + 1e-9))
        self.keys = np.zeros(0, np.int64)
        self.heard = np.zeros((0, STATE_DIM))
        self.sent = np.zeros(0, np.int64)

    def hear(self, graph: NeighbourGraph, broadcast: np.ndarray, delivered: np.ndarray, step: int) -> NeighbourGraph:
        """The step's graph with its messages, and the memory updated.

        Parameters
        ----------
        graph : NeighbourGraph
            The links in range this step (no messages needed).
        broadcast : ndarray (N, 6)
            What each UAV sent ``lag`` steps ago.
        delivered : ndarray of bool (E,)
            Per link of ``graph``: this step's message got through.
        step : int
            The step's index.

        Returns
        -------
        NeighbourGraph
            The delivered links, heard ``lag`` steps old, and the dropped links that carry an
            earlier message within the staleness bound, with its age; ``mutual`` on these edges.
        """
        n, dt = self.n, self.dt
        # work in key order (sorted look-ups are cache-friendly); the graph keeps the build's order
        keys = edge_keys(graph.src, graph.dst, n)
        order = np.argsort(keys)
        ks = keys[order]
        got = delivered[order]
        sent = np.full(len(keys), step - self.lag, np.int64)
        heard = broadcast.take(graph.dst, axis=0)
        keep = delivered
        old_ok = self.sent >= step - self.max_age_steps  # memory entries not yet stale
        if len(self.keys):
            found, at = find_keys(self.keys, ks)
            found &= old_ok[at]
            carried = np.flatnonzero(found & ~got)
            if len(carried):
                idx, src_at = order.take(carried), at.take(carried)
                keep = delivered.copy()
                keep[idx] = True
                heard[idx] = self.heard.take(src_at, axis=0)
                sent[idx] = self.sent.take(src_at)
            old_ok[at[found & got]] = False  # replaced by this step's message
        # the memory: this step's messages, and the older ones still within the bound on the
        # links that got no message this step (dropped, or out of range or capped out for now)
        # (integer take, not boolean indexing: several times faster on the (E, 6) rows)
        old = np.flatnonzero(old_ok)
        mk = np.concatenate((self.keys.take(old), ks[got]))
        merge = np.argsort(mk, kind="stable")  # two sorted runs
        fresh = order[got]
        self.keys = mk.take(merge)
        self.heard = np.concatenate((self.heard.take(old, axis=0), heard.take(fresh, axis=0))).take(merge, axis=0)
        self.sent = np.concatenate((self.sent.take(old), sent.take(fresh))).take(merge)
        kept = np.flatnonzero(keep)
        src, dst = graph.src.take(kept), graph.dst.take(kept)
        mutual, _ = find_keys(ks[keep[order]], edge_keys(dst, src, n))
        return NeighbourGraph(src, dst, graph.count, heard.take(kept, axis=0), (step - sent.take(kept)) * dt, mutual)


BARRIER_FAMILIES = ("separation", "obstacle", "geofence", "speed_min", "speed_max", "climb_rate", "descent_rate",
                    "altitude_floor", "altitude_ceiling")
"""The barrier families a safety filter reports its activity for (:class:`FilterStepReport`
``active`` / ``relaxed_family``), in this order: all separation rows, all obstacle rows, the
four geofence rows, then each envelope row on its own. Defined here, with the report's contract,
so that the metrics' keys (``filter_active_share_<family>``) do not depend on the filter's code."""


@dataclass
class FilterStepReport:
    """What a safety filter did at one step, per UAV (arrays of length N).

    ``active_barriers`` / ``violated_barriers`` name, per UAV, the barriers whose constraints
    were active or violated (empty tuples when none); ``status`` is the solver's status text.
    These three are read-only sequences of length N (a filter may make their entries only when
    they are read).

    ``infeasible`` is real infeasibility (no command met every row within tolerance, or no QP
    answer could be flown); ``inaccurate`` marks a command that missed a row only through the
    solver's inaccuracy (an exact re-solve met every row); ``barrier_relaxed`` a separation,
    obstacle or geofence row relaxed beyond tolerance, or the fallback flown (a possible barrier
    violation). ``rows_dropped`` (int) counts the sensed neighbours left out by the filter's row
    cap and ``one_way_rows`` (int) the rows to a cooperative neighbour that had no row back this
    step (full responsibility). ``outside_safe_set``: the UAV started the step outside its
    certified safe set (no certified backup manoeuvre clears what it certifies); and
    ``certified_relaxed``: a certified row (one whose safe set its backup keeps) was missed by
    more than the tolerance. A filter that does not report one of these six gets zeros (or
    False).

    ``active`` and ``relaxed_family`` (N, F) bool, optional: per barrier family (names in
    ``families``, F of them) whether a row of the family was active at the command flown, and
    whether one was relaxed (the filter defines both). A filter that cannot tell leaves them None
    (unknown, never recorded as "never active").
    """

    intervened: np.ndarray
    infeasible: np.ndarray
    fallback: np.ndarray
    slack: np.ndarray
    solve_time_s: np.ndarray
    status: Sequence = field(default_factory=list)
    active_barriers: Sequence = field(default_factory=list)
    violated_barriers: Sequence = field(default_factory=list)
    inaccurate: np.ndarray | None = None
    barrier_relaxed: np.ndarray | None = None
    rows_dropped: np.ndarray | None = None
    one_way_rows: np.ndarray | None = None
    outside_safe_set: np.ndarray | None = None
    certified_relaxed: np.ndarray | None = None
    active: np.ndarray | None = None
    relaxed_family: np.ndarray | None = None
    families: tuple = ()

    def __post_init__(self):
        n = len(self.intervened)
        for name, dtype in (("inaccurate", bool), ("barrier_relaxed", bool), ("rows_dropped", np.intp),
                            ("one_way_rows", np.intp), ("outside_safe_set", bool), ("certified_relaxed", bool)):
            if getattr(self, name) is None:
                setattr(self, name, np.zeros(n, dtype))


class _Rows:
    """The logged rows, written in place into arrays that grow by doubling (``ndarray.resize``:
    a ``realloc``, which for large blocks remaps the pages rather than copying them), trimmed to
    the rows logged at the end (:meth:`trimmed`): no list of per-step arrays to stack at the end,
    which held the log twice. At most ``capacity`` rows are ever needed."""

    NAMES = ("t", "states", "controls", "rates_ref", "rates")

    def __init__(self, capacity: int, n: int):
        self.k = 0
        self.capacity = max(1, int(capacity))
        rows = min(self.capacity, max(16, (1 << 24) // max(1, n * 120)))  # some 16 MB to begin with
        self.t = np.empty(rows)
        self.states = np.empty((rows, n, STATE_DIM))
        self.controls = np.empty((rows, n, 3))
        self.rates_ref = np.empty((rows, n, 3))
        self.rates = np.empty((rows, n, 3))

    def _resize(self, rows: int) -> None:
        for name in self.NAMES:
            a = getattr(self, name)
            a.resize((rows,) + a.shape[1:], refcheck=False)  # no view of these arrays exists

    def add(self, t, s, c, ur, u):
        k = self.k
        if k == len(self.t):
            self._resize(max(2 * k, min(self.capacity, k + 16)) if k < self.capacity else 2 * k)
        self.t[k] = t
        self.states[k] = s
        self.controls[k] = c
        self.rates_ref[k] = ur
        self.rates[k] = u
        self.k = k + 1

    def trimmed(self) -> tuple[np.ndarray, ...]:
        """The arrays of the rows logged, (t, states, controls, rates_ref, rates)."""
        self._resize(self.k)
        return tuple(getattr(self, name) for name in self.NAMES)


class Controller(Protocol):
    name: str

    def reset(self, scenario: Scenario, rng: np.random.Generator) -> None: ...

    def command(self, view: SwarmView) -> np.ndarray: ...


class SafetyFilter(Protocol):
    def reset(self, scenario: Scenario, vehicle) -> None: ...

    def filter(self, view: SwarmView, u_ref: np.ndarray) -> tuple[np.ndarray, FilterStepReport]: ...


@dataclass
class RunLog:
    """Everything a run produced, as arrays over (logged step, UAV).

    ``removal_time`` (N,) is the time each lost UAV was removed (NaN: never; ``None``: a log
    built without fault support, where every UAV flies throughout). A lost UAV's rows after
    its removal repeat its last state: use :meth:`alive` to mask them out.

    ``separation`` is the run's separation judged in continuous time at every simulation step
    (:class:`fieldctl.separation.SeparationMonitor`), whatever ``log_every`` kept; None for a log
    built without the simulator, whose metrics then judge the logged track between its samples.
    ``separation_interp_bound_m`` bounds the error of that judgement (the linear motion assumed
    inside a step; :func:`fieldctl.separation.interpolation_error_bound`).

    ``extra["saturation"]`` (fixed-wing runs) holds the commands that had to be saturated,
    counted at every simulation step (:meth:`fieldctl.vehicle.SaturationTally.totals`).

    ``filter_reports`` (runs with a safety filter) holds one entry per simulation step (step s
    at ``s * dt``, whatever ``log_every`` keeps) of each :class:`FilterStepReport` array, (steps,
    N), plus ``change`` (steps, N): the filter's change ``|u - u_ref|`` of the virtual controls
    (Euclidean norm of (V', chi', gamma'), mixed units m/s^2 and rad/s as in the filter's QP);
    and, when the filter names its families (``barrier_families``), ``active`` and
    ``relaxed_family`` (steps, N, F) bool with the names in ``extra["filter_families"]``.

    ``filter_summary`` replaces ``filter_reports`` (then empty) in a run streamed to a sink that
    does not keep them (``fieldctl run``, :class:`fieldctl.stream.RunFiles`): the running figures
    of the same reports over the flying UAV-steps (:class:`fieldctl.stream.FilterTally`), from
    which :mod:`comparisons.metrics` computes the same ``filter_*`` values; None otherwise.
    """

    scenario: Scenario
    seed: int
    method: str
    t: np.ndarray
    states: np.ndarray
    controls: np.ndarray
    rates_ref: np.ndarray
    rates: np.ndarray
    arrival_time: np.ndarray
    active: np.ndarray
    steps: int
    wall_time_s: float
    controller_time_s: np.ndarray
    filter_time_s: np.ndarray
    filter_reports: dict = field(default_factory=dict)
    error: str | None = None
    filter_summary: dict | None = None
    separation: SeparationSummary | None = None
    separation_interp_bound_m: float = float("nan")
    extra: dict = field(default_factory=dict)
    removal_time: np.ndarray | None = None

    @property
    def count(self) -> int:
        return self.states.shape[1]

    def alive(self) -> np.ndarray:
        """(K, N) mask: UAV flying at each logged time (False once it has been lost)."""
        if self.removal_time is None:
            return np.ones(self.states.shape[:2], dtype=bool)
        removed = np.isfinite(self.removal_time)[None, :] & (self.t[:, None] >= self.removal_time[None, :] - 1e-9)
        return ~removed

    def to_dataframe(self):
        """The trajectory as a :class:`pandas.DataFrame`: the table ``trajectory.csv`` holds.

        One row per UAV per logged step (UAV fastest), the columns of ``trajectory.csv`` in its
        order, ``t, uav, x, y, h, V, chi, gamma, phi, n, T, arrived`` (SI units, radians; note
        that :attr:`states` orders its columns (x, y, h, V, gamma, chi)), with the dtypes of
        :data:`fieldctl.output.TRAJECTORY_DTYPES`: ``uav`` int64, ``arrived`` bool, the others
        float64. The controls are the flown ones, NaN at t = 0 (the file's empty cells). Full
        precision (the file keeps 10 significant digits); :func:`fieldctl.load_run` reads a
        written run back into the same columns and dtypes.

        Returns
        -------
        pandas.DataFrame
            A copy: changing it leaves the log alone.
        """
        from .output import trajectory_frame

        return trajectory_frame(self)


def make_vehicle(scenario: Scenario):
    """The vehicle a scenario flies."""
    if scenario.vehicle == "particle":
        return Particle(scenario.particle)
    return FixedWing(scenario.airframe, scenario.envelope)


class Simulator:
    """Flies one scenario with one controller and an optional safety filter.

    Parameters
    ----------
    scenario : Scenario
    controller : object following the controller protocol
    safety_filter : object following the filter protocol, optional
    seed : int
        Seeds the initial-state jitter and the controller's random stream.
    method : str
        Name recorded in the log.
    progress : callable, optional
        ``progress(t, t_max)``, called as the run goes (see :func:`simulate`).
    sink : object, optional
        Streams the run as it goes (:class:`fieldctl.stream.RunFiles` is one):
        ``start(scenario, n, families, filtered)`` before the first step,
        ``log(t, state, controls, arrival_time)`` at every logged step (what :attr:`RunLog.states`
        and :attr:`RunLog.controls` get; the arrays are the simulator's, to copy if kept),
        ``filter(step, report, change)`` at every step the filter ran, ``close(log)`` when the
        run ended (also with an ``error``) and ``abort()`` when it raised. A sink whose
        ``keep_filter_reports`` is False makes the log keep the filter's running figures
        (:attr:`RunLog.filter_summary`) instead of its (steps, N) reports. None: nothing streamed.
    """

    def __init__(self, scenario: Scenario, controller: Controller, safety_filter: SafetyFilter | None = None,
                 seed: int = 0, method: str = "",
                 progress: Callable[[float, float], object] | None = None, sink=None):
        self.scenario = scenario
        self.sink = sink
        self.progress = progress
        self.controller = controller
        self.safety_filter = safety_filter
        self.seed = seed
        self.method = method or getattr(controller, "name", "controller")
        self.vehicle = make_vehicle(scenario)
        self.autopilot = autopilot_for(self.vehicle)
        if safety_filter is not None and not getattr(self.vehicle, "supports_rates", False):
            raise SimulationError(f"the {self.vehicle.name} vehicle has no virtual controls: a safety filter "
                                  "needs the fixed-wing vehicle")

    def run(self) -> RunLog:
        sink = self.sink
        if sink is None:
            return self._run(None)
        try:
            log = self._run(sink)
        except BaseException:
            sink.abort()
            raise
        sink.close(log)
        return log

    def _run(self, sink) -> RunLog:
        sc = self.scenario
        sim = sc.simulation
        dt = sim.dt
        rng = np.random.default_rng(self.seed)
        fault_rng = np.random.default_rng([self.seed, 0xFA17])  # its own stream: faults never shift the controller's
        pos, speed, heading = sc.initial_conditions(self.seed)
        state = self.vehicle.initial_state(pos, speed, heading)
        n = len(state)
        destinations, dest_radius = sc.destinations()
        arrival_time = np.full(n, np.nan)
        removal_time = np.full(n, np.nan)
        active = np.ones(n, dtype=bool)
        self.controller.reset(sc, rng)
        if self.safety_filter is not None:
            self.safety_filter.reset(sc, self.vehicle)
        faults = sc.faults
        link_range = sc.field_params.sensing_range if faults.comm_range is None else faults.comm_range
        cap = sc.field_params.max_neighbours
        n_steps = int(np.ceil(sim.t_max / dt - 1e-9))
        losses = sorted(faults.losses, key=lambda loss: loss.time)
        lag_steps = int(round(faults.latency_s / dt))
        history = [state] * (lag_steps + 1)

        log_every = sim.log_every
        rows = _Rows(n_steps // log_every + 2, n)  # the logged rows, filled in place (no list to stack)
        ctrl_time, filt_time = [], []
        reports = {"intervened": [], "infeasible": [], "fallback": [], "slack": [], "solve_time_s": [],
                   "inaccurate": [], "barrier_relaxed": [], "rows_dropped": [], "one_way_rows": [],
                   "outside_safe_set": [], "certified_relaxed": []}
        # the filter's change |u - u_ref| (N,) every step, and its per-family activity (N, F) when the
        # filter names its barrier families (``barrier_families``) and reports them
        changes, fam_reports = [], {"active": [], "relaxed_family": []}
        families = tuple(getattr(self.safety_filter, "barrier_families", ()) or ())
        keep_reports = sink is None or bool(getattr(sink, "keep_filter_reports", True))
        tally = None if keep_reports or self.safety_filter is None else FilterTally(n, families)
        if sink is not None:
            sink.start(sc, n, families, self.safety_filter is not None)
        zeros3 = np.zeros((n, 3))
        error = None
        # the referee: every pair's closest approach inside every step, whatever is logged
        separation = SeparationMonitor(n, sc.protection_radius, sc.protection_height)

        def record(t, s, c, ur, u):
            rows.add(t, s, c, ur, u)
            if sink is not None:
                sink.log(t, s, c, arrival_time)

        progress, t_max = self.progress, float(sim.t_max)
        if progress is not None:
            progress(0.0, t_max)
        start = time.perf_counter()
        step = 0
        t = 0.0
        arrived = np.zeros(n, dtype=bool)
        record(0.0, state, zeros3 * np.nan, zeros3 * np.nan, zeros3 * np.nan)
        # Per-run constants out of the loop: a small swarm's step is some hundred microseconds, so
        # a property or a needless array pass per step is a measurable share of it.
        faults_any = faults.any
        drop = faults.drop_probability
        vehicle, autopilot = self.vehicle, self.autopilot
        controller, safety_filter = self.controller, self.safety_filter
        obstacles = sc.obstacles
        heard_age = lag_steps * dt
        messages = _Messages(n, dt, lag_steps, faults.stale_after_s)
        centralized = bool(getattr(controller, "centralized", False))
        # the commands the vehicle had to saturate, counted at every step, and the flown bank
        # (rate-limited when the envelope sets roll_rate_max_deg): fixed-wing only
        saturation = SaturationTally(vehicle, n, dt) if isinstance(vehicle, FixedWing) else None
        pilot_excess = None if saturation is None else saturation.pilot_excess
        perf = time.perf_counter
        all_active = n > 0  # no UAV lost yet: skips the masks below
        check_done = False
        while step < n_steps:
            t = step * dt
            while losses and losses[0].time <= t + 1e-9:
                lost = losses.pop(0).uav
                if active[lost]:
                    active[lost] = False
                    removal_time[lost] = t
                all_active = bool(active.all())
                check_done = True
            if not all_active and not active.any():
                break
            own = self._estimate(state, faults, fault_rng) if faults_any else state
            broadcast = history[0] if lag_steps else own  # what each UAV sent, latency ago
            graph = NeighbourGraph.build(state[:, :3], link_range, None if all_active else active, cap)
            if drop > 0.0:
                graph = messages.hear(graph, broadcast, fault_rng.random(len(graph.src)) >= drop, step)
            else:
                graph = graph.with_messages(broadcast, heard_age)
            view = SwarmView(t=t, dt=dt, state=own, neighbours=graph, obstacles=obstacles,
                             destinations=destinations, destination_radius=dest_radius,
                             arrived=arrived, active=active, scenario=sc,
                             global_state=own if centralized else None)
            t0 = perf()
            v_des = np.asarray(controller.command(view), float)
            ctrl_time.append(perf() - t0)
            u_ref = autopilot.rates(state, v_des, pilot_excess)
            u = u_ref
            if safety_filter is not None:
                t1 = perf()
                u, rep = safety_filter.filter(view, u_ref)
                filt_time.append(perf() - t1)
                change = row_norm(u - u_ref)
                if tally is not None:
                    tally.add(rep, change, None if all_active else np.flatnonzero(active))
                else:
                    for k in reports:
                        reports[k].append(np.asarray(getattr(rep, k)))
                    changes.append(change)
                    if families:
                        for k, v in fam_reports.items():
                            v.append(getattr(rep, k, None))
                if sink is not None:
                    sink.filter(len(filt_time) - 1, rep, change)
                if not np.all(np.isfinite(u[active])):
                    bad = int(np.flatnonzero(~np.all(np.isfinite(u), axis=1) & active)[0])
                    error = f"safety filter returned a non-finite command for UAV {bad} at t = {t:.2f} s"
                    break
            if saturation is None:
                controls = vehicle.controls_for_rates(state, u)
            else:
                controls = saturation.fly(state, u, None if all_active else active)
            new_state = vehicle.step(state, controls, dt)
            if not all_active:
                new_state[~active] = state[~active]
            step += 1
            t = step * dt
            if progress is not None:
                progress(t, t_max)
            if not math.isfinite(new_state.sum()) and not np.all(np.isfinite(new_state[active])):
                bad = int(np.flatnonzero(~np.all(np.isfinite(new_state), axis=1) & active)[0])
                error = f"non-finite state for UAV {bad} at t = {t:.2f} s"
                break
            separation.update(state[:, :3], new_state[:, :3], dt, None if all_active else active)
            state = new_state
            if lag_steps:
                history = history[1:] + [self._estimate(state, faults, fault_rng) if faults_any else state]
            hit = row_norm(state[:, :3] - destinations) <= dest_radius
            if np.count_nonzero(hit):  # (count_nonzero: a third of the cost of .any() on 8 rows)
                newly = hit & ~arrived
                if not all_active:
                    newly &= active
                if np.count_nonzero(newly):
                    arrival_time[newly] = t
                    arrived = arrived | newly
                    check_done = True
            if step % log_every == 0:
                record(t, state, controls, u_ref, u)
            # the run is over once every active UAV has arrived: only an arrival or a loss changes that
            if check_done:
                if np.count_nonzero(arrived) == n if all_active else np.all(arrived[active]):
                    break
                check_done = False
        wall = time.perf_counter() - start
        if rows.t[rows.k - 1] != t and error is None:
            record(t, state, controls, u_ref, u)
        rep_arrays = {k: (np.stack(v) if v else np.zeros((0, n))) for k, v in reports.items()}
        extra = {}
        if tally is not None:
            rep_arrays = {}
            if tally.family_ok:
                extra["filter_families"] = families
        elif safety_filter is not None:
            rep_arrays["change"] = np.stack(changes) if changes else np.zeros((0, n))
            if families and all(a is not None for v in fam_reports.values() for a in v):
                for k, v in fam_reports.items():
                    rep_arrays[k] = (np.stack([np.asarray(a, bool) for a in v]) if v
                                     else np.zeros((0, n, len(families)), bool))
                extra["filter_families"] = families
        stats = getattr(self.controller, "stats", None)
        if isinstance(stats, dict):
            extra["controller_stats"] = dict(stats)
        if saturation is not None:
            extra["saturation"] = saturation.totals()  # SaturationTally.totals; read by comparisons.metrics
        log_t, log_s, log_c, log_uref, log_u = rows.trimmed()
        return RunLog(scenario=sc, seed=self.seed, method=self.method, t=log_t,
                      states=log_s, controls=log_c, rates_ref=log_uref,
                      rates=log_u, arrival_time=arrival_time, active=active.copy(),
                      removal_time=removal_time, steps=step,
                      wall_time_s=wall, controller_time_s=np.array(ctrl_time), filter_time_s=np.array(filt_time),
                      filter_reports=rep_arrays, error=error, extra=extra,
                      filter_summary=None if tally is None else tally.summary(),
                      separation=separation.summary(),
                      separation_interp_bound_m=interpolation_error_bound(vehicle.acceleration_bound(), dt))

    @staticmethod
    def _estimate(state, faults, rng):
        """Each UAV's noisy estimate of its own state (sensor noise of the fault model)."""
        if not (faults.position_noise_std or faults.speed_noise_std or faults.heading_noise_std_deg):
            return state
        est = state.copy()
        n = len(state)
        if faults.position_noise_std:
            est[:, :3] += rng.normal(0.0, faults.position_noise_std, (n, 3))
        if faults.speed_noise_std:
            est[:, 3] = np.maximum(est[:, 3] + rng.normal(0.0, faults.speed_noise_std, n), 0.0)
        if faults.heading_noise_std_deg:
            est[:, 5] = wrap_angle(est[:, 5] + np.radians(rng.normal(0.0, faults.heading_noise_std_deg, n)))
        return est


def simulate(scenario: Scenario, controller: Controller, safety_filter: SafetyFilter | None = None, seed: int = 0,
             method: str = "", *,
             progress: Callable[[float, float], object] | None = None, sink=None) -> RunLog:
    """Fly ``scenario`` once (see :class:`Simulator`).

    Parameters
    ----------
    scenario : Scenario
        What to fly (:func:`fieldctl.scenario.load_scenario`).
    controller : Controller
        The method's controller (the :class:`Controller` protocol): ``reset(scenario, rng)`` and
        ``command(view)`` returning the desired velocities (N, 3); the simulator never imports a
        method.
    safety_filter : SafetyFilter, optional
        The :class:`SafetyFilter` protocol: ``reset(scenario, vehicle)`` and ``filter(view,
        u_ref)`` returning the filtered virtual controls and a :class:`FilterStepReport`; None
        flies the autopilot's command.
    seed : int
        Seeds the initial jitter, the faults and the controller's random generator.
    method : str
        The method's name, recorded in the log.
    progress : callable, optional
        ``progress(t, t_max)``, a hook for a progress display: called with ``(0.0, t_max)``
        before the first step and after every step with the simulated time reached ``t`` [s]
        and the scenario's ``simulation.t_max`` [s]; ``t`` never decreases, and the last call
        is at the run's final time (also when it stops early: every UAV arrived, or an error).
        Called from the step loop, so it must be cheap (a caller that draws should throttle
        itself, e.g. on the wall clock); what it returns is ignored and what it raises
        propagates. None (the default) calls nothing.
    sink : object, optional
        Streams the run's rows as it goes (the ``sink`` of :class:`Simulator`; e.g.
        :class:`fieldctl.stream.RunFiles`, which writes ``trajectory.parquet`` in chunks).

    Returns
    -------
    RunLog
        The logged states, controls and filter reports, the continuous-time separation record
        and the arrival times; ``error`` set when the run stopped early (a non-finite state).

    Examples
    --------
    >>> from fieldctl.scenario import load_scenario
    >>> from comparisons.methods import build_method
    >>> sc = load_scenario("circle-4")
    >>> controller, _ = build_method("field", sc, 0)
    >>> log = simulate(sc, controller, seed=0, method="field")
    >>> log.error is None, log.states.shape[1]
    (True, 4)
    """
    return Simulator(scenario, controller, safety_filter, seed, method, progress=progress, sink=sink).run()


__all__ = ["Simulator", "SimulationError", "SwarmView", "FilterStepReport", "RunLog", "simulate",
           "make_vehicle", "STATE_DIM"]
