//! `plr`: Prioritized Level Replay (Jiang et al. 2021) over a finite set of tasks, after the
//! authors' `level_replay/level_sampler.py` (and Syllabus' port, `curricula/plr/task_sampler.py`).
//!
//! The levels are `n_levels` tasks drawn uniformly from the box when the teacher is built (from
//! its seed), or a given list. A proposal either replays a seen level or visits an unseen one
//! (uniformly). Replay schedule (`sample_replay_decision`): no replay until the fraction of
//! levels seen reaches `rho` (the code's `rho`, default 1.0: every level is visited once before
//! any replay; not the paper's staleness coefficient, which is `staleness_coef`); then replay
//! with probability the fraction seen ("proportionate"), or `replay_prob` if given ("fixed",
//! always replaying once every level is seen). Replay draws a seen level from
//! `P = (1 - staleness_coef) P_score + staleness_coef P_staleness`, `P_score` the rank transform
//! `h(S_i) = 1 / rank(S_i)^(1 / temperature)` (or the power transform `S_i^(1/temperature)`),
//! `P_staleness` proportional to the proposals since each level was last proposed.
//!
//! The score. The paper scores a level by the mean absolute GAE of its last episode, `(1/T)
//! sum_t |sum_{k>=t} (gamma lambda)^(k-t) delta_k|` ("L1 value loss"), which needs the agent's
//! value estimates; a teacher sees only the episode's outcome ([`EpisodeOutcome`]), so the score
//! is either the return's deviation from the level's running mean return (`|R - mean_before|`,
//! a proxy of the value error: a value function fitted to the level's past returns errs by about
//! that much; a first visit is compared to the mean over all earlier episodes) or
//! `1 - fractional_success`. The new score replaces the old by `S <- (1 - score_alpha) S +
//! score_alpha s` (`score_alpha` 1: replace, the authors' default).
//!
//! A level the env rejects (e.g. a goal inside a wall) can never be played: it is marked
//! infeasible and leaves the level set (neither unseen nor replayable, and out of the fraction
//! seen, so that `rho = 1` can still be reached). If every level is infeasible, proposals are
//! uniform over all levels (and keep being rejected).
//!
//! Defaults: the paper's (rank transform, temperature beta 0.1, staleness coefficient 0.1,
//! proportionate schedule, and the code's rho 1.0, score_alpha 1.0; 200 levels, the Procgen
//! training set size).

use moc_api::teacher::{load_state, save_state};
use moc_api::{
    BoxSpace, EnvSpec, EpisodeOutcome, MocError, Result, TaskSpec, TaskTarget, Teacher,
    TeacherConfig, TeacherInit,
};
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;
use serde::{Deserialize, Serialize};

use super::{RewardSignal, bounded_space, check_unit};

/// How a level's score is computed from an episode on it.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "kebab-case")]
pub enum PlrScore {
    /// `|reward - running mean of the level's earlier rewards|` (the value-L1 proxy).
    #[default]
    ReturnDeviation,
    /// `1 - fractional_success`.
    OneMinusSuccess,
}

/// How scores become replay weights.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "kebab-case")]
pub enum ScoreTransform {
    /// `1 / rank^(1 / temperature)` (the paper's choice).
    #[default]
    Rank,
    /// `score^(1 / temperature)`.
    Power,
}

/// Config of the `plr` teacher; defaults are the paper's (rank, beta 0.1, staleness 0.1,
/// proportionate replay after every level is seen, 200 levels).
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct PlrConfig {
    /// Which part of the task to propose (default: the goal).
    pub target: TaskTarget,
    /// Number of levels drawn uniformly from the box at build time (200); ignored if `levels`.
    pub n_levels: usize,
    /// An explicit level set (default none: draw `n_levels`).
    pub levels: Option<Vec<Vec<f32>>>,
    /// Score of a level (default: return deviation).
    pub score: PlrScore,
    /// The reward the return deviation uses (default: the episodic return).
    pub reward: RewardSignal,
    /// If set, `[lo, hi]` rescales that reward to `[0, 1]` (default none).
    pub reward_bounds: Option<[f32; 2]>,
    /// Score-to-weight transform (rank).
    pub score_transform: ScoreTransform,
    /// Temperature beta of the score transform (0.1).
    pub temperature: f64,
    /// Staleness mixing coefficient, the paper's rho (0.1).
    pub staleness_coef: f64,
    /// Temperature of the (power) staleness transform (1.0).
    pub staleness_temperature: f64,
    /// Fraction of levels seen before any replay, the code's `rho` (1.0).
    pub rho: f64,
    /// Fixed replay probability once `rho` is reached (default none: the fraction of levels
    /// seen, the proportionate schedule).
    pub replay_prob: Option<f64>,
    /// Score moving-average rate, 1 = replace (1.0).
    pub score_alpha: f64,
}

