//! One OIP inference request on graspd's one request path: its tensors become
//! frames ([`DetectInput`]s, one per batch row) that go through
//! [`DetectService::detect`] like any `Detect` call, and the outcomes become
//! the output tensors. Nothing here knows which transport the request came by.

use std::collections::BTreeMap;

use tokio::time::{Duration, Instant};

use super::model::{self, DEFAULT_OUTPUTS, MAP_OUTPUTS};
use super::rows::{rows, Row};
use super::tensor::Tensor;
use crate::server::AppState;
use crate::service::{DetectInput, DetectOutcome, ServiceError};

/// A request or tensor parameter.
#[derive(Clone, Debug, PartialEq)]
pub enum Param {
    Bool(bool),
    Int(i64),
    UInt(u64),
    Double(f64),
    Str(String),
}

#[derive(Clone, Debug, Default)]
pub struct InferRequest {
    pub model_name: String,
    pub model_version: String,
    pub id: String,
    pub parameters: BTreeMap<String, Param>,
    pub inputs: Vec<Tensor>,
    /// `None`: the default outputs.
    pub outputs: Option<Vec<String>>,
    /// From the transport (gRPC timeout); a `timeout` parameter may shorten it.
    pub deadline: Option<Instant>,
    pub principal: Option<String>,
    pub protocol: &'static str,
    /// The caller's trace context: the request's `oip_infer` span is its child.
    pub trace_parent: Option<opentelemetry::Context>,
}

#[derive(Clone, Debug)]
pub struct InferResponse {
    pub model_name: String,
    pub model_version: String,
    pub id: String,
    /// In the order requested.
    pub outputs: Vec<Tensor>,
}

/// The request parameters graspd reads (Triton's `timeout` in microseconds,
/// and graspd's own); any other is refused so a misspelt one is not ignored.
const PARAMETERS: [&str; 5] = ["camera_id", "top_k", "min_quality", "timeout", "priority"];

struct Options {
    camera_id: Option<String>,
    top_k: u32,
    min_quality: Option<f32>,
    timeout: Option<Duration>,
}

fn options(p: &BTreeMap<String, Param>) -> Result<Options, ServiceError> {
    let mut o = Options {
        camera_id: None,
        top_k: 0,
        min_quality: None,
        timeout: None,
    };
    for (k, v) in p {
        let bad = |want: &str| {
            ServiceError::invalid(format!("parameter {k:?} must be {want}, got {v:?}"))
        };
        let int = || match v {
            Param::Int(i) => u64::try_from(*i).map_err(|_| bad("a non-negative integer")),
            Param::UInt(u) => Ok(*u),
            _ => Err(bad("a non-negative integer")),
        };
        match k.as_str() {
            "camera_id" => match v {
                Param::Str(s) => o.camera_id = Some(s.clone()).filter(|s| !s.is_empty()),
                _ => return Err(bad("a string")),
            },
            "top_k" => {
                o.top_k = u32::try_from(int()?).map_err(|_| bad("a top_k"))?;
            }
            "min_quality" => {
                o.min_quality = Some(match v {
                    Param::Double(d) => *d as f32,
                    Param::Int(i) => *i as f32,
                    Param::UInt(u) => *u as f32,
                    _ => return Err(bad("a number in [0, 1]")),
                })
            }
            "timeout" => o.timeout = Some(Duration::from_micros(int()?)).filter(|d| !d.is_zero()),
            // Triton's priority levels: graspd has one queue with per-client
            // fairness, so every priority is the same.
            "priority" => {
                int()?;
            }
            other => {
                return Err(ServiceError::invalid(format!(
                    "unknown parameter {other:?}; graspd reads {PARAMETERS:?}"
                )))
            }
        }
    }
    Ok(o)
}

fn requested_outputs(outputs: &Option<Vec<String>>) -> Result<Vec<&'static str>, ServiceError> {
    let Some(names) = outputs else {
        return Ok(DEFAULT_OUTPUTS.to_vec());
    };
    let known: Vec<&'static str> = DEFAULT_OUTPUTS
        .iter()
        .chain(&MAP_OUTPUTS)
        .copied()
        .collect();
    let mut out: Vec<&'static str> = Vec::new();
    for n in names {
        let k = known.iter().find(|k| **k == n).ok_or_else(|| {
            ServiceError::invalid(format!("unknown output {n:?}; the outputs are {known:?}"))
        })?;
        if out.contains(k) {
            return Err(ServiceError::invalid(format!(
                "output {n:?} requested twice"
            )));
        }
        out.push(k);
    }
    if out.is_empty() {
        return Ok(DEFAULT_OUTPUTS.to_vec());
    }
    Ok(out)
}

