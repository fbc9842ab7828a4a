"""The figures of fieldctl.plots: real PNG files, the field drawn as the equations say, stable names."""

import dataclasses
import os
import subprocess
import sys
import textwrap

import numpy as np
import pytest
from matplotlib.image import imread
from matplotlib.patches import Circle, Polygon
from matplotlib.quiver import Quiver
from PIL import Image

from fieldctl import plots
from fieldctl.field import FieldController
from fieldctl.scenario import load_scenario, scenario_from_dict
from fieldctl.simulator import RunLog, simulate

PNG_MAGIC = b"\x89PNG\r\n\x1a\n"


def short(scenario, t_max):
    return dataclasses.replace(scenario, simulation=dataclasses.replace(scenario.simulation, t_max=t_max))


def fly(scenario, seed=0):
    return simulate(scenario, plots.field_controller_for(scenario), seed=seed, method="field")


def mixed_scenario(side_rule="left", vehicle="fixed-wing", t_max=15.0):
    """Three UAVs, one obstacle of each shape (cylinder lower than the cruise altitude, prism, sphere)."""
    doc = {
        "name": "mixed",
        "vehicle": vehicle,
        "simulation": {"dt": 0.05, "t_max": t_max},
        "field": {"preset": "solid", "side_rule": side_rule, "equilibrium_distance": 8.0},
        "destination": {"center": [400.0, 0.0, 50.0], "radius": 30.0},
        "obstacles": [
            {"type": "cylinder", "center": [120.0, 5.0], "radius": 6.0, "height": 44.0},
            {"type": "prism", "vertices": [[200.0, -20.0], [230.0, -20.0], [230.0, 10.0], [200.0, 10.0]],
             "height": 120.0},
            {"type": "sphere", "center": [300.0, 30.0, 50.0], "radius": 8.0},
        ],
        "uavs": [{"position": [0.0, 0.0, 50.0], "speed": 14.0},
                 {"position": [-10.0, 10.0, 50.0], "speed": 14.0},
                 {"position": [-10.0, -10.0, 50.0], "speed": 14.0}],
    }
    if vehicle == "particle":
        for u in doc["uavs"]:
            u["speed"] = 0.0
    return scenario_from_dict(doc)


def one_obstacle(side_rule):
    """A single tall cylinder at the origin, the destination far east: a flow towards +x."""
    return scenario_from_dict({
        "name": f"one-obstacle-{side_rule}",
        "field": {"preset": "solid", "side_rule": side_rule, "obstacle_range": 40.0, "obstacle_gain": 2.0,
                  "vortex_angle_deg": 30.0, "destination_pull": 1.0, "sensing_range": 60.0},
        "destination": {"center": [500.0, 0.0, 50.0], "radius": 30.0},
        "obstacles": [{"type": "cylinder", "center": [0.0, 0.0], "radius": 6.0, "height": 200.0}],
        "uavs": [{"position": [-150.0, 0.0, 50.0], "speed": 14.0}],
    })


def synthetic_log(states, controls=None, scenario=None, t=None):
    """A RunLog with hand-made states (K, N, 6), for checks against hand-computed values."""
    k, n, _ = states.shape
    if scenario is None:
        scenario = scenario_from_dict({
            "name": "synthetic",
            "destination": {"center": [300.0, 0.0, 50.0], "radius": 30.0},
            "uavs": [{"position": [float(x), float(y), float(h)], "speed": 14.0} for x, y, h in states[0, :, :3]],
        })
    if controls is None:
        controls = np.zeros((k, n, 3))
        controls[:, :, 1] = 1.0
    controls = controls.copy()
    controls[0] = np.nan
    t = np.arange(k) * 0.1 if t is None else t
    nan = np.full((k, n, 3), np.nan)
    return RunLog(scenario=scenario, seed=0, method="hand", t=t, states=states, controls=controls, rates_ref=nan,
                  rates=nan, arrival_time=np.full(n, np.nan), active=np.ones(n, dtype=bool), steps=k - 1,
                  wall_time_s=0.0, controller_time_s=np.zeros(k - 1), filter_time_s=np.zeros(0))


