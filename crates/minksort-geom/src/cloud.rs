//! Per-instance point clouds from a depth image, a mask and the camera pose.
//!
//! A mask from an instance-segmentation network is never exact: its border bleeds onto the
//! leaves and background around the fruit, and at the fruit's silhouette the depth sensor
//! returns "flying" pixels. Both put points far behind the fruit surface and drag a sphere
//! fit or a centroid away, so two cheap filters remove them before anything is fitted:
//!
//! 1. **jump edges**: a mask pixel whose depth lies more than `edge_jump` behind one of its
//!    eight neighbours sits on a depth discontinuity (the background seen just past the
//!    fruit's rim) and is dropped;
//! 2. **depth clustering**: the remaining depths are sorted and split wherever consecutive
//!    values differ by more than `cluster_gap`; only the most populous cluster is kept (the
//!    fruit), which removes bled background and leaves that are not adjacent to the rim.

use crate::camera::{Intrinsics, Pose};
use crate::error::{GeomError, Result};

/// Metres per unit of raw integer depth when none is given: millimetres, as dataset format v1
/// stores depth (`depth_scale` in `sequence.json`).
pub const DEFAULT_DEPTH_SCALE: f64 = 0.001;

/// A depth image in one of the two encodings a sensor or a dataset gives.
#[derive(Debug, Clone, Copy)]
pub enum DepthImage<'a> {
    /// z-depth in metres; 0, negative or non-finite = no return.
    Metres(&'a [f32]),
    /// Raw integer depth; metres = value * scale; 0 = no return.
    Scaled { data: &'a [u16], scale: f64 },
}

impl DepthImage<'_> {
    fn len(&self) -> usize {
        match self {
            DepthImage::Metres(d) => d.len(),
            DepthImage::Scaled { data, .. } => data.len(),
        }
    }

    /// Depth in metres at index `i`, or `None` when the sensor gave no return there.
    #[inline]
    fn at(&self, i: usize) -> Option<f64> {
        let z = match self {
            DepthImage::Metres(d) => d[i] as f64,
            DepthImage::Scaled { data, scale } => data[i] as f64 * scale,
        };
        (z.is_finite() && z > 0.0).then_some(z)
    }
}

/// Filter settings of [`cloud_from_depth`].
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct CloudOptions {
    /// A mask pixel more than this far (m) behind a neighbouring pixel is a jump edge.
    pub edge_jump: f64,
    /// Sorted mask depths are split into clusters at gaps larger than this (m).
    pub cluster_gap: f64,
    /// Depths outside `[min_depth, max_depth]` (m) are treated as no return.
    pub min_depth: f64,
    pub max_depth: f64,
}

impl Default for CloudOptions {
    fn default() -> Self {
        // 2 cm: larger than the depth step between neighbouring pixels near a tomato's rim at
        // wrist-camera range (about 6 mm at 0.4 m, 640 px), smaller than the usual gap to the
        // leaves and background behind the fruit.
        Self {
            edge_jump: 0.02,
            cluster_gap: 0.02,
            min_depth: 0.0,
            max_depth: f64::INFINITY,
        }
    }
}

impl CloudOptions {
    fn validate(&self) -> Result<()> {
        for (name, v) in [
            ("edge_jump", self.edge_jump),
            ("cluster_gap", self.cluster_gap),
        ] {
            if v.is_nan() || v <= 0.0 {
                return Err(GeomError::invalid(
                    "cloud options",
                    format!("{name} must be > 0, got {v}"),
                ));
            }
        }
        if self.min_depth.is_nan()
            || self.max_depth.is_nan()
            || self.min_depth < 0.0
            || self.min_depth >= self.max_depth
        {
            return Err(GeomError::invalid(
                "cloud options",
                format!(
                    "need 0 <= min_depth < max_depth, got [{}, {}]",
                    self.min_depth, self.max_depth
                ),
            ));
        }
        Ok(())
    }
}

/// A world-frame point cloud with optional colour, in row-major pixel order.
#[derive(Debug, Clone, Default, PartialEq)]
pub struct Cloud {
    /// World-frame XYZ in metres.
    pub xyz: Vec<[f64; 3]>,
    /// RGB in 0-1, present when a colour image was given.
    pub rgb: Option<Vec<[f32; 3]>>,
}