impl Default for PlrConfig {
    fn default() -> Self {
        Self {
            target: TaskTarget::Goal,
            n_levels: 200,
            levels: None,
            score: PlrScore::ReturnDeviation,
            reward: RewardSignal::EpisodeReturn,
            reward_bounds: None,
            score_transform: ScoreTransform::Rank,
            temperature: 0.1,
            staleness_coef: 0.1,
            staleness_temperature: 1.0,
            rho: 1.0,
            replay_prob: None,
            score_alpha: 1.0,
        }
    }
}

impl PlrConfig {
    /// Builds the concrete teacher.
    pub fn teacher(&self, env: &EnvSpec, seed: u64) -> Result<PlrTeacher> {
        let space = bounded_space(self.target.space(env)?, "plr")?;
        check_unit("plr", "staleness_coef", self.staleness_coef)?;
        check_unit("plr", "score_alpha", self.score_alpha)?;
        check_unit("plr", "rho", self.rho)?;
        if let Some(p) = self.replay_prob {
            check_unit("plr", "replay_prob", p)?;
        }
        for (field, t) in [
            ("temperature", self.temperature),
            ("staleness_temperature", self.staleness_temperature),
        ] {
            if !(t > 0.0 && t.is_finite()) {
                return Err(MocError::invalid(format!(
                    "teacher `plr`: {field} = {t} must be positive"
                )));
            }
        }
        let mut rng = ChaCha8Rng::seed_from_u64(seed);
        let levels = match &self.levels {
            Some(levels) => {
                for (i, l) in levels.iter().enumerate() {
                    space.check(&format!("levels[{i}]"), l)?;
                }
                levels.clone()
            }
            None => (0..self.n_levels).map(|_| space.sample(&mut rng)).collect(),
        };
        if levels.is_empty() {
            return Err(MocError::invalid("teacher `plr`: the level set is empty"));
        }
        let n = levels.len();
        Ok(PlrTeacher {
            config: self.clone(),
            space,
            state: State {
                rng,
                levels,
                scores: vec![0.0; n],
                seen: vec![false; n],
                infeasible: vec![false; n],
                staleness: vec![0.0; n],
                return_mean: vec![0.0; n],
                visits: vec![0; n],
                global_mean: 0.0,
                episodes: 0,
            },
        })
    }
}

#[typetag::serde(name = "plr")]
impl TeacherConfig for PlrConfig {
    fn build(&self, init: &TeacherInit) -> Result<Box<dyn Teacher>> {
        let (env, seed) = (&init.env, init.seed);
        Ok(Box::new(self.teacher(env, seed)?))
    }
}

moc_api::register_plugin!(
    Teacher,
    "plr",
    PlrConfig,
    "Prioritized Level Replay over a finite task set (rank-prioritised, staleness-mixed)"
);

#[derive(Clone, Debug, Serialize, Deserialize)]
struct State {
    rng: ChaCha8Rng,
    /// The level set (saved: it depends on the build seed).
    levels: Vec<Vec<f32>>,
    /// Level scores.
    scores: Vec<f64>,
    /// Whether each level has been observed.
    seen: Vec<bool>,
    /// Whether the env rejected each level.
    #[serde(default)]
    infeasible: Vec<bool>,
    /// Proposals since each level was last proposed.
    staleness: Vec<f64>,
    /// Running mean reward of each level.
    return_mean: Vec<f64>,
    /// Observed episodes per level.
    visits: Vec<u64>,
    /// Running mean reward over every observed episode.
    global_mean: f64,
    /// Observed episodes.
    episodes: u64,
}

