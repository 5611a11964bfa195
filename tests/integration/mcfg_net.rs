//! MCFG-Net: shapes for every variant x modality, parameter counts against the
//! paper's ablation table, batch independence, gradients, and the layer table.

use std::time::Instant;

use candle_core::{DType, Device, Tensor, Var};
use candle_nn::{VarBuilder, VarMap};
use graspd::model::mcfg::{McfgConfig, McfgNet};
use graspd::model::summary::{is_buffer, with_recorder};
use graspd::model::weights::{build_random, param_count};
use graspd::model::{Arch, GraspMaps, GraspNet, McfgVariant, Modality, ModelSpec};

fn spec(variant: McfgVariant, modality: Modality, input_size: usize) -> ModelSpec {
    ModelSpec {
        variant,
        modality,
        input_size,
        ..ModelSpec::preset(Arch::McfgNet)
    }
}

fn maps(m: &GraspMaps) -> [&Tensor; 4] {
    [&m.pos, &m.cos, &m.sin, &m.width]
}

/// Deterministic, non-constant input (a constant one would hide mixing bugs).
fn ramp(n: usize, c: usize, hw: usize, phase: f32) -> Tensor {
    let len = n * c * hw * hw;
    let v: Vec<f32> = (0..len)
        .map(|i| ((i as f32) * 0.0137 + phase).sin())
        .collect();
    Tensor::from_vec(v, (n, c, hw, hw), &Device::Cpu).unwrap()
}

#[test]
fn every_variant_and_modality_gives_four_full_size_maps() {
    for variant in McfgVariant::ALL {
        for modality in [Modality::Rgbd, Modality::Depth, Modality::Rgb] {
            let s = spec(variant, modality, 224);
            let (_vm, net) = build_random(&s, &Device::Cpu).unwrap();
            let x = ramp(1, modality.channels(), 224, 0.3);
            let t0 = Instant::now();
            let out = net.forward_t(&x, false).unwrap();
            println!(
                "{}: eval forward of one 224 frame {:.2} s",
                s.id(),
                t0.elapsed().as_secs_f64()
            );
            for m in maps(&out) {
                assert_eq!(m.dims(), &[1, 1, 224, 224], "{}", s.id());
                let v: Vec<f32> = m.flatten_all().unwrap().to_vec1().unwrap();
                assert!(v.iter().all(|x| x.is_finite()), "{}", s.id());
            }
        }
    }
}

#[test]
fn parameter_counts_match_the_paper_within_5_percent() {
    // (variant, exact count here for RGB-D, paper's ablation table, 3 significant digits)
    let expected = [
        (McfgVariant::Full, 3_149_306, 3_200_000),
        (McfgVariant::I, 2_820_132, 2_930_000),
        (McfgVariant::II, 3_069_988, 3_140_000),
        (McfgVariant::III, 2_899_450, 2_990_000),
    ];
    for (variant, exact, paper) in expected {
        let n = param_count(&spec(variant, Modality::Rgbd, 224)).unwrap();
        let rel = n as f64 / paper as f64 - 1.0;
        println!(
            "{variant}: {n} params ({:+.2}% vs paper {paper})",
            100.0 * rel
        );
        assert_eq!(n, exact, "variant {variant}");
        assert!(rel.abs() < 0.05, "variant {variant}: {n} vs {paper}");
    }
    // Only the first conv sees the input channels: 9x9 kernels, 64 filters.
    let rgbd = param_count(&spec(McfgVariant::Full, Modality::Rgbd, 224)).unwrap();
    let depth = param_count(&spec(McfgVariant::Full, Modality::Depth, 224)).unwrap();
    let rgb = param_count(&spec(McfgVariant::Full, Modality::Rgb, 224)).unwrap();
    assert_eq!(rgbd - depth, 3 * 81 * 64);
    assert_eq!(rgbd - rgb, 81 * 64);
}

#[test]
fn a_frame_gives_the_same_maps_alone_and_inside_a_batch() {
    for variant in [McfgVariant::Full, McfgVariant::I] {
        let s = spec(variant, Modality::Rgbd, 64);
        let (_vm, net) = build_random(&s, &Device::Cpu).unwrap();
        let batch = Tensor::cat(
            &[
                ramp(1, 4, 64, 0.0),
                ramp(1, 4, 64, 1.0),
                ramp(1, 4, 64, 2.0),
                ramp(1, 4, 64, 3.0),
            ],
            0,
        )
        .unwrap();
        let all = net.forward_t(&batch, false).unwrap();
        for i in [0, 2] {
            let alone = net
                .forward_t(&batch.narrow(0, i, 1).unwrap(), false)
                .unwrap();
            let inside = all.frame(i).unwrap();
            for (a, b) in maps(&alone).into_iter().zip(maps(&inside)) {
                let d = graspd::model::max_abs_diff(a, b).unwrap();
                assert!(d < 1e-5, "{variant} frame {i}: max diff {d}");
            }
        }
        // Different frames must give different maps, or the check above is empty.
        let (p0, p1) = (
            all.pos.narrow(0, 0, 1).unwrap(),
            all.pos.narrow(0, 1, 1).unwrap(),
        );
        let d = graspd::model::max_abs_diff(&p0, &p1).unwrap();
        assert!(d > 1e-4, "{variant}: frames 0 and 1 give the same maps");
    }
}