impl Cloud {
    pub fn len(&self) -> usize {
        self.xyz.len()
    }
    pub fn is_empty(&self) -> bool {
        self.xyz.is_empty()
    }
}

/// Back-projects the masked pixels of a depth image into the world frame.
///
/// `mask` and `depth` are row-major `height x width`; `rgb`, when given, is row-major
/// `height x width x 3` 8-bit. Pixels without depth are skipped; the edge and clustering
/// filters of the module documentation remove background points. An empty mask gives an
/// empty cloud (not an error): whether that is a problem is the caller's decision.
///
/// ```
/// use minksort_geom::{cloud_from_depth, CloudOptions, DepthImage, Intrinsics, Pose};
/// let k = Intrinsics::new(100.0, 100.0, 1.0, 1.0).unwrap();
/// let depth = [0.5_f32; 9];
/// let mask = [0u8, 0, 0, 0, 1, 0, 0, 0, 0];
/// let c = cloud_from_depth(DepthImage::Metres(&depth), 3, 3, &mask, &k, &Pose::identity(),
///                          None, &CloudOptions::default()).unwrap();
/// assert_eq!(c.xyz, vec![[0.0, 0.0, 0.5]]);
/// ```
#[allow(clippy::too_many_arguments)]
pub fn cloud_from_depth(
    depth: DepthImage<'_>,
    width: usize,
    height: usize,
    mask: &[u8],
    intrinsics: &Intrinsics,
    pose: &Pose,
    rgb: Option<&[u8]>,
    options: &CloudOptions,
) -> Result<Cloud> {
    options.validate()?;
    let n = width
        .checked_mul(height)
        .ok_or_else(|| GeomError::invalid("image size", "overflows"))?;
    if depth.len() != n {
        return Err(GeomError::invalid(
            "depth",
            format!("has {} pixels, expected {width}x{height}", depth.len()),
        ));
    }
    if mask.len() != n {
        return Err(GeomError::invalid(
            "mask",
            format!("has {} pixels, expected {width}x{height}", mask.len()),
        ));
    }
    if let Some(c) = rgb {
        if c.len() != 3 * n {
            return Err(GeomError::invalid(
                "rgb",
                format!("has {} values, expected {width}x{height}x3", c.len()),
            ));
        }
    }
    if let DepthImage::Scaled { scale, .. } = depth {
        if !(scale.is_finite() && scale > 0.0) {
            return Err(GeomError::invalid(
                "depth_scale",
                format!("must be finite and > 0, got {scale}"),
            ));
        }
    }
    let z_at = |i: usize| {
        depth
            .at(i)
            .filter(|z| *z >= options.min_depth && *z <= options.max_depth)
    };

    // 1. masked pixels with a return that are not on a jump edge
    let mut kept: Vec<(usize, f64)> = Vec::new();
    for v in 0..height {
        for u in 0..width {
            let i = v * width + u;
            if mask[i] == 0 {
                continue;
            }
            let Some(z) = z_at(i) else { continue };
            let mut on_edge = false;
            'nb: for dv in -1i64..=1 {
                for du in -1i64..=1 {
                    let (nu, nv) = (u as i64 + du, v as i64 + dv);
                    if (du == 0 && dv == 0)
                        || nu < 0
                        || nv < 0
                        || nu >= width as i64
                        || nv >= height as i64
                    {
                        continue;
                    }
                    if let Some(zn) = z_at(nv as usize * width + nu as usize) {
                        if z - zn > options.edge_jump {
                            on_edge = true;
                            break 'nb;
                        }
                    }
                }
            }
            if !on_edge {
                kept.push((i, z));
            }
        }
    }

    // 2. the most populous depth cluster (ties: the nearer one, the fruit is in front)
    let keep = largest_depth_cluster(&kept, options.cluster_gap);

    let mut cloud = Cloud {
        xyz: Vec::with_capacity(keep.len()),
        rgb: rgb.map(|_| Vec::with_capacity(keep.len())),
    };
    for &(i, z) in kept
        .iter()
        .zip(keep.iter())
        .filter(|(_, k)| **k)
        .map(|(p, _)| p)
    {
        let (u, v) = ((i % width) as f64, (i / width) as f64);
        let p = pose.apply(&intrinsics.backproject(u, v, z));
        // absurd intrinsics or poses give points beyond f32 (the output type): no measurement
        let representable = |c: f64| (c as f32).is_finite();
        if !(representable(p.x) && representable(p.y) && representable(p.z)) {
            continue;
        }
        cloud.xyz.push([p.x, p.y, p.z]);
        if let (Some(out), Some(c)) = (cloud.rgb.as_mut(), rgb) {
            out.push([
                c[3 * i] as f32 / 255.0,
                c[3 * i + 1] as f32 / 255.0,
                c[3 * i + 2] as f32 / 255.0,
            ]);
        }
    }
    Ok(cloud)
}

