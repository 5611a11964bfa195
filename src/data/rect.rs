//! Grasp rectangles as the datasets store them: four corners in file order.
//!
//! Conventions follow the reference `GraspRectangle` / `Grasp` classes of
//! dougsm/ggcnn and skumra/robotic-grasping, which keep corners as (row, col);
//! here they are (x = col, y = row). The first edge (corner 0 -> 1) runs along the
//! gripper's closing direction: its length is the opening, the second edge the jaw.

use serde::{Deserialize, Serialize};

/// A grasp rectangle in image pixels; `corners[i] = [x, y]`.
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
pub struct GraspRect {
    pub corners: [[f32; 2]; 4],
}

/// `(a + pi/2) mod pi - pi/2` with numpy's floor-mod, computed in f64.
pub(crate) fn wrap_half_pi(a: f64) -> f64 {
    use std::f64::consts::{FRAC_PI_2, PI};
    (a + FRAC_PI_2).rem_euclid(PI) - FRAC_PI_2
}

impl GraspRect {
    pub fn new(corners: [[f32; 2]; 4]) -> GraspRect {
        GraspRect { corners }
    }

    /// The reference `Grasp(center=(cy, cx), angle, length, width).as_gr`: `angle`
    /// counter-clockwise as seen in the image (rows down), `length` along the
    /// closing direction, `width` across it. Computed in f64.
    pub fn from_center(cx: f32, cy: f32, angle_rad: f32, length: f32, width: f32) -> GraspRect {
        let (cx, cy, a) = (cx as f64, cy as f64, angle_rad as f64);
        let (xo, yo) = (a.cos(), a.sin());
        let (hl, hw) = (length as f64 / 2.0, width as f64 / 2.0);
        let (x1, y1) = (cx - hl * xo, cy + hl * yo);
        let (x2, y2) = (cx + hl * xo, cy - hl * yo);
        let c = [
            [x1 - hw * yo, y1 - hw * xo],
            [x2 - hw * yo, y2 - hw * xo],
            [x2 + hw * yo, y2 + hw * xo],
            [x1 + hw * yo, y1 + hw * xo],
        ];
        GraspRect {
            corners: c.map(|[x, y]| [x as f32, y as f32]),
        }
    }

    fn edge(&self, i: usize) -> (f64, f64) {
        let (a, b) = (self.corners[i], self.corners[i + 1]);
        ((b[0] - a[0]) as f64, (b[1] - a[1]) as f64)
    }

    /// Mean of the corners, (x, y). The reference `GraspRectangle.center` truncates
    /// this to integers (`astype(int)`); see [`GraspRect::center_trunc`].
    pub fn center(&self) -> [f32; 2] {
        let sx: f64 = self.corners.iter().map(|c| c[0] as f64).sum();
        let sy: f64 = self.corners.iter().map(|c| c[1] as f64).sum();
        [(sx / 4.0) as f32, (sy / 4.0) as f32]
    }

    /// The reference's integer centre: the corner mean truncated toward zero.
    pub fn center_trunc(&self) -> [f32; 2] {
        self.center().map(f32::trunc)
    }

    /// Angle of the first edge, in [-pi/2, pi/2): the reference
    /// `(atan2(-dy, dx) + pi/2) % pi - pi/2` with dy along rows.
    pub fn angle(&self) -> f32 {
        let (dx, dy) = self.edge(0);
        wrap_half_pi((-dy).atan2(dx)) as f32
    }

    /// Length of the first edge (the opening).
    pub fn length(&self) -> f32 {
        let (dx, dy) = self.edge(0);
        (dx * dx + dy * dy).sqrt() as f32
    }

    /// Length of the second edge (the jaw).
    pub fn width(&self) -> f32 {
        let (dx, dy) = self.edge(1);
        (dx * dx + dy * dy).sqrt() as f32
    }

    /// Shifts every corner by (dx, dy) pixels.
    pub fn offset(&mut self, dx: f32, dy: f32) {
        for c in &mut self.corners {
            c[0] += dx;
            c[1] += dy;
        }
    }

    /// Rotates by `angle_rad` about `center` = [x, y], counter-clockwise as seen in
    /// the image, matching the reference `GraspRectangle.rotate` (which rotates
    /// (row, col) by the matrix of `-angle`), so a rectangle follows an image turned
    /// by skimage `rotate(img, degrees(angle))`. The reference then truncates to
    /// integers; call [`GraspRect::trunc`] afterwards for that.
    pub fn rotate(&mut self, angle_rad: f32, center: [f32; 2]) {
        let a = angle_rad as f64;
        let (s, co) = (a.sin(), a.cos());
        let (cx, cy) = (center[0] as f64, center[1] as f64);
        for c in &mut self.corners {
            let (dx, dy) = (c[0] as f64 - cx, c[1] as f64 - cy);
            let y = co * dy - s * dx + cy;
            let x = s * dy + co * dx + cx;
            *c = [x as f32, y as f32];
        }
    }

