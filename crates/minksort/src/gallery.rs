//! An object's appearance gallery: the unit feature vectors of its past detections.

/// The feature vectors seen for one object, newest `budget` kept (all if no budget).
///
/// Stored contiguously (`len * dim` floats) so that the distance to a new feature is one
/// pass over memory. With a budget the storage is a ring: the oldest vector is overwritten.
#[derive(Debug, Clone, PartialEq)]
pub struct FeatureGallery {
    dim: usize,
    budget: Option<usize>,
    data: Vec<f32>,
    /// Slot the next feature goes into once the ring is full.
    next: usize,
}

impl FeatureGallery {
    /// An empty gallery of `dim`-dimensional features keeping at most `budget` of them.
    pub fn new(dim: usize, budget: Option<usize>) -> Self {
        Self { dim, budget, data: Vec::new(), next: 0 }
    }

    /// Feature dimension.
    pub fn dim(&self) -> usize {
        self.dim
    }

    /// Number of stored features.
    pub fn len(&self) -> usize {
        if self.dim == 0 {
            0
        } else {
            self.data.len() / self.dim
        }
    }

    /// True when no feature is stored.
    pub fn is_empty(&self) -> bool {
        self.data.is_empty()
    }

    /// Adds a (unit) feature, dropping the oldest one when the budget is reached.
    pub fn push(&mut self, feature: &[f32]) {
        debug_assert_eq!(feature.len(), self.dim);
        match self.budget {
            Some(budget) if self.len() >= budget => {
                let start = self.next * self.dim;
                self.data[start..start + self.dim].copy_from_slice(feature);
                self.next = (self.next + 1) % budget;
            }
            _ => self.data.extend_from_slice(feature),
        }
    }

    /// Stored features (in storage order, not necessarily age order).
    pub fn features(&self) -> impl Iterator<Item = &[f32]> {
        self.data.chunks_exact(self.dim.max(1))
    }

    /// `min_k (1 - f . g_k)`: the cosine distance to the most similar stored feature, or
    /// `None` if the gallery is empty. Both sides are unit vectors.
    pub fn min_cosine_distance(&self, feature: &[f32]) -> Option<f64> {
        let best = self.features().map(|g| dot(g, feature)).fold(f32::NEG_INFINITY, f32::max);
        if self.is_empty() {
            None
        } else {
            Some(1.0 - best as f64)
        }
    }
}

/// Dot product with eight independent accumulators, so the compiler can vectorise it.
#[inline]
pub fn dot(a: &[f32], b: &[f32]) -> f32 {
    let mut acc = [0.0f32; 8];
    let (ca, cb) = (a.chunks_exact(8), b.chunks_exact(8));
    let (ra, rb) = (ca.remainder(), cb.remainder());
    for (x, y) in ca.zip(cb) {
        for k in 0..8 {
            acc[k] += x[k] * y[k];
        }
    }
    let mut sum = acc.iter().sum::<f32>();
    for (x, y) in ra.iter().zip(rb) {
        sum += x * y;
    }
    sum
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
        assert_eq!(g.len(), 2);
        let mut kept: Vec<Vec<f32>> = g.features().map(|f| f.to_vec()).collect();
        kept.sort_by(|a, b| a.partial_cmp(b).unwrap());
        assert_eq!(kept, vec![vec![-1.0, 0.0], vec![0.0, 1.0]]);
        // distance to [1, 0] is now 1 - 0 = 1 (the [1, 0] entry is gone)
        assert!((g.min_cosine_distance(&[1.0, 0.0]).unwrap() - 1.0).abs() < 1e-7);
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
    fn dot_handles_lengths_that_are_not_multiples_of_eight() {
        let a: Vec<f32> = (0..19).map(|i| i as f32).collect();
        let b: Vec<f32> = (0..19).map(|i| (i % 3) as f32).collect();
        let expect: f32 = a.iter().zip(&b).map(|(x, y)| x * y).sum();
        assert_eq!(dot(&a, &b), expect);
    }
}
