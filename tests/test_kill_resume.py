"""Kill and resume: ``sim generate``, ``detect``, ``train``, ``track`` and ``experiment`` are
SIGKILLed after seeded random delays, then resumed (or re-run), on tiny scenes.

Checked after every kill: every file a reader can see (not hidden) is byte-identical to the
same file of an uninterrupted run, and every completeness marker implies the whole output
(a sequence that ``SequenceReader.is_complete()`` says is complete has all its files; a
checkpoint that ``FeatureNet.load`` reads comes with its curves; a tracks file with its world
model and GT; a results.json with the full run), and no process carrying the killed run's mark
(``MINKSORT_OWNER``, minksort.workers) is still running. Checked at the end: the resumed output is
byte-identical to the uninterrupted one, no lock or temporary file is left behind.

Both runs write to the same absolute path (the reference is moved aside first), because
detection files and world models record their inputs' absolute paths. Only timing is
excluded: ``summary.json`` (documented outside the format), ``stages.json``, the
``seconds`` of results.json and the run time line of results.md.

Size: ``MINKSORT_KILL_POINTS`` kill points (default 20) spread over the five commands,
``MINKSORT_KILL_SEED`` (default 17) seeds the delays. The commands run as children of a fork
server (tests/cli_forkserver.py) that has imported the package once, so a kill point costs
the work it interrupts, not an interpreter start.
"""

import json
import os
import re
import shutil
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from minksort.features import FeatureNet
from minksort.io.dataset import SequenceReader
from minksort.io.detections import load_detections
from minksort.io.lock import owned_processes

KILL_POINTS = int(os.environ.get("MINKSORT_KILL_POINTS", "20"))
KILL_SEED = int(os.environ.get("MINKSORT_KILL_SEED", "17"))
# share of the kill points per command (the experiment has the most stages and files)
SHARES = {"experiment": 0.4, "generate": 0.2, "detect": 0.15, "train": 0.15, "track": 0.1}
TIMING_FILES = {"summary.json", "stages.json"}


def _points(command: str) -> int:
    return max(1, round(KILL_POINTS * SHARES[command]))


class Server:
    def __init__(self, workdir: Path):
        env = dict(os.environ, MUJOCO_GL=os.environ.get("MUJOCO_GL", "egl"))
        self.proc = subprocess.Popen([sys.executable, str(Path(__file__).parent / "cli_forkserver.py")],
                                     stdin=subprocess.PIPE, stdout=subprocess.PIPE, text=True, env=env)
        assert "ready" in json.loads(self.proc.stdout.readline())
        self.workdir = workdir
        self.log = workdir / "commands.log"

    def run(self, argv, kill_after=None) -> dict:
        req = {"argv": [str(a) for a in argv], "cwd": str(self.workdir), "log": str(self.log),
               "kill_after": kill_after}
        with open(self.log, "a") as f:
            f.write(f"\n$ minksort {' '.join(req['argv'])}  (kill after {kill_after})\n")
        self.proc.stdin.write(json.dumps(req) + "\n")
        self.proc.stdin.flush()
        return json.loads(self.proc.stdout.readline())

    def close(self):
        self.proc.stdin.close()
        self.proc.wait(timeout=60)


@pytest.fixture(scope="module")
def work(tmp_path_factory):
    return tmp_path_factory.mktemp("kill")


@pytest.fixture(scope="module")
def server(work):
    s = Server(work)
    yield s
    s.close()


def visible_files(root: Path) -> dict:
    """relative path -> bytes of every file no component of whose path is hidden."""
    out = {}
    for p in sorted(root.rglob("*")):
        rel = p.relative_to(root)
        if p.is_file() and not any(part.startswith(".") for part in rel.parts):
            out[str(rel)] = p.read_bytes()
    return out


def hidden_files(root: Path) -> list:
    return sorted(str(p.relative_to(root)) for p in root.rglob(".*"))


