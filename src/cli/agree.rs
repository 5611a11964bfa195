//! `graspd agree A.json B.json`: how often model A's top grasp matches model
//! B's (the rectangle metric, B's grasp as the only ground truth), from two
//! `graspd eval --format json` reports of the same frames and protocol. With B
//! a distillation teacher and frames no network trained on, this is the
//! student's agreement with its teacher.

use std::path::PathBuf;

use clap::Args;

use super::Format;
use crate::error::{Error, Result};
use crate::eval::agreement::{agreement, check_comparable};
use crate::eval::EvalReport;

#[derive(Args, Debug)]
pub struct AgreeArgs {
    /// The report of the model being judged (e.g. the student).
    pub a: PathBuf,
    /// The report whose top grasps count as ground truth (e.g. the teacher).
    pub b: PathBuf,
    #[arg(long, value_enum, default_value_t = Format::Text)]
    pub format: Format,
}

fn read(path: &PathBuf) -> Result<EvalReport> {
    let text = std::fs::read_to_string(path).map_err(|e| Error::io(path, e))?;
    serde_json::from_str(&text).map_err(|e| {
        Error::invalid(format!(
            "{}: not a `graspd eval --format json` report: {e}",
            path.display()
        ))
    })
}

pub fn run(a: AgreeArgs) -> Result<()> {
    let (ra, rb) = (read(&a.a)?, read(&a.b)?);
    check_comparable(&ra, &rb)?;
    let r = agreement(&ra.images, &rb.images);
    match a.format {
        Format::Json => println!(
            "{}",
            serde_json::json!({"a": ra.model, "b": rb.model, "dataset": ra.dataset,
                               "protocol": ra.protocol, "agreement": r})
        ),
        Format::Text => println!(
            "{} agrees with {} on {}/{} frames ({:.2}; both found a grasp on {}), {} {}",
            ra.model, rb.model, r.agree, r.frames, r.rate, r.both_found, ra.dataset, ra.protocol
        ),
    }
    Ok(())
}
