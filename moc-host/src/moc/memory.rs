//! MOC's abstract memory `M` (`K x W`), written by the curriculum and read by the agent.
//!
//! ```text
//! alpha_k = softmax_k( cos(M_k, a_{t'-1}) )
//! M      <- M * (1 - alpha e^T) + alpha a^T
//! c_abs   = alpha^T M
//! ```
//! The agent only receives `c_abs` as values in its context: there is no API through which it
//! could write `M`.

use burn::tensor::activation::softmax;
use moc_api::backend::Tensor;

/// One write + read of the memory. `memory [K, W]`, `a_prev`, `erase`, `add` `[W]`.
/// Returns `(alpha [K], new memory [K, W], c_abs [W])`; differentiable in every input.
pub fn write_and_read(
    memory: Tensor<2>,
    a_prev: Tensor<1>,
    erase: Tensor<1>,
    add: Tensor<1>,
) -> (Tensor<1>, Tensor<2>, Tensor<1>) {
    const EPS: f32 = 1e-8;
    let [k, w] = memory.dims();
    let a = a_prev.unsqueeze_dim::<2>(1); // [W, 1]
    let dots = memory.clone().matmul(a.clone()).squeeze_dim::<1>(1); // [K]
    let row_norms = (memory.clone() * memory.clone())
        .sum_dim(1)
        .squeeze_dim::<1>(1)
        .sqrt();
    let a_norm = (a.clone() * a).sum().sqrt();
    let cos = dots / (row_norms * a_norm + EPS);
    let alpha = softmax(cos, 0); // [K]
    let alpha_col = alpha.clone().unsqueeze_dim::<2>(1); // [K, 1]
    let erase_row = erase.unsqueeze_dim::<2>(0); // [1, W]
    let add_row = add.unsqueeze_dim::<2>(0);
    let kept = memory * (alpha_col.clone().matmul(erase_row).neg() + 1.0);
    let new_memory = kept + alpha_col.clone().matmul(add_row);
    let read = alpha_col
        .transpose()
        .matmul(new_memory.clone())
        .reshape([w]);
    debug_assert_eq!(new_memory.dims(), [k, w]);
    (alpha, new_memory, read)
}

#[cfg(test)]
mod tests {
    use super::*;
    use moc_api::backend::{device, tensor1, tensor2, to_vec};

    fn close(a: &[f32], b: &[f32]) {
        assert_eq!(a.len(), b.len());
        for (x, y) in a.iter().zip(b) {
            assert!((x - y).abs() < 1e-6, "{a:?} vs {b:?}");
        }
    }

    /// A 3 x 2 example computed by hand (see the numbers in the comments).
    #[test]
    fn memory_follows_the_equations_on_a_hand_computed_example() {
        let dev = device();
        // M rows: (1, 0), (0, 1), (1, 1); a_prev = (1, 0).
        let m = tensor2(vec![1.0, 0.0, 0.0, 1.0, 1.0, 1.0], 3, 2, &dev);
        let a_prev = tensor1(vec![1.0, 0.0], &dev);
        let e = tensor1(vec![0.5, 0.0], &dev);
        let a = tensor1(vec![0.0, 1.0], &dev);
        let (alpha, new_m, read) = write_and_read(m, a_prev, e, a);
        // cos = (1, 0, 1/sqrt 2); alpha = softmax(cos).
        let c = [1.0f32, 0.0, 1.0 / 2f32.sqrt()];
        let z: f32 = c.iter().map(|x| x.exp()).sum();
        let al: Vec<f32> = c.iter().map(|x| x.exp() / z).collect();
        close(&to_vec(alpha), &al);
        // M_k <- M_k * (1 - alpha_k e) + alpha_k a.
        let old = [[1.0f32, 0.0], [0.0, 1.0], [1.0, 1.0]];
        let (ev, av) = ([0.5f32, 0.0], [0.0f32, 1.0]);
        let mut want = vec![];
        for k in 0..3 {
            for j in 0..2 {
                want.push(old[k][j] * (1.0 - al[k] * ev[j]) + al[k] * av[j]);
            }
        }
        close(&to_vec(new_m), &want);
        // c_abs = alpha^T M_new.
        let r: Vec<f32> = (0..2)
            .map(|j| (0..3).map(|k| al[k] * want[k * 2 + j]).sum())
            .collect();
        close(&to_vec(read), &r);
    }

    #[test]
    fn gradients_reach_erase_and_add() {
        let dev = device();
        let m = tensor2(vec![0.3, -0.2, 0.1, 0.4, -0.5, 0.2], 3, 2, &dev);
        let a_prev = tensor1(vec![0.2, 0.1], &dev);
        let e = tensor1(vec![0.5, 0.5], &dev).require_grad();
        let a = tensor1(vec![0.1, -0.3], &dev).require_grad();
        let (_, _, read) = write_and_read(m, a_prev, e.clone(), a.clone());
        let grads = read.sum().backward();
        assert!(
            to_vec(e.grad(&grads).unwrap())
                .iter()
                .any(|g| g.abs() > 0.0)
        );
        assert!(
            to_vec(a.grad(&grads).unwrap())
                .iter()
                .any(|g| g.abs() > 0.0)
        );
    }
}
