"""Where an experiment's independent units run: this machine's processes, or Ray tasks.

The runner (:mod:`.runner`) hands every parallel stage to an engine as a list of jobs for one
module-level function (one plant's generation, one plant x detector's detection, one loss's
training, one embedding, chunks of track+eval runs). Every job reads its inputs from the run
folder and writes its outputs there atomically, so *where* a job ran changes no byte, and a run
started on one engine resumes on the other (the stages skip what exists).

* :class:`LocalEngine` (``--engine local``, the default): today's processes: a ``spawn``
  process pool kept for the run, threads for training (the runner keeps those in-process paths).
* :class:`RayEngine` (``--engine ray [--ray-address ADDR]``): the same job functions as Ray
  tasks with their CPU needs; no address starts a local Ray, ``auto`` or ``HOST:PORT`` joins a
  running cluster (docs/distributed.md). Ray is the optional extra ``ray``
  (``pip install 'minksort[ray]'``); the core imports without it.

The driver (the process running :meth:`Experiment.run`) holds the run folder's output lock for
the whole run; tasks never take it (a task's lock attempt would find the driver's and refuse).
"""

from __future__ import annotations

import abc
import logging
import os
import signal
import sys
from typing import Any, Callable, Optional, Sequence

from ..progress import progress_bar

__all__ = ["ENGINES", "RAY_MISSING", "RayMissing", "Engine", "LocalEngine", "RayEngine", "make_engine", "require_ray"]

ENGINES = ("local", "ray")

RAY_MISSING = ("--engine ray needs Ray (ray >= 2.9), the optional extra 'ray': "
               "pip install 'minksort[ray]'")


class RayMissing(ImportError):
    """``--engine ray`` without Ray installed (the message names the extra)."""


def require_ray():
    """The ``ray`` module; :class:`RayMissing` naming the extra when it is not installed."""
    try:
        import ray
    except ImportError:
        raise RayMissing(RAY_MISSING) from None
    return ray


class Engine(abc.ABC):
    """What the runner asks of an engine (both engines below implement it)."""

    name = "?"
    #: jobs leave this process (the run folder must be reachable from where they run)
    remote = False

    @property
    @abc.abstractmethod
    def slots(self) -> int:
        """How many one-CPU jobs run at once (sizes the track+eval chunks)."""

    @abc.abstractmethod
    def parallel(self, n_jobs: int, min_jobs: int) -> bool:
        """Whether ``n_jobs`` jobs should go to :meth:`map` rather than run in this process."""

    @abc.abstractmethod
    def map(self, fn: Callable[[Any], Any], args: Sequence[Any], *, desc: str = "", progress: bool = True,
            chunksize: int = 1, num_cpus: float = 1) -> list:
        """``[fn(a) for a in args]``, in order, run by the engine; ``num_cpus`` per job."""

    def start(self) -> None:
        """Start the workers (or join Ray) now rather than on first use: before threads share
        the engine (the lazy start is not thread-safe)."""

    def close(self) -> None:
        """Release what the engine started (worker processes, a local Ray)."""


class LocalEngine(Engine):
    """``workers`` processes of this machine (``spawn``), started on first use, kept until close."""

    name = "local"

    def __init__(self, workers: int = 0):
        # 0 = one process per core: the jobs are independent, so results do not depend on it
        self.workers = int(workers) if int(workers) > 0 else (os.cpu_count() or 1)
        self._pool = None

    @property
    def slots(self) -> int:
        return self.workers

    def parallel(self, n_jobs: int, min_jobs: int) -> bool:
        return self.workers > 1 and n_jobs >= min_jobs

    def pool(self):
        if self._pool is None:
            from ..workers import process_pool

            # spawned workers that die with this process (minksort.workers says why both)
            self._pool = process_pool(self.workers)
        return self._pool

    def start(self) -> None:
        self.pool()

    def map(self, fn, args, *, desc="", progress=True, chunksize=1, num_cpus=1) -> list:
        results = self.pool().map(fn, list(args), chunksize=max(1, int(chunksize)))
        return list(progress_bar(results, total=len(args), desc=desc, enabled=progress))

    def close(self) -> None:
        if self._pool is not None:
            self._pool.shutdown(wait=True)
            self._pool = None


