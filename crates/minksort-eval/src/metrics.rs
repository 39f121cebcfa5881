//! All metrics of one sequence (or a combination), and their TrackEval-named fields.

use crate::clear::ClearResult;
use crate::hota::{HotaResult, NUM_ALPHAS};
use crate::identity::IdentityResult;

/// HOTA, CLEAR and Identity results of one sequence or of several combined.
#[derive(Clone, Debug, PartialEq)]
pub struct Metrics {
    pub hota: HotaResult,
    pub clear: ClearResult,
    pub identity: IdentityResult,
}

/// One metric value as reported.
#[derive(Clone, Debug, PartialEq)]
pub enum MetricValue {
    Float(f64),
    Int(i64),
    Floats(Vec<f64>),
    Ints(Vec<i64>),
}

/// `np.mean` of a 19-element array with numpy's summation order (8 interleaved partial sums,
/// then the tail), so that averages agree with TrackEval to the last bit.
pub fn numpy_mean(a: &[f64; NUM_ALPHAS]) -> f64 {
    let mut r = [0.0f64; 8];
    r.copy_from_slice(&a[..8]);
    let blocks = NUM_ALPHAS - NUM_ALPHAS % 8;
    let mut i = 8;
    while i < blocks {
        for j in 0..8 {
            r[j] += a[i + j];
        }
        i += 8;
    }
    let mut s = ((r[0] + r[1]) + (r[2] + r[3])) + ((r[4] + r[5]) + (r[6] + r[7]));
    for x in &a[blocks..] {
        s += x;
    }
    s / NUM_ALPHAS as f64
}

impl Metrics {
    /// Combines sequences exactly as TrackEval's `combine_sequences` of each metric.
    pub fn combine(parts: &[Metrics]) -> Metrics {
        Metrics {
            hota: HotaResult::combine(&parts.iter().map(|p| &p.hota).collect::<Vec<_>>()),
            clear: ClearResult::combine(&parts.iter().map(|p| &p.clear).collect::<Vec<_>>()),
            identity: IdentityResult::combine(
                &parts.iter().map(|p| &p.identity).collect::<Vec<_>>(),
            ),
        }
    }

