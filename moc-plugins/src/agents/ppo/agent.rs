//! The PPO agent: acting (`a = mu(s, c) + sigma eps`) and `learn`, read top to bottom: GAE,
//! then `n_epochs` passes over shuffled minibatches, each one gradient step (the loss and its
//! gradient, two norm clips, Adam), the statistics averaged over the steps.

use moc_api::agent::{
    ActOutput, Agent, AgentInit, Critic, InnerGradient, InnerParts, LearnStats, Preconditioner,
    Rollout,
};
use moc_api::backend::Tensor;
use moc_api::error::{MocError, Result};
use rand::seq::SliceRandom;
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;
use rand_distr::StandardNormal;

use super::PpoConfig;
use super::critic::PpoCritic;
use super::loss::{
    LossCoefficients, Minibatch, MinibatchLosses, Workspace, clip_grad_norm, log_density,
    normalize_advantages, ppo_loss_and_gradient,
};
use super::nets::{Layout, Nets, init_params, push_rows};
use crate::numeric::Adam;
use crate::numeric::adam::SB3_EPS;
use crate::numeric::dense::MlpCache;

/// The PPO agent built by [`PpoConfig`].
pub struct PpoAgent {
    pub(super) config: PpoConfig,
    pub(super) layout: Layout,
    pub(super) nets: Nets,
    pub(super) params: Vec<Vec<f32>>,
    pub(super) adam: Adam,
    pub(super) rng: ChaCha8Rng,
    pub(super) updates: u64,
    pub(super) critic: PpoCritic,
    // Reused buffers of acting and learning.
    x_buf: Vec<f32>,
    act_pi: MlpCache,
    act_vf: MlpCache,
    ws: Workspace,
    grads: Vec<Vec<f32>>,
    /// Reused buffers of the unrolled outer step's inner gradients (`&self` methods).
    pub(super) unrolled_scratch: std::sync::Mutex<super::unrolled::Scratch>,
}

/// The rows of one minibatch, gathered from a rollout into reused buffers.
#[derive(Default)]
struct MinibatchRows {
    x: Vec<f32>,
    xa: Vec<f32>,
    actions: Vec<f32>,
    old_log_probs: Vec<f32>,
    advantages: Vec<f32>,
    returns: Vec<f32>,
}

impl MinibatchRows {
    /// Rows `rows` of the rollout `ro` with their advantages and returns (advantages
    /// normalised over the minibatch if `normalize`).
    fn gather(
        &mut self,
        ro: &Rollout,
        l: &Layout,
        rows: &[usize],
        advantages: &[f32],
        returns: &[f32],
        normalize: bool,
    ) {
        let (od, cd, ad) = (l.obs_dim, l.context_dim, l.act_dim);
        let (s, c, a) = (
            (&ro.obs[..], od),
            (&ro.contexts[..], cd),
            (&ro.actions[..], ad),
        );
        self.x.clear();
        push_rows(&mut self.x, &[s, c], rows.iter().copied());
        self.xa.clear();
        push_rows(&mut self.xa, &[s, c, a], rows.iter().copied());
        self.actions.clear();
        push_rows(&mut self.actions, &[a], rows.iter().copied());
        self.old_log_probs.clear();
        self.old_log_probs
            .extend(rows.iter().map(|&i| ro.log_probs[i]));
        self.advantages.clear();
        self.advantages.extend(rows.iter().map(|&i| advantages[i]));
        self.returns.clear();
        self.returns.extend(rows.iter().map(|&i| returns[i]));
        if normalize {
            normalize_advantages(&mut self.advantages);
        }
    }

    fn view(&self) -> Minibatch<'_> {
        Minibatch {
            x: &self.x,
            xa: &self.xa,
            actions: &self.actions,
            old_log_probs: &self.old_log_probs,
            advantages: &self.advantages,
            returns: &self.returns,
            weights: None,
        }
    }
}

