"""Side by side with RVO2's ORCA (``pyrvo``): collision-avoidance cost per agent per step.

RVO2's circle benchmark (docs/references.md, "ORCA"; snape/RVO2 ``examples/Circle.cpp``): N agents
evenly on a circle, each going to its antipode; time step 0.25 s, neighbour distance 15 m, at most
10 neighbours, time horizon 10 s (and 10 s for obstacles), radius 1.5 m, maximum speed 2 m/s, the
preferred velocity the goal direction capped at 1 m/s, the run over once every agent is within
its radius of its goal. RVO2's example has 250 agents on a radius of 200 m (5.0 m apart along the
circle); for N above 250 the radius is scaled by N / 250 so that the agents keep that spacing
(``--radius`` fixes it instead: at 1,000 agents and 200 m they would start 1.26 m apart, inside
each other's 3 m discs).

Everything runs in one process, the implementations alternating within each repeat (A B C A B C
...) so that the load of the shared machine falls on all of them alike; medians over repeats are
printed. Per size N:

(a) **pyrvo**: the wall time of ``RVOSimulator.do_step()`` over the whole run, divided by agents
    x steps. Setting the preferred velocities and reading positions (Python calls, one per agent)
    are outside the timed region, as is the loss-of-separation bookkeeping.
(b) **ours, on the same agent states**: the pluggable call under test (the safety filter's
    ``filter(view, u_ref)`` of the method ``--method``, default ``cbf``, with its QP solver
    ``--solver`` (default ``active-set``, the filter's own default); a throwaway instance is
    called once first, so that compiling or loading the compiled kernels is not timed; when that
    method has no
    filter, its controller's ``command(view)``: the ``orca`` baseline is the fallback when ``cbf``
    is not registered) on ``--frames`` frames of pyrvo's own run, evenly spaced, recorded in the
    first repeat and replayed identically (fresh filter, same order) in every repeat. A frame is
    mapped to the fixed-wing by the similarity ``k = cruise speed / 1 m/s`` (RVO2's preferred
    speed): positions and speeds times k, times unchanged, so the protection radius is
    ``k * 2 * 1.5 m`` (the agents' combined radius), the sensing range ``k * 15 m`` with the same
    cap of 10 neighbours, and the time horizon stays 10 s. Heading is the velocity's direction
    (the goal's when an agent stands still), speed ``k |v|`` clipped into the envelope's
    [v_min, v_max] (a fixed-wing cannot stop), level flight at 100 m. The reference command
    ``u_ref`` is the method's own controller command through the autopilot (built outside the
    timed region). Time per agent per step = total time of the calls / (N x frames).
(c) **ours, whole simulator step**: the same fixed-wing analogue flown by :class:`Simulator` with
    the method for ``--sim-steps`` steps of 0.05 s from the densest replayed frame (most pairs
    within the neighbour distance): the wall time per UAV per step of the whole loop (sensing
    graph, controller, autopilot, filter, RK4, log) and the filter's share of it.

Loss of separation (LoS), by the definition of docs/design.md ("The referee"; horizontal distance
below the protection
radius; everyone is level): unique pairs ever closer than 3 m over pyrvo's whole run, and unique
pairs closer than the protection radius during our flown window (c). The two are over different
spans, so only each on its own is meaningful.

Usage::

    python benchmarks/bench_vs_pyrvo.py [--sizes 250,1000] [--repeats 3] [--frames 40]
                                        [--sim-steps 60] [--method cbf] [--solver active-set|osqp]
                                        [--max-steps K]
"""

from __future__ import annotations

import argparse
import math
import sys
import time
from dataclasses import dataclass

import numpy as np
from scipy.spatial import cKDTree

from _common import machine_lines  # benchmarks/_common.py, beside this script
from comparisons.methods import build_method, method_names
from fieldctl.autopilot import autopilot_for
from fieldctl.guidance import cruise_speed
from fieldctl.neighbours import NeighbourGraph
from fieldctl.scenario import scenario_from_dict
from fieldctl.simulator import SwarmView, make_vehicle, simulate
from fieldctl.vehicle import Envelope