    /// The fields under TrackEval's names. Fractions are reported as percentages (0-100) the
    /// way TrackEval prints them: HOTA-family scalars are 100 x the mean over the 19 alphas,
    /// `<name>_alpha` lists give the 19 per-alpha values (0-100); counts are integers.
    pub fn fields(&self) -> Vec<(&'static str, MetricValue)> {
        use MetricValue::*;
        let h = &self.hota;
        let pct = |a: &[f64; NUM_ALPHAS]| Floats(a.iter().map(|x| 100.0 * x).collect());
        let ints = |a: &[f64; NUM_ALPHAS]| Ints(a.iter().map(|&x| x as i64).collect());
        let arrays: [(&'static str, &'static str, &[f64; NUM_ALPHAS]); 9] = [
            ("HOTA", "HOTA_alpha", &h.hota),
            ("DetA", "DetA_alpha", &h.det_a),
            ("AssA", "AssA_alpha", &h.ass_a),
            ("DetRe", "DetRe_alpha", &h.det_re),
            ("DetPr", "DetPr_alpha", &h.det_pr),
            ("AssRe", "AssRe_alpha", &h.ass_re),
            ("AssPr", "AssPr_alpha", &h.ass_pr),
            ("LocA", "LocA_alpha", &h.loc_a),
            ("OWTA", "OWTA_alpha", &h.owta),
        ];
        let mut out = Vec::with_capacity(64);
        for (name, _, a) in &arrays {
            out.push((*name, Float(100.0 * numpy_mean(a))));
        }
        out.push(("HOTA(0)", Float(100.0 * h.hota0())));
        out.push(("LocA(0)", Float(100.0 * h.loc_a0())));
        out.push(("HOTALocA(0)", Float(100.0 * (h.hota0() * h.loc_a0()))));
        let c = &self.clear;
        out.push(("MOTA", Float(100.0 * c.mota)));
        out.push(("MOTP", Float(100.0 * c.motp)));
        out.push(("MODA", Float(100.0 * c.moda)));
        out.push(("IDSW", Int(c.idsw)));
        out.push(("Frag", Int(c.frag)));
        out.push(("MT", Int(c.mt)));
        out.push(("PT", Int(c.pt)));
        out.push(("ML", Int(c.ml)));
        out.push(("CLR_TP", Int(c.tp)));
        out.push(("CLR_FN", Int(c.fn_)));
        out.push(("CLR_FP", Int(c.fp)));
        let i = &self.identity;
        out.push(("IDF1", Float(100.0 * i.idf1)));
        out.push(("IDR", Float(100.0 * i.idr)));
        out.push(("IDP", Float(100.0 * i.idp)));
        out.push(("IDTP", Int(i.idtp)));
        out.push(("IDFN", Int(i.idfn)));
        out.push(("IDFP", Int(i.idfp)));
        // Secondary CLEAR fields.
        out.push(("CLR_Re", Float(100.0 * c.recall)));
        out.push(("CLR_Pr", Float(100.0 * c.precision)));
        out.push(("CLR_F1", Float(100.0 * c.f1)));
        out.push(("sMOTA", Float(100.0 * c.smota)));
        out.push(("MOTAL", Float(100.0 * c.motal)));
        out.push(("MTR", Float(100.0 * c.mtr)));
        out.push(("PTR", Float(100.0 * c.ptr)));
        out.push(("MLR", Float(100.0 * c.mlr)));
        out.push(("CLR_Frames", Int(c.frames)));
        out.push(("FP_per_frame", Float(c.fp_per_frame)));
        out.push(("MOTP_sum", Float(c.motp_sum)));
        for (_, alpha_name, a) in &arrays {
            out.push((*alpha_name, pct(a)));
        }
        out.push(("HOTA_TP", ints(&h.tp)));
        out.push(("HOTA_FN", ints(&h.fn_)));
        out.push(("HOTA_FP", ints(&h.fp)));
        out
    }

    /// One field by its TrackEval name (see [`Metrics::fields`]).
    pub fn get(&self, name: &str) -> Option<MetricValue> {
        self.fields()
            .into_iter()
            .find(|(n, _)| *n == name)
            .map(|(_, v)| v)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn numpy_mean_order() {
        let mut a = [0.0; NUM_ALPHAS];
        for (i, x) in a.iter_mut().enumerate() {
            *x = 1.0 / (i as f64 + 3.0);
        }
        let naive: f64 = a.iter().sum::<f64>() / 19.0;
        assert!((numpy_mean(&a) - naive).abs() < 1e-15);
        assert_eq!(numpy_mean(&[0.25; NUM_ALPHAS]), 0.25);
    }

    /// The summation order to the last bit: values spanning 16 orders of magnitude, where
    /// numpy's order (8 interleaved partial sums of the first 16, then the tail), a plain
    /// left-to-right sum and "8 partial sums of the first 8, then the rest in order" all give
    /// different bits. The expected value is `float(np.mean(np.array(a)))` (numpy 2, float64).
    #[test]
    fn numpy_mean_is_numpys_value_to_the_last_bit() {
        let a: [f64; NUM_ALPHAS] = [
            5.914093121448058e-09,
            10442422.284151532,
            39006053.87693097,
            4.997999222368016e-09,
            6.121283611030989e-09,
            0.8996782696347811,
            1.5696529448667917e-09,
            81113906.19505176,
            7.827003757293756e-09,
            4.29240414597316e-09,
            6.744550697237633e-09,
            9.321874718936272e-09,
            91444463.94025773,
            53433004.38262426,
            23464043.487103846,
            0.040400453542770665,
            16969414.17943876,
            2.129681949914242e-09,
            6.002088301322496e-09,
        ];
        assert_eq!(numpy_mean(&a), 16624911.015033562);
        let naive = a.iter().sum::<f64>() / NUM_ALPHAS as f64;
        assert_ne!(
            naive, 16624911.015033562,
            "the case must separate the orders"
        );
    }
}
