//! Behaviour of `Tracker::step`: hand-computed cases, hard gates, bad inputs, options.

use minksort::{
    CovarianceMode, Detection, ProcessNoiseClock, Tracker, TrackerConfig, TrackerError,
    MAX_DETECTION_VARIANCE, MAX_PROCESS_NOISE, MAX_VARIANCE,
};
use rand::{RngExt, SeedableRng};
use rand_chacha::ChaCha8Rng;

const R: f64 = 0.01; // detection variance used by the hand-computed cases
const P2: f64 = 0.011; // object variance after one predict (R + q, q = 1e-3)

fn det(x: f64) -> Detection<'static> {
    Detection::isotropic([x, 0.0, 1.0], R)
}

fn tracker(config: TrackerConfig) -> Tracker {
    Tracker::new(config).unwrap()
}

fn close(a: f64, b: f64) -> bool {
    (a - b).abs() < 1e-12
}

#[test]
fn two_objects_hand_computed() {
    let mut t = tracker(TrackerConfig::default());
    assert_eq!(t.step(&[det(0.0), det(1.0)]).unwrap(), vec![1, 2]);
    // C_pos: (1.02^2 / 0.011 gated, 0.03^2 / 0.011 = 0.08) and (0.02^2 / 0.011, 0.97^2 / 0.011 gated)
    assert_eq!(t.step(&[det(1.02), det(0.03)]).unwrap(), vec![2, 1]);
    let o = &t.objects()[0];
    // H = I, P = 0.011 I, R = 0.01 I: K = P / (P + R), P' = P R / (P + R)
    let k = P2 / (P2 + R);
    assert!(close(o.mean()[0], k * 0.03), "{:?}", o.mean());
    assert!(close(o.mean()[2], 1.0));
    assert!(close(o.cov()[0][0], P2 * R / (P2 + R)));
    assert!(close(o.cov()[0][1], 0.0));
    assert_eq!(o.hits(), 2);
    assert!(close(t.objects()[1].mean()[0], 1.0 + k * 0.02));
}

#[test]
fn three_objects_where_greedy_fails() {
    // A at 0, B at 0.25, C at 3. Frame 2: d0 = 0.1 (A 0.91, B 2.05), d1 = -0.15 (A 2.05, B gated),
    // d2 = 3.01 (C). Greedy takes A-d0 (cheapest) and strands d1; optimal matches all three.
    let mut t = tracker(TrackerConfig::default());
    assert_eq!(
        t.step(&[det(0.0), det(0.25), det(3.0)]).unwrap(),
        vec![1, 2, 3]
    );
    let ids = t.step(&[det(0.1), det(-0.15), det(3.01)]).unwrap();
    assert_eq!(ids, vec![2, 1, 3]);
    let k = P2 / (P2 + R);
    assert!(close(t.objects()[0].mean()[0], -0.15 * k));
    assert!(close(t.objects()[1].mean()[0], 0.25 + (0.1 - 0.25) * k));
    assert!(close(t.objects()[2].mean()[0], 3.0 + 0.01 * k));
    assert_eq!(t.objects().len(), 3);
    let stats = t.last_stats();
    assert_eq!(stats.matched, 3);
    // A-d0, B-d0, A-d1, C-d2 pass the position gate; without features that is all
    assert_eq!(
        (stats.pairs, stats.position_allowed, stats.allowed),
        (9, 4, 4)
    );
}

#[test]
fn far_detection_starts_a_new_object() {
    let mut t = tracker(TrackerConfig::default());
    t.step(&[det(0.0)]).unwrap();
    assert_eq!(t.step(&[det(10.0)]).unwrap(), vec![2]);
    assert_eq!(t.objects()[0].hits(), 1);
    assert_eq!(t.objects()[0].time_since_update(), 1);
    assert_eq!(t.objects()[1].mean(), [10.0, 0.0, 1.0]);
}

/// The published-code bug: after a big-constant penalty the Mahalanobis matrix was divided by
/// its maximum, so a gated pair came back with a tiny cost. Here the pair just outside the gate
/// has an identical feature, and another object far away makes the row maximum huge; the pair
/// must stay unassigned for every lambda, including lambda = 1 where its cost would be 0.
#[test]
fn position_gate_is_a_hard_mask_for_every_lambda() {
    let red = [1.0f32, 0.0, 0.0];
    let blue = [0.0f32, 0.0, 1.0];
    for lambda in [0.0, 0.25, 0.5, 0.75, 1.0] {
        for feature_gate in [None, Some(0.5)] {
            let cfg = TrackerConfig {
                appearance_weight: lambda,
                feature_gate,
                ..Default::default()
            };
            let mut t = tracker(cfg);
            t.step(&[det(0.0).with_feature(&red), det(100.0).with_feature(&blue)])
                .unwrap();
            // 0.3^2 / 0.011 = 8.18 > 7.8147: gated, though the feature matches perfectly
            let ids = t.step(&[det(0.3).with_feature(&red)]).unwrap();
            assert_eq!(ids, vec![3], "lambda {lambda}: gated pair was assigned");
            assert_eq!(t.last_stats().position_allowed, 0);
            // just inside the gate (0.29^2 / 0.011 = 7.65) it is matched
            let mut t = tracker(TrackerConfig {
                appearance_weight: lambda,
                feature_gate,
                ..Default::default()
            });
            t.step(&[det(0.0).with_feature(&red), det(100.0).with_feature(&blue)])
                .unwrap();
            assert_eq!(
                t.step(&[det(0.29).with_feature(&red)]).unwrap(),
                vec![1],
                "lambda {lambda}"
            );
        }
    }
}

#[test]
fn feature_gate_is_a_hard_mask_when_appearance_is_used() {
    let red = [1.0f32, 0.0];
    let green = [0.0f32, 1.0];
    for lambda in [0.0, 0.5, 1.0] {
        let cfg = TrackerConfig {
            appearance_weight: lambda,
            feature_gate: Some(0.2),
            ..Default::default()
        };
        let mut t = tracker(cfg);
        t.step(&[det(0.0).with_feature(&red)]).unwrap();
        // same place, orthogonal feature (cosine distance 1 > 0.2)
        let ids = t.step(&[det(0.0).with_feature(&green)]).unwrap();
        // lambda = 0 is 3D-SORT: features play no part
        let expect = if lambda == 0.0 { 1 } else { 2 };
        assert_eq!(ids, vec![expect], "lambda {lambda}");
    }
}

