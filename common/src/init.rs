//! Deterministic parameter initialisation.

use candle_core::{DType, Device, Result, Shape, Tensor, Var};
use candle_nn::init::{FanInOut, NormalOrUniform};
use candle_nn::{Init, VarBuilder, VarMap};
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;
use rand_distr::{Distribution, StandardNormal};

/// A `VarMap` whose new variables are drawn from a seeded generator.
///
/// candle's `VarMap` draws initial weights from a thread-local RNG, so two runs of the same job would start
/// from different weights. [`SeededVarMap`] is a `VarBuilder` backend that creates every variable from a
/// ChaCha stream seeded by (job seed, variable name): the same seed gives the same network whatever the
/// order in which modules are built.
#[derive(Clone)]
pub struct SeededVarMap {
    varmap: VarMap,
    seed: u64,
}

impl SeededVarMap {
    pub fn new(seed: u64) -> Self {
        SeededVarMap {
            varmap: VarMap::new(),
            seed,
        }
    }

    pub fn varmap(&self) -> &VarMap {
        &self.varmap
    }

    /// A `VarBuilder` that registers its variables in this map.
    pub fn var_builder(&self, dtype: DType, device: &Device) -> VarBuilder<'static> {
        VarBuilder::from_backend(Box::new(self.clone()), dtype, device.clone())
    }

    fn rng_for(&self, name: &str) -> ChaCha8Rng {
        // FNV-1a of the name, mixed with the seed: stable across runs and platforms.
        let mut h: u64 = 0xcbf2_9ce4_8422_2325;
        for b in name.bytes() {
            h ^= b as u64;
            h = h.wrapping_mul(0x0100_0000_01b3);
        }
        ChaCha8Rng::seed_from_u64(h ^ self.seed.wrapping_mul(0x9e37_79b9_7f4a_7c15))
    }
}

/// Draw `n` values of an `Init` for a variable of `shape`.
fn draw(init: Init, shape: &Shape, rng: &mut ChaCha8Rng) -> Vec<f32> {
    let n = shape.elem_count();
    match init {
        Init::Const(c) => vec![c as f32; n],
        Init::Randn { mean, stdev } => (0..n)
            .map(|_| {
                (mean
                    + stdev * {
                        let z: f64 = StandardNormal.sample(rng);
                        z
                    }) as f32
            })
            .collect(),
        Init::Uniform { lo, up } => (0..n).map(|_| rng.gen_range(lo..up) as f32).collect(),
        Init::Kaiming {
            dist,
            fan,
            non_linearity,
        } => {
            let fan = fan_of(fan, shape) as f64;
            let std = non_linearity.gain() / fan.sqrt();
            match dist {
                NormalOrUniform::Normal => (0..n)
                    .map(|_| {
                        (std * {
                            let z: f64 = StandardNormal.sample(rng);
                            z
                        }) as f32
                    })
                    .collect(),
                NormalOrUniform::Uniform => {
                    let bound = 3f64.sqrt() * std;
                    (0..n)
                        .map(|_| rng.gen_range(-bound..bound) as f32)
                        .collect()
                }
            }
        }
    }
}

fn fan_of(fan: FanInOut, shape: &Shape) -> usize {
    fan.for_shape(shape).max(1)
}

impl candle_nn::var_builder::SimpleBackend for SeededVarMap {
    fn get(&self, s: Shape, name: &str, h: Init, dtype: DType, dev: &Device) -> Result<Tensor> {
        let mut data = self.varmap.data().lock().expect("var map lock poisoned");
        if let Some(v) = data.get(name) {
            if v.shape() != &s {
                candle_core::bail!(
                    "variable {name}: shape {:?} requested, {:?} stored",
                    s,
                    v.shape()
                );
            }
            return Ok(v.as_tensor().clone());
        }
        let mut rng = self.rng_for(name);
        let values = draw(h, &s, &mut rng);
        let t = Tensor::from_vec(values, s, dev)?.to_dtype(dtype)?;
        let var = Var::from_tensor(&t)?;
        let out = var.as_tensor().clone();
        data.insert(name.to_string(), var);
        Ok(out)
    }

    fn get_unchecked(&self, name: &str, _dtype: DType, _dev: &Device) -> Result<Tensor> {
        let data = self.varmap.data().lock().expect("var map lock poisoned");
        match data.get(name) {
            Some(v) => Ok(v.as_tensor().clone()),
            None => candle_core::bail!("variable {name} does not exist"),
        }
    }

    fn contains_tensor(&self, name: &str) -> bool {
        self.varmap
            .data()
            .lock()
            .expect("var map lock poisoned")
            .contains_key(name)
    }
}

/// PyTorch's default Conv2d init (kaiming_uniform with a = √5): U(−1/√fan_in, 1/√fan_in) for weight and bias.
pub fn torch_default_conv(fan_in: usize) -> Init {
    let b = 1.0 / (fan_in.max(1) as f64).sqrt();
    Init::Uniform { lo: -b, up: b }
}

/// torchvision ResNet's init: kaiming_normal(mode = fan_out, relu).
pub fn kaiming_fan_out() -> Init {
    Init::Kaiming {
        dist: NormalOrUniform::Normal,
        fan: FanInOut::FanOut,
        non_linearity: candle_nn::init::NonLinearity::ReLU,
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn same_seed_same_weights_any_order() {
        let a = SeededVarMap::new(7);
        let b = SeededVarMap::new(7);
        let c = SeededVarMap::new(8);
        let vb_a = a.var_builder(DType::F32, &Device::Cpu);
        let vb_b = b.var_builder(DType::F32, &Device::Cpu);
        let vb_c = c.var_builder(DType::F32, &Device::Cpu);
        let x1 = vb_a.get_with_hints((3, 4), "x", kaiming_fan_out()).unwrap();
        let _y = vb_b
            .get_with_hints(
                (2,),
                "y",
                Init::Randn {
                    mean: 0.,
                    stdev: 1.,
                },
            )
            .unwrap();
        let x2 = vb_b.get_with_hints((3, 4), "x", kaiming_fan_out()).unwrap();
        let x3 = vb_c.get_with_hints((3, 4), "x", kaiming_fan_out()).unwrap();
        let v1: Vec<f32> = x1.flatten_all().unwrap().to_vec1().unwrap();
        let v2: Vec<f32> = x2.flatten_all().unwrap().to_vec1().unwrap();
        let v3: Vec<f32> = x3.flatten_all().unwrap().to_vec1().unwrap();
        assert_eq!(v1, v2);
        assert_ne!(v1, v3);
        // kaiming fan_out on (3, 4): fan_out = 3, std = sqrt(2/3)
        assert!(v1.iter().all(|v| v.abs() < 5.0));
    }
}
