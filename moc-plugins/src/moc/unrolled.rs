//! The unrolled outer step (`outer = "unrolled"`): the outer objective after one virtual
//! update of the agent, differentiated through that update (the paper's bilevel statement
//! `theta_h* = argmin J_outer(argmin_phi J_inner(theta_h, phi))`, one inner step unrolled as
//! in Grefenstette et al.'s `higher`; the mixed term as DARTS does it, Liu et al. 2019).
//!
//! ```text
//! x(theta_h)  = per-row curriculum outputs of this outer episode's rows: F (in the rewards)
//!               and c (inputs of pi, V, Q); the other rows' are constants
//! phi'        = phi - eta P dJ_inner(phi; x)/dphi                 P: the agent's Adam, frozen
//! J           = J_outer(phi'; x)                                   on the outer batch
//! dJ/dx       = dJ_outer/dx at phi'                                (direct term)
//!             - eta d/dx [v . dJ_inner(phi; x)/dphi],  v = P dJ_outer/dphi'   (mixed term)
//!             ~ - eta [dJ_inner/dx (phi + e v) - dJ_inner/dx (phi - e v)] / (2 e),
//!               e = 0.01 / |v|                                     (central differences)
//! dJ/dtheta_h = (dx/dtheta_h)^T dJ/dx                              (outer.rs's chain: the
//!               generation's autodiff to theta_b, the hand-written Hyper-RNN backward)
//! ```
//! `dJ_inner/dx` is the agent's ([`Agent::inner_gradient`]: for `F` the adjoint of GAE). `P`
//! and `eta` are constants of `theta_h`.
//!
//! What starts and goals do in the env (`score_function = true`, score.rs): episode k's
//! `J_k` is its data's influence on `J_outer` through the virtual update, the derivative in a
//! weight `w_k` on its rows' terms of `J_inner = sum_i w_i l_i + ...` at `w = 1`:
//! ```text
//! J_k = dJ_outer(phi'(w))/dw_k = -eta (P dJ_outer/dphi') . dl_k/dphi = -eta v . dl_k/dphi
//!     ~ -eta sum_{i in k} [l_i(phi + e v) - l_i(phi - e v)] / (2 e),  e = 0.001 / |v|
//!                                                       (two forward passes of the agent)
//! dJ/dc_gen += sum_k (J_k - b_copy) d log p(u_k)/dc                   (REINFORCE)
//! ```
//!
//! An objective on target-task rows ([`OuterRows::TargetTasks`], `target-return`) is
//! evaluated on the rows that ran the target task (tag 0: their stored contexts, the env
//! reward, `F = 0`), constants of `theta_h`: it has no direct term, only the mixed one.

use moc_api::backend::{Tensor, tensor1, tensor2, to_vec};
use moc_api::{
    Agent, Critic, InnerGradient, InnerParts, MocError, OuterBatch, OuterRows, Result, Rollout,
};

use super::curriculum::MocCurriculum;
use super::generation::ThetaSource;
use super::score;

/// DARTS's `r` of the finite-difference step `e = r / |v|`.
const MIXED_TERM_STEP: f32 = 0.01;

/// `r` of the step `e = r / |v|` of the episodes' influences `J_i`: the row terms are
/// piecewise smooth (PPO's clip), and at DARTS's 0.01 rows crossing a kink made `J_k` of a
/// test episode 3.6% off the weight's finite difference; at 0.001, 0.3%.
const INFLUENCE_STEP: f32 = 0.001;

/// The virtual update of the agent on one rollout.
struct VirtualStep {
    /// `phi`.
    phi: Vec<f32>,
    /// `phi' = phi - eta P g`.
    updated: Vec<f32>,
    /// `P`'s diagonal.
    preconditioner: Vec<f32>,
    /// `eta`.
    step_size: f32,
}

/// The mixed term's points `phi +- e v` ([`MocCurriculum::mixed_points`]).
struct MixedPoints {
    plus: InnerGradient,
    minus: InnerGradient,
    /// `-eta / (2 e)`.
    scale: f32,
}

