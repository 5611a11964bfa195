//! What the Open Inference Protocol says about the served model: its names, its
//! tensors (metadata and Triton's model configuration) and its statistics, in a
//! transport-neutral form that `grpc.rs` and `rest.rs` each render.

use super::tensor::Datatype;
use crate::server::AppState;
use crate::service::ServiceError;

/// The one version graspd serves (OIP models are versioned; graspd's is the
/// process's weights).
pub const VERSION: &str = "1";
/// Accepted besides the model id, so a client need not know which network runs.
pub const ALIAS: &str = "graspd";
pub const PLATFORM: &str = "graspd";
/// Protocol extensions implemented (names from the specification's list).
pub const EXTENSIONS: [&str; 4] = [
    "binary_tensor_data",
    "model_configuration",
    "statistics",
    "parameters",
];

pub const RGB: &str = "RGB";
pub const DEPTH: &str = "DEPTH";
pub const RGB_ENCODED: &str = "RGB_ENCODED";
pub const DEPTH_ENCODED: &str = "DEPTH_ENCODED";
pub const GRASPS: &str = "GRASPS";
pub const GRASP_COUNT: &str = "GRASP_COUNT";
pub const POSES: &str = "POSES";
pub const QUALITY: &str = "QUALITY";
pub const ANGLE: &str = "ANGLE";
pub const WIDTH: &str = "WIDTH";

/// Answered when no output is named; the maps only on request.
pub const DEFAULT_OUTPUTS: [&str; 3] = [GRASPS, GRASP_COUNT, POSES];
pub const MAP_OUTPUTS: [&str; 3] = [QUALITY, ANGLE, WIDTH];

/// One tensor as metadata and configuration describe it.
#[derive(Clone, Debug, PartialEq)]
pub struct TensorSpec {
    pub name: &'static str,
    pub datatype: Datatype,
    /// With the batch dimension first; -1 where it varies.
    pub shape: Vec<i64>,
    /// Inputs only: a request may leave it out.
    pub optional: bool,
}

fn spec(name: &'static str, datatype: Datatype, shape: &[i64], optional: bool) -> TensorSpec {
    TensorSpec {
        name,
        datatype,
        shape: shape.to_vec(),
        optional,
    }
}

/// Every input is optional on its own: a frame needs the image (or images) its
/// network's modality reads, raw or encoded, and a depth image for poses; the
/// request path says precisely which is missing.
pub fn inputs() -> Vec<TensorSpec> {
    vec![
        spec(RGB, Datatype::Uint8, &[-1, -1, -1, 3], true),
        spec(DEPTH, Datatype::Fp32, &[-1, -1, -1], true),
        spec(RGB_ENCODED, Datatype::Bytes, &[-1], true),
        spec(DEPTH_ENCODED, Datatype::Bytes, &[-1], true),
    ]
}

/// `side`: the network's input (and map) size.
pub fn outputs(side: usize) -> Vec<TensorSpec> {
    let s = side as i64;
    vec![
        spec(GRASPS, Datatype::Fp32, &[-1, -1, 6], false),
        spec(GRASP_COUNT, Datatype::Int32, &[-1], false),
        spec(POSES, Datatype::Fp64, &[-1, -1, 8], false),
        spec(QUALITY, Datatype::Fp32, &[-1, s, s], false),
        spec(ANGLE, Datatype::Fp32, &[-1, s, s], false),
        spec(WIDTH, Datatype::Fp32, &[-1, s, s], false),
    ]
}

/// The model as metadata and configuration describe it.
#[derive(Clone, Debug)]
pub struct ModelDescription {
    pub name: String,
    pub inputs: Vec<TensorSpec>,
    pub outputs: Vec<TensorSpec>,
    pub max_batch_size: usize,
    pub max_queue_delay_us: u64,
    /// "cpu" or "gpu": where the instance runs.
    pub gpu: bool,
}

pub fn describe(state: &AppState) -> ModelDescription {
    let engine = state.svc.engine().config();
    ModelDescription {
        name: state.svc.model_id(),
        inputs: inputs(),
        outputs: outputs(state.svc.spec().input_size),
        max_batch_size: state.max_batch_size,
        max_queue_delay_us: engine.max_wait.as_micros() as u64,
        gpu: state.gpu,
    }
}

/// Triton's `dims` (without the batch dimension, since max_batch_size > 0) and,
/// for a per-frame scalar, the `reshape` to its real shape: Triton has no
/// empty `dims`, so `[N]` is written dims `[1]` reshaped to `[]`.
pub fn config_dims(t: &TensorSpec) -> (Vec<i64>, Option<Vec<i64>>) {
    match &t.shape[1..] {
        [] => (vec![1], Some(Vec::new())),
        d => (d.to_vec(), None),
    }
}

/// Checks a request's model name and version; the served id is returned.
pub fn resolve(state: &AppState, name: &str, version: &str) -> Result<String, ServiceError> {
    let id = state.svc.model_id();
    if name != id && name != ALIAS {
        return Err(ServiceError::not_found(format!(
            "unknown model {name:?}: this server serves {id:?} (alias {ALIAS:?})"
        )));
    }
    if !version.is_empty() && version != VERSION {
        return Err(ServiceError::not_found(format!(
            "model {name:?} has no version {version:?}: the one version is {VERSION:?}"
        )));
    }
    Ok(id)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn outputs_have_the_documented_shapes() {
        let o = outputs(224);
        let get = |n: &str| o.iter().find(|t| t.name == n).unwrap().shape.clone();
        assert_eq!(get(GRASPS), [-1, -1, 6]);
        assert_eq!(get(POSES), [-1, -1, 8]);
        assert_eq!(get(QUALITY), [-1, 224, 224]);
        for n in DEFAULT_OUTPUTS.iter().chain(&MAP_OUTPUTS) {
            assert!(o.iter().any(|t| t.name == *n), "{n}");
        }
        assert!(inputs().iter().all(|t| t.optional));
    }
}
