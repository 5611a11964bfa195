//! Grasp datasets on disk (Cornell, Jacquard): listing, parsing, loading, splits.
//!
//! The listing follows the reference dataset classes (dougsm/ggcnn,
//! skumra/robotic-grasping): `glob(root/*/pcd*cpos.txt)` resp.
//! `glob(root/*/*_grasps.txt)`, sorted as path strings, so sample `i` here is
//! sample `i` there. Rectangles are kept in original image pixels; crops, resizes
//! and augmentation are applied by the caller with the [`GraspRect`] transforms.

pub mod cornell;
pub mod jacquard;
pub mod rect;
pub mod split;

use std::fmt;
use std::path::{Path, PathBuf};
use std::str::FromStr;

pub use rect::GraspRect;
pub use split::{split, SplitKind};

use crate::error::{Error, Result};
use crate::image_io::{read_depth_file, read_rgb_file, Frame};

#[derive(Clone, Copy, Debug, PartialEq, Eq, Hash)]
pub enum DatasetFormat {
    Cornell,
    Jacquard,
}

impl DatasetFormat {
    pub fn name(self) -> &'static str {
        match self {
            DatasetFormat::Cornell => "cornell",
            DatasetFormat::Jacquard => "jacquard",
        }
    }
}

impl fmt::Display for DatasetFormat {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        f.write_str(self.name())
    }
}

/// Which dataset where: parsed from `cornell:DIR` or `jacquard:DIR`.
#[derive(Clone, Debug, PartialEq, Eq)]
pub struct DatasetSpec {
    pub format: DatasetFormat,
    pub root: PathBuf,
}

impl FromStr for DatasetSpec {
    type Err = Error;

    fn from_str(s: &str) -> Result<DatasetSpec> {
        let (kind, dir) = s.split_once(':').ok_or_else(|| {
            Error::invalid(format!(
                "dataset '{s}': expected cornell:DIR or jacquard:DIR"
            ))
        })?;
        let format = match kind.to_ascii_lowercase().as_str() {
            "cornell" => DatasetFormat::Cornell,
            "jacquard" => DatasetFormat::Jacquard,
            other => {
                return Err(Error::invalid(format!(
                    "dataset '{s}': unknown format '{other}' (cornell or jacquard)"
                )))
            }
        };
        if dir.is_empty() {
            return Err(Error::invalid(format!("dataset '{s}': empty directory")));
        }
        Ok(DatasetSpec {
            format,
            root: PathBuf::from(dir),
        })
    }
}

impl fmt::Display for DatasetSpec {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        write!(f, "{}:{}", self.format, self.root.display())
    }
}

/// One sample's files.
#[derive(Clone, Debug, PartialEq, Eq)]
pub struct SampleRef {
    /// File-name stem shared by the sample's files (`pcd0100`, `0_1a9fa4c2...`).
    pub id: String,
    /// The folder the sample sits in (Jacquard: the object; Cornell: the folder).
    pub object: String,
    pub rgb: PathBuf,
    pub depth: PathBuf,
    pub grasps: PathBuf,
    /// Cornell `cneg.txt`, when present.
    pub neg_grasps: Option<PathBuf>,
    /// Jacquard `_mask.png`, when present (listed, not loaded).
    pub mask: Option<PathBuf>,
}

/// A loaded sample: the frame (RGB + depth in metres) and its rectangles in
/// original pixels.
#[derive(Clone, Debug)]
pub struct Sample {
    pub id: String,
    pub frame: Frame,
    pub rects: Vec<GraspRect>,
    /// Negative (bad-grasp) rectangles: Cornell `cneg.txt`, empty elsewhere.
    pub neg_rects: Vec<GraspRect>,
}

#[derive(Clone, Debug)]
pub struct Dataset {
    pub format: DatasetFormat,
    pub samples: Vec<SampleRef>,
}

impl Dataset {
    /// Lists the samples under `spec.root`, sorted like the reference's `glob().sort()`.
    /// Every listed sample must have its colour and depth files.
    pub fn open(spec: &DatasetSpec) -> Result<Dataset> {
        if !spec.root.is_dir() {
            return Err(Error::io(
                &spec.root,
                std::io::Error::new(std::io::ErrorKind::NotFound, "dataset directory not found"),
            ));
        }
        let samples = match spec.format {
            DatasetFormat::Cornell => cornell::list(&spec.root)?,
            DatasetFormat::Jacquard => jacquard::list(&spec.root)?,
        };
        if samples.is_empty() {
            return Err(Error::invalid(format!(
                "no {} samples under {} ({})",
                spec.format,
                spec.root.display(),
                match spec.format {
                    DatasetFormat::Cornell => "expected */pcd*cpos.txt",
                    DatasetFormat::Jacquard => "expected */*_grasps.txt",
                }
            )));
        }
        for s in &samples {
            for p in [&s.rgb, &s.depth] {
                if !p.is_file() {
                    return Err(Error::io(
                        p,
                        std::io::Error::new(
                            std::io::ErrorKind::NotFound,
                            format!("file of sample {} not found", s.id),
                        ),
                    ));
                }
            }
        }
        Ok(Dataset {
            format: spec.format,
            samples,
        })
    }

