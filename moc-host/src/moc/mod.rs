//! The `moc` curriculum: Algorithm 1 of "Learning Multi-Objective Curricula for Robotic Policy
//! Learning" (Kang et al., CoRL 2022), as this project implements it.
//!
//! Per outer episode t' (one agent update = T_inner env steps per copy):
//! 1. the Hyper-RNN reads `I = [s_final, one-hot(role)]` for every module and env copy and
//!    emits each module's Base-RNN parameters `theta_b`;
//! 2. each Base-RNN (weights = `theta_b`, none of its own) turns the last final state into its
//!    curriculum: initial state, subgoal, memory write, or a potential `Phi(s)`;
//! 3. the inner loop trains the agent under these curricula (reset with `s0` and `g`, reward
//!    `r + F`, context `c = [g, s0, c_abs, ...]`);
//! 4. the outer step minimises the outer objective (default: the paper's Bellman error of
//!    `Q(s, a, c)`) over `theta_h`, recomputing the curricula with autodiff from the stored
//!    inputs, so the gradient reaches `theta_h` through `c` and `F`.
//!
//! Ablations are configs: `modules` picks the modules (memory only, no memory, subgoal only),
//! `hyper_rnn = false` gives independent curricula (each module owns trainable Base-RNN
//! parameters), `random_goal` / `random_initial_state` / `fixed_initial_state` fill a part no
//! module sets.

pub mod hyper;
pub mod memory;

use burn::optim::{AdamConfig, GradientsParams, ModuleOptimizer};
use burn::tensor::activation::sigmoid;
use burn::tensor::{Int, TensorData};
use moc_api::backend::{Device, Param, Tensor, device, tensor1, tensor2, to_vec};
use moc_api::registry::{PluginKind, is_native, typed_config};
use moc_api::{
    Agent, BaseInput, BaseRnnShape, BoxSpace, Curriculum, CurriculumConfig, CurriculumInit,
    CurriculumModule, CurriculumModuleConfig, EnvSpec, EpisodeOutcome, EpisodePlan, LearnStats,
    MocError, ModuleEffect, ObjectiveConfig, OuterBatch, OuterObjective, Result, Rollout, TaskSpec,
};
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;
use serde::{Deserialize, Serialize};

use hyper::{HyperRnn, HyperSizes, HyperState, IndependentParams};

/// Config of the `moc` curriculum.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct MocConfig {
    /// Curriculum modules (tables with `type`), one one-hot slot each, in this order.
    pub modules: Vec<serde_json::Value>,
    /// Outer objective (`bellman` or `ppo-loss`, or any registered objective).
    pub objective: serde_json::Value,
    /// Generate Base-RNN weights with the shared Hyper-RNN (false: independent curricula).
    pub hyper_rnn: bool,
    /// Hyper cell hidden size.
    pub hyper_hidden: usize,
    /// Main cell hidden size (the size of `z`).
    pub hidden: usize,
    /// Embedding size of the weight-scaling vectors.
    pub embedding: usize,
    /// Scale of the initial generated weights.
    pub head_scale: f32,
    /// Adam learning rate of the outer step.
    pub outer_lr: f64,
    /// Transitions per outer step (sampled from the last inner loop).
    pub outer_batch: usize,
    /// Outer steps after each agent update.
    pub outer_steps: usize,
    /// GAE lambda for the advantages handed to PPO-style objectives.
    pub gae_lambda: f32,
    /// Weight `w` of the shaping term, `F = w * sigmoid(mu Phi(s') - Phi(s))`, in `[0, w]`
    /// within `[0, 1]`; default (`None`) `1 - gamma`. A bonus of about `w / 2` arrives at every
    /// step and is worth `w / (2 (1 - gamma))` to an agent that bootstraps through time limits,
    /// so a larger `w` outweighs a sparse terminal reward and teaches the agent not to finish
    /// (measured on point-maze, gamma 0.9995: success 0.0 with `w = 1`, 0.1 with `w = 0.005`,
    /// against 0.95 for plain PPO). `1 - gamma` keeps that worth below 1/2.
    pub shaping_weight: Option<f32>,
    /// Gaussian exploration noise on generated goals and initial states, per episode, as a
    /// standard deviation in the box's `[-1, 1]` coordinates (0: the paper's deterministic
    /// curricula). The agent's context carries the noisy point it actually gets.
    pub exploration_noise: f32,
    /// When no module sets the goal: uniform goals instead of the env's distribution.
    pub random_goal: bool,
    /// When no module sets the initial state: uniform initial states.
    pub random_initial_state: bool,
    /// When no module sets the initial state: this one.
    pub fixed_initial_state: Option<Vec<f32>>,
    /// Start from the Hyper-RNN and memory saved by another run (`save_to` of that run).
    pub pretrained: Option<String>,
    /// Save the Hyper-RNN and memory here after every outer step (atomic write); the file
    /// name carries the run id (`CurriculumInit::run_path`: `hyper.json` ->
    /// `hyper.RUN_ID.json`, or `{run}` replaced).
    pub save_to: Option<String>,
}

impl Default for MocConfig {
    fn default() -> Self {
        Self {
            modules: [
                "subgoal",
                "initial-state",
                "reward-shaping",
                "abstract-memory",
            ]
            .iter()
            .map(|t| serde_json::json!({ "type": t }))
            .collect(),
            objective: serde_json::json!({ "type": "bellman" }),
            hyper_rnn: true,
            hyper_hidden: 16,
            hidden: 32,
            embedding: 8,
            head_scale: 0.5,
            outer_lr: 1e-3,
            outer_batch: 256,
            outer_steps: 1,
            gae_lambda: 0.95,
            shaping_weight: None,
            exploration_noise: 0.2,
            random_goal: false,
            random_initial_state: false,
            fixed_initial_state: None,
            pretrained: None,
            save_to: None,
        }
    }
}

