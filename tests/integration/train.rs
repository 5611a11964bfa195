//! `graspd::train`: a few steps learn, checkpoints resume the very same run,
//! seeds decide everything, every network trains, and `graspd train` runs end
//! to end on a tiny Cornell-format directory.

use crate::common;

use std::collections::HashMap;
use std::path::Path;

use candle_core::{Device, Tensor};
use graspd::data::{GraspRect, SplitKind};
use graspd::image_io::{Frame, RgbImage};
use graspd::map::Map2;
use graspd::model::{Arch, McfgVariant, Modality, ModelSpec};
use graspd::train::{train, MemorySource, Pipeline, RawSample, SampleSource, TrainConfig};

/// A table at 1 m with one box (0.9 m, red) at a seeded place, and a grasp
/// across the box's short side.
fn scene(w: usize, h: usize, k: usize) -> RawSample {
    let bx = 8 + (k * 7) % (w - 24);
    let by = 8 + (k * 5) % (h - 20);
    let (bw, bh) = (12usize, 6usize);
    let mut depth = Map2::filled(h, w, 1.0);
    let mut rgb = vec![60u8; w * h * 3];
    for y in by..by + bh {
        for x in bx..bx + bw {
            depth.set(y, x, 0.9);
            rgb[(y * w + x) * 3] = 220;
        }
    }
    let (cx, cy) = ((bx + bw / 2) as f32, (by + bh / 2) as f32);
    // Opening across the box (along y, 12 px), jaws 4 px wide.
    let r = GraspRect::new([
        [cx - 2.0, cy + 6.0],
        [cx - 2.0, cy - 6.0],
        [cx + 2.0, cy - 6.0],
        [cx + 2.0, cy + 6.0],
    ]);
    RawSample {
        id: format!("scene{k}"),
        frame: Frame::new(Some(RgbImage::new(w, h, rgb).unwrap()), Some(depth)).unwrap(),
        rects: vec![r],
    }
}

fn source(n: usize, w: usize, h: usize, pipeline: Pipeline) -> Vec<Box<dyn SampleSource>> {
    vec![Box::new(MemorySource {
        name: "synthetic".into(),
        pipeline,
        samples: (0..n).map(|k| scene(w, h, k)).collect(),
    })]
}

fn small_spec(arch: Arch, size: usize) -> ModelSpec {
    let mut spec = ModelSpec::preset(arch);
    spec.input_size = size;
    if arch == Arch::GrConvNet3 {
        spec.channel_size = 4;
    }
    spec
}

fn config(spec: ModelSpec, out: &Path) -> TrainConfig {
    let mut cfg = TrainConfig::paper(spec, out.to_path_buf());
    cfg.epochs = 2;
    cfg.batch_size = 4;
    cfg.split = "image:0/4".parse().unwrap();
    cfg
}

fn weights(path: &Path) -> HashMap<String, Tensor> {
    candle_core::safetensors::load(path, &Device::Cpu).unwrap()
}

fn max_diff(a: &HashMap<String, Tensor>, b: &HashMap<String, Tensor>) -> f32 {
    assert_eq!(a.len(), b.len());
    a.iter()
        .map(|(k, t)| graspd::model::max_abs_diff(t, &b[k]).unwrap())
        .fold(0.0, f32::max)
}

#[test]
fn a_few_steps_reduce_the_loss() {
    let out = common::temp_dir("train", "loss");
    let mut cfg = config(small_spec(Arch::Ggcnn2, 32), &out);
    cfg.epochs = 8;
    cfg.augment = graspd::train::Recipe::None;
    cfg.split = SplitKind::All;
    cfg.schedule.base_lr = 1e-2;
    let s = train(&cfg, &source(8, 40, 40, Pipeline::Cornell), &Device::Cpu).unwrap();
    let first = s.history.first().unwrap().loss;
    let last = s.history.last().unwrap().loss;
    println!("ggcnn2 @32, 8 frames, 16 steps: train loss epoch 1 {first:.5} -> epoch 8 {last:.5}");
    assert!(last < 0.85 * first, "loss {first} -> {last}");
    assert_eq!(s.steps, 16);
    assert!(out.join("epoch_008.safetensors").is_file());
}

