//! `graspd forward`: raw network outputs for a given input tensor, for parity
//! debugging by users porting models.

use std::collections::HashMap;
use std::path::PathBuf;

use candle_core::{DType, Device, Tensor};
use clap::Args;

use super::{DeviceArgs, ModelArgs};
use crate::error::{Error, Result};
use crate::model::weights;

#[derive(Args, Debug)]
pub struct ForwardArgs {
    #[command(flatten)]
    pub model: ModelArgs,
    #[command(flatten)]
    pub device: DeviceArgs,
    /// safetensors file holding tensor `x` of shape [N, C, H, W].
    #[arg(long)]
    pub input: PathBuf,
    /// Where to write `pos`, `cos`, `sin`, `width` (safetensors).
    #[arg(long)]
    pub output: PathBuf,
    /// Name of the input tensor.
    #[arg(long, default_value = "x")]
    pub tensor: String,
}

pub fn run(a: ForwardArgs) -> Result<()> {
    let card = a.model.resolve()?;
    let spec = card.spec();
    let device = a.device.open()?;
    let net = weights::load_source(&spec, &a.model.weights_source()?, &device)?;
    if !a.input.is_file() {
        return Err(Error::io(
            &a.input,
            std::io::Error::new(std::io::ErrorKind::NotFound, "input file not found"),
        ));
    }
    let mut inputs = candle_core::safetensors::load(&a.input, &Device::Cpu)
        .map_err(|e| Error::decode(a.input.display().to_string(), e))?;
    let x = inputs
        .remove(&a.tensor)
        .ok_or_else(|| {
            Error::invalid(format!(
                "{} has no tensor '{}'",
                a.input.display(),
                a.tensor
            ))
        })?
        .to_dtype(DType::F32)?
        .to_device(&device)?;
    check_input(&x, spec.in_channels())?;
    let maps = net.forward_t(&x, false)?;
    let out: HashMap<String, Tensor> = [
        ("pos", maps.pos),
        ("cos", maps.cos),
        ("sin", maps.sin),
        ("width", maps.width),
    ]
    .into_iter()
    .map(|(k, v)| Ok((k.to_string(), v.to_device(&Device::Cpu)?)))
    .collect::<Result<_>>()?;
    candle_core::safetensors::save(&out, &a.output).map_err(|e| match e {
        candle_core::Error::Io(io) => Error::io(&a.output, io),
        other => Error::from(other),
    })?;
    eprintln!(
        "wrote pos, cos, sin, width {:?} to {}",
        out["pos"].dims(),
        a.output.display()
    );
    Ok(())
}

fn check_input(x: &Tensor, channels: usize) -> Result<()> {
    match x.dims() {
        [_, c, h, w] if *c == channels && *h > 0 && *w > 0 => Ok(()),
        dims => Err(Error::invalid(format!(
            "input tensor has shape {dims:?}, expected [N, {channels}, H, W]"
        ))),
    }
}