impl MocConfig {
    /// Range checks of the numeric fields (at build time, so a manifest fails before it runs).
    fn validate(&self) -> Result<()> {
        let bad = |field: &str, want: &str, got: String| {
            Err(MocError::invalid(format!(
                "moc.{field}: must be {want}, got {got}"
            )))
        };
        for (field, v) in [
            ("hyper_hidden", self.hyper_hidden),
            ("hidden", self.hidden),
            ("embedding", self.embedding),
            ("outer_batch", self.outer_batch),
        ] {
            if v == 0 {
                return bad(field, "at least 1", v.to_string());
            }
        }
        if !(self.outer_lr.is_finite() && self.outer_lr > 0.0) {
            return bad("outer_lr", "a positive number", self.outer_lr.to_string());
        }
        if !(self.head_scale.is_finite() && self.head_scale > 0.0) {
            return bad(
                "head_scale",
                "a positive number",
                self.head_scale.to_string(),
            );
        }
        if !(0.0..=1.0).contains(&self.gae_lambda) {
            return bad("gae_lambda", "in [0, 1]", self.gae_lambda.to_string());
        }
        if !(self.exploration_noise.is_finite() && self.exploration_noise >= 0.0) {
            let got = self.exploration_noise.to_string();
            return bad("exploration_noise", "a non-negative number", got);
        }
        Ok(())
    }
}

#[typetag::serde(name = "moc")]
impl CurriculumConfig for MocConfig {
    fn build(&self, init: &CurriculumInit) -> Result<Box<dyn Curriculum>> {
        Ok(Box::new(MocCurriculum::new(self.clone(), init)?))
    }
}

moc_api::register_plugin!(
    Curriculum,
    "moc",
    MocConfig,
    "MOC: Hyper-RNN-generated multi-objective curricula with abstract memory (Kang et al. 2022)"
);

/// Resolves a module table: compiled-in through typetag, native through the plugin registry.
pub fn module_config(spec: &serde_json::Value) -> Result<Box<dyn CurriculumModuleConfig>> {
    let name = moc_api::registry::type_name(spec)?;
    if is_native(PluginKind::CurriculumModule, name) {
        moc_api::native::host::native_module_config(spec)
    } else {
        typed_config::<dyn CurriculumModuleConfig>(PluginKind::CurriculumModule, spec)
    }
}

/// What a module contributes, found by a dry run at build time.
#[derive(Clone, Copy, Debug, PartialEq)]
enum Part {
    Goal,
    InitialState,
    Memory { slots: usize, width: usize },
    Context(usize),
    Potential,
}

impl Part {
    /// How many context values the part contributes (a potential contributes none: it enters
    /// through the shaping term).
    fn context_width(&self, env: &EnvSpec) -> usize {
        match self {
            Part::Goal => env.goal.as_ref().map_or(0, |g| g.dim()),
            Part::InitialState => env.initial_state.as_ref().map_or(0, |g| g.dim()),
            Part::Memory { width, .. } => *width,
            Part::Context(n) => *n,
            Part::Potential => 0,
        }
    }
}

enum Generator {
    Hyper(Box<HyperRnn>),
    Independent(IndependentParams),
}

/// Inputs of one generation, all detached: the state carried between outer episodes.
#[derive(Clone)]
struct GenState {
    final_obs: Vec<Vec<f32>>,
    hyper: HyperState,
    base_h: Vec<Tensor<2>>,
    memory: Vec<Tensor<2>>,
    a_prev: Vec<Tensor<1>>,
}

/// One generation (differentiable in the generator's parameters).
struct Generation {
    thetas: Vec<Tensor<2>>,
    context: Tensor<2>,
    goals: Option<Tensor<2>>,
    inits: Option<Tensor<2>>,
    next: GenState,
}

/// The curricula of the current outer episode, as plain values.
#[derive(Clone, Debug, Default, Serialize, Deserialize)]
struct Current {
    context: Vec<Vec<f32>>,
    goals: Option<Vec<Vec<f32>>>,
    inits: Option<Vec<Vec<f32>>>,
    potential_theta: Option<Vec<Vec<f32>>>,
}

/// The `moc` curriculum.
pub struct MocCurriculum {
    config: MocConfig,
    env: EnvSpec,
    n_envs: usize,
    gamma: f32,
    modules: Vec<Box<dyn CurriculumModule>>,
    shapes: Vec<BaseRnnShape>,
    parts: Vec<Part>,
    context_dim: usize,
    objective: Box<dyn OuterObjective>,
    generator: Option<Generator>,
    optimizer: ModuleOptimizer,
    /// Inputs of the current generation (what the outer loss recomputes from).
    input: GenState,
    /// State after the current generation; `end_episode` records final states here.
    carried: GenState,
    current: Current,
    rng: ChaCha8Rng,
    device: Device,
    outer_updates: u64,
    shaping_weight: f32,
    /// Contexts handed out per copy since the last generation (with their noise).
    issued: Vec<Vec<Vec<f32>>>,
    /// Tasks of each copy the env rejected in a row (they widen the exploration noise).
    rejections: Vec<u32>,
}

