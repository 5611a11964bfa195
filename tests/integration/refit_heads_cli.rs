//! `graspd refit-heads` as a user runs it, on tiny datasets written here with
//! randomly initialised MCFG-Net weights: only the heads asked for change
//! (the two angle heads by default, the width head with `--heads`),
//! the fit of the labels improves by the command's own account, the result
//! loads in `graspd eval`, and misuse fails in one line. Also that the
//! features it solves over are exactly what MCFG-Net's heads read.

use crate::tiny_dataset::{self as tiny, load_tensors as load, values};

use std::path::{Path, PathBuf};
use std::process::{Command, Output};

use candle_core::{Device, Tensor};
use graspd::model::card::card_path;
use graspd::model::weights::{build_random, save_varmap};
use graspd::model::{Arch, ModelCard, ModelSpec};

fn graspd(args: &[&str]) -> Output {
    Command::new(env!("CARGO_BIN_EXE_graspd"))
        .args(args)
        .output()
        .expect("run graspd")
}

fn s(p: &Path) -> &str {
    p.to_str().unwrap()
}

/// Three Cornell frames and two Jacquard frames, boxes at different places
/// and angles.
fn datasets(name: &str) -> (PathBuf, String, String) {
    let rects: Vec<String> = [120, 160, 200]
        .iter()
        .map(|x| format!("{x} 130\n{} 150\n{} 185\n{} 165\n", x + 30, x + 20, x - 10))
        .collect();
    tiny::cornell_and_jacquard(name, &rects, 2, "128;128;35;30;10\n")
}

/// `A -> B` after `label` in the command's summary line.
fn before_after(stdout: &str, label: &str) -> (f64, f64) {
    let rest = &stdout[stdout.find(label).unwrap_or_else(|| panic!("{stdout}")) + label.len()..];
    let mut it = rest.split_whitespace();
    let a = it.next().unwrap().parse().unwrap();
    assert_eq!(it.next(), Some("->"), "{stdout}");
    let b = it
        .next()
        .unwrap()
        .trim_end_matches([',', ';'])
        .parse()
        .unwrap();
    (a, b)
}

/// Random MCFG-Net weights and a refit of them on [`datasets`] with `extra`
/// flags: the summary line and the weights before and after.
fn refit(
    name: &str,
    extra: &[&str],
) -> (
    String,
    std::collections::HashMap<String, Tensor>,
    std::collections::HashMap<String, Tensor>,
    PathBuf,
    String,
) {
    let (root, c, j) = datasets(name);
    let spec = ModelSpec::preset(Arch::McfgNet);
    let (varmap, _) = build_random(&spec, &Device::Cpu).unwrap();
    let w = root.join("random.safetensors");
    save_varmap(&varmap, &w).unwrap();
    let out = root.join("refit.safetensors");
    let mut args = vec![
        "refit-heads",
        "--weights",
        s(&w),
        "--dataset",
        &c,
        "--dataset",
        &j,
        "--limit",
        "2",
        "--out",
        s(&out),
    ];
    args.extend(extra);
    let run = graspd(&args);
    let stdout = String::from_utf8_lossy(&run.stdout).into_owned();
    assert!(
        run.status.success(),
        "{}",
        String::from_utf8_lossy(&run.stderr)
    );
    // --limit 2: two Cornell frames and the two Jacquard ones.
    assert!(stdout.starts_with("4 frames: "), "{stdout}");
    (stdout, load(&w), load(&out), out, c)
}

/// Exactly the heads whose names start with one of `changed` differ.
fn assert_only_changed(
    before: &std::collections::HashMap<String, Tensor>,
    after: &std::collections::HashMap<String, Tensor>,
    changed: &[&str],
) {
    assert_eq!(before.len(), after.len());
    for (name, t) in before {
        let (a, b) = (values(t), values(&after[name]));
        if changed.iter().any(|h| name.starts_with(&format!("{h}."))) {
            assert_ne!(a, b, "{name} was not refitted");
            assert!(b.iter().all(|v| v.is_finite()), "{name}: {b:?}");
        } else {
            assert_eq!(a, b, "{name} must not change");
        }
    }
}

#[test]
fn only_the_angle_heads_change_and_they_fit_the_labels_better() {
    let (stdout, before, after, out, c) = refit("refit-heads", &[]);
    for head in ["mean squared error cos ", ", sin "] {
        let (before, after) = before_after(&stdout, head);
        assert!(after.is_finite() && after < before, "{head}: {stdout}");
    }
    assert!(!stdout.contains("width"), "{stdout}");
    assert_only_changed(&before, &after, &["cos_output", "sin_output"]);
    let card = ModelCard::load_toml(&card_path(&out)).unwrap();
    assert!(
        card.source
            .contains("cos_output and sin_output refitted by least squares (graspd refit-heads, background weight 0.05")
            && card.source.contains("of 4 frames"),
        "{}",
        card.source
    );
    let eval = graspd(&["eval", "--weights", s(&out), "--dataset", &c]);
    assert!(
        eval.status.success(),
        "{}",
        String::from_utf8_lossy(&eval.stderr)
    );
}

