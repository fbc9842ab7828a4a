"""The ``tcas`` baseline: TCAS II tests by hand, threshold scaling, sense selection, closed loop."""

import numpy as np
import pytest

from comparisons.methods import build_method, get_method
from comparisons.methods.tcas import (SENSITIVITY_LEVELS, TCASController, horizontal_ra, scaled_thresholds,
                                      tau_mod, vertical_ra)
from fieldctl.neighbours import NeighbourGraph
from fieldctl.scenario import ScenarioError, load_scenario, scenario_from_dict
from fieldctl.simulator import SwarmView

from _cases import fly, separation
from _cases import two_uav_encounter as encounter


# ---- the TCAS II tests by hand ---------------------------------------------------------------

def test_tau_mod_by_hand():
    # range 1000 m closing at 50 m/s, DMOD 200 m: tau_mod = (200^2 - 1000^2) / (1000 * -50) = 19.2 s
    # (the plain tau range / closure would be 20 s; DMOD shortens it)
    s = np.array([[1000.0, 0.0], [0.0, -600.0], [300.0, 400.0]])
    v = np.array([[-50.0, 0.0], [0.0, 30.0], [0.0, 0.0]])
    tm = tau_mod(200.0, s, v)
    assert tm[0] == pytest.approx(19.2)
    # (40000 - 360000) / (-600 * 30) = 17.777...
    assert tm[1] == pytest.approx(320000.0 / 18000.0)
    assert tm[2] == 0.0  # no closure: DAIDALUS returns 0


def test_horizontal_ra_by_hand():
    s = np.array([[1000.0, 0.0]])
    v = np.array([[-50.0, 0.0]])
    assert horizontal_ra(200.0, 20.0, s, v)[0]  # 19.2 <= 20
    assert not horizontal_ra(200.0, 19.0, s, v)[0]  # 19.2 > 19
    # diverging: only inside DMOD
    assert horizontal_ra(200.0, 20.0, np.array([[150.0, 0.0]]), np.array([[10.0, 0.0]]))[0]
    assert not horizontal_ra(200.0, 20.0, np.array([[250.0, 0.0]]), np.array([[10.0, 0.0]]))[0]


def test_vertical_ra_by_hand():
    # 100 m apart, closing at 10 m/s: co-altitude in 10 s
    assert vertical_ra(np.array([100.0]), np.array([-10.0]), 50.0, 15.0)[0]
    assert not vertical_ra(np.array([100.0]), np.array([-10.0]), 50.0, 9.0)[0]
    assert not vertical_ra(np.array([100.0]), np.array([10.0]), 50.0, 15.0)[0]  # diverging
    assert vertical_ra(np.array([-40.0]), np.array([0.0]), 50.0, 15.0)[0]  # within ZTHR
    assert not vertical_ra(np.array([60.0]), np.array([0.0]), 50.0, 15.0)[0]  # level, outside ZTHR


def test_thresholds_scaled_to_the_protection_zone():
    # SL5: DMOD 0.55 NM = 1018.6 m against the 500 ft NMAC, times r_pr = 3 m: 20.0512 m;
    # ZTHR 600 ft against 100 ft, times h_pr = 3 m: 18 m; HMD 3342 ft / 500 ft * 3 m = 20.052 m;
    # TAU 25 s * (3 m / 100 ft) * (1500 ft/min / 3 m/s) = 25 * 0.25 = 6.25 s.
    th = scaled_thresholds(5, 3.0, 3.0, 3.0)
    assert th.dmod == pytest.approx(0.55 * 1852.0 * 3.0 / 152.4)
    assert th.dmod == pytest.approx(20.0512, abs=1e-4)
    assert th.zthr == pytest.approx(18.0)
    assert th.hmd == pytest.approx(20.052)
    assert th.tau == pytest.approx(6.25)
    # a slower RA rate needs a longer warning; a larger zone larger distances
    assert scaled_thresholds(5, 3.0, 3.0, 1.5).tau == pytest.approx(12.5)
    assert scaled_thresholds(3, 6.0, 3.0, 3.0).dmod == pytest.approx(0.2 * 1852.0 * 6.0 / 152.4)
    assert sorted(SENSITIVITY_LEVELS) == [3, 4, 5, 6, 7]
    with pytest.raises(ValueError, match="level"):
        scaled_thresholds(2, 3.0, 3.0, 3.0)


