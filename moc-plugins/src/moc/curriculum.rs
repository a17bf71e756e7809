//! The `moc` curriculum: Algorithm 1 wired into the trainer's calls.
//!
//! ```text
//! begin_episode(e, target):  first episode of copy e in outer episode t'?  -> generate its
//!                            curricula from I = [s_final, target, one-hot] (generation.rs);
//!                            plan = (goal, initial state) + exploration noise, context c
//! shaping(e, s, s', done):   F(s, s') from the episode's potential, plain floats (shaping.rs)
//! end_episode(e, outcome):   s_final <- the episode's final observation
//! after_learn(agent, ro):    outer step over the transitions of outer episode t' (outer.rs);
//!                            t' <- t' + 1 (every copy generates again at its next episode)
//! ```
//! One outer episode is one agent update (`T_inner` = the agent's rollout). Each env copy has
//! its own curricula, recurrent states and memory, so the copies explore different curricula;
//! a copy's curricula are generated when its first episode of the outer episode begins,
//! conditioned on that episode's target task (Algorithm 1, step 1), and hold for the copy's
//! episodes until the next outer step.

use std::collections::BTreeMap;

use moc_api::backend::{Device, device, inference_device};
use moc_api::registry::{PluginKind, typed_config};
use moc_api::{
    BoxSpace, Curriculum, CurriculumInit, EnvSpec, EpisodeOutcome, EpisodePlan, MocError,
    ObjectiveConfig, OuterObjective, OuterRows, Result, TaskSpec, TaskTarget,
};
use rand::SeedableRng;
use rand_chacha::ChaCha8Rng;
use serde::{Deserialize, Serialize};

use super::config::{MocConfig, OuterStep};
use super::exact::f32_bits;
use super::generation::{CopyState, Curricula, GenInput, ThetaSource, generate};
use super::hyper::{Generator, HyperSizes};
use super::layout::{Layout, Part};
use super::memory::initial_memory;
use super::params::{Params, new_adam};
use super::score::{self, Draw};
use super::shaping::Shaping;
use crate::numeric::Adam;

/// One env copy as the curriculum sees it.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub(super) struct Copy {
    /// Carried from generation to generation.
    pub state: CopyState,
    /// The copy's curricula of the current outer episode (`None`: generate at the next
    /// `begin_episode`); after an outer step the last ones stay in `last`.
    pub current: Option<Curricula>,
    /// The copy's latest curricula (for evaluation contexts and inspection).
    pub last: Option<Curricula>,
    /// `theta_b` of the potential of the episode running in this copy.
    #[serde(with = "f32_bits")]
    pub running_potential: Vec<f32>,
    /// Tasks of this copy the env rejected in a row (they widen the exploration noise).
    pub rejections: u32,
    /// The score-function term's baseline `b` of this copy (score.rs; empty before its first
    /// outer step with the term).
    #[serde(with = "f32_bits")]
    pub baseline: Vec<f32>,
}

/// A generation of the current outer episode, kept for the outer step.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub(super) struct Record {
    /// Its detached inputs.
    pub input: GenInput,
    /// The context it gave (before noise), to recover each episode's constant noise.
    #[serde(with = "f32_bits")]
    pub context: Vec<f32>,
    /// Every planned episode's draw, in the order the episodes began (`score_function`;
    /// empty without it; a rejected plan's is removed).
    pub draws: Vec<Draw>,
}

/// The `moc` curriculum.
pub struct MocCurriculum {
    pub(super) config: MocConfig,
    pub(super) env: EnvSpec,
    pub(super) layout: Layout,
    pub(super) gamma: f32,
    pub(super) entropy_coef: f32,
    pub(super) shaping: Option<Shaping>,
    pub(super) objective: Box<dyn OuterObjective>,
    pub(super) generator: Generator,
    pub(super) params: Params,
    pub(super) adam: Adam,
    pub(super) copies: Vec<Copy>,
    /// Generations of the current outer episode by id (the outer step's data).
    pub(super) records: BTreeMap<u64, Record>,
    /// The next generation id (ids start at 1; 0 means "no generation").
    pub(super) next_tag: u64,
    pub(super) rng: ChaCha8Rng,
    /// An error found where the trait cannot return one (`end_episode`), reported by the next
    /// call that can.
    pub(super) fault: Option<MocError>,
    pub(super) device: Device,
    /// `(s, phi(s))` of each copy's last shaping call: `phi(s')` of one step is `phi(s)` of
    /// the next.
    pub(super) phi_cache: Vec<Option<(Vec<f32>, f32)>>,
    /// Scratch hidden state of the potential's float Base-RNN.
    pub(super) scratch: Vec<f32>,
}

