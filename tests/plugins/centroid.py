"""A tracker that asks for the detections' clouds (tests of the plug-in protocol's ``wants``):
the nearest-object rule of :mod:`nearest` on each cloud's centroid instead of the fitted centre.
A class (``tests.plugins.centroid:Centroid``) and a JSON-lines process (``python
tests/plugins/centroid.py``) that must give the same card."""

from __future__ import annotations

import sys
from pathlib import Path

sys.path.insert(0, str(Path(__file__).parent))
from nearest import Nearest, serve  # noqa: E402


def centroid(cloud) -> list:
    pts = [p[:3] for p in cloud]
    if not pts:
        raise ValueError("a detection without points")
    return [sum(p[i] for p in pts) / len(pts) for i in range(3)]


class Centroid(Nearest):
    wants = ("clouds",)

    def step(self, frame) -> list[int]:
        if frame.clouds is None or len(frame.clouds) != len(frame):
            raise ValueError("the bench did not send one cloud per detection")
        return self.assign([centroid(c.tolist()) for c in frame.clouds], [float(s) for s in frame.scores])


def main() -> int:
    t = Centroid()
    return serve({"type": "ready", "name": "centroid (process)", "wants": ["clouds"]}, t.reset,
                 lambda d: t.assign([centroid(c) for c in d["clouds"]], d["scores"]))


if __name__ == "__main__":
    raise SystemExit(main())
