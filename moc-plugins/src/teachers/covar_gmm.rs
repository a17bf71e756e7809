//! `covar-gmm`: Covar-GMM (Moulin-Frier et al. 2014), after TeachMyAgent's implementation.
//!
//! Each observed episode adds the point (task, time, reward): the task normalised to
//! `[0, 1]^d`, the time its position `(n mod fit_rate) / fit_rate` in the current fitting
//! window. Every `fit_rate` episodes (once `n_bootstrap` are in) mixtures with `k_min..=k_max`
//! full-covariance components (the EM of [`super::gmm`]) are fitted to the last `fit_rate`
//! points and the lowest AIC (or BIC) is kept. A proposal picks a component in proportion to
//! its positive time-reward covariance (the learning progress; its absolute value with
//! `absolute_lp`), draws from it, marginalises to the task dims (drops time and reward) and
//! clips to the box; before the bootstrap ends, and with probability `random_task_ratio` after,
//! the task is uniform. A task the env rejects is no outcome and Covar-GMM does nothing with it.
//!
//! Defaults: TeachMyAgent's `CovarGMM` constructor (Portelas et al. 2019's Covar-GMM baseline:
//! fit rate 250, k in 2..=10, 20% random tasks; its benchmark runs used 150, 2..=14 and 10%).

use std::collections::VecDeque;

use moc_api::teacher::{load_state, save_state};
use moc_api::{
    BoxSpace, EnvSpec, EpisodeOutcome, MocError, Result, TaskSpec, TaskTarget, Teacher,
    TeacherConfig, TeacherInit,
};
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;
use serde::{Deserialize, Serialize};

use super::gmm::{self, Criterion, EmOptions, Gmm};
use super::{RewardSignal, bounded_space, check_unit, from_unit01, to_unit01};

/// Config of the `covar-gmm` teacher; defaults are TeachMyAgent's `CovarGMM` constructor's.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct CovarGmmConfig {
    /// Which part of the task to propose (default: the goal).
    pub target: TaskTarget,
    /// Episodes between refits, also the fitting window (250).
    pub fit_rate: usize,
    /// Uniform episodes before the first fit (default none: `fit_rate`).
    pub n_bootstrap: Option<usize>,
    /// Smallest number of components tried (2).
    pub k_min: usize,
    /// Largest number of components tried (10).
    pub k_max: usize,
    /// Probability of a uniform task after the bootstrap (0.2).
    pub random_task_ratio: f64,
    /// Use `|cov(time, reward)|` rather than its positive part (false).
    pub absolute_lp: bool,
    /// Which outcome number is the reward (default: the episodic return).
    pub reward: RewardSignal,
    /// If set, `[lo, hi]` rescales the reward to `[0, 1]` (default none).
    pub reward_bounds: Option<[f32; 2]>,
    /// Model selection criterion (default AIC).
    pub criterion: Criterion,
    /// EM settings (max_iter 100, tol 1e-3, reg_covar 1e-6).
    pub em: EmOptions,
}

impl Default for CovarGmmConfig {
    fn default() -> Self {
        Self {
            target: TaskTarget::Goal,
            fit_rate: 250,
            n_bootstrap: None,
            k_min: 2,
            k_max: 10,
            random_task_ratio: 0.2,
            absolute_lp: false,
            reward: RewardSignal::EpisodeReturn,
            reward_bounds: None,
            criterion: Criterion::Aic,
            em: EmOptions::default(),
        }
    }
}

impl CovarGmmConfig {
    /// Builds the concrete teacher.
    pub fn teacher(&self, env: &EnvSpec, seed: u64) -> Result<CovarGmmTeacher> {
        let space = bounded_space(self.target.space(env)?, "covar-gmm")?;
        if self.fit_rate < 2 {
            return Err(MocError::invalid(
                "teacher `covar-gmm`: fit_rate must be at least 2",
            ));
        }
        if self.k_min == 0 || self.k_min > self.k_max {
            return Err(MocError::invalid(format!(
                "teacher `covar-gmm`: need 1 <= k_min <= k_max, got k_min {} k_max {}",
                self.k_min, self.k_max
            )));
        }
        check_unit("covar-gmm", "random_task_ratio", self.random_task_ratio)?;
        self.em.validate("covar-gmm")?;
        Ok(CovarGmmTeacher {
            config: self.clone(),
            space,
            state: State {
                rng: ChaCha8Rng::seed_from_u64(seed),
                window: VecDeque::new(),
                episodes: 0,
                gmm: None,
                last_scores: vec![],
            },
        })
    }

    fn bootstrap(&self) -> usize {
        self.n_bootstrap.unwrap_or(self.fit_rate)
    }
}

#[typetag::serde(name = "covar-gmm")]
impl TeacherConfig for CovarGmmConfig {
    fn build(&self, init: &TeacherInit) -> Result<Box<dyn Teacher>> {
        let (env, seed) = (&init.env, init.seed);
        Ok(Box::new(self.teacher(env, seed)?))
    }
}

moc_api::register_plugin!(
    Teacher,
    "covar-gmm",
    CovarGmmConfig,
    "Covar-GMM: mixtures over (task, time, reward), sampled by time-reward covariance"
);

#[derive(Clone, Debug, Serialize, Deserialize)]
struct State {
    rng: ChaCha8Rng,
    /// (task, time, reward) of the last `fit_rate` episodes.
    window: VecDeque<Vec<f64>>,
    /// Observed episodes.
    episodes: u64,
    /// The current mixture over (task, time, reward), after the first fit.
    gmm: Option<Gmm>,
    /// `(k, score)` of every fit of the last refit.
    last_scores: Vec<(usize, f64)>,
}

