//! gRPC front end: converts, calls the service, maps errors through the one
//! table (`Status::from(&ServiceError)`), and counts every call.

use std::pin::Pin;
use std::sync::{Arc, Mutex};

use tokio::time::{Duration, Instant};
use tokio_stream::{Stream, StreamExt};
use tonic::{Request, Response, Status, Streaming};

use super::convert::{camera_from_proto, camera_to_proto, detect_input, detect_response};
use super::AppState;
use crate::calibration::ImportOptions;
use crate::geometry::Gripper;
use crate::proto::v1 as pb;
use crate::proto::v1::grasp_detector_server::GraspDetector;
use crate::security::{Access, Scope};
use crate::service::{CameraImport, DetectService, ServiceError};

pub struct Grpc {
    state: AppState,
}

impl Grpc {
    pub(crate) fn new(state: AppState) -> Grpc {
        Grpc { state }
    }

    fn finish<T>(
        &self,
        method: &str,
        t0: Instant,
        r: Result<T, ServiceError>,
    ) -> Result<T, Status> {
        finish_call(&self.state, method, t0, r)
    }

    fn gate(&self) -> Result<(), ServiceError> {
        if self
            .state
            .draining
            .load(std::sync::atomic::Ordering::SeqCst)
        {
            return Err(ServiceError::Unavailable("draining".into()));
        }
        Ok(())
    }
}

/// Counts a unary call under its method and code, and maps the error through
/// the one table (both gRPC services answer this way).
pub(crate) fn finish_call<T>(
    state: &AppState,
    method: &str,
    t0: Instant,
    r: Result<T, ServiceError>,
) -> Result<T, Status> {
    let code = match &r {
        Ok(_) => tonic::Code::Ok,
        Err(e) => e.grpc_code(),
    };
    state.svc.metrics().record_request(
        "grpc",
        method,
        &format!("{code:?}"),
        t0.elapsed().as_secs_f64(),
    );
    r.map_err(|e| Status::from(&e))
}

/// `grpc-timeout`: up to 8 digits and a unit (H, M, S, m, u, n).
pub fn parse_grpc_timeout(v: &str) -> Option<Duration> {
    if v.len() < 2 || v.len() > 9 {
        return None;
    }
    let (digits, unit) = v.split_at(v.len() - 1);
    let n: u64 = digits.parse().ok()?;
    Some(match unit {
        "H" => Duration::from_secs(n.checked_mul(3600)?),
        "M" => Duration::from_secs(n.checked_mul(60)?),
        "S" => Duration::from_secs(n),
        "m" => Duration::from_millis(n),
        "u" => Duration::from_micros(n),
        "n" => Duration::from_nanos(n),
        _ => return None,
    })
}

pub(crate) fn deadline_of<T>(r: &Request<T>, t0: Instant) -> Option<Instant> {
    let v = r.metadata().get("grpc-timeout")?.to_str().ok()?;
    parse_grpc_timeout(v).map(|d| t0 + d)
}

type DetectStream = Pin<Box<dyn Stream<Item = Result<pb::DetectResponse, Status>> + Send>>;

async fn one(
    svc: &DetectService,
    req: pb::DetectRequest,
    deadline: Option<Instant>,
    principal: Option<&str>,
    parent: Option<opentelemetry::Context>,
) -> Result<pb::DetectResponse, ServiceError> {
    let mut input = detect_input(req, deadline)?;
    input.principal = principal.map(str::to_owned);
    input.trace_parent = parent;
    Ok(detect_response(&svc.detect(input).await?))
}

/// The caller's trace context, if the front door found one.
pub(crate) fn trace_parent_of<T>(r: &Request<T>) -> Option<opentelemetry::Context> {
    r.extensions()
        .get::<crate::telemetry::TraceParent>()
        .map(|p| p.0.clone())
}

/// What the authentication layer decided for this call (open when it is not installed).
pub(crate) fn access_of<T>(r: &Request<T>) -> Access {
    r.extensions()
        .get::<Access>()
        .cloned()
        .unwrap_or(Access::Open)
}

#[tonic::async_trait]
impl GraspDetector for Grpc {
    async fn detect(
        &self,
        r: Request<pb::DetectRequest>,
    ) -> Result<Response<pb::DetectResponse>, Status> {
        let t0 = Instant::now();
        let deadline = deadline_of(&r, t0);
        let access = access_of(&r);
        let parent = trace_parent_of(&r);
        let res = match self.gate() {
            Ok(()) => {
                one(
                    &self.state.svc,
                    r.into_inner(),
                    deadline,
                    access.principal(),
                    parent,
                )
                .await
            }
            Err(e) => Err(e),
        };
        self.finish("Detect", t0, res).map(Response::new)
    }

