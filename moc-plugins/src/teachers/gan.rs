//! The least-squares GAN of GoalGAN (Florensa et al. 2018) in burn, shared by `goal-gan` and
//! `initial-gan`, after TeachMyAgent's `teachers/utils/gan/gan.py` (rllab-curriculum's FCGAN).
//!
//! Generator: noise `z ~ N(0, I)` of the task dimension -> 256 -> 256 (ReLU) -> task in
//! `[-1, 1]^d` (tanh). Discriminator: task -> 128 -> 128 (leaky ReLU 0.2) -> score. Weights
//! Glorot-uniform, biases zero (TensorFlow's `xavier_initializer` and `dense` defaults).
//!
//! One iteration (`FCGAN.train` with one D and one G step): a real batch `x` with labels `y`
//! (`y = 1` marks a goal of intermediate difficulty) taken in order from the goal list, cycling
//! (`batch_feed_array`), and a generated batch `G(z)` labelled 0. D minimises the mean over the
//! stacked real and generated rows of `(2 y - 1 - D(x))^2`; then G minimises
//! `mean (D(G(z)) - 1)^2` on the same `z` (`gan_type = "lsgan"`: the reference's generator loss;
//! the LSGAN paper's `D(G(z))^2` variant is not used).
//!
//! Optimiser: TensorFlow 1's `RMSPropOptimizer(0.001)` written out ([`TfRmsProp`]): decay 0.9,
//! no momentum, epsilon 1e-10 inside the square root, and the mean-square slot initialised to
//! ones (burn's RMSProp starts it at zero, which makes the first steps ~3x the learning rate).
//! The slots are kept per layer here rather than in burn's `ModuleOptimizer`, whose saved bytes
//! follow a hash map's order and so differ between two saves of the same state.
//! Every parameter and every noise draw comes from the teacher's seeded RNG.

use burn::module::{Module, Param, ParamId};
use burn::nn::Linear;
use burn::optim::GradientsParams;
use burn::tensor::activation::{leaky_relu, relu, tanh};
use moc_api::backend::{Device, Tensor, device, seeded_linear_with_bound, tensor2, to_vec};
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

/// LSGAN discriminator loss of `FCGAN` (`gan_type = "lsgan"`): the mean over the stacked real
/// and generated rows of `(2 y - 1 - D(x))^2`, generated rows labelled `y = 0`.
pub fn discriminator_loss(real: Tensor<2>, labels: Tensor<2>, fake: Tensor<2>) -> Tensor<1> {
    let rows = (real.dims()[0] + fake.dims()[0]) as f32;
    let real_err = labels
        .mul_scalar(2.0)
        .sub_scalar(1.0)
        .sub(real)
        .powi_scalar(2)
        .sum();
    let fake_err = fake.add_scalar(1.0).powi_scalar(2).sum();
    (real_err + fake_err).div_scalar(rows)
}

/// LSGAN generator loss of `FCGAN`: `mean (D(G(z)) - 1)^2`.
pub fn generator_loss(fake: Tensor<2>) -> Tensor<1> {
    fake.sub_scalar(1.0).powi_scalar(2).mean()
}

/// A GAN over `[-1, 1]^dim`.
pub struct Gan {
    dim: usize,
    shape: GanShape,
    device: Device,
    generator: Generator,
    discriminator: Discriminator,
    opt_g: TfRmsProp,
    opt_d: TfRmsProp,
}

/// TensorFlow 1's `tf.train.RMSPropOptimizer` without momentum, for one net of three layers:
/// `ms <- decay ms + (1 - decay) g^2` (with `ms` initially 1),
/// `theta <- theta - lr g / sqrt(ms + eps)`.
#[derive(Clone, Debug)]
pub struct TfRmsProp {
    decay: f32,
    epsilon: f32,
    /// Mean-square slots (weight, bias) of each layer; `None` until its first step.
    slots: Vec<Option<(Tensor<2>, Tensor<1>)>>,
}

