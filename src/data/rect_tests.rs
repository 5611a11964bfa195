//! Numbers from tools/rect_cases.py (skimage 0.26 `draw.polygon`, numpy).

use super::*;

/// Reference (row, col) corners -> GraspRect.
fn from_rc(rc: [[f32; 2]; 4]) -> GraspRect {
    GraspRect::new(rc.map(|[r, c]| [c, r]))
}

fn close(a: f32, b: f64) -> bool {
    (a as f64 - b).abs() < 1e-5
}

#[test]
fn integer_rectangle_pixels_match_skimage() {
    // a = [[3, 2], [1, 8], [5, 10], [7, 4]] (row, col); polygon(a[:,0], a[:,1], (9, 12))
    let a = from_rc([[3.0, 2.0], [1.0, 8.0], [5.0, 10.0], [7.0, 4.0]]);
    let want = vec![
        (1, 8),
        (2, 5),
        (2, 6),
        (2, 7),
        (2, 8),
        (3, 2),
        (3, 3),
        (3, 4),
        (3, 5),
        (3, 6),
        (3, 7),
        (3, 8),
        (3, 9),
        (4, 3),
        (4, 4),
        (4, 5),
        (4, 6),
        (4, 7),
        (4, 8),
        (4, 9),
        (5, 3),
        (5, 4),
        (5, 5),
        (5, 6),
        (5, 7),
        (5, 8),
        (5, 9),
        (5, 10),
        (6, 4),
        (6, 5),
        (6, 6),
        (6, 7),
        (7, 4),
    ];
    assert_eq!(a.polygon_pixels((9, 12)), want);
    // Clipping to a smaller shape keeps exactly the pixels inside it.
    let clipped: Vec<_> = want.into_iter().filter(|&(r, c)| r < 4 && c < 6).collect();
    assert_eq!(a.polygon_pixels((4, 6)), clipped);
}

#[test]
fn negative_coordinates_are_clipped() {
    // b = [[-2.5, -1.2], [-2.5, 3.7], [2.2, 3.7], [2.2, -1.2]]; polygon(..., (4, 3))
    let b = from_rc([[-2.5, -1.2], [-2.5, 3.7], [2.2, 3.7], [2.2, -1.2]]);
    let want: Vec<(usize, usize)> = (0..3).flat_map(|r| (0..3).map(move |c| (r, c))).collect();
    assert_eq!(b.polygon_pixels((4, 3)), want);
    // Entirely above / left of the image: nothing.
    let mut off = b;
    off.offset(-10.0, 0.0);
    assert!(off.polygon_pixels((4, 3)).is_empty());
    assert!(b.polygon_pixels((0, 3)).is_empty());
}

#[test]
fn from_center_rotated_rectangle() {
    // g = as_gr(cy=10, cx=12, angle=0.7, L=12, W=5); polygon(g[:,0], g[:,1], (20, 20))
    //   -> 61 pixels, first (5,15) (6,13) (6,14) (6,15); sum rows 610, sum cols 732
    let g = GraspRect::from_center(12.0, 10.0, 0.7, 12.0, 5.0);
    let px = g.polygon_pixels((20, 20));
    assert_eq!(px.len(), 61);
    assert_eq!(&px[..4], &[(5, 15), (6, 13), (6, 14), (6, 15)]);
    assert_eq!(px.iter().map(|p| p.0).sum::<usize>(), 610);
    assert_eq!(px.iter().map(|p| p.1).sum::<usize>(), 732);
    assert!(close(g.angle(), 0.7));
    assert!(close(g.length(), 12.0) && close(g.width(), 5.0));
    let [cx, cy] = g.center();
    assert!(close(cx, 12.0) && close(cy, 10.0));
}

#[test]
fn angle_length_width_and_compact_follow_the_reference() {
    // dx = 6, dy = -2 (rows): angle = (arctan2(2, 6) + pi/2) % pi - pi/2 = 0.32175055439664213
    // length sqrt(40) = 6.324555320336759, width sqrt(20) = 4.47213595499958, centre (4, 6)
    let a = from_rc([[3.0, 2.0], [1.0, 8.0], [5.0, 10.0], [7.0, 4.0]]);
    assert!(close(a.angle(), 0.32175055439664213));
    assert!(close(a.length(), 6.324555320336759));
    assert!(close(a.width(), 4.47213595499958));
    assert_eq!(a.center(), [6.0, 4.0]);
    // compact_polygon_coords((9, 12))
    let want = vec![
        (2, 5),
        (2, 6),
        (3, 5),
        (3, 6),
        (4, 5),
        (4, 6),
        (4, 7),
        (5, 6),
        (5, 7),
        (6, 6),
        (6, 7),
    ];
    assert_eq!(a.compact(1.0 / 3.0).polygon_pixels((9, 12)), want);
}

