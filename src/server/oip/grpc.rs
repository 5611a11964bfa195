//! `inference.GRPCInferenceService` on graspd's gRPC port: converts the
//! protocol's messages to the neutral request of `infer.rs` and back, and maps
//! errors through the service's one table.

use std::collections::{BTreeMap, HashMap};

use tokio::time::Instant;
use tonic::{Request, Response, Status};

use super::infer::{self, infer, InferRequest, Param};
use super::model::{self, TensorSpec};
use super::tensor::{from_contents, Datatype, Tensor};
use crate::proto::inference as pb;
use crate::proto::inference::grpc_inference_service_server::GrpcInferenceService;
use crate::server::grpc::{access_of, deadline_of, finish_call, trace_parent_of};
use crate::server::AppState;
use crate::service::{CountNs, ServiceError};

pub struct OipGrpc {
    state: AppState,
}

impl OipGrpc {
    pub(crate) fn new(state: AppState) -> OipGrpc {
        OipGrpc { state }
    }

    fn finish<T>(
        &self,
        method: &str,
        t0: Instant,
        r: Result<T, ServiceError>,
    ) -> Result<Response<T>, Status> {
        finish_call(&self.state, method, t0, r).map(Response::new)
    }
}

fn param(p: &pb::InferParameter) -> Option<Param> {
    use pb::infer_parameter::ParameterChoice as C;
    Some(match p.parameter_choice.as_ref()? {
        C::BoolParam(b) => Param::Bool(*b),
        C::Int64Param(i) => Param::Int(*i),
        C::StringParam(s) => Param::Str(s.clone()),
        C::DoubleParam(d) => Param::Double(*d),
        C::Uint64Param(u) => Param::UInt(*u),
    })
}

fn params(m: &HashMap<String, pb::InferParameter>) -> BTreeMap<String, Param> {
    m.iter()
        .filter_map(|(k, v)| Some((k.clone(), param(v)?)))
        .collect()
}

/// The protocol's two ways of carrying data: typed `contents` per input, or
/// one `raw_input_contents` entry per input for all of them.
fn request(r: pb::ModelInferRequest) -> Result<InferRequest, ServiceError> {
    let raw = !r.raw_input_contents.is_empty();
    if raw && r.raw_input_contents.len() != r.inputs.len() {
        return Err(ServiceError::invalid(format!(
            "{} raw_input_contents for {} inputs: give one per input, in input order",
            r.raw_input_contents.len(),
            r.inputs.len()
        )));
    }
    let mut raws = r.raw_input_contents.into_iter();
    let mut inputs = Vec::with_capacity(r.inputs.len());
    for t in r.inputs {
        let datatype = Datatype::parse(&t.datatype)
            .map_err(|e| ServiceError::invalid(format!("input {:?}: {e}", t.name)))?;
        let data = match (raws.next(), &t.contents) {
            (Some(_), Some(_)) => {
                return Err(ServiceError::invalid(format!(
                    "input {:?} has both contents and raw_input_contents",
                    t.name
                )))
            }
            (Some(bytes), None) => bytes,
            (None, Some(c)) => from_contents(&t.name, datatype, c)?,
            (None, None) => Vec::new(),
        };
        inputs.push(Tensor {
            name: t.name,
            datatype,
            shape: t.shape,
            data,
        });
    }
    let outputs = (!r.outputs.is_empty()).then(|| r.outputs.into_iter().map(|o| o.name).collect());
    Ok(InferRequest {
        model_name: r.model_name,
        model_version: r.model_version,
        id: r.id,
        parameters: params(&r.parameters),
        inputs,
        outputs,
        deadline: None,
        principal: None,
        protocol: "grpc",
        trace_parent: None,
    })
}

