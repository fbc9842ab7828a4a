"""``fieldctl crosscheck``: every crosscheck of our baselines against its reference, one table each.

:func:`run_checks` flies the cases of the modules of this package and returns one Markdown section
per check (the rows of its ``table`` / ``format_rows``), with a verdict line that says whether the
check's tolerances hold (docs/design.md, "Crosschecks against reference implementations"):

* ``mvp`` against BlueSky (:mod:`comparisons.crosscheck.mvp`): the super conflict (N = 8; the long
  form adds N = 32), the random pairwise encounters (3; long: 200) with their agreement figures,
  and, in the long form, the super conflict under 16 seeded start perturbations;
* ``orca`` against RVO2 (:mod:`comparisons.crosscheck.orca`): recorded frames of RVO2's circle,
  64 agents x 5 frames (long: 64 and 250 agents x 10 frames), holonomic and with the envelope;
* ``tcas`` on the hand-worked encounters (:mod:`comparisons.crosscheck.tcas`);
* ``planners``: ``nlp`` and ``milp`` against the reference optima (:mod:`comparisons.crosscheck.planners`).

The references come from the test extra (``bluesky-simulator``, ``pyrvo``); :func:`missing_references`
names what is not installed so that the command can say so.
"""

from __future__ import annotations

import importlib.util
from dataclasses import dataclass

CHECKS = ("mvp", "orca", "tcas", "planners")
"""The crosschecks, in the order of the report."""

REFERENCES = {"mvp": ("bluesky", "bluesky-simulator"), "orca": ("pyrvo", "pyrvo")}
"""Check -> (module, package) of the reference implementation it needs."""


@dataclass
class Section:
    """One check's part of the report: its title, Markdown table(s) and whether its tolerances hold."""

    check: str
    title: str
    body: str
    ok: bool

    def markdown(self) -> str:
        return f"## {self.title}\n\n{self.body}\n\n**{'PASS' if self.ok else 'FAIL'}**: {self.check}\n"


def missing_references(checks) -> list[str]:
    """The packages (``pip`` names) the ``checks`` need that are not installed."""
    return [pkg for c in checks if c in REFERENCES
            for mod, pkg in [REFERENCES[c]] if importlib.util.find_spec(mod) is None]


def mvp_section(long: bool = False, pairs: int | None = None) -> Section:
    """The ``mvp`` rows: the super conflict, the pairwise encounters, (long) the perturbed ensemble."""
    from . import mvp as xc

    rows = []
    for n in ((8, 32) if long else (8,)):
        rows += xc.crosscheck(n)
    b, o = rows[0], rows[1]  # N = 8: where BlueSky's loop is smooth, the tolerances apply
    ok = (abs(o.heading_dev_max_deg - b.heading_dev_max_deg) <= 10.0
          and max(abs(o.arrival_delay_pct[k] - b.arrival_delay_pct[k]) for k in (0, 1)) <= 3.0
          and o.all_arrived and o.los_pair_time_over_tc <= 2.0 * b.los_pair_time_over_tc)
    body = ["Super conflict (times over T_c = R / V, distances over the zone radius):", "", xc.table(rows)]
    count = pairs if pairs is not None else (200 if long else 3)
    results = xc.pairwise(count)
    for band, what in (("scaled", "our speed band the scaled one of the super conflict (-3/+7 % of cruise)"),
                       ("bluesky", "our speed band BlueSky's speed freedom (-22/+10 %, crosscheck.mvp.BS_FLOWN_BAND)")):
        summary = xc.pairwise_summary(results, band)
        body += ["", f"Random pairwise encounters ({count}), {what}: |ours - BlueSky's| per encounter", "",
                 "| figure | median | max | within tolerance | tolerance |", "|---|---|---|---|---|"]
        for key, label in (("closest_over_r", "closest approach / r_pr"),
                           ("heading_dev_max_deg", "max heading dev [deg]"),
                           ("arrival_delay_pct", "arrival delay [% points]")):
            s = summary[key]
            body.append(f"| {label} | {s['median']:.3g} | {s['max']:.3g} | {100 * s['within']:.1f} % | {s['tol']:g} |")
        body += ["", "| side | encounters with LoS | all arrived | min closest / r_pr | median heading dev [deg] "
                 "| median arrival delay [%] |", "|---|---|---|---|---|---|"]
        for side in ("BlueSky", "ours"):
            s = summary[side]
            body.append(f"| {side} | {s['los']} | {s['arrived']} | {s['closest_min']:.4f} "
                        f"| {s['heading_dev_median']:.1f} | {s['delay_median']:+.2f} |")
        if band == "bluesky":
            # with BlueSky's speed freedom the loops must agree: no more LoS encounters than
            # BlueSky's, every aircraft arrives, heading deviation within 10 deg in 95 % of them
            ok = ok and summary["ours"]["los"] <= summary["BlueSky"]["los"] \
                and summary["ours"]["arrived"] == summary["BlueSky"]["arrived"] == count \
                and summary["heading_dev_max_deg"]["within"] >= 0.95
    if long:
        ens = xc.ensemble(16)
        body += ["", "Super conflict, N = 8, under 16 seeded start perturbations (0.0058 r_pr, 2 deg; the same "
                 "numbers to both sides):", "",
                 "| side | runs | every aircraft arrived | runs with LoS | median max heading dev [deg] |",
                 "|---|---|---|---|---|"]
        for side, e in ens.items():
            body.append(f"| {side} | {e['runs']} | {e['all_arrived']} | {e['los_runs']} "
                        f"| {e['heading_dev_median']:.1f} |")
    return Section("mvp", "mvp against BlueSky (CSTATEBASED + MVP)", "\n".join(body), bool(ok))


