"""Methods from outside the package: ``package.module:factory`` names and ``fieldctl.methods`` entry points."""

import csv
import os
import subprocess
import sys
import textwrap

import pytest

PLUGIN = textwrap.dedent('''
    """A method defined outside fieldctl: the field, slowed to 90 % of its command."""

    from comparisons.methods import build_method


    class Slowed:
        def __init__(self, inner):
            self.inner = inner

        def reset(self, scenario, rng):
            self.inner.reset(scenario, rng)

        def command(self, view):
            return 0.9 * self.inner.command(view)


    def build(scenario, seed=0):
        """the field at 90 % of its commanded velocity (a plugin)"""
        controller, _ = build_method("field", scenario, seed)
        return Slowed(controller), None


    not_callable = 3
''')


@pytest.fixture(scope="module")
def plugin_path(tmp_path_factory):
    root = tmp_path_factory.mktemp("plugins")
    (root / "slowed_field.py").write_text(PLUGIN)
    # an installed distribution with an entry point, as pip would leave it on the path
    dist = root / "slowed_field-0.1.dist-info"
    dist.mkdir()
    (dist / "METADATA").write_text("Metadata-Version: 2.1\nName: slowed-field\nVersion: 0.1\n")
    (dist / "entry_points.txt").write_text("[fieldctl.methods]\nslowed = slowed_field:build\n"
                                           "broken = no_such_module_here:build\n")
    return root


def fieldctl(plugin_path, *args):
    env = dict(os.environ, MPLBACKEND="Agg",
               PYTHONPATH=os.pathsep.join([str(plugin_path), os.environ.get("PYTHONPATH", "")]))
    return subprocess.run([sys.executable, "-m", "fieldctl.cli", *args], capture_output=True, text=True, env=env,
                          timeout=300)


# the same package named both ways: by module and factory, and by its installed entry point
SPELLINGS = ["slowed_field:build", "slowed"]


@pytest.mark.parametrize("method", SPELLINGS)
def test_a_plugin_runs_through_run_and_a_process_pool(plugin_path, tmp_path, method):
    r = fieldctl(plugin_path, "run", "circle-4", "--method", method, "--out", str(tmp_path / "one"))
    assert r.returncode == 0, r.stderr
    assert method in r.stdout
    out = tmp_path / "grid"
    r = fieldctl(plugin_path, "compare", "--scenarios", "circle-4", "--methods", f"field,{method}",
                 "--seeds", "2", "--workers", "2", "--out", str(out), "--no-progress")
    assert r.returncode == 0, r.stderr
    rows = list(csv.DictReader(open(out / "results.csv")))
    plugin_rows = [row for row in rows if row["method"] == method]
    assert len(plugin_rows) == 2 and all(not row["error"] for row in plugin_rows)
    field_time = [float(row["time_to_destination_s"]) for row in rows if row["method"] == "field"]
    slowed_time = [float(row["time_to_destination_s"]) for row in plugin_rows]
    assert min(slowed_time) > max(field_time)  # it really flew the plugin: slower to the antipode
    assert method in (out / "table.md").read_text()


def test_an_entry_point_registers_a_method_by_its_name(plugin_path, tmp_path):
    r = fieldctl(plugin_path, "methods")
    assert r.returncode == 0, r.stderr
    assert "slowed" in r.stdout and "the field at 90 % of its commanded velocity" in r.stdout
    r = fieldctl(plugin_path, "run", "circle-4", "--method", "slowed", "--out", str(tmp_path / "ep"))
    assert r.returncode == 0, r.stderr


@pytest.mark.parametrize("name, message", [
    ("no_such_plugin_module:build", "cannot import module 'no_such_plugin_module'"),
    ("slowed_field:nothere", "module 'slowed_field' has no 'nothere'"),
    ("slowed_field:not_callable", "is not callable"),
    ("broken", "could not be loaded: entry point 'no_such_module_here:build'"),
])
def test_a_plugin_that_does_not_load_is_a_clear_error(plugin_path, tmp_path, name, message):
    r = fieldctl(plugin_path, "run", "circle-4", "--method", name, "--out", str(tmp_path / "x"))
    assert r.returncode == 2
    assert message in r.stderr and "Traceback" not in r.stderr
    assert not (tmp_path / "x").exists()


def test_a_plugin_runs_on_a_dask_cluster(plugin_path, tmp_path, monkeypatch, method="slowed"):
    # (by its entry-point name: the module:factory spelling resolves to the same factory, above)
    # worker processes of a local cluster, spawned with the plugin on their path, as on a real
    # cluster whose workers have the user's package installed; the client is the command line
    distributed = pytest.importorskip("distributed")
    # (multiprocessing's spawn gives a worker its parent's sys.path, not PYTHONPATH)
    monkeypatch.syspath_prepend(str(plugin_path))
    out = tmp_path / "dask"
    with distributed.LocalCluster(n_workers=1, threads_per_worker=1, processes=True,
                                  dashboard_address=None) as cluster:
        r = fieldctl(plugin_path, "compare", "--scenarios", "circle-4", "--methods", f"field,{method}",
                     "--seeds", "1", "--scheduler", cluster.scheduler_address, "--out", str(out), "--no-progress")
    assert r.returncode == 0, r.stderr
    rows = {row["method"]: row for row in csv.DictReader(open(out / "results.csv"))}
    assert not rows[method]["error"], rows[method]["error"]
    assert float(rows[method]["time_to_destination_s"]) > float(rows["field"]["time_to_destination_s"])