_DIES_WITH_RAYLET = False


def _die_with_raylet() -> None:
    """Make this Ray worker process die the moment its parent, the node's raylet, dies (Linux:
    ``PR_SET_PDEATHSIG``); once per process.

    Why: a driver that started its own local Ray and is killed (SIGKILL, the OOM killer) takes
    its raylet with it (Ray ties its daemons to the driver), but the workers notice the lost
    raylet only at its next liveness check and kept running their task for up to ~1.6 s,
    writing into a run folder whose lock a resumed run may already have taken over
    (tests/test_ray_kill.py measured it). The signal follows the parent *thread* that started
    the worker: the raylet starts workers on its main thread (its log says so), which lives as
    long as the raylet. Nothing is set when the parent is not a raylet (a
    Ray that starts workers otherwise keeps its own behaviour) or off Linux; a worker whose
    raylet lives (a cluster's node, a ``ray start`` head) is unaffected.
    """
    global _DIES_WITH_RAYLET
    if _DIES_WITH_RAYLET or not sys.platform.startswith("linux"):
        return
    _DIES_WITH_RAYLET = True
    parent = os.getppid()
    # Ray names the raylet that started a worker in its environment: when that raylet is no
    # longer our parent it died before this ran (we were re-parented to init), so the task
    # must not start at all; a worker started some other way (another parent, alive) is left
    # alone.
    started_by = os.environ.get("RAY_RAYLET_PID", "")
    if started_by.isdigit() and int(started_by) != parent:
        if not _is_raylet(int(started_by)):
            os._exit(1)
        return
    try:
        if not _is_raylet(parent):
            return
        import ctypes

        libc = ctypes.CDLL(None)
        # prctl is variadic and reads unsigned longs
        if libc.prctl(ctypes.c_int(1), ctypes.c_ulong(signal.SIGKILL), ctypes.c_ulong(0),  # PR_SET_PDEATHSIG
                      ctypes.c_ulong(0), ctypes.c_ulong(0)) != 0:
            return
    except (OSError, AttributeError):
        return
    if os.getppid() != parent:  # the raylet died before the signal was armed
        os._exit(1)


def _is_raylet(pid: int) -> bool:
    """Whether process ``pid`` exists and is a raylet (Linux ``/proc``)."""
    try:
        with open(f"/proc/{pid}/comm") as f:
            return f.read().strip() == "raylet"
    except OSError:
        return False


def _call_chunk(fn: Callable[[Any], Any], chunk: Sequence[Any], cwd: str) -> list:
    """The body of every Ray task: ``fn`` over a chunk of jobs (one round trip for many short jobs;
    the worker's per-plant input cache serves the whole chunk), in the driver's working
    directory ``cwd`` when this node has it.

    Why the directory: the jobs carry the run folder's paths as the driver has them, relative
    ones included (``--out runs/x``), and they must name the same files here as there. A node
    that lacks ``cwd`` still runs jobs whose paths are absolute (the shared filesystem mounts
    the run folder at the same place on every node, docs/distributed.md).
    """
    _die_with_raylet()
    if os.path.isdir(cwd) and os.getcwd() != cwd:
        os.chdir(cwd)
    return [fn(a) for a in chunk]