@pytest.fixture(scope="module")
def log_exp2():
    return fly(short(load_scenario("paper-exp2"), 15.0))


@pytest.fixture(scope="module")
def log_mixed():
    return fly(mixed_scenario())


def assert_real_png(path, min_bytes=8000):
    data = path.read_bytes()
    assert data[:8] == PNG_MAGIC, f"{path.name} is not a PNG"
    assert len(data) > min_bytes, f"{path.name} is suspiciously small ({len(data)} bytes)"
    img = imread(path)
    assert img.ndim == 3 and img.shape[0] > 200 and img.shape[1] > 300
    rgb = img[..., :3]
    assert rgb.std() > 0.03, f"{path.name} is nearly uniform"
    drawn = np.mean(np.any(rgb < 0.9, axis=2))
    assert drawn > 0.01, f"{path.name} is nearly blank ({drawn:.3%} drawn)"


FIGURES = [plots.plot_field, plots.plot_trajectories_2d, plots.plot_trajectories_3d, plots.plot_speed,
           plots.plot_heading, plots.plot_separation, plots.plot_bank, plots.plot_climb_rate, plots.plot_summary]


@pytest.mark.parametrize("make", FIGURES, ids=lambda f: f.__name__)
def test_each_figure_is_a_real_png(make, log_mixed, tmp_path):
    path = plots.save_figure(make(log_mixed), tmp_path / f"{make.__name__}.png")
    assert_real_png(path)
    assert [p.name for p in tmp_path.iterdir()] == [path.name]  # no temporary file left behind


def quivers(fig):
    return {ax.get_title().split(" ")[0]: c for ax in fig.axes for c in ax.collections if isinstance(c, Quiver)}


def test_destination_forces_hand_computed():
    sc = one_obstacle("none")
    grid = plots.field_vectors(sc, 50.0, [-200.0, 500.0], [0.0, 300.0])
    # constant pull P = 1 N towards (500, 0, 50) (eqs. 10-14)
    np.testing.assert_allclose(grid.destination[0, 0], [1.0, 0.0, 0.0], atol=1e-12)  # (-200, 0)
    np.testing.assert_allclose(grid.destination[1, 1], [0.0, -1.0, 0.0], atol=1e-12)  # (500, 300)
    d = np.array([700.0, -300.0]) / np.hypot(700.0, 300.0)  # from (-200, 300) to (500, 0)
    np.testing.assert_allclose(grid.destination[1, 0, :2], d, atol=1e-12)
    # beyond the obstacle's range there is no repulsion
    np.testing.assert_allclose(grid.obstacle[0, 0], 0.0, atol=1e-12)


@pytest.mark.parametrize("rule, expected", [("none", (-1.0, 0.0)),
                                            ("left", (-np.cos(np.radians(30)), np.sin(np.radians(30)))),
                                            ("right", (-np.cos(np.radians(30)), -np.sin(np.radians(30))))])
def test_obstacle_repulsion_and_vortex_hand_computed(rule, expected):
    sc = one_obstacle(rule)
    # 30 m west of the boundary: outward normal (-1, 0); d = 30 >= d0 / 2, so the whole vortex angle
    # delta = 30 deg applies (eq. 18): clockwise for the left-side rule, counter-clockwise for the right.
    grid = plots.field_vectors(sc, 50.0, [-36.0], [0.0])
    f = grid.obstacle[0, 0]
    magnitude = 2.0 * 1.0 * (40.0 / 30.0 - 1.0)  # gain P (d0 / d - 1)
    np.testing.assert_allclose(f[:2], magnitude * np.array(expected), atol=1e-9)
    assert f[2] == pytest.approx(0.0, abs=1e-12)


