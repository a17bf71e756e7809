//! `riac`: Robust Intelligent Adaptive Curiosity (Baranes & Oudeyer 2009), after
//! TeachMyAgent's implementation.
//!
//! Tasks are normalised to `[0, 1]^d`. A tree of regions starts with the whole box; every
//! observed (task, reward) is added to each region containing the task (each region keeps its
//! last `max_region_size + 1`). When a leaf holds more than `max_region_size` pairs it is split:
//! `n_split_attempts` random (dimension, threshold) cuts, each redrawn until both halves hold at
//! least `min_region_size` pairs (default `max_region_size / 20`), and the valid cut (no side narrower than
//! `min_dims_range_ratio` of the box) with the largest `|ALP_1 - ALP_2|` is kept; if none is
//! valid, the oldest `discard_ratio` of the leaf's pairs are dropped. A region's ALP is
//! `|mean(first half) - mean(second half)|` of its last `alp_window` rewards.
//!
//! A proposal is, with probability `mutation_ratio`, a Gaussian mutation (`mutation_std`) of the
//! lowest-reward task of a region chosen in proportion to ALP, clipped inside it; with
//! probability `random_task_ratio` a uniform task; otherwise uniform inside a region chosen in
//! proportion to ALP (uniformly when every ALP is 0). Regions are all tree nodes unless
//! `sampling_in_leaves_only`.
//!
//! A task the env rejects is no outcome and RIAC does nothing with it (the reference never
//! meets one): rejected tasks neither fill regions nor change ALPs.
//!
//! Defaults: TeachMyAgent's `RIAC` constructor, the settings of Portelas et al. 2019's RIAC
//! baseline (its benchmark runs used 150, 75 and 0.1 for `max_region_size`, `nb_split_attempts`
//! and `min_dims_range_ratio`).
//!
//! Differences from TeachMyAgent: children of a split take the ALP of the best cut (TeachMyAgent
//! takes the last attempt's), the split score is `|ALP_1 - ALP_2|` (TeachMyAgent's
//! `len(sub_reg1) * len(sub_reg2)` factor is the constant 4: the lengths of two-element lists),
//! the redraw loop gives up after 1000 cuts, and `mutation_std` is in normalised units.

use std::collections::VecDeque;

use moc_api::teacher::{load_state, save_state};
use moc_api::{
    BoxSpace, EnvSpec, EpisodeOutcome, MocError, Result, TaskSpec, TaskTarget, Teacher,
    TeacherConfig, TeacherInit,
};
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;
use serde::{Deserialize, Serialize};

use super::{RewardSignal, bounded_space, check_unit, from_unit01, std_normal, to_unit01};

/// Config of the `riac` teacher; defaults are TeachMyAgent's `RIAC` constructor's (Portelas et
/// al. 2019's RIAC baseline).
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct RiacConfig {
    /// Which part of the task to propose (default: the goal).
    pub target: TaskTarget,
    /// Pairs a leaf holds before it splits (200).
    pub max_region_size: usize,
    /// Rewards the ALP looks at (default none: `max_region_size`).
    pub alp_window: Option<usize>,
    /// Random cuts tried per split (50).
    pub n_split_attempts: usize,
    /// Pairs each half of a cut must hold (default none: `max_region_size / 20`, TeachMyAgent's
    /// `min_region_size`).
    pub min_region_size: Option<f64>,
    /// Sample only leaves rather than every node (false).
    pub sampling_in_leaves_only: bool,
    /// Narrowest allowed side of a region, as a fraction of the box (1/6).
    pub min_dims_range_ratio: f64,
    /// Fraction of a full leaf's oldest pairs dropped when no cut is valid (1/4).
    pub discard_ratio: f64,
    /// Probability of a uniform task (0.2).
    pub random_task_ratio: f64,
    /// Probability of mutating a region's worst task (0.1).
    pub mutation_ratio: f64,
    /// Standard deviation of that mutation, normalised units (0.1).
    pub mutation_std: f64,
    /// Which outcome number is the reward (default: the episodic return).
    pub reward: RewardSignal,
    /// If set, `[lo, hi]` rescales the reward to `[0, 1]` (default none).
    pub reward_bounds: Option<[f32; 2]>,
}