/// Flags (parallel to `pixels`) of the pixels in the largest cluster of depths.
fn largest_depth_cluster(pixels: &[(usize, f64)], gap: f64) -> Vec<bool> {
    if pixels.is_empty() {
        return Vec::new();
    }
    let mut order: Vec<usize> = (0..pixels.len()).collect();
    order.sort_by(|&a, &b| pixels[a].1.total_cmp(&pixels[b].1).then(a.cmp(&b)));
    let (mut best_start, mut best_len) = (0usize, 0usize);
    let mut start = 0usize;
    for k in 1..=order.len() {
        let split = k == order.len() || pixels[order[k]].1 - pixels[order[k - 1]].1 > gap;
        if split {
            if k - start > best_len {
                best_start = start;
                best_len = k - start;
            }
            start = k;
        }
    }
    let mut keep = vec![false; pixels.len()];
    for &j in &order[best_start..best_start + best_len] {
        keep[j] = true;
    }
    keep
}

#[cfg(test)]
mod tests {
    use super::*;

    fn k() -> Intrinsics {
        Intrinsics::new(500.0, 400.0, 2.0, 1.5).unwrap()
    }

    #[test]
    fn hand_computed_pinhole_case() {
        // 4x3 image, two masked pixels, a translated and rotated camera
        let mut depth = vec![1.0f32; 12];
        depth[1] = 0.5; // (u=1, v=0)
        depth[11] = 2.0; // (u=3, v=2)
        let mut mask = vec![0u8; 12];
        mask[1] = 1;
        mask[11] = 1;
        // camera rotated 90 deg about world z, at (1, 2, 3)
        let m = [
            0.0, -1.0, 0.0, 1.0, 1.0, 0.0, 0.0, 2.0, 0.0, 0.0, 1.0, 3.0, 0.0, 0.0, 0.0, 1.0,
        ];
        let pose = Pose::from_row_major(&m).unwrap();
        let opts = CloudOptions {
            edge_jump: 10.0,
            cluster_gap: 10.0,
            ..Default::default()
        };
        let c = cloud_from_depth(
            DepthImage::Metres(&depth),
            4,
            3,
            &mask,
            &k(),
            &pose,
            None,
            &opts,
        )
        .unwrap();
        // pixel (1,0), z=0.5: camera (x, y) = ((1-2)*0.5/500, (0-1.5)*0.5/400) = (-0.001, -0.001875)
        // world = R p + t with R = [[0,-1,0],[1,0,0],[0,0,1]] -> (0.001875 + 1, -0.001 + 2, 0.5 + 3)
        let expect0 = [1.001875, 1.999, 3.5];
        // pixel (3,2), z=2: camera (x, y) = (1*2/500, 0.5*2/400) = (0.004, 0.0025)
        let expect1 = [1.0 - 0.0025, 2.004, 5.0];
        assert_eq!(c.len(), 2);
        for (got, want) in c.xyz.iter().zip([expect0, expect1]) {
            for a in 0..3 {
                assert!((got[a] - want[a]).abs() < 1e-12, "{got:?} vs {want:?}");
            }
        }
        assert!(c.rgb.is_none());
    }