/// A batched Base-RNN step with per-row weights: `theta [B, P]`, `x [B, in]`, `h [B, hid]`.
pub fn batched_base_step(
    theta: Tensor<2>,
    shape: BaseRnnShape,
    x: Tensor<2>,
    h: Tensor<2>,
) -> (Tensor<2>, Tensor<2>) {
    let b = theta.dims()[0];
    let (i, hd, o) = (shape.input, shape.hidden, shape.output);
    let mut at = 0;
    let mut take = |len: usize| {
        let t = theta.clone().slice([0..b, at..at + len]);
        at += len;
        t
    };
    let w_x = take(i * hd).reshape([b, i, hd]);
    let w_h = take(hd * hd).reshape([b, hd, hd]);
    let bias = take(hd);
    let w_o = take(hd * o).reshape([b, hd, o]);
    let b_o = take(o);
    let pre = x.unsqueeze_dim::<3>(1).matmul(w_x).reshape([b, hd])
        + h.unsqueeze_dim::<3>(1).matmul(w_h).reshape([b, hd])
        + bias;
    let h_next = pre.tanh();
    let y = h_next
        .clone()
        .unsqueeze_dim::<3>(1)
        .matmul(w_o)
        .reshape([b, o])
        + b_o;
    (y, h_next)
}

/// `Phi(s)` of one state with plain floats (the rollout's hot path: no tensors), `h0 = 0`.
fn plain_potential_output(theta: &[f32], shape: BaseRnnShape, s: &[f32]) -> f32 {
    let (i, hd) = (shape.input, shape.hidden);
    let w_x = &theta[..i * hd];
    let bias = &theta[i * hd + hd * hd..i * hd + hd * hd + hd];
    let w_o = &theta[i * hd + hd * hd + hd..i * hd + hd * hd + hd + hd];
    let b_o = theta[i * hd + hd * hd + hd + hd];
    let mut y = b_o;
    for j in 0..hd {
        let mut pre = bias[j];
        for (k, sk) in s.iter().enumerate().take(i) {
            pre += sk * w_x[k * hd + j];
        }
        y += pre.tanh() * w_o[j];
    }
    y
}

impl MocCurriculum {
    /// Builds the curriculum: resolves modules and objective, assigns one-hot slots, and
    /// generates the first curricula.
    pub fn new(config: MocConfig, init: &CurriculumInit) -> Result<Self> {
        config.validate()?;
        // Every run of a sweep saves to its own file.
        let config = MocConfig {
            save_to: config.save_to.map(|p| init.run_path(&p)),
            ..config
        };
        let env = init.env.clone();
        let n_envs = init.n_envs.max(1);
        if config.modules.is_empty() {
            return Err(MocError::invalid(
                "moc.modules: at least one curriculum module is needed",
            ));
        }
        let mut modules = Vec::new();
        for (i, spec) in config.modules.iter().enumerate() {
            let m = module_config(spec)
                .and_then(|c| c.build())
                .map_err(|e| e.context(format!("moc.modules[{i}]")))?;
            modules.push(m);
        }
        let mut roles: Vec<&str> = modules.iter().map(|m| m.role()).collect();
        roles.sort();
        if let Some(w) = roles.windows(2).find(|w| w[0] == w[1]) {
            return Err(MocError::invalid(format!(
                "moc.modules: role `{}` appears twice",
                w[0]
            )));
        }
        let obs_dim = env.observation.dim();
        let mut shapes = Vec::new();
        for (i, m) in modules.iter().enumerate() {
            let s = m
                .shape(&env)
                .map_err(|e| e.context(format!("moc.modules[{i}] ({})", m.role())))?;
            if s.input != obs_dim {
                return Err(MocError::invalid(format!(
                    "moc.modules[{i}] ({}): Base-RNN input {} must equal the observation size {obs_dim}",
                    m.role(),
                    s.input
                )));
            }
            shapes.push(s);
        }
        let shaping_weight = config
            .shaping_weight
            .unwrap_or((1.0 - init.gamma).clamp(0.0, 1.0));
        if !(0.0..=1.0).contains(&shaping_weight) {
            return Err(MocError::invalid(format!(
                "moc.shaping_weight: {shaping_weight} is outside [0, 1]"
            )));
        }
        let objective =
            typed_config::<dyn ObjectiveConfig>(PluginKind::Objective, &config.objective)
                .map_err(|e| e.context("moc.objective"))?
                .build()?;
        if let Some(fixed) = &config.fixed_initial_state {
            moc_api::TaskTarget::InitialState
                .space(&env)?
                .check("moc.fixed_initial_state", fixed)?;
        }
        let device = device();
        let mut rng = ChaCha8Rng::seed_from_u64(init.seed ^ 0x4d4f43);
        let counts: Vec<usize> = shapes.iter().map(|s| s.param_count()).collect();
        let n_mod = modules.len();
        let generator = if config.hyper_rnn {
            Generator::Hyper(Box::new(HyperRnn::new(
                &mut rng,
                HyperSizes {
                    input: obs_dim + n_mod,
                    hyper_hidden: config.hyper_hidden,
                    hidden: config.hidden,
                    embedding: config.embedding,
                    head_scale: config.head_scale,
                },
                &counts,
                &device,
            )))
        } else {
            Generator::Independent(IndependentParams::new(
                &mut rng,
                &counts,
                config.head_scale / (config.hidden as f32).sqrt(),
                &device,
            ))
        };
        // Dry run to learn each module's effect kind (and so the context layout).
        let dry_parts = Self::dry_parts(&modules, &shapes, &env, &device)?;
        let context_dim = dry_parts.iter().map(|p| p.context_width(&env)).sum();
        let count = |want: fn(&Part) -> bool| dry_parts.iter().filter(|p| want(p)).count();
        let goals = count(|p| *p == Part::Goal);
        let inits = count(|p| *p == Part::InitialState);
        let potentials = count(|p| *p == Part::Potential);
        if goals > 1 || inits > 1 || potentials > 1 {
            return Err(MocError::invalid(
                "moc.modules: at most one goal, one initial-state and one potential module",
            ));
        }
        let carried = GenState {
            final_obs: vec![vec![0.0; obs_dim]; n_envs],
            hyper: HyperState::zeros(n_mod * n_envs, config.hyper_hidden, config.hidden, &device),
            base_h: shapes
                .iter()
                .map(|s| Tensor::zeros([n_envs, s.hidden], &device))
                .collect(),
            memory: dry_parts
                .iter()
                .find_map(|p| match p {
                    Part::Memory { slots, width } => Some((*slots, *width)),
                    _ => None,
                })
                .map(|(k, w)| {
                    (0..n_envs)
                        .map(|_| Tensor::zeros([k, w], &device))
                        .collect()
                })
                .unwrap_or_default(),
            a_prev: dry_parts
                .iter()
                .find_map(|p| match p {
                    Part::Memory { width, .. } => Some(*width),
                    _ => None,
                })
                .map(|w| (0..n_envs).map(|_| Tensor::zeros([w], &device)).collect())
                .unwrap_or_default(),
        };
        let mut me = Self {
            optimizer: AdamConfig::new().init(),
            config,
            env,
            n_envs,
            gamma: init.gamma,
            modules,
            shapes,
            parts: dry_parts,
            context_dim,
            objective,
            generator: Some(generator),
            input: carried.clone(),
            carried,
            current: Current::default(),
            rng,
            device,
            outer_updates: 0,
            shaping_weight,
            issued: vec![vec![]; n_envs],
            rejections: vec![0; n_envs],
        };
        if let Some(path) = me.config.pretrained.clone() {
            let text = std::fs::read_to_string(&path)
                .map_err(|e| MocError::Io(format!("moc.pretrained: {path}: {e}")))?;
            let state: serde_json::Value = serde_json::from_str(&text)
                .map_err(|e| MocError::invalid(format!("moc.pretrained: {path}: {e}")))?;
            me.load_params_and_memory(&state)
                .map_err(|e| e.context(format!("moc.pretrained: {path}")))?;
        }
        me.regenerate()?;
        Ok(me)
    }

