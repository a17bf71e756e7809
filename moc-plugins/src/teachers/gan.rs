//! The least-squares GAN of GoalGAN (Florensa et al. 2018) in burn, shared by `goal-gan` and
//! `initial-gan`.
//!
//! Generator: noise `z ~ N(0, I)` of the task dimension -> 256 -> 256 (ReLU) -> task in
//! `[-1, 1]^d` (tanh). Discriminator: task -> 128 -> 128 (leaky ReLU 0.2) -> score.
//! Losses (LSGAN with a = -1, b = 1, c = 0): D minimises
//! `y (D(x) - 1)^2 + (1 - y)(D(x) + 1)^2 + (D(G(z)) + 1)^2`, G minimises `D(G(z))^2`, where
//! `y = 1` marks goals of intermediate difficulty. RMSProp (burn's, with TensorFlow's decay 0.9
//! and no momentum, as the reference code used `tf.train.RMSPropOptimizer`), one D and one G
//! step per iteration on batches drawn with replacement. Every parameter and every noise draw
//! comes from the teacher's seeded RNG.

use burn::module::{Module, Param, ParamId};
use burn::nn::Linear;
use burn::optim::{GradientsParams, ModuleOptimizer, RmsPropConfig};
use burn::tensor::activation::{leaky_relu, relu, tanh};
use moc_api::backend::{Device, Tensor, device, seeded_linear, tensor2, to_vec};
use moc_api::{MocError, Result};
use rand::Rng;
use serde::{Deserialize, Serialize};

use super::std_normal;

/// The generator: noise -> `[-1, 1]^d`.
#[derive(Module, Debug)]
pub struct Generator {
    l1: Linear,
    l2: Linear,
    l3: Linear,
}

impl Generator {
    fn forward(&self, z: Tensor<2>) -> Tensor<2> {
        let h = relu(self.l1.forward(z));
        let h = relu(self.l2.forward(h));
        tanh(self.l3.forward(h))
    }
}

/// The discriminator: task in `[-1, 1]^d` -> score.
#[derive(Module, Debug)]
pub struct Discriminator {
    l1: Linear,
    l2: Linear,
    l3: Linear,
}

impl Discriminator {
    fn forward(&self, x: Tensor<2>) -> Tensor<2> {
        let h = leaky_relu(self.l1.forward(x), 0.2);
        let h = leaky_relu(self.l2.forward(h), 0.2);
        self.l3.forward(h)
    }
}

/// Network and optimiser sizes.
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct GanShape {
    /// Generator hidden width (256).
    pub generator_hidden: usize,
    /// Discriminator hidden width (128).
    pub discriminator_hidden: usize,
    /// RMSProp learning rate of both nets (1e-3).
    pub learning_rate: f64,
    /// Minibatch size (64).
    pub batch_size: usize,
}

impl Default for GanShape {
    fn default() -> Self {
        Self {
            generator_hidden: 256,
            discriminator_hidden: 128,
            learning_rate: 1e-3,
            batch_size: 64,
        }
    }
}

/// A GAN over `[-1, 1]^dim`.
pub struct Gan {
    dim: usize,
    shape: GanShape,
    device: Device,
    generator: Generator,
    discriminator: Discriminator,
    opt_g: ModuleOptimizer,
    opt_d: ModuleOptimizer,
}

fn rmsprop() -> ModuleOptimizer {
    RmsPropConfig::new()
        .with_alpha(0.9)
        .with_momentum(0.0)
        .init()
}

/// One linear layer as plain data, parameter ids included (the optimiser state is keyed by them).
#[derive(Clone, Debug, Serialize, Deserialize)]
struct LinearState {
    d_in: usize,
    d_out: usize,
    weight_id: u64,
    weight: Vec<f32>,
    bias_id: u64,
    bias: Vec<f32>,
}

impl LinearState {
    fn of(l: &Linear) -> Self {
        let [d_in, d_out] = l.weight.val().dims();
        let bias = l.bias.as_ref().expect("GAN layers have biases");
        Self {
            d_in,
            d_out,
            weight_id: l.weight.id.val(),
            weight: to_vec(l.weight.val()),
            bias_id: bias.id.val(),
            bias: to_vec(bias.val()),
        }
    }

    fn to_linear(&self, device: &Device) -> Result<Linear> {
        if self.weight.len() != self.d_in * self.d_out || self.bias.len() != self.d_out {
            return Err(MocError::invalid(
                "GAN checkpoint: layer sizes do not match",
            ));
        }
        let mut weight =
            Param::from_tensor(tensor2(self.weight.clone(), self.d_in, self.d_out, device));
        weight.id = ParamId::from(self.weight_id);
        let mut bias = Param::from_tensor(moc_api::backend::tensor1(self.bias.clone(), device));
        bias.id = ParamId::from(self.bias_id);
        Ok(Linear {
            weight,
            bias: Some(bias),
        })
    }
}

/// The whole GAN (weights and RMSProp state) as plain data.
#[derive(Clone, Debug, Serialize, Deserialize)]
pub struct GanState {
    generator: Vec<LinearState>,
    discriminator: Vec<LinearState>,
    /// burn's optimiser records (burnpack bytes).
    opt_g: Vec<u8>,
    opt_d: Vec<u8>,
}

