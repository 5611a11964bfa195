//! `[faults]`: failures injected on purpose, off by default. They let an
//! operator rehearse what a failing network looks like from outside (alerts on
//! `graspd_backend_errors_total`, clients that retry INTERNAL) and let the test
//! suite prove over real sockets that a batch whose forward pass panics or
//! fails is answered INTERNAL, frame by frame, while the service stays ready.
//! `graspd serve` logs a warning whenever one is set.

use serde::{Deserialize, Serialize};

#[derive(Clone, Debug, Default, PartialEq, Eq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct FaultsConfig {
    /// Every Nth batch after warm-up panics inside the forward pass (0 = never).
    pub backend_panic_every: u64,
    /// Every Nth batch after warm-up fails with an error (0 = never). Where a
    /// batch is due for both, it panics.
    pub backend_error_every: u64,
}

impl FaultsConfig {
    pub fn enabled(&self) -> bool {
        self.backend_panic_every > 0 || self.backend_error_every > 0
    }
}
