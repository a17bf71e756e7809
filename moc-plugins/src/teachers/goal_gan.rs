//! `goal-gan` (Florensa et al. 2018) and `initial-gan` (the same GAN over start states, as in
//! Florensa et al. 2017's reverse curriculum), after TeachMyAgent's GoalGAN.
//!
//! Each proposed goal is handed out `n_rollouts` times; its success rate over those attempts
//! labels it positive when it lies in `[r_min, r_max]` (a goal of intermediate difficulty).
//! Every `update_size` labelled goals the LSGAN ([`super::gan`]) trains `n_iterations` rounds.
//! Positive goals enter a buffer of old goals (skipping near-duplicates) that is replayed with
//! probability `p_old`; generated goals get Gaussian noise of std `noise_level` times the box
//! width. Until the first GAN update goals are uniform over the box.

use std::collections::VecDeque;

use moc_api::teacher::{load_state, save_state};
use moc_api::{
    BoxSpace, EpisodeOutcome, MocError, Result, TaskSpec, TaskTarget, Teacher, TeacherConfig,
    TeacherInit,
};
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;
use serde::{Deserialize, Serialize};

use super::gan::{Gan, GanShape, GanState};
use super::{bounded_space, check_unit, std_normal};

/// The settings both GAN teachers share (the fields of their configs); defaults are
/// TeachMyAgent's GoalGAN.
#[derive(Clone, Debug, PartialEq)]
pub struct GanTeacherSettings {
    /// Labelled goals between GAN updates (100).
    pub update_size: usize,
    /// Attempts of each goal that make up its success rate (2).
    pub n_rollouts: usize,
    /// Lower bound of the intermediate-difficulty band (0.25).
    pub r_min: f64,
    /// Upper bound of the intermediate-difficulty band (0.75).
    pub r_max: f64,
    /// Probability of replaying an old positive goal (0.2).
    pub p_old: f64,
    /// GAN training iterations per update, one D and one G step each (250).
    pub n_iterations: usize,
    /// Std of the noise added to generated goals, as a fraction of the box width (0.1).
    pub noise_level: f64,
    /// A positive goal joins the old-goal buffer only if it is farther than this from every
    /// buffered goal, in `[-1, 1]^d` units (0.01).
    pub old_goal_distance: f64,
    /// Network and optimiser shape (G 256x256, D 128x128, RMSProp 1e-3, batch 64).
    pub gan: GanShape,
}

impl Default for GanTeacherSettings {
    fn default() -> Self {
        Self {
            update_size: 100,
            n_rollouts: 2,
            r_min: 0.25,
            r_max: 0.75,
            p_old: 0.2,
            n_iterations: 250,
            noise_level: 0.1,
            old_goal_distance: 0.01,
            gan: GanShape::default(),
        }
    }
}

impl GanTeacherSettings {
    fn validate(&self, name: &str) -> Result<()> {
        if self.update_size == 0 || self.n_rollouts == 0 || self.gan.batch_size == 0 {
            return Err(MocError::invalid(format!(
                "teacher `{name}`: update_size, n_rollouts and gan.batch_size must be positive"
            )));
        }
        check_unit(name, "r_min", self.r_min)?;
        check_unit(name, "r_max", self.r_max)?;
        check_unit(name, "p_old", self.p_old)?;
        if self.r_min > self.r_max || self.noise_level < 0.0 {
            return Err(MocError::invalid(format!(
                "teacher `{name}`: need r_min <= r_max and noise_level >= 0"
            )));
        }
        let g = &self.gan;
        if g.generator_hidden == 0 || g.discriminator_hidden == 0 {
            return Err(MocError::invalid(format!(
                "teacher `{name}`: gan.generator_hidden and gan.discriminator_hidden must be positive"
            )));
        }
        if !(g.learning_rate.is_finite() && g.learning_rate > 0.0) {
            return Err(MocError::invalid(format!(
                "teacher `{name}`: gan.learning_rate = {} must be positive",
                g.learning_rate
            )));
        }
        if !(self.old_goal_distance.is_finite() && self.old_goal_distance >= 0.0) {
            return Err(MocError::invalid(format!(
                "teacher `{name}`: old_goal_distance = {} must be >= 0",
                self.old_goal_distance
            )));
        }
        Ok(())
    }
}

