"""A tracker of your own, fed frame by frame: in-process classes and external processes.

A tracker spec names where a tracker comes from (:func:`load_tracker`):

- a built-in configuration without trained features (``3d-sort``, ``3d-sort+public-code``, ...:
  :func:`minksort.trackers.parse_tracker`);
- ``module:Class``, or the name of an entry point of the group ``minksort.trackers``: a class
  whose instances have ``reset(sequence)`` (a dict: ``name``, ``num_frames``, ``intrinsics``)
  and ``step(frame) -> ids``;
- ``cmd:COMMAND``: any executable that speaks :data:`PROTOCOL` as JSON lines on its stdin and
  stdout (docs/bench.md): the bench writes ``{"type": "hello", "protocol": ...}`` and waits for
  ``{"type": "ready", "name": ...}``; then per sequence ``{"type": "sequence", ...}`` and per
  frame ``{"type": "frame", "step", "frame", "T_world_camera", "intrinsics", "detections":
  {"means", "covs", "boxes", "scores", "radii"}}``, each answered by ``{"ids": [...]}``; at the
  end ``{"type": "end"}``.

A tracker may ask for more of each detection than the default fields: a class by a ``wants``
attribute, a process by ``"wants"`` in its ready answer, naming inputs of :data:`EXTRA_INPUTS`:

- ``"clouds"``: each detection's (P, 6) world XYZRGB points (``frame.clouds``; in a ``frame``
  message ``detections.clouds``, one list of ``[x, y, z, r, g, b]`` per detection);
- ``"crops"``: each detection's RGB-D crop of the frame at its box (``frame.crops``: dicts of
  ``rgb`` (h, w, 3) uint8, ``depth`` (h, w) float32 metres, 0 = no depth, ``origin`` (left, top);
  in a message ``detections.crops``: ``{"origin": [l, t], "shape": [h, w], "rgb": base64 of the
  h*w*3 bytes row by row, "depth": base64 of h*w little-endian float32}``);
- ``"features"``: each detection's appearance feature by a finished run's network (``bench run
  --from-run RUN [--features LOSS]``): ``frame.features`` (N, D) float32 unit rows; in a message
  ``detections.features``, one list of D numbers per detection.

An unknown name is an error before the first frame.

Either way a tracker sees one frame at a time and never the ground truth: frame k is handed
over only once the answer for frame k - 1 is in. ``ids`` has one integer per detection; an id
<= 0 means "not reported" (no output row). A tracker that crashes, hangs past the per-frame
timeout, answers garbage or the wrong number of ids raises :class:`TrackerError`, naming the
tracker, the sequence and the step.
"""

from __future__ import annotations

import abc
import base64
import importlib
import json
import os
import select
import shlex
import subprocess
import time
from dataclasses import dataclass
from typing import Any, Callable, Optional, Sequence

import numpy as np

from ..pipeline.frames import Frame
from ..workers import child_environment

__all__ = ["PROTOCOL", "TrackerError", "TrackerSession", "load_tracker", "frame_message", "DEFAULT_TIMEOUT",
           "EXTRA_INPUTS"]

#: the name and version of the JSON-lines protocol of ``cmd:`` trackers
PROTOCOL = "minksort-bench/1"
#: seconds a tracker may take for one answer (the hello included) before it counts as hung
DEFAULT_TIMEOUT = 30.0
#: ``importlib.metadata`` entry-point group of installed trackers
ENTRY_POINT_GROUP = "minksort.trackers"
#: what a tracker may ask for beyond means, covariances, boxes, scores, radii and the camera
EXTRA_INPUTS = ("clouds", "crops", "features")


class TrackerError(ValueError):
    """A tracker broke the protocol (crash, hang, garbage, wrong ids); the message names it,
    the sequence and the step."""


@dataclass(frozen=True)
class SequenceInfo:
    """What a tracker is told of a sequence before its first frame."""

    name: str
    num_frames: int
    intrinsics: Optional[dict] = None

    def as_dict(self) -> dict:
        return {"name": self.name, "num_frames": int(self.num_frames), "intrinsics": self.intrinsics}