impl MocCurriculum {
    /// Builds the curriculum: resolves and checks modules and objective, assigns one-hot
    /// slots, draws the generator's parameters and each copy's memory.
    pub fn new(config: MocConfig, init: &CurriculumInit) -> Result<Self> {
        config.check()?;
        // Every run of a sweep saves to its own file.
        let config = MocConfig {
            save_to: config.save_to.map(|p| init.run_path(&p)),
            ..config
        };
        if init.n_envs == 0 {
            return Err(MocError::invalid("moc: n_envs must be at least 1"));
        }
        let env = init.env.clone();
        let device = device();
        let layout = Layout::build(&config, &env, &device)?;
        let objective =
            typed_config::<dyn ObjectiveConfig>(PluginKind::Objective, &config.objective)
                .map_err(|e| e.context("moc.objective"))?
                .build()
                .map_err(|e| e.context("moc.objective"))?;
        check_target_rows(&config, objective.rows(), init.n_envs)?;
        check_score_function(&config, &layout)?;
        let shaping = layout.potential.map(|k| match layout.slots[k].part {
            Part::Potential { map, mu } => Shaping {
                form: config.shaping.form,
                weight: config.shaping.weight,
                gamma: init.gamma,
                mu,
                map,
            },
            _ => unreachable!("the potential index points at a potential"),
        });
        let mut rng = ChaCha8Rng::seed_from_u64(init.seed ^ 0x4d4f43);
        let counts: Vec<usize> = layout
            .slots
            .iter()
            .map(|s| s.base.shape.param_count())
            .collect();
        let hyper = config.hyper_rnn.then_some(HyperSizes {
            input: layout.input_dim(),
            hyper_hidden: config.hyper_hidden,
            hidden: config.hidden,
            embedding: config.embedding,
            head_scale: config.head_scale,
        });
        let independent_scale = config.head_scale / (config.hidden as f32).sqrt();
        let (generator, params) = Generator::new(&mut rng, hyper, independent_scale, &counts);
        let copies = (0..init.n_envs)
            .map(|_| Copy {
                state: CopyState {
                    final_obs: vec![0.0; layout.obs_dim],
                    hyper: vec![0.0; layout.n_modules() * generator.state_width()],
                    base_h: layout
                        .slots
                        .iter()
                        .map(|s| vec![0.0; s.base.shape.hidden])
                        .collect(),
                    memory: match layout.memory.map(|k| layout.slots[k].part) {
                        Some(Part::Memory { slots, width }) => {
                            initial_memory(&mut rng, slots, width)
                        }
                        _ => vec![],
                    },
                    add_prev: match layout.memory.map(|k| layout.slots[k].part) {
                        Some(Part::Memory { width, .. }) => vec![0.0; width],
                        _ => vec![],
                    },
                },
                current: None,
                last: None,
                running_potential: vec![],
                rejections: 0,
                baseline: vec![],
            })
            .collect();
        let mut me = Self {
            adam: new_adam(&params),
            config,
            env,
            layout,
            gamma: init.gamma,
            entropy_coef: init.entropy_coef,
            shaping,
            objective,
            generator,
            params,
            copies,
            records: BTreeMap::new(),
            next_tag: 1,
            rng,
            fault: None,
            device,
            phi_cache: vec![None; init.n_envs],
            scratch: vec![],
        };
        if let Some(path) = me.config.pretrained.clone() {
            me.load_pretrained(&path)
                .map_err(|e| e.context(format!("moc.pretrained: {path}")))?;
        }
        Ok(me)
    }

    /// Copy `e` runs its target task (`MocConfig::target_copies`: the last copies).
    pub(super) fn is_target_copy(&self, e: usize) -> bool {
        e + self.config.target_copies >= self.copies.len()
    }

