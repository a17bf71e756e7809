//! The curriculum's layout, fixed when it is built: which modules, what each contributes, and
//! where its output sits in the Hyper-RNN input `I` and in the agent's context `c`.
//!
//! A module's contribution (its [`Part`]) is found by a dry run of its effect; the checks of
//! module combinations happen here, so a wrong combination is a one-line error naming the
//! module before anything runs:
//! - at most one goal, one initial-state, one potential and one memory module;
//! - a potential has exactly one output and reads every state (`BaseInput::State`);
//! - a module reading every state can only emit a potential (a per-episode context from a
//!   per-state network has no single value);
//! - a potential's `phi` is an element-wise map of `y` the rollout can evaluate with floats.
//!
//! Context `c = [outputs of the per-episode modules, in module order]` (a potential enters
//! through `F`, not through `c`). Hyper-RNN input `I = [s_final, target task, one-hot(k)]`,
//! the target in the `[-1, 1]` coordinates of its boxes.

use std::ops::Range;

use moc_api::backend::{Device, tensor2, to_vec};
use moc_api::registry::{PluginKind, is_native, typed_config};
use moc_api::{
    BaseInput, BaseRnn, BaseRnnShape, CurriculumModule, CurriculumModuleConfig, EnvSpec, MocError,
    ModuleEffect, Result, TaskSpec, TaskTarget,
};

use super::config::MocConfig;
use super::shaping::PhiMap;

/// What a module contributes to an episode.
#[derive(Clone, Copy, Debug, PartialEq)]
pub enum Part {
    /// A goal of `dim` values (applied at reset, given to the agent).
    Goal(usize),
    /// An initial state of `dim` values (applied at reset, given to the agent).
    InitialState(usize),
    /// A memory write on a `slots x width` memory; the agent gets the `width`-value read.
    Memory {
        /// `K`.
        slots: usize,
        /// `W`.
        width: usize,
    },
    /// A context vector of this width.
    Context(usize),
    /// A potential `Phi(s)`.
    Potential {
        /// How `phi` follows from `y`.
        map: PhiMap,
        /// The module's `mu` (paper shaping form).
        mu: f32,
    },
}

impl Part {
    /// Values contributed to the agent's context.
    pub fn context_width(&self) -> usize {
        match *self {
            Part::Goal(n) | Part::InitialState(n) | Part::Context(n) => n,
            Part::Memory { width, .. } => width,
            Part::Potential { .. } => 0,
        }
    }

    fn kind(&self) -> &'static str {
        match self {
            Part::Goal(_) => "goal",
            Part::InitialState(_) => "initial-state",
            Part::Memory { .. } => "memory",
            Part::Context(_) => "context",
            Part::Potential { .. } => "potential",
        }
    }
}

/// One module in its slot.
pub struct Slot {
    /// The module.
    pub module: Box<dyn CurriculumModule>,
    /// Its role (one-hot slot name).
    pub role: String,
    /// Its Base-RNN.
    pub base: BaseRnn,
    /// What it contributes.
    pub part: Part,
    /// Where its output sits in the context (empty for a potential).
    pub range: Range<usize>,
}

impl Slot {
    /// `moc.modules[k] (role)`, for errors.
    pub fn label(&self, k: usize) -> String {
        format!("moc.modules[{k}] ({})", self.role)
    }
}

/// The layout of a built curriculum.
pub struct Layout {
    /// Modules in one-hot order.
    pub slots: Vec<Slot>,
    /// Observation size.
    pub obs_dim: usize,
    /// Width of the target code in `I` (0 without conditioning).
    pub target_dim: usize,
    /// Size of the agent's context.
    pub context_dim: usize,
    /// Index of the goal, initial-state, memory and potential module.
    pub goal: Option<usize>,
    /// See `goal`.
    pub initial_state: Option<usize>,
    /// See `goal`.
    pub memory: Option<usize>,
    /// See `goal`.
    pub potential: Option<usize>,
}

/// Resolves a module table: compiled-in through typetag, native through the plugin registry.
pub fn module_config(spec: &serde_json::Value) -> Result<Box<dyn CurriculumModuleConfig>> {
    let name = moc_api::registry::type_name(spec)?;
    if is_native(PluginKind::CurriculumModule, name) {
        moc_api::native::host::native_module_config(spec)
    } else {
        typed_config::<dyn CurriculumModuleConfig>(PluginKind::CurriculumModule, spec)
    }
}

/// Probe outputs of a potential's dry run: `y[:, 0]`.
const PROBE: [f32; 5] = [-2.0, -0.5, 0.0, 0.7, 2.0];