class TrackerSession(abc.ABC):
    """One tracker over a run of sequences: ``sequence(info)`` gives the per-sequence
    :class:`~minksort.pipeline.frames.FrameTracker` that :func:`~minksort.pipeline.frames.track_frames`
    feeds; ``close()`` ends it (for a process: ``end``, then waits for it to exit)."""

    name: str = "tracker"
    #: the :data:`EXTRA_INPUTS` this tracker asked for
    wants: frozenset = frozenset()

    @abc.abstractmethod
    def sequence(self, info: SequenceInfo):
        """The tracker of one sequence (told ``info`` before its first frame)."""

    def close(self) -> None:
        """End the session (in-process trackers have nothing to end)."""

    def __enter__(self) -> "TrackerSession":
        return self

    def __exit__(self, *exc: Any) -> None:
        self.close()


def load_tracker(spec: str, timeout: float = DEFAULT_TIMEOUT, options: Optional[dict] = None) -> TrackerSession:
    """The tracker session of ``spec`` (module docstring); ValueError naming a spec it cannot load."""
    if not isinstance(spec, str) or not spec.strip():
        raise ValueError(f"tracker spec must be a non-empty string, got {spec!r}")
    spec = spec.strip()
    if spec.startswith("cmd:"):
        argv = shlex.split(spec[4:])
        if not argv:
            raise ValueError(f"tracker spec {spec!r}: no command after 'cmd:'")
        return CommandSession(argv, spec, timeout)
    if ":" in spec:
        module, _, attr = spec.partition(":")
        try:
            cls = getattr(importlib.import_module(module), attr)
        except (ImportError, AttributeError) as exc:
            raise ValueError(f"tracker spec {spec!r}: cannot load {attr!r} from module {module!r} ({exc})") from None
        return ClassSession(cls, spec)
    entry = _entry_point(spec)
    if entry is not None:
        return ClassSession(entry.load(), spec)
    from . import parse_tracker

    try:
        named = parse_tracker(spec)
    except ValueError as exc:
        raise ValueError(f"tracker spec {spec!r} is not 'cmd:COMMAND', 'module:Class', an entry point of "
                         f"{ENTRY_POINT_GROUP!r} or a built-in tracker ({exc})") from None
    if named.features is not None or named.tuned:
        raise ValueError(f"tracker {spec!r} needs a run's networks or choices on its training plants: run it "
                         "with `minksort experiment --trackers`, or on a suite with `minksort bench run ... "
                         "--from-run RUN` (a finished experiment run that has them)")
    return BuiltinSession(named.setup(), spec, options or {})


def _wants(asked: Any, name: str) -> frozenset:
    """The extra inputs a tracker asked for, checked against :data:`EXTRA_INPUTS`."""
    if asked is None:
        return frozenset()
    if isinstance(asked, str) or not all(isinstance(w, str) for w in asked):
        raise ValueError(f"tracker {name}: 'wants' must be a list of names, got {asked!r}")
    unknown = sorted(set(asked) - set(EXTRA_INPUTS))
    if unknown:
        raise ValueError(f"tracker {name}: asks for {unknown}, which the bench does not give "
                         f"(it can give {list(EXTRA_INPUTS)})")
    return frozenset(asked)


def _entry_point(name: str):
    from importlib.metadata import entry_points

    eps = entry_points()
    # Python 3.10+ selects by group; 3.9 returns a dict of groups
    group = eps.select(group=ENTRY_POINT_GROUP) if hasattr(eps, "select") else eps.get(ENTRY_POINT_GROUP, [])
    return next((ep for ep in group if ep.name == name), None)


def _check_ids(ids: Any, n: int, where: str) -> np.ndarray:
    try:
        arr = np.asarray(ids)
    except (TypeError, ValueError):
        raise TrackerError(f"{where}: ids must be a list of integers, got {str(ids)[:80]}") from None
    if arr.shape != (n,) or (n and not (np.issubdtype(arr.dtype, np.integer)
                                        or (arr.dtype == object and all(isinstance(v, int) and not isinstance(v, bool)
                                                                        for v in arr)))):
        raise TrackerError(f"{where}: {n} detections but the answer has {arr.shape} {arr.dtype} ids "
                           "(one integer each)")
    arr = arr.astype(np.int64)
    shown = arr[arr > 0]
    if len(np.unique(shown)) != len(shown):
        dup = int(next(v for v in shown if np.sum(shown == v) > 1))
        raise TrackerError(f"{where}: id {dup} is given to two detections of the frame (an object is one "
                           "detection per frame; report the others with id 0)")
    return arr


