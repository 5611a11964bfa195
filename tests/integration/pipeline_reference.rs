//! End-to-end parity: from the original image files, the whole pipeline
//! (decode -> crop/resize -> normalise -> network -> post-processing -> peaks)
//! reproduces the PyTorch reference maps (`post.*`, 1e-3) and grasps.
//!
//! The references were produced by the original Python code (see
//! ../shared/README.md): skumra/robotic-grasping for GR-ConvNet3 and
//! dougsm/ggcnn modules for GG-CNN/GG-CNN2, with scipy/skimage post-processing.

use std::path::{Path, PathBuf};

use candle_core::Device;
use graspd::image_io::{read_depth_file, read_rgb_file, Frame};
use graspd::map::Map2;
use graspd::model::{Arch, ModelCard, ModelSpec};
use graspd::pipeline::Detector;
use graspd::preprocess::InputGeometry;
use serde_json::Value;

struct Case {
    fixture: &'static str,
    arch: Arch,
    weights: &'static str,
    rgb: Option<&'static str>,
    depth: &'static str,
    geometry: InputGeometry,
}

fn run_case(shared: &Path, c: &Case) {
    let spec = ModelSpec::preset(c.arch);
    let wpath = shared.join("weights").join(c.weights);
    let card = ModelCard::for_weights(c.arch, &wpath).unwrap();
    let det = Detector::load(spec, card, &wpath, Device::Cpu).unwrap();
    let rgb = c.rgb.map(|p| read_rgb_file(&shared.join(p)).unwrap());
    let depth = read_depth_file(&shared.join(c.depth), 1.0).unwrap();
    let frame = Frame::new(rgb, Some(depth)).unwrap();
    // The reference's angle smoothing: these fixtures are its filtered maps.
    let post_cfg = graspd::postprocess::PostConfig {
        angle_smoothing: graspd::postprocess::AngleSmoothing::Angle,
        ..det.default_post_config()
    };
    let res = det.detect(&frame, &c.geometry, &post_cfg, None).unwrap();

    let fix: PathBuf = shared
        .join("reference")
        .join(format!("{}.safetensors", c.fixture));
    let t = candle_core::safetensors::load(&fix, &Device::Cpu).unwrap();
    let m = |k: &str| Map2::from_tensor(&t[k]).unwrap();
    let eq = res.maps.q.max_abs_diff(&m("post.q"));
    let ea = res.maps.angle.max_abs_diff(&m("post.angle"));
    let ew = res.maps.width.max_abs_diff(&m("post.width"));
    eprintln!(
        "{}: max |err| q {eq:.3e} angle {ea:.3e} width {ew:.3e}",
        c.fixture
    );
    assert!(
        eq < 1e-3 && ea < 1e-3 && ew < 1e-3,
        "{}: post maps differ: q {eq} angle {ea} width {ew}",
        c.fixture
    );

    let json: Value = serde_json::from_str(
        &std::fs::read_to_string(
            shared
                .join("reference")
                .join(format!("{}.grasps.json", c.fixture)),
        )
        .unwrap(),
    )
    .unwrap();
    let want = reference_grasps(&json);
    let got: Vec<_> = res.detections.iter().map(|d| d.image).collect();
    assert_eq!(
        got.len(),
        want.len(),
        "{}: grasp count {got:?} vs {want:?}",
        c.fixture
    );
    for (g, w) in got.iter().zip(&want) {
        assert!(
            (g.center_x as f64 - w[0]).abs() < 1e-3 && (g.center_y as f64 - w[1]).abs() < 1e-3,
            "{}: centre {g:?} vs {w:?}",
            c.fixture
        );
        assert!(
            (g.angle_rad as f64 - w[2]).abs() < 1e-3,
            "{}: angle {g:?} vs {w:?}",
            c.fixture
        );
        assert!(
            (g.quality as f64 - w[3]).abs() < 1e-3,
            "{}: quality {g:?} vs {w:?}",
            c.fixture
        );
    }
    eprintln!("{}: {} grasps match the reference", c.fixture, got.len());
}

/// [x, y, angle, quality] in original pixels, best first.
fn reference_grasps(v: &Value) -> Vec<[f64; 4]> {
    if let Some(gs) = v["grasps"].as_array() {
        // GR-ConvNet3 files: network-frame rows/cols plus original-pixel centres.
        return gs
            .iter()
            .map(|g| {
                [
                    g["center_col_orig_px"].as_f64().unwrap(),
                    g["center_row_orig_px"].as_f64().unwrap(),
                    g["angle_rad"].as_f64().unwrap(),
                    g["quality"].as_f64().unwrap(),
                ]
            })
            .collect();
    }
    v["grasps_original_px"]
        .as_array()
        .unwrap()
        .iter()
        .map(|g| {
            [
                g["center_px"][0].as_f64().unwrap(),
                g["center_px"][1].as_f64().unwrap(),
                g["angle_rad"].as_f64().unwrap(),
                g["quality"].as_f64().unwrap(),
            ]
        })
        .collect()
}

#[test]
fn grconvnet3_cornell_training_normalisation() {
    let Some(shared) =
        graspd::shared::shared_dir_or_skip("grconvnet3_cornell_training_normalisation")
    else {
        return;
    };
    run_case(
        &shared,
        &Case {
            fixture: "grconvnet3/cornell_pcd0100_altdepthnorm",
            arch: Arch::GrConvNet3,
            weights: "grconvnet3-cornell-rgbd-ch16.safetensors",
            rgb: Some("data/cornell/01/pcd0100r.png"),
            depth: "data/cornell/01/pcd0100d.tiff",
            geometry: InputGeometry::CenterCrop,
        },
    );
}

#[test]
fn ggcnn_cornell() {
    let Some(shared) = graspd::shared::shared_dir_or_skip("ggcnn_cornell") else {
        return;
    };
    run_case(
        &shared,
        &Case {
            fixture: "ggcnn/cornell_pcd0100",
            arch: Arch::Ggcnn,
            weights: "ggcnn-cornell-d.safetensors",
            rgb: None,
            depth: "data/cornell/01/pcd0100d.tiff",
            geometry: InputGeometry::CenterCrop,
        },
    );
}

#[test]
fn ggcnn2_cornell() {
    let Some(shared) = graspd::shared::shared_dir_or_skip("ggcnn2_cornell") else {
        return;
    };
    run_case(
        &shared,
        &Case {
            fixture: "ggcnn2/cornell_pcd0100",
            arch: Arch::Ggcnn2,
            weights: "ggcnn2-cornell-d.safetensors",
            rgb: None,
            depth: "data/cornell/01/pcd0100d.tiff",
            geometry: InputGeometry::CenterCrop,
        },
    );
}

#[test]
fn ggcnn2_jacquard_resize() {
    let Some(shared) = graspd::shared::shared_dir_or_skip("ggcnn2_jacquard_resize") else {
        return;
    };
    let dir = shared.join("data/jacquard/1a9fa4c269cfcc1b738e43095496b061");
    assert!(dir.is_dir(), "{dir:?}");
    run_case(
        &shared,
        &Case {
            fixture: "ggcnn2/jacquard_1a9fa4c2_0",
            arch: Arch::Ggcnn2,
            weights: "ggcnn2-jacquard-d.safetensors",
            rgb: None,
            depth: "data/jacquard/1a9fa4c269cfcc1b738e43095496b061/0_1a9fa4c269cfcc1b738e43095496b061_perfect_depth.tiff",
            geometry: InputGeometry::Resize,
        },
    );
}
