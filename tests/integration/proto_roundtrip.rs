//! The generated graspd.v1 server and client types exist and talk to each other
//! over loopback, next to gRPC health and reflection built from the embedded
//! descriptor set (what ghz and grpcurl rely on when they have no .proto file).

use std::pin::Pin;

use graspd::proto::v1::grasp_detector_client::GraspDetectorClient;
use graspd::proto::v1::grasp_detector_server::{GraspDetector, GraspDetectorServer};
use graspd::proto::v1::*;
use graspd::proto::FILE_DESCRIPTOR_SET;
use tokio_stream::{Stream, StreamExt};
use tonic::{Request, Response, Status, Streaming};

/// Echoes the request's ids back; knows no cameras.
struct Dummy;

fn answer(req: &DetectRequest) -> DetectResponse {
    DetectResponse {
        grasps: vec![Grasp {
            quality: 0.9,
            center_x: 12.5,
            corners: vec![Point2 { x: 1.0, y: 2.0 }; 4],
            pose: Some(GraspPose {
                frame_id: "base".into(),
                position: Some(Vec3 {
                    x: 0.1,
                    y: 0.2,
                    z: 0.3,
                }),
                ..Default::default()
            }),
            ..Default::default()
        }],
        camera_id: req.camera_id.clone(),
        request_id: req.request_id.clone(),
        batch_size: 1,
        ..Default::default()
    }
}

type ResponseStream = Pin<Box<dyn Stream<Item = Result<DetectResponse, Status>> + Send>>;

#[tonic::async_trait]
impl GraspDetector for Dummy {
    async fn detect(&self, r: Request<DetectRequest>) -> Result<Response<DetectResponse>, Status> {
        Ok(Response::new(answer(r.get_ref())))
    }

    type DetectStreamStream = ResponseStream;

    async fn detect_stream(
        &self,
        r: Request<Streaming<DetectRequest>>,
    ) -> Result<Response<ResponseStream>, Status> {
        let out = r.into_inner().map(|m| m.map(|req| answer(&req)));
        Ok(Response::new(Box::pin(out)))
    }

    async fn list_cameras(
        &self,
        _: Request<ListCamerasRequest>,
    ) -> Result<Response<ListCamerasResponse>, Status> {
        Ok(Response::new(ListCamerasResponse::default()))
    }

    async fn get_camera(
        &self,
        r: Request<GetCameraRequest>,
    ) -> Result<Response<CameraProfile>, Status> {
        Err(Status::not_found(format!(
            "unknown camera '{}'",
            r.get_ref().id
        )))
    }

    async fn put_camera(
        &self,
        r: Request<PutCameraRequest>,
    ) -> Result<Response<PutCameraResponse>, Status> {
        let camera = r.into_inner().camera;
        Ok(Response::new(PutCameraResponse {
            camera,
            created: true,
        }))
    }

    async fn import_camera(
        &self,
        r: Request<ImportCameraRequest>,
    ) -> Result<Response<ImportCameraResponse>, Status> {
        Err(Status::unimplemented(format!(
            "the protocol test server imports nothing ({})",
            r.get_ref().id
        )))
    }

    async fn delete_camera(
        &self,
        _: Request<DeleteCameraRequest>,
    ) -> Result<Response<DeleteCameraResponse>, Status> {
        Ok(Response::new(DeleteCameraResponse {}))
    }

    async fn get_model(&self, _: Request<GetModelRequest>) -> Result<Response<ModelInfo>, Status> {
        Ok(Response::new(ModelInfo {
            id: "mcfg-net/full/rgbd".into(),
            ..Default::default()
        }))
    }
}