    fn dry_parts(
        modules: &[Box<dyn CurriculumModule>],
        shapes: &[BaseRnnShape],
        env: &EnvSpec,
        device: &Device,
    ) -> Result<Vec<Part>> {
        modules
            .iter()
            .zip(shapes)
            .map(|(m, s)| {
                let rows = if m.input() == BaseInput::State { 2 } else { 1 };
                let y = Tensor::zeros([rows, s.output], device);
                Ok(match m.effect(env, y)? {
                    ModuleEffect::Goal(_) => Part::Goal,
                    ModuleEffect::InitialState(_) => Part::InitialState,
                    ModuleEffect::MemoryWrite { slots, erase, .. } => Part::Memory {
                        slots,
                        width: erase.dims()[0],
                    },
                    ModuleEffect::Context(c) => Part::Context(c.dims()[0]),
                    ModuleEffect::Potential { .. } => Part::Potential,
                })
            })
            .collect()
    }

    /// Every module's `theta_b` for every copy, `[n_envs, P_k]`, plus the next hyper state.
    fn thetas(&self, state: &GenState) -> (Vec<Tensor<2>>, HyperState) {
        let n = self.n_envs;
        let n_mod = self.modules.len();
        match self.generator.as_ref().expect("generator present") {
            Generator::Hyper(h) => {
                let obs_dim = self.env.observation.dim();
                let mut rows = Vec::with_capacity(n_mod * n * (obs_dim + n_mod));
                for k in 0..n_mod {
                    for e in 0..n {
                        rows.extend_from_slice(&state.final_obs[e]);
                        rows.extend((0..n_mod).map(|j| if j == k { 1.0 } else { 0.0 }));
                    }
                }
                let input = tensor2(rows, n_mod * n, obs_dim + n_mod, &self.device);
                let (z, next) = h.step(input, &state.hyper);
                let d = z.dims()[1];
                let thetas = (0..n_mod)
                    .map(|k| h.head(k, z.clone().slice([k * n..(k + 1) * n, 0..d])))
                    .collect();
                (thetas, next)
            }
            Generator::Independent(p) => (
                (0..n_mod).map(|k| p.theta(k, n, &self.device)).collect(),
                state.hyper.clone(),
            ),
        }
    }

    fn generate(&self, state: &GenState) -> Result<Generation> {
        let n = self.n_envs;
        let (thetas, hyper_next) = self.thetas(state);
        let obs_dim = self.env.observation.dim();
        let x = tensor2(
            state.final_obs.iter().flatten().copied().collect(),
            n,
            obs_dim,
            &self.device,
        );
        let mut context_parts: Vec<Tensor<2>> = Vec::new();
        let (mut goals, mut inits) = (None, None);
        let mut base_h = state.base_h.clone();
        let (mut memory, mut a_prev) = (state.memory.clone(), state.a_prev.clone());
        for (k, m) in self.modules.iter().enumerate() {
            if m.input() == BaseInput::State {
                continue;
            }
            let (y, h_next) = batched_base_step(
                thetas[k].clone(),
                self.shapes[k],
                x.clone(),
                state.base_h[k].clone(),
            );
            base_h[k] = h_next.detach();
            let o = self.shapes[k].output;
            let mut rows = Vec::with_capacity(n);
            for e in 0..n {
                let y_e = y.clone().slice([e..e + 1, 0..o]);
                let effect = m.effect(&self.env, y_e)?;
                let row = match effect {
                    ModuleEffect::Goal(g)
                    | ModuleEffect::InitialState(g)
                    | ModuleEffect::Context(g) => g,
                    ModuleEffect::MemoryWrite { erase, add, .. } => {
                        let (_, new_m, read) = memory::write_and_read(
                            state.memory[e].clone(),
                            state.a_prev[e].clone(),
                            erase,
                            add.clone(),
                        );
                        memory[e] = new_m.detach();
                        a_prev[e] = add.detach();
                        read
                    }
                    ModuleEffect::Potential { .. } => {
                        return Err(MocError::invalid(format!(
                            "module `{}` returns a potential but reads the last final state",
                            m.role()
                        )));
                    }
                };
                rows.push(row.unsqueeze_dim::<2>(0));
            }
            let stacked = Tensor::cat(rows, 0);
            match self.parts[k] {
                Part::Goal => goals = Some(stacked.clone()),
                Part::InitialState => inits = Some(stacked.clone()),
                _ => {}
            }
            context_parts.push(stacked);
        }
        let context = if context_parts.is_empty() {
            Tensor::zeros([n, 0], &self.device)
        } else {
            Tensor::cat(context_parts, 1)
        };
        Ok(Generation {
            thetas,
            context,
            goals,
            inits,
            next: GenState {
                final_obs: state.final_obs.clone(),
                hyper: hyper_next.detached(),
                base_h,
                memory,
                a_prev,
            },
        })
    }

