//! An object's appearance gallery: the unit feature vectors of its past detections.
//!
//! The distances are maxima of dot products computed in one fixed summation order
//! (defined by [`dot_portable`]), so that they are the same bits whatever the instruction set.

mod dot_product;

pub use dot_product::{dot, dot_portable};
use dot_product::{max_dot, max_dots};

/// The feature vectors seen for one object, newest `budget` kept (all if no budget).
///
/// Stored contiguously (`len * dim` floats) so that the distance to a new feature is one
/// pass over memory. With a budget, once full, the storage is a ring: the oldest vector is
/// overwritten.
#[derive(Debug, Clone, PartialEq)]
pub struct FeatureGallery {
    dim: usize,
    budget: Option<usize>,
    data: Vec<f32>,
    /// Number of stored features.
    count: usize,
    /// Slot the next feature goes into once the ring is full.
    next: usize,
}

impl FeatureGallery {
    /// An empty gallery of `dim`-dimensional features keeping at most `budget` of them.
    pub fn new(dim: usize, budget: Option<usize>) -> Self {
        Self {
            dim,
            budget,
            data: Vec::new(),
            count: 0,
            next: 0,
        }
    }

    /// Feature dimension.
    pub fn dim(&self) -> usize {
        self.dim
    }

    /// Number of stored features.
    pub fn len(&self) -> usize {
        self.count
    }

    /// True when no feature is stored.
    pub fn is_empty(&self) -> bool {
        self.count == 0
    }

    /// Adds a (unit) feature, dropping the oldest one when the budget is reached.
    pub fn push(&mut self, feature: &[f32]) {
        debug_assert_eq!(feature.len(), self.dim);
        let dim = self.dim;
        match self.budget {
            Some(budget) if self.count >= budget => {
                let slot = self.next;
                self.next = (self.next + 1) % budget;
                self.data[slot * dim..(slot + 1) * dim].copy_from_slice(feature);
            }
            Some(budget) => {
                if self.data.capacity() == 0 {
                    // room for the whole budget once, so the gallery never moves as it fills
                    // (reserved, not written: untouched pages cost nothing)
                    self.data.reserve_exact(budget * dim);
                }
                self.data.extend_from_slice(feature);
                self.count += 1;
            }
            None => {
                self.data.extend_from_slice(feature);
                self.count += 1;
            }
        }
    }

    /// Stored features (in storage order, not necessarily age order).
    pub fn features(&self) -> impl Iterator<Item = &[f32]> {
        self.data[..self.count * self.dim].chunks_exact(self.dim.max(1))
    }

    /// `min_k (1 - f . g_k)`: the cosine distance to the most similar stored feature, or
    /// `None` if the gallery is empty. Both sides are unit vectors.
    pub fn min_cosine_distance(&self, feature: &[f32]) -> Option<f64> {
        if self.is_empty() {
            return None;
        }
        Some(1.0 - max_dot(&self.data[..self.count * self.dim], self.dim, feature) as f64)
    }

