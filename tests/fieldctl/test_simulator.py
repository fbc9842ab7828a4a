"""The simulator: the logged trajectory obeys eq. 1, arrivals stop the run, the hooks are honoured."""

import dataclasses

import numpy as np
import pytest

from fieldctl.field import FieldController
from fieldctl.output import read_trajectory_csv, write_trajectory_csv
from fieldctl.scenario import load_scenario, scenario_from_dict
from fieldctl.simulator import FilterStepReport, SimulationError, Simulator, simulate
from fieldctl.vehicle import G0
from _spy import Spy


def short(name="paper-exp1", t_max=20.0):
    sc = load_scenario(name)
    return dataclasses.replace(sc, simulation=dataclasses.replace(sc.simulation, t_max=t_max))


def field_for(sc):
    return FieldController(sc.field_params, sc.protection_radius, sc.protection_height,
                           (sc.envelope.v_min, sc.envelope.v_max))


def test_logged_trajectory_obeys_eq1(tmp_path):
    sc = short(t_max=30.0)
    log = simulate(sc, field_for(sc))
    path = write_trajectory_csv(log, tmp_path / "trajectory.csv")
    col = read_trajectory_csv(path)
    n = sc.count
    k = len(col["t"]) // n
    r = {c: col[c].reshape(k, n) for c in col}
    dt = np.diff(r["t"][:, 0])[:, None]
    # position increments against the midpoint of V cos(gamma) cos(chi) etc. (trapezoidal rule)
    def mid(a):
        return 0.5 * (a[1:] + a[:-1])

    vx = r["V"] * np.cos(r["gamma"]) * np.cos(r["chi"])
    vy = r["V"] * np.cos(r["gamma"]) * np.sin(r["chi"])
    vh = r["V"] * np.sin(r["gamma"])
    for pos, vel in (("x", vx), ("y", vy), ("h", vh)):
        err = np.abs(np.diff(r[pos], axis=0) - mid(vel) * dt)
        assert err.max() < 2e-3 * dt.max() * 25, (pos, err.max())
    # turn rate: chi' = g n sin(phi) / (V cos(gamma)) with the controls held over the step
    chi_rate = np.angle(np.exp(1j * np.diff(r["chi"], axis=0))) / dt
    pred = G0 * r["n"][1:] * np.sin(r["phi"][1:]) / (mid(r["V"]) * np.cos(mid(r["gamma"])))
    assert np.abs(chi_rate - pred).max() < 2e-3
    assert np.isnan(r["phi"][0]).all()  # no control has acted at t = 0


def test_stops_when_all_arrived():
    sc = load_scenario("paper-exp1")
    log = simulate(sc, field_for(sc))
    assert np.isfinite(log.arrival_time).all()
    assert log.t[-1] == pytest.approx(np.nanmax(log.arrival_time))
    assert log.t[-1] < sc.simulation.t_max


def test_time_limit():
    sc = short(t_max=5.0)
    log = simulate(sc, field_for(sc))
    assert log.t[-1] == pytest.approx(5.0)
    assert log.steps == round(5.0 / sc.simulation.dt)


def test_log_decimation():
    sc = short(t_max=5.0)
    sc = dataclasses.replace(sc, simulation=dataclasses.replace(sc.simulation, log_every=10))
    log = simulate(sc, field_for(sc))
    np.testing.assert_allclose(log.t, np.arange(0, 5.0 + 1e-9, 10 * sc.simulation.dt))


class RecordingFilter:
    """A filter that slows every UAV down: proves the hook's output is what flies."""

    def __init__(self):
        self.calls = 0

    def reset(self, scenario, vehicle):
        self.vehicle = vehicle

    def filter(self, view, u_ref):
        self.calls += 1
        u = u_ref.copy()
        u[:, 0] = -0.5
        n = len(u)
        z = np.zeros(n)
        return u, FilterStepReport(intervened=np.ones(n, bool), infeasible=z.astype(bool), fallback=z.astype(bool),
                                   slack=z, solve_time_s=z + 1e-6)


def test_filter_hook_output_is_flown():
    sc = short(t_max=4.0)
    filt = RecordingFilter()
    log = simulate(sc, field_for(sc), filt)
    steps = round(4.0 / sc.simulation.dt)
    assert filt.calls == log.steps == steps
    assert log.filter_reports["intervened"].shape == (steps, sc.count)
    np.testing.assert_allclose(log.rates[1:, :, 0], -0.5)
    assert (log.states[-1, :, 3] < log.states[0, :, 3]).all()


class NaNController:
    name = "nan"

    def reset(self, scenario, rng):
        pass

    def command(self, view):
        v = np.tile([10.0, 0.0, 0.0], (len(view.state), 1))
        if view.t >= 1.0:
            v[3] = np.nan
        return v


def test_non_finite_state_stops_the_run_with_an_error():
    sc = short(t_max=5.0)
    log = simulate(sc, NaNController())
    first_bad = 1.0 + sc.simulation.dt  # the NaN command of t = 1.0 acts over the next step
    assert log.error is not None and "UAV 3" in log.error and f"t = {first_bad:.2f}" in log.error
    assert np.isfinite(log.states).all()


