//! What MOC's unrolled outer step asks of PPO (the `Agent` methods `parameters`,
//! `inner_gradient`, `critic_at`, `objective_parameter_gradient`, `preconditioner`), on the
//! hand-written nets:
//!
//! ```text
//! J_inner(phi)  = L of loss.rs on the whole rollout as one minibatch (no norm clip)
//! dJ/dphi       = ppo_loss_and_gradient's parameter gradient
//! dJ/dc_i       = pi's, V's and Q's input gradients at row i, context columns
//! dJ/dA^_i      = -ratio_i / B where the unclipped term is the minimum, else -clip(ratio_i) / B
//! dJ/dA_i       = normalisation backward of dJ/dA^ (when advantages are normalised)
//!                 + dJ/dR_i = -(dJ/dv_i + dJ/dq_i)          (R = A + V_old, V_old constant)
//! dJ/dr         = gae_adjoint(dJ/dA)                         (GAE is linear in r)
//! l_i           = (-min(rho_i A^_i, clip(rho_i) A^_i) + c_vf (v_i - R_i)^2 + c_q (q_i - R_i)^2) / B
//!                 the row terms: J_inner = sum_i l_i - c_ent H; with row weights w_i every
//!                 per-row gradient above is scaled by w_i (A^'s mean and std stay constants)
//! P             = 1 / (sqrt(v / (1 - beta_2^t)) + eps)       Adam's frozen second moments
//! step size     = learning_rate * n_epochs * ceil(n / batch_size)
//! ```
//! burn's autodiff of the same loss is the reference (tests.rs).

use moc_api::agent::{Critic, InnerGradient, InnerParts, Preconditioner, Rollout, gae_adjoint};
use moc_api::backend::{Tensor, to_vec};
use moc_api::error::{MocError, Result};

use super::agent::PpoAgent;
use super::critic::PpoCritic;
use super::loss::{Minibatch, Workspace, log_density, normalize_advantages, ppo_loss_outputs};
use super::nets::push_rows;

/// The backward of [`normalize_advantages`]: `dL/dA` from `dL/dA^` for
/// `A^_i = (A_i - m) / (s + 1e-8)`, `s` the `n - 1` standard deviation:
/// `dL/dA_i = (g_i - mean g) / (s + d) - u_i sum_j g_j u_j / ((n - 1) s (s + d)^2)`, `u = A - m`.
pub fn normalize_advantages_backward(adv: &[f32], d_normalized: &[f32]) -> Vec<f32> {
    let n = adv.len();
    if n < 2 {
        return d_normalized.to_vec();
    }
    let nf = n as f64;
    let mean = adv.iter().map(|&a| a as f64).sum::<f64>() / nf;
    let u: Vec<f64> = adv.iter().map(|&a| a as f64 - mean).collect();
    let std = (u.iter().map(|x| x * x).sum::<f64>() / (nf - 1.0)).sqrt();
    let denom = std + 1e-8;
    let g_mean = d_normalized.iter().map(|&g| g as f64).sum::<f64>() / nf;
    let g_u: f64 = d_normalized
        .iter()
        .zip(&u)
        .map(|(&g, x)| g as f64 * x)
        .sum();
    let second = if std > 0.0 {
        g_u / ((nf - 1.0) * std * denom * denom)
    } else {
        0.0
    };
    d_normalized
        .iter()
        .zip(&u)
        .map(|(&g, x)| ((g as f64 - g_mean) / denom - x * second) as f32)
        .collect()
}

/// Buffers of [`PpoAgent::inner_gradient_at`], kept between calls (the rollout-sized
/// caches would otherwise be fresh pages at every call).
#[derive(Default)]
pub(super) struct Scratch {
    x: Vec<f32>,
    xa: Vec<f32>,
    ws: Workspace,
    grads: Vec<Vec<f32>>,
}

