//! Camera import over both transports on a real server: a ROS 2 CameraInfo
//! echo and a static_transform_publisher line make a new profile (HTTP JSON
//! `import`), a raw ost.yaml PUT recalibrates its intrinsics in place, gRPC
//! `ImportCamera` takes a hand-eye YAML, bad files are refused with their
//! reason and nothing stored, and a Detect through the imported camera
//! returns robot-frame poses.

use base64::Engine as _;
use graspd::proto::v1 as pb;
use serde_json::{json, Value};

use crate::common;
use common::*;

const CAMERA_INFO: &str = "\
header:
  stamp: {sec: 1734681600, nanosec: 0}
  frame_id: camera_color_optical_frame
height: 480
width: 640
distortion_model: plumb_bob
d: [0.0, 0.0, 0.0, 0.0, 0.0]
k: [585.0, 0.0, 320.0, 0.0, 585.0, 240.0, 0.0, 0.0, 1.0]
---
";

/// The Cornell profile's nominal mount as a ROS 1 static transform (x y z qx
/// qy qz qw parent child period).
const STATIC_TF: &str = "rosrun tf static_transform_publisher 0.5 -0.848528137424 0.848528137424 \
    0.9238795325112867 0 0 -0.3826834323650895 base_link camera_color_optical_frame 100";

const OST: &str = "\
image_width: 640
image_height: 480
camera_matrix: {rows: 3, cols: 3, data: [590.5, 0, 321, 0, 589.5, 239, 0, 0, 1]}
distortion_model: plumb_bob
distortion_coefficients: {rows: 1, cols: 5, data: [0, 0, 0, 0, 0]}
";

