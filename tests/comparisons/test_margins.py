"""The margin_* keys of comparisons.metrics: recomputed by hand from the trajectory arrays,
driven negative by a deliberately bad method or scenario, NaN where a limit does not apply."""

import dataclasses
import math

import numpy as np
import pytest

from comparisons import metrics as M
from fieldctl.obstacles import Cylinder
from fieldctl.scenario import scenario_from_dict
from fieldctl.simulator import RunLog, simulate
from fieldctl.vehicle import velocity_vectors

from _cases import EnvelopeAbuse

NAN = float("nan")
DT = 0.05


class Onward:
    """Commands each UAV's current velocity (straight ahead)."""

    name = "onward"

    def reset(self, scenario, rng):
        pass

    def command(self, view):
        return velocity_vectors(view.state)


def cruise_scenario(uavs, t_max=3.0, envelope=None, obstacles=()):
    doc = {"name": "margins", "destination": {"center": [5000.0, 0.0, 100.0]}, "uavs": uavs,
           "jitter": {"position_std": 0.0, "heading_std_deg": 0.0},
           "simulation": {"dt": DT, "t_max": t_max}}
    if envelope:
        doc["envelope"] = envelope
    sc = scenario_from_dict(doc)
    return dataclasses.replace(sc, obstacles=tuple(obstacles)) if obstacles else sc


@pytest.fixture(scope="module")
def abuse():
    uavs = [{"position": [0.0, 300.0 * k, {2: 396.0, 3: 8.0}.get(k, 100.0)], "heading_deg": 0.0,
             "speed": {0: 24.0, 4: 11.0}.get(k, 16.0)} for k in range(5)]
    uavs += [{"position": [-30.0, 1500.0, 100.0], "speed": 16.0, "heading_deg": 0.0},
             {"position": [30.0, 1500.0, 100.0], "speed": 16.0, "heading_deg": 180.0}]
    obstacles = (Cylinder(center=(40.0, 0.0), radius=5.0),
                 Cylinder(center=(0.0, 1540.0), radius=10.0, base=85.0, height=115.0, velocity=(0.0, -20.0),
                          label="manned-0"))
    sc = cruise_scenario(uavs, envelope={"roll_rate_max_deg": 60.0}, obstacles=obstacles)
    # the envelope abuse, UAV 4 decelerating too; UAVs 5 and 6 fly head-on at each other through a manned zone
    log = simulate(sc, Onward(), EnvelopeAbuse(decelerate=[4]))
    return log, M.compute_metrics(log)


@pytest.fixture(scope="module")
def calm():
    """Two UAVs 300 m apart flying straight and level: every margin comfortable."""
    uavs = [{"position": [0.0, 300.0 * k, 100.0], "speed": 16.0, "heading_deg": 0.0} for k in range(2)]
    sc = cruise_scenario(uavs, t_max=2.0, envelope={"roll_rate_max_deg": 60.0})
    log = simulate(sc, Onward())
    return log, M.compute_metrics(log)


def by_hand_state_margins(log):
    """(K, N) margins of the state limits from the trajectory arrays, NaN where not flying."""
    env = log.scenario.envelope
    s = log.states
    speed, h, vs = s[:, :, 3], s[:, :, 2], s[:, :, 3] * np.sin(s[:, :, 4])
    alive = log.alive() & log.active[None, :]
    raw = {"v_min": speed - env.v_min, "v_max": env.v_max - speed, "climb": env.climb_rate_max - vs,
           "descent": vs + env.descent_rate_max, "alt_floor": h - env.h_min, "alt_ceiling": env.h_max - h}
    return {k: np.where(alive, v, np.nan) for k, v in raw.items()}


def dense_min_separation(log, sub=400):
    """Brute force over all pairs on the logged track, linear between samples, ``sub`` points a step."""
    sc = log.scenario
    p = log.states[:, :, :3]
    s = np.linspace(0.0, 1.0, sub + 1)[:, None, None]
    best = np.inf
    i, j = np.triu_indices(p.shape[1], 1)
    for k in range(len(p) - 1):
        q = p[k][None] + s * (p[k + 1] - p[k])[None]  # (sub+1, N, 3)
        d = q[:, j] - q[:, i]
        close = np.abs(d[..., 2]) < sc.protection_height
        dxy = np.hypot(d[..., 0], d[..., 1])
        if close.any():
            best = min(best, float(dxy[close].min()))
    return best


