"""Scenario loading and validation: every bad input names its field and the allowed range."""

import math

import numpy as np
import pytest

from fieldctl.scenario import BUILTIN_FILES, ScenarioError, circle_scenario, load_scenario, scenario_from_dict


def base_doc():
    return {
        "name": "t",
        "destination": {"center": [500.0, 0.0, 50.0], "radius": 20.0},
        "uavs": [{"position": [0.0, 0.0, 50.0], "speed": 15.0}, {"position": [0.0, 20.0, 50.0], "speed": 15.0}],
        "obstacles": [{"type": "cylinder", "center": [200.0, 0.0], "radius": 6.0, "height": 80.0}],
    }


@pytest.mark.parametrize("name", BUILTIN_FILES)
def test_builtins_load(name):
    sc = load_scenario(name)
    assert sc.count == 8
    assert sc.protection_radius == 3.0
    assert len(sc.obstacles) == 2 and all(o.radius == 6.0 for o in sc.obstacles)
    assert sc.airframe.mass == 1.0


def test_paper_presets_and_rules():
    assert load_scenario("paper-exp1").field_params.preset == "liquid"
    e2, e3 = load_scenario("paper-exp2"), load_scenario("paper-exp3")
    assert (e2.field_params.preset, e2.field_params.side_rule) == ("solid", "left")
    assert (e3.field_params.preset, e3.field_params.side_rule) == ("solid", "right")
    # experiment 3 has an obstacle lower than the cruise altitude: vertical resolution
    assert min(o.height for o in e3.obstacles) < e3.uavs[0].position[2]


def test_circle_generator_geometry():
    sc = circle_scenario(16)
    pos = np.array([u.position for u in sc.uavs])
    dest = np.array([u.destination for u in sc.uavs])
    np.testing.assert_allclose(dest, -pos * [1, 1, -1] * [1, 1, 0] + [0, 0, 100], atol=1e-9)
    np.testing.assert_allclose(np.hypot(pos[:, 0], pos[:, 1]), 150.0)
    assert load_scenario("circle-32").count == 32
    with pytest.raises(ScenarioError, match="between 2 and"):
        load_scenario("circle-1")


def test_to_dict_has_the_contract_keys():
    d = load_scenario("paper-exp1").to_dict(seed=3)
    for key in ("protection_radius", "protection_height", "v_min", "v_max", "bank_max_deg", "obstacles"):
        assert key in d
    assert {"center", "radius", "height"} <= set(d["obstacles"][0])
    assert d["seed"] == 3 and len(d["initial_state"]["position"]) == 8
    assert d["field"]["alpha"] == 2.0  # preset numbers filled in


def test_seeded_jitter_is_reproducible():
    sc = load_scenario("paper-exp1")
    a, b, c = sc.initial_conditions(1), sc.initial_conditions(1), sc.initial_conditions(2)
    np.testing.assert_array_equal(a[0], b[0])
    assert not np.allclose(a[0], c[0])


