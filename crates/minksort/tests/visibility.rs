//! The visibility-aware world model: analytic expected-visibility cases, existence evidence
//! step by step, visibility off unchanged, bad cameras, and a spurious object that stops
//! stealing detections once its evidence removes it.

use std::borrow::Cow;

use minksort::config::{
    DEFAULT_DEPTH_MARGIN, EXISTENCE_DETECTION_PROBABILITY, EXISTENCE_FALSE_MATCH_PROBABILITY,
    EXISTENCE_HIT, EXISTENCE_INITIAL, EXISTENCE_MAX, EXISTENCE_MISS, EXISTENCE_THRESHOLD,
};
use minksort::{
    Camera, Detection, Intrinsics, Tracker, TrackerConfig, TrackerError, VisibilityConfig,
    VisibilityMode,
};
use rand::{RngExt, SeedableRng};
use rand_chacha::ChaCha8Rng;

/// 160 x 120, fx = fy = 100: x in [-0.8 z, 0.8 z] and y in [-0.6 z, 0.6 z] are in the image.
const K: Intrinsics = Intrinsics {
    fx: 100.0,
    fy: 100.0,
    cx: 79.5,
    cy: 59.5,
    width: 160,
    height: 120,
};

/// Camera at the world origin, its frame the world frame (looking along +z).
const IDENTITY: [[f64; 4]; 4] = [
    [1.0, 0.0, 0.0, 0.0],
    [0.0, 1.0, 0.0, 0.0],
    [0.0, 0.0, 1.0, 0.0],
    [0.0, 0.0, 0.0, 1.0],
];

fn camera() -> Camera<'static> {
    Camera::new(K, IDENTITY, None).unwrap()
}

fn camera_with_depth(depth: Vec<f32>) -> Camera<'static> {
    Camera::new(K, IDENTITY, Some(Cow::Owned(depth))).unwrap()
}

fn config(mode: VisibilityMode) -> TrackerConfig {
    TrackerConfig {
        visibility: VisibilityConfig::with_mode(mode),
        ..Default::default()
    }
}

fn det(p: [f64; 3]) -> Detection<'static> {
    Detection::isotropic(p, 1e-4)
}

/// A tracker whose world model holds objects exactly at `points` (radius 3 cm, the default).
fn world(mode: VisibilityMode, points: &[[f64; 3]]) -> Tracker {
    let mut t = Tracker::new(config(mode)).unwrap();
    let dets: Vec<_> = points.iter().map(|p| det(*p)).collect();
    t.step(&dets).unwrap();
    t
}

#[test]
fn existence_constants_are_the_stated_log_odds() {
    let (pd, pf) = (
        EXISTENCE_DETECTION_PROBABILITY,
        EXISTENCE_FALSE_MATCH_PROBABILITY,
    );
    assert!((EXISTENCE_HIT - (pd / pf).ln()).abs() < 1e-15);
    assert!((EXISTENCE_MISS - ((1.0 - pd) / (1.0 - pf)).ln()).abs() < 1e-15);
    assert!((EXISTENCE_THRESHOLD - (0.1f64 / 0.9).ln()).abs() < 1e-15);
    assert!((EXISTENCE_MAX - (0.99f64 / 0.01).ln()).abs() < 1e-14);
    assert_eq!(EXISTENCE_INITIAL, EXISTENCE_HIT);
}

#[test]
fn object_behind_another_along_the_ray_is_hidden() {
    let points = [[0.0, 0.0, 1.0], [0.0, 0.0, 2.0], [0.1, 0.0, 2.0]];
    let t = world(VisibilityMode::Occlusion, &points);
    // the second is right behind the first; the third is 0.1 m to the side (the ray to it passes
    // the first sphere at 0.05 m from its centre, outside its 0.03 m radius)
    assert_eq!(
        t.expected_visible(&camera()).unwrap(),
        vec![true, false, true]
    );
    // the frustum mode does not ask about occlusion
    let t = world(VisibilityMode::Frustum, &points);
    assert_eq!(t.expected_visible(&camera()).unwrap(), vec![true; 3]);
}

#[test]
fn occluder_radius_comes_from_the_detections() {
    // The occluder at x = 0.035, z = 1 passes the ray to (0, 0, 2) at about 0.035 m: hidden
    // behind a 4 cm sphere, not behind the default 3 cm one.
    let points = [[0.035, 0.0, 1.0], [0.0, 0.0, 2.0]];
    let t = world(VisibilityMode::Occlusion, &points);
    assert_eq!(t.expected_visible(&camera()).unwrap(), vec![true, true]);
    let mut t = Tracker::new(config(VisibilityMode::Occlusion)).unwrap();
    t.step(&[det(points[0]).with_radius(0.04), det(points[1])])
        .unwrap();
    assert_eq!(t.objects()[0].radius(), Some(0.04));
    assert_eq!(t.objects()[1].radius(), None);
    assert_eq!(t.expected_visible(&camera()).unwrap(), vec![true, false]);
}

