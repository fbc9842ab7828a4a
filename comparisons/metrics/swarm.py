"""Swarm metrics over the steady phase: order, union and formation shape (docs/references.md,
"Swarm metrics")."""

from __future__ import annotations

import math

import numpy as np
from scipy.sparse import coo_matrix
from scipy.sparse.csgraph import connected_components
from scipy.spatial import cKDTree

from fieldctl.vehicle import STATE_DIM, velocity_vectors

from ._common import Chunk, _members, _pairs_within, _scaled, _take, flying, flying_at, streamed
from .keys import MAX_SWARM_SAMPLES, NAN


# --------------------------------------------------------------------------------------------
# swarm
def steady_samples(log, max_samples: int = MAX_SWARM_SAMPLES) -> np.ndarray:
    """Indices of the steady phase's logged samples.

    The steady phase is the second half of the transit: ``t_first / 2 <= t <= t_first``, with
    t_first the first arrival (the end of the run if no UAV arrived). This leaves out the
    aggregation transient of the start and the loiter round the destination, where no
    formation is held. If that window holds no sample, every sample. At most ``max_samples``
    evenly spaced samples are kept. (For a streamed run: indices into all its logged samples,
    whose times its :class:`SwarmTally` kept.)
    """
    if _untracked(log):
        return np.zeros(0, int)
    tally = streamed(log, SwarmTally.key)
    if tally is not None:
        if max_samples != tally.max_samples:
            raise ValueError(f"steady_samples: the streamed run kept {tally.max_samples} samples")
        return tally.samples
    return _steady(np.asarray(log.t, float), log.arrival_time, log.active, max_samples)


def _steady(t: np.ndarray, arrival_time, active, max_samples: int) -> np.ndarray:
    arr = np.asarray(arrival_time, float)[np.asarray(active, bool)]
    t_first = float(np.nanmin(arr)) if np.any(np.isfinite(arr)) else (float(t[-1]) if len(t) else 0.0)
    idx = np.flatnonzero((t >= 0.5 * t_first - 1e-9) & (t <= t_first + 1e-9))
    if len(idx) == 0:
        idx = np.arange(len(t))
    if len(idx) > max_samples:
        idx = idx[np.round(np.linspace(0, len(idx) - 1, max_samples)).astype(int)]
    return idx


class SwarmTally:
    """The steady phase's samples of a streamed run (:func:`steady_samples`), kept as the run goes.

    Which logged samples the steady phase holds is known only at the end (it ends at the first
    arrival of a UAV still active then), so the states of every logged row go to an anonymous
    temporary file as they come (:meth:`add`; 48 bytes per UAV-row on disk, none in memory) and
    :meth:`finish` reads back the at most ``max_samples`` rows chosen, then drops the file.

    Parameters
    ----------
    n : int
        UAVs.
    max_samples : int
    """

    key = "swarm"

    def __init__(self, n: int, max_samples: int = MAX_SWARM_SAMPLES):
        import tempfile

        self.n, self.max_samples = int(n), int(max_samples)
        self._times: list = []
        self._file = tempfile.TemporaryFile()
        self.samples = np.zeros(0, int)
        self.states = np.zeros((0, self.n, STATE_DIM))
        self.t = np.zeros(0)

    def add(self, chunk: Chunk) -> SwarmTally:
        """Take the rows of ``chunk`` (their states written to the file)."""
        self._times.append(np.array(chunk.t, float))
        self._file.write(memoryview(np.ascontiguousarray(chunk.states, float)).cast("B"))
        return self

    def finish(self, arrival_time, active) -> SwarmTally:
        """Choose the steady phase's samples with the final ``arrival_time`` and ``active`` and
        read their states back (:attr:`samples`, :attr:`t`, :attr:`states`)."""
        t = np.concatenate(self._times) if self._times else np.zeros(0)
        self.samples = _steady(t, arrival_time, active, self.max_samples)
        self.t = t
        row = self.n * STATE_DIM * 8
        out = np.empty((len(self.samples), self.n, STATE_DIM))
        f = self._file
        f.flush()
        for j, k in enumerate(self.samples):
            f.seek(int(k) * row)
            f.readinto(memoryview(out[j]).cast("B"))
        f.close()
        self.states = out
        return self


def _untracked(log) -> bool:
    """A streamed run that kept no steady samples (``TrackMetrics(swarm=False)``): its swarm
    metrics are NaN."""
    summary = getattr(log, "track_summary", None)
    return summary is not None and SwarmTally.key not in summary


def _sample_rows(log, samples: np.ndarray | None) -> tuple[np.ndarray, np.ndarray]:
    """The states (m, N, 6) and the flying mask (m, N) of the steady samples ``samples``
    (default :func:`steady_samples`), from the log or a streamed run's :class:`SwarmTally`."""
    if _untracked(log):
        return np.zeros((0,) + np.shape(log.states)[1:]), np.zeros((0, len(log.active)), bool)
    tally = streamed(log, SwarmTally.key)
    if tally is None:
        idx = steady_samples(log) if samples is None else np.asarray(samples, int)
        return np.asarray(log.states)[idx], flying(log)[idx]
    if samples is not None and not np.array_equal(samples, tally.samples):
        raise ValueError("swarm metrics: a streamed run kept only the steady samples of steady_samples(log)")
    return tally.states, flying_at(log, tally.t[tally.samples])