def normalised(rel: str, data: bytes):
    """The bytes that must match, timing taken out (None: not compared)."""
    name = os.path.basename(rel)
    if name in TIMING_FILES:
        return None
    if name == "results.json":
        d = json.loads(data)
        d.pop("seconds", None)
        return d
    if name == "results.md":
        return re.sub(rb"Run time \d+ s", b"Run time N s", data)
    if name == "sequence.json":
        # the header of a sequence being written says so ("complete": false, frames so far);
        # everything else in it is final from the start
        d = json.loads(data)
        if d.get("complete") is False:
            return {k: v for k, v in d.items() if k not in ("complete", "num_frames")}
    return data


def _provisional(rel: str, data: bytes) -> bool:
    return os.path.basename(rel) == "sequence.json" and json.loads(data).get("complete") is False


def assert_same(now: dict, ref: dict, where: str, complete: bool) -> None:
    """Every visible file of ``now`` equals ``ref``'s; with ``complete``, no file is missing."""
    extra = sorted(set(now) - set(ref))
    assert not extra, f"{where}: files the uninterrupted run does not have: {extra[:5]}"
    for rel, data in now.items():
        theirs = normalised(rel, ref[rel])
        if _provisional(rel, data) and isinstance(theirs, bytes):
            theirs = {k: v for k, v in json.loads(theirs).items() if k not in ("complete", "num_frames")}
        assert normalised(rel, data) == theirs, f"{where}: {rel} differs"
    if complete:
        missing = sorted(r for r in set(ref) - set(now) if normalised(r, ref[r]) is not None)
        assert not missing, f"{where}: looks complete but lacks {missing[:5]}"


def reference(server, argv, out: Path) -> tuple:
    """Run uninterrupted, keep the files in memory, move the output aside."""
    r = server.run(argv)
    assert r["rc"] == 0, server.log.read_text()[-3000:]
    files = visible_files(out) if out.is_dir() else {}
    shutil.move(str(out), str(out) + ".ref")
    return files, r["seconds"]


def kill_chain(server, first, resume, points, seconds, rng, out: Path, check) -> dict:
    """``points`` SIGKILLs of ``first`` then ``resume`` (seeded delays), ``check()`` after each,
    then ``resume`` to the end. A run that finishes before its kill is checked whole, its
    output removed, and the chain starts over, so every point is a kill."""
    kills, restarts, attempts = 0, 0, 0
    argv = first
    while kills < points:
        attempts += 1
        assert attempts <= 4 * points, "the commands finished before every kill; delays too long?"
        # delays a fraction of the whole run, so that the chain walks through it
        delay = float(rng.uniform(0.3, 1.6)) * seconds / (points + 1)
        r = server.run(argv, kill_after=delay)
        if r["killed"]:
            kills += 1
            # nothing of the killed run is left at work (its pool workers die with it)
            assert _wait_gone(r["mark"]), f"processes of the killed run left: {owned_processes(r['mark'])}"
            check()
            argv = resume
            continue
        assert r["rc"] == 0, server.log.read_text()[-3000:]
        check(final=True)
        shutil.rmtree(out) if out.is_dir() else None
        restarts += 1
        argv = first
        # the machine got faster than during the reference run: scale the delays to this run
        seconds = min(seconds, r["seconds"])
    r = server.run(resume)
    assert r["rc"] == 0, server.log.read_text()[-3000:]
    check(final=True)
    return {"kills": kills, "restarts": restarts}


STATS: dict = {}


def _wait_gone(mark: str, timeout: float = 20.0) -> bool:
    # a bound, not a timing: a worker still importing when its parent died runs its watchdog
    # only once the import is done, which takes seconds on a loaded machine
    import time

    end = time.monotonic() + timeout
    while owned_processes(mark) and time.monotonic() < end:
        time.sleep(0.05)
    return not owned_processes(mark)


def _leftovers(out: Path) -> list:
    return hidden_files(out)


# --------------------------------------------------------------------------- sim generate

