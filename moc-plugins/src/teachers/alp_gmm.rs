//! `alp-gmm`: absolute-learning-progress Gaussian mixtures (Portelas et al. 2019), after
//! TeachMyAgent's implementation.
//!
//! Each observed task gets ALP = |r - r_nn|, `r_nn` the reward of the nearest earlier task
//! (kd-tree, tasks normalised to `[0, 1]^d`). Every `fit_rate` episodes (from the `fit_rate`-th
//! on) mixtures with `k_min..=k_max` full-covariance components are fitted to the
//! (task, ALP) points of the last `fit_rate` episodes and the lowest AIC (or BIC) is kept.
//! A proposal picks a component in proportion to its mean ALP, draws from it and clips to the
//! box; before the first fit, and with probability `random_task_ratio` after, the task is
//! uniform. A task the env rejects is no outcome and ALP-GMM does nothing with it (no ALP can be
//! measured without an episode).
//!
//! Defaults: the published paper's (Portelas et al. 2019: fit rate 250, k in 2..=10, 20% random
//! tasks), which are also the `ALPGMM` constructor's in TeachMyAgent (its benchmark runs used
//! 150, 2..=9 and 5%).

use std::collections::VecDeque;

use kdtree::KdTree;
use kdtree::distance::squared_euclidean;
use moc_api::teacher::{load_state, save_state};
use moc_api::{
    BoxSpace, EpisodeOutcome, MocError, Result, TaskSpec, TaskTarget, Teacher, TeacherConfig,
    TeacherInit,
};
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;
use serde::{Deserialize, Serialize};

use super::gmm::{self, Criterion, EmOptions, Gmm};
use super::{RewardSignal, bounded_space, check_unit, from_unit01, to_unit01};

/// Config of the `alp-gmm` teacher; defaults are Portelas et al. 2019's.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct AlpGmmConfig {
    /// Which part of the task to propose (default: the goal).
    pub target: TaskTarget,
    /// Episodes between refits, also the bootstrap length and the fitting window (250).
    pub fit_rate: usize,
    /// Smallest number of components tried (2).
    pub k_min: usize,
    /// Largest number of components tried (10).
    pub k_max: usize,
    /// Probability of a uniform task after the bootstrap (0.2).
    pub random_task_ratio: f64,
    /// Which outcome number is the reward (default: the episodic return, as the paper).
    pub reward: RewardSignal,
    /// If set, `[lo, hi]` rescales the reward to `[0, 1]` (TeachMyAgent's env reward bounds);
    /// default none (raw reward).
    pub reward_bounds: Option<[f32; 2]>,
    /// Model selection criterion (default AIC).
    pub criterion: Criterion,
    /// EM settings (max_iter 100, tol 1e-3, reg_covar 1e-6).
    pub em: EmOptions,
}

impl Default for AlpGmmConfig {
    fn default() -> Self {
        Self {
            target: TaskTarget::Goal,
            fit_rate: 250,
            k_min: 2,
            k_max: 10,
            random_task_ratio: 0.2,
            reward: RewardSignal::EpisodeReturn,
            reward_bounds: None,
            criterion: Criterion::Aic,
            em: EmOptions::default(),
        }
    }
}

#[typetag::serde(name = "alp-gmm")]
impl TeacherConfig for AlpGmmConfig {
    fn build(&self, init: &TeacherInit) -> Result<Box<dyn Teacher>> {
        let (env, seed) = (&init.env, init.seed);
        let space = bounded_space(self.target.space(env)?, "alp-gmm")?;
        if self.fit_rate < 2 {
            return Err(MocError::invalid(
                "teacher `alp-gmm`: fit_rate must be at least 2",
            ));
        }
        if self.k_min == 0 || self.k_min > self.k_max {
            return Err(MocError::invalid(format!(
                "teacher `alp-gmm`: need 1 <= k_min <= k_max, got k_min {} k_max {}",
                self.k_min, self.k_max
            )));
        }
        check_unit("alp-gmm", "random_task_ratio", self.random_task_ratio)?;
        self.em.validate("alp-gmm")?;
        Ok(Box::new(AlpGmmTeacher::new(self.clone(), space, seed)))
    }
}

moc_api::register_plugin!(
    Teacher,
    "alp-gmm",
    AlpGmmConfig,
    "ALP-GMM: Gaussian mixtures over (task, absolute learning progress), AIC-selected"
);

