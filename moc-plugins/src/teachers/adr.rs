//! `adr`: Automatic Domain Randomisation (OpenAI et al. 2019), after TeachMyAgent's
//! implementation.
//!
//! The teacher keeps a current box `[lo_i, hi_i]` inside the task box, starting from an initial
//! point (default: uniform in the box, from the teacher's seed, as TeachMyAgent) or an initial
//! box. A proposal is uniform in the current box; with probability `boundary_sampling_p` one
//! random dimension is then pinned to one of its current boundaries (one that can still grow,
//! the other only if both can). Every observed task whose value equals a current boundary adds
//! its performance to that boundary's queue; when the queue holds `queue_len` values it is
//! emptied and the boundary moves outwards by `step_size` (a fraction of the dimension's width)
//! if the mean is `>= threshold_high`, inwards if it is `<= threshold_low` (never crossing the
//! other boundary nor leaving the task box).

use std::collections::VecDeque;

use moc_api::teacher::{load_state, save_state};
use moc_api::{
    BoxSpace, EnvSpec, EpisodeOutcome, MocError, Result, TaskSpec, TaskTarget, Teacher,
    TeacherConfig, TeacherInit,
};
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;
use serde::{Deserialize, Serialize};

use super::{RewardSignal, bounded_space, check_unit};

/// Config of the `adr` teacher. Defaults are TeachMyAgent's except the performance signal and
/// thresholds: TeachMyAgent thresholds episodic returns at (0, 500) (BipedalWalker); here the
/// default performance is success (the paper's choice) with thresholds (0.2, 0.8).
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct AdrConfig {
    /// Which part of the task to propose (default: the goal).
    pub target: TaskTarget,
    /// Starting point of the box (default none: uniform in the task box, seeded).
    pub initial_point: Option<Vec<f32>>,
    /// Starting box instead of a point (default none); must lie inside the task box.
    pub initial_box: Option<BoxSpace>,
    /// Probability of pinning one dimension to a boundary (0.5).
    pub boundary_sampling_p: f64,
    /// Boundary move, as a fraction of each dimension's width (0.05).
    pub step_size: f64,
    /// Performances per boundary before a decision (10).
    pub queue_len: usize,
    /// Shrink when the mean performance is at most this (0.2).
    pub threshold_low: f64,
    /// Expand when the mean performance is at least this (0.8).
    pub threshold_high: f64,
    /// Which outcome number is the performance (default: success, 1 or 0).
    pub reward: RewardSignal,
    /// If set, `[lo, hi]` rescales the performance to `[0, 1]` (default none).
    pub reward_bounds: Option<[f32; 2]>,
}

impl Default for AdrConfig {
    fn default() -> Self {
        Self {
            target: TaskTarget::Goal,
            initial_point: None,
            initial_box: None,
            boundary_sampling_p: 0.5,
            step_size: 0.05,
            queue_len: 10,
            threshold_low: 0.2,
            threshold_high: 0.8,
            reward: RewardSignal::Success,
            reward_bounds: None,
        }
    }
}

