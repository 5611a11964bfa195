//! The Open Inference Protocol's REST binding on graspd's HTTP port: `/v2`,
//! health, model metadata, configuration, statistics and `infer`, with JSON
//! tensors or the binary tensor data extension (`Inference-Header-Content-Length`:
//! a JSON header, then each binary tensor's bytes in order), which is what
//! tritonclient's HTTP client sends by default.
//!
//! A model name may hold '/' (graspd's ids do, e.g. `ggcnn2/depth`), and
//! clients put it in the path unescaped, so the model routes take the whole
//! tail and split the action off its end.

use axum::body::Body;
use axum::extract::{Path, Request, State};
use axum::http::{header, HeaderValue, StatusCode};
use axum::response::{IntoResponse, Response};
use axum::routing::get;
use axum::Router;
use serde::Deserialize;
use serde_json::{json, Map, Value};
use tokio::time::Instant;

use super::infer::{self, infer, InferRequest, InferResponse, Param};
use super::model;
use super::rest_info::{config_json, stats_json, tensor_json};
use super::tensor::{self, Datatype, Tensor};
use crate::server::http::{caller_of, error_response, finish, json_response, read_body, ApiResult};
use crate::server::AppState;
use crate::service::ServiceError;

const HEADER_LENGTH: &str = "inference-header-content-length";

pub(crate) fn routes() -> Router<AppState> {
    Router::new()
        .route("/v2", get(server_metadata))
        .route("/v2/health/live", get(|| async { StatusCode::OK }))
        .route("/v2/health/ready", get(server_ready))
        .route("/v2/models/{*tail}", get(model_get).post(model_post))
}

/// What a `/v2/models/...` path names.
#[derive(Debug, PartialEq, Eq)]
struct ModelPath {
    name: String,
    version: String,
    /// "", "ready", "config", "stats" or "infer".
    action: &'static str,
}

fn parse_path(tail: &str) -> ModelPath {
    let mut segs: Vec<&str> = tail.trim_matches('/').split('/').collect();
    let action = match segs.last().copied() {
        Some(a @ ("ready" | "config" | "stats" | "infer")) if segs.len() > 1 || a == "stats" => {
            segs.pop();
            match a {
                "ready" => "ready",
                "config" => "config",
                "stats" => "stats",
                _ => "infer",
            }
        }
        _ => "",
    };
    let mut version = String::new();
    if segs.len() >= 3 && segs[segs.len() - 2] == "versions" {
        version = segs[segs.len() - 1].to_owned();
        segs.truncate(segs.len() - 2);
    }
    ModelPath {
        name: segs.join("/"),
        version,
        action,
    }
}

async fn server_metadata() -> Response {
    json_response(
        StatusCode::OK,
        &json!({
            "name": "graspd",
            "version": env!("CARGO_PKG_VERSION"),
            "extensions": model::EXTENSIONS,
        }),
    )
}

async fn server_ready(State(s): State<AppState>) -> StatusCode {
    if s.ready() {
        StatusCode::OK
    } else {
        StatusCode::SERVICE_UNAVAILABLE
    }
}

async fn model_get(State(s): State<AppState>, Path(tail): Path<String>) -> Response {
    let p = parse_path(&tail);
    let r = (|| {
        // `GET /v2/models/stats`: every model's statistics.
        let id = if p.action == "stats" && p.name.is_empty() {
            s.svc.model_id()
        } else {
            model::resolve(&s, &p.name, &p.version)?
        };
        let d = model::describe(&s);
        Ok::<_, ServiceError>(match p.action {
            "" => json_response(
                StatusCode::OK,
                &json!({
                    "name": id,
                    "versions": [model::VERSION],
                    "platform": model::PLATFORM,
                    "inputs": d.inputs.iter().map(tensor_json).collect::<Vec<_>>(),
                    "outputs": d.outputs.iter().map(tensor_json).collect::<Vec<_>>(),
                }),
            ),
            "ready" => {
                if s.ready() {
                    StatusCode::OK.into_response()
                } else {
                    StatusCode::SERVICE_UNAVAILABLE.into_response()
                }
            }
            "config" => json_response(StatusCode::OK, &config_json(&d)),
            "stats" => json_response(StatusCode::OK, &stats_json(&s, id)),
            _ => {
                return Err(ServiceError::invalid(
                    "infer takes POST with the request as the body",
                ))
            }
        })
    })();
    r.unwrap_or_else(error_response)
}

#[derive(Deserialize)]
#[serde(deny_unknown_fields)]
struct RestInfer {
    #[serde(default)]
    id: String,
    #[serde(default)]
    parameters: Map<String, Value>,
    inputs: Vec<RestInput>,
    outputs: Option<Vec<RestOutput>>,
}

#[derive(Deserialize)]
#[serde(deny_unknown_fields)]
struct RestInput {
    name: String,
    shape: Vec<i64>,
    datatype: String,
    #[serde(default)]
    parameters: Map<String, Value>,
    data: Option<Value>,
}

#[derive(Deserialize)]
#[serde(deny_unknown_fields)]
struct RestOutput {
    name: String,
    #[serde(default)]
    parameters: Map<String, Value>,
}