@pytest.mark.parametrize("mutate, field, allowed", [
    (lambda d: d.update(colour="red"), "colour", "allowed keys"),
    (lambda d: d["uavs"][0].update(speed="fast"), "uavs[0].speed", "must be a number"),
    (lambda d: d.update(envelope={"v_min": 30.0, "v_max": 25.0}), "envelope.v_min", "below envelope.v_max"),
    (lambda d: d["obstacles"][0].update(radius=-1.0), "obstacles[0].radius", "> 0.0"),
    (lambda d: d["uavs"][1].update(position=[200.0, 0.0, 50.0]), "uavs[1].position", "inside obstacles[0]"),
    (lambda d: d["uavs"][0].update(position=[0.0, math.nan, 50.0]), "uavs[0].position[1]", "finite"),
    (lambda d: d["uavs"][0].update(speed=40.0), "uavs[0].speed", "<= 25.0"),
    (lambda d: d.update(field={"preset": "plasma"}), "field.preset", "solid, liquid, gas"),
    (lambda d: d.update(field={"side_rule": "up"}), "field.side_rule", "none, left, right"),
    (lambda d: d.update(field={"alpha": 3.0, "beta": 3.0}), "field.beta", "greater than alpha"),
    (lambda d: d.update(simulation={"dt": 0.0}), "simulation.dt", "> 0.0"),
    (lambda d: d.update(uavs=[]), "uavs", "non-empty list"),
    (lambda d: d["obstacles"][0].update(type="cone"), "obstacles[0].type", "cylinder, sphere, prism"),
    (lambda d: d.pop("destination"), "uavs[0].destination", "needs a destination"),
    (lambda d: d["uavs"][0].update(position=[0.0, 0.0]), "uavs[0].position", "list of 3 numbers"),
    (lambda d: d.update(envelope={"bank_max_deg": 30.0, "n_max": 1.1}), "envelope.n_max", "1/cos(bank_max)"),
    (lambda d: d.update(envelope={"bank_max_deg": True}), "envelope.bank_max_deg", "must be a number"),
    (lambda d: d["uavs"][1].update(cruise_speed=26.0), "uavs[1].cruise_speed",
     "must lie in the speed band [envelope.v_min, envelope.v_max] = [10.0, 25.0] m/s, got 26.0"),
    (lambda d: d["uavs"][0].update(cruise_speed=9.5), "uavs[0].cruise_speed", "[10.0, 25.0] m/s, got 9.5"),
    (lambda d: d["uavs"][0].update(cruise_speed="fast"), "uavs[0].cruise_speed", "must be a number"),
    (lambda d: d.update(cruise_speed=30.0), "cruise_speed", "[10.0, 25.0] m/s, got 30.0"),
    (lambda d: d.update(field={"cruise_speed": 8.0}), "field.cruise_speed", "[10.0, 25.0] m/s, got 8.0"),
    (lambda d: d.update(cruise_speed=14.0, field={"cruise_speed": 12.0}), "cruise_speed",
     "given twice"),
    (lambda d: d.update(vehicle="particle", particle={"speed_max": 20.0}, uavs=[
        {"position": [0.0, 0.0, 50.0], "cruise_speed": 21.0}]), "uavs[0].cruise_speed",
     "[0, particle.speed_max] = [0.0, 20.0] m/s, got 21.0"),
])
def test_bad_input_names_field_and_range(mutate, field, allowed):
    doc = base_doc()
    mutate(doc)
    with pytest.raises(ScenarioError) as err:
        scenario_from_dict(doc, "my.toml")
    msg = str(err.value)
    assert msg.startswith("my.toml: ") and field in msg and allowed in msg, msg


def test_file_errors(tmp_path):
    with pytest.raises(ScenarioError, match="not a built-in name and no such file"):
        load_scenario(str(tmp_path / "missing.toml"))
    bad = tmp_path / "bad.toml"
    bad.write_text("name = [unclosed")
    with pytest.raises(ScenarioError, match="not valid TOML"):
        load_scenario(str(bad))
    binary = tmp_path / "bin.toml"
    binary.write_bytes(b"\xff\xfe\x00")
    with pytest.raises(ScenarioError, match="UTF-8"):
        load_scenario(str(binary))
    with pytest.raises(ScenarioError, match="directory"):
        load_scenario(str(tmp_path))


def test_toml_nan_literal_is_rejected(tmp_path):
    p = tmp_path / "nan.toml"
    p.write_text('name = "x"\n[destination]\ncenter = [100.0, 0.0, 50.0]\n[[uavs]]\nposition = [0.0, nan, 50.0]\n')
    with pytest.raises(ScenarioError, match=r"uavs\[0\]\.position\[1\]: must be a finite number"):
        load_scenario(str(p))


def test_other_obstacle_shapes_parse():
    doc = base_doc()
    doc["obstacles"] = [{"type": "sphere", "center": [100, 50, 60], "radius": 10},
                        {"type": "prism", "vertices": [[300, -10], [320, -10], [310, 10]], "height": 40,
                         "velocity": [1.0, 0.0]}]
    sc = scenario_from_dict(doc)
    assert [o.kind for o in sc.obstacles] == ["sphere", "prism"]
    assert sc.obstacles[1].center_at(10.0)[0] == pytest.approx(320.0)


def test_variants_compose_and_name_the_scenario():
    sc = load_scenario("paper-exp1+drop30+latency0.5+noise0.5+lose3")
    assert sc.name == "paper-exp1+drop30+latency0.5+noise0.5+lose3"
    f = sc.faults
    assert f.drop_probability == pytest.approx(0.3) and f.latency_s == 0.5 and f.position_noise_std == 0.5
    start = np.mean([u.position for u in sc.uavs], axis=0)
    t_nominal = np.hypot(900.0 - start[0], start[1]) / sc.field_params.cruise_speed
    assert [loss.uav for loss in f.losses] == [0, 1, 2]
    np.testing.assert_allclose([loss.time for loss in f.losses], t_nominal * np.array([0.25, 0.30, 0.35]), atol=0.05)
    circle = load_scenario("circle-16+lose1").faults.losses[0]
    assert circle.time < 150.0 / 16.0  # before the swarm meets in the centre
    assert load_scenario("paper-exp1").faults.any is False


