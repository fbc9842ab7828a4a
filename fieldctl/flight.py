"""One flight, step by step: what the UAVs hear, the protocols of what they are handed, and the
physics of a step (:class:`Flight`).

:class:`Flight` holds a flight's state between steps: the view (:class:`SwarmView`: each UAV's
own estimate, the sensing graph, the messages heard through the fault model), then, from the
desired velocities a controller gives, the autopilot, the safety filter, the inversion, the
integration, the losses, the arrivals and the broadcast history. :class:`fieldctl.simulator.Simulator`
flies every run through it; the learning environments (``comparisons.rl.swarm``) drive one a
step at a time. The controller and filter protocols (:class:`Controller`, :class:`SafetyFilter`)
and the filter's per-step report (:class:`FilterStepReport`) are defined here, with the view they
read; :mod:`fieldctl.simulator` re-exports every public name.
"""

from __future__ import annotations

import math
import time
from collections.abc import Sequence
from dataclasses import dataclass, field
from typing import Protocol

import numpy as np

from .autopilot import autopilot_for
from .errors import RunFailure
from .neighbours import NeighbourGraph, edge_keys, find_keys
from .scenario import Scenario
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


class Controller(Protocol):
    name: str

    def reset(self, scenario: Scenario, rng: np.random.Generator) -> None: ...

    def command(self, view: SwarmView) -> np.ndarray: ...


class SafetyFilter(Protocol):
    def reset(self, scenario: Scenario, vehicle) -> None: ...

    def filter(self, view: SwarmView, u_ref: np.ndarray) -> tuple[np.ndarray, FilterStepReport]: ...


def make_vehicle(scenario: Scenario):
    """The vehicle a scenario flies."""
    if scenario.vehicle == "particle":
        return Particle(scenario.particle)
    return FixedWing(scenario.airframe, scenario.envelope)


def own_estimate(state: np.ndarray, faults, rng: np.random.Generator) -> np.ndarray:
    """Each UAV's estimate of its own state: ``state`` with the sensor noise of the fault model.

    Draws from ``rng`` (the faults' stream) only the noise the fault model sets; without any
    sensor noise it returns ``state`` itself.
    """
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