@pytest.fixture(scope="module")
def dataset(server, work):
    """Two tiny plants generated with kills; then the input of detect, train and track."""
    out = work / "gen"
    argv = ["sim", "generate", "--preset", "tiny", "--plants", "2", "--views", "2x2", "--out", out,
            "--no-progress", "--workers", "1"]
    ref, seconds = reference(server, argv, out)
    rng = np.random.default_rng([KILL_SEED, 1])

    def check(final=False):
        now = visible_files(out) if out.is_dir() else {}
        assert_same(now, ref, "sim generate", complete=final)
        for d in sorted(out.glob("plant-*")) if out.is_dir() else []:
            try:
                r = SequenceReader(d)
            except (OSError, ValueError):
                continue  # no readable header yet: nothing looks complete
            mine = {k[len(d.name) + 1:]: v for k, v in now.items() if k.startswith(d.name + "/")}
            theirs = {k[len(d.name) + 1:]: v for k, v in ref.items() if k.startswith(d.name + "/")}
            if r.is_complete():
                # every file, the contact sheet and summary.json (timing: present, not compared) too
                need = set(theirs)
                assert need <= set(mine), f"{d.name} is_complete() but lacks {sorted(need - set(mine))[:5]}"
            for n in range(1, r.num_frames + 1):  # the frames an incomplete reader exposes
                f = r.frame(n)
                assert f["rgb"].shape == (120, 160, 3)
        if final:
            assert _leftovers(out) == [], _leftovers(out)

    STATS["generate"] = kill_chain(server, argv, argv + ["--resume"], _points("generate"), seconds, rng, out, check)
    return out


def test_generate_survives_kills(dataset):
    assert STATS["generate"]["kills"] >= _points("generate")
    assert all(SequenceReader(d).is_complete() for d in dataset.glob("plant-*"))


# --------------------------------------------------------------------------- detect

def test_detect_survives_kills(server, work, dataset):
    out = work / "det"
    argv = ["detect", "--dataset", dataset, "--out", out, "--quiet"]
    ref, seconds = reference(server, argv, out)
    rng = np.random.default_rng([KILL_SEED, 2])

    def check(final=False):
        now = visible_files(out) if out.is_dir() else {}
        assert_same(now, ref, "detect", complete=final)
        for p in sorted(out.glob("*.npz")) if out.is_dir() else []:
            dets = load_detections(p)  # a visible file always reads (and equals the reference)
            assert len(dets["frame"]) == len(dets["clouds"])

    STATS["detect"] = kill_chain(server, argv, argv, _points("detect"), seconds, rng, out, check)
    assert STATS["detect"]["kills"] >= _points("detect")
    assert _leftovers(out) == []


# --------------------------------------------------------------------------- train

def test_train_survives_kills(server, work, dataset):
    out = work / "train"
    model = out / "m.safetensors"
    argv = ["train", "--dataset", dataset, "--plants", "0,1", "--epochs", "2", "--out", model, "--no-progress"]
    ref, seconds = reference(server, argv, out)
    rng = np.random.default_rng([KILL_SEED, 3])

    def check(final=False):
        now = visible_files(out) if out.is_dir() else {}
        # the checkpoint is written last: once it reads, the curves are there too
        done = model.exists()
        if done:
            FeatureNet.load(model)
        assert_same(now, ref, "train", complete=final or done)

    STATS["train"] = kill_chain(server, argv, argv, _points("train"), seconds, rng, out, check)
    assert STATS["train"]["kills"] >= _points("train")
    assert _leftovers(out) == []


# --------------------------------------------------------------------------- track