def test_build_uses_the_scaled_thresholds_and_overrides():
    ctrl, filt = build_method("tcas", encounter("headon"))
    assert filt is None and isinstance(ctrl, TCASController)
    assert ctrl.thresholds.tau == pytest.approx(6.25) and ctrl.thresholds.zthr == pytest.approx(18.0)
    assert ctrl.climb_rate == 3.0 and ctrl.descent_rate == 3.0
    ctrl, _ = build_method("tcas", encounter("headon", methods={"tcas": {"dmod": 30.0, "ra_rate": 10.0,
                                                                         "sensitivity_level": 7}}))
    assert ctrl.thresholds.dmod == 30.0
    assert ctrl.climb_rate == 3.0  # capped by the envelope
    assert ctrl.thresholds.zthr == pytest.approx(700.0 * 0.3048 * 3.0 / 30.48)


@pytest.mark.parametrize("table, message", [
    ({"sensitivity": 5}, r"methods\.tcas\.sensitivity: unknown key"),
    ({"sensitivity_level": 2}, r"methods\.tcas\.sensitivity_level: must be one of 3, 4, 5, 6, 7"),
    ({"tau": 0.0}, r"methods\.tcas\.tau: must be > 0"),
    ({"hmd_filter": "yes"}, r"methods\.tcas\.hmd_filter: must be true or false"),
    ({"floor_margin": -1.0}, r"methods\.tcas\.floor_margin: must be >= 0"),
])
def test_options_are_validated(table, message):
    with pytest.raises(ScenarioError, match=message):
        build_method("tcas", encounter("headon", methods={"tcas": table}))


# ---- sense selection ------------------------------------------------------------------------

def view_of(scenario, state, t=0.0):
    dest, rad = scenario.destinations()
    n = len(state)
    return SwarmView(t=t, dt=scenario.simulation.dt, state=state,
                     neighbours=NeighbourGraph.from_states(state, scenario.field_params.sensing_range),
                     obstacles=(), destinations=dest, destination_radius=rad, arrived=np.zeros(n, bool),
                     active=np.ones(n, bool), scenario=scenario)


def headon_state(h0, h1, gap=60.0):
    return np.array([[-gap / 2, 0.0, h0, 16.0, 0.0, 0.0], [gap / 2, 0.0, h1, 16.0, 0.0, np.pi]])


def test_higher_uav_climbs_and_lower_descends():
    sc = encounter("headon", jitter=False)
    ctrl, _ = build_method("tcas", sc)
    cmd = ctrl.command(view_of(sc, headon_state(101.0, 100.0)))
    np.testing.assert_array_equal(ctrl.sense, [1, -1])
    assert cmd[0, 2] == pytest.approx(3.0) and cmd[1, 2] == pytest.approx(-3.0)
    # the horizontal command is the goal command, untouched
    np.testing.assert_allclose(cmd[:, 1], 0.0, atol=1e-12)


def test_coaltitude_tie_is_broken_by_index():
    sc = encounter("headon", jitter=False)
    ctrl, _ = build_method("tcas", sc)
    ctrl.command(view_of(sc, headon_state(100.0, 100.0)))
    np.testing.assert_array_equal(ctrl.sense, [1, -1])


def test_descent_near_the_floor_is_inhibited():
    # A at 10 m, 10 m below B: geometry says A descends, but 3 m/s for the 1.875 s to CPA would
    # take it to 4.4 m, below floor 5 m + margin 3 m; so A climbs and B, coordinated, descends
    # (B's descent ends at 14.4 m, clear of the floor): a crossing RA
    sc = encounter("headon", jitter=False, altitude=15.0)
    ctrl, _ = build_method("tcas", sc)
    ctrl.command(view_of(sc, headon_state(10.0, 20.0)))
    np.testing.assert_array_equal(ctrl.sense, [1, -1])
    # the same pair well above the floor: the lower one descends
    ctrl.reset(sc, None)
    ctrl.command(view_of(sc, headon_state(50.0, 60.0)))
    np.testing.assert_array_equal(ctrl.sense, [-1, 1])


