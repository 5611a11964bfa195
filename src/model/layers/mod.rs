//! Building blocks shared by every network: thin wrappers over candle's ops that
//! (a) keep the PyTorch state_dict key layout (`vb.pp(name)` + `weight`/`bias`),
//! (b) handle what candle's ops do not (per-axis padding, bilinear resize with a
//! backward pass), and (c) report themselves to the layer recorder in
//! [`super::summary`] so `model-info` needs no per-network bookkeeping.

mod batch_norm;
mod conv;
mod conv_transpose;
mod ops;

pub use batch_norm::{collect_batch_statistics, with_frozen_statistics, BatchNorm2d};
pub use conv::{forward_stacked, forward_summed, Conv2d, ConvSpec};
pub use conv_transpose::{ConvTranspose2d, ConvTransposeSpec};
pub use ops::{
    amax_keepdim, cat_channels, dropout_state, gelu_tanh, max_pool2d, resize_bilinear,
    set_dropout_seed, to_f32, Dropout, Linear,
};