# RVO2's circle example (examples/Circle.cpp) and its recorder live with the crosscheck
from comparisons.crosscheck.orca import (  # noqa: E402,F401
    ALTITUDE, RVO_AGENTS, RVO_CIRCLE_RADIUS, RVO_MAX_NEIGHBOURS, RVO_MAX_SPEED, RVO_NEIGHBOUR_DIST,
    RVO_PREF_SPEED, RVO_RADIUS, RVO_TIME_HORIZON, RVO_TIME_HORIZON_OBST, RVO_TIME_STEP, RVOFrame, RVORun,
    los_pairs_2d, run_pyrvo, rvo_circle)

SIM_DT = 0.05


# --------------------------------------------------------------------------------------------
# (a) pyrvo: comparisons.crosscheck.orca.run_pyrvo (imported above)


# --------------------------------------------------------------------------------------------
# (b), (c) ours
def analogue_scale() -> float:
    """Similarity factor from RVO2's agents to our fixed-wing: cruise speed over RVO2's preferred speed.

    The cruise speed of the default envelope by :func:`fieldctl.guidance.cruise_speed`'s rule (40 %
    up the speed band); :func:`build_replay` checks the two agree.
    """
    env = Envelope()
    return (env.v_min + 0.4 * (env.v_max - env.v_min)) / RVO_PREF_SPEED


def analogue_scenario(name: str, positions, speeds, headings, goals, k: float, steps: int = 1,
                      solver: str = "active-set"):
    """The fixed-wing analogue of RVO2's circle (module docstring, (b)); one UAV per agent.

    ``solver`` is the safety filter's QP solver (``[methods.cbf] solver``, which also applies to
    ``field+cbf``).
    """
    uavs = [dict(position=[float(p[0]), float(p[1]), ALTITUDE], speed=float(s),
                 heading_deg=float((math.degrees(h) + 180.0) % 360.0 - 180.0),
                 destination=[float(g[0]), float(g[1]), ALTITUDE])
            for p, s, h, g in zip(positions, speeds, headings, goals)]
    zone = k * 2.0 * RVO_RADIUS
    doc = dict(name=name, uavs=uavs, destination_radius=k * RVO_RADIUS,
               separation=dict(protection_radius=zone, protection_height=zone),
               field=dict(preset="gas", sensing_range=k * RVO_NEIGHBOUR_DIST, max_neighbours=RVO_MAX_NEIGHBOURS),
               simulation=dict(dt=SIM_DT, t_max=steps * SIM_DT),
               jitter=dict(position_std=0.0, heading_std_deg=0.0), methods={"cbf": {"solver": solver}})
    return scenario_from_dict(doc, name)


def frame_state(frame: RVOFrame, goals: np.ndarray, k: float, env: Envelope):
    """Fixed-wing positions (N, 2), speeds, headings of one pyrvo frame under the similarity k."""
    pos = k * frame.positions
    vel = k * frame.velocities
    speed = np.hypot(vel[:, 0], vel[:, 1])
    to_goal = goals - frame.positions
    heading = np.where(speed > 1e-6 * k, np.arctan2(vel[:, 1], vel[:, 0]), np.arctan2(to_goal[:, 1], to_goal[:, 0]))
    return pos, np.clip(speed, env.v_min, env.v_max), heading


@dataclass
class Replay:
    """Identical inputs for the call under test: one (view, u_ref) per frame."""

    scenario: object
    views: list
    u_refs: list


