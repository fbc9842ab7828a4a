"""Resolvability: the escape manoeuvres tried per encounter and their flight on the vehicle model.

The per-UAV escape options (:data:`PER_UAV_OPTIONS`), the families of escapes tried stage by
stage (:func:`escape_combos`), their vectorized flight on eq. 1 judged in continuous time
(:func:`_witness`) and :func:`escape_search`, which finds an escape per encounter or reports
none of the tested family (the module docstring of :mod:`comparisons.encounters` defines it).
"""

from __future__ import annotations

import numpy as np

from fieldctl.guidance import cruise_speed
from fieldctl.scenario import Scenario
from fieldctl.separation import segment_approach
from fieldctl.vehicle import CHI, GAMMA, H, V, FixedWing, wrap_angle

from .flights import back_project
from .sampling import Encounter, EncounterModel


PER_UAV_OPTIONS = tuple((dchi, dh) for dchi in (0.0, 45.0, -45.0, 90.0, -90.0) for dh in (0, 1, -1))
"""The escape options of one UAV: heading change [deg] (positive turns left, counter-clockwise) and
altitude offset in units of the escape height (0, up, down)."""


def _fan(enc: Encounter) -> np.ndarray:
    """Altitude offsets of the vertical fan (units of the escape height): spread by CPA altitude order."""
    rank = np.argsort(np.argsort(enc.position_cpa[:, 2], kind="stable"), kind="stable")
    return rank - 0.5 * (enc.count - 1) if enc.count > 2 else np.where(rank == 0, -1.0, 1.0)


ESCAPE_STAGES = (0, 1, 2)
"""Stages of :func:`escape_combos`, tried in order on the encounters still without an escape."""


def escape_combos(enc: Encounter, seed: int, model: EncounterModel, stage: int) -> list:
    """The escape manoeuvres tried for ``enc`` in ``stage`` 0, 1 or 2: ``(label, (n, 2) array)``.

    Rows are per UAV: heading change [deg] (positive turns left) and altitude offset in units of
    the escape height. Stage 0: the vertical fan (UAVs spread by the order of their CPA
    altitudes; the cheap test that settles most encounters). Stage 1: the fan with a coordinated
    45 deg turn, coordinated turns (45 and 90 deg, both directions), for pairs opposite turns and
    one UAV turning, for groups ``escape_random_combos[0]`` seeded random assignments. Stage 2: the
    full product of :data:`PER_UAV_OPTIONS` (pairs) or ``escape_random_combos[1]`` random ones.
    """
    n = enc.count
    opts = np.array(PER_UAV_OPTIONS, float)
    fan = _fan(enc)
    combos = []
    if stage == 0:
        combos.append(("vertical fan", np.stack((np.zeros(n), fan), axis=1)))
    elif stage == 1:
        for turn in (-45.0, 45.0):
            side = "right" if turn < 0 else "left"
            combos.append((f"fan + all turn {side} 45", np.stack((np.full(n, turn), fan), 1)))
        for turn in (-90.0, -45.0, 90.0, 45.0):
            combos.append((f"all turn {'right' if turn < 0 else 'left'} {abs(turn):.0f}",
                           np.stack((np.full(n, turn), np.zeros(n)), 1)))
        if n == 2:
            for a, b in ((-90.0, 90.0), (90.0, -90.0)):
                combos.append((f"opposite turns {a:+.0f}/{b:+.0f}", np.array([[a, 0.0], [b, 0.0]])))
            for who in (0, 1):
                for turn in (-90.0, -45.0, 45.0, 90.0):
                    off = np.zeros((2, 2))
                    off[who, 0] = turn
                    combos.append((f"uav {who} turns {turn:+.0f}", off))
        else:
            rng = np.random.default_rng([int(seed), enc.index, 1])
            for c in range(model.escape_random_combos[0]):
                combos.append((f"random {c}", opts[rng.integers(0, len(opts), n)]))
    elif stage == 2:
        if n == 2:
            for a in range(len(opts)):
                for b in range(len(opts)):
                    combos.append((f"product {a}/{b}", np.stack((opts[a], opts[b]))))
        else:
            rng = np.random.default_rng([int(seed), enc.index, 2])
            for c in range(model.escape_random_combos[1]):
                combos.append((f"random-2 {c}", opts[rng.integers(0, len(opts), n)]))
    else:
        raise ValueError(f"stage: must be one of {ESCAPE_STAGES}, got {stage!r}")
    return combos


