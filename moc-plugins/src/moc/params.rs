//! The generator's parameters `theta_h` as plain buffers, and the outer step's Adam.
//!
//! The master copy of every parameter tensor is a `Vec<f32>` (like PPO's): the float
//! generator reads the buffers, the outer step's gradients come back as buffers and Adam
//! runs in plain Rust, so parameters *and* Adam's moments round-trip exactly through a
//! checkpoint. [`Params::tensors`] gives autodiff leaves for the burn reference.

use moc_api::backend::{Device, Tensor, tensor2};
use moc_api::{MocError, Result};
use rand::Rng;
use serde::{Deserialize, Serialize};

use super::exact::f32_bits_nested;
use crate::agents::dense::adam_update;

/// Named `[rows, cols]` parameter tensors (a vector is `[1, n]`, so a bias broadcasts over
/// rows).
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct Params {
    /// `(name, [rows, cols])` of each tensor, in a fixed order.
    pub specs: Vec<(String, [usize; 2])>,
    /// Row-major values of each tensor.
    #[serde(with = "f32_bits_nested")]
    pub values: Vec<Vec<f32>>,
}

impl Params {
    /// No tensors yet.
    pub fn new() -> Self {
        Self {
            specs: vec![],
            values: vec![],
        }
    }

    /// Adds a tensor drawn uniformly from `[-bound, bound]` (seeded); returns its index.
    pub fn add_uniform(
        &mut self,
        rng: &mut impl Rng,
        name: impl Into<String>,
        dims: [usize; 2],
        bound: f32,
    ) -> usize {
        let v = (0..dims[0] * dims[1])
            .map(|_| rng.random_range(-bound..=bound))
            .collect();
        self.specs.push((name.into(), dims));
        self.values.push(v);
        self.values.len() - 1
    }

    /// A weight `[d_in, d_out]` and a bias `[1, d_out]`, both in `+-1/sqrt(d_in)` (PyTorch's
    /// default for a linear layer); returns their indices.
    pub fn add_linear(
        &mut self,
        rng: &mut impl Rng,
        name: &str,
        d_in: usize,
        d_out: usize,
    ) -> (usize, usize) {
        let bound = 1.0 / (d_in as f32).sqrt();
        self.add_linear_with_bound(rng, name, d_in, d_out, bound)
    }

    /// A weight and a bias drawn in `+-bound`.
    pub fn add_linear_with_bound(
        &mut self,
        rng: &mut impl Rng,
        name: &str,
        d_in: usize,
        d_out: usize,
        bound: f32,
    ) -> (usize, usize) {
        let w = self.add_uniform(rng, format!("{name}.weight"), [d_in, d_out], bound);
        let b = self.add_uniform(rng, format!("{name}.bias"), [1, d_out], bound);
        (w, b)
    }

    /// The tensors on `device`; `track` makes them autodiff leaves whose gradients the outer
    /// step reads.
    pub fn tensors(&self, device: &Device, track: bool) -> Vec<Tensor<2>> {
        self.specs
            .iter()
            .zip(&self.values)
            .map(|((_, [r, c]), v)| {
                let t = tensor2(v.clone(), *r, *c, device);
                if track { t.require_grad() } else { t }
            })
            .collect()
    }

    /// Replaces the values by `values` (same shapes), e.g. from a pre-training file.
    pub fn set_values(&mut self, values: Vec<Vec<f32>>) -> Result<()> {
        if values.len() != self.values.len()
            || values
                .iter()
                .zip(&self.values)
                .any(|(a, b)| a.len() != b.len())
        {
            return Err(MocError::invalid(
                "saved Hyper-RNN has a different shape (modules, hidden sizes or env differ)",
            ));
        }
        self.values = values;
        Ok(())
    }
}

impl Default for Params {
    fn default() -> Self {
        Self::new()
    }
}

/// Adam (Kingma & Ba) with bias correction, on plain buffers:
/// `m <- b1 m + (1 - b1) g`, `v <- b2 v + (1 - b2) g^2`,
/// `theta <- theta - lr * (m / (1 - b1^t)) / (sqrt(v / (1 - b2^t)) + eps)`.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct Adam {
    /// Steps taken (`t`).
    pub steps: u64,
    /// First moments, one buffer per parameter tensor.
    #[serde(with = "f32_bits_nested")]
    pub m: Vec<Vec<f32>>,
    /// Second moments.
    #[serde(with = "f32_bits_nested")]
    pub v: Vec<Vec<f32>>,
}

const BETA1: f32 = 0.9;
const BETA2: f32 = 0.999;
const EPS: f32 = 1e-8;

impl Adam {
    /// Zero moments for `params`.
    pub fn new(params: &Params) -> Self {
        let zeros = || params.values.iter().map(|v| vec![0.0; v.len()]).collect();
        Self {
            steps: 0,
            m: zeros(),
            v: zeros(),
        }
    }

    /// One step with gradients `grads` (one buffer per tensor; `None`: no gradient arrived,
    /// the tensor's moments still decay as PyTorch's Adam does with a zero gradient).
    pub fn step(&mut self, params: &mut Params, grads: &[Option<Vec<f32>>], lr: f32) {
        self.steps += 1;
        let t = self.steps as i32;
        let (c1, c2) = (1.0 - BETA1.powi(t), 1.0 - BETA2.powi(t));
        // The same step as `lr * (m / c1) / (sqrt(v / c2) + eps)`, with the bias corrections
        // folded into two scalars (PPO's vectorised kernel).
        let (step, inv_bc2_sqrt) = (lr / c1, 1.0 / c2.sqrt());
        let mut zeros = vec![];
        for (k, theta) in params.values.iter_mut().enumerate() {
            let g = match &grads[k] {
                Some(g) => g.as_slice(),
                None => {
                    zeros.resize(theta.len(), 0.0);
                    &zeros[..theta.len()]
                }
            };
            let (m, v) = (&mut self.m[k], &mut self.v[k]);
            adam_update(theta, g, m, v, BETA1, BETA2, step, inv_bc2_sqrt, EPS);
        }
    }
}

/// Reads the gradient of every leaf (`None` where none arrived).
pub fn gradients(
    leaves: &[Tensor<2>],
    grads: &moc_api::burn::tensor::Gradients,
) -> Vec<Option<Vec<f32>>> {
    leaves
        .iter()
        .map(|t| t.grad(grads).map(moc_api::backend::to_vec))
        .collect()
}

#[cfg(test)]
mod tests {
    use super::*;
    use rand::SeedableRng;

    /// Adam's first step moves every coordinate by `lr` against the gradient's sign, and
    /// moments round-trip exactly through JSON.
    #[test]
    fn adam_first_step_and_exact_round_trip() {
        let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(0);
        let mut p = Params::new();
        p.add_uniform(&mut rng, "w", [2, 2], 1.0);
        let before = p.values[0].clone();
        let mut adam = Adam::new(&p);
        adam.step(&mut p, &[Some(vec![0.5, -2.0, 1e-3, -1e-3])], 0.1);
        for ((a, b), s) in p.values[0].iter().zip(&before).zip([-1.0, 1.0, -1.0, 1.0]) {
            assert!((a - b - 0.1 * s).abs() < 1e-4, "{a} {b}");
        }
        let text = serde_json::to_string(&(&p, &adam)).unwrap();
        let (p2, a2): (Params, Adam) = serde_json::from_str(&text).unwrap();
        assert_eq!((p2, a2), (p, adam));
    }
}