impl MixedPoints {
    /// `J_i = -eta [l_i(phi + e v) - l_i(phi - e v)] / (2 e)` per rollout row.
    fn row_influence(&self, agent: &dyn Agent) -> Result<Vec<f32>> {
        let (p, m) = (&self.plus.row_terms, &self.minus.row_terms);
        if p.is_empty() || p.len() != m.len() {
            return Err(MocError::invalid(format!(
                "moc.score_function: agent {} gives no row terms of its inner loss \
                 (InnerGradient::row_terms)",
                agent.name()
            )));
        }
        Ok(p.iter()
            .zip(m)
            .map(|(a, b)| (self.scale as f64 * (*a as f64 - *b as f64)) as f32)
            .collect())
    }
}

/// `(copy, mean J_k of its episodes)` of an outer step (the baselines' next input).
pub(super) type CopyMeans = Vec<(usize, f32)>;

/// The score-function term's rows ([`MocCurriculum::score_term`]).
#[derive(Default)]
struct ScoreTerm {
    rows: Vec<usize>,
    d_context: Vec<f32>,
    copy_means: CopyMeans,
}

/// `J_outer` at `phi'` with its gradients in the batch's curriculum outputs, per index of
/// the caller's `indices`.
struct OuterAt {
    value: f32,
    d_context: Vec<f32>,
    d_shaping: Vec<f32>,
    batch: OuterBatch,
}

/// `J_outer` at `phi'`, its gradient in `phi'`, and the direct term: `dJ/dc`, `dJ/dF` of the
/// rollout rows `rows` (empty for an objective on target-task rows).
struct AtUpdated {
    value: f32,
    d_phi: Vec<f32>,
    rows: Vec<usize>,
    d_context: Vec<f32>,
    d_shaping: Vec<f32>,
}

impl MocCurriculum {
    /// `phi' = phi - eta P dJ_inner/dphi` on `rollout` (its rows' terms weighted by
    /// `row_weights`, default 1).
    fn virtual_step(
        &self,
        agent: &dyn Agent,
        rollout: &Rollout,
        row_weights: Option<&[f32]>,
    ) -> Result<VirtualStep> {
        let phi = agent.parameters()?;
        let pre = agent.preconditioner(rollout.len())?;
        let step_size = self.config.virtual_step_size.unwrap_or(pre.step_size);
        let g = match row_weights {
            None => agent.inner_gradient(&phi, rollout, InnerParts::PARAMETERS)?,
            Some(w) => agent.weighted_inner_gradient(&phi, rollout, InnerParts::PARAMETERS, w)?,
        }
        .parameters;
        if pre.diagonal.len() != phi.len() || g.len() != phi.len() {
            return Err(MocError::invalid(format!(
                "moc (unrolled): agent {} gave {} parameters, a preconditioner of {} and a \
                 gradient of {}",
                agent.name(),
                phi.len(),
                pre.diagonal.len(),
                g.len()
            )));
        }
        let updated = (0..phi.len())
            .map(|i| phi[i] - step_size * pre.diagonal[i] * g[i])
            .collect();
        Ok(VirtualStep {
            phi,
            updated,
            preconditioner: pre.diagonal,
            step_size,
        })
    }

