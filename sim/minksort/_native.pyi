"""Type stubs of the Rust extension module ``minksort._native``.

Sections per binding file (crates/minksort-py/src/*.rs); keep each inside its section.
"""

import numpy as np
import numpy.typing as npt
from typing import Any, Optional, Sequence

__version__: str

# ---- tracker (crates/minksort-py/src/tracker.rs) -------------------------------------------

class Tracker:
    """The MinkSORT / 3D-SORT tracker (documented in ``minksort.tracking.Tracker``)."""

    def __init__(
        self,
        appearance_weight: float = 0.0,
        position_gate: float = 7.8147,
        feature_gate: Optional[float] = None,
        process_noise: float = 1e-3,
        covariance: str = "track",
        gallery_budget: Optional[int] = None,
        max_age: Optional[int] = None,
    ) -> None: ...
    def step(
        self,
        means: npt.ArrayLike,
        covs: npt.ArrayLike,
        boxes: Optional[npt.ArrayLike] = None,
        features: Optional[npt.ArrayLike] = None,
        scores: Optional[npt.ArrayLike] = None,
    ) -> npt.NDArray[np.int64]: ...
    def objects(self) -> dict[str, np.ndarray]: ...
    def last_stats(self) -> dict[str, int]: ...
    def __len__(self) -> int: ...
    @property
    def appearance_weight(self) -> float: ...
    @property
    def position_gate(self) -> float: ...
    @property
    def feature_gate(self) -> Optional[float]: ...
    @property
    def process_noise(self) -> float: ...
    @property
    def covariance(self) -> str: ...
    @property
    def gallery_budget(self) -> Optional[int]: ...
    @property
    def max_age(self) -> Optional[int]: ...
    @property
    def feature_dim(self) -> Optional[int]: ...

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
