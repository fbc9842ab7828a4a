"""The studies' process pool: results in, crashes isolated, tasks added while reading."""

import os

import pytest

from comparisons.pool import DIED, TaskPool, failure_text, run_tasks


class DiesWhenUnpickled:
    """A task that kills the worker that receives it, as a segfaulting solver would."""

    def __reduce__(self):
        return (os._exit, (7,))


def on_crash(task, why):
    return ("crash", why)


def test_failure_text_names_stage_type_and_first_line():
    assert failure_text("pool", ValueError("bad value\nmore")) == "pool: ValueError: bad value"
    assert failure_text("dask", KeyError()) == "dask: KeyError"


def test_every_result_reaches_the_sink():
    got = []
    run_tasks(abs, [-1, -2, -3, -4], 2, got.append, on_crash)
    assert sorted(got) == [1, 2, 3, 4]


def test_a_dying_worker_costs_only_its_own_task():
    got = []
    run_tasks(abs, [-1, DiesWhenUnpickled(), -3, -5], 2, got.append, on_crash)
    crashes = [r for r in got if isinstance(r, tuple)]
    assert sorted(r for r in got if not isinstance(r, tuple)) == [1, 3, 5]
    assert len(crashes) == 1 and crashes[0][1].startswith(DIED)


def test_a_task_that_cannot_be_shipped_is_an_error_result():
    got = []
    run_tasks(abs, [-2, lambda: None], 1, got.append, on_crash)
    (crash,) = [r for r in got if isinstance(r, tuple)]
    assert 2 in got and crash[1].startswith("worker crashed: pool: ")


def test_tasks_submitted_while_reading_are_run_and_the_pool_survives_a_crash():
    seen = []
    with TaskPool(abs, 2, on_crash) as pool:
        pool.submit(DiesWhenUnpickled())
        pool.submit(-1)
        for _task, result in pool.completed():
            seen.append(result)
            if result == 1:
                pool.submit(-10)  # after the broken pool: a new one is started
    assert seen.count(10) == 1 and seen.count(1) == 1
    assert [r for r in seen if isinstance(r, tuple)][0][1].startswith(DIED)


@pytest.mark.parametrize("workers", [0, -1, 1.5, True])
def test_workers_must_be_a_positive_whole_number(workers):
    with pytest.raises(ValueError, match="workers"):
        TaskPool(abs, workers, on_crash)