def build_replay(frames, goals_rvo, k: float, method: str, solver: str = "active-set") -> Replay:
    env = Envelope()
    goals = k * goals_rvo
    pos0, sp0, hd0 = frame_state(frames[0], goals_rvo, k, env)
    sc = analogue_scenario(f"rvo-circle-{len(goals)}", pos0, sp0, hd0, goals, k, solver=solver)
    if abs(cruise_speed(sc) - k * RVO_PREF_SPEED) > 1e-9:
        raise RuntimeError(f"similarity k = {k} no longer matches the cruise speed {cruise_speed(sc)} m/s")
    vehicle = make_vehicle(sc)
    autopilot = autopilot_for(vehicle)
    destinations, dest_radius = sc.destinations()
    controller, _ = build_method(method, sc, 0)
    controller.reset(sc, np.random.default_rng(0))
    n = sc.count
    active = np.ones(n, bool)
    views, u_refs = [], []
    for fr in frames:
        pos, speed, heading = frame_state(fr, goals_rvo, k, env)
        state = vehicle.initial_state(np.column_stack((pos, np.full(n, ALTITUDE))), speed, heading)
        arrived = np.linalg.norm(state[:, :3] - destinations, axis=1) <= dest_radius
        graph = NeighbourGraph.from_states(state, sc.field_params.sensing_range, active, RVO_MAX_NEIGHBOURS)
        view = SwarmView(t=fr.t, dt=SIM_DT, state=state, neighbours=graph, obstacles=(), destinations=destinations,
                         destination_radius=dest_radius, arrived=arrived, active=active, scenario=sc)
        v_des = np.asarray(controller.command(view), float)
        views.append(view)
        u_refs.append(autopilot.rates(state, v_des))
    return Replay(sc, views, u_refs)


def call_under_test(method: str, scenario):
    """The pluggable callable ``(view, u_ref) -> anything`` and what it is, freshly built and reset.

    The method's safety filter when it has one (its ``filter(view, u_ref)``), else its controller
    (``command(view)``; ``u_ref`` unused).
    """
    controller, filt = build_method(method, scenario, 0)
    controller.reset(scenario, np.random.default_rng(0))
    if filt is not None:
        filt.reset(scenario, make_vehicle(scenario))
        return f"{method}: {type(filt).__name__}.filter(view, u_ref)", filt.filter
    return f"{method}: {type(controller).__name__}.command(view)", lambda view, u_ref: controller.command(view)


def time_replay(method: str, replay: Replay) -> tuple[float, str]:
    """Total wall time [s] of the call under test over the replayed frames, and its label.

    A throwaway instance is called once first, so that a compiled kernel's first-call cost
    (numba's compilation or its cache load) stays outside the timed region.
    """
    _, warm = call_under_test(method, replay.scenario)
    warm(replay.views[0], replay.u_refs[0])
    label, fn = call_under_test(method, replay.scenario)
    clock = time.perf_counter
    total = 0.0
    for view, u_ref in zip(replay.views, replay.u_refs):
        t0 = clock()
        fn(view, u_ref)
        total += clock() - t0
    return total, label


def densest_frame(frames) -> int:
    counts = [len(cKDTree(f.positions).query_pairs(RVO_NEIGHBOUR_DIST)) for f in frames]
    return int(np.argmax(counts))


def flown_scenario(frame: RVOFrame, goals_rvo, k: float, steps: int, solver: str = "active-set"):
    env = Envelope()
    pos, speed, heading = frame_state(frame, goals_rvo, k, env)
    return analogue_scenario(f"rvo-circle-{len(goals_rvo)}-flown", pos, speed, heading, k * goals_rvo, k, steps,
                             solver=solver)


@dataclass
class Flown:
    whole_s: float
    part_s: float
    steps: int
    los_pairs: int
    los_at_start: int
    min_separation: float
    error: str | None


def fly(method: str, scenario) -> Flown:
    """Our simulator on ``scenario``: loop wall time, the method's filter (or controller) time, LoS pairs."""
    controller, filt = build_method(method, scenario, 0)
    log = simulate(scenario, controller, filt, seed=0, method=method)
    part = float(np.sum(log.filter_time_s)) if filt is not None else float(np.sum(log.controller_time_s))
    r, h = scenario.protection_radius, scenario.protection_height
    seen = np.zeros(0, np.int64)
    at_start = 0
    d_min = math.inf
    for k, s in enumerate(log.states):
        keys, dist = los_pairs_2d(s[:, :2], r)
        if len(keys):
            i, j = keys // len(s), keys % len(s)
            vertical = np.abs(s[i, 2] - s[j, 2]) < h
            keys, dist = keys[vertical], dist[vertical]
        if len(keys):
            seen = np.union1d(seen, keys)
            d_min = min(d_min, float(dist.min()))
        if k == 0:
            at_start = len(keys)
    return Flown(log.wall_time_s, part, log.steps, len(seen), at_start, d_min, log.error)


