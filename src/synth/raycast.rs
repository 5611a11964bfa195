//! Ray-primitive intersection in the robot frame. Rays are `o + t d` with `d`
//! the camera ray `(x, y, 1)` rotated into the robot frame, so `t` is the
//! camera-z depth a depth sensor reports.

use nalgebra::{Point3, Vector3};

use super::scene::{Part, Scene, Shape};

/// Hits closer than this are the surface the ray starts on.
const T_MIN: f64 = 1e-7;

#[derive(Clone, Copy, Debug, PartialEq)]
pub enum Target {
    Table,
    Object(usize),
}

#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Hit {
    pub t: f64,
    /// Unit outward normal, robot frame.
    pub normal: Vector3<f64>,
    pub target: Target,
}

/// Nearest entry of the ray into `shape` (local frame), with the local normal.
/// Rays starting inside a primitive see nothing of it.
pub fn intersect_shape(
    shape: &Shape,
    o: &Point3<f64>,
    d: &Vector3<f64>,
) -> Option<(f64, Vector3<f64>)> {
    match *shape {
        Shape::Box { half } => {
            let (mut t_near, mut t_far, mut axis) = (f64::NEG_INFINITY, f64::INFINITY, 0usize);
            for i in 0..3 {
                if d[i].abs() < 1e-15 {
                    if o[i].abs() > half[i] {
                        return None;
                    }
                    continue;
                }
                let (a, b) = ((-half[i] - o[i]) / d[i], (half[i] - o[i]) / d[i]);
                let (lo, hi) = if a < b { (a, b) } else { (b, a) };
                if lo > t_near {
                    t_near = lo;
                    axis = i;
                }
                t_far = t_far.min(hi);
            }
            if t_near > t_far || t_near <= T_MIN {
                return None;
            }
            let mut n = Vector3::zeros();
            n[axis] = -d[axis].signum();
            Some((t_near, n))
        }
        Shape::Cylinder {
            radius,
            half_length,
        } => {
            let mut best: Option<(f64, Vector3<f64>)> = None;
            let mut take = |t: f64, n: Vector3<f64>| {
                if t > T_MIN && best.is_none_or(|(bt, _)| t < bt) {
                    best = Some((t, n));
                }
            };
            let a = d.x * d.x + d.y * d.y;
            if a > 1e-18 {
                let b = o.x * d.x + o.y * d.y;
                let c = o.x * o.x + o.y * o.y - radius * radius;
                let disc = b * b - a * c;
                if disc >= 0.0 {
                    let t = (-b - disc.sqrt()) / a;
                    let z = o.z + t * d.z;
                    if z.abs() <= half_length && c > 0.0 {
                        let p = o + d * t;
                        take(t, Vector3::new(p.x, p.y, 0.0) / radius);
                    }
                }
            }
            if d.z.abs() > 1e-15 {
                for s in [-1.0, 1.0] {
                    if o.z * s > half_length {
                        let t = (s * half_length - o.z) / d.z;
                        let p = o + d * t;
                        if p.x * p.x + p.y * p.y <= radius * radius {
                            take(t, Vector3::new(0.0, 0.0, s));
                        }
                    }
                }
            }
            best
        }
    }
}

/// Ray against one placed part (cheap bounding-sphere rejection first).
fn intersect_part(part: &Part, o: &Point3<f64>, d: &Vector3<f64>) -> Option<(f64, Vector3<f64>)> {
    let c = Point3::from(part.pose.translation.vector);
    let r = part.bounding_radius();
    let oc = c - o;
    let dd = d.norm_squared();
    let along = oc.dot(d);
    if oc.norm_squared() - along * along / dd > r * r {
        return None;
    }
    let ol = part.pose.inverse_transform_point(o);
    let dl = part.pose.inverse_transform_vector(d);
    intersect_shape(&part.shape, &ol, &dl).map(|(t, n)| (t, part.pose.rotation * n))
}

impl Scene {
    /// Nearest surface along the ray: table plane z = 0 or an object part.
    pub fn cast(&self, o: &Point3<f64>, d: &Vector3<f64>) -> Option<Hit> {
        let mut best: Option<Hit> = None;
        if d.z < 0.0 && o.z > 0.0 {
            best = Some(Hit {
                t: -o.z / d.z,
                normal: Vector3::z(),
                target: Target::Table,
            });
        }
        for (i, obj) in self.objects.iter().enumerate() {
            for part in &obj.parts {
                if let Some((t, n)) = intersect_part(part, o, d) {
                    if best.is_none_or(|b| t < b.t) {
                        best = Some(Hit {
                            t,
                            normal: n,
                            target: Target::Object(i),
                        });
                    }
                }
            }
        }
        best
    }

    /// Whether any object blocks the ray (for shadows; the table cannot).
    pub fn blocked(&self, o: &Point3<f64>, d: &Vector3<f64>) -> bool {
        self.objects
            .iter()
            .flat_map(|obj| &obj.parts)
            .any(|p| intersect_part(p, o, d).is_some())
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn box_from_above_hits_its_top() {
        let s = Shape::Box {
            half: Vector3::new(0.1, 0.05, 0.02),
        };
        let (t, n) = intersect_shape(
            &s,
            &Point3::new(0.01, 0.0, 1.0),
            &Vector3::new(0.0, 0.0, -1.0),
        )
        .unwrap();
        assert!((t - 0.98).abs() < 1e-12 && n == Vector3::z());
        assert!(intersect_shape(
            &s,
            &Point3::new(0.2, 0.0, 1.0),
            &Vector3::new(0.0, 0.0, -1.0)
        )
        .is_none());
    }

    #[test]
    fn cylinder_side_and_cap() {
        let s = Shape::Cylinder {
            radius: 0.03,
            half_length: 0.05,
        };
        let (t, n) = intersect_shape(
            &s,
            &Point3::new(1.0, 0.0, 0.0),
            &Vector3::new(-1.0, 0.0, 0.0),
        )
        .unwrap();
        assert!((t - 0.97).abs() < 1e-12 && (n - Vector3::x()).norm() < 1e-12);
        let (t, n) = intersect_shape(
            &s,
            &Point3::new(0.0, 0.01, 0.5),
            &Vector3::new(0.0, 0.0, -2.0),
        )
        .unwrap();
        assert!((t - 0.225).abs() < 1e-12 && n == Vector3::z());
        assert!(intersect_shape(
            &s,
            &Point3::new(0.0, 0.04, 0.5),
            &Vector3::new(0.0, 0.0, -1.0)
        )
        .is_none());
    }
}