    /// `J_outer` on `indices` with the critic `critic` (the updated agent's), `dJ/dc` and
    /// `dJ/dF` per index; the curricula are this curriculum's current ones (constants).
    fn outer_at(
        &self,
        critic: &dyn Critic,
        rollout: &Rollout,
        indices: &[usize],
        seed: u64,
    ) -> Result<OuterAt> {
        let source = ThetaSource::Values {
            params: &self.params,
            track: false,
        };
        let (mut batch, _, grouped) = self.outer_batch(source, rollout, indices, seed, false)?;
        let [b, cd] = batch.context.dims();
        let float = critic
            .values()
            .and_then(|v| self.objective.loss_values(&batch.values(), v));
        let (value, d_c, d_f) = match float {
            Some(result) => {
                let g = result?;
                (g.loss, g.d_context, g.d_shaping)
            }
            None => {
                // No float form: c and F as autodiff leaves of the tensor objective.
                let dev = &self.device;
                let context = tensor2(to_vec(batch.context.clone()), b, cd, dev).require_grad();
                let shaping = tensor1(to_vec(batch.shaping.clone()), dev).require_grad();
                batch.context = context.clone();
                batch.shaping = shaping.clone();
                let loss = self.objective.loss(&batch, critic)?;
                let value = to_vec(loss.clone())[0];
                let grads = loss.backward();
                let grad_of = |g: Option<Vec<f32>>, n: usize| g.unwrap_or_else(|| vec![0.0; n]);
                (
                    value,
                    grad_of(context.grad(&grads).map(to_vec), b * cd),
                    grad_of(shaping.grad(&grads).map(to_vec), b),
                )
            }
        };
        if d_c.len() != b * cd || d_f.len() != b {
            return Err(MocError::invalid(format!(
                "moc.objective: gradients of {} context and {} shaping values for {b} \
                 transitions with contexts of {cd}",
                d_c.len(),
                d_f.len()
            )));
        }
        // Back from the batch's (generation-grouped) order to the order of `indices`.
        let (mut d_context, mut d_shaping) = (vec![0.0; b * cd], vec![0.0; b]);
        for (j, &p) in grouped.positions.iter().enumerate() {
            d_context[p * cd..(p + 1) * cd].copy_from_slice(&d_c[j * cd..(j + 1) * cd]);
            d_shaping[p] = d_f[j];
        }
        Ok(OuterAt {
            value,
            d_context,
            d_shaping,
            batch,
        })
    }

    /// `dJ/dtheta_h` per parameter tensor from `dJ/dc` and `dJ/dF` of the rows `rows`
    /// (rollout indices, repeats allowed; gradients in the order of `rows`). A row's context
    /// is its generation's plus a constant (its episode's exploration noise), so `dJ/dc` is
    /// summed per generation first and autodiff runs on one row per generation; `F` needs
    /// each row once (repeats summed).
    fn chain_to_theta_h(
        &self,
        rollout: &Rollout,
        rows: &[usize],
        d_context: &[f32],
        d_shaping: &[f32],
    ) -> Result<Vec<Vec<f32>>> {
        let cd = rollout.context_dim;
        let mut slot = vec![usize::MAX; rollout.len()];
        let (mut unique, mut d_c, mut d_f) = (vec![], vec![], vec![]);
        for (r, &i) in rows.iter().enumerate() {
            if slot[i] == usize::MAX {
                slot[i] = unique.len();
                unique.push(i);
                d_c.resize(d_c.len() + cd, 0.0);
                d_f.push(0.0);
            }
            let u = slot[i];
            for k in 0..cd {
                d_c[u * cd + k] += d_context[r * cd + k];
            }
            d_f[u] += d_shaping[r];
        }
        let grouped = self.group(rollout, &unique)?;
        let source = ThetaSource::Values {
            params: &self.params,
            track: true,
        };
        let generated = self.regenerate(source, &grouped.tags)?;
        let gens = grouped.tags.len();
        let mut d_gen = vec![0.0f32; gens * cd];
        let mut d_f_grouped = Vec::with_capacity(grouped.rows.len());
        for (r, &p) in grouped.positions.iter().enumerate() {
            let j = grouped.gen_of_row[r];
            for k in 0..cd {
                d_gen[j * cd + k] += d_c[p * cd + k];
            }
            d_f_grouped.push(d_f[p]);
        }
        let surrogate = (cd > 0)
            .then(|| (generated.context.clone() * tensor2(d_gen, gens, cd, &self.device)).sum());
        let (_, d_potential) =
            self.float_shaping(&generated, &grouped, rollout, Some(&d_f_grouped));
        Ok(self.theta_h_gradient(&generated, surrogate, &d_potential))
    }

