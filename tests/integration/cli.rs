//! The `graspd` binary as a user runs it: real files in, JSON out, one clear
//! error line and a non-zero exit code for bad input.

use std::path::{Path, PathBuf};
use std::process::{Command, Output};

use serde_json::Value;

fn graspd(args: &[&str]) -> Output {
    Command::new(env!("CARGO_BIN_EXE_graspd"))
        .args(args)
        .output()
        .expect("run graspd")
}

/// `graspd detect --model MODEL --weights WEIGHTS EXTRA...`
fn detect(model: &str, weights: &str, extra: &[&str]) -> Output {
    let mut args = vec!["detect", "--model", model, "--weights", weights];
    args.extend_from_slice(extra);
    graspd(&args)
}

fn stdout_json(out: &Output) -> Value {
    assert!(
        out.status.success(),
        "graspd failed: {}",
        String::from_utf8_lossy(&out.stderr)
    );
    serde_json::from_slice(&out.stdout).expect("stdout is JSON")
}

fn s(p: &Path) -> String {
    p.to_str().unwrap().to_string()
}

fn cornell(shared: &Path) -> (String, String, String) {
    let d = shared.join("data/cornell/01");
    (
        s(&shared.join("weights/grconvnet3-cornell-rgbd-ch16.safetensors")),
        s(&d.join("pcd0100r.png")),
        s(&d.join("pcd0100d.tiff")),
    )
}

fn repo(p: &str) -> String {
    s(&PathBuf::from(env!("CARGO_MANIFEST_DIR")).join(p))
}

#[test]
fn detect_cornell_frame_json_with_camera_pose() {
    let Some(shared) =
        graspd::shared::shared_dir_or_skip("detect_cornell_frame_json_with_camera_pose")
    else {
        return;
    };
    let (w, rgb, depth) = cornell(&shared);
    let cam = repo("config/cameras/cornell.toml");
    let out = detect(
        "grconvnet3",
        &w,
        &[
            "--rgb",
            &rgb,
            "--depth",
            &depth,
            "--camera",
            &cam,
            "--format",
            "json",
            // The reference's post-processing: its grasp is the one compared.
            "--angle-smoothing",
            "angle",
        ],
    );
    let v = stdout_json(&out);
    assert_eq!(v["image"]["width"], 640);
    assert_eq!(v["image"]["height"], 480);
    assert_eq!(v["image"]["crop"]["x"], 208.0);
    assert_eq!(v["image"]["crop"]["y"], 128.0);
    assert_eq!(v["model"]["input_size"], 224);
    let grasps = v["grasps"].as_array().unwrap();
    assert!(!grasps.is_empty());
    // Reference (cornell_pcd0100_altdepthnorm.grasps.json): row 278, col 294 in the
    // original image, angle -0.0790 rad, opening 53.60 px, quality 0.6276.
    let g = &grasps[0];
    assert_eq!(g["center_px"][0].as_f64().unwrap(), 294.0);
    assert_eq!(g["center_px"][1].as_f64().unwrap(), 278.0);
    assert!((g["angle_rad"].as_f64().unwrap() + 0.07903).abs() < 1e-3);
    assert!((g["opening_px"].as_f64().unwrap() - 53.600).abs() < 1e-2);
    assert!((g["quality"].as_f64().unwrap() - 0.62756).abs() < 1e-3);
    assert_eq!(g["corners_px"].as_array().unwrap().len(), 4);
    let pose = &g["pose"];
    assert!(pose.is_object(), "camera given, pose expected: {g}");
    assert_eq!(pose["position_m"].as_array().unwrap().len(), 3);
    let q: Vec<f64> = pose["orientation_xyzw"]
        .as_array()
        .unwrap()
        .iter()
        .map(|x| x.as_f64().unwrap())
        .collect();
    let norm = q.iter().map(|x| x * x).sum::<f64>().sqrt();
    assert!((norm - 1.0).abs() < 1e-6);
    let depth_m = pose["depth_m"].as_f64().unwrap();
    assert!(
        depth_m > 0.3 && depth_m < 2.0,
        "Cornell depth in metres: {depth_m}"
    );
}