    fn rows(t: Tensor<2>) -> Vec<Vec<f32>> {
        let [r, c] = t.dims();
        let v = to_vec(t);
        if c == 0 {
            return vec![vec![]; r];
        }
        v.chunks(c).map(|x| x.to_vec()).collect()
    }

    /// Where each per-episode module's output sits in the context.
    fn context_ranges(&self) -> Vec<(Part, std::ops::Range<usize>)> {
        let mut at = 0;
        let mut out = vec![];
        for (k, part) in self.parts.iter().enumerate() {
            if self.modules[k].input() == BaseInput::State {
                continue;
            }
            let width = part.context_width(&self.env);
            out.push((*part, at..at + width));
            at += width;
        }
        out
    }

    /// `point` moved by Gaussian noise of std `exploration_noise` in `[-1, 1]` box coordinates,
    /// widened by every task of copy `e` the env rejected in a row (e.g. inside a wall).
    fn explore(&mut self, e: usize, point: &[f32], space: &BoxSpace) -> Vec<f32> {
        let streak = self.rejections[e] as f32;
        let sigma = if self.config.exploration_noise > 0.0 {
            self.config.exploration_noise * (1.0 + streak)
        } else {
            0.2 * streak
        };
        if sigma <= 0.0 {
            return point.to_vec();
        }
        let u: Vec<f32> = space
            .to_unit(point)
            .iter()
            .map(|u| {
                // Box-Muller from the curriculum's own RNG.
                let (a, b): (f32, f32) = (self.rng.random(), self.rng.random());
                let z = (-2.0 * (1.0 - a).ln()).sqrt() * (std::f32::consts::TAU * b).cos();
                (u + sigma * z).clamp(-1.0, 1.0)
            })
            .collect();
        space.clip(&space.from_unit(&u))
    }

    fn potential_index(&self) -> Option<usize> {
        self.parts.iter().position(|p| *p == Part::Potential)
    }

    /// Generates the curricula of the next outer episode from the carried state.
    fn regenerate(&mut self) -> Result<()> {
        let g = self.generate(&self.carried)?;
        let clip = |rows: Vec<Vec<f32>>, space: &Option<BoxSpace>| {
            let space = space.as_ref().expect("module part implies a space");
            rows.into_iter().map(|r| space.clip(&r)).collect::<Vec<_>>()
        };
        self.current = Current {
            context: Self::rows(g.context.clone().detach()),
            goals: g
                .goals
                .map(|t| clip(Self::rows(t.detach()), &self.env.goal)),
            inits: g
                .inits
                .map(|t| clip(Self::rows(t.detach()), &self.env.initial_state)),
            potential_theta: self
                .potential_index()
                .map(|k| Self::rows(g.thetas[k].clone().detach())),
        };
        self.input = std::mem::replace(&mut self.carried, g.next);
        self.issued = vec![vec![]; self.n_envs];
        Ok(())
    }

    /// `F(s, s') = sigmoid(mu Phi(s') - Phi(s))` for copy `e`, with plain floats for `y`.
    fn shaping_value(&self, e: usize, obs: &[f32], next_obs: &[f32]) -> Result<f32> {
        let (Some(k), Some(thetas)) = (self.potential_index(), &self.current.potential_theta)
        else {
            return Ok(0.0);
        };
        let shape = self.shapes[k];
        let y = vec![
            plain_potential_output(&thetas[e], shape, obs),
            plain_potential_output(&thetas[e], shape, next_obs),
        ];
        let dev = moc_api::backend::inference_device();
        match self.modules[k].effect(&self.env, tensor2(y, 2, 1, &dev))? {
            ModuleEffect::Potential { phi, mu } => {
                let p = to_vec(phi);
                Ok(self.shaping_weight / (1.0 + (-(mu * p[1] - p[0])).exp()))
            }
            _ => Ok(0.0),
        }
    }

