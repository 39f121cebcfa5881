//! HOTA family (Luiten et al. 2020) exactly as TrackEval's `metrics/hota.py` computes it.

use rayon::prelude::*;

use crate::assignment::{Edge, SparseMatcher};
use crate::sequence::PreparedSequence;
use crate::similarity::EPS;

/// Number of localisation thresholds.
pub const NUM_ALPHAS: usize = 19;

/// The localisation thresholds, bit-identical to `np.arange(0.05, 0.99, 0.05)`
/// (numpy fills `start + i * step`, so 0.15 is `0.15000000000000002` and so on).
pub fn alphas() -> [f64; NUM_ALPHAS] {
    let mut a = [0.0; NUM_ALPHAS];
    for (i, x) in a.iter_mut().enumerate() {
        *x = 0.05 + i as f64 * 0.05;
    }
    a
}

/// Per-alpha HOTA results of one sequence (or a combination of sequences); fractions in 0-1.
#[derive(Clone, Debug, PartialEq)]
pub struct HotaResult {
    pub tp: [f64; NUM_ALPHAS],
    pub fn_: [f64; NUM_ALPHAS],
    pub fp: [f64; NUM_ALPHAS],
    pub hota: [f64; NUM_ALPHAS],
    pub det_a: [f64; NUM_ALPHAS],
    pub ass_a: [f64; NUM_ALPHAS],
    pub det_re: [f64; NUM_ALPHAS],
    pub det_pr: [f64; NUM_ALPHAS],
    pub ass_re: [f64; NUM_ALPHAS],
    pub ass_pr: [f64; NUM_ALPHAS],
    pub loc_a: [f64; NUM_ALPHAS],
    pub owta: [f64; NUM_ALPHAS],
}

impl HotaResult {
    fn zeros() -> Self {
        let z = [0.0; NUM_ALPHAS];
        HotaResult {
            tp: z,
            fn_: z,
            fp: z,
            hota: z,
            det_a: z,
            ass_a: z,
            det_re: z,
            det_pr: z,
            ass_re: z,
            ass_pr: z,
            loc_a: z,
            owta: z,
        }
    }

    /// HOTA at the lowest threshold (alpha = 0.05).
    pub fn hota0(&self) -> f64 {
        self.hota[0]
    }

    /// LocA at the lowest threshold.
    pub fn loc_a0(&self) -> f64 {
        self.loc_a[0]
    }

    /// TrackEval's `_compute_final_fields`.
    fn finalize(&mut self) {
        for a in 0..NUM_ALPHAS {
            let (tp, fn_, fp) = (self.tp[a], self.fn_[a], self.fp[a]);
            self.det_re[a] = tp / (tp + fn_).max(1.0);
            self.det_pr[a] = tp / (tp + fp).max(1.0);
            self.det_a[a] = tp / (tp + fn_ + fp).max(1.0);
            self.hota[a] = (self.det_a[a] * self.ass_a[a]).sqrt();
            self.owta[a] = (self.det_re[a] * self.ass_a[a]).sqrt();
        }
    }

    /// Combines sequences as TrackEval's `HOTA.combine_sequences`: TP/FN/FP summed, AssA/AssRe/
    /// AssPr and LocA averaged with weights TP.
    pub fn combine(parts: &[&HotaResult]) -> HotaResult {
        let mut res = HotaResult::zeros();
        for a in 0..NUM_ALPHAS {
            res.tp[a] = parts.iter().map(|p| p.tp[a]).sum();
            res.fn_[a] = parts.iter().map(|p| p.fn_[a]).sum();
            res.fp[a] = parts.iter().map(|p| p.fp[a]).sum();
            let w = res.tp[a].max(1.0);
            res.ass_re[a] = parts.iter().map(|p| p.ass_re[a] * p.tp[a]).sum::<f64>() / w;
            res.ass_pr[a] = parts.iter().map(|p| p.ass_pr[a] * p.tp[a]).sum::<f64>() / w;
            res.ass_a[a] = parts.iter().map(|p| p.ass_a[a] * p.tp[a]).sum::<f64>() / w;
            let loc: f64 = parts.iter().map(|p| p.loc_a[a] * p.tp[a]).sum();
            res.loc_a[a] = loc.max(1e-10) / res.tp[a].max(1e-10);
        }
        res.finalize();
        res
    }
}

