"""Every metric of comparisons.metrics on hand-made RunLogs with hand-computed values."""

import itertools
import json
import math

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from comparisons import metrics as M
from fieldctl.field import FieldParams
from fieldctl.obstacles import Cylinder
from fieldctl.scenario import Scenario, Separation, UAVSpec
from fieldctl.simulator import RunLog
from fieldctl.vehicle import Envelope

from _cases import EnvelopeAbuse

NAN = float("nan")


def scenario(n, r_pr=3.0, h_pr=3.0, obstacles=(), field=None, destinations=None, dest_radius=10.0,
             vehicle="fixed-wing"):
    dest = destinations if destinations is not None else [(1.0e4, 0.0, 100.0)] * n
    uavs = tuple(UAVSpec(position=(0.0, 0.0, 100.0), speed=15.0, destination=tuple(dest[i])) for i in range(n))
    return Scenario(name="hand", uavs=uavs, vehicle=vehicle, destination_radius=dest_radius, obstacles=tuple(obstacles),
                    separation=Separation(r_pr, h_pr), field_params=field or FieldParams(), envelope=Envelope())


def make_log(sc, t, pos=None, states=None, controls=None, rates_ref=None, rates=None, arrival=None, active=None,
             reports=None, ctrl_time=None, filt_time=None, extra=None, wall=1.0):
    t = np.asarray(t, float)
    k = len(t)
    n = sc.count
    if states is None:
        states = np.zeros((k, n, 6))
        states[:, :, 3] = 15.0
        states[:, :, :3] = np.asarray(pos, float)
    states = np.asarray(states, float)
    nan3 = np.full((k, n, 3), np.nan)
    if controls is None:
        controls = nan3.copy()
        controls[1:] = (0.0, 1.0, 1.0)
    return RunLog(scenario=sc, seed=0, method="hand", t=t, states=states, controls=np.asarray(controls, float),
                  rates_ref=nan3.copy() if rates_ref is None else np.asarray(rates_ref, float),
                  rates=nan3.copy() if rates is None else np.asarray(rates, float),
                  arrival_time=np.full(n, np.nan) if arrival is None else np.asarray(arrival, float),
                  active=np.ones(n, bool) if active is None else np.asarray(active, bool), steps=k - 1,
                  wall_time_s=wall, controller_time_s=np.zeros(k - 1) if ctrl_time is None else np.asarray(ctrl_time),
                  filter_time_s=np.zeros(0) if filt_time is None else np.asarray(filt_time),
                  filter_reports=reports or {}, error=None, extra=extra or {})


# --------------------------------------------------------------------------------------------
# separation, LoS, severity
def separation_log():
    """UAV0 still; UAV1 approaches to 2 m then 1 m then leaves; UAV2 right above UAV0 (dh 10 m);
    UAV3 and UAV4 2.4 m apart horizontally, 1 m vertically, all the time."""
    sc = scenario(5)
    t = [0.0, 1.0, 2.0, 3.0]
    pos = np.zeros((4, 5, 3))
    pos[:, :, 2] = 100.0
    pos[:, 1, 0] = [10.0, 2.0, 1.0, 5.0]
    pos[:, 2] = (0.5, 0.0, 110.0)
    pos[:, 3] = (0.0, 200.0, 100.0)
    pos[:, 4] = (2.4, 200.0, 101.0)
    return make_log(sc, t, pos)


def test_min_separation_ignores_pairs_apart_vertically():
    log = separation_log()
    # UAV2 is 0.5 m from UAV0 horizontally but 10 m above: not co-altitude (h_pr = 3 m).
    assert M.min_separation(log) == pytest.approx(1.0)


def test_min_scaled_separation_is_spheroidal_over_r_pr():
    log = separation_log()
    assert M.min_scaled_separation(log) == pytest.approx(1.0 / 3.0)
    # With h_pr = 1.5 m the vertical offset counts double: UAV3-UAV4 at sqrt(2.4^2 + 2^2) / 3.
    log2 = make_log(scenario(2, r_pr=3.0, h_pr=1.5), [0.0], [[(0.0, 0.0, 100.0), (2.4, 0.0, 101.0)]])
    assert M.min_scaled_separation(log2) == pytest.approx(math.hypot(2.4, 2.0) / 3.0)


def test_los_pairs_time_and_severity():
    log = separation_log()
    assert M.los_pairs(log) == 2
    # In continuous time (positions linear between the samples): UAV1 goes 10 -> 2 -> 1 -> 5 m from
    # UAV0, inside 3 m for the last 1/8 of the first second, all of the second, the first half of
    # the third: 1.625 s; UAV3-4 are in LoS throughout, 3 s.
    assert M.los_time(log) == pytest.approx(1.625 + 3.0)
    assert sorted(M.intrusion_severities(log)) == pytest.approx([0.2, 2.0 / 3.0])
    assert M.intrusion_severity_max(log) == pytest.approx(2.0 / 3.0)
    assert M.intrusion_severity_mean(log) == pytest.approx((0.2 + 2.0 / 3.0) / 2.0)


