"""Saturated commands and roll dynamics: the vehicle's tally, the rate-limited bank, the simulator's count."""

import dataclasses
import math

import numpy as np
import pytest

from fieldctl.autopilot import autopilot_for
from fieldctl.scenario import UAVLoss, scenario_from_dict
from fieldctl.simulator import FilterStepReport, simulate
from fieldctl.vehicle import (G0, ENVELOPE_TOLERANCE, Envelope, FixedWing, SaturationTally, roll_limit,
                              velocity_vectors)

DT = 0.05


def scenario(uavs, t_max=1.0, log_every=1, roll_rate_max_deg=None):
    env = {} if roll_rate_max_deg is None else {"roll_rate_max_deg": roll_rate_max_deg}
    return scenario_from_dict({
        "name": "saturation", "destination": {"center": [5000.0, 0.0, 100.0]},
        "uavs": [dict(u, heading_deg=u.get("heading_deg", 0.0)) for u in uavs],
        "envelope": env, "jitter": {"position_std": 0.0, "heading_std_deg": 0.0},
        "simulation": {"dt": DT, "t_max": t_max, "log_every": log_every}})


class Straight:
    """Commands every UAV's current velocity (the autopilot then has nothing to correct); with
    ``reverse``, those UAVs are commanded the opposite heading (the autopilot's bank saturates)."""

    name = "straight"

    def __init__(self, reverse=()):
        self.reverse = list(reverse)

    def reset(self, scenario, rng):
        pass

    def command(self, view):
        v = velocity_vectors(view.state)
        v[self.reverse, :2] *= -1.0
        return v


class Demand:
    """A filter that replaces some UAVs' virtual controls over some steps: ``rules`` maps a UAV to
    ``(column, value, first_step, last_step)`` entries (u = (V', chi', gamma'))."""

    def __init__(self, rules):
        self.rules = rules
        self.step = 0

    def reset(self, scenario, vehicle):
        self.step = 0

    def filter(self, view, u_ref):
        u = u_ref.copy()
        for i, entries in self.rules.items():
            for col, value, first, last in entries:
                if first <= self.step <= last:
                    u[i, col] = value(self.step) if callable(value) else value
        self.step += 1
        n = len(u)
        z = np.zeros(n)
        return u, FilterStepReport(intervened=z.astype(bool), infeasible=z.astype(bool), fallback=z.astype(bool),
                                   slack=z, solve_time_s=z + 1e-6)


def recount(log, worst=False):
    """Saturations counted again from a log of every step (log_every = 1), with the inverse of eq. 1
    written out here: ``n cos(phi) = V gamma'/g + cos(gamma)``, ``n sin(phi) = V cos(gamma) chi'/g``,
    ``T = m (V' + g sin(gamma)) + D(V, n)``; roll rate from the logged (flown) bank."""
    env, veh = log.scenario.envelope, FixedWing(log.scenario.airframe, log.scenario.envelope)
    s, u = log.states[:-1], log.rates[1:]
    v, gam = s[:, :, 3], s[:, :, 4]
    a = v * u[:, :, 2] / G0 + np.cos(gam)
    b = v * np.cos(gam) * u[:, :, 1] / G0
    n = np.hypot(a, b)
    phi = np.arctan2(b, np.maximum(a, 1e-6))
    thrust = log.scenario.airframe.mass * (u[:, :, 0] + G0 * np.sin(gam)) + veh.drag(v, n)
    tol = ENVELOPE_TOLERANCE
    if worst:
        return {"phi": float((np.abs(phi) - env.bank_max).max())}
    out = {"phi": int((np.abs(phi) - env.bank_max > tol).sum()),
           "n": int((np.maximum(env.n_min - n, n - env.n_max) > tol * env.n_max).sum()),
           "T": int((np.maximum(-thrust, thrust - env.thrust_max) > tol * env.thrust_max).sum())}
    if env.roll_rate_max is not None:
        cmd = np.clip(phi, -env.bank_max, env.bank_max)
        flown_before = np.vstack([np.zeros((1, log.count)), log.controls[1:-1, :, 0]])
        excess = np.abs(cmd - flown_before) / DT - env.roll_rate_max
        out["roll_rate"] = int((excess > tol * max(1.0, env.roll_rate_max)).sum())
    return out


# --------------------------------------------------------------------------------------------
# the vehicle: rate-limited bank and the tally
def test_roll_limit_hand_computed():
    step = math.radians(60.0) * 0.1  # 60 deg/s over 0.1 s: 6 deg per step
    assert roll_limit(0.0, math.radians(20.0), step) == pytest.approx(math.radians(6.0))
    assert roll_limit(math.radians(18.0), math.radians(20.0), step) == math.radians(20.0)  # within reach: exact
    assert roll_limit(math.radians(10.0), math.radians(-20.0), step) == pytest.approx(math.radians(4.0))
    assert math.isnan(roll_limit(0.0, math.nan, step))


