//! Criterion benchmarks of `Tracker::step` on warmed-up world models.
//!
//! `cargo bench -p minksort --bench step`
//!
//! Scenes: static objects uniformly in a 1 x 1 x 0.5 m box, detections of a random subset
//! each frame with 2 cm noise and a noisy copy of the object's 128-d feature.
//!
//! The visibility cases (`*_frustum`, `*_occlusion`, `*_occlusion_depth`) give the step a
//! 640 x 480 camera 0.8 m in front of the box that sees most of it (with depth: a depth image
//! of a wall behind the box, read at every object's pixel). They measure what the visibility
//! test costs on the same world model as the case without it: `step/*` warms up without a
//! camera (so the world model is the paper's), takes one empty step with the camera (which
//! builds the tracker's occluder BVH) and times one further step with it; `run/*` uses a
//! fresh tracker per run. All use `existence_miss = 0` (every test, ray cast and evidence
//! update is still done, but no object is deactivated). With the default evidence this scene
//! would deactivate real objects, since its detections are a random 30 % of the objects, all
//! in view, whatever the camera sees.

use std::borrow::Cow;

use criterion::{criterion_group, criterion_main, BatchSize, Criterion};
use minksort::{
    Camera, Detection, Intrinsics, Tracker, TrackerConfig, VisibilityConfig, VisibilityMode,
};
use rand::{RngExt, SeedableRng};
use rand_chacha::ChaCha8Rng;

struct Scene {
    centres: Vec<[f64; 3]>,
    features: Vec<Vec<f32>>,
    rng: ChaCha8Rng,
}

fn normal(rng: &mut ChaCha8Rng) -> f64 {
    // Box-Muller
    let (u, v): (f64, f64) = (rng.random::<f64>().max(1e-300), rng.random());
    (-2.0 * u.ln()).sqrt() * (std::f64::consts::TAU * v).cos()
}

impl Scene {
    fn new(objects: usize, dim: usize, seed: u64) -> Self {
        let mut rng = ChaCha8Rng::seed_from_u64(seed);
        let centres = (0..objects)
            .map(|_| [rng.random(), rng.random(), 0.5 * rng.random::<f64>()])
            .collect();
        let features = (0..objects)
            .map(|_| (0..dim).map(|_| normal(&mut rng) as f32).collect())
            .collect();
        Self {
            centres,
            features,
            rng,
        }
    }

    /// One frame: `n` distinct objects, noisy centres and features (owned).
    fn frame(&mut self, n: usize) -> (Vec<[f64; 3]>, Vec<Vec<f32>>) {
        let k = self.centres.len();
        let mut order: Vec<usize> = (0..k).collect();
        for i in 0..n.min(k) {
            let j = i + (self.rng.random::<u64>() as usize) % (k - i);
            order.swap(i, j);
        }
        let sigma = 0.02;
        let mut means = Vec::new();
        let mut feats = Vec::new();
        for &o in &order[..n.min(k)] {
            let c = self.centres[o];
            means.push([
                c[0] + sigma * normal(&mut self.rng),
                c[1] + sigma * normal(&mut self.rng),
                c[2] + sigma * normal(&mut self.rng),
            ]);
            let dim = self.features[o].len() as f64;
            let noise = 0.3 / dim.sqrt();
            feats.push(
                self.features[o]
                    .iter()
                    .map(|&v| v + (noise * normal(&mut self.rng)) as f32)
                    .collect(),
            );
        }
        (means, feats)
    }
}

fn detections<'a>(
    means: &[[f64; 3]],
    feats: &'a [Vec<f32>],
    with_features: bool,
) -> Vec<Detection<'a>> {
    means
        .iter()
        .zip(feats)
        .map(|(m, f)| {
            let d = Detection::isotropic(*m, 0.02 * 0.02);
            if with_features {
                d.with_feature(f)
            } else {
                d
            }
        })
        .collect()
}

