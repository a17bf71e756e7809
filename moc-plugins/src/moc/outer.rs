//! The outer step (Algorithm 1, step 6): minimise the outer objective over the generator's
//! parameters `theta_h`, on the transitions that ran under the current outer episode's
//! curricula.
//!
//! ```text
//! rows      = transitions whose Rollout::tags is a generation of this outer episode
//! c, theta  = generate(stored detached inputs of those generations; theta_h)   (autodiff)
//! c_row     = c[generation of row] + (stored context - generated context)      (its constant
//!                                                                               exploration noise)
//! F_row     = F(phi(s), phi(s'); theta_b of the potential)                     (shaping.rs)
//! r_row     = Rollout::rewards - Rollout::shaping                              (env reward)
//! J         = objective(s, a, r, s', 1 - d, c, F, ...)   e.g. the soft Bellman error of Q
//! theta_h  <- Adam(theta_h, dJ/dtheta_h)
//! ```
//! Gradients reach `theta_h` through `c` (every per-episode module and the memory read) and
//! through `F` (the potential). The recurrent states and the memory enter as the detached
//! values the generation started from (truncated BPTT of one outer episode). With
//! `outer = "first-order"` the agent's parameters are constants; `outer = "unrolled"` takes
//! `J` after a virtual agent update and differentiates through it (unrolled.rs).

use moc_api::backend::{Tensor, TensorData, tensor1, tensor2, to_vec};
use moc_api::burn::tensor::Int;
use moc_api::{Agent, LearnStats, MocError, ModuleEffect, OuterBatch, Result, Rollout};
use rand::Rng;

use super::config::OuterStep;
use super::curriculum::MocCurriculum;

/// An outer batch's rows, grouped by the generation they ran under.
pub(super) struct Grouped {
    /// Rollout indices, each generation's contiguous.
    pub(super) rows: Vec<usize>,
    /// Where each row came from in the caller's `indices`.
    pub(super) positions: Vec<usize>,
    /// Generation ids, in group order.
    pub(super) tags: Vec<u64>,
    /// Group of each row.
    pub(super) gen_of_row: Vec<usize>,
    /// Rows of each group.
    pub(super) ranges: Vec<std::ops::Range<usize>>,
}
use super::generation::{Generated, ThetaSource, generate};

/// One evaluation of the outer loss (see `loss_and_gradient_source`).
struct OuterPass {
    /// `J`.
    value: f32,
    /// A scalar whose autodiff gradient is `dJ/dtheta` (less `d_potential`'s part); `None`:
    /// nothing left for autodiff (no context).
    source: Option<Tensor<1>>,
    /// The regenerated curricula.
    generated: Generated,
    /// `dJ/dtheta_b` of the potential computed by hand, `[g * P]` (empty: none, or all in
    /// `source`).
    d_potential: Vec<f32>,
}
use super::params::gradients;

impl MocCurriculum {
    /// Indices of the transitions of `rollout` that ran under a generation of the current
    /// outer episode (an integer compare of [`Rollout::tags`]).
    pub fn eligible_transitions(&self, rollout: &Rollout) -> Result<Vec<usize>> {
        self.check_rollout(rollout)?;
        Ok(rollout
            .tags
            .iter()
            .enumerate()
            .filter(|(_, t)| self.records.contains_key(t))
            .map(|(i, _)| i)
            .collect())
    }

    pub(super) fn check_rollout(&self, r: &Rollout) -> Result<()> {
        let n = r.len();
        let ok = r.obs_dim == self.layout.obs_dim
            && r.context_dim == self.layout.context_dim
            && r.obs.len() == n * r.obs_dim
            && r.next_obs.len() == n * r.obs_dim
            && r.contexts.len() == n * r.context_dim
            && r.actions.len() == n * r.act_dim
            && [
                r.shaping.len(),
                r.tags.len(),
                r.terminated.len(),
                r.log_probs.len(),
            ]
            .iter()
            .all(|&m| m == n);
        if !ok {
            return Err(MocError::invalid(format!(
                "moc: rollout of {n} transitions with observations of {} and contexts of {} \
                 values (or ragged columns); this curriculum has observations of {} and \
                 contexts of {}",
                r.obs_dim, r.context_dim, self.layout.obs_dim, self.layout.context_dim
            )));
        }
        Ok(())
    }