/// `rho_i = pi(a_i | s_i, c_i) / pi_old(a_i | s_i, c_i)` of every row at the policy means `mu`
/// (`n x act_dim`) and `log_std`.
fn ratios(mu: &[f32], log_std: &[f32], ro: &Rollout) -> Vec<f32> {
    let ad = log_std.len();
    (0..ro.len())
        .map(|i| {
            let log_pi: f32 = (0..ad)
                .map(|j| {
                    let z = (ro.actions[i * ad + j] - mu[i * ad + j]) / log_std[j].exp();
                    log_density(z, log_std[j])
                })
                .sum();
            (log_pi - ro.log_probs[i]).exp()
        })
        .collect()
}

/// `dJ/dA^_i` of PPO's clipped surrogate `-1/n sum_i w_i min(rho_i A^_i, clip(rho_i) A^_i)`:
/// `-w_i rho_i / n` where the unclipped term is the minimum, else `-w_i clip(rho_i) / n`.
fn surrogate_advantage_gradient(
    ratios: &[f32],
    normalized: &[f32],
    eps: f32,
    weights: Option<&[f32]>,
) -> Vec<f32> {
    let n = ratios.len();
    (0..n)
        .map(|i| {
            let (ratio, adv) = (ratios[i], normalized[i]);
            let clipped = ratio.clamp(1.0 - eps, 1.0 + eps);
            let chosen = if ratio * adv <= clipped * adv {
                ratio
            } else {
                clipped
            };
            -chosen * weights.map_or(1.0, |w| w[i]) / n as f32
        })
        .collect()
}

/// The row terms `l_i` of `J_inner` (module docs) after [`ppo_loss_outputs`] left the nets'
/// outputs in `ws`.
fn row_terms(
    ratios: &[f32],
    normalized: &[f32],
    returns: &[f32],
    ws: &Workspace,
    c: &super::loss::LossCoefficients,
) -> Vec<f32> {
    let n = ratios.len();
    let (v, q) = (ws.vf.output(), (!ws.d_q.is_empty()).then(|| ws.q.output()));
    (0..n)
        .map(|i| {
            let (ratio, adv) = (ratios[i] as f64, normalized[i] as f64);
            let clipped = ratio.clamp(1.0 - c.clip_range as f64, 1.0 + c.clip_range as f64);
            let surrogate = (ratio * adv).min(clipped * adv);
            let value = c.vf_coef as f64 * ((v[i] - returns[i]) as f64).powi(2);
            let q = q.map_or(0.0, |q| {
                c.q_coef as f64 * ((q[i] - returns[i]) as f64).powi(2)
            });
            ((-surrogate + value + q) / n as f64) as f32
        })
        .collect()
}

impl PpoAgent {
    /// `phi` as the agent's parameter buffers (checked length).
    fn buffers_of(&self, phi: &[f32]) -> Result<Vec<Vec<f32>>> {
        let sizes = self.layout.sizes();
        let total: usize = sizes.iter().sum();
        if phi.len() != total {
            return Err(MocError::invalid(format!(
                "ppo: {} parameter values, this agent has {total}",
                phi.len()
            )));
        }
        let mut out = Vec::with_capacity(sizes.len());
        let mut at = 0;
        for n in sizes {
            out.push(phi[at..at + n].to_vec());
            at += n;
        }
        Ok(out)
    }

    pub(super) fn flat_parameters(&self) -> Vec<f32> {
        self.params.concat()
    }

    pub(super) fn replace_parameters(&mut self, phi: &[f32]) -> Result<()> {
        self.params = self.buffers_of(phi)?;
        self.refresh_critic();
        Ok(())
    }

    pub(super) fn critic_with(&self, phi: &[f32]) -> Result<Box<dyn Critic>> {
        let params = self.buffers_of(phi)?;
        Ok(Box::new(PpoCritic::new(
            &self.layout,
            self.config.activation,
            &params,
        )))
    }

    pub(super) fn objective_gradient_at(
        &self,
        phi: &[f32],
        objective: &mut dyn FnMut(&dyn Critic) -> Result<Tensor<1>>,
    ) -> Result<Vec<f32>> {
        let params = self.buffers_of(phi)?;
        let critic = PpoCritic::tracked(&self.layout, self.config.activation, &params);
        let loss = objective(&critic)?;
        let grads = loss.backward();
        Ok(critic
            .parameter_tensors()
            .iter()
            .flat_map(|p| match p.grad(&grads) {
                Some(d) => to_vec(d),
                None => vec![0.0; p.dims().iter().product()],
            })
            .collect())
    }