    fn copy_index(&self, env_index: usize) -> Result<usize> {
        if env_index >= self.copies.len() {
            return Err(MocError::invalid(format!(
                "moc: env copy {env_index} of a curriculum built for {} copies",
                self.copies.len()
            )));
        }
        Ok(env_index)
    }

    fn check_fault(&mut self) -> Result<()> {
        match self.fault.take() {
            Some(e) => Err(e),
            None => Ok(()),
        }
    }

    /// Generates copy `e`'s curricula of the current outer episode from its carried state and
    /// the `target` task, records the generation and advances the carried state.
    fn generate_for(&mut self, e: usize, target: &TaskSpec) -> Result<()> {
        let input = GenInput {
            state: self.copies[e].state.clone(),
            target: self.layout.encode_target(&self.env, target)?,
        };
        let source = ThetaSource::Values {
            params: &self.params,
            track: false,
        };
        let dev = inference_device();
        let generated = generate(
            &self.layout,
            &self.generator,
            &self.env,
            source,
            &[&input],
            &dev,
        )?;
        let tag = self.next_tag;
        self.next_tag += 1;
        let (mut curricula, next) = generated.values(&self.layout, &input, 0, tag);
        // Generated points lie inside their boxes up to rounding; clip that rounding away.
        for (k, space) in [
            (self.layout.goal, &self.env.goal),
            (self.layout.initial_state, &self.env.initial_state),
        ] {
            if let (Some(k), Some(space)) = (k, space) {
                let r = self.layout.slots[k].range.clone();
                let clipped = space.clip(&curricula.context[r.clone()]);
                curricula.context[r].copy_from_slice(&clipped);
            }
        }
        self.records.insert(
            tag,
            Record {
                input,
                context: curricula.context.clone(),
                draws: vec![],
            },
        );
        let copy = &mut self.copies[e];
        copy.state = next;
        copy.current = Some(curricula.clone());
        copy.last = Some(curricula);
        Ok(())
    }

    /// `point` moved by Gaussian noise of std
    /// `exploration_noise + rejection_noise * (rejections in a row)` in `[-1, 1]` box
    /// coordinates, and the draw's `d log p / d point` (score.rs; in the point's own
    /// coordinates). At std 0 the point is returned as is, nothing is drawn, the score is 0.
    fn explore(&mut self, e: usize, point: &[f32], space: &BoxSpace) -> (Vec<f32>, Vec<f32>) {
        let streak = self.copies[e].rejections as f32;
        let sigma = self.config.exploration_noise + self.config.rejection_noise * streak;
        if sigma == 0.0 {
            return (point.to_vec(), vec![0.0; point.len()]);
        }
        let (u, d_mu): (Vec<f32>, Vec<f32>) = space
            .to_unit(point)
            .iter()
            .map(|&mu| score::draw(&mut self.rng, mu, sigma))
            .unzip();
        // u = 2 (x - low) / (high - low) - 1: d/dx = d/du * 2 / (high - low).
        let d_point = d_mu
            .iter()
            .zip(space.low.iter().zip(&space.high))
            .map(|(d, (l, h))| if h > l { d * 2.0 / (h - l) } else { 0.0 })
            .collect();
        (space.clip(&space.from_unit(&u)), d_point)
    }

    /// `phi(s)` of copy `e`'s running potential, plain floats (`h_buf`: scratch of the
    /// Base-RNN's hidden size).
    fn phi_into(&self, e: usize, s: &[f32], h_buf: &mut [f32]) -> Result<f32> {
        let k = self
            .layout
            .potential
            .expect("called with a potential module");
        let slot = &self.layout.slots[k];
        let theta = &self.copies[e].running_potential;
        if theta.len() != slot.base.shape.param_count() {
            return Err(MocError::invalid(format!(
                "moc: shaping of env copy {e} before its first episode began"
            )));
        }
        if s.len() != self.layout.obs_dim {
            return Err(MocError::invalid(format!(
                "moc: shaping of an observation of {} values, the env's have {}",
                s.len(),
                self.layout.obs_dim
            )));
        }
        let mut y = [0.0f32];
        // From the zero hidden state (the empty slice): a function of the state alone.
        slot.base.step_values(theta, s, &[], &mut y, h_buf);
        let map = self
            .shaping
            .expect("a potential module implies shaping")
            .map;
        Ok(map.apply(y[0]))
    }