impl TfRmsProp {
    /// Fresh slots for `layers` layers, decay 0.9, epsilon 1e-10.
    pub fn new(layers: usize) -> Self {
        Self {
            decay: 0.9,
            epsilon: 1e-10,
            slots: vec![None; layers],
        }
    }

    /// One step of layer `k` with the gradients in `grads` (unchanged without gradients).
    pub fn step_layer(
        &mut self,
        k: usize,
        layer: Linear,
        grads: &mut GradientsParams,
        lr: f64,
    ) -> Linear {
        let Linear { weight, bias } = layer;
        let bias = bias.expect("GAN layers have biases");
        let (Some(gw), Some(gb)) = (grads.remove::<2>(weight.id), grads.remove::<1>(bias.id))
        else {
            return Linear {
                weight,
                bias: Some(bias),
            };
        };
        let (ms_w, ms_b) = self.slots[k]
            .take()
            .unwrap_or_else(|| (gw.ones_like(), gb.ones_like()));
        let (weight, ms_w) = self.update(weight, gw, ms_w, lr);
        let (bias, ms_b) = self.update(bias, gb, ms_b, lr);
        self.slots[k] = Some((ms_w, ms_b));
        Linear {
            weight,
            bias: Some(bias),
        }
    }

    fn update<const D: usize>(
        &self,
        param: Param<Tensor<D>>,
        grad: Tensor<D>,
        ms: Tensor<D>,
        lr: f64,
    ) -> (Param<Tensor<D>>, Tensor<D>) {
        let ms = ms.mul_scalar(self.decay) + grad.clone().square().mul_scalar(1.0 - self.decay);
        let delta = grad
            .div(ms.clone().add_scalar(self.epsilon).sqrt())
            .mul_scalar(lr);
        let param = param.map(|t| Tensor::from_inner(t.inner() - delta).require_grad());
        (param, ms)
    }

    /// The slots as plain data.
    fn state(&self) -> Vec<Option<(Vec<f32>, Vec<f32>)>> {
        self.slots
            .iter()
            .map(|s| {
                s.as_ref()
                    .map(|(w, b)| (to_vec(w.clone()), to_vec(b.clone())))
            })
            .collect()
    }

    /// Restores slots written by [`TfRmsProp::state`] for `layers` (their sizes checked).
    fn load(
        layers: &[&Linear],
        slots: &[Option<(Vec<f32>, Vec<f32>)>],
        device: &Device,
    ) -> Result<Self> {
        if slots.len() != layers.len() {
            return Err(MocError::invalid(
                "GAN checkpoint: optimiser slots do not match the layers",
            ));
        }
        let mut opt = Self::new(layers.len());
        for (k, (slot, layer)) in slots.iter().zip(layers).enumerate() {
            let Some((w, b)) = slot else { continue };
            let [d_in, d_out] = layer.weight.val().dims();
            if w.len() != d_in * d_out || b.len() != d_out {
                return Err(MocError::invalid(
                    "GAN checkpoint: optimiser slot sizes do not match the layers",
                ));
            }
            // The slots live on the inner (non-autodiff) backend, as gradients do.
            opt.slots[k] = Some((
                tensor2(w.clone(), d_in, d_out, device).inner(),
                moc_api::backend::tensor1(b.clone(), device).inner(),
            ));
        }
        Ok(opt)
    }
}

/// A layer initialised as TensorFlow's `dense` with `xavier_initializer`: weights uniform in
/// `+-sqrt(6 / (d_in + d_out))`, biases zero.
fn glorot_linear(rng: &mut impl Rng, d_in: usize, d_out: usize, device: &Device) -> Linear {
    let bound = (6.0 / (d_in + d_out) as f32).sqrt();
    seeded_linear_with_bound(rng, d_in, d_out, bound, 0.0, device)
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
    /// RMSProp mean-square slots (weight, bias) per layer, `None` before a layer's first step.
    opt_g: Vec<Option<(Vec<f32>, Vec<f32>)>>,
    opt_d: Vec<Option<(Vec<f32>, Vec<f32>)>>,
}