/// The benchmark camera: 640 x 480, fx = fy = 500, at (0.5, -0.8, 0.25) looking along +y
/// at the box (camera x = world x, camera y = world -z); optionally a depth image of a wall
/// 2 m away (behind the whole box: it hides nothing, every pixel is read as in real data).
fn bench_camera(depth: bool) -> Camera<'static> {
    let k = Intrinsics {
        fx: 500.0,
        fy: 500.0,
        cx: 319.5,
        cy: 239.5,
        width: 640,
        height: 480,
    };
    let pose = [
        [1.0, 0.0, 0.0, 0.5],
        [0.0, 0.0, 1.0, -0.8],
        [0.0, -1.0, 0.0, 0.25],
        [0.0, 0.0, 0.0, 1.0],
    ];
    let depth = depth.then(|| Cow::Owned(vec![2.8f32; 640 * 480]));
    Camera::new(k, pose, depth).unwrap()
}

/// `config` with visibility `mode` and `existence_miss = 0` (no object is ever deactivated,
/// so the world model stays the one without visibility; every test is still done).
fn with_visibility(config: TrackerConfig, mode: VisibilityMode) -> TrackerConfig {
    let mut visibility = VisibilityConfig::with_mode(mode);
    visibility.existence_miss = 0.0;
    TrackerConfig {
        visibility,
        ..config
    }
}

/// A warmed-up tracker and one further frame to time (with the camera, if any).
struct Case {
    tracker: Tracker,
    frame: (Vec<[f64; 3]>, Vec<Vec<f32>>),
    with_features: bool,
    camera: Option<Camera<'static>>,
}

fn setup(
    config: TrackerConfig,
    objects: usize,
    warm: (usize, usize),
    dets: usize,
    with_features: bool,
) -> Case {
    setup_seen(config, None, objects, warm, dets, with_features)
}

fn setup_seen(
    config: TrackerConfig,
    camera: Option<Camera<'static>>,
    objects: usize,
    warm: (usize, usize),
    dets: usize,
    with_features: bool,
) -> Case {
    let mut scene = Scene::new(objects, 128, 1);
    let mut tracker = Tracker::new(config).unwrap();
    // warm-up without the camera: the world model of the case without visibility
    for _ in 0..warm.0 {
        let (m, f) = scene.frame(warm.1);
        tracker.step(&detections(&m, &f, with_features)).unwrap();
    }
    // then one empty step with it, so that the tracker's occluder BVH is built (steady state:
    // the timed step only updates it); costs the world model one more prediction
    if camera.is_some() {
        tracker
            .step_with_camera(&[], None, camera.as_ref())
            .unwrap();
    }
    Case {
        tracker,
        frame: scene.frame(dets),
        with_features,
        camera,
    }
}

/// Times `step` on clones of the warmed tracker; the clone and its drop are not timed.
/// (Galleries with a budget are allocated whole, so a clone's first push does not
/// reallocate.) The warm-up runs inside the closure: a filtered-out benchmark costs nothing.
fn bench_case(
    group: &mut criterion::BenchmarkGroup<'_, criterion::measurement::WallTime>,
    name: &str,
    make: impl Fn() -> Case,
) {
    let mut state: Option<Case> = None;
    group.bench_function(name, |b| {
        let case = state.get_or_insert_with(&make);
        let dets = detections(&case.frame.0, &case.frame.1, case.with_features);
        b.iter_batched(
            || case.tracker.clone(),
            |mut t| {
                let ids = t
                    .step_with_camera(&dets, None, case.camera.as_ref())
                    .unwrap();
                (t, ids)
            },
            BatchSize::LargeInput,
        )
    });
}

