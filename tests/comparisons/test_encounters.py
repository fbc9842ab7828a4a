"""The encounter study: back-projection, calibration, resolvability, batching, statistics, resume, files."""

import json
import math
from dataclasses import replace

import numpy as np
import pytest

from comparisons import encounters as enc_mod
from comparisons.encounters import (GEOMETRY, METHOD_KEYS, Encounter, EncounterError, EncounterModel, back_project,
                                    calibrate, encounter_metrics, encounter_scenario, encounter_template,
                                    escape_search, fly_encounters, holdable_vertical_rates, katz_interval,
                                    nominal_pair_geometry, run_encounters, run_study, sample_encounter, summarize,
                                    wilson_interval)
from comparisons.methods import UnknownMethodError
from comparisons.metrics import compute_metrics
from comparisons import runner as runner_mod
from comparisons.runner import fly
from comparisons.store import NO_FINGERPRINT, ResultStore, read_csv

MODEL = EncounterModel()
SHORT = EncounterModel(t_cpa_range=(15.0, 20.0), after_cpa_s=12.0, destination_after_s=8.0)
"""Shorter flights for the tests of machinery (batching, resume), where the duration does not matter."""
TEMPLATE = encounter_template()


def hand_encounter(position_cpa, velocity, t_cpa, index=0, t_max=None):
    pos, vel = np.array(position_cpa, float), np.array(velocity, float)
    i, j, hmd, vmd, crossing = nominal_pair_geometry(pos, vel, t_cpa, t_max or t_cpa + 30.0)
    return Encounter(index=index, kind="pair" if len(pos) == 2 else "multi", t_cpa=t_cpa,
                     t_max=t_max or t_cpa + 30.0, position_cpa=pos, velocity=vel,
                     crossing_angle_deg=float(crossing[0]), horizontal_miss=float(hmd[0]),
                     vertical_miss=float(vmd[0]), digest="hand")


# ---- geometry ----------------------------------------------------------------------------------

def test_back_projection_of_a_90_degree_crossing_by_hand():
    # UAV 0 east at 16 m/s, UAV 1 north at 16 m/s; at t_cpa = 20 s UAV 1 is 2 m from UAV 0 along
    # (1, 1)/sqrt(2), which is normal to dv = (-16, 16): the horizontal CPA, miss 2 m.
    r2 = math.sqrt(2.0)
    enc = hand_encounter([[0.0, 0.0, 200.0], [r2, r2, 200.0]], [[16.0, 0.0, 0.0], [0.0, 16.0, 0.0]], 20.0)
    assert enc.horizontal_miss == pytest.approx(2.0, abs=1e-12)
    assert enc.crossing_angle_deg == pytest.approx(90.0)
    start, heading, speed, dest = back_project(enc, TEMPLATE, MODEL)
    # start = p_cpa - v t_cpa: 16 m/s * 20 s = 320 m back along each track
    np.testing.assert_allclose(start, [[-320.0, 0.0, 200.0], [r2, r2 - 320.0, 200.0]], atol=1e-12)
    np.testing.assert_allclose(np.degrees(heading), [0.0, 90.0], atol=1e-12)
    np.testing.assert_allclose(speed, [16.0, 16.0])
    # destination 20 s of cruise (16 m/s) beyond the CPA on the same line
    np.testing.assert_allclose(dest, [[320.0, 0.0, 200.0], [r2, r2 + 320.0, 200.0]], atol=1e-12)
    # level tracks at cruise speed are flown exactly straight: the calibration is zero
    shifts, error = calibrate([enc], TEMPLATE, MODEL, seed=0)
    assert error is None
    np.testing.assert_allclose(shifts[0], 0.0, atol=1e-8)
    log, err, _ = fly(encounter_scenario(enc, TEMPLATE, MODEL, shifts[0]), "none", 0)
    assert err is None and log.error is None
    np.testing.assert_allclose(log.states[200, :, :3], enc.position_cpa, atol=1e-8)  # t = 20 s
    m = compute_metrics(log)
    assert m["min_separation_m"] == pytest.approx(2.0, abs=1e-8)
    assert m["los_pairs"] == 1


