"""The encounter study: P(LoS) and the risk ratio of each method on random encounters.

``fieldctl encounters --n N --method M[,M2] --seed S --out DIR`` calls :func:`run_encounters`,
which samples ``N`` random encounters (pairs, and groups of 3-5 UAVs converging on one region),
flies every method and the unresolved reference ``none`` on the *same* encounters, and writes

* ``DIR/encounters.sqlite``: the store of record (:class:`comparisons.store.ResultStore`), one
  row per encounter per method plus one ``geometry`` row per encounter (its calibration and its
  resolvability), each under the fingerprint of the code that computed it
  (:func:`study_fingerprint`); a killed study resumes and reuses every row stored by the same
  code, recomputes those of other code and says so on stderr (``--force`` recomputes every row,
  ``--rerun-errors`` those that ended in error);
* ``DIR/encounters.csv``: one row per encounter: id, kind, sampled geometry, resolvability, and
  per method (columns ``<method>.<key>``) LoS, LoS pairs and time, closest approach, intrusion
  severity, arrival, envelope violations, filter figures and the error text;
* ``DIR/summary.json`` and ``DIR/summary.md``: per method P(LoS) with a 95 % Wilson interval, the
  risk ratio ``P(LoS | method) / P(LoS | none)`` with a 95 % Katz interval, P(LoS) over the
  resolvable encounters, closest-approach percentiles, errors; the unresolvable encounters are
  counted apart;
* ``DIR/closest_approach.png``: histograms of the closest approach per method.

Encounter model
---------------
The geometry is defined at the closest point of approach (CPA), as in the MIT Lincoln Laboratory
and Eurocontrol encounter models used for ACAS safety studies (Kochenderfer et al., "Airspace
encounter models for estimating collision risk", J. Guid. Control Dyn. 33(2), 2010; the risk
ratio is the ACAS II safety figure of the ICAO/Eurocontrol studies). Per pair
(:func:`sample_encounter`): crossing angle ``U[0, 180] deg`` (random side), horizontal miss
distance at the horizontal CPA ``U[0, 2 r_pr]`` (so that about half would lose separation
unresolved), vertical miss ``U[-h_pr, h_pr]`` in 80 % of the encounters and
``h_pr < |vmd| <= 3 h_pr`` in the rest, time to CPA ``U[15, 40] s`` rounded to the simulation
step (so that :func:`calibrate` reads the flown CPA position at a logged step; the separation
itself is judged in continuous time, so where the CPA falls relative to the steps favours neither
``none`` nor a method), each UAV level in half of the cases and otherwise with a vertical rate uniform within what the
vehicle can hold (:func:`holdable_vertical_rates`). A share of 20 % are multi-UAV encounters:
3-5 UAVs on random tracks (headings uniform in [0, 360) deg) whose positions at the common
reference time lie uniformly in a disc of radius ``2 r_pr`` round one point, with altitude offsets
uniform in ``+-h_pr / 2`` (80 % of the encounters) or ``h_pr / 2 < |dz| <= 1.5 h_pr``, so that
the pairwise vertical misses span the ranges of the pairs.

Rejected draws (:func:`start_rejection`). A draw is redrawn when, on its straight tracks, some
pair of its UAVs (any pair of a multi-UAV group too) starts inside the protection zone or within
a margin of it (horizontal distance below ``2 r_pr`` while vertical below ``2 h_pr`` with the
default ``start_margin_factor = 1``: 6 m and 6 m), or when its time to CPA is shorter than the
time from first sensing to CPA (first sensing: the 3-D distance at most the sensing range, as in
the simulator's neighbour graph; on straight tracks that is a pair within the sensing range
already at t = 0). Without the check, near-parallel crossings and groups with two UAVs on nearly
one heading start in LoS, or with less warning than the design gives. The redraw keeps the kind
(pair or multi, so the multi share holds) and comes from a generator of its own
(``default_rng([seed, i, 7, a])`` for the a-th redraw), so the same seed gives the same
encounters; a first draw that passes is the encounter the unchecked sampler drew. The summary
reports the rejected draws per reason (``rejected_draws``). The accepted set is the model
conditioned on these checks: it has fewer near-parallel pairs and fewer short times to CPA.

Speeds. Every registered go-to-goal method commands one cruise speed
(:func:`fieldctl.guidance.cruise_speed`, 16 m/s in the default band [10, 25] m/s; the field's
``cruise_speed`` defaults to the same value), and the sampled scenarios give no per-UAV cruise
speed, so a UAV started at another speed converges to it within ~5 s and every encounter would be
flown at that speed by the CPA anyway. The encounters are therefore sampled at the cruise speed:
the closure rate varies with the crossing angle (0 to 2 V) but not with a speed draw. Sampling
the speed band is now possible (``UAVSpec.cruise_speed``, :meth:`Scenario.cruise_speeds`, which
every method flies) but not done here.

Back-projection and calibration. Each UAV's start is its CPA position minus its velocity times
the time to CPA, its destination lies ``20 s`` of cruise beyond the CPA along the same line (so
the go-to-goal command flies that line and arrives some 21 s after the CPA), ``t_max`` is the
time to CPA plus 30 s and there is no jitter (:func:`back_project`). A level track at cruise
speed is then flown exactly straight by ``none``. A climbing track is not quite: the vehicle
starts level (the scenario has no initial flight-path angle), and the autopilot's capture of the
climb shifts the track by up to about a metre. ``none`` ignores every neighbour and its
command depends on ``destination - position`` only, so its flight is translation invariant:
:func:`calibrate` flies ``none`` once, measures each UAV's offset from its sampled CPA position at
the time to CPA, and moves the UAV's start and destination back by it. After that ``none``
passes through the sampled CPA positions at the sampled time exactly (to rounding); the shift
stays in the vertical plane of the track, so the heading is untouched.

Resolvability (method-independent)
----------------------------------
An encounter is *resolvable* when some manoeuvre of a tested family is an admissible escape: a
manoeuvre per UAV, flown on the vehicle model of eq. 1 (:class:`fieldctl.vehicle.FixedWing`,
virtual controls kept inside :meth:`~fieldctl.vehicle.FixedWing.rate_bounds`, so the bank,
load-factor and thrust limits hold; speed band, climb and descent rates and the altitude band
checked at every step), that keeps every pair out of LoS over the whole of ``[0, t_max]``,
judged in continuous time inside every step by :func:`fieldctl.separation.segment_approach`
(the function that judges the methods), so a manoeuvre that grazes the zone between two steps is
no escape. Each UAV flies its sampled track until it
first senses another UAV of the encounter (3-D distance below the scenario's sensing range, the
only information any decentralized method of this project has), then turns at the full rate to a
heading change of 0, +-45 or +-90 deg and/or climbs or descends at the full rate to a multiple of
``2 h_pr`` off its track (:func:`escape_search`). The families tried: a vertical fan (UAVs spread by the
order of their CPA altitudes), coordinated turns, one UAV turning, combinations, then the full
product of the 15 per-UAV options for pairs and 280 seeded random assignments for groups. Any
member that succeeds is a certificate (to the interpolation bound of the judge, a few
centimetres), so ``resolvable`` is not claimed wrongly; an encounter for which no member succeeds
is counted as ``unresolvable``, which means *not resolvable by any manoeuvre of the tested family,
checked in continuous time*: an upper bound on the truly unresolvable ones, not a proof that no
escape exists (a cleverer manoeuvre might). The same test with every UAV free to
manoeuvre from t = 0 (full information) gives ``unresolvable_from_start``; an encounter
resolvable with sensing is resolvable from the start (fly the sensing strategy), so that test
runs only on the sensing-unresolvable ones.

Running
-------
Flying one 2-UAV encounter through :func:`comparisons.runner.run_one` costs ~0.5 s (the
simulator's per-step overhead and the metrics' per-step k-d trees dominate), so 10,000 encounters
x 4 methods would take hours on 2 cores. Every method that is not registered as centralized is
decentralized (docs/design.md, "What a method knows"): each UAV acts only on what it senses within
the sensing range. The
study therefore flies a chunk of ~200 encounters as one scenario, each encounter in its own cell
of a square grid whose spacing exceeds twice the farthest a UAV can fly plus the sensing range,
so no UAV ever senses another encounter's UAVs (checked after every flight: a breach re-flies the
chunk one encounter at a time). The runner's :func:`~comparisons.runner.fly` flies the chunk; the
log is cut into one :class:`~fieldctl.simulator.RunLog` per encounter, moved back to the
encounter's own coordinates and cut where its own run would have stopped (all its UAVs arrived,
or its ``t_max``); a test checks that this reproduces stand-alone runs. Centralized methods (a
planner would couple the cells) and chunks whose flight fails are flown one encounter at a time,
so an error is that encounter's own. Compute-time shares are the chunk's times apportioned by UAV
count.

Per-encounter figures (:func:`encounter_metrics`) follow docs/design.md ("Metrics"), in continuous
time: LoS while the horizontal distance is below r_pr and the vertical below h_pr, closest
approach (``min_separation_m``: the smallest horizontal distance while vertically within h_pr;
``min_scaled_separation``: the smallest spheroidal distance over r_pr), LoS time, intrusion
severity, each judged inside every simulation step by :func:`fieldctl.separation.segment_approach`
on the encounter's pairs (:func:`pair_track_approach`, all pairs and steps in one vectorized
call; the study logs every step). The reference ``none`` and every method go through the same
function, so a closest approach between two steps counts the same for all of them. The envelope,
arrival and filter figures come from :mod:`comparisons.metrics` itself. A chunk's log holds many
encounters, so its own ``log.separation`` (the simulator's monitor over the whole chunk) is not
the encounter's; a test checks that the figures agree with :func:`comparisons.metrics.compute_metrics`
of a stand-alone run, whose separation is the simulator's monitor.

Statistics (:func:`summarize`)
------------------------------
P(LoS) = LoS encounters / encounters without error, with the Wilson score interval
(:func:`wilson_interval`). Risk ratio on the encounters both the method and ``none`` flew
without error, with the Katz log interval (:func:`katz_interval`; Katz et al., Biometrics 34,
1978), which treats the two samples as independent and is therefore conservative for these
paired samples. Closest-approach percentiles are empirical quantiles (inverse CDF) over the
encounters without error, an encounter never within h_pr vertically counting as +inf.
"""

