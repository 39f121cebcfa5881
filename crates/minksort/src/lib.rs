//! # minksort: the MinkSORT 3D multi-object tracker
//!
//! A world model of static objects (tomatoes) with a static Kalman filter on their 3D
//! centres, squared-Mahalanobis and cosine-gallery costs with hard gates, and an optimal
//! assignment that maximises matches before minimising cost. With `appearance_weight = 0`
//! it is the paper's 3D-SORT baseline; with features and `appearance_weight > 0`, MinkSORT.
//!
//! One module per concept:
//! - [`config`]: the tracker's options and their paper defaults;
//! - [`detection`]: what a frame's detections look like;
//! - [`kalman`]: static predict and Joseph-form update;
//! - [`gallery`]: an object's feature gallery and its cosine distance;
//! - [`costs`]: gates and costs (eqs. 1-3 of the paper);
//! - [`assignment`]: the masked rectangular assignment solver;
//! - [`world_model`]: the tracked objects;
//! - [`visibility`]: the step's camera and which objects it should see (parry3d ray casts);
//! - [`tracker`]: the `step` that ties them together;
//! - [`error`]: what can go wrong, by input field.
//!
//! ## Covariance growth: the rule
//!
//! An object's covariance only grows between its detections (`P += Q`), and a world model
//! keeps objects forever by default, so growth is bounded by limits on the inputs rather than
//! by a cap on `P` (a cap would change the filter's answer without saying so):
//!
//! - `process_noise` `q` is at most [`MAX_PROCESS_NOISE`] (`1e6` m^2 per step or per unit of
//!   recording time; above it `Tracker::new` fails naming `process_noise`);
//! - a detection's variances are at most [`MAX_DETECTION_VARIANCE`] (`1e20` m^2; above it
//!   the step fails naming `covs` and the detection);
//! - **step clock**: `P` grows by exactly `q I <= 1e6 I` per step, so after any number of
//!   steps a `u64` can count it is below `1e20 + 1e6 x 2^64 < 2e25` m^2: finite, invertible,
//!   and an object unseen for that long is still gated (it accepts detections within
//!   `sqrt(7.81 P)`) and updated to a finite, positive-definite posterior when matched
//!   (exact up to about `1.2e-32 P`, the rounding of `1 - K`: `2.4e-7` m^2 at `2e25`);
//! - **recording-time clock**: `P = P_post + q I |t - t_last|` depends on the caller's `t`,
//!   so a step whose `time` would predict any object's variance above [`MAX_VARIANCE`]
//!   (`1e24` m^2, or non-finite) is refused naming `time` and the object, and changes
//!   nothing. An object's covariance after its creation or update is at most its
//!   detection's, so every object has `(1e24 - 1e20) / q` units of time (`~1e18` at the
//!   largest `q`) to either side of its last update before that happens.
//!
//! ```
//! use minksort::{Detection, Tracker, TrackerConfig};
//!
//! // MinkSORT: position and appearance, lambda = 0.5, feature gate 0.3.
//! let config = TrackerConfig { appearance_weight: 0.5, feature_gate: Some(0.3), ..Default::default() };
//! let mut tracker = Tracker::new(config)?;
//! let red = [1.0f32, 0.0, 0.0];
//! let green = [0.0f32, 1.0, 0.0];
//! // Two tomatoes close together (both inside each other's position gate).
//! let ids = tracker.step(&[
//!     Detection::isotropic([0.00, 0.0, 1.0], 0.01).with_feature(&red),
//!     Detection::isotropic([0.05, 0.0, 1.0], 0.01).with_feature(&green),
//! ])?;
//! assert_eq!(ids, vec![1, 2]);
//! // Positions alone would swap them; their appearance keeps the ids.
//! let ids = tracker.step(&[
//!     Detection::isotropic([0.045, 0.0, 1.0], 0.01).with_feature(&red),
//!     Detection::isotropic([0.005, 0.0, 1.0], 0.01).with_feature(&green),
//! ])?;
//! assert_eq!(ids, vec![1, 2]);
//! # Ok::<(), minksort::TrackerError>(())
//! ```

pub mod assignment;
pub mod config;
pub mod costs;
pub mod detection;
pub mod error;
pub mod gallery;
pub mod kalman;
pub mod tracker;
pub mod visibility;
pub mod world_model;

pub use config::{
    CovarianceMode, ProcessNoiseClock, TrackerConfig, VisibilityConfig, VisibilityMode,
    CHI2_95_3DOF, MAX_DETECTION_VARIANCE, MAX_PROCESS_NOISE, MAX_VARIANCE,
};
pub use costs::AssociationStats;
pub use detection::Detection;
pub use error::TrackerError;
pub use tracker::Tracker;
pub use visibility::{Camera, Intrinsics};
pub use world_model::TrackedObject;