#[test]
fn a_near_twin_does_not_hide_its_twin() {
    // two objects of one tomato 1 cm apart along the ray: within the occlusion margin
    let t = world(
        VisibilityMode::Occlusion,
        &[[0.0, 0.0, 1.0], [0.0, 0.0, 1.01]],
    );
    assert_eq!(t.expected_visible(&camera()).unwrap(), vec![true, true]);
}

#[test]
fn outside_the_frustum_or_the_range_is_not_expected() {
    let points = [
        [0.0, 0.0, 1.0],   // centre of the image
        [5.0, 0.0, 1.0],   // far right of the image
        [0.0, 0.0, -1.0],  // behind the camera
        [0.1, 0.0, 0.2],   // nearer than the 0.25 m minimum range
        [0.0, 0.0, 3.5],   // beyond the 3 m maximum range
        [0.0, -0.58, 1.0], // inside the image (v = 1.5) but within the 6 px top margin
        [0.0, -0.5, 1.0],  // v = 9.5, inside the margin
        [0.77, 0.0, 1.0],  // u = 156.5, within the 8 px right margin
    ];
    for mode in [VisibilityMode::Frustum, VisibilityMode::Occlusion] {
        let t = world(mode, &points);
        assert_eq!(
            t.expected_visible(&camera()).unwrap(),
            vec![true, false, false, false, false, false, true, false],
            "{mode:?}"
        );
    }
}

/// Each edge of the image minus its margin (8 px left and right, 6 px top and bottom; pixel
/// centres at integers, so u in [7.5, 151.5], v in [5.5, 113.5]), half a pixel inside (expected
/// visible) and half a pixel outside (not).
#[test]
fn every_image_edge_is_where_the_margin_says() {
    let at = |u: f64, v: f64| [(u - 79.5) / 100.0, (v - 59.5) / 100.0, 1.0];
    let points = [
        at(8.0, 60.0),
        at(7.0, 60.0),
        at(151.0, 60.0),
        at(152.0, 60.0),
        at(80.0, 6.0),
        at(80.0, 5.0),
        at(80.0, 113.0),
        at(80.0, 114.0),
    ];
    for mode in [VisibilityMode::Frustum, VisibilityMode::Occlusion] {
        let t = world(mode, &points);
        assert_eq!(
            t.expected_visible(&camera()).unwrap(),
            vec![true, false, true, false, true, false, true, false],
            "{mode:?}"
        );
    }
}

/// Without an image margin, a centre on the image's last half pixel rounds to the pixel past
/// the edge: the depth is read from the edge pixel (not from the next row's first, nor from
/// past the image's end), for the right and the bottom edge.
#[test]
fn depth_at_the_image_edge_is_read_from_the_edge_pixel() {
    let mut cfg = config(VisibilityMode::Occlusion);
    cfg.visibility.image_margin = 0.0;
    // (object, a pixel in front of it that must not be read, the edge pixel that is read)
    let cases = [
        // u = 100 * 0.8 + 79.5 = 159.5 (the right edge), v = 59.5: pixel (row 60, column 159);
        // row 61, column 0 would be read without the column clamp
        ([0.8, 0.0, 1.0], Some(61 * 160), 60 * 160 + 159),
        // v = 100 * 0.6 + 59.5 = 119.5 rounds to row 120, past the last (119); u = 79.5
        // rounds up to column 80
        ([0.0, 0.6, 1.0], None, 119 * 160 + 80),
    ];
    for (point, decoy, edge) in cases {
        let mut t = Tracker::new(cfg.clone()).unwrap();
        t.step(&[det(point)]).unwrap();
        let mut depth = vec![1.5f32; 160 * 120];
        if let Some(k) = decoy {
            depth[k] = 0.5;
        }
        assert_eq!(
            t.expected_visible(&camera_with_depth(depth.clone()))
                .unwrap(),
            vec![true],
            "{point:?}"
        );
        depth[edge] = 0.5; // the edge pixel itself: hidden
        assert_eq!(
            t.expected_visible(&camera_with_depth(depth)).unwrap(),
            vec![false],
            "{point:?}"
        );
    }
}