#[test]
fn resume_continues_identically() {
    // GR-ConvNet3 has BatchNorm and dropout: both RNG streams and the running
    // statistics must come back from the checkpoint.
    let spec = small_spec(Arch::GrConvNet3, 32);
    let data = source(10, 48, 40, Pipeline::Cornell);
    // The weight average (--ema) resumes with the rest.
    let straight = common::temp_dir("train", "straight");
    let mut straight_cfg = config(spec.clone(), &straight);
    straight_cfg.ema = Some(0.5);
    let s2 = train(&straight_cfg, &data, &Device::Cpu).unwrap();
    let split = common::temp_dir("train", "resumed");
    let mut cfg = config(spec, &split);
    cfg.ema = Some(0.5);
    cfg.epochs = 1;
    train(&cfg, &data, &Device::Cpu).unwrap();
    cfg.epochs = 2;
    cfg.resume = true;
    let r2 = train(&cfg, &data, &Device::Cpu).unwrap();
    assert_eq!((s2.steps, r2.steps), (r2.steps, 4));
    let d = max_diff(
        &weights(&straight.join("last.safetensors")),
        &weights(&split.join("last.safetensors")),
    );
    let m = max_diff(
        &weights(&straight.join("last.optim.safetensors")),
        &weights(&split.join("last.optim.safetensors")),
    );
    let a = max_diff(
        &weights(&straight.join("last.ema.safetensors")),
        &weights(&split.join("last.ema.safetensors")),
    );
    println!("2 epochs vs 1 + resume 1: weights max diff {d:e}, moments {m:e}, average {a:e}");
    assert!(
        d <= 1e-6 && m <= 1e-6 && a <= 1e-6,
        "weights {d}, moments {m}, average {a}"
    );
    // The average is its own set of weights, with a card that says so.
    let gap = max_diff(
        &weights(&split.join("epoch_002.ema.safetensors")),
        &weights(&split.join("epoch_002.safetensors")),
    );
    assert!(gap > 1e-6, "the average equals the trained weights");
    let card = std::fs::read_to_string(split.join("epoch_002.ema.card.toml")).unwrap();
    assert!(
        card.contains("moving average of the weights, decay 0.5"),
        "{card}"
    );
    // The log of the resumed run is the straight run's (the JSON state stores
    // the losses to ~1e-16 relative; wall times differ).
    assert_eq!(s2.history.len(), r2.history.len());
    for (a, b) in s2.history.iter().zip(&r2.history) {
        assert_eq!(
            (a.epoch, a.step, a.lr, a.val_accuracy),
            (b.epoch, b.step, b.lr, b.val_accuracy)
        );
        assert!((a.loss - b.loss).abs() < 1e-12 && (a.loss_width - b.loss_width).abs() < 1e-12);
    }
    let log = std::fs::read_to_string(split.join("log.csv")).unwrap();
    assert_eq!(log.lines().count(), 3, "{log}");
    // The running statistics moved and were saved.
    let w = weights(&split.join("last.safetensors"));
    let rm: Vec<f32> = w["bn1.running_mean"].to_vec1().unwrap();
    assert!(rm.iter().any(|v| v.abs() > 1e-4), "{rm:?}");
}

#[test]
fn the_seed_decides_everything() {
    let spec = small_spec(Arch::GrConvNet3, 32);
    let data = source(6, 40, 40, Pipeline::Cornell);
    let run = |seed: u64, name: &str| {
        let out = common::temp_dir("train", name);
        let mut cfg = config(spec.clone(), &out);
        cfg.epochs = 1;
        cfg.seed = seed;
        train(&cfg, &data, &Device::Cpu).unwrap();
        weights(&out.join("last.safetensors"))
    };
    let (a, b, c) = (run(1, "seed1a"), run(1, "seed1b"), run(2, "seed2"));
    assert_eq!(max_diff(&a, &b), 0.0);
    assert!(max_diff(&a, &c) > 1e-3);
}