/// The feature gate is inclusive: a cosine distance of exactly the gate (orthogonal features,
/// distance 1) passes, one above it does not.
#[test]
fn the_feature_gate_admits_a_distance_equal_to_it() {
    for (gate, expect) in [(1.0, 1), (f64::next_down(1.0), 2)] {
        let mut t = tracker(TrackerConfig {
            appearance_weight: 0.5,
            feature_gate: Some(gate),
            ..Default::default()
        });
        t.step(&[det(0.0).with_feature(&[1.0, 0.0])]).unwrap();
        let ids = t.step(&[det(0.0).with_feature(&[0.0, 1.0])]).unwrap();
        assert_eq!(ids, vec![expect], "gate {gate}");
    }
}

/// An object made before the tracker's first feature (from a detection without one) has no
/// gallery: it costs no gallery distance, a featured detection near it is matched at the
/// missing-feature distance, and from then on its gallery holds the features (with a budget
/// too, where a gallery of the wrong dimension used to panic once full).
#[test]
fn objects_made_before_the_first_feature_start_their_gallery_later() {
    for gallery_budget in [None, Some(2)] {
        let mut t = tracker(TrackerConfig {
            appearance_weight: 0.5,
            gallery_budget,
            ..Default::default()
        });
        t.step(&[det(0.0)]).unwrap();
        let red = [1.0f32, 0.0];
        assert_eq!(t.step(&[det(0.0).with_feature(&red)]).unwrap(), vec![1]);
        let s = t.last_stats();
        assert_eq!(
            (s.position_allowed, s.feature_distances, s.allowed),
            (1, 0, 1)
        );
        for _ in 0..3 {
            assert_eq!(t.step(&[det(0.0).with_feature(&red)]).unwrap(), vec![1]);
        }
        assert_eq!(t.last_stats().feature_distances, 1);
        let g = t.objects()[0].gallery();
        assert_eq!((g.dim(), g.len()), (2, gallery_budget.unwrap_or(4)));
    }
}

#[test]
fn appearance_resolves_what_position_gets_wrong() {
    let red = [1.0f32, 0.0, 0.0];
    let green = [0.0f32, 1.0, 0.0];
    let run = |lambda: f64| {
        let mut t = tracker(TrackerConfig {
            appearance_weight: lambda,
            ..Default::default()
        });
        t.step(&[det(0.0).with_feature(&red), det(0.05).with_feature(&green)])
            .unwrap();
        t.step(&[
            det(0.045).with_feature(&red),
            det(0.005).with_feature(&green),
        ])
        .unwrap()
    };
    assert_eq!(run(0.0), vec![2, 1]);
    assert_eq!(run(0.5), vec![1, 2]);
    assert_eq!(run(1.0), vec![1, 2]);
}

/// The combined cost `(1 - lambda) C_pos + lambda C_feat`, hand-computed. One object at 0
/// (red); then `a` at 0.1 with its colour (`C_pos = 0.1^2 / 0.011 = 0.909`, `C_feat = 0`) and
/// `b` at 0 in an orthogonal colour (`C_pos = 0`, `C_feat = 1`): `a` costs `0.909 (1 - lambda)`,
/// `b` costs `lambda`, so the object takes `b` below `lambda = 0.476` and `a` above it.
#[test]
fn combined_cost_weighs_position_by_one_minus_lambda_and_features_by_lambda() {
    let red = [1.0f32, 0.0, 0.0];
    let green = [0.0f32, 1.0, 0.0];
    let run = |lambda: f64| {
        let mut t = tracker(TrackerConfig {
            appearance_weight: lambda,
            ..Default::default()
        });
        t.step(&[det(0.0).with_feature(&red)]).unwrap();
        t.step(&[det(0.1).with_feature(&red), det(0.0).with_feature(&green)])
            .unwrap()
    };
    let crossover = 0.1f64.powi(2) / P2 / (1.0 + 0.1f64.powi(2) / P2);
    assert!((crossover - 0.476f64).abs() < 1e-3);
    for lambda in [0.2, 0.4, 0.47] {
        assert_eq!(run(lambda), vec![2, 1], "lambda {lambda}");
    }
    for lambda in [0.48, 0.6, 0.9] {
        assert_eq!(run(lambda), vec![1, 2], "lambda {lambda}");
    }
}

/// The axis-box pre-check of the position gate, `|d_k| <= sqrt(g M_kk)` per axis, with
/// covariances large enough that the gate reaches metres. Track mode (`M = P`): an object of
/// variance 100 m^2 matches a detection 19 m away along each axis in turn (`19^2 / 100.001 =
/// 3.61 <= 7.81`, a box half-width of 27.95 m) and not one 28 m away (`7.84`). Innovation mode
/// (`M = P + R`, the detection's variance 100 m^2 counted too): 30 m matches (`900 / 200.001 =
/// 4.50`, half-width 39.5 m), 40 m does not (`8.00`).
#[test]
fn a_wide_covariance_gates_metres_away_on_every_axis() {
    let cases = [
        (
            CovarianceMode::Track,
            [(19.0, true), (-19.0, true), (28.0, false)],
        ),
        (
            CovarianceMode::Innovation,
            [(30.0, true), (-30.0, true), (40.0, false)],
        ),
    ];
    for (covariance, offsets) in cases {
        for axis in 0..3 {
            for (offset, matched) in offsets {
                let mut t = tracker(TrackerConfig {
                    covariance,
                    ..Default::default()
                });
                t.step(&[Detection::isotropic([0.0, 0.0, 1.0], 100.0)])
                    .unwrap();
                let mut at = [0.0, 0.0, 1.0];
                at[axis] += offset;
                let ids = t.step(&[Detection::isotropic(at, 100.0)]).unwrap();
                let want = if matched { 1 } else { 2 };
                assert_eq!(
                    ids,
                    vec![want],
                    "{covariance:?}, axis {axis}, offset {offset}"
                );
            }
        }
    }
}