    /// The outer batch of an objective on target-task rows: every row of `rollout` that ran
    /// the target task (tag 0) with the context the agent acted on, the env reward, `F = 0`
    /// and the GAE advantages and returns of the env reward.
    fn target_batch(&self, rollout: &Rollout, seed: u64) -> Result<OuterBatch> {
        let rows: Vec<usize> = (0..rollout.len())
            .filter(|&i| rollout.tags[i] == 0)
            .collect();
        if rows.is_empty() {
            return Err(MocError::invalid(
                "moc.objective: no target-task transitions (tag 0) in this rollout; \
                 moc.target_copies >= 1 runs them",
            ));
        }
        let env_rewards: Vec<f32> = (0..rollout.len())
            .map(|i| rollout.rewards[i] - rollout.shaping[i])
            .collect();
        let (adv, ret) = moc_api::agent::gae(
            &env_rewards,
            &rollout.values,
            &rollout.terminated,
            &rollout.truncated,
            &rollout.truncation_values,
            &rollout.last_values,
            rollout.n_envs,
            self.gamma,
            self.config.gae_lambda,
        );
        let (od, ad, cd) = (rollout.obs_dim, rollout.act_dim, rollout.context_dim);
        let b = rows.len();
        let dev = &self.device;
        let gather = |src: &[f32], w: usize| -> Tensor<2> {
            let v = rows
                .iter()
                .flat_map(|&i| src[i * w..(i + 1) * w].iter().copied())
                .collect();
            tensor2(v, b, w, dev)
        };
        let pick = |v: &[f32]| tensor1(rows.iter().map(|&i| v[i]).collect(), dev);
        let not_done: Vec<f32> = (0..rollout.len())
            .map(|i| if rollout.terminated[i] { 0.0 } else { 1.0 })
            .collect();
        Ok(OuterBatch {
            obs: gather(&rollout.obs, od),
            actions: gather(&rollout.actions, ad),
            rewards: pick(&env_rewards),
            next_obs: gather(&rollout.next_obs, od),
            not_done: pick(&not_done),
            context: gather(&rollout.contexts, cd),
            shaping: tensor1(vec![0.0; b], dev),
            old_log_probs: pick(&rollout.log_probs),
            advantages: Some(pick(&adv)),
            returns: Some(pick(&ret)),
            gamma: self.gamma,
            entropy_coef: self.entropy_coef,
            seed,
        })
    }

    /// `J_outer` at `phi'` (the virtual step's `updated`) with `dJ/dphi'` and the direct
    /// term on `indices` (curricula rows) or none (target-task rows).
    fn at_updated(
        &self,
        agent: &dyn Agent,
        updated: &[f32],
        rollout: &Rollout,
        indices: &[usize],
        seed: u64,
    ) -> Result<AtUpdated> {
        let objective = &self.objective;
        match objective.rows() {
            OuterRows::Curricula => {
                let critic = agent.critic_at(updated)?;
                let direct = self.outer_at(critic.as_ref(), rollout, indices, seed)?;
                let batch = &direct.batch;
                let d_phi = agent
                    .objective_parameter_gradient(updated, &mut |c| objective.loss(batch, c))?;
                Ok(AtUpdated {
                    value: direct.value,
                    d_phi,
                    rows: indices.to_vec(),
                    d_context: direct.d_context,
                    d_shaping: direct.d_shaping,
                })
            }
            OuterRows::TargetTasks => {
                let batch = self.target_batch(rollout, seed)?;
                let mut value = f32::NAN;
                let d_phi = agent.objective_parameter_gradient(updated, &mut |c| {
                    let loss = objective.loss(&batch, c)?;
                    value = to_vec(loss.clone())[0];
                    Ok(loss)
                })?;
                Ok(AtUpdated {
                    value,
                    d_phi,
                    rows: vec![],
                    d_context: vec![],
                    d_shaping: vec![],
                })
            }
        }
    }

