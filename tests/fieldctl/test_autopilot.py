"""The autopilot: LQR gains from python-control on the linearized eq. 1, closed loop checked."""

import control
import numpy as np
import pytest

from fieldctl.autopilot import FixedWingAutopilot, linearized_model
from fieldctl.vehicle import CHI, GAMMA, G0, H, V, FixedWing, wrap_angle


@pytest.fixture(scope="module")
def pilot():
    return FixedWingAutopilot(FixedWing())


def test_linearized_model_entries():
    fw = FixedWing()
    sys = linearized_model(fw, 15.0)
    assert sys.B[1, 1] == pytest.approx(G0 / 15.0)
    assert sys.B[2, 2] == pytest.approx(G0 / 15.0)
    assert sys.A[0, 1] == pytest.approx(-G0)
    assert sys.A[0, 0] == pytest.approx(-float(fw.drag_speed_derivative(15.0, 1.0)))
    # dD/dV by finite difference
    eps = 1e-5
    assert float(fw.drag_speed_derivative(15.0, 1.0)) == pytest.approx(
        float((fw.drag(15 + eps, 1.0) - fw.drag(15 - eps, 1.0)) / (2 * eps)), rel=1e-6)


def test_closed_loop_stable_over_schedule(pilot):
    for speed, k in zip(pilot.schedule_speeds, pilot.schedule_gains):
        sys = linearized_model(pilot.vehicle, speed)
        poles = np.linalg.eigvals(sys.A - sys.B @ k)
        assert np.all(poles.real < -0.05), (speed, poles)


def test_linear_heading_step_response(pilot):
    speed = 15.0
    sys = linearized_model(pilot.vehicle, speed)
    k = pilot.gain_matrix(np.array([speed]))[0]
    cl = control.ss(sys.A - sys.B @ k, sys.B @ k[:, 2:3], np.eye(3), np.zeros((3, 1)))
    resp = control.step_response(cl, T=np.linspace(0, 20, 2001))
    heading = resp.outputs[2, 0] if resp.outputs.ndim == 3 else resp.outputs[2]
    assert heading[-1] == pytest.approx(1.0, abs=1e-3)
    info = control.step_info(control.ss(cl.A, cl.B, cl.C[2:3], cl.D[2:3]))
    assert info["SettlingTime"] < 5.0
    assert info["Overshoot"] < 10.0


def test_nonlinear_heading_and_speed_step_within_envelope(pilot):
    fw = pilot.vehicle
    s = fw.initial_state(np.array([[0.0, 0.0, 100.0]]), [15.0], [0.0])
    target = np.array([[0.0, 20.0, 0.0]])  # north at 20 m/s: a 90 deg turn and a speed step
    hdot_max = 0.0
    for _ in range(int(20 / 0.05)):
        u = pilot.rates(s, target)
        c = fw.controls_for_rates(s, u)
        assert abs(c[0, 0]) <= fw.envelope.bank_max + 1e-12
        s = fw.step(s, c, 0.05)
        hdot_max = max(hdot_max, abs(s[0, V] * np.sin(s[0, GAMMA])))
    assert abs(wrap_angle(s[0, CHI] - np.pi / 2)) < np.radians(1.0)
    assert s[0, V] == pytest.approx(20.0, abs=0.7)
    assert hdot_max < fw.envelope.climb_rate_max
    assert abs(s[0, H] - 100.0) < 3.0


def test_setpoints_protect_the_envelope(pilot):
    fw = pilot.vehicle
    e = fw.envelope
    s = fw.initial_state(np.array([[0, 0, 100.0], [0, 0, e.h_min + 1.0]]), [15, 15], [0, 0])
    v_c, gam_c, _ = pilot.setpoints(s, np.array([[50.0, 0.0, 30.0], [12.0, 0.0, -10.0]]))
    assert v_c[0] == pytest.approx(e.v_max - pilot.gains.speed_margin)
    assert v_c[0] * np.sin(gam_c[0]) <= e.climb_rate_max
    assert gam_c[1] > 0.0  # near the floor a descent command becomes a climb


def test_rates_are_eq1_of_the_controls_through_guard_and_box(pilot):
    """The compiled autopilot against its laws written with the vehicle's public methods.

    It also catches a stale numba cache: the kernel compiles the vehicle's functions into itself,
    and numba does not see edits to them (delete fieldctl/__pycache__/*.nb[ci] then).
    """
    fw, g, e = pilot.vehicle, pilot.gains, pilot.vehicle.envelope
    rng = np.random.default_rng(4)
    n = 400
    s = fw.initial_state(np.column_stack([np.zeros((n, 2)), rng.uniform(0, 420, n)]), rng.uniform(8, 27, n),
                         rng.uniform(-4, 4, n), rng.uniform(-0.3, 0.3, n))
    v_des = rng.normal(size=(n, 3)) * [15, 15, 4]
    v_des[:10] = 0.0
    ctrl = pilot.controls(s, v_des)
    # controls: trim plus K(V) e, clipped
    v_c, gam_c, chi_c = pilot.setpoints(s, v_des)
    err = np.column_stack([v_c - s[:, V], gam_c - s[:, GAMMA], wrap_angle(chi_c - s[:, CHI])])
    delta = np.einsum("nij,nj->ni", pilot.gain_matrix(s[:, V]), err)
    phi = np.clip(delta[:, 2], -e.bank_max, e.bank_max)
    n_load = np.cos(s[:, GAMMA]) / np.cos(phi) + delta[:, 1]
    thrust = fw.drag(s[:, V], n_load) + fw.airframe.mass * G0 * np.sin(s[:, GAMMA]) + delta[:, 0]
    np.testing.assert_allclose(ctrl, fw.clip_controls(np.column_stack([phi, n_load, thrust])), rtol=1e-12, atol=1e-12)
    # rates: eq. 1, the envelope guard, the rate box
    u = fw.rates(s, ctrl)
    k, v, gam = g.guard_gain, s[:, V], s[:, GAMMA]
    u[:, 0] = np.clip(u[:, 0], k * (e.v_min - v), k * (e.v_max - v))
    hi = (k * (0.98 * e.climb_rate_max - v * np.sin(gam)) - u[:, 0] * np.sin(gam)) / (v * np.cos(gam))
    lo = (-k * (0.98 * e.descent_rate_max + v * np.sin(gam)) - u[:, 0] * np.sin(gam)) / (v * np.cos(gam))
    u[:, 2] = np.clip(u[:, 2], lo, np.maximum(hi, lo))
    box_lo, box_hi = fw.rate_bounds(s)
    np.testing.assert_allclose(pilot.rates(s, v_des), np.clip(u, box_lo, box_hi), rtol=1e-12, atol=1e-12)


def test_setpoints_keep_the_heading_without_horizontal_velocity(pilot):
    fw = pilot.vehicle
    s = fw.initial_state(np.array([[0, 0, 100.0], [0, 0, 100.0]]), [15, 15], [0.7, -2.0])
    _, gam_c, chi_c = pilot.setpoints(s, np.array([[0.0, 0.0, 0.0], [0.0, 0.0, 5.0]]))
    np.testing.assert_array_equal(chi_c, s[:, CHI])
    assert gam_c[1] > 0.0
