//! `custom/lp-bandit`: a learning-progress bandit over a discretised task box, after the
//! "Window" teacher of Teacher-Student Curriculum Learning (Matiisen et al., 2017).
//!
//! The box of the target (goal or initial state) is cut into `bins` intervals per dimension;
//! each cell is an arm. An arm's learning progress is `|slope|` of the least-squares line
//! through the competences (fractional success) of its last `window` episodes, in order. A
//! proposal tries every arm twice first (a slope needs two points), then picks the arm of
//! largest progress (ties at random), or a uniform arm with probability `explore`, and returns
//! a uniform point of that cell.

use std::collections::VecDeque;

use moc_api::serde_json;
use moc_api::teacher::{load_state, save_state};
use moc_api::{
    BoxSpace, EpisodeOutcome, MocError, Result, TaskSpec, TaskTarget, Teacher, TeacherConfig,
    TeacherInit,
};
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;
use serde::{Deserialize, Serialize};

/// Most cells a box may be cut into (`bins ^ dim`).
pub const MAX_CELLS: usize = 4096;

/// Config of `custom/lp-bandit`.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct LpBanditConfig {
    /// Which part of the task to propose (default: the goal).
    pub target: TaskTarget,
    /// Intervals per dimension (default 4).
    pub bins: usize,
    /// Episodes per arm the slope is fitted on (default 10, at least 2).
    pub window: usize,
    /// Probability of a uniform arm (default 0.2).
    pub explore: f32,
}

impl Default for LpBanditConfig {
    fn default() -> Self {
        Self {
            target: TaskTarget::Goal,
            bins: 4,
            window: 10,
            explore: 0.2,
        }
    }
}

#[typetag::serde(name = "custom/lp-bandit")]
impl TeacherConfig for LpBanditConfig {
    fn build(&self, init: &TeacherInit) -> Result<Box<dyn Teacher>> {
        Ok(Box::new(LpBandit::new(self, init)?))
    }
}

moc_api::register_plugin!(
    Teacher,
    "custom/lp-bandit",
    LpBanditConfig,
    "example crate: learning-progress bandit over a grid of the task box (TSCL window)"
);

/// Everything that changes, saved whole (RNG included).
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
struct State {
    rng: ChaCha8Rng,
    /// Last `window` competences of every arm, oldest first.
    history: Vec<VecDeque<f32>>,
}

/// The teacher built by [`LpBanditConfig`].
pub struct LpBandit {
    target: TaskTarget,
    space: BoxSpace,
    bins: usize,
    window: usize,
    explore: f32,
    state: State,
}

impl LpBandit {
    /// A bandit over `init.env`'s box of `config.target`; errors name the bad field.
    pub fn new(config: &LpBanditConfig, init: &TeacherInit) -> Result<Self> {
        let bad = |m: String| MocError::invalid(format!("teacher `custom/lp-bandit`: {m}"));
        if config.bins == 0 {
            return Err(bad("field `bins`: must be at least 1".into()));
        }
        if config.window < 2 {
            return Err(bad(
                "field `window`: must be at least 2 (a slope needs two points)".into(),
            ));
        }
        if !(0.0..=1.0).contains(&config.explore) {
            return Err(bad(format!(
                "field `explore`: {} is not in [0, 1]",
                config.explore
            )));
        }
        let space = config.target.space(&init.env)?.clone();
        if !space.is_bounded() {
            return Err(bad("the task box must be bounded".into()));
        }
        let cells = (0..space.dim()).try_fold(1usize, |n, _| {
            n.checked_mul(config.bins).filter(|n| *n <= MAX_CELLS)
        });
        let Some(cells) = cells else {
            return Err(bad(format!(
                "field `bins`: {}^{} cells exceed {MAX_CELLS}",
                config.bins,
                space.dim()
            )));
        };
        Ok(Self {
            target: config.target,
            space,
            bins: config.bins,
            window: config.window,
            explore: config.explore,
            state: State {
                rng: ChaCha8Rng::seed_from_u64(init.seed),
                history: vec![VecDeque::new(); cells],
            },
        })
    }

    /// Number of arms.
    pub fn cells(&self) -> usize {
        self.state.history.len()
    }

    /// The arm a point of the box falls in (points on the upper edge belong to the last bin).
    pub fn cell_of(&self, x: &[f32]) -> usize {
        let mut cell = 0;
        let mut stride = 1;
        for (d, v) in x.iter().enumerate() {
            let (l, h) = (self.space.low[d], self.space.high[d]);
            let i = if h > l {
                (((v - l) / (h - l)) * self.bins as f32).floor() as isize
            } else {
                0
            };
            cell += i.clamp(0, self.bins as isize - 1) as usize * stride;
            stride *= self.bins;
        }
        cell
    }