#[test]
fn training_forward_backpropagates_into_every_parameter() {
    for variant in McfgVariant::ALL {
        let s = spec(variant, Modality::Rgbd, 64);
        let varmap = VarMap::new();
        let vb = VarBuilder::from_varmap(&varmap, DType::F32, &Device::Cpu);
        let net = McfgNet::new(vb, &McfgConfig::from_spec(&s)).unwrap();
        let out = net.forward_t(&ramp(2, 4, 64, 0.5), true).unwrap();
        for m in maps(&out) {
            assert_eq!(m.dims(), &[2, 1, 64, 64]);
        }
        let loss = maps(&out)
            .into_iter()
            .map(|m| m.sqr().unwrap().mean_all().unwrap())
            .reduce(|a, b| (a + b).unwrap())
            .unwrap();
        let grads = loss.backward().unwrap();
        let vars: Vec<(String, Var)> = varmap
            .data()
            .lock()
            .unwrap()
            .iter()
            .map(|(k, v)| (k.clone(), v.clone()))
            .collect();
        let mut trainable = 0;
        for (name, var) in &vars {
            if is_buffer(name) {
                continue;
            }
            trainable += 1;
            let g = grads
                .get(var.as_tensor())
                .unwrap_or_else(|| panic!("{variant}: no gradient for {name}"));
            assert_eq!(g.dims(), var.dims(), "{name}");
            let v: Vec<f32> = g.flatten_all().unwrap().to_vec1().unwrap();
            assert!(
                v.iter().all(|x| x.is_finite()),
                "{variant}: non-finite gradient for {name}"
            );
            assert!(
                v.iter().any(|x| *x != 0.0),
                "{variant}: all-zero gradient for {name}"
            );
        }
        assert!(trainable > 20, "{variant}: only {trainable} parameters");
    }
}

#[test]
fn layer_table_accounts_for_every_parameter() {
    for variant in McfgVariant::ALL {
        let s = spec(variant, Modality::Rgbd, 64);
        let (_vm, net) = build_random(&s, &Device::Cpu).unwrap();
        let x = Tensor::zeros((1, 4, 64, 64), DType::F32, &Device::Cpu).unwrap();
        let (out, layers) = with_recorder(|| net.forward_t(&x, false));
        out.unwrap();
        let mut names: Vec<&str> = layers.iter().map(|l| l.name.as_str()).collect();
        names.sort_unstable();
        names.dedup();
        assert_eq!(names.len(), layers.len(), "{variant}: a layer ran twice");
        let table: usize = layers.iter().map(|l| l.params).sum();
        assert_eq!(table, param_count(&s).unwrap(), "{variant}");
        assert_eq!(
            variant.has_msfem(),
            names.iter().any(|n| n.starts_with("msfem.")),
            "{variant}"
        );
        assert_eq!(
            variant.has_cfam(),
            names.iter().any(|n| n.starts_with("cfam.")),
            "{variant}"
        );
    }
}

#[test]
fn state_dict_keys_follow_the_pytorch_layout() {
    let vars = graspd::model::weights::expected_vars(&spec(McfgVariant::Full, Modality::Rgbd, 224))
        .unwrap();
    let want: [(&str, &[usize]); 10] = [
        ("enc1.conv.weight", &[64, 4, 9, 9]),
        ("enc1.bn.running_mean", &[64]),
        ("enc3.conv.weight", &[256, 128, 4, 4]),
        ("msfem.branches.1.dw.weight", &[64, 1, 3, 3]),
        ("msfem.branches.3.conv1x5.weight", &[64, 64, 1, 5]),
        ("msfem.fuse.weight", &[256, 256, 1, 1]),
        ("cfam.reduce_x1.weight", &[16, 64, 1, 1]),
        ("cfam.dilated.2.weight", &[48, 48, 3, 3]),
        ("dec1.conv.weight", &[256, 128, 4, 4]),
        ("pos_output.weight", &[1, 32, 1, 1]),
    ];
    for (k, shape) in want {
        assert_eq!(vars.get(k).map(|v| v.as_slice()), Some(shape), "{k}");
    }
    let plain =
        graspd::model::weights::expected_vars(&spec(McfgVariant::I, Modality::Rgbd, 224)).unwrap();
    assert!(plain
        .keys()
        .all(|k| !k.starts_with("msfem.") && !k.starts_with("cfam.")));
}

#[test]
fn bad_inputs_are_errors_not_panics() {
    let (_vm, net) =
        build_random(&spec(McfgVariant::Full, Modality::Rgbd, 64), &Device::Cpu).unwrap();
    assert!(
        net.forward_t(&ramp(1, 3, 64, 0.0), false).is_err(),
        "wrong channel count"
    );
    let odd = Tensor::zeros((1, 4, 66, 66), DType::F32, &Device::Cpu).unwrap();
    assert!(
        net.forward_t(&odd, false).is_err(),
        "side not divisible by 4"
    );
    let tiny = Tensor::zeros((1, 4, 16, 16), DType::F32, &Device::Cpu).unwrap();
    assert!(
        net.forward_t(&tiny, false).is_err(),
        "bottleneck too small for the 1/8 group"
    );
    // 40 is allowed by the spec (divisible by 8): the bottleneck of 10 pools unevenly.
    let (_vm, net40) =
        build_random(&spec(McfgVariant::Full, Modality::Rgbd, 40), &Device::Cpu).unwrap();
    let out = net40.forward_t(&ramp(1, 4, 40, 0.0), false).unwrap();
    assert_eq!(out.pos.dims(), &[1, 1, 40, 40]);
}