def test_no_los_gives_zero_severity_and_far_min_separation_is_exact():
    # 100 m apart: beyond the 2 r_pr start radius, found by the widening search.
    log = make_log(scenario(2), [0.0, 1.0], [[(0, 0, 100), (100, 0, 100)], [(0, 0, 100), (0, 120, 100)]])
    # in continuous time UAV1 moves along the chord (100, 0) -> (0, 120), whose distance from
    # UAV0 is 100 * 120 / hypot(100, 120) at its foot
    assert M.min_separation(log) == pytest.approx(12000.0 / math.hypot(100.0, 120.0))
    assert M.los_pairs(log) == 0 and M.los_time(log) == 0.0
    assert M.intrusion_severity_max(log) == 0.0 and M.intrusion_severity_mean(log) == 0.0


def test_min_separation_nan_when_never_co_altitude():
    log = make_log(scenario(2), [0.0, 1.0], [[(0, 0, 100), (1, 0, 110)]] * 2)
    assert math.isnan(M.min_separation(log))
    assert M.los_pairs(log) == 0


def test_inactive_uavs_take_no_part():
    log = make_log(scenario(3), [0.0, 1.0], [[(0, 0, 100), (1, 0, 100), (50, 0, 100)]] * 2,
                   active=[True, False, True])
    assert M.los_pairs(log) == 0
    assert M.min_separation(log) == pytest.approx(50.0)


def _brute(log, sub=400):
    """Every pair at ``sub`` points of every segment between samples (positions linear between)."""
    sc = log.scenario
    s = log.states
    best, best_scaled, los, los_t = np.inf, np.inf, set(), 0.0
    frac = (np.arange(sub) + 0.5) / sub
    for k in range(max(len(log.t) - 1, 1)):
        k1 = min(k + 1, len(log.t) - 1)
        dt = log.t[k1] - log.t[k]
        for i, j in itertools.combinations(range(s.shape[1]), 2):
            d0, d1 = s[k, j, :3] - s[k, i, :3], s[k1, j, :3] - s[k1, i, :3]
            d = d0[None, :] + frac[:, None] * (d1 - d0)[None, :]
            dxy, dh = np.hypot(d[:, 0], d[:, 1]), np.abs(d[:, 2])
            scaled = np.hypot(dxy, dh * sc.protection_radius / sc.protection_height)
            best_scaled = min(best_scaled, float(np.min(scaled)))
            co = dh < sc.protection_height
            if co.any():
                best = min(best, float(dxy[co].min()))
                inside = co & (dxy < sc.protection_radius)
                if inside.any():
                    los.add((i, j))
                    los_t += dt * inside.mean()
    return best, best_scaled / sc.protection_radius, len(los), los_t


@settings(max_examples=25, deadline=None)
@given(st.integers(2, 9), st.integers(1, 4), st.integers(0, 10_000), st.floats(1.0, 4.0))
def test_kd_tree_pair_scan_matches_all_pairs(n, k, seed, h_pr):
    """The k-d tree search in continuous time against every pair at 400 points of every segment."""
    rng = np.random.default_rng(seed)
    pos = rng.uniform([-15, -15, 95], [15, 15, 105], size=(k, n, 3))
    log = make_log(scenario(n, r_pr=3.0, h_pr=h_pr), np.arange(k) * 0.5, pos)
    best, best_scaled, n_los, los_t = _brute(log)
    scan = M.scan_pairs(log)
    # the exact minimum is at most the sampled one, and within the sampling's resolution of it
    resolution = 30.0 / 400
    if math.isfinite(best):
        assert best - resolution <= scan.min_separation_m <= best + 1e-9
    else:
        assert math.isnan(scan.min_separation_m)
    assert best_scaled - resolution <= scan.min_scaled_separation <= best_scaled + 1e-9
    assert M.los_pairs(log, scan) >= n_los
    assert M.los_time(log, scan) == pytest.approx(los_t, abs=0.5 * k * 2.0 / 400 * n * n + 1e-9)


# --------------------------------------------------------------------------------------------
# conflicts, IPR, DEP
def conflict_log():
    """Pair 0-1 head-on 100 m apart closing at 20 m/s: enters the 3 m zone after 4.85 s.
    Pair 2-3 head-on 300 m apart: after 14.85 s. Pair 4-5 parallel 5 m apart: never."""
    sc = scenario(6)
    st_ = np.zeros((1, 6, 6))
    st_[0, :, 2] = 100.0
    st_[0, :, 3] = 10.0
    st_[0, 0, :2], st_[0, 1, :2] = (0, 0), (100, 0)
    st_[0, 2, :2], st_[0, 3, :2] = (0, 1000), (300, 1000)
    st_[0, 4, :2], st_[0, 5, :2] = (0, 2000), (0, 2005)
    st_[0, [1, 3], 5] = math.pi
    return make_log(sc, [0.0], states=st_)