/// The frustum test projects through the depth: `v = fy y / z + cy` (z = 1 would hide a
/// product in place of the quotient).
#[test]
fn the_frustum_test_divides_by_depth() {
    let points = [
        [0.0, 0.5, 2.0],  // v = 100 x 0.25 + 59.5 = 84.5: in view
        [0.0, 0.5, 0.5],  // v = 159.5: below the image
        [0.5, 0.0, 2.0],  // u = 104.5: in view
        [0.5, 0.0, 0.25], // u = 279.5: right of the image
    ];
    let t = world(VisibilityMode::Frustum, &points);
    assert_eq!(
        t.expected_visible(&camera()).unwrap(),
        vec![true, false, true, false]
    );
}

/// "Behind the measured surface" means more than `depth_margin` behind it: a front exactly
/// `depth_margin` behind the depth reading is still visible (all values here are exact).
#[test]
fn a_front_exactly_at_the_depth_margin_is_visible() {
    let mut cfg = config(VisibilityMode::Occlusion);
    cfg.visibility.depth_margin = 0.46875;
    let mut t = Tracker::new(cfg).unwrap();
    t.step(&[det([0.0, 0.0, 1.0]).with_radius(0.03125)])
        .unwrap();
    // front = 1 - 0.03125 = 0.96875, depth 0.5: exactly 0.46875 behind it
    let depth = |d: f32| camera_with_depth(vec![d; 160 * 120]);
    assert_eq!(t.expected_visible(&depth(0.5)).unwrap(), vec![true]);
    assert_eq!(
        t.expected_visible(&depth(0.5f32.next_down())).unwrap(),
        vec![false]
    );
}

/// A tracker's `Debug` says how many occluders its kept tree holds (a cache, not state).
#[test]
fn debug_output_counts_the_occluder_leaves() {
    let mut t = world(
        VisibilityMode::Occlusion,
        &[[0.0, 0.0, 1.0], [0.0, 0.0, 2.0]],
    );
    assert!(format!("{t:?}").contains("OccluderIndex(0 leaves)"));
    t.step_with_camera(&[], None, Some(&camera())).unwrap();
    assert!(
        format!("{t:?}").contains("OccluderIndex(2 leaves)"),
        "{t:?}"
    );
}

/// A camera reports its centre (the pose's translation) and its depth image.
#[test]
fn a_camera_reports_its_centre_and_depth() {
    let mut pose = IDENTITY;
    pose[0][3] = 0.25;
    pose[2][3] = -1.5;
    let depth = vec![2.0f32; 160 * 120];
    let cam = Camera::new(K, pose, Some(Cow::Owned(depth.clone()))).unwrap();
    assert_eq!(cam.centre(), [0.25, 0.0, -1.5]);
    assert_eq!(cam.depth(), Some(&depth[..]));
    assert_eq!(camera().depth(), None);
    // the pinhole: u = fx x / z + cx, v = fy y / z + cy; nothing behind the camera
    assert_eq!(camera().project([0.1, -0.2, 2.0]), Some((84.5, 49.5)));
    assert_eq!(camera().project([0.1, -0.2, 0.0]), None);
}

/// The sensor range must have min < max: an empty range is refused, the next float is not.
#[test]
fn an_empty_sensor_range_is_refused() {
    let with = |sensor_range| VisibilityConfig {
        sensor_range,
        ..VisibilityConfig::with_mode(VisibilityMode::Frustum)
    };
    assert!(with((0.5, 0.5)).validate().is_err());
    assert!(with((0.5, f64::next_up(0.5))).validate().is_ok());
}

/// An occluder dropped by `max_age` hides nothing afterwards: the step's occluder index (kept
/// from step to step) loses its leaf when the last object of the world model goes.
#[test]
fn a_dropped_occluder_no_longer_hides() {
    let cam = camera();
    let mut t = Tracker::new(TrackerConfig {
        max_age: Some(1),
        ..config(VisibilityMode::Occlusion)
    })
    .unwrap();
    let (b, a) = ([0.0, 0.0, 1.0], [0.0, 0.0, 0.5]);
    t.step_with_camera(&[det(b)], None, Some(&cam)).unwrap();
    t.step_with_camera(&[det(b), det(a)], None, Some(&cam))
        .unwrap();
    assert_eq!(t.objects().len(), 2);
    // b matched while a hides it: no evidence
    let before = t.objects()[0].existence();
    t.step_with_camera(&[det(b)], None, Some(&cam)).unwrap();
    assert_eq!(t.objects()[0].existence(), before);
    // until a, the last object, is dropped ...
    let mut steps = 0;
    while t.objects().len() > 1 {
        t.step_with_camera(&[det(b)], None, Some(&cam)).unwrap();
        steps += 1;
        assert!(steps < 5, "a is never dropped");
    }
    // ... then b's matches count again
    let e = t.objects()[0].existence();
    assert!(e + EXISTENCE_HIT < EXISTENCE_MAX);
    t.step_with_camera(&[det(b)], None, Some(&cam)).unwrap();
    assert_eq!(t.objects()[0].existence(), e + EXISTENCE_HIT);
}

