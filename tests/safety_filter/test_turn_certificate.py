"""The common-turn separation certificate (safety_filter.kernels.turn_row; ``separation_barrier = "turn"``).

Hand values, the Lie derivative along eq. 1 (finite differences through the kinematics of both
UAVs), the decentralised split (each UAV's backup meets its own row with equality), and the
certificate itself: two UAVs on the boundary flying their backups in continuous time keep the
keep-out distance.
"""

import math

import numpy as np
import pytest

from safety_filter.kernels import turn_row

OMEGA, D = 0.2, 5.0


def pair_h(pi, chi_i, vi, pj, chi_j, vj):
    d = np.asarray(pj, float) - np.asarray(pi, float)
    return turn_row(d[0], d[1], vi, math.cos(chi_i), math.sin(chi_i), vj * math.cos(chi_j), vj * math.sin(chi_j),
                    OMEGA, D, 0.5)


def test_parallel_formation_is_its_distance():
    # same heading, same speed: the circles are congruent, Dq = 0, h = |Dp| - sqrt(0 + eps^2) - D
    h, *_ = pair_h((0, 0), 0.3, 12.0, (0, 14), 0.3, 12.0)
    assert h == pytest.approx(14.0 - 0.5 - D)


def test_head_on_hand_value():
    # head-on, 40 m apart, no offset, both at 12 m/s: rho = 60 m; c_i = (0, -60), c_j = (40, 60):
    # |Dc| = sqrt(40^2 + 120^2); Dq = 60 (0, 1) - 60 (0, -1) = (0, 120): h = |Dc| - sqrt(120^2 + eps^2) - D
    h, *_ = pair_h((0, 0), 0.0, 12.0, (40, 0), math.pi, 12.0)
    assert h == pytest.approx(math.hypot(40.0, 120.0) - math.hypot(120.0, 0.5) - D)


def kinematics(p, chi, v, vdot, chidot, dt):
    return (p[0] + dt * v * math.cos(chi), p[1] + dt * v * math.sin(chi)), chi + dt * chidot, v + dt * vdot


@pytest.mark.parametrize("seed", range(6))
def test_lie_derivative_matches_finite_differences(seed):
    rng = np.random.default_rng(seed)
    pi, pj = rng.uniform(-60, 60, 2), rng.uniform(-60, 60, 2)
    chi_i, chi_j = rng.uniform(-3, 3, 2)
    vi, vj = rng.uniform(10, 25, 2)
    vdot, chidot = rng.normal(0, 0.5), rng.normal(0, 0.2)
    h, own, own_b, other, g_vh, g_chi = pair_h(pi, chi_i, vi, pj, chi_j, vj)
    eps = 1e-6
    # the UAV manoeuvres, the neighbour flies straight (as it is dead-reckoned)
    plus = pair_h(*kinematics(pi, chi_i, vi, vdot, chidot, eps), kinematics(pj, chi_j, vj, 0, 0, eps)[0], chi_j, vj)
    minus = pair_h(*kinematics(pi, chi_i, vi, vdot, chidot, -eps), kinematics(pj, chi_j, vj, 0, 0, -eps)[0], chi_j, vj)
    num = (plus[0] - minus[0]) / (2 * eps)
    assert own + other + g_vh * vdot + g_chi * chidot == pytest.approx(num, rel=1e-5, abs=1e-6)
    # the backup (right turn at OMEGA, speed held) gives the UAV's backup part exactly
    assert own + g_chi * (-OMEGA) == pytest.approx(own_b, rel=1e-9, abs=1e-9)


@pytest.mark.parametrize("seed", range(8))
def test_both_backups_keep_the_pair_apart_in_continuous_time(seed):
    # any pair inside the safe set: both UAVs turn right at OMEGA for a whole revolution
    rng = np.random.default_rng(100 + seed)
    while True:
        pi, pj = rng.uniform(-80, 80, 2), rng.uniform(-80, 80, 2)
        chi_i, chi_j = rng.uniform(-3, 3, 2)
        vi, vj = rng.uniform(10, 25, 2)
        h = pair_h(pi, chi_i, vi, pj, chi_j, vj)[0]
        if 0.0 <= h < 10.0:
            break
    dt, closest = 0.002, np.inf
    a, b = [np.array(pi, float), chi_i], [np.array(pj, float), chi_j]
    for _ in range(int(2 * math.pi / OMEGA / dt)):
        for s, v in ((a, vi), (b, vj)):
            s[0] = s[0] + dt * v * np.array([math.cos(s[1]), math.sin(s[1])])
            s[1] -= dt * OMEGA
        closest = min(closest, float(np.linalg.norm(a[0] - b[0])))
    assert closest >= D + h - 0.05