impl Default for RiacConfig {
    fn default() -> Self {
        Self {
            target: TaskTarget::Goal,
            max_region_size: 200,
            alp_window: None,
            n_split_attempts: 50,
            min_region_size: None,
            sampling_in_leaves_only: false,
            min_dims_range_ratio: 1.0 / 6.0,
            discard_ratio: 0.25,
            random_task_ratio: 0.2,
            mutation_ratio: 0.1,
            mutation_std: 0.1,
            reward: RewardSignal::EpisodeReturn,
            reward_bounds: None,
        }
    }
}

impl RiacConfig {
    /// Builds the concrete teacher.
    pub fn teacher(&self, env: &EnvSpec, seed: u64) -> Result<RiacTeacher> {
        let space = bounded_space(self.target.space(env)?, "riac")?;
        if self.max_region_size < 4 {
            return Err(MocError::invalid(
                "teacher `riac`: max_region_size must be at least 4",
            ));
        }
        if let Some(m) = self.min_region_size
            && !(m.is_finite() && m >= 0.0 && m <= self.max_region_size as f64 / 2.0)
        {
            return Err(MocError::invalid(format!(
                "teacher `riac`: min_region_size = {m} must lie in [0, max_region_size / 2 = {}]",
                self.max_region_size as f64 / 2.0
            )));
        }
        if self.alp_window == Some(0) {
            return Err(MocError::invalid("teacher `riac`: alp_window must be >= 1"));
        }
        check_unit("riac", "min_dims_range_ratio", self.min_dims_range_ratio)?;
        check_unit("riac", "discard_ratio", self.discard_ratio)?;
        check_unit("riac", "random_task_ratio", self.random_task_ratio)?;
        check_unit("riac", "mutation_ratio", self.mutation_ratio)?;
        check_unit(
            "riac",
            "random_task_ratio + mutation_ratio",
            self.random_task_ratio + self.mutation_ratio,
        )?;
        if !(self.mutation_std >= 0.0 && self.mutation_std.is_finite()) {
            return Err(MocError::invalid(format!(
                "teacher `riac`: mutation_std = {} must be >= 0",
                self.mutation_std
            )));
        }
        let d = space.dim();
        Ok(RiacTeacher {
            config: self.clone(),
            space,
            state: State {
                rng: ChaCha8Rng::seed_from_u64(seed),
                regions: vec![Region::new(vec![0.0; d], vec![1.0; d])],
                proposals: 0,
                episodes: 0,
                splits: 0,
            },
        })
    }
}

#[typetag::serde(name = "riac")]
impl TeacherConfig for RiacConfig {
    fn build(&self, init: &TeacherInit) -> Result<Box<dyn Teacher>> {
        let (env, seed) = (&init.env, init.seed);
        Ok(Box::new(self.teacher(env, seed)?))
    }
}

moc_api::register_plugin!(
    Teacher,
    "riac",
    RiacConfig,
    "RIAC: recursive region splits, regions sampled by absolute learning progress"
);

/// One node of the region tree, in normalised coordinates.
#[derive(Clone, Debug, Serialize, Deserialize)]
pub struct Region {
    /// Lower corner.
    pub low: Vec<f64>,
    /// Upper corner.
    pub high: Vec<f64>,
    /// Last rewards observed inside.
    rewards: VecDeque<f64>,
    /// The tasks of `rewards`.
    tasks: VecDeque<Vec<f64>>,
    /// Current absolute learning progress.
    pub alp: f64,
    /// Child indices (none or two).
    children: Vec<usize>,
}

impl Region {
    fn new(low: Vec<f64>, high: Vec<f64>) -> Self {
        Self {
            low,
            high,
            rewards: VecDeque::new(),
            tasks: VecDeque::new(),
            alp: 0.0,
            children: vec![],
        }
    }

    fn contains(&self, x: &[f64]) -> bool {
        x.iter()
            .zip(self.low.iter().zip(&self.high))
            .all(|(v, (l, h))| v >= l && v <= h)
    }