macro_rules! gan_config {
    ($(#[$doc:meta])* $config:ident, $name:literal, $target:expr, $description:literal) => {
        $(#[$doc])*
        /// Every field but `target` is documented on [`GanTeacherSettings`] (same names,
        /// same defaults).
        #[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
        #[serde(default, deny_unknown_fields)]
        #[allow(missing_docs)]
        pub struct $config {
            /// Which part of the task the GAN proposes.
            pub target: TaskTarget,
            pub update_size: usize,
            pub n_rollouts: usize,
            pub r_min: f64,
            pub r_max: f64,
            pub p_old: f64,
            pub n_iterations: usize,
            pub noise_level: f64,
            pub old_goal_distance: f64,
            pub gan: GanShape,
        }

        impl Default for $config {
            fn default() -> Self {
                Self::from_settings($target, GanTeacherSettings::default())
            }
        }

        impl $config {
            /// The config with these settings.
            pub fn from_settings(target: TaskTarget, s: GanTeacherSettings) -> Self {
                Self {
                    target,
                    update_size: s.update_size,
                    n_rollouts: s.n_rollouts,
                    r_min: s.r_min,
                    r_max: s.r_max,
                    p_old: s.p_old,
                    n_iterations: s.n_iterations,
                    noise_level: s.noise_level,
                    old_goal_distance: s.old_goal_distance,
                    gan: s.gan,
                }
            }

            /// The settings of this config.
            pub fn settings(&self) -> GanTeacherSettings {
                GanTeacherSettings {
                    update_size: self.update_size,
                    n_rollouts: self.n_rollouts,
                    r_min: self.r_min,
                    r_max: self.r_max,
                    p_old: self.p_old,
                    n_iterations: self.n_iterations,
                    noise_level: self.noise_level,
                    old_goal_distance: self.old_goal_distance,
                    gan: self.gan,
                }
            }
        }

        #[typetag::serde(name = $name)]
        impl TeacherConfig for $config {
            fn build(&self, init: &TeacherInit) -> Result<Box<dyn Teacher>> {
        let (env, seed) = (&init.env, init.seed);
                let settings = self.settings();
                settings.validate($name)?;
                let space = bounded_space(self.target.space(env)?, $name)?;
                Ok(Box::new(GanTeacher::new(self.target, settings, space, seed)))
            }
        }

        moc_api::register_plugin!(Teacher, $name, $config, $description);
    };
}

gan_config!(
    /// Config of `goal-gan` (target: the goal by default).
    GoalGanConfig,
    "goal-gan",
    TaskTarget::Goal,
    "GoalGAN: LSGAN proposing goals of intermediate success rate"
);

gan_config!(
    /// Config of `initial-gan` (target: the initial state by default).
    InitialGanConfig,
    "initial-gan",
    TaskTarget::InitialState,
    "InitialGAN: the GoalGAN LSGAN over start states (reverse curriculum)"
);

/// Everything but the networks that changes while the teacher runs.
#[derive(Clone, Debug, Serialize, Deserialize)]
struct State {
    rng: ChaCha8Rng,
    /// GAN updates done so far.
    updates: usize,
    /// Proposals still to hand out (each goal `n_rollouts` times).
    queue: VecDeque<Vec<f32>>,
    /// Goals handed out whose attempts are not all back: (goal, success of each attempt).
    pending: VecDeque<(Vec<f32>, Vec<f32>)>,
    /// Goals labelled since the last update, in `[-1, 1]^d`, with their labels.
    goals: Vec<Vec<f32>>,
    labels: Vec<bool>,
    /// Old positive goals (box coordinates).
    old: Vec<Vec<f32>>,
}

/// The teacher built by [`GoalGanConfig`] and [`InitialGanConfig`].
pub struct GanTeacher {
    target: TaskTarget,
    settings: GanTeacherSettings,
    space: BoxSpace,
    gan: Gan,
    state: State,
}

/// Saved form: the state plus the networks.
#[derive(Serialize, Deserialize)]
struct Checkpoint {
    state: State,
    gan: GanState,
}

impl GanTeacher {
    fn new(target: TaskTarget, settings: GanTeacherSettings, space: BoxSpace, seed: u64) -> Self {
        let mut rng = ChaCha8Rng::seed_from_u64(seed);
        let gan = Gan::new(space.dim(), settings.gan, &mut rng);
        Self {
            target,
            settings,
            space,
            gan,
            state: State {
                rng,
                updates: 0,
                queue: VecDeque::new(),
                pending: VecDeque::new(),
                goals: vec![],
                labels: vec![],
                old: vec![],
            },
        }
    }

    /// GAN updates done so far.
    pub fn updates(&self) -> usize {
        self.state.updates
    }

    fn new_goal(&mut self) -> Vec<f32> {
        let rng = &mut self.state.rng;
        if self.state.updates == 0 {
            return self.space.sample(rng);
        }
        if !self.state.old.is_empty() && rng.random::<f64>() < self.settings.p_old {
            let i = rng.random_range(0..self.state.old.len());
            return self.state.old[i].clone();
        }
        let u = self.gan.sample(1, rng).remove(0);
        let x = self.space.from_unit(&u);
        let noisy: Vec<f32> = x
            .iter()
            .zip(self.space.low.iter().zip(&self.space.high))
            .map(|(x, (l, h))| {
                x + (self.settings.noise_level * (h - l) as f64 * std_normal(rng)) as f32
            })
            .collect();
        self.space.clip(&noisy)
    }

    fn label(&mut self, goal: Vec<f32>, successes: &[f32]) {
        let rate = successes.iter().map(|s| *s as f64).sum::<f64>() / successes.len() as f64;
        let positive = (self.settings.r_min..=self.settings.r_max).contains(&rate);
        let u = self.space.to_unit(&goal);
        if positive {
            let far = self.state.old.iter().all(|o| {
                let ou = self.space.to_unit(o);
                let d2: f32 = ou.iter().zip(&u).map(|(a, b)| (a - b) * (a - b)).sum();
                (d2 as f64).sqrt() > self.settings.old_goal_distance
            });
            if far {
                self.state.old.push(goal);
            }
        }
        self.state.goals.push(u);
        self.state.labels.push(positive);
        if self.state.goals.len() >= self.settings.update_size {
            let goals = std::mem::take(&mut self.state.goals);
            let labels = std::mem::take(&mut self.state.labels);
            self.gan.train(
                &goals,
                &labels,
                self.settings.n_iterations,
                &mut self.state.rng,
            );
            self.state.updates += 1;
        }
    }
}

impl Teacher for GanTeacher {
    fn propose(&mut self) -> TaskSpec {
        if self.state.queue.is_empty() {
            let goal = self.new_goal();
            for _ in 0..self.settings.n_rollouts {
                self.state.queue.push_back(goal.clone());
            }
            self.state.pending.push_back((goal, vec![]));
            // Attempts that never come back must not grow the state without bound.
            while self.state.pending.len() > 10 * self.settings.update_size.max(100) {
                self.state.pending.pop_front();
            }
        }
        let x = self.state.queue.pop_front().expect("queue refilled above");
        self.target.task(x)
    }

    fn observe(&mut self, task: &TaskSpec, outcome: &EpisodeOutcome) {
        let Some(x) = self.target.get(task) else {
            return;
        };
        let n = self.settings.n_rollouts;
        let Some(i) = self
            .state
            .pending
            .iter()
            .position(|(g, s)| g.as_slice() == x && s.len() < n)
        else {
            return;
        };
        self.state.pending[i]
            .1
            .push(f32::from(u8::from(outcome.success)));
        if self.state.pending[i].1.len() == n {
            let (goal, successes) = self.state.pending.remove(i).expect("index found above");
            self.label(goal, &successes);
        }
    }

    fn save(&self) -> Result<serde_json::Value> {
        save_state(&Checkpoint {
            state: self.state.clone(),
            gan: self.gan.state()?,
        })
    }

    fn load(&mut self, state: serde_json::Value) -> Result<()> {
        let c: Checkpoint = load_state(state)?;
        self.gan.load(&c.gan)?;
        self.state = c.state;
        Ok(())
    }
}