fn param(k: &str, v: &Value) -> Result<Param, ServiceError> {
    Ok(match v {
        Value::Bool(b) => Param::Bool(*b),
        Value::String(s) => Param::Str(s.clone()),
        Value::Number(n) => match (n.as_i64(), n.as_u64(), n.as_f64()) {
            (Some(i), _, _) => Param::Int(i),
            (None, Some(u), _) => Param::UInt(u),
            (_, _, Some(f)) => Param::Double(f),
            _ => {
                return Err(ServiceError::invalid(format!(
                    "parameter {k:?}: {n} is not a number"
                )))
            }
        },
        other => {
            return Err(ServiceError::invalid(format!(
                "parameter {k:?} must be a bool, number or string, got {other}"
            )))
        }
    })
}

fn flag(params: &Map<String, Value>, key: &str) -> Option<bool> {
    params.get(key).and_then(Value::as_bool)
}

/// The request as the core takes it, and which outputs go back as binary.
fn parse_infer(
    p: &ModelPath,
    header_len: Option<usize>,
    body: &[u8],
) -> Result<(InferRequest, Vec<bool>, bool), ServiceError> {
    let (json_part, mut binary) = match header_len {
        Some(n) if n > body.len() => {
            return Err(ServiceError::invalid(format!(
                "Inference-Header-Content-Length is {n} but the body has {} bytes",
                body.len()
            )))
        }
        Some(n) => body.split_at(n),
        None => (body, &[][..]),
    };
    let r: RestInfer = serde_json::from_slice(json_part)
        .map_err(|e| ServiceError::invalid(format!("malformed inference request JSON: {e}")))?;
    let mut inputs = Vec::with_capacity(r.inputs.len());
    for t in r.inputs {
        let datatype = Datatype::parse(&t.datatype)
            .map_err(|e| ServiceError::invalid(format!("input {:?}: {e}", t.name)))?;
        let data = match (t.parameters.get("binary_data_size"), &t.data) {
            (Some(size), None) => {
                let n = size.as_u64().ok_or_else(|| {
                    ServiceError::invalid(format!(
                        "input {:?}: binary_data_size must be an integer",
                        t.name
                    ))
                })? as usize;
                if n > binary.len() {
                    return Err(ServiceError::invalid(format!(
                        "input {:?}: binary_data_size {n} but only {} binary bytes are left",
                        t.name,
                        binary.len()
                    )));
                }
                let (mine, rest) = binary.split_at(n);
                binary = rest;
                mine.to_vec()
            }
            (None, Some(d)) => tensor::from_json(&t.name, datatype, d)?,
            (Some(_), Some(_)) => {
                return Err(ServiceError::invalid(format!(
                    "input {:?} has both data and binary_data_size",
                    t.name
                )))
            }
            (None, None) => {
                return Err(ServiceError::invalid(format!(
                    "input {:?} has neither data nor binary_data_size",
                    t.name
                )))
            }
        };
        inputs.push(Tensor {
            name: t.name,
            datatype,
            shape: t.shape,
            data,
        });
    }
    if !binary.is_empty() {
        return Err(ServiceError::invalid(format!(
            "{} binary bytes after the last input's binary_data_size",
            binary.len()
        )));
    }
    let mut params = r.parameters;
    let all_binary = params
        .remove("binary_data_output")
        .map(|v| v.as_bool().unwrap_or(false))
        .unwrap_or(false);
    let parameters = params
        .iter()
        .map(|(k, v)| Ok((k.clone(), param(k, v)?)))
        .collect::<Result<_, ServiceError>>()?;
    let (outputs, binary_flags) = match r.outputs {
        Some(o) if !o.is_empty() => {
            let flags = o
                .iter()
                .map(|o| flag(&o.parameters, "binary_data").unwrap_or(all_binary))
                .collect();
            (Some(o.into_iter().map(|o| o.name).collect()), flags)
        }
        _ => (None, Vec::new()),
    };
    Ok((
        InferRequest {
            model_name: p.name.clone(),
            model_version: p.version.clone(),
            id: r.id,
            parameters,
            inputs,
            outputs,
            deadline: None,
            principal: None,
            protocol: "http",
            trace_parent: None,
        },
        binary_flags,
        all_binary,
    ))
}

/// See [`super::oip_frames_from_rest`].
pub(super) fn frames(
    body: &[u8],
    header_len: Option<usize>,
    max_batch: usize,
) -> Result<Vec<super::OipFrame>, ServiceError> {
    let path = parse_path("graspd/infer");
    let (req, _, _) = parse_infer(&path, header_len, body)?;
    infer::frames(&req, max_batch)
}

