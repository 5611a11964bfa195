//! The batching engine's backend for real networks: preprocessed frames in, raw
//! maps out, one forward pass per batch.

use candle_core::{DType, Tensor};

use super::{BatchBackend, EngineError};
use crate::config::FaultsConfig;
use crate::pipeline::{Detector, RawMaps};
use crate::preprocess::Preprocessed;

pub struct DetectorBackend {
    detector: Detector,
    faults: FaultsConfig,
    /// Batches run since warm-up: what `faults` counts.
    batches: u64,
}

impl DetectorBackend {
    pub fn new(detector: Detector) -> DetectorBackend {
        DetectorBackend {
            detector,
            faults: FaultsConfig::default(),
            batches: 0,
        }
    }

    /// The same backend, failing on purpose as `faults` says (`[faults]`).
    pub fn with_faults(self, faults: FaultsConfig) -> DetectorBackend {
        DetectorBackend { faults, ..self }
    }

    /// The injected failure due for batch number `n` (1-based), if any.
    fn injected(&self, n: u64) -> Option<(bool, String)> {
        let due = |every: u64| every > 0 && n.is_multiple_of(every);
        let (p, e) = (
            self.faults.backend_panic_every,
            self.faults.backend_error_every,
        );
        if due(p) {
            Some((
                true,
                format!("injected fault: batch {n} panicked ([faults] backend_panic_every = {p})"),
            ))
        } else if due(e) {
            Some((
                false,
                format!("injected fault: batch {n} failed ([faults] backend_error_every = {e})"),
            ))
        } else {
            None
        }
    }

    pub fn detector(&self) -> &Detector {
        &self.detector
    }
}

/// Frames batch only with frames of the same tensor shape (channels below
/// 2^16, sides below 2^24: far beyond `limits.max_image_pixels`).
pub fn shape_key(channels: usize, height: usize, width: usize) -> u64 {
    ((channels as u64 & 0xFFFF) << 48)
        | ((height as u64 & 0xFF_FFFF) << 24)
        | (width as u64 & 0xFF_FFFF)
}

impl BatchBackend for DetectorBackend {
    type Input = Preprocessed;
    type Output = RawMaps;

    fn batch_key(input: &Preprocessed) -> u64 {
        shape_key(input.channels, input.height, input.width)
    }

    fn run_batch(&mut self, inputs: Vec<Preprocessed>) -> Vec<Result<RawMaps, EngineError>> {
        self.batches += 1;
        match self.injected(self.batches) {
            // A real panic, unwinding out of the backend as a bug would.
            Some((true, why)) => panic!("{why}"),
            Some((false, why)) => {
                return inputs
                    .iter()
                    .map(|_| Err(EngineError::Backend(why.clone())))
                    .collect()
            }
            None => {}
        }
        let refs: Vec<&Preprocessed> = inputs.iter().collect();
        match self.detector.forward_batch(&refs) {
            Ok(maps) => maps.into_iter().map(Ok).collect(),
            Err(e) => {
                let e = EngineError::Backend(e.to_string());
                inputs.iter().map(|_| Err(e.clone())).collect()
            }
        }
    }