#[test]
fn features_are_normalised_on_entry() {
    let cfg = TrackerConfig {
        appearance_weight: 1.0,
        feature_gate: Some(1e-4),
        ..Default::default()
    };
    let mut t = tracker(cfg);
    t.step(&[det(0.0).with_feature(&[3.0, 4.0])]).unwrap();
    assert_eq!(
        t.step(&[det(0.0).with_feature(&[0.6, 0.8])]).unwrap(),
        vec![1]
    );
    let stored: Vec<f32> = t.objects()[0].gallery().features().next().unwrap().to_vec();
    assert!((stored[0] - 0.6).abs() < 1e-6 && (stored[1] - 0.8).abs() < 1e-6);
    // every lane of the 8-lane sum of squares (dims 1-19: whole blocks of 8 and tails): the
    // feature v = (1, 2, ..., n) is stored as v / |v|, |v|^2 = n (n + 1) (2n + 1) / 6
    for n in 1..=19usize {
        let v: Vec<f32> = (1..=n).map(|k| k as f32).collect();
        let mut t = tracker(TrackerConfig {
            appearance_weight: 0.5,
            ..Default::default()
        });
        t.step(&[det(0.0).with_feature(&v)]).unwrap();
        let norm = ((n * (n + 1) * (2 * n + 1)) as f64 / 6.0).sqrt();
        let stored = t.objects()[0].gallery().features().next().unwrap().to_vec();
        for (k, &x) in stored.iter().enumerate() {
            let want = (k + 1) as f64 / norm;
            assert!(
                (x as f64 - want).abs() < 1e-6,
                "dim {n}, lane {k}: {x} vs {want}"
            );
        }
    }
}

#[test]
fn gallery_distances_only_for_position_allowed_pairs() {
    let f = [1.0f32, 0.0];
    let mut t = tracker(TrackerConfig {
        appearance_weight: 0.5,
        ..Default::default()
    });
    let first: Vec<_> = (0..10).map(|i| det(i as f64).with_feature(&f)).collect();
    t.step(&first).unwrap();
    t.step(&first).unwrap();
    let s = t.last_stats();
    assert_eq!(s.pairs, 100);
    assert_eq!(s.position_allowed, 10);
    assert_eq!(s.feature_distances, 10);
    assert_eq!(s.matched, 10);
}

#[test]
fn gallery_budget_keeps_newest_features() {
    let cfg = TrackerConfig {
        appearance_weight: 0.5,
        gallery_budget: Some(3),
        ..Default::default()
    };
    let mut t = tracker(cfg);
    for k in 0..5 {
        let f = [1.0f32, k as f32 * 0.01];
        t.step(&[det(0.0).with_feature(&f)]).unwrap();
    }
    assert_eq!(t.objects().len(), 1);
    assert_eq!(t.objects()[0].gallery().len(), 3);
    assert_eq!(t.feature_dim(), Some(2));
    assert_eq!(tracker(TrackerConfig::default()).feature_dim(), None);
    let unlimited = {
        let mut t = tracker(TrackerConfig {
            appearance_weight: 0.5,
            ..Default::default()
        });
        for _ in 0..5 {
            t.step(&[det(0.0).with_feature(&[1.0, 0.0])]).unwrap();
        }
        t.objects()[0].gallery().len()
    };
    assert_eq!(unlimited, 5);
}

#[test]
fn max_age_forgets_unseen_objects_and_none_keeps_them() {
    let mut t = tracker(TrackerConfig {
        max_age: Some(2),
        ..Default::default()
    });
    t.step(&[det(0.0), det(5.0)]).unwrap();
    t.step(&[det(5.0)]).unwrap(); // object 1 missed once
    t.step(&[det(5.0)]).unwrap(); // twice: still kept
    assert_eq!(t.objects().len(), 2);
    t.step(&[det(5.0)]).unwrap(); // three times: dropped
    assert_eq!(
        t.objects().iter().map(|o| o.id()).collect::<Vec<_>>(),
        vec![2]
    );
    // a detection back at 0 is a new object, id 3 (ids are never reused)
    assert_eq!(t.step(&[det(0.0)]).unwrap(), vec![3]);

    let mut t = tracker(TrackerConfig::default());
    t.step(&[det(0.0)]).unwrap();
    for _ in 0..50 {
        t.step(&[]).unwrap();
    }
    assert_eq!(t.objects().len(), 1);
    assert!(close(t.objects()[0].cov()[0][0], R + 50.0 * 1e-3));
}

#[test]
fn innovation_covariance_widens_the_gate() {
    // 0.4^2 / 0.011 = 14.5 (gated with P); 0.4^2 / 0.021 = 7.62 (allowed with P + R)
    let run = |covariance| {
        let mut t = tracker(TrackerConfig {
            covariance,
            ..Default::default()
        });
        t.step(&[det(0.0)]).unwrap();
        t.step(&[det(0.4)]).unwrap()
    };
    assert_eq!(run(CovarianceMode::Track), vec![2]);
    assert_eq!(run(CovarianceMode::Innovation), vec![1]);
}

#[test]
fn boxes_and_scores_follow_the_latest_detection() {
    let mut t = tracker(TrackerConfig::default());
    t.step(&[det(0.0).with_box([1.0, 2.0, 3.0, 4.0]).with_score(0.9)])
        .unwrap();
    t.step(&[det(0.0)]).unwrap(); // no box: keeps the old one
    assert_eq!(t.objects()[0].bbox(), Some([1.0, 2.0, 3.0, 4.0]));
    t.step(&[det(0.0).with_box([5.0, 6.0, 7.0, 8.0]).with_score(0.4)])
        .unwrap();
    assert_eq!(t.objects()[0].bbox(), Some([5.0, 6.0, 7.0, 8.0]));
    assert_eq!(t.objects()[0].score(), Some(0.4));
    assert_eq!(t.objects()[0].hits(), 3);
}

#[test]
fn ids_stay_stable_over_100_noisy_frames_with_misses() {
    let mut rng = ChaCha8Rng::seed_from_u64(7);
    let truth: Vec<[f64; 3]> = (0..30)
        .map(|k| [(k % 6) as f64 * 0.3, (k / 6) as f64 * 0.3, 1.0])
        .collect();
    let sigma = 0.01;
    let mut t = tracker(TrackerConfig::default());
    let mut id_of_truth = vec![0u64; truth.len()];
    for _frame in 0..100 {
        let mut seen = Vec::new();
        let mut dets = Vec::new();
        for (k, c) in truth.iter().enumerate() {
            if rng.random::<f64>() < 0.3 {
                continue; // missed detection
            }
            let noise = |rng: &mut ChaCha8Rng| sigma * (rng.random::<f64>() - 0.5) * 12f64.sqrt();
            let m = [
                c[0] + noise(&mut rng),
                c[1] + noise(&mut rng),
                c[2] + noise(&mut rng),
            ];
            dets.push(Detection::isotropic(m, sigma * sigma));
            seen.push(k);
        }
        let ids = t.step(&dets).unwrap();
        for (&k, &id) in seen.iter().zip(&ids) {
            if id_of_truth[k] == 0 {
                id_of_truth[k] = id;
            }
            assert_eq!(id_of_truth[k], id, "id switch for object {k}");
        }
    }
    assert_eq!(t.objects().len(), truth.len());
}