def test_sampled_encounters_follow_the_model():
    r_pr, h_pr = TEMPLATE.protection_radius, TEMPLATE.protection_height
    climb, descent = holdable_vertical_rates(TEMPLATE, MODEL)
    encs = [sample_encounter(MODEL, TEMPLATE, 11, i) for i in range(400)]
    # ids are prefix-stable and reproducible: encounter i does not depend on the others
    again = sample_encounter(MODEL, TEMPLATE, 11, 123)
    np.testing.assert_array_equal(again.position_cpa, encs[123].position_cpa)
    assert again.digest == encs[123].digest
    assert sample_encounter(MODEL, TEMPLATE, 12, 123).digest != again.digest
    multi = np.array([e.kind == "multi" for e in encs])
    # binomial(400, 0.2): sd 8; the bounds are 4.5 sd
    assert 80 - 36 <= multi.sum() <= 80 + 36
    for e in encs:
        assert MODEL.t_cpa_range[0] - 0.05 <= e.t_cpa <= MODEL.t_cpa_range[1] + 0.05
        assert abs(e.t_cpa / MODEL.dt - round(e.t_cpa / MODEL.dt)) < 1e-9
        assert e.t_max == pytest.approx(e.t_cpa + MODEL.after_cpa_s)
        np.testing.assert_allclose(np.linalg.norm(e.velocity, axis=1), 16.0)
        assert np.all(e.velocity[:, 2] <= climb + 1e-12) and np.all(-e.velocity[:, 2] <= descent + 1e-12)
        if e.kind == "pair":
            rel = e.position_cpa[1] - e.position_cpa[0]
            dv = e.velocity[1] - e.velocity[0]
            assert 0.0 <= e.horizontal_miss <= 2.0 * r_pr
            assert np.hypot(*rel[:2]) == pytest.approx(e.horizontal_miss, abs=1e-9)
            assert rel[2] == pytest.approx(e.vertical_miss, abs=1e-9)
            # the miss vector is normal to the relative velocity: the sampled time is the CPA
            assert abs(rel[:2] @ dv[:2]) < 1e-9 * max(1.0, np.hypot(*dv[:2]))
        else:
            assert MODEL.multi_sizes[0] <= e.count <= MODEL.multi_sizes[1]
            assert np.all(np.hypot(e.position_cpa[:, 0], e.position_cpa[:, 1]) <= 2.0 * r_pr + 1e-12)
    pairs = [e for e in encs if e.kind == "pair"]
    within = np.mean([abs(e.vertical_miss) <= h_pr for e in pairs])
    assert 0.7 <= within <= 0.9
    level = np.mean([e.velocity[k, 2] == 0.0 for e in encs for k in range(e.count)])
    assert 0.43 <= level <= 0.57


def test_holdable_vertical_rates_by_hand():
    # D at 16 m/s, n = 1: q S = 0.5 * 1.225 * 16^2 * 0.25 = 39.2 N, CL = 9.80665 / 39.2 = 0.250170,
    # CD = 0.03 + 0.05 CL^2 = 0.0331293, D = 1.298668 N. Glide limit 16 D / (m g) = 2.118853 m/s
    # (below 0.9 * 3 = 2.7); climb: min(2.7, 16 (6 - D) / g = 7.67) = 2.7. Both times 0.8.
    climb, descent = holdable_vertical_rates(TEMPLATE, MODEL)
    assert climb == pytest.approx(0.8 * 2.7)
    assert descent == pytest.approx(0.8 * 2.118853, rel=1e-5)


def test_none_reproduces_the_sampled_miss_after_calibration():
    encs = [sample_encounter(MODEL, TEMPLATE, 1, i) for i in range(40)]
    level = [e for e in encs if e.kind == "pair" and np.all(e.velocity[:, 2] == 0.0)][:1]
    climbing = [e for e in encs if e.kind == "pair" and np.all(e.velocity[:, 2] != 0.0)][:2]
    multi = [e for e in encs if e.kind == "multi" and np.any(e.velocity[:, 2] != 0.0)][:1]
    chosen = level + climbing + multi
    assert len(chosen) == 4
    shifts, error = calibrate(chosen, TEMPLATE, MODEL, seed=1)
    assert error is None
    # the climbing UAVs start level: their tracks are shifted, by less than a couple of metres
    assert max(float(np.abs(s).max()) for s in shifts[1:]) > 1e-3
    assert max(float(np.abs(s).max()) for s in shifts) < 2.0
    for e, s in zip(chosen, shifts):
        log, err, _ = fly(encounter_scenario(e, TEMPLATE, MODEL, s), "none", 1)
        assert err is None
        k = int(round(e.t_cpa / MODEL.dt))
        np.testing.assert_allclose(log.states[k, :, :3], e.position_cpa, atol=1e-6)
        m = encounter_metrics(log)
        if e.kind == "pair" and abs(e.vertical_miss) < TEMPLATE.protection_height:
            assert m["min_separation_m"] == pytest.approx(e.horizontal_miss, abs=1e-2)
        assert m["arrived_fraction"] == 1.0


