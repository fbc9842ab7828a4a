"""``orca`` against RVO2 (``pyrvo``): our new velocities on recorded frames of RVO2's circle.

RVO2's circle benchmark (snape/RVO2 ``examples/Circle.cpp``; docs/references.md, "ORCA"): N agents
evenly on a circle, each to its antipode; time step 0.25 s, neighbour distance 15 m, at most 10
neighbours, time horizon 10 s (10 s for obstacles, none here), radius 1.5 m, maximum speed 2 m/s,
the preferred velocity the goal vector, normalised when longer than 1 m. :func:`run_pyrvo` flies
it and records frames: every agent's position, velocity and preferred velocity before a
``do_step()``, and its new velocity after it (read back with ``get_agent_velocity``).
``benchmarks/bench_vs_pyrvo.py`` uses the same recorder for its timings.

Each frame is handed to our ORCA's velocity computation,
:meth:`comparisons.methods.orca.ORCAController.new_velocities`, with RVO2's preferred velocities,
in two configurations (one table row each, :func:`crosscheck`):

* **holonomic** (``envelope = False``): the particle vehicle (``speed_max`` 2 m/s: the LP's speed
  disc), ``envelope_cut`` off, the same time horizon (10 s), the combined radius 2 x 1.5 m
  (``protection_radius`` 3 m, ``radius_margin`` 1), responsibility 1/2, time step 0.25 s (the
  cut-off used for pairs already inside 3 m), neighbour distance 15 m and at most 10 neighbours:
  our :class:`fieldctl.neighbours.NeighbourGraph` with the same cap and ORCA's nearest-first
  order, as RVO2's kd-tree query keeps the ``max_neighbors`` nearest within ``neighbor_dist``
  (RVO2 takes ``dist^2 < range^2`` strictly, ours ``<=``: the two differ only for a neighbour at
  exactly 15 m). Positions and velocities are RVO2's float32 values, widened exactly to float64.
  Expected agreement: single precision. RVO2 builds the lines and solves the LP in 32-bit
  floats (machine epsilon 1.2e-7; velocities of order 1 m/s, lines built from positions of order
  100 m and divided by the 10 s horizon, each LP step re-using the last result), so the new
  velocities agree to about 1e-5 m/s, not to double precision. An agent whose LP sits on a
  near-degenerate choice (a leg chosen by the sign of a determinant at rounding level, two
  constraints nearly parallel at RVO2's 1e-5 tolerance) could differ by more; such agents are
  what the max |dv| would show.

  Found (``python -m comparisons.crosscheck.orca --sizes 64,250,1000 --frames 30``, frames every
  10 s from when the agents are 25 m from the centre to the end): over 1,920 / 7,500 / 30,000 agent-frames (N = 64 /
  250 / 1,000; 26-72 % of them on linearProgram3) the 99th percentile of |dv| is 1-4e-6 m/s and the
  max over the agents without a float32-ambiguous branch (:func:`float32_ambiguous`) 1.2e-5 /
  6.5e-5 / 2.2e-5 m/s. The largest of these (N = 250, t = 185 s, agent 103) is a linearProgram3
  minimax at three nearly concurrent lines: our float64 optimum has the smaller worst violation
  (0.106767 m/s on all three against RVO2's 0.106711-0.106823), i.e. RVO2's float32 LP3 is off
  by its rounding amplified by the lines' conditioning. The 16 / 16 / 34 flagged agents differ by
  up to 8.8e-4 m/s: each is one of a pair parked at contact, ``|p|^2`` = 9 m^2 in float32 but
  9 + 1e-7 in float64, so RVO2 takes the contact branch (1/dt cut-off) and we the leg. No
  difference in the algorithm (leg or cut-off choice, line order, linearProgram1-3, the
  fallback's hard/soft split) was found, so ``comparisons/methods/orca.py`` needed no fix.
* **with the envelope** (``envelope = True``): the same frame mapped to the fixed-wing by the
  similarity of ``benchmarks/bench_vs_pyrvo.py`` (``k`` = cruise speed / 1 m/s: positions,
  speeds, radii, neighbour distance times k, times unchanged; speed clipped into
  ``[v_min, v_max]``, heading the velocity's direction, the goal's for an agent at rest), our
  ``orca`` with ``envelope_cut`` on (reach horizon 1 s), the result divided by k. The difference
  from RVO2 is the fixed-wing cut, not an error: RVO2's agents pick any velocity in the 2 m/s
  disc, they stop, reverse or sidestep within one 0.25 s step; ours are held to the speed band
  reachable within 1 s (at or above ``V + V'_min T``, never below ``v_min``, since a fixed-wing cannot
  stop: 10 m/s, 0.625 m/s at RVO2's scale, k = 16) and to the cone of headings reachable within
  1 s (``chi +/- chi'_max T``). The row counts the agents whose RVO2 velocity lies outside that
  set (``outside envelope``, split by speed band and turn cone): there the difference is at
  least the distance from RVO2's velocity to the set, and the max |dv| is of the order of the
  agents' speed.

  Found (same command): before the crowd forms, where RVO2's agents keep above 0.625 m/s and
  turn gently, the two agree as closely as the holonomic row (the first frames, |dv| ~ 1e-6
  m/s: the envelope's lines are inactive). In the crowd RVO2's agents slow down and wait (median
  new speed over the frames 0.27 m/s at N = 250, 0.12 m/s at N = 1,000, the slowest 0.002 m/s);
  ours cannot, so 58 / 75 / 98 % of the agent-frames (N = 64 / 250 / 1,000) have RVO2's
  velocity outside our set, all but 8 / 21 / 168 of them by the speed band alone (the turn cone,
  at 1 s of a fixed-wing's turn rate, rarely binds at RVO2's pace); p99 |dv| 0.64-0.68 m/s
  (the band's floor, 0.625 m/s, minus the near-zero RVO2 speed, plus the heading difference),
  max 0.87 / 0.88 / 1.39 m/s (at N = 250 an agent RVO2 holds at 0.011 m/s that ours flies on
  at 0.89 m/s; at N = 1,000 one RVO2 reverses, 157 degrees off its velocity, while ours holds
  its heading within 3 degrees).

Usage::

    python -m comparisons.crosscheck.orca [--sizes 64,250] [--frames 10]
"""

