//! Step 4 of an iteration: the checkpoint, and resuming from one.
//!
//! A checkpoint is taken after the update (and evaluation) during which `env_steps` crossed a
//! multiple of `checkpoint_every`. It holds the complete state of the run, including every env
//! copy's running episode as an [`EpisodeTrace`]: its reset seed, its plan and the actions
//! since the reset. Envs are deterministic by contract (same seed, task and actions, same
//! trajectory), so a resume rebuilds each running episode by replaying its actions, checks the
//! replay ends on the recorded observation, and goes on exactly as the uninterrupted run did.
//! Taking checkpoints therefore never changes training.

use anyhow::Context;
use moc_api::{EpisodePlan, Info};
use rand_chacha::ChaCha8Rng;
use serde::{Deserialize, Serialize};

use super::rollout::{HeldTarget, Slot};
use super::{EpisodeRecord, EvalRow, Trainer, first_non_finite};

/// Resumable state of a run.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct Checkpoint {
    /// Env steps done.
    pub env_steps: u64,
    /// Updates done.
    pub updates: u64,
    /// Training episodes finished.
    pub episodes: u64,
    /// Tasks the env rejected so far.
    pub rejected_tasks: u64,
    /// [`moc_api::Agent::save`] bytes (hex in JSON).
    #[serde(with = "hex_bytes")]
    pub agent: Vec<u8>,
    /// [`moc_api::Curriculum::save`] state (also the teacher's or the env-task sampler's).
    pub curriculum: serde_json::Value,
    /// The trainer's RNG (reset seeds).
    pub rng: ChaCha8Rng,
    /// The trainer's RNG of target tasks.
    pub task_rng: ChaCha8Rng,
    /// The running episode of every env copy, in copy order.
    pub running: Vec<EpisodeTrace>,
    /// Every env copy's held target task and the episodes it served, in copy order.
    #[serde(with = "exact_targets")]
    pub targets: Vec<Option<HeldTarget>>,
    /// The last 20 training episodes (floats stored as bits: exact through JSON).
    #[serde(with = "exact_records")]
    pub recent: Vec<EpisodeRecord>,
    /// Evaluations so far (floats stored as bits: exact through JSON).
    #[serde(with = "exact_rows")]
    pub eval_rows: Vec<EvalRow>,
    /// Wall-clock seconds so far.
    pub wall_seconds: f64,
}

/// An env copy's running episode, as much as a resume needs to rebuild it (floats stored as
/// bits: a replay needs them exact).
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct EpisodeTrace {
    /// Seed of the episode's reset.
    pub reset_seed: u64,
    /// The curriculum's plan: the task given to the reset, the context, the tag.
    #[serde(with = "exact_plan")]
    pub plan: EpisodePlan,
    /// Every action since the reset, flattened.
    #[serde(with = "f32_bits")]
    pub actions: Vec<f32>,
    /// The observation after the last of them (what the replay must end on).
    #[serde(with = "f32_bits")]
    pub obs: Vec<f32>,
}