    pub fn len(&self) -> usize {
        self.samples.len()
    }

    pub fn is_empty(&self) -> bool {
        self.samples.is_empty()
    }

    fn sample_ref(&self, i: usize) -> Result<&SampleRef> {
        self.samples.get(i).ok_or_else(|| {
            Error::invalid(format!(
                "sample {i} out of range ({} samples)",
                self.samples.len()
            ))
        })
    }

    /// The positive rectangles of sample `i` (original pixels) without decoding images.
    pub fn load_rects(&self, i: usize) -> Result<Vec<GraspRect>> {
        let s = self.sample_ref(i)?;
        match self.format {
            DatasetFormat::Cornell => cornell::read_rects(&s.grasps),
            DatasetFormat::Jacquard => jacquard::read_rects(&s.grasps),
        }
    }

    /// Decodes sample `i`: colour, depth (metres) and rectangles.
    pub fn load(&self, i: usize) -> Result<Sample> {
        let s = self.sample_ref(i)?;
        let rects = self.load_rects(i)?;
        let neg_rects = match &s.neg_grasps {
            Some(p) => cornell::read_rects(p)?,
            None => Vec::new(),
        };
        // Depth files are float TIFFs in metres; the scale only applies to integer depth.
        let frame = Frame::new(
            Some(read_rgb_file(&s.rgb)?),
            Some(read_depth_file(&s.depth, 1.0)?),
        )
        .map_err(|e| Error::invalid(format!("sample {}: {e}", s.id)))?;
        Ok(Sample {
            id: s.id.clone(),
            frame,
            rects,
            neg_rects,
        })
    }
}

/// Files directly inside `dir` (sorted by name) whose name satisfies `keep`.
pub(crate) fn files_in(dir: &Path, keep: impl Fn(&str) -> bool) -> Result<Vec<PathBuf>> {
    let rd = std::fs::read_dir(dir).map_err(|e| Error::io(dir, e))?;
    let mut out = Vec::new();
    for entry in rd {
        let entry = entry.map_err(|e| Error::io(dir, e))?;
        let path = entry.path();
        let ok = path.is_file() && path.file_name().and_then(|n| n.to_str()).is_some_and(&keep);
        if ok {
            out.push(path);
        }
    }
    Ok(out)
}

/// Sub-directories of `dir`.
pub(crate) fn subdirs(dir: &Path) -> Result<Vec<PathBuf>> {
    let rd = std::fs::read_dir(dir).map_err(|e| Error::io(dir, e))?;
    let mut out = Vec::new();
    for entry in rd {
        let path = entry.map_err(|e| Error::io(dir, e))?.path();
        if path.is_dir() {
            out.push(path);
        }
    }
    Ok(out)
}

/// Python's `sorted()` of path strings, which the reference uses after `glob`.
pub(crate) fn sort_like_python(paths: &mut [PathBuf]) {
    paths.sort_by(|a, b| a.to_string_lossy().cmp(&b.to_string_lossy()));
}

pub(crate) fn file_name(p: &Path) -> String {
    p.file_name()
        .map(|n| n.to_string_lossy().into_owned())
        .unwrap_or_default()
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn spec_parses() {
        let s: DatasetSpec = "cornell:/data/c".parse().unwrap();
        assert_eq!(s.format, DatasetFormat::Cornell);
        assert_eq!(s.root, PathBuf::from("/data/c"));
        assert_eq!(s.to_string(), "cornell:/data/c");
        let j: DatasetSpec = "Jacquard:rel/dir:with:colons".parse().unwrap();
        assert_eq!(j.format, DatasetFormat::Jacquard);
        assert_eq!(j.root, PathBuf::from("rel/dir:with:colons"));
        assert!("coco:/x".parse::<DatasetSpec>().is_err());
        assert!("/just/a/dir".parse::<DatasetSpec>().is_err());
        assert!("cornell:".parse::<DatasetSpec>().is_err());
    }
}