fn bench_step(c: &mut Criterion) {
    let mut group = c.benchmark_group("step");
    group.sample_size(30);
    group.measurement_time(std::time::Duration::from_secs(3));
    let minksort_cfg = |budget| TrackerConfig {
        appearance_weight: 0.5,
        feature_gate: Some(0.5),
        gallery_budget: Some(budget),
        ..Default::default()
    };
    bench_case(&mut group, "50obj_20det_3dsort", || {
        setup(TrackerConfig::default(), 50, (100, 20), 20, false)
    });
    bench_case(&mut group, "50obj_20det_128d_gallery50", || {
        setup(minksort_cfg(50), 50, (200, 20), 20, true)
    });
    bench_case(&mut group, "100obj_30det_3dsort", || {
        setup(TrackerConfig::default(), 100, (100, 30), 30, false)
    });
    bench_case(&mut group, "100obj_30det_128d_gallery50", || {
        setup(minksort_cfg(50), 100, (200, 30), 30, true)
    });
    for (name, mode, depth) in [
        ("frustum", VisibilityMode::Frustum, false),
        ("occlusion", VisibilityMode::Occlusion, false),
        ("occlusion_depth", VisibilityMode::Occlusion, true),
    ] {
        bench_case(&mut group, &format!("100obj_30det_3dsort_{name}"), || {
            let cfg = with_visibility(TrackerConfig::default(), mode);
            setup_seen(cfg, Some(bench_camera(depth)), 100, (100, 30), 30, false)
        });
        bench_case(
            &mut group,
            &format!("100obj_30det_128d_gallery50_{name}"),
            || {
                let cfg = with_visibility(minksort_cfg(50), mode);
                setup_seen(cfg, Some(bench_camera(depth)), 100, (200, 30), 30, true)
            },
        );
    }
    // warm-up sees every object in every frame: galleries full at 100
    group.sample_size(10);
    bench_case(&mut group, "500obj_60det_128d_gallery100", || {
        setup(minksort_cfg(100), 500, (100, 500), 60, true)
    });
    group.finish();
}

/// The scenario of benches/bench_tracker.py in Rust alone: a fresh tracker, 100 frames of 30
/// detections of 100 objects with 128-d features, gallery budget 50, lambda 0.5.
fn bench_run(c: &mut Criterion) {
    let mut group = c.benchmark_group("run");
    group.sample_size(20);
    group.measurement_time(std::time::Duration::from_secs(4));
    let mut scene = Scene::new(100, 128, 3);
    let frames: Vec<_> = (0..100).map(|_| scene.frame(30)).collect();
    let dets: Vec<Vec<Detection<'_>>> =
        frames.iter().map(|(m, f)| detections(m, f, true)).collect();
    let config = TrackerConfig {
        appearance_weight: 0.5,
        feature_gate: Some(0.5),
        gallery_budget: Some(50),
        ..Default::default()
    };
    group.bench_function("100obj_30det_128d_gallery50_100frames", |b| {
        b.iter(|| {
            let mut t = Tracker::new(config.clone()).unwrap();
            for d in &dets {
                t.step(d).unwrap();
            }
            t
        })
    });
    for (name, mode, depth) in [
        ("frustum", VisibilityMode::Frustum, false),
        ("occlusion", VisibilityMode::Occlusion, false),
        ("occlusion_depth", VisibilityMode::Occlusion, true),
    ] {
        let camera = bench_camera(depth);
        let config = with_visibility(config.clone(), mode);
        group.bench_function(
            format!("100obj_30det_128d_gallery50_100frames_{name}"),
            |b| {
                b.iter(|| {
                    let mut t = Tracker::new(config.clone()).unwrap();
                    for d in &dets {
                        t.step_with_camera(d, None, Some(&camera)).unwrap();
                    }
                    t
                })
            },
        );
    }
    group.finish();
}

/// The expected-visibility test alone, as `Tracker::expected_visible` (which builds its BVH
/// afresh, where a step updates the one it keeps), on the warmed-up 3D-SORT world model of
/// `step/100obj_30det_3dsort_*`.
fn bench_visibility(c: &mut Criterion) {
    let mut group = c.benchmark_group("visibility");
    group.sample_size(30);
    group.measurement_time(std::time::Duration::from_secs(3));
    for (name, mode, depth) in [
        ("frustum", VisibilityMode::Frustum, false),
        ("occlusion", VisibilityMode::Occlusion, false),
        ("occlusion_depth", VisibilityMode::Occlusion, true),
    ] {
        let mut state: Option<Case> = None;
        group.bench_function(format!("100obj_3dsort_{name}"), |b| {
            let case = state.get_or_insert_with(|| {
                let cfg = with_visibility(TrackerConfig::default(), mode);
                setup_seen(cfg, Some(bench_camera(depth)), 100, (100, 30), 30, false)
            });
            let camera = case.camera.as_ref().unwrap();
            b.iter(|| case.tracker.expected_visible(camera).unwrap())
        });
    }
    group.finish();
}

criterion_group!(benches, bench_step, bench_run, bench_visibility);
criterion_main!(benches);