    /// Two points `phi +- e v` of `parts` (`v = P dJ_outer/dphi'`, `e = r / |v|`) with the
    /// factor `-eta / (2 e)` of their difference; `None` when `v` is 0 (the mixed term and
    /// every `J_k` are then 0) or not finite.
    fn mixed_points(
        &self,
        agent: &dyn Agent,
        step: &VirtualStep,
        d_phi: &[f32],
        rollout: &Rollout,
        (r, parts): (f32, InnerParts),
    ) -> Result<Option<MixedPoints>> {
        let v: Vec<f32> = d_phi
            .iter()
            .zip(&step.preconditioner)
            .map(|(d, p)| d * p)
            .collect();
        let norm = v.iter().map(|x| (*x as f64).powi(2)).sum::<f64>().sqrt() as f32;
        if !(norm > 0.0 && norm.is_finite()) {
            return Ok(None);
        }
        let e = r / norm;
        let shifted = |sign: f32| -> Vec<f32> {
            step.phi
                .iter()
                .zip(&v)
                .map(|(p, v)| p + sign * e * v)
                .collect()
        };
        let plus = agent.inner_gradient(&shifted(1.0), rollout, parts)?;
        let minus = agent.inner_gradient(&shifted(-1.0), rollout, parts)?;
        Ok(Some(MixedPoints {
            plus,
            minus,
            scale: -step.step_size / (2.0 * e),
        }))
    }

    /// `J_outer(phi')` on `indices` and `dJ/dtheta_h` through the virtual step (module docs),
    /// with the score-function term when configured; also each scored copy's mean `J_k`
    /// (its baseline's next input). `rollout` must carry the current curricula (as it does
    /// in `after_learn`).
    pub(super) fn unrolled_loss_and_gradients(
        &self,
        agent: &dyn Agent,
        rollout: &Rollout,
        indices: &[usize],
        seed: u64,
    ) -> Result<(f32, Vec<Vec<f32>>, CopyMeans)> {
        let step = self.virtual_step(agent, rollout, None)?;
        let at = self.at_updated(agent, &step.updated, rollout, indices, seed)?;
        let (mut rows, mut d_context, mut d_shaping) = (at.rows, at.d_context, at.d_shaping);
        let mut copy_means = vec![];
        let mixed = (MIXED_TERM_STEP, InnerParts::CURRICULUM);
        if let Some(m) = self.mixed_points(agent, &step, &at.d_phi, rollout, mixed)? {
            let cd = rollout.context_dim;
            let (plus, minus, scale) = (&m.plus, &m.minus, m.scale);
            for i in self.eligible_transitions(rollout)? {
                rows.push(i);
                d_shaping.push(scale * (plus.rewards[i] - minus.rewards[i]));
                d_context.extend(
                    (i * cd..(i + 1) * cd).map(|k| scale * (plus.contexts[k] - minus.contexts[k])),
                );
            }
            if self.config.score_function {
                let influence = (INFLUENCE_STEP, InnerParts::ROW_TERMS);
                let points = self.mixed_points(agent, &step, &at.d_phi, rollout, influence)?;
                let influence = points.expect("v != 0 above").row_influence(agent)?;
                let term = self.score_term(rollout, &influence)?;
                rows.extend(term.rows);
                d_shaping.extend(std::iter::repeat_n(0.0, term.copy_means.len()));
                d_context.extend(term.d_context);
                copy_means = term.copy_means;
            }
        }
        if rows.is_empty() {
            let zeros = self.params.values.iter().map(|p| vec![0.0; p.len()]);
            return Ok((at.value, zeros.collect(), copy_means));
        }
        let grads = self.chain_to_theta_h(rollout, &rows, &d_context, &d_shaping)?;
        Ok((at.value, grads, copy_means))
    }