/// A request as checked before any of its frames runs.
struct Checked {
    opts: Options,
    outputs: Vec<&'static str>,
    rows: Vec<Row>,
}

/// Its parameters, requested outputs and tensors, as the request path checks
/// them, into one frame per batch row.
fn check(req: &InferRequest, max_batch: usize) -> Result<Checked, ServiceError> {
    Ok(Checked {
        opts: options(&req.parameters)?,
        outputs: requested_outputs(&req.outputs)?,
        rows: rows(&req.inputs, max_batch)?,
    })
}

/// The frames (RGB, depth) of a request that passes [`check`]: the fuzz
/// targets' way in, past the transport's parser.
pub(super) fn frames(
    req: &InferRequest,
    max_batch: usize,
) -> Result<Vec<super::OipFrame>, ServiceError> {
    Ok(check(req, max_batch)?
        .rows
        .into_iter()
        .map(|r| (r.rgb, r.depth))
        .collect())
}

/// Runs the request: each row is one [`DetectService::detect`] call, all in
/// flight together so they share batches; the first failure fails the request
/// (and the other rows are withdrawn).
pub async fn infer(state: &AppState, mut req: InferRequest) -> Result<InferResponse, ServiceError> {
    use tracing::Instrument as _;
    use tracing_opentelemetry::OpenTelemetrySpanExt as _;
    let span = tracing::info_span!("oip_infer", model = %req.model_name, rows = req.inputs.first().and_then(|t| t.shape.first()).copied().unwrap_or(0));
    if let Some(parent) = req.trace_parent.take() {
        let _ = span.set_parent(parent);
    }
    let rows_parent = crate::telemetry::enabled().then(|| span.context());
    infer_rows(state, req, rows_parent).instrument(span).await
}

async fn infer_rows(
    state: &AppState,
    req: InferRequest,
    rows_parent: Option<opentelemetry::Context>,
) -> Result<InferResponse, ServiceError> {
    let id = model::resolve(state, &req.model_name, &req.model_version)?;
    let Checked {
        opts,
        outputs,
        rows,
    } = check(&req, state.max_batch_size)?;
    let want_maps = outputs.iter().any(|o| MAP_OUTPUTS.contains(o));
    let deadline = match (req.deadline, opts.timeout) {
        (d, Some(t)) => Some(d.map_or(Instant::now() + t, |d| d.min(Instant::now() + t))),
        (d, None) => d,
    };
    let top_k = match opts.top_k {
        0 => state.svc.limits().default_top_k,
        k => k,
    } as usize;
    let request_id = Some(req.id.clone()).filter(|s| !s.is_empty());

    let mut tasks = tokio::task::JoinSet::new();
    for (i, row) in rows.into_iter().enumerate() {
        let input = DetectInput {
            camera_id: opts.camera_id.clone(),
            rgb: row.rgb,
            depth: row.depth,
            top_k: top_k as u32,
            min_quality: opts.min_quality,
            request_id: request_id.clone(),
            principal: req.principal.clone(),
            deadline,
            protocol: req.protocol,
            want_maps,
            trace_parent: rows_parent.clone(),
            ..DetectInput::default()
        };
        let svc = state.svc.clone();
        tasks.spawn(async move { (i, svc.detect(input).await) });
    }
    let mut done: Vec<Option<DetectOutcome>> = vec![None; tasks.len()];
    while let Some(joined) = tasks.join_next().await {
        let (i, r) = joined.map_err(|e| ServiceError::Internal(format!("frame task: {e}")))?;
        // Returning drops the JoinSet, which aborts the rows still running.
        done[i] = Some(r?);
    }
    let done: Vec<DetectOutcome> = done.into_iter().flatten().collect();
    Ok(InferResponse {
        model_name: id,
        model_version: model::VERSION.into(),
        id: req.id,
        outputs: outputs
            .iter()
            .map(|name| output(name, &done, top_k))
            .collect(),
    })
}