/// Sums of the minibatch statistics of one `learn`, averaged at the end.
#[derive(Default)]
struct UpdateStats {
    policy_loss: f64,
    value_loss: f64,
    q_loss: f64,
    entropy: f64,
    loss: f64,
    approx_kl: f64,
    clip_fraction: f64,
    grad_norm: f64,
    minibatches: usize,
}

impl UpdateStats {
    fn add(&mut self, l: &MinibatchLosses, grad_norm: f64) {
        self.policy_loss += l.policy_loss;
        self.value_loss += l.value_loss;
        self.q_loss += l.q_loss;
        self.entropy += l.entropy;
        self.loss += l.loss;
        self.approx_kl += l.approx_kl;
        self.clip_fraction += l.clip_fraction;
        self.grad_norm += grad_norm;
        self.minibatches += 1;
    }

    /// The means over the minibatches, as the names SB3 logs.
    fn means(&self) -> LearnStats {
        let c = self.minibatches.max(1) as f64;
        [
            ("policy_loss", self.policy_loss),
            ("value_loss", self.value_loss),
            ("q_loss", self.q_loss),
            ("entropy", self.entropy),
            ("loss", self.loss),
            ("approx_kl", self.approx_kl),
            ("clip_fraction", self.clip_fraction),
            ("grad_norm", self.grad_norm),
        ]
        .into_iter()
        .map(|(k, sum)| (k.to_string(), sum / c))
        .collect()
    }
}

/// Explained variance of the collection-time values: `1 - Var[R - V] / Var[R]` (`NaN` when
/// `Var[R] = 0`).
fn explained_variance(returns: &[f32], values: &[f32]) -> f64 {
    let mean = |v: &[f64]| v.iter().sum::<f64>() / v.len() as f64;
    let var = |v: &[f64]| {
        let m = mean(v);
        v.iter().map(|x| (x - m).powi(2)).sum::<f64>() / v.len() as f64
    };
    let r64: Vec<f64> = returns.iter().map(|&x| x as f64).collect();
    let d64: Vec<f64> = returns
        .iter()
        .zip(values)
        .map(|(r, v)| (r - v) as f64)
        .collect();
    let var_r = var(&r64);
    if var_r > 0.0 {
        1.0 - var(&d64) / var_r
    } else {
        f64::NAN
    }
}

impl PpoAgent {
    /// A freshly initialised agent (parameters drawn from `init.seed`).
    pub fn new(config: PpoConfig, init: AgentInit) -> Result<Self> {
        config.validate()?;
        if init.obs_dim == 0 || init.action.dim() == 0 {
            return Err(MocError::invalid(
                "agent `ppo`: obs and action sizes must be positive",
            ));
        }
        let layout = Layout::new(
            init.obs_dim,
            init.context_dim,
            init.action.dim(),
            &config.net_arch,
        );
        let mut rng = ChaCha8Rng::seed_from_u64(init.seed);
        let params = init_params(&layout, config.ortho_init, config.log_std_init, &mut rng);
        let adam = Adam::new(&layout.sizes(), SB3_EPS);
        let critic = PpoCritic::new(&layout, config.activation, &params);
        let grads = layout.sizes().iter().map(|&n| vec![0.0; n]).collect();
        Ok(Self {
            nets: layout.nets(config.activation),
            config,
            layout,
            params,
            adam,
            rng,
            updates: 0,
            critic,
            x_buf: Vec::new(),
            act_pi: MlpCache::default(),
            act_vf: MlpCache::default(),
            ws: Workspace::default(),
            grads,
            unrolled_scratch: Default::default(),
        })
    }

    /// The current `log sigma` per action dimension.
    pub fn log_std(&self) -> &[f32] {
        &self.params[self.layout.log_std]
    }

