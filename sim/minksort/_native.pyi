"""Type stubs of the Rust extension module ``minksort._native``.

Sections per binding file (crates/minksort-py/src/*.rs); keep each inside its section.

Defaults live in Rust only: an argument shown ``= ...`` may be omitted (or given as None) and
then takes the Rust crate's default, which the module exports (``TRACKER_DEFAULTS``,
``SPHERE_FIT_DEFAULTS``, ``CLOUD_DEFAULTS``, ``DEFAULT_CENTRE_D0``, ``TRAIN_DEFAULTS``).
"""

from typing import Any, Optional, Sequence

import numpy as np
import numpy.typing as npt

__version__: str

# ---- tracker (crates/minksort-py/src/tracker.rs) -------------------------------------------

#: The chi-square 0.95 quantile with 3 degrees of freedom: the paper's position gate.
CHI2_95_3DOF: float
#: ``Tracker``'s keyword arguments with their defaults (the paper's 3D-SORT baseline).
TRACKER_DEFAULTS: dict[str, Any]

class Tracker:
    """The MinkSORT / 3D-SORT tracker (documented in ``minksort.tracking.Tracker``)."""

    def __init__(
        self,
        appearance_weight: Optional[float] = ...,
        position_gate: Optional[float] = ...,
        feature_gate: Optional[float] = None,
        process_noise: Optional[float] = ...,
        covariance: Optional[str] = ...,
        gallery_budget: Optional[int] = None,
        max_age: Optional[int] = None,
        process_noise_clock: Optional[str] = ...,
        visibility: Optional[str] = ...,
        sensor_range: Optional[tuple[float, float]] = ...,
        image_margin: Optional[float] = ...,
        depth_margin: Optional[float] = ...,
        occlusion_margin: Optional[float] = ...,
        default_radius: Optional[float] = ...,
        existence_hit: Optional[float] = ...,
        existence_miss: Optional[float] = ...,
        existence_initial: Optional[float] = ...,
        existence_threshold: Optional[float] = ...,
        existence_max: Optional[float] = ...,
        delete_inactive: Optional[bool] = ...,
        n_init: Optional[int] = ...,
        soft_gate: Optional[bool] = ...,
    ) -> None: ...
    def step(
        self,
        means: npt.ArrayLike,
        covs: npt.ArrayLike,
        boxes: Optional[npt.ArrayLike] = None,
        features: Optional[npt.ArrayLike] = None,
        scores: Optional[npt.ArrayLike] = None,
        time: Optional[float] = None,
        camera: Optional[Camera] = None,
        radii: Optional[npt.ArrayLike] = None,
    ) -> npt.NDArray[np.int64]: ...
    def objects(self) -> dict[str, np.ndarray]: ...
    def expected_visible(self, camera: Camera) -> npt.NDArray[np.bool_]: ...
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
    def process_noise_clock(self) -> str: ...
    @property
    def covariance(self) -> str: ...
    @property
    def gallery_budget(self) -> Optional[int]: ...
    @property
    def max_age(self) -> Optional[int]: ...
    @property
    def n_init(self) -> int: ...
    @property
    def soft_gate(self) -> bool: ...
    @property
    def visibility(self) -> str: ...
    @property
    def visibility_options(self) -> dict[str, Any]: ...
    @property
    def feature_dim(self) -> Optional[int]: ...

class Camera:
    """A frame's camera for ``Tracker.step(..., camera=...)`` (documented in
    ``minksort.tracking.Camera``)."""

    def __init__(
        self,
        intrinsics: dict[str, Any],
        T_world_camera: npt.ArrayLike,
        depth: Optional[npt.ArrayLike] = None,
    ) -> None: ...
    @property
    def intrinsics(self) -> dict[str, Any]: ...
    @property
    def T_world_camera(self) -> npt.NDArray[np.float64]: ...
    @property
    def depth(self) -> Optional[npt.NDArray[np.float32]]: ...
    @property
    def centre(self) -> npt.NDArray[np.float64]: ...

# ---- eval (crates/minksort-py/src/eval.rs) ---------------------------------------------------

#: Distance (m) at which the centre similarity reaches 0 when ``centre_d0`` is not given.
DEFAULT_CENTRE_D0: float

def read_mot(path: str, kind: str = "tracker") -> npt.NDArray[np.float64]:
    """Read a MOTChallenge file (kind "gt" or "tracker") into a float64 (M, C) array; ValueError
    names file, line and column of malformed input, OSError a missing file."""

def evaluate_items(
    items: list[tuple[Any, Any, Optional[int], Optional[npt.NDArray[np.bool_]]]],
    similarity: str = "iou",
    centre_d0: Optional[float] = ...,
) -> tuple[list[dict[str, Any]], dict[str, Any]]:
    """Evaluate (gt, tracker, seq_length, gt_ignore) items; gt/tracker are paths (str or
    os.PathLike) or float64 (M, >=6) arrays. All files are read in parallel, without the GIL;
    items of paths only (gt_ignore None) never import numpy. Returns (per-sequence metric dicts,
    TrackEval-combined dict)."""