#[test]
fn the_width_head_is_refitted_when_asked_and_alone_if_asked_alone() {
    let (stdout, before, after, out, _) = refit("refit-heads-width", &["--heads", "width"]);
    let (b, a) = before_after(&stdout, "mean squared error width ");
    assert!(a.is_finite() && a < b, "{stdout}");
    assert!(
        !stdout.contains(" cos ") && !stdout.contains(" sin "),
        "{stdout}"
    );
    assert_only_changed(&before, &after, &["width_output"]);
    let card = ModelCard::load_toml(&card_path(&out)).unwrap();
    let training = card.training.as_ref().expect("a [training] table");
    assert!(
        training["refit_heads"]
            .as_str()
            .is_some_and(|t| t.starts_with("width_output refitted by least squares")),
        "{training:?}"
    );

    let (stdout, before, after, _, _) = refit("refit-heads-all", &["--heads", "cos,sin,width"]);
    for head in ["mean squared error cos ", ", sin ", ", width "] {
        let (b, a) = before_after(&stdout, head);
        assert!(a.is_finite() && a < b, "{head}: {stdout}");
    }
    assert_only_changed(
        &before,
        &after,
        &["cos_output", "sin_output", "width_output"],
    );
}

#[test]
fn the_features_are_what_mcfg_nets_heads_read() {
    let spec = ModelSpec::preset(Arch::McfgNet);
    let (varmap, net) = build_random(&spec, &Device::Cpu).unwrap();
    let n = spec.input_size;
    let x: Vec<f32> = (0..spec.in_channels() * n * n)
        .map(|i| (i as f32 * 0.0137).sin())
        .collect();
    let x = Tensor::from_vec(x, (1, spec.in_channels(), n, n), &Device::Cpu).unwrap();
    let f = net
        .head_features(&x)
        .unwrap()
        .expect("MCFG-Net has 1x1 heads");
    let maps = net.forward_t(&x, false).unwrap();
    let data = varmap.data().lock().unwrap();
    for (name, map) in [
        ("pos_output", &maps.pos),
        ("cos_output", &maps.cos),
        ("sin_output", &maps.sin),
        ("width_output", &maps.width),
    ] {
        let w = data[&format!("{name}.weight")].as_tensor().clone();
        let b = data[&format!("{name}.bias")].as_tensor().clone();
        let d = w.dims()[1];
        let by_hand = f
            .broadcast_mul(&w.reshape((1, d, 1, 1)).unwrap())
            .unwrap()
            .sum_keepdim(1)
            .unwrap()
            .broadcast_add(&b.reshape((1, 1, 1, 1)).unwrap())
            .unwrap();
        let diff = graspd::model::max_abs_diff(&by_hand, map).unwrap();
        assert!(diff < 1e-4, "{name}: {diff}");
    }
}

#[test]
fn networks_without_one_by_one_heads_and_bad_flags_fail_in_one_line() {
    let (root, c, _) = datasets("refit-heads-misuse");
    let spec = ModelSpec::preset(Arch::GrConvNet3);
    let (varmap, _) = build_random(&spec, &Device::Cpu).unwrap();
    let w = root.join("grconvnet3.safetensors");
    save_varmap(&varmap, &w).unwrap();
    let out = root.join("never.safetensors");
    let base = ["refit-heads", "--dataset", &c, "--out", s(&out)];
    for (extra, want) in [
        (
            vec!["--model", "grconvnet3", "--weights", s(&w)],
            "refit-heads takes MCFG-Net weights",
        ),
        (
            vec!["--weights", s(&w), "--background-stride", "0"],
            "--background-stride must be at least 1",
        ),
        (
            vec!["--weights", s(&w), "--background-weight=-1"],
            "--background-weight must be",
        ),
        (vec![], "refit-heads writes new weights from a file"),
        (
            vec!["--weights", s(&w), "--heads", "cos,angle"],
            "--heads: unknown head \"angle\"",
        ),
        (
            vec!["--weights", s(&w), "--heads", "sin,sin"],
            "--heads: sin named twice",
        ),
    ] {
        let mut args: Vec<&str> = base.to_vec();
        args.extend(&extra);
        let run = graspd(&args);
        let stderr = String::from_utf8_lossy(&run.stderr);
        assert!(!run.status.success(), "{extra:?}");
        assert!(stderr.contains(want), "{extra:?}: {stderr}");
        assert!(!stderr.contains("panicked"), "{stderr}");
    }
    assert!(!out.exists());
}
