"""A fork server for the kill-and-resume tests (tests/test_kill_resume.py).

Importing numpy, MuJoCo and the package takes one to two seconds per process; a test that
starts a command twenty times and kills it would spend most of its time there. This process
imports every command's modules once, then for each request forks a child that runs
``minksort.cli.main(argv)`` exactly as the ``minksort`` script does (only the imports are
already done: they write nothing), optionally SIGKILLs it after a delay, reaps it and
replies. Imports only: nothing here starts the Rust thread pool or a GL context before a fork
(a forked child of a process whose pool runs would hang; see experiments/runner.py).

Protocol, one JSON object per line: request ``{"argv": [...], "cwd": DIR, "log": FILE,
"kill_after": SECONDS or null}``; reply ``{"pid", "rc" (exit code, or null when killed),
"killed": bool, "seconds"}``. End of input ends the server.
"""

import json
import os
import signal
import sys
import time


def _preload() -> None:
    import minksort.cli  # noqa: F401
    import minksort.cli.detect  # noqa: F401
    import minksort.cli.experiment  # noqa: F401
    import minksort.cli.sim  # noqa: F401
    import minksort.cli.track  # noqa: F401
    import minksort.cli.train  # noqa: F401
    import minksort.experiments.report  # noqa: F401
    import minksort.experiments.runner  # noqa: F401
    import minksort.sim.generate  # noqa: F401
    import minksort.sim.render  # noqa: F401


def _child(req: dict) -> None:
    fd = os.open(req["log"], os.O_WRONLY | os.O_CREAT | os.O_APPEND, 0o644)
    os.dup2(fd, 1)
    os.dup2(fd, 2)
    os.close(fd)
    os.chdir(req["cwd"])
    sys.stdin.close()
    rc = 1
    try:
        from minksort.cli import main

        rc = main(req["argv"])
    except SystemExit as exc:
        rc = exc.code if isinstance(exc.code, int) else 1
    except BaseException:
        import traceback

        traceback.print_exc()
        rc = 70
    finally:
        sys.stdout.flush()
        sys.stderr.flush()
        os._exit(rc)


def serve() -> None:
    _preload()
    from minksort.workers import owner_mark
    out = sys.stdout
    print(json.dumps({"ready": os.getpid()}), file=out, flush=True)
    for line in sys.stdin:
        req = json.loads(line)
        t0 = time.monotonic()
        pid = os.fork()
        if pid == 0:
            _child(req)
        # the child's identity as its workers carry it (minksort.workers): pid and start ticks
        mark = owner_mark(pid)
        killed = False
        deadline = None if req.get("kill_after") is None else t0 + float(req["kill_after"])
        while True:
            done, status = os.waitpid(pid, os.WNOHANG)
            if done:
                break
            if deadline is not None and time.monotonic() >= deadline:
                os.kill(pid, signal.SIGKILL)
                _, status = os.waitpid(pid, 0)
                killed = os.WIFSIGNALED(status) and os.WTERMSIG(status) == signal.SIGKILL
                break
            time.sleep(0.005)
        rc = os.waitstatus_to_exitcode(status)
        print(json.dumps({"pid": pid, "mark": mark, "rc": None if killed else rc, "killed": killed,
                          "seconds": time.monotonic() - t0}), file=out, flush=True)


if __name__ == "__main__":
    serve()
