//! Per-pixel ray casting through the profile's camera, Lambert shading with one
//! directional light (with shadows) plus ambient, and a depth-sensor noise
//! model: depth-dependent gaussian noise, dropouts at depth edges and at grazing
//! incidence, and a few blob-shaped holes.

use nalgebra::{Point3, Vector3};

use super::raycast::Target;
use super::scene::Scene;
use crate::geometry::CameraRig;
use crate::rng::Rng;

/// `label` value of a pixel that sees the table, and of one that sees nothing.
pub const LABEL_TABLE: i32 = -1;
pub const LABEL_NONE: i32 = -2;
/// Beyond this range a structured-light sensor returns nothing.
pub const MAX_RANGE_M: f64 = 4.0;

#[derive(Clone, Debug, PartialEq)]
pub struct Rendered {
    pub width: usize,
    pub height: usize,
    /// Interleaved RGB8, row-major.
    pub rgb: Vec<u8>,
    /// What the sensor reports: metres of camera z, 0 where depth is missing.
    pub depth: Vec<f32>,
    /// Noise-free depth (0 where the ray hits nothing).
    pub clean_depth: Vec<f32>,
    /// Object index per pixel, or [`LABEL_TABLE`] / [`LABEL_NONE`].
    pub label: Vec<i32>,
}

/// Stream ids for [`Rng::derive`], so colour noise never shifts depth noise.
const STREAM_TEXTURE: u64 = 11;
const STREAM_DEPTH: u64 = 12;

/// Kinect-style axial noise (std in metres) at depth `z`, after Nguyen et al. 2012.
pub fn depth_sigma(z: f64) -> f64 {
    0.0012 + 0.0019 * (z - 0.4) * (z - 0.4)
}

fn to_srgb8(linear: f64) -> u8 {
    (linear.clamp(0.0, 1.0).powf(1.0 / 2.2) * 255.0).round() as u8
}

/// Renders `scene` through `rig`. `noise` scales every depth artefact (0 gives
/// exact depth); `seed` drives the texture and sensor noise streams.
pub fn render(scene: &Scene, rig: &CameraRig, noise: f64, seed: u64) -> Rendered {
    let (w, h) = (rig.camera.width as usize, rig.camera.height as usize);
    let origin = Point3::from(rig.t_robot_camera.translation.vector);
    let rot = rig.t_robot_camera.rotation;
    let mut tex = Rng::derive(seed, 0, STREAM_TEXTURE);
    let mut out = Rendered {
        width: w,
        height: h,
        rgb: vec![0; w * h * 3],
        depth: vec![0.0; w * h],
        clean_depth: vec![0.0; w * h],
        label: vec![LABEL_NONE; w * h],
    };
    // |cos| of the incidence angle per pixel, for grazing dropouts.
    let mut incidence = vec![0.0f64; w * h];
    for row in 0..h {
        for col in 0..w {
            let i = row * w + col;
            let Some(ray_cam) = rig.camera.ray(col as f64, row as f64) else {
                continue;
            };
            let d = rot * ray_cam;
            let shade_noise = tex.normal();
            let sensor = [tex.normal(), tex.normal(), tex.normal()];
            let colour = match scene.cast(&origin, &d) {
                None => [0.05, 0.05, 0.06],
                Some(hit) => {
                    let p = origin + d * hit.t;
                    out.clean_depth[i] = hit.t as f32;
                    incidence[i] = hit.normal.dot(&d).abs() / d.norm();
                    let (albedo, label, grain) = match hit.target {
                        Target::Table => (scene.table_albedo, LABEL_TABLE, 0.06),
                        Target::Object(k) => (scene.objects[k].albedo, k as i32, 0.03),
                    };
                    out.label[i] = label;
                    let lambert = hit.normal.dot(&scene.light_dir).max(0.0);
                    let lit =
                        lambert > 0.0 && !scene.blocked(&(p + hit.normal * 1e-6), &scene.light_dir);
                    let light = scene.ambient
                        + if lit {
                            (1.0 - scene.ambient) * lambert
                        } else {
                            0.0
                        };
                    let k = light * (1.0 + grain * shade_noise);
                    [albedo[0] * k, albedo[1] * k, albedo[2] * k]
                }
            };
            for c in 0..3 {
                let v = colour[c] + 0.006 * sensor[c];
                out.rgb[i * 3 + c] = to_srgb8(v);
            }
        }
    }
    out.depth = sensor_depth(&out.clean_depth, &incidence, w, h, noise, seed);
    out
}