    /// Fills `x_buf` with rows `[obs, context]`; returns the batch size.
    fn fill_input(&mut self, obs: &[f32], context: &[f32]) -> usize {
        let (od, cd) = (self.layout.obs_dim, self.layout.context_dim);
        let n = obs.len() / od;
        assert_eq!(obs.len(), n * od, "ppo: obs batch size");
        assert_eq!(context.len(), n * cd, "ppo: context batch size");
        self.x_buf.clear();
        push_rows(&mut self.x_buf, &[(obs, od), (context, cd)], 0..n);
        n
    }

    /// The loss's coefficients from the config.
    pub(super) fn coefficients(&self) -> LossCoefficients {
        let cfg = &self.config;
        LossCoefficients {
            clip_range: cfg.clip_range,
            ent_coef: cfg.ent_coef,
            vf_coef: cfg.vf_coef,
            q_coef: cfg.q_coef,
        }
    }

    /// One gradient step on a minibatch: `L` and its gradient, the two norm clips, Adam.
    /// Returns the named losses (checked finite) and the policy-and-value gradient norm.
    fn minibatch_step(&mut self, mb: &Minibatch) -> Result<(MinibatchLosses, f64)> {
        let coefficients = self.coefficients();
        let cfg = &self.config;
        let losses = ppo_loss_and_gradient(
            &self.nets,
            &self.params,
            mb,
            &coefficients,
            &mut self.ws,
            &mut self.grads,
        );
        for (name, value) in [
            ("policy_loss", losses.policy_loss),
            ("entropy", losses.entropy),
            ("value_loss", losses.value_loss),
            ("q_loss", losses.q_loss),
            ("loss", losses.loss),
        ] {
            if !value.is_finite() {
                return Err(MocError::Numeric(format!(
                    "ppo: {name} is {value} (update {})",
                    self.updates + 1
                )));
            }
        }
        let norm = clip_grad_norm(
            &mut self.grads,
            &self.layout.policy_value_buffers(),
            cfg.max_grad_norm,
        );
        let q_norm = clip_grad_norm(&mut self.grads, &self.layout.q_buffers(), cfg.max_grad_norm);
        if !norm.is_finite() || !q_norm.is_finite() {
            return Err(MocError::Numeric(format!(
                "ppo: gradient norm is {norm} (Q net: {q_norm}) (update {})",
                self.updates + 1
            )));
        }
        self.adam
            .step(cfg.learning_rate, &mut self.params, &self.grads);
        Ok((losses, norm as f64))
    }

    /// Rebuilds the critic from the current parameters (after an update or a load).
    pub(super) fn refresh_critic(&mut self) {
        self.critic = PpoCritic::new(&self.layout, self.config.activation, &self.params);
    }
}

impl Agent for PpoAgent {
    fn act(&mut self, obs: &[f32], context: &[f32], deterministic: bool) -> ActOutput {
        let n = self.fill_input(obs, context);
        let ad = self.layout.act_dim;
        self.nets
            .pi
            .forward(&self.params, &self.x_buf, n, &mut self.act_pi);
        self.nets
            .vf
            .forward(&self.params, &self.x_buf, n, &mut self.act_vf);
        let mean = self.act_pi.output();
        let log_std = &self.params[self.layout.log_std];
        let mut actions = Vec::with_capacity(n * ad);
        let mut log_probs = Vec::with_capacity(n);
        for r in 0..n {
            let mut lp = 0.0f32;
            #[allow(clippy::needless_range_loop)]
            for j in 0..ad {
                // a = mu + sigma * eps, so the standardised action z is eps itself.
                let eps: f32 = if deterministic {
                    0.0
                } else {
                    self.rng.sample(StandardNormal)
                };
                actions.push(mean[r * ad + j] + log_std[j].exp() * eps);
                lp += log_density(eps, log_std[j]);
            }
            log_probs.push(lp);
        }
        ActOutput {
            actions,
            log_probs,
            values: self.act_vf.output().to_vec(),
        }
    }