    /// The rows `indices` grouped by generation: each generation's rows contiguous, so the
    /// potential of a generation is one plain matrix product over its rows.
    pub(super) fn group(&self, rollout: &Rollout, indices: &[usize]) -> Result<Grouped> {
        if indices.is_empty() {
            return Err(MocError::invalid("moc: outer loss on no transitions"));
        }
        let mut tags: Vec<u64> = vec![];
        for &i in indices {
            let tag = rollout.tags[i];
            if !self.records.contains_key(&tag) {
                return Err(MocError::invalid(format!(
                    "moc: transition {i} ran under generation {tag}, not one of this outer episode"
                )));
            }
            if !tags.contains(&tag) {
                tags.push(tag);
            }
        }
        let gen_of = |i: usize| {
            tags.iter()
                .position(|t| *t == rollout.tags[i])
                .expect("listed")
        };
        // Positions in `indices`, stably sorted by generation (the sampled order within one).
        let mut positions: Vec<usize> = (0..indices.len()).collect();
        positions.sort_by_key(|&p| gen_of(indices[p]));
        let rows: Vec<usize> = positions.iter().map(|&p| indices[p]).collect();
        let gen_of_row: Vec<usize> = rows.iter().map(|&i| gen_of(i)).collect();
        let ranges = (0..tags.len())
            .map(|j| {
                let start = gen_of_row.partition_point(|&g| g < j);
                start..gen_of_row.partition_point(|&g| g <= j)
            })
            .collect();
        Ok(Grouped {
            rows,
            positions,
            tags,
            gen_of_row,
            ranges,
        })
    }

    /// The curricula of this outer episode's generations `tags`, recomputed from their stored
    /// inputs with `theta_b` from `source`.
    pub(super) fn regenerate(&self, source: ThetaSource, tags: &[u64]) -> Result<Generated> {
        let inputs: Vec<_> = tags.iter().map(|t| &self.records[t].input).collect();
        let (layout, generator, env) = (&self.layout, &self.generator, &self.env);
        generate(layout, generator, env, source, &inputs, &self.device)
    }