    /// The outer loss on the given transitions of `rollout` (indices into it), recomputing
    /// the curricula from the stored state with autodiff. `None` when no transition ran
    /// under the current curricula.
    pub fn outer_loss(
        &self,
        agent: &dyn Agent,
        rollout: &Rollout,
        indices: &[usize],
        seed: u64,
    ) -> Result<Option<Tensor<1>>> {
        let critic = agent.critic().ok_or_else(|| {
            MocError::invalid("moc needs an agent with a critic (Agent::critic returned None)")
        })?;
        if indices.is_empty() {
            return Ok(None);
        }
        let g = self.generate(&self.input)?;
        let dev = &self.device;
        let (od, ad) = (rollout.obs_dim, rollout.act_dim);
        let b = indices.len();
        let gather = |src: &[f32], w: usize| {
            indices
                .iter()
                .flat_map(|&i| src[i * w..(i + 1) * w].iter().copied())
                .collect::<Vec<f32>>()
        };
        let obs = tensor2(gather(&rollout.obs, od), b, od, dev);
        let next_obs = tensor2(gather(&rollout.next_obs, od), b, od, dev);
        let actions = tensor2(gather(&rollout.actions, ad), b, ad, dev);
        let copies: Vec<i64> = indices
            .iter()
            .map(|&i| (i % rollout.n_envs) as i64)
            .collect();
        let copy_idx = Tensor::<1, Int>::from_data(TensorData::new(copies, [b]), dev);
        let context = if self.context_dim == 0 {
            Tensor::zeros([b, 0], dev)
        } else {
            // The generated context plus the (constant) exploration noise the episode got.
            let cd = self.context_dim;
            let offsets: Vec<f32> = indices
                .iter()
                .flat_map(|&i| {
                    let e = i % rollout.n_envs;
                    let stored = &rollout.contexts[i * cd..(i + 1) * cd];
                    let current = &self.current.context[e];
                    stored
                        .iter()
                        .zip(current)
                        .map(|(s, c)| s - c)
                        .collect::<Vec<_>>()
                })
                .collect();
            g.context.clone().select(0, copy_idx.clone()) + tensor2(offsets, b, cd, dev)
        };
        let shaping = match self.potential_index() {
            Some(k) => {
                let theta = g.thetas[k].clone().select(0, copy_idx.clone());
                let h0 = Tensor::zeros([b, self.shapes[k].hidden], dev);
                let (y_s, _) =
                    batched_base_step(theta.clone(), self.shapes[k], obs.clone(), h0.clone());
                let (y_n, _) = batched_base_step(theta, self.shapes[k], next_obs.clone(), h0);
                match (
                    self.modules[k].effect(&self.env, y_s)?,
                    self.modules[k].effect(&self.env, y_n)?,
                ) {
                    (
                        ModuleEffect::Potential { phi: p_s, mu },
                        ModuleEffect::Potential { phi: p_n, .. },
                    ) => sigmoid(p_n * mu - p_s) * self.shaping_weight,
                    _ => Tensor::zeros([b], dev),
                }
            }
            None => Tensor::zeros([b], dev),
        };
        let pick = |v: &[f32]| indices.iter().map(|&i| v[i]).collect::<Vec<f32>>();
        // The rollout's rewards include the shaping added during the inner loop; the target
        // adds the (differentiable) shaping back, so use the env reward here.
        // Subtract exactly what was added: the shaping of the curricula the inner loop ran
        // under (a constant here, unlike the differentiable `shaping` above).
        let mut env_rewards = Vec::with_capacity(b);
        for &i in indices {
            let e = i % rollout.n_envs;
            let added = self.shaping_value(
                e,
                &rollout.obs[i * od..(i + 1) * od],
                &rollout.next_obs[i * od..(i + 1) * od],
            )?;
            env_rewards.push(rollout.rewards[i] - added);
        }
        let rewards = tensor1(env_rewards, dev);
        let not_done = tensor1(
            indices
                .iter()
                .map(|&i| if rollout.terminated[i] { 0.0 } else { 1.0 })
                .collect(),
            dev,
        );
        let (adv, ret) = rollout.gae(self.gamma, self.config.gae_lambda);
        let batch = OuterBatch {
            obs,
            actions,
            rewards,
            next_obs,
            not_done,
            context,
            shaping,
            old_log_probs: tensor1(pick(&rollout.log_probs), dev),
            advantages: tensor1(pick(&adv), dev),
            returns: tensor1(pick(&ret), dev),
            gamma: self.gamma,
            seed,
        };
        Ok(Some(self.objective.loss(&batch, critic)?))
    }

    /// Indices of transitions that ran under the current curricula (their stored context
    /// equals the copy's current context), i.e. whose curriculum the outer step can recompute.
    pub fn current_transitions(&self, rollout: &Rollout) -> Vec<usize> {
        let cd = rollout.context_dim;
        (0..rollout.len())
            .filter(|&i| {
                let e = i % rollout.n_envs.max(1);
                let c = &rollout.contexts[i * cd..(i + 1) * cd];
                cd == 0 || self.issued[e].iter().any(|x| x[..] == *c)
            })
            .collect()
    }

    fn step_generator(&mut self, loss: Tensor<1>) {
        let grads = loss.backward();
        let lr = self.config.outer_lr;
        let generator = self.generator.take().expect("generator present");
        let generator = match generator {
            Generator::Hyper(h) => {
                let g = GradientsParams::from_grads(grads, &*h);
                Generator::Hyper(Box::new(self.optimizer.step(lr, *h, g)))
            }
            Generator::Independent(p) => {
                let g = GradientsParams::from_grads(grads, &p);
                Generator::Independent(self.optimizer.step(lr, p, g))
            }
        };
        self.generator = Some(generator);
    }

    /// Every generator parameter value, flattened in a fixed order.
    pub fn parameters(&self) -> Vec<Vec<f32>> {
        self.linears()
            .iter()
            .flat_map(|l| {
                let mut v = vec![to_vec(l.weight.val())];
                if let Some(b) = &l.bias {
                    v.push(to_vec(b.val()));
                }
                v
            })
            .collect()
    }

    fn linears(&self) -> Vec<&burn::nn::Linear> {
        match self.generator.as_ref().expect("generator present") {
            Generator::Hyper(h) => h.linears(),
            Generator::Independent(p) => p.linears(),
        }
    }