@pytest.mark.parametrize("rule, sign", [("left", 1.0), ("right", -1.0), ("none", 0.0)])
def test_field_quiver_west_side_arrows_follow_the_side_rule(rule, sign):
    sc = one_obstacle(rule)
    fig = plots.plot_field(sc, altitude=50.0, zoom_points=23)
    q = quivers(fig)["O0"]  # obstacles numbered from 0, as obstacles[k] and the barrier names
    xy = q.get_offsets()
    u, v = np.asarray(q.U), np.asarray(q.V)
    np.testing.assert_allclose(np.hypot(u, v), 1.0, atol=1e-9)  # unit arrows
    west = (xy[:, 0] < -6.0) & (np.abs(xy[:, 1]) < 1e-6)
    assert np.count_nonzero(west) >= 5
    assert np.all(u[west] < 0.0)  # repulsion pushes back upstream...
    if sign == 0.0:
        np.testing.assert_allclose(v[west], 0.0, atol=1e-9)
    else:
        assert np.all(np.sign(v[west]) == sign)  # ...and turned north (left) or south (right)
    # every arrow is the direction of FieldController.obstacle_forces at its grid point
    ctrl = plots.field_controller_for(sc)
    pts = np.column_stack((xy, np.full(len(xy), 50.0)))
    f = ctrl.obstacle_forces(pts, sc.obstacles, 0.0)[:, :2]
    np.testing.assert_allclose(np.column_stack((u, v)), f / np.linalg.norm(f, axis=1, keepdims=True), atol=1e-9)


def test_overview_arrows_point_at_the_destination_away_from_obstacles():
    sc = one_obstacle("left")
    fig = plots.plot_field(sc, altitude=50.0)
    q = quivers(fig)[sc.name + ":"]
    xy = q.get_offsets()
    u, v = np.asarray(q.U), np.asarray(q.V)
    far = np.hypot(xy[:, 0], xy[:, 1]) > 6.0 + 40.0  # outside the obstacle's influence range
    assert np.count_nonzero(far) > 50
    to_dest = np.array([500.0, 0.0]) - xy[far]
    np.testing.assert_allclose(np.column_stack((u[far], v[far])),
                               to_dest / np.linalg.norm(to_dest, axis=1, keepdims=True), atol=1e-9)


def test_field_vectors_are_the_controllers_forces():
    sc = load_scenario("paper-exp3")
    ctrl = FieldController(sc.field_params, sc.protection_radius, sc.protection_height,
                           (sc.envelope.v_min, sc.envelope.v_max), mass=sc.airframe.mass)
    xs, ys = np.linspace(300.0, 420.0, 7), np.linspace(-40.0, 40.0, 5)
    grid = plots.field_vectors(sc, 50.0, xs, ys, ctrl)
    gx, gy = np.meshgrid(xs, ys)
    pts = np.column_stack((gx.ravel(), gy.ravel(), np.full(gx.size, 50.0)))
    dest = np.tile(sc.destination.center, (len(pts), 1))
    expect = ctrl.obstacle_forces(pts, sc.obstacles, 0.0) + ctrl.destination_forces(pts, dest, np.zeros(len(pts), bool))
    np.testing.assert_allclose(grid.total.reshape(-1, 3), expect, atol=1e-12)
    # exp3's first obstacle (44 m) lies below the 50 m grid: its repulsion also pushes up
    assert np.max(grid.obstacle[..., 2]) > 0.0


def test_trajectory_map_draws_true_shapes_and_heights(log_mixed):
    fig = plots.plot_trajectories_2d(log_mixed)
    ax = fig.axes[0]
    circles = [p for p in ax.patches if isinstance(p, Circle)]
    polys = [p for p in ax.patches if isinstance(p, Polygon)]
    radii = sorted(round(c.get_radius(), 6) for c in circles)
    assert radii == [6.0, 8.0, 30.0]  # cylinder, sphere footprint, destination zone
    assert len(polys) == 1
    np.testing.assert_allclose(polys[0].get_xy()[:4], [[200, -20], [230, -20], [230, 10], [200, 10]])
    low = next(c for c in circles if c.get_radius() == 6.0)
    assert low.get_hatch() == "///"  # lower than the cruise altitude: the swarm may overfly it
    labels = " ".join(t.get_text() for t in ax.texts)
    assert "O0: height 44 m" in labels and "O1: height 120 m" in labels and "O2: sphere" in labels
    assert ax.get_aspect() == 1.0