def test_conflicts_by_linear_projection_within_look_ahead():
    log = conflict_log()
    assert M.conflicts(log, lookahead_s=10.0) == 1
    assert M.conflicts(log, lookahead_s=20.0) == 2
    assert M.conflicts(log, lookahead_s=4.0) == 0


def test_los_pair_counts_as_conflict_between_detection_samples():
    # LoS only at t = 0.5 s, not a detection sample (every 1 s); the pair is diverging there.
    sc = scenario(2)
    st_ = np.zeros((3, 2, 6))
    st_[:, :, 2] = 100.0
    st_[:, :, 3] = 10.0
    st_[:, 1, 5] = math.pi
    st_[:, 0, 0] = [1000.0, 1.0, 1000.0]
    st_[:, 1, 0] = [-1000.0, -1.0, -1000.0]
    st_[:, 0, 1] = [0.0, 0.0, 500.0]
    log = make_log(sc, [0.0, 0.5, 1.0], states=st_)
    assert M.los_pairs(log) == 1
    assert M.conflicts(log) == 1


def test_ipr_and_dep_definitions():
    assert M.ipr(4, 1) == pytest.approx(0.75)
    assert math.isnan(M.ipr(0, 0))
    assert M.dep(3, 2) == pytest.approx(0.5)
    assert M.dep(2, 2) == 0.0
    assert math.isnan(M.dep(1, 0)) and math.isnan(M.dep(1, None))


def test_compute_metrics_dep_against_reference():
    log = conflict_log()
    m = M.compute_metrics(log, reference={"conflicts": 2})
    assert m["conflicts"] == 1 and m["los_pairs"] == 0
    assert m["ipr"] == 1.0
    assert m["dep"] == pytest.approx(-0.5)
    assert math.isnan(M.compute_metrics(log)["dep"])
    # A RunLog as the reference: the same run gives DEP 0.
    assert M.compute_metrics(log, reference=log)["dep"] == 0.0


# --------------------------------------------------------------------------------------------
# arrival, obstacles, paths
def test_arrival_fraction_and_time():
    sc = scenario(2)
    log = make_log(sc, [0.0, 1.0], [[(0, 0, 100), (9, 0, 100)]] * 2, arrival=[5.0, NAN])
    assert M.arrived_fraction(log) == 0.5
    assert math.isnan(M.time_to_destination(log))
    log.arrival_time = np.array([5.0, 7.0])
    assert M.arrived_fraction(log) == 1.0
    assert M.time_to_destination(log) == 7.0


def test_min_obstacle_clearance_static_moving_and_none():
    cyl = Cylinder(center=(0.0, 0.0), radius=6.0, height=100.0)
    sc = scenario(2, obstacles=[cyl])
    pos = [[(10, 0, 50), (0, 0, 150)], [(7, 0, 50), (0, 0, 140)]]
    # UAV0 4 m then 1 m from the side; UAV1 50 m then 40 m above the top.
    assert M.min_obstacle_clearance(make_log(sc, [0.0, 1.0], pos)) == pytest.approx(1.0)
    moving = Cylinder(center=(0.0, 0.0), radius=6.0, height=100.0, velocity=(1.0, 0.0))
    pos = [[(10, 0, 50)]] * 4
    # The centre reaches x = 3 at t = 3: clearance 10 - 3 - 6 = 1.
    assert M.min_obstacle_clearance(make_log(scenario(1, obstacles=[moving]), [0, 1, 2, 3], pos)) == pytest.approx(1.0)
    inside = make_log(sc, [0.0], [[(2, 0, 50), (50, 0, 50)]])
    assert M.min_obstacle_clearance(inside) == pytest.approx(-4.0)
    assert math.isnan(M.min_obstacle_clearance(make_log(scenario(1), [0.0], [[(0, 0, 50)]])))