#[test]
fn every_network_trains_a_step() {
    let mut specs = Vec::new();
    for v in McfgVariant::ALL {
        let mut s = small_spec(Arch::McfgNet, 32);
        s.variant = v;
        specs.push(s);
    }
    specs.push(small_spec(Arch::GrConvNet3, 32));
    specs.push(small_spec(Arch::Ggcnn, 36));
    specs.push(small_spec(Arch::Ggcnn2, 32));
    let mut depth_only = small_spec(Arch::McfgNet, 32);
    depth_only.modality = Modality::Depth;
    specs.push(depth_only);
    for spec in specs {
        let out = common::temp_dir("train", &spec.id().replace('/', "_"));
        let mut cfg = config(spec.clone(), &out);
        cfg.epochs = 1;
        cfg.batch_size = 2;
        cfg.max_steps = Some(1);
        cfg.split = SplitKind::ObjectFold { fold: 1, folds: 2 };
        let s = train(&cfg, &source(4, 40, 40, Pipeline::Jacquard), &Device::Cpu).unwrap();
        let r = &s.history[0];
        assert!(r.loss.is_finite() && r.loss > 0.0, "{}: {r:?}", spec.id());
        assert!(r.val_accuracy.is_some_and(|a| (0.0..=1.0).contains(&a)));
        // The checkpoint loads as an inference network with its card.
        let w = out.join("last.safetensors");
        let card = graspd::model::ModelCard::for_weights(spec.arch, &w).unwrap();
        assert_eq!(card.spec().id(), spec.id());
        graspd::model::weights::load_network(&card.spec(), &w, &Device::Cpu).unwrap();
        let text = std::fs::read_to_string(out.join("last.card.toml")).unwrap();
        assert!(
            text.contains("[training]") && text.contains("seed = 0"),
            "{text}"
        );
        // ... and the card read back keeps that provenance as a table.
        let t = card
            .training
            .as_ref()
            .expect("card has its [training] table");
        assert_eq!(t.get("epochs").and_then(|v| v.as_integer()), Some(1));
        assert_eq!(t.get("split").and_then(|v| v.as_str()), Some("object:1/2"));
    }
}

use crate::tiny_dataset as tiny;