def line_by_label(ax, start):
    return next(ln for ln in ax.get_lines() if ln.get_label().startswith(start))


def test_time_series_hand_computed():
    k = 5
    s = np.zeros((k, 2, 6))
    s[:, 0, :3] = [0.0, 0.0, 50.0]
    s[:, 1, :3] = [30.0, 0.0, 50.0]
    s[:, :, 3] = 10.0
    s[:, :, 4] = np.arcsin(0.2)  # climb rate V sin(gamma) = 2 m/s
    s[:, 0, 5] = np.radians([170.0, 179.0, -172.0, -165.0, -160.0])  # crosses +-180: unwraps to 188, 195, 200
    c = np.zeros((k, 2, 3))
    c[:, :, 0] = 0.1
    log = synthetic_log(s, c)
    # UAVs numbered as the trajectory CSV's ``uav`` column: from 0
    heading = line_by_label(plots.plot_heading(log).axes[0], "UAV 0")
    np.testing.assert_allclose(heading.get_ydata(), [170.0, 179.0, 188.0, 195.0, 200.0], atol=1e-9)
    climb = line_by_label(plots.plot_climb_rate(log).axes[0], "UAV 1")
    np.testing.assert_allclose(climb.get_ydata(), 2.0, atol=1e-12)
    bank = line_by_label(plots.plot_bank(log).axes[0], "UAV 0")
    np.testing.assert_allclose(bank.get_ydata(), np.degrees(0.1), atol=1e-12)  # row 0 (NaN) dropped
    ax = plots.plot_speed(log).axes[0]
    dashed = sorted(ln.get_ydata()[0] for ln in ax.get_lines() if ln.get_linestyle() == "--")
    assert dashed == [log.scenario.envelope.v_min, log.scenario.envelope.v_max]


def test_separation_counts_only_pairs_within_h_pr_vertically():
    # A-B: 5 m apart at one level; A-C: 1 m apart horizontally but 10 m apart vertically (no LoS)
    s = np.zeros((3, 3, 6))
    s[:, 0, :3] = [0.0, 0.0, 50.0]
    s[:, 1, :3] = [3.0, 4.0, 50.0]
    s[:, 2, :3] = [1.0, 0.0, 60.0]
    s[:, :, 3] = 14.0
    log = synthetic_log(s)
    t, pairs, dh, dv = plots.pair_distances(log)
    np.testing.assert_allclose(dh[0], [5.0, 1.0, np.hypot(2.0, 4.0)])
    np.testing.assert_allclose(dv[0], [0.0, 10.0, 10.0])
    ax = plots.plot_separation(log).axes[0]
    np.testing.assert_allclose(line_by_label(ax, "closest pair").get_ydata(), 5.0)
    r_pr = [ln for ln in ax.get_lines() if ln.get_linestyle() == ":" and ln.get_ydata()[0] == 3.0]
    assert len(r_pr) == 1  # the protection radius, dotted as in the paper's panel (d)
    _, near, level = plots.nearest_neighbour_distances(log)
    np.testing.assert_allclose(near[0], [1.0, np.hypot(2.0, 4.0), 1.0])
    np.testing.assert_allclose(level, 5.0)


def test_closest_level_pair_is_exact_against_all_pairs():
    from scipy.spatial import cKDTree
    from scipy.spatial.distance import pdist

    rng = np.random.default_rng(3)
    for _ in range(5):
        pos = np.column_stack((rng.uniform(0, 200, 400), rng.uniform(0, 200, 400), rng.uniform(0, 60, 400)))
        got = plots._closest_level_pair(cKDTree(pos[:, :2]), pos, 3.0)
        dh, dv = pdist(pos[:, :2]), pdist(pos[:, 2:])
        assert got == pytest.approx(dh[dv < 3.0].min(), rel=1e-12)