    fn warm_up(&mut self, batch_size: usize) -> Result<(), EngineError> {
        let spec = self.detector.spec();
        let (c, s) = (spec.in_channels(), spec.input_size);
        let x = Tensor::zeros((batch_size, c, s, s), DType::F32, self.detector.device())
            .map_err(|e| EngineError::Backend(format!("warm-up tensor: {e}")))?;
        let out = self
            .detector
            .forward_tensor(&x)
            .map_err(|e| EngineError::Backend(format!("warm-up forward: {e}")))?;
        if out.len() != batch_size {
            return Err(EngineError::Backend(format!(
                "warm-up: {} outputs for a batch of {batch_size}",
                out.len()
            )));
        }
        Ok(())
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::image_io::Frame;
    use crate::map::Map2;
    use crate::model::{weights, Arch, ModelCard, ModelSpec};
    use crate::preprocess::InputGeometry;
    use candle_core::Device;

    fn small_detector() -> Detector {
        // A random GG-CNN2 at 64 px: real convolutions, fast on CPU.
        let mut spec = ModelSpec::preset(Arch::Ggcnn2);
        spec.input_size = 64;
        let (_vars, net) = weights::build_random(&spec, &Device::Cpu).unwrap();
        let card = ModelCard::from_spec(&spec);
        Detector::from_parts(spec, card, net, Device::Cpu)
    }

    fn frame(seed: u32) -> Preprocessed {
        let (w, h) = (80, 72);
        let data = (0..w * h)
            .map(|i| {
                let (x, y) = ((i % w) as f32, (i / w) as f32);
                0.6 + 0.05 * ((x * 0.3 + seed as f32).sin() + (y * 0.2 - seed as f32).cos())
            })
            .collect();
        let f = Frame::new(None, Some(Map2::new(h, w, data))).unwrap();
        let det = small_detector();
        det.preprocess(&f, &InputGeometry::Resize).unwrap()
    }

    #[test]
    fn alone_equals_in_batch() {
        let mut b = DetectorBackend::new(small_detector());
        b.warm_up(3).unwrap();
        let frames: Vec<Preprocessed> = (0..3).map(frame).collect();
        let batched = b.run_batch(frames.clone());
        assert_eq!(batched.len(), 3);
        let mut worst = 0f32;
        for (f, together) in frames.into_iter().zip(batched) {
            let together = together.unwrap();
            let alone = b.run_batch(vec![f]).pop().unwrap().unwrap();
            for (a, t) in [
                (&alone.pos, &together.pos),
                (&alone.cos, &together.cos),
                (&alone.sin, &together.sin),
                (&alone.width, &together.width),
            ] {
                assert_eq!((a.width, a.height), (t.width, t.height));
                for (x, y) in a.data.iter().zip(&t.data) {
                    worst = worst.max((x - y).abs());
                }
            }
        }
        println!("max |alone - batched| = {worst:e}");
        assert!(worst <= 1e-6, "{worst}");
    }

    #[test]
    fn injected_faults_hit_every_nth_batch_and_panic_wins() {
        let faults = FaultsConfig {
            backend_panic_every: 3,
            backend_error_every: 2,
        };
        let mut b = DetectorBackend::new(small_detector()).with_faults(faults);
        b.warm_up(1).unwrap();
        let mut seen = Vec::new();
        for _ in 0..6 {
            let run = std::panic::catch_unwind(std::panic::AssertUnwindSafe(|| {
                b.run_batch(vec![frame(1), frame(2)])
            }));
            seen.push(match run {
                Err(_) => "panic",
                Ok(r) if r.iter().all(|x| x.is_err()) => "error",
                Ok(r) if r.iter().all(|x| x.is_ok()) => "ok",
                Ok(_) => "mixed",
            });
        }
        // Batch 6 is due for both: it panics.
        assert_eq!(seen, ["ok", "error", "panic", "error", "ok", "panic"]);
    }

    #[test]
    fn key_separates_shapes() {
        assert_eq!(shape_key(1, 300, 300), shape_key(1, 300, 300));
        assert_ne!(shape_key(1, 300, 300), shape_key(4, 300, 300));
        assert_ne!(shape_key(1, 300, 300), shape_key(1, 224, 224));
        assert_ne!(shape_key(1, 480, 640), shape_key(1, 640, 480));
    }

    #[test]
    fn full_frame_maps_cover_the_frame_and_match_a_batch() {
        // 80x72 padded to 80x72 (multiple 4) and 78x70 padded to 80x72: one
        // tensor shape, so they batch, and each comes back at its own size.
        let det = small_detector();
        let full = InputGeometry::full_for(det.spec());
        let mk = |w: usize, h: usize| {
            let data = (0..w * h).map(|i| 0.6 + 0.001 * (i % 97) as f32).collect();
            let f = Frame::new(None, Some(Map2::new(h, w, data))).unwrap();
            det.preprocess(&f, &full).unwrap()
        };
        let (a, b) = (mk(80, 72), mk(78, 70));
        assert_eq!((a.height, a.width), (b.height, b.width));
        assert_eq!(
            DetectorBackend::batch_key(&a),
            DetectorBackend::batch_key(&b)
        );
        let mut backend = DetectorBackend::new(det);
        let out = backend.run_batch(vec![a, b.clone()]);
        let (ma, mb) = (out[0].as_ref().unwrap(), out[1].as_ref().unwrap());
        assert_eq!((ma.pos.height, ma.pos.width), (72, 80));
        assert_eq!((mb.pos.height, mb.pos.width), (70, 78));
        let alone = backend.run_batch(vec![b]).pop().unwrap().unwrap();
        assert!(alone.pos.max_abs_diff(&mb.pos) <= 1e-6);
    }
}