    /// The score-function term of this outer episode's generations from each row's
    /// influence `J_i` (score.rs): per generation one row (its first) carrying
    /// `sum_k (J_k - b) d log p(u_k)/dc`, `J_k` the sum over episode k's rows, `b` the copy's
    /// baseline (0 before its first outer step); and each copy's mean `J_k`.
    fn score_term(&self, rollout: &Rollout, influence: &[f32]) -> Result<ScoreTerm> {
        let (n_envs, cd) = (rollout.n_envs, rollout.context_dim);
        let mut term = ScoreTerm::default();
        for (tag, record) in &self.records {
            let Some(first) = rollout.tags.iter().position(|t| t == tag) else {
                continue;
            };
            // A generation belongs to one copy: the column of its rows.
            let e = first % n_envs;
            let (mut returns, mut scores, mut open) = (vec![], vec![], false);
            let mut next_draw = 0;
            for i in (e..rollout.len()).step_by(n_envs) {
                if rollout.tags[i] != *tag {
                    continue;
                }
                if !open {
                    // The episode's draw: the next one whose context its rows carry (plans
                    // that never ran are skipped; draws are in the order episodes began).
                    let context = &rollout.contexts[i * cd..(i + 1) * cd];
                    let found = record.draws[next_draw..]
                        .iter()
                        .position(|d| d.context == context)
                        .ok_or_else(|| {
                            MocError::invalid(format!(
                                "moc.score_function: the episode of generation {tag} at row {i} \
                                 has no recorded draw"
                            ))
                        })?;
                    next_draw += found + 1;
                    scores.push(&record.draws[next_draw - 1].score[..]);
                    returns.push(0.0f64);
                }
                *returns.last_mut().expect("opened") += influence[i] as f64;
                // The next row of the column begins a new episode after an end.
                open = !(rollout.terminated[i] || rollout.truncated[i]);
            }
            let returns: Vec<f32> = returns.into_iter().map(|j| j as f32).collect();
            let baseline = self.copies[e].baseline.first().copied().unwrap_or(0.0);
            let d = score::reinforce(&returns, &scores, baseline);
            term.rows.push(first);
            term.d_context.extend(d);
            let mean = returns.iter().sum::<f32>() / returns.len() as f32;
            term.copy_means.push((e, mean));
        }
        Ok(term)
    }

    /// Each rollout row's influence `J_i = dJ_outer(phi'(w))/dw_i` at `w = 1` on `indices`
    /// (module docs; zeros when `v = 0`): summed over an episode's rows it is the `J_k` of
    /// the score-function term.
    pub fn row_influences(
        &self,
        agent: &dyn Agent,
        rollout: &Rollout,
        indices: &[usize],
        seed: u64,
    ) -> Result<Vec<f32>> {
        self.check_rollout(rollout)?;
        let step = self.virtual_step(agent, rollout, None)?;
        let at = self.at_updated(agent, &step.updated, rollout, indices, seed)?;
        let influence = (INFLUENCE_STEP, InnerParts::ROW_TERMS);
        match self.mixed_points(agent, &step, &at.d_phi, rollout, influence)? {
            Some(m) => m.row_influence(agent),
            None => Ok(vec![0.0; rollout.len()]),
        }
    }

    /// `J_outer(phi'(w))` on `indices` with the virtual step on the row-weighted inner loss
    /// (`row_weights` one per rollout row; [`moc_api::Agent::weighted_inner_gradient`]), the
    /// curricula as `rollout` carries them: the finite-difference reference of
    /// [`MocCurriculum::row_influences`].
    pub fn unrolled_outer_loss_with_row_weights(
        &self,
        agent: &dyn Agent,
        rollout: &Rollout,
        indices: &[usize],
        seed: u64,
        row_weights: &[f32],
    ) -> Result<f32> {
        self.check_rollout(rollout)?;
        let step = self.virtual_step(agent, rollout, Some(row_weights))?;
        self.loss_at(agent, &step.updated, rollout, indices, seed)
    }

