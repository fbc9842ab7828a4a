"""The one process pool of the studies (sweeps, scaling, encounters): spawn workers, crash retry.

A native solver that segfaults kills its worker, and :class:`concurrent.futures.ProcessPoolExecutor`
then breaks: every task in flight fails with ``BrokenProcessPool``, although only one of them
crashed. :class:`TaskPool` retries each of those tasks alone, in a fresh process of its own, so
the task that crashes again becomes the caller's error result and the others complete. A task
that cannot be shipped to a worker or back (a pickling error) is an error result too. Nothing a
worker does ends the study; an interrupt (Ctrl-C) cancels what has not started and is raised.

Workers are started with the ``spawn`` method: they import the task's modules afresh (no forked
solver state, the same behaviour on every platform), so the function and the tasks must be
picklable by name (module-level functions, dataclasses).
"""

from __future__ import annotations

import concurrent.futures as cf
import multiprocessing
from typing import Any, Callable, Iterator


def failure_text(stage: str, exc: BaseException) -> str:
    """``"<stage>: <ExceptionType>: <first line of its message>"``: the text of an error result."""
    text = str(exc).strip().splitlines()
    return f"{stage}: {type(exc).__name__}: {text[0] if text else ''}".rstrip(": ")


DIED = "worker crashed: the process running it died"
"""How an error result begins when the task's own process died (the text the tables show)."""


class TaskPool:
    """A spawn process pool whose results survive a crashed worker.

    Parameters
    ----------
    fn : callable
        The module-level function run on each task, ``fn(task) -> result``.
    workers : int
        Worker processes (at least 1).
    on_crash : callable
        ``on_crash(task, why) -> result``: the error result of a task whose process died or that
        could not be shipped; ``why`` begins with :data:`DIED`, or is ``"worker crashed: "``
        followed by :func:`failure_text` of stage ``"pool"``.

    Examples
    --------
    Tasks may be submitted while results are read (the scaling study grows N that way):

    >>> with TaskPool(abs, 2, on_crash=lambda task, why: why) as pool:  # doctest: +SKIP
    ...     for x in (-1, -2):
    ...         pool.submit(x)
    ...     sorted(result for _, result in pool.completed())
    [1, 2]
    """

    def __init__(self, fn: Callable[[Any], Any], workers: int, on_crash: Callable[[Any, str], Any]):
        if isinstance(workers, bool) or not isinstance(workers, int) or workers < 1:
            raise ValueError(f"workers: must be a whole number >= 1, got {workers!r}")
        self._fn, self._workers, self._on_crash = fn, workers, on_crash
        self._ctx = multiprocessing.get_context("spawn")
        self._executor: cf.ProcessPoolExecutor | None = None
        self._pending: dict[cf.Future, Any] = {}

    def __enter__(self) -> TaskPool:
        return self

    def __exit__(self, exc_type, exc, tb) -> None:
        if self._executor is not None:
            # An interrupt or an error of the caller: what has not started is not started.
            self._executor.shutdown(wait=exc_type is None, cancel_futures=exc_type is not None)
            self._executor = None

    def submit(self, task: Any) -> None:
        """Queue ``task``; its result comes out of :meth:`completed`."""
        if self._executor is None:
            self._executor = cf.ProcessPoolExecutor(max_workers=self._workers, mp_context=self._ctx)
        self._pending[self._executor.submit(self._fn, task)] = task

    def completed(self) -> Iterator[tuple[Any, Any]]:
        """Yield ``(task, result)`` as tasks finish, until none is pending (including the tasks
        submitted while iterating); the tasks of a broken pool are retried alone, after the
        others."""
        while self._pending:
            done, _ = cf.wait(self._pending, return_when=cf.FIRST_COMPLETED)
            broken = any(isinstance(f.exception(), cf.process.BrokenProcessPool) for f in done)
            if broken and self._executor is not None:
                # Every task in flight fails with the pool; those that finished first keep their results.
                self._executor.shutdown(wait=True)
                self._executor = None
                done = set(self._pending)
            suspects = []
            for fut in done:
                task = self._pending.pop(fut)
                try:
                    result = fut.result()
                except cf.process.BrokenProcessPool:
                    suspects.append(task)
                    continue
                except Exception as exc:  # the task or its result could not be pickled
                    result = self._on_crash(task, "worker crashed: " + failure_text("pool", exc))
                yield task, result
            for task in suspects:
                yield task, self._alone(task)

    def _alone(self, task: Any) -> Any:
        """Run ``task`` alone in a fresh process: a crash there is this task's own."""
        with cf.ProcessPoolExecutor(max_workers=1, mp_context=self._ctx) as pool:
            try:
                return pool.submit(self._fn, task).result()
            except cf.process.BrokenProcessPool as exc:
                return self._on_crash(task, f"{DIED} ({exc})")
            except Exception as exc:
                return self._on_crash(task, "worker crashed: " + failure_text("pool", exc))


def run_tasks(fn: Callable[[Any], Any], tasks: list, workers: int, sink: Callable[[Any], None],
              on_crash: Callable[[Any, str], Any]) -> None:
    """Run ``fn`` on every task in a :class:`TaskPool` of ``workers``, each result to ``sink`` as
    it finishes (a long sweep stores every finished result before the next one arrives).

    Parameters
    ----------
    fn, workers, on_crash
        As for :class:`TaskPool`.
    tasks : list
        The tasks.
    sink : callable
        Called with each result, in the order they finish.
    """
    with TaskPool(fn, workers, on_crash) as pool:
        for task in tasks:
            pool.submit(task)
        for _, result in pool.completed():
            sink(result)