    fn sample(&self, rng: &mut impl Rng) -> Vec<f64> {
        self.low
            .iter()
            .zip(&self.high)
            .map(|(l, h)| l + rng.random::<f64>() * (h - l))
            .collect()
    }
}

/// `|mean(older half) - mean(newer half)|` of the last `window` rewards (0 for <= 2 rewards).
fn alp(rewards: &VecDeque<f64>, window: usize) -> f64 {
    let n = rewards.len();
    if n <= 2 {
        return 0.0;
    }
    let w = n.min(window);
    let half = w / 2;
    if half == 0 {
        return 0.0;
    }
    let mean = |a: usize, b: usize| rewards.range(a..b).sum::<f64>() / (b - a) as f64;
    (mean(n - w, n - half) - mean(n - half, n)).abs()
}

#[derive(Clone, Debug, Serialize, Deserialize)]
struct State {
    rng: ChaCha8Rng,
    /// The region tree; index 0 is the root.
    regions: Vec<Region>,
    /// Proposals made.
    proposals: u64,
    /// Observed episodes.
    episodes: u64,
    /// Successful splits.
    splits: u64,
}

/// The teacher built by [`RiacConfig`].
pub struct RiacTeacher {
    config: RiacConfig,
    space: BoxSpace,
    state: State,
}

impl RiacTeacher {
    /// Every region of the tree (index 0 is the root).
    pub fn regions(&self) -> &[Region] {
        &self.state.regions
    }

    fn window(&self) -> usize {
        self.config
            .alp_window
            .unwrap_or(self.config.max_region_size)
    }

    /// Indices of the regions proposals are drawn from.
    fn sampled_regions(&self) -> Vec<usize> {
        let r = &self.state.regions;
        (0..r.len())
            .filter(|i| !self.config.sampling_in_leaves_only || r[*i].children.is_empty())
            .collect()
    }

    /// A region drawn in proportion to its ALP (uniformly when all are 0).
    fn pick_region(&mut self) -> usize {
        let ids = self.sampled_regions();
        let alps: Vec<f64> = ids.iter().map(|i| self.state.regions[*i].alp).collect();
        let total: f64 = alps.iter().sum();
        let rng = &mut self.state.rng;
        if !(total > 0.0 && total.is_finite()) {
            return ids[rng.random_range(0..ids.len())];
        }
        let mut u = rng.random::<f64>() * total;
        for (i, a) in ids.iter().zip(&alps) {
            if u < *a {
                return *i;
            }
            u -= a;
        }
        *ids.last().expect("the root is always there")
    }

    fn mutate(&mut self) -> Vec<f64> {
        let j = self.pick_region();
        let std = self.config.mutation_std;
        let s = &mut self.state;
        let reg = &s.regions[j];
        let worst =
            (0..reg.rewards.len()).min_by(|a, b| reg.rewards[*a].total_cmp(&reg.rewards[*b]));
        let Some(w) = worst else {
            return reg.sample(&mut s.rng);
        };
        reg.tasks[w]
            .iter()
            .zip(reg.low.iter().zip(&reg.high))
            .map(|(t, (l, h))| {
                let v = t + std * std_normal(&mut s.rng);
                v.clamp(*l + 1e-5, (*h - 1e-5).max(*l + 1e-5))
            })
            .collect()
    }

