//! From a tomato's XYZRGB point cloud to voxels with averaged features.
//!
//! The cloud is centred (on the detection's sphere centre, or on its own centroid), quantised
//! to `voxel_size`, and every voxel gets the mean of its points' features
//! `[dx, dy, dz] / coord_scale` and `[r, g, b]` in [0, 1]. Voxels are numbered in order of
//! first occurrence, so the result is a pure function of the input.

use crate::coords::{Coord, CoordTable, COORD_LIMIT};
use crate::error::{invalid, Result};

/// Channels of an input point: x, y, z, r, g, b.
pub const POINT_CHANNELS: usize = 6;

/// A voxelised cloud: unique coordinates and one feature row per voxel.
#[derive(Clone, Debug, PartialEq)]
pub struct VoxelCloud {
    pub coords: Vec<Coord>,
    /// `coords.len() x POINT_CHANNELS`, row-major.
    pub feats: Vec<f32>,
}

/// Checks a flat `(N, 6)` cloud: non-empty, whole rows, finite values. `what` names the cloud
/// in the error ("cloud 3").
pub fn validate_cloud(points: &[f32], what: &str) -> Result<()> {
    if points.is_empty() {
        return Err(invalid(format!("{what} is empty (no points)")));
    }
    if !points.len().is_multiple_of(POINT_CHANNELS) {
        return Err(invalid(format!(
            "{what} has {} values, not a whole number of XYZRGB rows of {POINT_CHANNELS} channels",
            points.len()
        )));
    }
    if let Some(i) = points.iter().position(|v| !v.is_finite()) {
        return Err(invalid(format!(
            "{what} has a non-finite value at point {}, channel {}",
            i / POINT_CHANNELS,
            i % POINT_CHANNELS
        )));
    }
    Ok(())
}

/// The XYZRGB points with `centre` subtracted from their coordinates (colours unchanged).
pub fn centred(points: &[f32], centre: [f32; 3]) -> Vec<f32> {
    points
        .chunks_exact(POINT_CHANNELS)
        .flat_map(|p| {
            [
                p[0] - centre[0],
                p[1] - centre[1],
                p[2] - centre[2],
                p[3],
                p[4],
                p[5],
            ]
        })
        .collect()
}

/// Mean of the XYZ channels.
pub fn centroid(points: &[f32]) -> [f32; 3] {
    let n = (points.len() / POINT_CHANNELS).max(1) as f64;
    let mut s = [0.0f64; 3];
    for p in points.chunks_exact(POINT_CHANNELS) {
        for a in 0..3 {
            s[a] += p[a] as f64;
        }
    }
    [(s[0] / n) as f32, (s[1] / n) as f32, (s[2] / n) as f32]
}