impl Trainer<'_> {
    /// Takes a checkpoint and hands it to the observer.
    pub(super) fn checkpoint(&mut self) -> anyhow::Result<()> {
        let ck = Checkpoint {
            env_steps: self.env_steps,
            updates: self.updates,
            episodes: self.episodes,
            rejected_tasks: self.rejected_tasks,
            agent: self.agent.save().context("checkpoint: agent state")?,
            curriculum: self
                .curriculum
                .save()
                .context("checkpoint: curriculum state")?,
            rng: self.rng.clone(),
            task_rng: self.task_rng.clone(),
            targets: self.targets.clone(),
            running: self
                .slots
                .iter()
                .map(|s| EpisodeTrace {
                    reset_seed: s.reset_seed,
                    plan: s.plan.clone(),
                    actions: s.actions.clone(),
                    obs: s.obs.clone(),
                })
                .collect(),
            recent: self.recent.iter().cloned().collect(),
            eval_rows: self.eval_rows.clone(),
            wall_seconds: self.wall(),
        };
        self.observer.on_checkpoint(&ck).context("checkpoint")
    }

    /// Restores `ck`: agent, curriculum, RNGs and counters, then every running episode by
    /// replaying its actions.
    pub(super) fn restore(&mut self, ck: Checkpoint) -> anyhow::Result<()> {
        let n = self.dims.n_envs;
        if ck.running.len() != n {
            anyhow::bail!(
                "resume: the checkpoint has {} running episodes, the run has {n} env copies",
                ck.running.len()
            );
        }
        self.agent.load(&ck.agent).context("resume: agent state")?;
        self.curriculum
            .load(ck.curriculum)
            .context("resume: curriculum state")?;
        self.rng = ck.rng;
        self.task_rng = ck.task_rng;
        if ck.targets.len() != n {
            anyhow::bail!(
                "resume: the checkpoint has {} held target tasks, the run has {n} env copies",
                ck.targets.len()
            );
        }
        self.targets = ck.targets;
        self.env_steps = ck.env_steps;
        self.updates = ck.updates;
        self.episodes = ck.episodes;
        self.rejected_tasks = ck.rejected_tasks;
        self.recent = ck.recent.into_iter().collect();
        self.eval_rows = ck.eval_rows;
        self.wall_before = ck.wall_seconds;
        self.slots.clear();
        for (e, trace) in ck.running.into_iter().enumerate() {
            let slot = self
                .replay(e, trace)
                .with_context(|| format!("resume: env copy {e}"))?;
            self.slots.push(slot);
        }
        Ok(())
    }

    /// Rebuilds copy `e`'s running episode from its trace.
    fn replay(&mut self, e: usize, trace: EpisodeTrace) -> anyhow::Result<Slot> {
        let ad = self.dims.act;
        if trace.plan.context.len() != self.dims.ctx || !trace.actions.len().is_multiple_of(ad) {
            anyhow::bail!(
                "the trace has a context of {} values and {} action values (expected {} and a \
                 multiple of {ad})",
                trace.plan.context.len(),
                trace.actions.len(),
                self.dims.ctx
            );
        }
        let env = self.envs.env_mut(e);
        let mut obs = env
            .reset(trace.reset_seed, &trace.plan.task)
            .context("replaying the reset")?;
        let (mut ret, mut info) = (0.0f32, Info::default());
        let mut len = 0;
        for action in trace.actions.chunks_exact(ad) {
            let st = env
                .step(action)
                .with_context(|| format!("replaying step {len}"))?;
            if st.done() {
                anyhow::bail!(
                    "env `{}` is not deterministic: the replayed episode ended at step {len}, \
                     before the checkpoint",
                    self.env_spec.name
                );
            }
            ret += st.reward;
            info = st.info;
            obs = st.obs;
            len += 1;
        }
        let same = obs.len() == trace.obs.len()
            && obs
                .iter()
                .zip(&trace.obs)
                .all(|(a, b)| a.to_bits() == b.to_bits());
        if !same || first_non_finite(&obs).is_some() {
            anyhow::bail!(
                "env `{}` is not deterministic: replaying the {len} actions since the reset gave \
                 another observation than the run had (same seed, task and actions must give the \
                 same trajectory)",
                self.env_spec.name
            );
        }
        Ok(Slot {
            reset_seed: trace.reset_seed,
            plan: trace.plan,
            actions: trace.actions,
            obs,
            ret,
            len,
            info,
        })
    }
}

mod hex_bytes {
    use serde::{Deserialize, Deserializer, Serializer};

    pub fn serialize<S: Serializer>(bytes: &[u8], s: S) -> Result<S::Ok, S::Error> {
        s.serialize_str(&super::to_hex(bytes))
    }

    pub fn deserialize<'de, D: Deserializer<'de>>(d: D) -> Result<Vec<u8>, D::Error> {
        super::from_hex(&String::deserialize(d)?).map_err(serde::de::Error::custom)
    }
}

fn to_hex(bytes: &[u8]) -> String {
    let mut out = String::with_capacity(bytes.len() * 2);
    for b in bytes {
        out.push_str(&format!("{b:02x}"));
    }
    out
}

fn from_hex(s: &str) -> Result<Vec<u8>, String> {
    if !s.len().is_multiple_of(2) || !s.is_ascii() {
        return Err("odd hex length".into());
    }
    (0..s.len())
        .step_by(2)
        .map(|i| u8::from_str_radix(&s[i..i + 2], 16).map_err(|e| e.to_string()))
        .collect()
}

