"""The parts of a scenario: its error, and the frozen dataclasses of its tables.

:class:`ScenarioError`; the simulation settings, the protection zone, the shared destination, one
UAV's initial state, the injected faults and the jitter of the initial states. The
:class:`~fieldctl.scenario.Scenario` that holds them is in :mod:`fieldctl.scenario.model`.
"""

from __future__ import annotations

from dataclasses import dataclass

from ..errors import UserError


class ScenarioError(UserError):
    """A scenario that cannot be flown; the message names the field and the allowed values."""


@dataclass(frozen=True)
class SimulationSettings:
    """Integration and logging: fixed step ``dt`` [s], time limit ``t_max`` [s], log every k-th step."""

    dt: float = 0.05
    t_max: float = 300.0
    log_every: int = 1


@dataclass(frozen=True)
class Separation:
    """The protection zone (Fig. 9): horizontal radius r_pr and vertical half-height h_pr [m]."""

    protection_radius: float = 3.0
    protection_height: float = 3.0


@dataclass(frozen=True)
class Destination:
    """The shared destination zone of a swarm: a sphere-like zone of ``radius`` round ``center``."""

    center: tuple[float, float, float]
    radius: float = 30.0


@dataclass(frozen=True)
class UAVSpec:
    """Initial state of one UAV, its own destination when the scenario gives one per UAV, and its
    own cruise speed [m/s] (``None``: the scenario-wide default, :meth:`Scenario.cruise_speeds`)."""

    position: tuple[float, float, float]
    speed: float
    heading_deg: float = 0.0
    destination: tuple[float, float, float] | None = None
    swarm: int = 0
    cruise_speed: float | None = None


@dataclass(frozen=True)
class UAVLoss:
    """UAV ``uav`` is lost (removed from the flight) at time ``time`` [s]."""

    uav: int
    time: float


@dataclass(frozen=True)
class Faults:
    """Injected faults (the paper's future work): UAV losses, communication faults, sensor noise.

    Attributes
    ----------
    losses : tuple of UAVLoss
        UAVs removed at given times; the rest must re-form and go on.
    drop_probability : float
        Probability that one neighbour message is lost in one step (each directed link, each step,
        independently): the receiver gets no new message from that neighbour in that step and
        keeps its last one (see ``stale_after_s``).
    stale_after_s : float
        Staleness bound [s] of a carried message: when a link's message is dropped, the receiver
        keeps the neighbour's last heard state, its age growing by ``dt`` per step, while that age
        is at most ``stale_after_s``; after that the neighbour is gone until a message gets
        through again. A link never heard is absent. Default 1 s.
    latency_s : float
        Age of every neighbour message: UAV i hears UAV j's state of ``latency_s`` ago (rounded to
        whole steps). Own states are current.
    comm_range : float or None
        Range of the neighbour links [m], below the sensing range (``None``: the sensing range).
    position_noise_std, speed_noise_std, heading_noise_std_deg : float
        Zero-mean Gaussian noise on each UAV's estimate of its own state; neighbours hear the
        noisy estimate. The autopilot's inner loop flies on the true state.
    """

    losses: tuple = ()
    drop_probability: float = 0.0
    stale_after_s: float = 1.0
    latency_s: float = 0.0
    comm_range: float | None = None
    position_noise_std: float = 0.0
    speed_noise_std: float = 0.0
    heading_noise_std_deg: float = 0.0

    @property
    def any(self) -> bool:
        return bool(self.losses or self.drop_probability or self.latency_s or self.comm_range is not None
                    or self.position_noise_std or self.speed_noise_std or self.heading_noise_std_deg)


@dataclass(frozen=True)
class Jitter:
    """Seeded perturbation of the initial states: position std [m], heading std [deg]."""

    position_std: float = 0.5
    heading_std_deg: float = 2.0
