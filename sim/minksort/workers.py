"""Worker processes that die with the process that started them.

Every process pool of the package (the experiment engine's, the generator's) is made by
:func:`process_pool`, and every child process it starts otherwise (a ``cmd:`` tracker) gets
:func:`child_environment`. Two things then hold when the starting process is killed
(SIGKILL, the OOM killer), so that no orphan is left at work in a folder a resumed run takes
over:

* **Each pool worker watches its parent** (:func:`_watch_parent`, the pool's initializer): a
  daemon thread that exits the worker the moment ``os.getppid()`` is no longer the process
  that started it (a dead parent's children are re-parented to init or a subreaper). Why not
  Linux's ``PR_SET_PDEATHSIG``: it fires when the parent *thread* that forked the child ends,
  and a pool spawns its workers from whichever thread submits first (a stage thread of the
  experiment, which ends long before the run), so it would kill live runs' workers. The
  watchdog needs the GIL for a moment: a worker inside a long C call without releasing it
  exits when the call returns.
* **Each child carries its starter's identity** in the environment (``MINKSORT_OWNER`` =
  ``pid:start-ticks`` of the process that made the pool, see :func:`owner_mark`), so that a
  stale lock is taken over only once every process of its dead holder is gone
  (:func:`reap_orphans`, called by :mod:`minksort.io.lock`; Linux ``/proc``; elsewhere the
  watchdog alone).
"""

from __future__ import annotations

import os
import threading
import time
from typing import Optional

from .io.lock import OWNER_ENV, owned_processes, process_start_ticks, reap_orphans

__all__ = ["OWNER_ENV", "owner_mark", "process_pool", "child_environment", "owned_processes", "reap_orphans"]

#: how often a worker checks that its parent lives (s)
WATCH_INTERVAL = 0.1


def owner_mark(pid: Optional[int] = None) -> str:
    """``pid:start-ticks`` of ``pid`` (default: this process): what its workers carry."""
    pid = os.getpid() if pid is None else int(pid)
    ticks = process_start_ticks(pid)
    return f"{pid}:{'' if ticks is None else ticks}"


def child_environment(env: Optional[dict] = None) -> dict:
    """``env`` (default: this process's) with this process named as the child's owner."""
    out = dict(os.environ if env is None else env)
    out[OWNER_ENV] = owner_mark()
    return out


def _watch_parent(parent: int) -> None:
    """Pool initializer: exit this worker when ``parent`` is no longer its parent."""
    if os.getppid() != parent:  # the parent died before we got here
        os._exit(1)

    def watch() -> None:
        while True:
            time.sleep(WATCH_INTERVAL)
            if os.getppid() != parent:
                # no cleanup: the parent's run is gone, its lock will be taken over; whatever
                # this worker was writing is a temporary that the next run removes
                os._exit(1)

    threading.Thread(target=watch, name="minksort-watch-parent", daemon=True).start()


def process_pool(workers: int):
    """A ``ProcessPoolExecutor`` of ``workers`` spawned workers that die with this process.

    "spawn", never fork: a forked child of a process whose Rust thread pool (rayon) is running
    inherits the pool's locks but not its threads (its first parallel call never returns), and
    one holding a GL context cannot render."""
    import multiprocessing
    from concurrent.futures import ProcessPoolExecutor

    # the workers inherit the environment at spawn: this process named as their owner
    os.environ[OWNER_ENV] = owner_mark()
    return ProcessPoolExecutor(max_workers=int(workers), mp_context=multiprocessing.get_context("spawn"),
                               initializer=_watch_parent, initargs=(os.getpid(),))
