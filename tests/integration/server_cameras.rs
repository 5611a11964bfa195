//! Camera profiles over both transports on a real server: CRUD that survives
//! a restart, and invalid calibrations refused with the field named and nothing
//! stored.

use graspd::proto::v1 as pb;
use serde_json::Value;

use crate::common;
use common::*;

fn camera_dir(name: &str) -> std::path::PathBuf {
    common::camera_dir("srv-cam", name)
}

fn wrist_camera_json() -> Value {
    serde_json::json!({
        "frame_id": "wrist_optical", "robot_frame_id": "base_link",
        "width": 640, "height": 480, "depth_scale": 0.001,
        "intrinsics": {"fx": 600.0, "fy": 601.0, "cx": 320.0, "cy": 240.0},
        "extrinsics": {"translation": [0.4, 0.0, 0.7], "rotation_xyzw": [1.0, 0.0, 0.0, 0.0]},
        "gripper": {"max_opening_m": 0.5, "jaw_length_m": 0.02}
    })
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn camera_crud_over_both_transports_survives_restart() {
    let Some(shared) = graspd::shared::shared_dir_or_skip("server_cameras") else {
        return;
    };
    let dir = camera_dir("cameras");
    let srv = Server::start(config(&shared, &dir)).await;
    let list = get(srv.http, "/v1/cameras").await.unwrap().json();
    let ids: Vec<&str> = list["cameras"]
        .as_array()
        .unwrap()
        .iter()
        .map(|c| c["id"].as_str().unwrap())
        .collect();
    assert_eq!(ids, ["cornell", "realsense-d435"]);

    let r = put_json(srv.http, "/v1/cameras/wrist", &wrist_camera_json()).await;
    assert_eq!(r.status, 201, "{}", String::from_utf8_lossy(&r.body));
    assert_eq!(r.json()["intrinsics"]["fy"], 601.0);
    let again = put_json(srv.http, "/v1/cameras/wrist", &wrist_camera_json()).await;
    assert_eq!(again.status, 200, "a replace is not a create");
    let got = get(srv.http, "/v1/cameras/wrist").await.unwrap();
    assert_eq!(got.status, 200);
    assert_eq!(got.json()["id"], "wrist");

    // Invalid calibration is refused with the field named, nothing stored.
    let mut bad = wrist_camera_json();
    bad["intrinsics"]["fx"] = Value::from(-1.0);
    let r = put_json(srv.http, "/v1/cameras/broken", &bad).await;
    assert_eq!(r.status, 400, "{}", String::from_utf8_lossy(&r.body));
    assert_eq!(r.json()["kind"], "invalid_input");
    assert_eq!(
        get(srv.http, "/v1/cameras/broken").await.unwrap().status,
        404
    );

    // gRPC sees the HTTP-made profile and can make its own.
    let mut client = srv.client().await;
    let wrist = client
        .get_camera(pb::GetCameraRequest { id: "wrist".into() })
        .await
        .unwrap()
        .into_inner();
    assert_eq!((wrist.fx, wrist.fy), (600.0, 601.0));
    let mut copy = wrist.clone();
    copy.id = "wrist-2".into();
    copy.cx = 321.5;
    let put_r = client
        .put_camera(pb::PutCameraRequest { camera: Some(copy) })
        .await
        .unwrap()
        .into_inner();
    assert!(put_r.created);
    assert_eq!(put_r.camera.unwrap().cx, 321.5);
    let n = client
        .list_cameras(pb::ListCamerasRequest {})
        .await
        .unwrap()
        .into_inner()
        .cameras
        .len();
    assert_eq!(n, 4);
    let e = client
        .get_camera(pb::GetCameraRequest { id: "nope".into() })
        .await
        .unwrap_err();
    assert_eq!(e.code(), tonic::Code::NotFound);
    let r = http(srv.http, "DELETE", "/v1/cameras/realsense-d435", &[], b"")
        .await
        .unwrap();
    assert_eq!(r.status, 204);
    client
        .delete_camera(pb::DeleteCameraRequest {
            id: "cornell".into(),
        })
        .await
        .unwrap();
    srv.stop().await;

    // A new process on the same directory sees exactly what the API left.
    let srv = Server::start(config(&shared, &dir)).await;
    let list = get(srv.http, "/v1/cameras").await.unwrap().json();
    let ids: Vec<&str> = list["cameras"]
        .as_array()
        .unwrap()
        .iter()
        .map(|c| c["id"].as_str().unwrap())
        .collect();
    assert_eq!(ids, ["wrist", "wrist-2"]);
    let w2 = get(srv.http, "/v1/cameras/wrist-2").await.unwrap().json();
    assert_eq!(w2["intrinsics"]["cx"], 321.5);
    // The restored profile is usable: a request naming it gets poses.
    let mut client = srv.client().await;
    let tiff = depth(&shared, 100);
    let r = client
        .detect(grpc_request(&tiff, "wrist"))
        .await
        .unwrap()
        .into_inner();
    assert!(r
        .grasps
        .iter()
        .any(|g| g.pose.as_ref().is_some_and(|p| p.frame_id == "base_link")));
    srv.stop().await;
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn invalid_calibrations_are_refused_over_both_transports() {
    let Some(shared) = graspd::shared::shared_dir_or_skip("server_bad_cameras") else {
        return;
    };
    let srv = Server::start(config(&shared, &camera_dir("bad-cal"))).await;
    type Edit = fn(&mut Value);
    let http_cases: [(&str, Edit, u16, &str); 10] = [
        (
            "negative fx",
            |c| c["intrinsics"]["fx"] = (-600.0).into(),
            400,
            "intrinsics.fx",
        ),
        (
            "zero fy",
            |c| c["intrinsics"]["fy"] = 0.0.into(),
            400,
            "intrinsics.fy",
        ),
        (
            "zero depth scale",
            |c| c["depth_scale"] = 0.0.into(),
            400,
            "depth_scale",
        ),
        (
            "non-unit quaternion",
            |c| c["extrinsics"]["rotation_xyzw"] = serde_json::json!([1.0, 1.0, 0.0, 0.0]),
            400,
            "norm",
        ),
        (
            "non-orthonormal rotation",
            |c| {
                c["extrinsics"] = serde_json::json!({"matrix": [
                [2.0, 0.0, 0.0, 0.4], [0.0, 1.0, 0.0, 0.0],
                [0.0, 0.0, 1.0, 0.7], [0.0, 0.0, 0.0, 1.0]]})
            },
            400,
            "not orthonormal",
        ),
        (
            "reflection",
            |c| {
                c["extrinsics"] = serde_json::json!({"matrix": [
                [-1.0, 0.0, 0.0, 0.4], [0.0, 1.0, 0.0, 0.0],
                [0.0, 0.0, 1.0, 0.7], [0.0, 0.0, 0.0, 1.0]]})
            },
            400,
            "determinant",
        ),
        (
            "principal point outside",
            |c| c["intrinsics"]["cx"] = 700.0.into(),
            400,
            "principal point",
        ),
        ("empty image", |c| c["width"] = 0.into(), 400, "image size"),
        (
            "body id differs",
            |c| c["id"] = "other".into(),
            400,
            "differs from the path",
        ),
        (
            "not an object",
            |c| *c = serde_json::json!([1, 2]),
            400,
            "JSON object",
        ),
    ];
    for (what, edit, status, needle) in http_cases {
        let mut cam = wrist_camera_json();
        edit(&mut cam);
        let r = put_json(srv.http, "/v1/cameras/bad", &cam).await;
        assert_eq!(r.status, status, "{what}: {}", r.text());
        assert_eq!(r.kind(), "invalid_input", "{what}");
        let msg = r.json()["error"].as_str().unwrap().to_owned();
        assert!(msg.contains(needle), "{what}: {msg:?} lacks {needle:?}");
        assert_eq!(
            get(srv.http, "/v1/cameras/bad").await.unwrap().status,
            404,
            "{what}"
        );
    }

    let mut client = srv.client().await;
    let good = client
        .get_camera(pb::GetCameraRequest {
            id: "cornell".into(),
        })
        .await
        .unwrap()
        .into_inner();
    type ProtoEdit = fn(&mut pb::CameraProfile);
    let grpc_cases: [(&str, ProtoEdit, &str); 6] = [
        ("negative fx", |c| c.fx = -1.0, "intrinsics.fx"),
        ("zero depth scale", |c| c.depth_scale = 0.0, "depth_scale"),
        (
            "non-unit quaternion",
            |c| {
                c.rotation_xyzw = Some(pb::Quaternion {
                    x: 0.0,
                    y: 0.0,
                    z: 0.0,
                    w: 2.0,
                })
            },
            "norm",
        ),
        (
            "principal point outside",
            |c| c.cy = -3.0,
            "principal point",
        ),
        ("empty image", |c| c.height = 0, "image size"),
        ("NaN focal length", |c| c.fy = f64::NAN, "intrinsics.fy"),
    ];
    for (what, edit, needle) in grpc_cases {
        let mut cam = good.clone();
        cam.id = "bad".into();
        edit(&mut cam);
        let e = client
            .put_camera(pb::PutCameraRequest { camera: Some(cam) })
            .await
            .unwrap_err();
        assert_eq!(e.code(), tonic::Code::InvalidArgument, "{what}: {e:?}");
        assert!(
            e.message().contains(needle),
            "{what}: {:?} lacks {needle:?}",
            e.message()
        );
        let gone = client
            .get_camera(pb::GetCameraRequest { id: "bad".into() })
            .await;
        assert_eq!(grpc_code(gone), tonic::Code::NotFound, "{what}");
    }
    let e = client
        .put_camera(pb::PutCameraRequest { camera: None })
        .await
        .unwrap_err();
    assert_eq!(e.code(), tonic::Code::InvalidArgument);
    // Still serving, and the shipped profiles are untouched.
    assert_eq!(get(srv.http, "/readyz").await.unwrap().status, 200);
    let list = get(srv.http, "/v1/cameras").await.unwrap().json();
    assert_eq!(list["cameras"].as_array().unwrap().len(), 2);
    srv.stop().await;
}