# --------------------------------------------------------------------------------------------
# keys
def test_margin_keys_in_metric_keys_and_empty_metrics():
    keys = [k for k in M.METRIC_KEYS if k.startswith("margin_")]
    assert keys == [f"margin_{lim}_{p}" for lim in M.MARGIN_LIMITS for p in ("min", "min_norm", "time_near_s")]
    assert len(keys) == 13 * 3 and set(M.MARGIN_UNITS) == set(M.MARGIN_LIMITS)
    e = M.empty_metrics("boom")
    assert all(math.isnan(e[k]) for k in keys)


# --------------------------------------------------------------------------------------------
# independent recomputation
def test_state_margins_equal_a_recomputation_from_the_trajectory(abuse, calm):
    for log, m in (abuse, calm):
        env = log.scenario.envelope
        ranges = {"v_min": env.v_max - env.v_min, "v_max": env.v_max - env.v_min,
                  "climb": env.climb_rate_max + env.descent_rate_max,
                  "descent": env.climb_rate_max + env.descent_rate_max,
                  "alt_floor": env.h_max - env.h_min, "alt_ceiling": env.h_max - env.h_min}
        w = np.diff(log.t, prepend=log.t[0])
        for lim, arr in by_hand_state_margins(log).items():
            lo = np.nanmin(arr)
            assert m[f"margin_{lim}_min"] == pytest.approx(lo, abs=1e-12), lim
            assert m[f"margin_{lim}_min_norm"] == pytest.approx(lo / ranges[lim], abs=1e-12), lim
            near = float(np.sum((np.nan_to_num(arr, nan=np.inf) < 0.1 * ranges[lim]) * w[:, None]))
            assert m[f"margin_{lim}_time_near_s"] == pytest.approx(near, abs=1e-9), lim


def test_calm_run_values(calm):
    _, m = calm
    assert m["margin_v_min_min"] == pytest.approx(6.0) and m["margin_v_max_min"] == pytest.approx(9.0)
    assert m["margin_v_max_min_norm"] == pytest.approx(9.0 / 15.0)
    assert m["margin_alt_floor_min"] == pytest.approx(95.0) and m["margin_alt_ceiling_min"] == pytest.approx(300.0)
    assert m["margin_separation_min"] == pytest.approx(297.0) and m["margin_separation_min_norm"] == pytest.approx(99.0)
    for lim in M.MARGIN_LIMITS[:11]:
        assert m[f"margin_{lim}_min"] > 0 and m[f"margin_{lim}_time_near_s"] == 0.0, lim
    for lim in ("obstacle", "manned"):  # no obstacle, no manned aircraft: not applicable
        assert all(math.isnan(m[f"margin_{lim}_{p}"]) for p in M.MARGIN_PARTS)


def test_separation_margin_equals_a_dense_recomputation(abuse):
    log, m = abuse
    r_pr = log.scenario.protection_radius
    d = dense_min_separation(log)
    assert d < r_pr  # the head-on pair collided
    assert m["margin_separation_min"] == pytest.approx(d - r_pr, abs=1e-3)
    assert m["margin_separation_min_norm"] == pytest.approx(d / r_pr - 1.0, abs=1e-3)
    assert m["margin_separation_min"] == pytest.approx(m["min_separation_m"] - r_pr, abs=1e-12)


def hand_log(sc, t, pos, extra=None):
    t = np.asarray(t, float)
    k, n = len(t), sc.count
    states = np.zeros((k, n, 6))
    states[:, :, 3] = 15.0
    states[:, :, :3] = pos
    controls = np.full((k, n, 3), np.nan)
    controls[1:] = (0.0, 1.0, 1.0)
    nan3 = np.full((k, n, 3), np.nan)
    return RunLog(scenario=sc, seed=0, method="hand", t=t, states=states, controls=controls, rates_ref=nan3,
                  rates=nan3.copy(), arrival_time=np.full(n, np.nan), active=np.ones(n, bool), steps=k - 1,
                  wall_time_s=0.0, controller_time_s=np.zeros(k - 1), filter_time_s=np.zeros(0), extra=extra or {})