/// Applies the sensor model to clean depth; `noise <= 0` returns it unchanged
/// (apart from the range limit).
fn sensor_depth(
    clean: &[f32],
    incidence: &[f64],
    w: usize,
    h: usize,
    noise: f64,
    seed: u64,
) -> Vec<f32> {
    let in_range = |z: f32| f64::from(z) > 0.0 && f64::from(z) <= MAX_RANGE_M;
    let mut out: Vec<f32> = clean
        .iter()
        .map(|&z| if in_range(z) { z } else { 0.0 })
        .collect();
    if noise <= 0.0 {
        return out;
    }
    let mut rng = Rng::derive(seed, 0, STREAM_DEPTH);
    let p_edge = (0.6 * noise).min(1.0);
    let mut drop = vec![false; w * h];
    for row in 0..h {
        for col in 0..w {
            let i = row * w + col;
            let z = clean[i];
            if z <= 0.0 {
                continue;
            }
            // The farther side of a depth jump loses returns, as behind an
            // occluding edge of a structured-light sensor.
            let far_side = [(0i64, 1i64), (0, -1), (1, 0), (-1, 0)]
                .iter()
                .any(|&(dr, dc)| {
                    let (r, c) = (row as i64 + dr, col as i64 + dc);
                    if r < 0 || c < 0 || r >= h as i64 || c >= w as i64 {
                        return false;
                    }
                    let zn = clean[r as usize * w + c as usize];
                    zn > 0.0 && z - zn > 0.012 + 0.01 * z
                });
            let grazing = incidence[i] < 0.12;
            let u = rng.uniform();
            if (far_side && u < p_edge) || (grazing && u < 0.5 * p_edge) || u < 4e-4 * noise {
                drop[i] = true;
            }
            let n = rng.normal();
            if out[i] > 0.0 {
                out[i] = (f64::from(out[i]) + noise * depth_sigma(f64::from(z)) * n) as f32;
            }
        }
    }
    // Blob holes (specular or absorbing patches).
    let holes = (noise * rng.uniform_in(1.0, 4.99)).floor() as usize;
    let r_max = 2.0 + w.max(h) as f64 / 45.0;
    for _ in 0..holes {
        let (cx, cy) = (rng.uniform_in(0.0, w as f64), rng.uniform_in(0.0, h as f64));
        let (rx, ry) = (rng.uniform_in(1.5, r_max), rng.uniform_in(1.5, r_max));
        let th = rng.uniform_in(0.0, std::f64::consts::PI);
        let (s, c) = th.sin_cos();
        let reach = rx.max(ry).ceil() as i64;
        for r in (cy as i64 - reach).max(0)..(cy as i64 + reach + 1).min(h as i64) {
            for q in (cx as i64 - reach).max(0)..(cx as i64 + reach + 1).min(w as i64) {
                let (dx, dy) = (q as f64 - cx, r as f64 - cy);
                let (a, b) = (c * dx + s * dy, -s * dx + c * dy);
                if (a / rx).powi(2) + (b / ry).powi(2) <= 1.0 {
                    drop[r as usize * w + q as usize] = true;
                }
            }
        }
    }
    for (v, d) in out.iter_mut().zip(&drop) {
        if *d || v.is_nan() || *v <= 0.0 {
            *v = 0.0;
        }
    }
    out
}

/// Unit vector towards a light at `elevation` above the table, `azimuth` around Z.
pub fn light_direction(elevation: f64, azimuth: f64) -> Vector3<f64> {
    let (se, ce) = elevation.sin_cos();
    Vector3::new(ce * azimuth.cos(), ce * azimuth.sin(), se)
}
