//! Seeded synthetic tomato clouds for tests, examples and benchmarks: the camera-facing part
//! of a sphere (what an RGB-D camera sees of a tomato), with a per-id colour pattern and
//! depth noise. Not a simulator: the real data comes from the MuJoCo bench.

use crate::rng::{normal, stream, uniform, uniform_in};

/// An id's look: radius (m), base colour (0-1) and a stripe pattern around the vertical.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct TomatoLook {
    pub radius: f32,
    pub rgb: [f32; 3],
    pub stripes: u32,
}

impl TomatoLook {
    /// A distinct look for id `id` (radius 2-4 cm, red to green, 0-3 stripes).
    pub fn of_id(id: u64) -> Self {
        let mut r = stream(id, 900);
        TomatoLook {
            radius: uniform_in(&mut r, 0.02, 0.04) as f32,
            rgb: [
                uniform_in(&mut r, 0.5, 1.0) as f32,
                uniform_in(&mut r, 0.1, 0.7) as f32,
                uniform_in(&mut r, 0.0, 0.3) as f32,
            ],
            stripes: (uniform(&mut r) * 4.0) as u32,
        }
    }
}

/// A flat `(n, 6)` world XYZRGB cloud of `look` centred at `centre`, seen from a random
/// direction in the horizontal plane (seed `view_seed`), with 1 mm depth noise.
pub fn tomato_cloud(look: TomatoLook, centre: [f32; 3], n: usize, view_seed: u64) -> Vec<f32> {
    let mut r = stream(view_seed, 901);
    let az = uniform_in(&mut r, 0.0, std::f64::consts::TAU);
    let view = [az.cos(), az.sin(), uniform_in(&mut r, -0.3, 0.3)];
    let mut out = Vec::with_capacity(n * 6);
    while out.len() < n * 6 {
        // uniform direction on the sphere, kept if it faces the camera
        let d = [normal(&mut r), normal(&mut r), normal(&mut r)];
        let l = (d[0] * d[0] + d[1] * d[1] + d[2] * d[2]).sqrt();
        if l < 1e-9 {
            continue;
        }
        let u = [d[0] / l, d[1] / l, d[2] / l];
        if u[0] * view[0] + u[1] * view[1] + u[2] * view[2] < 0.15 {
            continue;
        }
        let rad = look.radius as f64 + 0.001 * normal(&mut r);
        let phi = u[1].atan2(u[0]);
        let stripe = if look.stripes > 0 && (phi * look.stripes as f64).sin() > 0.6 {
            0.6
        } else {
            1.0
        };
        let shade = 0.75 + 0.25 * u[2];
        for a in 0..3 {
            out.push(centre[a] + (rad * u[a]) as f32);
        }
        for a in 0..3 {
            let c = look.rgb[a] as f64 * stripe * shade + 0.02 * normal(&mut r);
            out.push(c.clamp(0.0, 1.0) as f32);
        }
    }
    out
}