fn assert_rejected(t: &mut Tracker, dets: &[Detection], expect: &str) {
    let before = t.clone();
    let err = t.step(dets).unwrap_err();
    assert!(
        err.to_string().contains(expect),
        "{err} (expected {expect})"
    );
    assert_eq!(*t, before, "state changed by a failed step");
}

#[test]
fn bad_inputs_are_rejected_and_change_nothing() {
    let f2 = [1.0f32, 0.0];
    let mut t = tracker(TrackerConfig {
        appearance_weight: 0.5,
        ..Default::default()
    });
    t.step(&[det(0.0).with_feature(&f2), det(1.0).with_feature(&f2)])
        .unwrap();
    let good = det(0.0).with_feature(&f2);
    let mut nan_mean = good;
    nan_mean.mean[1] = f64::NAN;
    assert_rejected(&mut t, &[good, nan_mean], "means: detection 1");
    let mut inf_cov = good;
    inf_cov.cov[2][2] = f64::INFINITY;
    assert_rejected(&mut t, &[inf_cov], "covs: detection 0");
    let mut asym = good;
    asym.cov[0][1] = 0.001;
    assert_rejected(&mut t, &[good, asym], "not symmetric");
    let mut not_pd = good;
    not_pd.cov = [[0.01, 0.0, 0.0], [0.0, -0.01, 0.0], [0.0, 0.0, 0.01]];
    assert_rejected(&mut t, &[not_pd], "not positive definite");
    let singular = Detection::isotropic([0.0; 3], 0.0);
    assert_rejected(&mut t, &[singular], "not positive definite");
    assert_rejected(&mut t, &[good.with_box([0.0, f64::NAN, 1.0, 1.0])], "boxes");
    assert_rejected(&mut t, &[good.with_score(f64::NAN)], "scores");
    assert_rejected(&mut t, &[det(0.0).with_feature(&[0.0, 0.0])], "zero norm");
    assert_rejected(
        &mut t,
        &[det(0.0).with_feature(&[f32::NAN, 1.0])],
        "features",
    );
    assert_rejected(
        &mut t,
        &[det(0.0).with_feature(&[1.0, 0.0, 0.0])],
        "dimension 3 differs from earlier frames (2)",
    );
    assert_rejected(&mut t, &[det(0.0).with_feature(&[])], "empty");
    // a later bad detection must not let an earlier good one through
    assert_rejected(
        &mut t,
        &[det(0.5).with_feature(&f2), det(7.0).with_feature(&[1.0])],
        "dimension",
    );
    // feature dimension is also consistent within the first frame that has features
    let mut fresh = tracker(TrackerConfig::default());
    assert_rejected(
        &mut fresh,
        &[
            det(0.0).with_feature(&[1.0]),
            det(1.0).with_feature(&[1.0, 0.0]),
        ],
        "dimension 2 differs",
    );
    assert_eq!(fresh.feature_dim(), None);
    // still works afterwards
    assert_eq!(t.step(&[good]).unwrap(), vec![1]);
}

#[test]
fn bad_config_is_rejected_by_field() {
    let cases: Vec<(TrackerConfig, &str)> = vec![
        (
            TrackerConfig {
                appearance_weight: 1.5,
                ..Default::default()
            },
            "appearance_weight",
        ),
        (
            TrackerConfig {
                appearance_weight: -0.1,
                ..Default::default()
            },
            "appearance_weight",
        ),
        (
            TrackerConfig {
                appearance_weight: f64::NAN,
                ..Default::default()
            },
            "appearance_weight",
        ),
        (
            TrackerConfig {
                position_gate: 0.0,
                ..Default::default()
            },
            "position_gate",
        ),
        (
            TrackerConfig {
                feature_gate: Some(f64::NAN),
                ..Default::default()
            },
            "feature_gate",
        ),
        (
            TrackerConfig {
                feature_gate: Some(f64::INFINITY),
                ..Default::default()
            },
            "feature_gate",
        ),
        (
            TrackerConfig {
                feature_gate: Some(-1e-12),
                ..Default::default()
            },
            "feature_gate",
        ),
        (
            TrackerConfig {
                process_noise: -1.0,
                ..Default::default()
            },
            "process_noise",
        ),
        (
            TrackerConfig {
                gallery_budget: Some(0),
                ..Default::default()
            },
            "gallery_budget",
        ),
        (
            TrackerConfig {
                gallery_budget: Some(minksort::config::MAX_GALLERY_BUDGET + 1),
                ..Default::default()
            },
            "gallery_budget",
        ),
    ];
    for (cfg, field) in cases {
        match Tracker::new(cfg) {
            Err(e @ TrackerError::InvalidConfig { .. }) => {
                assert!(e.to_string().starts_with(field), "{e}")
            }
            other => panic!("{field}: expected InvalidConfig, got {other:?}"),
        }
    }
}

#[test]
fn config_bounds_themselves_are_accepted() {
    // each validator's bound is inclusive where its message says so (">= 0", "<= MAX", "in [0, 1]")
    let at_bounds = [
        TrackerConfig {
            appearance_weight: 0.0,
            feature_gate: Some(0.0),
            process_noise: 0.0,
            gallery_budget: Some(1),
            ..Default::default()
        },
        TrackerConfig {
            appearance_weight: 1.0,
            position_gate: f64::MIN_POSITIVE,
            process_noise: minksort::config::MAX_PROCESS_NOISE,
            gallery_budget: Some(minksort::config::MAX_GALLERY_BUDGET),
            ..Default::default()
        },
    ];
    for cfg in at_bounds {
        assert!(cfg.validate().is_ok(), "{cfg:?}");
        assert!(Tracker::new(cfg).is_ok());
    }
}

