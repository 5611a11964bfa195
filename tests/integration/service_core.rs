//! The transport-neutral service core end to end: a real engine running the
//! published GG-CNN2 (Cornell) on real Cornell frames, through `DetectService`.

use std::path::{Path, PathBuf};

use candle_core::Device;
use graspd::geometry::pose::grasp_pose;
use graspd::image_io::read_depth_file;
use graspd::model::{Arch, ModelCard, ModelSpec};
use graspd::pipeline::Detector;
use graspd::service::{
    CameraRegistry, DetectInput, DetectOutcome, DetectService, DetectorBackend, EngineConfig,
    ImageEncoding, ImageInput, Roi, ServiceError, ServiceLimits,
};
use tokio::time::{Duration, Instant};

use crate::common;

fn camera_dir(name: &str) -> PathBuf {
    common::camera_dir("core", name)
}

async fn start(shared: &Path, name: &str, max_batch_size: usize) -> DetectService {
    let spec = ModelSpec::preset(Arch::Ggcnn2);
    let w = shared.join("weights/ggcnn2-cornell-d.safetensors");
    let card = ModelCard::for_weights(Arch::Ggcnn2, &w).unwrap();
    let det = Detector::load(spec, card, &w, Device::Cpu).unwrap();
    let engine = EngineConfig {
        max_batch_size,
        // Long enough that concurrent frames, decoded on two cores, find each other.
        max_wait: Duration::from_millis(50),
        queue_capacity: 64,
        max_in_flight: 64,
        ..EngineConfig::default()
    };
    let cameras = CameraRegistry::load(camera_dir(name)).unwrap();
    // The default 5 s deadline is for production; six services sharing two busy
    // cores can take longer than that per frame.
    let limits = ServiceLimits {
        default_deadline: Duration::from_secs(60),
        ..ServiceLimits::default()
    };
    let svc = DetectService::start(DetectorBackend::new(det), engine, cameras, limits).unwrap();
    svc.wait_ready().await.unwrap();
    svc
}

fn depth_path(shared: &Path, n: u32) -> PathBuf {
    shared.join(format!("data/cornell/01/pcd{n:04}d.tiff"))
}

fn request(shared: &Path, n: u32) -> DetectInput {
    DetectInput {
        depth: Some(ImageInput::new(
            std::fs::read(depth_path(shared, n)).unwrap(),
            ImageEncoding::Auto,
        )),
        top_k: 5,
        request_id: Some(format!("frame-{n}")),
        ..DetectInput::default()
    }
}

