//! Precise BatchNorm statistics: the running mean and variance of every
//! BatchNorm2d layer recomputed over many frames, replacing the momentum-0.1
//! averages that training left.
//!
//! Why: `graspd train` updates the running statistics with momentum 0.1 at
//! batch 4, so a checkpoint's statistics are mostly those of its last ten or
//! so batches (about 40 augmented crops), not of the data, and not of the
//! views the service makes (a centre crop, unrotated, at scale 1). The
//! network normalises by them at inference, so the luck of the last batches
//! moves every prediction. Recomputing them over the training frames as the
//! deployed service sees them is "precise BN" (Wu and Johnson, "Rethinking
//! 'Batch' in BatchNorm", 2021), also the last step of stochastic weight
//! averaging. Only those buffers change; no weight is trained.
//!
//! Two estimates ([`Estimate`]), accumulated in f64:
//! - population (the default): the mean over every element that reached the
//!   layer, the variance `E[x^2] - E[x]^2` over those elements (stored
//!   unbiased, as PyTorch does);
//! - batch average: the mean of the batches' means and of their unbiased
//!   variances, what momentum averaging tends to as its momentum goes to 0.
//!   It leaves out the spread between batch means that the population variance
//!   holds. In train mode each batch is normalised by its own variance, so at
//!   small batches the network learned on the smaller figure.

use std::collections::BTreeMap;

use candle_core::{Tensor, Var};
use candle_nn::VarMap;

use crate::error::{Error, Result};
use crate::kernels::BatchStats;
use crate::model::layers::collect_batch_statistics;
use crate::model::GraspNet;

/// Which statistics [`PopulationStats::finish`] gives.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Estimate {
    Population,
    BatchAverage,
}

impl std::str::FromStr for Estimate {
    type Err = Error;
    fn from_str(s: &str) -> Result<Estimate> {
        match s {
            "population" => Ok(Estimate::Population),
            "batch-average" => Ok(Estimate::BatchAverage),
            other => Err(Error::invalid(format!(
                "unknown statistics '{other}' (population, batch-average)"
            ))),
        }
    }
}

impl std::fmt::Display for Estimate {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.write_str(match self {
            Estimate::Population => "population",
            Estimate::BatchAverage => "batch-average",
        })
    }
}

/// Sums over the batches seen so far, per layer.
#[derive(Default)]
pub struct PopulationStats {
    layers: BTreeMap<String, LayerSums>,
    frames: usize,
}

struct LayerSums {
    count: f64,
    sum: Vec<f64>,
    sum_sq: Vec<f64>,
    batches: f64,
    /// Sums over batches of each batch's mean and unbiased variance.
    batch_mean_sum: Vec<f64>,
    batch_var_sum: Vec<f64>,
}

impl PopulationStats {
    /// One train-mode forward of `x` (`[n, c, h, w]`, the network's input);
    /// its per-layer batch statistics join the sums. Nothing is trained.
    pub fn observe(&mut self, net: &dyn GraspNet, x: &Tensor) -> Result<()> {
        let (_, stats) = collect_batch_statistics(|| net.forward_t(x, true).map(|_| ()))?;
        if stats.is_empty() {
            return Err(Error::invalid(
                "the network has no BatchNorm layer: there are no statistics to recompute",
            ));
        }
        for (name, s) in stats {
            self.add(&name, &s)?;
        }
        self.frames += x.dim(0)?;
        Ok(())
    }

    fn add(&mut self, name: &str, s: &BatchStats) -> Result<()> {
        let c = s.mean.len();
        let sums = self
            .layers
            .entry(name.to_string())
            .or_insert_with(|| LayerSums {
                count: 0.0,
                sum: vec![0.0; c],
                sum_sq: vec![0.0; c],
                batches: 0.0,
                batch_mean_sum: vec![0.0; c],
                batch_var_sum: vec![0.0; c],
            });
        if sums.sum.len() != c || s.var.len() != c {
            return Err(Error::invalid(format!(
                "BatchNorm {name}: {c} channels now, {} before",
                sums.sum.len()
            )));
        }
        let n = s.count as f64;
        let unbiased = if n > 1.0 { n / (n - 1.0) } else { 1.0 };
        for ((bm, bv), (&m, &v)) in sums
            .batch_mean_sum
            .iter_mut()
            .zip(sums.batch_var_sum.iter_mut())
            .zip(s.mean.iter().zip(&s.var))
        {
            *bm += m as f64;
            *bv += v as f64 * unbiased;
        }
        sums.batches += 1.0;
        for ((acc, acc_sq), (&m, &v)) in sums
            .sum
            .iter_mut()
            .zip(sums.sum_sq.iter_mut())
            .zip(s.mean.iter().zip(&s.var))
        {
            let (m, v) = (m as f64, v as f64);
            *acc += n * m;
            *acc_sq += n * (v + m * m);
        }
        sums.count += n;
        Ok(())
    }

