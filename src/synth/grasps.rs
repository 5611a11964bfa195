//! Ground-truth top-down antipodal grasps from each object's geometry, and
//! their Cornell-style image rectangles.

use nalgebra::{Point3, Vector2, Vector3};
use serde::{Deserialize, Serialize};

use super::render::Rendered;
use super::scene::{ObjectKind, Scene};
use crate::geometry::{CameraRig, Gripper};

/// Clearance wanted between each open jaw and the object, and the least accepted.
const CLEAR_M: f64 = 0.012;
const MIN_CLEAR_M: f64 = 0.005;
/// Jaw pad thickness along the closing axis, for the clutter check.
const PAD_M: f64 = 0.006;
/// Jaw pads must stay this far from every footprint.
const PAD_GAP_M: f64 = 0.0015;
/// Grasp centres keep the jaw this far inside the object's ends.
const END_MARGIN_M: f64 = 0.003;
/// Spacing of grasps along an object.
const STEP_M: f64 = 0.02;
/// Rendered depth at the rectangle centre must match the grasp's surface this well.
const OCCLUSION_TOL_M: f64 = 0.003;

/// A grasp in the robot frame: the gripper comes down vertically, centre at the
/// object's top surface, and closes along the horizontal `direction`.
#[derive(Clone, Debug, PartialEq)]
pub struct Grasp {
    pub object: usize,
    pub center: Point3<f64>,
    pub direction: Vector3<f64>,
    pub opening_m: f64,
    pub jaw_m: f64,
}

/// A grasp that survived the checks, with its image rectangle (x = column,
/// y = row; corners 0->1 along the opening, 1->2 along the jaw).
#[derive(Clone, Debug, PartialEq)]
pub struct Labelled {
    pub grasp: Grasp,
    pub corners: [[f64; 2]; 4],
    pub camera_depth_m: f64,
}

/// Why candidate grasps were left out.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq, Serialize, Deserialize)]
pub struct Dropped {
    pub outside_image: usize,
    pub occluded: usize,
    pub collision: usize,
}

/// Centres along a segment of `len` centred on 0 where a jaw of `jaw` fits.
fn along(len: f64, jaw: f64, max_n: usize) -> Vec<f64> {
    let half = (len - jaw) / 2.0 - END_MARGIN_M;
    if half < 0.0 {
        return if len >= 0.5 * jaw { vec![0.0] } else { vec![] };
    }
    let n = ((2.0 * half / STEP_M).floor() as usize + 1).clamp(1, max_n);
    if n == 1 {
        return vec![0.0];
    }
    (0..n)
        .map(|k| -half + 2.0 * half * k as f64 / (n - 1) as f64)
        .collect()
}

/// Opening for an object `width` wide, or `None` if the gripper cannot span it.
fn opening_for(width: f64, g: &Gripper) -> Option<f64> {
    (width + 2.0 * MIN_CLEAR_M <= g.max_opening_m).then(|| {
        (width + 2.0 * CLEAR_M)
            .min(g.max_opening_m)
            .max(g.min_opening_m)
    })
}

/// Every geometric candidate grasp of every object (before visibility checks).
pub fn candidates(scene: &Scene, g: &Gripper) -> Vec<Grasp> {
    let jaw = g.jaw_length_m;
    let mut out = Vec::new();
    for (k, obj) in scene.objects.iter().enumerate() {
        // (x, y) in the object frame, closing angle about Z, object width spanned.
        let mut local: Vec<(f64, f64, f64, f64)> = Vec::new();
        let [a, b, _] = obj.size;
        let half_pi = std::f64::consts::FRAC_PI_2;
        match (obj.kind, obj.standing) {
            (ObjectKind::Box | ObjectKind::Bar, _) => {
                local.extend(along(a, jaw, 5).into_iter().map(|x| (x, 0.0, half_pi, b)));
                local.extend(along(b, jaw, 2).into_iter().map(|y| (0.0, y, 0.0, a)));
            }
            (ObjectKind::Cylinder, true) => {
                local.extend((0..6).map(|i| (0.0, 0.0, i as f64 * std::f64::consts::PI / 6.0, a)));
            }
            (ObjectKind::Cylinder, false) => {
                local.extend(along(a, jaw, 5).into_iter().map(|x| (x, 0.0, half_pi, b)));
            }
            (ObjectKind::LShape, _) => {
                let w = obj.arm_width;
                let (x0, y0) = (-a / 2.0 + w, -b / 2.0 + w);
                let (xm, ym) = ((x0 + a / 2.0) / 2.0, (y0 + b / 2.0) / 2.0);
                local.extend(
                    along(a / 2.0 - x0, jaw, 3)
                        .into_iter()
                        .map(|x| (xm + x, w / 2.0 - b / 2.0, half_pi, w)),
                );
                local.extend(
                    along(b / 2.0 - y0, jaw, 3)
                        .into_iter()
                        .map(|y| (w / 2.0 - a / 2.0, ym + y, 0.0, w)),
                );
            }
        }
        let frame = obj.frame();
        for (x, y, angle, width) in local {
            let Some(opening) = opening_for(width, g) else {
                continue;
            };
            out.push(Grasp {
                object: k,
                center: frame * Point3::new(x, y, obj.top()),
                direction: frame.rotation * Vector3::new(angle.cos(), angle.sin(), 0.0),
                opening_m: opening,
                jaw_m: jaw,
            });
        }
    }
    out
}