def level_turn_rates(speed, bank_deg):
    """Virtual controls (V', chi', gamma') of a level coordinated turn at ``bank_deg``."""
    return np.array([[0.0, G0 * math.tan(math.radians(bank_deg)) / speed, 0.0]])


def test_rate_limited_bank_hand_computed():
    # 60 deg/s, dt = 0.1 s: 6 deg per step. Command +20 deg four times, then -20 deg seven times.
    veh = FixedWing(envelope=Envelope(roll_rate_max_deg=60.0))
    tally = SaturationTally(veh, 1, 0.1)
    state = veh.initial_state(np.zeros((1, 3)) + [0.0, 0.0, 100.0], [15.0], [0.0])
    plus = level_turn_rates(15.0, 20.0)
    minus = plus * [1.0, -1.0, 1.0]
    flown = [math.degrees(tally.fly(state, plus)[0, 0]) for _ in range(4)]
    assert flown == pytest.approx([6.0, 12.0, 18.0, 20.0])
    flown = [math.degrees(tally.fly(state, minus)[0, 0]) for _ in range(7)]
    assert flown == pytest.approx([14.0, 8.0, 2.0, -4.0, -10.0, -16.0, -20.0])
    tot = tally.totals()
    # saturated: 20, 14, 8 deg asked of 6 (3 steps); then 40, 34, 28, 22, 16, 10 (6 steps); not 2 or 4
    assert tot["count"]["roll_rate"] == 9 and tot["time_s"]["roll_rate"] == pytest.approx(0.9)
    assert tot["demand_excess"]["roll_rate"] == pytest.approx(math.radians(40.0 / 0.1 - 60.0))
    assert tot["count"]["phi"] == tot["count"]["n"] == tot["count"]["T"] == 0  # a 20 deg level turn fits
    assert tot["any_count"] == 9 and tot["uav_steps"] == 11
    # n and T act as commanded: only the bank lags
    np.testing.assert_array_equal(tally.fly(state, plus)[:, 1:], veh.controls_for_rates(state, plus)[:, 1:])


def test_tally_without_roll_limit_flies_exactly_the_inverse():
    veh = FixedWing()
    rng = np.random.default_rng(3)
    st = np.zeros((300, 6))
    st[:, 3], st[:, 4], st[:, 5] = rng.uniform(8.0, 30.0, 300), rng.uniform(-0.3, 0.3, 300), rng.uniform(-3, 3, 300)
    u = rng.normal(0.0, 3.0, (300, 3))
    tally = SaturationTally(veh, 300, DT)
    np.testing.assert_array_equal(tally.fly(st, u), veh.controls_for_rates(st, u))
    tot = tally.totals()
    assert tot["count"]["roll_rate"] == 0 and math.isnan(tot["demand_excess"]["roll_rate"])
    # inside the admissible box nothing saturates; far outside, everything does
    lo, hi = veh.rate_bounds(st)
    tally = SaturationTally(veh, 300, DT)
    tally.fly(st, lo + (hi - lo) * rng.uniform(0.0, 1.0, (300, 3)))
    assert tally.totals()["any_count"] == 0
    tally.fly(st, np.tile([30.0, 5.0, 3.0], (300, 1)))
    assert tally.totals()["count"] == {"phi": 300, "n": 300, "T": 300, "roll_rate": 0}


def test_autopilot_reports_its_saturated_demand_without_changing_its_rates():
    veh = FixedWing()
    pilot = autopilot_for(veh)
    st = veh.initial_state(np.array([[0.0, 0.0, 100.0]] * 2), [16.0, 16.0], [0.0, 0.0])
    v_des = np.array([[16.0, 0.0, 0.0], [-16.0, 0.1, 0.0]])  # straight on; reverse the heading
    excess = np.empty((2, 3))
    np.testing.assert_array_equal(pilot.rates(st, v_des, excess), pilot.rates(st, v_des))
    assert (excess[0] <= 0.0).all()  # nothing to correct
    assert excess[1, 0] > 0.0  # the LQR asks for more than 30 deg of bank; the flown bank is clipped
    assert abs(pilot.controls(st, v_des)[1, 0]) == pytest.approx(veh.envelope.bank_max)


# --------------------------------------------------------------------------------------------
# the simulator's count
def hand_run(log_every=1, t_max=1.0, roll=None):
    """UAV 0 asks for a 90 deg/s turn over steps 0-9, UAV 1 for V' = 20 m/s^2 over steps 5-9, UAV 2
    flies as the autopilot says."""
    uavs = [{"position": [0.0, 200.0 * k, 100.0], "speed": 16.0} for k in range(3)]
    sc = scenario(uavs, t_max=t_max, log_every=log_every, roll_rate_max_deg=roll)
    filt = Demand({0: [(1, math.radians(90.0), 0, 9)], 1: [(0, 20.0, 5, 9)]})
    return simulate(sc, Straight(), filt)


