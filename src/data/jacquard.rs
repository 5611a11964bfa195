//! Jacquard dataset: `<root>/<object>/<n>_<object>_grasps.txt` with `_RGB.png`,
//! `_perfect_depth.tiff` (float32, LZW) and `_mask.png` beside it.
//!
//! Grasp lines are `x;y;theta_deg;opening;jaw` in pixels of the 1024x1024 view.
//! The reference `load_from_jacquard_file` builds
//! `Grasp(center=(y, x), angle=-theta/180*pi, length=opening, width=jaw).as_gr`:
//! the file's angle is clockwise as seen in the image, ours counter-clockwise.
//! Its `l[:-1].split(';')` drops the last character of a final line without a
//! newline; we parse that line whole. Lines with NaN are skipped (the reference
//! would keep a NaN rectangle that never matches).

use std::path::{Path, PathBuf};

use super::{file_name, files_in, sort_like_python, subdirs, GraspRect, SampleRef};
use crate::error::{Error, Result};

const GRASPS: &str = "_grasps.txt";

/// One line of a grasps file, as written (f64 like the reference's Python floats).
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct JacquardGrasp {
    pub x: f64,
    pub y: f64,
    pub theta_deg: f64,
    pub opening: f64,
    pub jaw: f64,
}

impl JacquardGrasp {
    /// Corners [x, y] of the reference rectangle times `scale`, in f64 (the reference
    /// scales before its integer truncation, so the f64 values matter there).
    pub fn corners_f64(&self, scale: f64) -> [[f64; 2]; 4] {
        let a = -self.theta_deg / 180.0 * std::f64::consts::PI;
        let (xo, yo) = (a.cos(), a.sin());
        let (hl, hw) = (self.opening / 2.0, self.jaw / 2.0);
        let (x1, y1) = (self.x - hl * xo, self.y + hl * yo);
        let (x2, y2) = (self.x + hl * xo, self.y - hl * yo);
        [
            [x1 - hw * yo, y1 - hw * xo],
            [x2 - hw * yo, y2 - hw * xo],
            [x2 + hw * yo, y2 + hw * xo],
            [x1 + hw * yo, y1 + hw * xo],
        ]
        .map(|[x, y]| [x * scale, y * scale])
    }

    /// The rectangle in original pixels.
    pub fn rect(&self) -> GraspRect {
        GraspRect::new(self.corners_f64(1.0).map(|[x, y]| [x as f32, y as f32]))
    }
}

fn is_grasps_file(name: &str) -> bool {
    name.len() > GRASPS.len() && name.ends_with(GRASPS)
}

/// `glob(root/*/*_grasps.txt)` sorted (a folder holding the files itself also works).
pub(crate) fn list(root: &Path) -> Result<Vec<SampleRef>> {
    let mut files = Vec::new();
    for dir in subdirs(root)? {
        if file_name(&dir).starts_with('.') {
            continue;
        }
        files.extend(files_in(&dir, is_grasps_file)?);
    }
    if files.is_empty() {
        files = files_in(root, is_grasps_file)?;
    }
    sort_like_python(&mut files);
    Ok(files.into_iter().map(|p| sample_ref(&p)).collect())
}

fn sample_ref(grasps: &Path) -> SampleRef {
    let name = file_name(grasps);
    let id = name[..name.len() - GRASPS.len()].to_string();
    let dir = grasps.parent().map(Path::to_path_buf).unwrap_or_default();
    let sibling = |suffix: &str| -> PathBuf { dir.join(format!("{id}_{suffix}")) };
    let mask = sibling("mask.png");
    SampleRef {
        object: file_name(&dir),
        rgb: sibling("RGB.png"),
        depth: sibling("perfect_depth.tiff"),
        grasps: grasps.to_path_buf(),
        neg_grasps: None,
        mask: mask.is_file().then_some(mask),
        id,
    }
}

pub fn read_grasps(path: &Path) -> Result<Vec<JacquardGrasp>> {
    let text = std::fs::read_to_string(path).map_err(|e| Error::io(path, e))?;
    parse_grasps(&text, &path.display().to_string())
}