# ---- resolvability -----------------------------------------------------------------------------

def test_escape_search_on_clear_cases():
    h = 200.0
    # parallel tracks 1 m apart at one altitude: in LoS from t = 0, no escape exists
    parallel = hand_encounter([[0.0, 0.0, h], [0.0, 1.0, h]], [[16.0, 0.0, 0.0], [16.0, 0.0, 0.0]], 20.0, 0)
    # head-on, zero miss, 20 s out: seen at 80 m, 2.5 s before CPA; the fan separates them
    headon = hand_encounter([[0.0, 0.0, h], [0.0, 0.0, h]], [[16.0, 0.0, 0.0], [-16.0, 0.0, 0.0]], 20.0, 1)
    # 5 UAVs converging on one point at one time and altitude, at 72 deg: escape needs coordination
    ang = np.radians(np.arange(5) * 72.0)
    star = hand_encounter(np.tile([0.0, 0.0, h], (5, 1)),
                          np.stack((16 * np.cos(ang), 16 * np.sin(ang), np.zeros(5)), 1), 25.0, 2)
    zero = [np.zeros((e.count, 3)) for e in (parallel, headon, star)]
    found = escape_search([parallel, headon, star], zero, TEMPLATE, MODEL, seed=0)
    assert found[0] == ""
    assert found[1] == "vertical fan"
    assert found[2] != ""
    assert escape_search([parallel], zero[:1], TEMPLATE, MODEL, seed=0, from_start=True) == [""]


def _grazing_head_on(miss, index=0, t_cpa=20.05):
    """Level head-on pair at 16 m/s with horizontal miss ``miss``; the CPA at 20.05 s, mid-step."""
    h = 200.0
    return hand_encounter([[0.0, -0.5 * miss, h], [0.0, 0.5 * miss, h]], [[16.0, 0.0, 0.0], [-16.0, 0.0, 0.0]],
                          t_cpa, index)


def test_escape_search_judges_its_manoeuvres_in_continuous_time():
    # Flying straight on with a 2.8 m miss: the closing speed is 32 m/s, so the steps at 20.0 and
    # 20.1 s are 1.6 m before and after the CPA along track, sqrt(2.8^2 + 1.6^2) = 3.2249 m apart:
    # both outside r_pr = 3 m. A check at the steps would take "straight" for an escape; between
    # the steps the pair passes 2.8 m apart, in LoS for 2 sqrt(9 - 2.8^2) / 32 = 0.067 s.
    graze = _grazing_head_on(2.8)
    assert math.hypot(2.8, 1.6) > 3.0
    straight = [("straight", np.zeros((2, 2)))]
    zero = [np.zeros((2, 3))]
    assert enc_mod._witness([graze], zero, [straight], TEMPLATE, MODEL, from_start=False) == [""]
    assert enc_mod._witness([graze], zero, [straight], TEMPLATE, MODEL, from_start=True) == [""]
    # the control: a 3.1 m miss never enters the zone, and flying straight is an escape
    clear = _grazing_head_on(3.1, index=1)
    assert enc_mod._witness([clear], zero, [straight], TEMPLATE, MODEL, from_start=False) == ["straight"]