    pub(super) fn adam_preconditioner(&self, rollout_len: usize) -> Result<Preconditioner> {
        let adam = &self.adam;
        if adam.t == 0 {
            return Err(MocError::invalid(
                "ppo: the preconditioner needs one update first (Adam has no second moments yet)",
            ));
        }
        let bc2 = 1.0 - (adam.beta2 as f64).powi(adam.t as i32);
        let diagonal = adam
            .v
            .iter()
            .flatten()
            .map(|&v| (1.0 / ((v as f64 / bc2).sqrt() + adam.eps as f64)) as f32)
            .collect();
        let minibatches = rollout_len.div_ceil(self.config.batch_size);
        Ok(Preconditioner {
            diagonal,
            step_size: self.config.learning_rate * (self.config.n_epochs * minibatches) as f32,
        })
    }

    /// `J_inner` at `phi` on the whole rollout (its rows weighted by `weights`, default 1)
    /// and its gradients `parts` (module docs): one forward pass, then one backward pass per
    /// net for the parameters and the inputs together, or for what is asked.
    pub(super) fn inner_gradient_at(
        &self,
        phi: &[f32],
        ro: &Rollout,
        parts: InnerParts,
        weights: Option<&[f32]>,
    ) -> Result<InnerGradient> {
        let params = self.buffers_of(phi)?;
        let l = &self.layout;
        let (od, cd, ad) = (l.obs_dim, l.context_dim, l.act_dim);
        let n = ro.len();
        if n == 0 || ro.obs.len() != n * od || ro.contexts.len() != n * cd {
            return Err(MocError::invalid(format!(
                "ppo: inner gradient of a rollout of {n} rows that does not fit the agent \
                 (obs {od}, context {cd}, action {ad})"
            )));
        }
        if let Some(w) = weights
            && w.len() != n
        {
            return Err(MocError::invalid(format!(
                "ppo: {} row weights for a rollout of {n} rows",
                w.len()
            )));
        }
        let (advantages, returns) = ro.gae(self.config.gamma, self.config.gae_lambda);
        let mut normalized = advantages.clone();
        if self.config.normalize_advantage {
            normalize_advantages(&mut normalized);
        }
        let (s, c, a) = (
            (&ro.obs[..], od),
            (&ro.contexts[..], cd),
            (&ro.actions[..], ad),
        );
        let mut scratch = self
            .unrolled_scratch
            .lock()
            .unwrap_or_else(|poisoned| poisoned.into_inner());
        let Scratch { x, xa, ws, grads } = &mut *scratch;
        x.clear();
        push_rows(x, &[s, c], 0..n);
        xa.clear();
        push_rows(xa, &[s, c, a], 0..n);
        grads.resize_with(l.sizes().len(), Vec::new);
        for (g, k) in grads.iter_mut().zip(l.sizes()) {
            g.resize(k, 0.0);
        }
        let mb = Minibatch {
            x,
            xa,
            actions: &ro.actions,
            old_log_probs: &ro.log_probs,
            advantages: &normalized,
            returns: &returns,
            weights,
        };
        let coefficients = self.coefficients();
        let losses = ppo_loss_outputs(
            &self.nets,
            &params,
            &mb,
            &coefficients,
            ws,
            &mut grads[l.log_std],
        );
        let rho = ratios(ws.pi.output(), &params[l.log_std], ro);
        let row_terms = row_terms(&rho, &normalized, &returns, ws, &coefficients);
        let loss = match weights {
            None => losses.loss as f32,
            Some(w) => {
                let weighted: f64 = row_terms.iter().zip(w).map(|(l, w)| (l * w) as f64).sum();
                (weighted - (coefficients.ent_coef as f64) * losses.entropy) as f32
            }
        };
        let contexts = self.backward_parts(&params, ws, grads, n, parts);
        let parameters = if parts.parameters {
            grads.concat()
        } else {
            vec![]
        };
        let rewards = if parts.curriculum {
            let clip = coefficients.clip_range;
            let d_normalized = surrogate_advantage_gradient(&rho, &normalized, clip, weights);
            self.reward_gradient(ws, ro, &advantages, d_normalized)
        } else {
            vec![]
        };
        Ok(InnerGradient {
            loss,
            parameters,
            rewards,
            contexts,
            row_terms,
        })
    }