def test_large_swarm_uses_bands_and_nearest_neighbours(tmp_path):
    sc = short(load_scenario("circle-40"), 4.0)
    log = fly(sc)
    ax = plots.plot_separation(log).axes[0]
    labels = [t.get_text() for t in ax.get_legend().get_texts()]
    assert any(lb.startswith("nearest neighbour") for lb in labels)
    assert not any(lb.startswith("each pair") for lb in labels)
    ax = plots.plot_speed(log).axes[0]
    assert not any(ln.get_label().startswith("UAV") for ln in ax.get_lines())
    assert any(ln.get_label().startswith("median of 40") for ln in ax.get_lines())
    assert_real_png(plots.save_figure(plots.plot_summary(log), tmp_path / "summary.png"))


def margin_series(log):
    """The margins the command line passes (comparisons.metrics.margin_series), over their ranges."""
    from comparisons.metrics import MARGIN_UNITS, margin_ranges
    from comparisons.metrics import margin_series as series

    return plots.MarginSeries(log.t, series(log), margin_ranges(log), MARGIN_UNITS)


def test_save_run_figures_writes_the_documented_names(log_exp2, tmp_path):
    files = plots.save_run_figures(log_exp2, tmp_path, animate=True, max_frames=8, margins=margin_series(log_exp2))
    expected = [name for key, name in plots.FIGURE_FILES.items() if key != "filter_activity"]  # field: no filter
    assert [p.name for p in files] == expected
    assert sorted(p.name for p in tmp_path.iterdir()) == sorted(expected)  # nothing else, no temporaries
    for p in files[:-1]:
        assert_real_png(p)
    gif = Image.open(files[-1])
    assert gif.format == "GIF"
    assert gif.n_frames == len(plots._decimate(len(log_exp2.t), 8))
    # files get the usual permissions, as a file opened for writing would
    ref = tmp_path / "reference"
    ref.write_bytes(b"")
    assert (files[0].stat().st_mode & 0o777) == (ref.stat().st_mode & 0o777)


def test_bad_arguments_name_the_parameter_and_range(log_mixed, tmp_path):
    with pytest.raises(ValueError, match=r"max_frames must be between 2 and 500, got 1"):
        plots.animate_flight(log_mixed, tmp_path / "a.gif", max_frames=1)
    with pytest.raises(ValueError, match=r"zoom_points must be between 4 and 200"):
        plots.plot_field(log_mixed, zoom_points=2)
    assert list(tmp_path.iterdir()) == []


def test_particle_runs_have_no_bank_figure(tmp_path):
    log = fly(mixed_scenario(vehicle="particle", t_max=5.0))
    with pytest.raises(ValueError, match="no bank angle"):
        plots.plot_bank(log)
    names = [p.name for p in plots.save_run_figures(log, tmp_path)]
    assert "bank.png" not in names and "speed.png" in names and "flight.gif" not in names


def test_import_leaves_the_users_backend_and_pyplot_alone(tmp_path):
    # fieldctl.plots draws on its own Agg canvases: it neither switches the user's backend (here svg)
    # nor imports pyplot. (The simulator does, through python-control, so the log here is hand-made.)
    code = textwrap.dedent(f"""
        import sys, types, matplotlib
        import numpy as np
        from fieldctl import plots
        from fieldctl.scenario import load_scenario
        sc = load_scenario("paper-exp1")
        states = np.zeros((20, sc.count, 6))
        states[:, :, :3] = [u.position for u in sc.uavs]
        states[:, :, 3] = np.linspace(12.0, 18.0, 20)[:, None]
        log = types.SimpleNamespace(scenario=sc, t=np.arange(20) * 0.5, states=states, method="hand", seed=0,
                                    arrival_time=np.full(sc.count, np.nan), active=np.ones(sc.count, bool))
        plots.save_figure(plots.plot_speed(log), {str(tmp_path / 'speed.png')!r})
        print(matplotlib.get_backend(), 'matplotlib.pyplot' in sys.modules)
    """)
    env = dict(os.environ, MPLBACKEND="svg")
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, env=env, timeout=60)
    assert out.returncode == 0, out.stderr
    assert out.stdout.split() == ["svg", "False"]
    assert_real_png(tmp_path / "speed.png", min_bytes=5000)


