//! Association costs and gates between predicted objects and new detections (eqs. 1-3).
//!
//! `C(i, j) = (1 - lambda) C_pos(i, j) + lambda C_feat(i, j)`, where `C_pos` is the squared
//! Mahalanobis distance and `C_feat` the minimum cosine distance to the object's gallery.
//! Both gates are hard: a pair that fails one is *forbidden* in the mask handed to the
//! solver, never given a large number (see [`crate::assignment`]).
//!
//! The position gate is evaluated first and gallery distances are computed only for the pairs
//! it lets through: that is where the time goes, and gating removes most pairs.

use nalgebra::{Matrix3, Vector3};

use crate::assignment::MaskedCosts;
use crate::kalman::{spd_inverse, squared_mahalanobis};
use crate::tracker::{CovarianceMode, TrackerConfig};
use crate::world_model::TrackedObject;

/// Cosine distance used for a pair whose object has no stored feature or whose detection has
/// none: "no appearance evidence", as far as an unrelated random direction. Such pairs are
/// not feature-gated (there is nothing to gate on).
pub const MISSING_FEATURE_DISTANCE: f64 = 1.0;

/// A detection after validation: symmetrised covariance, unit feature.
#[derive(Debug, Clone)]
pub(crate) struct PreparedDetection {
    pub mean: Vector3<f64>,
    pub cov: Matrix3<f64>,
    /// Index of the feature row in the step's normalised feature buffer.
    pub feature_row: Option<usize>,
    pub bbox: Option<[f64; 4]>,
    pub score: Option<f64>,
}

/// What the gates did in one association (for tests and diagnostics).
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq)]
pub struct AssociationStats {
    /// Object-detection pairs considered.
    pub pairs: usize,
    /// Pairs that passed the position gate.
    pub position_allowed: usize,
    /// Gallery distances computed (one per pair, over the whole gallery).
    pub feature_distances: usize,
    /// Pairs allowed by both gates.
    pub allowed: usize,
    /// Pairs matched by the solver.
    pub matched: usize,
}

/// Builds the masked cost matrix, objects as rows and detections as columns.
pub(crate) fn gated_costs(
    objects: &[TrackedObject],
    detections: &[PreparedDetection],
    features: &[f32],
    feature_dim: usize,
    config: &TrackerConfig,
    stats: &mut AssociationStats,
) -> MaskedCosts {
    let (rows, cols) = (objects.len(), detections.len());
    let mut costs = MaskedCosts::all_forbidden(rows, cols);
    stats.pairs = rows * cols;
    let lambda = config.appearance_weight;
    let use_features = lambda > 0.0;
    for (i, object) in objects.iter().enumerate() {
        // Track-covariance mode: one inverse per object, shared by all its pairs.
        let track_inverse = match config.covariance {
            CovarianceMode::Track => spd_inverse(&object.cov),
            CovarianceMode::Innovation => None,
        };
        for (j, det) in detections.iter().enumerate() {
            let diff = det.mean - object.mean;
            let position_cost = match config.covariance {
                CovarianceMode::Track => track_inverse.map(|inv| squared_mahalanobis(&diff, &inv)),
                CovarianceMode::Innovation => {
                    spd_inverse(&(object.cov + det.cov)).map(|inv| squared_mahalanobis(&diff, &inv))
                }
            };
            // `!(c <= gate)` also rejects NaN
            let Some(position_cost) = position_cost.filter(|c| *c <= config.position_gate) else {
                continue;
            };
            stats.position_allowed += 1;
            let cost = if use_features {
                let distance = det.feature_row.and_then(|row| {
                    let f = &features[row * feature_dim..(row + 1) * feature_dim];
                    object.gallery.min_cosine_distance(f)
                });
                let feature_cost = match distance {
                    Some(d) => {
                        stats.feature_distances += 1;
                        if config.feature_gate.is_some_and(|tau| !(d <= tau)) {
                            continue;
                        }
                        d
                    }
                    None => MISSING_FEATURE_DISTANCE,
                };
                (1.0 - lambda) * position_cost + lambda * feature_cost
            } else {
                position_cost
            };
            costs.allow(i, j, cost);
            stats.allowed += 1;
        }
    }
    costs
}
