"""lego_min.workers: the tasks of a command run here or in a spawn pool, and what a worker opened is released."""

import pytest

from lego_min.workers import run_tasks


def test_tasks_run_here_and_the_worker_is_closed_even_after_a_failure():
    opened, closed = [], []

    def failing(task):
        if task["n"] == 2:
            raise RuntimeError("trial 2 broke")
        return task["n"] * 10

    with pytest.raises(RuntimeError, match="trial 2"):
        list(run_tasks(failing, [{"n": 1}, {"n": 2}, {"n": 3}], opened.append, {"seed": 0}, workers=1,
                       close_worker=lambda: closed.append(True)))
    assert opened == [{"seed": 0}] and closed == [True]
    assert list(run_tasks(failing, [], opened.append, {}, workers=1)) == []  # nothing to do: no worker set up


def test_tasks_run_in_a_spawn_pool():
    # len and bool stand for a module-level run_task and init_worker: the pool pickles them by name
    results = run_tasks(len, [{"a": 1}, {"a": 1, "b": 2}, {}], bool, {"seed": 0}, workers=2)
    assert sorted(results) == [0, 1, 2]