    /// Frames observed so far.
    pub fn frames(&self) -> usize {
        self.frames
    }

    /// Per layer: (running_mean, unbiased running_var).
    pub fn finish(&self, estimate: Estimate) -> BTreeMap<String, (Vec<f32>, Vec<f32>)> {
        self.layers
            .iter()
            .map(|(name, s)| {
                if estimate == Estimate::BatchAverage {
                    let avg = |v: &[f64]| v.iter().map(|x| (x / s.batches) as f32).collect();
                    return (
                        name.clone(),
                        (avg(&s.batch_mean_sum), avg(&s.batch_var_sum)),
                    );
                }
                let mean: Vec<f64> = s.sum.iter().map(|v| v / s.count).collect();
                let unbiased = if s.count > 1.0 {
                    s.count / (s.count - 1.0)
                } else {
                    1.0
                };
                let var = s
                    .sum_sq
                    .iter()
                    .zip(&mean)
                    .map(|(sq, m)| ((sq / s.count - m * m).max(0.0) * unbiased) as f32)
                    .collect();
                (
                    name.clone(),
                    (mean.iter().map(|&m| m as f32).collect(), var),
                )
            })
            .collect()
    }

    /// Writes the recomputed statistics into `varmap` (`<layer>.running_mean`,
    /// `<layer>.running_var`). Every BatchNorm layer of the map must have been
    /// seen, so no layer keeps its old statistics unnoticed.
    pub fn apply(&self, varmap: &VarMap, estimate: Estimate) -> Result<usize> {
        let finished = self.finish(estimate);
        let data = varmap.data().lock().unwrap();
        let layers: Vec<&str> = data
            .keys()
            .filter_map(|k| k.strip_suffix(".running_mean"))
            .collect();
        if let Some(missing) = layers.iter().find(|l| !finished.contains_key(**l)) {
            return Err(Error::invalid(format!(
                "BatchNorm {missing} saw no frame: it is not on the forward path"
            )));
        }
        for (name, (mean, var)) in &finished {
            for (suffix, values) in [("running_mean", mean), ("running_var", var)] {
                let key = format!("{name}.{suffix}");
                let v: &Var = data.get(&key).ok_or_else(|| {
                    Error::invalid(format!("{key}: not a variable of these weights"))
                })?;
                let t =
                    Tensor::from_slice(values, values.len(), v.device())?.to_dtype(v.dtype())?;
                v.set(&t)?;
            }
        }
        Ok(finished.len())
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use candle_core::{DType, Device};
    use candle_nn::VarBuilder;

    use crate::model::layers::BatchNorm2d;
    use crate::model::GraspMaps;

    /// One BatchNorm2d as a "network": enough to check the sums.
    struct OneNorm(BatchNorm2d);

    impl GraspNet for OneNorm {
        fn forward_t(&self, x: &Tensor, train: bool) -> candle_core::Result<GraspMaps> {
            use candle_core::ModuleT;
            let y = self.0.forward_t(x, train)?;
            let one = y.narrow(1, 0, 1)?;
            Ok(GraspMaps {
                pos: one.clone(),
                cos: one.clone(),
                sin: one.clone(),
                width: one,
            })
        }
    }

    fn norm(varmap: &VarMap) -> OneNorm {
        let vb = VarBuilder::from_varmap(varmap, DType::F32, &Device::Cpu);
        OneNorm(BatchNorm2d::new(vb.pp("bn"), 2).unwrap())
    }

    #[test]
    fn population_statistics_over_batches_equal_those_of_all_frames() {
        let dev = Device::Cpu;
        let varmap = VarMap::new();
        let net = norm(&varmap);
        // Two batches with different means: the population variance holds
        // the spread between them too, which an average of batch variances
        // would miss.
        let a = Tensor::arange(0f32, 16.0, &dev)
            .unwrap()
            .reshape((2, 2, 2, 2))
            .unwrap();
        let b = (Tensor::arange(0f32, 8.0, &dev)
            .unwrap()
            .reshape((1, 2, 2, 2))
            .unwrap()
            * 3.0)
            .unwrap()
            .affine(1.0, 40.0)
            .unwrap();
        let mut stats = PopulationStats::default();
        stats.observe(&net, &a).unwrap();
        stats.observe(&net, &b).unwrap();
        assert_eq!(stats.frames(), 3);
        stats.apply(&varmap, Estimate::Population).unwrap();

        let all = Tensor::cat(&[&a, &b], 0).unwrap();
        for ch in 0..2 {
            let v: Vec<f32> = all
                .narrow(1, ch, 1)
                .unwrap()
                .flatten_all()
                .unwrap()
                .to_vec1()
                .unwrap();
            let n = v.len() as f64;
            let mean = v.iter().map(|&x| x as f64).sum::<f64>() / n;
            let var = v.iter().map(|&x| (x as f64 - mean).powi(2)).sum::<f64>() / (n - 1.0);
            let got_mean: Vec<f32> = net.0.inner().running_mean().to_vec1().unwrap();
            let got_var: Vec<f32> = net.0.inner().running_var().to_vec1().unwrap();
            assert!(
                (got_mean[ch] as f64 - mean).abs() < 1e-4,
                "{got_mean:?} {mean}"
            );
            assert!(
                (got_var[ch] as f64 - var).abs() < 1e-3 * var,
                "{got_var:?} {var}"
            );
        }
        // Eval mode now normalises by exactly these statistics.
        let y = candle_core::ModuleT::forward_t(&net.0, &all, false).unwrap();
        let m: f32 = y.mean_all().unwrap().to_scalar().unwrap();
        assert!(m.abs() < 1e-4, "mean after normalisation {m}");
    }

    #[test]
    fn batch_average_statistics_are_the_mean_of_each_batchs_own() {
        let dev = Device::Cpu;
        let varmap = VarMap::new();
        let net = norm(&varmap);
        // Channel 0 of batch a holds 0..8, of batch b 40..48 (each 2 frames of
        // 2 x 2); channel 1 is twice channel 0.
        let batch = |start: f32| {
            let c0 = Tensor::arange(start, start + 8.0, &dev)
                .unwrap()
                .reshape((2, 1, 2, 2))
                .unwrap();
            Tensor::cat(&[&c0, &(&c0 * 2.0).unwrap()], 1).unwrap()
        };
        let mut stats = PopulationStats::default();
        stats.observe(&net, &batch(0.0)).unwrap();
        stats.observe(&net, &batch(40.0)).unwrap();
        stats.apply(&varmap, Estimate::BatchAverage).unwrap();
        // Each batch: 8 consecutive integers, unbiased variance 6; their
        // means 3.5 and 43.5. The population variance would be about 406.
        let got_mean: Vec<f32> = net.0.inner().running_mean().to_vec1().unwrap();
        let got_var: Vec<f32> = net.0.inner().running_var().to_vec1().unwrap();
        for (ch, k) in [(0, 1.0), (1, 2.0)] {
            assert!((got_mean[ch] - 23.5 * k).abs() < 1e-4, "{got_mean:?}");
            assert!((got_var[ch] - 6.0 * k * k).abs() < 1e-3, "{got_var:?}");
        }
        let pop = stats.finish(Estimate::Population);
        assert!(pop["bn"].1[0] > 400.0, "{:?}", pop["bn"]);
        assert_eq!(
            "batch-average".parse::<Estimate>().unwrap(),
            Estimate::BatchAverage
        );
        assert!("median".parse::<Estimate>().is_err());
    }

    #[test]
    fn a_network_without_batch_norm_is_refused() {
        struct Plain;
        impl GraspNet for Plain {
            fn forward_t(&self, x: &Tensor, _: bool) -> candle_core::Result<GraspMaps> {
                Ok(GraspMaps {
                    pos: x.clone(),
                    cos: x.clone(),
                    sin: x.clone(),
                    width: x.clone(),
                })
            }
        }
        let x = Tensor::zeros((1, 1, 2, 2), DType::F32, &Device::Cpu).unwrap();
        let err = PopulationStats::default().observe(&Plain, &x).unwrap_err();
        assert!(err.to_string().contains("no BatchNorm"), "{err}");
    }

    #[test]
    fn a_layer_that_saw_no_frame_is_refused() {
        let varmap = VarMap::new();
        let _seen = norm(&varmap);
        let vb = VarBuilder::from_varmap(&varmap, DType::F32, &Device::Cpu);
        let _unseen = BatchNorm2d::new(vb.pp("other"), 2).unwrap();
        let x = Tensor::ones((2, 2, 2, 2), DType::F32, &Device::Cpu).unwrap();
        let mut stats = PopulationStats::default();
        stats.observe(&_seen, &x).unwrap();
        let err = stats.apply(&varmap, Estimate::Population).unwrap_err();
        assert!(err.to_string().contains("other saw no frame"), "{err}");
    }
}
