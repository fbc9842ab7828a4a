"""Property: random two- and three-UAV encounters inside the feasible envelope stay separated.

Each UAV starts 80-140 m from a common meeting point, heading at it within 10 deg, at a speed in
[11, 24] m/s and within 2 m of the meeting altitude, at least 30 m from the others, and flies
``cbf`` (go-to-goal through the filter) towards the far side. The closed loop must never lose
separation (horizontal < r_pr while vertical < h_pr) nor leave the envelope, and every command
the filter returns must lie inside the rate box of ``FixedWing.rate_bounds``.
"""

import math

import numpy as np
from hypothesis import HealthCheck, assume, given, settings
from hypothesis import strategies as st

from comparisons.methods import build_method
from fieldctl.scenario import scenario_from_dict
from fieldctl.simulator import simulate
from fieldctl.vehicle import GAMMA, H, V

uav = st.tuples(st.floats(0.0, 2.0 * math.pi), st.floats(80.0, 140.0), st.floats(-10.0, 10.0),
                st.floats(11.0, 24.0), st.floats(-2.0, 2.0))


def encounter(uavs):
    rows, pos = [], []
    for bearing, rng, off_deg, speed, dz in uavs:
        p = np.array([rng * math.cos(bearing), rng * math.sin(bearing), 100.0 + dz])
        heading = (math.degrees(bearing + math.pi) + off_deg + 180.0) % 360.0 - 180.0
        far = -p[:2] * (1.0 + 150.0 / rng)
        rows.append(dict(position=p.tolist(), speed=speed, heading_deg=heading,
                         destination=[float(far[0]), float(far[1]), 100.0]))
        pos.append(p)
    pos = np.array(pos)
    gaps = [np.linalg.norm(pos[i] - pos[j]) for i in range(len(pos)) for j in range(i)]
    t_max = max(r for _, r, _, _, _ in uavs) / 11.0 + 6.0
    doc = dict(name="encounter", uavs=rows, destination_radius=10.0, simulation=dict(dt=0.05, t_max=t_max),
               jitter=dict(position_std=0.0, heading_std_deg=0.0), field=dict(preset="gas", sensing_range=80.0))
    return scenario_from_dict(doc), min(gaps)


@settings(max_examples=40, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(st.lists(uav, min_size=2, max_size=3))
def test_filtered_encounters_keep_separation_and_envelope(uavs):
    sc, gap = encounter(uavs)
    assume(gap >= 30.0)
    controller, filt = build_method("cbf", sc)
    inner = filt.filter
    outside_box = []

    def checked(view, u_ref):
        u, rep = inner(view, u_ref)
        lo, hi = filt.vehicle.rate_bounds(view.state)
        bad = np.any((u < lo - 1e-9) | (u > hi + 1e-9), axis=1)
        if bad.any() or not np.all(np.isfinite(u)):
            outside_box.append((view.t, u.copy(), lo, hi))
        return u, rep

    filt.filter = checked
    log = simulate(sc, controller, filt, seed=0, method="cbf")
    assert log.error is None
    assert not outside_box, outside_box[0]
    s = log.states
    i, j = np.triu_indices(sc.count, 1)
    dh = np.linalg.norm(s[:, i, :2] - s[:, j, :2], axis=2)
    dv = np.abs(s[:, i, 2] - s[:, j, 2])
    assert not np.any((dh < sc.protection_radius) & (dv < sc.protection_height)), dh.min()
    env = sc.envelope
    vs = s[:, :, V] * np.sin(s[:, :, GAMMA])
    assert env.v_min <= s[:, :, V].min() and s[:, :, V].max() <= env.v_max
    assert vs.max() <= env.climb_rate_max and -vs.min() <= env.descent_rate_max
    assert env.h_min <= s[:, :, H].min() and s[:, :, H].max() <= env.h_max
    assert not log.filter_reports["fallback"].any()