#[test]
fn detect_without_camera_has_no_pose_and_text_format_works() {
    let Some(shared) = graspd::shared::shared_dir_or_skip("detect_without_camera_has_no_pose")
    else {
        return;
    };
    let (w, rgb, depth) = cornell(&shared);
    let v = stdout_json(&detect(
        "grconvnet3",
        &w,
        &["--rgb", &rgb, "--depth", &depth],
    ));
    assert!(v["grasps"][0].get("pose").is_none());
    let out = detect(
        "grconvnet3",
        &w,
        &["--rgb", &rgb, "--depth", &depth, "--format", "text"],
    );
    assert!(out.status.success());
    let text = String::from_utf8_lossy(&out.stdout);
    assert!(text.contains("q=0.628"), "{text}");
}

fn assert_clean_failure(out: &Output, needle: &str) {
    assert!(!out.status.success(), "expected failure");
    let err = String::from_utf8_lossy(&out.stderr);
    assert!(
        err.starts_with("error: "),
        "one clear message expected, got: {err}"
    );
    assert!(!err.contains("panicked"), "{err}");
    assert!(
        err.to_lowercase().contains(&needle.to_lowercase()),
        "'{needle}' not in: {err}"
    );
}

#[test]
fn bad_inputs_exit_non_zero_with_one_message() {
    let Some(shared) = graspd::shared::shared_dir_or_skip("bad_inputs_exit_non_zero") else {
        return;
    };
    let (w, rgb, depth) = cornell(&shared);
    let tmp = std::env::temp_dir().join(format!("graspd-cli-{}", std::process::id()));
    std::fs::create_dir_all(&tmp).unwrap();

    // Missing file.
    assert_clean_failure(
        &detect(
            "grconvnet3",
            &w,
            &["--rgb", "/nonexistent.png", "--depth", &depth],
        ),
        "nonexistent",
    );
    // Corrupt image.
    let corrupt = tmp.join("corrupt.png");
    std::fs::write(&corrupt, b"\x89PNG\r\n\x1a\nthis is not a png").unwrap();
    assert_clean_failure(
        &detect(
            "grconvnet3",
            &w,
            &["--rgb", &s(&corrupt), "--depth", &depth],
        ),
        "decode",
    );
    // RGB and depth of different sizes.
    let jq = shared.join(
        "data/jacquard/1a9fa4c269cfcc1b738e43095496b061/0_1a9fa4c269cfcc1b738e43095496b061_RGB.png",
    );
    assert_clean_failure(
        &detect("grconvnet3", &w, &["--rgb", &s(&jq), "--depth", &depth]),
        "must match",
    );
    // Unknown model.
    assert_clean_failure(
        &detect("resnet9000", &w, &["--rgb", &rgb, "--depth", &depth]),
        "unknown model",
    );
    // Weights of another architecture: the first mismatching tensor is named.
    let gg = s(&shared.join("weights/ggcnn-cornell-d.safetensors"));
    assert_clean_failure(&detect("ggcnn2", &gg, &["--depth", &depth]), "tensor '");
    // Wrong channel width for the file.
    assert_clean_failure(
        &graspd(&[
            "detect",
            "--model",
            "grconvnet3",
            "--channel-size",
            "32",
            "--weights",
            &w,
            "--rgb",
            &rgb,
            "--depth",
            &depth,
        ]),
        "shape",
    );
    std::fs::remove_dir_all(&tmp).ok();
}