    /// `dJ_inner/dr` per row after [`ppo_loss_outputs`] left `dJ/dmu, dJ/dv, dJ/dq` in `ws`,
    /// from the surrogate's `dJ/dA^` (`d_normalized`): the normalisation's backward, the value and Q targets' share
    /// (`R = A + V_old`), then GAE's adjoint.
    fn reward_gradient(
        &self,
        ws: &Workspace,
        ro: &Rollout,
        advantages: &[f32],
        d_normalized: Vec<f32>,
    ) -> Vec<f32> {
        let mut d_adv = if self.config.normalize_advantage {
            normalize_advantages_backward(advantages, &d_normalized)
        } else {
            d_normalized
        };
        for (i, d) in d_adv.iter_mut().enumerate() {
            *d -= ws.d_v[i] + ws.d_q.get(i).copied().unwrap_or(0.0);
        }
        let (gamma, lambda) = (self.config.gamma, self.config.gae_lambda);
        gae_adjoint(
            &d_adv,
            &ro.terminated,
            &ro.truncated,
            ro.n_envs,
            gamma,
            lambda,
        )
    }

    /// The backward pass of [`ppo_loss_outputs`] (which left the nets' caches and `dJ/dmu,
    /// dJ/dv, dJ/dq` in `ws`) for `parts`: each net's parameter gradients into `grads` and
    /// its input gradient in the same pass; returns `dJ/dc` per row, the context columns of
    /// the three nets' input gradients (empty unless `parts.curriculum`).
    fn backward_parts(
        &self,
        params: &[Vec<f32>],
        ws: &mut Workspace,
        grads: &mut [Vec<f32>],
        n: usize,
        parts: InnerParts,
    ) -> Vec<f32> {
        if parts == InnerParts::ROW_TERMS {
            return vec![]; // the forward pass alone
        }
        let l = &self.layout;
        let (od, cd, ad) = (l.obs_dim, l.context_dim, l.act_dim);
        let mut d_c = vec![0.0f32; if parts.curriculum { n * cd } else { 0 }];
        let mut d_x = Vec::new();
        let mut add = |d_x: &[f32], width: usize| {
            for i in 0..n {
                for k in 0..cd {
                    d_c[i * cd + k] += d_x[i * width + od + k];
                }
            }
        };
        let nets = &self.nets;
        let want_x = parts.curriculum;
        let backprop = |net: &crate::numeric::dense::Mlp,
                        d_out: &[f32],
                        cache: &mut crate::numeric::dense::MlpCache,
                        grads: &mut [Vec<f32>],
                        d_x: &mut Vec<f32>| {
            let g = parts.parameters.then_some(grads);
            net.backprop(params, d_out, cache, g, want_x.then_some(d_x));
        };
        backprop(&nets.pi, &ws.d_mu, &mut ws.pi, grads, &mut d_x);
        if want_x {
            add(&d_x, od + cd);
        }
        backprop(&nets.vf, &ws.d_v, &mut ws.vf, grads, &mut d_x);
        if want_x {
            add(&d_x, od + cd);
        }
        if !ws.d_q.is_empty() {
            backprop(&nets.q, &ws.d_q, &mut ws.q, grads, &mut d_x);
            if want_x {
                add(&d_x, od + cd + ad);
            }
        } else if parts.parameters {
            let q_buffers = nets.q.first..nets.q.first + 2 * nets.q.layers();
            grads[q_buffers].iter_mut().for_each(|g| g.fill(0.0));
        }
        d_c
    }
}