    type DetectStreamStream = DetectStream;

    async fn detect_stream(
        &self,
        r: Request<Streaming<pb::DetectRequest>>,
    ) -> Result<Response<DetectStream>, Status> {
        self.gate().map_err(|e| Status::from(&e))?;
        let access = access_of(&r);
        let mut incoming = r.into_inner();
        // The first frame decides the mode, so it is read before answering.
        let first = match incoming.next().await {
            Some(m) => m?,
            None => return Ok(Response::new(Box::pin(tokio_stream::empty()))),
        };
        let latest_wins = first.stream_mode == pb::StreamMode::LatestFrameWins as i32;
        let (tx, rx) = tokio::sync::mpsc::channel(4);
        let state = self.state.clone();
        // One pending frame: the reader overwrites it in latest-frame-wins mode;
        // in every-frame mode the reader is not started and frames are read in turn.
        let slot: Arc<(Mutex<Slot>, tokio::sync::Notify)> = Arc::default();
        slot.0.lock().unwrap().pending = Some(first);
        let mut own = None;
        if !latest_wins {
            own = Some(incoming);
        } else {
            let (slot, state) = (slot.clone(), state.clone());
            tokio::spawn(async move {
                while let Some(Ok(m)) = incoming.next().await {
                    let mut s = slot.0.lock().unwrap();
                    if s.pending.replace(m).is_some() {
                        s.dropped += 1;
                        state.svc.metrics().record_drop("stale_stream");
                    }
                    drop(s);
                    slot.1.notify_one();
                }
                slot.0.lock().unwrap().done = true;
                slot.1.notify_one();
            });
        }
        tokio::spawn(async move {
            loop {
                let (next, done, dropped) = {
                    let mut s = slot.0.lock().unwrap();
                    (s.pending.take(), s.done, s.dropped)
                };
                let req = match next {
                    Some(r) => r,
                    None if latest_wins && done => break,
                    None if latest_wins => {
                        slot.1.notified().await;
                        continue;
                    }
                    None => match own.as_mut() {
                        Some(inc) => match inc.next().await {
                            Some(Ok(r)) => r,
                            _ => break,
                        },
                        None => break,
                    },
                };
                let t0 = Instant::now();
                let res = one(&state.svc, req, None, access.principal(), None)
                    .await
                    .map(|mut r| {
                        r.stale_frames_dropped = dropped;
                        r
                    });
                let code = match &res {
                    Ok(_) => tonic::Code::Ok,
                    Err(e) => e.grpc_code(),
                };
                state.svc.metrics().record_request(
                    "grpc",
                    "DetectStream",
                    &format!("{code:?}"),
                    t0.elapsed().as_secs_f64(),
                );
                if tx.send(res.map_err(|e| Status::from(&e))).await.is_err() {
                    break;
                }
            }
        });
        Ok(Response::new(Box::pin(
            tokio_stream::wrappers::ReceiverStream::new(rx),
        )))
    }

    async fn list_cameras(
        &self,
        _: Request<pb::ListCamerasRequest>,
    ) -> Result<Response<pb::ListCamerasResponse>, Status> {
        let t0 = Instant::now();
        let mut cameras: Vec<_> = self
            .state
            .svc
            .cameras()
            .list()
            .iter()
            .map(|c| camera_to_proto(c))
            .collect();
        cameras.sort_by(|a, b| a.id.cmp(&b.id));
        self.finish("ListCameras", t0, Ok(pb::ListCamerasResponse { cameras }))
            .map(Response::new)
    }

    async fn get_camera(
        &self,
        r: Request<pb::GetCameraRequest>,
    ) -> Result<Response<pb::CameraProfile>, Status> {
        let t0 = Instant::now();
        let res = self
            .state
            .svc
            .cameras()
            .get(&r.get_ref().id)
            .map(|c| camera_to_proto(&c));
        self.finish("GetCamera", t0, res).map(Response::new)
    }

