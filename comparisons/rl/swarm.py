"""One swarm flown step by step, for the environments: the simulator's step, opened up.

:class:`fieldctl.simulator.Simulator` runs a whole flight in one call; a learning environment
needs to stop after every step, take an action and go on. :class:`SwarmStepper` makes the same
step from the same parts, in the same order and with the same random streams, and keeps the state
between calls: the vehicle model and its autopilot (:func:`fieldctl.simulator.make_vehicle`,
:func:`fieldctl.autopilot.autopilot_for`), the fixed-wing inversion with its bank and
saturation tally (:class:`fieldctl.vehicle.SaturationTally`), the link graph
(:class:`fieldctl.neighbours.NeighbourGraph`), the message memory of dropped links and the
sensor-noise estimate of the simulator (``fieldctl.simulator._Messages``, ``Simulator._estimate``),
the losses of ``[faults]``, the arrival latch. There is no second vehicle model here. Flown with
the same commands and seed, a stepper reproduces the simulator's states (tests/comparisons/
test_rl_env.py checks it against :func:`fieldctl.simulator.simulate`).

What the stepper adds is what an environment needs per step and per UAV: whether the filter
intervened and by how much, whether the UAV is in loss of separation with another (true
positions, the cylinder zone), its clearance to the obstacles.
"""

from __future__ import annotations

import math

import numpy as np
from scipy.spatial import cKDTree

from fieldctl.autopilot import autopilot_for
from fieldctl.neighbours import NeighbourGraph
from fieldctl.obstacles import obstacle_distances
from fieldctl.simulator import Simulator, SimulationError, SwarmView, _Messages, make_vehicle
from fieldctl.vehicle import FixedWing, SaturationTally, row_norm


def _los_count(pos: np.ndarray, active: np.ndarray, r_pr: float, h_pr: float) -> np.ndarray:
    """Per UAV (N,): how many other active UAVs are inside its protection cylinder (true positions)."""
    n = len(pos)
    out = np.zeros(n, np.intp)
    if n < 2:
        return out
    pairs = cKDTree(pos).query_pairs(math.hypot(r_pr, h_pr), output_type="ndarray")
    if not len(pairs):
        return out
    i, j = pairs[:, 0], pairs[:, 1]
    d = pos[j] - pos[i]
    los = (np.hypot(d[:, 0], d[:, 1]) < r_pr) & (np.abs(d[:, 2]) < h_pr) & active[i] & active[j]
    return np.bincount(i[los], minlength=n) + np.bincount(j[los], minlength=n)