def test_separation_margin_and_time_near_on_a_hand_track():
    """Pair (0, 1) 3.2 m apart co-altitude for 2 s (near: < 3.3 m), pair (2, 3) passing through
    each other (0 m), pair (0, 4) 1 m apart but 10 m above (not vertically overlapping)."""
    uavs = [{"position": [0.0, 100.0 * k, 100.0], "speed": 15.0} for k in range(5)]
    sc = cruise_scenario(uavs)
    r_pr = sc.protection_radius
    assert r_pr == pytest.approx(3.0)
    pos = np.zeros((3, 5, 3))
    pos[:, :, 2] = 100.0
    pos[:, 1] = (3.2, 0.0, 100.0)
    pos[:, 2] = [(-10.0, 500.0, 100.0), (0.0, 500.0, 100.0), (10.0, 500.0, 100.0)]
    pos[:, 3] = [(10.0, 500.0, 100.0), (0.0, 500.0, 100.0), (-10.0, 500.0, 100.0)]
    pos[:, 4] = (0.0, 1.0, 110.0)
    m = M.margins(hand_log(sc, [0.0, 1.0, 2.0], pos))
    assert m["separation_min"] == pytest.approx(-r_pr) and m["separation_min_norm"] == pytest.approx(-1.0)
    # pair (0, 1): 2 s; pair (2, 3), closing and parting at 20 m/s: within 3.3 m for 3.3 / 20 s each way
    assert m["separation_time_near_s"] == pytest.approx(2.0 + 2 * 3.3 / 20.0, rel=1e-9)
    # the pair passing through each other removed: the margin is the 3.2 m pair's
    pos[:, 3, 1] = 700.0
    m = M.margins(hand_log(sc, [0.0, 1.0, 2.0], pos))
    assert m["separation_min"] == pytest.approx(0.2) and m["separation_time_near_s"] == pytest.approx(2.0)


def test_obstacle_and_manned_margins_equal_a_recomputation(abuse):
    log, m = abuse
    r_pr = log.scenario.protection_radius
    p = log.states[:, :, :3]
    # the static cylinder (r 5 m, 0 to 10 km): the signed distance is rho - r where the caps are far
    clear = np.hypot(p[..., 0] - 40.0, p[..., 1]) - 5.0
    assert np.all((p[..., 2] > 20.0) | (clear > 20.0))
    assert m["margin_obstacle_min"] == pytest.approx(clear.min(), abs=1e-9) and clear.min() < 0
    assert m["margin_obstacle_min_norm"] == pytest.approx(clear.min() / r_pr, abs=1e-9)
    w = np.diff(log.t, prepend=log.t[0])
    assert m["margin_obstacle_time_near_s"] == pytest.approx(float(np.sum((clear < 0.1 * r_pr) * w[:, None])))
    # the manned zone: (0, 1540 - 20 t), r 10 m, 85 to 115 m
    cy = 1540.0 - 20.0 * log.t[:, None]
    rho = np.hypot(p[..., 0], p[..., 1] - cy) - 10.0
    inside_v = (p[..., 2] > 85.0) & (p[..., 2] < 115.0)
    assert np.all(inside_v | (rho > 0))
    man = np.where(inside_v & (rho < 0), np.maximum(rho, np.maximum(85.0 - p[..., 2], p[..., 2] - 115.0)), np.inf)
    lo = min(float(man.min()), float(np.min(np.where(rho >= 0, np.inf, rho))))
    assert lo < 0 and m["margin_manned_min"] == pytest.approx(lo, abs=1e-9)
    assert m["margin_manned_min"] == pytest.approx(m["min_manned_clearance_m"], abs=1e-12)
    assert m["margin_manned_min_norm"] == pytest.approx(lo / r_pr, abs=1e-9)


def test_clamped_margins_are_the_tightest_demand_of_every_step(abuse, calm):
    """Saturated or not, ``margin_<bank|...>_min`` is minus the tally's signed worst demand; with
    ``log_every = 1`` and nothing saturated that is the flown value's margin."""
    for log, m in (abuse, calm):
        for lim, key in zip(("bank", "load_factor", "thrust", "roll_rate"), M.SATURATION_LIMITS):
            assert m[f"margin_{lim}_min"] == -log.extra["saturation"]["demand_worst"][key], lim
    for log, m in (abuse, calm):
        env = log.scenario.envelope
        tally = log.extra["saturation"]
        c = log.controls
        bank = np.where(np.isfinite(c[:, :, 0]), c[:, :, 0], 0.0)
        rate = np.abs(np.diff(bank, axis=0)) / np.diff(log.t)[:, None]
        flown = {"bank": env.bank_max - np.nanmax(np.abs(c[1:, :, 0])),
                 "load_factor": min(np.nanmin(c[1:, :, 1]) - env.n_min, env.n_max - np.nanmax(c[1:, :, 1])),
                 "thrust": min(np.nanmin(c[1:, :, 2]), env.thrust_max - np.nanmax(c[1:, :, 2])),
                 "roll_rate": env.roll_rate_max - rate.max()}
        for lim, key in zip(("bank", "load_factor", "thrust", "roll_rate"), M.SATURATION_LIMITS):
            if tally["count"][key]:
                assert m[f"margin_{lim}_min"] == -tally["demand_excess"][key] < 0, lim
                assert m[f"margin_{lim}_min"] == -m[f"envelope_{key}_demand_excess"]
            else:
                assert m[f"margin_{lim}_min"] == pytest.approx(flown[lim], abs=1e-12), lim
    # the calm run saturated nothing: its clamped margins are the flown ones, all positive
    assert all(m == 0 for m in calm[0].extra["saturation"]["count"].values())
    assert all(calm[1][f"margin_{lim}_min"] > 0 for lim in ("bank", "load_factor", "thrust", "roll_rate"))