#[test]
fn behind_the_measured_depth_is_hidden_and_in_front_is_expected() {
    let points = [[0.0, 0.0, 1.0], [0.2, 0.0, 2.0], [-0.2, 0.0, 2.0]];
    // a wall at 1.5 m everywhere, except no return (0) around the third object's pixel
    let mut depth = vec![1.5f32; 160 * 120];
    let (u, v) = (100.0f64 * -0.2 / 2.0 + 79.5, 59.5f64);
    depth[v.round() as usize * 160 + u.round() as usize] = 0.0;
    let t = world(VisibilityMode::Occlusion, &points);
    assert_eq!(
        t.expected_visible(&camera_with_depth(depth.clone()))
            .unwrap(),
        vec![true, false, true]
    );
    // without a depth image nothing is hidden; the frustum mode ignores the depth
    assert_eq!(t.expected_visible(&camera()).unwrap(), vec![true; 3]);
    let t = world(VisibilityMode::Frustum, &points);
    assert_eq!(
        t.expected_visible(&camera_with_depth(depth)).unwrap(),
        vec![true; 3]
    );
}

#[test]
fn depth_margin_is_measured_from_the_objects_front() {
    // object at z = 1 with the default 3 cm radius: its front is at 0.97
    let t = world(VisibilityMode::Occlusion, &[[0.0, 0.0, 1.0]]);
    let front = 0.97;
    let just_inside = (front - DEFAULT_DEPTH_MARGIN + 0.002) as f32;
    let just_outside = (front - DEFAULT_DEPTH_MARGIN - 0.002) as f32;
    let wall = |d: f32| camera_with_depth(vec![d; 160 * 120]);
    assert_eq!(t.expected_visible(&wall(just_inside)).unwrap(), vec![true]);
    assert_eq!(
        t.expected_visible(&wall(just_outside)).unwrap(),
        vec![false]
    );
}

#[test]
fn a_rotated_and_translated_camera() {
    // camera at (0, -1, 0.5) looking along world +y: camera x = world x, camera y = world -z
    let pose = [
        [1.0, 0.0, 0.0, 0.0],
        [0.0, 0.0, 1.0, -1.0],
        [0.0, -1.0, 0.0, 0.5],
        [0.0, 0.0, 0.0, 1.0],
    ];
    let cam = Camera::new(K, pose, None).unwrap();
    assert_eq!(cam.to_camera([0.0, 0.0, 0.5]), [0.0, 0.0, 1.0]);
    let (u, v) = cam.project(cam.to_camera([0.1, 0.0, 0.6])).unwrap();
    assert!(
        (u - 89.5).abs() < 1e-12 && (v - 49.5).abs() < 1e-12,
        "{u} {v}"
    );
    let t = world(
        VisibilityMode::Occlusion,
        &[[0.0, 0.0, 0.5], [0.0, 1.0, 0.5], [0.0, -2.0, 0.5]],
    );
    // the second is behind the first along the camera's axis, the third behind the camera
    assert_eq!(t.expected_visible(&cam).unwrap(), vec![true, false, false]);
}

