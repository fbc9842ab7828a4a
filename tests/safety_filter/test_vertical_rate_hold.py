"""The climb and descent rows under the zero-order hold: the flown vertical rate, in continuous time.

One UAV commands the hardest climb (or descent) the rate box allows, every step, through the
filter; the filter's command is held as (phi, n, T) over the step and flown by eq. 1 at 1/100 of
the step, so the vertical rate is checked inside the hold as well as at the steps. The margins
are the one-sided ones of :func:`safety_filter.filter.sampled_data_bounds`.
"""

import math

import numpy as np
import pytest

from fieldctl.neighbours import NeighbourGraph
from fieldctl.scenario import scenario_from_dict
from fieldctl.simulator import SwarmView, make_vehicle
from fieldctl.vehicle import GAMMA, V
from safety_filter import CBFSafetyFilter, FilterConfig
from safety_filter.filter import sampled_data_bounds

DT = 0.1  # the paper's step: the margins scale with it
SUB = 100


def one_uav(dt=DT):
    doc = dict(name="hold", uavs=[dict(position=[0.0, 0.0, 200.0], speed=15.0, heading_deg=0.0,
                                       destination=[5000.0, 0.0, 200.0])],
               simulation=dict(dt=dt, t_max=30.0), jitter=dict(position_std=0.0, heading_std_deg=0.0),
               field=dict(preset="gas", sensing_range=80.0))
    return scenario_from_dict(doc)


def view_of(sc, state):
    active = np.ones(1, bool)
    dest, rad = sc.destinations()
    graph = NeighbourGraph.build(state[:, :3], sc.field_params.sensing_range, active).with_messages(state)
    return SwarmView(t=0.0, dt=sc.simulation.dt, state=state, neighbours=graph, obstacles=sc.obstacles,
                     destinations=dest, destination_radius=rad, arrived=np.zeros(1, bool), active=active, scenario=sc)


def fly_hardest(sense, speed, rate, bank, dt=DT, steps=40, gain=None):
    """The largest ``sense * V sin(gamma)`` flown over ``steps`` holds commanding the box's
    extreme gamma' (and V' at its top, chi' at ``bank`` of its range), from ``speed`` and the
    vertical rate ``rate`` (signed); ``gain`` the filter's envelope gain (its default if None)."""
    sc = one_uav(dt)
    veh = make_vehicle(sc)
    f = CBFSafetyFilter(FilterConfig() if gain is None else FilterConfig(envelope_gain=gain))
    f.reset(sc, veh)
    st = veh.initial_state(np.array([[0.0, 0.0, 200.0]]), np.array([speed]), np.array([0.0]))
    st[0, GAMMA] = math.asin(rate / speed)
    worst = -math.inf
    for _ in range(steps):
        lo, hi = veh.rate_bounds(st)
        u_ref = np.array([[hi[0, 0], lo[0, 1] + bank * (hi[0, 1] - lo[0, 1]), hi[0, 2] if sense > 0 else lo[0, 2]]])
        u, _ = f.filter(view_of(sc, st), u_ref)
        ctrl = veh.controls_for_rates(st, u)   # the simulator's hold: (phi, n, T) over the step
        for _ in range(SUB):
            st = veh.step(st, ctrl, dt / SUB)
            worst = max(worst, sense * float(st[0, V] * math.sin(st[0, GAMMA])))
    return worst


# envelope_gain 10 = 1 / dt: the largest gain allowed, where the hold's effect is largest (there
# a zero margin lets the UAV climb at 3.0002 m/s and descend at 3.002)
@pytest.mark.parametrize("gain", [None, 10.0])
@pytest.mark.parametrize("speed", [10.5, 13.0, 24.0])
@pytest.mark.parametrize("rate", [0.0, 2.9])
@pytest.mark.parametrize("bank", [0.0, 1.0])
def test_hardest_climb_never_exceeds_climb_rate_max(gain, speed, rate, bank):
    limit = one_uav().envelope.climb_rate_max
    worst = fly_hardest(1.0, speed, rate, bank, gain=gain)
    assert worst <= limit
    assert worst >= limit - 0.1   # the row holds the UAV near its limit, not far below


@pytest.mark.parametrize("gain", [None, 10.0])
@pytest.mark.parametrize("speed", [10.5, 13.0, 24.0])
@pytest.mark.parametrize("rate", [0.0, -2.0])
def test_hardest_descent_never_exceeds_descent_rate_max(gain, speed, rate):
    limit = one_uav().envelope.descent_rate_max
    worst = fly_hardest(-1.0, speed, rate, 0.5, gain=gain)
    assert worst <= limit
    assert worst >= limit - 0.1


def test_one_sided_margins_below_the_two_sided():
    veh = make_vehicle(one_uav())
    b = sampled_data_bounds(veh, dt=DT)
    assert 0.0 < b["climb_rate"] <= b["vertical_rate"] and 0.0 < b["descent_rate"] <= b["vertical_rate"]
    assert sampled_data_bounds(veh)["climb_rate"] == b["vertical_rate"]   # without a hold: the two-sided one
    # above the autopilot's guard (0.98 of the limits) at the default gains: the rows nest
    f = CBFSafetyFilter()
    f.reset(one_uav(), veh)
    env = veh.envelope
    assert env.climb_rate_max - f.margin_climb > 0.98 * env.climb_rate_max
    assert env.descent_rate_max - f.margin_descent > 0.98 * env.descent_rate_max
