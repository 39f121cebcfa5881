//! The feature gate tau of the paper: the 0.95 quantile of, for every occurrence of an id,
//! the smallest cosine distance to another occurrence of the same id.

/// Quantile with linear interpolation between order statistics (numpy's default).
pub fn quantile(values: &[f64], q: f64) -> Option<f64> {
    if values.is_empty() {
        return None;
    }
    let mut v = values.to_vec();
    v.sort_by(f64::total_cmp);
    let pos = q.clamp(0.0, 1.0) * (v.len() - 1) as f64;
    let lo = pos.floor() as usize;
    let hi = pos.ceil() as usize;
    Some(v[lo] + (v[hi] - v[lo]) * (pos - lo as f64))
}

/// Per occurrence with at least one other occurrence of its id: min cosine distance
/// `1 - f_i . f_j` over those others. `feats` are unit rows of length `dim`.
pub fn min_same_id_distances(feats: &[f32], labels: &[i64], dim: usize) -> Vec<f64> {
    let n = labels.len();
    let mut out = Vec::new();
    for i in 0..n {
        let mut best: Option<f64> = None;
        for j in 0..n {
            if i == j || labels[i] != labels[j] {
                continue;
            }
            let dot: f64 = (0..dim)
                .map(|k| feats[i * dim + k] as f64 * feats[j * dim + k] as f64)
                .sum();
            let d = 1.0 - dot;
            best = Some(best.map_or(d, |b: f64| b.min(d)));
        }
        if let Some(b) = best {
            out.push(b);
        }
    }
    out
}

/// tau = 0.95 quantile of [`min_same_id_distances`]; None without any repeated id.
pub fn feature_gate(feats: &[f32], labels: &[i64], dim: usize) -> Option<f64> {
    quantile(&min_same_id_distances(feats, labels, dim), 0.95)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn quantile_interpolates_like_numpy() {
        // numpy.quantile([1, 2, 3, 4], 0.95) == 3.85
        assert!((quantile(&[4.0, 1.0, 3.0, 2.0], 0.95).unwrap() - 3.85).abs() < 1e-12);
        assert_eq!(quantile(&[], 0.5), None);
    }

    #[test]
    fn gate_uses_the_nearest_same_id_occurrence() {
        // id 1: three unit vectors at angles 0, 0.1, 1.0 rad; id 2 alone (ignored)
        let f = |a: f32| [a.cos(), a.sin()];
        let feats: Vec<f32> = [f(0.0), f(0.1), f(1.0), f(2.0)].concat();
        let d = min_same_id_distances(&feats, &[1, 1, 1, 2], 2);
        let want = [1.0 - 0.1f64.cos(), 1.0 - 0.1f64.cos(), 1.0 - 0.9f64.cos()];
        assert_eq!(d.len(), 3);
        for (a, b) in d.iter().zip(want) {
            assert!((a - b).abs() < 1e-6);
        }
    }
}