    /// The outer batch of transitions `indices` of `rollout`, its curricula regenerated with
    /// `theta_b` from `source`, that generation and the rows' grouping. `F` is the
    /// differentiable tensor of [`MocCurriculum::shaping_tensor`] with `shaping_tensor`, else
    /// the float values of [`MocCurriculum::float_shaping`] (constants: the float path
    /// differentiates them by hand).
    pub(super) fn outer_batch(
        &self,
        source: ThetaSource,
        rollout: &Rollout,
        indices: &[usize],
        seed: u64,
        shaping_tensor: bool,
    ) -> Result<(OuterBatch, Generated, Grouped)> {
        let grouped = self.group(rollout, indices)?;
        let (indices, order) = (&grouped.rows[..], &grouped.tags);
        let gen_of_row: Vec<i64> = grouped.gen_of_row.iter().map(|&j| j as i64).collect();
        let g = self.regenerate(source, order)?;
        let dev = &self.device;

        let (od, ad, cd) = (rollout.obs_dim, rollout.act_dim, rollout.context_dim);
        let b = indices.len();
        let gather = |src: &[f32], w: usize| -> Vec<f32> {
            indices
                .iter()
                .flat_map(|&i| src[i * w..(i + 1) * w].iter().copied())
                .collect()
        };
        let pick = |v: &[f32]| -> Vec<f32> { indices.iter().map(|&i| v[i]).collect() };
        let obs = tensor2(gather(&rollout.obs, od), b, od, dev);
        let next_obs = tensor2(gather(&rollout.next_obs, od), b, od, dev);
        let actions = tensor2(gather(&rollout.actions, ad), b, ad, dev);
        let not_done = tensor1(
            indices
                .iter()
                .map(|&i| if rollout.terminated[i] { 0.0 } else { 1.0 })
                .collect(),
            dev,
        );
        let row_gen = Tensor::<1, Int>::from_data(TensorData::new(gen_of_row.clone(), [b]), dev);
        let context = if cd == 0 {
            Tensor::zeros([b, 0], dev)
        } else {
            // Each episode's exploration noise is a constant offset from its generation's
            // context (zero for the memory read and other contexts).
            let offsets: Vec<f32> = indices
                .iter()
                .zip(&gen_of_row)
                .flat_map(|(&i, &j)| {
                    let generated = &self.records[&order[j as usize]].context;
                    rollout.contexts[i * cd..(i + 1) * cd]
                        .iter()
                        .zip(generated)
                        .map(|(s, c)| s - c)
                        .collect::<Vec<_>>()
                })
                .collect();
            g.context.clone().select(0, row_gen) + tensor2(offsets, b, cd, dev)
        };
        let shaping = if shaping_tensor {
            self.shaping_tensor(
                &g.thetas,
                &grouped.ranges,
                obs.clone(),
                next_obs.clone(),
                not_done.clone(),
            )?
        } else {
            tensor1(self.float_shaping(&g, &grouped, rollout, None).0, dev)
        };
        // The rollout's rewards include the F the episode ran under; the target adds the
        // (differentiable) F back, so the env reward is what enters here.
        let env_rewards: Vec<f32> = indices
            .iter()
            .map(|&i| rollout.rewards[i] - rollout.shaping[i])
            .collect();
        let (advantages, returns) = if self.objective.needs_advantages() {
            let (adv, ret) = rollout.gae(self.gamma, self.config.gae_lambda);
            (
                Some(tensor1(pick(&adv), dev)),
                Some(tensor1(pick(&ret), dev)),
            )
        } else {
            (None, None)
        };
        let batch = OuterBatch {
            obs,
            actions,
            rewards: tensor1(env_rewards, dev),
            next_obs,
            not_done,
            context,
            shaping,
            old_log_probs: tensor1(pick(&rollout.log_probs), dev),
            advantages,
            returns,
            gamma: self.gamma,
            entropy_coef: self.entropy_coef,
            seed,
        };
        Ok((batch, g, grouped))
    }

    /// `F(s, s')` of the rows of `grouped` on floats (zeros without a potential module), each
    /// from its generation's potential `theta_b` (the same functions as the rollout's
    /// [`moc_api::BaseRnn::step_values`] and [`super::shaping::Shaping::term`]); with `d_f =
    /// dJ/dF` per row also `dJ/dtheta_b` of the potential, `[g * P]`, by hand:
    /// `dJ/dy(s) = dJ/dF dF/dphi(s) phi'(y(s))` (and the same at `s'`), then
    /// [`moc_api::BaseRnn::theta_gradient_values`].
    pub(super) fn float_shaping(
        &self,
        generated: &Generated,
        grouped: &Grouped,
        rollout: &Rollout,
        d_f: Option<&[f32]>,
    ) -> (Vec<f32>, Vec<f32>) {
        let (Some(k), Some(shaping)) = (self.layout.potential, self.shaping) else {
            return (vec![0.0; grouped.rows.len()], vec![]);
        };
        let base = &self.layout.slots[k].base;
        let p = base.shape.param_count();
        let theta = &generated.theta_values[k];
        let od = rollout.obs_dim;
        let mut d_theta = vec![0.0; if d_f.is_some() { theta.len() } else { 0 }];
        let (mut y, mut h) = ([0.0f32], vec![0.0; base.shape.hidden]);
        let f = (0..grouped.rows.len())
            .map(|r| {
                let (i, j) = (grouped.rows[r], grouped.gen_of_row[r]);
                let th = &theta[j * p..(j + 1) * p];
                let states = [
                    &rollout.obs[i * od..(i + 1) * od],
                    &rollout.next_obs[i * od..(i + 1) * od],
                ];
                let ys = states.map(|x| {
                    base.step_values(th, x, &[], &mut y, &mut h);
                    y[0]
                });
                let [phi_s, phi_next] = ys.map(|y| shaping.map.apply(y));
                let done = rollout.terminated[i];
                if let Some(d_f) = d_f {
                    let (ds, dn) = shaping.term_partials(phi_s, phi_next, done);
                    for ((x, y), d_phi) in states.iter().zip(ys).zip([ds, dn]) {
                        let d_y = [d_f[r] * d_phi * shaping.map.derivative(y)];
                        let d = &mut d_theta[j * p..(j + 1) * p];
                        base.theta_gradient_values(th, x, &[], &d_y, d);
                    }
                }
                shaping.term(phi_s, phi_next, done)
            })
            .collect();
        (f, d_theta)
    }

