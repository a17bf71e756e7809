//! MOC curriculum modules. Each is a Base-RNN declaration whose weights the host's Hyper-RNN
//! generates from the module's role one-hot; the module only says what the output means.
//! A new module is one new file here (or a native plugin): the host gives it a one-hot slot.

pub mod abstract_memory;
pub mod initial_state;
pub mod objectives;
pub mod reward_shaping;
pub mod subgoal;

use moc_api::backend::{Tensor, tensor1};
use moc_api::{BoxSpace, Result};

/// Maps `tanh(y)` of the first row of `y [1, n]` into `space`: `centre + half_width * tanh(y)`.
/// Differentiable in `y`; the result lies strictly inside the box.
pub fn squash_into(space: &BoxSpace, y: Tensor<2>) -> Result<Tensor<1>> {
    if !space.is_bounded() {
        return Err(moc_api::MocError::invalid(
            "curriculum target box must be bounded",
        ));
    }
    let device = y.device();
    let u = y.slice(0..1).squeeze_dim::<1>(0).tanh();
    let (centre, half) = space.centre_and_half_width();
    Ok(u * tensor1(half, &device) + tensor1(centre, &device))
}
