"""``orca`` against RVO2 (pyrvo) on recorded frames of RVO2's circle (comparisons/crosscheck/orca.py).

The short form: 64 agents, 5 frames of the crowd at the centre (every agent avoiding, about half
of the LPs on linearProgram3). pyrvo is in the test extra: no skip.

Tolerance of the holonomic row: 1e-4 m/s. RVO2 builds its lines and solves its LP in float32
(relative rounding 6e-8 on velocities of order 1 m/s, amplified by the LP's nearly parallel
lines and the linearProgram3 projections to about 1e-5 m/s); 1e-4 is that level with a factor of
ten to spare. The frames are chosen so that no pair sits on a float32-ambiguous branch (at contact,
|p|^2 = 9 m^2 to float32 but not to float64: RVO2 then takes another line, up to 9e-4 m/s off;
comparisons.crosscheck.orca.float32_ambiguous, the long form's rows).
"""

import numpy as np
import pytest

from comparisons.crosscheck import orca as xc

TOLERANCE = 1e-4


@pytest.fixture(scope="module")
def rows():
    return xc.crosscheck(64, frames=5)


def test_holonomic_matches_rvo2_to_single_precision(rows):
    holo = rows[0]
    assert holo["case"] == "holonomic"
    assert holo["agents"] == 64 * 5
    # agents whose branch tests round differently in float32 and float64 (pairs parked at contact)
    # may differ by ~1e-3; every other agent must agree to single precision
    assert holo["max_dv_clear"] <= TOLERANCE, xc.table(rows)
    assert holo["max_dv"] <= (TOLERANCE if holo["ambiguous"] == 0 else 1e-2), xc.table(rows)
    # the frames exercise the crowd: RVO2 changes the velocities, and linearProgram3 is used
    assert holo["fallbacks"] > 0


def test_frames_are_real_avoidance():
    frames = xc.record_frames(64, 5)
    change = np.concatenate([np.hypot(*(f.new_velocities - f.pref_velocities).T) for f in frames])
    assert np.mean(change > 1e-2) > 0.5


def test_envelope_differs_where_rvo2_leaves_the_reachable_set(rows):
    env = rows[1]
    assert env["case"] == "with envelope"
    # RVO2's agents slow down and sidestep beyond what the fixed-wing reaches in 1 s
    assert env["outside"] > 0
    assert env["max_dv"] > 100 * TOLERANCE


def test_float32_ambiguity_flags_a_pair_at_contact():
    # two agents 3 m apart to float32 but not to float64: RVO2 takes the contact branch
    x = np.float32(3.0)
    pos = np.array([[0.0, 0.0], [float(x) + 1e-7, 0.0], [50.0, 50.0]])
    vel = np.array([[0.5, 0.0], [-0.5, 0.0], [0.0, 0.0]])
    frame = xc.RVOFrame(0.0, pos, vel)
    assert np.float32(pos[1, 0]) ** 2 == np.float32(9.0)
    flags = xc.float32_ambiguous(frame)
    assert flags.tolist() == [True, True, False]


def test_table_prints_both_rows(rows):
    text = xc.table(rows)
    assert "holonomic" in text and "with envelope" in text