impl Layout {
    /// Builds the modules of `config` for `env` and checks their combination.
    pub fn build(config: &MocConfig, env: &EnvSpec, device: &Device) -> Result<Self> {
        let obs_dim = env.observation.dim();
        let mut slots: Vec<Slot> = Vec::new();
        let mut at = 0;
        let (mut goal, mut initial_state, mut memory, mut potential): (
            Option<usize>,
            Option<usize>,
            Option<usize>,
            Option<usize>,
        ) = (None, None, None, None);
        for (k, spec) in config.modules.iter().enumerate() {
            let module = module_config(spec)
                .and_then(|c| c.build())
                .map_err(|e| e.context(format!("moc.modules[{k}]")))?;
            let role = module.role().to_string();
            let label = format!("moc.modules[{k}] ({role})");
            if let Some(j) = slots.iter().position(|s| s.role == role) {
                return Err(MocError::invalid(format!(
                    "{label}: role `{role}` appears twice (also moc.modules[{j}])"
                )));
            }
            let shape = module.shape(env).map_err(|e| e.context(label.clone()))?;
            if shape.input != obs_dim {
                return Err(MocError::invalid(format!(
                    "{label}: Base-RNN input {} must equal the observation size {obs_dim}",
                    shape.input
                )));
            }
            if shape.hidden == 0 || shape.output == 0 {
                return Err(MocError::invalid(format!(
                    "{label}: Base-RNN hidden and output sizes must be positive, got {shape:?}"
                )));
            }
            let part =
                dry_run(&*module, shape, env, device).map_err(|e| e.context(label.clone()))?;
            let unique = match part {
                Part::Goal(_) => Some(&mut goal),
                Part::InitialState(_) => Some(&mut initial_state),
                Part::Memory { .. } => Some(&mut memory),
                Part::Potential { .. } => Some(&mut potential),
                Part::Context(_) => None, // any number of context modules
            };
            if let Some(first) = unique {
                if let Some(j) = *first {
                    return Err(MocError::invalid(format!(
                        "{label}: a second {} module (moc.modules[{j}] ({}) is one already)",
                        part.kind(),
                        slots[j].role.as_str()
                    )));
                }
                *first = Some(k);
            }
            let width = part.context_width();
            slots.push(Slot {
                module,
                role,
                base: BaseRnn::new(shape),
                part,
                range: at..at + width,
            });
            at += width;
        }
        let target_dim = if config.condition_on_target {
            env.goal.as_ref().map_or(0, |b| b.dim())
                + env.initial_state.as_ref().map_or(0, |b| b.dim())
        } else {
            0
        };
        let layout = Self {
            slots,
            obs_dim,
            target_dim,
            context_dim: at,
            goal,
            initial_state,
            memory,
            potential,
        };
        layout.check_fillers(config, env)?;
        Ok(layout)
    }

    /// The options that fill a part no module sets must not meet a module that sets it.
    fn check_fillers(&self, config: &MocConfig, env: &EnvSpec) -> Result<()> {
        let taken = |k: Option<usize>, field: &str| match k {
            Some(k) => Err(MocError::invalid(format!(
                "moc.{field}: {} already sets it (the option fills a part no module sets)",
                self.slots[k].label(k)
            ))),
            None => Ok(()),
        };
        if config.random_goal {
            taken(self.goal, "random_goal")?;
            TaskTarget::Goal
                .space(env)
                .map_err(|e| e.context("moc.random_goal"))?;
        }
        if config.random_initial_state {
            taken(self.initial_state, "random_initial_state")?;
            TaskTarget::InitialState
                .space(env)
                .map_err(|e| e.context("moc.random_initial_state"))?;
        }
        if let Some(fixed) = &config.fixed_initial_state {
            taken(self.initial_state, "fixed_initial_state")?;
            TaskTarget::InitialState
                .space(env)?
                .check("moc.fixed_initial_state", fixed)?;
        }
        Ok(())
    }

    /// Number of modules (the one-hot width).
    pub fn n_modules(&self) -> usize {
        self.slots.len()
    }

    /// Width of the Hyper-RNN input `I = [s_final, target, one-hot]`.
    pub fn input_dim(&self) -> usize {
        self.obs_dim + self.target_dim + self.n_modules()
    }

    /// The target task in `[-1, 1]` box coordinates (goal, then initial state), as `I` carries
    /// it; empty without conditioning. A part the env can set must be present.
    pub fn encode_target(&self, env: &EnvSpec, target: &TaskSpec) -> Result<Vec<f32>> {
        let mut code = Vec::with_capacity(self.target_dim);
        if self.target_dim == 0 {
            return Ok(code);
        }
        for (space, part, name) in [
            (&env.goal, &target.goal, "goal"),
            (&env.initial_state, &target.initial_state, "initial_state"),
        ] {
            if let Some(space) = space {
                let v = part.as_ref().ok_or_else(|| {
                    MocError::invalid(format!(
                        "moc: the target task has no {name}, but the env can set one (the \
                         trainer passes a task of the env's own distribution)"
                    ))
                })?;
                space.check(&format!("target.{name}"), v)?;
                code.extend(space.to_unit(v));
            }
        }
        Ok(code)
    }

