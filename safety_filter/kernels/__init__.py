"""Compiled kernels of the safety filter (numba): the rows of every UAV's QP, its solution and its report.

The filter's per-step work is a few dozen small operations per UAV. Written as numpy array
passes it costs a fixed 1-2 ms per step whatever the swarm size (some hundred calls of a few
microseconds each), several times the OSQP solves it feeds at 8 UAVs; here each stage is one
compiled loop over the UAVs (or the sensing edges), so the overhead scales with the work.

* :mod:`.params`: the named structures the kernels take (numba typed named tuples): the
  parameters (:class:`RowParams`, :class:`EnvelopeBounds`, :class:`QPParams`,
  :class:`SettleParams`), the step's inputs (:class:`UavInputs`, :class:`Messages`,
  :class:`Solutions`, :class:`Fallback`) and the filter's scratch (:class:`Scratch`, in groups:
  :class:`UavScratch`, :class:`RowScratch`, :class:`EdgeScratch`, :class:`QPScratch`,
  :class:`ReportScratch`);
* :mod:`.barrier`: :func:`cone_row` is the collision-cone barrier (C3BF) of
  :func:`safety_filter.barriers.collision_cone`, for one pair, and :func:`envelope_row` the
  envelope barriers of :mod:`safety_filter.barriers` for one UAV (the functions there are
  their array forms: one implementation of each barrier); :func:`turn_row` the common-turn
  certificate; :func:`frames` the velocity frames;
* :mod:`.rows`: :func:`uav_rows` writes the envelope rows and the separation rows of every
  filtered UAV (the most urgent ``n_sep`` sensed neighbours, in neighbour order, each read from
  its edge's heard message, dead-reckoned by its age, with the responsibility its link gives),
  in named stages (screen the states, the envelope rows, screen the edges, group them by
  source, select the neighbours, the separation rows, queue the solves);
  :func:`envelope_and_separation_rows` is the same with positional scratch arrays;
* :mod:`.qp_data`: :func:`qp_rows` takes the rows to the QP's weighted coordinates, normalises
  them, phases in the look-ahead, caps what the rate box cannot reach, and writes the OSQP data
  of the UAVs to solve; :func:`equilibrate` applies the fixed scaling under which OSQP solves
  them;
* :mod:`.solve`: :func:`solve_batch` solves those QPs exactly by the dual active-set method of
  Goldfarb and Idnani (1983) (the ``active-set`` solver's); :func:`settle` turns the solutions
  (and any fallback command) into the commands, the slack, the active and violated rows and
  the flags of the report.

:func:`uav_rows`, :func:`qp_rows` and :func:`settle` take the named structures; they call
their compiled kernels (``_uav_rows_kernel`` ...) with plain tuples (:func:`.params.plain`),
which numba's dispatcher types in compiled code, where it types a named tuple in Python (some
40 us a call for the scratch groups).

The equations are those of :mod:`safety_filter.barriers` and :mod:`safety_filter.filter`
(whose docstrings give the safe sets and the QP); only their evaluation lives here. All kernels
use numpy's floating-point error model (a division by zero gives inf or nan, as in numpy) and
are cached on disk after their first compilation. numba checks a cached kernel against its own
module's source only, and the stages inline functions of the other modules (most of
:mod:`.barrier` and :mod:`.params`): so that an edit of one of them is never flown with a
stale kernel, this package drops its cached kernels (``__pycache__/*.nbi``, ``*.nbc``) when the
sources of its modules differ from those they were compiled from (:func:`_drop_stale_caches`).
"""

import hashlib
from pathlib import Path

from .barrier import cone_row, cone_rows, envelope_row, envelope_rows, frames, turn_row
from .params import (ENV_CEILING, ENV_CLIMB, ENV_DESCENT, ENV_FLOOR, ENV_SPEED_MAX, ENV_SPEED_MIN, INF, N_ENV,
                     N_QP_VARS, EdgeScratch, EnvelopeBounds, Fallback, Messages, QPParams, QPScratch, ReportScratch,
                     RowParams, RowScratch, Scratch, SettleParams, Solutions, UavInputs, UavScratch)
from .qp_data import csc_values, equilibrate, qp_rows
from .rows import envelope_and_separation_rows, uav_rows
from .solve import settle, solve_batch

_MODULES = ("params", "barrier", "rows", "qp_data", "solve")


def _drop_stale_caches(here: Path = Path(__file__).parent) -> None:
    """Delete the numba caches of the package in ``here`` if any of its modules changed since
    they were written.

    The digest of the sources is kept beside the caches (``__pycache__/kernels.sources``). A
    read-only installation keeps its caches as they are (they were written from its sources).
    """
    cache = here / "__pycache__"
    digest = hashlib.sha256(b"".join((here / f"{m}.py").read_bytes() for m in _MODULES)).hexdigest()
    stamp = cache / "kernels.sources"
    try:
        if stamp.read_text(encoding="utf-8") == digest:
            return
    except OSError:
        pass
    try:
        for f in (*cache.glob("*.nbi"), *cache.glob("*.nbc")):
            f.unlink(missing_ok=True)
        cache.mkdir(exist_ok=True)
        stamp.write_text(digest, encoding="utf-8")
    except OSError:
        pass


# numba reads a cache at a kernel's first call, not at its definition: dropping them here, before
# any kernel has run, is in time.
_drop_stale_caches()

__all__ = ["ENV_CEILING", "ENV_CLIMB", "ENV_DESCENT", "ENV_FLOOR", "ENV_SPEED_MAX", "ENV_SPEED_MIN", "INF", "N_ENV",
           "N_QP_VARS", "EdgeScratch", "EnvelopeBounds", "Fallback", "Messages", "QPParams", "QPScratch",
           "ReportScratch", "RowParams", "RowScratch", "Scratch", "SettleParams", "Solutions", "UavInputs",
           "UavScratch", "cone_row", "cone_rows", "csc_values", "envelope_and_separation_rows", "envelope_row",
           "envelope_rows", "equilibrate", "frames", "qp_rows", "settle", "solve_batch", "turn_row", "uav_rows"]
