//! Hand-run timing of the CPU kernels (not a test, not `graspd bench`):
//!
//!   cargo run --release --example kernel_bench -- net mcfg|gr16|gr32 BATCH REPS
//!   cargo run --release --example kernel_bench -- layers BATCH REPS
//!
//! `net` prints the best eval forward of a randomly initialised network in
//! ms per frame; `layers` times each conv shape of MCFG-Net (full, RGB-D,
//! 224) as the fused eval op. `GRASPD_KERNELS=stock` runs candle's own ops.
//! The best of REPS runs is reported: the machine is shared.

// As in the graspd binary (src/main.rs).
#[global_allocator]
static GLOBAL: mimalloc::MiMalloc = mimalloc::MiMalloc;

use std::time::Instant;

use candle_core::{DType, Device, Tensor};
use candle_nn::VarBuilder;
use graspd::kernels::{Act, ConvParams, ConvTParams, Prepared};
use graspd::model::weights::build_random;
use graspd::model::{build, Arch, ModelSpec};

/// CPU time of the whole process (all threads) in ms, from /proc (10 ms ticks).
fn cpu_ms() -> f64 {
    let stat = std::fs::read_to_string("/proc/self/stat").unwrap_or_default();
    // Fields after the ")" that closes the command name: utime is the 12th, stime the 13th.
    let rest = stat.rsplit(')').next().unwrap_or("");
    // Fields after the ")" that closes the command name, from field 3 (state):
    // utime is field 14, stime field 15.
    let f: Vec<&str> = rest.split_whitespace().collect();
    let num = |i: usize| {
        f.get(i)
            .and_then(|v| v.parse::<f64>().ok())
            .unwrap_or(f64::NAN)
    };
    (num(11) + num(12)) * 10.0
}

/// Best wall time of `reps` runs, and the mean CPU time per run divided by
/// the thread count (what the wall time would be on otherwise idle cores).
fn best_ms(reps: usize, mut f: impl FnMut()) -> (f64, f64) {
    f();
    let c0 = cpu_ms();
    let best = (0..reps)
        .map(|_| {
            let t = Instant::now();
            f();
            t.elapsed().as_secs_f64() * 1e3
        })
        .fold(f64::INFINITY, f64::min);
    let cpu = (cpu_ms() - c0) / reps as f64 / graspd::kernels::num_threads() as f64;
    (best, cpu)
}

fn net(which: &str, batch: usize, reps: usize) {
    let mut spec = ModelSpec::preset(match which {
        "mcfg" => Arch::McfgNet,
        _ => Arch::GrConvNet3,
    });
    if which == "gr32" {
        spec.channel_size = 32;
    }
    let dev = Device::Cpu;
    let (vm, _) = build_random(&spec, &dev).unwrap();
    // Plain tensors, as a loaded weights file gives (variables are refolded per call).
    let tensors = graspd::model::weights::constants_of(&vm).unwrap();
    let net = build(&spec, VarBuilder::from_tensors(tensors, DType::F32, &dev)).unwrap();
    let x = Tensor::randn(0f32, 1.0, (batch, spec.in_channels(), 224, 224), &dev).unwrap();
    let (ms, cpu) = best_ms(reps, || {
        net.forward_t(&x, false).unwrap();
    });
    println!(
        "{} batch {batch}: {:.1} ms/frame wall (best of {reps}), {:.1} ms/frame cpu/threads ({} threads)",
        spec.id(),
        ms / batch as f64,
        cpu / batch as f64,
        graspd::kernels::num_threads()
    );
}

