"""A tracker that asks for the bench's appearance features (tests of the plug-in protocol's
``wants``): the nearest-object rule of :mod:`nearest` on a distance that adds, to the metres
between centres, 5 cm times the cosine distance between the detection's feature and the
object's last one. A class (``plugins.lookalike:Lookalike``) and a JSON-lines process (``python
tests/plugins/lookalike.py``) that must give the same card; both compute in Python floats."""

from __future__ import annotations

import sys
from pathlib import Path

sys.path.insert(0, str(Path(__file__).parent))
from nearest import GATE, REPORT, serve  # noqa: E402

WEIGHT = 0.05


class Lookalike:
    wants = ("features",)

    def reset(self, sequence: dict) -> None:
        self.objects: list[tuple[int, list, list]] = []

    def step(self, frame) -> list[int]:
        if frame.features is None or len(frame.features) != len(frame):
            raise ValueError("the bench did not send one feature per detection")
        return self.assign(frame.means.tolist(), frame.features.tolist(), frame.scores.tolist())

    def assign(self, means: list, feats: list, scores: list) -> list[int]:
        out, taken = [], set()
        for m, f, s in zip(means, feats, scores):
            best, dist = None, GATE
            for k, (oid, c, g) in enumerate(self.objects):
                if k in taken:
                    continue
                d = sum((a - b) ** 2 for a, b in zip(m, c)) ** 0.5 + WEIGHT * (1.0 - sum(a * b for a, b in zip(f, g)))
                if d < dist:
                    best, dist = k, d
            if best is None:
                self.objects.append((len(self.objects) + 1, m, f))
                best = len(self.objects) - 1
            taken.add(best)
            oid = self.objects[best][0]
            self.objects[best] = (oid, m, f)
            out.append(oid if s >= REPORT else 0)
        return out


def main() -> int:
    t = Lookalike()
    return serve({"type": "ready", "name": "lookalike (process)", "wants": ["features"]}, t.reset,
                 lambda d: t.assign(d["means"], d["features"], d["scores"]))


if __name__ == "__main__":
    raise SystemExit(main())