    /// Checks a generated effect of module `k` against its dry-run part: the same kind and
    /// the same sizes (a plugin changing its mind is an error, never a zero).
    pub fn check_effect(&self, k: usize, effect: &ModuleEffect) -> Result<()> {
        let slot = &self.slots[k];
        let got = match effect {
            ModuleEffect::Goal(g) => Part::Goal(g.dims()[0]),
            ModuleEffect::InitialState(s) => Part::InitialState(s.dims()[0]),
            ModuleEffect::Context(c) => Part::Context(c.dims()[0]),
            ModuleEffect::MemoryWrite { slots, erase, add } => {
                if erase.dims() != add.dims() {
                    return Err(MocError::invalid(format!(
                        "{}: erase and add vectors differ in length",
                        slot.label(k)
                    )));
                }
                Part::Memory {
                    slots: *slots,
                    width: erase.dims()[0],
                }
            }
            ModuleEffect::Potential { .. } => slot.part,
        };
        let same = match (got, slot.part) {
            (Part::Potential { .. }, Part::Potential { .. }) => true,
            (a, b) => a == b,
        };
        if !same {
            return Err(MocError::invalid(format!(
                "{}: unexpected effect: built as a {} ({:?}), now returns a {} ({got:?})",
                slot.label(k),
                slot.part.kind(),
                slot.part,
                got.kind()
            )));
        }
        Ok(())
    }
}

/// What a module contributes, from its effect on zero outputs (and, for a potential, on probe
/// outputs), with the per-kind checks.
fn dry_run(
    module: &dyn CurriculumModule,
    shape: BaseRnnShape,
    env: &EnvSpec,
    device: &Device,
) -> Result<Part> {
    let rows = match module.input() {
        BaseInput::LastFinalObservation => 1,
        BaseInput::State => PROBE.len(),
    };
    let mut y = vec![0.0; rows * shape.output];
    if module.input() == BaseInput::State {
        for (r, p) in PROBE.iter().enumerate() {
            y[r * shape.output] = *p;
        }
    }
    let effect = module.effect(env, tensor2(y.clone(), rows, shape.output, device))?;
    let box_dim = |t: TaskTarget| t.space(env).map(|s| s.dim());
    let part = match effect {
        ModuleEffect::Goal(g) => {
            let want = box_dim(TaskTarget::Goal)?;
            check_len("goal", g.dims()[0], want)?;
            Part::Goal(want)
        }
        ModuleEffect::InitialState(s) => {
            let want = box_dim(TaskTarget::InitialState)?;
            check_len("initial state", s.dims()[0], want)?;
            Part::InitialState(want)
        }
        ModuleEffect::Context(c) => Part::Context(c.dims()[0]),
        ModuleEffect::MemoryWrite { slots, erase, add } => {
            let width = erase.dims()[0];
            if slots == 0 || width == 0 || add.dims()[0] != width {
                return Err(MocError::invalid(format!(
                    "memory of {slots} x {width} with an add vector of {} values: slots and \
                     width must be positive and the vectors equally long",
                    add.dims()[0]
                )));
            }
            Part::Memory { slots, width }
        }
        ModuleEffect::Potential { phi, mu } => {
            if module.input() != BaseInput::State {
                return Err(MocError::invalid(
                    "a potential must read every state (input = state), not the last final state",
                ));
            }
            if shape.output != 1 {
                return Err(MocError::invalid(format!(
                    "a potential has exactly one output, this module declares {}",
                    shape.output
                )));
            }
            if !mu.is_finite() {
                return Err(MocError::invalid(format!("potential mu is {mu}")));
            }
            let phi = to_vec(phi);
            let map = PhiMap::identify(&PROBE, &phi).ok_or_else(|| {
                MocError::invalid(
                    "the potential's phi must be y, tanh(y) or sigmoid(y) of its Base-RNN output \
                     y, one value per state (the rollout evaluates it with plain floats)",
                )
            })?;
            Part::Potential { map, mu }
        }
    };
    if module.input() == BaseInput::State && !matches!(part, Part::Potential { .. }) {
        return Err(MocError::invalid(format!(
            "a module reading every state (input = state) can only emit a potential, not a \
             per-episode {}",
            part.kind()
        )));
    }
    Ok(part)
}

fn check_len(what: &str, got: usize, want: usize) -> Result<()> {
    if got != want {
        return Err(MocError::invalid(format!(
            "the {what} has {got} values, the env's box {want}"
        )));
    }
    Ok(())
}