/// The teacher built by [`PlrConfig`].
pub struct PlrTeacher {
    config: PlrConfig,
    space: BoxSpace,
    state: State,
}

/// Index drawn in proportion to `w` (uniform over `fallback` indices when `w` sums to 0).
fn choose(w: &[f64], fallback: &[usize], rng: &mut impl Rng) -> usize {
    let total: f64 = w.iter().sum();
    if total > 0.0 && total.is_finite() {
        let mut u = rng.random::<f64>() * total;
        let mut last = 0;
        for (i, v) in w.iter().enumerate() {
            if *v > 0.0 {
                last = i;
                if u < *v {
                    return i;
                }
                u -= v;
            }
        }
        last
    } else {
        fallback[rng.random_range(0..fallback.len())]
    }
}

impl PlrTeacher {
    /// The level set.
    pub fn levels(&self) -> &[Vec<f32>] {
        &self.state.levels
    }

    /// The current level scores.
    pub fn scores(&self) -> &[f64] {
        &self.state.scores
    }

    /// The replay distribution over the levels (zero for unseen levels).
    pub fn replay_weights(&self) -> Vec<f64> {
        let s = &self.state;
        let c = &self.config;
        let n = s.levels.len();
        let seen: Vec<usize> = (0..n).filter(|i| self.replayable(*i)).collect();
        let mut w = vec![0.0; n];
        match c.score_transform {
            ScoreTransform::Rank => {
                let mut order = seen.clone();
                order.sort_by(|a, b| s.scores[*b].total_cmp(&s.scores[*a]).then(a.cmp(b)));
                for (rank, i) in order.iter().enumerate() {
                    w[*i] = 1.0 / ((rank + 1) as f64).powf(1.0 / c.temperature);
                }
            }
            ScoreTransform::Power => {
                // The authors add 1e-3 only without staleness, so that zero scores stay drawable.
                let eps = if c.staleness_coef > 0.0 { 0.0 } else { 1e-3 };
                for i in &seen {
                    w[*i] = (s.scores[*i].max(0.0) + eps).powf(1.0 / c.temperature);
                }
            }
        }
        normalise(&mut w);
        if c.staleness_coef > 0.0 {
            let mut st = vec![0.0; n];
            for i in &seen {
                st[*i] = s.staleness[*i].powf(1.0 / c.staleness_temperature);
            }
            normalise(&mut st);
            for (w, st) in w.iter_mut().zip(&st) {
                *w = (1.0 - c.staleness_coef) * *w + c.staleness_coef * st;
            }
        }
        w
    }

    fn level_of(&self, x: &[f32]) -> Option<usize> {
        self.state.levels.iter().position(|l| l.as_slice() == x)
    }

    /// A seen level the env did not reject.
    fn replayable(&self, i: usize) -> bool {
        self.state.seen[i] && !self.state.infeasible[i]
    }

    /// Levels the env rejected.
    pub fn infeasible_levels(&self) -> usize {
        self.state.infeasible.iter().filter(|f| **f).count()
    }

    /// Whether to replay (`sample_replay_decision`): the fraction of feasible levels seen must
    /// reach `rho`; then always once every one is seen, else with probability `replay_prob` or
    /// (proportionate) the fraction seen.
    fn replay_decision(&mut self, n_seen: usize, n_feasible: usize) -> bool {
        if n_seen == 0 {
            return false;
        }
        let seen = n_seen as f64 / n_feasible as f64;
        if seen < self.config.rho {
            return false;
        }
        if n_seen == n_feasible {
            return true;
        }
        let u: f64 = self.state.rng.random();
        u < self.config.replay_prob.unwrap_or(seen)
    }
}

fn normalise(w: &mut [f64]) {
    let z: f64 = w.iter().sum();
    if z > 0.0 && z.is_finite() {
        w.iter_mut().for_each(|v| *v /= z);
    }
}

