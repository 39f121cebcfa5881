"""Nothing is left running after a kill: pool workers die with the process that started them,
and a run that takes over a killed run's lock never runs beside a worker of it
(minksort.workers, minksort.io.lock). Linux only (the checks read /proc)."""

from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
import textwrap
import time
from pathlib import Path

import pytest

from minksort.io.dataset import SequenceReader
from minksort.io.lock import LOCK_NAME, OWNER_ENV, output_lock, owned_processes, process_start_ticks
from minksort.workers import child_environment, owner_mark

pytestmark = pytest.mark.skipif(not sys.platform.startswith("linux"), reason="reads /proc")

MINKSORT = [sys.executable, "-m", "minksort"]


def _wait(cond, timeout: float, step: float = 0.05):
    end = time.monotonic() + timeout
    while time.monotonic() < end:
        v = cond()
        if v:
            return v
        time.sleep(step)
    return cond()


def _kill_when_workers_run(proc: subprocess.Popen, n: int, timeout: float = 60.0) -> str:
    """SIGKILL ``proc`` once ``n`` processes carry its mark; returns the mark."""
    mark = _wait(lambda: process_start_ticks(proc.pid) and owner_mark(proc.pid), 10)
    assert mark, "the process did not start"
    got = _wait(lambda: len(owned_processes(mark)) >= n, timeout)
    assert got, f"never saw {n} workers of {mark}: {owned_processes(mark)}"
    os.kill(proc.pid, signal.SIGKILL)
    proc.wait()
    return mark


def test_engine_pool_workers_die_with_a_killed_parent(tmp_path):
    script = tmp_path / "pool.py"
    script.write_text(textwrap.dedent("""
        import time
        from minksort.experiments.engines import make_engine

        def job(x):
            time.sleep(60)
            return x

        if __name__ == "__main__":
            make_engine("local", 2, None).map(job, [1, 2], progress=False)
    """))
    proc = subprocess.Popen([sys.executable, str(script)], cwd=tmp_path, stderr=subprocess.DEVNULL)
    mark = _kill_when_workers_run(proc, 2)
    # each worker's watchdog sees its parent gone within 0.1 s
    assert _wait(lambda: not owned_processes(mark), 20.0), owned_processes(mark)


def test_a_killed_generate_leaves_no_worker_and_resumes(tmp_path):
    out = tmp_path / "D"
    argv = MINKSORT + ["sim", "generate", "--preset", "tiny", "--plants", "2", "--seed", "31", "--views", "3x4",
                       "--out", str(out), "--no-progress", "--workers", "2"]
    env = dict(os.environ, MUJOCO_GL=os.environ.get("MUJOCO_GL", "egl"))
    proc = subprocess.Popen(argv, env=env, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    mark = _kill_when_workers_run(proc, 2)
    assert _wait(lambda: not owned_processes(mark), 20.0), owned_processes(mark)
    assert (out / LOCK_NAME).exists()  # the killed run's lock stays, stale
    res = subprocess.run(argv + ["--resume"], env=env, capture_output=True, text=True)
    assert res.returncode == 0, res.stderr
    assert "took over a stale lock" in res.stderr
    assert all(SequenceReader(out / f"plant-{i:04d}").is_complete() for i in range(2))
    assert not (out / LOCK_NAME).exists()


def _dead_pid() -> tuple[int, int]:
    """The pid and start ticks of a process that has exited (and been reaped)."""
    p = subprocess.Popen([sys.executable, "-c", "import time; time.sleep(0.3)"])
    ticks = _wait(lambda: process_start_ticks(p.pid), 5)
    p.wait()
    return p.pid, ticks


def _stale_lock(folder: Path, pid: int, ticks: int) -> None:
    import socket

    folder.mkdir(parents=True, exist_ok=True)
    (folder / LOCK_NAME).write_text(json.dumps({"format": "minksort-lock/1", "host": socket.gethostname(),
                                                "pid": pid, "proc_start_ticks": ticks, "token": "x",
                                                "start_time": "then", "command": "killed run"}))


def _orphan(pid: int, ticks: int, seconds: float) -> subprocess.Popen:
    env = dict(os.environ, **{OWNER_ENV: f"{pid}:{ticks}"})
    return subprocess.Popen([sys.executable, "-c", f"import time; time.sleep({seconds})"], env=env)


def test_taking_over_a_stale_lock_ends_the_dead_holders_workers_first(tmp_path):
    pid, ticks = _dead_pid()
    _stale_lock(tmp_path / "run", pid, ticks)
    stuck = _orphan(pid, ticks, 120)  # a worker that does not notice (never exits by itself)
    assert _wait(lambda: stuck.pid in owned_processes(f"{pid}:{ticks}"), 10)
    said = []
    with output_lock(tmp_path / "run", "resumed run", log=said.append) as lock:
        # the lock is ours only once the old worker is gone
        assert stuck.poll() is not None or _wait(lambda: stuck.poll() is not None, 1)
        assert "killed 1 of its worker process(es)" in lock.took_over and str(stuck.pid) in lock.took_over
    assert said and "took over a stale lock" in said[0]


def test_a_dead_holders_worker_that_exits_by_itself_is_waited_for_not_killed(tmp_path):
    pid, ticks = _dead_pid()
    _stale_lock(tmp_path / "run", pid, ticks)
    leaving = _orphan(pid, ticks, 0.8)
    assert _wait(lambda: leaving.pid in owned_processes(f"{pid}:{ticks}"), 10)
    with output_lock(tmp_path / "run", "resumed run", log=lambda m: None) as lock:
        assert leaving.wait(timeout=1) == 0  # it ended on its own (exit 0, not SIGKILL)
        assert "killed" not in lock.took_over


def test_a_live_holders_workers_are_never_touched(tmp_path):
    from minksort.io.lock import LockedError

    live = _orphan(0, 0, 60)  # stands in for a live run: its own lock, its own mark
    try:
        ticks = _wait(lambda: process_start_ticks(live.pid), 5)
        _stale_lock(tmp_path / "run", live.pid, ticks)
        with pytest.raises(LockedError):
            output_lock(tmp_path / "run", "second run").acquire()
        assert live.poll() is None
    finally:
        live.kill()
        live.wait()


def test_cmd_tracker_processes_carry_their_owner(tmp_path):
    from minksort.trackers.plugins import load_tracker

    client = tmp_path / "client.py"
    client.write_text(textwrap.dedent(f"""
        import json, os, sys
        for line in sys.stdin:
            msg = json.loads(line)
            if msg["type"] == "hello":
                print(json.dumps({{"type": "ready", "name": os.environ.get("{OWNER_ENV}", "none")}}), flush=True)
            elif msg["type"] == "end":
                break
    """))
    session = load_tracker(f"cmd:{sys.executable} {client}")
    try:
        assert session.announced == owner_mark()
    finally:
        session.close()
    assert child_environment({})[OWNER_ENV] == owner_mark()