    /// `|slope|` of the least-squares line through an arm's recent competences; `None` with
    /// fewer than two.
    pub fn progress(&self, cell: usize) -> Option<f32> {
        let h = &self.state.history[cell];
        let n = h.len();
        if n < 2 {
            return None;
        }
        let mean_x = (n - 1) as f32 / 2.0;
        let mean_y = h.iter().sum::<f32>() / n as f32;
        let (mut sxy, mut sxx) = (0.0, 0.0);
        for (i, y) in h.iter().enumerate() {
            let dx = i as f32 - mean_x;
            sxy += dx * (y - mean_y);
            sxx += dx * dx;
        }
        Some((sxy / sxx).abs())
    }

    fn uniform_arm(&mut self, arms: &[usize]) -> usize {
        arms[self.state.rng.random_range(0..arms.len())]
    }

    fn choose_arm(&mut self) -> usize {
        let untried: Vec<usize> = (0..self.cells())
            .filter(|&c| self.state.history[c].len() < 2)
            .collect();
        if !untried.is_empty() {
            return self.uniform_arm(&untried);
        }
        if self.state.rng.random::<f32>() < self.explore {
            let all: Vec<usize> = (0..self.cells()).collect();
            return self.uniform_arm(&all);
        }
        let lp: Vec<f32> = (0..self.cells())
            .map(|c| self.progress(c).unwrap_or(0.0))
            .collect();
        let best = lp.iter().copied().fold(f32::NEG_INFINITY, f32::max);
        let ties: Vec<usize> = (0..self.cells()).filter(|&c| lp[c] == best).collect();
        self.uniform_arm(&ties)
    }

    /// A uniform point of `cell`.
    fn point_in(&mut self, mut cell: usize) -> Vec<f32> {
        let mut x = Vec::with_capacity(self.space.dim());
        for d in 0..self.space.dim() {
            let i = cell % self.bins;
            cell /= self.bins;
            let (l, h) = (self.space.low[d], self.space.high[d]);
            let u: f32 = self.state.rng.random();
            x.push(l + (i as f32 + u) / self.bins as f32 * (h - l));
        }
        // f32 rounding may land a hair outside the box.
        self.space.clip(&x)
    }
}

impl Teacher for LpBandit {
    fn propose(&mut self) -> TaskSpec {
        let cell = self.choose_arm();
        let x = self.point_in(cell);
        self.target.task(x)
    }

    fn observe(&mut self, task: &TaskSpec, outcome: &EpisodeOutcome) {
        // The trainer only reports tasks this teacher proposed (or the env's own tasks, which
        // set every settable part), so the target is always there.
        let Some(x) = self.target.get(task) else {
            return;
        };
        let cell = self.cell_of(x);
        let h = &mut self.state.history[cell];
        if h.len() == self.window {
            h.pop_front();
        }
        h.push_back(outcome.fractional_success);
    }

    fn save(&self) -> Result<serde_json::Value> {
        save_state(&self.state)
    }

