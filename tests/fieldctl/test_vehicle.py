"""The vehicle models against eq. 1 and hand-computed values."""

import numpy as np
import pytest

from fieldctl.vehicle import (CHI, G0, GAMMA, H, V, X, Y, Airframe, Envelope, FixedWing, Particle, ParticleLimits,
                              polar_from_velocity, velocity_vectors, wrap_angle)


def one(v=15.0, gamma=0.0, chi=0.0, pos=(0.0, 0.0, 100.0)):
    fw = FixedWing()
    return fw, fw.initial_state(np.array([pos]), [v], [chi], [gamma])


def test_drag_hand_computed():
    fw = FixedWing(Airframe(mass=1.0, wing_area=0.25, cd0=0.03, induced_drag_k=0.05, air_density=1.225))
    # q S = 0.5 * 1.225 * 15^2 * 0.25 = 34.453; CL = 9.80665 / 34.453 = 0.28464
    qs = 0.5 * 1.225 * 225 * 0.25
    cl = 9.80665 / qs
    assert fw.drag(15.0, 1.0) == pytest.approx(qs * (0.03 + 0.05 * cl**2), rel=1e-12)
    assert fw.drag(15.0, 1.0) == pytest.approx(1.173161, rel=1e-6)  # 34.453125 * (0.03 + 0.05 * 0.284634^2)


def test_level_coordinated_turn_rates():
    fw, s = one(v=15.0)
    phi = np.radians(30.0)
    n = 1.0 / np.cos(phi)
    c = np.array([[phi, n, float(fw.drag(15.0, n))]])
    d = fw.derivatives(s, c)[0]
    assert d[CHI] == pytest.approx(G0 * np.tan(phi) / 15.0, rel=1e-12)  # 9.80665 * 0.577350 / 15
    assert d[CHI] == pytest.approx(0.377458, rel=1e-5)
    assert d[GAMMA] == pytest.approx(0.0, abs=1e-12)
    assert d[V] == pytest.approx(0.0, abs=1e-12)
    assert d[X] == pytest.approx(15.0)
    assert d[Y] == pytest.approx(0.0, abs=1e-12) and d[H] == pytest.approx(0.0, abs=1e-12)


def test_climb_kinematics_and_gravity():
    fw, s = one(v=20.0, gamma=np.radians(10.0), chi=np.radians(90.0))
    c = np.array([[0.0, np.cos(np.radians(10.0)), 0.0]])  # no thrust, gamma held
    d = fw.derivatives(s, c)[0]
    assert d[H] == pytest.approx(20.0 * np.sin(np.radians(10.0)))
    assert d[Y] == pytest.approx(20.0 * np.cos(np.radians(10.0)))
    assert d[X] == pytest.approx(0.0, abs=1e-9)
    drag = fw.drag(20.0, np.cos(np.radians(10.0)))
    assert d[V] == pytest.approx(-drag - G0 * np.sin(np.radians(10.0)))
    assert d[GAMMA] == pytest.approx(0.0, abs=1e-12)


def test_rk4_level_turn_closes_its_circle():
    fw, s = one(v=15.0, pos=(0.0, 0.0, 100.0))
    phi = np.radians(30.0)
    n = 1.0 / np.cos(phi)
    c = np.array([[phi, n, float(fw.drag(15.0, n))]])
    radius = 15.0**2 / (G0 * np.tan(phi))
    period = 2 * np.pi * radius / 15.0
    dt = period / 400
    for _ in range(400):
        s = fw.step(s, c, dt)
    assert np.hypot(s[0, X], s[0, Y]) < 1e-6 * radius + 1e-6
    assert s[0, V] == pytest.approx(15.0, abs=1e-9)
    # halfway round the circle the UAV is one diameter to its left
    fw2, s2 = one(v=15.0)
    for _ in range(200):
        s2 = fw2.step(s2, c, dt)
    assert s2[0, Y] == pytest.approx(2 * radius, rel=1e-8)


def test_controls_clipped_to_envelope():
    fw = FixedWing(envelope=Envelope(bank_max_deg=30, n_min=0.3, n_max=2.0, thrust_max=6.0))
    c = fw.clip_controls(np.array([[1.0, 3.0, 9.0], [-1.0, 0.0, -1.0]]))
    np.testing.assert_allclose(c, [[np.radians(30), 2.0, 6.0], [-np.radians(30), 0.3, 0.0]])


def test_rates_inverse_round_trip_and_box_is_admissible():
    fw = FixedWing()
    rng = np.random.default_rng(3)
    n = 200
    s = fw.initial_state(np.zeros((n, 3)) + [0, 0, 100], rng.uniform(10, 25, n), rng.uniform(-3, 3, n),
                         rng.uniform(-0.2, 0.2, n))
    lo, hi = fw.rate_bounds(s)
    assert np.all(lo < hi)
    u = lo + rng.uniform(0, 1, (n, 3)) * (hi - lo)
    c = fw.controls_for_rates(s, u)
    e = fw.envelope
    assert np.all(np.abs(c[:, 0]) <= e.bank_max + 1e-12)
    assert np.all((c[:, 1] >= e.n_min - 1e-12) & (c[:, 1] <= e.n_max + 1e-12))
    assert np.all((c[:, 2] >= -1e-12) & (c[:, 2] <= e.thrust_max + 1e-12))
    np.testing.assert_allclose(fw.rates(s, c), u, atol=1e-9)
    # every corner of the box is admissible too
    for corner in range(8):
        pick = [(corner >> k) & 1 for k in range(3)]
        uc = np.where(np.array(pick, bool), hi, lo)
        np.testing.assert_allclose(fw.rates(s, fw.controls_for_rates(s, uc)), uc, atol=1e-9)