#[test]
fn zero_detections_is_a_valid_step() {
    let mut t = tracker(TrackerConfig::default());
    assert!(t.step(&[]).unwrap().is_empty());
    t.step(&[det(0.0)]).unwrap();
    assert!(t.step(&[]).unwrap().is_empty());
    assert_eq!(t.objects()[0].time_since_update(), 1);
}

// ---- process noise on the recording-time clock -------------------------------------------

fn recording_time() -> TrackerConfig {
    TrackerConfig {
        process_noise_clock: ProcessNoiseClock::RecordingTime,
        ..Default::default()
    }
}

/// A seeded scene of 30 tomatoes on a grid, `frames` noisy frames, each detection missed with
/// probability `miss`.
fn noisy_frames(frames: usize, miss: f64, seed: u64) -> Vec<Vec<Detection<'static>>> {
    let mut rng = ChaCha8Rng::seed_from_u64(seed);
    let sigma = 0.01;
    (0..frames)
        .map(|_| {
            let mut dets = Vec::new();
            for k in 0..30 {
                if rng.random::<f64>() < miss {
                    continue;
                }
                let c = [(k % 6) as f64 * 0.3, (k / 6) as f64 * 0.3, 1.0];
                let mut m = c;
                for v in &mut m {
                    *v += sigma * (rng.random::<f64>() - 0.5) * 12f64.sqrt();
                }
                dets.push(Detection::isotropic(m, sigma * sigma));
            }
            dets
        })
        .collect()
}

#[test]
fn recording_time_in_recording_order_is_the_step_clock() {
    // Every object detected every frame: each gap is 1, so P_post + Q * 1 is exactly the
    // step clock's P_post + Q; bit for bit.
    let frames = noisy_frames(60, 0.0, 11);
    let mut step = tracker(TrackerConfig::default());
    let mut clock = tracker(recording_time());
    for (k, dets) in frames.iter().enumerate() {
        let a = step.step(dets).unwrap();
        let b = clock.step_at(dets, Some(k as f64 + 1.0)).unwrap();
        assert_eq!(a, b, "frame {k}");
    }
    assert_eq!(step.objects().len(), clock.objects().len());
    for (a, b) in step.objects().iter().zip(clock.objects()) {
        assert_eq!((a.id(), a.mean(), a.cov()), (b.id(), b.mean(), b.cov()));
        assert_eq!(b.last_update_time(), Some(60.0));
        assert_eq!(a.last_update_time(), None);
    }

    // With misses (and frames without detections), an object unseen for k frames has
    // P_post + Q + ... + Q (k additions) against P_post + k Q: the same ids every frame, the
    // same covariances up to rounding.
    let mut frames = noisy_frames(100, 0.3, 7);
    frames[40].clear();
    frames[41].clear();
    let mut step = tracker(TrackerConfig::default());
    let mut clock = tracker(recording_time());
    for (k, dets) in frames.iter().enumerate() {
        let a = step.step(dets).unwrap();
        let b = clock.step_at(dets, Some(k as f64 + 1.0)).unwrap();
        assert_eq!(a, b, "frame {k}");
        assert_eq!(step.objects().len(), clock.objects().len());
        for (a, b) in step.objects().iter().zip(clock.objects()) {
            assert_eq!(a.id(), b.id());
            assert_eq!(a.time_since_update(), b.time_since_update());
            for (ra, rb) in a.cov().iter().zip(b.cov()) {
                for (x, y) in ra.iter().zip(rb) {
                    assert!(
                        (x - y).abs() <= 1e-14 * x.abs().max(1e-3),
                        "frame {k}: {x} vs {y}"
                    );
                }
            }
            for (x, y) in a.mean().iter().zip(b.mean()) {
                assert!((x - y).abs() <= 1e-13, "frame {k}: {x} vs {y}");
            }
        }
    }
    assert_eq!(clock.objects().len(), 30);
}

#[test]
fn recording_time_gap_not_processed_steps_sets_the_growth() {
    // An object created at recording time 10 (P_post = R) and seen again at 12 has gained
    // 2Q = 0.002 I when predicted at 12, however many frames from elsewhere in the recording
    // were processed in between; the step clock would have added one Q per processed step.
    let q = 1e-3;
    let far = [50.0, 90.0, 3.0, 70.0, 31.0];
    for between in [0usize, 1, 5, 50] {
        let mut t = tracker(recording_time());
        assert_eq!(t.step_at(&[det(0.0)], Some(10.0)).unwrap(), vec![1]);
        for k in 0..between {
            let time = far[k % far.len()];
            // other tomatoes elsewhere on the plant, never near object 1
            t.step_at(&[det(5.0 + k as f64)], Some(time)).unwrap();
            let p = t.objects()[0].cov();
            assert!(
                close(p[0][0], R + q * (time - 10.0f64).abs()),
                "{between}: {p:?}"
            );
            assert_eq!(t.objects()[0].last_update_time(), Some(10.0));
        }
        // predicted at 12 without a detection of it: exactly R + 2q
        t.step_at(&[], Some(12.0)).unwrap();
        let p = t.objects()[0].cov();
        let want = R + 2.0 * q; // 0.012
        for (r, row) in p.iter().enumerate() {
            for (c, v) in row.iter().enumerate() {
                let expect = if r == c { want } else { 0.0 };
                assert!((v - expect).abs() < 1e-15, "{between}: P[{r}][{c}] = {v}");
            }
        }
        // and detected at 12 (frame numbers need not be distinct): the Kalman update of
        // P = 0.012 I with R = 0.01 I, K = 0.012 / 0.022
        assert_eq!(t.step_at(&[det(0.011)], Some(12.0)).unwrap(), vec![1]);
        let o = &t.objects()[0];
        let k = want / (want + R);
        assert!(close(o.mean()[0], k * 0.011));
        assert!(close(o.cov()[0][0], want * R / (want + R)));
        assert!(close(o.cov()[2][2], want * R / (want + R)));
        assert_eq!(o.last_update_time(), Some(12.0));
        assert_eq!(o.hits(), 2);
    }
    // The step clock on the same sequence with 50 frames in between: R + 52 q before the
    // update at "12".
    let mut t = tracker(TrackerConfig::default());
    t.step(&[det(0.0)]).unwrap();
    for k in 0..50 {
        t.step(&[det(5.0 + k as f64)]).unwrap();
    }
    t.step(&[]).unwrap();
    assert!(close(t.objects()[0].cov()[0][0], R + 51.0 * q));
}

