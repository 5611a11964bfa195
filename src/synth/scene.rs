//! Scene content: a table plane at z = 0 of the robot frame (Z up) and a few
//! graspable primitives placed on it without interpenetration.

use nalgebra::{Isometry3, Point3, Translation3, UnitQuaternion, Vector2, Vector3};
use serde::{Deserialize, Serialize};

use crate::rng::Rng;

#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum ObjectKind {
    Box,
    Bar,
    Cylinder,
    LShape,
}

/// A primitive in its own frame: boxes centred on the origin, cylinders along
/// local z, centred on the origin.
#[derive(Clone, Copy, Debug, PartialEq)]
pub enum Shape {
    Box { half: Vector3<f64> },
    Cylinder { radius: f64, half_length: f64 },
}

#[derive(Clone, Debug, PartialEq)]
pub struct Part {
    pub shape: Shape,
    /// Part frame -> robot frame.
    pub pose: Isometry3<f64>,
}

/// Sizes in metres. Box and bar: `[length along local x, width along local y,
/// height]`; cylinder: `[diameter, diameter, height]` standing or `[length,
/// diameter, diameter]` lying (axis along local x); L-shape: `[arm a along
/// local x, arm b along local y, height]` with both arms `arm_width` wide.
#[derive(Clone, Debug, PartialEq)]
pub struct Object {
    pub kind: ObjectKind,
    /// Cylinders: axis vertical. Boxes: which sampled dimension is vertical is in `face`.
    pub standing: bool,
    pub face: u8,
    /// Footprint centre on the table (robot x, y).
    pub position: [f64; 2],
    pub yaw: f64,
    pub size: [f64; 3],
    pub arm_width: f64,
    /// Linear RGB reflectance in [0, 1].
    pub albedo: [f64; 3],
    pub parts: Vec<Part>,
}

/// What [`sample_shape`] draws: kind, standing, resting face, sizes, arm width.
pub type ShapeDraw = (ObjectKind, bool, u8, [f64; 3], f64);

/// A part's shadow on the table, for placement and jaw clearance.
#[derive(Clone, Copy, Debug, PartialEq)]
pub enum Footprint {
    /// `axis` is the unit direction of the first half extent.
    Rect {
        c: Vector2<f64>,
        axis: Vector2<f64>,
        half: [f64; 2],
    },
    Circle {
        c: Vector2<f64>,
        r: f64,
    },
}

#[derive(Clone, Debug, PartialEq)]
pub struct Scene {
    pub objects: Vec<Object>,
    pub table_albedo: [f64; 3],
    /// Unit vector towards the (directional) light.
    pub light_dir: Vector3<f64>,
    pub ambient: f64,
}

impl Object {
    /// Builds the parts of `kind` from its sizes and pose.
    #[allow(clippy::too_many_arguments)]
    pub fn new(
        kind: ObjectKind,
        standing: bool,
        face: u8,
        position: [f64; 2],
        yaw: f64,
        size: [f64; 3],
        arm_width: f64,
        albedo: [f64; 3],
    ) -> Object {
        let world = Isometry3::from_parts(
            Translation3::new(position[0], position[1], 0.0),
            UnitQuaternion::from_axis_angle(&Vector3::z_axis(), yaw),
        );
        let cuboid = |c: [f64; 3], h: [f64; 3]| Part {
            shape: Shape::Box {
                half: Vector3::from(h),
            },
            pose: world * Isometry3::translation(c[0], c[1], c[2]),
        };
        let [a, b, c] = size;
        let parts = match kind {
            ObjectKind::Box | ObjectKind::Bar => {
                vec![cuboid([0.0, 0.0, c / 2.0], [a / 2.0, b / 2.0, c / 2.0])]
            }
            ObjectKind::Cylinder if standing => vec![Part {
                shape: Shape::Cylinder {
                    radius: a / 2.0,
                    half_length: c / 2.0,
                },
                pose: world * Isometry3::translation(0.0, 0.0, c / 2.0),
            }],
            ObjectKind::Cylinder => {
                // Local z (the cylinder axis) turned onto the object's x axis.
                let lie = UnitQuaternion::from_axis_angle(
                    &Vector3::y_axis(),
                    std::f64::consts::FRAC_PI_2,
                );
                vec![Part {
                    shape: Shape::Cylinder {
                        radius: b / 2.0,
                        half_length: a / 2.0,
                    },
                    pose: world * Isometry3::from_parts(Translation3::new(0.0, 0.0, b / 2.0), lie),
                }]
            }
            ObjectKind::LShape => {
                let w = arm_width;
                // Arm a spans x in [-a/2, a/2] at the low-y edge; arm b rises from its
                // low-x end, the corner square belonging to arm a, so parts never overlap.
                vec![
                    cuboid(
                        [0.0, w / 2.0 - b / 2.0, c / 2.0],
                        [a / 2.0, w / 2.0, c / 2.0],
                    ),
                    cuboid(
                        [w / 2.0 - a / 2.0, w / 2.0, c / 2.0],
                        [w / 2.0, (b - w) / 2.0, c / 2.0],
                    ),
                ]
            }
        };
        Object {
            kind,
            standing,
            face,
            position,
            yaw,
            size,
            arm_width,
            albedo,
            parts,
        }
    }

