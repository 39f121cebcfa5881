//! An object's appearance gallery: the unit feature vectors of its past detections.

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
        Self { dim, budget, data: Vec::new(), count: 0, next: 0 }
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

/// `best[q] = max_k rows_k . features[q]`, rows outermost so each is read from memory once.
fn max_dots(rows: &[f32], dim: usize, features: &[&[f32]], best: &mut [f32]) {
    #[cfg(target_arch = "x86_64")]
    {
        if std::is_x86_feature_detected!("avx") {
            // SAFETY: the CPU supports AVX, checked just above.
            unsafe { simd::max_dots_avx(rows, dim, features, best) };
            return;
        }
        for g in rows.chunks_exact(dim) {
            for (b, f) in best.iter_mut().zip(features) {
                *b = b.max(simd::dot_sse2(g, f));
            }
        }
    }
    #[cfg(not(target_arch = "x86_64"))]
    for g in rows.chunks_exact(dim) {
        for (b, f) in best.iter_mut().zip(features) {
            *b = b.max(dot_portable(g, f));
        }
    }
}

/// `max_k rows_k . f` over the `dim`-long rows of `rows` (non-empty). The instruction set is
/// chosen once per call, not per row.
fn max_dot(rows: &[f32], dim: usize, f: &[f32]) -> f32 {
    #[cfg(target_arch = "x86_64")]
    {
        if std::is_x86_feature_detected!("avx") {
            // SAFETY: the CPU supports AVX, checked just above.
            return unsafe { simd::max_dot_avx(rows, dim, f) };
        }
        // SSE2 is part of x86-64
        rows.chunks_exact(dim).map(|g| simd::dot_sse2(g, f)).fold(f32::NEG_INFINITY, f32::max)
    }
    #[cfg(not(target_arch = "x86_64"))]
    rows.chunks_exact(dim).map(|g| dot_portable(g, f)).fold(f32::NEG_INFINITY, f32::max)
}

/// Lanes of independent partial sums in [`dot`]: enough independent add chains to hide the
/// floating-point add latency.
const LANES: usize = 32;

/// Dot product of two equal-length vectors.
///
/// The summation order is fixed by this code, never by the instruction set: lane `k` sums
/// the products at indices `k, k + 32, k + 64, ...` (separate multiply and add, no fused
/// multiply-add), then the 32 lanes are reduced pairwise in a fixed order. The SSE2 and AVX
/// versions compute exactly that, so results are bit-identical on every machine.
pub fn dot(a: &[f32], b: &[f32]) -> f32 {
    #[cfg(target_arch = "x86_64")]
    {
        if std::is_x86_feature_detected!("avx") {
            // SAFETY: the CPU supports AVX, checked just above.
            return unsafe { simd::dot_avx(a, b) };
        }
        simd::dot_sse2(a, b)
    }
    #[cfg(not(target_arch = "x86_64"))]
    dot_portable(a, b)
}

/// The reference definition of [`dot`] in plain Rust.
pub fn dot_portable(a: &[f32], b: &[f32]) -> f32 {
    let n = a.len().min(b.len());
    let (a, b) = (&a[..n], &b[..n]);
    let mut acc = [0.0f32; LANES];
    let (ca, cb) = (a.chunks_exact(LANES), b.chunks_exact(LANES));
    for (x, y) in ca.zip(cb) {
        for k in 0..LANES {
            acc[k] += x[k] * y[k];
        }
    }
    finish(acc, &a[n - n % LANES..], &b[n - n % LANES..])
}

/// Adds the tail (shorter than one block) into the lanes, then reduces pairwise.
#[inline(always)]
fn finish(mut acc: [f32; LANES], tail_a: &[f32], tail_b: &[f32]) -> f32 {
    for (k, (x, y)) in tail_a.iter().zip(tail_b).enumerate() {
        acc[k] += x * y;
    }
    let mut width = LANES / 2;
    while width > 0 {
        for k in 0..width {
            acc[k] += acc[k + width];
        }
        width /= 2;
    }
    acc[0]
}

#[cfg(target_arch = "x86_64")]
mod simd {
    use super::{finish, LANES};
    use std::arch::x86_64::*;

    /// `max(a, b)` for the finite values dot products of finite vectors give (one
    /// instruction; `f32::max` also orders NaNs, which cannot occur here).
    #[inline(always)]
    fn larger(a: f32, b: f32) -> f32 {
        if b > a {
            b
        } else {
            a
        }
    }