from __future__ import annotations

import argparse
import math
import sys
import time
from dataclasses import dataclass

import numpy as np
from scipy.spatial import cKDTree

# RVO2's circle example (examples/Circle.cpp)
RVO_TIME_STEP = 0.25
RVO_NEIGHBOUR_DIST = 15.0
RVO_MAX_NEIGHBOURS = 10
RVO_TIME_HORIZON = 10.0
RVO_TIME_HORIZON_OBST = 10.0
RVO_RADIUS = 1.5
RVO_MAX_SPEED = 2.0
RVO_PREF_SPEED = 1.0
RVO_AGENTS = 250
RVO_CIRCLE_RADIUS = 200.0
ALTITUDE = 100.0

HOLONOMIC_TOLERANCE = 1e-4
"""|dv| bound [m/s] of the holonomic rows: ten times RVO2's single-precision level (about 1e-5 m/s)."""


def los_pairs_2d(xy: np.ndarray, radius: float) -> tuple[np.ndarray, np.ndarray]:
    """Pairs closer than ``radius`` (strictly) in the plane: keys ``i * N + j`` (i < j), distances."""
    pairs = cKDTree(xy).query_pairs(radius, output_type="ndarray")
    if not len(pairs):
        return np.zeros(0, np.int64), np.zeros(0)
    d = np.linalg.norm(xy[pairs[:, 0]] - xy[pairs[:, 1]], axis=1)
    keep = d < radius
    pairs = pairs[keep]
    return pairs[:, 0].astype(np.int64) * len(xy) + pairs[:, 1], d[keep]


@dataclass
class RVOFrame:
    """One recorded step of pyrvo's run, every agent: time, positions (N, 2), velocities (N, 2)
    before the step, the preferred velocities (N, 2) set for it, the new velocities (N, 2) after it."""

    t: float
    positions: np.ndarray
    velocities: np.ndarray
    pref_velocities: np.ndarray | None = None
    new_velocities: np.ndarray | None = None