def test_track_survives_kills(server, work, dataset):
    det = work / "det-in"
    r = server.run(["detect", "--dataset", dataset / "plant-0000", "--out", det / "d.npz", "--quiet"])
    assert r["rc"] == 0
    out = work / "trk"
    argv = ["track", "--dataset", dataset / "plant-0000", "--detections", det / "d.npz", "--order", "random",
            "--out", out / "t.txt", "--world-out", out / "world.json", "--gt-out", out / "gt.txt"]
    ref, seconds = reference(server, argv, out)
    rng = np.random.default_rng([KILL_SEED, 4])

    def check(final=False):
        now = visible_files(out) if out.is_dir() else {}
        assert_same(now, ref, "track", complete=final or (out / "t.txt").exists())

    STATS["track"] = kill_chain(server, argv, argv, _points("track"), seconds, rng, out, check)
    assert STATS["track"]["kills"] >= _points("track")
    assert _leftovers(out) == []


# --------------------------------------------------------------------------- experiment

def test_experiment_survives_kills(server, work):
    out = work / "exp"
    argv = ["experiment", "--preset", "tiny", "--out", out, "--workers", "1", "--no-progress"]
    ref, seconds = reference(server, argv, out)
    rng = np.random.default_rng([KILL_SEED, 5])

    def check(final=False):
        now = visible_files(out) if out.is_dir() else {}
        done = (out / "results.json").exists()
        assert_same(now, ref, "experiment", complete=final or done)
        for p in sorted(out.rglob("*.npz")):
            if not any(part.startswith(".") for part in p.relative_to(out).parts):
                load_detections(p)
        for p in sorted(out.glob("models/*.safetensors")):
            FeatureNet.load(p)

    STATS["experiment"] = kill_chain(server, argv, argv, _points("experiment"), seconds, rng, out, check)
    assert STATS["experiment"]["kills"] >= _points("experiment")
    assert _leftovers(out) == []
    total = sum(s["kills"] for s in STATS.values())
    print(f"kill points: {STATS} ({total} kills)")


# --------------------------------------------------------------------------- leftovers of a kill

def test_killed_writers_temporaries_are_recognised_and_ignored(tmp_path):
    from minksort.experiments.stages import Stages
    from minksort.io.atomic import atomic_open, remove_temporaries, remove_temporaries_of

    (tmp_path / "models").mkdir()
    (tmp_path / "models" / "ce.safetensors").write_bytes(b"model")
    det = tmp_path / "detections" / "test"
    det.mkdir(parents=True)
    (det / "plant-0000-paper.npz").write_bytes(b"dets")
    before = Stages(tmp_path).fingerprint({"gates": 1})
    # a detect killed inside save_detections leaves its temporary (.npz suffix) behind: the
    # name atomic_open gives it, copied while the write is under way
    try:
        with atomic_open(det / "plant-0001-paper.npz", "wb", suffix=".npz") as f:
            f.write(b"half")
            (live,) = [n for n in os.listdir(det) if n.startswith(".")]
            shutil.copy(det / live, det / "copy")
            raise KeyboardInterrupt
    except KeyboardInterrupt:
        pass
    assert [n for n in os.listdir(det) if n.startswith(".")] == []  # an orderly interruption cleans up
    os.rename(det / "copy", det / live)
    (det / ".checkpoint.safetensors.tmp-4242").write_bytes(b"rust temporary")
    (det / ".keep-me").write_bytes(b"not a temporary")
    assert Stages(tmp_path).fingerprint({"gates": 1}) == before
    removed = sorted(os.path.basename(p) for p in remove_temporaries(tmp_path))
    assert removed == [".checkpoint.safetensors.tmp-4242", live]
    assert sorted(os.listdir(det)) == [".keep-me", "plant-0000-paper.npz"]
    # beside one output (train, track, detect clean theirs under their lock)
    (det / ".t.txt.tmp-ab12cd34.tmp").write_bytes(b"half")
    (det / ".other.txt.tmp-ab12cd34.tmp").write_bytes(b"another output's")
    assert [os.path.basename(p) for p in remove_temporaries_of(det / "t.txt")] == [".t.txt.tmp-ab12cd34.tmp"]
    assert sorted(os.listdir(det)) == [".keep-me", ".other.txt.tmp-ab12cd34.tmp", "plant-0000-paper.npz"]