class RayEngine(Engine):
    """The jobs as Ray tasks.

    ``address`` None starts a local Ray (``num_cpus`` CPUs, default every core; no dashboard,
    no usage reporting unless ``RAY_USAGE_STATS_ENABLED`` says otherwise) and stops it on
    :meth:`close`; ``"auto"`` or ``"HOST:PORT"`` joins a running cluster. A Ray this process
    already initialised (``ray.init`` by the caller, e.g. a test) is used as it is and left
    running. ``train_cpus``: the CPUs one network's training reserves, whole cores (default:
    every core of the largest node, since its Rust thread pool spans the node's cores).
    Ray is joined or started on first use, not here (a missing Ray is reported here).
    """

    name = "ray"
    remote = True

    def __init__(self, address: Optional[str] = None, num_cpus: Optional[int] = None,
                 train_cpus: Optional[int] = None):
        self._ray = require_ray()
        self.address, self.num_cpus = address, num_cpus
        self._started = False
        self._task = None
        if train_cpus is not None and (isinstance(train_cpus, bool) or int(train_cpus) < 1):
            raise ValueError(f"train_cpus must be a positive integer, got {train_cpus!r}")
        self._train_cpus = None if train_cpus is None else int(train_cpus)

    def _connect(self):
        ray = self._ray
        if not ray.is_initialized():
            if self.address is None:
                os.environ.setdefault("RAY_USAGE_STATS_ENABLED", "0")
                ray.init(address="local", num_cpus=self.num_cpus or None, include_dashboard=False,
                         logging_level=logging.WARNING)
            else:
                ray.init(address=self.address, logging_level=logging.WARNING)
            self._started = True
        if self._task is None:
            # max_retries: a task whose worker died (node lost, OOM-killed) runs again
            # elsewhere; safe because a job's outputs are written atomically and depend only
            # on its inputs
            self._task = ray.remote(max_retries=3)(_call_chunk)
        return ray

    def start(self) -> None:
        self._connect()

    def _nodes_cpus(self) -> list[int]:
        self._connect()
        return [int(n["Resources"].get("CPU", 0)) for n in self._ray.nodes() if n.get("Alive")]

    @property
    def slots(self) -> int:
        return max(1, sum(self._nodes_cpus()))

    @property
    def train_cpus(self) -> int:
        if self._train_cpus is not None:
            return self._train_cpus
        return max([1] + self._nodes_cpus())

    def parallel(self, n_jobs: int, min_jobs: int) -> bool:
        # every unit goes to the cluster, however few: the driver may be a small login node
        return n_jobs > 0

    def map(self, fn, args, *, desc="", progress=True, chunksize=1, num_cpus=1) -> list:
        ray = self._connect()
        args = list(args)
        size = max(1, int(chunksize))
        chunks = [args[i:i + size] for i in range(0, len(args), size)]
        task = self._task.options(num_cpus=num_cpus, name=f"minksort:{desc or fn.__name__}")
        cwd = os.getcwd()
        refs = [task.remote(fn, c, cwd) for c in chunks]
        where = {ref: k for k, ref in enumerate(refs)}
        results: list = [None] * len(chunks)
        pending = list(refs)
        bar = progress_bar(total=len(args), desc=desc, enabled=progress)
        try:
            while pending:
                done, pending = ray.wait(pending, num_returns=1)
                for ref in done:
                    k = where[ref]
                    results[k] = ray.get(ref)  # a task's exception is raised here, as its own type
                    bar.update(len(chunks[k]))
        except BaseException:
            # the driver is giving up (a failed job, Ctrl-C): the queued jobs would only be
            # redone by the resumed run
            for ref in pending:
                ray.cancel(ref)
            raise
        finally:
            bar.close()
        return [r for chunk in results for r in chunk]

    def close(self) -> None:
        if self._started and self._ray.is_initialized():
            self._ray.shutdown()
        self._started = False
        self._task = None


def make_engine(name: str = "local", workers: int = 0, ray_address: Optional[str] = None,
                train_cpus: Optional[int] = None) -> Engine:
    """The engine called ``name`` (:data:`ENGINES`); ``workers`` are local processes, or the
    CPUs of a local Ray it starts."""
    if name not in ENGINES:
        raise ValueError(f"unknown engine {name!r} (choose from {', '.join(ENGINES)})")
    if name == "local":
        if ray_address is not None:
            raise ValueError("--ray-address needs --engine ray")
        return LocalEngine(workers)
    return RayEngine(ray_address, num_cpus=int(workers) if int(workers) > 0 else None, train_cpus=train_cpus)