class Flight:
    """The state of one flight between steps, and its step: the physics of a simulator run.

    :class:`Simulator` flies a whole run through a flight (and adds the controller, the timing,
    the logging, the separation referee and the sink); an environment that must stop after every
    step (:class:`comparisons.rl.swarm.SwarmStepper`) drives one itself. The same seed and the same
    commands give the same flight, bit for bit.

    One step, as the simulator makes it::

        flight.reset(seed)             # initial states, random streams, filter reset
        while flight.step_index < flight.n_steps:
            flight.apply_losses()      # the losses of ``[faults]`` due at flight.t
            view = flight.observe()    # own estimates, link graph, heard messages
            error = flight.step(v_des) # autopilot, filter, inversion, RK4, arrivals, history

    Parameters
    ----------
    scenario : Scenario
    safety_filter : object following the :class:`SafetyFilter` protocol, optional
        Changes the autopilot's virtual controls at every step (fixed-wing vehicle only).
    centralized : bool
        The views carry ``global_state`` (a controller declaring ``centralized = True``).

    Attributes
    ----------
    state : ndarray (N, 6)
        True states (x, y, h, V, gamma, chi) at :attr:`t`.
    view : SwarmView or None
        What the UAVs know at the current step (:meth:`observe`); None once stepped past it.
    t, step_index : float, int
        Time [s] and index of the current step (``t = step_index * dt``).
    arrived, active, arrival_time, removal_time : ndarray (N,)
        Arrival latch and flying flags (``active`` is changed in place, ``arrived`` replaced),
        arrival and removal times (NaN: not yet), as in :class:`RunLog`.
    rng, fault_rng : numpy.random.Generator
        The controller's stream (seeded with the seed) and the faults' own stream.
    u_ref, u, controls : ndarray (N, 3)
        Of the last step: the autopilot's virtual controls, the ones flown (after the filter) and
        the flown (phi, n, T) (the vehicle's controls); NaN before the first step.
    report, change, filter_time_s
        Of the last step with a filter: its :class:`FilterStepReport` (None before), the change
        ``|u - u_ref|`` (N,) (zeros before, and without a filter) and the filter's wall time [s].
    new_arrivals : int
        The UAVs that arrived in the last step.
    """

    def __init__(self, scenario: Scenario, safety_filter: SafetyFilter | None = None, *, centralized: bool = False):
        self.scenario = scenario
        self.safety_filter = safety_filter
        self.centralized = bool(centralized)
        self.vehicle = make_vehicle(scenario)
        self.autopilot = autopilot_for(self.vehicle)
        if safety_filter is not None and not getattr(self.vehicle, "supports_rates", False):
            raise SimulationError(f"the {self.vehicle.name} vehicle has no virtual controls: a safety filter "
                                  "needs the fixed-wing vehicle")
        sim = scenario.simulation
        self.dt = sim.dt
        self.n_steps = int(np.ceil(sim.t_max / sim.dt - 1e-9))
        self.view: SwarmView | None = None

    def reset(self, seed: int, controller: Controller | None = None) -> None:
        """Start the flight of ``seed``: the initial states (the scenario's jitter), the random streams.

        ``controller`` (optional) is reset with the flight's :attr:`rng`, before the safety filter
        is reset. No view yet: :meth:`apply_losses` and :meth:`observe` make the first one.
        """
        sc = self.scenario
        self.seed = seed
        self.rng = np.random.default_rng(seed)
        self.fault_rng = np.random.default_rng([seed, 0xFA17])  # its own stream: faults never shift the controller's
        pos, speed, heading = sc.initial_conditions(seed)
        self.state = state = self.vehicle.initial_state(pos, speed, heading)
        self.count = n = len(state)
        self.destinations, self.destination_radius = sc.destinations()
        self.arrival_time = np.full(n, np.nan)
        self.removal_time = np.full(n, np.nan)
        self.active = np.ones(n, dtype=bool)
        self.arrived = np.zeros(n, dtype=bool)
        self.all_active = n > 0  # no UAV lost yet: skips the masks of the step
        if controller is not None:
            controller.reset(sc, self.rng)
        if self.safety_filter is not None:
            self.safety_filter.reset(sc, self.vehicle)
        faults = self.faults = sc.faults
        # per-flight constants out of the step (a small swarm's step is some hundred microseconds:
        # a property read per step is a measurable share of it)
        self.faults_any, self.drop_probability, self.obstacles = faults.any, faults.drop_probability, sc.obstacles
        self.link_range = sc.field_params.sensing_range if faults.comm_range is None else faults.comm_range
        self.cap = sc.field_params.max_neighbours
        self.losses = sorted(faults.losses, key=lambda loss: loss.time)
        self.lag_steps = lag_steps = int(round(faults.latency_s / self.dt))
        self.history = [state] * (lag_steps + 1)
        self.messages = _Messages(n, self.dt, lag_steps, faults.stale_after_s)
        # the commands the vehicle had to saturate, counted at every step, and the flown bank
        # (rate-limited when the envelope sets roll_rate_max_deg): fixed-wing only
        vehicle = self.vehicle
        self.saturation = SaturationTally(vehicle, n, self.dt) if isinstance(vehicle, FixedWing) else None
        self.step_index = 0
        self.t = 0.0
        self.view = None
        self.u_ref = self.u = self.controls = np.full((n, 3), np.nan)  # (no step flown yet)
        self.report: FilterStepReport | None = None
        self.change = np.zeros(n)
        self.filter_time_s = 0.0
        self.new_arrivals = 0

    def apply_losses(self) -> bool:
        """Remove the UAVs whose loss is due at :attr:`t`; True when a loss came due (even of a UAV gone already)."""
        losses = self.losses
        if not losses or losses[0].time > self.t + 1e-9:
            return False
        t, active = self.t, self.active
        while losses and losses[0].time <= t + 1e-9:
            lost = losses.pop(0).uav
            if active[lost]:
                active[lost] = False
                self.removal_time[lost] = t
            self.all_active = bool(active.all())
        return True

    def observe(self) -> SwarmView:
        """The view of the current step (also left in :attr:`view`): own estimates, links, heard messages.

        Draws the step's sensor noise and message drops from the faults' stream: call it once per step.
        """
        state, dt, lag_steps = self.state, self.dt, self.lag_steps
        own = own_estimate(state, self.faults, self.fault_rng) if self.faults_any else state
        broadcast = self.history[0] if lag_steps else own  # what each UAV sent, latency ago
        graph = NeighbourGraph.build(state[:, :3], self.link_range, None if self.all_active else self.active, self.cap)
        drop = self.drop_probability
        if drop > 0.0:
            graph = self.messages.hear(graph, broadcast, self.fault_rng.random(len(graph.src)) >= drop,
                                       self.step_index)
        else:
            graph = graph.with_messages(broadcast, lag_steps * dt)
        sc = self.scenario
        self.view = view = SwarmView(t=self.t, dt=dt, state=own, neighbours=graph, obstacles=self.obstacles,
                                     destinations=self.destinations, destination_radius=self.destination_radius,
                                     arrived=self.arrived, active=self.active, scenario=sc,
                                     global_state=own if self.centralized else None)
        return view

    def step(self, v_des: np.ndarray, filtered: np.ndarray | None = None) -> str | None:
        """Fly the desired velocities ``v_des`` (N, 3) for one step from the current :attr:`view`.

        The autopilot turns them into virtual controls, the safety filter (if any) changes them
        (only on the rows of ``filtered``, (N,) bool, when given), the inversion (with the
        saturation tally) and the vehicle model integrate the step; then the new states are
        taken, the broadcast history grows, and arrivals are latched at the new time.

        Returns
        -------
        str or None
            None, or why the flight cannot go on: the filter returned a non-finite command (the
            step is not flown: :attr:`step_index` stays) or the state became non-finite (the
            step counts, :attr:`state` keeps the last finite states).
        """
        view = self.view
        if view is None:
            view = self.observe()
        self.view = None
        state, active, all_active = self.state, self.active, self.all_active
        v_des = np.asarray(v_des, float)
        saturation = self.saturation
        u_ref = self.autopilot.rates(state, v_des, None if saturation is None else saturation.pilot_excess)
        u = u_ref
        safety_filter = self.safety_filter
        if safety_filter is not None:
            t1 = time.perf_counter()
            u, rep = safety_filter.filter(view, u_ref)
            self.filter_time_s = time.perf_counter() - t1
            if filtered is not None:
                u = np.where(filtered[:, None], u, u_ref)
            self.report, self.change = rep, row_norm(u - u_ref)
            if not np.all(np.isfinite(u[active])):
                self.u_ref, self.u = u_ref, u
                bad = int(np.flatnonzero(~np.all(np.isfinite(u), axis=1) & active)[0])
                return f"safety filter returned a non-finite command for UAV {bad} at t = {self.t:.2f} s"
        vehicle = self.vehicle
        if saturation is None:
            controls = vehicle.controls_for_rates(state, u)
        else:
            controls = saturation.fly(state, u, None if all_active else active)
        new_state = vehicle.step(state, controls, self.dt)
        if not all_active:
            new_state[~active] = state[~active]
        self.u_ref, self.u, self.controls = u_ref, u, controls
        self.step_index = step = self.step_index + 1
        self.t = t = step * self.dt
        self.new_arrivals = 0
        if not math.isfinite(new_state.sum()) and not np.all(np.isfinite(new_state[active])):
            bad = int(np.flatnonzero(~np.all(np.isfinite(new_state), axis=1) & active)[0])
            return f"non-finite state for UAV {bad} at t = {t:.2f} s"
        self.state = new_state
        if self.lag_steps:
            self.history = self.history[1:] + [own_estimate(new_state, self.faults, self.fault_rng)
                                               if self.faults_any else new_state]
        hit = row_norm(new_state[:, :3] - self.destinations) <= self.destination_radius
        if np.count_nonzero(hit):  # (count_nonzero: a third of the cost of .any() on 8 rows)
            arrived = self.arrived
            newly = hit & ~arrived
            if not all_active:
                newly &= active
            arrivals = np.count_nonzero(newly)
            if arrivals:
                self.arrival_time[newly] = t
                self.arrived = arrived | newly  # a new array: the views keep the flags they were given
                self.new_arrivals = int(arrivals)
        return None


__all__ = ["SimulationError", "SwarmView", "BARRIER_FAMILIES", "FilterStepReport", "Controller", "SafetyFilter",
           "make_vehicle", "own_estimate", "Flight"]
