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

The physics of a step (the view, then from the controller's desired velocities the autopilot,
the filter, the inversion, the integration, losses, arrivals, the broadcast history) is one
public core, :class:`fieldctl.flight.Flight` (re-exported here with the view, the protocols and
the filter's report), which holds a flight's state between steps: :class:`Simulator`
flies every run through it (adding the controller call, timing, logging, the separation referee,
the sink and the stop rules), and the learning environments (``comparisons.rl.swarm``) drive it
one step per call, so both fly the same code.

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

import time
from collections.abc import Callable
from dataclasses import dataclass, field

import numpy as np

from .flight import (BARRIER_FAMILIES, Controller, FilterStepReport, Flight, SafetyFilter, SimulationError, SwarmView,
                     make_vehicle, own_estimate)
from .scenario import Scenario
from .separation import SeparationMonitor, SeparationSummary, interpolation_error_bound
from .stream import FilterTally
from .vehicle import STATE_DIM


TRACK_CHUNK_ROWS = 1 << 16
"""UAV-rows of the logged rows handed to a ``track`` at a time (:class:`Simulator`)."""

THINNED_ROWS = 128
"""About this many logged rows (evenly spaced, the first and the last included) are kept in the
log of a run whose rows went to a ``track`` (:class:`Simulator`)."""


class _Rows:
    """The logged rows, written in place into arrays that grow by doubling (``ndarray.resize``:
    a ``realloc``, which for large blocks remaps the pages rather than copying them), trimmed to
    the rows logged at the end (:meth:`trimmed`): no list of per-step arrays to stack at the end,
    which held the log twice. At most ``capacity`` rows are ever needed.

    With ``flush`` (a callable taking the arrays of some consecutive rows, ``(t, states, controls,
    rates_ref, rates)``) the rows are not kept: they are buffered in chunks of some
    :data:`TRACK_CHUNK_ROWS` UAV-rows handed to ``flush`` when the next row comes (so that a row
    goes once the flight has logged the one after it) and at :meth:`trimmed`, which then returns
    a thinned copy: every ``capacity / THINNED_ROWS``-th row, and the last."""

    NAMES = ("t", "states", "controls", "rates_ref", "rates")

    def __init__(self, capacity: int, n: int, flush: Callable | None = None):
        self.k = 0
        self.capacity = max(1, int(capacity))
        self.flush = flush
        self.last_t = float("nan")  # the time of the last row logged
        if flush is None:
            rows = min(self.capacity, max(16, (1 << 24) // max(1, n * 120)))  # some 16 MB to begin with
        else:
            rows = min(self.capacity, max(1, TRACK_CHUNK_ROWS // max(1, n)))
            self.thin = max(1, -(-self.capacity // THINNED_ROWS))
            self.logged = 0  # rows logged, flushed or not
            self.kept: list = []  # the thinned rows (index, t, state, controls, rates_ref, rates)
        self.t = np.empty(rows)
        self.states = np.empty((rows, n, STATE_DIM))
        self.controls = np.empty((rows, n, 3))
        self.rates_ref = np.empty((rows, n, 3))
        self.rates = np.empty((rows, n, 3))

    def _resize(self, rows: int) -> None:
        for name in self.NAMES:
            a = getattr(self, name)
            a.resize((rows,) + a.shape[1:], refcheck=False)  # no view of these arrays exists

    def _flush(self) -> None:
        if self.k:
            self.flush(*(getattr(self, name)[:self.k] for name in self.NAMES))
            self.k = 0

    def add(self, t, s, c, ur, u):
        k = self.k
        if k == len(self.t):
            if self.flush is not None:
                self._flush()
                k = 0
            else:
                self._resize(max(2 * k, min(self.capacity, k + 16)) if k < self.capacity else 2 * k)
        self.t[k] = t
        self.states[k] = s
        self.controls[k] = c
        self.rates_ref[k] = ur
        self.rates[k] = u
        self.k = k + 1
        self.last_t = t
        if self.flush is not None:
            if self.logged % self.thin == 0:
                self.kept.append((self.logged, t, np.array(s), np.array(c), np.array(ur), np.array(u)))
            self.logged += 1

    def trimmed(self) -> tuple[np.ndarray, ...]:
        """The arrays of the rows logged, (t, states, controls, rates_ref, rates) (with ``flush``:
        of the thinned rows, the rest flushed)."""
        if self.flush is None:
            self._resize(self.k)
            return tuple(getattr(self, name) for name in self.NAMES)
        if self.k and (not self.kept or self.kept[-1][0] != self.logged - 1):
            j = self.k - 1
            self.kept.append((self.logged - 1, self.t[j], *(np.array(getattr(self, name)[j])
                                                            for name in self.NAMES[1:])))
        self._flush()
        n = self.states.shape[1]
        shapes = ((), (n, STATE_DIM), (n, 3), (n, 3), (n, 3))
        return tuple(np.array([row[1 + i] for row in self.kept], float).reshape((len(self.kept),) + shape)
                     for i, shape in enumerate(shapes))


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

    ``track_summary`` is set in a run flown with a ``track`` (:class:`Simulator`; e.g.
    :class:`comparisons.metrics.track.TrackMetrics`, which ``fieldctl run`` uses): what the
    track's ``finish`` returned, the running figures of the logged rows, from which
    :mod:`comparisons.metrics` computes the metrics that need them. The rows themselves went to
    the track and are not kept: ``t``, ``states``, ``controls``, ``rates_ref`` and ``rates``
    then hold a thinned copy (some :data:`THINNED_ROWS` evenly spaced logged rows, the first and
    the last included), for a look at the track, not for metrics. None otherwise.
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
    track_summary: dict | None = None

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
        order, ``t, uav, x, y, h, V, gamma, chi, phi, n, T, arrived`` (SI units, radians; the
        state in the order of :attr:`states`), with the dtypes of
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
    track : object, optional
        Takes the logged rows instead of the log (a full-resolution log is then not kept): the
        simulator calls ``add(t, states, controls, rates_ref, rates, active, removal_time,
        arrival_time)`` with chunks of consecutive logged rows ((k,), (k, N, 6), (k, N, 3) x 3;
        arrays of the simulator's, to copy if kept) and the flight's (N,) flags as they stand,
        a row only once the next one is logged or the run ended (when which UAVs flew it is
        final), and ``finish(active, arrival_time)`` when the run ended, whose result is
        :attr:`RunLog.track_summary`; the log keeps a thinned copy of the rows.
        :class:`comparisons.metrics.track.TrackMetrics` is one. None: the log keeps every row.
    """

    def __init__(self, scenario: Scenario, controller: Controller, safety_filter: SafetyFilter | None = None,
                 seed: int = 0, method: str = "",
                 progress: Callable[[float, float], object] | None = None, sink=None, track=None):
        self.scenario = scenario
        self.sink = sink
        self.track = track
        self.progress = progress
        self.controller = controller
        self.safety_filter = safety_filter
        self.seed = seed
        self.method = method or getattr(controller, "name", "controller")
        self.flight = Flight(scenario, safety_filter)  # the physics of the run, step by step
        self.vehicle = self.flight.vehicle
        self.autopilot = self.flight.autopilot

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
        flight = self.flight
        flight.reset(self.seed, self.controller)  # initial states, random streams, controller and filter reset
        state = flight.state
        n = len(state)
        arrival_time = flight.arrival_time  # (filled in place by the flight)
        active = flight.active  # (changed in place by the flight)
        removal_time = flight.removal_time
        saturation = flight.saturation  # SaturationTally of the fixed-wing inversion, or None
        n_steps = flight.n_steps

        log_every = sim.log_every
        track = self.track
        flush = None
        if track is not None:  # the rows go to the track chunk by chunk, with the flight's flags as they stand
            def flush(*chunk):
                track.add(*chunk, active, removal_time, arrival_time)
        rows = _Rows(n_steps // log_every + 2, n, flush)  # the logged rows, filled in place (no list to stack)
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
        record(0.0, state, zeros3 * np.nan, zeros3 * np.nan, zeros3 * np.nan)
        # Per-run constants out of the loop: a small swarm's step is some hundred microseconds, so
        # a property or a needless array pass per step is a measurable share of it.
        vehicle = self.vehicle
        controller, safety_filter = self.controller, self.safety_filter
        flight.centralized = bool(getattr(controller, "centralized", False))
        perf = time.perf_counter
        check_done = False
        controls = u_ref = u = zeros3
        while step < n_steps:
            if flight.apply_losses():
                check_done = True
            all_active = flight.all_active
            if not all_active and not active.any():
                break
            view = flight.observe()
            t0 = perf()
            v_des = np.asarray(controller.command(view), float)
            ctrl_time.append(perf() - t0)
            failed = flight.step(v_des)  # autopilot, filter, inversion, integration, arrivals
            if safety_filter is not None:
                filt_time.append(flight.filter_time_s)
                rep, change = flight.report, flight.change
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
                if failed is not None and flight.step_index == step:  # a non-finite command: not flown
                    error = failed
                    break
            step = flight.step_index
            t = flight.t
            if progress is not None:
                progress(t, t_max)
            if failed is not None:
                error = failed
                break
            new_state = flight.state
            separation.update(state[:, :3], new_state[:, :3], dt, None if all_active else active)
            state = new_state
            controls, u_ref, u = flight.controls, flight.u_ref, flight.u
            if flight.new_arrivals:
                check_done = True
            if step % log_every == 0:
                record(t, state, controls, u_ref, u)
            # the run is over once every active UAV has arrived: only an arrival or a loss changes that
            if check_done:
                arrived = flight.arrived
                if np.count_nonzero(arrived) == n if all_active else np.all(arrived[active]):
                    break
                check_done = False
        wall = time.perf_counter() - start
        if rows.last_t != t and error is None:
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
        track_summary = None if track is None else track.finish(active, arrival_time)
        return RunLog(scenario=sc, seed=self.seed, method=self.method, t=log_t,
                      states=log_s, controls=log_c, rates_ref=log_uref,
                      rates=log_u, arrival_time=arrival_time, active=active.copy(),
                      removal_time=removal_time, steps=step,
                      wall_time_s=wall, controller_time_s=np.array(ctrl_time), filter_time_s=np.array(filt_time),
                      filter_reports=rep_arrays, error=error, extra=extra,
                      filter_summary=None if tally is None else tally.summary(), track_summary=track_summary,
                      separation=separation.summary(),
                      separation_interp_bound_m=interpolation_error_bound(vehicle.acceleration_bound(), dt))


def simulate(scenario: Scenario, controller: Controller, safety_filter: SafetyFilter | None = None, seed: int = 0,
             method: str = "", *,
             progress: Callable[[float, float], object] | None = None, sink=None, track=None) -> RunLog:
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
    track : object, optional
        Takes the logged rows chunk by chunk instead of the log (the ``track`` of
        :class:`Simulator`; e.g. :class:`comparisons.metrics.track.TrackMetrics`).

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
    return Simulator(scenario, controller, safety_filter, seed, method, progress=progress, sink=sink,
                     track=track).run()


__all__ = ["Simulator", "SimulationError", "SwarmView", "FilterStepReport", "RunLog", "simulate", "Flight",
           "own_estimate", "make_vehicle", "Controller", "SafetyFilter", "BARRIER_FAMILIES", "STATE_DIM",
           "TRACK_CHUNK_ROWS", "THINNED_ROWS"]