#[test]
fn evidence_step_by_step() {
    let mut t = world(VisibilityMode::Frustum, &[[0.0, 0.0, 1.0]]);
    let cam = camera();
    let existence = |t: &Tracker| t.objects()[0].existence();
    assert_eq!(existence(&t), EXISTENCE_INITIAL);
    // expected visible and matched: + hit
    t.step_with_camera(&[det([0.0, 0.0, 1.0])], None, Some(&cam))
        .unwrap();
    let mut expect = EXISTENCE_INITIAL + EXISTENCE_HIT;
    assert_eq!(existence(&t), expect);
    assert_eq!(t.last_stats().expected_visible, 1);
    // expected visible and not matched: + miss
    t.step_with_camera(&[], None, Some(&cam)).unwrap();
    expect += EXISTENCE_MISS;
    assert_eq!(existence(&t), expect);
    // not expected visible (camera turned away: looking along -z): unchanged
    let away = [
        [-1.0, 0.0, 0.0, 0.0],
        [0.0, 1.0, 0.0, 0.0],
        [0.0, 0.0, -1.0, 0.0],
        [0.0, 0.0, 0.0, 1.0],
    ];
    let away = Camera::new(K, away, None).unwrap();
    t.step_with_camera(&[], None, Some(&away)).unwrap();
    assert_eq!(existence(&t), expect);
    assert_eq!(t.last_stats().expected_visible, 0);
    // matched but not expected visible: unchanged too
    t.step_with_camera(&[det([0.0, 0.0, 1.0])], None, Some(&away))
        .unwrap();
    assert_eq!(existence(&t), expect);
    assert_eq!(t.objects()[0].hits(), 3);
    // no camera: no evidence
    t.step(&[]).unwrap();
    assert_eq!(existence(&t), expect);
    // misses in view until it falls below the threshold (then inactive)
    let mut misses = 0;
    while t.objects()[0].is_active() {
        assert!(existence(&t) >= EXISTENCE_THRESHOLD);
        t.step_with_camera(&[], None, Some(&cam)).unwrap();
        expect += EXISTENCE_MISS;
        misses += 1;
        assert_eq!(existence(&t), expect);
    }
    assert!(existence(&t) < EXISTENCE_THRESHOLD);
    assert_eq!(misses, 4); // 1.25 + 1.25 - 0.98 = 1.52 -> -2.40 after four more misses
    assert_eq!(t.last_stats().deactivated, 1);
    // inactive: never associated (a detection on it starts a new object) and never updated
    let ids = t
        .step_with_camera(&[det([0.0, 0.0, 1.0])], None, Some(&cam))
        .unwrap();
    assert_eq!(ids, vec![2]);
    assert_eq!(existence(&t), expect);
    assert_eq!(t.objects()[0].hits(), 3);
    assert_eq!(t.last_stats().pairs, 0);
    assert_eq!(t.objects()[1].existence(), EXISTENCE_INITIAL);
    assert!(t.objects()[1].is_active());
}

#[test]
fn an_object_exactly_at_the_threshold_stays_active() {
    // "inactive below the threshold": with dyadic log-odds the sums are exact, so two misses
    // from 1 by 1 land exactly on -1 (still active) and a third below it (inactive)
    let cfg = TrackerConfig {
        visibility: VisibilityConfig {
            mode: VisibilityMode::Frustum,
            existence_initial: 1.0,
            existence_miss: -1.0,
            existence_threshold: -1.0,
            ..Default::default()
        },
        ..Default::default()
    };
    let mut t = Tracker::new(cfg).unwrap();
    t.step(&[det([0.0, 0.0, 1.0])]).unwrap();
    for (expect, active) in [(0.0, true), (-1.0, true), (-2.0, false)] {
        t.step_with_camera(&[], None, Some(&camera())).unwrap();
        let o = &t.objects()[0];
        assert_eq!((o.existence(), o.is_active()), (expect, active));
    }
}

#[test]
fn the_radius_is_the_mean_of_the_detections_radii() {
    let mut t = Tracker::new(config(VisibilityMode::Occlusion)).unwrap();
    for (r, expect) in [
        (Some(0.03), 0.03),
        (None, 0.03),
        (Some(0.05), 0.04),
        (Some(0.01), 0.03),
    ] {
        let d = det([0.0, 0.0, 1.0]);
        let d = if let Some(r) = r { d.with_radius(r) } else { d };
        assert_eq!(t.step(&[d]).unwrap(), vec![1]);
        let got = t.objects()[0].radius().unwrap();
        assert!((got - expect).abs() < 1e-15, "{got} vs {expect}");
    }
}

#[test]
fn evidence_is_capped() {
    let mut t = world(VisibilityMode::Frustum, &[[0.0, 0.0, 1.0]]);
    for _ in 0..10 {
        t.step_with_camera(&[det([0.0, 0.0, 1.0])], None, Some(&camera()))
            .unwrap();
    }
    assert_eq!(t.objects()[0].existence(), EXISTENCE_MAX);
}

#[test]
fn inactive_objects_do_not_hide_others_and_can_be_deleted() {
    // the near object is a false positive: missed in view until inactive; the far one is
    // hidden behind it until then, and expected visible after
    let cfg = |delete_inactive| TrackerConfig {
        visibility: VisibilityConfig {
            mode: VisibilityMode::Occlusion,
            delete_inactive,
            ..Default::default()
        },
        ..Default::default()
    };
    for delete in [false, true] {
        let mut t = Tracker::new(cfg(delete)).unwrap();
        t.step(&[det([0.0, 0.0, 1.0]), det([0.0, 0.0, 2.0])])
            .unwrap();
        let far = det([0.0, 0.0, 2.0]);
        for _ in 0..4 {
            assert_eq!(t.expected_visible(&camera()).unwrap(), vec![true, false]);
            t.step_with_camera(&[far], None, Some(&camera())).unwrap();
        }
        assert_eq!(t.last_stats().deactivated, 1);
        if delete {
            assert_eq!(t.objects().len(), 1);
            assert_eq!(t.objects()[0].id(), 2);
            assert_eq!(t.expected_visible(&camera()).unwrap(), vec![true]);
        } else {
            assert!(!t.objects()[0].is_active());
            assert_eq!(t.expected_visible(&camera()).unwrap(), vec![false, true]);
        }
        // the far object was never expected visible, so kept its initial evidence
        let far_obj = t.objects().iter().find(|o| o.id() == 2).unwrap();
        assert_eq!(far_obj.existence(), EXISTENCE_INITIAL);
    }
}