    /// The outer loss `J` on transitions `indices` (curricula from `source`), a scalar
    /// tensor whose gradient is `dJ/dtheta` of whatever `source` tracks, and the generation.
    ///
    /// With float forms of the objective and the critic ([`OuterObjective::loss_values`],
    /// [`moc_api::Critic::values`]) and `float_objective`, `J`, `dJ/dc` and `dJ/dF` come
    /// without tensors: `F` and its gradient in the potential's `theta_b` are computed by hand
    /// ([`MocCurriculum::float_shaping`], returned as the fourth value) and the tensor is the
    /// surrogate `sum(c * dJ/dc)` (`dJ/dc` a constant), whose gradient by the chain rule is
    /// the rest of `dJ/dtheta`; autodiff only runs from the source to `c`. Otherwise the
    /// tensor is `J`.
    fn loss_and_gradient_source(
        &self,
        source: ThetaSource,
        agent: &dyn Agent,
        rollout: &Rollout,
        indices: &[usize],
        seed: u64,
        float_objective: bool,
    ) -> Result<OuterPass> {
        let critic = agent.critic().ok_or_else(|| {
            MocError::invalid("moc needs an agent with a critic (Agent::critic returned None)")
        })?;
        let float = critic.values().filter(|_| float_objective);
        let (mut batch, generated, grouped) =
            self.outer_batch(source, rollout, indices, seed, float.is_none())?;
        if let Some(values) = float {
            if let Some(result) = self.objective.loss_values(&batch.values(), values) {
                let g = result?;
                let [b, cd] = batch.context.dims();
                if g.d_context.len() != b * cd || g.d_shaping.len() != b {
                    return Err(MocError::invalid(format!(
                        "moc.objective: float gradients of {} context and {} shaping values \
                         for {b} transitions with contexts of {cd}",
                        g.d_context.len(),
                        g.d_shaping.len()
                    )));
                }
                let dev = &self.device;
                let surrogate =
                    (cd > 0).then(|| (batch.context * tensor2(g.d_context, b, cd, dev)).sum());
                let (_, d_potential) =
                    self.float_shaping(&generated, &grouped, rollout, Some(&g.d_shaping));
                return Ok(OuterPass {
                    value: g.loss,
                    source: surrogate,
                    generated,
                    d_potential,
                });
            }
            // No float form of the objective: F as a differentiable tensor after all.
            batch.shaping = self.shaping_tensor(
                &generated.thetas,
                &grouped.ranges,
                batch.obs.clone(),
                batch.next_obs.clone(),
                batch.not_done.clone(),
            )?;
        }
        let loss = self.objective.loss(&batch, critic)?;
        Ok(OuterPass {
            value: to_vec(loss.clone())[0],
            source: Some(loss),
            generated,
            d_potential: vec![],
        })
    }