    /// Widths 2 and 1 of the pairwise reduction: `(x0 + x2) + (x1 + x3)`.
    #[inline(always)]
    fn reduce4(x: __m128) -> f32 {
        // SAFETY: SSE2 is always available on x86-64.
        unsafe {
            let w2 = _mm_add_ps(x, _mm_movehl_ps(x, x));
            let w1 = _mm_add_ss(w2, _mm_shuffle_ps::<1>(w2, w2));
            _mm_cvtss_f32(w1)
        }
    }

    /// [`super::dot_portable`] with eight 4-lane SSE2 accumulators (lanes 4q..4q+4 in `acc[q]`).
    pub fn dot_sse2(a: &[f32], b: &[f32]) -> f32 {
        let n = a.len().min(b.len());
        let blocks = n / LANES;
        // SAFETY: SSE2 is always available on x86-64; every load reads inside `a[..n]` and
        // `b[..n]` (block i covers indices 32 i .. 32 i + 32 <= n); unaligned loads are used.
        unsafe {
            let mut acc = [_mm_setzero_ps(); 8];
            for i in 0..blocks {
                let (pa, pb) = (a.as_ptr().add(i * LANES), b.as_ptr().add(i * LANES));
                for (q, lane) in acc.iter_mut().enumerate() {
                    let prod = _mm_mul_ps(_mm_loadu_ps(pa.add(4 * q)), _mm_loadu_ps(pb.add(4 * q)));
                    *lane = _mm_add_ps(*lane, prod);
                }
            }
            if blocks * LANES == n {
                // the pairwise reduction of `finish`, as vector adds (widths 16, 8, 4, 2, 1)
                let w16 = [_mm_add_ps(acc[0], acc[4]), _mm_add_ps(acc[1], acc[5]), _mm_add_ps(acc[2], acc[6]), _mm_add_ps(acc[3], acc[7])];
                let w8 = [_mm_add_ps(w16[0], w16[2]), _mm_add_ps(w16[1], w16[3])];
                return reduce4(_mm_add_ps(w8[0], w8[1]));
            }
            let mut lanes = [0.0f32; LANES];
            for (q, lane) in acc.iter().enumerate() {
                _mm_storeu_ps(lanes.as_mut_ptr().add(4 * q), *lane);
            }
            finish(lanes, &a[blocks * LANES..n], &b[blocks * LANES..n])
        }
    }

    /// The loop over gallery rows inside the AVX function, so that `dot_avx` inlines.
    ///
    /// # Safety
    /// The CPU must support AVX.
    #[target_feature(enable = "avx")]
    pub unsafe fn max_dot_avx(rows: &[f32], dim: usize, f: &[f32]) -> f32 {
        let mut best = f32::NEG_INFINITY;
        let mut pairs = rows.chunks_exact(2 * dim);
        if dim % LANES == 0 && dim == f.len() {
            // two rows at a time: one row's dot is a chain of dependent adds; two
            // interleaved chains keep the adders busy (same arithmetic, same bits)
            for pair in &mut pairs {
                // SAFETY: same target features as this function; lengths checked above.
                let (x, y) = unsafe { dot2_avx(&pair[..dim], &pair[dim..], f) };
                best = larger(larger(best, x), y);
            }
        } else {
            for pair in &mut pairs {
                // SAFETY: same target features as this function.
                best = larger(best, unsafe { dot_avx(&pair[..dim], f) });
                // SAFETY: as above.
                best = larger(best, unsafe { dot_avx(&pair[dim..], f) });
            }
        }
        for g in pairs.remainder().chunks_exact(dim) {
            // SAFETY: same target features as this function.
            best = larger(best, unsafe { dot_avx(g, f) });
        }
        best
    }