def test_path_efficiency_and_extra_distance():
    dest = [(100.0, 0.0, 100.0), (0.0, 200.0, 100.0), (0.0, -500.0, 100.0)]
    sc = scenario(3, destinations=dest, dest_radius=10.0)
    pos = np.zeros((4, 3, 3))
    pos[:, :, 2] = 100.0
    # UAV0: (0,0) -> (30,40) -> (90,0) arrives at t = 2 (10 m from its destination), then loiters.
    pos[:, 0, :2] = [(0, 0), (30, 40), (90, 0), (95, 5)]
    # UAV1: straight up the y axis, arrives at t = 3 on the zone edge.
    pos[:, 1, :2] = [(0, 0), (0, 60), (0, 120), (0, 190)]
    # UAV2 never arrives: left out.
    pos[:, 2, :2] = [(0, 0), (0, -10), (0, -20), (0, -30)]
    log = make_log(sc, [0, 1, 2, 3], pos, arrival=[2.0, 3.0, NAN])
    flown = 50.0 + math.sqrt(60**2 + 40**2) + 190.0
    straight = 90.0 + 190.0
    assert M.path_efficiency(log) == pytest.approx(flown / straight)
    assert M.extra_distance_pct(log) == pytest.approx(100.0 * (flown / straight - 1.0))
    log.arrival_time = np.full(3, np.nan)
    assert math.isnan(M.path_efficiency(log)) and math.isnan(M.extra_distance_pct(log))


# --------------------------------------------------------------------------------------------
# work, control effort
def test_work_is_integral_of_thrust_times_speed():
    sc = scenario(2)
    states = np.zeros((3, 2, 6))
    states[:, :, 2] = 100.0
    states[:, 0, 3] = [10.0, 11.0, 12.0]
    states[:, 1, 3] = 10.0
    controls = np.full((3, 2, 3), np.nan)
    controls[1:, 0] = (0.0, 1.0, 2.0)
    controls[1:, 1] = (0.0, 1.0, 1.0)
    log = make_log(sc, [0.0, 1.0, 2.0], states=states, controls=controls)
    # UAV0: 2 N x 10.5 m/s x 1 s + 2 N x 11.5 m/s x 1 s = 44 J; UAV1: 1 N x 10 m/s x 2 s = 20 J.
    assert M.work(log) == pytest.approx(64.0)
    assert math.isnan(M.work(make_log(scenario(2, vehicle="particle"), [0.0, 1.0, 2.0], states=states,
                                      controls=controls)))


def test_filter_change_effort_integrates_squared_filter_change():
    sc = scenario(1)
    ref = np.full((3, 1, 3), np.nan)
    ref[1:] = (1.0, 0.0, 0.0)
    u = ref.copy()
    u[1, 0] = (1.1, 0.2, 0.0)
    u[2, 0] = (1.0, 0.0, 1.0)
    log = make_log(sc, [0.0, 0.5, 1.0], [[(0, 0, 100)]] * 3, rates_ref=ref, rates=u)
    # (0.1^2 + 0.2^2) x 0.5 s + 1 x 0.5 s
    assert M.filter_change_effort(log) == pytest.approx(0.05 * 0.5 + 0.5)
    assert M.filter_change_effort(make_log(sc, [0.0, 0.5, 1.0], [[(0, 0, 100)]] * 3, rates_ref=ref,
                                           rates=ref)) == 0.0
    # the flown controls' own effort: (1.1^2 + 0.2^2) x 0.5 s + (1 + 1) x 0.5 s
    assert M.control_effort(log) == pytest.approx((1.21 + 0.04) * 0.5 + 2.0 * 0.5)
    assert M.control_effort(make_log(sc, [0.0, 0.5, 1.0], [[(0, 0, 100)]] * 3, rates_ref=ref,
                                     rates=ref)) == pytest.approx(1.0)


# --------------------------------------------------------------------------------------------
# envelope
def test_envelope_violations_per_limit():
    sc = scenario(1)
    env = sc.envelope
    t = [0.0, 1.0, 2.0, 3.0, 4.0]
    states = np.zeros((5, 1, 6))
    states[:, 0, 2] = [100.0, 450.0, 2.0, 100.0, 100.0]
    states[:, 0, 3] = [15.0, 26.0, 8.0, 20.0, 20.0]
    states[:, 0, 4] = [0.0, 0.0, 0.0, math.asin(0.2), -math.asin(0.25)]
    controls = np.full((5, 1, 3), np.nan)
    controls[1:, 0] = [(env.bank_max + 0.1, 1.0, 1.0), (0.0, 2.5, 7.0), (0.0, 1.0, -0.5),
                       (0.0, 1.0, 1.0)]
    log = make_log(sc, t, states=states, controls=controls)
    ev = M.envelope_violations(log)
    assert (ev["V_count"], ev["V_time_s"], ev["V_excess"]) == (2, 2.0, pytest.approx(2.0))
    assert (ev["h_count"], ev["h_excess"]) == (2, pytest.approx(50.0))
    assert (ev["climb_rate_count"], ev["climb_rate_excess"]) == (1, pytest.approx(20 * 0.2 - 3.0))
    assert (ev["descent_rate_count"], ev["descent_rate_excess"]) == (1, pytest.approx(20 * 0.25 - 3.0))
    # the logged controls are the flown ones, clipped by the vehicle: no flown bank, load-factor or
    # thrust limit (the out-of-range controls of this hand-made log are not counted)
    assert not any(k.startswith(("phi_", "n_", "T_")) for k in ev)
    assert ev["total"] == 2 + 2 + 1 + 1
    m = M.compute_metrics(log)
    assert m["envelope_violations"] == ev["total"] and m["envelope_V_excess"] == pytest.approx(2.0)
    # without the simulator's tally the saturations were not measured
    assert all(math.isnan(m[f"envelope_{lim}_{part}"]) for lim in M.SATURATION_LIMITS
               for part in ("saturated_count", "saturated_time_s", "demand_excess"))
    assert math.isnan(m["envelope_saturations"]) and math.isnan(m["envelope_autopilot_saturations"])