    /// Height of the top surface (the top line of a lying cylinder).
    pub fn top(&self) -> f64 {
        match (self.kind, self.standing) {
            (ObjectKind::Cylinder, false) => self.size[1],
            _ => self.size[2],
        }
    }

    /// Object frame (footprint centre, yaw) -> robot frame.
    pub fn frame(&self) -> Isometry3<f64> {
        Isometry3::from_parts(
            Translation3::new(self.position[0], self.position[1], 0.0),
            UnitQuaternion::from_axis_angle(&Vector3::z_axis(), self.yaw),
        )
    }

    pub fn footprints(&self) -> Vec<Footprint> {
        self.parts.iter().map(Part::footprint).collect()
    }
}

impl Part {
    pub fn footprint(&self) -> Footprint {
        let c = self.pose.translation.vector.xy();
        let flat = |v: Vector3<f64>| {
            let f = v.xy();
            let n = f.norm();
            if n > 1e-12 {
                f / n
            } else {
                Vector2::x()
            }
        };
        match self.shape {
            Shape::Box { half } => Footprint::Rect {
                c,
                axis: flat(self.pose.rotation * Vector3::x()),
                half: [half.x, half.y],
            },
            Shape::Cylinder {
                radius,
                half_length,
            } => {
                let axis = self.pose.rotation * Vector3::z();
                if axis.z.abs() > 0.5 {
                    Footprint::Circle { c, r: radius }
                } else {
                    Footprint::Rect {
                        c,
                        axis: flat(axis),
                        half: [half_length, radius],
                    }
                }
            }
        }
    }

    /// Radius of a sphere around the part origin that contains the part.
    pub fn bounding_radius(&self) -> f64 {
        match self.shape {
            Shape::Box { half } => half.norm(),
            Shape::Cylinder {
                radius,
                half_length,
            } => radius.hypot(half_length),
        }
    }
}

impl Footprint {
    /// Whether `p` lies within `inflate` metres of the footprint.
    pub fn contains(&self, p: &Vector2<f64>, inflate: f64) -> bool {
        match *self {
            Footprint::Circle { c, r } => (p - c).norm() <= r + inflate,
            Footprint::Rect { c, axis, half } => {
                let d = p - c;
                let perp = Vector2::new(-axis.y, axis.x);
                d.dot(&axis).abs() <= half[0] + inflate && d.dot(&perp).abs() <= half[1] + inflate
            }
        }
    }

    /// Oriented-rectangle form (circles become their axis-aligned square), for placement.
    fn rect(&self) -> (Vector2<f64>, Vector2<f64>, [f64; 2]) {
        match *self {
            Footprint::Rect { c, axis, half } => (c, axis, half),
            Footprint::Circle { c, r } => (c, Vector2::x(), [r, r]),
        }
    }

    /// Separating-axis test of the two rectangles, each grown by `gap / 2`.
    pub fn overlaps(&self, other: &Footprint, gap: f64) -> bool {
        let (ca, aa, ha) = self.rect();
        let (cb, ab, hb) = other.rect();
        let axes = [aa, Vector2::new(-aa.y, aa.x), ab, Vector2::new(-ab.y, ab.x)];
        let radius = |a: &Vector2<f64>, h: &[f64; 2], n: &Vector2<f64>| {
            let p = Vector2::new(-a.y, a.x);
            h[0] * a.dot(n).abs() + h[1] * p.dot(n).abs() + gap / 2.0
        };
        axes.iter()
            .all(|n| (cb - ca).dot(n).abs() <= radius(&aa, &ha, n) + radius(&ab, &hb, n))
    }
}

