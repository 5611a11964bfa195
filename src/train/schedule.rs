//! The learning-rate schedule of the paper's recipe, as a PyTorch `LambdaLR`
//! stepped once per epoch: `lr(epoch) = base_lr * factor(epoch)` with
//!
//! ```text
//! factor(e) = w0 + (1 - w0) * e / (W - 1)   for e < W   (linear warm-up)
//! factor(e) = gamma^(e - W)                 for e >= W  (exponential decay)
//! ```
//!
//! `W = 5` warm-up epochs, `w0 = 0.2`, `gamma = 0.95`: the paper's (section 4.2)
//! `lr(epoch) = min((epoch + 1) / 5, 0.95^(epoch - 5))`, epochs counted from 0 as
//! `LambdaLR` does, so 0.2, 0.4, 0.6, 0.8, 1.0, 1.0, 0.95, ... (`W = 1` starts at
//! the base rate). Before the paper's section 4.2 was at hand the warm-up read
//! `w0 + (1 - w0) * e / W` (0.2, 0.36, ..., 0.84, 1.0); runs of that schedule
//! resume under this one.
//!
//! `W` and `gamma` can be changed (`graspd train --warmup-epochs --lr-decay`) for
//! fine-tuning: a run that starts from trained weights has no reason to drop to
//! 0.2x and warm up again, and `W = 0` with `gamma = 1` is a constant rate.

use serde::{Deserialize, Serialize};

use crate::error::{Error, Result};

#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
pub struct Schedule {
    pub base_lr: f64,
    pub warmup_epochs: usize,
    pub warmup_start: f64,
    pub gamma: f64,
}

impl Schedule {
    /// The paper's schedule around `base_lr` (1e-3 in the paper).
    pub fn paper(base_lr: f64) -> Schedule {
        Schedule {
            base_lr,
            warmup_epochs: 5,
            warmup_start: 0.2,
            gamma: 0.95,
        }
    }

    /// The paper's schedule with `warmup_epochs` and `gamma` replaced.
    pub fn with(base_lr: f64, warmup_epochs: usize, gamma: f64) -> Result<Schedule> {
        if !(base_lr.is_finite() && base_lr > 0.0) {
            return Err(Error::invalid(format!(
                "the learning rate must be a positive number, not {base_lr}"
            )));
        }
        if !(gamma.is_finite() && gamma > 0.0 && gamma <= 1.0) {
            return Err(Error::invalid(format!(
                "the learning-rate decay must be in (0, 1], not {gamma}"
            )));
        }
        Ok(Schedule {
            warmup_epochs,
            gamma,
            ..Schedule::paper(base_lr)
        })
    }

    /// Whether this is the paper's schedule around its own `base_lr`.
    pub fn is_paper(&self) -> bool {
        *self == Schedule::paper(self.base_lr)
    }

    /// How it differs from the paper's, for run fingerprints and model cards:
    /// `None` for the paper's schedule, so the fingerprints of runs started before
    /// the schedule could be changed stay the same and those runs still resume.
    pub fn difference(&self) -> Option<String> {
        (!self.is_paper()).then(|| {
            format!(
                "warm-up {} epochs from {}x, decay {}",
                self.warmup_epochs, self.warmup_start, self.gamma
            )
        })
    }

    /// The `LambdaLR` multiplier for 0-based `epoch`.
    pub fn factor(&self, epoch: usize) -> f64 {
        if epoch < self.warmup_epochs {
            if self.warmup_epochs == 1 {
                return 1.0;
            }
            let t = epoch as f64 / (self.warmup_epochs - 1) as f64;
            self.warmup_start + (1.0 - self.warmup_start) * t
        } else {
            self.gamma.powi((epoch - self.warmup_epochs) as i32)
        }
    }

    pub fn lr(&self, epoch: usize) -> f64 {
        self.base_lr * self.factor(epoch)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn paper_schedule_epochs_0_to_10() {
        // python3 (the paper's section 4.2 formula):
        //   f = lambda e: min((e + 1) / 5, 0.95 ** (e - 5))
        //   [1e-3 * f(e) for e in range(11)]
        //   -> [0.0002, 0.0004, 0.0006, 0.0008, 0.001, 0.001,
        //       0.00095, 0.0009025, 0.000857375, 0.0008145062499999999,
        //       0.0007737809374999998]
        let want = [
            0.0002,
            0.0004,
            0.0006,
            0.0008,
            0.001,
            0.001,
            0.00095,
            0.0009025,
            0.000857375,
            0.0008145062499999999,
            0.0007737809374999998,
        ];
        let s = Schedule::paper(1e-3);
        for (e, w) in want.iter().enumerate() {
            let got = s.lr(e);
            assert!((got - w).abs() < 1e-15, "epoch {e}: {got} vs {w}");
        }
    }

    #[test]
    fn fine_tune_schedules() {
        // python3:
        //   [3e-4 * (0.9 ** e) for e in range(4)]   # W = 0, gamma 0.9
        //   -> [0.0003, 0.00027, 0.00024300000000000002, 0.00021870000000000003]
        let s = Schedule::with(3e-4, 0, 0.9).unwrap();
        let want = [
            0.0003,
            0.00027,
            0.00024300000000000002,
            0.00021870000000000003,
        ];
        for (e, w) in want.iter().enumerate() {
            assert!((s.lr(e) - w).abs() < 1e-15, "epoch {e}: {} vs {w}", s.lr(e));
        }
        assert_eq!(
            s.difference().as_deref(),
            Some("warm-up 0 epochs from 0.2x, decay 0.9")
        );

        let constant = Schedule::with(1e-4, 0, 1.0).unwrap();
        assert!((0..20).all(|e| constant.lr(e) == 1e-4));

        // Two warm-up epochs: 0.2x, 1x, then 1x and the decay; one: 1x at once.
        let short = Schedule::with(1e-3, 2, 0.95).unwrap();
        let got: Vec<f64> = (0..4).map(|e| short.factor(e)).collect();
        let want = [0.2, 1.0, 1.0, 0.95];
        for (g, w) in got.iter().zip(want) {
            assert!((g - w).abs() < 1e-12, "{got:?}");
        }
        let one = Schedule::with(1e-3, 1, 0.5).unwrap();
        let got: Vec<f64> = (0..3).map(|e| one.factor(e)).collect();
        let want = [1.0, 1.0, 0.5];
        for (g, w) in got.iter().zip(want) {
            assert!((g - w).abs() < 1e-12, "{got:?}");
        }

        let paper = Schedule::with(1e-3, 5, 0.95).unwrap();
        assert_eq!(paper, Schedule::paper(1e-3));
        assert!(paper.is_paper());
        assert_eq!(paper.difference(), None);
    }

    #[test]
    fn bad_schedules_are_refused() {
        for (lr, g) in [
            (0.0, 0.95),
            (-1e-3, 0.95),
            (f64::NAN, 0.95),
            (1e-3, 0.0),
            (1e-3, 1.5),
        ] {
            let e = Schedule::with(lr, 5, g).unwrap_err().to_string();
            assert!(e.contains("must be"), "{lr} {g}: {e}");
        }
    }
}
