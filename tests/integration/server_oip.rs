//! The Open Inference Protocol (KServe v2) against the real server, driven by
//! NVIDIA's tritonclient from PyPI (tests/peers/tritonclient_oip.py) over both
//! transports: health, metadata, configuration, statistics, raw and encoded
//! inputs, JSON and binary tensors, a batch of frames, precise refusals. Every
//! result tritonclient got is then compared here with graspd's own Detect on
//! the same frame: one request path, so the grasps must be the same.

use std::path::Path;

use graspd::image_io::{decode_depth, decode_rgb, DepthEncoding, RgbEncoding};
use graspd::proto::v1 as pb;
use serde_json::{json, Value};

use crate::common;
use common::*;

/// The crop served as JSON tensors: small enough for a JSON body.
const CROP: (usize, usize, usize, usize) = (160, 80, 320, 320); // x, y, w, h

fn write_frames(shared: &Path, dir: &Path) -> (Vec<Vec<f32>>, Vec<u8>) {
    let mut frames = Vec::new();
    let mut depths = Vec::new();
    for n in [100u32, 102, 103] {
        let tiff = depth(shared, n);
        let d = decode_depth(&tiff, DepthEncoding::TiffF32, 1.0).unwrap();
        let png = std::fs::read(shared.join(format!("data/cornell/01/pcd{n:04}r.png"))).unwrap();
        let rgb = decode_rgb(&png, RgbEncoding::Png).unwrap();
        std::fs::write(dir.join(format!("{n}.tiff")), &tiff).unwrap();
        let raw: Vec<u8> = d.data.iter().flat_map(|v| v.to_le_bytes()).collect();
        std::fs::write(dir.join(format!("{n}.f32")), raw).unwrap();
        std::fs::write(dir.join(format!("{n}.rgb")), &rgb.data).unwrap();
        frames.push(json!({
            "tiff": format!("{n}.tiff"),
            "depth_f32": format!("{n}.f32"),
            "rgb_u8": format!("{n}.rgb"),
            "width": d.width,
            "height": d.height,
        }));
        depths.push(d.data.clone());
        if n == 100 {
            let (x, y, w, h) = CROP;
            let crop: Vec<f32> = (y..y + h)
                .flat_map(|r| d.data[r * d.width + x..r * d.width + x + w].to_vec())
                .collect();
            let raw: Vec<u8> = crop.iter().flat_map(|v| v.to_le_bytes()).collect();
            std::fs::write(dir.join("crop.f32"), raw).unwrap();
        }
    }
    let (_, _, w, h) = CROP;
    let index = json!({
        "frames": frames,
        "crop": { "depth_f32": "crop.f32", "width": w, "height": h },
    });
    std::fs::write(dir.join("frames.json"), index.to_string()).unwrap();
    let crop = std::fs::read(dir.join("crop.f32")).unwrap();
    (depths, crop)
}

/// graspd's own Detect of one depth image (TIFF bytes or raw f32).
async fn detect(srv: &Server, image: pb::Image, camera: &str) -> pb::DetectResponse {
    let mut c = srv.client().await;
    c.detect(pb::DetectRequest {
        camera_id: camera.into(),
        depth: Some(image),
        top_k: 5,
        ..Default::default()
    })
    .await
    .unwrap()
    .into_inner()
}

fn tiff_image(shared: &Path, n: u32) -> pb::Image {
    pb::Image {
        data: depth(shared, n).into(),
        ..Default::default()
    }
}