# ---- in-process -------------------------------------------------------------------------------

class BuiltinSession(TrackerSession):
    """A built-in configuration (:class:`~minksort.trackers.TrackerSetup`): a fresh Rust tracker per sequence."""

    def __init__(self, setup, name: str, options: dict):
        self.setup, self.name, self.options = setup, name, options

    def sequence(self, info: SequenceInfo):
        return self.setup.build(self.options)


class ClassSession(TrackerSession):
    """A class with ``reset(sequence)`` and ``step(frame) -> ids``; one instance for the run."""

    def __init__(self, cls: Callable[[], Any], name: str):
        try:
            self.obj = cls()
        except Exception as exc:  # noqa: BLE001 - a user's constructor: named in the error
            raise TrackerError(f"tracker {name}: its constructor failed ({type(exc).__name__}: {exc})") from None
        for method in ("reset", "step"):
            if not callable(getattr(self.obj, method, None)):
                raise ValueError(f"tracker {name}: {type(self.obj).__name__} has no {method}() method")
        self.name = name
        self.wants = _wants(getattr(self.obj, "wants", None), name)

    def sequence(self, info: SequenceInfo):
        try:
            self.obj.reset(info.as_dict())
        except Exception as exc:  # noqa: BLE001 - a user's code: named in the error
            raise TrackerError(f"tracker {self.name}, sequence {info.name}: reset failed "
                               f"({type(exc).__name__}: {exc})") from None
        return _ClassFrames(self, info)


class _ClassFrames:
    def __init__(self, session: ClassSession, info: SequenceInfo):
        self.session, self.info = session, info

    def step(self, frame: Frame) -> np.ndarray:
        where = f"tracker {self.session.name}, sequence {self.info.name}, step {frame.step}"
        try:
            ids = self.session.obj.step(frame)
        except Exception as exc:  # noqa: BLE001 - a user's code: named in the error
            raise TrackerError(f"{where}: step failed ({type(exc).__name__}: {exc})") from None
        return _check_ids(ids, len(frame), where)


# ---- an external process ---------------------------------------------------------------------

def frame_message(frame: Frame) -> dict:
    """The ``frame`` message of :data:`PROTOCOL` for one frame (plain JSON values)."""
    cam = frame.camera
    return {"type": "frame", "step": int(frame.step), "frame": int(frame.frame),
            "T_world_camera": None if cam is None else np.asarray(cam.T_world_camera).tolist(),
            "intrinsics": None if cam is None else dict(cam.intrinsics),
            "detections": {"means": frame.means.tolist(), "covs": frame.covs.tolist(),
                           "boxes": frame.boxes.tolist(), "scores": frame.scores.tolist(),
                           "radii": None if frame.radii is None else frame.radii.tolist(),
                           **({} if frame.clouds is None else
                              {"clouds": [np.asarray(c, dtype=np.float64).tolist() for c in frame.clouds]}),
                           **({} if frame.crops is None else {"crops": [_crop_message(c) for c in frame.crops]}),
                           **({} if frame.features is None else
                              {"features": np.asarray(frame.features, dtype=np.float64).tolist()})}}


def _crop_message(crop: dict) -> dict:
    """One RGB-D crop as JSON: its pixels as base64 of fixed layouts (a crop of 100 x 100 pixels
    is 40 kB of floats; as JSON numbers it would be several times that)."""
    rgb = np.ascontiguousarray(crop["rgb"], dtype=np.uint8)
    depth = np.ascontiguousarray(crop["depth"], dtype="<f4")
    return {"origin": [int(v) for v in crop["origin"]], "shape": list(depth.shape),
            "rgb": base64.b64encode(rgb.tobytes()).decode("ascii"),
            "depth": base64.b64encode(depth.tobytes()).decode("ascii")}