impl Teacher for PlrTeacher {
    fn propose(&mut self) -> TaskSpec {
        let n = self.state.levels.len();
        let feasible: Vec<usize> = (0..n).filter(|i| !self.state.infeasible[*i]).collect();
        let i = if feasible.is_empty() {
            self.state.rng.random_range(0..n)
        } else {
            let n_seen = feasible.iter().filter(|i| self.state.seen[**i]).count();
            if self.replay_decision(n_seen, feasible.len()) {
                let w = self.replay_weights();
                let seen: Vec<usize> = (0..n).filter(|i| self.replayable(*i)).collect();
                choose(&w, &seen, &mut self.state.rng)
            } else {
                let unseen: Vec<usize> = feasible
                    .iter()
                    .copied()
                    .filter(|i| !self.state.seen[*i])
                    .collect();
                unseen[self.state.rng.random_range(0..unseen.len())]
            }
        };
        self.state.staleness.iter_mut().for_each(|s| *s += 1.0);
        self.state.staleness[i] = 0.0;
        let x = self.space.clip(&self.state.levels[i]);
        self.config.target.task(x)
    }

    /// The level can never be played: it leaves the level set.
    fn task_rejected(&mut self, task: &TaskSpec) {
        if let Some(i) = self.config.target.get(task).and_then(|x| self.level_of(x)) {
            self.state.infeasible[i] = true;
        }
    }

    fn observe(&mut self, task: &TaskSpec, outcome: &EpisodeOutcome) {
        let Some(x) = self.config.target.get(task) else {
            return;
        };
        let Some(i) = self.level_of(x) else {
            return;
        };
        let r = self.config.reward.value(outcome, self.config.reward_bounds);
        let score = match self.config.score {
            PlrScore::ReturnDeviation => {
                if !r.is_finite() {
                    return;
                }
                let s = &self.state;
                let reference = if s.visits[i] > 0 {
                    s.return_mean[i]
                } else {
                    s.global_mean
                };
                (r - reference).abs()
            }
            PlrScore::OneMinusSuccess => 1.0 - outcome.fractional_success as f64,
        };
        if !score.is_finite() {
            return;
        }
        let s = &mut self.state;
        if r.is_finite() {
            s.visits[i] += 1;
            s.return_mean[i] += (r - s.return_mean[i]) / s.visits[i] as f64;
            s.episodes += 1;
            s.global_mean += (r - s.global_mean) / s.episodes as f64;
        }
        let a = self.config.score_alpha;
        s.scores[i] = if s.seen[i] {
            (1.0 - a) * s.scores[i] + a * score
        } else {
            score
        };
        s.seen[i] = true;
    }

    fn save(&self) -> Result<serde_json::Value> {
        save_state(&self.state)
    }

    fn load(&mut self, state: serde_json::Value) -> Result<()> {
        let mut state: State = load_state(state)?;
        let n = state.levels.len();
        if state.infeasible.is_empty() {
            state.infeasible = vec![false; n];
        }
        let ok = n > 0
            && [
                state.scores.len(),
                state.seen.len(),
                state.infeasible.len(),
                state.staleness.len(),
                state.return_mean.len(),
                state.visits.len(),
            ]
            .iter()
            .all(|l| *l == n)
            && state.levels.iter().all(|l| l.len() == self.space.dim());
        if !ok {
            return Err(MocError::invalid(format!(
                "teacher `plr`: checkpoint levels do not match the task dimension {}",
                self.space.dim()
            )));
        }
        self.state = state;
        Ok(())
    }
}

#[cfg(test)]
mod tests {
    use moc_api::testkit::teacher::{TeacherCheck, check_teacher, synthetic_env};

    use super::*;

    fn env() -> EnvSpec {
        synthetic_env()
    }

    fn goal(task: &TaskSpec) -> Vec<f32> {
        task.goal.clone().unwrap()
    }

    #[test]
    fn plr_passes_the_teacher_contract() {
        let small = PlrConfig {
            n_levels: 30,
            ..Default::default()
        };
        check_teacher(&small, &TeacherCheck::goal(200)).unwrap();
        let start = PlrConfig {
            target: TaskTarget::InitialState,
            n_levels: 20,
            score: PlrScore::OneMinusSuccess,
            rho: 0.5,
            replay_prob: Some(0.5),
            ..Default::default()
        };
        check_teacher(&start, &TeacherCheck::initial_state(200)).unwrap();
    }

