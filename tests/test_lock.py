"""Output lock files (minksort.io.lock): a second process on the same output refuses, naming
the holder; a stale lock of a dead process on this host is taken over and says so; commands
that write a folder or a set of files take the lock."""

import json
import os
import signal
import socket
import subprocess
import sys
import textwrap

import pytest

from minksort.io.lock import LOCK_NAME, LockedError, OutputLock, lock_path, read_lock

HOLD = textwrap.dedent("""
    import sys, time
    from minksort.io.lock import OutputLock
    lock = OutputLock(sys.argv[1], "holder-command --out x", is_file=sys.argv[2] == "file").acquire()
    print("held", flush=True)
    time.sleep(120)
""")


def _hold(target, kind="folder"):
    """A live process holding the lock of ``target`` (kill it when done)."""
    p = subprocess.Popen([sys.executable, "-c", HOLD, str(target), kind], stdout=subprocess.PIPE, text=True)
    assert p.stdout.readline().strip() == "held"
    return p


def _stop(p):
    p.kill()
    p.wait()


def _write_record(path, **fields):
    rec = {"format": "minksort-lock/1", "host": socket.gethostname(), "pid": os.getpid(),
           "start_time": "2000-01-01T00:00:00+00:00", "command": "old run", "token": "t"}
    rec.update(fields)
    path.write_text(json.dumps(rec))


def _dead_pid():
    p = subprocess.Popen([sys.executable, "-c", "pass"])
    p.wait()
    return p.pid


def test_lock_record_names_holder_and_is_released(tmp_path):
    with OutputLock(tmp_path, "minksort sim generate --out here") as lock:
        rec = read_lock(tmp_path / LOCK_NAME)
        assert rec["pid"] == os.getpid() and rec["host"] == socket.gethostname()
        assert rec["command"] == "minksort sim generate --out here" and rec["start_time"]
        assert lock.took_over is None
    assert not (tmp_path / LOCK_NAME).exists()
    # no temporary file of the exclusive create left behind
    assert os.listdir(tmp_path) == []


def test_second_process_refuses_naming_the_holder(tmp_path):
    p = _hold(tmp_path)
    try:
        with pytest.raises(LockedError) as e:
            OutputLock(tmp_path).acquire()
        msg = str(e.value)
        assert f"pid {p.pid}" in msg and socket.gethostname() in msg and "holder-command --out x" in msg
        assert str(tmp_path) in msg and LOCK_NAME in msg
        assert isinstance(e.value, OSError)
        # the refusal changed nothing: the holder's record is intact
        assert read_lock(tmp_path / LOCK_NAME)["pid"] == p.pid
    finally:
        _stop(p)


def test_lock_of_a_killed_process_is_taken_over_and_said(tmp_path):
    p = _hold(tmp_path)
    os.kill(p.pid, signal.SIGKILL)
    p.wait()
    said = []
    with OutputLock(tmp_path, log=said.append) as lock:
        assert read_lock(tmp_path / LOCK_NAME)["pid"] == os.getpid()
    assert lock.took_over and f"pid {p.pid}" in lock.took_over
    assert len(said) == 1 and "took over a stale lock" in said[0] and "no longer running" in said[0]


def test_zombie_holder_counts_as_dead(tmp_path):
    # killed but not yet reaped by its parent: the pid still answers kill(pid, 0)
    p = _hold(tmp_path)
    os.kill(p.pid, signal.SIGKILL)
    os.waitid(os.P_PID, p.pid, os.WEXITED | os.WNOWAIT)  # dead, deliberately not reaped
    try:
        with OutputLock(tmp_path, log=lambda _: None) as lock:
            assert lock.took_over
    finally:
        p.wait()


@pytest.mark.parametrize("fields, why", [
    ({"pid": None}, "dead"),                                  # replaced below by a dead pid
    ({"proc_start_ticks": -5}, "now belongs to another process"),  # our pid, another start
    ({"boot_id": "not-this-boot"}, "rebooted"),
])
def test_stale_records_are_recognised(tmp_path, fields, why):
    if fields.get("pid", 0) is None:
        fields = {"pid": _dead_pid()}
        why = "no longer running"
    _write_record(tmp_path / LOCK_NAME, **fields)
    said = []
    with OutputLock(tmp_path, log=said.append):
        pass
    assert why in said[0]