    fn load(&mut self, state: serde_json::Value) -> Result<()> {
        let state: State = load_state(state)?;
        if state.history.len() != self.cells() {
            return Err(MocError::invalid(format!(
                "teacher `custom/lp-bandit`: the saved state has {} arms, this bandit {}",
                state.history.len(),
                self.cells()
            )));
        }
        self.state = state;
        Ok(())
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use moc_api::Environment;
    use moc_api::testkit::{FakeEnv, FakeEnvConfig};

    /// The test kit's fake env: goal box `[-1, 1]^2`.
    fn init(seed: u64) -> TeacherInit {
        let env = FakeEnv::new(FakeEnvConfig::default()).unwrap();
        TeacherInit::new(env.spec().clone(), seed)
    }

    fn outcome(c: f32) -> EpisodeOutcome {
        EpisodeOutcome {
            fractional_success: c,
            ..Default::default()
        }
    }

    fn goal(t: &TaskSpec) -> Vec<f32> {
        t.goal.clone().expect("proposes goals")
    }

    #[test]
    fn proposals_lie_in_the_cell_of_the_grid_they_were_drawn_for() {
        let mut t = LpBandit::new(&LpBanditConfig::default(), &init(1)).unwrap();
        assert_eq!(t.cells(), 16);
        assert_eq!(t.cell_of(&[-1.0, -1.0]), 0);
        assert_eq!(t.cell_of(&[1.0, 1.0]), 15);
        assert_eq!(t.cell_of(&[-0.4, 0.1]), 1 + 2 * 4);
        for _ in 0..200 {
            let x = goal(&t.propose());
            assert!(t.space.contains(&x), "{x:?}");
            let c = t.cell_of(&x);
            let p = t.point_in(c);
            assert_eq!(t.cell_of(&p), c);
        }
    }

    #[test]
    fn every_arm_is_tried_twice_then_the_learning_arm_wins() {
        // A student who improves on one cell only: competence there rises with every visit,
        // everywhere else it stays at 0.3. A bandit that ignores progress (or measures it with
        // the wrong sign) spreads its proposals over all 16 cells.
        let config = LpBanditConfig {
            explore: 0.1,
            ..Default::default()
        };
        let mut t = LpBandit::new(&config, &init(7)).unwrap();
        let learning = 6;
        let mut visits = 0u32;
        let mut tried = vec![0u32; 16];
        for round in 0..400 {
            let task = t.propose();
            let c = t.cell_of(&goal(&task));
            tried[c] += 1;
            let competence = if c == learning {
                visits += 1;
                (0.1 + 0.002 * visits as f32).min(1.0)
            } else {
                0.3
            };
            t.observe(&task, &outcome(competence));
            if round == 31 {
                assert!(tried.iter().all(|n| *n == 2), "{tried:?}");
            }
        }
        let share = (tried[learning] - 2) as f32 / (400 - 32) as f32;
        assert!(
            share > 0.8,
            "learning arm got {share} of the proposals: {tried:?}"
        );
    }

    #[test]
    fn save_and_load_continue_the_same_proposals_and_refuse_another_grid() {
        let mut a = LpBandit::new(&LpBanditConfig::default(), &init(3)).unwrap();
        for i in 0..50 {
            let task = a.propose();
            a.observe(&task, &outcome((i % 7) as f32 / 7.0));
        }
        let saved = a.save().unwrap();
        let mut b = LpBandit::new(&LpBanditConfig::default(), &init(99)).unwrap();
        b.load(saved.clone()).unwrap();
        for _ in 0..50 {
            assert_eq!(a.propose(), b.propose());
        }
        let coarse = LpBanditConfig {
            bins: 2,
            ..Default::default()
        };
        let mut c = LpBandit::new(&coarse, &init(3)).unwrap();
        let err = c.load(saved).unwrap_err().to_string();
        assert!(err.contains("16 arms"), "{err}");
    }

    #[test]
    fn bad_fields_are_errors_naming_them() {
        for (config, field) in [
            (
                LpBanditConfig {
                    bins: 0,
                    ..Default::default()
                },
                "bins",
            ),
            (
                LpBanditConfig {
                    bins: 100,
                    ..Default::default()
                },
                "bins",
            ),
            (
                LpBanditConfig {
                    window: 1,
                    ..Default::default()
                },
                "window",
            ),
            (
                LpBanditConfig {
                    explore: 1.5,
                    ..Default::default()
                },
                "explore",
            ),
        ] {
            let err = LpBandit::new(&config, &init(0))
                .err()
                .expect("rejected")
                .to_string();
            assert!(err.contains(&format!("field `{field}`")), "{err}");
        }
    }

    #[test]
    fn passes_the_teacher_contract_of_the_test_kit() {
        // In the box also while tasks are rejected, seeded, exact save/load through JSON, no
        // panic on 1-D or zero-width boxes: for goals and for start states.
        use moc_api::testkit::{TeacherCheck, check_teacher};
        check_teacher(&LpBanditConfig::default(), &TeacherCheck::goal(100)).unwrap();
        let starts = LpBanditConfig {
            target: TaskTarget::InitialState,
            ..Default::default()
        };
        check_teacher(&starts, &TeacherCheck::initial_state(100)).unwrap();
    }

    #[test]
    fn registered_under_its_typetag_name_and_read_from_a_manifest_table() {
        moc_api::registry::verify().unwrap();
        let spec = moc_api::serde_json::json!({ "type": "custom/lp-bandit", "bins": 3 });
        let config = moc_api::registry::typed_config::<dyn TeacherConfig>(
            moc_api::PluginKind::Teacher,
            &spec,
        )
        .unwrap();
        let json = moc_api::registry::config_json(&*config).unwrap();
        assert_eq!(json["bins"], 3);
        assert_eq!(json["window"], 10);
    }
}
