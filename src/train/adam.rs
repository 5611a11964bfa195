//! Adam with PyTorch `torch.optim.Adam` semantics (no weight decay, bias
//! correction, `eps` added after the square root), and moment state that a
//! checkpoint can save and restore (candle_nn's optimisers keep theirs private).

use std::collections::HashMap;

use candle_core::{backprop::GradStore, Tensor, Var};
use candle_nn::VarMap;

use crate::error::{Error, Result};
use crate::model::summary::is_buffer;

#[derive(Clone, Copy, Debug, PartialEq)]
pub struct AdamConfig {
    pub lr: f64,
    pub beta1: f64,
    pub beta2: f64,
    pub eps: f64,
}

impl Default for AdamConfig {
    fn default() -> Self {
        AdamConfig {
            lr: 1e-3,
            beta1: 0.9,
            beta2: 0.999,
            eps: 1e-8,
        }
    }
}

struct Slot {
    name: String,
    var: Var,
    m: Tensor,
    v: Tensor,
}

pub struct Adam {
    pub cfg: AdamConfig,
    /// Number of steps taken (PyTorch's per-parameter `step`, shared here).
    step: u64,
    slots: Vec<Slot>,
}

impl Adam {
    /// Optimise every trainable variable of `varmap` (BatchNorm running
    /// statistics are buffers and excluded), in name order.
    pub fn new(varmap: &VarMap, cfg: AdamConfig) -> Result<Adam> {
        let data = varmap
            .data()
            .lock()
            .map_err(|_| Error::invalid("variable map lock poisoned"))?;
        let mut names: Vec<&String> = data.keys().filter(|k| !is_buffer(k)).collect();
        names.sort();
        let mut slots = Vec::with_capacity(names.len());
        for name in names {
            let var = data[name].clone();
            let m = var.as_tensor().zeros_like()?;
            let v = m.clone();
            slots.push(Slot {
                name: name.clone(),
                var,
                m,
                v,
            });
        }
        Ok(Adam {
            cfg,
            step: 0,
            slots,
        })
    }

    pub fn step_count(&self) -> u64 {
        self.step
    }

    pub fn set_lr(&mut self, lr: f64) {
        self.cfg.lr = lr;
    }

    /// One update from the gradients of a `loss.backward()`. A parameter without
    /// a gradient (unused by the loss) keeps its value and moments, as in PyTorch.
    pub fn step(&mut self, grads: &GradStore) -> Result<()> {
        self.step += 1;
        let c = self.cfg;
        let t = self.step as i32;
        let bias1 = 1.0 - c.beta1.powi(t);
        let bias2_sqrt = (1.0 - c.beta2.powi(t)).sqrt();
        let step_size = c.lr / bias1;
        for s in &mut self.slots {
            let Some(g) = grads.get(s.var.as_tensor()) else {
                continue;
            };
            let m = ((&s.m * c.beta1)? + (g * (1.0 - c.beta1))?)?;
            let v = ((&s.v * c.beta2)? + (g.sqr()? * (1.0 - c.beta2))?)?;
            let denom = ((v.sqrt()? / bias2_sqrt)? + c.eps)?;
            let update = ((&m / &denom)? * step_size)?;
            let p = (s.var.as_tensor() - update)?;
            s.var.set(&p)?;
            s.m = m;
            s.v = v;
        }
        Ok(())
    }

    /// Add `more` into `acc` for every optimised variable (gradient accumulation).
    pub fn accumulate(&self, acc: &mut GradStore, more: &GradStore) -> Result<()> {
        for s in &self.slots {
            let t = s.var.as_tensor();
            if let Some(g) = more.get(t) {
                let sum = match acc.get(t) {
                    Some(a) => (a + g)?,
                    None => g.clone(),
                };
                acc.insert(t, sum);
            }
        }
        Ok(())
    }

    /// Moments as tensors named `m.<param>` / `v.<param>` (for safetensors).
    pub fn state_tensors(&self) -> HashMap<String, Tensor> {
        let mut out = HashMap::new();
        for s in &self.slots {
            out.insert(format!("m.{}", s.name), s.m.clone());
            out.insert(format!("v.{}", s.name), s.v.clone());
        }
        out
    }

    /// Restore what [`Adam::state_tensors`] saved, and the step count.
    pub fn load_state(&mut self, tensors: &HashMap<String, Tensor>, step: u64) -> Result<()> {
        for s in &mut self.slots {
            for (key, dst) in [("m", &mut s.m), ("v", &mut s.v)] {
                let name = format!("{key}.{}", s.name);
                let t = tensors.get(&name).ok_or_else(|| {
                    Error::invalid(format!("optimizer state has no tensor '{name}'"))
                })?;
                if t.dims() != dst.dims() {
                    return Err(Error::invalid(format!(
                        "optimizer state '{name}' has shape {:?}, expected {:?}",
                        t.dims(),
                        dst.dims()
                    )));
                }
                *dst = t.to_device(dst.device())?.to_dtype(dst.dtype())?;
            }
        }
        self.step = step;
        Ok(())
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use candle_core::{DType, Device};

    #[test]
    fn matches_pytorch_adam_on_a_quadratic() {
        // python3 (torch 2.15):
        //   p = torch.tensor([1.0, -2.0, 0.5], requires_grad=True)
        //   opt = torch.optim.Adam([p], lr=0.1)
        //   for _ in range(3):
        //       opt.zero_grad(); (p ** 2 * torch.tensor([1., 2., 3.])).sum().backward(); opt.step()
        //   p.tolist() -> [0.7015863060951233, -1.7006233930587769, 0.2048712521791458]
        let dev = Device::Cpu;
        let varmap = VarMap::new();
        let p = varmap
            .get(3, "p", candle_nn::Init::Const(0.0), DType::F32, &dev)
            .unwrap();
        {
            let data = varmap.data().lock().unwrap();
            data["p"]
                .set(&Tensor::new(&[1f32, -2.0, 0.5], &dev).unwrap())
                .unwrap();
        }
        let k = Tensor::new(&[1f32, 2.0, 3.0], &dev).unwrap();
        let mut opt = Adam::new(
            &varmap,
            AdamConfig {
                lr: 0.1,
                ..Default::default()
            },
        )
        .unwrap();
        let mut want = [1f64, -2.0, 0.5];
        let (mut m, mut v) = ([0f64; 3], [0f64; 3]);
        for t in 1..=3 {
            let loss = (p.sqr().unwrap() * &k).unwrap().sum_all().unwrap();
            opt.step(&loss.backward().unwrap()).unwrap();
            for i in 0..3 {
                let g = 2.0 * want[i] * (i + 1) as f64;
                m[i] = 0.9 * m[i] + 0.1 * g;
                v[i] = 0.999 * v[i] + 0.001 * g * g;
                let mh = m[i] / (1.0 - 0.9f64.powi(t));
                let denom = v[i].sqrt() / (1.0 - 0.999f64.powi(t)).sqrt() + 1e-8;
                want[i] -= 0.1 * mh / denom;
            }
        }
        let got: Vec<f32> = p.to_vec1().unwrap();
        for (g, w) in got.iter().zip(want) {
            assert!((*g as f64 - w).abs() < 1e-5, "{got:?} vs {want:?}");
        }
        let torch = [
            0.7015863060951233f64,
            -1.7006233930587769,
            0.2048712521791458,
        ];
        for (g, w) in got.iter().zip(torch) {
            assert!((*g as f64 - w).abs() < 1e-6, "{got:?} vs torch {torch:?}");
        }
        assert_eq!(opt.step_count(), 3);
        assert_eq!(opt.state_tensors().len(), 2);
    }
}