def test_saturation_counts_equal_a_hand_count():
    log = hand_run()
    tot = log.extra["saturation"]
    # UAV 0: b = V chi'/g = 16 x 1.571 / 9.807 = 2.56, a ~ 1: bank 69 deg > 30, n = 2.75 > 2, on each
    # of its 10 steps; UAV 1: T = m V' + D ~ 21 N > 6 N on 5 steps. The autopilot's u is always flyable.
    assert tot["count"] == {"phi": 10, "n": 10, "T": 5, "roll_rate": 0}
    assert tot["per_uav_count"]["phi"] == [10, 0, 0] and tot["per_uav_count"]["T"] == [0, 5, 0]
    assert tot["any_count"] == 15 and tot["uav_steps"] == 3 * 20
    assert tot["time_s"]["phi"] == pytest.approx(10 * DT)
    assert recount(log) == {k: tot["count"][k] for k in ("phi", "n", "T")}
    # the worst demanded bank is at least the first step's, atan2(b, a) with a = cos(0) = 1, and is
    # the recount's worst
    first = math.atan2(16.0 * math.radians(90.0) / G0, 1.0) - math.radians(30.0)
    assert tot["demand_excess"]["phi"] >= first - 0.02
    assert tot["demand_excess"]["phi"] == pytest.approx(recount(log, worst=True)["phi"], rel=1e-9)
    # flown: clipped (the log holds the flown controls)
    assert np.abs(log.controls[1:, :, 0]).max() <= log.scenario.envelope.bank_max


def test_roll_rate_saturations_equal_a_recount_and_the_bank_is_rate_limited():
    log = hand_run(roll=60.0, t_max=2.0)
    tot = log.extra["saturation"]
    assert tot["count"]["roll_rate"] > 0
    assert recount(log) == {k: tot["count"][k] for k in ("phi", "n", "T", "roll_rate")}
    step = math.radians(60.0) * DT
    bank = np.vstack([np.zeros((1, 3)), log.controls[1:, :, 0]])
    assert np.abs(np.diff(bank, axis=0)).max() <= step * (1 + 1e-12)
    # UAV 0 rolls from wings level to the 30 deg limit at 3 deg per step: saturated while more
    # than 3 deg away, i.e. on its first 9 steps
    assert np.degrees(log.controls[1:11, 0, 0]) == pytest.approx(3.0 * np.arange(1, 11))
    assert tot["per_uav_count"]["roll_rate"][0] >= 9


def test_log_every_does_not_change_the_saturation_counts():
    for roll in (None, 60.0):
        every = hand_run(log_every=1, t_max=2.0, roll=roll)
        tenth = hand_run(log_every=10, t_max=2.0, roll=roll)
        assert len(tenth.t) < len(every.t) / 5
        assert _nan_free(every.extra["saturation"]) == _nan_free(tenth.extra["saturation"])
        assert every.extra["saturation"]["any_count"] > 0


def _nan_free(doc):
    """``doc`` with NaN as None, so that == compares it."""
    if isinstance(doc, dict):
        return {k: _nan_free(v) for k, v in doc.items()}
    return None if isinstance(doc, float) and math.isnan(doc) else doc


def test_roll_rate_unset_or_never_binding_flies_the_unlimited_vehicle():
    free = hand_run(t_max=2.0)
    fast = hand_run(t_max=2.0, roll=1.0e7)  # the limit never binds: every bank is reached in one step
    np.testing.assert_array_equal(free.states, fast.states)
    np.testing.assert_array_equal(free.controls, fast.controls)
    # unset: what flew is exactly the inverse of the virtual controls (FixedWing.controls_for_rates)
    veh = FixedWing(free.scenario.airframe, free.scenario.envelope)
    k, n = free.controls[1:].shape[:2]
    ref = veh.controls_for_rates(free.states[:-1].reshape(-1, 6), free.rates[1:].reshape(-1, 3)).reshape(k, n, 3)
    np.testing.assert_array_equal(ref, free.controls[1:])


def test_lost_uav_is_not_counted():
    uavs = [{"position": [0.0, 200.0 * k, 100.0], "speed": 16.0} for k in range(2)]
    sc = scenario(uavs, t_max=1.0)
    sc = dataclasses.replace(sc, faults=dataclasses.replace(sc.faults, losses=(UAVLoss(uav=0, time=0.25),)))
    log = simulate(sc, Straight(), Demand({0: [(1, math.radians(90.0), 0, 19)]}))
    assert log.extra["saturation"]["per_uav_count"]["phi"] == [5, 0]  # steps 0-4, before the loss at 0.25 s
    assert log.extra["saturation"]["uav_steps"] == 5 + 20
