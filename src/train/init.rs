//! Seeded PyTorch-default initialisation of a freshly built network.
//!
//! candle's CPU random generator cannot be seeded, so the values the layers
//! drew at construction are overwritten here from our own [`Rng`], in variable
//! name order: conv / transposed-conv / linear weights and their biases
//! `U(-1/sqrt(fan_in), 1/sqrt(fan_in))` with PyTorch's `fan_in = size(1) *
//! receptive field` (for a transposed conv that is `out_channels * k * k`, as in
//! PyTorch), BatchNorm weight 1, bias 0, running mean 0, running variance 1.

use candle_core::Tensor;
use candle_nn::VarMap;

use crate::error::{Error, Result};
use crate::rng::Rng;

pub fn init_varmap(varmap: &VarMap, rng: &mut Rng) -> Result<()> {
    let data = varmap
        .data()
        .lock()
        .map_err(|_| Error::invalid("variable map lock poisoned"))?;
    let mut names: Vec<&String> = data.keys().collect();
    names.sort();
    for name in names {
        let var = &data[name];
        let dims = var.dims().to_vec();
        let (prefix, leaf) = name.rsplit_once('.').unwrap_or(("", name.as_str()));
        let is_bn = data.contains_key(&format!("{prefix}.running_mean"));
        let n: usize = dims.iter().product();
        let values: Vec<f32> = match (leaf, is_bn) {
            ("running_mean", _) | ("bias", true) => vec![0.0; n],
            ("running_var", _) | ("weight", true) => vec![1.0; n],
            _ => {
                let fan_in = fan_in_of(&data, prefix, leaf, &dims).ok_or_else(|| {
                    Error::invalid(format!(
                        "cannot tell the fan-in of variable '{name}' {dims:?} for initialisation"
                    ))
                })?;
                let bound = 1.0 / (fan_in as f64).sqrt();
                (0..n)
                    .map(|_| rng.uniform_in(-bound, bound) as f32)
                    .collect()
            }
        };
        let t = Tensor::from_vec(values, dims.as_slice(), var.device())?.to_dtype(var.dtype())?;
        var.set(&t)?;
    }
    Ok(())
}

/// `size(1) * prod(size(2..))` of the layer's weight (a bias uses its weight's).
fn fan_in_of(
    data: &std::collections::HashMap<String, candle_core::Var>,
    prefix: &str,
    leaf: &str,
    dims: &[usize],
) -> Option<usize> {
    let wdims: Vec<usize> = if leaf == "weight" {
        dims.to_vec()
    } else {
        data.get(&format!("{prefix}.weight"))?.dims().to_vec()
    };
    if wdims.len() < 2 {
        return None;
    }
    Some(wdims[1..].iter().product())
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::model::{weights::build_random, Arch, ModelSpec};
    use candle_core::Device;

    fn flat(varmap: &VarMap) -> Vec<(String, Vec<f32>)> {
        let data = varmap.data().lock().unwrap();
        let mut v: Vec<_> = data
            .iter()
            .map(|(k, t)| {
                (
                    k.clone(),
                    t.as_tensor().flatten_all().unwrap().to_vec1().unwrap(),
                )
            })
            .collect();
        v.sort_by(|a, b| a.0.cmp(&b.0));
        v
    }

    #[test]
    fn seeded_init_is_reproducible_and_in_bounds() {
        let mut spec = ModelSpec::preset(Arch::GrConvNet3);
        spec.input_size = 32;
        spec.channel_size = 4;
        let (a, _) = build_random(&spec, &Device::Cpu).unwrap();
        let (b, _) = build_random(&spec, &Device::Cpu).unwrap();
        init_varmap(&a, &mut Rng::new(5)).unwrap();
        init_varmap(&b, &mut Rng::new(5)).unwrap();
        let (fa, fb) = (flat(&a), flat(&b));
        assert_eq!(fa, fb);
        for (name, vals) in &fa {
            if name.ends_with("running_var") {
                assert!(vals.iter().all(|&v| v == 1.0));
            }
        }
        // conv1 of GR-ConvNet3: weight [channel_size, 4, 9, 9], fan_in 4*81.
        let (_, w) = fa.iter().find(|(k, _)| k == "conv1.weight").unwrap();
        let bound = 1.0 / (4.0f32 * 81.0).sqrt();
        assert!(w.iter().all(|v| v.abs() <= bound));
        assert!(w.iter().any(|v| v.abs() > 0.5 * bound));
        init_varmap(&b, &mut Rng::new(6)).unwrap();
        assert_ne!(fa, flat(&b));
    }
}