#[test]
fn cli_train_end_to_end() {
    let root = common::temp_dir("train", "cli-data");
    // Four Cornell-format frames of 64x48 with one rectangle around the box.
    for k in 0..4 {
        let cpos = "26 14\n38 14\n38 34\n26 34\n";
        tiny::cornell_sample(&root.join("01"), &format!("01{k:02}"), 64, 48, cpos);
    }
    let out = common::temp_dir("train", "cli-out");
    let graspd = env!("CARGO_BIN_EXE_graspd");
    let dataset = format!("cornell:{}", root.display());
    let args = |epochs: &str| {
        let mut v = vec![
            "train",
            "--model",
            "ggcnn",
            "--input-size",
            "36",
            "--dataset",
            &dataset,
            "--epochs",
            epochs,
            "--batch-size",
            "2",
            "--split",
            "image:0/2",
            "--quiet",
        ];
        v.extend(["--seed", "3"]);
        v.into_iter().map(String::from).collect::<Vec<_>>()
    };
    let run = |extra: &[&str], epochs: &str| {
        std::process::Command::new(graspd)
            .args(args(epochs))
            .args(extra)
            .output()
            .unwrap()
    };
    let o = run(&["--out", out.to_str().unwrap()], "2");
    assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
    let log = std::fs::read_to_string(out.join("log.csv")).unwrap();
    let lines: Vec<&str> = log.lines().collect();
    assert_eq!(lines.len(), 3, "{log}");
    assert!(lines[0]
        .starts_with("epoch,step,lr,loss_pos,loss_cos,loss_sin,loss_width,loss,val_accuracy"));
    assert!(lines[1].starts_with("1,1,2.000000e-4,"), "{log}");
    for f in [
        "loss.svg",
        "val_accuracy.svg",
        "epoch_001.safetensors",
        "epoch_002.card.toml",
        "best.safetensors",
        "best.card.toml",
        "last.optim.safetensors",
        "last.state.json",
    ] {
        assert!(out.join(f).is_file(), "{f} missing");
    }
    let card = std::fs::read_to_string(out.join("last.card.toml")).unwrap();
    assert!(
        card.contains("architecture = \"ggcnn\"") && card.contains("input_size = 36"),
        "{card}"
    );
    assert!(
        card.contains("epochs = 2") && card.contains("seed = 3") && card.contains("cornell:"),
        "{card}"
    );
    // Resume for a third epoch through the CLI.
    let o = run(&["--resume", out.to_str().unwrap()], "3");
    assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
    let log = std::fs::read_to_string(out.join("log.csv")).unwrap();
    assert_eq!(log.lines().count(), 4, "{log}");
    assert!(log.lines().nth(2).unwrap().starts_with(
        lines[2]
            .split(',')
            .take(3)
            .collect::<Vec<_>>()
            .join(",")
            .as_str()
    ));
    // A fine-tuning run on part of the data, without the warm-up and at half
    // the rate per epoch: its card names the weights it started from (with
    // their card's source), how many frames it used and the schedule.
    let tuned = common::temp_dir("train", "cli-tuned");
    let start = out.join("epoch_002.safetensors");
    let tune_args = [
        "--out",
        tuned.to_str().unwrap(),
        "--weights",
        start.to_str().unwrap(),
        "--limit",
        "2",
        "--warmup-epochs",
        "0",
        "--lr-decay",
        "0.5",
    ];
    let o = run(&tune_args, "2");
    assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
    let log = std::fs::read_to_string(tuned.join("log.csv")).unwrap();
    let lrs: Vec<&str> = log
        .lines()
        .skip(1)
        .map(|l| l.split(',').nth(2).unwrap())
        .collect();
    assert_eq!(lrs, ["1.000000e-3", "5.000000e-4"], "{log}");
    let card = graspd::model::ModelCard::for_weights(
        graspd::model::Arch::Ggcnn,
        &tuned.join("last.safetensors"),
    )
    .unwrap();
    assert!(
        card.source
            .contains("lr 0.001 (warm-up 0 epochs from 0.2x, decay 0.5)"),
        "{}",
        card.source
    );
    // Resuming it under another schedule would be another run: refused.
    let o = run(&["--resume", tuned.to_str().unwrap()], "3");
    let err = String::from_utf8_lossy(&o.stderr);
    assert_eq!(o.status.code(), Some(2), "{err}");
    assert!(err.contains("different run"), "{err}");
    // A decay outside (0, 1] is refused before anything is trained.
    let o = run(&["--out", tuned.to_str().unwrap(), "--lr-decay", "0"], "1");
    let err = String::from_utf8_lossy(&o.stderr);
    assert_eq!(o.status.code(), Some(2), "{err}");
    assert!(err.contains("decay must be in (0, 1]"), "{err}");
    let t = card.training.expect("[training] table");
    let init = t.get("init").and_then(|v| v.as_str()).unwrap_or_default();
    assert!(
        init.contains("epoch_002.safetensors (graspd train: 2 epochs"),
        "{init}"
    );
    let data = t.get("data").and_then(|v| v.as_array()).unwrap();
    assert_eq!(data.len(), 1);
    assert!(
        data[0]
            .as_str()
            .unwrap()
            .ends_with("(4 frames), first 2 used"),
        "{data:?}"
    );
    assert!(
        card.training_data.ends_with("first 2 used"),
        "{}",
        card.training_data
    );

    // A share of deployment views is part of the run: the card names it, and
    // resuming without it would be another run.
    let deploy = common::temp_dir("train", "cli-deploy-views");
    let o = run(
        &["--out", deploy.to_str().unwrap(), "--deploy-views", "0.5"],
        "1",
    );
    assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
    let card = std::fs::read_to_string(deploy.join("last.card.toml")).unwrap();
    assert!(
        card.contains("augment = \"full, deploy views 0.5\"")
            && card.contains("a share 0.5 of the views is the deployment view"),
        "{card}"
    );
    let o = run(&["--resume", deploy.to_str().unwrap()], "2");
    let err = String::from_utf8_lossy(&o.stderr);
    assert_eq!(o.status.code(), Some(2), "{err}");
    assert!(err.contains("different run"), "{err}");
    for (extra, why) in [
        (&["--deploy-views", "1.5"][..], "a share from 0 to 1"),
        (
            &["--deploy-views", "0.5", "--augment", "reference"][..],
            "needs --augment full",
        ),
    ] {
        let mut a = vec!["--out", deploy.to_str().unwrap()];
        a.extend_from_slice(extra);
        let o = run(&a, "1");
        let err = String::from_utf8_lossy(&o.stderr);
        assert_eq!(o.status.code(), Some(2), "{err}");
        assert!(err.contains(why), "{err}");
    }

    // The target style is part of the run: on the card, in the fingerprint.
    let styled = common::temp_dir("train", "cli-target-style");
    let style = ["--min-target-length", "4", "--narrowest-last"];
    let mut a = vec!["--out", styled.to_str().unwrap()];
    a.extend_from_slice(&style);
    let o = run(&a, "1");
    assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
    let card = std::fs::read_to_string(styled.join("last.card.toml")).unwrap();
    assert!(
        card.contains(
            "targets = \"grasp regions at least 4 px long, narrowest opening drawn last\""
        ),
        "{card}"
    );
    let o = run(&["--resume", styled.to_str().unwrap()], "2");
    let err = String::from_utf8_lossy(&o.stderr);
    assert_eq!(o.status.code(), Some(2), "{err}");
    assert!(err.contains("different run"), "{err}");
    let mut a = vec!["--resume", styled.to_str().unwrap()];
    a.extend_from_slice(&style);
    let o = run(&a, "2");
    assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
    let o = run(
        &["--out", styled.to_str().unwrap(), "--min-target-length=-1"],
        "1",
    );
    let err = String::from_utf8_lossy(&o.stderr);
    assert_eq!(o.status.code(), Some(2), "{err}");
    assert!(err.contains("--min-target-length must be"), "{err}");

    // Bad input is a clear error with exit code 2, not a panic.
    let o = run(
        &[
            "--out",
            out.to_str().unwrap(),
            "--dataset",
            "kinect:/nowhere",
        ],
        "1",
    );
    assert_eq!(
        o.status.code(),
        Some(2),
        "{}",
        String::from_utf8_lossy(&o.stderr)
    );
}