/// Voxelises a validated cloud centred on `centre`.
///
/// Colours are read as 0-1 unless the cloud's largest colour value exceeds 1, in which case
/// they are read as 0-255 (both conventions occur in RGB-D tooling).
pub fn voxelize(
    points: &[f32],
    centre: [f32; 3],
    voxel_size: f32,
    coord_scale: f32,
    what: &str,
) -> Result<VoxelCloud> {
    validate_cloud(points, what)?;
    let rgb_max = points
        .chunks_exact(POINT_CHANNELS)
        .fold(0.0f32, |m, p| m.max(p[3]).max(p[4]).max(p[5]));
    let rgb_div = if rgb_max > 1.0 { 255.0 } else { 1.0 };
    let n = points.len() / POINT_CHANNELS;
    let mut table = CoordTable::with_capacity(n);
    let mut coords = Vec::new();
    let mut sums: Vec<f64> = Vec::new();
    let mut counts: Vec<u32> = Vec::new();
    for p in points.chunks_exact(POINT_CHANNELS) {
        let d = [p[0] - centre[0], p[1] - centre[1], p[2] - centre[2]];
        let mut c = [0i32; 3];
        for a in 0..3 {
            let q = (d[a] / voxel_size).floor();
            if q.is_nan() || q.abs() >= COORD_LIMIT as f32 {
                return Err(invalid(format!(
                    "{what} has a point {:.3} m from its centre along axis {a}: too far for voxel size {voxel_size} (wrong centre or units?)",
                    d[a]
                )));
            }
            c[a] = q as i32;
        }
        let (row, new) = table.insert_next(c);
        if new {
            coords.push(c);
            sums.extend_from_slice(&[0.0; POINT_CHANNELS]);
            counts.push(0);
        }
        let r = row as usize;
        let f = [
            d[0] / coord_scale,
            d[1] / coord_scale,
            d[2] / coord_scale,
            p[3] / rgb_div,
            p[4] / rgb_div,
            p[5] / rgb_div,
        ];
        for (s, v) in sums[r * POINT_CHANNELS..(r + 1) * POINT_CHANNELS]
            .iter_mut()
            .zip(f)
        {
            *s += v as f64;
        }
        counts[r] += 1;
    }
    let feats = sums
        .chunks_exact(POINT_CHANNELS)
        .zip(&counts)
        .flat_map(|(s, &c)| s.iter().map(move |v| (v / c as f64) as f32))
        .collect();
    Ok(VoxelCloud { coords, feats })
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn features_are_averaged_per_voxel() {
        // two points in voxel (0,0,0), one in (1,0,0) at voxel size 1 cm
        let pts = [
            0.001, 0.002, 0.003, 10.0, 20.0, 30.0, //
            0.005, 0.006, 0.007, 30.0, 40.0, 50.0, //
            0.015, 0.0, 0.0, 255.0, 255.0, 255.0,
        ];
        let v = voxelize(&pts, [0.0; 3], 0.01, 0.1, "c").unwrap();
        assert_eq!(v.coords, vec![[0, 0, 0], [1, 0, 0]]);
        let f = &v.feats[..6];
        assert!((f[0] - 0.03).abs() < 1e-6 && (f[2] - 0.05).abs() < 1e-6);
        assert!((f[3] - 20.0 / 255.0).abs() < 1e-6 && (f[5] - 40.0 / 255.0).abs() < 1e-6);
        assert!((v.feats[6] - 0.15).abs() < 1e-6 && v.feats[9] == 1.0);
        // every channel of both voxels: centred coordinates over 0.1 m, colours over 255
        let want = [
            0.03,
            0.04,
            0.05,
            20.0 / 255.0,
            30.0 / 255.0,
            40.0 / 255.0,
            0.15,
            0.0,
            0.0,
            1.0,
            1.0,
            1.0,
        ];
        for (k, (got, want)) in v.feats.iter().zip(want).enumerate() {
            assert!((got - want).abs() < 1e-6, "channel {k}: {got} vs {want}");
        }
    }

    #[test]
    fn bad_clouds_are_rejected_with_their_reason() {
        let e = voxelize(&[], [0.0; 3], 0.01, 0.1, "cloud 2")
            .unwrap_err()
            .to_string();
        assert!(e.contains("cloud 2") && e.contains("empty"), "{e}");
        let e = voxelize(&[0.0; 5], [0.0; 3], 0.01, 0.1, "c")
            .unwrap_err()
            .to_string();
        assert!(e.contains("6 channels"), "{e}");
        let e = voxelize(
            &[0.0, f32::NAN, 0.0, 0.0, 0.0, 0.0],
            [0.0; 3],
            0.01,
            0.1,
            "c",
        )
        .unwrap_err()
        .to_string();
        assert!(e.contains("non-finite") && e.contains("channel 1"), "{e}");
        let e = voxelize(&[1e5, 0.0, 0.0, 0.0, 0.0, 0.0], [0.0; 3], 0.001, 0.1, "c")
            .unwrap_err()
            .to_string();
        assert!(e.contains("too far"), "{e}");
    }
}
