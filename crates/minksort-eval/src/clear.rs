//! CLEAR MOT metrics (Bernardin & Stiefelhagen 2008) exactly as TrackEval's `metrics/clear.py`.

use crate::assignment::{Edge, SparseMatcher};
use crate::sequence::PreparedSequence;
use crate::similarity::EPS;

/// Similarity a pair needs to count as a match.
pub const CLEAR_THRESHOLD: f64 = 0.5;

/// CLEAR results; ratios in 0-1.
#[derive(Clone, Debug, Default, PartialEq)]
pub struct ClearResult {
    pub tp: i64,
    pub fn_: i64,
    pub fp: i64,
    pub idsw: i64,
    pub mt: i64,
    pub pt: i64,
    pub ml: i64,
    pub frag: i64,
    /// Number of frames (0 for a sequence with an empty side, as TrackEval).
    pub frames: i64,
    /// Sum of the similarities of the matches (MOTP numerator).
    pub motp_sum: f64,
    pub mota: f64,
    pub motp: f64,
    pub moda: f64,
    pub recall: f64,
    pub precision: f64,
    pub mtr: f64,
    pub ptr: f64,
    pub mlr: f64,
    pub smota: f64,
    pub f1: f64,
    pub fp_per_frame: f64,
    pub motal: f64,
}

impl ClearResult {
    /// TrackEval's `_compute_final_fields`.
    fn finalize(&mut self) {
        let num_gt_ids = (self.mt + self.ml + self.pt) as f64;
        let (tp, fn_, fp, idsw) = (
            self.tp as f64,
            self.fn_ as f64,
            self.fp as f64,
            self.idsw as f64,
        );
        self.mtr = self.mt as f64 / num_gt_ids.max(1.0);
        self.mlr = self.ml as f64 / num_gt_ids.max(1.0);
        self.ptr = self.pt as f64 / num_gt_ids.max(1.0);
        self.recall = tp / (tp + fn_).max(1.0);
        self.precision = tp / (tp + fp).max(1.0);
        self.moda = (tp - fp) / (tp + fn_).max(1.0);
        self.mota = (tp - fp - idsw) / (tp + fn_).max(1.0);
        self.motp = self.motp_sum / tp.max(1.0);
        self.smota = (self.motp_sum - fp - idsw) / (tp + fn_).max(1.0);
        self.f1 = tp / (tp + 0.5 * fn_ + 0.5 * fp).max(1.0);
        self.fp_per_frame = fp / (self.frames as f64).max(1.0);
        let safe_log_idsw = if self.idsw > 0 { idsw.log10() } else { idsw };
        self.motal = (tp - fp - safe_log_idsw) / (tp + fn_).max(1.0);
    }

    /// Combines sequences as TrackEval: counts and `motp_sum` summed, ratios recomputed.
    pub fn combine(parts: &[&ClearResult]) -> ClearResult {
        let mut r = ClearResult::default();
        for p in parts {
            r.tp += p.tp;
            r.fn_ += p.fn_;
            r.fp += p.fp;
            r.idsw += p.idsw;
            r.mt += p.mt;
            r.pt += p.pt;
            r.ml += p.ml;
            r.frag += p.frag;
            r.frames += p.frames;
            r.motp_sum += p.motp_sum;
        }
        r.finalize();
        r
    }
}

