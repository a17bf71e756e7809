//! `adr`: Automatic Domain Randomisation (OpenAI et al. 2019), after TeachMyAgent's
//! `teachers/algos/adr.py`.
//!
//! The teacher keeps a current box `[lo_i, hi_i]` inside the task box, starting from a point:
//! `initial_point`, else the target part of the env's feasible task (`TeacherInit::feasible_task`,
//! a task the env accepts), else a uniform point of the box (TeachMyAgent's rule without an
//! initial distribution; in the point maze that lands inside the wall for about a third of the
//! seeds, and then every proposal is rejected). `initial_box` starts from a box instead.
//!
//! A proposal is uniform in the current box; with probability `boundary_sampling_p` one random
//! dimension is then pinned to its lower or upper boundary (one of the two at random) unless both
//! boundaries sit at the task box's edge (`sample_task`: a boundary at the edge is still tested,
//! so it can pull back from the edge). Every observed task whose value equals a current boundary
//! adds its performance (the raw episode return by default, as the reference) to that
//! boundary's queue; when the queue holds `queue_len` values it is emptied and the boundary
//! moves outwards by `step_size` (task units) if the mean is `>= threshold_high`, inwards if it
//! is `<= threshold_low` (never crossing the other boundary nor leaving the task box).
//!
//! Thresholds are in the units of the performance signal and have no default: TeachMyAgent
//! refuses to run ADR without them (its benchmark's 0 and 180 are BipedalWalker returns). A task
//! the env rejects is no outcome and ADR does nothing with it.
//!
//! Defaults: TeachMyAgent's benchmark (`run_utils/teacher_args_handler.py`):
//! `boundary_sampling_p` 0.7, `step_size` 0.1, `queue_len` 10.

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

/// Config of the `adr` teacher; defaults are TeachMyAgent's benchmark, thresholds are required.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct AdrConfig {
    /// Which part of the task to propose (default: the goal).
    pub target: TaskTarget,
    /// Starting point of the box (default none: the env's feasible task).
    pub initial_point: Option<Vec<f32>>,
    /// Starting box instead of a point (default none); must lie inside the task box.
    pub initial_box: Option<BoxSpace>,
    /// Probability of pinning one dimension to a boundary (0.7).
    pub boundary_sampling_p: f64,
    /// Boundary move, in task units (0.1).
    pub step_size: f64,
    /// Performances per boundary before a decision (10).
    pub queue_len: usize,
    /// Shrink when the mean performance is at most this (required; `min_reward_thr`).
    pub threshold_low: Option<f64>,
    /// Expand when the mean performance is at least this (required; `max_reward_thr`).
    pub threshold_high: Option<f64>,
    /// Which outcome number is the performance (default: the episode return).
    pub reward: RewardSignal,
}

impl Default for AdrConfig {
    fn default() -> Self {
        Self {
            target: TaskTarget::Goal,
            initial_point: None,
            initial_box: None,
            boundary_sampling_p: 0.7,
            step_size: 0.1,
            queue_len: 10,
            threshold_low: None,
            threshold_high: None,
            reward: RewardSignal::EpisodeReturn,
        }
    }
}

impl AdrConfig {
    /// This config with the given thresholds.
    pub fn with_thresholds(low: f64, high: f64) -> Self {
        Self {
            threshold_low: Some(low),
            threshold_high: Some(high),
            ..Self::default()
        }
    }