/// `Vec<f32>` as the hex of its little-endian bits: exact and compact.
mod f32_bits {
    use serde::{Deserialize, Deserializer, Serializer};

    pub fn encode(v: &[f32]) -> String {
        let bytes: Vec<u8> = v.iter().flat_map(|x| x.to_le_bytes()).collect();
        super::to_hex(&bytes)
    }

    pub fn decode(s: &str) -> Result<Vec<f32>, String> {
        let bytes = super::from_hex(s)?;
        if !bytes.len().is_multiple_of(4) {
            return Err("f32 bits: length not a multiple of 4 bytes".into());
        }
        Ok(bytes
            .chunks_exact(4)
            .map(|c| f32::from_le_bytes([c[0], c[1], c[2], c[3]]))
            .collect())
    }

    pub fn serialize<S: Serializer>(v: &[f32], s: S) -> Result<S::Ok, S::Error> {
        s.serialize_str(&encode(v))
    }

    pub fn deserialize<'de, D: Deserializer<'de>>(d: D) -> Result<Vec<f32>, D::Error> {
        decode(&String::deserialize(d)?).map_err(serde::de::Error::custom)
    }
}

/// An [`EpisodePlan`] with its vectors as [`f32_bits`].
mod exact_plan {
    use moc_api::{EpisodePlan, TaskSpec};
    use serde::{Deserialize, Deserializer, Serialize, Serializer};

    use super::f32_bits::{decode, encode};

    #[derive(Serialize, Deserialize)]
    struct Bits {
        goal: Option<String>,
        initial_state: Option<String>,
        context: String,
        tag: u64,
    }

    pub fn serialize<S: Serializer>(p: &EpisodePlan, s: S) -> Result<S::Ok, S::Error> {
        Bits {
            goal: p.task.goal.as_deref().map(encode),
            initial_state: p.task.initial_state.as_deref().map(encode),
            context: encode(&p.context),
            tag: p.tag,
        }
        .serialize(s)
    }

    pub fn deserialize<'de, D: Deserializer<'de>>(d: D) -> Result<EpisodePlan, D::Error> {
        let b = Bits::deserialize(d)?;
        let opt = |v: Option<String>| v.as_deref().map(decode).transpose();
        Ok(EpisodePlan {
            task: TaskSpec {
                goal: opt(b.goal).map_err(serde::de::Error::custom)?,
                initial_state: opt(b.initial_state).map_err(serde::de::Error::custom)?,
            },
            context: decode(&b.context).map_err(serde::de::Error::custom)?,
            tag: b.tag,
        })
    }
}

mod exact_targets {
    use moc_api::TaskSpec;
    use serde::{Deserialize, Deserializer, Serialize, Serializer};

    use super::HeldTarget;
    use super::f32_bits::{decode, encode};

    #[derive(Serialize, Deserialize)]
    struct Bits {
        goal: Option<String>,
        initial_state: Option<String>,
        episodes: usize,
    }

    pub fn serialize<S: Serializer>(v: &[Option<HeldTarget>], s: S) -> Result<S::Ok, S::Error> {
        let bits: Vec<Option<Bits>> = v
            .iter()
            .map(|t| {
                t.as_ref().map(|t| Bits {
                    goal: t.task.goal.as_deref().map(encode),
                    initial_state: t.task.initial_state.as_deref().map(encode),
                    episodes: t.episodes,
                })
            })
            .collect();
        bits.serialize(s)
    }

    pub fn deserialize<'de, D: Deserializer<'de>>(
        d: D,
    ) -> Result<Vec<Option<HeldTarget>>, D::Error> {
        let opt = |v: Option<String>| v.as_deref().map(decode).transpose();
        Vec::<Option<Bits>>::deserialize(d)?
            .into_iter()
            .map(|b| {
                b.map(|b| -> Result<HeldTarget, String> {
                    Ok(HeldTarget {
                        task: TaskSpec {
                            goal: opt(b.goal)?,
                            initial_state: opt(b.initial_state)?,
                        },
                        episodes: b.episodes,
                    })
                })
                .transpose()
                .map_err(serde::de::Error::custom)
            })
            .collect()
    }
}

