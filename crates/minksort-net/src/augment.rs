//! Training-time augmentation of a centred XYZRGB cloud: rotation about the vertical (world
//! z), position jitter, colour jitter and random partial crops (a cut by a random plane, as
//! an occluding leaf would). Every draw comes from the caller's seeded stream.

use crate::rng::{normal, uniform, uniform_in};
use crate::voxel::POINT_CHANNELS;
use rand_chacha::ChaCha8Rng;
use serde::{Deserialize, Serialize};

/// Strengths of the augmentations (all off = `Augmentation::none()`).
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct Augmentation {
    /// Rotate about z by a uniform angle in [-max, max] (radians).
    pub max_rotation: f64,
    /// Standard deviation of per-point Gaussian position noise (metres).
    pub jitter: f64,
    /// Per-cloud brightness factor in [1 - b, 1 + b] and per-channel gain in [1 - g, 1 + g].
    pub brightness: f64,
    pub channel_gain: f64,
    /// Probability of a planar crop, and the smallest share of points a crop keeps.
    pub crop_probability: f64,
    pub crop_min_keep: f64,
}

impl Default for Augmentation {
    fn default() -> Self {
        Self {
            max_rotation: std::f64::consts::PI,
            jitter: 0.001,
            brightness: 0.15,
            channel_gain: 0.05,
            crop_probability: 0.5,
            crop_min_keep: 0.6,
        }
    }
}

impl Augmentation {
    pub fn none() -> Self {
        Self {
            max_rotation: 0.0,
            jitter: 0.0,
            brightness: 0.0,
            channel_gain: 0.0,
            crop_probability: 0.0,
            crop_min_keep: 1.0,
        }
    }

    pub fn is_none(&self) -> bool {
        *self == Self::none()
    }

    /// Augments `points` (already centred, colours in the cloud's own scale).
    pub fn apply(&self, points: &[f32], rng: &mut ChaCha8Rng) -> Vec<f32> {
        let angle = uniform_in(rng, -self.max_rotation, self.max_rotation);
        let (s, c) = angle.sin_cos();
        let bright = uniform_in(rng, 1.0 - self.brightness, 1.0 + self.brightness);
        let gains: Vec<f64> = (0..3)
            .map(|_| bright * uniform_in(rng, 1.0 - self.channel_gain, 1.0 + self.channel_gain))
            .collect();
        let rgb_max = points
            .chunks_exact(POINT_CHANNELS)
            .fold(0.0f32, |m, p| m.max(p[3]).max(p[4]).max(p[5]));
        let rgb_cap = if rgb_max > 1.0 { 255.0 } else { 1.0 };
        let mut out = Vec::with_capacity(points.len());
        for p in points.chunks_exact(POINT_CHANNELS) {
            let (x, y, z) = (p[0] as f64, p[1] as f64, p[2] as f64);
            let mut q = [c * x - s * y, s * x + c * y, z];
            if self.jitter > 0.0 {
                for v in q.iter_mut() {
                    *v += self.jitter * normal(rng);
                }
            }
            out.extend(q.iter().map(|&v| v as f32));
            for ch in 0..3 {
                out.push((p[3 + ch] as f64 * gains[ch]).clamp(0.0, rgb_cap) as f32);
            }
        }
        if self.crop_probability > 0.0 && uniform(rng) < self.crop_probability {
            out = crop(&out, self.crop_min_keep, rng);
        }
        out
    }
}

