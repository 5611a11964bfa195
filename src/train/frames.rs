//! `--dataset frames:DIR`: RGB-D frames without labels, for distillation.
//! Cornell-named pairs (`pcdNNNNr.png` + `pcdNNNNd.tiff`) and Jacquard-named
//! ones (`<id>_RGB.png` + `<id>_perfect_depth.tiff` or `_stereo_depth.tiff`), in
//! DIR and its sub-folders; label files next to them are ignored, so a labelled
//! set (a `graspd synth` folder, say) can be used as unlabelled frames too.

use std::path::{Path, PathBuf};

use super::{Pipeline, RawSample, SampleSource};
use crate::data::{files_in, sort_like_python, subdirs, SplitKind};
use crate::error::{Error, Result};
use crate::image_io::{read_depth_file, read_rgb_file, Frame};

pub struct FramesSource {
    root: PathBuf,
    pipeline: Pipeline,
    /// (id, rgb, depth)
    frames: Vec<(String, PathBuf, PathBuf)>,
}

/// Depth partner of an RGB file name, and the pipeline its naming implies.
fn partner(name: &str, dir: &Path) -> Option<(String, PathBuf, Pipeline)> {
    if let Some(stem) = name.strip_suffix("r.png").filter(|s| s.starts_with("pcd")) {
        let d = dir.join(format!("{stem}d.tiff"));
        return d
            .is_file()
            .then(|| (stem.to_string(), d, Pipeline::Cornell));
    }
    let stem = name.strip_suffix("_RGB.png")?;
    ["perfect_depth", "stereo_depth"]
        .iter()
        .map(|k| dir.join(format!("{stem}_{k}.tiff")))
        .find(|d| d.is_file())
        .map(|d| (stem.to_string(), d, Pipeline::Jacquard))
}

impl FramesSource {
    pub fn open(root: &Path) -> Result<FramesSource> {
        if !root.is_dir() {
            return Err(Error::io(
                root,
                std::io::Error::new(std::io::ErrorKind::NotFound, "frames directory not found"),
            ));
        }
        let mut dirs = vec![root.to_path_buf()];
        dirs.extend(subdirs(root)?);
        sort_like_python(&mut dirs);
        let (mut frames, mut kinds) = (Vec::new(), Vec::new());
        for dir in &dirs {
            let mut rgbs = files_in(dir, |n| n.ends_with("r.png") || n.ends_with("_RGB.png"))?;
            sort_like_python(&mut rgbs);
            for rgb in rgbs {
                let name = crate::data::file_name(&rgb);
                if let Some((id, depth, kind)) = partner(&name, dir) {
                    frames.push((id, rgb, depth));
                    kinds.push(kind);
                }
            }
        }
        let Some(&pipeline) = kinds.first() else {
            return Err(Error::invalid(format!(
                "no RGB-D frames under {} (expected pcdNNNNr.png + pcdNNNNd.tiff or \
                 <id>_RGB.png + <id>_perfect_depth.tiff)",
                root.display()
            )));
        };
        if kinds.iter().any(|&k| k != pipeline) {
            return Err(Error::invalid(format!(
                "{} mixes Cornell- and Jacquard-named frames; give one frames:DIR per kind",
                root.display()
            )));
        }
        Ok(FramesSource {
            root: root.to_path_buf(),
            pipeline,
            frames,
        })
    }
}

impl SampleSource for FramesSource {
    fn describe(&self) -> String {
        format!(
            "frames:{} ({} unlabelled frames)",
            self.root.display(),
            self.frames.len()
        )
    }
    fn len(&self) -> usize {
        self.frames.len()
    }
    fn pipeline(&self) -> Pipeline {
        self.pipeline
    }
    fn labelled(&self) -> bool {
        false
    }
    fn load(&self, index: usize) -> Result<RawSample> {
        let (id, rgb, depth) = self
            .frames
            .get(index)
            .ok_or_else(|| Error::invalid(format!("{}: no frame {index}", self.describe())))?;
        let frame = Frame::new(
            Some(read_rgb_file(rgb)?),
            Some(read_depth_file(depth, 1.0)?),
        )
        .map_err(|e| Error::invalid(format!("frame {id}: {e}")))?;
        Ok(RawSample {
            id: id.clone(),
            frame,
            rects: Vec::new(),
        })
    }
    /// Every frame trains: without labels there is nothing to validate on.
    fn split(&self, _kind: &SplitKind, n: usize) -> Result<(Vec<usize>, Vec<usize>)> {
        Ok(((0..n).collect(), Vec::new()))
    }
}
