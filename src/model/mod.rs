//! Grasp networks in candle. Every network maps `[N, C, H, W]` to four maps
//! `pos, cos, sin, width`, each `[N, 1, H, W]`; train/eval behaviour goes
//! through `forward_t(x, train)` so training reuses the same code.
//!
//! Post-processing is deliberately absent here: see [`crate::postprocess`].

pub mod card;
pub mod embedded;
pub mod ggcnn;
pub mod ggcnn2;
pub mod grconvnet;
pub mod layers;
pub mod mcfg;
pub mod spec;
pub mod summary;
pub mod weights;

use candle_core::{Result as CResult, Tensor};
use candle_nn::VarBuilder;

pub use card::ModelCard;
pub use spec::{Arch, McfgVariant, Modality, ModelSpec};

/// The four raw output maps of a grasp network, each `[N, 1, H, W]`.
#[derive(Clone, Debug)]
pub struct GraspMaps {
    pub pos: Tensor,
    pub cos: Tensor,
    pub sin: Tensor,
    pub width: Tensor,
}

impl GraspMaps {
    /// The maps of frame `i` of the batch, keeping the batch axis (`[1,1,H,W]`).
    pub fn frame(&self, i: usize) -> CResult<GraspMaps> {
        Ok(GraspMaps {
            pos: self.pos.narrow(0, i, 1)?,
            cos: self.cos.narrow(0, i, 1)?,
            sin: self.sin.narrow(0, i, 1)?,
            width: self.width.narrow(0, i, 1)?,
        })
    }

    pub fn batch_size(&self) -> usize {
        self.pos.dims().first().copied().unwrap_or(0)
    }
}

/// A grasp network: `[N, C, H, W]` in, [`GraspMaps`] out.
pub trait GraspNet: Send + Sync {
    fn forward_t(&self, x: &Tensor, train: bool) -> CResult<GraspMaps>;

    /// The feature map `[N, D, H, W]` that the four heads read, in eval mode,
    /// for a network whose heads are 1x1 convolutions over one map named
    /// `pos_output`, `cos_output`, `sin_output` and `width_output` (each head
    /// is then `w . features + b` per pixel); `None` for the others.
    /// `graspd refit-heads` solves heads over it.
    fn head_features(&self, _x: &Tensor) -> CResult<Option<Tensor>> {
        Ok(None)
    }
}

/// Build the network a spec describes, reading (or creating, for a `VarMap`)
/// its variables through `vb` under the PyTorch state_dict names.
pub fn build(spec: &ModelSpec, vb: VarBuilder) -> CResult<Box<dyn GraspNet>> {
    let net: Box<dyn GraspNet> = match spec.arch {
        Arch::McfgNet => Box::new(mcfg::McfgNet::new(vb, &mcfg::McfgConfig::from_spec(spec))?),
        Arch::GrConvNet3 => Box::new(grconvnet::GrConvNet3::new(
            vb,
            &grconvnet::GrConvNetConfig::from_spec(spec),
        )?),
        Arch::Ggcnn => Box::new(ggcnn::Ggcnn::new(vb, spec.modality.channels())?),
        Arch::Ggcnn2 => Box::new(ggcnn2::Ggcnn2::new(
            vb,
            &ggcnn2::Ggcnn2Config::from_spec(spec),
        )?),
    };
    Ok(net)
}

/// Largest absolute element-wise difference of two same-shape tensors, as f32
/// (parity and batch-invariance checks).
pub fn max_abs_diff(a: &Tensor, b: &Tensor) -> CResult<f32> {
    (a - b)?
        .abs()?
        .flatten_all()?
        .max(0)?
        .to_dtype(candle_core::DType::F32)?
        .to_scalar::<f32>()
}