    /// `(dot_avx(a0, b), dot_avx(a1, b))` computed together, for lengths that are a multiple
    /// of the lane count (no tail).
    ///
    /// # Safety
    /// The CPU must support AVX; `a0`, `a1` and `b` have the same length, a multiple of 32.
    #[target_feature(enable = "avx")]
    #[inline]
    unsafe fn dot2_avx(a0: &[f32], a1: &[f32], b: &[f32]) -> (f32, f32) {
        debug_assert!(a0.len() == b.len() && a1.len() == b.len() && b.len() % LANES == 0);
        let blocks = b.len() / LANES;
        // SAFETY: every load reads inside the three slices (block i covers 32 i .. 32 i + 32).
        unsafe {
            let mut acc0 = [_mm256_setzero_ps(); 4];
            let mut acc1 = [_mm256_setzero_ps(); 4];
            for i in 0..blocks {
                let (p0, p1, pb) = (a0.as_ptr().add(i * LANES), a1.as_ptr().add(i * LANES), b.as_ptr().add(i * LANES));
                for q in 0..4 {
                    let fb = _mm256_loadu_ps(pb.add(8 * q));
                    acc0[q] = _mm256_add_ps(acc0[q], _mm256_mul_ps(_mm256_loadu_ps(p0.add(8 * q)), fb));
                    acc1[q] = _mm256_add_ps(acc1[q], _mm256_mul_ps(_mm256_loadu_ps(p1.add(8 * q)), fb));
                }
            }
            let reduce = |acc: [__m256; 4]| {
                let w16 = [_mm256_add_ps(acc[0], acc[2]), _mm256_add_ps(acc[1], acc[3])];
                let w8 = _mm256_add_ps(w16[0], w16[1]);
                reduce4(_mm_add_ps(_mm256_castps256_ps128(w8), _mm256_extractf128_ps::<1>(w8)))
            };
            (reduce(acc0), reduce(acc1))
        }
    }

    /// [`super::max_dots`] with AVX.
    ///
    /// # Safety
    /// The CPU must support AVX.
    #[target_feature(enable = "avx")]
    pub unsafe fn max_dots_avx(rows: &[f32], dim: usize, features: &[&[f32]], best: &mut [f32]) {
        let paired = dim % LANES == 0 && features.iter().all(|f| f.len() == dim);
        for g in rows.chunks_exact(dim) {
            let mut q = 0;
            if paired {
                // two features against the row at once (a . b == b . a bit for bit)
                while q + 1 < features.len() {
                    // SAFETY: same target features as this function; lengths checked above.
                    let (x, y) = unsafe { dot2_avx(features[q], features[q + 1], g) };
                    best[q] = larger(best[q], x);
                    best[q + 1] = larger(best[q + 1], y);
                    q += 2;
                }
            }
            for (b, f) in best[q..].iter_mut().zip(&features[q..]) {
                // SAFETY: same target features as this function.
                *b = larger(*b, unsafe { dot_avx(g, f) });
            }
        }
    }

