"""A user's tracker outside the package (tests of the plug-in protocol): each detection takes
the id of the nearest object seen before (not yet taken in this frame) if closer than ``GATE``
metres, else a new id; a
detection with a score below ``REPORT`` is tracked but not reported (id 0). The same tracker
twice: a class (``tests.plugins.nearest:Nearest``) and a JSON-lines process (``python
tests/plugins/nearest.py``, the reference client of docs/bench.md)."""

from __future__ import annotations

import json
import sys

GATE = 0.05
REPORT = 0.3


class Nearest:
    def reset(self, sequence: dict) -> None:
        self.objects: list[tuple[int, list[float]]] = []
        self.sequence = sequence

    def step(self, frame) -> list[int]:
        return self.assign([list(map(float, m)) for m in frame.means], [float(s) for s in frame.scores])

    def assign(self, means: list, scores: list) -> list[int]:
        out = []
        taken = set()  # an object takes one detection per frame
        for m, s in zip(means, scores):
            best, dist = None, GATE
            for k, (oid, c) in enumerate(self.objects):
                if k in taken:
                    continue
                d = sum((a - b) ** 2 for a, b in zip(m, c)) ** 0.5
                if d < dist:
                    best, dist = k, d
            if best is None:
                self.objects.append((len(self.objects) + 1, m))
                oid = len(self.objects)
                taken.add(len(self.objects) - 1)
            else:
                taken.add(best)
                oid = self.objects[best][0]
                self.objects[best] = (oid, m)
            out.append(oid if s >= REPORT else 0)
        return out


class NearestWantingFeatures(Nearest):
    """:class:`Nearest` that asks for the bench's features and ignores them (benches/bench_plugins.py:
    what sending them costs)."""

    wants = ("features",)


class NearestWantingCrops(Nearest):
    """:class:`Nearest` that asks for RGB-D crops and ignores them."""

    wants = ("crops",)


def serve(ready: dict, reset, frame_ids) -> int:
    """Answer every message of minksort-bench/1 on stdin: ``ready`` to the hello, ``reset(msg)``
    per sequence, ``frame_ids(msg["detections"])`` per frame."""
    for line in sys.stdin:
        msg = json.loads(line)
        kind = msg.get("type")
        if kind == "hello":
            reply = ready
        elif kind == "sequence":
            reset(msg)
            continue
        elif kind == "frame":
            reply = {"ids": frame_ids(msg["detections"])}
        elif kind == "end":
            return 0
        else:
            continue
        sys.stdout.write(json.dumps(reply) + "\n")
        sys.stdout.flush()
    return 0


def main(argv: list) -> int:
    """The JSON-lines client of the nearest-object tracker (``--wants a,b``: ask for extra inputs
    and ignore them, as the benchmark of their cost does)."""
    t = Nearest()
    ready = {"type": "ready", "name": "nearest (process)"}
    if argv[:1] == ["--wants"] and len(argv) == 2:
        ready["wants"] = argv[1].split(",")
    return serve(ready, t.reset, lambda d: t.assign(d["means"], d["scores"]))


if __name__ == "__main__":
    raise SystemExit(main(sys.argv[1:]))