def test_none_and_a_method_are_judged_by_the_same_continuous_function():
    # The grazing head-on pass with its CPA between two steps. With a 1 m sensing range no method
    # hears the other UAV, so mvp flies the go-to-goal command exactly as none does: the same
    # track must give the same figures, from the stand-alone and from the chunked flight alike,
    # and they must be the continuous ones (2.8 m, LoS), not the steps' (3.22 m, no LoS).
    blind = replace(TEMPLATE, field_params=replace(TEMPLATE.field_params, sensing_range=1.0))
    encs = [_grazing_head_on(2.8, 0), _grazing_head_on(2.8, 1)]
    zero = [np.zeros((2, 3))] * 2  # level tracks at cruise speed: flown exactly straight, no calibration
    los_time = 2.0 * math.sqrt(9.0 - 2.8**2) / 32.0
    figures = {}
    for method in ("none", "mvp"):
        log, err, _ = fly(encounter_scenario(encs[0], blind, MODEL, zero[0]), method, 0)
        assert err is None and log.error is None
        rel = log.states[:, 1, :2] - log.states[:, 0, :2]
        assert np.hypot(rel[:, 0], rel[:, 1]).min() == pytest.approx(math.hypot(2.8, 1.6), abs=1e-6)
        m = encounter_metrics(log)
        assert m["los"] and m["los_pairs"] == 1
        assert m["min_separation_m"] == pytest.approx(2.8, abs=1e-6)
        assert m["los_time_s"] == pytest.approx(los_time, abs=1e-6)
        assert m["intrusion_severity_max"] == pytest.approx((3.0 - 2.8) / 3.0, abs=1e-6)
        ref = compute_metrics(log)  # the simulator's own monitor agrees
        for k in ("min_separation_m", "min_scaled_separation", "los_pairs", "los_time_s", "intrusion_severity_max"):
            assert m[k] == pytest.approx(ref[k], abs=1e-9), (method, k)
        figures[method] = m
        batch, how = fly_encounters(encs, zero, method, 0, blind, MODEL)
        assert how == "batch"
        for k in ("los", "los_pairs", "min_separation_m", "min_scaled_separation", "los_time_s"):
            assert batch[0][k] == pytest.approx(m[k], abs=1e-9), (method, k)
    for k in ("los", "los_pairs", "min_separation_m", "min_scaled_separation", "los_time_s", "intrusion_severity_max"):
        assert figures["mvp"][k] == pytest.approx(figures["none"][k], abs=1e-9), k


# ---- rejected draws ------------------------------------------------------------------------------

def test_start_rejection_by_hand():
    h = 200.0
    # parallel tracks 1 m apart: in LoS from t = 0
    assert enc_mod.start_rejection(np.array([[0.0, 0.0, h], [0.0, 1.0, h]]), np.array([[16.0, 0, 0]] * 2), 20.0,
                                   TEMPLATE, MODEL) == "start_in_zone_margin"
    # 5 m apart horizontally, 5 m vertically: outside the zone (3 m, 3 m) but within the 3 m margin
    assert enc_mod.start_rejection(np.array([[0.0, 0.0, h], [0.0, 5.0, h + 5.0]]),
                                   np.array([[16.0, 0, 0]] * 2), 20.0, TEMPLATE, MODEL) == "start_in_zone_margin"
    # 7 m apart: clear of the margin, but within the 80 m sensing range from t = 0
    assert enc_mod.start_rejection(np.array([[0.0, 0.0, h], [0.0, 7.0, h]]), np.array([[16.0, 0, 0]] * 2), 20.0,
                                   TEMPLATE, MODEL) == "start_within_sensing_range"
    head_on = np.array([[16.0, 0.0, 0.0], [-16.0, 0.0, 0.0]])
    cpa = np.array([[0.0, 0.0, h], [0.0, 0.0, h]])
    # head-on, 2 s to CPA: 64 m apart at t = 0, the time from first sensing to CPA is 80 / 32 = 2.5 s
    assert enc_mod.start_rejection(cpa, head_on, 2.0, TEMPLATE, MODEL) == "start_within_sensing_range"
    # 2.6 s to CPA: 83.2 m apart, first sensed at t = 0.1 s
    assert enc_mod.start_rejection(cpa, head_on, 2.6, TEMPLATE, MODEL) is None
    assert enc_mod.start_rejection(cpa, head_on, 20.0, TEMPLATE, MODEL) is None
    # a margin of 0: 5 m / 5 m is then accepted on that count (still within sensing range)
    assert enc_mod.start_rejection(np.array([[0.0, 0.0, h], [0.0, 5.0, h + 5.0]]), np.array([[16.0, 0, 0]] * 2),
                                   20.0, TEMPLATE, replace(MODEL, start_margin_factor=0.0)) == \
        "start_within_sensing_range"