class SwarmStepper:
    """The state of one flight between steps, and the step (see the module docstring).

    Parameters
    ----------
    scenario : fieldctl.scenario.Scenario
    safety_filter : object following the filter protocol, optional
        Applied to the rows of ``filtered`` (the others fly the autopilot's command).

    Attributes
    ----------
    state : ndarray (N, 6)
        True states (x, y, h, V, gamma, chi).
    view : SwarmView
        What the UAVs know at the current step (handed to the observation builder, a method's
        controller and the filter).
    t, step_index, arrived, active, arrival_time, removal_time
        As in :class:`fieldctl.simulator.Simulator`.
    """

    def __init__(self, scenario, safety_filter=None):
        self.scenario = scenario
        self.safety_filter = safety_filter
        self.vehicle = make_vehicle(scenario)
        self.autopilot = autopilot_for(self.vehicle)
        if safety_filter is not None and not getattr(self.vehicle, "supports_rates", False):
            raise SimulationError(f"the {self.vehicle.name} vehicle has no virtual controls: a safety filter "
                                  "needs the fixed-wing vehicle")
        sim = scenario.simulation
        self.dt = float(sim.dt)
        self.n_steps = int(np.ceil(sim.t_max / self.dt - 1e-9))
        self.count = scenario.count
        self.destinations, self.destination_radius = scenario.destinations()
        faults = scenario.faults
        self.link_range = scenario.field_params.sensing_range if faults.comm_range is None else faults.comm_range
        self.cap = scenario.field_params.max_neighbours
        self.lag_steps = int(round(faults.latency_s / self.dt))
        self.seed = None

    # ---------------------------------------------------------------------------------------
    def reset(self, seed: int, filtered: np.ndarray | None = None) -> SwarmView:
        """Start the flight of ``seed`` (the simulator's initial jitter and fault streams); returns the first view.

        ``filtered`` (N,) bool: the rows the safety filter's output is flown for (default all).
        """
        sc, n = self.scenario, self.count
        self.seed = int(seed)
        self.rng = np.random.default_rng(self.seed)  # the controller's stream, as the simulator seeds it
        self.fault_rng = np.random.default_rng([self.seed, 0xFA17])
        pos, speed, heading = sc.initial_conditions(self.seed)
        self.state = self.vehicle.initial_state(pos, speed, heading)
        self.arrival_time = np.full(n, np.nan)
        self.removal_time = np.full(n, np.nan)
        self.active = np.ones(n, dtype=bool)
        self.arrived = np.zeros(n, dtype=bool)
        self.losses = sorted(sc.faults.losses, key=lambda loss: loss.time)
        self.history = [self.state] * (self.lag_steps + 1)
        self.messages = _Messages(n, self.dt, self.lag_steps, sc.faults.stale_after_s)
        self.tally = SaturationTally(self.vehicle, n, self.dt) if isinstance(self.vehicle, FixedWing) else None
        self.filtered = np.ones(n, bool) if filtered is None else np.asarray(filtered, bool)
        if self.safety_filter is not None:
            self.safety_filter.reset(sc, self.vehicle)
        self.step_index = 0
        self.t = 0.0
        self.intervened = np.zeros(n, bool)
        self.change = np.zeros(n)
        self._apply_losses()
        self.view = self._make_view()
        return self.view

    @property
    def done(self) -> bool:
        """The flight is over: time limit, every active UAV arrived, or none left."""
        return (self.step_index >= self.n_steps or not self.active.any()
                or bool(np.all(self.arrived[self.active])))

    @property
    def truncated(self) -> bool:
        return self.step_index >= self.n_steps

    def _apply_losses(self) -> None:
        t = self.t
        while self.losses and self.losses[0].time <= t + 1e-9:
            lost = self.losses.pop(0).uav
            if self.active[lost]:
                self.active[lost] = False
                self.removal_time[lost] = t

    def _make_view(self) -> SwarmView:
        """The simulator's view of the step: own estimates, the link graph, the heard messages."""
        sc, faults, state = self.scenario, self.scenario.faults, self.state
        all_active = bool(self.active.all())
        own = Simulator._estimate(state, faults, self.fault_rng) if faults.any else state
        broadcast = self.history[0] if self.lag_steps else own
        graph = NeighbourGraph.build(state[:, :3], self.link_range, None if all_active else self.active, self.cap)
        if faults.drop_probability > 0.0:
            delivered = self.fault_rng.random(len(graph.src)) >= faults.drop_probability
            graph = self.messages.hear(graph, broadcast, delivered, self.step_index)
        else:
            graph = graph.with_messages(broadcast, self.lag_steps * self.dt)
        return SwarmView(t=self.t, dt=self.dt, state=own, neighbours=graph, obstacles=sc.obstacles,
                         destinations=self.destinations, destination_radius=self.destination_radius,
                         arrived=self.arrived, active=self.active, scenario=sc, global_state=None)

    # ---------------------------------------------------------------------------------------
    def step(self, v_des: np.ndarray) -> SwarmView:
        """Fly the desired velocities (N, 3) for one step; returns the next step's view.

        The autopilot turns them into virtual controls, the safety filter (if any) changes those
        of the ``filtered`` rows, the inversion and the vehicle model integrate the step, then
        arrivals are latched and the losses due at the new time applied. The filter's
        intervention of the step is left in :attr:`intervened` and :attr:`change` (the norm
        ``|u - u_ref|`` of the virtual controls, as ``RunLog.filter_reports["change"]``).
        """
        state, active = self.state, self.active
        all_active = bool(active.all())
        v_des = np.asarray(v_des, float)
        u_ref = self.autopilot.rates(state, v_des, None if self.tally is None else self.tally.pilot_excess)
        u = u_ref
        if self.safety_filter is not None:
            u_f, rep = self.safety_filter.filter(self.view, u_ref)
            u = np.where(self.filtered[:, None], u_f, u_ref)
            self.intervened = np.asarray(rep.intervened, bool) & self.filtered
            self.change = row_norm(u - u_ref)
            if not np.all(np.isfinite(u[active])):
                bad = int(np.flatnonzero(~np.all(np.isfinite(u), axis=1) & active)[0])
                raise SimulationError(f"safety filter returned a non-finite command for UAV {bad} "
                                      f"at t = {self.t:.2f} s")
        if self.tally is None:
            controls = self.vehicle.controls_for_rates(state, u)
        else:
            controls = self.tally.fly(state, u, None if all_active else active)
        new_state = self.vehicle.step(state, controls, self.dt)
        if not all_active:
            new_state[~active] = state[~active]
        if not np.all(np.isfinite(new_state[active])):
            bad = int(np.flatnonzero(~np.all(np.isfinite(new_state), axis=1) & active)[0])
            raise SimulationError(f"non-finite state for UAV {bad} at t = {self.t + self.dt:.2f} s")
        self.state = new_state
        self.step_index += 1
        self.t = self.step_index * self.dt
        faults = self.scenario.faults
        if self.lag_steps:
            est = Simulator._estimate(new_state, faults, self.fault_rng) if faults.any else new_state
            self.history = self.history[1:] + [est]
        hit = row_norm(new_state[:, :3] - self.destinations) <= self.destination_radius
        newly = hit & ~self.arrived & active
        if newly.any():
            self.arrival_time[newly] = self.t
            self.arrived = self.arrived | newly
        self._apply_losses()
        self.view = self._make_view()
        return self.view

    # ---------------------------------------------------------------------------------------
    def los_count(self) -> np.ndarray:
        """Per UAV (N,): the other UAVs inside its protection zone now (true positions)."""
        sc = self.scenario
        return _los_count(self.state[:, :3], self.active, sc.protection_radius, sc.protection_height)

    def obstacle_clearance(self) -> np.ndarray:
        """Per UAV (N,): signed distance of its true position to the nearest obstacle (inf without any)."""
        obstacles = self.scenario.obstacles
        if not obstacles:
            return np.full(self.count, np.inf)
        dist, _ = obstacle_distances(obstacles, self.state[:, :3], self.t)
        return dist.min(axis=1)


__all__ = ["SwarmStepper"]