def test_turn_rate_bound_matches_level_turn_formula():
    fw, s = one(v=12.0)
    lo, hi = fw.rate_bounds(s)
    a_lo = 1.0 - FixedWing.pushover
    assert hi[0, 1] == pytest.approx(G0 * a_lo * np.tan(np.radians(30)) / 12.0)
    assert lo[0, 1] == pytest.approx(-hi[0, 1])


def test_polar_velocity_round_trip():
    rng = np.random.default_rng(0)
    vel = rng.normal(size=(50, 3)) * 10
    v, g, c = polar_from_velocity(vel)
    s = np.zeros((50, 6))
    s[:, V], s[:, GAMMA], s[:, CHI] = v, g, c
    np.testing.assert_allclose(velocity_vectors(s), vel, atol=1e-12)
    assert wrap_angle(3 * np.pi) == pytest.approx(-np.pi)


def test_particle_starts_from_rest_and_respects_limits():
    p = Particle(ParticleLimits(speed_max=5.0, accel_max=2.0))
    s = p.initial_state(np.zeros((1, 3)), [0.0], [0.0])
    for _ in range(10):
        s = p.step(s, np.array([[10.0, 0.0, 0.0]]), 0.1)  # asks for 10 m/s^2, gets 2
    assert s[0, V] == pytest.approx(2.0, rel=1e-12)
    assert s[0, X] == pytest.approx(0.5 * 2.0 * 1.0**2, rel=1e-12)
    for _ in range(100):
        s = p.step(s, np.array([[0.0, 2.0, 0.0]]), 0.1)
    assert s[0, V] <= 5.0 + 1e-12


def random_states(n=300, seed=11):
    rng = np.random.default_rng(seed)
    fw = FixedWing()
    s = fw.initial_state(rng.normal(size=(n, 3)) * 50 + [0, 0, 100], rng.uniform(8, 27, n), rng.uniform(-4, 4, n),
                         rng.uniform(-0.4, 0.4, n))
    c = np.column_stack([rng.uniform(-0.8, 0.8, n), rng.uniform(0.0, 2.5, n), rng.uniform(-1.0, 7.0, n)])
    return fw, s, c


def test_rates_are_the_dynamic_rows_of_derivatives():
    # eq. 1 is implemented once (fieldctl.vehicle.eq1): the virtual controls are its last three rows
    fw, s, c = random_states()
    d = fw.derivatives(s, c)
    np.testing.assert_array_equal(fw.rates(s, c), d[:, [V, CHI, GAMMA]])
    v, g, ch = s[:, V], s[:, GAMMA], s[:, CHI]
    np.testing.assert_allclose(d[:, X], v * np.cos(g) * np.cos(ch), rtol=1e-13)
    np.testing.assert_allclose(d[:, H], v * np.sin(g), rtol=1e-13)
    drag = fw.drag(v, c[:, 1])
    np.testing.assert_allclose(d[:, V], (c[:, 2] - drag) / fw.airframe.mass - G0 * np.sin(g), rtol=1e-12, atol=1e-12)
    np.testing.assert_allclose(d[:, GAMMA], G0 * (c[:, 1] * np.cos(c[:, 0]) - np.cos(g)) / v, rtol=1e-12, atol=1e-13)
    np.testing.assert_allclose(d[:, CHI], G0 * c[:, 1] * np.sin(c[:, 0]) / (v * np.cos(g)), rtol=1e-12, atol=1e-13)


def test_step_is_rk4_of_derivatives_with_clipped_controls():
    fw, s, c = random_states()
    dt = 0.1
    cc = fw.clip_controls(c)
    k1 = fw.derivatives(s, cc)
    k2 = fw.derivatives(s + 0.5 * dt * k1, cc)
    k3 = fw.derivatives(s + 0.5 * dt * k2, cc)
    k4 = fw.derivatives(s + dt * k3, cc)
    ref = s + dt / 6.0 * (k1 + 2 * k2 + 2 * k3 + k4)
    ref[:, CHI] = wrap_angle(ref[:, CHI])
    np.testing.assert_allclose(fw.step(s, c, dt), ref, rtol=1e-13, atol=1e-12)


def test_vehicle_methods_accept_any_layout_and_broadcast_one_control_row():
    fw, s, c = random_states(5)
    wide = np.hstack([s, np.zeros((5, 2))])[:, :6]  # a non-contiguous view
    np.testing.assert_array_equal(fw.derivatives(wide, c), fw.derivatives(s, c))
    np.testing.assert_array_equal(fw.step(s, c[:1], 0.1), fw.step(s, np.repeat(c[:1], 5, axis=0), 0.1))
    assert np.shape(fw.drag(np.array([12.0, 15.0]), 1.0)) == (2,)
    assert np.shape(fw.drag(np.full((2, 3), 12.0), np.ones((1, 3)))) == (2, 3)