    /// `phi(s)` of copy `e`'s running potential.
    fn phi(&self, e: usize, s: &[f32]) -> Result<f32> {
        let k = self
            .layout
            .potential
            .expect("called with a potential module");
        let mut h = vec![0.0; self.layout.slots[k].base.shape.hidden];
        self.phi_into(e, s, &mut h)
    }
}

impl Curriculum for MocCurriculum {
    fn context_dim(&self) -> usize {
        self.layout.context_dim
    }

    fn begin_episode(&mut self, env_index: usize, target: &TaskSpec) -> Result<EpisodePlan> {
        self.check_fault()?;
        let e = self.copy_index(env_index)?;
        if self.is_target_copy(e) {
            self.copies[e].running_potential.clear();
            self.phi_cache[e] = None;
            return Ok(EpisodePlan {
                task: target.clone(),
                context: self.evaluation_context(target),
                tag: 0,
            });
        }
        if self.copies[e].current.is_none() {
            self.generate_for(e, target)?;
        }
        let curricula = self.copies[e].current.clone().expect("generated above");
        let mut context = curricula.context.clone();
        let mut d_log_p = vec![0.0; context.len()];
        let mut part = |me: &mut Self, k: Option<usize>, space: &Option<BoxSpace>| {
            let (k, space) = (k?, space.as_ref()?);
            let r = me.layout.slots[k].range.clone();
            let (point, score) = me.explore(e, &curricula.context[r.clone()], space);
            context[r.clone()].copy_from_slice(&point);
            d_log_p[r].copy_from_slice(&score);
            Some(point)
        };
        let goal = match part(self, self.layout.goal, &self.env.goal.clone()) {
            Some(g) => Some(g),
            None if self.config.random_goal => {
                Some(TaskTarget::Goal.space(&self.env)?.sample(&mut self.rng))
            }
            None => target.goal.clone(),
        };
        let init_space = self.env.initial_state.clone();
        let initial_state = match part(self, self.layout.initial_state, &init_space) {
            Some(s) => Some(s),
            None => match (
                &self.config.fixed_initial_state,
                self.config.random_initial_state,
            ) {
                (Some(f), _) => Some(f.clone()),
                (None, true) => Some(
                    TaskTarget::InitialState
                        .space(&self.env)?
                        .sample(&mut self.rng),
                ),
                (None, false) => target.initial_state.clone(),
            },
        };
        if self.config.score_function {
            let record = self.records.get_mut(&curricula.tag).expect("recorded");
            record.draws.push(Draw {
                context: context.clone(),
                score: d_log_p,
            });
        }
        let copy = &mut self.copies[e];
        copy.running_potential = curricula.potential.clone();
        self.phi_cache[e] = None;
        Ok(EpisodePlan {
            task: TaskSpec {
                initial_state,
                goal,
            },
            context,
            tag: curricula.tag,
        })
    }

    fn evaluation_context(&self, task: &TaskSpec) -> Vec<f32> {
        // The evaluation task's own goal and start where a module would have set them; the
        // memory read and other contexts as copy 0's latest curricula have them (zeros before
        // copy 0's first generation: nothing has been read from the memory yet).
        let mut out = self.copies[0]
            .last
            .as_ref()
            .map_or_else(|| vec![0.0; self.layout.context_dim], |c| c.context.clone());
        for (k, own) in [
            (self.layout.goal, task.goal.as_ref()),
            (self.layout.initial_state, task.initial_state.as_ref()),
        ] {
            if let (Some(k), Some(v)) = (k, own) {
                let r = self.layout.slots[k].range.clone();
                if v.len() == r.len() {
                    out[r].copy_from_slice(v);
                }
            }
        }
        out
    }

