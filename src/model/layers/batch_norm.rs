//! BatchNorm2d with PyTorch key names, recorded for `model-info`.

use std::cell::{Cell, RefCell};

use candle_core::{DType, ModuleT, Result, Tensor, Var};
use candle_nn::{BatchNormConfig, VarBuilder};

use super::conv::finish_unfused;
use crate::kernels::{self, Act, BatchStats};
use crate::model::summary::{self, LayerRecord};

/// `nn.BatchNorm2d` (eps 1e-5, momentum 0.1): keys weight, bias, running_mean, running_var.
#[derive(Clone, Debug)]
pub struct BatchNorm2d {
    name: String,
    inner: candle_nn::BatchNorm,
    channels: usize,
}

impl BatchNorm2d {
    pub fn new(vb: VarBuilder, channels: usize) -> Result<Self> {
        let cfg = BatchNormConfig {
            eps: 1e-5,
            remove_mean: true,
            affine: true,
            momentum: 0.1,
        };
        let name = vb.prefix();
        let inner = candle_nn::batch_norm(channels, cfg, vb)?;
        Ok(BatchNorm2d {
            name,
            inner,
            channels,
        })
    }
    pub fn inner(&self) -> &candle_nn::BatchNorm {
        &self.inner
    }

    /// Train mode through the one-op kernel; the running statistics are
    /// updated as candle-nn and PyTorch do (momentum 0.1, unbiased variance).
    fn forward_train_fused(
        &self,
        x: &Tensor,
        gamma: &Tensor,
        beta: &Tensor,
        act: Act,
    ) -> Result<Tensor> {
        let (y, stats) = kernels::batch_norm_train(x, gamma, beta, self.inner.eps(), act)?;
        if collecting() {
            report(&self.name, stats.clone());
        }
        let m = self.inner.momentum();
        let unbiased = stats.count as f64 / (stats.count as f64 - 1.0);
        let dev = x.device();
        let mean = Tensor::from_vec(stats.mean, self.channels, dev)?;
        let var = Tensor::from_vec(stats.var, self.channels, dev)?;
        // The inner BatchNorm holds its running statistics as `Var`s, so
        // `from_tensor` hands back those same variables, not copies.
        let running_mean = Var::from_tensor(self.inner.running_mean())?;
        let running_var = Var::from_tensor(self.inner.running_var())?;
        running_mean.set(&((running_mean.as_tensor() * (1.0 - m))? + (mean * m)?)?)?;
        running_var.set(&((running_var.as_tensor() * (1.0 - m))? + (var * (m * unbiased))?)?)?;
        Ok(y)
    }

    /// `act(bn(x))`. In train mode on the kernels the activation runs inside
    /// the BatchNorm op (one autograd node, see `kernels::batch_norm_train`);
    /// elsewhere it follows as its own op.
    pub fn forward_act(&self, x: &Tensor, train: bool, act: Act) -> Result<Tensor> {
        if train && frozen() {
            let y = self.forward_frozen(x, act)?;
            self.record(x, &y, false);
            return Ok(y);
        }
        if let Some((gamma, beta)) = self.inner.weight_and_bias() {
            if train && x.rank() == 4 && kernels::serves(&[x, gamma, beta]) {
                let y = self.forward_train_fused(x, gamma, beta, act)?;
                self.record(x, &y, false);
                return Ok(y);
            }
        }
        // The fused kernel reports the statistics it computed; this path has
        // none to hand, so they are computed only when asked.
        if train && collecting() {
            report(&self.name, channel_statistics(x)?);
        }
        let y = self.inner.forward_t(x, train)?;
        self.record(x, &y, false);
        finish_unfused(y, act, None)
    }
}

impl BatchNorm2d {
    /// `act(bn(x))` in train mode under [`with_frozen_statistics`]: the
    /// eval-mode map `x * scale + shift`, `scale = gamma / sqrt(running_var +
    /// eps)`, `shift = beta - running_mean * scale`, with the gradient to
    /// gamma, beta and the input (one kernel op, or candle-nn's eval mode
    /// where the kernels do not serve). The running statistics are neither
    /// trained nor updated.
    fn forward_frozen(&self, x: &Tensor, act: Act) -> Result<Tensor> {
        if let Some((gamma, beta)) = self.inner.weight_and_bias() {
            if x.rank() == 4 && kernels::serves(&[x, gamma, beta]) {
                let mean = self.inner.running_mean().to_vec1()?;
                let var = self.inner.running_var().to_vec1()?;
                let eps = self.inner.eps();
                return kernels::batch_norm_frozen(x, gamma, beta, mean, var, eps, act);
            }
        }
        // Elsewhere candle-nn's eval map: its autograd reaches the running
        // statistics too, but Adam skips them (buffers) and nothing sets them.
        finish_unfused(self.inner.forward_t(x, false)?, act, None)
    }
}