# ---------------------------------------------------------------------------------------------
# margins.png, UAV and obstacle names, moving obstacles, field.png only for the field (issue 17)
def visible_axes(fig):
    return [ax for ax in fig.axes if ax.axison]


def test_margins_figure_one_panel_per_limit_tightest_uav_highlighted(tmp_path):
    t = np.linspace(0.0, 10.0, 101)
    a = np.full((101, 3), 0.5)
    a[60, 2] = -0.2  # UAV 2 goes beyond the limit once
    b = np.tile([0.9, 0.05, 0.4], (101, 1))
    b[:10, 0] = np.nan  # UAV 0 not flying at first
    margins = {"v_min": a, "bank": None, "separation": b}
    fig = plots.plot_margins(t, margins, {"v_min": 10.0, "separation": 3.0}, {"v_min": "m/s", "separation": "m"})
    axes = visible_axes(fig)
    assert len(axes) == 2  # the limit that does not apply has no panel
    assert plots.tightest_uavs(margins) == {"v_min": (2, -0.2), "separation": (1, 0.05)}
    for ax, uav in zip(axes, (2, 1)):
        tight = [ln for ln in ax.get_lines() if ln.get_label().startswith("UAV ")]
        assert [ln.get_label().split(":")[0] for ln in tight] == [f"UAV {uav}"]
        assert np.nanmin(tight[0].get_ydata()) == pytest.approx(plots.tightest_uavs(margins)[
            "v_min" if uav == 2 else "separation"][1])
        assert ax.get_ylim()[0] < 0.0  # the violated region is in view
    assert "= -2 m/s" in axes[0].get_legend().get_texts()[1].get_text()  # the minimum in the limit's units
    assert_real_png(plots.save_figure(fig, tmp_path / "margins.png"))
    with pytest.raises(ValueError, match="no limit applies"):
        plots.plot_margins(t, {"bank": None})