    fn shaping(
        &mut self,
        env_index: usize,
        obs: &[f32],
        next_obs: &[f32],
        terminated: bool,
    ) -> Result<f32> {
        self.check_fault()?;
        let Some(shaping) = self.shaping else {
            return Ok(0.0);
        };
        let e = self.copy_index(env_index)?;
        if self.is_target_copy(e) {
            return Ok(0.0); // the target task's own reward
        }
        let mut h = std::mem::take(&mut self.scratch);
        if h.is_empty() {
            let k = self
                .layout
                .potential
                .expect("shaping implies a potential module");
            h = vec![0.0; self.layout.slots[k].base.shape.hidden];
        }
        // phi(s') of one step is phi(s) of the next: one Base-RNN step per env step.
        let cached = match &self.phi_cache[e] {
            Some((s, v)) if s[..] == *obs => Some(*v),
            _ => None,
        };
        let phi_s = match cached {
            Some(v) => Ok(v),
            None => self.phi_into(e, obs, &mut h),
        };
        let phi_next = phi_s.and_then(|p| Ok((p, self.phi_into(e, next_obs, &mut h)?)));
        self.scratch = h;
        let (phi_s, phi_next) = phi_next?;
        match &mut self.phi_cache[e] {
            Some((s, v)) => {
                s.clear();
                s.extend_from_slice(next_obs);
                *v = phi_next;
            }
            slot => *slot = Some((next_obs.to_vec(), phi_next)),
        }
        Ok(shaping.term(phi_s, phi_next, terminated))
    }

    fn task_rejected(&mut self, env_index: usize, plan: &EpisodePlan, _reason: &MocError) {
        if let Some(copy) = self.copies.get_mut(env_index) {
            copy.rejections += 1;
        }
        // A rejected plan runs no episode: its draw is not one of the generation's episodes.
        if let Some(record) = self.records.get_mut(&plan.tag) {
            record.draws.pop();
        }
    }

    fn end_episode(&mut self, env_index: usize, _plan: &EpisodePlan, outcome: &EpisodeOutcome) {
        let Some(copy) = self.copies.get_mut(env_index) else {
            self.fault.get_or_insert(MocError::invalid(format!(
                "moc: episode of env copy {env_index}, the curriculum has {} copies",
                self.copies.len()
            )));
            return;
        };
        copy.rejections = 0;
        if outcome.final_obs.len() != self.layout.obs_dim {
            // The trait cannot return it here: the next call that can reports it.
            self.fault.get_or_insert(MocError::invalid(format!(
                "moc: final observation of env copy {env_index} has {} values, the env's have {}",
                outcome.final_obs.len(),
                self.layout.obs_dim
            )));
            return;
        }
        copy.state.final_obs = outcome.final_obs.clone();
    }

    fn after_learn(
        &mut self,
        agent: &mut dyn moc_api::Agent,
        rollout: &moc_api::Rollout,
    ) -> Result<moc_api::LearnStats> {
        self.check_fault()?;
        let stats = self.outer_episode_end(agent, rollout)?;
        if let Some(path) = self.config.save_to.clone() {
            self.write_pretrained(&path)?;
        }
        Ok(stats)
    }

    fn save(&self) -> Result<serde_json::Value> {
        if let Some(e) = &self.fault {
            return Err(e.clone());
        }
        self.checkpoint()
    }

    fn load(&mut self, state: serde_json::Value) -> Result<()> {
        self.restore(state)
    }
}

/// `target_copies` against the copies and the objective: at least one copy runs the
/// curricula, and an objective on target-task rows needs such rows and the unrolled step.
fn check_target_rows(config: &MocConfig, rows: OuterRows, n_envs: usize) -> Result<()> {
    if config.target_copies >= n_envs {
        return Err(MocError::invalid(format!(
            "moc.target_copies: {} of {n_envs} env copies leaves none for the curricula (at \
             most {})",
            config.target_copies,
            n_envs - 1
        )));
    }
    if rows == OuterRows::TargetTasks {
        if config.outer != OuterStep::Unrolled {
            return Err(MocError::invalid(
                "moc.objective: target-return does not depend on the curricula at fixed agent \
                 parameters, so it needs outer = \"unrolled\" (got \"first-order\")",
            ));
        }
        if config.target_copies == 0 {
            return Err(MocError::invalid(
                "moc.target_copies: the target-return objective needs target-task transitions: \
                 set target_copies >= 1 (env copies that run the target task)",
            ));
        }
    }
    Ok(())
}