    /// Gradients of `loss` for every generator parameter tensor, in the order of
    /// [`MocCurriculum::parameters`] (`None` where no gradient arrived).
    pub fn gradients(&self, loss: Tensor<1>) -> Vec<Option<Vec<f32>>> {
        let grads = loss.backward();
        self.linears()
            .iter()
            .flat_map(|l| {
                let mut v = vec![l.weight.grad(&grads).map(to_vec)];
                if let Some(b) = &l.bias {
                    v.push(b.grad(&grads).map(to_vec));
                }
                v
            })
            .collect()
    }

    /// Adds `delta` to element `element` of parameter tensor `tensor` (order of
    /// [`MocCurriculum::parameters`]); for finite-difference checks.
    pub fn perturb(&mut self, tensor: usize, element: usize, delta: f32) {
        let dev = self.device.clone();
        let mut at = 0;
        let linears: Vec<&mut burn::nn::Linear> = match self.generator.as_mut().expect("generator")
        {
            Generator::Hyper(h) => h.linears_mut(),
            Generator::Independent(p) => p.linears_mut(),
        };
        for l in linears {
            for is_bias in [false, true] {
                if is_bias && l.bias.is_none() {
                    continue;
                }
                if at == tensor {
                    if is_bias {
                        let b = l.bias.as_ref().expect("bias").val();
                        let mut v = to_vec(b);
                        v[element] += delta;
                        l.bias = Some(Param::from_tensor(tensor1(v, &dev).require_grad()));
                    } else {
                        let w = l.weight.val();
                        let [r, c] = w.dims();
                        let mut v = to_vec(w);
                        v[element] += delta;
                        l.weight = Param::from_tensor(tensor2(v, r, c, &dev).require_grad());
                    }
                    return;
                }
                at += 1;
            }
        }
    }

    /// Replaces every generator parameter tensor (order of [`MocCurriculum::parameters`]);
    /// the caller has checked the shapes.
    fn set_parameters(&mut self, params: &[Vec<f32>]) {
        let dev = self.device.clone();
        let linears: Vec<&mut burn::nn::Linear> = match self.generator.as_mut().expect("generator")
        {
            Generator::Hyper(h) => h.linears_mut(),
            Generator::Independent(p) => p.linears_mut(),
        };
        let mut values = params.iter();
        for l in linears {
            let [r, c] = l.weight.val().dims();
            let w = values.next().expect("weight values").clone();
            l.weight = Param::from_tensor(tensor2(w, r, c, &dev).require_grad());
            if l.bias.is_some() {
                let b = values.next().expect("bias values").clone();
                l.bias = Some(Param::from_tensor(tensor1(b, &dev).require_grad()));
            }
        }
    }

    /// The goal the current curricula give copy `e` (if a module sets it).
    pub fn current_goal(&self, e: usize) -> Option<Vec<f32>> {
        self.current.goals.as_ref().map(|g| g[e].clone())
    }

    /// The initial state the current curricula give copy `e` (if a module sets it).
    pub fn current_initial_state(&self, e: usize) -> Option<Vec<f32>> {
        self.current.inits.as_ref().map(|g| g[e].clone())
    }

    /// The context of copy `e`.
    pub fn current_context(&self, e: usize) -> Vec<f32> {
        self.current.context[e].clone()
    }

    /// The shaping term of copy `e` for `s -> s'` (0 without a reward-shaping module).
    pub fn shaping_of(&self, e: usize, obs: &[f32], next_obs: &[f32]) -> Result<f32> {
        self.shaping_value(e, obs, next_obs)
    }

    /// Memory of copy `e` as values `[K * W]` (empty without a memory module).
    pub fn memory_values(&self, e: usize) -> Vec<f32> {
        self.carried
            .memory
            .get(e)
            .map(|m| to_vec(m.clone()))
            .unwrap_or_default()
    }

    /// Roles in one-hot order.
    pub fn roles(&self) -> Vec<String> {
        self.modules.iter().map(|m| m.role().to_string()).collect()
    }

    /// Width of the one-hot (= number of modules).
    pub fn one_hot_width(&self) -> usize {
        self.modules.len()
    }

    /// Outer updates done.
    pub fn outer_updates(&self) -> u64 {
        self.outer_updates
    }

    fn params_and_memory(&self) -> serde_json::Value {
        serde_json::json!({
            "parameters": self.parameters(),
            "memory": (0..self.n_envs).map(|e| self.memory_values(e)).collect::<Vec<_>>(),
        })
    }

    fn load_params_and_memory(&mut self, state: &serde_json::Value) -> Result<()> {
        let params: Vec<Vec<f32>> = serde_json::from_value(state["parameters"].clone())
            .map_err(|e| MocError::invalid(format!("parameters: {e}")))?;
        let mine = self.parameters();
        if params.len() != mine.len() || params.iter().zip(&mine).any(|(a, b)| a.len() != b.len()) {
            return Err(MocError::invalid(
                "saved Hyper-RNN has a different shape (modules, hidden sizes or env differ)",
            ));
        }
        self.set_parameters(&params);
        let mem: Vec<Vec<f32>> = serde_json::from_value(state["memory"].clone())
            .map_err(|e| MocError::invalid(format!("memory: {e}")))?;
        // Memories are per env copy; a run with more copies than the saved one reuses the last.
        for (e, m) in self.carried.memory.iter_mut().enumerate() {
            let Some(src) = mem.get(e.min(mem.len().saturating_sub(1))) else {
                return Err(MocError::invalid(
                    "saved memory is empty but this run has one",
                ));
            };
            let [k, w] = m.dims();
            if src.len() != k * w {
                return Err(MocError::invalid(format!(
                    "saved memory has {} values, this run's is {k} x {w}",
                    src.len()
                )));
            }
            *m = tensor2(src.clone(), k, w, &self.device);
        }
        Ok(())
    }
}

impl Curriculum for MocCurriculum {
    fn context_dim(&self) -> usize {
        self.context_dim
    }

