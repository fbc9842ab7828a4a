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
"""

from __future__ import annotations

import math
import time
from collections.abc import Sequence
from dataclasses import dataclass, field
from typing import Protocol

import numpy as np

from .autopilot import autopilot_for
from .neighbours import NeighbourGraph
from .scenario import Scenario
from .vehicle import STATE_DIM, FixedWing, Particle, row_norm, wrap_angle


class SimulationError(RuntimeError):
    """A run that cannot go on (a non-finite state, a filter that returned garbage)."""


@dataclass(slots=True)
class SwarmView:
    """What the UAVs know at one step, handed to the controller and the filter.

    ``state`` rows are (x, y, h, V, gamma, chi): each UAV's estimate of its own state (the true
    state unless sensor noise is injected). ``neighbours`` holds the links heard this step; a
    decentralized method reads a neighbour only through them, and reads it from
    :attr:`others` (``others[j]`` is what UAV j broadcast, ``heard_age_s`` old: a method may
    dead-reckon it), not from ``state``.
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
    broadcast: np.ndarray | None = None
    heard_age_s: float = 0.0

    @property
    def others(self) -> np.ndarray:
        """The neighbour states as heard (N, 6): index with ``neighbours.dst``."""
        return self.state if self.broadcast is None else self.broadcast


@dataclass
class FilterStepReport:
    """What a safety filter did at one step, per UAV (arrays of length N).

    ``active_barriers`` / ``violated_barriers`` name, per UAV, the barriers whose constraints
    were active or violated (empty tuples when none); ``status`` is the solver's status text.
    These three are read-only sequences of length N (a filter may make their entries only when
    they are read).
    """

    intervened: np.ndarray
    infeasible: np.ndarray
    fallback: np.ndarray
    slack: np.ndarray
    solve_time_s: np.ndarray
    status: Sequence = field(default_factory=list)
    active_barriers: Sequence = field(default_factory=list)
    violated_barriers: Sequence = field(default_factory=list)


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
    """

    def __init__(self, scenario: Scenario, controller, safety_filter=None, seed: int = 0, method: str = ""):
        self.scenario = scenario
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

        log_t, log_s, log_c, log_uref, log_u = [], [], [], [], []
        ctrl_time, filt_time = [], []
        reports = {"intervened": [], "infeasible": [], "fallback": [], "slack": [], "solve_time_s": []}
        zeros3 = np.zeros((n, 3))
        error = None

        def record(t, s, c, ur, u):
            log_t.append(t)
            log_s.append(s.copy())
            log_c.append(c)
            log_uref.append(ur)
            log_u.append(u)

        start = time.perf_counter()
        step = 0
        t = 0.0
        arrived = np.zeros(n, dtype=bool)
        record(0.0, state, zeros3 * np.nan, zeros3 * np.nan, zeros3 * np.nan)
        # Per-run constants out of the loop: a small swarm's step is some hundred microseconds, so
        # a property or a needless array pass per step is a measurable share of it.
        faults_any = faults.any
        drop = faults.drop_probability
        vehicle, autopilot, controller, safety_filter = self.vehicle, self.autopilot, self.controller, self.safety_filter
        obstacles = sc.obstacles
        heard_age = lag_steps * dt
        log_every = sim.log_every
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
            heard = history[0] if lag_steps else own
            graph = NeighbourGraph.build(state[:, :3], link_range, None if all_active else active, cap)
            if drop > 0.0:
                graph = graph.subset(fault_rng.random(len(graph.src)) >= drop)
            view = SwarmView(t=t, dt=dt, state=own, neighbours=graph, obstacles=obstacles,
                             destinations=destinations, destination_radius=dest_radius,
                             arrived=arrived, active=active, scenario=sc,
                             broadcast=None if heard is own else heard, heard_age_s=heard_age)
            t0 = perf()
            v_des = np.asarray(controller.command(view), float)
            ctrl_time.append(perf() - t0)
            u_ref = autopilot.rates(state, v_des)
            u = u_ref
            if safety_filter is not None:
                t1 = perf()
                u, rep = safety_filter.filter(view, u_ref)
                filt_time.append(perf() - t1)
                for k in reports:
                    reports[k].append(np.asarray(getattr(rep, k)))
                if not np.all(np.isfinite(u[active])):
                    bad = int(np.flatnonzero(~np.all(np.isfinite(u), axis=1) & active)[0])
                    error = f"safety filter returned a non-finite command for UAV {bad} at t = {t:.2f} s"
                    break
            controls = vehicle.controls_for_rates(state, u)
            new_state = vehicle.step(state, controls, dt)
            if not all_active:
                new_state[~active] = state[~active]
            step += 1
            t = step * dt
            if not math.isfinite(new_state.sum()) and not np.all(np.isfinite(new_state[active])):
                bad = int(np.flatnonzero(~np.all(np.isfinite(new_state), axis=1) & active)[0])
                error = f"non-finite state for UAV {bad} at t = {t:.2f} s"
                break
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
        if log_t[-1] != t and error is None:
            record(t, state, controls, u_ref, u)
        rep_arrays = {k: (np.stack(v) if v else np.zeros((0, n))) for k, v in reports.items()}
        extra = {}
        stats = getattr(self.controller, "stats", None)
        if isinstance(stats, dict):
            extra["controller_stats"] = dict(stats)
        return RunLog(scenario=sc, seed=self.seed, method=self.method, t=np.array(log_t),
                      states=np.stack(log_s), controls=np.stack(log_c), rates_ref=np.stack(log_uref),
                      rates=np.stack(log_u), arrival_time=arrival_time, active=active.copy(),
                      removal_time=removal_time, steps=step,
                      wall_time_s=wall, controller_time_s=np.array(ctrl_time), filter_time_s=np.array(filt_time),
                      filter_reports=rep_arrays, error=error, extra=extra)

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


def simulate(scenario: Scenario, controller, safety_filter=None, seed: int = 0, method: str = "") -> RunLog:
    """Fly ``scenario`` once (see :class:`Simulator`)."""
    return Simulator(scenario, controller, safety_filter, seed, method).run()


__all__ = ["Simulator", "SimulationError", "SwarmView", "FilterStepReport", "RunLog", "simulate",
           "make_vehicle", "STATE_DIM"]
