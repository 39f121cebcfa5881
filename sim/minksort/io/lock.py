"""Lock files: one process at a time on an output folder (or output file).

Two runs pointed at the same ``--out`` would interleave their files (a resumed generator
finishing frames another one is rewriting; an experiment whose stages are computed twice from
different inputs). A command that writes there first takes the folder's lock file
``.minksort.lock`` (for a single output file: ``.NAME.lock`` beside it), a small JSON record
of the holder: host, pid, start time, command line (plus the boot id and the kernel's start
time of the process, which tell a reused pid from the original). A second process finds it
and refuses with a :class:`LockedError` naming the holder.

A lock whose holder is gone (killed with SIGKILL, the machine rebooted) stays behind. When
its host is this one and the process is dead (or its pid now belongs to another process, or
the machine rebooted since), the next run takes it over and says so. A lock from another
host cannot be checked from here and is never taken over: the message says which file to
remove if that process is gone.

How it is made safe:

* The lock is created exclusively, complete: the record is written to a temporary file
  (``mkstemp``, itself ``O_EXCL``) and hard-linked to the lock's name; ``link`` fails with
  ``EEXIST`` when a lock exists, like an ``O_EXCL`` create, but a reader never sees a
  half-written record (a process killed between an ``O_EXCL`` create and its write would
  leave an empty lock nobody could attribute). Filesystems without hard links fall back to
  ``O_EXCL``.
* Taking over a stale lock (check, remove, create) and releasing one run while holding
  ``flock`` on the folder itself, so two processes that find the same stale lock cannot both
  take it; the kernel drops that short-lived guard when its process dies, so the guard
  itself never goes stale.
* Release removes the lock only if it still holds this process's random token.

Example::

    with output_lock("runs/exp1", "experiment"):
        ...  # write into runs/exp1
"""

from __future__ import annotations

import contextlib
import datetime
import errno
import json
import os
import signal
import socket
import sys
import tempfile
import time
import uuid
from typing import Callable, Iterator, Optional, Union

try:
    import fcntl
except ImportError:  # not POSIX: the exclusive create alone, no guard
    fcntl = None

__all__ = ["folder_flock", "LOCK_NAME", "LockedError", "OutputLock", "output_lock", "lock_path", "read_lock", "pid_alive",
           "process_start_ticks", "OWNER_ENV", "owned_processes", "reap_orphans"]

LOCK_NAME = ".minksort.lock"
#: the environment variable naming the process that started a worker (``pid:start-ticks``,
#: :mod:`minksort.workers`): a stale lock is taken over once its holder's workers are gone
OWNER_ENV = "MINKSORT_OWNER"
FORMAT = "minksort-lock/1"
#: a lock record is a few hundred bytes; a bigger file there is not ours (and is not read whole)
MAX_LOCK_BYTES = 64 * 1024
_TMP_PREFIX = ".minksort-lock-"

PathLike = Union[str, "os.PathLike[str]"]


class LockedError(OSError):
    """The output is locked by another (live, or unverifiable) process."""


def lock_path(target: PathLike, is_file: Optional[bool] = None) -> str:
    """The lock file of ``target``: ``target/.minksort.lock`` for a folder, ``.NAME.lock``
    beside a file. ``is_file`` None: a path with a suffix (``model.safetensors``) is a file."""
    target = os.path.abspath(os.fspath(target))
    if is_file is None:
        is_file = not os.path.isdir(target) and bool(os.path.splitext(target)[1])
    if is_file:
        folder, name = os.path.split(target)
        return os.path.join(folder, f".{name}.lock")
    return os.path.join(target, LOCK_NAME)


def _boot_id() -> Optional[str]:
    try:
        with open("/proc/sys/kernel/random/boot_id") as f:
            return f.read().strip()
    except OSError:
        return None


def _proc_stat_fields(pid: int) -> Optional[list]:
    """Fields 3... of /proc/PID/stat (state first), None where /proc is unavailable or the
    process does not exist."""
    try:
        with open(f"/proc/{pid}/stat", "rb") as f:
            stat = f.read().decode(errors="replace")
    except OSError:
        return None
    # the command name (field 2) is in parentheses and may itself hold spaces or ')'
    return stat[stat.rfind(")") + 2:].split()


def process_start_ticks(pid: int) -> Optional[int]:
    """The kernel's start time of ``pid`` (clock ticks since boot; field 22 of /proc/PID/stat),
    None where /proc is unavailable or the process does not exist."""
    fields = _proc_stat_fields(pid)
    try:
        return int(fields[19]) if fields is not None else None
    except (IndexError, ValueError):
        return None