impl AdrConfig {
    /// Builds the concrete teacher.
    pub fn teacher(&self, env: &EnvSpec, seed: u64) -> Result<AdrTeacher> {
        let space = bounded_space(self.target.space(env)?, "adr")?;
        check_unit("adr", "boundary_sampling_p", self.boundary_sampling_p)?;
        if !(self.step_size > 0.0 && self.step_size.is_finite()) {
            return Err(MocError::invalid(format!(
                "teacher `adr`: step_size = {} must be positive",
                self.step_size
            )));
        }
        if self.queue_len == 0 {
            return Err(MocError::invalid("teacher `adr`: queue_len must be >= 1"));
        }
        if self.threshold_low.is_nan() || self.threshold_low >= self.threshold_high {
            return Err(MocError::invalid(format!(
                "teacher `adr`: need threshold_low < threshold_high, got {} and {}",
                self.threshold_low, self.threshold_high
            )));
        }
        let mut rng = ChaCha8Rng::seed_from_u64(seed);
        let (low, high) = match (&self.initial_point, &self.initial_box) {
            (Some(_), Some(_)) => {
                return Err(MocError::invalid(
                    "teacher `adr`: give initial_point or initial_box, not both",
                ));
            }
            (Some(p), None) => {
                space.check("initial_point", p)?;
                (p.clone(), p.clone())
            }
            (None, Some(b)) => {
                space.check("initial_box.low", &b.low)?;
                space.check("initial_box.high", &b.high)?;
                BoxSpace::new(b.low.clone(), b.high.clone())?;
                (b.low.clone(), b.high.clone())
            }
            (None, None) => {
                let p = space.sample(&mut rng);
                (p.clone(), p)
            }
        };
        let d = space.dim();
        Ok(AdrTeacher {
            config: self.clone(),
            state: State {
                rng,
                low,
                high,
                min_queues: vec![VecDeque::new(); d],
                max_queues: vec![VecDeque::new(); d],
                episodes: 0,
            },
            space,
        })
    }
}

#[typetag::serde(name = "adr")]
impl TeacherConfig for AdrConfig {
    fn build(&self, init: &TeacherInit) -> Result<Box<dyn Teacher>> {
        let (env, seed) = (&init.env, init.seed);
        Ok(Box::new(self.teacher(env, seed)?))
    }
}

moc_api::register_plugin!(
    Teacher,
    "adr",
    AdrConfig,
    "Automatic Domain Randomisation: a box grown/shrunk by boundary performance"
);

#[derive(Clone, Debug, Serialize, Deserialize)]
struct State {
    rng: ChaCha8Rng,
    /// Current lower boundaries.
    low: Vec<f32>,
    /// Current upper boundaries.
    high: Vec<f32>,
    /// Performances observed at each lower boundary since its last decision.
    min_queues: Vec<VecDeque<f64>>,
    /// Performances observed at each upper boundary since its last decision.
    max_queues: Vec<VecDeque<f64>>,
    /// Observed episodes.
    episodes: u64,
}

/// The teacher built by [`AdrConfig`].
pub struct AdrTeacher {
    config: AdrConfig,
    space: BoxSpace,
    state: State,
}

impl AdrTeacher {
    /// The current box `(low, high)`.
    pub fn current_box(&self) -> (&[f32], &[f32]) {
        (&self.state.low, &self.state.high)
    }

    fn step(&self, i: usize) -> f32 {
        (self.config.step_size * (self.space.high[i] as f64 - self.space.low[i] as f64)) as f32
    }
}