def test_envelope_keys_are_the_flown_limits_and_the_saturations():
    env_keys = {k for k in M.METRIC_KEYS if k.startswith("envelope_")}
    flown = {f"envelope_{lim}_{p}" for lim in ("V", "climb_rate", "descent_rate", "h")
             for p in ("count", "time_s", "excess")}
    sat = {f"envelope_{lim}_{p}" for lim in ("phi", "n", "T", "roll_rate")
           for p in ("saturated_count", "saturated_time_s", "demand_excess")}
    assert env_keys == flown | sat | {"envelope_violations", "envelope_saturations", "envelope_autopilot_saturations"}


def test_envelope_saturations_read_the_simulator_tally():
    sc = scenario(1)
    tally = {"count": {"phi": 3, "n": 2, "T": 0, "roll_rate": 4},
             "time_s": {"phi": 0.15, "n": 0.1, "T": 0.0, "roll_rate": 0.2},
             "demand_excess": {"phi": 0.5, "n": 0.7, "T": 0.0, "roll_rate": 2.0}, "any_count": 5,
             "autopilot": {"any_count": 7, "count": {}, "demand_excess": {}}}
    log = make_log(sc, [0.0, 1.0], [[(0, 0, 100)]] * 2, extra={"saturation": tally})
    m = M.compute_metrics(log)
    assert (m["envelope_phi_saturated_count"], m["envelope_phi_saturated_time_s"],
            m["envelope_phi_demand_excess"]) == (3, 0.15, 0.5)
    assert (m["envelope_roll_rate_saturated_count"], m["envelope_roll_rate_demand_excess"]) == (4, 2.0)
    assert m["envelope_T_saturated_count"] == 0 and m["envelope_saturations"] == 5
    assert m["envelope_autopilot_saturations"] == 7
    assert m["envelope_violations"] == 0  # saturations are reported beside the flown violations, not in them


def test_envelope_rounding_is_not_a_violation_and_initial_row_has_no_control():
    sc = scenario(1)
    states = np.zeros((2, 1, 6))
    states[:, 0, 2] = 100.0
    states[:, 0, 3] = sc.envelope.v_max * (1 + 1e-9)
    log = make_log(sc, [0.0, 1.0], states=states)
    assert M.envelope_violations(log)["total"] == 0


def test_particle_has_only_speed_and_altitude_limits():
    sc = scenario(1, vehicle="particle")
    states = np.zeros((2, 1, 6))
    states[:, 0, 2] = 100.0
    states[:, 0, 3] = [sc.particle.speed_max + 1.0, 1.0]
    ev = M.envelope_violations(make_log(sc, [0.0, 1.0], states=states))
    assert ev["V_count"] == 1 and ev["V_excess"] == pytest.approx(1.0)
    assert ev["climb_rate_count"] == 0 and math.isnan(ev["climb_rate_excess"])
    sat = M.envelope_saturations(make_log(sc, [0.0, 1.0], states=states))
    assert sat["phi_saturated_count"] == 0 and math.isnan(sat["phi_demand_excess"]) and sat["total"] == 0


class _Onward:
    """Commands each UAV's current velocity; UAV 4 is commanded the opposite heading."""

    name = "onward"

    def reset(self, scenario, rng):
        pass

    def command(self, view):
        from fieldctl.vehicle import velocity_vectors

        v = velocity_vectors(view.state)
        v[4, :2] *= -1.0
        return v


def test_every_envelope_key_can_fail():
    """An aggressive filter and controller drive every envelope_* key of METRIC_KEYS above 0."""
    from fieldctl.scenario import scenario_from_dict
    from fieldctl.simulator import simulate

    uavs = [{"position": [0.0, 300.0 * k, 8.0 if k == 3 else 100.0], "speed": 24.0 if k == 0 else 16.0}
            for k in range(5)]
    sc = scenario_from_dict({"name": "abuse", "destination": {"center": [5000.0, 0.0, 100.0]}, "uavs": uavs,
                             "envelope": {"roll_rate_max_deg": 60.0},
                             "jitter": {"position_std": 0.0, "heading_std_deg": 0.0},
                             "simulation": {"dt": 0.05, "t_max": 3.0}})
    m = M.compute_metrics(simulate(sc, _Onward(), EnvelopeAbuse()))
    keys = [k for k in M.METRIC_KEYS if k.startswith("envelope_")]
    assert len(keys) == 27
    zero = [k for k in keys if not m[k] > 0]
    assert not zero, zero