def test_margins_from_a_run_every_applicable_limit(log_mixed, tmp_path):
    series = margin_series(log_mixed)
    applicable = [lim for lim, m in series.margins.items() if m is not None]
    assert "separation" in applicable and "obstacle" in applicable and "v_min" in applicable
    files = plots.save_run_figures(log_mixed, tmp_path, margins=series)
    assert "margins.png" in [f.name for f in files]
    fig = plots.plot_margins(series.t, series.margins, series.ranges, series.units)
    assert len(visible_axes(fig)) == len(applicable)
    # the separation margin: nearest neighbour within h_pr vertically, horizontal distance over
    # r_pr, minus 1 (capped at MARGIN_SERIES_REACH - 1), at every sample; as the metric, never below it
    from comparisons.metrics import MARGIN_SERIES_REACH, compute_metrics

    sc = log_mixed.scenario
    r_pr, h_pr = sc.protection_radius, sc.protection_height
    for k in (0, len(log_mixed.t) // 2):
        s = log_mixed.states[k]
        d = np.hypot(*(s[:, None, :2] - s[None, :, :2]).transpose(2, 0, 1))
        d[np.abs(s[:, None, 2] - s[None, :, 2]) >= h_pr] = np.inf
        np.fill_diagonal(d, np.inf)
        want = np.minimum(d.min(axis=1) / r_pr - 1.0, MARGIN_SERIES_REACH - 1.0)
        np.testing.assert_allclose(series.margins["separation"][k], want)
    m = compute_metrics(log_mixed)
    assert np.nanmin(series.margins["separation"]) >= m["margin_separation_min_norm"] - 1e-9


def test_uavs_numbered_from_0_as_in_the_csv(log_mixed):
    for make in (plots.plot_trajectories_2d, plots.plot_speed):
        labels = [ln.get_label() for ax in make(log_mixed).axes for ln in ax.get_lines()]
        assert "UAV 0" in labels and "UAV 2" in labels and "UAV 3" not in labels
    labels = [ln.get_label() for ln in plots.plot_trajectories_3d(log_mixed).axes[0].get_lines()]
    assert "UAV 0" in labels and "UAV 3" not in labels


def intruder_scenario():
    """Two UAVs flying east over 0..120 m; a labelled static obstacle and a manned intruder whose
    track runs from 3 km south to 3 km north of the flight."""
    return scenario_from_dict({
        "name": "intruder",
        "simulation": {"dt": 0.05, "t_max": 8.0},
        "destination": {"center": [400.0, 0.0, 50.0], "radius": 30.0},
        "obstacles": [
            {"type": "cylinder", "center": [60.0, 40.0], "radius": 5.0, "height": 200.0, "label": "tower"},
            {"type": "cylinder", "center": [60.0, -3000.0], "radius": 10.0, "height": 60.0, "base": 40.0,
             "velocity": [0.0, 750.0], "label": "manned-0"},
        ],
        "uavs": [{"position": [0.0, 0.0, 50.0], "speed": 14.0}, {"position": [0.0, 15.0, 50.0], "speed": 14.0}],
    })


def test_moving_obstacle_is_a_track_that_does_not_stretch_the_axes():
    log = fly(intruder_scenario())
    xy = log.states[:, :, :2].reshape(-1, 2)
    lo, hi = xy.min(axis=0), np.maximum(xy.max(axis=0), [400.0 + 30.0, 40.0 + 5.0])  # destination, tower
    lo = np.minimum(lo, [-10.0, -30.0])
    span = hi - lo
    ax = plots.plot_trajectories_2d(log).axes[0]
    x0, x1 = ax.get_xlim()
    y0, y1 = ax.get_ylim()
    assert lo[0] - 0.25 * span[0] <= x0 and x1 <= hi[0] + 0.25 * span[0]
    assert y1 - y0 <= max(1.5 * span[1], 0.25 * (x1 - x0)) + 1.0  # not 6 km for the intruder
    texts = " ".join(t.get_text() for t in ax.texts)
    assert "tower: height 200 m" in texts and "manned-0: t = " in texts  # labels used
    track = line_by_label(ax, "manned-0: track")
    assert np.all((track.get_xdata() >= x0) & (track.get_xdata() <= x1))
    assert np.all((track.get_ydata() >= y0 - 1e-9) & (track.get_ydata() <= y1 + 1e-9))
    assert not any(isinstance(p, Circle) and p.get_radius() == 10.0 for p in ax.patches)  # no t = 0 cylinder
    ax3 = plots.plot_trajectories_3d(log).axes[0]
    assert ax3.get_ylim()[1] - ax3.get_ylim()[0] < 1000.0
    texts3 = " ".join(t.get_text() for t in ax3.texts)
    assert "tower: height 200 m" in texts3 and "manned-0" in texts3


def test_field_png_only_for_methods_that_fly_the_field(log_mixed, tmp_path):
    assert plots.uses_field("field") and plots.uses_field("field+cbf")
    assert not plots.uses_field("mvp") and not plots.uses_field("cbf")
    names = [p.name for p in plots.save_run_figures(dataclasses.replace(log_mixed, method="mvp"), tmp_path / "a")]
    assert "field.png" not in names and "trajectories_2d.png" in names
    names = [p.name for p in plots.save_run_figures(log_mixed, tmp_path / "b", field=False)]
    assert "field.png" not in names


def test_cli_plot_writes_margins_and_no_field_for_mvp(tmp_path, capsys):
    from fieldctl.cli import main

    out = tmp_path / "mvp"
    assert main(["run", "paper-exp1+manned", "--method", "mvp", "--out", str(out), "--plot",
                 "--set", "simulation.t_max=4"]) == 0
    names = {p.name for p in out.iterdir()}
    assert "margins.png" in names and "field.png" not in names and "trajectories_2d.png" in names
    assert_real_png(out / "margins.png")