/// Everything that changes while the teacher runs (the checkpoint).
#[derive(Clone, Debug, Serialize, Deserialize)]
struct State {
    rng: ChaCha8Rng,
    /// Every observed task, normalised to `[0, 1]^d` (the kd-tree's points).
    tasks: Vec<Vec<f64>>,
    /// The reward of each of `tasks`.
    rewards: Vec<f64>,
    /// (task, ALP) of the last `fit_rate` episodes.
    window: VecDeque<Vec<f64>>,
    /// The current mixture over (task, ALP), after the first fit.
    gmm: Option<Gmm>,
    /// `(k, score)` of every fit of the last refit.
    last_scores: Vec<(usize, f64)>,
}

/// The teacher built by [`AlpGmmConfig`].
pub struct AlpGmmTeacher {
    config: AlpGmmConfig,
    space: BoxSpace,
    state: State,
    tree: KdTree<f64, usize, Vec<f64>>,
}

impl AlpGmmTeacher {
    fn new(config: AlpGmmConfig, space: BoxSpace, seed: u64) -> Self {
        let dim = space.dim();
        Self {
            config,
            space,
            state: State {
                rng: ChaCha8Rng::seed_from_u64(seed),
                tasks: vec![],
                rewards: vec![],
                window: VecDeque::new(),
                gmm: None,
                last_scores: vec![],
            },
            tree: KdTree::new(dim.max(1)),
        }
    }

    /// The current mixture over (normalised task, ALP), if fitted.
    pub fn gmm(&self) -> Option<&Gmm> {
        self.state.gmm.as_ref()
    }

    /// `(k, AIC or BIC)` of every candidate of the last refit.
    pub fn last_scores(&self) -> &[(usize, f64)] {
        &self.state.last_scores
    }

    fn rebuild_tree(&mut self) {
        self.tree = KdTree::new(self.space.dim().max(1));
        for (i, t) in self.state.tasks.iter().enumerate() {
            // Points are finite and of the right dimension: they were checked when observed.
            let _ = self.tree.add(t.clone(), i);
        }
    }

    fn refit(&mut self) {
        let data: Vec<Vec<f64>> = self.state.window.iter().cloned().collect();
        let ks = self.config.k_min..=self.config.k_max;
        let fitted = gmm::fit_best(
            &data,
            ks,
            self.config.criterion,
            &self.config.em,
            &mut self.state.rng,
        );
        if let Some((g, scores)) = fitted {
            self.state.gmm = Some(g);
            self.state.last_scores = scores;
        }
    }

    fn sample_unit(&mut self) -> Vec<f64> {
        let d = self.space.dim();
        let rng = &mut self.state.rng;
        let random = rng.random::<f64>() < self.config.random_task_ratio;
        match (&self.state.gmm, random) {
            (Some(g), false) => {
                let alps: Vec<f64> = g.means.iter().map(|m| m[d].max(0.0)).collect();
                super::sample_gmm_task(g, &alps, d, rng)
            }
            _ => (0..d).map(|_| rng.random::<f64>()).collect(),
        }
    }
}

impl Teacher for AlpGmmTeacher {
    fn propose(&mut self) -> TaskSpec {
        let u = self.sample_unit();
        self.config.target.task(from_unit01(&self.space, &u))
    }

    fn observe(&mut self, task: &TaskSpec, outcome: &EpisodeOutcome) {
        let Some(x) = self.config.target.get(task) else {
            return;
        };
        if !self.space.contains(x) {
            return;
        }
        let u = to_unit01(&self.space, x);
        let r = self.config.reward.value(outcome, self.config.reward_bounds);
        if !r.is_finite() {
            return;
        }
        let alp = match self.tree.nearest(&u, 1, &squared_euclidean) {
            Ok(nn) if !nn.is_empty() => (r - self.state.rewards[*nn[0].1]).abs(),
            _ => 0.0,
        };
        let i = self.state.tasks.len();
        if self.tree.add(u.clone(), i).is_err() {
            return;
        }
        self.state.tasks.push(u.clone());
        self.state.rewards.push(r);
        let mut point = u;
        point.push(alp);
        self.state.window.push_back(point);
        while self.state.window.len() > self.config.fit_rate {
            self.state.window.pop_front();
        }
        let n = self.state.tasks.len();
        if n >= self.config.fit_rate && n.is_multiple_of(self.config.fit_rate) {
            self.refit();
        }
    }

    fn save(&self) -> Result<serde_json::Value> {
        save_state(&self.state)
    }

    fn load(&mut self, state: serde_json::Value) -> Result<()> {
        let state: State = load_state(state)?;
        let d = self.space.dim();
        if state.tasks.iter().any(|t| t.len() != d) || state.tasks.len() != state.rewards.len() {
            return Err(MocError::invalid(format!(
                "teacher `alp-gmm`: checkpoint tasks do not match the task dimension {d}"
            )));
        }
        self.state = state;
        self.rebuild_tree();
        Ok(())
    }
}