    /// The copies' score-function baselines after an outer step gave their mean `J_k`:
    /// `b <- b + BASELINE_RATE (mean - b)`, `b <- mean` at a copy's first.
    pub(super) fn update_baselines(&mut self, copy_means: &[(usize, f32)]) {
        for &(e, mean) in copy_means {
            let b = &mut self.copies[e].baseline;
            match b.first_mut() {
                Some(b) => *b += score::BASELINE_RATE * (mean - *b),
                None => b.push(mean),
            }
        }
    }

    /// `rollout` with this outer episode's rows' curricula recomputed from the current
    /// parameters: contexts (plus each episode's constant exploration noise), `F` and the
    /// rewards that carry it. At the parameters the rollout ran under it is the rollout itself
    /// (up to rounding); the finite-difference reference of the unrolled step moves with it.
    pub fn rollout_with_current_curricula(&self, rollout: &Rollout) -> Result<Rollout> {
        let eligible = self.eligible_transitions(rollout)?;
        let mut out = rollout.clone();
        if eligible.is_empty() {
            return Ok(out);
        }
        let grouped = self.group(rollout, &eligible)?;
        let source = ThetaSource::Values {
            params: &self.params,
            track: false,
        };
        let generated = self.regenerate(source, &grouped.tags)?;
        let contexts = to_vec(generated.context.clone());
        let (f, _) = self.float_shaping(&generated, &grouped, rollout, None);
        let cd = rollout.context_dim;
        for (r, (&i, &j)) in grouped.rows.iter().zip(&grouped.gen_of_row).enumerate() {
            let stored = &self.records[&grouped.tags[j]].context;
            for k in 0..cd {
                let noise = rollout.contexts[i * cd + k] - stored[k];
                out.contexts[i * cd + k] = contexts[j * cd + k] + noise;
            }
            out.rewards[i] = rollout.rewards[i] - rollout.shaping[i] + f[r];
            out.shaping[i] = f[r];
        }
        Ok(out)
    }

    /// The whole unrolled objective `J_outer(phi'(theta_h))` on `indices`, the curricula of
    /// every row of this outer episode recomputed from the current parameters (no gradient):
    /// what [`MocCurriculum::unrolled_outer_gradients`] differentiates.
    pub fn unrolled_outer_loss(
        &self,
        agent: &dyn Agent,
        rollout: &Rollout,
        indices: &[usize],
        seed: u64,
    ) -> Result<f32> {
        // The virtual step learns from the recomputed rows; the outer batch recomputes its
        // curricula itself from the rows as they ran (their stored noise offsets).
        let recomputed = self.rollout_with_current_curricula(rollout)?;
        let step = self.virtual_step(agent, &recomputed, None)?;
        self.loss_at(agent, &step.updated, rollout, indices, seed)
    }

    /// `J_outer` of the agent at `updated` on `indices` (or the target-task rows).
    fn loss_at(
        &self,
        agent: &dyn Agent,
        updated: &[f32],
        rollout: &Rollout,
        indices: &[usize],
        seed: u64,
    ) -> Result<f32> {
        let critic = agent.critic_at(updated)?;
        match self.objective.rows() {
            OuterRows::Curricula => Ok(self
                .outer_at(critic.as_ref(), rollout, indices, seed)?
                .value),
            OuterRows::TargetTasks => {
                let batch = self.target_batch(rollout, seed)?;
                Ok(to_vec(self.objective.loss(&batch, critic.as_ref())?)[0])
            }
        }
    }

    /// `dJ_outer(phi'(theta_h))/dtheta_h` for every parameter tensor, in the order of
    /// [`MocCurriculum::parameters`] (the unrolled outer step's gradient).
    pub fn unrolled_outer_gradients(
        &self,
        agent: &dyn Agent,
        rollout: &Rollout,
        indices: &[usize],
        seed: u64,
    ) -> Result<Vec<Vec<f32>>> {
        self.check_rollout(rollout)?;
        Ok(self
            .unrolled_loss_and_gradients(agent, rollout, indices, seed)?
            .1)
    }
}