from __future__ import annotations

import dataclasses
import json
import math
import sys
import time
from dataclasses import dataclass, replace
from pathlib import Path

import numpy as np

from fieldctl.guidance import cruise_speed
from fieldctl.output import json_safe
from fieldctl.scenario import Scenario

from .. import runner as _runner
from ..methods import get_method
from ..pool import run_tasks
from ..runner import REFERENCE_METHOD
from ..store import (NO_FINGERPRINT, ResultStore, RunRecord, atomic_write_text, machine_info, provenance,
                     software_versions, write_csv_atomic)

# The package's modules, each importing only those above it: sampling (the model and its
# sampler), flights (scenarios, chunks, calibration, per-encounter figures), escapes
# (resolvability), fingerprints, report (statistics and outputs); this module runs the study.
from .sampling import (GEOMETRY, REJECTION_REASONS, Encounter, EncounterError, EncounterModel, context_digest,
                       encounter_template, holdable_vertical_rates, nominal_pair_geometry, sample_encounter,
                       start_rejection)
from .flights import (METHOD_KEYS, _error_metrics, back_project, batch_scenario, calibrate, cell_spacing,
                      encounter_metrics, encounter_scenario, fly_encounters, isolation_margin, pair_track_approach,
                      split_log)
from .flights import BATCH_TIME_LIMIT_PER_ENCOUNTER_S as BATCH_TIME_LIMIT_PER_ENCOUNTER_S
from .flights import Batch as Batch
from .escapes import escape_combos, escape_search
from .escapes import ESCAPE_STAGES as ESCAPE_STAGES
from .escapes import PER_UAV_OPTIONS as PER_UAV_OPTIONS
from .escapes import _witness as _witness
from .fingerprints import STUDY_MODULES, _own_fingerprint, study_fingerprint
from .report import (encounter_table, histogram_figure, katz_interval, rejection_summary, summarize,
                     summary_markdown, wilson_interval)