    /// `J` and `dJ/dtheta_h` per parameter tensor: autodiff from the float generator's
    /// `theta_b` leaves to `J` (or its surrogate), then the generator's hand-written backward
    /// ([`super::hyper::Generator::backward_values`]).
    fn loss_and_gradients(
        &self,
        agent: &dyn Agent,
        rollout: &Rollout,
        indices: &[usize],
        seed: u64,
    ) -> Result<(f32, Vec<Vec<f32>>)> {
        let source = ThetaSource::Values {
            params: &self.params,
            track: true,
        };
        let pass = self.loss_and_gradient_source(source, agent, rollout, indices, seed, true)?;
        let d_theta_h = self.theta_h_gradient(&pass.generated, pass.source, &pass.d_potential);
        Ok((pass.value, d_theta_h))
    }

    /// `dJ/dtheta_h` per parameter tensor from a float generation: autodiff of `source` (a
    /// scalar of the generation's `theta_b` leaves) to the `theta_b`, plus `d_potential`
    /// (`dJ/dtheta_b` of the potential by hand, `[g * P]`, or empty), then the generator's
    /// hand-written backward.
    pub(super) fn theta_h_gradient(
        &self,
        generated: &Generated,
        source: Option<Tensor<1>>,
        d_potential: &[f32],
    ) -> Vec<Vec<f32>> {
        let grads = source.map(|s| s.backward());
        let mut d_thetas: Vec<Vec<f32>> = generated
            .thetas
            .iter()
            .map(|t| match grads.as_ref().and_then(|g| t.grad(g)) {
                Some(d) => to_vec(d),
                None => vec![0.0; t.dims().iter().product()],
            })
            .collect();
        if let Some(k) = self.layout.potential
            && !d_potential.is_empty()
        {
            d_thetas[k]
                .iter_mut()
                .zip(d_potential)
                .for_each(|(d, h)| *d += h);
        }
        let tape = generated
            .tape
            .as_ref()
            .expect("a float generation has a tape");
        self.generator
            .backward_values(&self.params, tape, &d_thetas)
    }

    /// `F(s, s')` of the rows (grouped by generation: rows `ranges[j]` ran under generation
    /// `j`), differentiable in the potential's generated `theta_b` (zeros without a potential
    /// module).
    fn shaping_tensor(
        &self,
        thetas: &[Tensor<2>],
        ranges: &[std::ops::Range<usize>],
        obs: Tensor<2>,
        next_obs: Tensor<2>,
        not_done: Tensor<1>,
    ) -> Result<Tensor<1>> {
        let [b, od] = obs.dims();
        let (Some(k), Some(shaping)) = (self.layout.potential, self.shaping) else {
            return Ok(Tensor::zeros([b], &self.device));
        };
        let slot = &self.layout.slots[k];
        let (p, hidden) = (slot.base.shape.param_count(), slot.base.shape.hidden);
        // y(s) and y(s') of each generation's rows with its own theta_b, from a zero hidden
        // state; then [y(s) of all rows, y(s') of all rows] through the module's effect.
        let (mut y_s, mut y_next) = (vec![], vec![]);
        for (j, r) in ranges.iter().enumerate() {
            let n = r.len();
            let theta = thetas[k].clone().slice([j..j + 1, 0..p]);
            let x = Tensor::cat(
                vec![
                    obs.clone().slice([r.clone(), 0..od]),
                    next_obs.clone().slice([r.clone(), 0..od]),
                ],
                0,
            );
            let (y, _) = slot
                .base
                .step(theta, x, Tensor::zeros([2 * n, hidden], &self.device));
            let out = y.dims()[1];
            y_s.push(y.clone().slice([0..n, 0..out]));
            y_next.push(y.slice([n..2 * n, 0..out]));
        }
        y_s.extend(y_next);
        let y = Tensor::cat(y_s, 0);
        let effect = slot
            .module
            .effect(&self.env, y)
            .map_err(|e| e.context(slot.label(k)))?;
        let ModuleEffect::Potential { phi, .. } = effect else {
            self.layout.check_effect(k, &effect)?;
            unreachable!("check_effect rejects a non-potential from a potential module");
        };
        if phi.dims()[0] != 2 * b {
            return Err(MocError::invalid(format!(
                "{}: potential of {} values for {} states",
                slot.label(k),
                phi.dims()[0],
                2 * b
            )));
        }
        let phi_s = phi.clone().slice(0..b);
        let phi_next = phi.slice(b..2 * b);
        Ok(shaping.term_tensor(phi_s, phi_next, not_done))
    }