#[cfg(test)]
mod tests {
    use super::super::loss::gaussian_entropy;
    use super::super::loss::{HALF_LN_2PI, log_prob_t};
    use super::super::nets::{cat_cols, mlp_t};
    use super::*;
    use crate::agents::ppo::PpoConfig;
    use crate::numeric::dense::Activation;
    use moc_api::BoxSpace;
    use moc_api::agent::{Agent, AgentInit};
    use moc_api::backend::{device, tensor1, tensor2};
    use rand::{Rng, SeedableRng};
    use rand_chacha::ChaCha8Rng;

    /// A rollout of `n_envs x n_steps` random rows with episode ends inside and old
    /// log-probs around the agent's own, so that ratios fall on both sides of the clip.
    /// The small agent the autodiff comparisons run on: 8x8 tanh nets, a 2-d context and
    /// 2 copies, with every loss term (entropy, clipping, GAE) active.
    fn small_agent() -> PpoAgent {
        let config = PpoConfig {
            net_arch: vec![8, 8],
            activation: Activation::Tanh,
            gamma: 0.9,
            gae_lambda: 0.8,
            ent_coef: 0.01,
            clip_range: 0.2,
            ..PpoConfig::default()
        };
        let init = AgentInit {
            obs_dim: 3,
            action: BoxSpace::uniform(2, -1.0, 1.0),
            context_dim: 2,
            n_envs: 2,
            seed: 5,
        };
        PpoAgent::new(config, init).unwrap()
    }

    fn rollout(agent: &mut PpoAgent, n_envs: usize, n_steps: usize) -> Rollout {
        let (od, cd, ad) = (
            agent.layout.obs_dim,
            agent.layout.context_dim,
            agent.layout.act_dim,
        );
        let n = n_envs * n_steps;
        let mut rng = ChaCha8Rng::seed_from_u64(17);
        let mut u =
            |k: usize, s: f32| -> Vec<f32> { (0..k).map(|_| rng.random_range(-s..s)).collect() };
        let mut ro = Rollout::with_capacity(n_envs, n_steps, od, ad, cd);
        ro.n_steps = n_steps;
        ro.obs = u(n * od, 1.0);
        ro.next_obs = u(n * od, 1.0);
        ro.contexts = u(n * cd, 1.0);
        let out = agent.act(&ro.obs, &ro.contexts, false);
        ro.actions = out.actions;
        ro.values = out.values;
        ro.log_probs = out
            .log_probs
            .iter()
            .zip(u(n, 0.6))
            .map(|(l, e)| l + e)
            .collect();
        ro.rewards = u(n, 1.0);
        ro.shaping = vec![0.0; n];
        ro.tags = vec![0; n];
        ro.terminated = (0..n).map(|i| i == 5 || i == 12).collect();
        ro.truncated = (0..n).map(|i| i == 9).collect();
        ro.truncation_values = (0..n).map(|i| if i == 9 { 0.7 } else { 0.0 }).collect();
        ro.last_values = u(n_envs, 1.0);
        ro
    }