def test_manned_variant_crosses_the_path_when_the_swarm_does():
    sc = load_scenario("paper-exp1+manned")
    manned = sc.obstacles[-1]
    assert manned.label == "manned-0" and manned.radius == 50.0
    start = np.mean([u.position for u in sc.uavs], axis=0)[:2]
    mid = 0.5 * (start + np.array([900.0, 0.0]))  # halfway to the destination zone
    t_cross = np.linalg.norm(mid - start) / sc.field_params.cruise_speed
    np.testing.assert_allclose(manned.center_at(t_cross), mid, atol=1e-9)
    assert np.hypot(*manned.velocity) == pytest.approx(40.0)


def test_two_swarms_builtin():
    sc = load_scenario("swarms-90")
    assert sc.count == 16 and set(sc.swarm_ids()) == {0, 1}
    dest, _ = sc.destinations()
    assert np.allclose(dest[sc.swarm_ids() == 0], [300.0, 0.0, 80.0])
    assert np.allclose(dest[sc.swarm_ids() == 1], [0.0, 300.0, 80.0], atol=1e-9)


@pytest.mark.parametrize("spec, message", [("paper-exp1+fog", "unknown; allowed"),
                                           ("paper-exp1+lose8", "can lose 1 .. 7"),
                                           ("paper-exp1+drop150", "0 .. 100")])
def test_bad_variants(spec, message):
    with pytest.raises(ScenarioError, match=message):
        load_scenario(spec)


def test_traffic_generator():
    sc = load_scenario("traffic-200")
    pos = np.array([u.position for u in sc.uavs])
    dest = np.array([u.destination for u in sc.uavs])
    side = 100.0 * np.sqrt(200)
    assert sc.count == 200 and (pos[:, :2] >= 0).all() and (pos[:, :2] <= side).all()
    assert (np.linalg.norm(dest[:, :2] - pos[:, :2], axis=1) >= 0.4 * side).all()
    from scipy.spatial.distance import pdist

    assert pdist(pos).min() >= 20.0 - 1e-9
    np.testing.assert_array_equal(pos, np.array([u.position for u in load_scenario("traffic-200").uavs]))


def test_the_readme_scenario_example_is_valid():
    import re
    from pathlib import Path

    from fieldctl.scenario import tomllib  # tomllib, or tomli on Python 3.10

    text = (Path(__file__).resolve().parents[2] / "README.md").read_text(encoding="utf-8")
    block = re.findall(r"```toml\n(.*?)```", text, re.S)[0]
    sc = scenario_from_dict(tomllib.loads(block), "README.md")
    assert sc.count == 1 and len(sc.obstacles) == 2  # a building and the manned intruder
    assert sc.cruise_speed == 12.0 and sc.faults.losses[0].uav == 0


def test_every_field_parameter_is_validated():
    import dataclasses

    from fieldctl.field import FieldParams
    from fieldctl.scenario import FIELD_NUMBER_BOUNDS

    special = {"preset", "side_rule"}  # strings; every number (max_neighbours too) has bounds
    assert {f.name for f in dataclasses.fields(FieldParams)} - special == set(FIELD_NUMBER_BOUNDS)


def test_cruise_speed_per_uav_with_a_scenario_wide_default():
    doc = base_doc()
    doc["cruise_speed"] = 14.0
    doc["uavs"][1]["cruise_speed"] = 20.0
    sc = scenario_from_dict(doc)
    np.testing.assert_array_equal(sc.cruise_speeds(), [14.0, 20.0])
    assert sc.default_cruise_speed() == 14.0 and sc.field_params.cruise_speed == 14.0  # the field's copy
    # no default given: 40 % up the speed band, for both vehicles
    assert scenario_from_dict(base_doc()).cruise_speeds().tolist() == [16.0, 16.0]
    particle = dict(base_doc(), vehicle="particle", particle={"speed_max": 20.0},
                    uavs=[{"position": [0.0, 0.0, 50.0]}, {"position": [0.0, 20.0, 50.0], "cruise_speed": 0.0}])
    assert scenario_from_dict(particle).cruise_speeds().tolist() == [8.0, 0.0]
    # the older place of the default, [field] cruise_speed, still sets it for every method
    legacy = dict(base_doc(), field={"cruise_speed": 13.0})
    assert scenario_from_dict(legacy).cruise_speeds().tolist() == [13.0, 13.0]