#[tokio::test]
async fn generated_server_client_health_and_reflection_work_over_loopback() {
    let listener = tokio::net::TcpListener::bind("127.0.0.1:0").await.unwrap();
    let addr = listener.local_addr().unwrap();
    let (health_reporter, health) = tonic_health::server::health_reporter();
    health_reporter
        .set_serving::<GraspDetectorServer<Dummy>>()
        .await;
    let reflection = tonic_reflection::server::Builder::configure()
        .register_encoded_file_descriptor_set(FILE_DESCRIPTOR_SET)
        .build_v1()
        .expect("descriptor set is valid");
    let server = tonic::transport::Server::builder()
        .add_service(health)
        .add_service(reflection)
        .add_service(GraspDetectorServer::new(Dummy))
        .serve_with_incoming(tokio_stream::wrappers::TcpListenerStream::new(listener));
    let server = tokio::spawn(server);
    let url = format!("http://{addr}");

    let channel = tonic::transport::Endpoint::from_shared(url)
        .unwrap()
        .connect()
        .await
        .unwrap();
    let mut client = GraspDetectorClient::new(channel.clone());
    let req = DetectRequest {
        camera_id: "d435".into(),
        request_id: "r1".into(),
        rgb: Some(Image {
            data: vec![1, 2, 3].into(),
            encoding: ImageEncoding::RawRgb8 as i32,
            width: 1,
            height: 1,
        }),
        stream_mode: StreamMode::LatestFrameWins as i32,
        ..Default::default()
    };
    let resp = client.detect(req.clone()).await.unwrap().into_inner();
    assert_eq!(
        (resp.camera_id.as_str(), resp.request_id.as_str()),
        ("d435", "r1")
    );
    assert_eq!(resp.grasps[0].corners.len(), 4);
    assert_eq!(
        resp.grasps[0]
            .pose
            .as_ref()
            .unwrap()
            .position
            .as_ref()
            .unwrap()
            .z,
        0.3
    );

    let frames: Vec<_> = (0..3)
        .map(|i| DetectRequest {
            request_id: format!("f{i}"),
            ..req.clone()
        })
        .collect();
    let mut stream = client
        .detect_stream(tokio_stream::iter(frames))
        .await
        .unwrap()
        .into_inner();
    let mut ids = Vec::new();
    while let Some(r) = stream.next().await {
        ids.push(r.unwrap().request_id);
    }
    assert_eq!(ids, ["f0", "f1", "f2"]);

    let err = client
        .get_camera(GetCameraRequest { id: "nope".into() })
        .await
        .unwrap_err();
    assert_eq!(err.code(), tonic::Code::NotFound);

    use tonic_health::pb::{health_client::HealthClient, HealthCheckRequest};
    let mut health = HealthClient::new(channel.clone());
    let status = health
        .check(HealthCheckRequest {
            service: "graspd.v1.GraspDetector".into(),
        })
        .await
        .unwrap()
        .into_inner()
        .status;
    assert_eq!(
        status,
        tonic_health::pb::health_check_response::ServingStatus::Serving as i32
    );

    use tonic_reflection::pb::v1::server_reflection_client::ServerReflectionClient;
    use tonic_reflection::pb::v1::server_reflection_request::MessageRequest;
    use tonic_reflection::pb::v1::server_reflection_response::MessageResponse;
    use tonic_reflection::pb::v1::ServerReflectionRequest;
    let mut refl = ServerReflectionClient::new(channel);
    let asks = [
        MessageRequest::ListServices(String::new()),
        MessageRequest::FileContainingSymbol("graspd.v1.DetectRequest".into()),
    ]
    .map(|m| ServerReflectionRequest {
        host: String::new(),
        message_request: Some(m),
    });
    let mut answers = refl
        .server_reflection_info(tokio_stream::iter(asks))
        .await
        .unwrap()
        .into_inner();
    let Some(MessageResponse::ListServicesResponse(list)) =
        answers.next().await.unwrap().unwrap().message_response
    else {
        panic!("expected a service list");
    };
    let names: Vec<_> = list.service.iter().map(|s| s.name.as_str()).collect();
    assert!(names.contains(&"graspd.v1.GraspDetector"), "{names:?}");
    let Some(MessageResponse::FileDescriptorResponse(files)) =
        answers.next().await.unwrap().unwrap().message_response
    else {
        panic!("expected a file descriptor");
    };
    // The served descriptor is the full protocol, methods and enums included.
    let file = &files.file_descriptor_proto[0];
    for needle in [
        "graspd/v1/graspd.proto",
        "DetectStream",
        "IMAGE_ENCODING_TIFF_F32",
    ] {
        let found = file.windows(needle.len()).any(|w| w == needle.as_bytes());
        assert!(found, "{needle} missing from the reflected descriptor");
    }
    server.abort();
}