STORE_NAME = "encounters.sqlite"
CSV_NAME = "encounters.csv"
SUMMARY_JSON = "summary.json"
SUMMARY_MD = "summary.md"
HISTOGRAM_NAME = "closest_approach.png"

GEOMETRY_COLUMNS = ("encounter", "kind", "uav_count", "t_cpa_s", "t_max_s", "crossing_angle_deg",
                    "horizontal_miss_m", "vertical_miss_m", "vertical_rate_max_abs", "calibration_shift_m",
                    "resolvable", "escape", "resolvable_from_start", "escape_from_start", "geometry_error",
                    "rejected_draws", "digest")
"""Leading columns of ``encounters.csv``."""


# --------------------------------------------------------------------------------------------
# worker tasks (top level: the spawn pool pickles them by name)
@dataclass
class _Task:
    """One chunk of one kind; ``fingerprint`` is the one the study's process expects (the worker
    stores the rows under its own, :func:`study_fingerprint`)."""

    kind: str              # GEOMETRY or a method name
    encounters: list
    shifts: list
    seed: int
    model: EncounterModel
    template: Scenario
    fingerprint: str = NO_FINGERPRINT


def _geometry_rows(task: _Task) -> list:
    """Calibration and resolvability of a chunk: ``(encounter, metrics)`` rows."""
    encs = task.encounters
    start = time.perf_counter()
    shifts, error = calibrate(encs, task.template, task.model, task.seed)
    rows = []
    if error is not None:
        for enc in encs:
            rows.append((enc, _geometry_metrics(enc, None, "", "", f"calibration: {error}")))
        return rows
    found = escape_search(encs, shifts, task.template, task.model, task.seed)
    hard = [k for k, lab in enumerate(found) if not lab]
    from_start = [""] * len(encs)
    if hard:
        labels = escape_search([encs[k] for k in hard], [shifts[k] for k in hard], task.template, task.model,
                               task.seed, from_start=True)
        for k, lab in zip(hard, labels):
            from_start[k] = lab
    share = (time.perf_counter() - start) / len(encs)
    for k, enc in enumerate(encs):
        rows.append((enc, _geometry_metrics(enc, shifts[k], found[k], found[k] or from_start[k], None) |
                     {"wall_time_s": share}))
    return rows