fn layers(batch: usize, reps: usize) {
    let dev = Device::Cpu;
    let r = |s: &[usize]| Tensor::randn(0f32, 0.1, s, &dev).unwrap();
    // `KB_ONLY=name` times that layer alone (for profiling one shape).
    let only = std::env::var("KB_ONLY").ok();
    let skip = |n: &str| only.as_deref().is_some_and(|o| o != n);
    let conv = |n: &str, c, o, k: (usize, usize), s, p: (usize, usize), d, hw: usize| {
        if skip(n) {
            return;
        }
        // "cfam sum" is CFAM's three dilated 3x3 convs as one 7x7 whose
        // other taps are zero (what `forward_summed` packs): 25 live taps.
        let mut w = r(&[o, c, k.0, k.1]);
        if n == "cfam sum" {
            let live = |a: usize, b: usize| a == 3 || b == 3 || a.abs_diff(3) == b.abs_diff(3);
            let mask: Vec<f32> = (0..49).map(|t| live(t / 7, t % 7) as u8 as f32).collect();
            let mask = Tensor::from_vec(mask, (1, 1, 7, 7), &dev).unwrap();
            w = w.broadcast_mul(&mask).unwrap();
        }
        let prep = Prepared::conv(
            &w,
            Some(&r(&[o])),
            ConvParams {
                stride: s,
                padding: p,
                dilation: d,
            },
            None,
        )
        .unwrap()
        .unwrap();
        let x = r(&[batch, c, hw, hw]);
        let (ms, cpu) = best_ms(reps, || {
            prep.forward(&x, Act::Gelu, None).unwrap();
        });
        let (ho, wo) = (
            (hw + 2 * p.0 - d * (k.0 - 1) - 1) / s + 1,
            (hw + 2 * p.1 - d * (k.1 - 1) - 1) / s + 1,
        );
        let taps = if n == "cfam sum" { 25 } else { k.0 * k.1 };
        let gf = 2.0 * (batch * o * c * taps * ho * wo) as f64 / 1e9;
        println!(
            "{n:<12} {:7.2} ms/frame wall {:7.2} cpu/thr {:6.1} GFLOP/s (cpu)",
            ms / batch as f64,
            cpu / batch as f64,
            gf / cpu * 1e3
        );
    };
    let convt = |n: &str, c, o, k, s, p, hw: usize| {
        if skip(n) {
            return;
        }
        let prep = Prepared::conv_t(
            &r(&[c, o, k, k]),
            Some(&r(&[o])),
            ConvTParams {
                stride: s,
                padding: (p, p),
                output_padding: (0, 0),
                dilation: 1,
            },
            None,
        )
        .unwrap()
        .unwrap();
        let x = r(&[batch, c, hw, hw]);
        let (ms, cpu) = best_ms(reps, || {
            prep.forward(&x, Act::Gelu, None).unwrap();
        });
        let gf = 2.0 * (batch * o * c * k * k * hw * hw) as f64 / 1e9;
        println!(
            "{n:<12} {:7.2} ms/frame wall {:7.2} cpu/thr {:6.1} GFLOP/s (cpu)",
            ms / batch as f64,
            cpu / batch as f64,
            gf / cpu * 1e3
        );
    };
    conv("enc1 9x9", 4, 64, (9, 9), 1, (4, 4), 1, 224);
    conv("enc2 4x4s2", 64, 128, (4, 4), 2, (1, 1), 1, 224);
    conv("enc3 4x4s2", 128, 256, (4, 4), 2, (1, 1), 1, 112);
    conv("res 3x3", 256, 256, (3, 3), 1, (1, 1), 1, 56);
    conv("cfam d1", 48, 48, (3, 3), 1, (1, 1), 1, 224);
    conv("cfam d3", 48, 48, (3, 3), 1, (3, 3), 3, 224);
    conv("cfam sum", 48, 48, (7, 7), 1, (3, 3), 1, 224);
    conv("fuse3 1x1", 128, 64, (1, 1), 1, (0, 0), 1, 224);
    conv("msfem 1x5", 64, 64, (1, 5), 1, (0, 2), 1, 56);
    convt("dec1 4x4s2", 256, 128, 4, 2, 1, 56);
    convt("dec2 4x4s2", 256, 64, 4, 2, 1, 112);
    convt("dec3 9x9", 64, 32, 9, 1, 4, 224);
    // GR-ConvNet3 ch16 / ch32.
    conv("gr16 res", 64, 64, (3, 3), 1, (1, 1), 1, 56);
    conv("gr32 res", 128, 128, (3, 3), 1, (1, 1), 1, 56);
    conv("gr16 conv1", 4, 16, (9, 9), 1, (4, 4), 1, 224);
    conv("gr32 conv1", 4, 32, (9, 9), 1, (4, 4), 1, 224);
    conv("gr16 conv2", 16, 32, (4, 4), 2, (1, 1), 1, 224);
    conv("gr32 conv2", 32, 64, (4, 4), 2, (1, 1), 1, 224);
    conv("gr32 conv3", 64, 128, (4, 4), 2, (1, 1), 1, 112);
    convt("gr16 ct3 9x9", 16, 16, 9, 1, 4, 224);
    convt("gr32 ct3 9x9", 32, 32, 9, 1, 4, 224);
    convt("gr32 ct1", 128, 64, 4, 2, 1, 56);
    conv("gr32 heads", 32, 4, (2, 2), 1, (0, 0), 1, 225);
    conv("gr16 heads", 16, 4, (2, 2), 1, (0, 0), 1, 225);
}

fn main() {
    graspd::alloc::keep_freed_memory();
    let args: Vec<String> = std::env::args().skip(1).collect();
    let num = |i: usize, d: usize| args.get(i).and_then(|s| s.parse().ok()).unwrap_or(d);
    match args.first().map(String::as_str) {
        Some("layers") => layers(num(1, 1), num(2, 3)),
        _ => net(
            args.get(1).map_or("mcfg", |s| s.as_str()),
            num(2, 1),
            num(3, 3),
        ),
    }
}