/// See [`super::oip_frames_from_grpc`].
pub(super) fn frames(bytes: &[u8], max_batch: usize) -> Result<Vec<super::OipFrame>, ServiceError> {
    use prost::Message as _;
    let msg = pb::ModelInferRequest::decode(bytes)
        .map_err(|e| ServiceError::invalid(format!("malformed ModelInferRequest: {e}")))?;
    infer::frames(&request(msg)?, max_batch)
}

fn tensor_metadata(t: &TensorSpec) -> pb::model_metadata_response::TensorMetadata {
    pb::model_metadata_response::TensorMetadata {
        name: t.name.into(),
        datatype: t.datatype.name().into(),
        shape: t.shape.clone(),
    }
}

fn duration(c: CountNs) -> Option<pb::StatisticDuration> {
    Some(pb::StatisticDuration {
        count: c.count,
        ns: c.ns,
    })
}

#[tonic::async_trait]
impl GrpcInferenceService for OipGrpc {
    async fn server_live(
        &self,
        _: Request<pb::ServerLiveRequest>,
    ) -> Result<Response<pb::ServerLiveResponse>, Status> {
        Ok(Response::new(pb::ServerLiveResponse { live: true }))
    }

    async fn server_ready(
        &self,
        _: Request<pb::ServerReadyRequest>,
    ) -> Result<Response<pb::ServerReadyResponse>, Status> {
        Ok(Response::new(pb::ServerReadyResponse {
            ready: self.state.ready(),
        }))
    }

    async fn model_ready(
        &self,
        r: Request<pb::ModelReadyRequest>,
    ) -> Result<Response<pb::ModelReadyResponse>, Status> {
        let r = r.into_inner();
        model::resolve(&self.state, &r.name, &r.version).map_err(|e| Status::from(&e))?;
        Ok(Response::new(pb::ModelReadyResponse {
            ready: self.state.ready(),
        }))
    }

    async fn server_metadata(
        &self,
        _: Request<pb::ServerMetadataRequest>,
    ) -> Result<Response<pb::ServerMetadataResponse>, Status> {
        Ok(Response::new(pb::ServerMetadataResponse {
            name: "graspd".into(),
            version: env!("CARGO_PKG_VERSION").into(),
            extensions: model::EXTENSIONS.iter().map(|s| s.to_string()).collect(),
        }))
    }

    async fn model_metadata(
        &self,
        r: Request<pb::ModelMetadataRequest>,
    ) -> Result<Response<pb::ModelMetadataResponse>, Status> {
        let r = r.into_inner();
        model::resolve(&self.state, &r.name, &r.version).map_err(|e| Status::from(&e))?;
        let d = model::describe(&self.state);
        Ok(Response::new(pb::ModelMetadataResponse {
            name: d.name,
            versions: vec![model::VERSION.into()],
            platform: model::PLATFORM.into(),
            inputs: d.inputs.iter().map(tensor_metadata).collect(),
            outputs: d.outputs.iter().map(tensor_metadata).collect(),
        }))
    }

    async fn model_infer(
        &self,
        r: Request<pb::ModelInferRequest>,
    ) -> Result<Response<pb::ModelInferResponse>, Status> {
        let t0 = Instant::now();
        let deadline = deadline_of(&r, t0);
        let principal = access_of(&r).principal().map(str::to_owned);
        let parent = trace_parent_of(&r);
        let res = async {
            if self
                .state
                .draining
                .load(std::sync::atomic::Ordering::SeqCst)
            {
                return Err(ServiceError::Unavailable("draining".into()));
            }
            let mut req = request(r.into_inner())?;
            req.deadline = deadline;
            req.principal = principal;
            req.trace_parent = parent;
            let out = infer(&self.state, req).await?;
            let (outputs, raw): (Vec<_>, Vec<_>) = out
                .outputs
                .into_iter()
                .map(|t| {
                    let meta = pb::model_infer_response::InferOutputTensor {
                        name: t.name,
                        datatype: t.datatype.name().into(),
                        shape: t.shape,
                        parameters: HashMap::new(),
                        contents: None,
                    };
                    (meta, t.data)
                })
                .unzip();
            Ok(pb::ModelInferResponse {
                model_name: out.model_name,
                model_version: out.model_version,
                id: out.id,
                parameters: HashMap::new(),
                outputs,
                raw_output_contents: raw,
            })
        }
        .await;
        self.finish("ModelInfer", t0, res)
    }