/// Linear RGB from hue in [0, 1), saturation and value.
pub fn hsv(h: f64, s: f64, v: f64) -> [f64; 3] {
    let k = |n: f64| {
        let k = (n + h * 6.0) % 6.0;
        v - v * s * k.min(4.0 - k).clamp(0.0, 1.0)
    };
    [k(5.0), k(3.0), k(1.0)]
}

/// Samples the kind and sizes of one object whose narrowest graspable extent
/// leaves `clear` metres either side inside a gripper of `max_opening`.
pub fn sample_shape(rng: &mut Rng, max_opening: f64, clear: f64) -> ShapeDraw {
    let g = (max_opening - 2.0 * clear).max(0.008);
    let narrow = |rng: &mut Rng, lo: f64, hi: f64| rng.uniform_in(lo.min(0.6 * g), hi.min(g));
    let pick = rng.uniform();
    if pick < 0.3 {
        // Three dimensions, then a resting face whose horizontal extents stay graspable.
        let dims = [
            narrow(rng, 0.02, 0.07),
            rng.uniform_in(0.03, 0.13),
            rng.uniform_in(0.025, 0.10),
        ];
        let mut face = rng.below_mod(3) as usize;
        let horiz = |f: usize| {
            let h: Vec<f64> = (0..3).filter(|&i| i != f).map(|i| dims[i]).collect();
            (h[0].max(h[1]), h[0].min(h[1]))
        };
        if horiz(face).1 > g {
            // Lying on a side that keeps the (always graspable) first dimension horizontal.
            face = 1 + rng.below_mod(2) as usize;
        }
        let (long, short) = horiz(face);
        (
            ObjectKind::Box,
            true,
            face as u8,
            [long, short, dims[face]],
            0.0,
        )
    } else if pick < 0.5 {
        let size = [
            rng.uniform_in(0.10, 0.22),
            narrow(rng, 0.012, 0.035),
            rng.uniform_in(0.01, 0.035),
        ];
        (ObjectKind::Bar, true, 0, size, 0.0)
    } else if pick < 0.8 {
        if rng.chance(0.55) {
            let d = narrow(rng, 0.025, 0.075);
            (
                ObjectKind::Cylinder,
                true,
                0,
                [d, d, rng.uniform_in(0.03, 0.15)],
                0.0,
            )
        } else {
            let d = narrow(rng, 0.02, 0.06);
            (
                ObjectKind::Cylinder,
                false,
                0,
                [rng.uniform_in(0.06, 0.20), d, d],
                0.0,
            )
        }
    } else {
        let w = narrow(rng, 0.015, 0.04);
        let size = [
            rng.uniform_in(0.06, 0.15),
            rng.uniform_in(0.05, 0.13).max(w + 0.01),
            rng.uniform_in(0.015, 0.05),
        ];
        (ObjectKind::LShape, true, 0, size, w)
    }
}

/// Places up to `n` objects around `cluster` (robot x, y) within `spread`
/// metres, rejecting footprints closer than `gap` to an earlier object, and
/// keeping each centre where `visible` says the camera sees it.
pub fn place_objects(
    rng: &mut Rng,
    n: usize,
    cluster: [f64; 2],
    spread: f64,
    gap: f64,
    shape: &mut dyn FnMut(&mut Rng) -> ShapeDraw,
    visible: &dyn Fn(&Point3<f64>) -> bool,
) -> Vec<Object> {
    let mut placed: Vec<Object> = Vec::with_capacity(n);
    for _ in 0..n {
        for _attempt in 0..80 {
            let (kind, standing, face, size, arm) = shape(rng);
            let r = spread * rng.uniform().sqrt();
            let phi = rng.uniform_in(0.0, std::f64::consts::TAU);
            let pos = [cluster[0] + r * phi.cos(), cluster[1] + r * phi.sin()];
            let yaw = rng.uniform_in(-std::f64::consts::PI, std::f64::consts::PI);
            let h = rng.uniform();
            let albedo = hsv(h, rng.uniform_in(0.25, 0.9), rng.uniform_in(0.3, 0.95));
            let obj = Object::new(kind, standing, face, pos, yaw, size, arm, albedo);
            if !visible(&Point3::new(pos[0], pos[1], obj.top())) {
                continue;
            }
            let fp = obj.footprints();
            let clash = placed
                .iter()
                .flat_map(|o| o.footprints())
                .any(|other| fp.iter().any(|f| f.overlaps(&other, gap)));
            if !clash {
                placed.push(obj);
                break;
            }
        }
    }
    placed
}
