//! `graspd bn-stats` as a user runs it, on tiny datasets written here with
//! randomly initialised GR-ConvNet3 weights: only the BatchNorm running
//! statistics change, `--limit` and the datasets decide how many frames
//! count, the result loads in `graspd eval`, and misuse fails in one line.

use crate::tiny_dataset::{self as tiny, load_tensors as load, values};

use std::path::{Path, PathBuf};
use std::process::{Command, Output};

use candle_core::Device;
use graspd::model::card::card_path;
use graspd::model::{weights, Arch, ModelCard, ModelSpec};

fn graspd(args: &[&str]) -> Output {
    Command::new(env!("CARGO_BIN_EXE_graspd"))
        .args(args)
        .output()
        .expect("run graspd")
}

/// `graspd bn-stats` of random GR-ConvNet3 weights `w` over the first three
/// frames of each dataset.
fn recompute(w: &Path, datasets: &[&str], extra: &[&str], out: &Path) -> Output {
    let mut args = vec!["bn-stats", "--model", "grconvnet3", "--weights", s(w)];
    for d in datasets {
        args.extend(["--dataset", d]);
    }
    if !extra.contains(&"--limit") {
        args.extend(["--limit", "3"]);
    }
    args.extend(["--out", s(out)]);
    args.extend(extra);
    graspd(&args)
}

fn s(p: &Path) -> &str {
    p.to_str().unwrap()
}

/// Four Cornell frames and two Jacquard frames, boxes at different places.
fn datasets(name: &str) -> (PathBuf, String, String) {
    let rects: Vec<String> = [120, 150, 180, 210]
        .iter()
        .map(|x| format!("{x} 130\n{} 130\n{} 175\n{x} 175\n", x + 20, x + 20))
        .collect();
    tiny::cornell_and_jacquard(name, &rects, 2, "128;128;0;30;10\n")
}

#[test]
fn only_running_statistics_change_and_the_result_evaluates() {
    let (root, c, j) = datasets("bn-stats");
    let spec = ModelSpec::preset(Arch::GrConvNet3);
    let (varmap, _) = weights::build_random(&spec, &Device::Cpu).unwrap();
    let w = root.join("random.safetensors");
    weights::save_varmap(&varmap, &w).unwrap();
    let out = root.join("recomputed.safetensors");
    let run = recompute(&w, &[&c, &j], &["--batch", "2"], &out);
    let stdout = String::from_utf8_lossy(&run.stdout);
    assert!(
        run.status.success(),
        "{}",
        String::from_utf8_lossy(&run.stderr)
    );
    // --limit 3 keeps three Cornell frames; Jacquard has two.
    assert!(stdout.contains(" 5 frames"), "{stdout}");

    let (before, after) = (load(&w), load(&out));
    assert_eq!(before.len(), after.len());
    let mut stats_changed = 0;
    for (name, t) in &before {
        let (a, b) = (values(t), values(&after[name]));
        if name.ends_with(".running_mean") || name.ends_with(".running_var") {
            assert_ne!(a, b, "{name} kept its old statistics");
            assert!(b.iter().all(|v| v.is_finite()), "{name}: {b:?}");
            if name.ends_with(".running_var") {
                assert!(b.iter().all(|&v| v >= 0.0), "{name}: {b:?}");
            }
            stats_changed += 1;
        } else {
            assert_eq!(a, b, "{name} is a weight and must not change");
        }
    }
    assert!(stats_changed >= 2, "GR-ConvNet3 has BatchNorm layers");

    let card = ModelCard::load_toml(&card_path(&out)).unwrap();
    assert!(
        card.source
            .contains("recomputed by graspd bn-stats over 5 frames"),
        "{}",
        card.source
    );
    let eval = graspd(&[
        "eval",
        "--model",
        "grconvnet3",
        "--weights",
        s(&out),
        "--dataset",
        &c,
        "--protocol",
        "deploy",
    ]);
    assert!(
        eval.status.success(),
        "{}",
        String::from_utf8_lossy(&eval.stderr)
    );

    // The same frames in other batches give the first layer the same
    // statistics (population sums, not a momentum average). Later layers
    // see inputs normalised per batch, so only bn1 is independent of the
    // batching.
    let again = root.join("again.safetensors");
    let run = recompute(&w, &[&c, &j], &["--batch", "5", "--seed", "9"], &again);
    assert!(run.status.success());
    let other = load(&again);
    for name in ["bn1.running_mean", "bn1.running_var"] {
        for (x, y) in values(&after[name]).iter().zip(values(&other[name])) {
            assert!(
                (x - y).abs() <= 1e-4 * (1.0 + x.abs()),
                "{name}: {x} vs {y}"
            );
        }
    }

    // The batch-average estimate over two equal batches (four Cornell frames,
    // batch 2): bn1 sees the same activations however they are batched, so
    // its mean is the population mean and its variance at most the
    // population variance (it leaves out the spread between batch means).
    let avg = root.join("average.safetensors");
    let run = recompute(
        &w,
        &[&c],
        &[
            "--batch",
            "2",
            "--limit",
            "4",
            "--statistics",
            "batch-average",
        ],
        &avg,
    );
    assert!(
        run.status.success(),
        "{}",
        String::from_utf8_lossy(&run.stderr)
    );
    let pop = root.join("population.safetensors");
    let run = recompute(&w, &[&c], &["--batch", "2", "--limit", "4"], &pop);
    assert!(run.status.success());
    let (avg_w, pop_w) = (load(&avg), load(&pop));
    for (x, y) in values(&avg_w["bn1.running_mean"])
        .iter()
        .zip(values(&pop_w["bn1.running_mean"]))
    {
        assert!((x - y).abs() <= 1e-4 * (1.0 + x.abs()), "mean {x} vs {y}");
    }
    for (x, y) in values(&avg_w["bn1.running_var"])
        .iter()
        .zip(values(&pop_w["bn1.running_var"]))
    {
        assert!(*x >= 0.0 && *x <= y * (1.0 + 1e-4), "var {x} vs {y}");
    }
    let card = ModelCard::load_toml(&card_path(&avg)).unwrap();
    assert!(
        card.source.contains("(batch-average, batches of 2)"),
        "{}",
        card.source
    );
    let _ = std::fs::remove_dir_all(&root);
}

#[test]
fn misuse_fails_with_one_line() {
    let (root, c, _) = datasets("bn-stats-misuse");
    let out = root.join("x.safetensors");
    for (args, needle) in [
        (
            vec!["bn-stats", "--dataset", &c, "--out", s(&out)],
            "--weights FILE",
        ),
        (
            vec![
                "bn-stats",
                "--weights",
                "/nonexistent.safetensors",
                "--dataset",
                &c,
                "--out",
                s(&out),
            ],
            "not found",
        ),
        (
            vec![
                "bn-stats",
                "--weights",
                s(&out),
                "--dataset",
                &c,
                "--statistics",
                "median",
                "--out",
                s(&out),
            ],
            "unknown statistics",
        ),
    ] {
        let run = graspd(&args);
        let err = String::from_utf8_lossy(&run.stderr);
        assert!(!run.status.success());
        assert!(err.contains(needle), "{err}");
        assert_eq!(err.trim().lines().count(), 1, "{err}");
    }
    let _ = std::fs::remove_dir_all(&root);
}
