//! Training targets from ground-truth rectangles, as the reference `draw`:
//! each rectangle, shortened to a third of its length, is filled into the
//! quality map (1), the angle map (its angle) and the width map (its length);
//! later rectangles overwrite earlier ones. The network regresses
//! `cos 2θ`, `sin 2θ` of the angle map (so 1 and 0 where no grasp is) and the
//! width clipped to `[0, width_scale]` over `width_scale`.

use crate::data::GraspRect;

/// Length factor of the drawn (compact) rectangles.
pub const COMPACT_FACTOR: f32 = 1.0 / 3.0;

/// The four target maps of one frame, each `size * size`, row-major.
#[derive(Clone, Debug, PartialEq)]
pub struct Targets {
    pub size: usize,
    pub pos: Vec<f32>,
    pub cos: Vec<f32>,
    pub sin: Vec<f32>,
    pub width: Vec<f32>,
}

pub fn draw_targets(rects: &[GraspRect], size: usize, width_scale: f32) -> Targets {
    let n = size * size;
    let mut pos = vec![0f32; n];
    let mut ang = vec![0f32; n];
    let mut len = vec![0f32; n];
    for r in rects {
        let (a, l) = (r.angle(), r.length());
        if !(a.is_finite() && l.is_finite()) {
            continue;
        }
        for (row, col) in r.compact(COMPACT_FACTOR).polygon_pixels((size, size)) {
            let i = row * size + col;
            pos[i] = 1.0;
            ang[i] = a;
            len[i] = l;
        }
    }
    Targets {
        size,
        pos,
        cos: ang.iter().map(|a| (2.0 * a).cos()).collect(),
        sin: ang.iter().map(|a| (2.0 * a).sin()).collect(),
        width: len
            .iter()
            .map(|l| l.clamp(0.0, width_scale) / width_scale)
            .collect(),
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn one_rectangle_at_a_third_of_its_length() {
        // Horizontal opening of 30 px centred at (x 16, y 10), jaw 6: the drawn
        // rectangle spans x 11..21 (length 10) and y 7..13, boundary pixels
        // included as skimage's `polygon` does.
        let r = GraspRect::new([[1.0, 7.0], [31.0, 7.0], [31.0, 13.0], [1.0, 13.0]]);
        let t = draw_targets(&[r], 32, 150.0);
        let at = |m: &Vec<f32>, row: usize, col: usize| m[row * 32 + col];
        for row in 0..32 {
            for col in 0..32 {
                let inside = (7..=13).contains(&row) && (11..=21).contains(&col);
                assert_eq!(at(&t.pos, row, col), inside as u8 as f32, "({row},{col})");
            }
        }
        assert_eq!(at(&t.width, 10, 16), 30.0 / 150.0);
        assert_eq!(at(&t.cos, 10, 16), 1.0);
        assert_eq!(at(&t.sin, 10, 16), 0.0);
        // Outside any rectangle the angle is 0: cos 1, sin 0, width 0.
        assert_eq!(
            (at(&t.cos, 0, 0), at(&t.sin, 0, 0), at(&t.width, 0, 0)),
            (1.0, 0.0, 0.0)
        );
    }

    #[test]
    fn later_rectangles_overwrite_and_width_clips() {
        // A vertical 200 px opening (angle -pi/2 -> cos 2θ = -1) drawn after a
        // horizontal one through the same centre wins where they overlap.
        let h = GraspRect::new([[1.0, 14.0], [31.0, 14.0], [31.0, 18.0], [1.0, 18.0]]);
        let v = GraspRect::new([[14.0, 116.0], [14.0, -84.0], [18.0, -84.0], [18.0, 116.0]]);
        let t = draw_targets(&[h, v], 32, 150.0);
        let i = 16 * 32 + 16;
        assert_eq!(t.pos[i], 1.0);
        assert!((t.cos[i] + 1.0).abs() < 1e-6 && t.sin[i].abs() < 1e-6);
        assert_eq!(t.width[i], 1.0, "200 px clips to 150 -> 1");
        let t2 = draw_targets(&[v, h], 32, 150.0);
        assert_eq!(t2.cos[i], 1.0);
        assert_eq!(t2.width[i], 30.0 / 150.0);
    }
}