/// The rectangles of a grasps file, original pixels.
pub fn read_rects(path: &Path) -> Result<Vec<GraspRect>> {
    Ok(read_grasps(path)?.iter().map(JacquardGrasp::rect).collect())
}

/// Parses the text of a grasps file; `what` names it in errors.
pub fn parse_grasps(text: &str, what: &str) -> Result<Vec<JacquardGrasp>> {
    let mut out = Vec::new();
    for (n, line) in text.lines().enumerate() {
        if line.trim().is_empty() {
            continue;
        }
        let bad = |why: String| Error::decode(format!("{what} line {}", n + 1), why);
        let v: Vec<f64> = line
            .split(';')
            .map(|t| {
                t.trim()
                    .parse::<f64>()
                    .map_err(|_| bad(format!("'{}' is not a number", t.trim())))
            })
            .collect::<Result<_>>()?;
        let &[x, y, theta_deg, opening, jaw] = v.as_slice() else {
            return Err(bad(format!(
                "expected 5 fields x;y;theta;opening;jaw, got {} in '{line}'",
                v.len()
            )));
        };
        if v.iter().any(|f| !f.is_finite()) {
            continue;
        }
        out.push(JacquardGrasp {
            x,
            y,
            theta_deg,
            opening,
            jaw,
        });
    }
    Ok(out)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn theta_sign_follows_the_reference() {
        // theta 30 deg in the file: reference angle -pi/6 (clockwise in the image).
        let g = parse_grasps("100;200;30;40;10\n", "t").unwrap();
        let r = g[0].rect();
        assert!((r.angle() + std::f32::consts::FRAC_PI_6).abs() < 1e-6);
        assert!((r.length() - 40.0).abs() < 1e-4 && (r.width() - 10.0).abs() < 1e-4);
        let [cx, cy] = r.center();
        assert!((cx - 100.0).abs() < 1e-4 && (cy - 200.0).abs() < 1e-4);
        // Turned clockwise on screen, the -opening/2 end (corners 0 and 3) rises:
        // as_gr with angle -pi/6 gives y1 = cy + L/2*sin(-pi/6) = 190, x1 = cx - L/2*cos.
        let mid01 = [
            (r.corners[0][0] + r.corners[3][0]) / 2.0,
            (r.corners[0][1] + r.corners[3][1]) / 2.0,
        ];
        assert!((mid01[1] - 190.0).abs() < 1e-4, "{mid01:?}");
        assert!((mid01[0] - (100.0 - 20.0 * (3f32).sqrt() / 2.0)).abs() < 1e-4);
    }

    #[test]
    fn edge_cases() {
        let text = "1;2;3;4;5\n\n  6 ; 7 ; -8 ; 9 ; 10  \nnan;1;1;1;1\n470.14815;253.89551;68.2615;25.5;25.6211";
        let g = parse_grasps(text, "t").unwrap();
        assert_eq!(g.len(), 3);
        assert_eq!(g[1].theta_deg, -8.0);
        assert_eq!(g[2].jaw, 25.6211, "the last line keeps its last digit");
        let e = parse_grasps("1;2;3;4\n", "f.txt").unwrap_err().to_string();
        assert!(e.contains("f.txt line 1") && e.contains("5 fields"), "{e}");
        let e = parse_grasps("1;2;3;4;5\n1;2;x;4;5\n", "f.txt")
            .unwrap_err()
            .to_string();
        assert!(e.contains("line 2") && e.contains("'x'"), "{e}");
    }

    #[test]
    fn scaled_corners() {
        let g = JacquardGrasp {
            x: 512.0,
            y: 512.0,
            theta_deg: 0.0,
            opening: 100.0,
            jaw: 50.0,
        };
        let c = g.corners_f64(300.0 / 1024.0);
        assert_eq!(c[0], [462.0 * 300.0 / 1024.0, 487.0 * 300.0 / 1024.0]);
    }
}