    /// Multiplies every coordinate by `f` (the reference `scale`, used when an image
    /// is resized by `f`).
    pub fn scale(&mut self, f: f32) {
        for c in &mut self.corners {
            c[0] *= f;
            c[1] *= f;
        }
    }

    /// The reference `zoom(factor, center)`: `(p - c) / factor + c`, for an image
    /// zoomed in by `factor` about `center` = [x, y] (the reference truncates after).
    pub fn zoom(&mut self, factor: f32, center: [f32; 2]) {
        let f = factor as f64;
        for c in &mut self.corners {
            for k in 0..2 {
                let v = (c[k] as f64 - center[k] as f64) / f + center[k] as f64;
                c[k] = v as f32;
            }
        }
    }

    /// Truncates the corners toward zero, as the reference's `astype(int)` after
    /// `rotate` / `zoom`.
    pub fn trunc(&mut self) {
        for c in &mut self.corners {
            c[0] = c[0].trunc();
            c[1] = c[1].trunc();
        }
    }

    /// The reference `compact_polygon_coords` rectangle: same (integer) centre, angle
    /// and width, length times `length_factor` (the training targets use 1/3).
    pub fn compact(&self, length_factor: f32) -> GraspRect {
        let [cx, cy] = self.center_trunc();
        GraspRect::from_center(
            cx,
            cy,
            self.angle(),
            self.length() * length_factor,
            self.width(),
        )
    }

    /// Pixels (row, col) whose centres lie inside or on the boundary of the
    /// rectangle, clipped to `shape` = (height, width), row-major order:
    /// scikit-image (>= 0.18) `draw.polygon(rows, cols, shape)`.
    pub fn polygon_pixels(&self, shape: (usize, usize)) -> Vec<(usize, usize)> {
        polygon_pixels(&self.corners, shape)
    }
}

/// Where a point lies relative to a polygon (O'Rourke's two-sided ray crossing):
/// counting crossings of the rays to the right and to the left separately tells a
/// point on an edge (the parities differ) from one inside. Vertices are matched
/// within 1e-12, as skimage does.
fn point_in_polygon(xs: &[f64], ys: &[f64], x: f64, y: f64) -> bool {
    const EPS: f64 = 1e-12;
    let n = xs.len();
    let (mut x1, mut y1) = (xs[n - 1] - x, ys[n - 1] - y);
    let (mut right, mut left) = (0u32, 0u32);
    for i in 0..n {
        let (x0, y0) = (xs[i] - x, ys[i] - y);
        if x0.abs() < EPS && y0.abs() < EPS {
            return true;
        }
        if (y0 > 0.0) != (y1 > 0.0) && (x0 * y1 - x1 * y0) / (y1 - y0) > 0.0 {
            right += 1;
        }
        if (y0 < 0.0) != (y1 < 0.0) && (x0 * y1 - x1 * y0) / (y1 - y0) < 0.0 {
            left += 1;
        }
        x1 = x0;
        y1 = y0;
    }
    // Different parities: on an edge. Odd right crossings: inside.
    right % 2 != left % 2 || right % 2 == 1
}

/// skimage `draw.polygon` on corners [x, y] (computed in f64): every pixel of the
/// clipped bounding box is tested, rows outer, columns inner.
pub(crate) fn polygon_pixels(corners: &[[f32; 2]], shape: (usize, usize)) -> Vec<(usize, usize)> {
    let xs: Vec<f64> = corners.iter().map(|c| c[0] as f64).collect();
    let ys: Vec<f64> = corners.iter().map(|c| c[1] as f64).collect();
    let mut out = Vec::new();
    if xs.is_empty() || shape.0 == 0 || shape.1 == 0 || xs.iter().chain(&ys).any(|v| !v.is_finite())
    {
        return out;
    }
    let range = |v: &[f64], n: usize| -> Option<(usize, usize)> {
        let lo = v.iter().copied().fold(f64::INFINITY, f64::min).max(0.0);
        let hi = v.iter().copied().fold(f64::NEG_INFINITY, f64::max).ceil();
        if hi < 0.0 {
            return None;
        }
        let hi = (hi as usize).min(n - 1);
        let lo = lo as usize;
        (lo <= hi).then_some((lo, hi))
    };
    let (Some((r0, r1)), Some((c0, c1))) = (range(&ys, shape.0), range(&xs, shape.1)) else {
        return out;
    };
    for r in r0..=r1 {
        for c in c0..=c1 {
            if point_in_polygon(&xs, &ys, c as f64, r as f64) {
                out.push((r, c));
            }
        }
    }
    out
}

#[cfg(test)]
#[path = "rect_tests.rs"]
mod tests;
