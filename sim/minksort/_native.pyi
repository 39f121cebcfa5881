"""Type stubs of the Rust extension module ``minksort._native``.

Sections per binding file (crates/minksort-py/src/*.rs); keep each inside its section.
"""

import numpy as np
import numpy.typing as npt
from typing import Any, Optional, Sequence

__version__: str

# ---- tracker (crates/minksort-py/src/tracker.rs) -------------------------------------------

# ---- eval (crates/minksort-py/src/eval.rs) ---------------------------------------------------

# ---- geom (crates/minksort-py/src/geom.rs) ---------------------------------------------------

# ---- net (crates/minksort-py/src/net.rs) -----------------------------------------------------

class FeatureNet:
    """Native MinkSORT feature network; use :class:`minksort.FeatureNet` (features.py)."""

    def __init__(
        self,
        seed: int = 0,
        widths: Optional[Sequence[int]] = None,
        strides: Optional[Sequence[int]] = None,
        hidden: Optional[int] = None,
        pooling: Optional[str] = None,
        voxel_size: Optional[float] = None,
        coord_scale: Optional[float] = None,
    ) -> None: ...
    def fit(
        self,
        clouds: Sequence[npt.NDArray[np.float32]],
        labels: Sequence[int],
        loss: str = "ce",
        epochs: int = 40,
        val_clouds: Optional[Sequence[npt.NDArray[np.float32]]] = None,
        val_labels: Optional[Sequence[int]] = None,
        centres: Optional[npt.NDArray[np.float32]] = None,
        val_centres: Optional[npt.NDArray[np.float32]] = None,
        batch_size: int = 32,
        lr: Optional[float] = None,
        weight_decay: Optional[float] = None,
        augment: bool = True,
        val_fraction: Optional[float] = None,
        train_seed: Optional[int] = None,
        callback: Optional[Any] = None,
        centre_weight: Optional[float] = None,
        triplet_weight: Optional[float] = None,
        triplet_margin: Optional[float] = None,
    ) -> dict[str, Any]: ...
    def embed(
        self,
        clouds: Sequence[npt.NDArray[np.float32]],
        centres: Optional[npt.NDArray[np.float32]] = None,
    ) -> npt.NDArray[np.float32]: ...
    def save(self, path: str) -> None: ...
    @staticmethod
    def load(path: str) -> "FeatureNet": ...
    @property
    def feature_gate(self) -> Optional[float]: ...
    @property
    def feature_dim(self) -> int: ...
    @property
    def seed(self) -> int: ...
    @property
    def classes(self) -> list[int]: ...
    @property
    def architecture_json(self) -> str: ...
    @property
    def training_json(self) -> Optional[str]: ...
    def parameters_bytes(self) -> bytes: ...
