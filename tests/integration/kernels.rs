//! The CPU kernels against candle's stock ops (PyTorch semantics): forward
//! and the gradients of input, weight and bias, on odd shapes, batch 1 and 8,
//! every stride / padding / dilation / group combination the networks use.

use candle_core::{Device, Tensor, Var};
use graspd::kernels::{self, Act, Affine, ConvParams, ConvTParams, Prepared};

/// Deterministic values in [-1, 1) (a 64-bit LCG; no rand dependency).
fn rand(shape: &[usize], seed: u64) -> Tensor {
    let n: usize = shape.iter().product();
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

/// Largest difference relative to the reference's magnitude (at least 1).
fn rel_diff(a: &Tensor, b: &Tensor) -> f32 {
    assert_eq!(a.dims(), b.dims());
    let a: Vec<f32> = a.flatten_all().unwrap().to_vec1().unwrap();
    let b: Vec<f32> = b.flatten_all().unwrap().to_vec1().unwrap();
    let scale = b.iter().fold(1f32, |m, v| m.max(v.abs()));
    a.iter()
        .zip(&b)
        .fold(0f32, |m, (x, y)| m.max((x - y).abs()))
        / scale
}

type Forward<'a> = &'a dyn Fn(&Tensor, &Tensor, &Tensor) -> candle_core::Result<Tensor>;

/// Forward and all three gradients of `ours` against `theirs` under a random
/// linear loss; returns the worst relative difference.
fn compare(
    x: &[usize],
    w: &[usize],
    cout: usize,
    ours: Forward,
    theirs: Forward,
    seed: u64,
) -> f32 {
    let xv = Var::from_tensor(&rand(x, seed)).unwrap();
    let wv = Var::from_tensor(&rand(w, seed + 1)).unwrap();
    let mut worst = 0f32;
    let run = |f: Forward, bv: &Var| {
        let y = f(xv.as_tensor(), wv.as_tensor(), bv.as_tensor()).unwrap();
        let r = rand(y.dims(), seed + 7);
        let grads = (&y * &r).unwrap().sum_all().unwrap().backward().unwrap();
        let g = |v: &Var| grads.get(v.as_tensor()).expect("gradient missing").clone();
        (y, g(&xv), g(&wv), g(bv))
    };
    let bv = Var::from_tensor(&rand(&[cout], seed + 2)).unwrap();
    let (y1, gx1, gw1, gb1) = run(ours, &bv);
    let (y2, gx2, gw2, gb2) = run(theirs, &bv);
    for (name, a, b) in [
        ("y", &y1, &y2),
        ("dx", &gx1, &gx2),
        ("dw", &gw1, &gw2),
        ("db", &gb1, &gb2),
    ] {
        let d = rel_diff(a, b);
        assert!(
            d < 1e-4,
            "{name}: relative difference {d} (x {x:?}, w {w:?})"
        );
        worst = worst.max(d);
    }
    worst
}

fn conv_case(
    n: usize,
    (c, h, wd): (usize, usize, usize),
    (o, kh, kw): (usize, usize, usize),
    p: ConvParams,
    groups: usize,
) {
    let ours = move |x: &Tensor, w: &Tensor, b: &Tensor| kernels::conv2d(x, w, Some(b), &p, groups);
    let theirs = move |x: &Tensor, w: &Tensor, b: &Tensor| {
        let y = kernels::stock_conv2d(x, w, None, &p, groups)?;
        y.broadcast_add(&b.reshape((1, (), 1, 1))?)
    };
    let d = compare(
        &[n, c, h, wd],
        &[o, c / groups, kh, kw],
        o,
        &ours,
        &theirs,
        (n * 31 + c * 7 + kh) as u64,
    );
    println!("conv n{n} c{c} {h}x{wd} -> o{o} {kh}x{kw} {p:?} g{groups}: {d:.2e}");
}

fn cp(stride: usize, padding: (usize, usize), dilation: usize) -> ConvParams {
    ConvParams {
        stride,
        padding,
        dilation,
    }
}

#[test]
fn conv2d_matches_candle_forward_and_gradients() {
    for n in [1, 8] {
        // MCFG-Net / GR-ConvNet: 9x9 same, 4x4/s2, 3x3 same, 1x1, 2x2 heads.
        conv_case(n, (4, 17, 19), (6, 9, 9), cp(1, (4, 4), 1), 1);
        conv_case(n, (6, 15, 17), (10, 4, 4), cp(2, (1, 1), 1), 1);
        conv_case(n, (5, 11, 13), (7, 3, 3), cp(1, (1, 1), 1), 1);
        conv_case(n, (9, 7, 10), (3, 1, 1), cp(1, (0, 0), 1), 1);
        conv_case(n, (5, 9, 8), (4, 2, 2), cp(1, (0, 0), 1), 1);
    }
    // Wider than one channel chunk of the tile kernel (64): 40 channels at
    // stride 2 are 160 engine channels (64 + 64 + 32), 70 at stride 1 are 64 + 6.
    conv_case(1, (40, 9, 11), (12, 4, 4), cp(2, (1, 1), 1), 1);
    conv_case(2, (70, 7, 6), (9, 3, 3), cp(1, (1, 1), 1), 1);
    // CFAM's dilated 3x3s, GG-CNN2's dilated 5x5s and 11x11.
    for d in [2, 3] {
        conv_case(2, (6, 13, 12), (6, 3, 3), cp(1, (d, d), d), 1);
    }
    conv_case(1, (3, 21, 20), (5, 5, 5), cp(1, (4, 4), 2), 1);
    conv_case(1, (3, 35, 33), (4, 5, 5), cp(1, (8, 8), 4), 1);
    conv_case(1, (1, 23, 25), (4, 11, 11), cp(1, (5, 5), 1), 1);
    // MSFEM's asymmetric pair (per-axis padding) and depthwise 3x3.
    conv_case(3, (8, 7, 9), (8, 1, 5), cp(1, (0, 2), 1), 1);
    conv_case(3, (8, 9, 7), (8, 5, 1), cp(1, (2, 0), 1), 1);
    conv_case(2, (8, 7, 6), (8, 3, 3), cp(1, (1, 1), 1), 8);
    conv_case(1, (8, 5, 5), (8, 3, 3), cp(1, (2, 1), 2), 8);
    // GG-CNN's strided encoder: 9x9/s3, 5x5/s2, 3x3/s2 (odd sizes leave a remainder;
    // the same one on both axes, since candle's own conv backward assumes that).
    conv_case(2, (1, 25, 28), (4, 9, 9), cp(3, (3, 3), 1), 1);
    conv_case(2, (4, 13, 15), (3, 5, 5), cp(2, (2, 2), 1), 1);
    conv_case(2, (3, 7, 9), (4, 3, 3), cp(2, (1, 1), 1), 1);
    // Grouped (not depthwise) takes the stock path; still goes through the dispatcher.
    conv_case(1, (6, 7, 7), (4, 3, 3), cp(1, (1, 1), 1), 2);
}

fn convt_case(n: usize, (c, h, wd): (usize, usize, usize), (o, k): (usize, usize), p: ConvTParams) {
    let ours =
        move |x: &Tensor, w: &Tensor, b: &Tensor| kernels::conv_transpose2d(x, w, Some(b), &p);
    let theirs = move |x: &Tensor, w: &Tensor, b: &Tensor| {
        let y = kernels::stock_conv_transpose2d(x, w, None, &p)?;
        y.broadcast_add(&b.reshape((1, (), 1, 1))?)
    };
    let d = compare(
        &[n, c, h, wd],
        &[c, o, k, k],
        o,
        &ours,
        &theirs,
        (n * 13 + c * 5 + k) as u64,
    );
    println!("convT n{n} c{c} {h}x{wd} -> o{o} k{k} {p:?}: {d:.2e}");
}

fn tp(stride: usize, padding: usize, output_padding: usize, dilation: usize) -> ConvTParams {
    ConvTParams {
        stride,
        padding: (padding, padding),
        output_padding: (output_padding, output_padding),
        dilation,
    }
}

#[test]
fn conv_transpose2d_matches_candle_forward_and_gradients() {
    for n in [1, 8] {
        // MCFG-Net decoder: 4x4/s2 p1, 9x9/s1 p4.
        convt_case(n, (6, 7, 9), (5, 4), tp(2, 1, 0, 1));
        convt_case(n, (5, 13, 11), (3, 9), tp(1, 4, 0, 1));
    }
    // GR-ConvNet3: 4x4/s2 p1 op1, 4x4/s2 p2 op1.
    convt_case(2, (8, 6, 7), (4, 4), tp(2, 1, 1, 1));
    convt_case(2, (4, 11, 10), (3, 4), tp(2, 2, 1, 1));
    // GG-CNN: 3x3/s2 p1 op1, 5x5/s2 p2 op1, 9x9/s3 p3 op1.
    convt_case(1, (5, 5, 6), (4, 3), tp(2, 1, 1, 1));
    convt_case(1, (4, 9, 8), (5, 5), tp(2, 2, 1, 1));
    convt_case(1, (3, 8, 9), (2, 9), tp(3, 3, 1, 1));
    // Stride 1 with dilation and with padding beyond the kernel's reach.
    convt_case(1, (3, 8, 7), (4, 3), tp(1, 1, 0, 2));
    convt_case(1, (3, 10, 9), (4, 3), tp(1, 2, 0, 1));
}

#[test]
fn gelu_matches_candle_forward_and_backward() {
    let x = Var::from_tensor(&(rand(&[3, 5, 37, 41], 11) * 6.0).unwrap()).unwrap();
    let ours = kernels::gelu(x.as_tensor()).unwrap();
    let theirs = x.as_tensor().gelu().unwrap();
    assert!(
        rel_diff(&ours, &theirs) < 1e-6,
        "{}",
        rel_diff(&ours, &theirs)
    );
    let r = rand(ours.dims(), 12);
    let g1 = (&ours * &r).unwrap().sum_all().unwrap().backward().unwrap();
    let g2 = (&theirs * &r)
        .unwrap()
        .sum_all()
        .unwrap()
        .backward()
        .unwrap();
    let d = rel_diff(g1.get(&x).unwrap(), g2.get(&x).unwrap());
    assert!(d < 1e-5, "gelu grad {d}");
}

/// Eval-mode BatchNorm with non-trivial statistics, from a tensor map.
fn bn(c: usize, seed: u64) -> candle_nn::BatchNorm {
    let mean = rand(&[c], seed);
    let var = (rand(&[c], seed + 1).abs().unwrap() + 0.5).unwrap();
    let gamma = (rand(&[c], seed + 2) + 1.5).unwrap();
    let beta = rand(&[c], seed + 3);
    candle_nn::BatchNorm::new(c, mean, var, gamma, beta, 1e-5).unwrap()
}

#[test]
fn fused_conv_bn_act_residual_matches_unfused() {
    use candle_core::ModuleT;
    let gelu = |t: &Tensor| t.gelu();
    let relu = |t: &Tensor| t.relu();
    for (n, act) in [(1, Act::Gelu), (3, Act::Relu), (2, Act::None)] {
        let f: &dyn Fn(&Tensor) -> candle_core::Result<Tensor> = match act {
            Act::Gelu => &gelu,
            Act::Relu => &relu,
            Act::None => &|t: &Tensor| Ok(t.clone()),
        };
        // conv 3x3 + BN + act + residual
        let x = rand(&[n, 6, 11, 13], 40);
        let w = rand(&[6, 6, 3, 3], 41);
        let b = rand(&[6], 42);
        let norm = bn(6, 43);
        let p = cp(1, (1, 1), 1);
        let prep = Prepared::conv(&w, Some(&b), p, Some(&Affine::from_bn(&norm).unwrap()))
            .unwrap()
            .unwrap();
        let ours = prep.forward(&x, act, Some(&x)).unwrap();
        let y = kernels::stock_conv2d(&x, &w, Some(&b), &p, 1).unwrap();
        let theirs = (f(&norm.forward_t(&y, false).unwrap()).unwrap() + &x).unwrap();
        let d = rel_diff(&ours, &theirs);
        assert!(d < 1e-5, "fused conv {act:?}: {d}");
        // strided transposed conv + BN + act
        let w = rand(&[6, 5, 4, 4], 44);
        let b = rand(&[5], 45);
        let norm = bn(5, 46);
        let q = tp(2, 1, 0, 1);
        let prep = Prepared::conv_t(&w, Some(&b), q, Some(&Affine::from_bn(&norm).unwrap()))
            .unwrap()
            .unwrap();
        let ours = prep.forward(&x, act, None).unwrap();
        let y = kernels::stock_conv_transpose2d(&x, &w, Some(&b), &q).unwrap();
        let theirs = f(&norm.forward_t(&y, false).unwrap()).unwrap();
        let d = rel_diff(&ours, &theirs);
        assert!(d < 1e-5, "fused convT {act:?}: {d}");
    }
}

/// The Winograd path (stride-1 9x9 layers of at least 64 channel pairs, 3x3
/// layers of at least 128 x 128 where the AVX-512 tile kernel runs and of
/// 64 x 64 elsewhere) against candle's stock ops, with BN, activation and a
/// residual fused, on sizes that are not multiples of the 3x3 tile; narrower
/// 3x3 layers stay on the direct engine.
#[test]
fn winograd_layers_match_stock_convs() {
    use candle_core::ModuleT;
    let cases = [
        // (n, cin, cout, k, pad, h, w, transposed)
        (1, 64, 32, 9, 4, 20, 17, true),
        (3, 33, 32, 9, 4, 10, 14, false),
        (2, 32, 40, 9, 0, 13, 12, false),
        // Narrow 9x9 layers (GR-ConvNet3's conv1 and ch16 conv6 shapes).
        (2, 4, 16, 9, 4, 17, 19, false),
        (1, 16, 16, 9, 4, 15, 13, true),
        (1, 64, 64, 3, 1, 13, 11, true),
        (1, 64, 48, 3, 1, 12, 10, false),
        // 3x3 on Winograd: several tile chunks per image (the second case has
        // 2 x 19 x 13 tiles), partial tile rows, and no padding.
        (2, 128, 136, 3, 1, 56, 37, false),
        (1, 256, 128, 3, 1, 20, 23, true),
        (1, 130, 129, 3, 0, 11, 9, false),
    ];
    for (i, (n, cin, cout, k, pad, h, w, transposed)) in cases.into_iter().enumerate() {
        let seed = 60 + 10 * i as u64;
        let x = rand(&[n, cin, h, w], seed);
        let b = rand(&[cout], seed + 2);
        let norm = bn(cout, seed + 3);
        let affine = Affine::from_bn(&norm).unwrap();
        let (prep, y) = if transposed {
            let wt = rand(&[cin, cout, k, k], seed + 1);
            let q = tp(1, pad, 0, 1);
            let prep = Prepared::conv_t(&wt, Some(&b), q, Some(&affine))
                .unwrap()
                .unwrap();
            (
                prep,
                kernels::stock_conv_transpose2d(&x, &wt, Some(&b), &q).unwrap(),
            )
        } else {
            let wt = rand(&[cout, cin, k, k], seed + 1);
            let p = cp(1, (pad, pad), 1);
            let prep = Prepared::conv(&wt, Some(&b), p, Some(&affine))
                .unwrap()
                .unwrap();
            (
                prep,
                kernels::stock_conv2d(&x, &wt, Some(&b), &p, 1).unwrap(),
            )
        };
        let avx512_tiles = cfg!(target_arch = "x86_64")
            && std::env::var("GRASPD_KERNELS").map_or(true, |v| v != "gemm")
            && avx512f();
        let min_3x3 = if avx512_tiles { 128 * 128 } else { 64 * 64 };
        let wide = k == 9 || cin * cout >= min_3x3;
        let wino = wide && std::env::var("GRASPD_WINOGRAD").map_or(true, |v| v != "off");
        assert_eq!(
            format!("{prep:?}").contains("winograd"),
            wino,
            "case {i}: {prep:?}"
        );
        let bn_y = norm.forward_t(&y, false).unwrap();
        let res = rand(bn_y.dims(), seed + 4);
        let ours = prep.forward(&x, Act::Gelu, Some(&res)).unwrap();
        let theirs = (bn_y.gelu().unwrap() + &res).unwrap();
        let d = rel_diff(&ours, &theirs);
        assert!(d < 1e-5, "case {i} (k {k}, transposed {transposed}): {d}");
    }
}

fn avx512f() -> bool {
    #[cfg(target_arch = "x86_64")]
    return std::arch::is_x86_feature_detected!("avx512f");
    #[cfg(not(target_arch = "x86_64"))]
    false
}

/// candle-nn's train-mode BatchNorm (the reference) with the given affine parameters.
fn stock_bn_train(
    x: &Tensor,
    gamma: &Tensor,
    beta: &Tensor,
) -> candle_core::Result<(Tensor, Tensor, Tensor)> {
    let c = gamma.dim(0)?;
    let bn = candle_nn::BatchNorm::new(
        c,
        Tensor::zeros(c, candle_core::DType::F32, &Device::Cpu)?,
        Tensor::ones(c, candle_core::DType::F32, &Device::Cpu)?,
        gamma.clone(),
        beta.clone(),
        1e-5,
    )?;
    let y = bn.forward_train(x)?;
    Ok((y, bn.running_mean().clone(), bn.running_var().clone()))
}

#[test]
fn batch_norm_train_matches_candle_forward_gradients_and_running_stats() {
    use candle_core::ModuleT;
    // The activation fused into the op against the BatchNorm followed by
    // candle's own ReLU or GELU (tanh) and their gradients.
    for act in [Act::None, Act::Relu, Act::Gelu] {
        let ours = |x: &Tensor, g: &Tensor, b: &Tensor| {
            kernels::batch_norm_train(x, g, b, 1e-5, act).map(|(y, _)| y)
        };
        let theirs = |x: &Tensor, g: &Tensor, b: &Tensor| {
            let (y, ..) = stock_bn_train(x, g, b)?;
            match act {
                Act::None => Ok(y),
                Act::Relu => y.relu(),
                Act::Gelu => y.gelu(),
            }
        };
        // Odd planes, batch 1 and 8, a one-pixel plane, and an offset mean (the
        // two-pass variance must not lose it to cancellation).
        for (i, shape) in [[1, 5, 7, 9], [8, 3, 13, 11], [2, 16, 28, 28], [8, 4, 1, 1]]
            .iter()
            .enumerate()
        {
            let c = shape[1];
            let worst = compare(shape, &[c], c, &ours, &theirs, 90 + i as u64 * 10);
            println!("batch norm + {act:?} {shape:?}: worst relative difference {worst:.2e}");
        }
    }

    // The layer: running statistics after two train-mode steps, as candle-nn's.
    let varmap = candle_nn::VarMap::new();
    let vb = candle_nn::VarBuilder::from_varmap(&varmap, candle_core::DType::F32, &Device::Cpu);
    let layer = graspd::model::layers::BatchNorm2d::new(vb, 6).unwrap();
    let gamma = (rand(&[6], 3) + 1.5).unwrap();
    let beta = rand(&[6], 4);
    for (name, v) in varmap.data().lock().unwrap().iter() {
        let t = match name.as_str() {
            "weight" => gamma.clone(),
            "bias" => beta.clone(),
            _ => continue,
        };
        v.set(&t).unwrap();
    }
    let reference = candle_nn::BatchNorm::new(
        6,
        Tensor::zeros(6, candle_core::DType::F32, &Device::Cpu).unwrap(),
        Tensor::ones(6, candle_core::DType::F32, &Device::Cpu).unwrap(),
        gamma,
        beta,
        1e-5,
    )
    .unwrap();
    for step in 0..2u64 {
        let x = ((rand(&[3, 6, 9, 10], 200 + step) * 3.0).unwrap() + 5.0).unwrap();
        let y1 = layer.forward_t(&x, true).unwrap();
        let y2 = reference.forward_train(&x).unwrap();
        assert!(rel_diff(&y1, &y2) < 1e-5, "y step {step}");
    }
    let inner = layer.inner();
    let dm = rel_diff(inner.running_mean(), reference.running_mean());
    let dv = rel_diff(inner.running_var(), reference.running_var());
    assert!(
        dm < 1e-6 && dv < 1e-6,
        "running mean {dm}, running var {dv}"
    );
    // Eval mode uses the updated statistics.
    let x = rand(&[2, 6, 5, 5], 300);
    let e = rel_diff(
        &layer.forward_t(&x, false).unwrap(),
        &reference.forward_t(&x, false).unwrap(),
    );
    assert!(e < 1e-5, "eval after training {e}");
}

#[test]
fn batch_norm_layer_forward_act_trains_like_bn_then_activation() {
    use candle_core::ModuleT;
    // The layer's fused train path (one op) against the same layer's
    // BatchNorm followed by the activation as its own op.
    let varmap = candle_nn::VarMap::new();
    let vb = candle_nn::VarBuilder::from_varmap(&varmap, candle_core::DType::F32, &Device::Cpu);
    let layer = graspd::model::layers::BatchNorm2d::new(vb, 5).unwrap();
    for (act, seed) in [(Act::Relu, 500), (Act::Gelu, 600)] {
        let x = Var::from_tensor(&rand(&[2, 5, 6, 7], seed)).unwrap();
        let r = rand(&[2, 5, 6, 7], seed + 1);
        let fused = layer.forward_act(x.as_tensor(), true, act).unwrap();
        let bn = layer.forward_t(x.as_tensor(), true).unwrap();
        let split = match act {
            Act::Relu => bn.relu().unwrap(),
            _ => graspd::model::layers::gelu_tanh(&bn).unwrap(),
        };
        assert!(rel_diff(&fused, &split) < 1e-6, "{act:?} forward");
        let grad = |y: &Tensor| {
            let g = (y * &r).unwrap().sum_all().unwrap().backward().unwrap();
            g.get(x.as_tensor()).unwrap().clone()
        };
        let d = rel_diff(&grad(&fused), &grad(&split));
        assert!(d < 1e-5, "{act:?} input gradient: {d}");
    }
}

#[test]
fn frozen_batch_norm_trains_the_eval_map_and_keeps_its_statistics() {
    use candle_core::ModuleT;
    use graspd::model::layers::{with_frozen_statistics, BatchNorm2d};
    let varmap = candle_nn::VarMap::new();
    let vb = candle_nn::VarBuilder::from_varmap(&varmap, candle_core::DType::F32, &Device::Cpu);
    let layer = BatchNorm2d::new(vb, 5).unwrap();
    // Statistics and affine parameters far from the initial 0 / 1, so that
    // batch statistics and running statistics give different outputs.
    let set = |name: &str, t: Tensor| {
        let vars = varmap.data().lock().unwrap();
        vars[name].set(&t).unwrap();
    };
    set("running_mean", (rand(&[5], 801) * 3.0).unwrap());
    set(
        "running_var",
        (rand(&[5], 802).abs().unwrap() + 0.5).unwrap(),
    );
    set("weight", rand(&[5], 803));
    set("bias", rand(&[5], 804));
    let before: Vec<Vec<f32>> = ["running_mean", "running_var"]
        .iter()
        .map(|n| layer_stat(&varmap, n))
        .collect();
    let x = Var::from_tensor(&rand(&[2, 5, 6, 7], 805)).unwrap();
    let r = rand(&[2, 5, 6, 7], 806);
    let frozen =
        with_frozen_statistics(|| layer.forward_act(x.as_tensor(), true, Act::Relu)).unwrap();
    let eval = layer.forward_act(x.as_tensor(), false, Act::Relu).unwrap();
    assert!(
        rel_diff(&frozen, &eval) < 1e-6,
        "frozen train mode is not the eval map"
    );
    let batch = layer
        .forward_t(x.as_tensor(), true)
        .unwrap()
        .relu()
        .unwrap();
    assert!(
        rel_diff(&batch, &eval) > 1e-2,
        "the test statistics do not matter"
    );
    // `[n, c]` takes the candle-op path (the kernels serve `[n, c, h, w]`).
    let flat = rand(&[3, 5], 807);
    let frozen_flat = with_frozen_statistics(|| layer.forward_t(&flat, true)).unwrap();
    let eval_flat = layer.forward_t(&flat, false).unwrap();
    assert!(rel_diff(&frozen_flat, &eval_flat) < 1e-6, "candle-op path");
    // Only the plain train-mode call above moved the statistics; restore
    // them and check that a frozen forward and backward leave them alone.
    set(
        "running_mean",
        Tensor::new(before[0].as_slice(), &Device::Cpu).unwrap(),
    );
    set(
        "running_var",
        Tensor::new(before[1].as_slice(), &Device::Cpu).unwrap(),
    );
    let grads = with_frozen_statistics(|| {
        let y = layer.forward_act(x.as_tensor(), true, Act::Relu).unwrap();
        (y * &r).unwrap().sum_all().unwrap().backward().unwrap()
    });
    for (n, b) in ["running_mean", "running_var"].iter().zip(&before) {
        assert_eq!(&layer_stat(&varmap, n), b, "{n} changed");
        let t = varmap.data().lock().unwrap()[*n].as_tensor().clone();
        assert!(grads.get(&t).is_none(), "{n} got a gradient");
    }
    // gamma, beta and the input get the eval map's gradients: by hand,
    // y = relu(x * s + t) with s = gamma / sqrt(var + eps), t = beta - mean * s.
    let vars = varmap.data().lock().unwrap();
    let gamma = vars["weight"].as_tensor().clone();
    let beta = vars["bias"].as_tensor().clone();
    drop(vars);
    let dev = &Device::Cpu;
    let mean = Tensor::new(before[0].as_slice(), dev)
        .unwrap()
        .reshape((1, 5, 1, 1))
        .unwrap();
    let std = (Tensor::new(before[1].as_slice(), dev).unwrap() + 1e-5)
        .unwrap()
        .sqrt()
        .unwrap();
    let std = std.reshape((1, 5, 1, 1)).unwrap();
    let xhat = x
        .as_tensor()
        .broadcast_sub(&mean)
        .unwrap()
        .broadcast_div(&std)
        .unwrap();
    let s4 = gamma.reshape((1, 5, 1, 1)).unwrap().div(&std).unwrap();
    let on = eval
        .gt(0f64)
        .unwrap()
        .to_dtype(candle_core::DType::F32)
        .unwrap();
    let dy = (&r * &on).unwrap();
    let dx = dy.broadcast_mul(&s4).unwrap();
    assert!(
        rel_diff(grads.get(x.as_tensor()).unwrap(), &dx) < 1e-5,
        "input gradient"
    );
    let dbeta = dy.sum((0, 2, 3)).unwrap();
    assert!(
        rel_diff(grads.get(&beta).unwrap(), &dbeta) < 1e-5,
        "beta gradient"
    );
    let dgamma = (dy * xhat).unwrap().sum((0, 2, 3)).unwrap();
    assert!(
        rel_diff(grads.get(&gamma).unwrap(), &dgamma) < 1e-5,
        "gamma gradient"
    );
}

fn layer_stat(varmap: &candle_nn::VarMap, name: &str) -> Vec<f32> {
    varmap.data().lock().unwrap()[name]
        .as_tensor()
        .to_vec1()
        .unwrap()
}

#[test]
fn conv_on_a_plain_input_leaves_it_without_a_gradient() {
    // A network's first conv: its input is data, so no adjoint conv runs for
    // it, and the weight and bias gradients are those of a tracked input.
    let p = cp(1, (4, 4), 1);
    let w = Var::from_tensor(&rand(&[6, 4, 9, 9], 701)).unwrap();
    let b = Var::from_tensor(&rand(&[6], 702)).unwrap();
    let data = rand(&[2, 4, 20, 18], 703);
    let r = rand(&[2, 6, 20, 18], 704);
    let run = |x: &Tensor| {
        let y = kernels::conv2d(x, w.as_tensor(), Some(b.as_tensor()), &p, 1).unwrap();
        (&y * &r).unwrap().sum_all().unwrap().backward().unwrap()
    };
    let plain = run(&data);
    let xv = Var::from_tensor(&data).unwrap();
    let tracked = run(xv.as_tensor());
    assert!(plain.get(&data).is_none(), "a plain input got a gradient");
    assert!(tracked.get(xv.as_tensor()).is_some());
    for v in [&w, &b] {
        let d = rel_diff(
            plain.get(v.as_tensor()).unwrap(),
            tracked.get(v.as_tensor()).unwrap(),
        );
        assert_eq!(d, 0.0);
    }
}

#[test]
fn cfam_gate_ops_train_like_the_composed_candle_ops() {
    use graspd::model::layers::amax_keepdim;
    // s with exact ties across channels at some pixels (as after resizing),
    // so the channel maximum's even split among ties is exercised.
    let (n, c, h, w) = (2, 5, 6, 7);
    let base = rand(&[n, c, h, w], 801);
    let tied = base.narrow(1, 0, 1).unwrap().repeat((1, 2, 1, 1)).unwrap();
    let s0 = Tensor::cat(&[&tied, &base.narrow(1, 2, c - 2).unwrap()], 1).unwrap();
    let s = Var::from_tensor(&s0).unwrap();
    let f = Var::from_tensor(&rand(&[n, c, h, w], 802)).unwrap();
    let sp = Var::from_tensor(&rand(&[n, 1, h, w], 803)).unwrap();
    let ch = Var::from_tensor(&rand(&[n, c], 804)).unwrap();
    let r_pool = rand(&[n, 2, h, w], 805);
    let r_out = rand(&[n, c, h, w], 806);
    let run = |fused: bool| {
        let pooled = if fused {
            kernels::channel_mean_max(s.as_tensor()).unwrap()
        } else {
            kernels::cat_channels(&[
                &s.as_tensor().mean_keepdim(1).unwrap(),
                &amax_keepdim(s.as_tensor(), 1).unwrap(),
            ])
            .unwrap()
        };
        let g = if fused {
            kernels::apply_gates_train(s.as_tensor(), f.as_tensor(), sp.as_tensor(), ch.as_tensor())
                .unwrap()
        } else {
            let fs = s.as_tensor().broadcast_mul(sp.as_tensor()).unwrap();
            let fc = f
                .as_tensor()
                .broadcast_mul(&ch.as_tensor().reshape((n, c, 1, 1)).unwrap())
                .unwrap();
            (fs + fc).unwrap()
        };
        let loss = ((&pooled * &r_pool).unwrap().sum_all().unwrap()
            + (&g * &r_out).unwrap().sum_all().unwrap())
        .unwrap();
        let grads = loss.backward().unwrap();
        let get = |v: &Var| grads.get(v.as_tensor()).unwrap().clone();
        (pooled, g, [get(&s), get(&f), get(&sp), get(&ch)])
    };
    let (p1, g1, d1) = run(true);
    let (p2, g2, d2) = run(false);
    assert!(rel_diff(&p1, &p2) < 1e-6, "pooled");
    assert!(rel_diff(&g1, &g2) < 1e-6, "gated sum");
    for (name, a, b) in [
        ("ds", 0, 0),
        ("df", 1, 1),
        ("dspatial", 2, 2),
        ("dchannel", 3, 3),
    ] {
        let d = rel_diff(&d1[a], &d2[b]);
        assert!(d < 1e-5, "{name}: {d}");
    }
}
