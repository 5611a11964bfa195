//! `graspd eval` as a user runs it, on tiny datasets written here with randomly
//! initialised weights (no shared data needed): output schema, stdout purity,
//! failure overlays and clean errors.

use crate::tiny_dataset as tiny;

use std::path::{Path, PathBuf};
use std::process::{Command, Output};

use candle_core::Device;
use graspd::model::{weights, Arch, ModelSpec};
use serde_json::Value;

fn graspd(args: &[&str]) -> Output {
    Command::new(env!("CARGO_BIN_EXE_graspd"))
        .args(args)
        .output()
        .expect("run graspd")
}

fn random_weights(dir: &Path, arch: Arch) -> PathBuf {
    let spec = ModelSpec::preset(arch);
    let (varmap, _) = weights::build_random(&spec, &Device::Cpu).unwrap();
    let p = dir.join(format!("{arch}-random.safetensors"));
    weights::save_varmap(&varmap, &p).unwrap();
    p
}

fn s(p: &Path) -> &str {
    p.to_str().unwrap()
}

fn json(out: &Output) -> Value {
    assert!(
        out.status.success(),
        "graspd eval failed: {}",
        String::from_utf8_lossy(&out.stderr)
    );
    serde_json::from_slice(&out.stdout).expect("stdout is one JSON document")
}

/// Two Cornell frames, 320x304 (not 640x480), stems that are not 4 digits.
fn tiny_cornell(name: &str) -> PathBuf {
    let root = tiny::temp_dir(name);
    let rect = "150 130\n170 130\n170 175\n150 175\n";
    tiny::cornell_sample(&root.join("a"), "1", 320, 304, rect);
    tiny::cornell_sample(
        &root.join("a"),
        "0002x",
        320,
        304,
        &format!("{rect}NaN 1\n1 1\n1 1\n1 1\n"),
    );
    root
}

#[test]
fn eval_json_schema_and_failure_overlays() {
    let root = tiny_cornell("eval-json");
    let w = random_weights(&root, Arch::Ggcnn);
    let fails = root.join("fails");
    let ds = format!("cornell:{}", root.display());
    let out = graspd(&[
        "eval",
        "--model",
        "ggcnn",
        "--weights",
        s(&w),
        "--dataset",
        &ds,
        "--format",
        "json",
        "--save-failures",
        s(&fails),
    ]);
    let v = json(&out);
    assert_eq!(v["protocol"], "reference");
    assert_eq!(v["split"], "all");
    assert_eq!(v["top_k"], 1);
    let sum = &v["summary"];
    assert_eq!(sum["total"], 2);
    let (ok, total) = (
        sum["success"].as_u64().unwrap(),
        sum["total"].as_u64().unwrap(),
    );
    assert_eq!(sum["accuracy"].as_f64().unwrap(), ok as f64 / total as f64);
    let images = v["images"].as_array().unwrap();
    let ids: Vec<&str> = images.iter().map(|i| i["id"].as_str().unwrap()).collect();
    assert_eq!(ids, ["pcd0002x", "pcd1"]);
    let mut failed = 0;
    for i in images {
        assert!(i["best_iou"].as_f64().unwrap() >= 0.0);
        assert!(i["success"].is_boolean());
        assert_eq!(i["gt_count"], 1);
        let top = &i["top_grasp"];
        assert!(top.is_null() || top["quality"].as_f64().unwrap() > 0.2);
        if !top.is_null() {
            for k in ["center_x", "center_y", "angle_rad", "opening_px", "jaw_px"] {
                assert!(top[k].is_number(), "{k}");
            }
            assert!(i["angle_error_deg"].as_f64().unwrap() <= 90.0);
        }
        if !i["success"].as_bool().unwrap() {
            failed += 1;
            let png = fails.join(format!("{}.png", i["id"].as_str().unwrap()));
            let img = image::open(&png).expect("overlay written").into_rgb8();
            assert_eq!(img.dimensions(), (300, 300), "the network's view");
            assert!(
                img.pixels().any(|p| p.0 == [0, 220, 0]),
                "GT drawn in green"
            );
        }
    }
    assert_eq!(std::fs::read_dir(&fails).unwrap().count(), failed);
    assert!(
        !String::from_utf8_lossy(&out.stderr).contains('\r'),
        "no progress bar when stderr is not a terminal"
    );
}

#[test]
fn eval_text_deploy_top_k_on_jacquard() {
    let root = tiny::temp_dir("eval-text");
    tiny::jacquard_sample(&root, "objA", 0, 400, "200;200;0;40;20\n");
    tiny::jacquard_sample(
        &root,
        "objB",
        0,
        400,
        "200;200;90;40;20\n210;190;45;30;10\n",
    );
    let w = random_weights(&root, Arch::Ggcnn2);
    let ds = format!("jacquard:{}", root.display());
    let out = graspd(&[
        "eval",
        "--model",
        "ggcnn2",
        "--weights",
        s(&w),
        "--dataset",
        &ds,
        "--protocol",
        "deploy",
        "--top-k",
        "3",
        "--split",
        "object:1/2",
    ]);
    assert!(
        out.status.success(),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
    let text = String::from_utf8(out.stdout).unwrap();
    assert!(
        text.contains("protocol deploy") && text.contains("top-3"),
        "{text}"
    );
    assert!(
        text.contains("0_objB") && !text.contains("0_objA"),
        "only the held-out object: {text}"
    );
    assert!(
        text.lines().last().unwrap().contains("/ 1 images"),
        "{text}"
    );
}

fn assert_clean_failure(out: &Output, needle: &str) {
    assert_eq!(
        out.status.code(),
        Some(2),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
    let err = String::from_utf8_lossy(&out.stderr);
    assert!(err.contains(needle), "stderr lacks '{needle}': {err}");
    assert!(out.stdout.is_empty());
    assert!(!err.contains("panicked"), "{err}");
}

#[test]
fn eval_bad_inputs_fail_cleanly() {
    let root = tiny_cornell("eval-bad");
    let w = random_weights(&root, Arch::Ggcnn);
    let ds = format!("cornell:{}", root.display());
    let run = |extra: &[&str]| {
        let mut a = vec!["eval", "--model", "ggcnn", "--weights", s(&w)];
        a.extend_from_slice(extra);
        graspd(&a)
    };
    assert_clean_failure(&run(&["--dataset", "coco:/x"]), "unknown format");
    assert_clean_failure(&run(&["--dataset", "cornell:/no/such/dir"]), "/no/such/dir");
    assert_clean_failure(&run(&["--dataset", &ds, "--split", "image:5/5"]), "split");
    assert_clean_failure(
        &run(&["--dataset", &ds, "--split", "image:0/5"]),
        "cannot make 5 folds",
    );
    assert_clean_failure(&run(&["--dataset", &ds, "--protocol", "x"]), "protocol");
    assert_clean_failure(&run(&["--dataset", &ds, "--top-k", "0"]), "--top-k");
    std::fs::write(root.join("a/pcd1cpos.txt"), "1 2\n3 4\nfive 6\n7 8\n").unwrap();
    assert_clean_failure(&run(&["--dataset", &ds]), "pcd1cpos.txt line 3");
}