    /// The outer loss on transitions `indices` of `rollout` (no update).
    pub fn outer_loss(
        &self,
        agent: &dyn Agent,
        rollout: &Rollout,
        indices: &[usize],
        seed: u64,
    ) -> Result<f32> {
        self.check_rollout(rollout)?;
        let source = ThetaSource::Values {
            params: &self.params,
            track: false,
        };
        Ok(self
            .loss_and_gradient_source(source, agent, rollout, indices, seed, true)?
            .value)
    }

    /// [`MocCurriculum::outer_loss`] by burn all the way (the tensor Hyper-RNN, the tensor
    /// objective and `F`): the reference of the float path.
    pub fn outer_loss_by_autodiff(
        &self,
        agent: &dyn Agent,
        rollout: &Rollout,
        indices: &[usize],
        seed: u64,
    ) -> Result<f32> {
        self.check_rollout(rollout)?;
        let p = self.params.tensors(&self.device, false);
        let source = ThetaSource::Tensors(&p);
        Ok(self
            .loss_and_gradient_source(source, agent, rollout, indices, seed, false)?
            .value)
    }

    /// The gradient of the outer loss for every parameter tensor, in the order of
    /// [`MocCurriculum::parameters`] (always `Some`: a tensor no gradient reaches gets zeros;
    /// the `Option` is the autodiff reference's, where `None` means "cut from the graph").
    pub fn outer_gradients(
        &self,
        agent: &dyn Agent,
        rollout: &Rollout,
        indices: &[usize],
        seed: u64,
    ) -> Result<Vec<Option<Vec<f32>>>> {
        self.check_rollout(rollout)?;
        let (_, grads) = self.loss_and_gradients(agent, rollout, indices, seed)?;
        Ok(grads.into_iter().map(Some).collect())
    }

    /// [`MocCurriculum::outer_gradients`] by burn's autodiff all the way, through the
    /// tensor Hyper-RNN and the tensor objective (`None` where no gradient arrived): the
    /// reference the float generator and the float objective are tested against.
    pub fn outer_gradients_by_autodiff(
        &self,
        agent: &dyn Agent,
        rollout: &Rollout,
        indices: &[usize],
        seed: u64,
    ) -> Result<Vec<Option<Vec<f32>>>> {
        self.check_rollout(rollout)?;
        let p = self.params.tensors(&self.device, true);
        let pass = self.loss_and_gradient_source(
            ThetaSource::Tensors(&p),
            agent,
            rollout,
            indices,
            seed,
            false,
        )?;
        let source = pass
            .source
            .expect("the autodiff path differentiates the loss");
        Ok(gradients(&p, &source.backward()))
    }

    /// One Adam step on the outer loss of `indices`; returns the loss before the step.
    pub fn outer_update(
        &mut self,
        agent: &dyn Agent,
        rollout: &Rollout,
        indices: &[usize],
        seed: u64,
    ) -> Result<f32> {
        self.check_rollout(rollout)?;
        let (value, grads, copy_means) = match self.config.outer {
            OuterStep::FirstOrder => {
                let (value, grads) = self.loss_and_gradients(agent, rollout, indices, seed)?;
                (value, grads, vec![])
            }
            OuterStep::Unrolled => {
                self.unrolled_loss_and_gradients(agent, rollout, indices, seed)?
            }
        };
        if !value.is_finite() {
            return Err(MocError::Numeric(format!("moc outer loss is {value}")));
        }
        self.update_baselines(&copy_means);
        self.adam
            .step(self.config.outer_lr as f32, &mut self.params.values, &grads);
        Ok(value)
    }

