"""One swarm flown step by step, for the environments: the simulator's flight, one step per call.

:class:`fieldctl.simulator.Simulator` runs a whole flight in one call; a learning environment
needs to stop after every step, take an action and go on. :class:`SwarmStepper` drives the
simulator's own stepping core, :class:`fieldctl.simulator.Flight` (the view with its sensor
noise, latency and dropped messages, the autopilot, the safety filter, the fixed-wing inversion
with its saturation tally, the vehicle model, the losses of ``[faults]``, the arrival latch): the
same code the simulator flies, so with the same commands and seed a stepper reproduces the
simulator's states (tests/comparisons/test_rl_env.py checks it against
:func:`fieldctl.simulator.simulate`).

What the stepper adds is what an environment needs per step and per UAV: whether the filter
intervened and by how much, whether the UAV is in loss of separation with another (true
positions, the cylinder zone), its clearance to the obstacles.
"""

from __future__ import annotations

import math

import numpy as np
from scipy.spatial import cKDTree

from fieldctl.obstacles import obstacle_distances
from fieldctl.simulator import Flight, SimulationError, SwarmView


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
    """One flight between steps, and the step (see the module docstring).

    Parameters
    ----------
    scenario : fieldctl.scenario.Scenario
    safety_filter : object following the filter protocol, optional
        Applied to the rows of ``filtered`` (the others fly the autopilot's command).

    Attributes
    ----------
    flight : fieldctl.simulator.Flight
        The simulator's stepping core this stepper drives.
    state : ndarray (N, 6)
        True states (x, y, h, V, gamma, chi).
    view : SwarmView
        What the UAVs know at the current step (handed to the observation builder, a method's
        controller and the filter).
    t, step_index, arrived, active, arrival_time, removal_time, rng
        Those of :attr:`flight` (:class:`fieldctl.simulator.Flight`).
    intervened, change : ndarray (N,)
        The filter's intervention in the last step (on the ``filtered`` rows) and the norm
        ``|u - u_ref|`` of its change of the virtual controls (zeros without a filter).
    """

    def __init__(self, scenario, safety_filter=None):
        self.scenario = scenario
        self.safety_filter = safety_filter
        self.flight = Flight(scenario, safety_filter)
        self.vehicle = self.flight.vehicle
        self.autopilot = self.flight.autopilot
        self.dt = float(self.flight.dt)
        self.n_steps = self.flight.n_steps
        self.count = scenario.count
        self.seed = None

    # ---------------------------------------------------------------------------------------
    def reset(self, seed: int, filtered: np.ndarray | None = None) -> SwarmView:
        """Start the flight of ``seed`` (the simulator's initial jitter and fault streams); returns the first view.

        ``filtered`` (N,) bool: the rows the safety filter's output is flown for (default all).
        """
        n = self.count
        self.seed = int(seed)
        flight = self.flight
        flight.reset(self.seed)
        self.filtered = np.ones(n, bool) if filtered is None else np.asarray(filtered, bool)
        self.intervened = np.zeros(n, bool)
        self.change = np.zeros(n)
        flight.apply_losses()
        return flight.observe()

    # the flight's state, read through
    state = property(lambda self: self.flight.state)
    view = property(lambda self: self.flight.view)
    t = property(lambda self: self.flight.t)
    step_index = property(lambda self: self.flight.step_index)
    arrived = property(lambda self: self.flight.arrived)
    active = property(lambda self: self.flight.active)
    arrival_time = property(lambda self: self.flight.arrival_time)
    removal_time = property(lambda self: self.flight.removal_time)
    destinations = property(lambda self: self.flight.destinations)
    destination_radius = property(lambda self: self.flight.destination_radius)
    rng = property(lambda self: self.flight.rng)

    @property
    def done(self) -> bool:
        """The flight is over: time limit, every active UAV arrived, or none left."""
        active = self.flight.active
        return (self.flight.step_index >= self.n_steps or not active.any()
                or bool(np.all(self.flight.arrived[active])))

    @property
    def truncated(self) -> bool:
        return self.flight.step_index >= self.n_steps

    # ---------------------------------------------------------------------------------------
    def step(self, v_des: np.ndarray) -> SwarmView:
        """Fly the desired velocities (N, 3) for one step; returns the next step's view.

        :meth:`fieldctl.simulator.Flight.step` (the autopilot, the safety filter on the
        ``filtered`` rows, the inversion and the vehicle model, the arrivals), then the losses
        due at the new time and the new view. The filter's intervention of the step is left in
        :attr:`intervened` and :attr:`change` (the norm ``|u - u_ref|`` of the virtual controls,
        as ``RunLog.filter_reports["change"]``). Raises :class:`~fieldctl.simulator.SimulationError`
        when the flight cannot go on (a non-finite command or state).
        """
        flight = self.flight
        error = flight.step(v_des, None if self.safety_filter is None else self.filtered)
        if self.safety_filter is not None:
            self.intervened = np.asarray(flight.report.intervened, bool) & self.filtered
            self.change = flight.change
        if error is not None:
            raise SimulationError(error)
        flight.apply_losses()
        return flight.observe()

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