    #[test]
    fn uint16_depth_with_scale_and_colour() {
        let depth = [0u16, 500, 500, 500];
        let mask = [1u8; 4];
        let rgb = [0u8, 0, 0, 255, 0, 0, 0, 255, 0, 0, 0, 255];
        let kk = Intrinsics::new(100.0, 100.0, 0.0, 0.0).unwrap();
        let c = cloud_from_depth(
            DepthImage::Scaled {
                data: &depth,
                scale: 0.001,
            },
            2,
            2,
            &mask,
            &kk,
            &Pose::identity(),
            Some(&rgb),
            &CloudOptions::default(),
        )
        .unwrap();
        assert_eq!(c.len(), 3, "zero depth is dropped");
        assert!((c.xyz[0][0] - 0.005).abs() < 1e-12 && (c.xyz[0][2] - 0.5).abs() < 1e-12);
        assert_eq!(
            c.rgb.unwrap(),
            vec![[1.0, 0.0, 0.0], [0.0, 1.0, 0.0], [0.0, 0.0, 1.0]]
        );
    }

    #[test]
    fn bled_background_is_removed() {
        // a 20x20 image: a "fruit" disc at 0.40 m in front of a background at 0.60 m; the mask
        // is the disc dilated by 3 px, so its border falls on the background
        let (w, h) = (20usize, 20usize);
        let mut depth = vec![0.6f32; w * h];
        let mut mask = vec![0u8; w * h];
        let mut fruit = 0;
        for v in 0..h {
            for u in 0..w {
                let r2 = (u as f64 - 10.0).powi(2) + (v as f64 - 10.0).powi(2);
                if r2 <= 25.0 {
                    depth[v * w + u] = 0.40 + 0.0001 * r2 as f32;
                    fruit += 1;
                }
                if r2 <= 64.0 {
                    mask[v * w + u] = 1;
                }
            }
        }
        let kk = Intrinsics::new(300.0, 300.0, 10.0, 10.0).unwrap();
        let c = cloud_from_depth(
            DepthImage::Metres(&depth),
            w,
            h,
            &mask,
            &kk,
            &Pose::identity(),
            None,
            &CloudOptions::default(),
        )
        .unwrap();
        assert_eq!(c.len(), fruit);
        assert!(c.xyz.iter().all(|p| p[2] < 0.5));
        // without the filters the background comes through
        let off = CloudOptions {
            edge_jump: 1e3,
            cluster_gap: 1e3,
            ..Default::default()
        };
        let c2 = cloud_from_depth(
            DepthImage::Metres(&depth),
            w,
            h,
            &mask,
            &kk,
            &Pose::identity(),
            None,
            &off,
        )
        .unwrap();
        assert!(c2.len() > fruit);
        // the jump-edge filter alone drops only the background ring touching the fruit
        let edge_only = CloudOptions {
            cluster_gap: 1e3,
            ..Default::default()
        };
        let c3 = cloud_from_depth(
            DepthImage::Metres(&depth),
            w,
            h,
            &mask,
            &kk,
            &Pose::identity(),
            None,
            &edge_only,
        )
        .unwrap();
        assert!(c3.len() > fruit && c3.len() < c2.len());
    }

    #[test]
    fn bad_inputs() {
        let kk = k();
        let d = [1.0f32; 12];
        let m = [1u8; 12];
        let p = Pose::identity();
        let o = CloudOptions::default();
        assert!(
            cloud_from_depth(DepthImage::Metres(&d[..11]), 4, 3, &m, &kk, &p, None, &o).is_err()
        );
        assert!(
            cloud_from_depth(DepthImage::Metres(&d), 4, 3, &m[..5], &kk, &p, None, &o).is_err()
        );
        assert!(cloud_from_depth(
            DepthImage::Metres(&d),
            4,
            3,
            &m,
            &kk,
            &p,
            Some(&[0u8; 5]),
            &o
        )
        .is_err());
        let du = [1u16; 12];
        assert!(cloud_from_depth(
            DepthImage::Scaled {
                data: &du,
                scale: 0.0
            },
            4,
            3,
            &m,
            &kk,
            &p,
            None,
            &o
        )
        .is_err());
        let bad = CloudOptions {
            edge_jump: f64::NAN,
            ..o
        };
        assert!(cloud_from_depth(DepthImage::Metres(&d), 4, 3, &m, &kk, &p, None, &bad).is_err());
        // NaN / inf depth is "no return", not an error
        let mut dn = d;
        dn[0] = f32::NAN;
        dn[1] = f32::INFINITY;
        let c = cloud_from_depth(DepthImage::Metres(&dn), 4, 3, &m, &kk, &p, None, &o).unwrap();
        assert_eq!(c.len(), 10);
    }