    /// [`min_cosine_distance`](Self::min_cosine_distance) for several features at once,
    /// appended to `out` in order (nothing if the gallery is empty). One pass over the
    /// gallery: each stored row is read once for all the features.
    pub fn min_cosine_distances(&self, features: &[&[f32]], out: &mut Vec<f64>) {
        if self.is_empty() {
            return;
        }
        let rows = &self.data[..self.count * self.dim];
        if features.len() == 1 {
            out.push(1.0 - max_dot(rows, self.dim, features[0]) as f64);
            return;
        }
        // a few features at a time (no allocation), each batch one pass over the gallery
        for batch in features.chunks(8) {
            let mut best = [f32::NEG_INFINITY; 8];
            max_dots(rows, self.dim, batch, &mut best[..batch.len()]);
            out.extend(best[..batch.len()].iter().map(|&b| 1.0 - b as f64));
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn budget_keeps_the_newest_features() {
        let mut g = FeatureGallery::new(2, Some(2));
        g.push(&[1.0, 0.0]);
        g.push(&[0.0, 1.0]);
        g.push(&[-1.0, 0.0]); // replaces [1, 0]
        assert_eq!((g.len(), g.dim()), (2, 2));
        let mut kept: Vec<Vec<f32>> = g.features().map(|f| f.to_vec()).collect();
        kept.sort_by(|a, b| a.partial_cmp(b).unwrap());
        assert_eq!(kept, vec![vec![-1.0, 0.0], vec![0.0, 1.0]]);
        // distance to [1, 0] is now 1 - 0 = 1 (the [1, 0] entry is gone)
        assert!((g.min_cosine_distance(&[1.0, 0.0]).unwrap() - 1.0).abs() < 1e-7);
        // the ring moves on: the next one replaces the then oldest, [0, 1]
        g.push(&[0.0, -1.0]);
        let mut kept: Vec<Vec<f32>> = g.features().map(|f| f.to_vec()).collect();
        kept.sort_by(|a, b| a.partial_cmp(b).unwrap());
        assert_eq!(kept, vec![vec![-1.0, 0.0], vec![0.0, -1.0]]);
    }

    #[test]
    fn a_budgeted_gallery_reserves_its_budget_once_and_never_moves() {
        // a gallery of a long-lived object fills to its budget over many frames: one
        // allocation of exactly budget x dim, not a reallocation (and a copy) per doubling
        let (dim, budget) = (5, 37);
        let mut g = FeatureGallery::new(dim, Some(budget));
        assert_eq!(
            g.data.capacity(),
            0,
            "nothing reserved before the first feature"
        );
        g.push(&[0.5; 5]);
        // (`reserve_exact` promises at least what it is asked for)
        assert!(g.data.capacity() >= budget * dim, "{}", g.data.capacity());
        let start = g.data.as_ptr();
        for _ in 1..budget + 3 {
            g.push(&[0.5; 5]);
        }
        assert_eq!(g.data.as_ptr(), start, "the gallery moved as it filled");
    }

    #[test]
    fn min_distance_picks_the_closest_entry() {
        let mut g = FeatureGallery::new(3, None);
        assert_eq!(g.min_cosine_distance(&[1.0, 0.0, 0.0]), None);
        g.push(&[0.0, 0.0, 1.0]);
        g.push(&[0.6, 0.8, 0.0]);
        let d = g.min_cosine_distance(&[1.0, 0.0, 0.0]).unwrap();
        assert!((d - 0.4).abs() < 1e-6, "{d}");
    }

    #[test]
    fn gallery_max_equals_the_portable_definition() {
        for (dim, rows) in [
            (128usize, 1usize),
            (128, 2),
            (128, 7),
            (64, 4),
            (40, 5),
            (33, 3),
        ] {
            let mut g = FeatureGallery::new(dim, None);
            for k in 0..rows {
                let row: Vec<f32> = (0..dim)
                    .map(|i| ((i * 37 + k * 101) % 97) as f32 / 48.0 - 1.0)
                    .collect();
                g.push(&row);
            }
            let f: Vec<f32> = (0..dim)
                .map(|i| (i * 53 % 89) as f32 / 44.0 - 1.0)
                .collect();
            let expect = g
                .features()
                .map(|r| dot_portable(r, &f))
                .fold(f32::NEG_INFINITY, f32::max);
            let got = 1.0 - g.min_cosine_distance(&f).unwrap();
            assert_eq!(
                (1.0 - expect as f64).to_bits(),
                (1.0 - got).to_bits(),
                "dim {dim}, rows {rows}"
            );
        }
    }

    #[test]
    fn batched_distances_equal_one_at_a_time() {
        for dim in [40usize, 128] {
            let mut g = FeatureGallery::new(dim, Some(3));
            for k in 0..5 {
                let row: Vec<f32> = (0..dim)
                    .map(|i| ((i * 31 + k * 7) % 17) as f32 - 8.0)
                    .collect();
                g.push(&row);
            }
            let feats: Vec<Vec<f32>> = (0..11)
                .map(|k| (0..dim).map(|i| ((i * 13 + k) % 11) as f32 - 5.0).collect())
                .collect();
            let refs: Vec<&[f32]> = feats.iter().map(|f| f.as_slice()).collect();
            let mut out = Vec::new();
            g.min_cosine_distances(&refs, &mut out);
            let one: Vec<f64> = refs
                .iter()
                .map(|f| g.min_cosine_distance(f).unwrap())
                .collect();
            assert_eq!(out, one, "dim {dim}");
            let portable: Vec<f64> = refs
                .iter()
                .map(|f| {
                    1.0 - g
                        .features()
                        .map(|r| dot_portable(r, f))
                        .fold(f32::NEG_INFINITY, f32::max) as f64
                })
                .collect();
            assert_eq!(out, portable, "dim {dim}");
            let mut empty = Vec::new();
            FeatureGallery::new(dim, None).min_cosine_distances(&refs, &mut empty);
            assert!(empty.is_empty());
        }
    }
}