def _geometry_metrics(enc, shift, escape, escape_start, error) -> dict:
    return {
        "kind": enc.kind, "uav_count": enc.count, "t_cpa_s": enc.t_cpa, "t_max_s": enc.t_max,
        "crossing_angle_deg": enc.crossing_angle_deg, "horizontal_miss_m": enc.horizontal_miss,
        "vertical_miss_m": enc.vertical_miss,
        "vertical_rate_max_abs": float(np.max(np.abs(enc.velocity[:, 2]))),
        "calibration_shift_m": math.nan if shift is None else float(np.max(np.linalg.norm(shift, axis=1))),
        "shift": None if shift is None else np.asarray(shift, float).tolist(),
        "resolvable": bool(escape), "escape": escape,
        "resolvable_from_start": bool(escape_start), "escape_from_start": escape_start,
        "error": error,
    }


def _method_rows(task: _Task) -> list:
    """One method on a chunk: ``(encounter, metrics)`` rows."""
    figures, _ = fly_encounters(task.encounters, task.shifts, task.kind, task.seed, task.template, task.model)
    return list(zip(task.encounters, figures))


def _execute(task: _Task) -> tuple[str, list, str, dict | None]:
    """Run one task: ``(its kind, [(encounter, metrics), ...], fingerprint, its parts)``, under
    the fingerprint of the code this process runs."""
    fp, parts = _own_fingerprint(task.template, task.kind)
    return task.kind, (_geometry_rows(task) if task.kind == GEOMETRY else _method_rows(task)), fp, parts


