//! The one numeric backend: burn on the CPU, with autodiff.
//!
//! burn 0.22 chooses the backend at run time through the [`Device`], so every trait here is
//! non-generic. The default device is ndarray + autodiff; the `flex` feature switches to
//! burn's flex CPU backend without touching any other code.

use rand::Rng;

pub use burn::module::{Module, Param};
pub use burn::tensor::{Device, Tensor, TensorData};

/// The device every moc tensor lives on: the CPU backend with autodiff enabled.
pub fn device() -> Device {
    base_device().autodiff()
}

/// The CPU backend without autodiff (for inference paths that never need gradients).
pub fn inference_device() -> Device {
    base_device()
}

#[cfg(not(feature = "flex"))]
#[allow(deprecated)] // burn 0.22 deprecates ndarray in favour of flex; see docs/architecture.md
fn base_device() -> Device {
    Device::ndarray()
}

#[cfg(feature = "flex")]
fn base_device() -> Device {
    Device::flex()
}

/// A `[rows, cols]` tensor from row-major values.
pub fn tensor2(values: Vec<f32>, rows: usize, cols: usize, device: &Device) -> Tensor<2> {
    assert_eq!(
        values.len(),
        rows * cols,
        "tensor2: {rows}x{cols} needs {} values",
        rows * cols
    );
    Tensor::from_data(TensorData::new(values, [rows, cols]), device)
}

/// A `[n]` tensor from values.
pub fn tensor1(values: Vec<f32>, device: &Device) -> Tensor<1> {
    let n = values.len();
    Tensor::from_data(TensorData::new(values, [n]), device)
}

/// Maps `u` in `[-1, 1]^n` onto a bounded box, `centre + half_width * u` (the tensor form of
/// [`crate::BoxSpace::from_unit`]; differentiable in `u`).
pub fn unit_to_box(u: Tensor<1>, space: &crate::BoxSpace) -> Tensor<1> {
    let device = u.device();
    let (centre, half) = space.centre_and_half_width();
    u * tensor1(half, &device) + tensor1(centre, &device)
}

/// The values of a float tensor, row-major.
pub fn to_vec<const D: usize>(t: Tensor<D>) -> Vec<f32> {
    t.into_data()
        .convert::<f32>()
        .try_into_vec::<f32>()
        .expect("float tensor data")
}

/// A `[rows, cols]` tensor drawn uniformly from `[-bound, bound]` with a seeded RNG.
///
/// burn's own initialisers draw from a process-wide RNG; runs in parallel threads would then
/// not be reproducible, so every moc parameter is drawn from the run's own RNG.
pub fn uniform2(
    rng: &mut impl Rng,
    rows: usize,
    cols: usize,
    bound: f32,
    device: &Device,
) -> Tensor<2> {
    let v = (0..rows * cols)
        .map(|_| rng.random_range(-bound..=bound))
        .collect();
    tensor2(v, rows, cols, device)
}

/// A `[n]` tensor drawn uniformly from `[-bound, bound]` with a seeded RNG.
pub fn uniform1(rng: &mut impl Rng, n: usize, bound: f32, device: &Device) -> Tensor<1> {
    tensor1(
        (0..n).map(|_| rng.random_range(-bound..=bound)).collect(),
        device,
    )
}

/// A linear layer `y = x W + b` with `W [d_in, d_out]` drawn like PyTorch's default
/// (uniform in `+-1/sqrt(d_in)`) from a seeded RNG.
pub fn seeded_linear(
    rng: &mut impl Rng,
    d_in: usize,
    d_out: usize,
    device: &Device,
) -> burn::nn::Linear {
    let bound = 1.0 / (d_in as f32).sqrt();
    seeded_linear_with_bound(rng, d_in, d_out, bound, bound, device)
}

/// A linear layer with explicit uniform bounds for weight and bias (e.g. orthogonal-like small
/// output layers of a policy).
pub fn seeded_linear_with_bound(
    rng: &mut impl Rng,
    d_in: usize,
    d_out: usize,
    weight_bound: f32,
    bias_bound: f32,
    device: &Device,
) -> burn::nn::Linear {
    burn::nn::Linear {
        weight: Param::from_tensor(uniform2(rng, d_in, d_out, weight_bound, device)),
        bias: Some(Param::from_tensor(uniform1(rng, d_out, bias_bound, device))),
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use rand::SeedableRng;

    #[test]
    fn seeded_linear_is_reproducible_and_differentiable() {
        let dev = device();
        let mk = || {
            let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(7);
            seeded_linear(&mut rng, 3, 2, &dev)
        };
        let (a, b) = (mk(), mk());
        assert_eq!(to_vec(a.weight.val()), to_vec(b.weight.val()));
        let x = tensor2(vec![1.0, 2.0, 3.0], 1, 3, &dev);
        let y = a.forward(x).sum();
        let grads = y.backward();
        let g = a.weight.grad(&grads).expect("weight gradient");
        // d(sum(xW + b))/dW = x^T 1: every column equals x.
        assert_eq!(to_vec(g), vec![1.0, 1.0, 2.0, 2.0, 3.0, 3.0]);
    }
}
