//! `plr`: Prioritized Level Replay (Jiang et al. 2021) over a finite set of tasks, after the
//! authors' `level_replay/level_sampler.py`.
//!
//! The levels are `n_levels` tasks drawn uniformly from the box when the teacher is built (from
//! its seed), or a given list. A proposal either replays a seen level or visits an unseen one
//! (uniformly). The replay probability is the fraction of levels seen (the paper's
//! "proportionate" schedule) unless `replay_prob` fixes it (always replay once every level is
//! seen, never before any is). Replay draws a seen level from
//! `P = (1 - staleness_coef) P_score + staleness_coef P_staleness`, `P_score` the rank transform
//! `h(S_i) = 1 / rank(S_i)^(1 / temperature)` (or the power transform `S_i^(1/temperature)`),
//! `P_staleness` proportional to the proposals since each level was last proposed.
//!
//! The teacher only sees episode outcomes, not per-step value errors, so the level score is
//! either the return's deviation from the level's running mean return (`|R - mean_before|`, a
//! value-error proxy; a first visit is compared to the mean over all earlier episodes) or
//! `1 - fractional_success`. The new score replaces the old by `S <- (1 - score_alpha) S +
//! score_alpha s` (`score_alpha` 1: replace, the authors' default).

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

/// Config of the `plr` teacher; defaults are the paper's (rank, beta 0.1, rho 0.1,
/// proportionate replay, 200 levels).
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
    /// Staleness mixing coefficient rho (0.1).
    pub staleness_coef: f64,
    /// Temperature of the (power) staleness transform (1.0).
    pub staleness_temperature: f64,
    /// Fixed replay probability (default none: the fraction of levels seen).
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
        let seen: Vec<usize> = (0..n).filter(|i| s.seen[*i]).collect();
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
        let n_seen = self.state.seen.iter().filter(|s| **s).count();
        let frac = n_seen as f64 / n as f64;
        let u: f64 = self.state.rng.random();
        let replay = match self.config.replay_prob {
            _ if n_seen == 0 => false,
            _ if n_seen == n => true,
            Some(p) => u < p,
            None => u < frac,
        };
        let i = if replay {
            let w = self.replay_weights();
            let seen: Vec<usize> = (0..n).filter(|i| self.state.seen[*i]).collect();
            choose(&w, &seen, &mut self.state.rng)
        } else {
            let unseen: Vec<usize> = (0..n).filter(|i| !self.state.seen[*i]).collect();
            unseen[self.state.rng.random_range(0..unseen.len())]
        };
        self.state.staleness.iter_mut().for_each(|s| *s += 1.0);
        self.state.staleness[i] = 0.0;
        let x = self.space.clip(&self.state.levels[i]);
        self.config.target.task(x)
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
        let state: State = load_state(state)?;
        let n = state.levels.len();
        let ok = n > 0
            && [
                state.scores.len(),
                state.seen.len(),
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
    use super::super::test_support::{check_contract, env, part};
    use super::*;

    #[test]
    fn plr_contract_bounds_seeds_and_checkpoint() {
        let small = PlrConfig {
            n_levels: 30,
            ..Default::default()
        };
        check_contract(&small, TaskTarget::Goal, 200);
        let start = PlrConfig {
            target: TaskTarget::InitialState,
            n_levels: 20,
            score: PlrScore::OneMinusSuccess,
            replay_prob: Some(0.5),
            ..Default::default()
        };
        check_contract(&start, TaskTarget::InitialState, 200);
    }

    #[test]
    fn plr_proposes_only_levels_and_rejects_levels_outside_the_box() {
        let mut t = PlrConfig::default().teacher(&env(), 2).unwrap();
        assert_eq!(t.levels().len(), 200);
        for _ in 0..300 {
            let task = t.propose();
            let x = part(&task, TaskTarget::Goal);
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
            let x = part(&task, TaskTarget::Goal);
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
