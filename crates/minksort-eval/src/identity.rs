//! Identity metrics (Ristani et al. 2016) exactly as TrackEval's `metrics/identity.py`.

use crate::assignment::{Edge, SparseMatcher};
use crate::sequence::PreparedSequence;

/// Similarity a pair needs to count (TrackEval compares `>= 0.5` here, without the eps slack
/// its other metrics allow).
pub const IDENTITY_THRESHOLD: f64 = 0.5;

/// Identity results; ratios in 0-1.
#[derive(Clone, Debug, Default, PartialEq)]
pub struct IdentityResult {
    pub idtp: i64,
    pub idfn: i64,
    pub idfp: i64,
    pub idf1: f64,
    pub idr: f64,
    pub idp: f64,
}

impl IdentityResult {
    fn finalize(&mut self) {
        let (tp, fn_, fp) = (self.idtp as f64, self.idfn as f64, self.idfp as f64);
        self.idr = tp / (tp + fn_).max(1.0);
        self.idp = tp / (tp + fp).max(1.0);
        self.idf1 = tp / (tp + 0.5 * fp + 0.5 * fn_).max(1.0);
    }

    /// Combines sequences as TrackEval: counts summed, ratios recomputed.
    pub fn combine(parts: &[&IdentityResult]) -> IdentityResult {
        let mut r = IdentityResult::default();
        for p in parts {
            r.idtp += p.idtp;
            r.idfn += p.idfn;
            r.idfp += p.idfp;
        }
        r.finalize();
        r
    }
}

/// Identity metrics of one preprocessed sequence.
///
/// TrackEval solves a `(G+T) x (G+T)` assignment whose optimum is
/// `IDFN + IDFP = sum(gt dets) + sum(tracker dets) - 2 * W`, with `W` the largest total number of
/// co-occurring frames over one-to-one gt-id/tracker-id pairings. So `IDTP = W`, found here by a
/// maximum-weight matching on the (sparse) co-occurrence graph; it is an integer and has no ties
/// in value.
pub fn identity(seq: &PreparedSequence) -> IdentityResult {
    let mut res = IdentityResult::default();
    if seq.num_tracker_dets == 0 {
        res.idfn = seq.num_gt_dets as i64;
        return res;
    }
    if seq.num_gt_dets == 0 {
        res.idfp = seq.num_tracker_dets as i64;
        return res;
    }
    let mut co_occurrence = vec![0u32; seq.key_gt.len()];
    for f in &seq.frames {
        for p in &f.pairs {
            if p.sim >= IDENTITY_THRESHOLD {
                co_occurrence[p.key as usize] += 1;
            }
        }
    }
    let edges: Vec<Edge> = co_occurrence
        .iter()
        .enumerate()
        .filter(|(_, &c)| c > 0)
        .map(|(k, &c)| (seq.key_gt[k], seq.key_tracker[k], c as f64))
        .collect();
    // Only the optimum's weight (IDTP) is reported, the same for every optimal matching, so
    // ties need not be broken as SciPy breaks them (and the id x id matrix may be large).
    let matched = SparseMatcher::new().solve(seq.num_gt_ids, seq.num_tracker_ids, &edges);
    let w: u64 = matched.iter().map(|&e| edges[e].2 as u64).sum();
    res.idtp = w as i64;
    res.idfn = seq.num_gt_dets as i64 - res.idtp;
    res.idfp = seq.num_tracker_dets as i64 - res.idtp;
    res.finalize();
    res
}