def _crash_rows(task: _Task, why: str) -> tuple[str, list, str, dict | None]:
    if task.kind == GEOMETRY:
        rows = [(e, _geometry_metrics(e, None, "", "", why)) for e in task.encounters]
    else:
        rows = [(e, _error_metrics(why)) for e in task.encounters]
    return task.kind, rows, task.fingerprint, None


def _run_tasks(tasks: list, workers: int, sink) -> None:
    """Run ``tasks`` in a spawn pool of ``workers`` (in this process with 1), each result to ``sink``;
    a task whose worker dies gets error rows ("worker crashed"), never a crash of the study
    (:mod:`comparisons.pool`)."""
    if workers <= 1 or len(tasks) <= 1:
        for t in tasks:
            sink(_execute(t))
        return
    run_tasks(_execute, tasks, min(workers, len(tasks)), sink, _crash_rows)


def _chunks(encs: list, size: int) -> list:
    """Encounters in chunks of ``size``, ordered by ``t_max`` so a chunk's flights end together."""
    order = sorted(encs, key=lambda e: (e.t_max, e.index))
    return [order[k:k + size] for k in range(0, len(order), size)]


# --------------------------------------------------------------------------------------------
def run_encounters(n: int, methods: list[str], seed: int, out: Path, workers: int = 2,
                   progress: bool = True, force: bool = False, rerun_errors: bool = False) -> dict:
    """Run the encounter study and write its files (``fieldctl encounters``).

    Parameters
    ----------
    n : int
        Number of encounters (ids 0 ... n - 1; encounter i is the same for every n).
    methods : list of str
        Registered method names (one or several; any registered name, decentralized ones fly in
        chunks, centralized ones one encounter at a time). ``none`` is always added first as the
        reference of the risk ratio.
    seed : int
        Seeds the sampling (encounter i uses ``default_rng([seed, i])``) and every run.
    out : Path
        The study directory: ``encounters.sqlite`` (store of record; a second call resumes and
        reuses every row stored by the same code, see Notes), ``encounters.csv``,
        ``summary.json``, ``summary.md``, ``closest_approach.png`` (written atomically).
    workers : int
        Processes (spawn pool); 1 runs in this process.
    progress : bool
        tqdm progress bars on stderr.
    force : bool
        Recompute every row, even those stored under the current fingerprint (``--force``).
    rerun_errors : bool
        Recompute the stored rows of the current fingerprint that ended in error
        (``--rerun-errors``); a method row skipped for a geometry error is one of them.

    Returns
    -------
    dict
        The summary (``summary.json``): ``methods`` maps each method to its ``n``, ``errors``,
        ``los``, ``p_los``, ``p_los_ci95``, ``risk_ratio``, ``risk_ratio_ci95``, ``n_resolvable``,
        ``p_los_resolvable`` (and its interval), ``los_unresolvable``, ``p_los_pair``,
        ``p_los_multi``, ``closest_approach_m`` and ``closest_approach_scaled`` (p1, p5, p50),
        ``arrived_mean``, ``envelope_violation_encounters``, ``compute_s``; top level ``n``,
        ``pairs``, ``multi``, ``unresolvable`` (not resolvable by any manoeuvre of the tested family,
        checked in continuous time), ``unresolvable_from_start``, ``geometry_errors``,
        ``rejected_draws`` (:func:`rejection_summary`: the sampler's rejected draws per reason),
        ``fingerprints`` (kind -> :func:`study_fingerprint` of this call's rows), the model, the
        scenario's envelope, versions, machine and wall time.

    Raises
    ------
    EncounterError
        A bad ``n``, ``seed`` or ``workers``; :class:`comparisons.methods.UnknownMethodError` for
        an unknown method (both before anything is written).

    Notes
    -----
    A row (an encounter's geometry, or one method on one encounter) is identified by the
    encounter's name and digest, its kind and the seed, and the code that computed it by its
    :func:`study_fingerprint`. A second call reuses a stored row only when both match, and says
    on stderr how many it reuses; a row of another fingerprint (the method, the simulator, the
    metrics, the study's own code or a package changed since), or of none (a store of a study
    that did not fingerprint its rows, or a migrated schema-1 store), is recomputed, and stderr
    says how many and what changed. A row that ended in error is reused like the others unless
    ``rerun_errors``. Rows of other fingerprints are kept in the store; the outputs hold this
    call's.
    """
    return run_study(n, methods, seed, out, workers=workers, progress=progress, force=force,
                     rerun_errors=rerun_errors)