    /// [`super::dot_portable`] with four 8-lane AVX accumulators (lanes 8q..8q+8 in `acc[q]`).
    ///
    /// # Safety
    /// The CPU must support AVX.
    #[target_feature(enable = "avx")]
    #[inline]
    pub unsafe fn dot_avx(a: &[f32], b: &[f32]) -> f32 {
        let n = a.len().min(b.len());
        let blocks = n / LANES;
        // SAFETY: as in `dot_sse2`; AVX support is the caller's promise.
        unsafe {
            let mut acc = [_mm256_setzero_ps(); 4];
            for i in 0..blocks {
                let (pa, pb) = (a.as_ptr().add(i * LANES), b.as_ptr().add(i * LANES));
                for (q, lane) in acc.iter_mut().enumerate() {
                    let prod = _mm256_mul_ps(_mm256_loadu_ps(pa.add(8 * q)), _mm256_loadu_ps(pb.add(8 * q)));
                    *lane = _mm256_add_ps(*lane, prod);
                }
            }
            if blocks * LANES == n {
                // the pairwise reduction of `finish`, as vector adds (widths 16, 8, 4, 2, 1)
                let w16 = [_mm256_add_ps(acc[0], acc[2]), _mm256_add_ps(acc[1], acc[3])];
                let w8 = _mm256_add_ps(w16[0], w16[1]);
                let w4 = _mm_add_ps(_mm256_castps256_ps128(w8), _mm256_extractf128_ps::<1>(w8));
                return reduce4(w4);
            }
            let mut lanes = [0.0f32; LANES];
            for (q, lane) in acc.iter().enumerate() {
                _mm256_storeu_ps(lanes.as_mut_ptr().add(8 * q), *lane);
            }
            finish(lanes, &a[blocks * LANES..n], &b[blocks * LANES..n])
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
    fn gallery_max_equals_the_portable_definition() {
        for (dim, rows) in [(128usize, 1usize), (128, 2), (128, 7), (64, 4), (40, 5), (33, 3)] {
            let mut g = FeatureGallery::new(dim, None);
            for k in 0..rows {
                let row: Vec<f32> = (0..dim).map(|i| ((i * 37 + k * 101) % 97) as f32 / 48.0 - 1.0).collect();
                g.push(&row);
            }
            let f: Vec<f32> = (0..dim).map(|i| (i * 53 % 89) as f32 / 44.0 - 1.0).collect();
            let expect = g.features().map(|r| dot_portable(r, &f)).fold(f32::NEG_INFINITY, f32::max);
            let got = 1.0 - g.min_cosine_distance(&f).unwrap();
            assert_eq!((1.0 - expect as f64).to_bits(), (1.0 - got).to_bits(), "dim {dim}, rows {rows}");
        }
    }

    #[test]
    fn batched_distances_equal_one_at_a_time() {
        for dim in [40usize, 128] {
            let mut g = FeatureGallery::new(dim, Some(3));
            for k in 0..5 {
                let row: Vec<f32> = (0..dim).map(|i| ((i * 31 + k * 7) % 17) as f32 - 8.0).collect();
                g.push(&row);
            }
            let feats: Vec<Vec<f32>> =
                (0..11).map(|k| (0..dim).map(|i| ((i * 13 + k) % 11) as f32 - 5.0).collect()).collect();
            let refs: Vec<&[f32]> = feats.iter().map(|f| f.as_slice()).collect();
            let mut out = Vec::new();
            g.min_cosine_distances(&refs, &mut out);
            let one: Vec<f64> = refs.iter().map(|f| g.min_cosine_distance(f).unwrap()).collect();
            assert_eq!(out, one, "dim {dim}");
            let portable: Vec<f64> = refs
                .iter()
                .map(|f| 1.0 - g.features().map(|r| dot_portable(r, f)).fold(f32::NEG_INFINITY, f32::max) as f64)
                .collect();
            assert_eq!(out, portable, "dim {dim}");
            let mut empty = Vec::new();
            FeatureGallery::new(dim, None).min_cosine_distances(&refs, &mut empty);
            assert!(empty.is_empty());
        }
    }

    #[test]
    fn dot_handles_lengths_that_are_not_multiples_of_eight() {
        let a: Vec<f32> = (0..19).map(|i| i as f32).collect();
        let b: Vec<f32> = (0..19).map(|i| (i % 3) as f32).collect();
        let expect: f32 = a.iter().zip(&b).map(|(x, y)| x * y).sum();
        assert_eq!(dot(&a, &b), expect);
        // and lengths above one block of lanes, against a float64 sum
        let a: Vec<f32> = (0..77).map(|i| (i as f32 * 0.37).sin()).collect();
        let b: Vec<f32> = (0..77).map(|i| (i as f32 * 0.11).cos()).collect();
        let expect: f64 = a.iter().zip(&b).map(|(x, y)| *x as f64 * *y as f64).sum();
        assert!((dot(&a, &b) as f64 - expect).abs() < 1e-5);
        assert_eq!(dot(&a, &b), dot_portable(&a, &b));
    }

    #[test]
    fn every_instruction_set_gives_the_same_bits() {
        for n in [1usize, 7, 31, 32, 33, 64, 100, 128, 131] {
            let a: Vec<f32> = (0..n).map(|i| ((i * 7919) % 1000) as f32 / 997.0 - 0.5).collect();
            let b: Vec<f32> = (0..n).map(|i| ((i * 104729) % 1000) as f32 / 991.0 - 0.5).collect();
            let reference = dot_portable(&a, &b);
            #[cfg(target_arch = "x86_64")]
            {
                assert_eq!(simd::dot_sse2(&a, &b).to_bits(), reference.to_bits(), "sse2, n = {n}");
                if std::is_x86_feature_detected!("avx") {
                    // SAFETY: AVX support checked
                    assert_eq!(unsafe { simd::dot_avx(&a, &b) }.to_bits(), reference.to_bits(), "avx, n = {n}");
                }
            }
            assert_eq!(dot(&a, &b).to_bits(), reference.to_bits());
        }
    }
}