#[test]
fn angle_wraps_into_half_open_range() {
    use std::f32::consts::FRAC_PI_2;
    // First edge pointing left (dx < 0, dy = 0) is the same grasp as pointing right.
    let r = GraspRect::new([[10.0, 5.0], [0.0, 5.0], [0.0, 8.0], [10.0, 8.0]]);
    assert_eq!(r.angle(), 0.0);
    // Vertical edges give -pi/2 whichever way they point.
    let up = GraspRect::new([[0.0, 10.0], [0.0, 0.0], [3.0, 0.0], [3.0, 10.0]]);
    let down = GraspRect::new([[0.0, 0.0], [0.0, 10.0], [3.0, 10.0], [3.0, 0.0]]);
    assert!((up.angle() + FRAC_PI_2).abs() < 1e-6);
    assert!((down.angle() + FRAC_PI_2).abs() < 1e-6);
    // Angles beyond pi/2 fold back.
    let g = GraspRect::from_center(0.0, 0.0, 2.0, 10.0, 4.0);
    assert!(close(g.angle(), 2.0 - std::f64::consts::PI));
}

#[test]
fn transforms() {
    let base = GraspRect::from_center(50.0, 40.0, 0.3, 20.0, 10.0);
    // Rotation about its own centre changes only the angle, counter-clockwise in the image.
    let mut r = base;
    r.rotate(0.2, base.center());
    assert!(close(r.angle(), 0.5));
    assert!(close(r.length(), 20.0));
    let [cx, cy] = r.center();
    assert!((cx - 50.0).abs() < 1e-4 && (cy - 40.0).abs() < 1e-4);
    // A point right of the rotation centre moves up (rows decrease) for a positive angle:
    // the reference matrix [[cos -a, sin -a], [-sin -a, cos -a]] on (row, col).
    let mut p = GraspRect::new([[1.0, 0.0]; 4]);
    p.rotate(std::f32::consts::FRAC_PI_2, [0.0, 0.0]);
    assert!(p.corners[0][0].abs() < 1e-6 && (p.corners[0][1] + 1.0).abs() < 1e-6);

    let mut o = base;
    o.offset(-10.0, 5.0);
    let [cx, cy] = o.center();
    assert!((cx - 40.0).abs() < 1e-4 && (cy - 45.0).abs() < 1e-4);

    let mut s = base;
    s.scale(0.5);
    assert!(close(s.length(), 10.0) && close(s.angle(), 0.3));
    // zoom(2) about (0, 0) halves coordinates (the image was magnified, the view shrinks).
    let mut z = base;
    z.zoom(2.0, [0.0, 0.0]);
    assert!(close(z.length(), 10.0));

    let mut t = GraspRect::new([[1.7, -1.7], [2.2, 3.9], [-0.5, 0.5], [0.0, 0.0]]);
    t.trunc();
    assert_eq!(t.corners, [[1.0, -1.0], [2.0, 3.0], [0.0, 0.0], [0.0, 0.0]]);
}

#[test]
fn degenerate_polygons_give_no_pixels() {
    let nan = GraspRect::new([[f32::NAN, 0.0], [1.0, 0.0], [1.0, 1.0], [0.0, 1.0]]);
    assert!(nan.polygon_pixels((5, 5)).is_empty());
    // A zero-area rectangle: skimage keeps only its vertices (the ray test sees no
    // crossing on a horizontal edge): polygon([2, 2, 2, 2], [1, 3, 3, 1], (5, 5))
    // -> ([2, 2], [1, 3]).
    let line = GraspRect::new([[1.0, 2.0], [3.0, 2.0], [3.0, 2.0], [1.0, 2.0]]);
    assert_eq!(line.polygon_pixels((5, 5)), vec![(2, 1), (2, 3)]);
}