# --------------------------------------------------------------------------------------------
def parse_sizes(text: str) -> list[int]:
    try:
        sizes = [int(s) for s in text.split(",") if s.strip()]
    except ValueError:
        raise SystemExit(f"--sizes: a comma-separated list of agent counts, got {text!r}") from None
    if not sizes or min(sizes) < 2:
        raise SystemExit(f"--sizes: each size must be at least 2, got {text!r}")
    return sizes


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--sizes", default="250,1000", help="agent counts, comma-separated (default 250,1000)")
    ap.add_argument("--repeats", type=int, default=3, help="alternating repeats per size (default 3)")
    ap.add_argument("--frames", type=int, default=40, help="pyrvo frames replayed through ours (default 40)")
    ap.add_argument("--sim-steps", type=int, default=60, help="steps of our flown run (c) (default 60)")
    ap.add_argument("--max-steps", type=int, default=None,
                    help="cap on pyrvo's steps per run (default: 4 x the shortest possible run, 2R / (1 m/s))")
    ap.add_argument("--steps", type=int, default=None,
                    help="run pyrvo for exactly this many steps instead of to the goals (short runs)")
    ap.add_argument("--radius", type=float, default=None,
                    help="circle radius [m] for every size (default: 200 m, scaled by N/250 above 250)")
    ap.add_argument("--method", default="cbf", help="our method under test (default cbf; fallback orca)")
    ap.add_argument("--solver", choices=("active-set", "osqp"), default="active-set",
                    help="the QP solver of the cbf / field+cbf safety filter (default active-set)")
    args = ap.parse_args(argv)
    sizes = parse_sizes(args.sizes)
    for key in ("repeats", "frames", "sim_steps", "max_steps"):
        if getattr(args, key) is not None and getattr(args, key) < 1:
            raise SystemExit(f"--{key.replace('_', '-')}: must be at least 1, got {getattr(args, key)}")
    if args.steps is not None and args.steps < 1:
        raise SystemExit(f"--steps: must be at least 1, got {args.steps}")
    if args.radius is not None and not args.radius > 0.0:
        raise SystemExit(f"--radius: must be > 0, got {args.radius}")
    try:
        import pyrvo  # noqa: F401
    except ImportError:
        print("pyrvo is not installed: pip install -e '.[bench]' (or pip install pyrvo)", file=sys.stderr)
        return 2

    names = method_names()
    method = args.method
    note = ""
    if method not in names:
        note = f"method {method!r} is not registered; measured the orca baseline's controller instead"
        method = "orca"
    k = analogue_scale()

    for line in machine_lines(("numpy", "scipy", "pyrvo", "osqp", "fieldctl")):
        print(line)
    print(f"# RVO2 circle: dt {RVO_TIME_STEP} s, neighbour distance {RVO_NEIGHBOUR_DIST} m, max neighbours "
          f"{RVO_MAX_NEIGHBOURS}, time horizon {RVO_TIME_HORIZON} s, radius {RVO_RADIUS} m, max speed "
          f"{RVO_MAX_SPEED} m/s, preferred speed {RVO_PREF_SPEED} m/s")
    print(f"# fixed-wing analogue: similarity k = {k:g} (lengths and speeds x k, times x 1): protection radius "
          f"{k * 2 * RVO_RADIUS:g} m, sensing {k * RVO_NEIGHBOUR_DIST:g} m, cap {RVO_MAX_NEIGHBOURS}; speeds "
          f"clipped into [{Envelope().v_min:g}, {Envelope().v_max:g}] m/s; flown dt {SIM_DT} s")
    if note:
        print(f"# NOTE: {note}")
    print(f"# repeats {args.repeats} per size, pyrvo / ours replay / ours flown alternating in each repeat")

    rows = []
    labels = set()
    for n in sizes:
        radius = args.radius if args.radius is not None else RVO_CIRCLE_RADIUS * max(1.0, n / RVO_AGENTS)
        rvo_times, ours_times, whole_times, part_times = [], [], [], []
        replay = flown_sc = first = None
        flown_runs = []
        # an agent cannot beat its preferred speed on the way to its antipode, so 2R / (1 m/s) is the
        # shortest run: record twice the frames needed over that span, then thin them
        shortest = int(math.ceil(2.0 * radius / (RVO_PREF_SPEED * RVO_TIME_STEP)))
        if args.steps is not None:
            max_steps = args.steps
        else:
            max_steps = args.max_steps if args.max_steps is not None else 4 * shortest
        for rep in range(args.repeats):
            if rep == 0:
                stride = max(1, min(shortest, max_steps) // (2 * args.frames))
                run = run_pyrvo(n, radius, max_steps, record_steps=set(range(0, max_steps, stride)))
                pick = np.unique(np.linspace(0, len(run.frames) - 1, min(args.frames, len(run.frames)))
                                 .round().astype(int))
                frames = [run.frames[i] for i in pick]
                first = run
                _, goals = rvo_circle(n, radius)
                replay = build_replay(frames, goals, k, method, args.solver)
                flown_sc = flown_scenario(frames[densest_frame(frames)], goals, k, args.sim_steps, args.solver)
            else:
                run = run_pyrvo(n, radius, max_steps, track_los=False)
            rvo_times.append(run.step_time_s / (n * max(run.steps, 1)))
            total, label = time_replay(method, replay)
            labels.add(label)
            ours_times.append(total / (n * len(replay.views)))
            fl = fly(method, flown_sc)
            flown_runs.append(fl)
            whole_times.append(fl.whole_s / (n * max(fl.steps, 1)))
            part_times.append(fl.part_s / (n * max(fl.steps, 1)))
        fl0 = flown_runs[0]
        rows.append(dict(n=n, radius=radius, steps=first.steps, reached=first.reached, frames=len(replay.views),
                         rvo=np.median(rvo_times) * 1e6, ours=np.median(ours_times) * 1e6,
                         rvo_spread=(min(rvo_times) * 1e6, max(rvo_times) * 1e6),
                         ours_spread=(min(ours_times) * 1e6, max(ours_times) * 1e6),
                         whole=np.median(whole_times) * 1e6, part=np.median(part_times) * 1e6,
                         rvo_los=first.los_pairs, rvo_dmin=first.min_separation, ours_los=fl0.los_pairs,
                         ours_los0=fl0.los_at_start, ours_dmin=fl0.min_separation, zone=flown_sc.protection_radius,
                         flown_steps=fl0.steps, error=fl0.error))

    print(f"# ours measured: {'; '.join(sorted(labels))}")
    print()
    print("| N | circle radius [m] | pyrvo steps | pyrvo us/agent/step | ours us/agent/step | ratio ours/pyrvo "
          "| ours whole sim step us/UAV/step (of which the call) | pyrvo LoS pairs, whole run (min sep / zone) "
          "| ours LoS pairs, flown window (at its start; min sep / zone) |")
    print("|---|---|---|---|---|---|---|---|---|")

    def sep(d, zone):
        return "-" if not math.isfinite(d) else f"{d / zone:.2f}"

    for r in rows:
        ratio = r["ours"] / r["rvo"]
        ratio_txt = f"{ratio:.0f}" if ratio >= 10 else f"{ratio:.2f}"
        print(f"| {r['n']} | {r['radius']:.0f} | {r['steps']}{'' if r['reached'] else ' (cap)'} | {r['rvo']:.2f} "
              f"| {r['ours']:.1f} | {ratio_txt} | {r['whole']:.1f} ({r['part']:.1f}) "
              f"| {r['rvo_los']} ({sep(r['rvo_dmin'], 2 * RVO_RADIUS)}) "
              f"| {r['ours_los']} in {r['flown_steps']} steps ({r['ours_los0']}; {sep(r['ours_dmin'], r['zone'])}) |")
    print()
    for r in rows:
        print(f"# N={r['n']}: pyrvo min/max {r['rvo_spread'][0]:.2f}/{r['rvo_spread'][1]:.2f} us, ours min/max "
              f"{r['ours_spread'][0]:.1f}/{r['ours_spread'][1]:.1f} us over {args.repeats} repeats; "
              f"{r['frames']} frames replayed" + (f"; flown run stopped: {r['error']}" if r["error"] else ""))
    return 0


if __name__ == "__main__":
    sys.exit(main())