    fn begin_episode(&mut self, env_index: usize, _target: &TaskSpec) -> Result<EpisodePlan> {
        let e = env_index % self.n_envs;
        let mut context = self.current.context[e].clone();
        let ranges = self.context_ranges();
        let goal_space = self.env.goal.clone();
        let init_space = self.env.initial_state.clone();
        let mut noisy = |me: &mut Self, part: Part, point: &[f32], space: &Option<BoxSpace>| {
            let p = me.explore(
                e,
                point,
                space.as_ref().expect("module part implies a space"),
            );
            if let Some((_, r)) = ranges.iter().find(|(q, _)| *q == part) {
                context[r.clone()].copy_from_slice(&p);
            }
            p
        };
        let generated_goal = self.current.goals.as_ref().map(|g| g[e].clone());
        let generated_init = self.current.inits.as_ref().map(|g| g[e].clone());
        let generated_goal = generated_goal.map(|g| noisy(self, Part::Goal, &g, &goal_space));
        let generated_init =
            generated_init.map(|s| noisy(self, Part::InitialState, &s, &init_space));
        let goal = match generated_goal {
            Some(g) => Some(g),
            None if self.config.random_goal => Some(
                moc_api::TaskTarget::Goal
                    .space(&self.env)?
                    .sample(&mut self.rng),
            ),
            None => None,
        };
        let initial_state = match generated_init {
            Some(s) => Some(s),
            None => match (
                &self.config.fixed_initial_state,
                self.config.random_initial_state,
            ) {
                (Some(f), _) => Some(f.clone()),
                (None, true) => Some(
                    moc_api::TaskTarget::InitialState
                        .space(&self.env)?
                        .sample(&mut self.rng),
                ),
                (None, false) => None,
            },
        };
        self.issued[e].push(context.clone());
        Ok(EpisodePlan {
            task: TaskSpec {
                initial_state,
                goal,
            },
            context,
            tag: self.outer_updates,
        })
    }

    fn evaluation_context(&self, task: &TaskSpec) -> Vec<f32> {
        // The evaluation task's own goal and start where a module would have set them; the
        // memory read and other contexts as copy 0 has them now.
        let mut out = self.current.context[0].clone();
        for (part, range) in self.context_ranges() {
            let own = match part {
                Part::Goal => task.goal.as_ref(),
                Part::InitialState => task.initial_state.as_ref(),
                _ => None,
            };
            if let Some(v) = own.filter(|v| v.len() == range.len()) {
                out[range].copy_from_slice(v);
            }
        }
        out
    }

    fn shaping(
        &mut self,
        env_index: usize,
        obs: &[f32],
        next_obs: &[f32],
        _terminated: bool,
    ) -> Result<f32> {
        self.shaping_value(env_index % self.n_envs, obs, next_obs)
    }

    fn task_rejected(&mut self, env_index: usize, _plan: &EpisodePlan, _reason: &MocError) {
        self.rejections[env_index % self.n_envs] += 1;
    }

    fn end_episode(&mut self, env_index: usize, _plan: &EpisodePlan, outcome: &EpisodeOutcome) {
        let e = env_index % self.n_envs;
        self.rejections[e] = 0;
        if outcome.final_obs.len() == self.env.observation.dim() {
            self.carried.final_obs[e] = outcome.final_obs.clone();
        }
    }

    fn after_learn(&mut self, agent: &mut dyn Agent, rollout: &Rollout) -> Result<LearnStats> {
        let mut stats = LearnStats::new();
        let eligible = self.current_transitions(rollout);
        let mut losses = vec![];
        for _ in 0..self.config.outer_steps.max(1) {
            let take = self.config.outer_batch.min(eligible.len());
            let idx: Vec<usize> = (0..take)
                .map(|_| eligible[self.rng.random_range(0..eligible.len())])
                .collect();
            let seed = self.rng.random();
            if let Some(loss) = self.outer_loss(agent, rollout, &idx, seed)? {
                let v = to_vec(loss.clone())[0];
                if !v.is_finite() {
                    return Err(MocError::Numeric(format!("moc outer loss is {v}")));
                }
                losses.push(v as f64);
                self.step_generator(loss);
                self.outer_updates += 1;
            }
        }
        if !losses.is_empty() {
            stats.insert(
                "moc/outer_loss".into(),
                losses.iter().sum::<f64>() / losses.len() as f64,
            );
        }
        stats.insert("moc/outer_transitions".into(), eligible.len() as f64);
        // The curricula of the next outer episode come from the updated parameters, fed with
        // the final states of the latest episodes.
        self.regenerate()?;
        if let Some(path) = &self.config.save_to {
            crate::fsutil::write_atomic(
                std::path::Path::new(path),
                serde_json::to_string(&self.params_and_memory())
                    .expect("JSON")
                    .as_bytes(),
            )
            .map_err(|e| MocError::Io(format!("moc.save_to: {path}: {e}")))?;
        }
        Ok(stats)
    }

    fn save(&self) -> Result<serde_json::Value> {
        Ok(serde_json::json!({
            "params": self.params_and_memory(),
            "final_obs": self.carried.final_obs,
            "rng": self.rng,
            "outer_updates": self.outer_updates,
        }))
    }

    fn load(&mut self, state: serde_json::Value) -> Result<()> {
        self.load_params_and_memory(&state["params"])?;
        self.carried.final_obs = serde_json::from_value(state["final_obs"].clone())
            .map_err(|e| MocError::invalid(format!("moc checkpoint final_obs: {e}")))?;
        self.rng = serde_json::from_value(state["rng"].clone())
            .map_err(|e| MocError::invalid(format!("moc checkpoint rng: {e}")))?;
        self.outer_updates = state["outer_updates"].as_u64().unwrap_or(0);
        self.regenerate()
    }
}