    async fn put_camera(
        &self,
        r: Request<pb::PutCameraRequest>,
    ) -> Result<Response<pb::PutCameraResponse>, Status> {
        let t0 = Instant::now();
        let res = async {
            let c = r
                .into_inner()
                .camera
                .ok_or_else(|| ServiceError::invalid("camera is required"))?;
            let profile = camera_from_proto(c)?;
            let id = profile.id.clone();
            let created = self.state.svc.put_camera(id.clone(), profile).await?;
            let camera = camera_to_proto(&*self.state.svc.cameras().get(&id)?);
            Ok(pb::PutCameraResponse {
                camera: Some(camera),
                created,
            })
        }
        .await;
        self.finish("PutCamera", t0, res).map(Response::new)
    }

    async fn import_camera(
        &self,
        r: Request<pb::ImportCameraRequest>,
    ) -> Result<Response<pb::ImportCameraResponse>, Status> {
        let t0 = Instant::now();
        let res = async {
            let r = r.into_inner();
            let text = |s: String| (!s.is_empty()).then_some(s);
            let req = CameraImport {
                intrinsics: text(r.intrinsics),
                intrinsics_format: text(r.intrinsics_format),
                extrinsics: text(r.extrinsics),
                extrinsics_format: text(r.extrinsics_format),
                options: ImportOptions {
                    depth_scale: r.depth_scale,
                    gripper: r.gripper.map(|g| Gripper {
                        max_opening_m: g.max_opening_m,
                        jaw_length_m: g.jaw_length_m,
                        min_opening_m: g.min_opening_m,
                    }),
                    robot_frame_id: text(r.robot_frame_id),
                    frame_id: text(r.frame_id),
                    description: text(r.description),
                },
            };
            let out = self.state.svc.import_camera(r.id, req).await?;
            Ok(pb::ImportCameraResponse {
                camera: Some(camera_to_proto(&out.profile)),
                created: out.created,
                notes: out.notes,
            })
        }
        .await;
        self.finish("ImportCamera", t0, res).map(Response::new)
    }

    async fn delete_camera(
        &self,
        r: Request<pb::DeleteCameraRequest>,
    ) -> Result<Response<pb::DeleteCameraResponse>, Status> {
        let t0 = Instant::now();
        let res = self
            .state
            .svc
            .delete_camera(r.into_inner().id)
            .await
            .map(|()| pb::DeleteCameraResponse {});
        self.finish("DeleteCamera", t0, res).map(Response::new)
    }

    async fn get_model(
        &self,
        r: Request<pb::GetModelRequest>,
    ) -> Result<Response<pb::ModelInfo>, Status> {
        let t0 = Instant::now();
        let mut info = model_info(&self.state);
        if !access_of(&r).allows(Scope::Admin) {
            info = redacted(info);
        }
        self.finish("GetModel", t0, Ok(info)).map(Response::new)
    }
}

/// The model info a token without the `admin` scope sees: the id and readiness.
pub(crate) fn redacted(i: pb::ModelInfo) -> pb::ModelInfo {
    pb::ModelInfo {
        id: i.id,
        ready: i.ready,
        ..Default::default()
    }
}

#[derive(Default)]
struct Slot {
    pending: Option<pb::DetectRequest>,
    done: bool,
    dropped: u64,
}

pub(crate) fn model_info(s: &AppState) -> pb::ModelInfo {
    let spec = s.svc.spec();
    pb::ModelInfo {
        id: spec.id(),
        arch: spec.arch.name().into(),
        variant: spec.variant.name().into(),
        modality: spec.modality.name().into(),
        input_size: spec.input_size as u32,
        in_channels: spec.in_channels() as u32,
        parameters: s.parameters,
        weights: s.weights.clone(),
        weights_sha256: s.weights_sha256.clone(),
        max_batch_size: s.max_batch_size as u32,
        ready: s.ready(),
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn grpc_timeout_units() {
        assert_eq!(parse_grpc_timeout("5S"), Some(Duration::from_secs(5)));
        assert_eq!(parse_grpc_timeout("250m"), Some(Duration::from_millis(250)));
        assert_eq!(parse_grpc_timeout("2H"), Some(Duration::from_secs(7200)));
        assert_eq!(parse_grpc_timeout("7u"), Some(Duration::from_micros(7)));
        assert_eq!(parse_grpc_timeout("1n"), Some(Duration::from_nanos(1)));
        for bad in ["", "S", "5", "5x", "-5S", "123456789S"] {
            assert_eq!(parse_grpc_timeout(bad), None, "{bad:?}");
        }
    }
}
