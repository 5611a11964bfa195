//! Training targets from ground-truth rectangles, as the reference `draw`:
//! each rectangle, shortened to a third of its length, is filled into the
//! quality map (1), the angle map (its angle) and the width map (its length);
//! later rectangles overwrite earlier ones. The network regresses
//! `cos 2θ`, `sin 2θ` of the angle map (so 1 and 0 where no grasp is) and the
//! width clipped to `[0, width_scale]` over `width_scale`.
//!
//! [`TargetStyle`] can depart from that for thin grasps. Why: a third of a
//! Jacquard ladder rung's 22 px opening (of 1024) is about 1.5 network pixels
//! at 224, against about 11 for a 150 px opening, and the wider rectangles
//! drawn later overwrite the thin ones where they cross. The default model
//! then predicts 129-186 px openings wherever the labels are 20-57 px
//! (`models/default/README.md`): by pixel count thin grasps barely exist.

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

/// How the grasp regions are drawn; [`TargetStyle::REFERENCE`] is the
/// reference `draw`.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct TargetStyle {
    /// The drawn region is at least this long along the opening, in network
    /// pixels, and at most the whole opening (0: a third of the opening).
    pub min_length_px: f32,
    /// Draw the rectangles widest opening first, so that where regions
    /// overlap the narrowest opening is the target (reference: label order).
    pub narrowest_last: bool,
}

impl TargetStyle {
    pub const REFERENCE: TargetStyle = TargetStyle {
        min_length_px: 0.0,
        narrowest_last: false,
    };

    /// The length factor of a rectangle `length` px long.
    fn length_factor(&self, length: f32) -> f32 {
        if self.min_length_px > 0.0 && length > 0.0 {
            (self.min_length_px / length).clamp(COMPACT_FACTOR, 1.0)
        } else {
            COMPACT_FACTOR
        }
    }
}

impl std::fmt::Display for TargetStyle {
    /// As the run fingerprint and the card name it; empty for the reference.
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        let mut parts = Vec::new();
        if self.min_length_px > 0.0 {
            parts.push(format!(
                "grasp regions at least {} px long",
                self.min_length_px
            ));
        }
        if self.narrowest_last {
            parts.push("narrowest opening drawn last".to_string());
        }
        f.write_str(&parts.join(", "))
    }
}

pub fn draw_targets(
    rects: &[GraspRect],
    size: usize,
    width_scale: f32,
    style: TargetStyle,
) -> Targets {
    let n = size * size;
    let mut pos = vec![0f32; n];
    let mut ang = vec![0f32; n];
    let mut len = vec![0f32; n];
    let mut order: Vec<&GraspRect> = rects.iter().collect();
    if style.narrowest_last {
        // Stable: equal openings keep the label order.
        order.sort_by(|a, b| b.length().total_cmp(&a.length()));
    }
    for r in order {
        let (a, l) = (r.angle(), r.length());
        if !(a.is_finite() && l.is_finite()) {
            continue;
        }
        let region = r.compact(style.length_factor(l));
        for (row, col) in region.polygon_pixels((size, size)) {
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
        let t = draw_targets(&[r], 32, 150.0, TargetStyle::REFERENCE);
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
        let t = draw_targets(&[h, v], 32, 150.0, TargetStyle::REFERENCE);
        let i = 16 * 32 + 16;
        assert_eq!(t.pos[i], 1.0);
        assert!((t.cos[i] + 1.0).abs() < 1e-6 && t.sin[i].abs() < 1e-6);
        assert_eq!(t.width[i], 1.0, "200 px clips to 150 -> 1");
        let t2 = draw_targets(&[v, h], 32, 150.0, TargetStyle::REFERENCE);
        assert_eq!(t2.cos[i], 1.0);
        assert_eq!(t2.width[i], 30.0 / 150.0);
    }

    #[test]
    fn thin_grasps_get_a_minimum_length_and_win_overlaps_when_asked() {
        // A 6 px horizontal opening (jaw 4) at (16, 16): the reference draws
        // 2 px of it, a 5 px minimum 5 px, and never more than the opening.
        let thin = GraspRect::from_center(16.0, 16.0, 0.0, 6.0, 4.0);
        let cols =
            |t: &Targets| -> Vec<usize> { (0..32).filter(|&c| t.pos[16 * 32 + c] > 0.0).collect() };
        let reference = draw_targets(&[thin], 32, 150.0, TargetStyle::REFERENCE);
        assert_eq!(cols(&reference), vec![15, 16, 17]);
        let min5 = TargetStyle {
            min_length_px: 5.0,
            narrowest_last: false,
        };
        let t = draw_targets(&[thin], 32, 150.0, min5);
        assert_eq!(cols(&t), vec![14, 15, 16, 17, 18]);
        let min50 = TargetStyle {
            min_length_px: 50.0,
            ..min5
        };
        let t = draw_targets(&[thin], 32, 150.0, min50);
        assert_eq!(
            cols(&t),
            vec![13, 14, 15, 16, 17, 18, 19],
            "capped at the opening"
        );
        // A wide rectangle through the same centre, listed after the thin
        // one: it wins in label order, the thin one wins drawn narrowest last.
        let wide = GraspRect::from_center(16.0, 16.0, 0.0, 30.0, 4.0);
        let i = 16 * 32 + 16;
        let t = draw_targets(&[thin, wide], 32, 150.0, TargetStyle::REFERENCE);
        assert_eq!(t.width[i], 30.0 / 150.0);
        let last = TargetStyle {
            min_length_px: 0.0,
            narrowest_last: true,
        };
        let t = draw_targets(&[thin, wide], 32, 150.0, last);
        assert_eq!(t.width[i], 6.0 / 150.0);
        // Away from the thin region the wide one's target stays.
        assert_eq!(t.width[16 * 32 + 12], 30.0 / 150.0);
        assert_eq!(TargetStyle::REFERENCE.to_string(), "");
        assert_eq!(
            TargetStyle {
                min_length_px: 4.0,
                narrowest_last: true
            }
            .to_string(),
            "grasp regions at least 4 px long, narrowest opening drawn last"
        );
    }
}