def orca_section(long: bool = False) -> Section:
    """The ``orca`` rows; holonomic agents agree to single precision (1e-4 m/s) but float32-ambiguous ones."""
    from . import orca as xc

    rows = []
    for n, frames in (((64, 10), (250, 10)) if long else ((64, 5),)):
        rows += xc.crosscheck(n, frames=frames)
    ok = all(r["max_dv_clear"] <= 1e-4 for r in rows if r["case"] == "holonomic")
    return Section("orca", "orca against RVO2", xc.table(rows), ok)


def tcas_section() -> Section:
    from . import tcas as xc

    rows = xc.tcas_rows()
    return Section("tcas", "tcas on hand-worked encounters", xc.format_rows(rows), all(r.agrees for r in rows))


def planners_section() -> Section:
    from . import planners as xc

    rows = xc.planner_rows()
    return Section("planners", "nlp and milp against reference optima", xc.format_rows(rows), all(r.ok for r in rows))


def run_checks(checks=CHECKS, long: bool = False, progress=None) -> list[Section]:
    """Run ``checks`` (names of :data:`CHECKS`), the short form or the ``long`` one.

    Parameters
    ----------
    checks : sequence of str
        Which crosschecks, in any order (run in the order of :data:`CHECKS`).
    long : bool
        The long form (the benchmark behind the validation table of docs/results.md; about 1.5 h on two
        cores, most of it BlueSky) instead of the short one (a few minutes).
    progress : callable or None
        Called with each check's name before it runs.

    Returns
    -------
    list of Section

    Examples
    --------
    >>> sections = run_checks(["tcas"])  # doctest: +SKIP
    >>> print(sections[0].markdown())    # doctest: +SKIP
    """
    builders = {"mvp": lambda: mvp_section(long), "orca": lambda: orca_section(long), "tcas": tcas_section,
                "planners": planners_section}
    out = []
    for name in CHECKS:
        if name in checks:
            if progress is not None:
                progress(name)
            out.append(builders[name]())
    return out


def report(sections) -> str:
    """The Markdown report of ``sections``: one heading and table(s) per check, a PASS/FAIL line each."""
    lines = ["# Crosschecks against reference implementations", ""]
    lines += [s.markdown() for s in sections]
    return "\n".join(lines)


__all__ = ["CHECKS", "Section", "missing_references", "run_checks", "report"]