@dataclass
class RVORun:
    steps: int
    step_time_s: float
    reached: bool
    los_pairs: int
    min_separation: float
    frames: list


def rvo_circle(count: int, radius: float):
    """The RVO2 circle: the simulator with the example's agent defaults, and the goals (N, 2)."""
    import pyrvo

    sim = pyrvo.RVOSimulator(RVO_TIME_STEP, RVO_NEIGHBOUR_DIST, RVO_MAX_NEIGHBOURS, RVO_TIME_HORIZON,
                             RVO_TIME_HORIZON_OBST, RVO_RADIUS, RVO_MAX_SPEED)
    ang = 2.0 * np.pi * np.arange(count) / count
    start = radius * np.column_stack((np.cos(ang), np.sin(ang)))
    for p in start:
        sim.add_agent((float(p[0]), float(p[1])))
    return sim, -start


def run_pyrvo(count: int, radius: float, max_steps: int, record_steps=None, track_los: bool = True) -> RVORun:
    """Fly RVO2's circle to the end (every agent within its radius of its goal) or ``max_steps``.

    Only ``do_step()`` is timed. ``record_steps`` (a set of step indices) selects the frames kept
    (:class:`RVOFrame`, the new velocities read after the step, outside the timed region);
    without ``track_los`` the LoS pairs are not looked for (RVO2 is deterministic: a repeat flies
    the same run) and are reported as -1.
    """
    sim, goals = rvo_circle(count, radius)
    n = count
    rng = range(n)
    pos = np.empty((n, 2))
    seen = np.zeros(0, np.int64)
    frames = []
    clock = time.perf_counter
    total = 0.0
    steps = 0
    reached = False
    d_min = math.inf
    while steps < max_steps:
        for i in rng:
            p = sim.get_agent_position(i)
            pos[i, 0] = p.x
            pos[i, 1] = p.y
        if track_los:
            keys, dist = los_pairs_2d(pos, 2.0 * RVO_RADIUS)
            if len(keys):
                seen = np.union1d(seen, keys)
                d_min = min(d_min, float(dist.min()))
        to_goal = goals - pos
        dist2 = np.einsum("ij,ij->i", to_goal, to_goal)
        if np.all(dist2 <= RVO_RADIUS**2):
            reached = True
            break
        # RVO2's setPreferredVelocities: the goal vector, normalised when longer than 1
        scale = np.where(dist2 > 1.0, RVO_PREF_SPEED / np.sqrt(np.maximum(dist2, 1e-30)), 1.0)
        pref = to_goal * scale[:, None]
        for i in rng:
            sim.set_agent_pref_velocity(i, (pref[i, 0], pref[i, 1]))
        frame = None
        if record_steps is not None and steps in record_steps:
            vel = np.array([sim.get_agent_velocity(i).to_tuple() for i in rng])
            # the preferred velocities as RVO2 holds them (float32)
            held = np.array([sim.get_agent_pref_velocity(i).to_tuple() for i in rng])
            frame = RVOFrame(steps * RVO_TIME_STEP, pos.copy(), vel, held)
            frames.append(frame)
        t0 = clock()
        sim.do_step()
        total += clock() - t0
        if frame is not None:
            frame.new_velocities = np.array([sim.get_agent_velocity(i).to_tuple() for i in rng])
        steps += 1
    return RVORun(steps=steps, step_time_s=total, reached=reached, los_pairs=len(seen) if track_los else -1,
                  min_separation=d_min, frames=frames)


def record_frames(count: int, frames: int, radius: float | None = None, start_step: int | None = None,
                  stride: int | None = None) -> list[RVOFrame]:
    """``frames`` frames of pyrvo's circle of ``count`` agents, the busy part of the run by default.

    The radius scales with N above 250 (as in the benchmark) unless given; by default the frames
    start when the agents are 25 m from the centre (where the crowd forms) and are 40 steps (10 s) apart.
    """
    if radius is None:
        radius = RVO_CIRCLE_RADIUS * max(1.0, count / RVO_AGENTS)
    if start_step is None:
        start_step = max(0, int((radius - 25.0) / (RVO_PREF_SPEED * RVO_TIME_STEP)))
    if stride is None:
        stride = 40
    wanted = set(range(start_step, start_step + stride * frames, stride))
    run = run_pyrvo(count, radius, max(wanted) + 1, record_steps=wanted, track_los=False)
    return run.frames


