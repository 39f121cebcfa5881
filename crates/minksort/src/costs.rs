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

/// The allowed pairs with their costs, `(object, detection, cost)`: the sparse cost matrix
/// with objects as rows and detections as columns, every pair not listed forbidden.
pub(crate) fn gated_costs(
    objects: &[TrackedObject],
    detections: &[PreparedDetection],
    features: &[f32],
    feature_dim: usize,
    config: &TrackerConfig,
    stats: &mut AssociationStats,
) -> Vec<(usize, usize, f64)> {
    let (rows, cols) = (objects.len(), detections.len());
    let mut edges = Vec::new();
    stats.pairs = rows * cols;
    let lambda = config.appearance_weight;
    let use_features = lambda > 0.0;
    let innovation = config.covariance == CovarianceMode::Innovation;
    // Cheap exact pre-check: the gate ellipsoid d^T M^-1 d <= g lies within
    // |d_k| <= sqrt(g M_kk) on each axis, so a pair outside that box fails the gate. With the
    // detections sorted by x, each object only looks at those inside its x-slab (a binary
    // search), then checks y and z; most pairs are never touched.
    let mut order: Vec<usize> = (0..cols).collect();
    order.sort_by(|&a, &b| detections[a].mean.x.total_cmp(&detections[b].mean.x));
    let sorted_x: Vec<f64> = order.iter().map(|&j| detections[j].mean.x).collect();
    let spread = |j: usize, k: usize| if innovation { detections[j].cov[(k, k)] } else { 0.0 };
    let max_spread_x = (0..cols).map(|j| spread(j, 0)).fold(0.0, f64::max);
    // widened by 1e-9 so that rounding can never reject a pair the full test keeps
    let box_gate = config.position_gate * (1.0 + 1e-9);
    let mut candidates = Vec::with_capacity(cols);
    for (i, object) in objects.iter().enumerate() {
        let (m, p) = (&object.mean, &object.cov);
        let half_x = (box_gate * (p[(0, 0)] + max_spread_x)).sqrt() * (1.0 + 1e-9);
        let lo = sorted_x.partition_point(|&x| x < m.x - half_x);
        let hi = sorted_x.partition_point(|&x| x <= m.x + half_x);
        candidates.clear();
        for &j in &order[lo..hi] {
            let d = &detections[j].mean;
            let (ex, ey, ez) = (d.x - m.x, d.y - m.y, d.z - m.z);
            if ex * ex <= box_gate * (p[(0, 0)] + spread(j, 0))
                && ey * ey <= box_gate * (p[(1, 1)] + spread(j, 1))
                && ez * ez <= box_gate * (p[(2, 2)] + spread(j, 2))
            {
                candidates.push(j);
            }
        }
        if candidates.is_empty() {
            continue;
        }
        // Track-covariance mode: one inverse per object, shared by all its pairs.
        let track_inverse = if innovation { None } else { spd_inverse(&object.cov) };
        for &j in &candidates {
            let det = &detections[j];
            let diff = det.mean - object.mean;
            let position_cost = if innovation {
                spd_inverse(&(object.cov + det.cov)).map(|inv| squared_mahalanobis(&diff, &inv))
            } else {
                track_inverse.map(|inv| squared_mahalanobis(&diff, &inv))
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
            edges.push((i, j, cost));
            stats.allowed += 1;
        }
    }
    edges
}