def test_no_advisory_when_far_or_vertically_clear():
    sc = encounter("headon", jitter=False)
    ctrl, _ = build_method("tcas", sc)
    # 79 m apart closing at 32 m/s: tau_mod = (20.05^2 - 79^2) / (-79 * 32) = 2.31 s <= 6.25: RA
    ctrl.command(view_of(sc, headon_state(100.0, 100.0, gap=79.0)))
    assert np.all(ctrl.sense != 0)
    ctrl.reset(sc, None)
    # same geometry 30 m apart vertically and level: outside ZTHR = 18 m, no RA
    ctrl.command(view_of(sc, headon_state(100.0, 130.0, gap=79.0)))
    assert np.all(ctrl.sense == 0)


def test_held_ra_keeps_its_sense_and_a_new_threat_coordinates():
    sc = scenario_from_dict(dict(
        name="three", destination_radius=15.0, simulation=dict(dt=0.05, t_max=10.0),
        field=dict(preset="gas", sensing_range=80.0),
        uavs=[dict(position=[-30.0, 0.0, 100.0], speed=16.0, heading_deg=0.0, destination=[300.0, 0.0, 100.0]),
              dict(position=[30.0, 0.0, 100.5], speed=16.0, heading_deg=180.0, destination=[-300.0, 0.0, 100.0]),
              dict(position=[0.0, 300.0, 100.0], speed=16.0, heading_deg=-90.0, destination=[0.0, -300.0, 100.0])]))
    ctrl, _ = build_method("tcas", sc)
    state = np.array([[-30.0, 0.0, 100.0, 16.0, 0.0, 0.0], [30.0, 0.0, 100.5, 16.0, 0.0, np.pi],
                      [0.0, 300.0, 100.0, 16.0, 0.0, -np.pi / 2]])
    ctrl.command(view_of(sc, state))
    np.testing.assert_array_equal(ctrl.sense, [-1, 1, 0])  # B is higher: B climbs, A descends
    # UAV 2 arrives 30 m from A, closing fast: its threat is A, which broadcasts "descend"
    state[2, :3] = [-10.0, 30.0, 100.0]
    ctrl.command(view_of(sc, state, t=0.05))
    assert ctrl.threat[2] == 0 and ctrl.sense[2] == 1


# ---- closed loop ------------------------------------------------------------------------

@pytest.mark.parametrize("kind", ["headon", "crossing"])
def test_two_uav_encounters_are_resolved_vertically(kind):
    sc = encounter(kind)
    base, _ = fly("none", sc)
    assert separation(base)[1] == 1, "the encounter must be a real conflict without resolution"
    log, ctrl = fly("tcas", sc)
    sep, los, arrived = separation(log)
    pos = log.states[:, :, :3]
    dxy = np.linalg.norm(pos[:, 0, :2] - pos[:, 1, :2], axis=1)
    k = int(np.argmin(dxy))
    dz = abs(pos[k, 0, 2] - pos[k, 1, 2])
    print(f"\n{kind}: tcas horizontal miss {dxy[k]:.2f} m, vertical miss {dz:.2f} m, LoS pairs {los}, "
          f"arrived {arrived:.2f}, {ctrl.stats}")
    assert log.error is None
    assert los == 0 and arrived == 1.0
    # the horizontal path is untouched, so the pair passes close horizontally but vertically clear
    assert dxy[k] < sc.protection_radius
    assert dz >= sc.protection_height
    assert ctrl.stats["new_ras"] == 2 and ctrl.stats["reversals"] == 0
    # both flew their RA within the envelope's vertical rates
    hdot = log.states[:, :, 3] * np.sin(log.states[:, :, 4])
    assert hdot.max() <= sc.envelope.climb_rate_max + 1e-6
    assert hdot.min() >= -sc.envelope.descent_rate_max - 1e-6


def test_circle8_pairwise_resolution():
    sc = load_scenario("circle-8")
    base, _ = fly("none", sc)
    _, los0, _ = separation(base)
    log, ctrl = fly("tcas", sc)
    sep, los, arrived = separation(log)
    print(f"\ncircle-8: none LoS pairs {los0}; tcas min sep {sep:.2f} m, LoS pairs {los}, arrived {arrived:.2f}, "
          f"{ctrl.stats}")
    assert los < los0
    assert arrived == 1.0
    assert ctrl.stats["new_ras"] >= sc.count  # every UAV got an RA in the super-conflict


def test_registered():
    spec = get_method("tcas")
    assert not spec.centralized and spec.name == "tcas"