def _proc_state(pid: int) -> Optional[str]:
    fields = _proc_stat_fields(pid)
    return fields[0] if fields else None


def pid_alive(pid: int) -> bool:
    if pid <= 0:
        return False
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    except PermissionError:
        return True  # another user's live process
    # a killed process its parent has not reaped yet is a zombie: it holds nothing
    return _proc_state(pid) not in ("Z", "X")


def _record(command: Optional[str]) -> dict:
    pid = os.getpid()
    return {
        "format": FORMAT,
        "host": socket.gethostname(),
        "pid": pid,
        "start_time": datetime.datetime.now(datetime.timezone.utc).isoformat(timespec="seconds"),
        "command": command if command is not None else " ".join([os.path.basename(sys.argv[0] or "python")]
                                                                + sys.argv[1:]),
        "boot_id": _boot_id(),
        "proc_start_ticks": process_start_ticks(pid),
        "token": uuid.uuid4().hex,
    }


def read_lock(path: PathLike) -> Optional[dict]:
    """The record in lock file ``path``; None if it is absent; ``{}`` if it is unreadable."""
    try:
        with open(path, "rb") as f:
            data = f.read(MAX_LOCK_BYTES + 1)
    except FileNotFoundError:
        return None
    except OSError:
        return {}
    try:
        rec = json.loads(data) if len(data) <= MAX_LOCK_BYTES else None
    except (ValueError, UnicodeDecodeError):
        rec = None
    return rec if isinstance(rec, dict) else {}


def describe(rec: Optional[dict]) -> str:
    """A holder in words: ``pid 123 on host-a since 2024-01-01T10:00:00+00:00 (minksort ...)``."""
    if not rec:
        return "an unknown process (the lock file is unreadable)"
    return (f"pid {rec.get('pid')} on {rec.get('host')} since {rec.get('start_time')}"
            f" ({rec.get('command')})")


def stale_reason(rec: Optional[dict]) -> Optional[str]:
    """Why the holder of ``rec`` is certainly gone, or None when it may be alive (or cannot be
    checked from this host)."""
    if not rec or rec.get("host") != socket.gethostname():
        return None
    pid = rec.get("pid")
    if isinstance(pid, bool) or not isinstance(pid, int):
        return None
    boot = _boot_id()
    if boot is not None and rec.get("boot_id") not in (None, boot):
        return f"pid {pid} ran before this machine rebooted"
    if not pid_alive(pid):
        return f"pid {pid} on {rec['host']} is no longer running"
    ticks = rec.get("proc_start_ticks")
    now = process_start_ticks(pid)
    if isinstance(ticks, int) and now is not None and now != ticks:
        return f"pid {pid} on {rec['host']} now belongs to another process"
    return None


def owned_processes(mark: str) -> list[int]:
    """Live processes (other than this one) whose environment names ``mark`` as their owner
    (Linux ``/proc``; empty elsewhere)."""
    if not sys.platform.startswith("linux") or not os.path.isdir("/proc"):
        return []
    want = f"{OWNER_ENV}={mark}".encode()
    me = os.getpid()
    out = []
    for name in os.listdir("/proc"):
        if not name.isdigit() or int(name) == me:
            continue
        try:
            with open(f"/proc/{name}/environ", "rb") as f:
                env = f.read()
        except OSError:  # gone, or another user's
            continue
        if want in env.split(b"\0"):
            if pid_alive(int(name)):
                out.append(int(name))
    return sorted(out)


def reap_orphans(pid: int, ticks: Optional[int], grace: float = 5.0) -> list[int]:
    """Wait up to ``grace`` seconds for the processes a dead ``pid`` (started at ``ticks``)
    left behind to exit (a pool worker's watchdog sees it within 0.1 s, :mod:`minksort.workers`), then SIGKILL
    those still there; returns the pids that had to be killed."""
    mark = f"{int(pid)}:{'' if ticks is None else ticks}"
    deadline = time.monotonic() + grace
    left = owned_processes(mark)
    while left and time.monotonic() < deadline:
        time.sleep(0.05)
        left = owned_processes(mark)
    for p in left:
        try:
            os.kill(p, signal.SIGKILL)
        except OSError:
            pass
    # SIGKILL is asynchronous: do not return before they are gone
    end = time.monotonic() + 5.0
    while owned_processes(mark) and time.monotonic() < end:
        time.sleep(0.02)
    return left