/// HOTA of one preprocessed sequence.
pub fn hota(seq: &PreparedSequence) -> HotaResult {
    let mut res = HotaResult::zeros();
    // TrackEval returns early on an empty side, leaving LocA = 1 and all else 0 but the counts.
    if seq.num_tracker_dets == 0 || seq.num_gt_dets == 0 {
        let (n, field) = if seq.num_tracker_dets == 0 {
            (seq.num_gt_dets, &mut res.fn_)
        } else {
            (seq.num_tracker_dets, &mut res.fp)
        };
        *field = [n as f64; NUM_ALPHAS];
        res.loc_a = [1.0; NUM_ALPHAS];
        return res;
    }
    let num_keys = seq.key_gt.len();
    let mut gt_count = vec![0.0f64; seq.num_gt_ids];
    let mut tr_count = vec![0.0f64; seq.num_tracker_ids];
    // Potential matches: per frame similarity normalised by the row and column sums.
    let mut potential = vec![0.0f64; num_keys];
    let mut row_sum: Vec<f64> = Vec::new();
    let mut col_sum: Vec<f64> = Vec::new();
    for f in &seq.frames {
        row_sum.clear();
        row_sum.resize(f.gt_ids.len(), 0.0);
        col_sum.clear();
        col_sum.resize(f.tracker_ids.len(), 0.0);
        for p in &f.pairs {
            row_sum[p.gt as usize] += p.sim;
            col_sum[p.tracker as usize] += p.sim;
        }
        for p in &f.pairs {
            let denom = col_sum[p.tracker as usize] + row_sum[p.gt as usize] - p.sim;
            if denom > EPS {
                potential[p.key as usize] += p.sim / denom;
            }
        }
        for &g in &f.gt_ids {
            gt_count[g as usize] += 1.0;
        }
        for &t in &f.tracker_ids {
            tr_count[t as usize] += 1.0;
        }
    }
    // Global alignment score (Jaccard of the two id tracks, before unique matching).
    let alignment: Vec<f64> = (0..num_keys)
        .map(|k| {
            let (g, t) = (seq.key_gt[k] as usize, seq.key_tracker[k] as usize);
            potential[k] / (gt_count[g] + tr_count[t] - potential[k])
        })
        .collect();
    // Per-frame optimal matching maximising alignment x similarity (frames are independent).
    let matched: Vec<Vec<u32>> = seq
        .frames
        .par_iter()
        .map_init(
            || (SparseMatcher::new(), Vec::<Edge>::new()),
            |(matcher, edges), f| {
                if f.gt_ids.is_empty() || f.tracker_ids.is_empty() {
                    return Vec::new();
                }
                edges.clear();
                edges.extend(
                    f.pairs
                        .iter()
                        .map(|p| (p.gt, p.tracker, alignment[p.key as usize] * p.sim)),
                );
                matcher
                    .solve_like_scipy(f.gt_ids.len(), f.tracker_ids.len(), edges)
                    .into_iter()
                    .map(|e| e as u32)
                    .collect()
            },
        )
        .collect();
    let alpha = alphas();
    let mut matches_count = vec![0u32; num_keys * NUM_ALPHAS];
    for (f, m) in seq.frames.iter().zip(&matched) {
        let (ng, nt) = (f.gt_ids.len() as f64, f.tracker_ids.len() as f64);
        if f.gt_ids.is_empty() {
            res.fp.iter_mut().for_each(|x| *x += nt);
            continue;
        }
        if f.tracker_ids.is_empty() {
            res.fn_.iter_mut().for_each(|x| *x += ng);
            continue;
        }
        let mut n_matched = [0u32; NUM_ALPHAS];
        let mut loc_sum = [0.0f64; NUM_ALPHAS];
        for &e in m {
            let p = &f.pairs[e as usize];
            for a in 0..NUM_ALPHAS {
                if p.sim >= alpha[a] - EPS {
                    n_matched[a] += 1;
                    loc_sum[a] += p.sim;
                    matches_count[p.key as usize * NUM_ALPHAS + a] += 1;
                } else {
                    break; // alphas increase
                }
            }
        }
        for a in 0..NUM_ALPHAS {
            let k = n_matched[a] as f64;
            res.tp[a] += k;
            res.fn_[a] += ng - k;
            res.fp[a] += nt - k;
            if n_matched[a] > 0 {
                res.loc_a[a] += loc_sum[a];
            }
        }
    }
    // Association scores: per id pair, then averaged over the true positives.
    let mut ass_a = [0.0f64; NUM_ALPHAS];
    let mut ass_re = [0.0f64; NUM_ALPHAS];
    let mut ass_pr = [0.0f64; NUM_ALPHAS];
    for k in 0..num_keys {
        let (gc, tc) = (
            gt_count[seq.key_gt[k] as usize],
            tr_count[seq.key_tracker[k] as usize],
        );
        for a in 0..NUM_ALPHAS {
            let m = matches_count[k * NUM_ALPHAS + a] as f64;
            if m == 0.0 {
                break; // counts decrease with alpha
            }
            ass_a[a] += m * (m / (gc + tc - m).max(1.0));
            ass_re[a] += m * (m / gc.max(1.0));
            ass_pr[a] += m * (m / tc.max(1.0));
        }
    }
    for a in 0..NUM_ALPHAS {
        let tp = res.tp[a].max(1.0);
        res.ass_a[a] = ass_a[a] / tp;
        res.ass_re[a] = ass_re[a] / tp;
        res.ass_pr[a] = ass_pr[a] / tp;
        res.loc_a[a] = res.loc_a[a].max(1e-10) / res.tp[a].max(1e-10);
    }
    res.finalize();
    res
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn alphas_match_numpy_arange_bits() {
        // np.arange(0.05, 0.99, 0.05)[[0, 1, 2, 3, 18]].hex()
        let a = alphas();
        assert_eq!(a[0].to_bits(), 0x3FA999999999999A);
        assert_eq!(a[1].to_bits(), 0x3FB999999999999A);
        assert_eq!(a[2], 0.15000000000000002);
        assert_eq!(a[3], 0.2);
        assert_eq!(a[18], 0.9500000000000001);
    }
}
