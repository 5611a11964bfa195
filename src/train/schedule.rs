//! The learning-rate schedule of the paper's recipe, as a PyTorch `LambdaLR`
//! stepped once per epoch: `lr(epoch) = base_lr * factor(epoch)` with
//!
//! ```text
//! factor(e) = w0 + (1 - w0) * e / W     for e < W   (linear warm-up)
//! factor(e) = gamma^(e - W)             for e >= W  (exponential decay)
//! ```
//!
//! `W = 5` warm-up epochs, `w0 = 0.2`, `gamma = 0.95`; epochs count from 0, so the
//! first epoch trains at `0.2 * base_lr` and epoch 5 is the first at `base_lr`.

use serde::{Deserialize, Serialize};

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

    /// The `LambdaLR` multiplier for 0-based `epoch`.
    pub fn factor(&self, epoch: usize) -> f64 {
        if epoch < self.warmup_epochs {
            let t = epoch as f64 / self.warmup_epochs as f64;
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
        // python3:
        //   f = lambda e: 0.2 + 0.8 * e / 5 if e < 5 else 0.95 ** (e - 5)
        //   [1e-3 * f(e) for e in range(11)]
        //   -> [0.0002, 0.00035999999999999997, 0.0005200000000000001,
        //       0.0006800000000000002, 0.0008400000000000001, 0.001, 0.00095,
        //       0.0009025, 0.000857375, 0.0008145062499999999, 0.0007737809374999998]
        let want = [
            0.0002,
            0.00035999999999999997,
            0.0005200000000000001,
            0.0006800000000000002,
            0.0008400000000000001,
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
}
