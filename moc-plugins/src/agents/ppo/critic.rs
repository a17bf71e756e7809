//! The critic MOC's outer objective differentiates through: the tensor form (burn, on the
//! autodiff device) and the float form ([`CriticValues`]: the hand-written nets with
//! vector-Jacobian products), the same functions over the same parameters.

use moc_api::agent::{Critic, CriticValues, QValueVjp};
use moc_api::backend::{self, Tensor};
use moc_api::error::{MocError, Result};
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;
use rand_distr::StandardNormal;

use super::loss::{gaussian_log_prob, log_prob_t};
use super::nets::{Layout, Nets, cat_cols, mlp_t, rows};
use crate::numeric::dense::{Activation, MlpCache};

/// The critic MOC differentiates through: constant (non-trainable) copies of the current
/// parameters on the autodiff device, so gradients reach only the caller's inputs (`context`).
pub struct PpoCritic {
    layout: Layout,
    act: Activation,
    p: Vec<Tensor<2>>,
    /// The same parameters as values, and the nets over them (the float form).
    values: Vec<Vec<f32>>,
    nets: Nets,
}

impl PpoCritic {
    pub(super) fn new(layout: &Layout, act: Activation, params: &[Vec<f32>]) -> Self {
        let dev = backend::device();
        let p = params
            .iter()
            .zip(&layout.shapes)
            .map(|(v, [r, c])| backend::tensor2(v.clone(), *r, *c, &dev))
            .collect();
        Self {
            layout: layout.clone(),
            act,
            p,
            values: params.to_vec(),
            nets: layout.nets(act),
        }
    }

    /// The critic over `params` as autodiff leaves (for a loss's gradient in the parameters:
    /// `Agent::objective_parameter_gradient`).
    pub(super) fn tracked(layout: &Layout, act: Activation, params: &[Vec<f32>]) -> Self {
        let mut critic = Self::new(layout, act, params);
        critic.p = critic.p.into_iter().map(|t| t.require_grad()).collect();
        critic
    }

    /// The parameter tensors, in the agent's buffer order.
    pub(super) fn parameter_tensors(&self) -> &[Tensor<2>] {
        &self.p
    }

    /// Rows of `obs` (checked against `context`, `[n * context_dim]`).
    fn batch_of(&self, obs: &[f32], context: &[f32]) -> Result<usize> {
        let (od, cd) = (self.layout.obs_dim, self.layout.context_dim);
        let n = obs.len() / od;
        if obs.len() != n * od || context.len() != n * cd {
            return Err(MocError::invalid(format!(
                "ppo critic: {} observation and {} context values for observations of {od} \
                 and contexts of {cd}",
                obs.len(),
                context.len()
            )));
        }
        Ok(n)
    }

    /// Columns `from..from + w` of `n` rows of width `width`.
    fn columns(x: &[f32], n: usize, width: usize, from: usize, w: usize) -> Vec<f32> {
        (0..n)
            .flat_map(|r| x[r * width + from..r * width + from + w].iter().copied())
            .collect()
    }

    fn mean(&self, obs: Tensor<2>, context: Tensor<2>) -> Tensor<2> {
        mlp_t(
            &self.p,
            self.layout.pi,
            cat_cols(vec![obs, context]),
            self.act,
        )
    }
}

impl Critic for PpoCritic {
    fn q_value(&self, obs: Tensor<2>, action: Tensor<2>, context: Tensor<2>) -> Tensor<1> {
        let x = cat_cols(vec![obs, context, action]);
        mlp_t(&self.p, self.layout.q, x, self.act).squeeze_dim::<1>(1)
    }

    fn sample_action(
        &self,
        obs: Tensor<2>,
        context: Tensor<2>,
        seed: u64,
    ) -> (Tensor<2>, Tensor<1>) {
        // Reparameterisation: a' = mu(s, c) + sigma * eps, eps ~ N(0, I) from `seed`.
        let mean = self.mean(obs, context);
        let [b, a] = mean.dims();
        let mut rng = ChaCha8Rng::seed_from_u64(seed);
        let eps: Vec<f32> = (0..b * a).map(|_| rng.sample(StandardNormal)).collect();
        let eps = backend::tensor2(eps, b, a, &mean.device());
        let log_std = self.p[self.layout.log_std].clone();
        let action = mean.clone() + log_std.clone().exp() * eps;
        let lp = log_prob_t(mean, log_std, action.clone());
        (action, lp)
    }

    fn value(&self, obs: Tensor<2>, context: Tensor<2>) -> Tensor<1> {
        let x = cat_cols(vec![obs, context]);
        mlp_t(&self.p, self.layout.vf, x, self.act).squeeze_dim::<1>(1)
    }

    fn log_prob(&self, obs: Tensor<2>, context: Tensor<2>, action: Tensor<2>) -> Tensor<1> {
        let mean = self.mean(obs, context);
        log_prob_t(mean, self.p[self.layout.log_std].clone(), action)
    }

    fn values(&self) -> Option<&dyn CriticValues> {
        Some(self)
    }
}