def test_filter_refused_for_the_particle():
    doc = {"name": "p", "vehicle": "particle", "destination": {"center": [100, 0, 50]},
           "uavs": [{"position": [0, 0, 50], "speed": 0.0}]}
    sc = scenario_from_dict(doc)
    with pytest.raises(SimulationError, match="needs the fixed-wing vehicle"):
        Simulator(sc, field_for(sc), RecordingFilter())


def with_faults(**faults):
    sc = short(t_max=3.0)
    return dataclasses.replace(sc, faults=dataclasses.replace(sc.faults, **faults))


def test_uav_loss_removes_it_from_the_flight_and_the_links():
    from fieldctl.scenario import UAVLoss

    sc = with_faults(losses=(UAVLoss(uav=2, time=1.0),))
    spy = Spy()
    log = simulate(sc, spy)
    assert log.removal_time[2] == pytest.approx(1.0) and np.isnan(log.removal_time[[0, 1, 3]]).all()
    late = [v for v in spy.views if v.t >= 1.0]
    assert all(2 not in v.neighbours.src and 2 not in v.neighbours.dst and not v.active[2] for v in late)
    alive = log.alive()
    assert alive[log.t < 1.0 - 1e-9, 2].all() and not alive[log.t >= 1.0, 2].any()
    frozen = log.states[log.t >= 1.0, 2]
    np.testing.assert_array_equal(frozen, frozen[0:1].repeat(len(frozen), axis=0))


def test_dropped_messages_thin_the_links():
    full = Spy()
    simulate(with_faults(), full)
    dropped = Spy()
    simulate(with_faults(drop_probability=0.3), dropped)
    n_full = sum(len(v.neighbours.src) for v in full.views)
    # 70 % of the messages get through fresh; the others are carried from the last report
    fresh = sum(np.count_nonzero(v.neighbours.age == 0.0) for v in dropped.views)
    assert fresh / n_full == pytest.approx(0.7, abs=0.05)
    assert sum(len(v.neighbours.src) for v in dropped.views) / n_full > 0.98
    # with no staleness allowed a dropped neighbour is absent for the step
    thin = Spy()
    simulate(with_faults(drop_probability=0.3, stale_after_s=0.0), thin)
    assert sum(len(v.neighbours.src) for v in thin.views) / n_full == pytest.approx(0.7, abs=0.05)
    none = Spy()
    simulate(with_faults(drop_probability=1.0), none)
    assert sum(len(v.neighbours.src) for v in none.views) == 0


def test_latency_delays_what_neighbours_hear():
    sc = with_faults(latency_s=0.5)
    spy = Spy()
    log = simulate(sc, spy)
    lag = round(0.5 / sc.simulation.dt)
    k = 12
    # at step k each link hears the state of step k - lag, 0.5 s old; own states are current
    g = spy.views[k].neighbours
    assert len(g.src) > 0
    np.testing.assert_allclose(g.heard, log.states[k - lag][g.dst])
    np.testing.assert_allclose(g.age, 0.5)
    np.testing.assert_allclose(spy.views[k].state, log.states[k])
    assert spy.views[k].global_state is None  # a decentralized controller gets no global picture


def test_sensor_noise_perturbs_the_estimates_only():
    sc = with_faults(position_noise_std=0.5)
    spy = Spy()
    log = simulate(sc, spy)
    err = np.concatenate([v.state[:, :3] - log.states[k, :, :3] for k, v in enumerate(spy.views)])
    assert err.std() == pytest.approx(0.5, rel=0.1)
    assert abs(err.mean()) < 0.05


@pytest.mark.parametrize("name, t_max", [("circle-4", 5.0), ("paper-exp1", None)])
def test_progress_hook_sees_non_decreasing_time_ending_at_the_final_time(name, t_max):
    # circle-4 flies to its time limit; paper-exp1 stops early, when every UAV has arrived
    sc = short(name, t_max) if t_max is not None else load_scenario(name)
    calls = []
    log = simulate(sc, field_for(sc), progress=lambda t, limit: calls.append((t, limit)))
    ts = np.array([t for t, _ in calls])
    assert calls[0][0] == 0.0 and {limit for _, limit in calls} == {sc.simulation.t_max}
    assert np.all(np.diff(ts) >= 0) and len(calls) == log.steps + 1  # before the loop, then once a step
    assert ts[-1] == pytest.approx(log.t[-1])
    assert (ts[-1] < sc.simulation.t_max) == (t_max is None)


def test_a_flight_driven_step_by_step_is_the_simulator_run():
    # the public stepping core the simulator flies (and the RL environments drive): by hand, with
    # the same controller, seed and faults (drops, latency, noise, a loss), it gives the run's states
    from fieldctl.scenario import UAVLoss
    from fieldctl.simulator import Flight

    sc = with_faults(drop_probability=0.3, latency_s=0.2, position_noise_std=0.3, losses=(UAVLoss(uav=1, time=1.0),))
    log = simulate(sc, field_for(sc), seed=3)
    flight = Flight(sc)
    controller = field_for(sc)
    flight.reset(3, controller)
    states = [flight.state]
    while flight.step_index < flight.n_steps:
        flight.apply_losses()
        view = flight.observe()
        assert flight.step(controller.command(view)) is None
        states.append(flight.state)
    assert flight.step_index == log.steps
    np.testing.assert_array_equal(np.stack(states)[::sc.simulation.log_every], log.states)
    np.testing.assert_array_equal(flight.removal_time, log.removal_time)
    np.testing.assert_array_equal(flight.arrival_time, log.arrival_time)
