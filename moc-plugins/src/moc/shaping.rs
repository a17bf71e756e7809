//! The reward curriculum's shaping term `F(s, s')`, from a module's potential `phi(s)`.
//!
//! ```text
//! form = "potential" (default):  Phi(s) = w tanh(phi(s)),  Phi(terminal) = 0,
//!                                F(s, s') = gamma Phi(s') - Phi(s)          (gamma: the agent's)
//! form = "paper":                F(s, s') = w sigmoid(mu phi(s') - phi(s))   in [0, w]
//! ```
//! The potential-based form is Ng et al.'s (1999): over an episode the discounted sum of `F`
//! telescopes to `gamma^T Phi(s_T) - Phi(s_0)`, so the optimal policy is unchanged. The paper
//! writes `F = mu Phi(s') - Phi(s)` "normalised into [0, 1]": that `F` is positive at every
//! step, a per-step bonus (the literal form stays as an option so both can be measured).
//!
//! `F` is computed twice, with the same maths: with plain floats once per env step in the
//! rollout (the trainer stores it in `Rollout::shaping`), and with tensors in the outer step
//! (differentiable in the generated potential). A test keeps the two equal.

use moc_api::backend::Tensor;
use moc_api::burn::tensor::activation::sigmoid;
use moc_api::{MocError, Result};
use serde::{Deserialize, Serialize};

/// Which shaping term a potential gives.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "kebab-case")]
pub enum ShapingForm {
    /// Potential-based: `F = gamma Phi(s') - Phi(s)`, `Phi = w tanh(phi)`, `Phi(terminal) = 0`.
    #[default]
    Potential,
    /// The paper's text: `F = w sigmoid(mu phi(s') - phi(s))`, in `[0, w]`.
    Paper,
}

/// `shaping = { form = "...", weight = ... }` of the `moc` config.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct ShapingConfig {
    /// The form (default `potential`).
    pub form: ShapingForm,
    /// `w`: the bound of `|Phi|` (potential form) or of `F` (paper form). Default 1: `Phi` in
    /// `(-1, 1)`, the size of a sparse success reward; the paper's `F` in `[0, 1]`.
    pub weight: f32,
}

impl Default for ShapingConfig {
    fn default() -> Self {
        Self {
            form: ShapingForm::Potential,
            weight: 1.0,
        }
    }
}

impl ShapingConfig {
    /// `weight` is finite and non-negative.
    pub fn check(&self) -> Result<()> {
        if !(self.weight.is_finite() && self.weight >= 0.0) {
            return Err(MocError::invalid(format!(
                "moc.shaping.weight: must be >= 0, got {}",
                self.weight
            )));
        }
        Ok(())
    }
}

/// The element-wise map a potential module applies to its Base-RNN output `y` to give `phi`
/// (found by probing the module's effect at build time, so the rollout can evaluate `phi`
/// with plain floats).
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize)]
pub enum PhiMap {
    /// `phi = y`.
    Identity,
    /// `phi = tanh(y)`.
    Tanh,
    /// `phi = sigmoid(y)`.
    Sigmoid,
}

impl PhiMap {
    /// `phi(y)`.
    pub fn apply(self, y: f32) -> f32 {
        match self {
            PhiMap::Identity => y,
            PhiMap::Tanh => y.tanh(),
            PhiMap::Sigmoid => 1.0 / (1.0 + (-y).exp()),
        }
    }

    /// `dphi/dy` at `y`.
    pub fn derivative(self, y: f32) -> f32 {
        match self {
            PhiMap::Identity => 1.0,
            PhiMap::Tanh => 1.0 - y.tanh().powi(2),
            PhiMap::Sigmoid => {
                let s = self.apply(y);
                s * (1.0 - s)
            }
        }
    }

    /// Which map gives `phi` from `y` on probe values (within 1e-5), if any.
    pub fn identify(y: &[f32], phi: &[f32]) -> Option<PhiMap> {
        [PhiMap::Identity, PhiMap::Tanh, PhiMap::Sigmoid]
            .into_iter()
            .find(|m| {
                y.len() == phi.len()
                    && y.iter()
                        .zip(phi)
                        .all(|(y, p)| (m.apply(*y) - p).abs() <= 1e-5)
            })
    }
}

/// The shaping term of a run: form, weight, the agent's `gamma`, the module's `mu` and map.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Shaping {
    /// Form.
    pub form: ShapingForm,
    /// `w`.
    pub weight: f32,
    /// The agent's discount (potential form).
    pub gamma: f32,
    /// The module's `mu` (paper form).
    pub mu: f32,
    /// How the module's `phi` follows from its Base-RNN output.
    pub map: PhiMap,
}

impl Shaping {
    /// `Phi(s)` as `F` uses it, from the module's `phi(s)` (potential form: `w tanh(phi)`;
    /// paper form: `phi` itself).
    pub fn potential(&self, phi: f32) -> f32 {
        match self.form {
            ShapingForm::Potential => self.weight * phi.tanh(),
            ShapingForm::Paper => phi,
        }
    }

    /// `F(s, s')` from the module's `phi(s)`, `phi(s')` (plain floats, the rollout's path).
    pub fn term(&self, phi_s: f32, phi_next: f32, terminated: bool) -> f32 {
        match self.form {
            ShapingForm::Potential => {
                let next = if terminated {
                    0.0
                } else {
                    self.potential(phi_next)
                };
                self.gamma * next - self.potential(phi_s)
            }
            ShapingForm::Paper => self.weight / (1.0 + (-(self.mu * phi_next - phi_s)).exp()),
        }
    }

