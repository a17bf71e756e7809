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
//! Every parameter and every noise draw comes from the teacher's seeded RNG.

use burn::module::{Module, Param, ParamId};
use burn::nn::Linear;
use burn::optim::{
    GradientsParams, LearningRate, ModuleOptimizer, Optimizer, RecordState, StateSink, StateSource,
};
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
    opt_g: ModuleOptimizer,
    opt_d: ModuleOptimizer,
}

/// TensorFlow 1's `tf.train.RMSPropOptimizer` without momentum:
/// `ms <- decay ms + (1 - decay) g^2` (with `ms` initially 1), `theta <- theta - lr g / sqrt(ms + eps)`.
#[derive(Clone, Debug)]
pub struct TfRmsProp {
    decay: f32,
    epsilon: f32,
}

impl Default for TfRmsProp {
    fn default() -> Self {
        Self {
            decay: 0.9,
            epsilon: 1e-10,
        }
    }
}

/// The mean-square slot of one parameter.
#[derive(Clone)]
pub struct TfRmsPropState<const D: usize> {
    ms: Tensor<D>,
}

impl<const D: usize> RecordState for TfRmsPropState<D> {
    fn state_flatten(&self, prefix: &str, out: &mut StateSink) {
        out.push_tensor(prefix, "ms", self.ms.clone().into_data());
    }

    fn state_unflatten(prefix: &str, src: &mut StateSource, device: &Device) -> Option<Self> {
        let ms = Tensor::<D>::from_data(src.take_tensor(prefix, "ms")?, device);
        Some(Self { ms })
    }
}

impl Optimizer for TfRmsProp {
    type State<const D: usize> = TfRmsPropState<D>;

    fn step<const D: usize>(
        &self,
        lr: LearningRate,
        tensor: Tensor<D>,
        grad: Tensor<D>,
        state: Option<Self::State<D>>,
    ) -> (Tensor<D>, Option<Self::State<D>>) {
        let ms = state.map_or_else(|| grad.ones_like(), |s| s.ms);
        let ms = ms.mul_scalar(self.decay) + grad.clone().square().mul_scalar(1.0 - self.decay);
        let delta = grad
            .div(ms.clone().add_scalar(self.epsilon).sqrt())
            .mul_scalar(lr);
        (tensor - delta, Some(TfRmsPropState { ms }))
    }

    fn to_device<const D: usize>(state: Self::State<D>, device: &Device) -> Self::State<D> {
        TfRmsPropState {
            ms: state.ms.to_device(device),
        }
    }
}

fn rmsprop() -> ModuleOptimizer {
    ModuleOptimizer::from(TfRmsProp::default())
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
            let grads = GradientsParams::from_grads(d_loss.backward(), &self.discriminator);
            let disc = self.discriminator.clone();
            self.discriminator = self.opt_d.step(lr, disc, grads);

            // Generator, on the same noise.
            let g_loss = generator_loss(self.discriminator.forward(self.generator.forward(z)));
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
        let grads = GradientsParams::from_grads(layer.forward(x).sum().backward(), &layer);
        let mut opt = rmsprop();
        let stepped = opt.step(1e-3, layer, grads);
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
}