# --------------------------------------------------------------------------------------------
def _scenario(positions, goals, speeds, headings, envelope: bool, k: float):
    from fieldctl.scenario import scenario_from_dict

    uavs = [dict(position=[float(p[0]), float(p[1]), ALTITUDE], speed=float(s),
                 heading_deg=float((math.degrees(h) + 180.0) % 360.0 - 180.0),
                 destination=[float(g[0]), float(g[1]), ALTITUDE])
            for p, s, h, g in zip(positions, speeds, headings, goals)]
    zone = k * 2.0 * RVO_RADIUS
    doc = dict(name=f"rvo-circle-{len(uavs)}", uavs=uavs, destination_radius=k * RVO_RADIUS,
               separation=dict(protection_radius=zone, protection_height=zone),
               field=dict(sensing_range=k * RVO_NEIGHBOUR_DIST, max_neighbours=RVO_MAX_NEIGHBOURS),
               simulation=dict(dt=RVO_TIME_STEP, t_max=RVO_TIME_STEP),
               jitter=dict(position_std=0.0, heading_std_deg=0.0),
               methods={"orca": dict(time_horizon=RVO_TIME_HORIZON, time_horizon_obst=RVO_TIME_HORIZON_OBST,
                                     radius_margin=1.0, responsibility=0.5, max_neighbours=RVO_MAX_NEIGHBOURS,
                                     envelope_cut=envelope)})
    if not envelope:
        doc["vehicle"] = "particle"
        doc["particle"] = dict(speed_max=RVO_MAX_SPEED)
    return scenario_from_dict(doc, doc["name"])


def similarity() -> float:
    """k: the default fixed-wing cruise speed over RVO2's preferred speed (the benchmark's scale)."""
    from fieldctl.guidance import band_cruise_speed
    from fieldctl.vehicle import Envelope

    env = Envelope()
    return band_cruise_speed(env.v_min, env.v_max) / RVO_PREF_SPEED


def float32_ambiguous(frame: RVOFrame, radius: float = 2.0 * RVO_RADIUS, time_horizon: float = RVO_TIME_HORIZON,
                      neighbour_dist: float = RVO_NEIGHBOUR_DIST, cap: int = RVO_MAX_NEIGHBOURS) -> np.ndarray:
    """Agents (N,) bool whose ORCA lines take a different branch in float32 than in float64.

    RVO2's line for a pair (``Agent::computeNewVelocity``) switches on ``|p|^2 > R^2`` (apart, or in
    contact: the 1/dt cut-off instead of the 1/tau one), on the cut-off test
    ``w . p < 0 and (w . p)^2 > R^2 |w|^2`` and on the sign of ``det(p, w)`` (left or right leg); the
    neighbour set on ``|p|^2 < range^2`` and the distance order at the cap. These are evaluated here
    on the frame's values in float32 (RVO2's type, its order of operations) and in float64 (ours);
    an agent with a pair where any of them differs is flagged. The line is discontinuous at each of
    these switches (at contact ``|p| = R`` the cut-off jumps from ``R / tau`` to ``R / dt``), so a
    rounding-level flip changes the new velocity by far more than rounding. ORCA parks agents at
    contact in the circle's crowd, so a few agents per frame of it sit at ``|p|^2`` within one
    float32 ulp of 9 m^2.
    """
    pos, vel = np.asarray(frame.positions, float), np.asarray(frame.velocities, float)
    n = len(pos)
    kk = min(cap + 2, n)
    dist, idx = cKDTree(pos).query(pos, k=kk, distance_upper_bound=neighbour_dist * (1.0 + 1e-6))
    flag = np.zeros(n, bool)
    # the cap-th and the next nearest neighbour at rounding level of each other: the set may differ
    if kk > cap + 1:
        d_cap, d_next = dist[:, cap], dist[:, cap + 1]
        both = np.isfinite(d_next)
        flag[both] |= d_next[both] - d_cap[both] <= 1e-6 * d_next[both]
    src = np.repeat(np.arange(n), kk)
    dst = idx.ravel()
    ok = np.isfinite(dist.ravel()) & (dst != src) & (dst < n)
    src, dst = src[ok], dst[ok]

    def branches(p_all, v_all, t):
        p = p_all[dst] - p_all[src]
        v = v_all[src] - v_all[dst]
        d2 = p[:, 0] * p[:, 0] + p[:, 1] * p[:, 1]
        w = v - t(1.0 / time_horizon) * p
        w2 = w[:, 0] * w[:, 0] + w[:, 1] * w[:, 1]
        dot1 = w[:, 0] * p[:, 0] + w[:, 1] * p[:, 1]
        det = p[:, 0] * w[:, 1] - p[:, 1] * w[:, 0]
        r2 = t(radius * radius)
        # RVO2: det > 0; ours (orca_lines): det > 1e-9 |p| |w|, the consistent head-on side
        left = det > 0 if t is np.float32 else det > 1e-9 * np.sqrt(d2 * w2)
        return np.stack((d2 > r2, (dot1 < 0) & (dot1 * dot1 > r2 * w2), left,
                         d2 < t(neighbour_dist * neighbour_dist)), axis=1)

    single = branches(pos.astype(np.float32), vel.astype(np.float32), np.float32)
    double = branches(pos, vel, float)
    flag[src[np.any(single != double, axis=1)]] = True
    return flag


