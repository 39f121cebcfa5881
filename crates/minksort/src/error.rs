//! The one error type of the crate.
//!
//! Every variant names the input field that was wrong, so that a caller (and the Python
//! bindings, which turn these into `ValueError`) can say exactly what to fix. A `step` that
//! returns an error has changed nothing.

use thiserror::Error;

/// Why a tracker could not be built or a step could not be taken.
#[derive(Debug, Clone, PartialEq, Error)]
pub enum TrackerError {
    /// A configuration value is outside its allowed range.
    #[error("{field}: {reason}")]
    InvalidConfig {
        /// The configuration field, e.g. `appearance_weight`.
        field: &'static str,
        /// What is wrong with it.
        reason: String,
    },
    /// An input array has the wrong length or shape.
    #[error("{field}: {reason}")]
    Shape {
        /// The input field, e.g. `covs`.
        field: &'static str,
        /// Expected and actual shape.
        reason: String,
    },
    /// A per-step argument other than the detections is wrong (e.g. the recording `time`).
    #[error("{field}: {reason}")]
    InvalidArgument {
        /// The argument, e.g. `time`.
        field: &'static str,
        /// What is wrong with it.
        reason: String,
    },
    /// A step's camera is wrong: intrinsics, pose or depth image (or a camera given although
    /// visibility is off).
    #[error("camera: {field}: {reason}")]
    InvalidCamera {
        /// The camera field, e.g. `T_world_camera` or `intrinsics.fx`.
        field: &'static str,
        /// What is wrong with it.
        reason: String,
    },
    /// A value is NaN or infinite.
    #[error("{field}: detection {index} contains a non-finite value (NaN or inf)")]
    NonFinite {
        /// The input field.
        field: &'static str,
        /// The detection (row) that holds it.
        index: usize,
    },
    /// A covariance is not symmetric.
    #[error("covs: covariance of detection {index} is not symmetric (largest |C - C^T| = {asymmetry:e})")]
    NotSymmetric {
        /// The detection whose covariance is wrong.
        index: usize,
        /// The largest absolute difference between the matrix and its transpose.
        asymmetry: f64,
    },
    /// A covariance is not positive definite (Cholesky fails).
    #[error("covs: covariance of detection {index} is not positive definite")]
    NotPositiveDefinite {
        /// The detection whose covariance is wrong.
        index: usize,
    },
    /// A covariance has a variance above
    /// [`MAX_DETECTION_VARIANCE`](crate::MAX_DETECTION_VARIANCE).
    #[error(
        "covs: covariance of detection {index} has a variance of {variance:e} m^2, above the \
         limit of {limit:e} m^2 (MAX_DETECTION_VARIANCE)"
    )]
    VarianceTooLarge {
        /// The detection whose covariance is wrong.
        index: usize,
        /// Its largest diagonal entry.
        variance: f64,
        /// [`MAX_DETECTION_VARIANCE`](crate::MAX_DETECTION_VARIANCE).
        limit: f64,
    },
    /// A feature vector has length zero, so it cannot be normalised to unit length.
    #[error("features: feature of detection {index} has zero norm and cannot be normalised")]
    ZeroFeature {
        /// The detection whose feature is wrong.
        index: usize,
    },
    /// The feature dimension differs from the one fixed by the first features seen.
    #[error("features: dimension {got} differs from earlier frames ({expected})")]
    FeatureDimension {
        /// The dimension fixed by earlier frames.
        expected: usize,
        /// The dimension given now.
        got: usize,
    },
}