impl Gan {
    /// A fresh GAN over `[-1, 1]^dim`, initialised from `rng`.
    pub fn new(dim: usize, shape: GanShape, rng: &mut impl Rng) -> Self {
        let device = device();
        let (gh, dh) = (shape.generator_hidden, shape.discriminator_hidden);
        let generator = Generator {
            l1: seeded_linear(rng, dim, gh, &device),
            l2: seeded_linear(rng, gh, gh, &device),
            l3: seeded_linear(rng, gh, dim, &device),
        };
        let discriminator = Discriminator {
            l1: seeded_linear(rng, dim, dh, &device),
            l2: seeded_linear(rng, dh, dh, &device),
            l3: seeded_linear(rng, dh, 1, &device),
        };
        Self {
            dim,
            shape,
            device,
            generator,
            discriminator,
            opt_g: rmsprop(),
            opt_d: rmsprop(),
        }
    }

    fn noise(&self, n: usize, rng: &mut impl Rng) -> Tensor<2> {
        let z = (0..n * self.dim).map(|_| std_normal(rng) as f32).collect();
        tensor2(z, n, self.dim, &self.device)
    }

    /// `n` generated points of `[-1, 1]^dim`.
    pub fn sample(&self, n: usize, rng: &mut impl Rng) -> Vec<Vec<f32>> {
        let z = self.noise(n, rng);
        let x = to_vec(self.generator.forward(z).detach());
        x.chunks(self.dim).map(<[f32]>::to_vec).collect()
    }

    /// Trains `iterations` rounds of one D and one G step on `goals` (in `[-1, 1]^dim`) with
    /// labels (`true`: goal of intermediate difficulty). Returns the last (D, G) losses.
    pub fn train(
        &mut self,
        goals: &[Vec<f32>],
        labels: &[bool],
        iterations: usize,
        rng: &mut impl Rng,
    ) -> (f32, f32) {
        assert_eq!(goals.len(), labels.len(), "one label per goal");
        if goals.is_empty() {
            return (0.0, 0.0);
        }
        let (b, d, lr) = (
            self.shape.batch_size.max(1),
            self.dim,
            self.shape.learning_rate,
        );
        let mut losses = (0.0, 0.0);
        for _ in 0..iterations {
            let mut x = Vec::with_capacity(b * d);
            let mut y = Vec::with_capacity(b);
            for _ in 0..b {
                let i = rng.random_range(0..goals.len());
                x.extend_from_slice(&goals[i]);
                y.push(f32::from(u8::from(labels[i])));
            }
            let x = tensor2(x, b, d, &self.device);
            let y = tensor2(y, b, 1, &self.device);

            // Discriminator step.
            let fake = self.generator.forward(self.noise(b, rng)).detach();
            let real = self.discriminator.forward(x);
            let pos = real.clone().sub_scalar(1.0).powi_scalar(2);
            let neg = real.add_scalar(1.0).powi_scalar(2);
            let one_minus_y = y.clone().neg().add_scalar(1.0);
            let d_fake = self
                .discriminator
                .forward(fake)
                .add_scalar(1.0)
                .powi_scalar(2);
            let d_loss = (y * pos + one_minus_y * neg).mean() + d_fake.mean();
            let grads = GradientsParams::from_grads(d_loss.backward(), &self.discriminator);
            let disc = self.discriminator.clone();
            self.discriminator = self.opt_d.step(lr, disc, grads);

            // Generator step.
            let g_out = self
                .discriminator
                .forward(self.generator.forward(self.noise(b, rng)));
            let g_loss = g_out.powi_scalar(2).mean();
            let grads = GradientsParams::from_grads(g_loss.backward(), &self.generator);
            let gen_ = self.generator.clone();
            self.generator = self.opt_g.step(lr, gen_, grads);

            losses = (to_vec(d_loss.detach())[0], to_vec(g_loss.detach())[0]);
        }
        losses
    }

    /// The GAN as plain data.
    pub fn state(&self) -> Result<GanState> {
        let bytes = |o: &ModuleOptimizer| {
            o.into_bytes()
                .map(|b| b.to_vec())
                .map_err(|e| MocError::invalid(format!("GAN optimiser state: {e:?}")))
        };
        let g = &self.generator;
        let dn = &self.discriminator;
        Ok(GanState {
            generator: [&g.l1, &g.l2, &g.l3].map(LinearState::of).to_vec(),
            discriminator: [&dn.l1, &dn.l2, &dn.l3].map(LinearState::of).to_vec(),
            opt_g: bytes(&self.opt_g)?,
            opt_d: bytes(&self.opt_d)?,
        })
    }

    /// Restores a state written by [`Gan::state`].
    pub fn load(&mut self, state: &GanState) -> Result<()> {
        let dev = &self.device;
        let layers = |v: &[LinearState]| -> Result<[Linear; 3]> {
            match v {
                [a, b, c] => Ok([a.to_linear(dev)?, b.to_linear(dev)?, c.to_linear(dev)?]),
                _ => Err(MocError::invalid(
                    "GAN checkpoint: expected 3 layers per net",
                )),
            }
        };
        let [l1, l2, l3] = layers(&state.generator)?;
        if l1.weight.val().dims()[0] != self.dim {
            return Err(MocError::invalid(
                "GAN checkpoint: task dimension does not match",
            ));
        }
        let generator = Generator { l1, l2, l3 };
        let [l1, l2, l3] = layers(&state.discriminator)?;
        let discriminator = Discriminator { l1, l2, l3 };
        let opt = |b: &[u8]| {
            rmsprop()
                .from_bytes(burn::tensor::Bytes::from_bytes_vec(b.to_vec()))
                .map_err(|e| MocError::invalid(format!("GAN optimiser state: {e:?}")))
        };
        self.opt_g = opt(&state.opt_g)?;
        self.opt_d = opt(&state.opt_d)?;
        self.generator = generator;
        self.discriminator = discriminator;
        Ok(())
    }
}
