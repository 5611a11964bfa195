//! The REST binding's descriptions of the model: Triton's model configuration
//! and statistics as JSON (protobuf field names and enum names, as Triton
//! writes them), from the neutral forms in `model.rs`.

use serde_json::{json, Value};

use super::model::{self, TensorSpec};
use crate::server::AppState;
use crate::service::CountNs;

pub(super) fn tensor_json(t: &TensorSpec) -> Value {
    json!({ "name": t.name, "datatype": t.datatype.name(), "shape": t.shape })
}

fn count_ns(c: CountNs) -> Value {
    json!({ "count": c.count, "ns": c.ns })
}

/// Triton's model configuration as JSON (protobuf field names, enum names).
pub(super) fn config_json(d: &model::ModelDescription) -> Value {
    let dtype = |t: &TensorSpec| t.datatype.config_type().as_str_name();
    let tensor = |t: &TensorSpec| {
        let (dims, reshape) = model::config_dims(t);
        let mut v = json!({ "name": t.name, "data_type": dtype(t), "dims": dims });
        if let Some(shape) = reshape {
            v["reshape"] = json!({ "shape": shape });
        }
        v
    };
    json!({
        "name": d.name,
        "platform": model::PLATFORM,
        "backend": model::PLATFORM,
        "max_batch_size": d.max_batch_size,
        "input": d.inputs.iter().map(|t| {
            let mut v = tensor(t);
            v["format"] = json!(if t.name == model::RGB { "FORMAT_NHWC" } else { "FORMAT_NONE" });
            v["optional"] = json!(t.optional);
            v
        }).collect::<Vec<_>>(),
        "output": d.outputs.iter().map(tensor).collect::<Vec<_>>(),
        "instance_group": [{
            "name": "graspd",
            "count": 1,
            "kind": if d.gpu { "KIND_GPU" } else { "KIND_CPU" },
        }],
        "dynamic_batching": {
            "preferred_batch_size": [d.max_batch_size],
            "max_queue_delay_microseconds": d.max_queue_delay_us,
            "preserve_ordering": false,
        },
    })
}

pub(super) fn stats_json(s: &AppState, name: String) -> Value {
    let st = s.svc.inference_stats();
    json!({ "model_stats": [{
        "name": name,
        "version": model::VERSION,
        "last_inference": st.last_inference_ms,
        "inference_count": st.inference_count,
        "execution_count": st.execution_count,
        "inference_stats": {
            "success": count_ns(st.success),
            "fail": count_ns(st.fail),
            "queue": count_ns(st.queue),
            "compute_input": count_ns(st.compute_input),
            "compute_infer": count_ns(st.compute_infer),
            "compute_output": count_ns(st.compute_output),
        },
        "batch_stats": st.batches.iter().map(|b| json!({
            "batch_size": b.batch_size,
            "compute_infer": count_ns(b.compute_infer),
        })).collect::<Vec<_>>(),
    }]})
}
