//! Adam as in PyTorch (β 0.9/0.999, ε 1e-8, no weight decay), with its moments exposed for checkpoints.
//!
//! candle-nn's `AdamW` defaults to weight decay 0.01 and keeps its state private; the paper's Adam has none
//! and a resumed run must continue with the same moments.

use candle_core::backprop::GradStore;
use candle_core::{Result, Tensor, Var};

use crate::ops::{adam_in_place_available, adam_update_in_place, AdamCoefficients};

/// The update as candle ops, for the tensors the in-place kernel does not take (other devices,
/// dtypes, layouts): PyTorch's `p −= lr/bc1 · m / (√v/√bc2 + ε)`. Returns the new moments.
pub fn composite_update(
    p: &Var,
    m: &Tensor,
    v: &Tensor,
    g: &Tensor,
    c: &AdamCoefficients,
) -> Result<(Tensor, Tensor)> {
    let m = ((m * c.beta1)? + (g * (1.0 - c.beta1))?)?.detach();
    let v = ((v * c.beta2)? + (g.sqr()? * (1.0 - c.beta2))?)?.detach();
    let denom = ((v.sqrt()? * c.inv_sqrt_bc2)? + c.eps)?;
    let update = ((&m / denom)? * c.step_size)?;
    p.set(&p.as_tensor().sub(&update)?.detach())?;
    Ok((m, v))
}

pub struct Adam {
    /// (name, variable), sorted by name: the order is part of the checkpoint format.
    params: Vec<(String, Var)>,
    m: Vec<Tensor>,
    v: Vec<Tensor>,
    t: u64,
    beta1: f64,
    beta2: f64,
    eps: f64,
}

impl Adam {
    pub fn new(mut params: Vec<(String, Var)>, beta1: f64, beta2: f64, eps: f64) -> Result<Self> {
        params.sort_by(|a, b| a.0.cmp(&b.0));
        let m = params
            .iter()
            .map(|(_, p)| p.as_tensor().zeros_like())
            .collect::<Result<Vec<_>>>()?;
        let v = params
            .iter()
            .map(|(_, p)| p.as_tensor().zeros_like())
            .collect::<Result<Vec<_>>>()?;
        Ok(Adam {
            params,
            m,
            v,
            t: 0,
            beta1,
            beta2,
            eps,
        })
    }

    /// One update with learning rate `lr`; parameters without a gradient are left alone (their moments too).
    pub fn step(&mut self, grads: &GradStore, lr: f64) -> Result<()> {
        self.t += 1;
        let bc1 = 1.0 - self.beta1.powi(self.t as i32);
        let bc2 = 1.0 - self.beta2.powi(self.t as i32);
        let coef = AdamCoefficients {
            beta1: self.beta1,
            beta2: self.beta2,
            eps: self.eps,
            step_size: lr / bc1,
            inv_sqrt_bc2: 1.0 / bc2.sqrt(),
        };
        for (i, (_, p)) in self.params.iter().enumerate() {
            let Some(g) = grads.get(p.as_tensor()) else {
                continue;
            };
            // Gradients can carry the backward graph: the moments must not keep it alive across steps.
            let g = g.detach();
            let (m, v) = (&self.m[i], &self.v[i]);
            if adam_in_place_available(p.as_tensor(), m, v, &g) {
                adam_update_in_place(p.as_tensor(), m, v, &g, &coef)?;
                continue;
            }
            let (m, v) = composite_update(p, m, v, &g, &coef)?;
            self.m[i] = m;
            self.v[i] = v;
        }
        Ok(())
    }

    pub fn steps_taken(&self) -> u64 {
        self.t
    }

    /// (name, first moment, second moment) for each parameter.
    pub fn state(&self) -> impl Iterator<Item = (&str, &Tensor, &Tensor)> {
        self.params
            .iter()
            .zip(self.m.iter().zip(self.v.iter()))
            .map(|((n, _), (m, v))| (n.as_str(), m, v))
    }

    /// Restore moments and the step count; every parameter must be present with its shape.
    pub fn restore(
        &mut self,
        t: u64,
        mut get: impl FnMut(&str) -> Option<(Tensor, Tensor)>,
    ) -> Result<()> {
        let mut m = Vec::with_capacity(self.params.len());
        let mut v = Vec::with_capacity(self.params.len());
        for (name, p) in &self.params {
            let Some((mi, vi)) = get(name) else {
                candle_core::bail!("optimiser state for {name} is missing from the checkpoint")
            };
            if mi.shape() != p.shape() || vi.shape() != p.shape() {
                candle_core::bail!(
                    "optimiser state for {name} has shape {:?}, parameter {:?}",
                    mi.shape(),
                    p.shape()
                );
            }
            // Own contiguous copies: the update writes the moments in place.
            m.push(mi.to_dtype(p.dtype())?.force_contiguous()?);
            v.push(vi.to_dtype(p.dtype())?.force_contiguous()?);
        }
        self.m = m;
        self.v = v;
        self.t = t;
        Ok(())
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use candle_core::Device;

    #[test]
    fn first_step_moves_by_lr_against_the_gradient_sign() {
        // With bias correction the first Adam step is lr·g/(|g| + ε) ≈ lr·sign(g).
        let x = Var::new(&[1.0f64, -2.0], &Device::Cpu).unwrap();
        let mut opt = Adam::new(vec![("x".into(), x.clone())], 0.9, 0.999, 1e-8).unwrap();
        let loss = (x.as_tensor() * Tensor::new(&[3.0f64, -0.5], &Device::Cpu).unwrap())
            .unwrap()
            .sum_all()
            .unwrap();
        opt.step(&loss.backward().unwrap(), 0.1).unwrap();
        let v: Vec<f64> = x.as_tensor().to_vec1().unwrap();
        assert!(
            (v[0] - 0.9).abs() < 1e-6 && (v[1] - -1.9).abs() < 1e-6,
            "{v:?}"
        );
    }

    #[test]
    fn minimises_a_quadratic() {
        let x = Var::new(&[5.0f64], &Device::Cpu).unwrap();
        let mut opt = Adam::new(vec![("x".into(), x.clone())], 0.9, 0.999, 1e-8).unwrap();
        for _ in 0..500 {
            let loss = (x.as_tensor() - 2.0)
                .unwrap()
                .sqr()
                .unwrap()
                .sum_all()
                .unwrap();
            opt.step(&loss.backward().unwrap(), 0.05).unwrap();
        }
        let v: Vec<f64> = x.as_tensor().to_vec1().unwrap();
        assert!((v[0] - 2.0).abs() < 1e-2, "{v:?}");
    }
}
