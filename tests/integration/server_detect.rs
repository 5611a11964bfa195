//! Detect end to end on a real server (127.0.0.1:0, GG-CNN2 on Cornell depth
//! frames): gRPC and HTTP agree, metrics move, GetModel describes the weights,
//! `Accept: image/png` draws the grasps, and concurrent requests over the wire
//! batch without changing any result.

use base64::Engine as _;
use graspd::proto::v1 as pb;
use tokio::time::Duration;

use crate::common;
use common::*;

fn camera_dir(name: &str) -> std::path::PathBuf {
    common::camera_dir("srv-detect", name)
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn detect_over_grpc_and_http_agree_and_metrics_move() {
    let Some(shared) = graspd::shared::shared_dir_or_skip("server_detect") else {
        return;
    };
    let srv = Server::start(config(&shared, &camera_dir("detect"))).await;
    assert_eq!(get(srv.http, "/healthz").await.unwrap().status, 200);
    let tiff = depth(&shared, 100);

    let channel = tonic::transport::Endpoint::from_shared(format!("http://{}", srv.grpc))
        .unwrap()
        .connect()
        .await
        .unwrap();
    let mut health = tonic_health::pb::health_client::HealthClient::new(channel);
    for service in ["", "graspd.v1.GraspDetector"] {
        let h = health
            .check(tonic_health::pb::HealthCheckRequest {
                service: service.into(),
            })
            .await
            .unwrap()
            .into_inner();
        assert_eq!(h.status, 1, "SERVING for {service:?}");
    }
    let mut client = srv.client().await;
    let mut req = tonic::Request::new(grpc_request(&tiff, "cornell"));
    req.set_timeout(Duration::from_secs(20));
    let g = client.detect(req).await.unwrap().into_inner();
    assert!(!g.grasps.is_empty());
    assert_eq!(g.camera_id, "cornell");
    assert!(
        g.grasps.iter().any(|x| x.pose.is_some()),
        "cornell camera gives poses"
    );
    let want = grpc_grasps(&g);

    let (ctype, body) = multipart(
        &[("depth", &tiff)],
        &[("camera_id", "cornell"), ("top_k", "5")],
    );
    let m = http(
        srv.http,
        "POST",
        "/v1/detect",
        &[("Content-Type", &ctype), ("x-deadline-ms", "20000")],
        &body,
    )
    .await
    .unwrap();
    assert_eq!(m.status, 200, "{}", String::from_utf8_lossy(&m.body));
    let mj = m.json();
    assert_same(&http_grasps(&mj), &want);
    assert_eq!(mj["image"]["width"], 640);
    assert!(mj["model"]["id"].as_str().unwrap().starts_with("ggcnn2"));
    let pose = &mj["grasps"][0]["pose"];
    let gp = g.grasps[0].pose.as_ref().unwrap();
    assert!((pose["position_m"][0].as_f64().unwrap() - gp.position.unwrap().x).abs() < 1e-9);

    let b64 = base64::engine::general_purpose::STANDARD.encode(&tiff);
    let j = post_json(
        srv.http,
        "/v1/detect",
        &serde_json::json!({"camera_id": "cornell", "top_k": 5,
            "depth": {"data": b64, "encoding": "tiff_f32"}}),
    )
    .await;
    assert_eq!(j.status, 200, "{}", String::from_utf8_lossy(&j.body));
    assert_same(&http_grasps(&j.json()), &want);

    // DetectStream, every frame in order.
    let frames: Vec<pb::DetectRequest> = (0..3)
        .map(|i| {
            let mut r = grpc_request(&tiff, "");
            r.request_id = format!("s{i}");
            r
        })
        .collect();
    let mut out = client
        .detect_stream(tokio_stream::iter(frames))
        .await
        .unwrap()
        .into_inner();
    let mut ids = Vec::new();
    while let Some(r) = tokio_stream::StreamExt::next(&mut out).await {
        let r = r.unwrap();
        assert_eq!(r.stale_frames_dropped, 0);
        ids.push(r.request_id);
    }
    assert_eq!(ids, ["s0", "s1", "s2"]);

    // Latest frame wins: the newest frame is always answered, and every frame is
    // either answered or counted as dropped.
    let frames: Vec<pb::DetectRequest> = (0..4)
        .map(|i| {
            let mut r = grpc_request(&tiff, "");
            r.request_id = format!("l{i}");
            r.stream_mode = pb::StreamMode::LatestFrameWins as i32;
            r
        })
        .collect();
    let mut out = client
        .detect_stream(tokio_stream::iter(frames))
        .await
        .unwrap()
        .into_inner();
    let mut latest = Vec::new();
    while let Some(r) = tokio_stream::StreamExt::next(&mut out).await {
        latest.push(r.unwrap());
    }
    let last = latest.last().unwrap();
    assert_eq!(last.request_id, "l3");
    let dropped = last.stale_frames_dropped;
    assert_eq!(latest.len() as u64 + dropped, 4, "answered + dropped");

    let model = get(srv.http, "/v1/model").await.unwrap().json();
    let info = client
        .get_model(pb::GetModelRequest {})
        .await
        .unwrap()
        .into_inner();
    assert_eq!(model["id"].as_str().unwrap(), info.id);
    assert!(info.ready);
    // 66676 = the sum of the tensor sizes in the file and the card's num_params;
    // the hash is Python's hashlib.sha256(open(path, 'rb').read()).hexdigest().
    const SHA: &str = "f4836f470d7c81317d980e3409371396615acf77c03edb7d5c6894147dc847a5";
    assert_eq!(info.parameters, 66_676);
    assert_eq!(info.weights_sha256, SHA);
    assert_eq!(model["parameters"], 66_676);
    assert_eq!(model["weights_sha256"], SHA);

    let m = get(srv.http, "/metrics").await.unwrap();
    assert_eq!(m.status, 200);
    assert!(m
        .header("content-type")
        .unwrap()
        .starts_with("text/plain; version=0.0.4"));
    let text = String::from_utf8(m.body).unwrap();
    check_prometheus(&text);
    assert_eq!(
        requests_total(&text, "\"grpc\",method=\"Detect\",code=\"Ok\""),
        1.0,
        "{text}"
    );
    assert_eq!(
        requests_total(&text, "/v1/detect\",code=\"200\""),
        2.0,
        "{text}"
    );
    let inferred = 6 + latest.len();
    assert!(
        text.contains(&format!("graspd_inferences_total {inferred}\n")),
        "{text}"
    );
    if dropped > 0 {
        let line = format!("graspd_dropped_total{{reason=\"stale_stream\"}} {dropped}\n");
        assert!(text.contains(&line), "{text}");
    }
    srv.stop().await;
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn accept_png_returns_the_frame_with_grasps_drawn() {
    let Some(shared) = graspd::shared::shared_dir_or_skip("server_png") else {
        return;
    };
    let srv = Server::start(config(&shared, &camera_dir("png"))).await;
    let tiff = depth(&shared, 100);
    let fields = [("top_k", "3")];
    let png = [("Accept", "image/png")];
    let r = post_multipart(srv.http, &[("depth", &tiff)], &fields, &png).await;
    assert_eq!(r.status, 200, "{}", r.text());
    assert_eq!(r.header("content-type"), Some("image/png"));
    let img = image::load_from_memory_with_format(&r.body, image::ImageFormat::Png)
        .unwrap()
        .into_rgb8();
    assert_eq!(img.dimensions(), (640, 480), "the request's size");
    // A depth-only frame is drawn on grey, so every coloured pixel is a drawing.
    let coloured = img
        .pixels()
        .filter(|p| p[0] != p[1] || p[1] != p[2])
        .count();
    assert!(coloured > 100, "{coloured} coloured pixels");
    // The first grasp's opening edge runs through the midpoint of corners 0 and 1.
    let j = post_multipart(srv.http, &[("depth", &tiff)], &fields, &[])
        .await
        .json();
    let c = &j["grasps"][0]["corners_px"];
    let at = |i: usize, k: usize| c[i][k].as_f64().unwrap();
    let (mx, my) = ((at(0, 0) + at(1, 0)) / 2.0, (at(0, 1) + at(1, 1)) / 2.0);
    let near = (-1..=1).flat_map(|dx| (-1..=1).map(move |dy| (dx, dy)));
    let hit = near
        .map(|(dx, dy)| {
            (
                (mx.round() as i64 + dx) as u32,
                (my.round() as i64 + dy) as u32,
            )
        })
        .any(|(x, y)| *img.get_pixel(x, y) == graspd::render::OPENING);
    assert!(hit, "no opening-edge colour near ({mx}, {my})");

    // The JSON form asks for the same picture.
    let b64 = base64::engine::general_purpose::STANDARD.encode(&tiff);
    let body = serde_json::to_vec(&serde_json::json!({"top_k": 3, "depth": b64})).unwrap();
    let headers = [
        ("Content-Type", "application/json"),
        ("Accept", "image/png"),
    ];
    let r2 = http(srv.http, "POST", "/v1/detect", &headers, &body)
        .await
        .unwrap();
    assert_eq!(r2.status, 200);
    assert_eq!(r2.body, r.body, "same frame, same grasps, same PNG");
    srv.stop().await;
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn concurrent_requests_over_both_transports_batch_with_identical_results() {
    let Some(shared) = graspd::shared::shared_dir_or_skip("server_batching") else {
        return;
    };
    let mut cfg = config(&shared, &camera_dir("batching"));
    cfg.batching.max_batch_size = 4;
    // Long enough that concurrent frames find each other even on a busy machine.
    cfg.batching.max_wait_ms = 1000.0;
    let srv = Server::start(cfg).await;
    let tiff = depth(&shared, 102);
    let mut client = srv.client().await;
    let alone = client
        .detect(grpc_request(&tiff, ""))
        .await
        .unwrap()
        .into_inner();
    assert_eq!(alone.batch_size, 1);
    let want = grpc_grasps(&alone);
    assert!(!want.is_empty());

    let grpc: Vec<_> = (0..4)
        .map(|_| {
            let (mut c, r) = (client.clone(), grpc_request(&tiff, ""));
            tokio::spawn(async move { c.detect(r).await.unwrap().into_inner() })
        })
        .collect();
    let web: Vec<_> = (0..4)
        .map(|_| {
            let (addr, t) = (srv.http, tiff.clone());
            tokio::spawn(async move {
                post_multipart(addr, &[("depth", &t)], &[("top_k", "5")], &[]).await
            })
        })
        .collect();
    let mut biggest = 1;
    for t in grpc {
        let r: pb::DetectResponse = t.await.unwrap();
        biggest = biggest.max(r.batch_size);
        assert!(r.batch_size <= 4);
        for (g, w) in grpc_grasps(&r).iter().zip(&want) {
            for (a, b) in g.iter().zip(w) {
                assert!((a - b).abs() <= 1e-6, "batched {g:?} vs alone {w:?}");
            }
        }
        assert_eq!(r.grasps.len(), want.len());
    }
    for t in web {
        let r = t.await.unwrap();
        assert_eq!(r.status, 200, "{}", r.text());
        assert_same(&http_grasps(&r.json()), &want);
    }
    let text = metrics_text(srv.http).await;
    let batches = metric(&text, "graspd_batch_size_count");
    let singles = metric(&text, "graspd_batch_size_bucket{le=\"1\"}");
    assert!(batches > singles, "no batch of more than one frame: {text}");
    assert_eq!(metric(&text, "graspd_batch_size_sum"), 9.0);
    assert_eq!(metric(&text, "graspd_inferences_total"), 9.0);
    println!("largest gRPC batch {biggest}; {batches} batches for 9 frames");
    srv.stop().await;
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn embedded_default_model_serves_without_a_weights_file() {
    let Some(shared) = graspd::shared::shared_dir_or_skip("server_embedded") else {
        return;
    };
    let mut cfg = graspd::config::Config::default();
    assert!(
        cfg.model.weights.is_none(),
        "the default config names no file"
    );
    cfg.cameras.dir = camera_dir("embedded");
    // One batch size to warm up: MCFG-Net is the costliest network here.
    cfg.batching.max_batch_size = 1;
    cfg.limits.default_deadline_ms = 30_000;
    let srv = Server::start(cfg).await;

    let info = get(srv.http, "/v1/model").await.unwrap().json();
    assert_eq!(info["weights"], graspd::model::embedded::NAME, "{info}");
    assert_eq!(info["weights_sha256"], graspd::model::embedded::sha256());
    assert_eq!(info["parameters"], 3_149_306, "MCFG-Net full RGB-D");

    let rgb = std::fs::read(shared.join("data/cornell/01/pcd0100r.png")).unwrap();
    let tiff = depth(&shared, 100);
    let mut req = grpc_request(&tiff, "cornell");
    req.rgb = Some(pb::Image {
        data: rgb.clone().into(),
        ..Default::default()
    });
    let g = srv.client().await.detect(req).await.unwrap().into_inner();
    assert!(g.model_id.starts_with("mcfg-net"), "{}", g.model_id);

    let (ctype, body) = multipart(
        &[("rgb", &rgb), ("depth", &tiff)],
        &[("camera_id", "cornell"), ("top_k", "5")],
    );
    let m = http(
        srv.http,
        "POST",
        "/v1/detect",
        &[("Content-Type", &ctype)],
        &body,
    )
    .await
    .unwrap();
    assert_eq!(m.status, 200, "{}", String::from_utf8_lossy(&m.body));
    assert_same(&http_grasps(&m.json()), &grpc_grasps(&g));
    srv.stop().await;
}