#[test]
fn model_info_reports_mcfg_params_and_flops() {
    let out = graspd(&[
        "model-info",
        "--model",
        "mcfg-net",
        "--variant",
        "i",
        "--format",
        "json",
    ]);
    let v = stdout_json(&out);
    let params = v["params"].as_u64().unwrap();
    // Within 5% of the paper's 2.93 M for variant I.
    assert!(
        (params as f64 - 2.93e6).abs() / 2.93e6 < 0.05,
        "params {params}"
    );
    assert!(v["flops"].as_u64().unwrap() > 1_000_000_000);
    assert_eq!(v["output_shape"], serde_json::json!([1, 1, 224, 224]));
    let layer_params: u64 = v["layers"]
        .as_array()
        .unwrap()
        .iter()
        .map(|l| l["params"].as_u64().unwrap())
        .sum();
    assert!(
        layer_params >= params,
        "layer table misses parameters: {layer_params} < {params}"
    );
}

#[test]
fn model_info_grconvnet_matches_published_count() {
    let v = stdout_json(&graspd(&[
        "model-info",
        "--model",
        "grconvnet3",
        "--format",
        "json",
    ]));
    assert_eq!(v["params"].as_u64().unwrap(), 479_156);
}

#[test]
fn forward_writes_reference_outputs() {
    let Some(shared) = graspd::shared::shared_dir_or_skip("forward_writes_reference_outputs")
    else {
        return;
    };
    let fix = shared.join("reference/ggcnn2/cornell_pcd0100.safetensors");
    let out_path =
        std::env::temp_dir().join(format!("graspd-forward-{}.safetensors", std::process::id()));
    let out = graspd(&[
        "forward",
        "--model",
        "ggcnn2",
        "--weights",
        &s(&shared.join("weights/ggcnn2-cornell-d.safetensors")),
        "--input",
        &s(&fix),
        "--output",
        &s(&out_path),
    ]);
    assert!(
        out.status.success(),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
    let dev = candle_core::Device::Cpu;
    let got = candle_core::safetensors::load(&out_path, &dev).unwrap();
    let want = candle_core::safetensors::load(&fix, &dev).unwrap();
    for k in ["pos", "cos", "sin", "width"] {
        let d = graspd::model::max_abs_diff(&got[k], &want[&format!("out.{k}")]).unwrap();
        assert!(d < 1e-4, "{k}: {d}");
    }
    std::fs::remove_file(&out_path).ok();
}

/// A synthetic RealSense-style frame (16-bit depth PNG in millimetres, RGB PNG)
/// through the CLI with the shipped D435 profile: every grasp comes back with a
/// robot-frame pose or a stated reason why it was filtered.
#[test]
fn detect_synthetic_realsense_frame_with_png16_depth() {
    let Some(shared) = graspd::shared::shared_dir_or_skip("detect_synthetic_realsense_frame")
    else {
        return;
    };
    let tmp = std::env::temp_dir().join(format!("graspd-rs-{}", std::process::id()));
    std::fs::create_dir_all(&tmp).unwrap();
    let (w, h) = (640u32, 480u32);
    // Table at 600 mm, a 120 x 60 px box 40 mm high in the middle, a few holes.
    let depth = image::ImageBuffer::<image::Luma<u16>, Vec<u16>>::from_fn(w, h, |x, y| {
        let in_box = (260..380).contains(&x) && (210..270).contains(&y);
        let hole = (x + 3 * y) % 97 == 0;
        image::Luma([if hole {
            0
        } else if in_box {
            560
        } else {
            600
        }])
    });
    let rgb = image::RgbImage::from_fn(w, h, |x, y| {
        let in_box = (260..380).contains(&x) && (210..270).contains(&y);
        if in_box {
            image::Rgb([200, 40, 30])
        } else {
            image::Rgb([90, 90, 95])
        }
    });
    let dpath = tmp.join("depth.png");
    let rpath = tmp.join("rgb.png");
    depth.save(&dpath).unwrap();
    rgb.save(&rpath).unwrap();
    let weights = s(&shared.join("weights/grconvnet3-cornell-rgbd-ch16.safetensors"));
    let cam = repo("config/cameras/realsense-d435.toml");
    let v = stdout_json(&detect(
        "grconvnet3",
        &weights,
        &[
            "--rgb",
            &s(&rpath),
            "--depth",
            &s(&dpath),
            "--camera",
            &cam,
            "--top-k",
            "10",
            "--min-quality",
            "0.0",
        ],
    ));
    assert!(
        v["image"]["depth_holes"].as_u64().unwrap() > 0,
        "holes in the crop are reported"
    );
    for g in v["grasps"].as_array().unwrap() {
        let has_pose = g.get("pose").is_some();
        let has_reason = g.get("filtered_reason").is_some();
        assert!(has_pose || has_reason, "grasp without pose or reason: {g}");
        if has_pose {
            let d = g["pose"]["depth_m"].as_f64().unwrap();
            assert!(
                (0.55..=0.61).contains(&d),
                "depth {d} should be the box top or the table"
            );
        }
    }
    std::fs::remove_dir_all(&tmp).ok();
}

#[test]
fn detect_without_weights_uses_the_embedded_default_model() {
    // A frame of the project's own synthetic scenes, so this runs without ../shared.
    let dir = std::env::temp_dir().join(format!("graspd-cli-embedded-{}", std::process::id()));
    let _ = std::fs::remove_dir_all(&dir);
    let made = graspd(&[
        "synth",
        "--out",
        &s(&dir),
        "--count",
        "1",
        "--seed",
        "3",
        "--size",
        "320x240",
    ]);
    assert!(
        made.status.success(),
        "{}",
        String::from_utf8_lossy(&made.stderr)
    );
    let rgb = s(&dir.join("01/pcds3_00000r.png"));
    let depth = s(&dir.join("01/pcds3_00000d.tiff"));

    let j = stdout_json(&graspd(&[
        "detect", "--rgb", &rgb, "--depth", &depth, "--format", "json",
    ]));
    let id = j["model"]["id"].as_str().unwrap();
    assert!(id.starts_with("mcfg-net"), "{id}");
    assert!(j["grasps"].is_array(), "{j}");

    // Only MCFG-Net (full, RGB-D) is embedded: another network needs its file.
    let other = graspd(&["detect", "--model", "ggcnn2", "--depth", &depth]);
    assert_eq!(other.status.code(), Some(2));
    let err = String::from_utf8_lossy(&other.stderr);
    assert!(err.contains("--weights is required for ggcnn2"), "{err}");
    std::fs::remove_dir_all(&dir).ok();
}

#[test]
fn token_prints_a_secret_once_and_appends_only_its_hash() {
    let dir = std::env::temp_dir().join(format!("graspd-cli-token-{}", std::process::id()));
    let _ = std::fs::remove_dir_all(&dir);
    std::fs::create_dir_all(&dir).unwrap();
    let file = dir.join("tokens");
    let f = s(&file);
    let out = graspd(&[
        "token",
        "--name",
        "cell-3",
        "--scope",
        "detect+admin",
        "--append",
        &f,
    ]);
    assert!(
        out.status.success(),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
    let token = String::from_utf8(out.stdout).unwrap().trim().to_string();
    let text = std::fs::read_to_string(&file).unwrap();
    assert!(!text.contains(&token), "the secret itself is never stored");
    let hash = graspd::security::auth::token_hash_hex(&token);
    assert_eq!(text, format!("cell-3 detect+admin {hash}\n"));
    #[cfg(unix)]
    {
        use std::os::unix::fs::PermissionsExt;
        let mode = std::fs::metadata(&file).unwrap().permissions().mode() & 0o777;
        assert_eq!(mode, 0o600);
    }
    // A second token of the same name, or an unknown scope, is refused and changes nothing.
    for args in [
        [
            "token", "--name", "cell-3", "--scope", "detect", "--append", &f,
        ],
        [
            "token", "--name", "cell-4", "--scope", "root", "--append", &f,
        ],
    ] {
        let out = graspd(&args);
        assert_eq!(out.status.code(), Some(2), "{args:?}");
        assert!(out.stdout.is_empty(), "no token printed for a refused call");
    }
    assert_eq!(std::fs::read_to_string(&file).unwrap().lines().count(), 1);
}
