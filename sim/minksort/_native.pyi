"""Type stubs of the Rust extension module ``minksort._native``.

Sections per binding file (crates/minksort-py/src/*.rs); keep each inside its section.
"""

import numpy as np
import numpy.typing as npt
from typing import Any, Optional, Sequence

__version__: str

# ---- tracker (crates/minksort-py/src/tracker.rs) -------------------------------------------

# ---- eval (crates/minksort-py/src/eval.rs) ---------------------------------------------------

def read_mot(path: str, kind: str = "tracker") -> npt.NDArray[np.float64]:
    """Read a MOTChallenge file (kind "gt" or "tracker") into a float64 (M, C) array; ValueError
    names file, line and column of malformed input, OSError a missing file."""

def evaluate_items(
    items: list[tuple[Any, Any, Optional[int], Optional[npt.NDArray[np.bool_]]]],
    similarity: str = "iou",
    centre_d0: float = 0.05,
) -> tuple[list[dict[str, Any]], dict[str, Any]]:
    """Evaluate (gt, tracker, seq_length, gt_ignore) items; gt/tracker are paths or float64
    (M, >=6) arrays. Returns (per-sequence metric dicts, TrackEval-combined dict)."""


# ---- geom (crates/minksort-py/src/geom.rs) ---------------------------------------------------

# ---- net (crates/minksort-py/src/net.rs) -----------------------------------------------------