    /// `J_inner` as a burn graph with the parameters, rewards and contexts as leaves (GAE
    /// row by row on tensors, advantage normalisation, the PPO loss): the reference.
    fn burn_inner(
        agent: &PpoAgent,
        phi: &[Vec<f32>],
        ro: &Rollout,
        weights: &[f32],
    ) -> (f32, Vec<Vec<f32>>, Vec<f32>, Vec<f32>) {
        let (l, cfg) = (&agent.layout, &agent.config);
        let (od, cd, ad, n) = (l.obs_dim, l.context_dim, l.act_dim, ro.len());
        let dev = device();
        let p: Vec<Tensor<2>> = phi
            .iter()
            .zip(&l.shapes)
            .map(|(v, [r, c])| tensor2(v.clone(), *r, *c, &dev).require_grad())
            .collect();
        let r = tensor1(ro.rewards.clone(), &dev).require_grad();
        let c = tensor2(ro.contexts.clone(), n, cd, &dev).require_grad();
        let (gamma, lambda) = (cfg.gamma, cfg.gae_lambda);
        let mut adv: Vec<Option<Tensor<1>>> = vec![None; n];
        for e in 0..ro.n_envs {
            let mut next: Option<Tensor<1>> = None;
            for t in (0..ro.n_steps).rev() {
                let i = t * ro.n_envs + e;
                let (boot, carry) = if ro.terminated[i] {
                    (0.0, false)
                } else if ro.truncated[i] {
                    (gamma * ro.truncation_values[i], false)
                } else if t + 1 == ro.n_steps {
                    (gamma * ro.last_values[e], true)
                } else {
                    (gamma * ro.values[i + ro.n_envs], true)
                };
                let delta = r.clone().slice(i..i + 1) + tensor1(vec![boot - ro.values[i]], &dev);
                let a = match (&next, carry) {
                    (Some(an), true) => delta + an.clone() * (gamma * lambda),
                    _ => delta,
                };
                next = Some(a.clone());
                adv[i] = Some(a);
            }
        }
        let adv = Tensor::cat(adv.into_iter().map(|a| a.unwrap()).collect(), 0);
        let ret = adv.clone() + tensor1(ro.values.clone(), &dev);
        let centred = adv.clone() - adv.clone().mean();
        let std = (centred.clone().square().sum() / (n as f32 - 1.0)).sqrt();
        let adv_hat = centred / (std + 1e-8);
        let obs = tensor2(ro.obs.clone(), n, od, &dev);
        let a = tensor2(ro.actions.clone(), n, ad, &dev);
        let x = cat_cols(vec![obs, c.clone()]);
        let act = cfg.activation;
        let mean = mlp_t(&p, l.pi, x.clone(), act);
        let log_std = p[l.log_std].clone();
        let old = tensor1(ro.log_probs.clone(), &dev);
        let ratio = (log_prob_t(mean, log_std.clone(), a.clone()) - old).exp();
        let w = tensor1(weights.to_vec(), &dev);
        // clipped_surrogate's mean with each row's term weighted.
        let unclipped = ratio.clone() * adv_hat.clone();
        let clipped = ratio.clamp(1.0 - cfg.clip_range, 1.0 + cfg.clip_range) * adv_hat;
        let pg = (unclipped.min_pair(clipped) * w.clone()).mean().neg();
        let entropy = (log_std + (0.5 + HALF_LN_2PI)).sum();
        let v = mlp_t(&p, l.vf, x.clone(), act).squeeze_dim::<1>(1);
        let q = mlp_t(&p, l.q, cat_cols(vec![x, a]), act).squeeze_dim::<1>(1);
        let loss = pg - entropy * cfg.ent_coef
            + ((v - ret.clone()).square() * w.clone()).mean() * cfg.vf_coef
            + ((q - ret).square() * w).mean() * cfg.q_coef;
        let value = to_vec(loss.clone())[0];
        let grads = loss.backward();
        let d_p = p.iter().map(|t| to_vec(t.grad(&grads).unwrap())).collect();
        (
            value,
            d_p,
            to_vec(r.grad(&grads).unwrap()),
            to_vec(c.grad(&grads).unwrap()),
        )
    }

    fn close(got: &[f32], want: &[f32], what: &str) {
        assert_eq!(got.len(), want.len(), "{what}: lengths");
        for (i, (g, w)) in got.iter().zip(want).enumerate() {
            assert!(
                (g - w).abs() <= 1e-5 + 1e-3 * w.abs(),
                "{what}[{i}]: hand {g}, burn {w}"
            );
        }
    }