@dataclass
class FrameResult:
    dv: np.ndarray  # (N,) |our new velocity - RVO2's| [m/s, RVO2's scale]
    outside: np.ndarray  # (N, 2) bool: RVO2's new velocity outside our speed band, our heading cone
    ambiguous: np.ndarray  # (N,) bool: float32_ambiguous
    fallbacks: int  # agents whose LP needed linearProgram3 (ours)


def our_velocities(frame: RVOFrame, goals: np.ndarray, envelope: bool):
    """Our ORCA's new velocities (N, 2) on ``frame`` (RVO2's scale), and the reachable-set test of RVO2's.

    ``envelope = False``: the holonomic configuration (module docstring); ``True``: the
    fixed-wing analogue under the similarity k, the result divided by k.
    """
    from comparisons.methods.orca import ORCAController, ORCAOptions
    from fieldctl.neighbours import NeighbourGraph
    from fieldctl.simulator import SwarmView, make_vehicle
    from fieldctl.vehicle import CHI, V

    n = len(frame.positions)
    k = similarity() if envelope else 1.0
    vel = k * frame.velocities
    speed = np.hypot(vel[:, 0], vel[:, 1])
    to_goal = goals - frame.positions
    heading = np.where(speed > 0.0, np.arctan2(vel[:, 1], vel[:, 0]), np.arctan2(to_goal[:, 1], to_goal[:, 0]))
    pos = k * frame.positions
    if envelope:
        from fieldctl.vehicle import Envelope

        env = Envelope()
        speed = np.clip(speed, env.v_min, env.v_max)
    sc = _scenario(pos, k * goals, np.maximum(speed, 1e-9) if envelope else speed, heading, envelope, k)
    vehicle = make_vehicle(sc)
    ctl = ORCAController(ORCAOptions.from_scenario(sc), sc)
    state = vehicle.initial_state(np.column_stack((pos, np.full(n, ALTITUDE))), speed, heading)
    active = np.ones(n, bool)
    graph = NeighbourGraph.from_states(state, sc.field_params.sensing_range, active, RVO_MAX_NEIGHBOURS)
    destinations, dest_radius = sc.destinations()
    view = SwarmView(t=frame.t, dt=RVO_TIME_STEP, state=state, neighbours=graph, obstacles=(),
                     destinations=destinations, destination_radius=dest_radius, arrived=np.zeros(n, bool),
                     active=active, scenario=sc)
    ours = ctl.new_velocities(view, k * np.asarray(frame.pref_velocities, float)) / k
    outside = np.zeros((n, 2), bool)
    if envelope and ctl.fixed_wing:
        lo, hi = ctl.vehicle.rate_bounds(state)
        t = ctl.options.reach_horizon
        v_lo = np.clip(state[:, V] + lo[:, 0] * t, ctl.v_min, ctl.v_max)
        v_hi = np.clip(state[:, V] + hi[:, 0] * t, ctl.v_min, ctl.v_max)
        rv = k * frame.new_velocities
        rs = np.hypot(rv[:, 0], rv[:, 1])
        turn = np.abs((np.arctan2(rv[:, 1], rv[:, 0]) - state[:, CHI] + np.pi) % (2 * np.pi) - np.pi)
        outside = np.column_stack(((rs < v_lo - 1e-9) | (rs > v_hi + 1e-9), turn > hi[:, 1] * t + 1e-9))
    return ours, outside, ctl.stats["lp_fallbacks"]