    fn cloud_of(depth: &[f32], width: usize, mask: &[u8], options: &CloudOptions) -> Cloud {
        cloud_from_depth(
            DepthImage::Metres(depth),
            width,
            depth.len() / width,
            mask,
            &k(),
            &Pose::identity(),
            None,
            options,
        )
        .unwrap()
    }

    /// A masked pixel is on a jump edge when any of its 8 neighbours, wherever it is, is
    /// nearer by more than `edge_jump`; neighbours outside the image are skipped.
    #[test]
    fn every_neighbour_decides_the_edge_and_the_border_is_skipped() {
        let o = CloudOptions::default();
        for nb in [0, 1, 2, 3, 5, 6, 7, 8] {
            let mut depth = vec![2.0f32; 9];
            depth[nb] = 1.0;
            let mut mask = vec![0u8; 9];
            mask[4] = 1; // the centre of a 3x3 image
            assert!(
                cloud_of(&depth, 3, &mask, &o).is_empty(),
                "near neighbour {nb}"
            );
            depth[nb] = 1.99; // nearer, but by less than the jump
            assert_eq!(cloud_of(&depth, 3, &mask, &o).len(), 1, "neighbour {nb}");
        }
        // a jump of exactly edge_jump is not an edge, the next float above is (1.0 and 1.25
        // are exact in f32)
        let jump = CloudOptions {
            edge_jump: 0.25,
            ..o
        };
        let mut depth = vec![1.25f32; 9];
        depth[0] = 1.0;
        let mut mask = vec![0u8; 9];
        mask[4] = 1;
        assert_eq!(cloud_of(&depth, 3, &mask, &jump).len(), 1);
        depth[4] = f32::next_up(1.25);
        assert!(cloud_of(&depth, 3, &mask, &jump).is_empty());
        // a corner pixel: its three neighbours inside the image decide, nothing wraps around
        // (the pixel left of (0, 1) would be (2, 0) if the row wrapped)
        let mut depth = vec![2.0f32; 9];
        depth[2] = 1.0;
        let mut mask = vec![0u8; 9];
        mask[3] = 1; // (u=0, v=1)
        assert_eq!(cloud_of(&depth, 3, &mask, &o).len(), 1);
        mask = vec![0u8; 9];
        mask[5] = 1; // (u=2, v=1): (u=0, v=2) is not its right-hand neighbour
        depth = vec![2.0f32; 9];
        depth[6] = 1.0;
        assert_eq!(cloud_of(&depth, 3, &mask, &o).len(), 1);
    }

    /// A point the pose puts beyond f32's range (the output type) is dropped; one just inside
    /// is kept.
    #[test]
    fn points_beyond_f32_are_dropped() {
        let max = f32::MAX as f64;
        for (x, kept) in [
            (1e38, 1),
            (max, 1),
            (-max, 1),
            (3.5e38, 0),
            (1e39, 0),
            (-1e39, 0),
        ] {
            let m = [
                1.0, 0.0, 0.0, x, 0.0, 1.0, 0.0, 0.0, 0.0, 0.0, 1.0, 0.0, 0.0, 0.0, 0.0, 1.0,
            ];
            let pose = Pose::from_row_major(&m).unwrap();
            let c = cloud_from_depth(
                DepthImage::Metres(&[1.0]),
                1,
                1,
                &[1],
                &k(),
                &pose,
                None,
                &CloudOptions::default(),
            )
            .unwrap();
            assert_eq!(c.len(), kept, "x = {x:e}");
        }
    }

