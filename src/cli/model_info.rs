//! `graspd model-info`: parameter count, FLOPs per frame, layer table and
//! input/output shapes, from one recorded forward pass on a zero input.

use candle_core::{DType, Device, Tensor};
use clap::Args;
use serde::Serialize;

use super::{DeviceArgs, Format, ModelArgs};
use crate::error::Result;
use crate::model::summary::{with_recorder, LayerRecord};
use crate::model::weights;

#[derive(Args, Debug)]
pub struct ModelInfoArgs {
    #[command(flatten)]
    pub model: ModelArgs,
    #[command(flatten)]
    pub device: DeviceArgs,
    #[arg(long, value_enum, default_value = "text")]
    pub format: Format,
}

#[derive(Serialize, Debug)]
pub struct ModelInfo {
    pub id: String,
    pub params: usize,
    /// Floating-point operations for one frame (multiply-add = 2).
    pub flops: u64,
    pub input_shape: Vec<usize>,
    pub output_shape: Vec<usize>,
    pub layers: Vec<LayerRecord>,
}

/// Build the architecture (random weights unless --weights) and measure it,
/// the forward pass on `device`.
pub fn model_info(args: &ModelArgs, device: &Device) -> Result<ModelInfo> {
    let card = args.resolve()?;
    let spec = card.spec();
    let net = match &args.weights {
        Some(w) => weights::load_network(&spec, w, device)?,
        None => weights::build_random(&spec, device)?.1,
    };
    let s = spec.input_size;
    let x = Tensor::zeros((1, spec.in_channels(), s, s), DType::F32, device)?;
    let (maps, layers) = with_recorder(|| net.forward_t(&x, false));
    let maps = maps?;
    Ok(ModelInfo {
        id: spec.id(),
        params: weights::param_count(&spec)?,
        flops: layers.iter().map(|l| l.flops).sum(),
        input_shape: x.dims().to_vec(),
        output_shape: maps.pos.dims().to_vec(),
        layers,
    })
}

pub fn run(a: ModelInfoArgs) -> Result<()> {
    let info = model_info(&a.model, &a.device.open()?)?;
    match a.format {
        Format::Json => println!(
            "{}",
            serde_json::to_string_pretty(&info).expect("serialisable")
        ),
        Format::Text => {
            println!("model {}", info.id);
            println!("params {} ({:.3} M)", info.params, info.params as f64 / 1e6);
            println!(
                "flops per frame {} ({:.2} GFLOP)",
                info.flops,
                info.flops as f64 / 1e9
            );
            println!(
                "input {:?} -> outputs pos/cos/sin/width {:?}",
                info.input_shape, info.output_shape
            );
            println!(
                "{:<34} {:<16} {:<20} {:<20} {:>9} {:>10}",
                "layer", "kind", "input", "output", "params", "MFLOP"
            );
            for l in &info.layers {
                println!(
                    "{:<34} {:<16} {:<20} {:<20} {:>9} {:>10.1}",
                    l.name,
                    l.kind,
                    format!("{:?}", l.input_shape),
                    format!("{:?}", l.output_shape),
                    l.params,
                    l.flops as f64 / 1e6
                );
            }
        }
    }
    Ok(())
}