impl ModuleT for BatchNorm2d {
    fn forward_t(&self, x: &Tensor, train: bool) -> Result<Tensor> {
        self.forward_act(x, train, Act::None)
    }
}

thread_local! {
    // Set while `collect_batch_statistics` runs a forward on this thread.
    static COLLECTOR: RefCell<Option<Vec<(String, BatchStats)>>> = const { RefCell::new(None) };
}

thread_local! {
    // Set while `with_frozen_statistics` runs on this thread.
    static FROZEN: Cell<bool> = const { Cell::new(false) };
}

fn frozen() -> bool {
    FROZEN.with(|f| f.get())
}

/// Runs `f` (a train-mode forward and its backward, on this thread) with
/// every BatchNorm2d normalising by its running statistics and leaving them
/// as they are: gamma and beta still train, dropout and the rest of train
/// mode are unchanged. The network then trains as it is served, and small
/// batches no longer set its statistics (`graspd train --freeze-batchnorm`:
/// a fine-tune at batch 4 otherwise moves every layer's statistics towards
/// its last few batches, which `models/checkpoints/runs-10-16.md` found the
/// default very sensitive to).
pub fn with_frozen_statistics<T>(f: impl FnOnce() -> T) -> T {
    struct Reset(bool);
    impl Drop for Reset {
        fn drop(&mut self) {
            FROZEN.with(|c| c.set(self.0));
        }
    }
    let _reset = Reset(FROZEN.with(|c| c.replace(true)));
    f()
}

fn collecting() -> bool {
    COLLECTOR.with(|c| c.borrow().is_some())
}

fn report(layer: &str, stats: BatchStats) {
    COLLECTOR.with(|c| {
        if let Some(v) = c.borrow_mut().as_mut() {
            v.push((layer.to_string(), stats));
        }
    });
}

/// Runs `forward` (a train-mode forward on this thread) and returns, beside
/// its result, every BatchNorm2d layer's batch statistics in call order:
/// name, per-channel mean and biased variance, elements per channel. What
/// `graspd bn-stats` recomputes the running statistics from.
pub fn collect_batch_statistics<T>(
    forward: impl FnOnce() -> Result<T>,
) -> Result<(T, Vec<(String, BatchStats)>)> {
    struct Reset;
    impl Drop for Reset {
        fn drop(&mut self) {
            COLLECTOR.with(|c| c.borrow_mut().take());
        }
    }
    if collecting() {
        return Err(candle_core::Error::Msg(
            "BatchNorm statistics are already being collected on this thread".into(),
        ));
    }
    COLLECTOR.with(|c| *c.borrow_mut() = Some(Vec::new()));
    let _reset = Reset;
    let out = forward()?;
    let stats = COLLECTOR
        .with(|c| c.borrow_mut().take())
        .unwrap_or_default();
    Ok((out, stats))
}

/// Per-channel mean and biased variance of `[n, c, h, w]` (or `[n, c]`).
fn channel_statistics(x: &Tensor) -> Result<BatchStats> {
    let c = x.dim(1)?;
    // [c, everything else]: one row per channel.
    let rows = x
        .to_dtype(DType::F32)?
        .transpose(0, 1)?
        .contiguous()?
        .reshape((c, ()))?;
    let count = rows.dim(1)?;
    let mean = rows.mean_keepdim(1)?;
    let var = rows.broadcast_sub(&mean)?.sqr()?.mean_keepdim(1)?;
    Ok(BatchStats {
        mean: mean.flatten_all()?.to_vec1()?,
        var: var.flatten_all()?.to_vec1()?,
        count,
    })
}

impl BatchNorm2d {
    /// Report one call to the layer table; `folded`: a fused kernel folded
    /// it into the conv before it, so it did no work of its own.
    pub(crate) fn record(&self, x: &Tensor, y: &Tensor, folded: bool) {
        if summary::recording() {
            let flops = if folded { 0 } else { 2 * x.elem_count() as u64 };
            summary::record(LayerRecord::new(
                &self.name,
                "BatchNorm2d",
                x,
                y,
                2 * self.channels,
                flops,
            ));
        }
    }
}
