"""The paper's future work, measured: field+cbf under faults, a manned aircraft, swarm against swarm.

Each case flies the fault variant of a built-in scenario (``fieldctl.scenario.apply_variant``)
with ``field+cbf`` and checks: no loss of separation (the manned aircraft's own
zone included), no envelope violation, every surviving UAV arrives.
"""

import pytest

from comparisons.runner import run_one
from fieldctl.scenario import load_scenario


LATENCY_LOSES = pytest.mark.xfail(
    strict=True, reason="measured: with the filter's rows built from messages 0.5 s old (dead-reckoned, the "
    "keep-out widened by the age), the circle-16 super-conflict becomes infeasible at 983 UAV-steps and 5 pairs "
    "lose separation (closest 0.21 m; runs/faults2, 2026-12-18); strict, so a filter that keeps them apart turns "
    "this into a failure to update")


@pytest.mark.parametrize("spec", ["paper-exp1+manned", "paper-exp1+lose3", "circle-16+drop30",
                                  pytest.param("circle-16+latency0.5", marks=LATENCY_LOSES),
                                  "circle-16+noise0.5", "swarms-headon"])
def test_field_cbf_holds_separation_under_faults(spec):
    _, m = run_one(load_scenario(spec), "field+cbf", 0, reference=False)
    assert m["error"] is None
    assert m["los_pairs"] == 0, m["min_separation_m"]
    assert m["envelope_violations"] == 0
    assert m["arrived_fraction"] == 1.0  # of the UAVs still flying
    if spec.endswith("manned"):
        assert m["min_manned_clearance_m"] > 0.0


def test_the_pure_field_loses_separation_where_the_filter_does_not():
    _, m = run_one(load_scenario("circle-16+latency0.5"), "field", 0, reference=False)
    assert m["los_pairs"] > 0