/// The false positive's object (frame 1, 15 cm beside a real tomato) is never detected again.
/// Its covariance grows by q I per step, until by frame 6 its gate reaches a second tomato that
/// comes into the detections then. Without visibility the new tomato's detection is assigned to
/// the false positive's object (it steals the id); with evidence the false positive has been
/// missed in view in frames 2-5, is inactive, and the new tomato gets a new object.
#[test]
fn spurious_object_stops_stealing_detections_once_evidence_removes_it() {
    let tomato = [0.0, 0.0, 1.0];
    let spurious = [0.15, 0.0, 1.0];
    let newcomer = [0.25, 0.0, 1.0];
    let run = |mode: VisibilityMode| {
        let mut t = Tracker::new(config(mode)).unwrap();
        let cam = (mode != VisibilityMode::Off).then(camera);
        let mut ids = Vec::new();
        ids.push(
            t.step_with_camera(&[det(tomato), det(spurious)], None, cam.as_ref())
                .unwrap(),
        );
        for _ in 2..=5 {
            ids.push(
                t.step_with_camera(&[det(tomato)], None, cam.as_ref())
                    .unwrap(),
            );
        }
        ids.push(
            t.step_with_camera(&[det(tomato), det(newcomer)], None, cam.as_ref())
                .unwrap(),
        );
        (t, ids)
    };
    let (paper, ids) = run(VisibilityMode::Off);
    assert_eq!(
        ids.last().unwrap(),
        &vec![1, 2],
        "the spurious object takes the newcomer"
    );
    assert_eq!(paper.objects().len(), 2);
    for mode in [VisibilityMode::Frustum, VisibilityMode::Occlusion] {
        let (t, ids) = run(mode);
        assert_eq!(ids[..5], [vec![1, 2], vec![1], vec![1], vec![1], vec![1]]);
        assert_eq!(ids.last().unwrap(), &vec![1, 3], "{mode:?}");
        let fp = &t.objects()[1];
        assert_eq!((fp.id(), fp.is_active(), fp.hits()), (2, false, 1));
        assert!(t.objects()[0].is_active() && t.objects()[2].is_active());
    }
}

/// Random scenes of static objects with misses and noise (positions, radii).
fn random_frames(seed: u64, frames: usize) -> Vec<Vec<([f64; 3], f64)>> {
    let mut rng = ChaCha8Rng::seed_from_u64(seed);
    let objects: Vec<[f64; 3]> = (0..40)
        .map(|_| {
            [
                rng.random::<f64>() - 0.5,
                rng.random::<f64>() - 0.5,
                0.8 + rng.random::<f64>(),
            ]
        })
        .collect();
    let mut frames = Vec::with_capacity(frames);
    for _ in 0..frames.capacity() {
        let mut frame = Vec::new();
        for c in &objects {
            if rng.random::<f64>() < 0.6 {
                let mut noise = || 0.01 * (rng.random::<f64>() - 0.5);
                let p = [c[0] + noise(), c[1] + noise(), c[2] + noise()];
                frame.push((p, 0.02 + 0.02 * rng.random::<f64>()));
            }
        }
        frames.push(frame);
    }
    frames
}

#[test]
fn visibility_off_and_no_camera_change_nothing_on_random_scenes() {
    for seed in 0..5 {
        let frames = random_frames(seed, 60);
        let run = |config: TrackerConfig, radii: bool| {
            let mut t = Tracker::new(config).unwrap();
            let ids: Vec<Vec<u64>> = frames
                .iter()
                .map(|f| {
                    let dets: Vec<_> = f
                        .iter()
                        .map(|(p, r)| {
                            let d = Detection::isotropic(*p, 1e-4);
                            if radii {
                                d.with_radius(*r)
                            } else {
                                d
                            }
                        })
                        .collect();
                    t.step(&dets).unwrap()
                })
                .collect();
            let state: Vec<_> = t
                .objects()
                .iter()
                .map(|o| {
                    (
                        o.id(),
                        o.mean(),
                        o.cov(),
                        o.hits(),
                        o.existence(),
                        o.is_active(),
                    )
                })
                .collect();
            (ids, state)
        };
        let paper = run(TrackerConfig::default(), false);
        assert_eq!(
            paper,
            run(TrackerConfig::default(), true),
            "seed {seed}: radii"
        );
        // a visibility mode without cameras gives no evidence: the paper's tracker exactly
        for mode in [VisibilityMode::Frustum, VisibilityMode::Occlusion] {
            assert_eq!(paper, run(config(mode), true), "seed {seed}: {mode:?}");
        }
        // ... and with a camera it does change something on these scenes (the test can fail)
        let mut t = Tracker::new(config(VisibilityMode::Occlusion)).unwrap();
        for f in &frames {
            let dets: Vec<_> = f
                .iter()
                .map(|(p, _)| Detection::isotropic(*p, 1e-4))
                .collect();
            t.step_with_camera(&dets, None, Some(&camera())).unwrap();
        }
        assert!(t
            .objects()
            .iter()
            .any(|o| o.existence() != EXISTENCE_INITIAL));
    }
}