impl Gan {
    /// A fresh GAN over `[-1, 1]^dim`, initialised from `rng`.
    pub fn new(dim: usize, shape: GanShape, rng: &mut impl Rng) -> Self {
        let device = device();
        let (gh, dh) = (shape.generator_hidden, shape.discriminator_hidden);
        let generator = Generator {
            l1: glorot_linear(rng, dim, gh, &device),
            l2: glorot_linear(rng, gh, gh, &device),
            l3: glorot_linear(rng, gh, dim, &device),
        };
        let discriminator = Discriminator {
            l1: glorot_linear(rng, dim, dh, &device),
            l2: glorot_linear(rng, dh, dh, &device),
            l3: glorot_linear(rng, dh, 1, &device),
        };
        Self {
            dim,
            shape,
            device,
            generator,
            discriminator,
            opt_g: TfRmsProp::new(3),
            opt_d: TfRmsProp::new(3),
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
        let n = goals.len();
        // `batch_feed_array`: the whole list when it fits a batch, else consecutive windows of
        // `b` goals, wrapping around.
        let real = b.min(n);
        let mut start = 0usize;
        let mut losses = (0.0, 0.0);
        for _ in 0..iterations {
            let mut x = Vec::with_capacity(real * d);
            let mut y = Vec::with_capacity(real);
            for k in 0..real {
                let i = (start + k) % n;
                x.extend_from_slice(&goals[i]);
                y.push(f32::from(u8::from(labels[i])));
            }
            if n > b {
                start = (start + b) % n;
            }
            let x = tensor2(x, real, d, &self.device);
            let y = tensor2(y, real, 1, &self.device);
            let z = self.noise(b, rng);

            let fake = self.generator.forward(z.clone()).detach();
            let d_loss = discriminator_loss(
                self.discriminator.forward(x),
                y,
                self.discriminator.forward(fake),
            );
            let mut grads = GradientsParams::from_grads(d_loss.backward(), &self.discriminator);
            let Discriminator { l1, l2, l3 } = self.discriminator.clone();
            let o = &mut self.opt_d;
            self.discriminator = Discriminator {
                l1: o.step_layer(0, l1, &mut grads, lr),
                l2: o.step_layer(1, l2, &mut grads, lr),
                l3: o.step_layer(2, l3, &mut grads, lr),
            };

            // Generator, on the same noise.
            let g_loss = generator_loss(self.discriminator.forward(self.generator.forward(z)));
            let mut grads = GradientsParams::from_grads(g_loss.backward(), &self.generator);
            let Generator { l1, l2, l3 } = self.generator.clone();
            let o = &mut self.opt_g;
            self.generator = Generator {
                l1: o.step_layer(0, l1, &mut grads, lr),
                l2: o.step_layer(1, l2, &mut grads, lr),
                l3: o.step_layer(2, l3, &mut grads, lr),
            };

            losses = (to_vec(d_loss.detach())[0], to_vec(g_loss.detach())[0]);
        }
        losses
    }

    /// The GAN as plain data.
    pub fn state(&self) -> Result<GanState> {
        let g = &self.generator;
        let dn = &self.discriminator;
        Ok(GanState {
            generator: [&g.l1, &g.l2, &g.l3].map(LinearState::of).to_vec(),
            discriminator: [&dn.l1, &dn.l2, &dn.l3].map(LinearState::of).to_vec(),
            opt_g: self.opt_g.state(),
            opt_d: self.opt_d.state(),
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
        let (g, dn) = (&generator, &discriminator);
        self.opt_g = TfRmsProp::load(&[&g.l1, &g.l2, &g.l3], &state.opt_g, dev)?;
        self.opt_d = TfRmsProp::load(&[&dn.l1, &dn.l2, &dn.l3], &state.opt_d, dev)?;
        self.generator = generator;
        self.discriminator = discriminator;
        Ok(())
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use rand::SeedableRng;

    fn col(v: &[f32]) -> Tensor<2> {
        tensor2(v.to_vec(), v.len(), 1, &device())
    }

    /// The reference's losses, by hand: D on real scores (0.5, 0.5) with labels (1, 0) and a
    /// generated score 0 gives (0.25 + 2.25 + 1) / 3; G on a generated score 0.2 gives 0.64
    /// (the LSGAN-paper variant `D(G(z))^2` would give 0.04).
    #[test]
    fn losses_are_the_reference_lsgan_losses() {
        let d = discriminator_loss(col(&[0.5, 0.5]), col(&[1.0, 0.0]), col(&[0.0]));
        assert!((to_vec(d)[0] - 3.5 / 3.0).abs() < 1e-6);
        let g = generator_loss(col(&[0.2]));
        assert!((to_vec(g)[0] - 0.64).abs() < 1e-6);
    }

    /// One step from a fresh state with gradient 2: TensorFlow's slot starts at 1, so
    /// `ms = 0.9 + 0.1 * 4 = 1.3` and the step is `lr * 2 / sqrt(1.3)` (a zero-initialised slot
    /// would give `lr * 2 / sqrt(0.4)`, 1.8 times larger).
    #[test]
    fn rmsprop_is_tensorflow_1s() {
        let dev = device();
        let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(0);
        let layer = glorot_linear(&mut rng, 1, 1, &dev);
        let w0 = to_vec(layer.weight.val())[0];
        let x = tensor2(vec![2.0], 1, 1, &dev);
        let mut grads = GradientsParams::from_grads(layer.forward(x).sum().backward(), &layer);
        let mut opt = TfRmsProp::new(1);
        let stepped = opt.step_layer(0, layer, &mut grads, 1e-3);
        let w1 = to_vec(stepped.weight.val())[0];
        let expected = 1e-3 * 2.0 / 1.3f32.sqrt();
        assert!(
            ((w0 - w1) - expected).abs() < 1e-7,
            "{} vs {expected}",
            w0 - w1
        );
        // Biases start at zero (TensorFlow's dense default).
        let b = to_vec(stepped.bias.unwrap().val())[0];
        assert!((b + 1e-3).abs() < 1e-7, "bias {b}");
    }

    /// Two saves of the same trained GAN are equal, and a loaded GAN saves the same state and
    /// trains on identically (burn's `ModuleOptimizer` bytes followed a hash map's order).
    #[test]
    fn the_saved_state_is_canonical_and_resumes_exactly() {
        let shape = GanShape {
            generator_hidden: 8,
            discriminator_hidden: 8,
            batch_size: 4,
            learning_rate: 1e-3,
        };
        let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(1);
        let mut gan = Gan::new(2, shape, &mut rng);
        let goals = vec![vec![0.1, 0.2], vec![-0.5, 0.3], vec![0.9, -0.9]];
        let labels = [true, false, true];
        gan.train(&goals, &labels, 3, &mut rng);
        let a = serde_json::to_value(gan.state().unwrap()).unwrap();
        let b = serde_json::to_value(gan.state().unwrap()).unwrap();
        assert_eq!(a, b);
        let mut other = Gan::new(2, shape, &mut rand_chacha::ChaCha8Rng::seed_from_u64(9));
        other.load(&gan.state().unwrap()).unwrap();
        assert_eq!(serde_json::to_value(other.state().unwrap()).unwrap(), a);
        let (mut r1, mut r2) = (rng.clone(), rng);
        gan.train(&goals, &labels, 3, &mut r1);
        other.train(&goals, &labels, 3, &mut r2);
        assert_eq!(
            serde_json::to_value(gan.state().unwrap()).unwrap(),
            serde_json::to_value(other.state().unwrap()).unwrap()
        );
    }
}