def run_study(n: int, methods: list[str], seed: int, out: Path, workers: int = 2, progress: bool = True,
              model: EncounterModel | None = None, template: Scenario | None = None, force: bool = False,
              rerun_errors: bool = False) -> dict:
    """:func:`run_encounters` with a chosen :class:`EncounterModel` and scenario template."""
    start_wall = time.perf_counter()
    for name, value, lo in (("n", n, 1), ("seed", seed, 0), ("workers", workers, 1)):
        if isinstance(value, bool) or not isinstance(value, int) or value < lo:
            raise EncounterError(f"{name}: must be a whole number >= {lo}, got {value!r}")
    if not methods:
        raise EncounterError("methods: must name at least one method")
    methods = list(dict.fromkeys([REFERENCE_METHOD, *methods]))
    for m in methods:
        get_method(m)
    model = model or EncounterModel()
    template = template or encounter_template(model.dt)
    template = replace(template, simulation=replace(template.simulation, dt=model.dt, log_every=1))
    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    context = context_digest(model, template)
    encs = [sample_encounter(model, template, seed, i, context) for i in range(n)]
    rejections = rejection_summary(encs, model, template)
    prints = {k: study_fingerprint(template, k) for k in (GEOMETRY, *methods)}

    store_path = out / STORE_NAME
    with ResultStore(store_path) as store:
        if store.migrated_rows:
            _runner.notice(f"{store_path}: migrated from store schema 1; its {store.migrated_rows} stored rows "
                            "have no fingerprint and are never reused")
        keys = [(e.name, e.digest, k, seed) for k in (GEOMETRY, *methods) for e in encs]
        pending, chosen = _runner.plan_reuse(keys, lambda key: prints[key[2]], store.stored_fingerprints(), force,
                                             rerun_errors, store_path, noun="rows", match="encounter, kind, seed")
        mismatched = []

        def insert(record: RunRecord) -> None:
            store.insert(record, replace=force or rerun_errors)
            chosen[record.key] = record.store_key
            if record.fingerprint != prints[record.method][0]:
                mismatched.append(record.key)

        def chosen_records() -> dict:
            by_row = {r.store_key: r for r in store.records() if r.seed == seed}
            return {k: by_row[sk] for k, sk in chosen.items() if sk in by_row}

        def run_phase(tasks, desc):
            if not tasks:
                return
            bar = None
            if progress:
                from tqdm import tqdm
                bar = tqdm(total=sum(len(t.encounters) for t in tasks), file=sys.stderr, desc=desc,
                           unit="enc", dynamic_ncols=True)

            def sink(result):
                kind, rows, fp, parts = result
                for enc, metrics in rows:
                    insert(RunRecord(enc.name, enc.digest, kind, seed, metrics,
                                     provenance() | {"fingerprint_parts": parts}, fp))
                if bar is not None:
                    bar.update(len(rows))
                    bar.set_postfix_str(kind, refresh=False)

            try:
                _run_tasks(tasks, workers, sink)
            finally:
                if bar is not None:
                    bar.close()

        geo_pending = [e for e in encs if (e.name, e.digest, GEOMETRY, seed) in pending]
        t_phase = time.perf_counter()
        run_phase([_Task(GEOMETRY, c, [None] * len(c), seed, model, template, prints[GEOMETRY][0])
                   for c in _chunks(geo_pending, model.chunk_size)], "geometry")
        records = chosen_records()
        geo = {e.index: records[(e.name, e.digest, GEOMETRY, seed)].metrics for e in encs}
        geometry_wall = time.perf_counter() - t_phase

        tasks = []
        per_method = {}
        for m in methods:
            todo = [e for e in encs if (e.name, e.digest, m, seed) in pending]
            flyable = [e for e in todo if geo[e.index].get("error") is None]
            per_method[m] = [e for e in todo if geo[e.index].get("error") is not None]
            for c in _chunks(flyable, model.chunk_size):
                tasks.append(_Task(m, c, [np.array(geo[e.index]["shift"], float) for e in c], seed, model, template,
                                   prints[m][0]))
        # methods interleaved chunk by chunk, so a killed study has every method on the early chunks
        tasks.sort(key=lambda t: (min(e.t_max for e in t.encounters), methods.index(t.kind)))
        for m, skipped in per_method.items():
            for e in skipped:
                insert(RunRecord(e.name, e.digest, m, seed, _error_metrics(f"geometry: {geo[e.index]['error']}"),
                                 provenance() | {"fingerprint_parts": prints[m][1]}, prints[m][0]))
        t_phase = time.perf_counter()
        run_phase(tasks, "runs")
        runs_wall = time.perf_counter() - t_phase
        records = chosen_records()
        if mismatched:
            _runner.notice(f"{store_path}: {len(mismatched)} rows were computed by code whose fingerprint differs "
                            "from this process's (a source file changed during the study, or a worker runs other "
                            "code); they are stored under the worker's fingerprint and used, and the next call "
                            "recomputes them")

    table = encounter_table(encs, records, methods, seed)
    columns = list(GEOMETRY_COLUMNS) + [f"{m}.{k}" for m in methods for k in METHOD_KEYS]
    write_csv_atomic(out / CSV_NAME, columns, table)
    summary = summarize(table, methods)
    summary.update({
        "seed": seed, "method_names": methods, "model": dataclasses.asdict(model), "rejected_draws": rejections,
        "scenario": {"protection_radius": template.protection_radius,
                     "protection_height": template.protection_height,
                     "v_min": template.envelope.v_min, "v_max": template.envelope.v_max,
                     "bank_max_deg": template.envelope.bank_max_deg, "cruise_speed": cruise_speed(template),
                     "sensing_range": template.field_params.sensing_range,
                     "vertical_rate_limits_sampled": list(holdable_vertical_rates(template, model))},
        "wall_time_s": time.perf_counter() - start_wall, "workers": workers,
        "timing": {"geometry_wall_s": geometry_wall, "geometry_pending": len(geo_pending), "runs_wall_s": runs_wall,
                   "runs_pending": sum(len(t.encounters) for t in tasks),
                   "geometry_compute_s": float(np.nansum([geo[e.index].get("wall_time_s", math.nan) for e in encs]))},
        "fingerprints": {k: fp for k, (fp, _) in prints.items()},
        "versions": software_versions(), "machine": machine_info(),
        "finished_at": provenance()["finished_at"],
    })
    atomic_write_text(out / SUMMARY_JSON, json.dumps(json_safe(summary), indent=2, allow_nan=False) + "\n")
    atomic_write_text(out / SUMMARY_MD, summary_markdown(summary))
    from fieldctl.plots import save_figure
    save_figure(histogram_figure(table, methods, template.protection_radius), out / HISTOGRAM_NAME)
    return summary


__all__ = ["run_encounters", "run_study", "EncounterModel", "Encounter", "EncounterError", "encounter_template",
           "sample_encounter", "context_digest", "back_project", "encounter_scenario", "batch_scenario", "split_log",
           "calibrate",
           "escape_combos", "escape_search", "encounter_metrics", "fly_encounters", "wilson_interval",
           "katz_interval", "summarize", "encounter_table", "holdable_vertical_rates", "nominal_pair_geometry",
           "cell_spacing", "isolation_margin", "METHOD_KEYS", "GEOMETRY_COLUMNS", "start_rejection",
           "rejection_summary", "pair_track_approach", "REJECTION_REASONS", "study_fingerprint", "STUDY_MODULES"]