/// The float form: the hand-written nets ([`Mlp::forward`], [`Mlp::input_gradient`]) over the
/// same parameters, the tensor form's functions exactly (the tests compare them with burn).
impl CriticValues for PpoCritic {
    fn q_value_vjp(
        &self,
        obs: &[f32],
        action: &[f32],
        context: &[f32],
        upstream: &mut dyn FnMut(&[f32]) -> Vec<f32>,
    ) -> Result<QValueVjp> {
        let l = &self.layout;
        let (od, cd, ad) = (l.obs_dim, l.context_dim, l.act_dim);
        let n = self.batch_of(obs, context)?;
        if action.len() != n * ad {
            return Err(MocError::invalid(format!(
                "ppo critic: {} action values for {n} rows of {ad}",
                action.len()
            )));
        }
        // Q's input is [s, c, a] (as `Critic::q_value`).
        let x = rows(&[(obs, od), (context, cd), (action, ad)], n);
        let mut cache = MlpCache::default();
        self.nets.q.forward(&self.values, &x, n, &mut cache);
        let q = cache.output().to_vec();
        let d_q = upstream(&q);
        if d_q.len() != n {
            return Err(MocError::invalid(format!(
                "ppo critic: {} gradient values for {n} Q values",
                d_q.len()
            )));
        }
        let mut d_x = Vec::new();
        self.nets
            .q
            .input_gradient(&self.values, &d_q, &mut cache, &mut d_x);
        let width = od + cd + ad;
        Ok(QValueVjp {
            q,
            d_action: Self::columns(&d_x, n, width, od + cd, ad),
            d_context: Self::columns(&d_x, n, width, od, cd),
        })
    }

    fn sample_action(
        &self,
        obs: &[f32],
        context: &[f32],
        seed: u64,
    ) -> Result<(Vec<f32>, Vec<f32>)> {
        let l = &self.layout;
        let (od, cd, ad) = (l.obs_dim, l.context_dim, l.act_dim);
        let n = self.batch_of(obs, context)?;
        let x = rows(&[(obs, od), (context, cd)], n);
        let mut cache = MlpCache::default();
        self.nets.pi.forward(&self.values, &x, n, &mut cache);
        let mean = cache.output();
        let log_std = &self.values[l.log_std];
        // The tensor form's draw: eps row-major from ChaCha8(seed).
        let mut rng = ChaCha8Rng::seed_from_u64(seed);
        let action: Vec<f32> = (0..n * ad)
            .map(|i| {
                let eps: f32 = rng.sample(StandardNormal);
                mean[i] + log_std[i % ad].exp() * eps
            })
            .collect();
        let log_probs = (0..n)
            .map(|r| {
                gaussian_log_prob(
                    &action[r * ad..(r + 1) * ad],
                    &mean[r * ad..(r + 1) * ad],
                    log_std,
                )
            })
            .collect();
        Ok((action, log_probs))
    }

    fn sample_action_vjp(
        &self,
        obs: &[f32],
        context: &[f32],
        _seed: u64,
        d_action: &[f32],
        d_log_prob: &[f32],
    ) -> Result<Vec<f32>> {
        let l = &self.layout;
        let (od, cd, ad) = (l.obs_dim, l.context_dim, l.act_dim);
        let n = self.batch_of(obs, context)?;
        if d_action.len() != n * ad || d_log_prob.len() != n {
            return Err(MocError::invalid(format!(
                "ppo critic: {} action and {} log-prob gradient values for {n} rows",
                d_action.len(),
                d_log_prob.len()
            )));
        }
        // a' = mu(s, c) + sigma eps: da'/dmu = I. log pi(a') = sum -eps^2/2 - log sigma - ..
        // with eps fixed by the seed does not depend on mu (sigma is state-independent), so
        // d_log_prob adds nothing to dL/dc.
        let x = rows(&[(obs, od), (context, cd)], n);
        let mut cache = MlpCache::default();
        self.nets.pi.forward(&self.values, &x, n, &mut cache);
        let mut d_x = Vec::new();
        self.nets
            .pi
            .input_gradient(&self.values, d_action, &mut cache, &mut d_x);
        Ok(Self::columns(&d_x, n, od + cd, od, cd))
    }
}

/// A critic with every parameter drawn in `+-0.5` (no zero biases, no 0.01 policy head), so
/// that its input gradients are not near zero: for tests of the float form.
#[cfg(test)]
pub(crate) fn random_critic(
    obs_dim: usize,
    context_dim: usize,
    act_dim: usize,
    act: Activation,
    seed: u64,
) -> PpoCritic {
    let layout = Layout::new(obs_dim, context_dim, act_dim, &[16, 16]);
    let mut rng = ChaCha8Rng::seed_from_u64(seed);
    let params: Vec<Vec<f32>> = layout
        .sizes()
        .iter()
        .map(|&n| (0..n).map(|_| rng.random_range(-0.5..0.5)).collect())
        .collect();
    PpoCritic::new(&layout, act, &params)
}
