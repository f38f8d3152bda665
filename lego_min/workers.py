"""Run a command's independent tasks (evaluation trials, DAgger rollouts) here or in a pool of worker processes.

Each worker is a fresh interpreter ("spawn": fork would copy SAPIEN's render state and torch's threads) set up
once by the command's `init_worker(config)`, and it dies with the command (`lego_min.locks.die_with_parent`), so
a killed command never leaves workers writing on into a folder its rerun is about to use. With one worker the
tasks run in this process, which is easier to debug and to profile.
"""

from __future__ import annotations

import os
from typing import Any, Callable, Iterable, Iterator


def _start_worker(parent_pid: int, init_worker: Callable[[Any], None], config: Any) -> None:
    from lego_min.locks import die_with_parent

    die_with_parent(parent_pid)
    init_worker(config)


def run_tasks(run_task: Callable[[dict], dict], tasks: Iterable[dict], init_worker: Callable[[Any], None],
              config: Any, workers: int, close_worker: Callable[[], None] | None = None) -> Iterator[dict]:
    """Yield run_task(task) for each task, in the order they finish.

    run_task and init_worker must be module-level functions (a pool pickles them by name) and config picklable
    (a dict, a dataclass); close_worker, called when the tasks run in this process, releases what init_worker
    opened (its environments).
    """
    tasks = list(tasks)
    if not tasks:
        return
    if workers <= 1:
        init_worker(config)
        try:
            for task in tasks:
                yield run_task(task)
        finally:
            if close_worker is not None:
                close_worker()
        return
    import multiprocessing as mp

    context = mp.get_context("spawn")
    with context.Pool(workers, initializer=_start_worker, initargs=(os.getpid(), init_worker, config)) as pool:
        yield from pool.imap_unordered(run_task, tasks, chunksize=1)