/// The grasp's image rectangle: centred on the projected centre, long side the
/// projected opening, short side the projected jaw, at right angles in the image
/// (perspective makes the exact outline a slight trapezoid).
pub fn rectangle(rig: &CameraRig, g: &Grasp) -> Option<[[f64; 2]; 4]> {
    let e = Vector3::z().cross(&g.direction);
    let px = |p: Point3<f64>| rig.robot_to_pixel(&p).map(|q| Vector2::new(q.x, q.y));
    let pc = px(g.center)?;
    let a = px(g.center + g.direction * (g.opening_m / 2.0))?
        - px(g.center - g.direction * (g.opening_m / 2.0))?;
    let jw = (px(g.center + e * (g.jaw_m / 2.0))? - px(g.center - e * (g.jaw_m / 2.0))?).norm();
    let len = a.norm();
    if !(len > 1e-9 && jw > 1e-9) {
        return None;
    }
    let u = a / len;
    let n = Vector2::new(-u.y, u.x);
    let (hu, hn) = (u * len / 2.0, n * jw / 2.0);
    let c = [pc - hu - hn, pc + hu - hn, pc + hu + hn, pc - hu + hn];
    Some(c.map(|p| [p.x, p.y]))
}

/// Whether either open jaw pad would land on some object's footprint.
fn jaws_collide(scene: &Scene, g: &Grasp) -> bool {
    let d = g.direction.xy();
    let e = Vector2::new(-d.y, d.x);
    let c = g.center.coords.xy();
    let footprints: Vec<_> = scene.objects.iter().flat_map(|o| o.footprints()).collect();
    [-1.0, 1.0].iter().any(|&s| {
        (0..3).any(|i| {
            let off = s * (g.opening_m / 2.0 + PAD_M * i as f64 / 2.0);
            (0..5).any(|k| {
                let p = c + d * off + e * (g.jaw_m * (k as f64 / 4.0 - 0.5));
                footprints.iter().any(|f| f.contains(&p, PAD_GAP_M))
            })
        })
    })
}

/// Keeps the candidates whose rectangle lies in the image, whose jaws are
/// clear, and whose centre pixel sees the grasped surface.
pub fn label(
    scene: &Scene,
    rig: &CameraRig,
    r: &Rendered,
    cands: Vec<Grasp>,
) -> (Vec<Labelled>, Dropped) {
    let mut kept = Vec::new();
    let mut dropped = Dropped::default();
    let (w, h) = (r.width as f64, r.height as f64);
    let origin = Point3::from(rig.t_robot_camera.translation.vector);
    for g in cands {
        let inside =
            |p: &[f64; 2]| p[0] >= 0.0 && p[1] >= 0.0 && p[0] <= w - 1.0 && p[1] <= h - 1.0;
        let Some(corners) = rectangle(rig, &g).filter(|c| c.iter().all(inside)) else {
            dropped.outside_image += 1;
            continue;
        };
        if jaws_collide(scene, &g) {
            dropped.collision += 1;
            continue;
        }
        let (cu, cv) = (
            corners.iter().map(|p| p[0]).sum::<f64>() / 4.0,
            corners.iter().map(|p| p[1]).sum::<f64>() / 4.0,
        );
        let (col, row) = (cu.round() as usize, cv.round() as usize);
        let i = row * r.width + col;
        // Depth where this pixel's ray meets the horizontal plane of the grasp.
        let expected = rig
            .camera
            .ray(col as f64, row as f64)
            .map(|ray| rig.t_robot_camera.rotation * ray)
            .filter(|d| d.z.abs() > 1e-9)
            .map(|d| (g.center.z - origin.z) / d.z);
        let seen = r.label[i] == g.object as i32
            && expected.is_some_and(|t| (f64::from(r.clean_depth[i]) - t).abs() <= OCCLUSION_TOL_M);
        if !seen {
            dropped.occluded += 1;
            continue;
        }
        let camera_depth_m = rig.t_robot_camera.inverse_transform_point(&g.center).z;
        kept.push(Labelled {
            grasp: g,
            corners,
            camera_depth_m,
        });
    }
    (kept, dropped)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn along_spaces_grasps_inside_the_ends() {
        assert_eq!(along(0.008, 0.02, 5), Vec::<f64>::new());
        assert_eq!(along(0.02, 0.02, 5), vec![0.0]);
        let xs = along(0.12, 0.02, 5);
        assert_eq!(xs.len(), 5);
        assert!((xs[0] + 0.047).abs() < 1e-12 && (xs[4] - 0.047).abs() < 1e-12);
    }

    #[test]
    fn opening_respects_the_stroke() {
        let g = Gripper {
            max_opening_m: 0.085,
            jaw_length_m: 0.02,
            min_opening_m: 0.0,
        };
        assert_eq!(opening_for(0.08, &g), None);
        assert!((opening_for(0.03, &g).unwrap() - 0.054).abs() < 1e-12);
        assert!((opening_for(0.07, &g).unwrap() - 0.085).abs() < 1e-12);
    }
}