fn infer_response(out: InferResponse, binary_flags: &[bool], all_binary: bool) -> Response {
    let mut tail: Vec<u8> = Vec::new();
    let mut any_binary = false;
    let outputs: Vec<Value> = out
        .outputs
        .iter()
        .enumerate()
        .map(|(i, t)| {
            let binary = binary_flags.get(i).copied().unwrap_or(all_binary);
            let mut o = json!({ "name": t.name, "datatype": t.datatype.name(), "shape": t.shape });
            any_binary |= binary;
            if binary {
                o["parameters"] = json!({ "binary_data_size": t.data.len() });
                tail.extend_from_slice(&t.data);
            } else {
                o["data"] = tensor::to_json(t);
            }
            o
        })
        .collect();
    let mut head = json!({
        "model_name": out.model_name,
        "model_version": out.model_version,
        "outputs": outputs,
    });
    if !out.id.is_empty() {
        head["id"] = Value::from(out.id);
    }
    let head = head.to_string();
    if !any_binary {
        return (
            StatusCode::OK,
            [(header::CONTENT_TYPE, "application/json")],
            head,
        )
            .into_response();
    }
    let header_len = head.len();
    let mut body = head.into_bytes();
    body.extend_from_slice(&tail);
    let mut r = (
        StatusCode::OK,
        [(header::CONTENT_TYPE, "application/octet-stream")],
        body,
    )
        .into_response();
    r.headers_mut()
        .insert(HEADER_LENGTH, HeaderValue::from(header_len));
    r
}

async fn model_post(State(s): State<AppState>, Path(tail): Path<String>, req: Request) -> Response {
    let t0 = Instant::now();
    let p = parse_path(&tail);
    if p.action != "infer" {
        return error_response(ServiceError::not_found(format!(
            "POST /v2/models/{tail}: only .../infer takes POST"
        )));
    }
    let r = infer_route(&s, &p, req).await;
    finish(&s, "/v2/models/infer", t0, r)
}

async fn infer_route(s: &AppState, p: &ModelPath, req: Request) -> ApiResult<Response> {
    if s.draining.load(std::sync::atomic::Ordering::SeqCst) {
        return Err(ServiceError::Unavailable("draining".into()).into());
    }
    let header_len = match req.headers().get(HEADER_LENGTH) {
        None => None,
        Some(v) => Some(
            v.to_str()
                .ok()
                .and_then(|v| v.trim().parse::<usize>().ok())
                .ok_or_else(|| {
                    ServiceError::invalid("Inference-Header-Content-Length is not a number")
                })?,
        ),
    };
    if let Some(enc) = req.headers().get(header::CONTENT_ENCODING) {
        if enc.as_bytes() != b"identity" {
            return Err(ServiceError::invalid(format!(
                "Content-Encoding {enc:?} is not supported: send the request uncompressed"
            ))
            .into());
        }
    }
    let (principal, parent) = caller_of(&req);
    let body: Body = req.into_body();
    let bytes = read_body(body, s.max_body_bytes).await?;
    let (mut ireq, flags, all_binary) = parse_infer(p, header_len, &bytes)?;
    ireq.principal = principal;
    ireq.trace_parent = parent;
    let out = infer(s, ireq).await?;
    Ok(infer_response(out, &flags, all_binary))
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn model_paths_with_slashes_versions_and_actions() {
        let p = parse_path("ggcnn2/depth/versions/1/infer");
        assert_eq!(
            (p.name.as_str(), p.version.as_str(), p.action),
            ("ggcnn2/depth", "1", "infer")
        );
        let p = parse_path("graspd");
        assert_eq!((p.name.as_str(), p.action), ("graspd", ""));
        let p = parse_path("mcfg-net/full/rgbd/config");
        assert_eq!(
            (p.name.as_str(), p.action),
            ("mcfg-net/full/rgbd", "config")
        );
        let p = parse_path("stats");
        assert_eq!((p.name.as_str(), p.action), ("", "stats"));
        let p = parse_path("graspd/ready");
        assert_eq!((p.name.as_str(), p.action), ("graspd", "ready"));
    }

    #[test]
    fn binary_inputs_are_cut_from_the_tail_in_order() {
        let head = br#"{"inputs":[{"name":"DEPTH","shape":[1,1,2],"datatype":"FP32","parameters":{"binary_data_size":8}},{"name":"RGB","shape":[1,1,1,3],"datatype":"UINT8","data":[1,2,3]}],"parameters":{"binary_data_output":true,"top_k":2}}"#;
        let mut body = head.to_vec();
        body.extend([1.5f32.to_le_bytes(), 2.5f32.to_le_bytes()].concat());
        let p = parse_path("graspd/infer");
        let (r, flags, all) = parse_infer(&p, Some(head.len()), &body).unwrap();
        assert!(all && flags.is_empty());
        assert_eq!(r.inputs[0].data.len(), 8);
        assert_eq!(r.inputs[1].data, [1, 2, 3]);
        assert_eq!(r.parameters.get("top_k"), Some(&Param::Int(2)));
        assert!(!r.parameters.contains_key("binary_data_output"));
        let e = parse_infer(&p, Some(head.len()), &body[..body.len() - 1])
            .err()
            .unwrap();
        assert!(
            e.to_string().contains("binary_data_size 8 but only 7"),
            "{e}"
        );
        let e = parse_infer(&p, Some(body.len() + 1), &body).err().unwrap();
        assert!(
            e.to_string().contains("Inference-Header-Content-Length"),
            "{e}"
        );
    }
}