    /// Tries to split region `j`; true on success.
    fn split(&mut self, j: usize) -> bool {
        let d = self.space.dim();
        let min_len = self
            .config
            .min_region_size
            .unwrap_or(self.config.max_region_size as f64 / 20.0);
        let min_range = self.config.min_dims_range_ratio;
        let window = self.window();
        let s = &mut self.state;
        let reg = &s.regions[j];
        let mut best: Option<(f64, usize, f64, [f64; 2])> = None;
        for _ in 0..self.config.n_split_attempts {
            let mut found = None;
            for _ in 0..1000 {
                let dim = s.rng.random_range(0..d);
                let thr = reg.low[dim] + s.rng.random::<f64>() * (reg.high[dim] - reg.low[dim]);
                let n1 = reg.tasks.iter().filter(|t| t[dim] <= thr).count();
                let n2 = reg.tasks.len() - n1;
                if n1 as f64 >= min_len && n2 as f64 >= min_len {
                    found = Some((dim, thr));
                    break;
                }
            }
            let Some((dim, thr)) = found else {
                continue;
            };
            let valid = (0..d).all(|i| {
                let (l, h) = (reg.low[i], reg.high[i]);
                let (w1, w2) = if i == dim {
                    (thr - l, h - thr)
                } else {
                    (h - l, h - l)
                };
                w1 >= min_range && w2 >= min_range
            });
            if !valid {
                continue;
            }
            let (mut r1, mut r2) = (VecDeque::new(), VecDeque::new());
            for (t, r) in reg.tasks.iter().zip(&reg.rewards) {
                if t[dim] <= thr {
                    r1.push_back(*r)
                } else {
                    r2.push_back(*r)
                }
            }
            let alps = [alp(&r1, window), alp(&r2, window)];
            let score = (alps[0] - alps[1]).abs();
            if best.as_ref().is_none_or(|b| score >= b.0) {
                best = Some((score, dim, thr, alps));
            }
        }
        let Some((_, dim, thr, alps)) = best else {
            let reg = &mut s.regions[j];
            let drop = ((self.config.max_region_size as f64 * self.config.discard_ratio) as usize)
                .min(reg.rewards.len());
            reg.rewards.drain(..drop);
            reg.tasks.drain(..drop);
            return false;
        };
        let reg = s.regions[j].clone();
        let mut c1 = Region::new(reg.low.clone(), reg.high.clone());
        c1.high[dim] = thr;
        let mut c2 = Region::new(reg.low.clone(), reg.high.clone());
        c2.low[dim] = thr;
        for (t, r) in reg.tasks.iter().zip(&reg.rewards) {
            let c = if t[dim] <= thr { &mut c1 } else { &mut c2 };
            c.tasks.push_back(t.clone());
            c.rewards.push_back(*r);
        }
        c1.alp = alps[0];
        c2.alp = alps[1];
        let n = s.regions.len();
        s.regions.push(c1);
        s.regions.push(c2);
        s.regions[j].children = vec![n, n + 1];
        s.splits += 1;
        true
    }
}

impl Teacher for RiacTeacher {
    fn propose(&mut self) -> TaskSpec {
        let mode: f64 = self.state.rng.random();
        let u = if mode < self.config.mutation_ratio {
            if self.state.proposals == 0 {
                self.state.regions[0].sample(&mut self.state.rng)
            } else {
                self.mutate()
            }
        } else if mode < self.config.mutation_ratio + self.config.random_task_ratio {
            self.state.regions[0].sample(&mut self.state.rng)
        } else {
            let j = self.pick_region();
            self.state.regions[j].sample(&mut self.state.rng)
        };
        self.state.proposals += 1;
        self.config.target.task(from_unit01(&self.space, &u))
    }

    fn observe(&mut self, task: &TaskSpec, outcome: &EpisodeOutcome) {
        let Some(x) = self.config.target.get(task) else {
            return;
        };
        if !self.space.contains(x) {
            return;
        }
        let u: Vec<f64> = to_unit01(&self.space, x)
            .into_iter()
            .map(|v| v.clamp(0.0, 1.0))
            .collect();
        let r = self.config.reward.value(outcome, self.config.reward_bounds);
        if !r.is_finite() {
            return;
        }
        self.state.episodes += 1;
        let cap = self.config.max_region_size + 1;
        let window = self.window();
        // Every region containing the task, depth first from the root.
        let mut stack = vec![0usize];
        let mut to_split = None;
        let mut touched = vec![];
        while let Some(j) = stack.pop() {
            let reg = &mut self.state.regions[j];
            if !reg.contains(&u) {
                continue;
            }
            touched.push(j);
            stack.extend(reg.children.iter().copied());
            reg.tasks.push_back(u.clone());
            reg.rewards.push_back(r);
            while reg.rewards.len() > cap {
                reg.rewards.pop_front();
                reg.tasks.pop_front();
            }
            if reg.children.is_empty() && reg.rewards.len() > self.config.max_region_size {
                to_split.get_or_insert(j);
            }
        }
        if let Some(j) = to_split {
            self.split(j);
        }
        for j in touched {
            let reg = &mut self.state.regions[j];
            reg.alp = alp(&reg.rewards, window);
        }
    }