class CommandSession(TrackerSession):
    """A ``cmd:`` tracker: one process for the run, JSON lines both ways (module docstring)."""

    def __init__(self, argv: Sequence[str], name: str, timeout: float):
        self.name, self.timeout = name, float(timeout)
        try:
            # named as this process's child (minksort.workers): a run that takes over the lock
            # of a killed run waits for (or ends) a tracker process the killed one left; a
            # client also sees end-of-file on its stdin when this process dies
            self.proc = subprocess.Popen(list(argv), stdin=subprocess.PIPE, stdout=subprocess.PIPE,
                                         stderr=subprocess.PIPE, text=True, bufsize=1,
                                         env=child_environment())
        except OSError as exc:
            raise ValueError(f"tracker {name}: cannot start {argv[0]!r} ({exc.strerror or exc})") from None
        self._buf = ""
        answer = self._ask({"type": "hello", "protocol": PROTOCOL}, "the hello")
        if answer.get("type") != "ready":
            self._fail("the hello", f"expected {{\"type\": \"ready\"}}, got {str(answer)[:120]}")
        self.announced = str(answer.get("name", name))
        try:
            self.wants = _wants(answer.get("wants"), name)
        except ValueError:
            self.close()
            raise

    def sequence(self, info: SequenceInfo):
        self._send({"type": "sequence", **info.as_dict()}, f"sequence {info.name}")
        return _CommandFrames(self, info)

    def close(self) -> None:
        if self.proc.poll() is None:
            try:
                self._send({"type": "end"}, "the end")
                self.proc.stdin.close()
                self.proc.wait(timeout=self.timeout)
            except (TrackerError, subprocess.TimeoutExpired, OSError):
                pass
        if self.proc.poll() is None:
            self.proc.kill()
            self.proc.wait()
        for stream in (self.proc.stdout, self.proc.stderr):
            if stream is not None:
                stream.close()

    # -- the wire
    def _send(self, msg: dict, where: str) -> None:
        if self.proc.poll() is not None:
            self._fail(where, f"the process exited (code {self.proc.returncode})")
        try:
            self.proc.stdin.write(json.dumps(msg, separators=(",", ":")) + "\n")
            self.proc.stdin.flush()
        except (BrokenPipeError, OSError):
            self._fail(where, "the process closed its input")

    def _ask(self, msg: dict, where: str) -> dict:
        self._send(msg, where)
        line = self._read_line(where)
        try:
            answer = json.loads(line)
        except ValueError:
            self._fail(where, f"answered garbage: {line[:120]!r}")
        if not isinstance(answer, dict):
            self._fail(where, f"answered {line[:120]!r}, not a JSON object")
        return answer

    def _read_line(self, where: str) -> str:
        deadline = time.monotonic() + self.timeout
        fd = self.proc.stdout.fileno()
        while "\n" not in self._buf:
            left = deadline - time.monotonic()
            if left <= 0:
                self.proc.kill()
                self._fail(where, f"no answer within {self.timeout:g} s (hung; killed)")
            ready, _, _ = select.select([fd], [], [], left)
            if not ready:
                continue
            chunk = os.read(fd, 1 << 16).decode("utf-8", errors="replace")
            if not chunk:
                self.proc.wait()
                self._fail(where, f"the process exited (code {self.proc.returncode})")
            self._buf += chunk
        line, _, self._buf = self._buf.partition("\n")
        return line

    def _fail(self, where: str, what: str) -> None:
        tail = ""
        if self.proc.poll() is not None and self.proc.stderr is not None:
            try:
                tail = self.proc.stderr.read()[-500:].strip()
            except (OSError, ValueError):
                tail = ""
        raise TrackerError(f"tracker {self.name}, {where}: {what}" + (f"; its stderr ends: {tail}" if tail else ""))


class _CommandFrames:
    def __init__(self, session: CommandSession, info: SequenceInfo):
        self.session, self.info = session, info

    def step(self, frame: Frame) -> np.ndarray:
        where = f"sequence {self.info.name}, step {frame.step}"
        answer = self.session._ask(frame_message(frame), where)
        if "ids" not in answer:
            self.session._fail(where, f"answered {str(answer)[:120]} without 'ids'")
        try:
            return _check_ids(answer["ids"], len(frame), f"tracker {self.session.name}, {where}")
        except TrackerError:
            raise