/// `score_function` needs a drawn point to score and `J_k` from the virtual update.
fn check_score_function(config: &MocConfig, layout: &Layout) -> Result<()> {
    if !config.score_function {
        return Ok(());
    }
    let why = if config.exploration_noise <= 0.0 {
        "scores the exploration noise's draws, so it needs exploration_noise > 0 (got 0)"
    } else if config.outer != OuterStep::Unrolled {
        "takes each episode's J_k from the virtual agent update, so it needs outer = \"unrolled\" \
         (got \"first-order\")"
    } else if layout.goal.is_none() && layout.initial_state.is_none() {
        "scores generated goals and initial states: add a subgoal or initial-state module"
    } else {
        return Ok(());
    };
    Err(MocError::invalid(format!("moc.score_function: {why}")))
}

/// Inspection (tests, reports): what the curricula of each copy are.
impl MocCurriculum {
    fn latest(&self, e: usize) -> Option<&Curricula> {
        self.copies.get(e)?.last.as_ref()
    }

    fn part_of(&self, e: usize, k: Option<usize>) -> Option<Vec<f32>> {
        let r = self.layout.slots[k?].range.clone();
        Some(self.latest(e)?.context[r].to_vec())
    }

    /// The goal copy `e`'s latest curricula generated (before exploration noise); `None`
    /// without a subgoal module or before the copy's first episode.
    pub fn current_goal(&self, e: usize) -> Option<Vec<f32>> {
        self.part_of(e, self.layout.goal)
    }

    /// The initial state copy `e`'s latest curricula generated (before exploration noise).
    pub fn current_initial_state(&self, e: usize) -> Option<Vec<f32>> {
        self.part_of(e, self.layout.initial_state)
    }

    /// The context copy `e`'s latest curricula generated (before exploration noise).
    pub fn current_context(&self, e: usize) -> Option<Vec<f32>> {
        Some(self.latest(e)?.context.clone())
    }

    /// `d log p / dc` of every episode copy `e` began under its current generation
    /// (`score_function`; empty without it or without a current generation), in order.
    pub fn episode_scores(&self, e: usize) -> Vec<Vec<f32>> {
        self.current_generation(e)
            .and_then(|tag| self.records.get(&tag))
            .map(|r| r.draws.iter().map(|d| d.score.clone()).collect())
            .unwrap_or_default()
    }

    /// The id of copy `e`'s generation in the current outer episode, if it has one.
    pub fn current_generation(&self, e: usize) -> Option<u64> {
        self.copies.get(e)?.current.as_ref().map(|c| c.tag)
    }

    /// Attention `alpha` of copy `e`'s latest memory write (empty without memory).
    pub fn attention(&self, e: usize) -> Vec<f32> {
        self.latest(e)
            .map(|c| c.attention.clone())
            .unwrap_or_default()
    }

    /// Memory of copy `e` as values `[K * W]` (empty without a memory module).
    pub fn memory_values(&self, e: usize) -> Vec<f32> {
        self.copies[e].state.memory.clone()
    }

    /// Copy `e`'s carried Hyper-RNN state rows (`[h^, c^, h, c]` per module).
    pub fn hyper_state(&self, e: usize) -> Vec<f32> {
        self.copies[e].state.hyper.clone()
    }

    /// `Phi(s)` of copy `e`'s running episode as `F` uses it (potential form:
    /// `w tanh(phi(s))`, before the terminal rule; paper form: `phi(s)`); `None` without a
    /// potential module.
    pub fn potential(&self, e: usize, s: &[f32]) -> Result<Option<f32>> {
        let Some(shaping) = self.shaping else {
            return Ok(None);
        };
        Ok(Some(shaping.potential(self.phi(e, s)?)))
    }

    /// Roles in one-hot order.
    pub fn roles(&self) -> Vec<String> {
        self.layout.slots.iter().map(|s| s.role.clone()).collect()
    }

    /// Width of the one-hot (= number of modules).
    pub fn one_hot_width(&self) -> usize {
        self.layout.n_modules()
    }

    /// Width of the Hyper-RNN input `I = [s_final, target, one-hot]`.
    pub fn input_width(&self) -> usize {
        self.layout.input_dim()
    }

    /// Outer updates (Adam steps) done.
    pub fn outer_updates(&self) -> u64 {
        self.adam.t
    }

    /// The shaping term's settings (`None` without a potential module).
    pub fn shaping_settings(&self) -> Option<Shaping> {
        self.shaping
    }

    /// The Bellman objective's default entropy weight: the agent's entropy coefficient.
    pub fn entropy_coef(&self) -> f32 {
        self.entropy_coef
    }
}