def _sensing_edges(points: np.ndarray, sensing_range: float) -> np.ndarray:
    return _pairs_within(points, sensing_range)


def swarm_order(log, samples: np.ndarray | None = None) -> float:
    """Order: mean over UAVs of the mean cosine between its velocity and its neighbours'.

    Neighbours are the UAVs within the scenario's sensing range (3-D distance, no neighbour
    cap); UAVs without a neighbour or at zero speed are left out of a sample's mean.
    Time-averaged over the steady phase (:func:`steady_samples`). NaN if no sample has a pair.
    (docs/references.md, "Swarm metrics".)
    """
    states, mask = _sample_rows(log, samples)
    rng = log.scenario.field_params.sensing_range
    vals = []
    for k in range(len(states)):
        s = _take(states[k], _members(mask[k]))
        vel = velocity_vectors(s)
        speed = np.linalg.norm(vel, axis=1)
        pairs = _sensing_edges(s[:, :3], rng)
        pairs = pairs[(speed[pairs[:, 0]] > 1e-9) & (speed[pairs[:, 1]] > 1e-9)] if len(pairs) else pairs
        if len(pairs) == 0:
            continue
        unit = vel / np.where(speed > 1e-9, speed, 1.0)[:, None]
        cos = np.einsum("ij,ij->i", unit[pairs[:, 0]], unit[pairs[:, 1]])
        src = np.concatenate((pairs[:, 0], pairs[:, 1]))
        cc = np.concatenate((cos, cos))
        deg = np.bincount(src, minlength=len(s))
        tot = np.bincount(src, weights=cc, minlength=len(s))
        has = deg > 0
        vals.append(float(np.mean(tot[has] / deg[has])))
    return float(np.mean(vals)) if vals else NAN


def swarm_union(log, samples: np.ndarray | None = None) -> float:
    """Union: ``(N - components) / (N - 1)`` of the sensing graph, time-averaged over the steady
    phase; 1 is one connected swarm, 0 every UAV alone. NaN with fewer than two UAVs."""
    states, mask = _sample_rows(log, samples)
    rng = log.scenario.field_params.sensing_range
    vals = []
    for k in range(len(states)):
        n = int(mask[k].sum())
        if n < 2:
            continue
        pairs = _sensing_edges(_take(states[k], _members(mask[k]))[:, :3], rng)
        g = coo_matrix((np.ones(len(pairs)), (pairs[:, 0], pairs[:, 1])), shape=(n, n)) if len(pairs) else \
            coo_matrix((n, n))
        comps, _ = connected_components(g, directed=False)
        vals.append((n - comps) / (n - 1))
    return float(np.mean(vals)) if vals else NAN


def equilibrium_distance(scenario) -> float:
    """Distance where the pair force of eqs. 5-6 vanishes: ``r_cr (b / a)^(1 / (beta - alpha))``.

    Equal to r_cr when a == b (eq. 4). NaN when a or b is zero (the ``gas`` preset has no
    attraction, hence no lattice).
    """
    p = scenario.field_params.resolved()
    if not (p.a and p.b) or p.a <= 0 or p.b <= 0:
        return NAN
    return float(p.equilibrium_distance * (p.b / p.a) ** (1.0 / (p.beta - p.alpha)))


def formation_shape_error(log, samples: np.ndarray | None = None) -> float:
    """Mean relative deviation of each UAV's nearest-neighbour distance from the equilibrium.

    Against the equilibrium lattice of the field (every UAV's nearest neighbour at the
    equilibrium distance r_eq of :func:`equilibrium_distance`): per steady-phase sample, the
    mean over UAVs of ``|d_nn - r_eq| / r_eq`` with d_nn the spheroidal nearest-neighbour
    distance the field itself uses; then the mean over the samples. 0 is a perfect lattice.
    NaN without a lattice (gas preset) or with fewer than two UAVs.
    """
    r_eq = equilibrium_distance(log.scenario)
    if not math.isfinite(r_eq):
        return NAN
    states, mask = _sample_rows(log, samples)
    r_pr, h_pr = log.scenario.protection_radius, log.scenario.protection_height
    vals = []
    for k in range(len(states)):
        if mask[k].sum() < 2:
            continue
        pts = _scaled(_take(states[k], _members(mask[k])), r_pr, h_pr)
        d, _ = cKDTree(pts).query(pts, k=2)
        vals.append(float(np.mean(np.abs(d[:, 1] - r_eq) / r_eq)))
    return float(np.mean(vals)) if vals else NAN