@pytest.mark.parametrize("content", [
    None,            # another host: cannot be checked from here
    b"",             # unreadable: nobody to attribute it to
    b"\x00garbage",
])
def test_unverifiable_locks_are_never_taken_over(tmp_path, content):
    path = tmp_path / LOCK_NAME
    if content is None:
        _write_record(path, host="some-other-host", pid=_dead_pid())
    else:
        path.write_bytes(content)
    with pytest.raises(LockedError, match="remove the lock file if that process is gone") as e:
        OutputLock(tmp_path).acquire()
    assert ("some-other-host" in str(e.value)) if content is None else ("unreadable" in str(e.value))
    assert path.exists()


def test_release_keeps_a_lock_that_is_no_longer_ours(tmp_path):
    lock = OutputLock(tmp_path).acquire()
    _write_record(tmp_path / LOCK_NAME, token="someone-else")
    lock.release()
    assert read_lock(tmp_path / LOCK_NAME)["token"] == "someone-else"


def test_file_outputs_lock_beside_the_file(tmp_path):
    target = tmp_path / "model.safetensors"
    assert lock_path(target) == str(tmp_path / ".model.safetensors.lock")
    assert lock_path(tmp_path) == str(tmp_path / LOCK_NAME)
    p = _hold(target, "file")
    try:
        with pytest.raises(LockedError, match="model.safetensors is in use by pid"):
            OutputLock(target, is_file=True).acquire()
        # another file in the same folder is another output
        with OutputLock(tmp_path / "other.safetensors", is_file=True):
            pass
    finally:
        _stop(p)


RACE = textwrap.dedent("""
    import os, sys, time
    from minksort.io.lock import LockedError, OutputLock
    print("ready", flush=True)
    while not os.path.exists(sys.argv[2]):  # all start together
        pass
    try:
        OutputLock(sys.argv[1], log=lambda _: None).acquire()
        print("won", flush=True)
        time.sleep(0.5)  # held while the others try
    except LockedError:
        print("refused", flush=True)
""")


def test_racing_takeovers_of_one_stale_lock_leave_one_holder(tmp_path):
    folder, go = tmp_path / "out", tmp_path / "go"
    folder.mkdir()
    _write_record(folder / LOCK_NAME, pid=_dead_pid())
    procs = [subprocess.Popen([sys.executable, "-c", RACE, str(folder), str(go)],
                              stdout=subprocess.PIPE, text=True) for _ in range(4)]
    for p in procs:
        assert p.stdout.readline().strip() == "ready"
    go.touch()
    outcomes = sorted(p.communicate(timeout=60)[0].strip() for p in procs)
    assert outcomes == ["refused", "refused", "refused", "won"], outcomes


def test_commands_refuse_a_locked_output(tmp_path, capsys):
    from minksort.cli import main

    out = tmp_path / "exp"
    p = _hold(out)
    try:
        assert main(["experiment", "--preset", "tiny", "--out", str(out), "--no-progress"]) == 1
        err = capsys.readouterr().err
        assert "minksort experiment: error:" in err and f"pid {p.pid}" in err
        assert not (out / "config.json").exists()  # refused before any work
        assert main(["sim", "generate", "--preset", "tiny", "--out", str(out), "--no-progress",
                     "--workers", "1"]) == 1
        assert f"pid {p.pid}" in capsys.readouterr().err
        assert sorted(os.listdir(out)) == [LOCK_NAME]
    finally:
        _stop(p)
    model = tmp_path / "m.safetensors"
    p = _hold(model, "file")
    try:
        assert main(["train", "--dataset", str(tmp_path / "none"), "--out", str(model)]) == 1
        assert f"pid {p.pid}" in capsys.readouterr().err
    finally:
        _stop(p)
    dets = tmp_path / "d.npz"
    p = _hold(dets, "file")
    try:
        seq = tmp_path / "seq"
        seq.mkdir()
        (seq / "sequence.json").write_text("{}")
        assert main(["detect", "--dataset", str(seq), "--out", str(dets), "--quiet"]) == 1
        assert f"pid {p.pid}" in capsys.readouterr().err
    finally:
        _stop(p)
    tracks = tmp_path / "tracks.txt"
    p = _hold(tracks, "file")
    try:
        assert main(["track", "--dataset", str(tmp_path / "none"), "--detections", "x.npz",
                     "--out", str(tracks)]) == 1
        assert f"pid {p.pid}" in capsys.readouterr().err
        assert not tracks.exists()
    finally:
        _stop(p)


def test_record_file_of_a_process_killed_while_locking_is_removed(tmp_path):
    # killed between writing its record and linking it: the temporary record stays behind
    (tmp_path / ".minksort-lock-abc123.tmp").write_text("{}")
    (tmp_path / ".not-ours.tmp").write_text("{}")
    with OutputLock(tmp_path):
        pass
    assert sorted(os.listdir(tmp_path)) == [".not-ours.tmp"]