# --------------------------------------------------------------------------------------------
# filter
def test_filter_figures():
    sc = scenario(2)
    rep = {"intervened": np.array([[1, 0], [1, 1], [0, 0]], bool),
           "infeasible": np.array([[0, 0], [0, 1], [0, 0]], bool),
           "fallback": np.array([[0, 0], [0, 0], [0, 1]], bool),
           "slack": np.array([[0.0, 0.0], [0.0, 0.3], [0.1, 0.0]]),
           "solve_time_s": np.array([[1e-5, 2e-5], [3e-5, 4e-5], [5e-5, 6e-5]])}
    log = make_log(sc, [0, 1, 2, 3], [[(0, 0, 100), (50, 0, 100)]] * 4, reports=rep)
    assert M.filter_count(log, "intervened") == 3
    assert M.filter_count(log, "infeasible") == 1
    assert M.filter_count(log, "fallback") == 1
    assert M.filter_slack_max(log) == pytest.approx(0.3)
    assert M.filter_solve_us(log, 50) == pytest.approx(35.0)
    assert M.filter_solve_us(log, 99) == pytest.approx(59.5)


def test_filter_judged_slack_and_row_counts():
    sc = scenario(2)
    rep = {"intervened": np.ones((3, 2), bool), "slack": np.zeros((3, 2)), "solve_time_s": np.full((3, 2), 1e-5),
           "infeasible": np.array([[0, 1], [0, 0], [0, 0]], bool),
           "inaccurate": np.array([[1, 0], [1, 0], [0, 0]], bool),
           "fallback": np.array([[0, 0], [0, 0], [0, 1]], bool),
           "barrier_relaxed": np.array([[0, 1], [0, 0], [0, 1]], bool),
           "rows_dropped": np.array([[3, 0], [2, 1], [0, 0]]),
           "one_way_rows": np.array([[1, 1], [0, 1], [0, 0]])}
    log = make_log(sc, [0, 1, 2, 3], [[(0, 0, 100), (50, 0, 100)]] * 4, reports=rep)
    m = M.compute_metrics(log)
    assert (m["filter_infeasible"], m["filter_inaccurate"], m["filter_barrier_relaxed"]) == (1, 2, 2)
    assert (m["filter_rows_dropped"], m["filter_one_way_rows"]) == (6, 3)
    assert M.filter_sum(log, "rows_dropped") == 6
    for key in ("filter_inaccurate", "filter_barrier_relaxed", "filter_rows_dropped", "filter_one_way_rows"):
        assert key in M.METRIC_KEYS
    # a UAV lost after step 1 takes part no more: its later entries are left out
    log.removal_time = np.array([np.nan, sc.simulation.dt])
    assert M.filter_sum(log, "rows_dropped") == 5 and M.filter_sum(log, "one_way_rows") == 2


def test_no_filter_gives_zero_counts_and_nan_solve_times():
    log = make_log(scenario(2), [0, 1], [[(0, 0, 100), (50, 0, 100)]] * 2,
                   reports={k: np.zeros((0, 2)) for k in ("intervened", "infeasible", "fallback", "slack",
                                                          "solve_time_s")})
    m = M.compute_metrics(log)
    assert (m["filter_interventions"], m["filter_infeasible"], m["filter_fallbacks"], m["filter_slack_max"]) == \
        (0, 0, 0, 0.0)
    assert math.isnan(m["filter_solve_us_p50"]) and math.isnan(m["filter_solve_us_p99"])


# --------------------------------------------------------------------------------------------
# swarm
def test_steady_phase_is_second_half_before_first_arrival():
    log = make_log(scenario(2), np.arange(21.0), [[(0, 0, 100), (50, 0, 100)]] * 21, arrival=[10.0, 12.0])
    assert list(M.steady_samples(log)) == [5, 6, 7, 8, 9, 10]
    log.arrival_time = np.full(2, np.nan)
    assert list(M.steady_samples(log)) == list(range(10, 21))
    assert len(M.steady_samples(log, max_samples=4)) == 4