/// Keeps the points below a random plane, at least `min_keep` of them (and at least one).
fn crop(points: &[f32], min_keep: f64, rng: &mut ChaCha8Rng) -> Vec<f32> {
    let n = points.len() / POINT_CHANNELS;
    let dir = loop {
        let d = [normal(rng), normal(rng), normal(rng)];
        let l = (d[0] * d[0] + d[1] * d[1] + d[2] * d[2]).sqrt();
        if l > 1e-6 {
            break [d[0] / l, d[1] / l, d[2] / l];
        }
    };
    let keep_share = uniform_in(rng, min_keep, 1.0);
    let keep = ((n as f64 * keep_share).ceil() as usize).clamp(1, n);
    let mut proj: Vec<(f64, usize)> = points
        .chunks_exact(POINT_CHANNELS)
        .enumerate()
        .map(|(i, p)| {
            (
                p[0] as f64 * dir[0] + p[1] as f64 * dir[1] + p[2] as f64 * dir[2],
                i,
            )
        })
        .collect();
    proj.sort_by(|a, b| a.0.total_cmp(&b.0).then(a.1.cmp(&b.1)));
    let mut kept: Vec<usize> = proj[..keep].iter().map(|&(_, i)| i).collect();
    kept.sort_unstable();
    kept.iter()
        .flat_map(|&i| {
            points[i * POINT_CHANNELS..(i + 1) * POINT_CHANNELS]
                .iter()
                .copied()
        })
        .collect()
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::rng::stream;

    fn cloud() -> Vec<f32> {
        (0..100)
            .flat_map(|i| {
                let t = i as f32 * 0.1;
                [
                    0.03 * t.cos(),
                    0.03 * t.sin(),
                    0.001 * i as f32,
                    0.8,
                    0.2,
                    0.1,
                ]
            })
            .collect()
    }

    #[test]
    fn no_augmentation_is_identity() {
        let c = cloud();
        assert_eq!(Augmentation::none().apply(&c, &mut stream(0, 0)), c);
    }

    #[test]
    fn rotation_keeps_heights_and_radii_and_same_seed_repeats() {
        let a = Augmentation {
            jitter: 0.0,
            brightness: 0.0,
            channel_gain: 0.0,
            crop_probability: 0.0,
            ..Default::default()
        };
        let c = cloud();
        let r = a.apply(&c, &mut stream(5, 1));
        assert_eq!(r, a.apply(&c, &mut stream(5, 1)));
        assert_ne!(r, c);
        for (p, q) in c.chunks(6).zip(r.chunks(6)) {
            assert!((p[2] - q[2]).abs() < 1e-7);
            assert!(((p[0] * p[0] + p[1] * p[1]) - (q[0] * q[0] + q[1] * q[1])).abs() < 1e-7);
        }
    }

    /// Colour gains keep the cloud's colour scale: 0-255 colours are capped at 255, 0-1 colours
    /// at 1 (the scale is read off the largest colour value; a white 1.0 is still 0-1).
    #[test]
    fn colour_gains_are_capped_at_the_clouds_own_scale() {
        let a = Augmentation {
            max_rotation: 0.0,
            brightness: 0.5,
            ..Augmentation::none()
        };
        for (colour, cap) in [([200.0f32, 250.0, 30.0], 255.0f32), ([0.8, 1.0, 0.1], 1.0)] {
            let c: Vec<f32> = cloud()
                .chunks(6)
                .flat_map(|p| [p[0], p[1], p[2], colour[0], colour[1], colour[2]])
                .collect();
            for seed in 0..10 {
                let r = a.apply(&c, &mut stream(seed, 3));
                // the blue channel is never capped (at most 1.5 x 30 or 1.5 x 0.1)
                let bright = r[5] / colour[2];
                assert!((0.5..=1.5).contains(&bright), "{bright}");
                for q in r.chunks(6) {
                    for ch in 0..3 {
                        let want = (colour[ch] * bright).min(cap);
                        assert!(
                            (q[3 + ch] - want).abs() <= 1e-4 * cap,
                            "{} vs {want}",
                            q[3 + ch]
                        );
                    }
                }
            }
        }
    }

    #[test]
    fn crops_keep_at_least_the_minimum_share() {
        let c = cloud();
        let a = Augmentation {
            crop_probability: 1.0,
            crop_min_keep: 0.6,
            ..Augmentation::none()
        };
        for s in 0..20 {
            let r = a.apply(&c, &mut stream(s, 2));
            assert!(r.len() / 6 >= 60 && r.len() / 6 <= 100);
        }
    }
}