def compare_frame(frame: RVOFrame, goals: np.ndarray, envelope: bool) -> FrameResult:
    ours, outside, fallbacks = our_velocities(frame, goals, envelope)
    dv = np.hypot(*(ours - frame.new_velocities).T)
    return FrameResult(dv, outside, float32_ambiguous(frame), fallbacks)


def crosscheck(count: int, frames: int = 10, radius: float | None = None, **record) -> list[dict]:
    """Two table rows for RVO2's circle of ``count`` agents: holonomic, and with the envelope.

    Each row: N, frames, agents compared (agent-frames), max and 99th percentile of |dv| [m/s],
    and (envelope row) the agent-frames whose RVO2 velocity is outside our reachable set.
    """
    if radius is None:
        radius = RVO_CIRCLE_RADIUS * max(1.0, count / RVO_AGENTS)
    recorded = record_frames(count, frames, radius, **record)
    ang = 2.0 * np.pi * np.arange(count) / count
    goals = -radius * np.column_stack((np.cos(ang), np.sin(ang)))
    rows = []
    for envelope in (False, True):
        res = [compare_frame(fr, goals, envelope) for fr in recorded]
        dv = np.concatenate([r.dv for r in res])
        amb = np.concatenate([r.ambiguous for r in res])
        clear = dv[~amb]
        rows.append(dict(case="with envelope" if envelope else "holonomic", n=count, frames=len(recorded),
                         agents=len(dv), max_dv=float(dv.max()), p99_dv=float(np.percentile(dv, 99)),
                         ambiguous=int(amb.sum()), max_dv_clear=float(clear.max()) if len(clear) else 0.0,
                         fallbacks=int(sum(r.fallbacks for r in res)),
                         outside=int(sum(r.outside.any(axis=1).sum() for r in res)),
                         outside_speed=int(sum(r.outside[:, 0].sum() for r in res)),
                         outside_turn=int(sum(r.outside[:, 1].sum() for r in res))))
    return rows


def table(rows) -> str:
    lines = ["| case | N | frames | agents compared | max |dv| [m/s] | p99 |dv| [m/s] "
             "| float32-ambiguous agents | max |dv| of the others [m/s] | our LP3 fallbacks "
             "| outside envelope (speed band / turn cone) |",
             "|---|---|---|---|---|---|---|---|---|---|"]
    for r in rows:
        holo = r["case"] == "holonomic"
        out = "-" if holo else f"{r['outside']} ({r['outside_speed']} / {r['outside_turn']})"
        lines.append(f"| orca vs RVO2, {r['case']} | {r['n']} | {r['frames']} | {r['agents']} | {r['max_dv']:.2e} "
                     f"| {r['p99_dv']:.2e} | {r['ambiguous'] if holo else '-'} | {r['max_dv_clear']:.2e} "
                     f"| {r['fallbacks']} "
                     f"| {out} |")
    return "\n".join(lines)


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--sizes", default="64,250", help="agent counts, comma-separated (default 64,250)")
    ap.add_argument("--frames", type=int, default=10, help="frames per size (default 10)")
    args = ap.parse_args(argv)
    rows = []
    for n in (int(s) for s in args.sizes.split(",") if s.strip()):
        rows.extend(crosscheck(n, args.frames))
    print(table(rows))
    return 0


if __name__ == "__main__":
    sys.exit(main())