def test_swarm_order_and_union():
    sc = scenario(4, field=FieldParams(sensing_range=60.0))
    st_ = np.zeros((2, 4, 6))
    st_[:, :, 2] = 100.0
    st_[:, :, 3] = 12.0
    st_[:, :, :2] = [(0, 0), (10, 0), (0, 10), (1000, 0)]
    st_[:, 2, 5] = math.pi / 2
    log = make_log(sc, [0.0, 1.0], states=st_)
    # UAV0 and UAV1: neighbours at cos 1 and cos 0 -> 0.5 each; UAV2: cos 0 twice -> 0; UAV3 alone.
    assert M.swarm_order(log) == pytest.approx(1.0 / 3.0)
    # Two components among four UAVs.
    assert M.swarm_union(log) == pytest.approx(2.0 / 3.0)
    st_[:, 3, :2] = (20, 0)
    assert M.swarm_union(make_log(sc, [0.0, 1.0], states=st_)) == 1.0


def test_equilibrium_distance_and_formation_shape_error():
    solid = FieldParams(preset="solid", equilibrium_distance=10.0)
    assert M.equilibrium_distance(scenario(1, field=solid)) == pytest.approx(10.0)
    skewed = FieldParams(preset="liquid", alpha=2.0, beta=5.0, a=1.0, b=8.0, equilibrium_distance=10.0)
    assert M.equilibrium_distance(scenario(1, field=skewed)) == pytest.approx(20.0)
    assert math.isnan(M.equilibrium_distance(scenario(1, field=FieldParams(preset="gas"))))

    sc = scenario(3, field=solid)
    log = make_log(sc, [0.0, 1.0], [[(0, 0, 100), (10, 0, 100), (22, 0, 100)]] * 2)
    # Nearest neighbours at 10, 10, 12: deviations 0, 0, 0.2.
    assert M.formation_shape_error(log) == pytest.approx(0.2 / 3.0)
    # Spheroidal: with h_pr = r_pr / 2 a 3 m vertical offset counts as 6 m.
    sc2 = scenario(2, r_pr=3.0, h_pr=1.5, field=solid)
    log2 = make_log(sc2, [0.0], [[(0, 0, 100), (8, 0, 103)]])
    assert M.formation_shape_error(log2) == pytest.approx(0.0)
    assert math.isnan(M.formation_shape_error(make_log(scenario(2, field=FieldParams(preset="gas")), [0.0],
                                                       [[(0, 0, 100), (8, 0, 100)]])))


# --------------------------------------------------------------------------------------------
# compute, planner, assembly
def test_compute_time_per_uav_step_and_planner_solve_times():
    sc = scenario(2)
    log = make_log(sc, [0, 1, 2, 3], [[(0, 0, 100), (50, 0, 100)]] * 4, ctrl_time=[1e-3, 2e-3, 3e-3],
                   filt_time=[1e-3, 1e-3, 1e-3], extra={"planner_solve_times_s": [0.5, 1.5]})
    # per UAV and step: 1, 1.5, 2 ms
    assert M.compute_us_per_uav_step(log, 50) == pytest.approx(1500.0)
    assert M.compute_us_per_uav_step(log, 99) == pytest.approx(1990.0)
    m = M.compute_metrics(log)
    assert (m["planner_solve_s"], m["planner_solve_max_s"], m["planner_solves"]) == (2.0, 1.5, 2)
    m = M.compute_metrics(make_log(sc, [0, 1], [[(0, 0, 100), (50, 0, 100)]] * 2))
    assert math.isnan(m["planner_solve_s"]) and m["planner_solves"] == 0


def test_compute_metrics_has_every_key_and_serializes_to_strict_json():
    log = separation_log()
    m = M.compute_metrics(log)
    assert tuple(m) == M.METRIC_KEYS
    assert m["steps"] == 3 and m["sim_time_s"] == 3.0 and m["error"] is None
    assert m["los_pairs"] == 2 and m["min_separation_m"] == pytest.approx(1.0)
    doc = M.to_jsonable(m)
    text = json.dumps(doc, allow_nan=False)
    assert json.loads(text)["min_obstacle_clearance_m"] is None  # no obstacle: NaN -> null
    back = M.from_jsonable(json.loads(text))
    assert math.isnan(back["min_obstacle_clearance_m"]) and back["error"] is None
    assert set(M.TIMING_KEYS) <= set(M.METRIC_KEYS)
    e = M.empty_metrics("boom", wall_time_s=2.0)
    assert tuple(e) == M.METRIC_KEYS and e["error"] == "boom" and e["wall_time_s"] == 2.0
    assert math.isnan(e["los_pairs"])