// serde_json may change the last bit of a float on the way back (f32 through f64, and without
// its `float_roundtrip` feature f64 too); checkpoints must be exact, so floats travel as bits.
mod exact_rows {
    use super::EvalRow;
    use serde::{Deserialize, Deserializer, Serialize, Serializer};

    type Bits = (u64, u64, u64, u64, u64);

    pub fn serialize<S: Serializer>(rows: &[EvalRow], s: S) -> Result<S::Ok, S::Error> {
        let v: Vec<Bits> = rows
            .iter()
            .map(|r| {
                (
                    r.env_steps,
                    r.mean_episode_reward.to_bits(),
                    r.fractional_success.to_bits(),
                    r.success_rate.to_bits(),
                    r.wall_seconds.to_bits(),
                )
            })
            .collect();
        v.serialize(s)
    }

    pub fn deserialize<'de, D: Deserializer<'de>>(d: D) -> Result<Vec<EvalRow>, D::Error> {
        let v = Vec::<Bits>::deserialize(d)?;
        Ok(v.into_iter()
            .map(|(e, m, f, r, w)| EvalRow {
                env_steps: e,
                mean_episode_reward: f64::from_bits(m),
                fractional_success: f64::from_bits(f),
                success_rate: f64::from_bits(r),
                wall_seconds: f64::from_bits(w),
            })
            .collect())
    }
}

mod exact_records {
    use super::EpisodeRecord;
    use serde::{Deserialize, Deserializer, Serialize, Serializer};

    pub fn serialize<S: Serializer>(recs: &[EpisodeRecord], s: S) -> Result<S::Ok, S::Error> {
        let v: Vec<(u32, u32, bool)> = recs
            .iter()
            .map(|r| {
                (
                    r.episode_return.to_bits(),
                    r.fractional_success.to_bits(),
                    r.success,
                )
            })
            .collect();
        v.serialize(s)
    }

    pub fn deserialize<'de, D: Deserializer<'de>>(d: D) -> Result<Vec<EpisodeRecord>, D::Error> {
        let v = Vec::<(u32, u32, bool)>::deserialize(d)?;
        Ok(v.into_iter()
            .map(|(r, f, s)| EpisodeRecord {
                episode_return: f32::from_bits(r),
                fractional_success: f32::from_bits(f),
                success: s,
            })
            .collect())
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn hex_and_float_bits_round_trip_exactly() {
        #[derive(Serialize, Deserialize)]
        struct W(#[serde(with = "hex_bytes")] Vec<u8>);
        let s = serde_json::to_string(&W(vec![0, 1, 254, 255, 16])).unwrap();
        assert_eq!(s, "\"0001feff10\"");
        assert_eq!(
            serde_json::from_str::<W>(&s).unwrap().0,
            [0, 1, 254, 255, 16]
        );
        let trace = EpisodeTrace {
            reset_seed: u64::MAX,
            plan: EpisodePlan {
                task: moc_api::TaskSpec {
                    goal: Some(vec![0.1, -3.3e-39, f32::MIN_POSITIVE]),
                    initial_state: None,
                },
                context: vec![1.0 / 3.0, -0.0],
                tag: 7,
            },
            actions: vec![0.3, f32::MAX, -1.0e-45],
            obs: vec![std::f32::consts::PI],
        };
        let back: EpisodeTrace =
            serde_json::from_str(&serde_json::to_string(&trace).unwrap()).unwrap();
        let bits = |v: &[f32]| v.iter().map(|x| x.to_bits()).collect::<Vec<_>>();
        assert_eq!(bits(&back.actions), bits(&trace.actions));
        assert_eq!(bits(&back.plan.context), bits(&trace.plan.context));
        assert_eq!(
            bits(back.plan.task.goal.as_ref().unwrap()),
            bits(trace.plan.task.goal.as_ref().unwrap())
        );
        assert_eq!(back.plan.task.initial_state, None);
        assert_eq!(back.reset_seed, u64::MAX);
        assert!(from_hex("abc").is_err());
        assert!(f32_bits::decode("abcdef").is_err());
    }
}
