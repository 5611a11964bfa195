//! Grasp-rectangle geometry the training pipeline needs, on plain corner arrays
//! `[[x, y]; 4]` (x = column, y = row) in the reference's corner order.
//!
//! Conventions follow the reference `GraspRectangle` (dougsm/ggcnn,
//! skumra/robotic-grasping): angle from the first edge, `length` = first edge
//! (the gripper opening), `width` = second edge, centre truncated to integers.

use crate::postprocess::PixelGrasp;

pub type Corners = [[f32; 2]; 4];

/// `(atan2(-dy, dx) + pi/2) mod pi - pi/2` of the first edge, in [-pi/2, pi/2).
pub fn angle(c: &Corners) -> f32 {
    use std::f64::consts::{FRAC_PI_2, PI};
    let dx = (c[1][0] - c[0][0]) as f64;
    let dy = (c[1][1] - c[0][1]) as f64;
    (((-dy).atan2(dx) + FRAC_PI_2).rem_euclid(PI) - FRAC_PI_2) as f32
}

/// Length of the first edge (the opening).
pub fn length(c: &Corners) -> f32 {
    (c[1][0] - c[0][0]).hypot(c[1][1] - c[0][1])
}

/// Length of the second edge (the jaw size).
pub fn width(c: &Corners) -> f32 {
    (c[2][0] - c[1][0]).hypot(c[2][1] - c[1][1])
}

/// Mean of the corners.
pub fn center(c: &Corners) -> [f32; 2] {
    let x = c.iter().map(|p| p[0]).sum::<f32>() / 4.0;
    let y = c.iter().map(|p| p[1]).sum::<f32>() / 4.0;
    [x, y]
}

/// Mean of the corners truncated toward zero (the reference's `astype(int)`).
pub fn center_int(c: &Corners) -> [f32; 2] {
    center(c).map(f32::trunc)
}

/// The rectangle as a [`PixelGrasp`] (float centre), for IoU and drawing.
pub fn to_grasp(c: &Corners) -> PixelGrasp {
    let [x, y] = center(c);
    PixelGrasp {
        center_x: x,
        center_y: y,
        angle_rad: angle(c),
        opening_px: length(c),
        jaw_px: width(c),
        quality: 1.0,
    }
}

/// The reference `compact_polygon_coords` rectangle: same (integer) centre, angle
/// and width, length times `factor` (1/3 in the references).
pub fn compact(c: &Corners, factor: f32) -> Corners {
    let [x, y] = center_int(c);
    PixelGrasp {
        center_x: x,
        center_y: y,
        angle_rad: angle(c),
        opening_px: length(c) * factor,
        jaw_px: width(c),
        quality: 1.0,
    }
    .corners()
}

/// Pixels `(row, col)` inside the polygon, `skimage.draw.polygon` style: a pixel
/// is in when its integer coordinates pass the half-open crossing test.
pub fn polygon_pixels(c: &Corners, shape: (usize, usize)) -> Vec<(usize, usize)> {
    let (h, w) = shape;
    let mut out = Vec::new();
    if h == 0 || w == 0 || c.iter().flatten().any(|v| !v.is_finite()) {
        return out;
    }
    let fold = |i: usize, f: fn(f32, f32) -> f32| c.iter().map(|p| p[i]).fold(c[0][i], f);
    let (min_x, max_x) = (fold(0, f32::min), fold(0, f32::max));
    let (min_y, max_y) = (fold(1, f32::min), fold(1, f32::max));
    if max_x < 0.0 || max_y < 0.0 {
        return out;
    }
    let r0 = min_y.max(0.0).floor() as usize;
    let r1 = (max_y.ceil() as usize).min(h - 1);
    let c0 = min_x.max(0.0).floor() as usize;
    let c1 = (max_x.ceil() as usize).min(w - 1);
    for r in r0..=r1 {
        for col in c0..=c1 {
            if inside(c, col as f64, r as f64) {
                out.push((r, col));
            }
        }
    }
    out
}

fn inside(c: &Corners, x: f64, y: f64) -> bool {
    let mut odd = false;
    let mut j = 3;
    for i in 0..4 {
        let (xi, yi) = (c[i][0] as f64, c[i][1] as f64);
        let (xj, yj) = (c[j][0] as f64, c[j][1] as f64);
        if ((yi <= y && y < yj) || (yj <= y && y < yi)) && x < (xj - xi) * (y - yi) / (yj - yi) + xi
        {
            odd = !odd;
        }
        j = i;
    }
    odd
}

/// Map every corner through `f` (rotation, offset, zoom).
pub fn map(c: &Corners, f: impl Fn(f32, f32) -> (f32, f32)) -> Corners {
    c.map(|[x, y]| {
        let (nx, ny) = f(x, y);
        [nx, ny]
    })
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn polygon_matches_skimage() {
        // python3 (scikit-image 0.26):
        //   from skimage.draw import polygon
        //   rr, cc = polygon([1.5, 1.5, 4.2, 4.2], [2.0, 6.5, 6.5, 2.0], (10, 10))
        //   sorted(zip(rr, cc)) -> rows 2..4 x cols 2..6 (15 pixels)
        let c: Corners = [[2.0, 1.5], [6.5, 1.5], [6.5, 4.2], [2.0, 4.2]];
        let px = polygon_pixels(&c, (10, 10));
        let want: Vec<(usize, usize)> =
            (2..=4).flat_map(|r| (2..=6).map(move |c| (r, c))).collect();
        assert_eq!(px, want);
        assert!(polygon_pixels(&c, (3, 4))
            .iter()
            .all(|&(r, c)| r < 3 && c < 4));
    }

    #[test]
    fn rect_measures_follow_reference() {
        // Opening along +x (first edge) of 30 px, jaw 10 px: angle 0.
        let c: Corners = [[10.0, 20.0], [40.0, 20.0], [40.0, 30.0], [10.0, 30.0]];
        assert_eq!(length(&c), 30.0);
        assert_eq!(width(&c), 10.0);
        assert!(angle(&c).abs() < 1e-6);
        assert_eq!(center(&c), [25.0, 25.0]);
        let k = compact(&c, 1.0 / 3.0);
        assert!((length(&k) - 10.0).abs() < 1e-4 && (width(&k) - 10.0).abs() < 1e-4);
        // The first edge pointing up in the image (-y) is +pi/2 -> folded to -pi/2.
        let up: Corners = [[10.0, 40.0], [10.0, 10.0], [20.0, 10.0], [20.0, 40.0]];
        assert!((angle(&up) + std::f32::consts::FRAC_PI_2).abs() < 1e-6);
    }
}