#[test]
fn frozen_batch_norm_fine_tunes_keep_the_starting_statistics() {
    // GR-ConvNet3 has BatchNorm: a fine-tune with `freeze_batchnorm` trains
    // its weights and leaves every running statistic as loaded; the same
    // fine-tune without it moves them.
    let spec = small_spec(Arch::GrConvNet3, 32);
    let data = source(8, 40, 40, Pipeline::Cornell);
    let start = common::temp_dir("train", "frozen-start");
    let mut cfg = config(spec.clone(), &start);
    cfg.epochs = 1;
    cfg.split = SplitKind::All;
    train(&cfg, &data, &Device::Cpu).unwrap();
    let init = start.join("last.safetensors");
    let fine_tune = |frozen: bool, name: &str| {
        let out = common::temp_dir("train", name);
        let mut cfg = config(spec.clone(), &out);
        cfg.epochs = 1;
        cfg.split = SplitKind::All;
        cfg.seed = 5;
        cfg.init_weights = Some(init.clone());
        cfg.freeze_batchnorm = frozen;
        train(&cfg, &data, &Device::Cpu).unwrap();
        (weights(&out.join("last.safetensors")), out)
    };
    let w0 = weights(&init);
    let (frozen, frozen_dir) = fine_tune(true, "frozen");
    let (plain, _) = fine_tune(false, "frozen-not");
    let moved = |w: &HashMap<String, Tensor>, running: bool| {
        w0.iter()
            .filter(|(k, _)| k.contains("running_") == running && !k.contains("num_batches"))
            .map(|(k, t)| graspd::model::max_abs_diff(t, &w[k]).unwrap())
            .fold(0.0, f32::max)
    };
    let (fs, fw, ps) = (
        moved(&frozen, true),
        moved(&frozen, false),
        moved(&plain, true),
    );
    println!("frozen: statistics moved {fs:e}, weights {fw:e}; not frozen: statistics {ps:e}");
    assert_eq!(fs, 0.0, "frozen statistics moved");
    assert!(fw > 1e-6, "the frozen fine-tune trained nothing");
    assert!(ps > 1e-4, "the plain fine-tune left the statistics");
    let card = std::fs::read_to_string(frozen_dir.join("epoch_001.card.toml")).unwrap();
    assert!(card.contains("batchnorm = \"frozen"), "{card}");
}

#[test]
fn micro_batches_sum_to_the_whole_batch() {
    // GG-CNN2 has no BatchNorm, so slicing the batch changes only the order of
    // floating-point sums.
    let data = source(8, 40, 40, Pipeline::Cornell);
    let run = |micro: Option<usize>, name: &str| {
        let out = common::temp_dir("train", name);
        let mut cfg = config(small_spec(Arch::Ggcnn2, 32), &out);
        cfg.epochs = 1;
        cfg.micro_batch = micro;
        let s = train(&cfg, &data, &Device::Cpu).unwrap();
        (weights(&out.join("last.safetensors")), s.history[0].loss)
    };
    let ((a, la), (b, lb)) = (run(None, "micro-none"), run(Some(3), "micro-3"));
    let d = max_diff(&a, &b);
    println!("micro-batch 3 vs whole batch 4: weights max diff {d:e}, loss {la} vs {lb}");
    assert!(d < 1e-5, "{d}");
    assert!((la - lb).abs() < 1e-6);
}
