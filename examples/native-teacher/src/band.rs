//! The `native-band` teacher.

use std::collections::VecDeque;
use std::ffi::CStr;

use moc_api::native::{NativeTeacher, NativeTeacherInit};
use moc_api::rand::{Rng, SeedableRng};
use moc_api::rand_chacha::ChaCha8Rng;
use moc_api::{BoxSpace, EpisodeOutcome};
use serde::{Deserialize, Serialize};

/// Config: `{ type = "native-band", low = 0.2, high = 0.8, explore = 0.2, noise = 0.05, buffer = 256 }`.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct BandConfig {
    /// Lowest competence of a task worth replaying (default 0.2).
    pub low: f32,
    /// Highest competence of a task worth replaying (default 0.8).
    pub high: f32,
    /// Probability of a uniform task (default 0.2).
    pub explore: f32,
    /// Replay noise, as a fraction of the box width per dimension (default 0.05).
    pub noise: f32,
    /// Remembered tasks (default 256).
    pub buffer: usize,
}

impl Default for BandConfig {
    fn default() -> Self {
        Self {
            low: 0.2,
            high: 0.8,
            explore: 0.2,
            noise: 0.05,
            buffer: 256,
        }
    }
}

/// What the teacher saves: everything, RNG included.
#[derive(Serialize, Deserialize)]
struct State {
    rng: ChaCha8Rng,
    memory: VecDeque<(Vec<f32>, f32)>,
}

/// The teacher.
pub struct BandTeacher {
    config: BandConfig,
    task_box: BoxSpace,
    state: State,
}

impl BandTeacher {
    fn gaussian(&mut self) -> f32 {
        // Box-Muller from two uniforms of the teacher's own RNG.
        let u1: f32 = self.state.rng.random_range(f32::EPSILON..1.0);
        let u2: f32 = self.state.rng.random();
        (-2.0 * u1.ln()).sqrt() * (2.0 * std::f32::consts::PI * u2).cos()
    }
}

impl NativeTeacher for BandTeacher {
    const NAME: &'static CStr = c"native-band";
    const DESCRIPTION: &'static CStr =
        c"Rust native example: replays tasks of intermediate competence, perturbed";
    type Config = BandConfig;

    fn create(config: BandConfig, init: &NativeTeacherInit) -> Result<Self, String> {
        let c = &config;
        if !(0.0 <= c.low && c.low < c.high && c.high <= 1.0) {
            return Err(format!(
                "low {} and high {} must satisfy 0 <= low < high <= 1",
                c.low, c.high
            ));
        }
        let noise_ok = c.noise >= 0.0 && c.noise.is_finite();
        if !((0.0..=1.0).contains(&c.explore) && noise_ok) {
            return Err("explore must be in [0, 1] and noise finite and >= 0".into());
        }
        if c.buffer == 0 {
            return Err("buffer must be at least 1".into());
        }
        Ok(Self {
            task_box: init.task_box.clone(),
            state: State {
                rng: ChaCha8Rng::seed_from_u64(init.seed),
                memory: VecDeque::with_capacity(config.buffer),
            },
            config,
        })
    }

    fn propose(&mut self) -> Result<Vec<f32>, String> {
        let (low, high) = (self.config.low, self.config.high);
        let in_band: Vec<usize> = (0..self.state.memory.len())
            .filter(|&i| (low..=high).contains(&self.state.memory[i].1))
            .collect();
        let explore = self.state.rng.random::<f32>() < self.config.explore;
        if explore || in_band.is_empty() {
            return Ok(self.task_box.sample(&mut self.state.rng));
        }
        let pick = in_band[self.state.rng.random_range(0..in_band.len())];
        let mut x = self.state.memory[pick].0.clone();
        let widths: Vec<f32> = (self.task_box.high.iter().zip(&self.task_box.low))
            .map(|(h, l)| h - l)
            .collect();
        for (v, width) in x.iter_mut().zip(widths) {
            *v += self.config.noise * width * self.gaussian();
        }
        Ok(self.task_box.clip(&x))
    }

    fn observe(&mut self, task: &[f32], outcome: &EpisodeOutcome) -> Result<(), String> {
        self.remember(task, outcome.fractional_success);
        Ok(())
    }

    /// An infeasible task is remembered with competence 0: below the band, never replayed.
    fn task_rejected(&mut self, task: &[f32]) -> Result<(), String> {
        self.remember(task, 0.0);
        Ok(())
    }

    fn save(&self) -> Result<Vec<u8>, String> {
        moc_api::serde_json::to_vec(&self.state).map_err(|e| e.to_string())
    }

    fn load(&mut self, bytes: &[u8]) -> Result<(), String> {
        self.state = moc_api::serde_json::from_slice(bytes).map_err(|e| e.to_string())?;
        Ok(())
    }
}

impl BandTeacher {
    fn remember(&mut self, task: &[f32], competence: f32) {
        if self.state.memory.len() == self.config.buffer {
            self.state.memory.pop_front();
        }
        self.state.memory.push_back((task.to_vec(), competence));
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn init() -> NativeTeacherInit {
        NativeTeacherInit {
            task_box: BoxSpace::new(vec![-1.0, 0.0], vec![1.0, 4.0]).unwrap(),
            target: moc_api::TaskTarget::Goal,
            seed: 3,
            feasible: None,
            env: moc_api::EnvSpec {
                name: "t".into(),
                observation: BoxSpace::unbounded(2),
                action: BoxSpace::uniform(1, -1.0, 1.0),
                goal: Some(BoxSpace::new(vec![-1.0, 0.0], vec![1.0, 4.0]).unwrap()),
                initial_state: None,
                episode_length: 5,
                task_resample_every: 1,
                layout: None,
            },
        }
    }

    fn outcome(c: f32) -> EpisodeOutcome {
        EpisodeOutcome {
            fractional_success: c,
            ..Default::default()
        }
    }

    #[test]
    fn replays_only_tasks_in_the_band_and_stays_in_the_box() {
        let config = BandConfig {
            explore: 0.0,
            noise: 0.01,
            ..Default::default()
        };
        let mut t = BandTeacher::create(config, &init()).unwrap();
        t.observe(&[0.9, 3.9], &outcome(1.0)).unwrap(); // too easy
        t.observe(&[-0.9, 0.1], &outcome(0.0)).unwrap(); // too hard
        t.observe(&[0.0, 2.0], &outcome(0.5)).unwrap(); // in the band
        for _ in 0..50 {
            let x = t.propose().unwrap();
            assert!(t.task_box.contains(&x), "{x:?}");
            assert!(
                (x[0] - 0.0).abs() < 0.2 && (x[1] - 2.0).abs() < 0.4,
                "{x:?}"
            );
        }
    }

    #[test]
    fn save_and_load_resume_the_same_proposals() {
        let mut a = BandTeacher::create(BandConfig::default(), &init()).unwrap();
        for i in 0..20 {
            let x = a.propose().unwrap();
            a.observe(&x, &outcome(i as f32 / 20.0)).unwrap();
        }
        let saved = a.save().unwrap();
        let mut b = BandTeacher::create(BandConfig::default(), &init()).unwrap();
        b.load(&saved).unwrap();
        for _ in 0..20 {
            assert_eq!(a.propose().unwrap(), b.propose().unwrap());
        }
    }
}