#[test]
fn recording_time_growth_is_not_accumulated_per_step() {
    // Back and forth between times 0 and 100 ten times: the object last updated at 0 is
    // predicted from its posterior each time (R + 100 q at 100, R at 0), never summed.
    let mut t = tracker(recording_time());
    t.step_at(&[det(0.0)], Some(0.0)).unwrap();
    for _ in 0..10 {
        t.step_at(&[], Some(100.0)).unwrap();
        assert!(close(t.objects()[0].cov()[1][1], R + 0.1));
        t.step_at(&[], Some(0.0)).unwrap();
        assert_eq!(t.objects()[0].cov()[1][1], R);
    }
    assert_eq!(t.objects()[0].time_since_update(), 20);
}

fn assert_time_rejected(t: &mut Tracker, dets: &[Detection], time: Option<f64>, expect: &str) {
    let before = t.clone();
    let err = t.step_at(dets, time).unwrap_err();
    let msg = err.to_string();
    assert!(msg.starts_with("time: ") || expect != "time", "{msg}");
    assert!(msg.contains(expect), "{msg} (expected {expect})");
    assert_eq!(*t, before, "state changed by a failed step");
}

#[test]
fn recording_time_is_validated_and_errors_change_nothing() {
    let mut t = tracker(recording_time());
    t.step_at(&[det(0.0), det(1.0)], Some(3.0)).unwrap();
    t.step_at(&[det(0.0)], Some(4.0)).unwrap();
    let good = [det(0.01)];
    assert_time_rejected(&mut t, &good, None, "required");
    let before = t.clone();
    assert!(matches!(
        t.step(&good),
        Err(TrackerError::InvalidArgument { field: "time", .. })
    ));
    assert_eq!(t, before);
    assert_time_rejected(&mut t, &good, Some(f64::NAN), "must be finite");
    assert_time_rejected(&mut t, &good, Some(f64::INFINITY), "must be finite");
    assert_time_rejected(&mut t, &good, Some(f64::NEG_INFINITY), "must be finite");
    // a finite time whose gap (or Q times it) predicts a variance above MAX_VARIANCE, or
    // overflows: an error, not a huge or infinite covariance (the boundary itself is tested
    // in recording_time_refusal_at_max_variance)
    let mut huge = tracker(TrackerConfig {
        process_noise: 1e6,
        ..recording_time()
    });
    huge.step_at(&[det(0.0)], Some(0.0)).unwrap();
    assert_time_rejected(&mut huge, &good, Some(1e300), "MAX_VARIANCE");
    assert_time_rejected(&mut huge, &good, Some(1e303), "MAX_VARIANCE");
    let mut far = tracker(recording_time());
    far.step_at(&[det(0.0)], Some(f64::MAX)).unwrap();
    // |t - t_last| = inf: inf m^2
    assert_time_rejected(&mut far, &good, Some(-f64::MAX), "(inf m^2)");
    // q = 0 with an infinite gap is 0 x inf = NaN: refused too
    let mut still = tracker(TrackerConfig {
        process_noise: 0.0,
        ..recording_time()
    });
    still.step_at(&[det(0.0)], Some(f64::MAX)).unwrap();
    assert_time_rejected(&mut still, &good, Some(-f64::MAX), "MAX_VARIANCE");
    // a good time with a bad detection: nothing changes either
    let mut nan_mean = det(0.0);
    nan_mean.mean[0] = f64::NAN;
    assert_time_rejected(&mut t, &[nan_mean], Some(5.0), "means");
    // still works afterwards, and negative or decreasing times are fine
    assert_eq!(t.step_at(&good, Some(-2.0)).unwrap(), vec![1]);
    assert_eq!(t.objects()[0].last_update_time(), Some(-2.0));

    // the step clock refuses a time instead of ignoring it
    let mut s = tracker(TrackerConfig::default());
    s.step(&[det(0.0)]).unwrap();
    assert_time_rejected(&mut s, &good, Some(1.0), "process_noise_clock is step");
    assert_time_rejected(&mut s, &good, Some(f64::NAN), "process_noise_clock is step");
}

// ---- covariance growth at the process-noise bound (the crate's "Covariance growth" rule) -----

/// Finite, exactly symmetric, positive definite (all three leading minors).
fn assert_usable_covariance(c: [[f64; 3]; 3], what: &str) {
    assert!(c.iter().flatten().all(|v| v.is_finite()), "{what}: {c:?}");
    for r in 0..3 {
        for k in 0..3 {
            assert_eq!(c[r][k], c[k][r], "{what}: not symmetric {c:?}");
        }
    }
    let minor2 = c[0][0] * c[1][1] - c[0][1] * c[0][1];
    let det = c[0][0] * (c[1][1] * c[2][2] - c[1][2] * c[1][2])
        - c[0][1] * (c[0][1] * c[2][2] - c[0][2] * c[1][2])
        + c[0][2] * (c[0][1] * c[1][2] - c[0][2] * c[1][1]);
    assert!(
        c[0][0] > 0.0 && minor2 > 0.0 && det > 0.0,
        "{what}: not PD {c:?}"
    );
}

fn expect_config_error(cfg: TrackerConfig, field: &str) -> String {
    match Tracker::new(cfg) {
        Err(e @ TrackerError::InvalidConfig { .. }) => {
            let msg = e.to_string();
            assert!(msg.starts_with(&format!("{field}: ")), "{msg}");
            msg
        }
        other => panic!("{field}: expected InvalidConfig, got {other:?}"),
    }
}

#[test]
fn process_noise_is_accepted_up_to_its_bound_and_refused_just_above() {
    assert_eq!(MAX_PROCESS_NOISE, 1e6);
    for clock in [ProcessNoiseClock::Step, ProcessNoiseClock::RecordingTime] {
        for q in [0.0, 1e-3, MAX_PROCESS_NOISE] {
            let cfg = TrackerConfig {
                process_noise: q,
                process_noise_clock: clock,
                ..Default::default()
            };
            assert_eq!(Tracker::new(cfg).unwrap().config().process_noise, q);
        }
        for q in [
            MAX_PROCESS_NOISE.next_up(),
            1e7,
            f64::MAX,
            0.0f64.next_down(),
        ] {
            let msg = expect_config_error(
                TrackerConfig {
                    process_noise: q,
                    process_noise_clock: clock,
                    ..Default::default()
                },
                "process_noise",
            );
            if q > 0.0 {
                assert!(msg.contains("must be <= 1e6 m^2 per step"), "{msg}");
            }
        }
    }
}