    /// `(dF/dphi(s), dF/dphi(s'))` of [`Shaping::term`] (the outer step's float gradient):
    /// potential form `(-w (1 - tanh^2 phi), gamma (1 - d) w (1 - tanh^2 phi'))`, paper form
    /// `w sigma' (-1, mu)` with `sigma' = sigma (1 - sigma)` at `mu phi' - phi`.
    pub fn term_partials(&self, phi_s: f32, phi_next: f32, terminated: bool) -> (f32, f32) {
        let w = self.weight;
        match self.form {
            ShapingForm::Potential => {
                let d_next = if terminated {
                    0.0
                } else {
                    self.gamma * w * (1.0 - phi_next.tanh().powi(2))
                };
                (-w * (1.0 - phi_s.tanh().powi(2)), d_next)
            }
            ShapingForm::Paper => {
                let sig = 1.0 / (1.0 + (-(self.mu * phi_next - phi_s)).exp());
                let d = w * sig * (1.0 - sig);
                (-d, self.mu * d)
            }
        }
    }

    /// `F` for a batch (tensors, the outer step's differentiable path): `phi_s`, `phi_next`,
    /// `not_done = 1 - terminated`, all `[B]`.
    pub fn term_tensor(
        &self,
        phi_s: Tensor<1>,
        phi_next: Tensor<1>,
        not_done: Tensor<1>,
    ) -> Tensor<1> {
        match self.form {
            ShapingForm::Potential => {
                let w = self.weight;
                phi_next.tanh() * not_done * (w * self.gamma) - phi_s.tanh() * w
            }
            ShapingForm::Paper => sigmoid(phi_next * self.mu - phi_s) * self.weight,
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use moc_api::backend::{device, tensor1, to_vec};

    fn shaping(form: ShapingForm) -> Shaping {
        Shaping {
            form,
            weight: 0.7,
            gamma: 0.9,
            mu: 0.95,
            map: PhiMap::Identity,
        }
    }

    #[test]
    fn float_and_tensor_forms_agree_and_terminal_potential_is_zero() {
        let dev = device();
        let (s, n, d) = (
            [0.3f32, -1.2, 2.0],
            [0.5f32, 0.1, -0.4],
            [false, true, false],
        );
        for form in [ShapingForm::Potential, ShapingForm::Paper] {
            let sh = shaping(form);
            let t = to_vec(sh.term_tensor(
                tensor1(s.to_vec(), &dev),
                tensor1(n.to_vec(), &dev),
                tensor1(d.iter().map(|t| if *t { 0.0 } else { 1.0 }).collect(), &dev),
            ));
            for i in 0..3 {
                assert!(
                    (t[i] - sh.term(s[i], n[i], d[i])).abs() < 1e-6,
                    "{form:?} row {i}"
                );
            }
        }
        let sh = shaping(ShapingForm::Potential);
        assert_eq!(
            sh.term(0.3, 5.0, true),
            -0.7 * 0.3f32.tanh(),
            "Phi(terminal) = 0"
        );
        assert!((0.0..=0.7).contains(&shaping(ShapingForm::Paper).term(-3.0, 3.0, false)));
    }

    /// Catches a wrong partial of `F` (a sign, `1 - d` dropped, `mu` on the wrong side) or of
    /// a map: central differences of the float term and map.
    #[test]
    fn term_partials_and_map_derivatives_match_central_differences() {
        let h = 1e-3f32;
        for form in [ShapingForm::Potential, ShapingForm::Paper] {
            let sh = shaping(form);
            for (s, n, d) in [
                (0.3f32, -0.8f32, false),
                (-1.1, 0.6, true),
                (0.9, 1.7, false),
            ] {
                let (ds, dn) = sh.term_partials(s, n, d);
                let fd_s = (sh.term(s + h, n, d) - sh.term(s - h, n, d)) / (2.0 * h);
                let fd_n = (sh.term(s, n + h, d) - sh.term(s, n - h, d)) / (2.0 * h);
                assert!(
                    (ds - fd_s).abs() < 1e-3,
                    "{form:?} dF/dphi(s): {ds} vs {fd_s}"
                );
                assert!(
                    (dn - fd_n).abs() < 1e-3,
                    "{form:?} dF/dphi(s'): {dn} vs {fd_n}"
                );
            }
        }
        for m in [PhiMap::Identity, PhiMap::Tanh, PhiMap::Sigmoid] {
            for y in [-1.5f32, 0.2, 2.0] {
                let fd = (m.apply(y + h) - m.apply(y - h)) / (2.0 * h);
                assert!((m.derivative(y) - fd).abs() < 1e-3, "{m:?} at {y}");
            }
        }
    }

    #[test]
    fn phi_maps_are_identified_from_probes() {
        let y = [-2.0f32, -0.5, 0.0, 0.7, 2.0];
        for m in [PhiMap::Identity, PhiMap::Tanh, PhiMap::Sigmoid] {
            let phi: Vec<f32> = y.iter().map(|v| m.apply(*v)).collect();
            assert_eq!(PhiMap::identify(&y, &phi), Some(m));
        }
        let squared: Vec<f32> = y.iter().map(|v| v * v).collect();
        assert_eq!(PhiMap::identify(&y, &squared), None);
    }
}
