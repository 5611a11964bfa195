//! Dataset directories ([`crate::data::Dataset`]) as [`SampleSource`]s.

use std::path::Path;

use super::{split_dataset, Pipeline, RawSample, SampleSource};
use crate::data::{Dataset, DatasetFormat, DatasetSpec, SplitKind};
use crate::error::Result;

pub struct DataSource {
    spec: DatasetSpec,
    dataset: Dataset,
}

impl DataSource {
    pub fn open(spec: &DatasetSpec) -> Result<DataSource> {
        Ok(DataSource {
            spec: spec.clone(),
            dataset: Dataset::open(spec)?,
        })
    }
}

impl SampleSource for DataSource {
    fn describe(&self) -> String {
        format!("{} ({} frames)", self.spec, self.dataset.len())
    }
    fn len(&self) -> usize {
        self.dataset.len()
    }
    fn pipeline(&self) -> Pipeline {
        match self.dataset.format {
            DatasetFormat::Cornell => Pipeline::Cornell,
            DatasetFormat::Jacquard => Pipeline::Jacquard,
        }
    }
    fn load(&self, index: usize) -> Result<RawSample> {
        let s = self.dataset.load(index)?;
        Ok(RawSample {
            id: s.id,
            frame: s.frame,
            rects: s.rects,
        })
    }
    /// The dataset's own split (Jacquard objects stay together), on its first `n` samples.
    fn split(&self, kind: &SplitKind, n: usize) -> Result<(Vec<usize>, Vec<usize>)> {
        let mut ds = self.dataset.clone();
        ds.samples.truncate(n);
        split_dataset(&ds, kind)
    }
}

/// Open `KIND:DIR` (cornell, jacquard, frames: unlabelled RGB-D frames).
pub fn open(spec: &str) -> Result<Box<dyn SampleSource>> {
    if let Some(dir) = spec.strip_prefix("frames:") {
        return Ok(Box::new(super::frames::FramesSource::open(Path::new(dir))?));
    }
    let spec: DatasetSpec = spec.parse()?;
    Ok(Box::new(DataSource::open(&spec)?))
}

/// Open a dataset of `format` under `dir`.
pub fn open_dir(format: DatasetFormat, dir: &Path) -> Result<Box<dyn SampleSource>> {
    Ok(Box::new(DataSource::open(&DatasetSpec {
        format,
        root: dir.to_path_buf(),
    })?))
}