/// Symmetry is checked relative to the matrix's scale: an asymmetry of 1e-5 of it is refused,
/// 1e-7 of it passes (float32-computed covariances), whatever the scale.
#[test]
fn covariance_symmetry_is_relative_to_its_scale() {
    for scale in [1e-2, 1.0, 1e3] {
        for (asymmetry, ok) in [(1e-5, false), (1e-7, true)] {
            let mut cov = [[scale, 0.0, 0.0], [0.0, scale, 0.0], [0.0, 0.0, scale]];
            cov[0][1] = asymmetry * scale;
            let got =
                tracker(TrackerConfig::default()).step(&[Detection::new([0.0, 0.0, 1.0], cov)]);
            assert_eq!(
                got.is_ok(),
                ok,
                "scale {scale}, asymmetry {asymmetry}: {got:?}"
            );
            if !ok {
                assert!(matches!(
                    got,
                    Err(TrackerError::NotSymmetric { index: 0, .. })
                ));
            }
        }
    }
}

/// With appearance weight 0 (3D-SORT) features play no part and are not kept.
#[test]
fn features_are_not_kept_without_appearance() {
    let mut t = tracker(TrackerConfig::default());
    for _ in 0..3 {
        t.step(&[det(0.0).with_feature(&[1.0, 0.0])]).unwrap();
    }
    assert_eq!(t.objects()[0].gallery().len(), 0);
}

#[test]
fn detection_variance_is_accepted_up_to_its_limit_and_refused_just_above() {
    assert_eq!((MAX_DETECTION_VARIANCE, MAX_VARIANCE), (1e20, 1e24));
    let mut t = tracker(TrackerConfig::default());
    t.step(&[det(0.0)]).unwrap();
    let before = t.clone();
    for k in 0..3 {
        let mut cov = [[R, 0.0, 0.0], [0.0, R, 0.0], [0.0, 0.0, R]];
        cov[k][k] = MAX_DETECTION_VARIANCE.next_up();
        let bad = Detection::new([5.0, 0.0, 1.0], cov);
        let err = t.step(&[det(0.0), bad]).unwrap_err();
        assert!(
            matches!(err, TrackerError::VarianceTooLarge { index: 1, .. }),
            "{err:?}"
        );
        let msg = err.to_string();
        assert!(msg.starts_with("covs: covariance of detection 1"), "{msg}");
        assert!(
            msg.contains("above the limit of 1e20 m^2 (MAX_DETECTION_VARIANCE)"),
            "{msg}"
        );
        assert_eq!(t, before, "a refused step changed the tracker");
    }
    // at the limit: accepted, and such an object is still gated and updated
    let widest = Detection::isotropic([5.0, 0.0, 1.0], MAX_DETECTION_VARIANCE);
    assert_eq!(t.step(&[det(0.0), widest]).unwrap(), vec![1, 2]);
    for _ in 0..1000 {
        t.step(&[]).unwrap();
    }
    let p = t.objects()[1].cov();
    assert_usable_covariance(p, "after 1000 steps");
    assert!(
        p[0][0] <= MAX_DETECTION_VARIANCE + 1000.0 * MAX_PROCESS_NOISE,
        "{p:?}"
    );
    // a detection 1e10 m away is inside its gate (1e20 / 1e20 = 1), and the update lands on
    // it: the posterior is R up to the rounding of 1 - K (~1.2e-32 P = 1.2e-12)
    let ids = t
        .step(&[Detection::isotropic([5.0, 1e10, 1.0], R)])
        .unwrap();
    assert_eq!(ids, vec![2]);
    let o = &t.objects()[1];
    assert_usable_covariance(o.cov(), "posterior");
    assert!((o.cov()[1][1] - R).abs() < 1e-9, "{:?}", o.cov());
    assert!((o.mean()[1] - 1e10).abs() <= 1e-4, "{:?}", o.mean());
    // beyond its gate: 1e11 m away gives (1e22 / 1e20) = 100 > 7.81, a new object
    let mut far = before.clone();
    far.step(&[Detection::isotropic(
        [5.0, 0.0, 1.0],
        MAX_DETECTION_VARIANCE,
    )])
    .unwrap();
    assert_eq!(
        far.step(&[Detection::isotropic([5.0, 1e11, 1.0], R)])
            .unwrap(),
        vec![3]
    );
}

/// The trap of one limit for detections and predictions (docs/reliability.md): with the
/// recording-time clock an object made from the widest detection accepted must still be
/// predicted, gated and updated far from its creation. With one limit (a detection at 1e24)
/// every step more than ~100 time units away was refused for the object's whole life; with
/// the detection limit 1e20 it has (1e24 - 1e20) / q = 9.999e17 units to either side.
#[test]
fn the_widest_detection_leaves_its_object_room_to_be_predicted() {
    let q = MAX_PROCESS_NOISE;
    let mut t = tracker(TrackerConfig {
        process_noise: q,
        ..recording_time()
    });
    let widest = Detection::isotropic([0.0, 0.0, 1.0], MAX_DETECTION_VARIANCE);
    t.step_at(&[widest], Some(0.0)).unwrap();
    let near = [Detection::isotropic([1e3, 0.0, 1.0], R)];
    for gap in [1.0, 100.0, 1e3, 1e6, 1e12, 1e17, 9.998e17] {
        for time in [gap, -gap] {
            let mut probe = t.clone();
            let ids = probe.step_at(&[], Some(time));
            assert!(ids.unwrap().is_empty(), "{time}");
            // and a detection 1 km away is matched to it and updates it to about R
            assert_eq!(probe.step_at(&near, Some(time)).unwrap(), vec![1], "{time}");
            let o = &probe.objects()[0];
            assert_usable_covariance(o.cov(), "updated far from its creation");
            assert!((o.cov()[0][0] - R).abs() < 1e-6, "{time}: {:?}", o.cov());
            assert_eq!(o.last_update_time(), Some(time));
        }
    }
    // refused just past the room the two limits leave
    let room = (MAX_VARIANCE - MAX_DETECTION_VARIANCE) / q;
    assert!((room - 9.999e17).abs() < 1e3, "{room}");
    for time in [room * (1.0 + 1e-9), -room * (1.0 + 1e-9)] {
        assert_time_rejected(&mut t, &near, Some(time), "object 1 ");
    }
}