/// The teacher built by [`CovarGmmConfig`].
pub struct CovarGmmTeacher {
    config: CovarGmmConfig,
    space: BoxSpace,
    state: State,
}

impl CovarGmmTeacher {
    /// The current mixture over (normalised task, time, reward), if fitted.
    pub fn gmm(&self) -> Option<&Gmm> {
        self.state.gmm.as_ref()
    }

    /// `(k, AIC or BIC)` of every candidate of the last refit.
    pub fn last_scores(&self) -> &[(usize, f64)] {
        &self.state.last_scores
    }

    /// The learning progress of each component: its time-reward covariance, positive part
    /// (or absolute value with `absolute_lp`).
    pub fn progress(&self) -> Vec<f64> {
        let Some(g) = &self.state.gmm else {
            return vec![];
        };
        let n = g.dim;
        g.covariances
            .iter()
            .map(|c| {
                let v = c[(n - 2) * n + (n - 1)];
                if self.config.absolute_lp {
                    v.abs()
                } else {
                    v.max(0.0)
                }
            })
            .collect()
    }

    fn sample_unit(&mut self) -> Vec<f64> {
        let d = self.space.dim();
        let bootstrapping = (self.state.episodes as usize) < self.config.bootstrap();
        let lp = self.progress();
        let rng = &mut self.state.rng;
        let random = bootstrapping || rng.random::<f64>() < self.config.random_task_ratio;
        match (&self.state.gmm, random) {
            (Some(g), false) => super::sample_gmm_task(g, &lp, d, rng),
            _ => (0..d).map(|_| rng.random::<f64>()).collect(),
        }
    }
}

impl Teacher for CovarGmmTeacher {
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
        let r = self.config.reward.value(outcome, self.config.reward_bounds);
        if !r.is_finite() {
            return;
        }
        let fit_rate = self.config.fit_rate;
        let s = &mut self.state;
        let time = (s.episodes as usize % fit_rate) as f64 / fit_rate as f64;
        let mut point = to_unit01(&self.space, x);
        point.push(time);
        point.push(r);
        s.window.push_back(point);
        while s.window.len() > fit_rate {
            s.window.pop_front();
        }
        s.episodes += 1;
        let n = s.episodes as usize;
        if n >= self.config.bootstrap() && n.is_multiple_of(fit_rate) {
            let data: Vec<Vec<f64>> = s.window.iter().cloned().collect();
            let ks = self.config.k_min..=self.config.k_max;
            let fitted = gmm::fit_best(
                &data,
                ks,
                self.config.criterion,
                &self.config.em,
                &mut s.rng,
            );
            if let Some((g, scores)) = fitted {
                s.gmm = Some(g);
                s.last_scores = scores;
            }
        }
    }

    fn save(&self) -> Result<serde_json::Value> {
        save_state(&self.state)
    }

    fn load(&mut self, state: serde_json::Value) -> Result<()> {
        let state: State = load_state(state)?;
        let d = self.space.dim() + 2;
        if state.window.iter().any(|p| p.len() != d)
            || state.gmm.as_ref().is_some_and(|g| g.dim != d)
        {
            return Err(MocError::invalid(format!(
                "teacher `covar-gmm`: checkpoint does not match the task dimension {}",
                d - 2
            )));
        }
        self.state = state;
        Ok(())
    }
}

#[cfg(test)]
mod tests {
    use moc_api::testkit::teacher::{
        TeacherCheck, check_teacher, learnable_quarter, synthetic_env as env,
    };

    use super::*;

    #[test]
    fn covar_gmm_passes_the_teacher_contract() {
        let small = CovarGmmConfig {
            fit_rate: 60,
            k_max: 4,
            ..Default::default()
        };
        check_teacher(&small, &TeacherCheck::goal(300)).unwrap();
        let start = CovarGmmConfig {
            target: TaskTarget::InitialState,
            fit_rate: 50,
            n_bootstrap: Some(100),
            k_min: 2,
            k_max: 3,
            absolute_lp: true,
            ..Default::default()
        };
        check_teacher(&start, &TeacherCheck::initial_state(300)).unwrap();
    }

    /// TeachMyAgent's `potential_ks = np.arange(2, 11)`: the first fit tries k = 2..=10.
    #[test]
    fn the_default_fit_tries_two_to_ten_components() {
        let mut t = CovarGmmConfig::default().teacher(&env(), 1).unwrap();
        let mut rng = ChaCha8Rng::seed_from_u64(3);
        let space = env().goal.unwrap();
        for _ in 0..250 {
            let task = t.propose();
            let o = moc_api::testkit::teacher::bump_outcome(
                task.goal.as_ref().unwrap(),
                &space,
                &mut rng,
            );
            t.observe(&task, &o);
        }
        let ks: Vec<usize> = t.last_scores().iter().map(|(k, _)| *k).collect();
        assert_eq!(ks, (2..=10).collect::<Vec<_>>());
    }

    #[test]
    fn covar_gmm_concentrates_on_the_progressing_quarter() {
        let config = CovarGmmConfig {
            k_max: 6,
            ..Default::default()
        };
        let mut t = config.teacher(&env(), 3).unwrap();
        let (share, uniform) = learnable_quarter(&mut t, 2000).unwrap();
        println!(
            "covar-gmm: k = {:?}, {:.1}% of proposals in the learnable quarter after 2000 \
             episodes (uniform: {:.1}%)",
            t.gmm().map(|g| g.k()),
            100.0 * share,
            100.0 * uniform
        );
        assert!(share >= 0.45, "covar-gmm share {share}");
    }
}