    /// `F(s, s')` as the outer step recomputes it for `indices` (values in the order of
    /// `indices`; compare with [`Rollout::shaping`], what the episodes ran under).
    pub fn recomputed_shaping(&self, rollout: &Rollout, indices: &[usize]) -> Result<Vec<f32>> {
        self.check_rollout(rollout)?;
        let grouped = self.group(rollout, indices)?;
        let source = ThetaSource::Values {
            params: &self.params,
            track: false,
        };
        let g = self.regenerate(source, &grouped.tags)?;
        let dev = &self.device;
        let od = rollout.obs_dim;
        let rows = &grouped.rows;
        let b = rows.len();
        let gather = |src: &[f32]| -> Vec<f32> {
            rows.iter()
                .flat_map(|&i| src[i * od..(i + 1) * od].iter().copied())
                .collect()
        };
        let not_done = rows
            .iter()
            .map(|&i| if rollout.terminated[i] { 0.0 } else { 1.0 })
            .collect();
        let f = to_vec(self.shaping_tensor(
            &g.thetas,
            &grouped.ranges,
            tensor2(gather(&rollout.obs), b, od, dev),
            tensor2(gather(&rollout.next_obs), b, od, dev),
            tensor1(not_done, dev),
        )?);
        // Back to the order of `indices`.
        let mut out = vec![0.0; b];
        for (j, &p) in grouped.positions.iter().enumerate() {
            out[p] = f[j];
        }
        Ok(out)
    }

    /// The end of outer episode t' (`after_learn`): `outer_steps` Adam steps on batches of
    /// its transitions, then outer episode t' + 1 begins (every copy generates again at its
    /// next episode, from the updated parameters).
    pub(super) fn outer_episode_end(
        &mut self,
        agent: &mut dyn Agent,
        rollout: &Rollout,
    ) -> Result<LearnStats> {
        let eligible = self.eligible_transitions(rollout)?;
        let mut losses = vec![];
        if !eligible.is_empty() {
            for _ in 0..self.config.outer_steps {
                let take = self.config.outer_batch.min(eligible.len());
                let idx: Vec<usize> = (0..take)
                    .map(|_| eligible[self.rng.random_range(0..eligible.len())])
                    .collect();
                let seed = self.rng.random();
                losses.push(self.outer_update(&*agent, rollout, &idx, seed)? as f64);
            }
        }
        let mut stats = LearnStats::new();
        if !losses.is_empty() {
            stats.insert(
                "moc/outer_loss".into(),
                losses.iter().sum::<f64>() / losses.len() as f64,
            );
        }
        stats.insert("moc/outer_transitions".into(), eligible.len() as f64);
        if self.shaping.is_some() {
            // What the reward curriculum does to the task reward: F over all transitions, and
            // F and the env reward at terminations (the point maze's success).
            let mean = |v: &mut dyn Iterator<Item = f32>| {
                let (s, n) = v.fold((0.0f64, 0usize), |(s, n), x| (s + x as f64, n + 1));
                (n > 0).then(|| s / n as f64)
            };
            let ends = || (0..rollout.len()).filter(|&i| rollout.terminated[i]);
            let all = mean(&mut rollout.shaping.iter().copied());
            let f_end = mean(&mut ends().map(|i| rollout.shaping[i]));
            let r_end = mean(&mut ends().map(|i| rollout.rewards[i] - rollout.shaping[i]));
            for (key, v) in [
                ("moc/shaping_mean", all),
                ("moc/shaping_at_termination", f_end),
                ("moc/env_reward_at_termination", r_end),
            ] {
                if let Some(v) = v {
                    stats.insert(key.into(), v);
                }
            }
        }
        self.records.clear();
        for copy in &mut self.copies {
            copy.current = None;
        }
        Ok(stats)
    }
}