def test_sampler_never_returns_a_rejected_draw_and_counts_the_rejections():
    r_pr, h_pr = TEMPLATE.protection_radius, TEMPLATE.protection_height
    reach = TEMPLATE.field_params.sensing_range
    context = enc_mod.context_digest(MODEL, TEMPLATE)
    encs = [sample_encounter(MODEL, TEMPLATE, 4, i, context) for i in range(1500)]
    for e in encs:
        start = e.position_cpa - e.velocity * e.t_cpa
        i, j = np.triu_indices(e.count, 1)
        d = start[j] - start[i]
        assert not np.any((np.hypot(d[:, 0], d[:, 1]) < 2 * r_pr) & (np.abs(d[:, 2]) < 2 * h_pr)), e.index
        assert np.all(np.linalg.norm(d, axis=1) > reach), e.index
        assert set(e.rejected) <= set(enc_mod.REJECTION_REASONS)
    rej = enc_mod.rejection_summary(encs, MODEL, TEMPLATE)
    assert rej["total"] == sum(sum(e.rejected.values()) for e in encs)
    assert rej["draws"] == len(encs) + rej["total"]
    assert rej["encounters_redrawn"] == sum(1 for e in encs if e.rejected)
    # near-parallel pairs and groups are drawn often enough that both reasons occur here
    assert rej["by_reason"]["start_in_zone_margin"] > 0 and rej["by_reason"]["start_within_sensing_range"] > 0
    assert rej["zone_margin_m"] == [3.0, 3.0] and rej["sensing_range_m"] == 80.0
    # a redraw keeps the kind, so the multi share holds: binomial(1500, 0.2), sd 15.5, bounds 4.5 sd
    assert abs(sum(e.kind == "multi" for e in encs) - 300) <= 70
    # deterministic: the same seed and index give the same encounter and the same rejections
    redrawn = [e for e in encs if e.rejected][:5]
    assert redrawn
    for e in redrawn:
        again = sample_encounter(MODEL, TEMPLATE, 4, e.index, context)
        np.testing.assert_array_equal(again.position_cpa, e.position_cpa)
        np.testing.assert_array_equal(again.velocity, e.velocity)
        assert again.rejected == e.rejected and again.digest == e.digest
    # a model that admits nothing is refused, not looped on
    with pytest.raises(EncounterError, match="no draw of 5"):
        sample_encounter(replace(MODEL, start_margin_factor=1e6, max_draws=5), TEMPLATE, 4, 0)


# ---- batching ------------------------------------------------------------------------------------

def test_chunked_flights_reproduce_stand_alone_runs_and_metrics():
    encs = [sample_encounter(SHORT, TEMPLATE, 3, i) for i in range(12)]
    chosen = [e for e in encs if e.kind == "pair"][:3] + [e for e in encs if e.kind == "multi"][:1]
    shifts, _ = calibrate(chosen, TEMPLATE, SHORT, seed=3)
    for method in ("mvp", "field"):
        batch, how = fly_encounters(chosen, shifts, method, 3, TEMPLATE, SHORT)
        assert how == "batch"
        for e, s, b in zip(chosen, shifts, batch):
            log, err, _ = fly(encounter_scenario(e, TEMPLATE, SHORT, s), method, 3)
            alone = encounter_metrics(log)
            for k in METHOD_KEYS:
                if k == "wall_time_s":
                    continue
                if isinstance(alone[k], float) and math.isnan(alone[k]):
                    assert math.isnan(b[k]), (method, e.index, k)
                else:
                    assert b[k] == pytest.approx(alone[k], abs=1e-7), (method, e.index, k)
            # the continuous-time separation figures (segment_approach over the encounter's pairs and
            # steps) agree with comparisons.metrics, i.e. with the simulator's monitor of the run
            ref = compute_metrics(log)
            for k in ("min_separation_m", "min_scaled_separation", "los_pairs", "los_time_s",
                      "intrusion_severity_max", "arrived_fraction", "envelope_violations"):
                assert alone[k] == pytest.approx(ref[k], abs=1e-12, nan_ok=True), (method, e.index, k)


# ---- statistics ----------------------------------------------------------------------------------

def test_wilson_interval_by_hand():
    # 5 of 50, z = 1.959964: p = 0.1, z^2 = 3.841459, den = 1 + z^2/50 = 1.076829,
    # centre = (0.1 + z^2/100) / den = 0.128539, half = z sqrt(0.0018 + z^2/10000) / den = 0.085063
    lo, hi = wilson_interval(5, 50)
    assert lo == pytest.approx(0.043476, abs=2e-6)
    assert hi == pytest.approx(0.213602, abs=2e-6)
    # 0 of 10: lower 0, upper z^2 / (n + z^2) = 3.841459 / 13.841459 = 0.277533
    lo, hi = wilson_interval(0, 10)
    assert lo == 0.0
    assert hi == pytest.approx(0.277533, abs=2e-6)
    assert all(math.isnan(x) for x in wilson_interval(0, 0))