def test_builtin_cruise_speeds():
    for name in BUILTIN_FILES + ("swarms-headon", "swarms-90"):
        assert set(load_scenario(name).cruise_speeds()) == {12.0}, name
    for name in ("circle-8", "circle-16", "traffic-20"):
        assert set(load_scenario(name).cruise_speeds()) == {16.0}, name


def test_scenario_json_records_the_effective_cruise_speeds():
    import json

    doc = base_doc()
    doc["uavs"][0]["cruise_speed"] = 21.0
    d = json.loads(json.dumps(scenario_from_dict(doc).to_dict(seed=0)))
    assert d["cruise_speed"] == 16.0  # the default, filled in
    assert [u["cruise_speed"] for u in d["uavs"]] == [21.0, 16.0]  # each UAV's effective value
    assert d["field"]["cruise_speed"] == 16.0  # no null anywhere
    paper = load_scenario("paper-exp1").to_dict()
    assert paper["cruise_speed"] == 12.0 and {u["cruise_speed"] for u in paper["uavs"]} == {12.0}
    circle = load_scenario("circle-8").to_dict()
    assert circle["cruise_speed"] == 16.0 and circle["field"]["cruise_speed"] == 16.0


# --------------------------------------------------------------------------------------------
# with_overrides and --set: validated exactly like a scenario file
OVERRIDE_CASES = [
    {"simulation": {"t_max": -1.0}},
    {"simulation": {"tmax": 30.0}},
    {"simulation": {"log_every": 2.5}},
    {"envelope": {"v_max": 12.0}},  # below the UAVs' speed: the check across tables
    {"envelope": {"bank_max_deg": 95.0}},
    {"faults": {"comm_range": 500.0}},  # beyond field.sensing_range
    {"faults": {"losses": [{"uav": 7, "time": 1.0}]}},
    {"field": {"preset": "plasma"}},
    {"methods": {"cbf": 3}},
    {"jitter": {"heading_std_deg": "big"}},
    {"cruise_speed": 99.0},
    {"nosuch": {"x": 1}},
]


def _merged(doc, changes):
    for key, value in changes.items():
        if isinstance(value, dict) and isinstance(doc.get(key), dict):
            _merged(doc[key], value)
        else:
            doc[key] = value
    return doc


def _toml(value) -> str:
    """A small TOML writer for the test documents (tables, arrays of tables, scalars, lists)."""
    import json as _json

    def scalar(v):
        if isinstance(v, bool):
            return "true" if v else "false"
        if isinstance(v, dict):
            return "{" + ", ".join(f"{k} = {scalar(x)}" for k, x in v.items()) + "}"
        if isinstance(v, list):
            return "[" + ", ".join(scalar(x) for x in v) + "]"
        return _json.dumps(v) if isinstance(v, str) else repr(v)

    lines = [f"{k} = {scalar(v)}" for k, v in value.items() if not isinstance(v, dict)
             and not (isinstance(v, list) and v and all(isinstance(x, dict) for x in v))]
    for k, v in value.items():
        if isinstance(v, dict):
            lines.append(f'[{k}]')
            lines += [f'"{kk}" = {scalar(vv)}' for kk, vv in v.items()]
        elif isinstance(v, list) and v and all(isinstance(x, dict) for x in v):
            for x in v:
                lines.append(f"[[{k}]]")
                lines += [f"{kk} = {scalar(vv)}" for kk, vv in x.items()]
    return "\n".join(lines) + "\n"


@pytest.mark.parametrize("changes", OVERRIDE_CASES)
def test_with_overrides_error_is_the_toml_error(tmp_path, changes):
    """The same values in a TOML file and through with_overrides give the same message."""
    path = tmp_path / "t.toml"
    path.write_text(_toml(_merged(base_doc(), changes)))
    with pytest.raises(ScenarioError) as from_file:
        load_scenario(str(path))
    with pytest.raises(ScenarioError) as from_overrides:
        scenario_from_dict(base_doc()).with_overrides(**changes)
    file_source, file_message = str(from_file.value).split(": ", 1)
    name, message = str(from_overrides.value).split(": ", 1)
    assert (file_source, name) == (str(path), "t")
    assert message == file_message