fn err_text(r: &HttpResponse) -> String {
    String::from_utf8_lossy(&r.body).to_string()
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn calibration_files_become_profiles_over_both_transports() {
    let Some(shared) = graspd::shared::shared_dir_or_skip("server_camera_import") else {
        return;
    };
    let dir = camera_dir("srv-import", "cameras");
    let srv = Server::start(config(&shared, &dir)).await;

    // A new camera from a CameraInfo echo and a static transform.
    let body = json!({
        "import": {"intrinsics": CAMERA_INFO, "extrinsics": STATIC_TF},
        "depth_scale": 1.0,
        "gripper": {"max_opening_m": 0.085, "jaw_length_m": 0.02}
    });
    let r = put_json(srv.http, "/v1/cameras/ros-cell", &body).await;
    assert_eq!(r.status, 201, "{}", err_text(&r));
    let v = r.json();
    assert_eq!(v["created"], true);
    assert_eq!(v["camera"]["frame_id"], "camera_color_optical_frame");
    assert_eq!(v["camera"]["intrinsics"]["fx"], 585.0);
    let notes: Vec<&str> = v["notes"]
        .as_array()
        .unwrap()
        .iter()
        .map(|n| n.as_str().unwrap())
        .collect();
    assert!(notes[0].starts_with("intrinsics: ros2"), "{notes:?}");
    assert!(
        notes[1].contains("base_link <- camera_color_optical_frame, as given"),
        "{notes:?}"
    );

    // Recalibrated intrinsics as the raw file; the rest of the profile stays.
    let r = http(
        srv.http,
        "PUT",
        "/v1/cameras/ros-cell?format=ros",
        &[("Content-Type", "application/yaml")],
        OST.as_bytes(),
    )
    .await
    .unwrap();
    assert_eq!(r.status, 200, "{}", err_text(&r));
    let got = get(srv.http, "/v1/cameras/ros-cell").await.unwrap().json();
    assert_eq!(got["intrinsics"]["fx"], 590.5);
    assert_eq!(got["gripper"]["max_opening_m"], 0.085);
    assert_eq!(got["extrinsics"]["translation"][0], 0.5);

    // gRPC: a hand-eye YAML for the same camera, and a new one.
    let mut client = srv.client().await;
    let hand_eye = "eye_on_hand: false\nrobot_base_frame: base_link\n\
        tracking_base_frame: camera_color_optical_frame\n\
        transformation: {x: 0.55, y: -0.8, z: 0.85, qx: 0.9238795325112867, qy: 0, qz: 0, qw: -0.3826834323650895}\n";
    let r = client
        .import_camera(pb::ImportCameraRequest {
            id: "ros-cell".into(),
            extrinsics: hand_eye.into(),
            ..Default::default()
        })
        .await
        .unwrap()
        .into_inner();
    assert!(!r.created);
    let cam = r.camera.unwrap();
    assert_eq!((cam.fx, cam.translation.unwrap().x), (590.5, 0.55));
    let r = client
        .import_camera(pb::ImportCameraRequest {
            id: "opencv-cell".into(),
            intrinsics: "%YAML:1.0\n---\nimage_width: 640\nimage_height: 480\n\
                camera_matrix: !!opencv-matrix\n   rows: 3\n   cols: 3\n   dt: d\n   \
                data: [ 5.85e+02, 0., 3.2e+02, 0., 5.85e+02, 2.4e+02, 0., 0., 1. ]\n"
                .into(),
            extrinsics: STATIC_TF.into(),
            depth_scale: Some(1.0),
            gripper: Some(pb::Gripper {
                max_opening_m: 0.085,
                jaw_length_m: 0.02,
                min_opening_m: 0.0,
            }),
            ..Default::default()
        })
        .await
        .unwrap()
        .into_inner();
    assert!(r.created);
    assert!(
        r.notes[0].starts_with("intrinsics: opencv-yaml"),
        "{:?}",
        r.notes
    );

    // Bad files: the reason, and nothing stored.
    let fisheye = json!({
        "import": {"intrinsics": CAMERA_INFO.replace("plumb_bob", "equidistant"), "extrinsics": STATIC_TF},
        "depth_scale": 1.0, "gripper": {"max_opening_m": 0.085, "jaw_length_m": 0.02}
    });
    let r = put_json(srv.http, "/v1/cameras/fisheye", &fisheye).await;
    assert_eq!(r.status, 400, "{}", err_text(&r));
    assert!(r.json()["error"]
        .as_str()
        .unwrap()
        .contains("(fisheye) is not supported"));
    assert_eq!(
        get(srv.http, "/v1/cameras/fisheye").await.unwrap().status,
        404
    );
    let no_gripper =
        json!({"import": {"intrinsics": CAMERA_INFO, "extrinsics": STATIC_TF}, "depth_scale": 1.0});
    let r = put_json(srv.http, "/v1/cameras/new", &no_gripper).await;
    assert_eq!(r.status, 400);
    assert!(
        r.json()["error"]
            .as_str()
            .unwrap()
            .contains("needs the gripper"),
        "{}",
        err_text(&r)
    );
    let r = http(
        srv.http,
        "PUT",
        "/v1/cameras/ros-cell",
        &[("Content-Type", "text/plain")],
        b"1 0 0 0",
    )
    .await
    .unwrap();
    assert_eq!(r.status, 400);
    assert!(
        r.json()["error"]
            .as_str()
            .unwrap()
            .contains("needs ?format="),
        "{}",
        err_text(&r)
    );
    let status = client
        .import_camera(pb::ImportCameraRequest {
            id: "ros-cell".into(),
            extrinsics: "eye_on_hand: true\ntransformation: {x: 0, y: 0, z: 0, qx: 0, qy: 0, qz: 0, qw: 1}\n".into(),
            ..Default::default()
        })
        .await
        .unwrap_err();
    assert_eq!(status.code(), tonic::Code::InvalidArgument);
    assert!(
        status.message().contains("eye-in-hand"),
        "{}",
        status.message()
    );
    let unchanged = get(srv.http, "/v1/cameras/ros-cell").await.unwrap().json();
    assert_eq!(unchanged["extrinsics"]["translation"][0], 0.55);

    // The imported camera is a camera like any other: poses in its robot frame.
    let tiff = depth(&shared, 100);
    let d = client
        .detect(grpc_request(&tiff, "ros-cell"))
        .await
        .unwrap()
        .into_inner();
    let with_pose: Vec<_> = d.grasps.iter().filter_map(|g| g.pose.as_ref()).collect();
    assert!(!with_pose.is_empty(), "{d:?}");
    assert!(
        with_pose.iter().all(|p| p.frame_id == "base_link"),
        "{with_pose:?}"
    );

    // A camera's region replaces the centre crop; a request's ROI wins over it.
    let mut prof = get(srv.http, "/v1/cameras/ros-cell").await.unwrap().json();
    prof["roi"] = json!([100, 80, 400, 300]);
    let r = put_json(srv.http, "/v1/cameras/ros-cell", &prof).await;
    assert_eq!(r.status, 200, "{}", err_text(&r));
    let b64 = base64::engine::general_purpose::STANDARD.encode(&tiff);
    let detect = |roi: Option<[u32; 4]>| {
        let mut j =
            json!({"camera_id": "ros-cell", "depth": {"data": b64, "encoding": "tiff_f32"}});
        if let Some([x, y, w, h]) = roi {
            j["roi"] = json!([x, y, w, h]);
        }
        j
    };
    let crop = |v: &Value| {
        let c = &v["image"]["crop"];
        assert!(c.is_object(), "{v}");
        ["x", "y", "width", "height"].map(|k| c[k].as_f64().unwrap())
    };
    let r = post_json(srv.http, "/v1/detect", &detect(None)).await;
    assert_eq!(r.status, 200, "{}", err_text(&r));
    assert_eq!(crop(&r.json()), [100.0, 80.0, 400.0, 300.0]);
    let r = post_json(srv.http, "/v1/detect", &detect(Some([200, 100, 224, 224]))).await;
    assert_eq!(crop(&r.json()), [200.0, 100.0, 224.0, 224.0]);
    // Derived from the workspace box (the Cornell profile's, on the same mount).
    prof["workspace"] = json!({"min": [0.1, -0.4, -0.02], "max": [0.9, 0.6, 0.5]});
    prof["roi"] = json!("workspace");
    let r = put_json(srv.http, "/v1/cameras/ros-cell", &prof).await;
    assert_eq!(r.status, 200, "{}", err_text(&r));
    let stored: graspd::geometry::CameraProfile = serde_json::from_value(r.json()).unwrap();
    let Some(graspd::geometry::CameraView::Rect(want)) =
        graspd::geometry::detection_region(&stored).unwrap()
    else {
        panic!("a workspace roi is a rectangle");
    };
    assert!(
        want[2] < 640 || want[3] < 480,
        "the workspace covers part of the image: {want:?}"
    );
    let r = post_json(srv.http, "/v1/detect", &detect(None)).await;
    assert_eq!(crop(&r.json()), want.map(f64::from));
    // A region that does not fit is refused when the profile is stored.
    prof["roi"] = json!([600, 0, 100, 100]);
    let r = put_json(srv.http, "/v1/cameras/ros-cell", &prof).await;
    assert_eq!(r.status, 400);
    assert!(err_text(&r).contains("must lie inside"), "{}", err_text(&r));

    // roi = "full": the whole 640x480 frame at native scale (padded for the
    // network, cut back before post-processing), grasps anywhere in it.
    prof["roi"] = json!("full");
    let r = put_json(srv.http, "/v1/cameras/ros-cell", &prof).await;
    assert_eq!(r.status, 200, "{}", err_text(&r));
    assert_eq!(r.json()["roi"], "full");
    let r = post_json(srv.http, "/v1/detect", &detect(None)).await;
    assert_eq!(r.status, 200, "{}", err_text(&r));
    let v = r.json();
    assert_eq!(crop(&v), [0.0, 0.0, 640.0, 480.0]);
    let scale = &v["image"]["crop"];
    assert_eq!(
        (scale["scale_x"].as_f64(), scale["scale_y"].as_f64()),
        (Some(1.0), Some(1.0))
    );
    let grasps = v["grasps"].as_array().unwrap();
    assert!(!grasps.is_empty(), "{v}");
    for g in grasps {
        let [x, y] = [0, 1].map(|i| g["center_px"][i].as_f64().unwrap());
        assert!(
            (0.0..640.0).contains(&x) && (0.0..480.0).contains(&y),
            "{g}"
        );
    }
    // The request's geometry wins over the camera's; roi and geometry together
    // are ambiguous.
    let mut j = detect(None);
    j["geometry"] = json!("crop");
    let r = post_json(srv.http, "/v1/detect", &j).await;
    assert_eq!(r.status, 200, "{}", err_text(&r));
    let c = crop(&r.json());
    assert!(c[2] < 640.0 && c[0] > 0.0, "{c:?}");
    j["roi"] = json!([200, 100, 224, 224]);
    let r = post_json(srv.http, "/v1/detect", &j).await;
    assert_eq!(r.status, 400);
    assert!(err_text(&r).contains("send one"), "{}", err_text(&r));
    j["roi"] = Value::Null;
    j["geometry"] = json!("everywhere");
    let r = post_json(srv.http, "/v1/detect", &j).await;
    assert_eq!(r.status, 400);
    assert!(err_text(&r).contains("or \\\"full\\\""), "{}", err_text(&r));
    // gRPC: GEOMETRY_FULL on a camera without a region; the profile's
    // roi_full_frame round-trips.
    let cam = client
        .get_camera(pb::GetCameraRequest {
            id: "ros-cell".into(),
        })
        .await
        .unwrap()
        .into_inner();
    assert!(cam.roi_full_frame && cam.roi.is_empty() && !cam.roi_from_workspace);
    let mut req = grpc_request(&tiff, "");
    req.geometry = pb::Geometry::Full as i32;
    let d = client.detect(req.clone()).await.unwrap().into_inner();
    assert!(!d.grasps.is_empty(), "{d:?}");
    req.geometry = 99;
    let e = client.detect(req).await.unwrap_err();
    assert_eq!(e.code(), tonic::Code::InvalidArgument);

    // Persisted as profiles: a restart serves them.
    srv.stop().await;
    let srv = Server::start(config(&shared, &dir)).await;
    let v: Value = get(srv.http, "/v1/cameras/opencv-cell")
        .await
        .unwrap()
        .json();
    assert_eq!(v["intrinsics"]["cx"], 320.0);
    srv.stop().await;
}