    fn values(&mut self, obs: &[f32], context: &[f32]) -> Vec<f32> {
        let n = self.fill_input(obs, context);
        self.nets
            .vf
            .forward(&self.params, &self.x_buf, n, &mut self.act_vf);
        self.act_vf.output().to_vec()
    }

    fn rollout_steps(&self) -> usize {
        self.config.n_steps
    }

    fn learn(&mut self, ro: &Rollout) -> Result<LearnStats> {
        let l = self.layout.clone();
        let n = ro.len();
        if n == 0 {
            return Ok(LearnStats::new());
        }
        if ro.obs.len() != n * l.obs_dim
            || ro.contexts.len() != n * l.context_dim
            || ro.actions.len() != n * l.act_dim
        {
            return Err(MocError::invalid(format!(
                "ppo: rollout sizes do not match the agent (obs {}, context {}, action {})",
                l.obs_dim, l.context_dim, l.act_dim
            )));
        }
        // GAE(lambda): advantages A_t and value targets R_t.
        let (advantages, returns) = ro.gae(self.config.gamma, self.config.gae_lambda);
        // n_epochs passes over shuffled minibatches, one gradient step each.
        let mut order: Vec<usize> = (0..n).collect();
        let mut batch = MinibatchRows::default();
        let mut sums = UpdateStats::default();
        for _epoch in 0..self.config.n_epochs {
            order.shuffle(&mut self.rng);
            for rows in order.chunks(self.config.batch_size) {
                let normalize = self.config.normalize_advantage;
                batch.gather(ro, &l, rows, &advantages, &returns, normalize);
                let (losses, grad_norm) = self.minibatch_step(&batch.view())?;
                sums.add(&losses, grad_norm);
            }
        }
        self.updates += 1;
        self.refresh_critic();
        // Statistics: the minibatch means, explained variance, sigma and the update count.
        let mut stats = sums.means();
        let ev = explained_variance(&returns, &ro.values);
        if ev.is_finite() {
            stats.insert("explained_variance".into(), ev);
        }
        let std = self.log_std().iter().map(|x| x.exp() as f64).sum::<f64>() / l.act_dim as f64;
        stats.insert("std".into(), std);
        stats.insert("updates".into(), self.updates as f64);
        Ok(stats)
    }

    fn critic(&self) -> Option<&dyn Critic> {
        Some(&self.critic)
    }

    fn save(&self) -> Result<Vec<u8>> {
        self.to_bytes()
    }

    fn load(&mut self, bytes: &[u8]) -> Result<()> {
        self.restore_bytes(bytes)
    }

    fn name(&self) -> &str {
        "ppo"
    }

    fn parameters(&self) -> Result<Vec<f32>> {
        Ok(self.flat_parameters())
    }

    fn set_parameters(&mut self, phi: &[f32]) -> Result<()> {
        self.replace_parameters(phi)
    }

    fn inner_gradient(
        &self,
        phi: &[f32],
        rollout: &Rollout,
        parts: InnerParts,
    ) -> Result<InnerGradient> {
        self.inner_gradient_at(phi, rollout, parts, None)
    }

    fn weighted_inner_gradient(
        &self,
        phi: &[f32],
        rollout: &Rollout,
        parts: InnerParts,
        row_weights: &[f32],
    ) -> Result<InnerGradient> {
        self.inner_gradient_at(phi, rollout, parts, Some(row_weights))
    }

    fn critic_at(&self, phi: &[f32]) -> Result<Box<dyn Critic>> {
        self.critic_with(phi)
    }

    fn objective_parameter_gradient(
        &self,
        phi: &[f32],
        objective: &mut dyn FnMut(&dyn Critic) -> Result<Tensor<1>>,
    ) -> Result<Vec<f32>> {
        self.objective_gradient_at(phi, objective)
    }

    fn preconditioner(&self, rollout_len: usize) -> Result<Preconditioner> {
        self.adam_preconditioner(rollout_len)
    }
}