def test_katz_interval_by_hand():
    # 10/100 vs 20/100: RR 0.5, se = sqrt(1/10 - 1/100 + 1/20 - 1/100) = sqrt(0.13) = 0.360555,
    # 0.5 exp(-+1.959964 * 0.360555) = 0.5 * (0.493282, 2.027240)
    rr, lo, hi = katz_interval(10, 100, 20, 100)
    assert rr == pytest.approx(0.5)
    assert lo == pytest.approx(0.246641, abs=2e-6)
    assert hi == pytest.approx(1.013620, abs=2e-6)
    # a zero count: Haldane-Anscombe for the interval (0.5/101) / (20.5/101) = 1/41 = 0.024390,
    # se = sqrt(2 - 1/101 + 1/20.5 - 1/101) = 1.424422; 0.024390 exp(-+1.959964 se) = (0.001495, 0.397820)
    rr, lo, hi = katz_interval(0, 100, 20, 100)
    assert rr == 0.0
    assert hi == pytest.approx(0.397820, rel=2e-5)
    assert lo == pytest.approx(0.0014954, rel=1e-4)
    assert all(math.isnan(x) for x in katz_interval(3, 100, 0, 100))


def _row(kind, resolvable, none, method, sep_none=1.0, sep_m=5.0):
    """A hand-made table row: ``none``/``method`` are True/False (LoS) or an error text."""
    row = {"kind": kind, "resolvable": resolvable, "resolvable_from_start": resolvable, "geometry_error": None}
    for m, v, sep in (("none", none, sep_none), ("mvp", method, sep_m)):
        err = v if isinstance(v, str) else None
        row |= {f"{m}.los": (math.nan if err else v), f"{m}.error": err, f"{m}.min_separation_m": sep,
                f"{m}.min_scaled_separation": sep / 3.0, f"{m}.arrived_fraction": 1.0,
                f"{m}.envelope_violations": 0, f"{m}.wall_time_s": 0.5}
    return row


def test_summary_of_a_hand_made_table():
    table = ([_row("pair", True, True, False, sep_none=float(k + 1)) for k in range(4)]      # none LoS, mvp not
             + [_row("pair", True, False, False, sep_none=9.0, sep_m=math.nan) for _ in range(4)]
             + [_row("multi", False, True, True, sep_none=0.5, sep_m=0.5)]                    # unresolvable
             + [_row("pair", True, True, "simulation: boom")])                                # an error row
    s = summarize(table, ["none", "mvp"])
    none, mvp = s["methods"]["none"], s["methods"]["mvp"]
    assert (none["n"], none["los"], none["errors"]) == (10, 6, 0)
    assert none["p_los"] == pytest.approx(0.6)
    assert (mvp["n"], mvp["los"], mvp["errors"]) == (9, 1, 1)
    # risk ratio on the 9 encounters both flew: none 5 LoS of 9, mvp 1 of 9 -> 0.2
    assert mvp["risk_ratio_n"] == 9 and mvp["risk_ratio_los_none"] == 5
    assert mvp["risk_ratio"] == pytest.approx(0.2)
    rr, lo, hi = katz_interval(1, 9, 5, 9)
    assert mvp["risk_ratio_ci95"] == pytest.approx([lo, hi])
    assert none["risk_ratio"] == 1.0
    # resolvable: 9 rows, one of them mvp's error; mvp has no LoS there, its one LoS is unresolvable
    assert s["unresolvable"] == 1
    assert (mvp["n_resolvable"], mvp["los_resolvable"], mvp["los_unresolvable"]) == (8, 0, 1)
    assert (none["n_resolvable"], none["los_resolvable"]) == (9, 5)
    assert none["p_los_multi"] == 1.0 and none["p_los_pair"] == pytest.approx(5 / 9)
    # closest approach (inverse-CDF quantiles): none's 10 values 0.5, 1, 2, 3, 4, 9 x4, 1 -> sorted
    # 0.5, 1, 1, 2, 3, 4, 9, 9, 9, 9: p1 = p5 = 0.5, p50 = 3 (the 5th value)
    assert none["closest_approach_m"]["p1"] == 0.5
    assert none["closest_approach_m"]["p50"] == 3.0
    # mvp: 4 never co-altitude (inf) among 9: 0.5, 5, 5, 5, 5, inf x4 -> p50 = 5 (5th of 9)
    assert mvp["closest_approach_m"]["p50"] == 5.0
    assert mvp["closest_approach_m"]["n_co_altitude"] == 5


