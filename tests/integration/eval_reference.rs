//! `graspd eval` decides every image as the reference evaluation does.
//!
//! tests/fixtures/eval_reference.json holds, per model and protocol, the decision
//! and best IoU of every image as computed by tools/eval_reference.py, an
//! independent Python re-implementation of the reference dataset code and
//! `evaluation.calculate_iou_match` (numpy + skimage; the network run by
//! `graspd forward` on the inputs Python built). Regenerate with the commands in
//! tools/eval_reference_fixture.py.
//!
//! To keep CI short this evaluates every 10th image under the reference protocol
//! (pcd0120, the one image whose IoU moves by a float32 ulp of input, included) and
//! every 25th under deploy; GRASPD_EVAL_PARITY_STRIDE=1 checks them all (all 8 runs
//! agree on every decision; see docs/evaluation.md).

use std::path::Path;

use candle_core::Device;
use graspd::data::{Dataset, DatasetFormat, DatasetSpec};
use graspd::eval::{evaluate, EvalConfig, Protocol};
use graspd::model::{Arch, ModelCard};
use graspd::pipeline::Detector;
use serde_json::Value;

fn fixture() -> Value {
    let p = Path::new(env!("CARGO_MANIFEST_DIR")).join("tests/fixtures/eval_reference.json");
    serde_json::from_str(&std::fs::read_to_string(p).unwrap()).unwrap()
}

fn stride(protocol: Protocol) -> usize {
    std::env::var("GRASPD_EVAL_PARITY_STRIDE")
        .ok()
        .and_then(|s| s.parse().ok())
        .unwrap_or(match protocol {
            Protocol::Reference => 10,
            Protocol::Deploy | Protocol::Full => 25,
        })
        .max(1)
}

fn check_run(shared: &Path, run: &Value) -> Vec<String> {
    let model = run["model"].as_str().unwrap();
    let weights = shared.join(format!(
        "weights/{}.safetensors",
        run["weights"].as_str().unwrap()
    ));
    let dataset = run["dataset"].as_str().unwrap();
    let protocol: Protocol = run["protocol"].as_str().unwrap().parse().unwrap();
    let arch: Arch = model.parse().unwrap();
    let card = ModelCard::for_weights(arch, &weights).unwrap();
    let det = Detector::load(card.spec(), card, &weights, Device::Cpu).unwrap();
    let format = match dataset {
        "cornell" => DatasetFormat::Cornell,
        _ => DatasetFormat::Jacquard,
    };
    let ds = Dataset::open(&DatasetSpec {
        format,
        root: shared.join("data").join(dataset),
    })
    .unwrap();
    let expected = run["images"].as_object().unwrap();
    assert_eq!(ds.len(), expected.len(), "same samples as the fixture");
    let idx: Vec<usize> = (0..ds.len()).step_by(stride(protocol)).collect();
    let cfg = EvalConfig {
        protocol,
        top_k: run["top_k"].as_u64().unwrap() as usize,
        batch: 4,
        view: None,
        // The reference's post-processing, which the fixture was computed with.
        angle_smoothing: Some(graspd::postprocess::AngleSmoothing::Angle),
    };
    let (summary, images) = evaluate(&det, &ds, &idx, &cfg, |_, _, _| Ok(())).unwrap();
    let tag = format!("{} {protocol}", run["weights"].as_str().unwrap());
    let mut problems = Vec::new();
    for im in &images {
        let want = &expected[&im.id];
        let (ok, iou) = (want[0].as_bool().unwrap(), want[1].as_f64().unwrap());
        // IoUs agree exactly except where the input differs by a float32 ulp: the
        // reference takes the GG-CNN Cornell depth mean over a strided crop view
        // (docs/preprocessing.md), which moved one boundary pixel of ggcnn2's pcd0120
        // (IoU 0.32222 vs 0.32185, both successes).
        if im.success != ok || (im.best_iou - iou).abs() > 1e-3 {
            problems.push(format!(
                "{tag} {}: graspd success={} iou={:.6}, reference success={ok} iou={iou:.6}",
                im.id, im.success, im.best_iou
            ));
        }
    }
    if idx.len() == ds.len() {
        assert_eq!(
            summary.success as u64,
            run["success"].as_u64().unwrap(),
            "{tag}"
        );
    }
    eprintln!(
        "{tag}: {} / {} images checked, {} differ; graspd {}/{} on them",
        images.len(),
        ds.len(),
        problems.len(),
        summary.success,
        summary.total
    );
    problems
}

#[test]
fn per_image_decisions_match_the_reference_evaluation() {
    let Some(shared) = graspd::shared::shared_dir_or_skip("eval_reference") else {
        return;
    };
    let fx = fixture();
    let runs = fx["runs"].as_array().unwrap();
    assert!(runs.len() >= 4, "every reference model is in the fixture");
    let problems: Vec<String> = runs.iter().flat_map(|r| check_run(&shared, r)).collect();
    assert!(problems.is_empty(), "{}", problems.join("\n"));
}