def test_with_overrides_merges_tables_and_keeps_the_rest():
    import dataclasses

    sc = load_scenario("paper-exp1")
    s2 = sc.with_overrides(simulation={"t_max": 30.0}, methods={"cbf": {"eps_abs": 1e-6}})
    assert s2.simulation == dataclasses.replace(sc.simulation, t_max=30.0)  # dt and log_every kept
    assert s2.methods == {"cbf": {"eps_abs": 1e-6}} and sc.methods == {}
    assert s2.uavs is sc.uavs and s2.obstacles is sc.obstacles and s2.name == sc.name
    s3 = s2.with_overrides(methods={"cbf": {"eps_rel": 1e-6}, "tcas": {"tau": 20.0}})
    assert s3.methods == {"cbf": {"eps_abs": 1e-6, "eps_rel": 1e-6}, "tcas": {"tau": 20.0}}
    assert sc.with_overrides() is sc
    assert sc.with_overrides(cruise_speed=14.0).cruise_speeds().tolist() == [14.0] * 8
    assert sc.with_overrides(envelope={"roll_rate_max_deg": 60}).envelope.roll_rate_max_deg == 60.0
    assert sc.with_overrides(field={"preset": "gas"}).field_params.preset == "gas"


def test_with_overrides_takes_dataclass_instances_as_they_are_and_checks_them():
    import dataclasses

    from fieldctl.field import FieldParams

    sc = circle_scenario(8)
    sim = dataclasses.replace(sc.simulation, t_max=12.0)
    assert sc.with_overrides(simulation=sim).simulation is sim
    params = FieldParams(preset="solid")
    assert sc.with_overrides(field_params=params).field_params is params
    with pytest.raises(ScenarioError, match=r"^circle-8: simulation.t_max: must be > 0.0"):
        sc.with_overrides(simulation=dataclasses.replace(sc.simulation, t_max=-1.0))
    with pytest.raises(ScenarioError, match="^circle-8: bogus: unknown key; allowed keys here: airframe"):
        sc.with_overrides(bogus=sim)


@pytest.mark.parametrize("name", ["paper-exp1", "paper-exp2+restricted", "paper-exp1+manned+drop30",
                                  "circle-16+weather+lose2", "traffic-30", "swarms-90"])
def test_to_document_parses_back_to_the_scenario(name):
    import dataclasses

    sc = load_scenario(name)
    back = scenario_from_dict(sc.to_document(), name)
    for f in dataclasses.fields(sc):
        if f.name == "uavs":  # circle-N's headings come back within [-360, 360] deg
            for a, b in zip(sc.uavs, back.uavs):
                assert dataclasses.replace(a, heading_deg=0.0) == dataclasses.replace(b, heading_deg=0.0)
                assert (a.heading_deg - b.heading_deg) % 360.0 == pytest.approx(0.0)
        else:
            assert getattr(back, f.name) == getattr(sc, f.name), f.name
    assert sc.with_overrides(simulation={"t_max": sc.simulation.t_max}).digest() == sc.digest()


def test_override_tables_reads_keys_and_values_as_toml():
    from fieldctl.scenario import override_tables

    tables = override_tables(["methods.cbf.look_ahead=4", "simulation.log_every=10", "faults.latency_s=0.5",
                              "envelope.roll_rate_max_deg=60", "methods.cbf.solver=osqp",
                              'methods."field+cbf".eps_abs=1e-6', "name = my run", "faults.latency_s=0.25",
                              'description="a = b"', "field.side_rule=left"])
    assert tables == {"methods": {"cbf": {"look_ahead": 4, "solver": "osqp"}, "field+cbf": {"eps_abs": 1e-6}},
                      "simulation": {"log_every": 10}, "faults": {"latency_s": 0.25},
                      "envelope": {"roll_rate_max_deg": 60}, "name": "my run", "description": "a = b",
                      "field": {"side_rule": "left"}}
    sc = circle_scenario(4).with_overrides(**tables)
    assert sc.simulation.log_every == 10 and sc.faults.latency_s == 0.25 and sc.name == "my run"
    for bad, message in (("nokey", "expected KEY=VALUE"), ("=1", "expected KEY=VALUE"),
                         ("a..b=1", "a..b: not a dotted key"), ("field+cbf.x=1", "not a dotted key")):
        with pytest.raises(ScenarioError, match=message):
            override_tables([bad])
