"""The study's fingerprints: the code that computed a geometry row or a method row.

:data:`STUDY_MODULES` (the study's own code, followed through its imports) and
:func:`study_fingerprint`, which extends the runner's fingerprint of ``none`` (geometry rows)
or of the method (method rows) with the study's sources, and :func:`_own_fingerprint`, the
worker's view of it.
"""

from __future__ import annotations

import hashlib
import json

from fieldctl.scenario import Scenario

from .. import runner as _runner
from ..runner import REFERENCE_METHOD
from ..store import NO_FINGERPRINT
from .sampling import GEOMETRY


STUDY_MODULES = ("comparisons.encounters",)
"""The study's own code (sampling, calibration, resolvability, chunking, cutting and judging the
logs), part of every row's fingerprint with every module of this project it imports
(:func:`comparisons.runner.source_modules`)."""


def study_fingerprint(template: Scenario, kind: str) -> tuple[str, dict]:
    """``(fingerprint, parts)`` of the code that computes a study row of ``kind`` in this process.

    Parameters
    ----------
    template : Scenario
        The study's scenario template (its ``[methods.*]`` options are part of the fingerprint).
    kind : str
        :data:`GEOMETRY` or a registered method name.

    Returns
    -------
    tuple of (str, dict)
        A 16-hex-digit SHA-256 and the JSON-ready parts it hashes.

    Notes
    -----
    A geometry row is the fingerprint of ``none`` (:func:`comparisons.runner.fingerprint`:
    :func:`calibrate` flies it) with the sources of :data:`STUDY_MODULES`. A method row is the
    method's runner fingerprint with the sources of the geometry row and the geometry row's
    fingerprint (``geometry``): a method is flown from the calibrated starts, so a change of the
    geometry's code recomputes the method rows too. ``runner_fingerprint`` keeps the runner's
    own digest, so every change the runner sees changes the study's fingerprint.
    """
    base = REFERENCE_METHOD if kind == GEOMETRY else kind
    fp, parts = _runner.fingerprint(template, base)
    parts = dict(parts)
    sources = dict(parts.get("sources") or {})
    if kind == GEOMETRY:
        sources.update({name: _runner.module_hash(name, path)
                        for name, path in sorted(_runner.source_modules(STUDY_MODULES).items())})
        parts.update(sources=dict(sorted(sources.items())), kind=GEOMETRY, runner_fingerprint=fp)
    else:
        geo_fp, geo_parts = study_fingerprint(template, GEOMETRY)
        sources.update(geo_parts.get("sources") or {})
        parts.update(sources=dict(sorted(sources.items())), kind="method", runner_fingerprint=fp, geometry=geo_fp)
    blob = json.dumps(parts, sort_keys=True, default=str).encode()
    return hashlib.sha256(blob).hexdigest()[:16], parts


def _own_fingerprint(template: Scenario, kind: str) -> tuple[str, dict | None]:
    """This process's :func:`study_fingerprint`, or :data:`NO_FINGERPRINT` when it cannot tell
    (the row is then never reused)."""
    try:
        return study_fingerprint(template, kind)
    except Exception:
        return NO_FINGERPRINT, None
