//! One generation of curricula (Algorithm 1, steps 2-4) for a batch of `G` env copies:
//!
//! ```text
//! I_k      = [s_final, target, one-hot(k)]                       (per module k)
//! theta_b^k, state' = HyperRNN(I_k, state)                        (hyper.rs)
//! y_k, h_k' = BaseRNN_k(s_final, h_k; theta_b^k)                  (per-episode modules)
//! effect_k  = module_k.effect(y_k)    goal | initial state | memory write | context
//! c_abs     = alpha^T M',  M' = write(M, a_{t'-1}, e, a)           (memory.rs)
//! c         = [per-episode outputs in module order]
//! ```
//! A potential module's Base-RNN is not stepped here: its `theta_b` is kept and evaluated at
//! every state (from a zero hidden state) by the shaping term.
//!
//! The same function serves the rollout (plain tensors, values read back) and the outer step
//! (autodiff tensors from the generation's stored, detached inputs), so the curricula the
//! outer step differentiates are the curricula the episodes ran under.

use moc_api::backend::{Device, Tensor, TensorData, tensor2, to_vec};
use moc_api::{EnvSpec, MocError, ModuleEffect, Result};
use serde::{Deserialize, Serialize};

use super::exact::{f32_bits, f32_bits_nested};
use super::hyper::{Generator, GeneratorTape};
use super::layout::{Layout, Part};
use super::memory;
use super::params::Params;

/// What one env copy carries from outer episode to outer episode (detached values).
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct CopyState {
    /// `s_final`: final observation of the copy's last finished episode (zeros before it has
    /// finished one, like the zero initial recurrent states).
    #[serde(with = "f32_bits")]
    pub final_obs: Vec<f32>,
    /// Hyper-RNN state rows `[h^, c^, h, c]`, one per module (empty without a Hyper-RNN).
    #[serde(with = "f32_bits")]
    pub hyper: Vec<f32>,
    /// Base-RNN hidden state of each module (a potential's stays zero: it starts from zero at
    /// every state).
    #[serde(with = "f32_bits_nested")]
    pub base_h: Vec<Vec<f32>>,
    /// Memory `M`, `K * W` row-major (empty without a memory module).
    #[serde(with = "f32_bits")]
    pub memory: Vec<f32>,
    /// The previous add vector `a_{t'-1}` (`W` values; zeros before the first write).
    #[serde(with = "f32_bits")]
    pub add_prev: Vec<f32>,
}

/// The detached inputs of one generation: what the outer step recomputes it from.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct GenInput {
    /// The copy's carried state before the generation.
    pub state: CopyState,
    /// The outer episode's target task in `[-1, 1]` box coordinates (empty without
    /// conditioning).
    #[serde(with = "f32_bits")]
    pub target: Vec<f32>,
}

/// Where a generation's `theta_b` comes from.
#[derive(Clone, Copy)]
pub enum ThetaSource<'a> {
    /// The float generator ([`Generator::thetas_values`]) on these parameters; with `track`
    /// each `theta_b^k` is an autodiff leaf, whose gradient [`Generator::backward_values`]
    /// carries on to `theta_h` by hand.
    Values {
        /// The generator's parameters.
        params: &'a Params,
        /// Make `theta_b` autodiff leaves.
        track: bool,
    },
    /// burn through [`Generator::thetas`] on these parameter tensors (the autodiff reference).
    Tensors(&'a [Tensor<2>]),
}

/// The curricula of `G` generations, as tensors of the device they were computed on.
pub struct Generated {
    /// Agent context `c`, `[G, context_dim]`.
    pub context: Tensor<2>,
    /// `theta_b` of every module, `[G, P_k]`.
    pub thetas: Vec<Tensor<2>>,
    /// The same `theta_b` as values, `[G * P_k]` row-major.
    pub theta_values: Vec<Vec<f32>>,
    /// Attention `alpha` of the memory write, `[G, K]`.
    pub attention: Option<Tensor<2>>,
    /// The float generator's tape (with [`ThetaSource::Values`]).
    pub tape: Option<GeneratorTape>,
    /// Next Hyper-RNN state rows `[h^, c^, h, c]`, module-major (empty without one).
    next_hyper: Vec<f32>,
    next_base_h: Vec<Tensor<2>>,
    next_memory: Option<(Tensor<3>, Tensor<2>)>,
}

/// One generation's curricula as values (the rollout's view).
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct Curricula {
    /// The generation id ([`moc_api::EpisodePlan::tag`]).
    pub tag: u64,
    /// Agent context (goal and initial state before exploration noise).
    #[serde(with = "f32_bits")]
    pub context: Vec<f32>,
    /// `theta_b` of the potential module (empty without one).
    #[serde(with = "f32_bits")]
    pub potential: Vec<f32>,
    /// Attention of the memory write (empty without memory).
    #[serde(with = "f32_bits")]
    pub attention: Vec<f32>,
}