impl Teacher for AdrTeacher {
    fn propose(&mut self) -> TaskSpec {
        let s = &mut self.state;
        let mut x: Vec<f32> = s
            .low
            .iter()
            .zip(&s.high)
            .map(|(l, h)| {
                if l >= h {
                    *l
                } else {
                    s.rng.random_range(*l..=*h)
                }
            })
            .collect();
        let d = x.len();
        if d > 0 && s.rng.random::<f64>() < self.config.boundary_sampling_p {
            let i = s.rng.random_range(0..d);
            let min_capped = s.low[i] <= self.space.low[i];
            let max_capped = s.high[i] >= self.space.high[i];
            match (min_capped, max_capped) {
                (false, false) => {
                    x[i] = if s.rng.random::<f64>() < 0.5 {
                        s.low[i]
                    } else {
                        s.high[i]
                    }
                }
                (false, true) => x[i] = s.low[i],
                (true, false) => x[i] = s.high[i],
                (true, true) => {}
            }
        }
        self.config.target.task(self.space.clip(&x))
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
        self.state.episodes += 1;
        let (lo_t, hi_t) = (self.config.threshold_low, self.config.threshold_high);
        let q = self.config.queue_len;
        for (i, xi) in x.iter().enumerate() {
            let step = self.step(i);
            let (cur_min, cur_max) = (self.state.low[i], self.state.high[i]);
            let s = &mut self.state;
            if *xi == cur_min {
                s.min_queues[i].push_back(r);
                if s.min_queues[i].len() >= q {
                    let mean = s.min_queues[i].iter().sum::<f64>() / q as f64;
                    if mean >= hi_t {
                        s.low[i] = (s.low[i] - step).max(self.space.low[i]);
                    } else if mean <= lo_t {
                        s.low[i] = (s.low[i] + step).min(s.high[i]);
                    }
                    s.min_queues[i].clear();
                }
            }
            if *xi == cur_max {
                s.max_queues[i].push_back(r);
                if s.max_queues[i].len() >= q {
                    let mean = s.max_queues[i].iter().sum::<f64>() / q as f64;
                    if mean >= hi_t {
                        s.high[i] = (s.high[i] + step).min(self.space.high[i]);
                    } else if mean <= lo_t {
                        s.high[i] = (s.high[i] - step).max(s.low[i]);
                    }
                    s.max_queues[i].clear();
                }
            }
        }
    }

    fn save(&self) -> Result<serde_json::Value> {
        save_state(&self.state)
    }

    fn load(&mut self, state: serde_json::Value) -> Result<()> {
        let state: State = load_state(state)?;
        let d = self.space.dim();
        if [state.low.len(), state.high.len()] != [d, d]
            || state.min_queues.len() != d
            || state.max_queues.len() != d
        {
            return Err(MocError::invalid(format!(
                "teacher `adr`: checkpoint does not match the task dimension {d}"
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
    fn adr_contract_bounds_seeds_and_checkpoint() {
        check_contract(&AdrConfig::default(), TaskTarget::Goal, 300);
        let start = AdrConfig {
            target: TaskTarget::InitialState,
            queue_len: 3,
            ..Default::default()
        };
        check_contract(&start, TaskTarget::InitialState, 300);
    }

    fn width_after(success: bool, episodes: usize) -> Vec<f32> {
        let config = AdrConfig {
            initial_point: Some(vec![0.0, 2.0]),
            ..Default::default()
        };
        let mut t = config.teacher(&env(), 3).unwrap();
        for _ in 0..episodes {
            let task = t.propose();
            assert!(env().goal.unwrap().contains(&part(&task, TaskTarget::Goal)));
            let o = EpisodeOutcome {
                success,
                ..Default::default()
            };
            t.observe(&task, &o);
        }
        let (lo, hi) = t.current_box();
        lo.iter().zip(hi).map(|(l, h)| h - l).collect()
    }

    #[test]
    fn adr_expands_when_the_student_succeeds_and_not_when_it_fails() {
        let grown = width_after(true, 3000);
        let none = width_after(false, 3000);
        println!("adr: widths after 3000 successes {grown:?}, after 3000 failures {none:?}");
        // Full widths are 2 and 4.
        assert!(grown[0] >= 1.8 && grown[1] >= 3.6, "{grown:?}");
        assert_eq!(none, vec![0.0, 0.0]);
        // A box shrinks when the student fails at its boundaries (boundaries at the task box's
        // edge are never tested, as in TeachMyAgent, so start strictly inside).
        let config = AdrConfig {
            initial_box: Some(BoxSpace::new(vec![-0.5, 1.0], vec![0.5, 3.0]).unwrap()),
            ..Default::default()
        };
        let mut t = config.teacher(&env(), 1).unwrap();
        for _ in 0..3000 {
            let task = t.propose();
            t.observe(&task, &EpisodeOutcome::default());
        }
        let (lo, hi) = t.current_box();
        assert!(hi[0] - lo[0] < 0.1 && hi[1] - lo[1] < 0.2, "{lo:?} {hi:?}");
    }
}