# --------------------------------------------------------------------------------------------
# driven negative
def test_a_bad_method_drives_every_margin_negative(abuse):
    _, m = abuse
    for lim in M.MARGIN_LIMITS:
        assert m[f"margin_{lim}_min"] < 0, lim
        assert m[f"margin_{lim}_min_norm"] < 0, lim
        assert m[f"margin_{lim}_time_near_s"] > 0, lim
    # a negative state margin is the violation the envelope keys count
    assert m["margin_v_max_min"] == pytest.approx(-m["envelope_V_excess"])
    assert m["margin_climb_min"] == pytest.approx(-m["envelope_climb_rate_excess"])
    assert m["margin_descent_min"] == pytest.approx(-m["envelope_descent_rate_excess"])


def test_a_bad_scenario_drives_speed_and_altitude_margins_negative():
    """Cruise (16 m/s at 100 m) outside the envelope: v_max 14 m/s and h_max 90 m, then v_min 18
    m/s and h_min 110 m (set past the scenario's validation: a deliberately bad scenario)."""
    uavs = [{"position": [0.0, 300.0 * k, 100.0], "speed": 16.0, "heading_deg": 0.0} for k in range(2)]
    sc = cruise_scenario(uavs, t_max=0.5)
    high = dataclasses.replace(sc, envelope=dataclasses.replace(sc.envelope, v_max=14.0, h_max=90.0))
    m = M.compute_metrics(simulate(high, Onward()))
    assert m["margin_v_max_min"] <= -2.0 + 1e-9 and m["margin_alt_ceiling_min"] <= -10.0 + 1e-9
    assert m["margin_v_max_time_near_s"] == pytest.approx(2 * 0.5)
    low = dataclasses.replace(sc, envelope=dataclasses.replace(sc.envelope, v_min=18.0, h_min=110.0))
    m = M.compute_metrics(simulate(low, Onward()))
    assert m["margin_v_min_min"] <= -2.0 + 1e-9 and m["margin_alt_floor_min"] <= -10.0 + 1e-9
    assert m["margin_alt_floor_min_norm"] == pytest.approx(m["margin_alt_floor_min"] / (400.0 - 110.0))


# --------------------------------------------------------------------------------------------
# not applicable
def test_nan_where_a_limit_does_not_apply():
    uavs = [{"position": [0.0, 0.0, 100.0], "speed": 16.0, "heading_deg": 0.0}]
    sc = cruise_scenario(uavs, t_max=0.5)  # one UAV, no roll-rate limit, no obstacle
    m = M.compute_metrics(simulate(sc, Onward()))
    for lim in ("roll_rate", "separation", "obstacle", "manned"):
        assert all(math.isnan(m[f"margin_{lim}_{p}"]) for p in M.MARGIN_PARTS), lim
    assert m["margin_bank_min"] > 0 and m["margin_v_min_min"] > 0
    # a log without the simulator's tally: the demands were not measured
    log = hand_log(sc, [0.0, 1.0], np.array([[[0.0, 0.0, 100.0]], [[15.0, 0.0, 100.0]]]))
    mar = M.margins(log)
    for lim in ("bank", "load_factor", "thrust", "roll_rate"):
        assert math.isnan(mar[f"{lim}_min"]) and math.isnan(mar[f"{lim}_time_near_s"]), lim
    assert mar["v_min_min"] == pytest.approx(5.0)
    # the particle: speed to its speed_max and altitude only
    psc = dataclasses.replace(sc, vehicle="particle")
    mar = M.margins(hand_log(psc, [0.0, 1.0], np.array([[[0.0, 0.0, 100.0]], [[15.0, 0.0, 100.0]]])))
    assert mar["v_max_min"] == pytest.approx(psc.particle.speed_max - 15.0)
    assert mar["v_max_min_norm"] == pytest.approx((psc.particle.speed_max - 15.0) / psc.particle.speed_max)
    assert mar["alt_floor_min"] == pytest.approx(95.0)
    for lim in ("v_min", "climb", "descent", "bank", "load_factor", "thrust", "roll_rate"):
        assert math.isnan(mar[f"{lim}_min"]) and math.isnan(mar[f"{lim}_time_near_s"]), lim