def test_lost_uav_counts_until_its_removal_only():
    sc = scenario(2)
    states = np.zeros((4, 2, 6))
    states[:, :, 2] = 100.0
    states[:, :, 3] = 15.0
    states[:, 1, 0] = [50.0, 2.0, 2.0, 1.0]  # lost at t = 2: its later rows (1 m from UAV0) do not count
    states[2:, 1, 3] = 30.0  # and break the speed limit, which no longer counts
    log = make_log(sc, [0.0, 1.0, 2.0, 3.0], states=states, active=[True, False], arrival=[3.0, NAN])
    log.removal_time = np.array([np.nan, 2.0])
    assert M.flying(log).tolist() == [[True, True], [True, True], [True, False], [True, False]]
    assert M.min_separation(log) == pytest.approx(2.0)
    # inside 3 m for the last 1/48 of the first second (50 -> 2 m), then the whole second one
    assert M.los_pairs(log) == 1 and M.los_time(log) == pytest.approx(1.0 + 1.0 / 48.0)
    assert M.envelope_violations(log)["V_count"] == 0
    assert M.arrived_fraction(log) == 1.0 and M.time_to_destination(log) == 3.0
    log.controller_time_s = np.array([2e-3, 2e-3, 2e-3])  # steps at t = 0, 0.05, 0.1 s: both fly
    assert M.compute_us_per_uav_step(log, 50) == pytest.approx(1000.0)


def test_conflict_episodes_count_re_entries():
    # Pair 0-1 head-on 100 m apart (conflict), then turned apart (none), then head-on again.
    sc = scenario(2)
    st_ = np.zeros((3, 2, 6))
    st_[:, :, 2] = 100.0
    st_[:, :, 3] = 10.0
    st_[:, 1, 0] = 100.0
    st_[:, 1, 5] = [math.pi, 0.0, math.pi]
    st_[1, 0, 5] = math.pi
    log = make_log(sc, [0.0, 1.0, 2.0], states=st_)
    cs = M.scan_conflicts(log)
    assert len(cs.keys) == 1 and cs.episodes == 2
    m = M.compute_metrics(log, reference={"conflicts": 1, "conflict_episodes": 1})
    assert (m["conflicts"], m["conflict_episodes"], m["dep"], m["dep_episodes"]) == (1, 2, 0.0, 1.0)


def test_planner_summary_figures_and_defaults():
    sc = scenario(2)
    pos = [[(0, 0, 100), (50, 0, 100)]] * 2
    m = M.compute_metrics(make_log(sc, [0, 1], pos))
    assert {k: m[k] for k in M.PLANNER_SUMMARY_DEFAULTS if k not in ("planner_gap_max", "planner_slack_max",
                                                                      "planner_plan_min_separation_m")} == \
        {"planner_failures": 0, "planner_fallbacks": 0, "planner_plans_with_los": 0, "planner_error_last": None}
    assert math.isnan(m["planner_gap_max"]) and math.isnan(m["planner_plan_min_separation_m"])
    summary = {"planner_failures": 1, "planner_fallbacks": 1, "planner_gap_max": 0.05, "planner_slack_max": 0.0,
               "planner_plan_min_separation_m": 3.4, "planner_plans_with_los": 0,
               "planner_error_last": "time limit without an incumbent", "planner_plans": 7}
    m = M.compute_metrics(make_log(sc, [0, 1], pos, extra={"planner_summary": summary}))
    assert m["planner_failures"] == 1 and m["planner_gap_max"] == 0.05
    assert m["planner_plan_min_separation_m"] == 3.4
    assert m["planner_error_last"] == "time limit without an incumbent"
    assert "planner_plans" not in m


def test_min_manned_clearance_counts_only_the_manned_zones():
    import dataclasses

    from comparisons.metrics import min_manned_clearance, min_obstacle_clearance
    from fieldctl.obstacles import Cylinder
    from fieldctl.scenario import load_scenario
    from fieldctl.simulator import RunLog

    sc = load_scenario("paper-exp1")
    building = Cylinder(center=(0.0, 10.0), radius=2.0, height=100.0)
    manned = Cylinder(center=(0.0, -100.0), radius=30.0, base=35.0, height=65.0, velocity=(0.0, 10.0), label="manned-0")
    sc = dataclasses.replace(sc, obstacles=(building, manned))
    states = np.zeros((2, 1, 6))
    states[:, 0, 2] = 50.0  # a UAV parked at the origin, 50 m up
    nan3 = np.full((2, 1, 3), np.nan)
    log = RunLog(scenario=sc, seed=0, method="x", t=np.array([0.0, 5.0]), states=states, controls=nan3,
                 rates_ref=nan3, rates=nan3, arrival_time=np.array([np.nan]), active=np.ones(1, bool), steps=1,
                 wall_time_s=0.0, controller_time_s=np.zeros(1), filter_time_s=np.zeros(0))
    # the manned zone's centre moves from y = -100 to -50: at t = 5 s the UAV is 50 - 30 = 20 m clear
    assert min_manned_clearance(log) == pytest.approx(20.0)
    assert min_obstacle_clearance(log) == pytest.approx(8.0)  # the building: 10 - 2