fn assert_camera_error(result: Result<Camera<'_>, TrackerError>, field: &str, needle: &str) {
    match result {
        Err(e) => {
            let msg = e.to_string();
            assert!(msg.contains(field) && msg.contains(needle), "{msg}");
        }
        Ok(_) => panic!("accepted a bad camera ({field})"),
    }
}

#[test]
fn bad_cameras_are_rejected_by_field() {
    let mut k = K;
    k.fx = 0.0;
    assert_camera_error(Camera::new(k, IDENTITY, None), "intrinsics.fx", "> 0");
    let mut k = K;
    k.fy = f64::NAN;
    assert_camera_error(Camera::new(k, IDENTITY, None), "intrinsics.fy", "finite");
    let mut k = K;
    k.cx = f64::INFINITY;
    assert_camera_error(Camera::new(k, IDENTITY, None), "intrinsics.cx", "finite");
    let mut k = K;
    k.width = 0;
    assert_camera_error(Camera::new(k, IDENTITY, None), "intrinsics.width", "1..=");

    let mut nan = IDENTITY;
    nan[1][3] = f64::NAN;
    assert_camera_error(Camera::new(K, nan, None), "T_world_camera", "NaN");
    let mut scaled = IDENTITY;
    scaled[0][0] = 2.0;
    assert_camera_error(Camera::new(K, scaled, None), "T_world_camera", "not rigid");
    let mut sheared = IDENTITY;
    sheared[0][1] = 0.1;
    assert_camera_error(Camera::new(K, sheared, None), "T_world_camera", "not rigid");
    let mut mirrored = IDENTITY;
    mirrored[2][2] = -1.0;
    assert_camera_error(
        Camera::new(K, mirrored, None),
        "T_world_camera",
        "determinant",
    );
    let mut projective = IDENTITY;
    projective[3][0] = 0.5;
    assert_camera_error(
        Camera::new(K, projective, None),
        "T_world_camera",
        "last row",
    );

    let short = Some(Cow::Owned(vec![1.0f32; 160 * 119]));
    assert_camera_error(Camera::new(K, IDENTITY, short), "depth", "120 x 160");
    let mut d = vec![1.0f32; 160 * 120];
    d[160 * 7 + 3] = f32::NAN;
    assert_camera_error(
        Camera::new(K, IDENTITY, Some(Cow::Borrowed(&d))),
        "depth",
        "row 7, column 3",
    );
    d[160 * 7 + 3] = -0.5;
    assert_camera_error(
        Camera::new(K, IDENTITY, Some(Cow::Borrowed(&d))),
        "depth",
        ">= 0",
    );
    // rigid to rounding (a pose written with 7 digits) is accepted
    let c = (0.3f64).cos();
    let s = (0.3f64).sin();
    let rounded = |v: f64| (v * 1e7).round() / 1e7;
    let rot = [
        [rounded(c), rounded(-s), 0.0, 1.0],
        [rounded(s), rounded(c), 0.0, 2.0],
        [0.0, 0.0, 1.0, 3.0],
        [0.0, 0.0, 0.0, 1.0],
    ];
    assert!(Camera::new(K, rot, None).is_ok());
}

#[test]
fn refused_step_arguments_change_nothing() {
    // a camera with visibility off would be ignored: refused
    let mut t = world(VisibilityMode::Off, &[[0.0, 0.0, 1.0]]);
    let before = t.clone();
    let e = t
        .step_with_camera(&[det([0.0, 0.0, 1.0])], None, Some(&camera()))
        .unwrap_err();
    assert!(
        e.to_string().contains("camera") && e.to_string().contains("off"),
        "{e}"
    );
    assert_eq!(t, before);
    assert!(t.expected_visible(&camera()).is_err());
    // bad radii
    let mut t = world(VisibilityMode::Occlusion, &[[0.0, 0.0, 1.0]]);
    t.step_with_camera(&[], None, Some(&camera())).unwrap();
    let before = t.clone();
    for r in [0.0, -0.01, f64::NAN, f64::INFINITY] {
        let dets = [det([0.0, 0.0, 1.0]), det([1.0, 0.0, 1.0]).with_radius(r)];
        let e = t
            .step_with_camera(&dets, None, Some(&camera()))
            .unwrap_err();
        assert!(
            e.to_string().contains("radii") && e.to_string().contains("detection 1"),
            "{e}"
        );
        assert_eq!(t, before);
    }
}

