//! An exponential moving average of the weights (Polyak averaging), kept
//! beside the trained ones when `--ema DECAY` is given.
//!
//! Why: on this project's small data, one epoch's weights differ from the
//! next one's by 10-20 held-out scenes (models/default/README.md), and the
//! plain mean of three epochs' weights beat each of them on Cornell. An
//! average over the last few hundred steps is that mean without the luck of
//! the epoch boundary. BatchNorm running statistics are averaged with the
//! weights, so the averaged network is self-consistent at inference.
//!
//! The average is a second `VarMap` with the same names, so it is saved,
//! loaded and served exactly like the trained weights.

use candle_core::{DType, Var};
use candle_nn::VarMap;

use crate::error::{Error, Result};

pub struct WeightAverage {
    decay: f64,
    shadow: VarMap,
}

impl WeightAverage {
    /// Starts the average at the current weights.
    pub fn new(trained: &VarMap, decay: f64) -> Result<WeightAverage> {
        if !(0.0..1.0).contains(&decay) {
            return Err(Error::invalid(format!(
                "--ema {decay}: the decay per step must be in [0, 1), e.g. 0.996"
            )));
        }
        let shadow = VarMap::new();
        {
            let src = trained.data().lock().unwrap();
            let mut dst = shadow.data().lock().unwrap();
            for (name, var) in src.iter() {
                dst.insert(name.clone(), Var::from_tensor(&var.as_tensor().copy()?)?);
            }
        }
        Ok(WeightAverage { decay, shadow })
    }

    /// `shadow = decay * shadow + (1 - decay) * trained`, after each step.
    /// Integer buffers (BatchNorm's batch counter) are copied, not averaged.
    pub fn update(&self, trained: &VarMap) -> Result<()> {
        let src = trained.data().lock().unwrap();
        let dst = self.shadow.data().lock().unwrap();
        for (name, avg) in dst.iter() {
            let w = src
                .get(name)
                .ok_or_else(|| Error::invalid(format!("weight average: {name} vanished")))?
                .as_tensor();
            let next = match w.dtype() {
                DType::F32 | DType::F64 | DType::F16 | DType::BF16 => {
                    (avg.as_tensor().affine(self.decay, 0.0)? + w.affine(1.0 - self.decay, 0.0)?)?
                }
                _ => w.copy()?,
            };
            avg.set(&next)?;
        }
        Ok(())
    }

    pub fn weights(&self) -> &VarMap {
        &self.shadow
    }

    /// Replaces the average by saved weights (a resumed run).
    pub fn load(&mut self, path: &std::path::Path) -> Result<()> {
        self.shadow.load(path)?;
        Ok(())
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use candle_core::{Device, Tensor};

    fn map_with(values: &[f32]) -> VarMap {
        let m = VarMap::new();
        let t = Tensor::new(values, &Device::Cpu).unwrap();
        m.data()
            .lock()
            .unwrap()
            .insert("w".into(), Var::from_tensor(&t).unwrap());
        let c = Tensor::new(&[3i64], &Device::Cpu).unwrap();
        m.data().lock().unwrap().insert(
            "bn.num_batches_tracked".into(),
            Var::from_tensor(&c).unwrap(),
        );
        m
    }

    fn get(m: &VarMap, name: &str) -> Tensor {
        m.data().lock().unwrap()[name].as_tensor().clone()
    }

    #[test]
    fn average_follows_the_weights_geometrically() {
        let trained = map_with(&[0.0, 10.0]);
        let avg = WeightAverage::new(&trained, 0.75).unwrap();
        // The average starts as an independent copy.
        trained.data().lock().unwrap()["w"]
            .set(&Tensor::new(&[4.0f32, 2.0], &Device::Cpu).unwrap())
            .unwrap();
        assert_eq!(
            get(avg.weights(), "w").to_vec1::<f32>().unwrap(),
            [0.0, 10.0]
        );
        avg.update(&trained).unwrap();
        // 0.75 * 0 + 0.25 * 4 = 1; 0.75 * 10 + 0.25 * 2 = 8.
        assert_eq!(
            get(avg.weights(), "w").to_vec1::<f32>().unwrap(),
            [1.0, 8.0]
        );
        avg.update(&trained).unwrap();
        assert_eq!(
            get(avg.weights(), "w").to_vec1::<f32>().unwrap(),
            [1.75, 6.5]
        );
        // Integer buffers are the trained ones, not averaged.
        trained.data().lock().unwrap()["bn.num_batches_tracked"]
            .set(&Tensor::new(&[9i64], &Device::Cpu).unwrap())
            .unwrap();
        avg.update(&trained).unwrap();
        assert_eq!(
            get(avg.weights(), "bn.num_batches_tracked")
                .to_vec1::<i64>()
                .unwrap(),
            [9]
        );
    }

    #[test]
    fn decay_outside_unit_interval_is_refused() {
        let trained = map_with(&[1.0]);
        assert!(WeightAverage::new(&trained, 1.0).is_err());
        assert!(WeightAverage::new(&trained, -0.1).is_err());
        assert!(WeightAverage::new(&trained, 0.0).is_ok());
    }
}