    #[test]
    fn plr_proposes_only_levels_and_rejects_levels_outside_the_box() {
        let mut t = PlrConfig::default().teacher(&env(), 2).unwrap();
        assert_eq!(t.levels().len(), 200);
        for _ in 0..300 {
            let task = t.propose();
            let x = goal(&task);
            assert!(t.levels().contains(&x));
            t.observe(&task, &EpisodeOutcome::default());
        }
        let bad = PlrConfig {
            levels: Some(vec![vec![0.0, 1.0], vec![0.0, 9.0]]),
            ..Default::default()
        };
        let err = bad.teacher(&env(), 0).err().unwrap().to_string();
        assert!(err.contains("levels[1][1]"), "{err}");
    }

    /// rho = 1: the first n proposals visit the n levels once each (the old proportionate
    /// schedule from the start replayed with probability 1/n after the first level).
    #[test]
    fn every_level_is_visited_once_before_any_replay() {
        for seed in 0..5 {
            let config = PlrConfig {
                n_levels: 20,
                ..Default::default()
            };
            let mut t = config.teacher(&env(), seed).unwrap();
            let mut visited = std::collections::HashSet::new();
            for _ in 0..20 {
                let task = t.propose();
                assert!(
                    visited.insert(format!("{:?}", goal(&task))),
                    "seed {seed}: a replay"
                );
                let o = EpisodeOutcome {
                    episode_return: visited.len() as f32,
                    ..Default::default()
                };
                t.observe(&task, &o);
            }
        }
    }

    /// A rejected level leaves the set: the others are all visited, then replayed, and the
    /// rejected one is never proposed again (the old teacher kept it unseen, so it kept
    /// proposing it, and with rho = 1 would never have replayed).
    #[test]
    fn a_rejected_level_is_never_proposed_again() {
        let levels: Vec<Vec<f32>> = (0..10).map(|i| vec![0.0, 0.4 * i as f32]).collect();
        let config = PlrConfig {
            levels: Some(levels.clone()),
            ..Default::default()
        };
        let mut t = config.teacher(&env(), 4).unwrap();
        let wall = levels[3].clone();
        let mut after = vec![];
        for step in 0..300 {
            let task = t.propose();
            let x = goal(&task);
            if x == wall {
                assert_eq!(t.infeasible_levels(), 0, "proposed again at step {step}");
                t.task_rejected(&task);
                continue;
            }
            after.push(x);
            let o = EpisodeOutcome {
                episode_return: (step % 7) as f32,
                ..Default::default()
            };
            t.observe(&task, &o);
        }
        assert_eq!(t.infeasible_levels(), 1);
        let distinct: std::collections::HashSet<String> =
            after.iter().map(|x| format!("{x:?}")).collect();
        assert_eq!(distinct.len(), 9, "every feasible level visited");
        assert!(after.len() >= 299, "replays happen");
        // All levels rejected: proposals stay in the level set, no panic.
        let mut t = config.teacher(&env(), 4).unwrap();
        for _ in 0..50 {
            let task = t.propose();
            assert!(levels.contains(&goal(&task)));
            t.task_rejected(&task);
        }
        assert_eq!(t.infeasible_levels(), 10);
    }

    /// Ten levels; level 3's return swings (a large, lasting return deviation), the others'
    /// is constant: PLR must replay level 3 most.
    #[test]
    fn plr_replays_the_highest_scoring_level_most() {
        let levels: Vec<Vec<f32>> = (0..10).map(|i| vec![0.0, 0.4 * i as f32]).collect();
        let config = PlrConfig {
            levels: Some(levels.clone()),
            ..Default::default()
        };
        let mut t = config.teacher(&env(), 5).unwrap();
        let mut counts = [0usize; 10];
        let mut swing = false;
        for step in 0..1000 {
            let task = t.propose();
            let x = goal(&task);
            let i = levels.iter().position(|l| *l == x).unwrap();
            if step >= 200 {
                counts[i] += 1;
            }
            let r = if i == 3 {
                swing = !swing;
                if swing { 10.0 } else { 0.0 }
            } else {
                1.0
            };
            let o = EpisodeOutcome {
                episode_return: r,
                ..Default::default()
            };
            t.observe(&task, &o);
        }
        println!("plr: proposals per level over episodes 200..1000: {counts:?}");
        let best = (0..10).max_by_key(|i| counts[*i]).unwrap();
        assert_eq!(best, 3, "{counts:?}");
        assert!(counts[3] >= 600, "{counts:?}");
    }
}
