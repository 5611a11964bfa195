//! Channel concatenation of NCHW tensors on the rayon pool. candle's `cat`
//! copies on one thread; MCFG-Net joins 13 to 26 MB of skip connections per
//! frame ahead of dec2, fuse3 and CFAM's dilated convs, and a copy that size
//! is memory-bound work that two cores finish in about half the time.

use candle_core::{Device, Result, Storage, Tensor};
use rayon::prelude::*;

use super::buffers::{SyncPtr, Unfilled};
use super::eltwise::contiguous_slice;

/// Floats per copy task: big enough to amortise the task, small enough to
/// spread one skip connection over every thread.
const PIECE: usize = 1 << 16;

/// `Tensor::cat(xs, 1)` for 4-D tensors that agree in batch and spatial size.
/// Inputs that take part in autograd, live elsewhere than on the CPU or are
/// not f32 go to candle's `cat` (which has the backward pass).
pub fn cat_channels(xs: &[&Tensor]) -> Result<Tensor> {
    let plain =
        xs.len() > 1 && super::serves(xs) && xs.iter().all(|t| !t.track_op() && t.rank() == 4);
    if !plain {
        return Tensor::cat(xs, 1);
    }
    let (n, _, h, w) = xs[0].dims4()?;
    let mut cs = Vec::with_capacity(xs.len());
    for t in xs {
        let (tn, c, th, tw) = t.dims4()?;
        if (tn, th, tw) != (n, h, w) {
            return Tensor::cat(xs, 1);
        }
        cs.push(c);
    }
    let total: usize = cs.iter().sum();
    let plane = h * w;
    let xs: Vec<Tensor> = xs.iter().map(|t| t.contiguous()).collect::<Result<_>>()?;
    let guards: Vec<_> = xs.iter().map(|t| t.storage_and_layout()).collect();
    let mut srcs = Vec::with_capacity(xs.len());
    for (storage, layout) in &guards {
        match &**storage {
            Storage::Cpu(s) => srcs.push(contiguous_slice(s, layout)?),
            _ => candle_core::bail!("cat: CPU tensors expected"),
        }
    }
    // Copy tasks: (destination offset, source run), whole planes of one
    // image and source cut into pieces.
    let mut tasks = Vec::new();
    for img in 0..n {
        let mut c0 = 0;
        for (src, &c) in srcs.iter().zip(&cs) {
            let run = &src[img * c * plane..][..c * plane];
            let dst = (img * total + c0) * plane;
            for (k, piece) in run.chunks(PIECE).enumerate() {
                tasks.push((dst + k * PIECE, piece));
            }
            c0 += c;
        }
    }
    let mut out = Unfilled::new(n * total * plane);
    let op = SyncPtr(out.slots().as_mut_ptr() as *mut f32);
    tasks.par_iter().for_each(|&(at, piece)| {
        // SAFETY: the tasks' destination ranges tile the output exactly once.
        unsafe { std::ptr::copy_nonoverlapping(piece.as_ptr(), op.ptr().add(at), piece.len()) }
    });
    // SAFETY: every output element was written by exactly one task.
    let out = unsafe { out.assume_init() };
    Tensor::from_vec(out, (n, total, h, w), &Device::Cpu)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn equals_candle_cat_for_batches_and_uneven_channel_counts() {
        let dev = Device::Cpu;
        for n in [1, 3] {
            let a = Tensor::randn(0f32, 1.0, (n, 3, 70, 90), &dev).unwrap();
            let b = Tensor::randn(0f32, 1.0, (n, 16, 70, 90), &dev).unwrap();
            let c = Tensor::randn(0f32, 1.0, (n, 1, 70, 90), &dev).unwrap();
            // A strided view too: it is made contiguous first.
            let d = Tensor::randn(0f32, 1.0, (n, 2, 90, 70), &dev)
                .unwrap()
                .transpose(2, 3)
                .unwrap();
            let xs = [&a, &b, &c, &d];
            let ours = cat_channels(&xs).unwrap();
            let theirs = Tensor::cat(&xs, 1).unwrap();
            assert_eq!(ours.dims(), theirs.dims());
            let diff = (ours - theirs).unwrap().abs().unwrap().max_all().unwrap();
            assert_eq!(diff.to_scalar::<f32>().unwrap(), 0.0);
        }
    }

    #[test]
    fn tensors_in_autograd_keep_candle_cat_and_its_gradient() {
        let dev = Device::Cpu;
        let v = candle_core::Var::randn(0f32, 1.0, (1, 2, 4, 4), &dev).unwrap();
        let b = Tensor::ones((1, 3, 4, 4), candle_core::DType::F32, &dev).unwrap();
        let y = cat_channels(&[v.as_tensor(), &b]).unwrap();
        let grads = y.sum_all().unwrap().backward().unwrap();
        let g = grads
            .get(v.as_tensor())
            .expect("gradient reaches the variable");
        assert_eq!(g.sum_all().unwrap().to_scalar::<f32>().unwrap(), 32.0);
    }
}