    /// Builds the concrete teacher; its start point (when neither `initial_point` nor
    /// `initial_box` is given) is the target part of `feasible_task`, if set.
    pub fn teacher(
        &self,
        env: &EnvSpec,
        seed: u64,
        feasible_task: &TaskSpec,
    ) -> Result<AdrTeacher> {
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
        let (Some(lo_t), Some(hi_t)) = (self.threshold_low, self.threshold_high) else {
            return Err(MocError::invalid(
                "teacher `adr`: threshold_low and threshold_high are required, in the units of \
                 `reward` (the raw episode return by default; TeachMyAgent's BipedalWalker \
                 values were 0 and 180)",
            ));
        };
        if !(lo_t.is_finite() && hi_t.is_finite() && lo_t < hi_t) {
            return Err(MocError::invalid(format!(
                "teacher `adr`: need finite threshold_low < threshold_high, got {lo_t} and {hi_t}"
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
                space.check("teacher `adr`: initial_point", p)?;
                (p.clone(), p.clone())
            }
            (None, Some(b)) => {
                space.check("teacher `adr`: initial_box.low", &b.low)?;
                space.check("teacher `adr`: initial_box.high", &b.high)?;
                BoxSpace::new(b.low.clone(), b.high.clone())?;
                (b.low.clone(), b.high.clone())
            }
            (None, None) => match self.target.get(feasible_task) {
                Some(p) => {
                    space.check("teacher `adr`: the env's feasible task", p)?;
                    (p.to_vec(), p.to_vec())
                }
                None => {
                    let p = space.sample(&mut rng);
                    (p.clone(), p)
                }
            },
        };
        let d = space.dim();
        Ok(AdrTeacher {
            config: self.clone(),
            thresholds: (lo_t, hi_t),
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
        Ok(Box::new(self.teacher(
            &init.env,
            init.seed,
            &init.feasible_task,
        )?))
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
    /// (threshold_low, threshold_high).
    thresholds: (f64, f64),
    space: BoxSpace,
    state: State,
}

impl AdrTeacher {
    /// The current box `(low, high)`.
    pub fn current_box(&self) -> (&[f32], &[f32]) {
        (&self.state.low, &self.state.high)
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
            // The reference tests either boundary, capped or not, unless both are capped.
            if !(min_capped && max_capped) {
                x[i] = if s.rng.random::<f64>() < 0.5 {
                    s.low[i]
                } else {
                    s.high[i]
                };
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
        let r = self.config.reward.value(outcome, None);
        if !r.is_finite() {
            return;
        }
        self.state.episodes += 1;
        let (lo_t, hi_t) = self.thresholds;
        let q = self.config.queue_len;
        let step = self.config.step_size as f32;
        for (i, xi) in x.iter().enumerate() {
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
    use moc_api::testkit::teacher::{TeacherCheck, check_teacher, synthetic_env};

    use super::*;

    fn env() -> EnvSpec {
        synthetic_env()
    }

    fn goal(task: &TaskSpec) -> Vec<f32> {
        task.goal.clone().unwrap()
    }

    /// Success returns 1, failure 0: thresholds 0.2 and 0.8 in return units.
    fn config() -> AdrConfig {
        AdrConfig::with_thresholds(0.2, 0.8)
    }

    #[test]
    fn adr_passes_the_teacher_contract() {
        check_teacher(&config(), &TeacherCheck::goal(300)).unwrap();
        let start = AdrConfig {
            target: TaskTarget::InitialState,
            queue_len: 3,
            ..config()
        };
        check_teacher(&start, &TeacherCheck::initial_state(300)).unwrap();
    }

    #[test]
    fn thresholds_are_required_and_named() {
        let err = AdrConfig::default()
            .teacher(&env(), 0, &TaskSpec::default())
            .err()
            .unwrap()
            .to_string();
        assert!(
            err.contains("threshold_low and threshold_high are required"),
            "{err}"
        );
    }

    /// Without an initial point ADR starts from the env's feasible task (a uniform start lands
    /// in the point maze's wall for about a third of the seeds).
    #[test]
    fn the_start_point_is_the_envs_feasible_task() {
        let feasible = TaskSpec::with_goal(vec![0.25, 3.5]);
        let mut t = config().teacher(&env(), 9, &feasible).unwrap();
        assert_eq!(t.current_box(), (&[0.25, 3.5][..], &[0.25, 3.5][..]));
        assert_eq!(goal(&t.propose()), vec![0.25, 3.5]);
        // Without a feasible goal, TeachMyAgent's uniform point.
        let t = config().teacher(&env(), 9, &TaskSpec::default()).unwrap();
        assert_ne!(t.current_box().0, &[0.25, 3.5][..]);
        // A feasible task outside the box is an error naming it.
        let bad = TaskSpec::with_goal(vec![0.0, 9.0]);
        let err = config().teacher(&env(), 9, &bad).err().unwrap().to_string();
        assert!(err.contains("feasible task[1]"), "{err}");
    }

    /// Raw units: from the point (0, 2) every task sits on all four boundaries, so after 10
    /// episodes with a raw return of 150 (>= 100) each boundary moves out by exactly 0.1 task
    /// units (the old rule moved by 0.05 of the width, 0.2 in the second dimension, and its
    /// default success signal would not have moved at all).
    #[test]
    fn boundaries_move_by_step_size_on_the_raw_return() {
        let mut t = AdrConfig::with_thresholds(0.0, 100.0)
            .teacher(&env(), 3, &TaskSpec::with_goal(vec![0.0, 2.0]))
            .unwrap();
        let o = EpisodeOutcome {
            episode_return: 150.0,
            ..Default::default()
        };
        for _ in 0..10 {
            let task = t.propose();
            t.observe(&task, &o);
        }
        let (lo, hi) = t.current_box();
        let close = |a: &[f32], b: [f32; 2]| a.iter().zip(b).all(|(a, b)| (a - b).abs() < 1e-6);
        assert!(
            close(lo, [-0.1, 1.9]) && close(hi, [0.1, 2.1]),
            "{lo:?} {hi:?}"
        );
    }

    /// A dimension whose upper boundary sits at the box edge is still tested there, so failures
    /// pull it back (the old rule only pinned boundaries that could grow).
    #[test]
    fn a_boundary_at_the_box_edge_can_pull_back() {
        let config = AdrConfig {
            initial_box: Some(BoxSpace::new(vec![0.0, 1.0], vec![1.0, 3.0]).unwrap()),
            boundary_sampling_p: 1.0,
            ..config()
        };
        let mut t = config.teacher(&env(), 1, &TaskSpec::default()).unwrap();
        let failure = EpisodeOutcome::default();
        for _ in 0..400 {
            let task = t.propose();
            t.observe(&task, &failure);
        }
        let (lo, hi) = t.current_box();
        assert!(hi[0] < 1.0, "the edge boundary never moved: {lo:?} {hi:?}");
        // Both boundaries of a dimension at the edges: that dimension is never pinned.
        let full = AdrConfig {
            initial_box: Some(BoxSpace::new(vec![-1.0, 1.0], vec![1.0, 3.0]).unwrap()),
            boundary_sampling_p: 1.0,
            ..AdrConfig::with_thresholds(0.2, 0.8)
        };
        let mut t = full.teacher(&env(), 1, &TaskSpec::default()).unwrap();
        for _ in 0..400 {
            let task = t.propose();
            t.observe(&task, &failure);
        }
        assert_eq!((t.current_box().0[0], t.current_box().1[0]), (-1.0, 1.0));
    }

    fn width_after(success: bool, episodes: usize) -> Vec<f32> {
        let mut t = config()
            .teacher(&env(), 3, &TaskSpec::with_goal(vec![0.0, 2.0]))
            .unwrap();
        let r = f32::from(u8::from(success));
        for _ in 0..episodes {
            let task = t.propose();
            assert!(env().goal.unwrap().contains(&goal(&task)));
            let o = EpisodeOutcome {
                episode_return: r,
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
        // A box inside the task box shrinks when the student fails at its boundaries.
        let config = AdrConfig {
            initial_box: Some(BoxSpace::new(vec![-0.5, 1.0], vec![0.5, 3.0]).unwrap()),
            ..config()
        };
        let mut t = config.teacher(&env(), 1, &TaskSpec::default()).unwrap();
        for _ in 0..3000 {
            let task = t.propose();
            t.observe(&task, &EpisodeOutcome::default());
        }
        let (lo, hi) = t.current_box();
        assert!(hi[0] - lo[0] < 0.1 && hi[1] - lo[1] < 0.2, "{lo:?} {hi:?}");
    }
}