def _create_exclusive(path: str, data: bytes) -> None:
    """Create ``path`` holding ``data``; ``FileExistsError`` if it exists. Never half-written."""
    folder = os.path.dirname(path)
    fd, tmp = tempfile.mkstemp(prefix=_TMP_PREFIX, suffix=".tmp", dir=folder)
    try:
        try:
            os.write(fd, data)
            os.fsync(fd)
        finally:
            os.close(fd)
        try:
            os.link(tmp, path)
        except FileExistsError:
            raise
        except OSError as exc:
            if exc.errno not in (errno.EPERM, errno.ENOTSUP, errno.EOPNOTSUPP, errno.EXDEV, errno.EMLINK):
                raise
            # no hard links here: exclusive create and write (the guard below keeps other
            # minksort processes from reading it in between)
            fd2 = os.open(path, os.O_WRONLY | os.O_CREAT | os.O_EXCL, 0o644)
            try:
                os.write(fd2, data)
                os.fsync(fd2)
            finally:
                os.close(fd2)
    finally:
        with contextlib.suppress(FileNotFoundError):
            os.unlink(tmp)


@contextlib.contextmanager
def folder_flock(folder: str) -> Iterator[None]:
    """``flock`` on ``folder`` (waiting for it): for the few system calls of an acquire or
    release here, and for short critical sections of other modules (the input cache). The
    kernel drops it when the holder dies, so it never goes stale. Without ``fcntl`` (Windows) a
    no-op."""
    if fcntl is None:
        yield
        return
    fd = os.open(folder, os.O_RDONLY)
    try:
        fcntl.flock(fd, fcntl.LOCK_EX)
        yield
    finally:
        os.close(fd)  # closing drops the flock


class OutputLock:
    """The lock of one output folder or file (see the module docstring).

    ``command`` is recorded for the message a second process prints (default: this
    process's command line); ``log`` receives the one line said when a stale lock is taken
    over (default: standard error).
    """

    def __init__(self, target: PathLike, command: Optional[str] = None, *, is_file: Optional[bool] = None,
                 log: Optional[Callable[[str], None]] = None):
        self.path = lock_path(target, is_file)
        self.command = command
        self.log = log if log is not None else (lambda msg: print(msg, file=sys.stderr))
        self.record: Optional[dict] = None
        self.took_over: Optional[str] = None

    def acquire(self) -> "OutputLock":
        if self.record is not None:
            raise RuntimeError(f"{self.path}: already held by this OutputLock")
        folder = os.path.dirname(self.path)
        os.makedirs(folder, exist_ok=True)
        rec = _record(self.command)
        data = (json.dumps(rec, indent=1, sort_keys=True) + "\n").encode()
        with folder_flock(folder):
            # every lock operation runs under the guard, so a temporary record file seen now
            # belongs to a process that died creating its lock
            for name in os.listdir(folder) if fcntl is not None else []:
                if name.startswith(_TMP_PREFIX) and name.endswith(".tmp"):
                    with contextlib.suppress(FileNotFoundError):
                        os.unlink(os.path.join(folder, name))
            try:
                _create_exclusive(self.path, data)
            except FileExistsError:
                holder = read_lock(self.path)
                reason = stale_reason(holder)
                if reason is None:
                    where = os.path.dirname(self.path) if os.path.basename(self.path) == LOCK_NAME else self.path[:-5]
                    raise LockedError(
                        f"{where} is in use by {describe(holder)}; lock file {self.path}. Wait for that "
                        f"run to end, or remove the lock file if that process is gone") from None
                # the dead holder's workers may still be finishing a job in this folder: the
                # lock is ours only once none of them is left
                killed = reap_orphans(holder["pid"], holder.get("proc_start_ticks"))
                if killed:
                    reason += f"; killed {len(killed)} of its worker process(es) still running: {killed}"
                os.unlink(self.path)
                _create_exclusive(self.path, data)
                self.took_over = reason
                self.log(f"{self.path}: took over a stale lock ({reason}; its run was interrupted)")
        self.record = rec
        return self

    def release(self) -> None:
        if self.record is None:
            return
        with contextlib.suppress(FileNotFoundError), folder_flock(os.path.dirname(self.path)):
            now = read_lock(self.path)
            if now and now.get("token") == self.record["token"]:
                os.unlink(self.path)
        self.record = None

    def __enter__(self) -> "OutputLock":
        return self.acquire()

    def __exit__(self, *exc) -> None:
        self.release()


def output_lock(target: PathLike, command: Optional[str] = None, *, is_file: Optional[bool] = None,
                log: Optional[Callable[[str], None]] = None) -> OutputLock:
    """``with output_lock(out, "sim generate"): ...``: :class:`OutputLock` as a context."""
    return OutputLock(target, command, is_file=is_file, log=log)