/// The generator's output for one generation: `theta_b` per module as tensors and values, the
/// next Hyper-RNN state rows and the float tape.
type Thetas = (
    Vec<Tensor<2>>,
    Vec<Vec<f32>>,
    Vec<f32>,
    Option<GeneratorTape>,
);

/// Runs one generation for `inputs` (one per copy), `theta_b` from `source`.
pub fn generate(
    layout: &Layout,
    generator: &Generator,
    env: &EnvSpec,
    source: ThetaSource,
    inputs: &[&GenInput],
    device: &Device,
) -> Result<Generated> {
    let g = inputs.len();
    let (rows, state_rows) = hyper_inputs(layout, generator, inputs);
    let (thetas, theta_values, next_hyper, tape) =
        run_generator(layout, generator, source, rows, state_rows, g, device);
    let x = tensor2(
        inputs
            .iter()
            .flat_map(|i| i.state.final_obs.iter().copied())
            .collect(),
        g,
        layout.obs_dim,
        device,
    );
    let mut context_parts: Vec<Tensor<2>> = vec![];
    let mut next_base_h = Vec::with_capacity(layout.n_modules());
    let (mut attention, mut next_memory) = (None, None);
    for (k, slot) in layout.slots.iter().enumerate() {
        let hidden = slot.base.shape.hidden;
        let h = tensor2(
            inputs
                .iter()
                .flat_map(|i| i.state.base_h[k].iter().copied())
                .collect(),
            g,
            hidden,
            device,
        );
        if let Part::Potential { .. } = slot.part {
            next_base_h.push(h);
            continue;
        }
        let (y, h_next) = slot.base.step(thetas[k].clone(), x.clone(), h);
        next_base_h.push(h_next);
        let (parts, writes) = module_effects(layout, k, env, &y, g)?;
        if let Part::Memory { slots, width } = slot.part {
            let (alpha, m_next, add, read) = memory_step(inputs, writes, slots, width, device);
            attention = Some(alpha);
            next_memory = Some((m_next, add));
            context_parts.push(read);
        } else {
            context_parts.push(Tensor::cat(parts, 0));
        }
    }
    let context = if context_parts.is_empty() {
        Tensor::zeros([g, 0], device)
    } else {
        Tensor::cat(context_parts, 1)
    };
    Ok(Generated {
        context,
        thetas,
        attention,
        tape,
        theta_values,
        next_hyper,
        next_base_h,
        next_memory,
    })
}

/// The Hyper-RNN's input rows `I_k = [s_final, target, one-hot(k)]` and state rows,
/// module-major (row `k * g + j` is module `k` of copy `j`).
fn hyper_inputs(
    layout: &Layout,
    generator: &Generator,
    inputs: &[&GenInput],
) -> (Vec<f32>, Vec<f32>) {
    let (g, n_mod) = (inputs.len(), layout.n_modules());
    let w = generator.state_width();
    let mut rows = Vec::with_capacity(n_mod * g * layout.input_dim());
    let mut state_rows = Vec::with_capacity(n_mod * g * w);
    for k in 0..n_mod {
        for input in inputs {
            rows.extend_from_slice(&input.state.final_obs);
            rows.extend_from_slice(&input.target);
            rows.extend((0..n_mod).map(|j| if j == k { 1.0 } else { 0.0 }));
            state_rows.extend_from_slice(&input.state.hyper[k * w..(k + 1) * w]);
        }
    }
    (rows, state_rows)
}

/// `theta_b^k, state' = HyperRNN(I_k, state)` from `source`.
fn run_generator(
    layout: &Layout,
    generator: &Generator,
    source: ThetaSource,
    rows: Vec<f32>,
    state_rows: Vec<f32>,
    g: usize,
    device: &Device,
) -> Thetas {
    match source {
        ThetaSource::Values { params, track } => {
            let (values, next, tape) = generator.thetas_values(params, &rows, &state_rows, g);
            let thetas = values
                .iter()
                .map(|v| {
                    let t = tensor2(v.clone(), g, v.len() / g, device);
                    if track { t.require_grad() } else { t }
                })
                .collect();
            (thetas, values, next, Some(tape))
        }
        ThetaSource::Tensors(p) => {
            let n_rows = layout.n_modules() * g;
            let i_rows = tensor2(rows, n_rows, layout.input_dim(), device);
            let state = generator.state_from_rows(state_rows, n_rows, device);
            let (thetas, next) = generator.thetas(p, i_rows, state, g);
            let values = thetas.iter().map(|t| to_vec(t.clone())).collect();
            let next = next.map(Generator::state_to_rows).unwrap_or_default();
            (thetas, values, next, None)
        }
    }
}