def _witness(encs, shifts, combos, template, model, from_start: bool) -> list:
    """Fly every combo of every encounter on eq. 1; the label of the first one free of LoS per encounter.

    Control law per UAV (virtual controls clipped into :meth:`FixedWing.rate_bounds`, hence
    admissible): heading ``chi' = 2 (chi_t - chi)``, vertical rate command
    ``hdot_c = hdot_track + (h_t - h)`` within 0.95 of the climb and descent limits and
    ``gamma' = 3 (asin(hdot_c / V) - gamma)``, speed ``V' = V_cruise - V``; the targets are the
    sampled track (heading, climb line) plus the combo's offsets once the UAV has started
    (sensed another UAV of its encounter, or from t = 0 with ``from_start``). A combo fails on a
    LoS anywhere in [0, t_max], judged in continuous time inside every step
    (:func:`fieldctl.separation.segment_approach` on each pair's relative motion from one step's
    state to the next, as the simulator's referee judges the methods), or on leaving the speed
    band, the altitude band or the vertical-rate limits (checked at every step).
    """
    env = template.envelope
    veh = FixedWing(template.airframe, env)
    r_pr, h_pr = template.protection_radius, template.protection_height
    sensing2 = template.field_params.sensing_range ** 2
    dh_unit = model.escape_height_factor * h_pr
    v_nom = cruise_speed(template)
    dt = model.dt
    starts, chis, hdots, h_line, dchi, dh, row_group = [], [], [], [], [], [], []
    pi_, pj_, pair_group, group_enc, group_label, group_steps = [], [], [], [], [], []
    n_rows = 0
    for e, enc in enumerate(encs):
        start, heading, _, _ = back_project(enc, template, model, shifts[e])
        hdot = enc.velocity[:, 2]
        line0 = enc.position_cpa[:, 2] - hdot * enc.t_cpa
        i, j = np.triu_indices(enc.count, 1)
        for label, off in combos[e]:
            g = len(group_enc)
            group_enc.append(e)
            group_label.append(label)
            group_steps.append(int(round(enc.t_max / dt)))
            starts.append(start)
            chis.append(heading)
            hdots.append(hdot)
            h_line.append(line0)
            dchi.append(np.radians(off[:, 0]))
            dh.append(off[:, 1] * dh_unit)
            row_group.append(np.full(enc.count, g))
            pi_.append(i + n_rows)
            pj_.append(j + n_rows)
            pair_group.append(np.full(len(i), g))
            n_rows += enc.count
    if not group_enc:
        return [""] * len(encs)
    cat = np.concatenate
    start, chi_nom, hdot_nom, h_line = cat(starts), cat(chis), cat(hdots), cat(h_line)
    dchi, dh, row_group = cat(dchi), cat(dh), cat(row_group)
    pi_, pj_, pair_group = cat(pi_), cat(pj_), cat(pair_group)
    group_steps = np.array(group_steps)
    pair_steps, row_steps = group_steps[pair_group], group_steps[row_group]
    state = veh.initial_state(start, np.full(n_rows, v_nom), chi_nom)
    started = np.full(n_rows, bool(from_start))
    bad = np.zeros(len(group_enc), dtype=bool)
    climb_lim, descent_lim = env.climb_rate_max, env.descent_rate_max
    tol = 1e-6
    for k in range(int(group_steps.max()) + 1):
        if not from_start:
            live = pair_steps >= k
            d = state[pi_, :3] - state[pj_, :3]
            near = live & (np.einsum("ij,ij->i", d, d) <= sensing2)  # within range, as NeighbourGraph.build
            started[pi_[near]] = True
            started[pj_[near]] = True
        speed, gam, h = state[:, V], state[:, GAMMA], state[:, H]
        hdot = speed * np.sin(gam)
        broken = ((speed < env.v_min - tol) | (speed > env.v_max + tol) | (h < env.h_min) | (h > env.h_max)
                  | (hdot > climb_lim * (1 + tol)) | (-hdot > descent_lim * (1 + tol))) & (row_steps >= k)
        bad[row_group[broken]] = True
        if k == group_steps.max():
            break
        t = k * dt
        lo, hi = veh.rate_bounds(state)
        chi_t = chi_nom + np.where(started, dchi, 0.0)
        h_t = h_line + hdot_nom * t + np.where(started, dh, 0.0)
        hdot_c = np.clip(hdot_nom + (h_t - h), -0.95 * descent_lim, 0.95 * climb_lim)
        u = np.empty((n_rows, 3))
        u[:, 0] = v_nom - speed
        u[:, 1] = 2.0 * wrap_angle(chi_t - state[:, CHI])
        u[:, 2] = 3.0 * (np.arcsin(np.clip(hdot_c / np.maximum(speed, 1e-3), -1.0, 1.0)) - gam)
        u = np.minimum(np.maximum(u, lo), hi)
        new_state = veh.step(state, veh.controls_for_rates(state, u), dt)
        # LoS in continuous time over the step k -> k + 1 (inside t_max), for the combos not yet failed
        judge = np.flatnonzero((pair_steps > k) & ~bad[pair_group])
        if len(judge):
            a, b = pi_[judge], pj_[judge]
            res = segment_approach(state[b, :3] - state[a, :3], new_state[b, :3] - new_state[a, :3], r_pr, h_pr)
            bad[pair_group[judge[res.los_fraction > 0.0]]] = True
        state = new_state
    found = [""] * len(encs)
    for g in range(len(group_enc)):
        e = group_enc[g]
        if not bad[g] and not found[e]:
            found[e] = group_label[g]
    return found


def escape_search(encs: list, shifts: list, template: Scenario, model: EncounterModel, seed: int,
                  from_start: bool = False) -> list:
    """The label of an escape found for each encounter, or ``""`` (none of the tested family escapes).

    The stages of :func:`escape_combos` in turn, each on the encounters still without an escape
    (see :func:`_witness`, and the module docstring for the definition).
    """
    found = [""] * len(encs)
    todo = list(range(len(encs)))
    for stage in ESCAPE_STAGES:
        if not todo:
            break
        sub = [encs[k] for k in todo]
        labels = _witness(sub, [shifts[k] for k in todo], [escape_combos(e, seed, model, stage) for e in sub],
                          template, model, from_start)
        for k, lab in zip(todo, labels):
            found[k] = lab
        todo = [k for k in todo if not found[k]]
    return found