    /// Catches a wrong inner gradient in the curriculum's outputs: the normalisation's
    /// backward dropped, the value and Q targets' share of `dJ/dr` dropped, the clipped rows
    /// given a gradient, a missing net in `dJ/dc`, or GAE's adjoint without the episode-end
    /// mask. Every entry of `dJ/dphi`, `dJ/dr` and `dJ/dc` against burn's autodiff of the same
    /// loss, with terminations and a truncation inside the rollout.
    #[test]
    fn the_inner_gradient_is_burns_autodiff_in_parameters_rewards_and_contexts() {
        let mut agent = small_agent();
        let mut rng = ChaCha8Rng::seed_from_u64(9);
        let phi: Vec<f32> = agent
            .parameters()
            .unwrap()
            .iter()
            .map(|_| rng.random_range(-0.6..0.6))
            .collect();
        agent.set_parameters(&phi).unwrap();
        let ro = rollout(&mut agent, 2, 8);
        let got = agent.inner_gradient(&phi, &ro, InnerParts::ALL).unwrap();
        let (loss, d_p, d_r, d_c) = burn_inner(&agent, &agent.params, &ro, &vec![1.0; ro.len()]);
        assert!(
            (got.loss - loss).abs() < 1e-5 * (1.0 + loss.abs()),
            "{} vs {loss}",
            got.loss
        );
        close(&got.parameters, &d_p.concat(), "dJ/dphi");
        close(&got.rewards, &d_r, "dJ/dr");
        close(&got.contexts, &d_c, "dJ/dc");
        assert!(
            d_r.iter().all(|g| g.abs() > 1e-6),
            "every reward has a gradient: {d_r:?}"
        );
        // Asking for a part computes exactly what the full call gives for it.
        let only_phi = agent
            .inner_gradient(&phi, &ro, InnerParts::PARAMETERS)
            .unwrap();
        assert!(only_phi.parameters == got.parameters && only_phi.contexts.is_empty());
        let only_x = agent
            .inner_gradient(&phi, &ro, InnerParts::CURRICULUM)
            .unwrap();
        assert!(only_x.rewards == got.rewards && only_x.contexts == got.contexts);
        assert!(only_x.parameters.is_empty() && only_x.loss == got.loss);
        assert!(
            d_c.iter().any(|g| g.abs() > 1e-2),
            "a context gradient worth comparing"
        );
    }

    /// Catches row terms or row weights that do not match the loss: the row terms not
    /// summing to `J_inner + c_ent H` (e.g. a per-row term divided by the copy's rows instead
    /// of the batch's, or the entropy counted per row), and the weighted gradients in
    /// `phi`, `r` and `c` against burn's autodiff of `sum_i w_i l_i - c_ent H` with weights
    /// on both sides of 1.
    #[test]
    fn row_terms_sum_to_the_inner_loss_and_weights_scale_them_as_autodiff_does() {
        let mut agent = small_agent();
        let phi = agent.parameters().unwrap();
        let ro = rollout(&mut agent, 2, 8);
        let plain = agent.inner_gradient(&phi, &ro, InnerParts::ALL).unwrap();
        let entropy = gaussian_entropy(&agent.params[agent.layout.log_std]);
        let sum: f32 = plain.row_terms.iter().sum();
        assert!(
            (sum - agent.config.ent_coef * entropy - plain.loss).abs() < 1e-5,
            "row terms {sum} - c_ent H vs J_inner {}",
            plain.loss
        );
        let mut rng = ChaCha8Rng::seed_from_u64(4);
        let w: Vec<f32> = (0..ro.len()).map(|_| rng.random_range(0.0..2.0)).collect();
        let got = agent
            .weighted_inner_gradient(&phi, &ro, InnerParts::ALL, &w)
            .unwrap();
        let (loss, d_p, d_r, d_c) = burn_inner(&agent, &agent.params, &ro, &w);
        assert!((got.loss - loss).abs() < 1e-5, "{} vs {loss}", got.loss);
        close(&got.parameters, &d_p.concat(), "weighted dJ/dphi");
        close(&got.rewards, &d_r, "weighted dJ/dr");
        close(&got.contexts, &d_c, "weighted dJ/dc");
        assert!(got.row_terms == plain.row_terms, "row terms are unweighted");
        let forward = agent
            .inner_gradient(&phi, &ro, InnerParts::ROW_TERMS)
            .unwrap();
        assert!(forward.row_terms == plain.row_terms && forward.loss == plain.loss);
        assert!(forward.parameters.is_empty() && forward.rewards.is_empty());
    }
}
