//! What a run reports: one record per epoch (the CSV log and the plots are
//! drawn from the whole history each epoch, so a resumed run's log is whole),
//! and a one-line progress bar on stderr.

use std::io::Write;
use std::path::Path;
use std::time::Instant;

use serde::{Deserialize, Serialize};

use super::plot::{line_plot, Series};
use crate::error::{Error, Result};

#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct EpochRecord {
    /// 1-based epoch number.
    pub epoch: usize,
    /// Optimizer steps taken so far.
    pub step: u64,
    pub lr: f64,
    /// Mean over the epoch's steps of each map's smooth-L1 loss, and their sum.
    pub loss_pos: f64,
    pub loss_cos: f64,
    pub loss_sin: f64,
    pub loss_width: f64,
    pub loss: f64,
    /// Mean of the weighted teacher terms (included in `loss`), when distilling.
    #[serde(default)]
    pub loss_teacher: Option<f64>,
    /// Mean of the weighted top-1 term as a KL (`--peak-loss`; its
    /// cross-entropy, which differs by a constant, is what is in `loss`).
    #[serde(default)]
    pub loss_peak: Option<f64>,
    pub val_accuracy: Option<f64>,
    /// Wall time of the epoch (training and validation).
    pub seconds: f64,
}

pub const CSV_HEADER: &str =
    "epoch,step,lr,loss_pos,loss_cos,loss_sin,loss_width,loss,val_accuracy,seconds,loss_teacher,loss_peak";

pub fn write_csv(path: &Path, history: &[EpochRecord]) -> Result<()> {
    let mut s = String::from(CSV_HEADER);
    s.push('\n');
    for r in history {
        s.push_str(&format!(
            "{},{},{:.6e},{:.6},{:.6},{:.6},{:.6},{:.6},{},{:.2},{},{}\n",
            r.epoch,
            r.step,
            r.lr,
            r.loss_pos,
            r.loss_cos,
            r.loss_sin,
            r.loss_width,
            r.loss,
            r.val_accuracy
                .map(|a| format!("{a:.4}"))
                .unwrap_or_default(),
            r.seconds,
            r.loss_teacher
                .map(|t| format!("{t:.6}"))
                .unwrap_or_default(),
            r.loss_peak.map(|t| format!("{t:.6}")).unwrap_or_default()
        ));
    }
    std::fs::write(path, s).map_err(|e| Error::io(path, e))
}

/// `loss.svg` (total and per map, log scale) and `val_accuracy.svg`.
pub fn write_plots(out: &Path, history: &[EpochRecord]) -> Result<()> {
    let pts = |f: fn(&EpochRecord) -> f64| -> Vec<(f64, f64)> {
        history.iter().map(|r| (r.epoch as f64, f(r))).collect()
    };
    let losses = [
        Series::new("total", [0, 0, 0], pts(|r| r.loss)),
        Series::new("pos", [214, 39, 40], pts(|r| r.loss_pos)),
        Series::new("cos", [31, 119, 180], pts(|r| r.loss_cos)),
        Series::new("sin", [44, 160, 44], pts(|r| r.loss_sin)),
        Series::new("width", [148, 103, 189], pts(|r| r.loss_width)),
    ];
    line_plot(&out.join("loss.svg"), &losses, "train loss", true)?;
    let acc: Vec<(f64, f64)> = history
        .iter()
        .filter_map(|r| r.val_accuracy.map(|a| (r.epoch as f64, a)))
        .collect();
    line_plot(
        &out.join("val_accuracy.svg"),
        &[Series::new("val accuracy", [214, 39, 40], acc)],
        "validation accuracy",
        false,
    )
}

/// `epoch 3/100 [#######.............] 12/45 loss 0.1234 lr 1.00e-3 2.1 s/step`
pub struct Progress {
    enabled: bool,
    started: Instant,
}

impl Progress {
    pub fn new(enabled: bool) -> Progress {
        Progress {
            enabled,
            started: Instant::now(),
        }
    }

    pub fn start_epoch(&mut self) {
        self.started = Instant::now();
    }

    #[allow(clippy::too_many_arguments)]
    pub fn step(&self, epoch: usize, epochs: usize, step: usize, steps: usize, loss: f64, lr: f64) {
        if !self.enabled {
            return;
        }
        let width = 20;
        let filled = (step * width).checked_div(steps).unwrap_or(width);
        let per_step = self.started.elapsed().as_secs_f64() / step.max(1) as f64;
        let bar: String = (0..width)
            .map(|i| if i < filled { '#' } else { '.' })
            .collect();
        let mut err = std::io::stderr().lock();
        let _ = write!(
            err,
            "\repoch {epoch}/{epochs} [{bar}] {step}/{steps} loss {loss:.4} lr {lr:.2e} {per_step:.2} s/step "
        );
        let _ = err.flush();
    }

    pub fn end_epoch(&self, r: &EpochRecord) {
        if !self.enabled {
            return;
        }
        let acc = r
            .val_accuracy
            .map(|a| format!(" val accuracy {:.2}%", 100.0 * a))
            .unwrap_or_default();
        let extra: String = [("teacher", r.loss_teacher), ("peak", r.loss_peak)]
            .iter()
            .filter_map(|(name, v)| v.map(|v| format!(" {name} {v:.4}")))
            .collect();
        eprintln!(
            "\repoch {} done: loss {:.4} (pos {:.4} cos {:.4} sin {:.4} width {:.4}{extra}){acc} in {:.1} s",
            r.epoch, r.loss, r.loss_pos, r.loss_cos, r.loss_sin, r.loss_width, r.seconds
        );
    }
}
