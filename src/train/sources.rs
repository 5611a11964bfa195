//! Dataset directories as [`SampleSource`]s.

use std::path::Path;

use super::SampleSource;
use crate::error::{Error, Result};

/// Open `dir` as a dataset of `kind` (cornell, jacquard).
pub fn open(kind: &str, dir: &Path) -> Result<Box<dyn SampleSource>> {
    Err(Error::invalid(format!(
        "dataset {kind}:{}: the dataset readers are not merged yet",
        dir.display()
    )))
}
