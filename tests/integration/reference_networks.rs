//! GR-ConvNet3, GG-CNN and GG-CNN2 against the original PyTorch modules: the
//! published weights on real frames must give the reference outputs in
//! `shared/reference` number for number; the loader must refuse weights that
//! do not fit; parameter counts must match the model cards.

use std::collections::{BTreeSet, HashMap};
use std::path::{Path, PathBuf};

use candle_core::{DType, Device, Tensor};
use graspd::model::summary::with_recorder;
use graspd::model::weights::{build_random, expected_vars, load_network, param_count};
use graspd::model::{Arch, GraspMaps, GraspNet, ModelSpec};
use graspd::Error;

const PARITY_TOL: f32 = 1e-4;
const BATCH_TOL: f32 = 1e-5;

fn weights(shared: &Path, name: &str) -> PathBuf {
    shared.join("weights").join(format!("{name}.safetensors"))
}

fn fixture(shared: &Path, arch: &str, name: &str) -> HashMap<String, Tensor> {
    let path = shared
        .join("reference")
        .join(arch)
        .join(format!("{name}.safetensors"));
    candle_core::safetensors::load(&path, &Device::Cpu)
        .unwrap_or_else(|e| panic!("{}: {e}", path.display()))
}

fn load(shared: &Path, arch: Arch, weights_name: &str) -> Box<dyn GraspNet> {
    let spec = ModelSpec::preset(arch);
    match load_network(&spec, &weights(shared, weights_name), &Device::Cpu) {
        Ok(net) => net,
        Err(e) => panic!("loading {weights_name} as {arch}: {e}"),
    }
}

fn max_abs_diff(a: &Tensor, b: &Tensor) -> f32 {
    assert_eq!(a.dims(), b.dims(), "shape mismatch");
    let d = (a - b).unwrap().abs().unwrap().flatten_all().unwrap();
    d.max(0).unwrap().to_scalar::<f32>().unwrap()
}