/// One output tensor over every row. Rows past the grasps found are zero
/// (GRASPS) or NaN (POSES); a grasp whose pose was filtered out (outside the
/// workspace, no valid depth, ...) has a NaN pose too, so that it is never sent
/// to a robot as if it were reachable.
fn output(name: &str, rows: &[DetectOutcome], k: usize) -> Tensor {
    let n = rows.len() as i64;
    match name {
        model::GRASPS => {
            let mut v = vec![0f32; rows.len() * k * 6];
            for (r, o) in rows.iter().enumerate() {
                for (j, d) in o.detections.iter().take(k).enumerate() {
                    let g = &d.image;
                    let at = (r * k + j) * 6;
                    v[at..at + 6].copy_from_slice(&[
                        g.quality,
                        g.center_x,
                        g.center_y,
                        g.angle_rad,
                        g.opening_px,
                        g.jaw_px,
                    ]);
                }
            }
            Tensor::fp32(name, vec![n, k as i64, 6], &v)
        }
        model::GRASP_COUNT => {
            let v: Vec<i32> = rows
                .iter()
                .map(|o| o.detections.len().min(k) as i32)
                .collect();
            Tensor::int32(name, vec![n], &v)
        }
        model::POSES => {
            let mut v = vec![f64::NAN; rows.len() * k * 8];
            for (r, o) in rows.iter().enumerate() {
                for (j, d) in o.detections.iter().take(k).enumerate() {
                    let Some(p) = d.pose.as_ref().filter(|p| p.is_accepted()) else {
                        continue;
                    };
                    let Some(pose) = &p.pose else { continue };
                    let [x, y, z] = pose.position_m;
                    let [qx, qy, qz, qw] = pose.orientation_xyzw;
                    let at = (r * k + j) * 8;
                    v[at..at + 8].copy_from_slice(&[x, y, z, qx, qy, qz, qw, pose.opening_m]);
                }
            }
            Tensor::fp64(name, vec![n, k as i64, 8], &v)
        }
        map => {
            let side = rows
                .first()
                .and_then(|o| o.maps.as_ref())
                .map_or(0, |m| m.q.width);
            let mut v = Vec::with_capacity(rows.len() * side * side);
            for o in rows {
                let Some(m) = &o.maps else { continue };
                let src = match map {
                    model::QUALITY => &m.q,
                    model::ANGLE => &m.angle,
                    _ => &m.width,
                };
                v.extend_from_slice(&src.data);
            }
            Tensor::fp32(name, vec![n, side as i64, side as i64], &v)
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn parameters_are_typed_and_unknown_ones_refused() {
        let mut p = BTreeMap::new();
        p.insert("top_k".to_string(), Param::Int(3));
        p.insert("camera_id".to_string(), Param::Str("cornell".into()));
        p.insert("min_quality".to_string(), Param::Double(0.25));
        let o = options(&p).unwrap();
        assert_eq!(
            (o.top_k, o.camera_id.as_deref(), o.min_quality),
            (3, Some("cornell"), Some(0.25))
        );
        p.insert("top_k".to_string(), Param::Str("3".into()));
        assert!(options(&p)
            .err()
            .unwrap()
            .to_string()
            .contains("non-negative integer"));
        let mut q = BTreeMap::new();
        q.insert("topk".to_string(), Param::Int(3));
        assert!(options(&q)
            .err()
            .unwrap()
            .to_string()
            .contains("unknown parameter \"topk\""));
    }

    #[test]
    fn outputs_default_and_validate() {
        assert_eq!(requested_outputs(&None).unwrap(), DEFAULT_OUTPUTS);
        let q = Some(vec!["QUALITY".to_string(), "GRASPS".to_string()]);
        assert_eq!(requested_outputs(&q).unwrap(), ["QUALITY", "GRASPS"]);
        let bad = Some(vec!["SCORES".to_string()]);
        assert!(requested_outputs(&bad)
            .err()
            .unwrap()
            .to_string()
            .contains("unknown output"));
        let twice = Some(vec!["POSES".to_string(), "POSES".to_string()]);
        assert!(requested_outputs(&twice).is_err());
    }
}