    /// Every condition of the depth range refuses on its own, and a valid range is accepted.
    #[test]
    fn depth_range_options_are_validated_one_by_one() {
        let o = CloudOptions::default();
        let with = |min_depth: f64, max_depth: f64| CloudOptions {
            min_depth,
            max_depth,
            ..o
        };
        for (options, ok) in [
            (with(f64::NAN, f64::INFINITY), false),
            (with(0.0, f64::NAN), false),
            (with(-0.1, 1.0), false),
            (with(1.0, 1.0), false),
            (with(2.0, 1.0), false),
            (with(0.3, 0.5), true),
            (with(0.0, f64::INFINITY), true),
        ] {
            let got = options.validate();
            assert_eq!(got.is_ok(), ok, "{options:?}: {got:?}");
        }
    }

    /// Depths outside `[min_depth, max_depth]` are no return; both bounds are inclusive.
    #[test]
    fn depths_outside_the_range_are_no_return() {
        let o = CloudOptions {
            min_depth: 0.25,
            max_depth: 0.75,
            ..CloudOptions::default()
        };
        for (z, kept) in [(0.125f32, 0), (0.25, 1), (0.5, 1), (0.75, 1), (0.875, 0)] {
            assert_eq!(cloud_of(&[z], 1, &[1], &o).len(), kept, "z = {z}");
        }
    }

    #[test]
    fn is_empty_says_whether_there_are_points() {
        assert!(Cloud::default().is_empty());
        let one = cloud_of(&[1.0], 1, &[1], &CloudOptions::default());
        assert!(!one.is_empty());
        assert_eq!(one.len(), 1);
    }

    /// Each point carries the colour of its own pixel.
    #[test]
    fn colours_follow_their_pixels() {
        let depth = [1.0f32; 6];
        let rgb: Vec<u8> = (0..18).map(|v| (v * 13) as u8).collect();
        let c = cloud_from_depth(
            DepthImage::Metres(&depth),
            3,
            2,
            &[1, 1, 1, 1, 1, 1],
            &k(),
            &Pose::identity(),
            Some(&rgb),
            &CloudOptions::default(),
        )
        .unwrap();
        let colours = c.rgb.unwrap();
        assert_eq!(colours.len(), 6);
        for (i, col) in colours.iter().enumerate() {
            let want = [0, 1, 2].map(|ch| rgb[3 * i + ch] as f32 / 255.0);
            assert_eq!(*col, want, "pixel {i}");
        }
    }

    /// Sorted depths split into clusters only at gaps *larger* than `cluster_gap`; the most
    /// populous cluster is kept wherever it lies (ties: the nearer).
    #[test]
    fn clusters_split_beyond_the_gap_and_the_largest_wins() {
        // no jump edges (edge_jump 10 m), a checkerboard-free row of pixels
        let o = CloudOptions {
            edge_jump: 10.0,
            cluster_gap: 0.25,
            ..Default::default()
        };
        // exactly the gap apart (1.0 and 1.25 are exact in f32): one cluster
        assert_eq!(cloud_of(&[1.0, 1.25], 2, &[1, 1], &o).len(), 2);
        // just beyond it: two clusters of one, the nearer kept
        let c = cloud_of(&[1.0, f32::next_up(1.25)], 2, &[1, 1], &o);
        assert_eq!(c.len(), 1);
        assert!((c.xyz[0][2] - 1.0).abs() < 1e-12);
        // the larger cluster, first or last
        let near3 = cloud_of(&[1.0, 1.0, 1.0, 3.0, 3.0], 5, &[1; 5], &o);
        assert_eq!(near3.len(), 3);
        assert!(near3.xyz.iter().all(|p| (p[2] - 1.0).abs() < 1e-12));
        let far3 = cloud_of(&[1.0, 1.0, 3.0, 3.0, 3.0], 5, &[1; 5], &o);
        assert_eq!(far3.len(), 3);
        assert!(far3.xyz.iter().all(|p| (p[2] - 3.0).abs() < 1e-12));
        // three clusters, the middle one the largest
        let mid = cloud_of(&[1.0, 2.0, 2.0, 2.0, 3.0, 3.0], 6, &[1; 6], &o);
        assert_eq!(mid.len(), 3);
        assert!(mid.xyz.iter().all(|p| (p[2] - 2.0).abs() < 1e-12));
    }
}