/// 10^5 steps without a detection at the largest process noise, then detections inside and
/// outside the (by then 884 km wide) gate, in both covariance modes.
#[test]
fn a_long_unseen_run_at_the_process_noise_bound_stays_finite_and_gated() {
    const STEPS: u64 = 100_000;
    for mode in [CovarianceMode::Track, CovarianceMode::Innovation] {
        let mut t = tracker(TrackerConfig {
            process_noise: MAX_PROCESS_NOISE,
            covariance: mode,
            ..Default::default()
        });
        t.step(&[det(0.0)]).unwrap();
        for _ in 0..STEPS {
            assert!(t.step(&[]).unwrap().is_empty());
        }
        let o = &t.objects()[0];
        assert_eq!(o.time_since_update(), STEPS);
        let p = o.cov();
        assert_usable_covariance(p, "predicted");
        // exactly q per step: R + n q (n additions of 1e6 to a value below 2^53 are exact
        // up to the 0.01)
        let expected = R + STEPS as f64 * MAX_PROCESS_NOISE;
        assert!(
            (p[0][0] - expected).abs() <= 1e-3,
            "{} vs {expected}",
            p[0][0]
        );
        assert_eq!(p[0][1], 0.0);

        // gate radius sqrt(7.8147 x 1e11) = 884 km (with innovation, + R: the same here)
        let inside = Detection::isotropic([0.0, 880e3, 1.0], R);
        let outside = Detection::isotropic([0.0, -890e3, 1.0], R);
        let ids = t.step(&[outside, inside]).unwrap();
        assert_eq!(ids, vec![2, 1], "{mode:?}");
        let stats = t.last_stats();
        assert_eq!(
            (stats.pairs, stats.position_allowed, stats.matched),
            (2, 1, 1)
        );
        let o = &t.objects()[0];
        assert_eq!((o.hits(), o.time_since_update()), (2, 0));
        assert_usable_covariance(o.cov(), "posterior");
        // K = P / (P + R) ~ 1 - 1e-13: the posterior is the detection's
        assert!(
            (o.cov()[0][0] - R).abs() < 1e-9 * R.max(1.0),
            "{:?}",
            o.cov()
        );
        assert!((o.mean()[1] - 880e3).abs() < 1e-6, "{:?}", o.mean());
        assert!(o.mean().iter().all(|v| v.is_finite()));
        // and the next step is an ordinary one: P = R + q, a detection 1 km away matches
        let ids = t
            .step(&[Detection::isotropic([0.0, 881e3, 1.0], R)])
            .unwrap();
        assert_eq!(ids, vec![1]);
        assert_usable_covariance(t.objects()[0].cov(), "second posterior");
    }
}

/// A prediction landing exactly on MAX_VARIANCE is accepted ("above the limit" is refused).
#[test]
fn recording_time_accepts_a_variance_exactly_at_the_limit() {
    let cfg = TrackerConfig {
        process_noise: 1.0,
        ..recording_time()
    };
    let mut t = tracker(cfg);
    t.step_at(&[Detection::isotropic([0.0; 3], 1.0)], Some(0.0))
        .unwrap();
    // P = 1 + 1 x MAX_VARIANCE, which rounds to MAX_VARIANCE (1 is far below its ulp)
    assert_eq!(1.0 + MAX_VARIANCE, MAX_VARIANCE);
    let mut probe = t.clone();
    probe.step_at(&[], Some(MAX_VARIANCE)).unwrap();
    assert_eq!(probe.objects()[0].cov()[0][0], MAX_VARIANCE);
    assert_time_rejected(&mut t, &[], Some(MAX_VARIANCE.next_up()), "MAX_VARIANCE");
}

/// The recording-time clock refuses a time whose prediction would take some object's variance
/// above MAX_VARIANCE, naming that object, and accepts one just below (where gating and the
/// update still work).
#[test]
fn recording_time_refusal_at_max_variance() {
    let cfg = TrackerConfig {
        process_noise: MAX_PROCESS_NOISE,
        ..recording_time()
    };
    let mut t = tracker(cfg);
    // object 1 with R = 0.01, object 2 with the widest detection, 1e20: object 2 reaches
    // the limit first, at |t| = (1e24 - 1e20) / 1e6 = 9.999e17; object 1 at 1e18
    let first = (MAX_VARIANCE - MAX_DETECTION_VARIANCE) / MAX_PROCESS_NOISE;
    let wide = Detection::isotropic([0.0, 0.0, 100.0], MAX_DETECTION_VARIANCE);
    assert_eq!(t.step_at(&[det(0.0), wide], Some(0.0)).unwrap(), vec![1, 2]);
    let good = [det(0.0)];
    for sign in [1.0, -1.0] {
        for edge in [first, 1e18] {
            let over = sign * edge * (1.0 + 1e-12);
            let who = if edge == first {
                "object 2 "
            } else {
                "object 1 "
            };
            assert_time_rejected(&mut t, &good, Some(over), who);
            assert_time_rejected(&mut t, &good, Some(over), "MAX_VARIANCE");
        }
    }
    let at = first * (1.0 - 1e-12);
    let mut probe = t.clone();
    probe.step_at(&[], Some(at)).unwrap();
    let p2 = probe.objects()[1].cov();
    assert_usable_covariance(p2, "object 2 at the limit");
    assert!(
        p2[0][0] <= MAX_VARIANCE && p2[0][0] > 0.99 * MAX_VARIANCE,
        "{p2:?}"
    );
    // a detection at object 1's centre: both gates pass (P ~ 1e24), object 1 is nearer
    let ids = t.step_at(&good, Some(at)).unwrap();
    assert_eq!(ids, vec![1]);
    for o in t.objects() {
        assert_usable_covariance(o.cov(), "after the step at the limit");
        assert!(o.mean().iter().all(|v| v.is_finite()));
    }
    assert!((t.objects()[0].cov()[0][0] - R).abs() < 1e-7);
    assert_eq!(t.objects()[0].last_update_time(), Some(at));
}
