//! Layer table, parameter and FLOP counts for `model-info`.
//!
//! Layers in [`super::layers`] report themselves to a thread-local recorder
//! while one is active, so a single forward pass on a zero input yields the
//! exact table for any network without per-network bookkeeping.

use std::cell::{Cell, RefCell};
use std::time::Instant;

use candle_core::Tensor;
use serde::Serialize;

#[derive(Clone, Debug, Serialize, PartialEq)]
pub struct LayerRecord {
    /// The state_dict prefix of the layer (e.g. `res1.conv2`).
    pub name: String,
    pub kind: String,
    pub input_shape: Vec<usize>,
    pub output_shape: Vec<usize>,
    /// Trainable parameters (BatchNorm running statistics excluded, as PyTorch's `parameters()`).
    pub params: usize,
    /// Floating-point operations for this call, all frames of the batch (a
    /// multiply-add counts 2).
    pub flops: u64,
}

impl LayerRecord {
    pub fn new(name: &str, kind: &str, x: &Tensor, y: &Tensor, params: usize, flops: u64) -> Self {
        LayerRecord {
            name: name.to_string(),
            kind: kind.to_string(),
            input_shape: x.dims().to_vec(),
            output_shape: y.dims().to_vec(),
            params,
            flops,
        }
    }
}

thread_local! {
    static RECORDER: RefCell<Option<Vec<LayerRecord>>> = const { RefCell::new(None) };
    // When each record arrived, for `graspd bench --layers`; only while timing.
    static TIMES: RefCell<Option<Vec<Instant>>> = const { RefCell::new(None) };
    // Whether the timed forward keeps its fused kernels (see `unfused_for_table`).
    static FUSED: Cell<bool> = const { Cell::new(false) };
}

/// Whether layers must take their unfused path because a table is being
/// recorded: the layer table records every layer separately, but a timing of
/// the fused forward (what inference runs) lets fused kernels record the
/// layers they cover after computing them.
pub fn unfused_for_table() -> bool {
    recording() && !FUSED.with(Cell::get)
}

/// Whether a recorder is active on this thread (cheap; checked by every layer).
pub fn recording() -> bool {
    RECORDER.with(|r| r.borrow().is_some())
}

pub fn record(rec: LayerRecord) {
    RECORDER.with(|r| {
        if let Some(v) = r.borrow_mut().as_mut() {
            v.push(rec);
        }
    });
    TIMES.with(|t| {
        if let Some(v) = t.borrow_mut().as_mut() {
            v.push(Instant::now());
        }
    });
}

/// Run `f` with a recorder active and return what the layers reported.
pub fn with_recorder<T>(f: impl FnOnce() -> T) -> (T, Vec<LayerRecord>) {
    RECORDER.with(|r| *r.borrow_mut() = Some(Vec::new()));
    let out = f();
    let recs = RECORDER.with(|r| r.borrow_mut().take().unwrap_or_default());
    (out, recs)
}

/// [`with_recorder`] that also returns when `f` started and when each record
/// arrived: layers record right after computing (candle's CPU ops are eager),
/// so the gap before a record approximates that layer's time plus any
/// unrecorded glue (activations, concatenations) since the previous one.
/// With `fused`, fused kernels stay on and the first layer a kernel covers
/// carries its whole time (a folded BatchNorm then shows about 0 ms).
pub fn with_timed_recorder<T>(
    fused: bool,
    f: impl FnOnce() -> T,
) -> (T, Vec<LayerRecord>, Instant, Vec<Instant>) {
    TIMES.with(|t| *t.borrow_mut() = Some(Vec::new()));
    FUSED.with(|c| c.set(fused));
    let start = Instant::now();
    let (out, recs) = with_recorder(f);
    FUSED.with(|c| c.set(false));
    let times = TIMES.with(|t| t.borrow_mut().take().unwrap_or_default());
    (out, recs, start, times)
}

/// Sum of trainable parameters over a named-variable list, skipping BatchNorm
/// running statistics (they are buffers in PyTorch, not parameters).
pub fn count_trainable<'a>(vars: impl IntoIterator<Item = (&'a str, usize)>) -> usize {
    vars.into_iter()
        .filter(|(name, _)| !is_buffer(name))
        .map(|(_, n)| n)
        .sum()
}

/// BatchNorm running statistics are buffers, not parameters.
pub fn is_buffer(name: &str) -> bool {
    name.ends_with(".running_mean")
        || name.ends_with(".running_var")
        || name.ends_with(".num_batches_tracked")
}