def clear_events_item(
    item: tuple[Any, Any, Optional[int], Optional[npt.NDArray[np.bool_]]],
    similarity: str = "iou",
    centre_d0: Optional[float] = ...,
) -> dict[str, Any]:
    """CLEAR's per-frame events of one (gt, tracker, seq_length, gt_ignore) item (as an entry of
    ``evaluate_items``), from the matching its CLEAR metrics are summed from. A dict of flat
    arrays ordered by frame then row: ``match_frame match_gt_row match_tracker_row match_gt_id
    match_tracker_id`` (int64), ``match_similarity`` (float64), ``match_previous`` (int64, the
    tracker id last matched to the gt id before; -1 none), ``match_switch`` (bool); ``fn_frame
    fn_row fn_id`` and ``fp_frame fp_row fp_id`` (int64); ``num_frames`` (int). Rows index the
    input tables. ``minksort.evaluation.clear_events`` splits them per frame."""


# ---- geom (crates/minksort-py/src/geom.rs) ---------------------------------------------------

#: Tomato radii (min, max) in metres that sphere fits accept by default.
DEFAULT_RADIUS_RANGE: tuple[float, float]
#: ``fit_sphere``'s / ``fit_spheres``' keyword arguments with their defaults.
SPHERE_FIT_DEFAULTS: dict[str, Any]
#: ``cloud_from_depth``'s keyword arguments ``depth_scale``, ``edge_jump``, ``cluster_gap``,
#: ``min_depth``, ``max_depth`` with their defaults.
CLOUD_DEFAULTS: dict[str, float]

def cloud_from_depth(
    mask: npt.NDArray[np.uint8], fx: float, fy: float, cx: float, cy: float,
    t_world_camera: npt.NDArray[np.float64],
    depth_m: Optional[npt.NDArray[np.float32]] = None,
    depth_raw: Optional[npt.NDArray[np.uint16]] = None, depth_scale: Optional[float] = ...,
    rgb: Optional[npt.NDArray[np.uint8]] = None, edge_jump: Optional[float] = ...,
    cluster_gap: Optional[float] = ..., min_depth: Optional[float] = ...,
    max_depth: Optional[float] = ...,
) -> npt.NDArray[np.float32]:
    """(N, 3) or (N, 6) float32 world XYZ(+RGB 0-1); exactly one of depth_m / depth_raw."""
    ...

def fit_sphere(
    points: npt.NDArray[np.float64], min_radius: Optional[float] = ...,
    max_radius: Optional[float] = ..., seed: Optional[int] = ...,
    inlier_threshold: Optional[float] = ..., max_iterations: Optional[int] = ...,
    min_inlier_ratio: Optional[float] = ..., viewpoint: Optional[Sequence[float]] = None,
) -> dict[str, Any]:
    """{"centre": (3,) float64, "radius", "inlier_ratio", "num_inliers", "rmse"}; ValueError."""
    ...

def fit_spheres(
    clouds: Sequence[npt.NDArray[np.float64]], min_radius: Optional[float] = ...,
    max_radius: Optional[float] = ..., seed: Optional[int] = ...,
    inlier_threshold: Optional[float] = ..., max_iterations: Optional[int] = ...,
    min_inlier_ratio: Optional[float] = ..., viewpoint: Optional[Sequence[float]] = None,
) -> list[dict[str, Any] | str]:
    """Per cloud the fit dict or the error message; cloud i uses seed + i (rayon-parallel)."""
    ...

def voxel_downsample(
    points: npt.NDArray[np.float32], voxel_size: float
) -> tuple[npt.NDArray[np.float32], npt.NDArray[np.int32], npt.NDArray[np.uint32]]:
    """(values (M, C), voxel indices (M, 3), counts (M,)), sorted by voxel index."""
    ...

def view_aligned_covariance(
    centres: npt.NDArray[np.float64], camera_centre: npt.NDArray[np.float64],
    sigma_along: float, sigma_across: float,
) -> npt.NDArray[np.float64]:
    """(M, 3, 3) covariances with sigma_along along each viewing ray."""
    ...


# ---- net (crates/minksort-py/src/net.rs) -----------------------------------------------------

def feature_gate(features: npt.NDArray[np.float32], labels: npt.NDArray[np.int64]) -> Optional[float]:
    """The 0.95 quantile of each repeated id's smallest same-id cosine distance (unit rows)."""

#: ``FeatureNet.fit``'s numeric keyword arguments with their defaults.
TRAIN_DEFAULTS: dict[str, Any]

class FeatureNet:
    """Native MinkSORT feature network; use :class:`minksort.FeatureNet` (features.py)."""

    def __init__(
        self,
        seed: int = 0,
        widths: Optional[Sequence[int]] = ...,
        strides: Optional[Sequence[int]] = ...,
        hidden: Optional[int] = ...,
        pooling: Optional[str] = ...,
        voxel_size: Optional[float] = ...,
        coord_scale: Optional[float] = ...,
    ) -> None: ...
    @staticmethod
    def fit_many(
        nets: Sequence[FeatureNet],
        losses: Sequence[str],
        clouds: Sequence[npt.NDArray[np.float32]],
        labels: Sequence[int],
        epochs: Optional[int] = ...,
        val_clouds: Optional[Sequence[npt.NDArray[np.float32]]] = None,
        val_labels: Optional[Sequence[int]] = None,
        centres: Optional[npt.NDArray[np.float32]] = None,
        val_centres: Optional[npt.NDArray[np.float32]] = None,
        batch_size: Optional[int] = ...,
        lr: Optional[float] = ...,
        weight_decay: Optional[float] = ...,
        augment: bool = True,
        val_fraction: Optional[float] = ...,
        train_seed: Optional[int] = None,
        callback: Optional[Any] = None,
        centre_weight: Optional[float] = ...,
        triplet_weight: Optional[float] = ...,
        triplet_margin: Optional[float] = ...,
        patience: Optional[int] = ...,
    ) -> list[dict[str, Any]]: ...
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