# ---- the study -----------------------------------------------------------------------------------

def test_study_resumes_after_a_kill_without_losing_or_repeating_rows(tmp_path, monkeypatch):
    model = replace(SHORT, chunk_size=4)
    inserted = []

    class KilledStore(ResultStore):
        def insert(self, record, replace=False):
            if len(inserted) == 14:  # 10 geometry rows, then 4 runs: killed mid-way through a chunk
                raise KeyboardInterrupt
            new = super().insert(record, replace)
            inserted.append((record.key, new))
            return new

    monkeypatch.setattr(enc_mod, "ResultStore", KilledStore)
    with pytest.raises(KeyboardInterrupt):
        run_study(10, ["mvp"], 5, tmp_path, workers=1, progress=False, model=model)
    assert len(inserted) == 14 and all(new for _, new in inserted)

    resumed = []

    class CountingStore(ResultStore):
        def insert(self, record, replace=False):
            new = super().insert(record, replace)
            resumed.append((record.key, new))
            return new

    monkeypatch.setattr(enc_mod, "ResultStore", CountingStore)
    summary = run_study(10, ["mvp"], 5, tmp_path, workers=1, progress=False, model=model)
    # only the 16 missing rows ran again, each once; nothing stored twice or skipped
    assert len(resumed) == 16 and all(new for _, new in resumed)
    keys = [k for k, _ in inserted + resumed]
    assert len(set(keys)) == 30
    with ResultStore(tmp_path / enc_mod.STORE_NAME) as store:
        assert store.count() == 30
        methods = sorted({r.method for r in store.records()})
    assert methods == sorted([GEOMETRY, "none", "mvp"])
    _, rows = read_csv(tmp_path / enc_mod.CSV_NAME)
    assert [r["encounter"] for r in rows] == list(range(10))
    assert summary["methods"]["none"]["n"] == 10 and summary["methods"]["mvp"]["n"] == 10

    # the same as an uninterrupted study
    monkeypatch.setattr(enc_mod, "ResultStore", ResultStore)
    fresh = run_study(10, ["mvp"], 5, tmp_path / "fresh", workers=1, progress=False, model=model)
    _, fresh_rows = read_csv(tmp_path / "fresh" / enc_mod.CSV_NAME)
    for a, b in zip(rows, fresh_rows):
        for k in ("none.los", "mvp.los", "mvp.min_scaled_separation", "resolvable"):
            assert a[k] == pytest.approx(b[k], nan_ok=True)
    assert fresh["methods"]["mvp"]["los"] == summary["methods"]["mvp"]["los"]


def test_a_changed_fingerprint_recomputes_a_resumed_study_and_says_what_changed(tmp_path, monkeypatch, capsys):
    model = replace(SHORT, chunk_size=4)
    first = run_study(3, ["mvp"], 5, tmp_path, workers=1, progress=False, model=model)
    assert "reusing" not in capsys.readouterr().err
    real = runner_mod.fingerprint

    def edited(scenario, method):  # as if comparisons/methods/mvp.py had been edited since
        fp, parts = real(scenario, method)
        if method != "mvp":
            return fp, parts
        return "edited" + fp[6:], dict(parts, sources=dict(parts["sources"], **{"comparisons.methods.mvp": "x"}))

    monkeypatch.setattr(runner_mod, "fingerprint", edited)
    summary = run_study(3, ["mvp"], 5, tmp_path, workers=1, progress=False, model=model)
    err = capsys.readouterr().err
    assert "reusing 6 of 9 rows stored by the same code" in err  # geometry and none: the same code
    assert "3 stored rows were computed by other code (changed: comparisons.methods.mvp): recomputed" in err
    assert summary["fingerprints"]["mvp"] != first["fingerprints"]["mvp"]
    assert summary["fingerprints"]["none"] == first["fingerprints"]["none"]
    with ResultStore(tmp_path / enc_mod.STORE_NAME) as store:
        rows = store.records()
    assert len(rows) == 12  # the rows of the old code are kept in the store, not used
    assert {r.fingerprint for r in rows if r.method == "mvp"} == {first["fingerprints"]["mvp"],
                                                                  summary["fingerprints"]["mvp"]}
    run_study(3, ["mvp"], 5, tmp_path, workers=1, progress=False, model=model)
    assert "reusing 9 of 9 rows" in capsys.readouterr().err

    # rows stored without a fingerprint (by the study before fingerprints, or migrated from a
    # schema-1 store) are never reused
    old = tmp_path / "old"
    with ResultStore(old / enc_mod.STORE_NAME) as dst:
        for r in rows:
            if r.fingerprint == summary["fingerprints"][r.method]:
                dst.insert(replace(r, fingerprint=NO_FINGERPRINT))
    run_study(3, ["mvp"], 5, old, workers=1, progress=False, model=model)
    err = capsys.readouterr().err
    assert "reusing" not in err and "9 stored rows have no fingerprint" in err and "recomputed" in err
    with ResultStore(old / enc_mod.STORE_NAME) as store:
        assert store.count() == 18


