//! Loading weights: check a safetensors file against what the architecture
//! declares (names and shapes, first mismatch named), then build the network
//! on it.

use std::collections::{BTreeMap, HashMap};
use std::path::{Path, PathBuf};

use candle_core::{DType, Device, Tensor};
use candle_nn::{VarBuilder, VarMap};

use super::summary::is_buffer;
use super::{build, GraspNet, ModelSpec};
use crate::error::{Error, Result};

/// Variable names and shapes the architecture creates, sorted by name.
pub fn expected_vars(spec: &ModelSpec) -> Result<BTreeMap<String, Vec<usize>>> {
    let (varmap, _net) = build_random(spec, &Device::Cpu)?;
    let data = varmap.data().lock().expect("varmap lock poisoned");
    Ok(data
        .iter()
        .map(|(k, v)| (k.clone(), v.dims().to_vec()))
        .collect())
}

/// Build the network with fresh PyTorch-style initialisation, returning the
/// variable map that owns its parameters (for training and for tests).
pub fn build_random(spec: &ModelSpec, device: &Device) -> Result<(VarMap, Box<dyn GraspNet>)> {
    spec.validate()?;
    let varmap = VarMap::new();
    let vb = VarBuilder::from_varmap(&varmap, DType::F32, device);
    let net = build(spec, vb)?;
    // candle's batch_norm initialises running_var with ones and the rest with
    // zeros already; nothing to fix up here.
    Ok((varmap, net))
}

/// A randomly initialised network on constant tensors, as a loaded one would be.
/// Built on a [`VarMap`] its weights are `Var`s, which the fast kernels treat as
/// trainable and prepare again on every forward; a benchmark of that measures
/// the preparation, not the network.
pub fn random_inference_network(spec: &ModelSpec, device: &Device) -> Result<Box<dyn GraspNet>> {
    let (varmap, _) = build_random(spec, device)?;
    network_on_constants(spec, &varmap, device)
}

/// The network of `spec` on detached copies of `varmap`'s variables.
pub fn network_on_constants(
    spec: &ModelSpec,
    varmap: &VarMap,
    device: &Device,
) -> Result<Box<dyn GraspNet>> {
    let vb = VarBuilder::from_tensors(constants_of(varmap)?, DType::F32, device);
    Ok(build(spec, vb)?)
}

/// A variable map's current values as plain tensors (what a loaded weights
/// file gives), keyed by name.
pub fn constants_of(varmap: &VarMap) -> candle_core::Result<HashMap<String, Tensor>> {
    Ok(varmap
        .data()
        .lock()
        .map_err(|_| candle_core::Error::Msg("variable map lock poisoned".into()))?
        .iter()
        .map(|(k, v)| (k.clone(), v.as_tensor().detach()))
        .collect())
}

/// Trainable parameters of an architecture (BatchNorm buffers excluded).
pub fn param_count(spec: &ModelSpec) -> Result<usize> {
    let vars = expected_vars(spec)?;
    Ok(vars
        .iter()
        .filter(|(k, _)| !is_buffer(k))
        .map(|(_, s)| s.iter().product::<usize>())
        .sum())
}

/// Compare a tensor inventory (e.g. a file's) with what the architecture
/// expects; returns the first mismatch in name order as a sentence.
pub fn first_mismatch(
    expected: &BTreeMap<String, Vec<usize>>,
    found: &BTreeMap<String, Vec<usize>>,
) -> Option<String> {
    for (name, shape) in expected {
        match found.get(name) {
            None => {
                return Some(format!(
                    "tensor '{name}' {shape:?} is missing from the weights file"
                ))
            }
            Some(s) if s != shape => {
                return Some(format!(
                "tensor '{name}' has shape {s:?} in the file, the architecture expects {shape:?}"
            ))
            }
            _ => {}
        }
    }
    // PyTorch files may carry BatchNorm step counters; they are harmless.
    found
        .keys()
        .find(|k| !expected.contains_key(*k) && !k.ends_with(".num_batches_tracked"))
        .map(|k| format!("the weights file has tensor '{k}' that the architecture does not use"))
}

/// Where a network's weights come from.
#[derive(Clone, Debug, PartialEq, Eq)]
pub enum WeightsSource {
    /// A safetensors file.
    File(PathBuf),
    /// The default model compiled into the binary ([`super::embedded`]).
    Embedded,
}

impl WeightsSource {
    /// The path, or the embedded model's name (for logs and `GetModel`).
    pub fn describe(&self) -> String {
        match self {
            WeightsSource::File(p) => p.display().to_string(),
            WeightsSource::Embedded => super::embedded::NAME.to_string(),
        }
    }

    /// Lower-case hex SHA-256 of the weights as loaded.
    pub fn sha256(&self) -> Result<String> {
        match self {
            WeightsSource::File(p) => {
                let bytes = std::fs::read(p).map_err(|e| Error::io(p, e))?;
                Ok(super::embedded::hex_sha256(&bytes))
            }
            WeightsSource::Embedded => Ok(super::embedded::sha256()),
        }
    }
}

/// Read a safetensors file's tensor inventory and check its dtypes are float.
pub fn file_inventory(path: &Path) -> Result<BTreeMap<String, Vec<usize>>> {
    let bytes = std::fs::read(path).map_err(|e| Error::io(path, e))?;
    bytes_inventory(&bytes, &path.display().to_string())
}

