//! An experiment, not a product command: refit the angle heads (`cos_output`,
//! `sin_output`, 1x1 convs over the last decoder stage) of MCFG-Net weights by
//! least squares on the grasp pixels of the deployment views of labelled frames,
//! every other weight kept (`models/checkpoints/runs-28-34.md` has why and what
//! it measured):
//!
//!   cargo run --release --example refit_heads -- WEIGHTS OUT BACKGROUND_WEIGHT \
//!       cornell:DIR jacquard:DIR ...
//!
//! At most the first 100 frames of each dataset are used. Grasp pixels (pos
//! target 1) weigh 1; every 7th background pixel weighs 7 x BACKGROUND_WEIGHT
//! (0: grasp pixels only). The decoder's features are read through the heads
//! themselves: pass j sets the four heads to unit vectors picking channels
//! 4j..4j+3, so no model code changes. OUT has no card: copy the input's.
#[global_allocator]
static GLOBAL: mimalloc::MiMalloc = mimalloc::MiMalloc;

use candle_core::{DType, Device, Tensor};
use candle_nn::VarBuilder;
use graspd::model::{build, Arch, GraspNet, ModelSpec};
use graspd::train::augment::{prepare, Draw};
use graspd::train::FullAug;
use std::collections::HashMap;

type R<T> = Result<T, Box<dyn std::error::Error>>;
const HEADS: [&str; 4] = ["pos_output", "cos_output", "sin_output", "width_output"];

fn main() -> R<()> {
    let a: Vec<String> = std::env::args().collect();
    let (wpath, out, bg) = (&a[1], &a[2], a[3].parse::<f64>()?);
    let spec = ModelSpec::preset(Arch::McfgNet);
    let dev = Device::Cpu;
    let base: HashMap<String, Tensor> = candle_core::safetensors::load(wpath, &dev)?;
    let d = base["cos_output.weight"].dims()[1];
    // Pass j reads channels 4j..4j+3 through the four heads.
    let mut nets: Vec<Box<dyn GraspNet>> = Vec::new();
    for j in 0..d.div_ceil(4) {
        let mut m = base.clone();
        for (h, name) in HEADS.iter().enumerate() {
            let mut w = vec![0f32; d];
            if 4 * j + h < d {
                w[4 * j + h] = 1.0;
            }
            m.insert(
                format!("{name}.weight"),
                Tensor::from_vec(w, (1, d, 1, 1), &dev)?,
            );
            m.insert(format!("{name}.bias"), Tensor::zeros(1, DType::F32, &dev)?);
        }
        nets.push(build(&spec, VarBuilder::from_tensors(m, DType::F32, &dev))?);
    }
    let s = spec.input_size;
    let k = d + 1;
    let mut ata = vec![0f64; k * k];
    let mut atb = [vec![0f64; k], vec![0f64; k]];
    let (mut ng, mut nb) = (0usize, 0usize);
    for spec_str in &a[4..] {
        let src = graspd::train::sources::open(spec_str)?;
        let n = src.len().min(100);
        for i in 0..n {
            let raw = src.load(i)?;
            let draw = Draw::Full(FullAug {
                frame_centred: true,
                ..FullAug::IDENTITY
            });
            let p = prepare(&raw.frame, &raw.rects, src.pipeline(), &spec, draw)?;
            let x = Tensor::from_slice(&p.input, (1, spec.in_channels(), s, s), &dev)?;
            let mut feat = vec![0f32; d * s * s];
            for (j, net) in nets.iter().enumerate() {
                let o = net.forward_t(&x, false)?;
                for (h, t) in [&o.pos, &o.cos, &o.sin, &o.width].iter().enumerate() {
                    if 4 * j + h < d {
                        let v: Vec<f32> = t.flatten_all()?.to_vec1()?;
                        feat[(4 * j + h) * s * s..][..s * s].copy_from_slice(&v);
                    }
                }
            }
            let t = &p.targets;
            for px in 0..s * s {
                let wgt = if t.pos[px] > 0.0 {
                    ng += 1;
                    1.0
                } else {
                    // Background subsampled (every 7th pixel) at weight bg.
                    if px % 7 != 0 || bg == 0.0 {
                        continue;
                    }
                    nb += 1;
                    bg * 7.0
                };
                let mut f: Vec<f64> = (0..d).map(|c| feat[c * s * s + px] as f64).collect();
                f.push(1.0);
                for r in 0..k {
                    for c in 0..k {
                        ata[r * k + c] += wgt * f[r] * f[c];
                    }
                    atb[0][r] += wgt * f[r] * t.cos[px] as f64;
                    atb[1][r] += wgt * f[r] * t.sin[px] as f64;
                }
            }
        }
        eprintln!("{spec_str}: {n} frames");
    }
    eprintln!("grasp px {ng}, background px {nb}");
    let m =
        nalgebra::DMatrix::from_row_slice(k, k, &ata) + nalgebra::DMatrix::identity(k, k) * 1e-3;
    let chol = m.cholesky().ok_or("not positive definite")?;
    let mut outw = base.clone();
    for (h, name) in [(0usize, "cos_output"), (1, "sin_output")] {
        let sol = chol.solve(&nalgebra::DVector::from_vec(atb[h].clone()));
        let w: Vec<f32> = sol.iter().take(d).map(|&v| v as f32).collect();
        let old: Vec<f32> = base[&format!("{name}.weight")].flatten_all()?.to_vec1()?;
        let nrm = |v: &[f32]| v.iter().map(|x| x * x).sum::<f32>().sqrt();
        eprintln!(
            "{name}: weight norm {:.3} -> {:.3}, bias {:.3}",
            nrm(&old),
            nrm(&w),
            sol[d]
        );
        outw.insert(
            format!("{name}.weight"),
            Tensor::from_vec(w, (1, d, 1, 1), &dev)?,
        );
        outw.insert(
            format!("{name}.bias"),
            Tensor::from_vec(vec![sol[d] as f32], 1, &dev)?,
        );
    }
    candle_core::safetensors::save(&outw, out)?;
    Ok(())
}