def test_tiny_study_end_to_end_writes_every_file(tmp_path):
    out = tmp_path / "study"
    summary = run_encounters(20, ["mvp"], 7, out, workers=2, progress=False)
    for name in ("encounters.csv", "summary.json", "summary.md", "closest_approach.png", "encounters.sqlite"):
        assert (out / name).stat().st_size > 0, name
    assert (out / "closest_approach.png").read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    assert not list(out.glob(".*"))  # no temporary file left behind
    cols, rows = read_csv(out / "encounters.csv")
    assert len(rows) == 20 and [r["encounter"] for r in rows] == list(range(20))
    assert {"resolvable", "kind", "horizontal_miss_m", "none.los", "mvp.los", "mvp.min_separation_m",
            "mvp.min_scaled_separation", "mvp.arrived_fraction", "mvp.envelope_violations", "mvp.error"} <= set(cols)
    on_disk = json.loads((out / "summary.json").read_text())
    assert on_disk["methods"]["none"]["los"] == summary["methods"]["none"]["los"]
    n_none = sum(int(r["none.los"]) for r in rows)
    n_mvp = sum(int(r["mvp.los"]) for r in rows)
    assert summary["methods"]["none"]["los"] == n_none and summary["methods"]["mvp"]["los"] == n_mvp
    assert summary["methods"]["none"]["p_los"] == pytest.approx(n_none / 20)
    if n_none:
        assert summary["methods"]["mvp"]["risk_ratio"] == pytest.approx(n_mvp / n_none)
    assert summary["unresolvable"] == sum(1 for r in rows if not r["resolvable"])
    # none flies the sampled geometry: for level pairs LoS is exactly (hmd < r_pr and |vmd| < h_pr)
    for r in rows:
        if r["kind"] == "pair" and r["vertical_rate_max_abs"] == 0.0:
            assert bool(r["none.los"]) == (r["horizontal_miss_m"] < 3.0 and abs(r["vertical_miss_m"]) < 3.0)
    md = (out / "summary.md").read_text()
    assert "| none |" in md and "| mvp |" in md and "risk ratio" in md
    # the sampler's rejected draws, per reason, in the summary, the markdown and the table
    model = EncounterModel()
    context = enc_mod.context_digest(model, encounter_template(model.dt))
    encs = [sample_encounter(model, encounter_template(model.dt), 7, i, context) for i in range(20)]
    rej = on_disk["rejected_draws"]
    assert rej == enc_mod.rejection_summary(encs, model, encounter_template(model.dt))
    assert rej["total"] == sum(rej["by_reason"].values()) == sum(int(r["rejected_draws"]) for r in rows)
    assert "Rejected draws" in md and "not resolvable by any manoeuvre of the tested family" in md.lower()


def test_bad_arguments_are_refused_before_anything_is_written(tmp_path):
    with pytest.raises(EncounterError, match="multi_share"):
        EncounterModel(multi_share=1.5)
    with pytest.raises(EncounterError, match="destination_after_s"):
        EncounterModel(destination_after_s=40.0)
    with pytest.raises(EncounterError, match="n: must be a whole number >= 1"):
        run_encounters(0, ["mvp"], 0, tmp_path / "a")
    with pytest.raises(UnknownMethodError):
        run_encounters(5, ["no-such-method"], 0, tmp_path / "b")
    assert not (tmp_path / "a").exists() and not (tmp_path / "b").exists()