fn maps(m: &GraspMaps) -> [(&'static str, &Tensor); 4] {
    [
        ("pos", &m.pos),
        ("cos", &m.cos),
        ("sin", &m.sin),
        ("width", &m.width),
    ]
}

/// Largest difference over the four maps.
fn maps_diff(a: &GraspMaps, b: &GraspMaps) -> f32 {
    maps(a)
        .iter()
        .zip(maps(b))
        .map(|((_, x), (_, y))| max_abs_diff(x, y))
        .fold(0.0, f32::max)
}

/// Runs `net` on the fixture's `x` and compares each map with `out.<map>`.
fn check_parity(net: &dyn GraspNet, fx: &HashMap<String, Tensor>, label: &str) {
    let out = net.forward_t(&fx["x"], false).unwrap();
    let mut line = format!("parity {label}:");
    let mut worst = 0f32;
    for (name, got) in maps(&out) {
        let want = &fx[&format!("out.{name}")];
        let d = max_abs_diff(got, want);
        line += &format!(" {name} {d:.3e}");
        worst = worst.max(d);
    }
    eprintln!("{line}");
    assert!(
        worst < PARITY_TOL,
        "{label}: max |diff| {worst} >= {PARITY_TOL}"
    );
}

/// Deterministic uniform noise in [-1, 1) (a fixed LCG, so failures reproduce).
fn noise(shape: (usize, usize, usize, usize), seed: u64) -> Tensor {
    let n = shape.0 * shape.1 * shape.2 * shape.3;
    let mut s = seed
        .wrapping_mul(6364136223846793005)
        .wrapping_add(1442695040888963407);
    let v: Vec<f32> = (0..n)
        .map(|_| {
            s = s
                .wrapping_mul(6364136223846793005)
                .wrapping_add(1442695040888963407);
            ((s >> 40) as f32 / (1u64 << 24) as f32) * 2.0 - 1.0
        })
        .collect();
    Tensor::from_vec(v, shape, &Device::Cpu).unwrap()
}

#[test]
fn grconvnet3_matches_pytorch_reference() {
    let Some(shared) = graspd::shared::shared_dir_or_skip("grconvnet3_matches_pytorch_reference")
    else {
        return;
    };
    let net = load(&shared, Arch::GrConvNet3, "grconvnet3-cornell-rgbd-ch16");
    for name in [
        "cornell_pcd0100",
        "cornell_pcd0100_altdepthnorm",
        "jacquard_1a1ec1cf_0",
    ] {
        check_parity(
            net.as_ref(),
            &fixture(&shared, "grconvnet3", name),
            &format!("grconvnet3/{name}"),
        );
    }
}

#[test]
fn ggcnn_matches_pytorch_reference() {
    let Some(shared) = graspd::shared::shared_dir_or_skip("ggcnn_matches_pytorch_reference") else {
        return;
    };
    let net = load(&shared, Arch::Ggcnn, "ggcnn-cornell-d");
    check_parity(
        net.as_ref(),
        &fixture(&shared, "ggcnn", "cornell_pcd0100"),
        "ggcnn/cornell_pcd0100",
    );
}

#[test]
fn ggcnn2_matches_pytorch_reference() {
    let Some(shared) = graspd::shared::shared_dir_or_skip("ggcnn2_matches_pytorch_reference")
    else {
        return;
    };
    for (weights_name, name) in [
        ("ggcnn2-cornell-d", "cornell_pcd0100"),
        ("ggcnn2-jacquard-d", "jacquard_1a9fa4c2_0"),
    ] {
        let net = load(&shared, Arch::Ggcnn2, weights_name);
        let label = format!("ggcnn2/{name} ({weights_name})");
        check_parity(net.as_ref(), &fixture(&shared, "ggcnn2", name), &label);
    }
}

/// Frame 3 of a batch of 8 must give the maps the frame gives alone: eval-mode
/// BatchNorm and every layer must treat frames independently.
fn check_batch_invariance(net: &dyn GraspNet, x: &Tensor, others: &[Tensor], label: &str) {
    let (_, c, h, w) = x.dims4().unwrap();
    let mut frames: Vec<Tensor> = others.to_vec();
    let mut seed = 1;
    while frames.len() < 7 {
        frames.push(noise((1, c, h, w), seed));
        seed += 1;
    }
    frames.insert(3, x.clone());
    let batch = Tensor::cat(&frames, 0).unwrap();
    let alone = net.forward_t(x, false).unwrap();
    let batched = net.forward_t(&batch, false).unwrap();
    assert_eq!(batched.batch_size(), 8);
    let d = maps_diff(&alone, &batched.frame(3).unwrap());
    eprintln!("batch invariance {label}: max |diff| {d:.3e}");
    assert!(
        d < BATCH_TOL,
        "{label}: frame 3 of 8 differs from the frame alone by {d}"
    );
    // The neighbours really are different inputs, so this is not a trivial pass.
    assert!(maps_diff(&alone, &batched.frame(0).unwrap()) > 1e-3);
}

#[test]
fn grconvnet3_batch_invariance() {
    let Some(shared) = graspd::shared::shared_dir_or_skip("grconvnet3_batch_invariance") else {
        return;
    };
    let net = load(&shared, Arch::GrConvNet3, "grconvnet3-cornell-rgbd-ch16");
    let x = &fixture(&shared, "grconvnet3", "cornell_pcd0100")["x"];
    let others = ["jacquard_1a1ec1cf_0", "cornell_pcd0100_altdepthnorm"]
        .map(|n| fixture(&shared, "grconvnet3", n)["x"].clone());
    check_batch_invariance(net.as_ref(), x, &others, "grconvnet3");
}

#[test]
fn ggcnn2_batch_invariance() {
    let Some(shared) = graspd::shared::shared_dir_or_skip("ggcnn2_batch_invariance") else {
        return;
    };
    let net = load(&shared, Arch::Ggcnn2, "ggcnn2-cornell-d");
    let x = &fixture(&shared, "ggcnn2", "cornell_pcd0100")["x"];
    let others = [fixture(&shared, "ggcnn2", "jacquard_1a9fa4c2_0")["x"].clone()];
    check_batch_invariance(net.as_ref(), x, &others, "ggcnn2");
}

fn mismatch_message(spec: &ModelSpec, path: &Path) -> String {
    match load_network(spec, path, &Device::Cpu) {
        Ok(_) => panic!(
            "{} loaded as {} although it does not fit",
            path.display(),
            spec.id()
        ),
        Err(Error::WeightsMismatch(msg)) => msg,
        Err(other) => panic!("expected WeightsMismatch, got {other}"),
    }
}

#[test]
fn loader_refuses_weights_of_another_architecture() {
    let Some(shared) = graspd::shared::shared_dir_or_skip("loader_refuses_weights") else {
        return;
    };
    let msg = mismatch_message(
        &ModelSpec::preset(Arch::Ggcnn2),
        &weights(&shared, "ggcnn-cornell-d"),
    );
    eprintln!("ggcnn weights as ggcnn2: {msg}");
    // Names sort as cos_output.* < features.*: GG-CNN's 2x2 cos head is the first misfit.
    assert!(msg.contains("tensor 'cos_output.weight'"), "{msg}");
    assert!(
        msg.contains("[1, 32, 2, 2]") && msg.contains("[1, 16, 1, 1]"),
        "{msg}"
    );

    let mut wide = ModelSpec::preset(Arch::GrConvNet3);
    wide.channel_size = 32;
    let path = weights(&shared, "grconvnet3-cornell-rgbd-ch16");
    let msg = mismatch_message(&wide, &path);
    eprintln!("grconvnet3 ch16 weights as ch32: {msg}");
    assert!(
        msg.contains("'bn1.bias' has shape [16]") && msg.contains("expects [32]"),
        "{msg}"
    );
}

#[test]
fn loader_refuses_truncated_and_garbage_files() {
    let Some(shared) = graspd::shared::shared_dir_or_skip("loader_refuses_truncated") else {
        return;
    };
    let good = std::fs::read(weights(&shared, "ggcnn-cornell-d")).unwrap();
    let dir = std::env::temp_dir().join(format!("graspd-nets-{}", std::process::id()));
    std::fs::create_dir_all(&dir).unwrap();
    let spec = ModelSpec::preset(Arch::Ggcnn);
    let cases: [(&str, Vec<u8>); 4] = [
        ("truncated", good[..good.len() / 2].to_vec()),
        ("header_only", good[..64].to_vec()),
        (
            "garbage",
            (0..4096u32)
                .map(|i| (i.wrapping_mul(2654435761) >> 13) as u8)
                .collect(),
        ),
        ("empty", Vec::new()),
    ];
    for (name, bytes) in cases {
        let path = dir.join(format!("{name}.safetensors"));
        std::fs::write(&path, bytes).unwrap();
        let msg = mismatch_message(&spec, &path);
        eprintln!("{name}: {msg}");
        assert!(msg.contains("not a safetensors file"), "{name}: {msg}");
    }
    let missing = dir.join("absent.safetensors");
    assert!(matches!(
        load_network(&spec, &missing, &Device::Cpu),
        Err(Error::Io { .. })
    ));
    std::fs::remove_dir_all(&dir).ok();
}

#[test]
fn param_counts_match_model_cards() {
    // num_params / param_count of the JSON cards in shared/weights.
    for (arch, want) in [
        (Arch::GrConvNet3, 479_156),
        (Arch::Ggcnn, 62_420),
        (Arch::Ggcnn2, 66_676),
    ] {
        assert_eq!(
            param_count(&ModelSpec::preset(arch)).unwrap(),
            want,
            "{arch}"
        );
    }
}

#[test]
fn grconvnet3_channel_size_32_has_the_paper_shapes() {
    let mut spec = ModelSpec::preset(Arch::GrConvNet3);
    spec.channel_size = 32;
    // With C = channel_size, 4 inputs: conv1 4*C*81+C, conv2 32C²+2C, conv3 128C²+4C,
    // five residual blocks 5*(2*(144C²+4C) + 2*8C), conv4 128C²+2C, conv5 32C²+C,
    // conv6 81C²+C, BN (2+4+8+4+2)*2C, heads 4*(4C+1): 1841C² + 491C + 4
    // (C = 16 gives the card's 479156), so C = 32 has 1_885_184 + 15_712 + 4.
    assert_eq!(param_count(&spec).unwrap(), 1_900_900);
    let vars = expected_vars(&spec).unwrap();
    for (name, shape) in [
        ("conv1.weight", vec![32, 4, 9, 9]),
        ("conv2.weight", vec![64, 32, 4, 4]),
        ("conv3.weight", vec![128, 64, 4, 4]),
        ("res5.conv2.weight", vec![128, 128, 3, 3]),
        ("res5.bn2.running_var", vec![128]),
        ("conv4.weight", vec![128, 64, 4, 4]),
        ("conv5.weight", vec![64, 32, 4, 4]),
        ("conv6.weight", vec![32, 32, 9, 9]),
        ("width_output.weight", vec![1, 32, 2, 2]),
    ] {
        assert_eq!(vars.get(name), Some(&shape), "{name}");
    }
    let (_vm, net) = build_random(&spec, &Device::Cpu).unwrap();
    let out = net.forward_t(&noise((2, 4, 64, 64), 7), false).unwrap();
    for (name, m) in maps(&out) {
        assert_eq!(m.dims(), &[2, 1, 64, 64], "{name}");
    }
}

#[test]
fn grconvnet3_train_mode_uses_dropout_and_batch_statistics() {
    let Some(shared) = graspd::shared::shared_dir_or_skip("grconvnet3_train_mode") else {
        return;
    };
    let fx = fixture(&shared, "grconvnet3", "cornell_pcd0100");
    let path = weights(&shared, "grconvnet3-cornell-rgbd-ch16");
    let x = fx["x"].narrow(2, 0, 96).unwrap().narrow(3, 0, 96).unwrap();
    let x = Tensor::cat(&[&x, &noise((1, 4, 96, 96), 3)], 0).unwrap();

    // A train-mode pass updates the running statistics, so each check gets a fresh net.
    let fresh = |dropout: f32| {
        let mut spec = ModelSpec::preset(Arch::GrConvNet3);
        spec.dropout = dropout;
        load_network(&spec, &path, &Device::Cpu).unwrap_or_else(|e| panic!("{e}"))
    };
    let eval = fresh(0.1).forward_t(&x, false).unwrap();

    // Without dropout a train pass is deterministic and differs from eval only
    // through BatchNorm's batch statistics.
    let net = fresh(0.0);
    let a = net.forward_t(&x, true).unwrap();
    let b = net.forward_t(&x, true).unwrap();
    assert!(
        maps_diff(&a, &b) < 1e-5,
        "train pass without dropout is not deterministic"
    );
    let bn_effect = maps_diff(&a, &eval);
    assert!(
        bn_effect > 1e-3,
        "batch statistics changed nothing ({bn_effect})"
    );
    // The running statistics moved towards this batch, so eval now differs too.
    assert!(maps_diff(&net.forward_t(&x, false).unwrap(), &eval) > 1e-6);

    // With p = 0.1 two train passes draw different masks.
    let net = fresh(0.1);
    let c = net.forward_t(&x, true).unwrap();
    let d = net.forward_t(&x, true).unwrap();
    let dropout_effect = maps_diff(&c, &d);
    eprintln!("train mode: bn vs eval {bn_effect:.3e}, two dropout draws {dropout_effect:.3e}");
    assert!(
        dropout_effect > 1e-4,
        "dropout inactive in train mode ({dropout_effect})"
    );
    for (name, m) in maps(&c) {
        assert_eq!(m.dims(), &[2, 1, 96, 96], "{name}");
        assert_eq!(m.dtype(), DType::F32);
    }
}

#[test]
fn ggcnn2_runs_at_any_size_divisible_by_4() {
    let spec = ModelSpec::preset(Arch::Ggcnn2);
    let (_vm, net) = build_random(&spec, &Device::Cpu).unwrap();
    for (h, w) in [(4, 4), (36, 52), (100, 64)] {
        let out = net.forward_t(&noise((1, 1, h, w), 11), false).unwrap();
        for (name, m) in maps(&out) {
            assert_eq!(m.dims(), &[1, 1, h, w], "{name} at {h}x{w}");
        }
    }
    assert!(net.forward_t(&noise((1, 1, 34, 36), 1), false).is_err());
    assert!(net.forward_t(&noise((1, 2, 36, 36), 1), false).is_err());
}

#[test]
fn ggcnn_rejects_sizes_its_decoder_cannot_restore() {
    let (_vm, net) = build_random(&ModelSpec::preset(Arch::Ggcnn), &Device::Cpu).unwrap();
    let out = net.forward_t(&noise((1, 1, 48, 60), 5), false).unwrap();
    assert_eq!(out.width.dims(), &[1, 1, 48, 60]);
    assert!(net.forward_t(&noise((1, 1, 50, 60), 5), false).is_err());
}

#[test]
fn layer_recorder_sees_every_weighted_layer() {
    for arch in [Arch::GrConvNet3, Arch::Ggcnn, Arch::Ggcnn2] {
        let spec = ModelSpec::preset(arch);
        let (_vm, net) = build_random(&spec, &Device::Cpu).unwrap();
        let x = Tensor::zeros((1, spec.in_channels(), 48, 48), DType::F32, &Device::Cpu).unwrap();
        let (out, records) = with_recorder(|| net.forward_t(&x, false));
        out.unwrap();
        let recorded: BTreeSet<&str> = records.iter().map(|r| r.name.as_str()).collect();
        let layers: BTreeSet<String> = expected_vars(&spec)
            .unwrap()
            .keys()
            .map(|k| k.rsplit_once('.').unwrap().0.to_string())
            .collect();
        for layer in &layers {
            assert!(
                recorded.contains(layer.as_str()),
                "{arch}: layer {layer} not recorded"
            );
        }
        let params: usize = records.iter().map(|r| r.params).sum();
        assert_eq!(params, param_count(&spec).unwrap(), "{arch}");
        if arch == Arch::Ggcnn2 {
            for name in ["features.4", "features.9", "features.14", "features.17"] {
                assert!(recorded.contains(name), "ggcnn2: {name} not recorded");
            }
        }
    }
}