    fn save(&self) -> Result<serde_json::Value> {
        save_state(&self.state)
    }

    fn load(&mut self, state: serde_json::Value) -> Result<()> {
        let state: State = load_state(state)?;
        let d = self.space.dim();
        let n = state.regions.len();
        let ok = n > 0
            && state.regions.iter().all(|r| {
                r.low.len() == d
                    && r.high.len() == d
                    && r.tasks.len() == r.rewards.len()
                    && r.tasks.iter().all(|t| t.len() == d)
                    && r.children.iter().all(|c| *c < n)
            });
        if !ok {
            return Err(MocError::invalid(format!(
                "teacher `riac`: checkpoint regions do not match the task dimension {d}"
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
    fn riac_passes_the_teacher_contract() {
        let small = RiacConfig {
            max_region_size: 40,
            ..Default::default()
        };
        check_teacher(&small, &TeacherCheck::goal(300)).unwrap();
        let start = RiacConfig {
            target: TaskTarget::InitialState,
            max_region_size: 30,
            sampling_in_leaves_only: true,
            ..Default::default()
        };
        check_teacher(&start, &TeacherCheck::initial_state(300)).unwrap();
    }

    #[test]
    fn alp_is_the_gap_between_half_window_means() {
        let r: VecDeque<f64> = [0.0, 0.0, 1.0, 1.0].into_iter().collect();
        assert_eq!(alp(&r, 10), 1.0);
        assert_eq!(alp(&r, 2), 0.0);
        assert_eq!(alp(&[1.0, 5.0].into_iter().collect(), 10), 0.0);
    }

    /// A learning strip holding 16 of 201 pairs (x in [0.84, 1], rewards rising) next to 185
    /// flat ones (x < 0.8): the best cut isolates the strip, which the old quarter rule
    /// (>= 50 pairs per half) forbade; `max_region_size / 20` = 10 allows it.
    #[test]
    fn a_split_can_carve_out_a_small_learning_region() {
        let config = RiacConfig {
            n_split_attempts: 500,
            ..Default::default()
        };
        let mut t = config.teacher(&env(), 1).unwrap();
        let space = env().goal.unwrap();
        let mut rng = ChaCha8Rng::seed_from_u64(2);
        for i in 0..201 {
            let (u0, r) = if i % 12 == 5 && i / 12 < 16 {
                (0.84 + 0.16 * rng.random::<f64>(), i as f64 / 200.0)
            } else {
                (0.8 * rng.random::<f64>(), 0.0)
            };
            let x = from_unit01(&space, &[u0, rng.random::<f64>()]);
            let o = EpisodeOutcome {
                episode_return: r as f32,
                ..Default::default()
            };
            t.observe(&TaskTarget::Goal.task(x), &o);
        }
        let regions = t.regions();
        assert_eq!(regions.len(), 3, "one split");
        let smallest = regions[1..].iter().map(|r| r.rewards.len()).min().unwrap();
        assert!(
            (10..50).contains(&smallest),
            "smallest child holds {smallest} pairs"
        );
        let strip = regions[1..]
            .iter()
            .find(|r| r.rewards.len() == smallest)
            .unwrap();
        assert!(strip.low[0] >= 0.8 && strip.alp > 0.0, "{strip:?}");
    }

    #[test]
    fn riac_splits_and_concentrates_on_the_progressing_quarter() {
        let mut t = RiacConfig::default().teacher(&env(), 3).unwrap();
        let (share, uniform) = learnable_quarter(&mut t, 2000).unwrap();
        let n = t.regions().len();
        println!(
            "riac: {n} regions, {:.1}% of proposals in the learnable quarter after 2000 \
             episodes (uniform: {:.1}%)",
            100.0 * share,
            100.0 * uniform
        );
        assert!(n >= 3, "no split");
        assert!(share >= 0.45, "riac share {share}");
    }
}