#[test]
fn bad_visibility_config_is_rejected_by_field() {
    let cases: Vec<(VisibilityConfig, &str)> = vec![
        (
            VisibilityConfig {
                sensor_range: (1.0, 0.5),
                ..Default::default()
            },
            "sensor_range",
        ),
        (
            VisibilityConfig {
                sensor_range: (-1.0, 2.0),
                ..Default::default()
            },
            "sensor_range",
        ),
        (
            VisibilityConfig {
                image_margin: 0.5,
                ..Default::default()
            },
            "image_margin",
        ),
        (
            VisibilityConfig {
                depth_margin: f64::NAN,
                ..Default::default()
            },
            "depth_margin",
        ),
        (
            VisibilityConfig {
                occlusion_margin: -0.1,
                ..Default::default()
            },
            "occlusion_margin",
        ),
        (
            VisibilityConfig {
                default_radius: 0.0,
                ..Default::default()
            },
            "default_radius",
        ),
        (
            VisibilityConfig {
                existence_hit: -1.0,
                ..Default::default()
            },
            "existence_hit",
        ),
        (
            VisibilityConfig {
                existence_miss: 1.0,
                ..Default::default()
            },
            "existence_miss",
        ),
        (
            VisibilityConfig {
                existence_threshold: 2.0,
                ..Default::default()
            },
            "existence_threshold",
        ),
        (
            VisibilityConfig {
                existence_max: 1.0,
                ..Default::default()
            },
            "existence_threshold",
        ),
        (
            // the threshold must lie strictly below the initial value
            VisibilityConfig {
                existence_threshold: 0.5,
                existence_initial: 0.5,
                ..Default::default()
            },
            "existence_threshold",
        ),
        (
            // an empty range: max must exceed min
            VisibilityConfig {
                sensor_range: (0.0, 0.0),
                ..Default::default()
            },
            "sensor_range",
        ),
    ];
    for (visibility, field) in cases {
        let e = Tracker::new(TrackerConfig {
            visibility,
            ..Default::default()
        })
        .unwrap_err();
        assert!(e.to_string().starts_with(field), "{e}");
    }
    // every inclusive bound itself is accepted
    let at_bounds = VisibilityConfig {
        sensor_range: (0.0, f64::MIN_POSITIVE),
        image_margin: 0.5f64.next_down(),
        depth_margin: 0.0,
        occlusion_margin: 0.0,
        default_radius: f64::MIN_POSITIVE,
        existence_hit: 0.0,
        existence_miss: 0.0,
        existence_threshold: 0.5f64.next_down(),
        existence_initial: 0.5,
        existence_max: 0.5,
        ..Default::default()
    };
    assert!(at_bounds.validate().is_ok(), "{at_bounds:?}");
    let infinite_range = VisibilityConfig {
        sensor_range: (0.0, f64::INFINITY),
        ..Default::default()
    };
    assert!(Tracker::new(TrackerConfig {
        visibility: infinite_range,
        ..Default::default()
    })
    .is_ok());
}

#[test]
fn extreme_coordinates_do_not_break_the_occlusion_test() {
    // f64-finite positions beyond f32's range (or far away) next to ordinary ones, with an
    // unbounded sensor range: no panic, ordinary objects still tested
    let cfg = TrackerConfig {
        visibility: VisibilityConfig {
            mode: VisibilityMode::Occlusion,
            sensor_range: (0.0, f64::INFINITY),
            ..Default::default()
        },
        ..Default::default()
    };
    let mut t = Tracker::new(cfg).unwrap();
    let points = [
        [1e300, 0.0, 1.0],
        [0.0, 0.0, 1e300],
        [0.0, 0.0, 1e30],
        [0.0, 0.0, 1.0],
        [0.0, 0.0, 2.0],
        [-1e300, -1e300, 1e300],
    ];
    let dets: Vec<_> = points.iter().map(|p| det(*p)).collect();
    t.step(&dets).unwrap();
    for _ in 0..3 {
        t.step_with_camera(&dets, None, Some(&camera())).unwrap();
    }
    let v = t.expected_visible(&camera()).unwrap();
    assert!(v[3] && !v[4], "{v:?}");
}
