"""A tracker that asks for the detections' RGB-D crops (tests of the plug-in protocol's
``wants``): the nearest-object rule of :mod:`nearest`, reporting only detections whose crop is
at least as red as it is green (integer sums of the crop's pixels, so that a class and a process
decide alike). Its depth must be metres with 0 for no depth. A class (``plugins.ripe:Ripe``) and
a JSON-lines process (``python tests/plugins/ripe.py``) that must give the same card."""

from __future__ import annotations

import base64
import struct
import sys
from pathlib import Path

sys.path.insert(0, str(Path(__file__).parent))
from nearest import Nearest, serve  # noqa: E402


def ripe(red: int, green: int, depths: list) -> float:
    if any(d < 0 or d != d for d in depths):
        raise ValueError("a crop's depth must be metres >= 0")
    return 1.0 if red >= green else 0.0


class Ripe(Nearest):
    wants = ("crops",)

    def step(self, frame) -> list[int]:
        if frame.crops is None or len(frame.crops) != len(frame):
            raise ValueError("the bench did not send one crop per detection")
        scores = []
        for c in frame.crops:
            rgb = c["rgb"].reshape(-1, 3).astype(int)
            scores.append(ripe(int(rgb[:, 0].sum()), int(rgb[:, 1].sum()), c["depth"].ravel().tolist()))
        return self.assign([list(map(float, m)) for m in frame.means], scores)


def _from_message(crop: dict) -> float:
    h, w = crop["shape"]
    rgb = base64.b64decode(crop["rgb"])
    depth = struct.unpack(f"<{h * w}f", base64.b64decode(crop["depth"]))
    if len(rgb) != h * w * 3:
        raise ValueError("a crop's rgb is not h * w * 3 bytes")
    return ripe(sum(rgb[0::3]), sum(rgb[1::3]), list(depth))


def main() -> int:
    t = Ripe()
    return serve({"type": "ready", "name": "ripe (process)", "wants": ["crops"]}, t.reset,
                 lambda d: t.assign(d["means"], [_from_message(c) for c in d["crops"]]))


if __name__ == "__main__":
    raise SystemExit(main())
