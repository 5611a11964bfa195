//! Cornell Grasping Dataset: `<root>/<folder>/pcd<stem>cpos.txt` with
//! `pcd<stem>r.png` (colour) and `pcd<stem>d.tiff` (float32 depth, metres).
//!
//! Rectangle files hold four lines `x y` per rectangle. Parsing mirrors the
//! reference `GraspRectangles.load_from_cornell_file`: each coordinate is rounded to
//! the nearest integer (Python `round`, ties to even) and a rectangle with a NaN
//! (or infinite) coordinate is skipped. Unlike the reference, which silently skips
//! any line it cannot read and so can shift every later rectangle, blank lines are
//! ignored and anything else malformed is an error naming the file and line.

use std::path::{Path, PathBuf};

use super::{file_name, files_in, sort_like_python, subdirs, GraspRect, SampleRef};
use crate::error::{Error, Result};

const PREFIX: &str = "pcd";
const POS: &str = "cpos.txt";

fn is_pos_file(name: &str) -> bool {
    name.len() >= PREFIX.len() + POS.len() && name.starts_with(PREFIX) && name.ends_with(POS)
}

/// The samples under `root`: `glob(root/*/pcd*cpos.txt)` sorted, as the reference.
/// A folder that itself holds the files (no sub-folders with any) is accepted too.
pub(crate) fn list(root: &Path) -> Result<Vec<SampleRef>> {
    let mut pos = Vec::new();
    for dir in subdirs(root)? {
        if file_name(&dir).starts_with('.') {
            continue;
        }
        pos.extend(files_in(&dir, is_pos_file)?);
    }
    if pos.is_empty() {
        pos = files_in(root, is_pos_file)?;
    }
    sort_like_python(&mut pos);
    Ok(pos.into_iter().map(|p| sample_ref(&p)).collect())
}

fn sample_ref(pos: &Path) -> SampleRef {
    let name = file_name(pos);
    let id = name[..name.len() - POS.len()].to_string();
    let dir = pos.parent().map(Path::to_path_buf).unwrap_or_default();
    let sibling = |suffix: &str| -> PathBuf { dir.join(format!("{id}{suffix}")) };
    let neg = sibling("cneg.txt");
    SampleRef {
        object: file_name(&dir),
        rgb: sibling("r.png"),
        depth: sibling("d.tiff"),
        grasps: pos.to_path_buf(),
        neg_grasps: neg.is_file().then_some(neg),
        mask: None,
        id,
    }
}

/// Reads a `cpos.txt` / `cneg.txt` file.
pub fn read_rects(path: &Path) -> Result<Vec<GraspRect>> {
    let text = std::fs::read_to_string(path).map_err(|e| Error::io(path, e))?;
    parse_rects(&text, &path.display().to_string())
}

/// Parses the text of a Cornell rectangle file; `what` names it in errors.
pub fn parse_rects(text: &str, what: &str) -> Result<Vec<GraspRect>> {
    let mut points: Vec<(usize, [f64; 2])> = Vec::new();
    for (n, line) in text.lines().enumerate() {
        let line_no = n + 1;
        if line.trim().is_empty() {
            continue;
        }
        let bad = |why: &str| Error::decode(format!("{what} line {line_no}"), why);
        let mut it = line.split_whitespace();
        let (Some(x), Some(y), None) = (it.next(), it.next(), it.next()) else {
            return Err(bad(&format!("expected two numbers 'x y', got '{line}'")));
        };
        let num = |s: &str| {
            s.parse::<f64>()
                .map_err(|_| bad(&format!("'{s}' is not a number")))
        };
        points.push((line_no, [num(x)?, num(y)?]));
    }
    if !points.len().is_multiple_of(4) {
        let last = points.last().map(|p| p.0).unwrap_or(0);
        return Err(Error::decode(
            what.to_string(),
            format!(
                "{} corner lines is not a multiple of 4 (the last rectangle, ending at line {last}, is incomplete)",
                points.len()
            ),
        ));
    }
    Ok(points
        .chunks_exact(4)
        .filter(|q| q.iter().all(|(_, p)| p[0].is_finite() && p[1].is_finite()))
        .map(|q| {
            let c = |i: usize| {
                let [x, y] = q[i].1;
                [x.round_ties_even() as f32, y.round_ties_even() as f32]
            };
            GraspRect::new([c(0), c(1), c(2), c(3)])
        })
        .collect())
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn rounds_like_python_and_skips_nan_rectangles() {
        let text = "253 319.7 \n309 324 \n307 350 \n251 345.7\n\
                    NaN NaN\nNaN NaN\n1 2\n3 4\n\
                    2.5 3.5\n-0.5 0.5\n1.5 10\n0 0\n\n\n";
        let r = parse_rects(text, "t").unwrap();
        assert_eq!(r.len(), 2);
        assert_eq!(
            r[0].corners,
            [
                [253.0, 320.0],
                [309.0, 324.0],
                [307.0, 350.0],
                [251.0, 346.0]
            ]
        );
        // Python round(2.5) == 2, round(3.5) == 4, round(-0.5) == -0, round(1.5) == 2.
        assert_eq!(
            r[1].corners,
            [[2.0, 4.0], [0.0, 0.0], [2.0, 10.0], [0.0, 0.0]]
        );
    }

    #[test]
    fn no_trailing_newline_and_crlf() {
        let r = parse_rects("1 2\r\n3 4\r\n5 6\r\n7 8", "t").unwrap();
        assert_eq!(r[0].corners[3], [7.0, 8.0]);
        assert!(parse_rects("", "t").unwrap().is_empty());
    }

    #[test]
    fn malformed_lines_name_file_and_line() {
        let e = parse_rects("1 2\n3 4\n5 x\n7 8\n", "pcd9cpos.txt").unwrap_err();
        let msg = e.to_string();
        assert!(
            msg.contains("pcd9cpos.txt line 3") && msg.contains("'x'"),
            "{msg}"
        );
        let e = parse_rects("1 2\n\n3 4 5\n", "f").unwrap_err().to_string();
        assert!(e.contains("f line 3"), "{e}");
        let e = parse_rects("1 2\n3 4\n5 6\n", "f").unwrap_err().to_string();
        assert!(e.contains("not a multiple of 4"), "{e}");
    }

    #[test]
    fn pos_file_names() {
        assert!(is_pos_file("pcd0100cpos.txt"));
        assert!(is_pos_file("pcdX-12cpos.txt"));
        assert!(!is_pos_file("pcd0100cneg.txt"));
        assert!(!is_pos_file("0100cpos.txt"));
    }
}