/// (quality, centre, angle, opening) of every grasp, for comparisons.
fn summary(o: &DetectOutcome) -> Vec<[f32; 5]> {
    o.detections
        .iter()
        .map(|d| {
            let g = &d.image;
            [g.quality, g.center_x, g.center_y, g.angle_rad, g.opening_px]
        })
        .collect()
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn concurrent_detects_batch_and_match_sequential() {
    let Some(shared) = graspd::shared::shared_dir_or_skip("concurrent_detects_batch") else {
        return;
    };
    let svc = start(&shared, "concurrent", 4).await;
    let frames: Vec<u32> = (100..108).collect();
    let mut sequential = Vec::new();
    for &n in &frames {
        let o = svc.detect(request(&shared, n)).await.unwrap();
        assert_eq!(o.batch_size, 1);
        assert_eq!(o.request_id.as_deref(), Some(format!("frame-{n}").as_str()));
        sequential.push(summary(&o));
    }
    let tasks: Vec<_> = frames
        .iter()
        .map(|&n| {
            let (svc, req) = (svc.clone(), request(&shared, n));
            tokio::spawn(async move { svc.detect(req).await })
        })
        .collect();
    let mut biggest = 0;
    for (task, want) in tasks.into_iter().zip(&sequential) {
        let o = task.await.unwrap().unwrap();
        biggest = biggest.max(o.batch_size);
        assert!(o.batch_size <= 4);
        let got = summary(&o);
        assert_eq!(got.len(), want.len());
        for (g, w) in got.iter().zip(want) {
            for (a, b) in g.iter().zip(w) {
                assert!((a - b).abs() <= 1e-6, "batched {g:?} vs alone {w:?}");
            }
        }
    }
    let total: usize = sequential.iter().map(Vec::len).sum();
    println!("largest batch: {biggest}, {total} grasps over 8 frames");
    assert!(total >= 4, "too few grasps to compare");
    assert!(biggest > 1, "no batching under 8 concurrent requests");
    let stats = svc.engine().stats().snapshot();
    assert_eq!(stats.frames, 16);
    assert!(stats.batches_by_size[1..].iter().any(|&n| n > 0));
    let text = svc.render_metrics();
    assert!(text.contains("graspd_inferences_total 16\n"), "{text}");
    assert!(text.contains("graspd_model_ready 1\n"));
    assert_eq!(svc.metrics().stage_total("inference").0, 16);
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn bad_requests_get_precise_errors() {
    let Some(shared) = graspd::shared::shared_dir_or_skip("bad_requests") else {
        return;
    };
    let svc = start(&shared, "bad", 2).await;
    let tiff = std::fs::read(depth_path(&shared, 100)).unwrap();
    let with = |f: &dyn Fn(&mut DetectInput)| {
        let mut r = request(&shared, 100);
        f(&mut r);
        r
    };
    let depth = |bytes: Vec<u8>, encoding| Some(ImageInput::new(bytes, encoding));
    let cases: Vec<(&str, DetectInput, &str)> = vec![
        (
            "unknown camera",
            with(&|r| r.camera_id = Some("nope".into())),
            "not_found",
        ),
        (
            "corrupt bytes",
            with(&|r| r.depth = depth(b"garbage!".repeat(100), ImageEncoding::Auto)),
            "invalid_input",
        ),
        (
            "truncated tiff",
            with(&|r| r.depth = depth(tiff[..tiff.len() / 3].to_vec(), ImageEncoding::Auto)),
            "invalid_input",
        ),
        (
            "raw size mismatch",
            with(&|r| {
                r.depth = depth(
                    vec![0; 100],
                    ImageEncoding::RawF32 {
                        width: 640,
                        height: 480,
                    },
                )
            }),
            "invalid_input",
        ),
        (
            "colour encoding for depth",
            with(&|r| r.depth = depth(tiff.clone(), ImageEncoding::Jpeg)),
            "invalid_input",
        ),
        (
            "huge raw dimensions",
            with(&|r| {
                r.depth = depth(
                    vec![0; 8],
                    ImageEncoding::RawU16 {
                        width: 100_000,
                        height: 100_000,
                    },
                )
            }),
            "invalid_input",
        ),
        (
            "absurd top_k",
            with(&|r| r.top_k = 1_000_000),
            "invalid_input",
        ),
        (
            "min_quality > 1",
            with(&|r| r.min_quality = Some(1.5)),
            "invalid_input",
        ),
        (
            "NaN min_quality",
            with(&|r| r.min_quality = Some(f32::NAN)),
            "invalid_input",
        ),
        (
            "roi outside",
            with(&|r| {
                r.roi = Some(Roi {
                    x: 600,
                    y: 0,
                    width: 300,
                    height: 300,
                })
            }),
            "invalid_input",
        ),
        (
            "empty roi",
            with(&|r| {
                r.roi = Some(Roi {
                    x: 0,
                    y: 0,
                    width: 0,
                    height: 10,
                })
            }),
            "invalid_input",
        ),
        (
            "negative depth scale",
            with(&|r| r.depth_scale = Some(-1.0)),
            "invalid_input",
        ),
        (
            "no depth for a depth model",
            with(&|r| r.depth = None),
            "invalid_input",
        ),
        (
            "camera without depth",
            with(&|r| {
                r.camera_id = Some("cornell".into());
                r.depth = None
            }),
            "invalid_input",
        ),
        (
            "all-zero depth",
            with(&|r| {
                r.depth = depth(
                    vec![0; 640 * 480 * 4],
                    ImageEncoding::RawF32 {
                        width: 640,
                        height: 480,
                    },
                )
            }),
            "invalid_input",
        ),
        (
            "too large",
            with(&|r| r.depth = depth(vec![0; 40 << 20], ImageEncoding::Auto)),
            "payload_too_large",
        ),
    ];
    let small = || {
        depth(
            vec![0x3F; 320 * 240 * 4],
            ImageEncoding::RawF32 {
                width: 320,
                height: 240,
            },
        )
    };
    let png = std::fs::read(shared.join("data/cornell/01/pcd0100r.png")).unwrap();
    let mut cases = cases;
    cases.push((
        "frame size differs from the camera's",
        with(&|r| {
            r.camera_id = Some("cornell".into());
            r.depth = small();
        }),
        "invalid_input",
    ));
    cases.push((
        "rgb and depth sizes differ",
        with(&|r| {
            r.rgb = Some(ImageInput::new(png.clone(), ImageEncoding::Png));
            r.depth = small();
        }),
        "invalid_input",
    ));
    for (what, req, kind) in cases {
        let e = svc.detect(req).await.expect_err(what);
        assert_eq!(e.kind(), kind, "{what}: {e}");
    }
    // The size check names the calibration (not a later crop failure).
    let mut r = request(&shared, 100);
    r.camera_id = Some("cornell".into());
    r.depth = small();
    let e = svc.detect(r).await.unwrap_err();
    assert!(e.to_string().contains("calibrated for 640x480"), "{e}");
    // Still healthy: a good frame goes through afterwards.
    assert!(svc.ready());
    let ok = svc.detect(request(&shared, 100)).await.unwrap();
    assert!(!ok.detections.is_empty());
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn camera_poses_equal_geometry_functions() {
    let Some(shared) = graspd::shared::shared_dir_or_skip("camera_poses") else {
        return;
    };
    let svc = start(&shared, "poses", 2).await;
    let mut compared = 0;
    for n in [100, 103, 105, 107] {
        let depth = read_depth_file(&depth_path(&shared, n), 1.0).unwrap();
        for cam in ["cornell", "realsense-d435"] {
            let mut req = request(&shared, n);
            req.camera_id = Some(cam.into());
            let o = svc.detect(req).await.unwrap();
            assert_eq!(o.camera_id.as_deref(), Some(cam));
            let profile = svc.cameras().get(cam).unwrap();
            for d in &o.detections {
                let want = grasp_pose(&d.image, &depth, &profile).unwrap();
                assert!(want.pose.is_some(), "frame {n} {cam}: no 3-D position");
                assert_eq!(d.pose.as_ref(), Some(&want), "frame {n} {cam}");
                compared += 1;
            }
            let out = o.to_output(svc.card());
            assert_eq!(out.grasps.len(), o.detections.len());
            assert_eq!((out.image.width, out.image.height), (640, 480));
        }
    }
    println!("{compared} poses compared");
    assert!(compared >= 4);
    // Without a camera: pixel grasps only.
    let o = svc.detect(request(&shared, 100)).await.unwrap();
    assert!(!o.detections.is_empty());
    assert!(o.detections.iter().all(|d| d.pose.is_none()));
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn past_deadline_is_refused_without_inference() {
    let Some(shared) = graspd::shared::shared_dir_or_skip("past_deadline") else {
        return;
    };
    let svc = start(&shared, "deadline", 2).await;
    svc.detect(request(&shared, 100)).await.unwrap();
    let before = svc.engine().stats().snapshot().frames;
    let mut req = request(&shared, 101);
    req.deadline = Some(Instant::now() - Duration::from_millis(1));
    let e = svc.detect(req).await.unwrap_err();
    assert_eq!(e, ServiceError::DeadlineExceeded);
    assert_eq!(e.http_status(), 504);
    assert_eq!(svc.engine().stats().snapshot().frames, before);
    svc.render_metrics();
    let m = svc.metrics();
    assert_eq!(m.inferences(), before);
    assert_eq!(m.dropped("deadline"), 1);
}

/// Every non-comment line must be `name{labels} value`; labels `k="v"` pairs.
fn check_prometheus_text(text: &str) -> usize {
    let mut samples = 0;
    for line in text.lines() {
        if line.is_empty() {
            continue;
        }
        if let Some(rest) = line.strip_prefix('#') {
            let words: Vec<&str> = rest.split_whitespace().collect();
            assert!(
                matches!(words.first(), Some(&"HELP") | Some(&"TYPE")),
                "{line}"
            );
            if words[0] == "TYPE" {
                assert!(
                    ["counter", "gauge", "histogram"].contains(&words[2]),
                    "{line}"
                );
            }
            continue;
        }
        let (series, value) = line.rsplit_once(' ').unwrap_or_else(|| panic!("{line}"));
        assert!(
            value.parse::<f64>().is_ok() || ["+Inf", "-Inf", "NaN"].contains(&value),
            "{line}"
        );
        let (name, labels) = match series.split_once('{') {
            Some((n, l)) => (
                n,
                Some(l.strip_suffix('}').unwrap_or_else(|| panic!("{line}"))),
            ),
            None => (series, None),
        };
        assert!(
            !name.is_empty()
                && name.starts_with(|c: char| c.is_ascii_alphabetic() || c == '_')
                && name
                    .chars()
                    .all(|c| c.is_ascii_alphanumeric() || c == '_' || c == ':'),
            "{line}"
        );
        assert!(name.starts_with("graspd_"), "{line}");
        for pair in labels.into_iter().flat_map(|l| l.split(',')) {
            let (k, v) = pair.split_once('=').unwrap_or_else(|| panic!("{line}"));
            assert!(
                k.chars().all(|c| c.is_ascii_alphanumeric() || c == '_'),
                "{line}"
            );
            assert!(
                v.len() >= 2 && v.starts_with('"') && v.ends_with('"'),
                "{line}"
            );
        }
        samples += 1;
    }
    samples
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn metrics_render_as_prometheus_text() {
    let Some(shared) = graspd::shared::shared_dir_or_skip("metrics_text") else {
        return;
    };
    let svc = start(&shared, "metrics", 2).await;
    let t = std::time::Instant::now();
    svc.detect(request(&shared, 104)).await.unwrap();
    let m = svc.metrics();
    m.record_request("grpc", "Detect", "OK", t.elapsed().as_secs_f64());
    m.record_request("http", "detect", "400", 0.001);
    m.record_drop("stale_stream");
    let text = svc.render_metrics();
    let samples = check_prometheus_text(&text);
    println!("{samples} samples");
    for needle in [
        "graspd_requests_total{protocol=\"grpc\",method=\"Detect\",code=\"OK\"} 1\n",
        "graspd_batch_size_bucket{le=\"1\"} 1\n",
        "graspd_batch_size_count 1\n",
        "graspd_stage_duration_seconds_count{stage=\"decode\"} 1\n",
        "graspd_request_duration_seconds_bucket{protocol=\"http\",method=\"detect\",code=\"400\",le=\"+Inf\"} 1\n",
        "graspd_request_duration_seconds_count{protocol=\"grpc\",method=\"Detect\",code=\"OK\"} 1\n",
        "graspd_dropped_total{reason=\"stale_stream\"} 1\n",
        "# TYPE graspd_queue_depth gauge\n",
        "graspd_in_flight 0\n",
    ] {
        assert!(text.contains(needle), "missing {needle:?} in\n{text}");
    }
    // Cumulative buckets never decrease and end at the count.
    let buckets: Vec<u64> = text
        .lines()
        .filter(|l| l.starts_with("graspd_stage_duration_seconds_bucket{stage=\"inference\""))
        .map(|l| l.rsplit_once(' ').unwrap().1.parse().unwrap())
        .collect();
    assert!(buckets.windows(2).all(|w| w[0] <= w[1]));
    assert_eq!(buckets.last(), Some(&1));
    svc.shutdown(Duration::from_secs(5)).await;
    assert!(svc.render_metrics().contains("graspd_model_ready 0\n"));
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn cameras_put_through_the_service_are_used_and_deleted() {
    let Some(shared) = graspd::shared::shared_dir_or_skip("cameras_through_service") else {
        return;
    };
    let svc = start(&shared, "crud", 2).await;
    let mut p = (*svc.cameras().get("cornell").unwrap()).clone();
    p.id = "cell-7".into();
    p.depth_window_px = 3;
    assert!(svc.put_camera("cell-7".into(), p.clone()).await.unwrap());
    let mut req = request(&shared, 100);
    req.camera_id = Some("cell-7".into());
    let o = svc.detect(req).await.unwrap();
    let depth = read_depth_file(&depth_path(&shared, 100), 1.0).unwrap();
    for d in &o.detections {
        assert_eq!(d.pose, Some(grasp_pose(&d.image, &depth, &p).unwrap()));
    }
    let dir = svc.cameras().dir().to_path_buf();
    let reloaded = CameraRegistry::load(&dir).unwrap();
    assert_eq!(*reloaded.get("cell-7").unwrap(), p);

    let mut bad = p.clone();
    bad.intrinsics.fy = 0.0;
    let e = svc.put_camera("cell-7".into(), bad).await.unwrap_err();
    assert_eq!(e.http_status(), 400, "{e}");
    assert_eq!(*svc.cameras().get("cell-7").unwrap(), p);

    svc.delete_camera("cell-7".into()).await.unwrap();
    let mut req = request(&shared, 100);
    req.camera_id = Some("cell-7".into());
    assert!(matches!(
        svc.detect(req).await,
        Err(ServiceError::NotFound(_))
    ));
    assert!(CameraRegistry::load(&dir).unwrap().get("cell-7").is_err());
    let e = svc.delete_camera("cell-7".into()).await.unwrap_err();
    assert_eq!(e.http_status(), 404);
}