    async fn model_config(
        &self,
        r: Request<pb::ModelConfigRequest>,
    ) -> Result<Response<pb::ModelConfigResponse>, Status> {
        let r = r.into_inner();
        model::resolve(&self.state, &r.name, &r.version).map_err(|e| Status::from(&e))?;
        let d = model::describe(&self.state);
        let dims = |t: &TensorSpec| model::config_dims(t).0;
        let reshape = |t: &TensorSpec| {
            model::config_dims(t)
                .1
                .map(|shape| pb::ModelTensorReshape { shape })
        };
        let config = pb::ModelConfig {
            name: d.name,
            platform: model::PLATFORM.into(),
            backend: model::PLATFORM.into(),
            max_batch_size: d.max_batch_size as i32,
            input: d
                .inputs
                .iter()
                .map(|t| pb::ModelInput {
                    name: t.name.into(),
                    data_type: t.datatype.config_type() as i32,
                    format: if t.name == model::RGB {
                        pb::model_input::Format::Nhwc as i32
                    } else {
                        pb::model_input::Format::None as i32
                    },
                    dims: dims(t),
                    reshape: reshape(t),
                    optional: t.optional,
                })
                .collect(),
            output: d
                .outputs
                .iter()
                .map(|t| pb::ModelOutput {
                    name: t.name.into(),
                    data_type: t.datatype.config_type() as i32,
                    dims: dims(t),
                    reshape: reshape(t),
                })
                .collect(),
            instance_group: vec![pb::ModelInstanceGroup {
                name: "graspd".into(),
                count: 1,
                kind: if d.gpu {
                    pb::model_instance_group::Kind::Gpu as i32
                } else {
                    pb::model_instance_group::Kind::Cpu as i32
                },
            }],
            scheduling_choice: Some(pb::model_config::SchedulingChoice::DynamicBatching(
                pb::ModelDynamicBatching {
                    preferred_batch_size: vec![d.max_batch_size as i32],
                    max_queue_delay_microseconds: d.max_queue_delay_us,
                    preserve_ordering: false,
                },
            )),
        };
        Ok(Response::new(pb::ModelConfigResponse {
            config: Some(config),
        }))
    }

    async fn model_statistics(
        &self,
        r: Request<pb::ModelStatisticsRequest>,
    ) -> Result<Response<pb::ModelStatisticsResponse>, Status> {
        let r = r.into_inner();
        let name = if r.name.is_empty() {
            self.state.svc.model_id()
        } else {
            model::resolve(&self.state, &r.name, &r.version).map_err(|e| Status::from(&e))?
        };
        let s = self.state.svc.inference_stats();
        let stats = pb::ModelStatistics {
            name,
            version: model::VERSION.into(),
            last_inference: s.last_inference_ms,
            inference_count: s.inference_count,
            execution_count: s.execution_count,
            inference_stats: Some(pb::InferStatistics {
                success: duration(s.success),
                fail: duration(s.fail),
                queue: duration(s.queue),
                compute_input: duration(s.compute_input),
                compute_infer: duration(s.compute_infer),
                compute_output: duration(s.compute_output),
            }),
            batch_stats: s
                .batches
                .iter()
                .map(|b| pb::InferBatchStatistics {
                    batch_size: b.batch_size,
                    compute_input: None,
                    compute_infer: duration(b.compute_infer),
                    compute_output: None,
                })
                .collect(),
        };
        Ok(Response::new(pb::ModelStatisticsResponse {
            model_stats: vec![stats],
        }))
    }
}