/// A memory write: erase and add vectors, `[1, W]` each.
type MemoryWrite = (Tensor<2>, Tensor<2>);

/// Module `k`'s effect for each of the `g` copies from its Base-RNN output `y`: the context
/// parts (goal, initial state, context) or the memory writes.
fn module_effects(
    layout: &Layout,
    k: usize,
    env: &EnvSpec,
    y: &Tensor<2>,
    g: usize,
) -> Result<(Vec<Tensor<2>>, Vec<MemoryWrite>)> {
    let slot = &layout.slots[k];
    let out = slot.base.shape.output;
    let mut parts = Vec::with_capacity(g);
    let mut writes = Vec::with_capacity(g);
    for j in 0..g {
        let effect = slot
            .module
            .effect(env, y.clone().slice([j..j + 1, 0..out]))
            .map_err(|e| e.context(slot.label(k)))?;
        layout.check_effect(k, &effect)?;
        match effect {
            ModuleEffect::Goal(v) | ModuleEffect::InitialState(v) | ModuleEffect::Context(v) => {
                parts.push(v.unsqueeze_dim::<2>(0))
            }
            ModuleEffect::MemoryWrite { erase, add, .. } => {
                writes.push((erase.unsqueeze_dim::<2>(0), add.unsqueeze_dim::<2>(0)))
            }
            ModuleEffect::Potential { .. } => {
                return Err(MocError::invalid(format!(
                    "{}: unexpected effect: a potential from a per-episode module",
                    slot.label(k)
                )));
            }
        }
    }
    Ok((parts, writes))
}

/// `M' = write(M, a_{t'-1}, e, a)`, `c_abs = alpha^T M'` for every copy: the attention, the
/// next memory, the add vectors and the read.
fn memory_step(
    inputs: &[&GenInput],
    writes: Vec<MemoryWrite>,
    slots: usize,
    width: usize,
    device: &Device,
) -> (Tensor<2>, Tensor<3>, Tensor<2>, Tensor<2>) {
    let g = inputs.len();
    let (erase, add): (Vec<_>, Vec<_>) = writes.into_iter().unzip();
    let (erase, add) = (Tensor::cat(erase, 0), Tensor::cat(add, 0));
    let m = Tensor::<3>::from_data(
        TensorData::new(
            inputs
                .iter()
                .flat_map(|i| i.state.memory.iter().copied())
                .collect::<Vec<f32>>(),
            [g, slots, width],
        ),
        device,
    );
    let a_prev = tensor2(
        inputs
            .iter()
            .flat_map(|i| i.state.add_prev.iter().copied())
            .collect(),
        g,
        width,
        device,
    );
    let (alpha, m_next, read) = memory::write_and_read(m, a_prev, erase, add.clone());
    (alpha, m_next, add, read)
}

impl Generated {
    /// Generation `j`'s curricula (with id `tag`) and the copy's next carried state, as values.
    pub fn values(
        &self,
        layout: &Layout,
        input: &GenInput,
        j: usize,
        tag: u64,
    ) -> (Curricula, CopyState) {
        let row = |t: &Tensor<2>| {
            let n = t.dims()[1];
            to_vec(t.clone().slice([j..j + 1, 0..n]))
        };
        let curricula = Curricula {
            tag,
            context: row(&self.context),
            potential: layout
                .potential
                .map(|k| {
                    let p = self.theta_values[k].len() / self.context.dims()[0];
                    self.theta_values[k][j * p..(j + 1) * p].to_vec()
                })
                .unwrap_or_default(),
            attention: self.attention.as_ref().map(row).unwrap_or_default(),
        };
        let g = self.context.dims()[0];
        // Module-major rows: module k's row for generation j is k * g + j.
        let flat = &self.next_hyper;
        let w = flat.len() / (layout.n_modules() * g);
        let hyper = (0..layout.n_modules())
            .flat_map(|k| flat[(k * g + j) * w..(k * g + j + 1) * w].to_vec())
            .collect();
        let (memory, add_prev) = match &self.next_memory {
            Some((m, a)) => {
                let [_, k, w] = m.dims();
                (to_vec(m.clone().slice([j..j + 1, 0..k, 0..w])), row(a))
            }
            None => (vec![], vec![]),
        };
        let next = CopyState {
            final_obs: input.state.final_obs.clone(),
            hyper,
            base_h: self.next_base_h.iter().map(row).collect(),
            memory,
            add_prev,
        };
        (curricula, next)
    }
}