/// The inventory of safetensors bytes; `origin` names them in errors.
fn bytes_inventory(bytes: &[u8], origin: &str) -> Result<BTreeMap<String, Vec<usize>>> {
    let st = safetensors::SafeTensors::deserialize(bytes)
        .map_err(|e| Error::WeightsMismatch(format!("{origin}: not a safetensors file: {e}")))?;
    let mut out = BTreeMap::new();
    for (name, view) in st.tensors() {
        use safetensors::Dtype;
        if !matches!(
            view.dtype(),
            Dtype::F32 | Dtype::F16 | Dtype::BF16 | Dtype::F64
        ) && !name.ends_with("num_batches_tracked")
        {
            return Err(Error::WeightsMismatch(format!(
                "{origin}: tensor '{name}' has dtype {:?}, expected a float type",
                view.dtype()
            )));
        }
        out.insert(name, view.shape().to_vec());
    }
    Ok(out)
}

/// Check `path` against `spec` and build the network on its tensors.
pub fn load_network(spec: &ModelSpec, path: &Path, device: &Device) -> Result<Box<dyn GraspNet>> {
    let bytes = std::fs::read(path).map_err(|e| Error::io(path, e))?;
    load_network_bytes(spec, &bytes, &path.display().to_string(), device)
}

/// [`load_network`] from a [`WeightsSource`].
pub fn load_source(
    spec: &ModelSpec,
    source: &WeightsSource,
    device: &Device,
) -> Result<Box<dyn GraspNet>> {
    match source {
        WeightsSource::File(p) => load_network(spec, p, device),
        WeightsSource::Embedded => load_network_bytes(
            spec,
            super::embedded::weights(),
            super::embedded::NAME,
            device,
        ),
    }
}

/// Check safetensors bytes against `spec` (names and shapes, first mismatch
/// named) and build the network on them.
pub fn load_network_bytes(
    spec: &ModelSpec,
    bytes: &[u8],
    origin: &str,
    device: &Device,
) -> Result<Box<dyn GraspNet>> {
    spec.validate()?;
    let expected = expected_vars(spec)?;
    let found = bytes_inventory(bytes, origin)?;
    if let Some(m) = first_mismatch(&expected, &found) {
        return Err(Error::WeightsMismatch(format!(
            "{origin} as {}: {m}",
            spec.id()
        )));
    }
    let tensors = candle_core::safetensors::load_buffer(bytes, device)?;
    let tensors = tensors
        .into_iter()
        .map(|(k, t)| Ok((k, t.to_dtype(DType::F32)?)))
        .collect::<Result<HashMap<String, Tensor>>>()?;
    let vb = VarBuilder::from_tensors(tensors, DType::F32, device);
    Ok(build(spec, vb)?)
}

/// Save a variable map as safetensors (the PyTorch key names are the map's keys).
pub fn save_varmap(varmap: &VarMap, path: &Path) -> Result<()> {
    varmap.save(path).map_err(Error::from)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn mismatch_names_first_problem() {
        let mut exp = BTreeMap::new();
        exp.insert("a.weight".to_string(), vec![2, 3]);
        exp.insert("b.weight".to_string(), vec![4]);
        let mut found = exp.clone();
        assert_eq!(first_mismatch(&exp, &found), None);
        found.insert("a.num_batches_tracked".into(), vec![]);
        assert_eq!(first_mismatch(&exp, &found), None);
        found.insert("b.weight".into(), vec![5]);
        assert!(first_mismatch(&exp, &found)
            .unwrap()
            .contains("'b.weight' has shape [5]"));
        found.remove("a.weight");
        assert!(first_mismatch(&exp, &found)
            .unwrap()
            .contains("'a.weight' [2, 3] is missing"));
    }

    #[test]
    fn every_network_returns_maps_of_a_padded_full_frame_shape() {
        // What InputGeometry::Full relies on: any sides that are multiples of
        // input_multiple (here not square, and not the trained size) come back
        // unchanged, for the fused inference path too.
        let dev = Device::Cpu;
        for arch in super::super::Arch::ALL {
            let spec = ModelSpec::preset(arch);
            let m = spec.input_multiple();
            let (h, w) = (m * (48 / m), m * (72 / m + 1));
            let (varmap, _) = build_random(&spec, &dev).unwrap();
            let net = network_on_constants(&spec, &varmap, &dev).unwrap();
            let x = Tensor::rand(-1f32, 1f32, (1, spec.in_channels(), h, w), &dev).unwrap();
            let y = net.forward_t(&x, false).unwrap();
            for t in [&y.pos, &y.cos, &y.sin, &y.width] {
                assert_eq!(t.dims(), &[1, 1, h, w], "{arch} at {h}x{w}");
            }
        }
    }

    #[test]
    fn network_on_constants_computes_what_the_trainable_one_does() {
        let dev = Device::Cpu;
        let mut spec = ModelSpec::preset(super::super::Arch::GrConvNet3);
        spec.input_size = 32;
        let (varmap, trainable) = build_random(&spec, &dev).unwrap();
        let constant = network_on_constants(&spec, &varmap, &dev).unwrap();
        let x = Tensor::rand(-1f32, 1f32, (2, spec.in_channels(), 32, 32), &dev).unwrap();
        let a = trainable.forward_t(&x, false).unwrap();
        let b = constant.forward_t(&x, false).unwrap();
        assert_eq!(b.pos.dims(), &[2, 1, 32, 32]);
        for (p, q) in [(&a.pos, &b.pos), (&a.cos, &b.cos), (&a.width, &b.width)] {
            let d = (p - q).unwrap().abs().unwrap().flatten_all().unwrap();
            let max = d.max(0).unwrap().to_scalar::<f32>().unwrap();
            assert!(max < 1e-4, "max difference {max}");
        }
    }
}