/// CLEAR metrics of one preprocessed sequence.
pub fn clear(seq: &PreparedSequence) -> ClearResult {
    let mut res = ClearResult::default();
    // Early returns of TrackEval: ratios stay 0 (so MOTA = 0, not -FP, when the GT is empty).
    if seq.num_tracker_dets == 0 {
        res.fn_ = seq.num_gt_dets as i64;
        res.ml = seq.num_gt_ids as i64;
        res.mlr = 1.0;
        return res;
    }
    if seq.num_gt_dets == 0 {
        res.fp = seq.num_tracker_dets as i64;
        res.mlr = 1.0;
        return res;
    }
    let n = seq.num_gt_ids;
    let mut gt_id_count = vec![0u32; n];
    let mut gt_matched_count = vec![0u32; n];
    let mut gt_frag_count = vec![0u32; n];
    // Tracker id last matched to each gt id (ever) and in the previous scored frame.
    let mut prev_tracker: Vec<Option<u32>> = vec![None; n];
    let mut prev_frame_tracker: Vec<Option<u32>> = vec![None; n];
    let mut prev_frame_set: Vec<u32> = Vec::new();
    let mut matcher = SparseMatcher::new();
    let mut edges: Vec<Edge> = Vec::new();
    let mut edge_pair: Vec<usize> = Vec::new();
    let mut matched_pairs: Vec<(u32, u32, f64)> = Vec::new();
    for f in &seq.frames {
        if f.gt_ids.is_empty() {
            res.fp += f.tracker_ids.len() as i64;
            continue;
        }
        if f.tracker_ids.is_empty() {
            // TrackEval skips this frame without forgetting the previous frame's matches.
            res.fn_ += f.gt_ids.len() as i64;
            for &g in &f.gt_ids {
                gt_id_count[g as usize] += 1;
            }
            continue;
        }
        // Continuing last frame's match first (weight 1000), then the similarity.
        edges.clear();
        edge_pair.clear();
        for (i, p) in f.pairs.iter().enumerate() {
            if p.sim >= CLEAR_THRESHOLD - EPS {
                let (g, t) = (f.gt_ids[p.gt as usize], f.tracker_ids[p.tracker as usize]);
                let continued = prev_frame_tracker[g as usize] == Some(t);
                edges.push((
                    p.gt,
                    p.tracker,
                    if continued { 1000.0 } else { 0.0 } + p.sim,
                ));
                edge_pair.push(i);
            }
        }
        matched_pairs.clear();
        for e in matcher.solve_like_scipy(f.gt_ids.len(), f.tracker_ids.len(), &edges) {
            if edges[e].2 > EPS {
                let p = &f.pairs[edge_pair[e]];
                matched_pairs.push((
                    f.gt_ids[p.gt as usize],
                    f.tracker_ids[p.tracker as usize],
                    p.sim,
                ));
            }
        }
        for &(g, t, _) in &matched_pairs {
            if prev_tracker[g as usize].is_some_and(|prev| prev != t) {
                res.idsw += 1;
            }
        }
        for &g in &f.gt_ids {
            gt_id_count[g as usize] += 1;
        }
        for &(g, t, _) in &matched_pairs {
            gt_matched_count[g as usize] += 1;
            if prev_frame_tracker[g as usize].is_none() {
                gt_frag_count[g as usize] += 1;
            }
            prev_tracker[g as usize] = Some(t);
        }
        for &g in &prev_frame_set {
            prev_frame_tracker[g as usize] = None;
        }
        prev_frame_set.clear();
        for &(g, t, _) in &matched_pairs {
            prev_frame_tracker[g as usize] = Some(t);
            prev_frame_set.push(g);
        }
        let m = matched_pairs.len() as i64;
        res.tp += m;
        res.fn_ += f.gt_ids.len() as i64 - m;
        res.fp += f.tracker_ids.len() as i64 - m;
        if m > 0 {
            res.motp_sum += matched_pairs.iter().map(|x| x.2).sum::<f64>();
        }
    }
    for g in 0..n {
        if gt_id_count[g] > 0 {
            let ratio = gt_matched_count[g] as f64 / gt_id_count[g] as f64;
            if ratio > 0.8 {
                res.mt += 1;
            } else if ratio >= 0.2 {
                res.pt += 1;
            }
        }
        if gt_frag_count[g] > 0 {
            res.frag += gt_frag_count[g] as i64 - 1;
        }
    }
    res.ml = n as i64 - res.mt - res.pt;
    res.frames = seq.num_timesteps() as i64;
    res.finalize();
    res
}