/// What tritonclient got for one row against Detect's answer: the same
/// grasps (GRASPS columns 0-4) and, where Detect has a pose, the same pose.
fn assert_row(case: &str, got: &Value, poses: &Value, want: &pb::DetectResponse) {
    let rows: Vec<[f64; 5]> = got
        .as_array()
        .unwrap()
        .iter()
        .map(|g| {
            let v: Vec<f64> = g
                .as_array()
                .unwrap()
                .iter()
                .map(|x| x.as_f64().unwrap())
                .collect();
            [v[0], v[1], v[2], v[3], v[4]]
        })
        .collect();
    assert_same(&rows, &grpc_grasps(want));
    for (p, g) in poses.as_array().unwrap().iter().zip(&want.grasps) {
        match (&g.pose, g.filtered_reason.is_empty()) {
            (Some(pose), true) => {
                let pos = pose.position.as_ref().unwrap();
                let x = p[0].as_f64().unwrap_or(f64::NAN);
                assert!((x - pos.x).abs() < 1e-9, "{case}: pose x {x} vs {}", pos.x);
                let open = p[7].as_f64().unwrap();
                assert!((open - pose.opening_m).abs() < 1e-9, "{case}");
            }
            _ => assert!(p[0].is_null(), "{case}: no pose in Detect, {p} in OIP"),
        }
    }
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn tritonclient_speaks_oip_to_graspd_and_gets_detects_grasps() {
    let Some(shared) = graspd::shared::shared_dir_or_skip("server_oip") else {
        return;
    };
    let work = temp_dir("oip", "frames");
    let (_, crop) = write_frames(&shared, &work);
    let python = tokio::task::spawn_blocking(|| {
        python_venv(
            "py-tritonclient",
            &["tritonclient[grpc,http]==2.75.0"],
            "import tritonclient.grpc, tritonclient.http",
        )
    })
    .await
    .unwrap();
    let srv = Server::start(config(&shared, &camera_dir("oip", "cams"))).await;
    let model_id = "ggcnn2/depth";

    let script = Path::new(env!("CARGO_MANIFEST_DIR")).join("tests/peers/tritonclient_oip.py");
    let out = tokio::process::Command::new(python)
        .arg(script)
        .arg(srv.http.to_string())
        .arg(srv.grpc.to_string())
        .arg(model_id)
        .arg(&work)
        .output()
        .await
        .unwrap();
    let text = output_text(&out);
    assert!(out.status.success(), "tritonclient checks failed:\n{text}");
    assert!(text.contains("tritonclient: all checks passed"), "{text}");
    let results: Value =
        serde_json::from_slice(&std::fs::read(work.join("results.json")).unwrap()).unwrap();

    let f0 = detect(&srv, tiff_image(&shared, 100), "cornell").await;
    let f1 = detect(&srv, tiff_image(&shared, 102), "cornell").await;
    let f2 = detect(&srv, tiff_image(&shared, 103), "cornell").await;
    let (_, _, w, h) = CROP;
    let crop = detect(
        &srv,
        pb::Image {
            data: crop.into(),
            encoding: pb::ImageEncoding::RawF32 as i32,
            width: w as u32,
            height: h as u32,
        },
        "",
    )
    .await;
    let cases: [(&str, Vec<&pb::DetectResponse>); 8] = [
        ("http_raw_f0", vec![&f0]),
        ("grpc_raw_f0", vec![&f0]),
        ("grpc_rgbd_f0", vec![&f0]),
        ("http_json_crop", vec![&crop]),
        ("http_encoded_f1", vec![&f1]),
        ("grpc_encoded_f1", vec![&f1]),
        ("http_batch", vec![&f0, &f1, &f2]),
        ("grpc_batch", vec![&f0, &f1, &f2]),
    ];
    for d in [&f0, &f1, &f2, &crop] {
        assert!(!d.grasps.is_empty(), "every frame compared has grasps");
    }
    for (case, want) in cases {
        let r = &results[case];
        assert_eq!(r["grasps"].as_array().unwrap().len(), want.len(), "{case}");
        for (i, d) in want.iter().enumerate() {
            assert_row(case, &r["grasps"][i], &r["poses"][i], d);
        }
    }
    assert!(
        f0.grasps.iter().any(|g| g.pose.is_some()),
        "the cornell camera gives poses, so POSES is checked on real values"
    );

    let metrics = metrics_text(srv.http).await;
    assert!(
        requests_total(&metrics, "method=\"ModelInfer\"") >= 10.0,
        "{metrics}"
    );
    assert!(
        requests_total(&metrics, "/v2/models/infer") >= 10.0,
        "{metrics}"
    );
    srv.stop().await;
}
