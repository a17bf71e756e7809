//! PPO's hyper-parameters ([`PpoConfig`], SB3's names), the named presets (`paper`, `sb3`),
//! their checks, `--set` parsing and the plugin registration.

use std::collections::BTreeSet;

use moc_api::agent::{Agent, AgentConfig, AgentInit};
use moc_api::error::{MocError, Result};
use serde::{Deserialize, Deserializer, Serialize, Serializer};

use super::PpoAgent;
use crate::numeric::dense::Activation;

/// PPO hyper-parameters, named as in Stable-Baselines3, starting from a named preset
/// (`preset`, default `paper`); every field given explicitly (in the table or by `--set`)
/// overrides the preset, whatever the order.
///
/// - `paper`: the MOC paper's table (appendix, PPO hyper-parameters) where it gives a value:
///   `n_steps` 5000, `batch_size` 128, `gamma` 0.9995, `clip_range` 0.3, `learning_rate`
///   2.5e-4, `activation` relu; `max_grad_norm` 10 is not from the paper (a large bound so that
///   the clip rarely acts); the rest are SB3's.
/// - `sb3`: Stable-Baselines3's PPO defaults (`ppo/ppo.py` and `ActorCriticPolicy` in
///   `common/policies.py`, SB3 2.9): `learning_rate` 3e-4, `n_steps` 2048, `batch_size` 64,
///   `n_epochs` 10, `gamma` 0.99, `gae_lambda` 0.95, `clip_range` 0.2, `ent_coef` 0,
///   `vf_coef` 0.5, `max_grad_norm` 0.5, `net_arch` 64x64, `activation` tanh,
///   `log_std_init` 0, `ortho_init` true, `normalize_advantage` true.
///
/// `q_coef` (0.5) is moc's own in both (the Q head SB3 has not; its own gradient clip, so
/// it never changes the policy's and value's steps).
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(remote = "Self", default, deny_unknown_fields)]
pub struct PpoConfig {
    /// The preset the fields start from: `paper` or `sb3` ([`PpoConfig::PRESETS`]).
    #[serde(serialize_with = "preset_name", deserialize_with = "preset_of_name")]
    pub preset: &'static str,
    /// Steps per env copy between updates (rollout length).
    pub n_steps: usize,
    /// Minibatch size.
    pub batch_size: usize,
    /// Passes over the rollout per update.
    pub n_epochs: usize,
    /// Discount `gamma`.
    pub gamma: f32,
    /// GAE `lambda`.
    pub gae_lambda: f32,
    /// Clipping `epsilon` of the surrogate.
    pub clip_range: f32,
    /// Entropy bonus coefficient.
    pub ent_coef: f32,
    /// Value loss coefficient.
    pub vf_coef: f32,
    /// Q-head loss coefficient (the critic MOC's outer objective uses).
    pub q_coef: f32,
    /// Maximum gradient norm, over the policy and value parameters together (as SB3) and
    /// separately over the Q net's.
    pub max_grad_norm: f32,
    /// Adam step size.
    pub learning_rate: f32,
    /// Hidden sizes of each of the three nets (policy, value, Q).
    pub net_arch: Vec<usize>,
    /// Hidden activation.
    pub activation: Activation,
    /// Initial `log sigma` of the state-independent Gaussian (SB3: 0).
    pub log_std_init: f32,
    /// Normalise advantages per minibatch (SB3: true).
    pub normalize_advantage: bool,
    /// Orthogonal init as SB3 (gains `sqrt 2` hidden, 0.01 policy head, 1 value and Q heads,
    /// zero biases); `false`: PyTorch's default `nn.Linear` init (uniform in `+-1/sqrt(d_in)`)
    /// with the policy head scaled by 0.01.
    pub ortho_init: bool,
    /// The fields given explicitly (kept over a preset chosen later); not serialised.
    #[serde(skip)]
    pub explicit: ExplicitFields,
}

/// The names of the fields of a [`PpoConfig`] given explicitly, so that a `preset` set after
/// them keeps them. Bookkeeping, not a setting: two configs with the same values are equal
/// whatever their explicit fields.
#[derive(Clone, Debug, Default)]
pub struct ExplicitFields(pub BTreeSet<String>);

impl PartialEq for ExplicitFields {
    fn eq(&self, _: &Self) -> bool {
        true
    }
}

/// The `paper` preset (today's default).
impl Default for PpoConfig {
    fn default() -> Self {
        Self::paper()
    }
}

impl PpoConfig {
    /// The named presets, the default first.
    pub const PRESETS: &[&str] = &["paper", "sb3"];

    /// The MOC paper's table (see [`PpoConfig`]).
    fn paper() -> Self {
        Self {
            preset: "paper",
            n_steps: 5000,
            batch_size: 128,
            n_epochs: 10,
            gamma: 0.9995,
            gae_lambda: 0.95,
            clip_range: 0.3,
            ent_coef: 0.0,
            vf_coef: 0.5,
            q_coef: 0.5,
            max_grad_norm: 10.0,
            learning_rate: 2.5e-4,
            net_arch: vec![64, 64],
            activation: Activation::Relu,
            log_std_init: 0.0,
            normalize_advantage: true,
            ortho_init: true,
            explicit: ExplicitFields::default(),
        }
    }

    /// Stable-Baselines3's PPO defaults (see [`PpoConfig`]).
    fn sb3() -> Self {
        Self {
            preset: "sb3",
            n_steps: 2048,
            batch_size: 64,
            n_epochs: 10,
            gamma: 0.99,
            gae_lambda: 0.95,
            clip_range: 0.2,
            ent_coef: 0.0,
            vf_coef: 0.5,
            q_coef: 0.5,
            max_grad_norm: 0.5,
            learning_rate: 3e-4,
            net_arch: vec![64, 64],
            activation: Activation::Tanh,
            log_std_init: 0.0,
            normalize_advantage: true,
            ortho_init: true,
            explicit: ExplicitFields::default(),
        }
    }

    /// The preset `name` ([`PpoConfig::PRESETS`]); an unknown name is an error listing them.
    pub fn preset(name: &str) -> Result<Self> {
        match name.trim() {
            "paper" => Ok(Self::paper()),
            "sb3" => Ok(Self::sb3()),
            other => Err(MocError::invalid(format!(
                "agent `ppo`: preset = \"{other}\" is unknown (valid: {})",
                Self::PRESETS.join(", ")
            ))),
        }
    }

    /// Switches to the preset `name`, keeping the explicit fields.
    fn apply_preset(&mut self, name: &str) -> Result<()> {
        let mut next = Self::preset(name)?;
        let mine = fields_json(self);
        let mut merged = fields_json(&next);
        for key in &self.explicit.0 {
            if let Some(v) = mine.get(key) {
                merged.insert(key.clone(), v.clone());
            }
        }
        let explicit = std::mem::take(&mut self.explicit);
        next = PpoConfig::deserialize(serde_json::Value::Object(merged))
            .map_err(|e| MocError::invalid(format!("agent `ppo`: {e}")))?;
        next.explicit = explicit;
        *self = next;
        Ok(())
    }
}

/// The fields of `config` as a JSON object (its preset included).
fn fields_json(config: &PpoConfig) -> serde_json::Map<String, serde_json::Value> {
    match PpoConfig::serialize(config, serde_json::value::Serializer) {
        Ok(serde_json::Value::Object(map)) => map,
        other => unreachable!("a PPO config serialises to an object, got {other:?}"),
    }
}

fn preset_name<S: Serializer>(name: &&'static str, s: S) -> std::result::Result<S::Ok, S::Error> {
    s.serialize_str(name)
}

fn preset_of_name<'de, D: Deserializer<'de>>(d: D) -> std::result::Result<&'static str, D::Error> {
    let name = String::deserialize(d)?;
    PpoConfig::preset(&name)
        .map(|p| p.preset)
        .map_err(serde::de::Error::custom)
}

/// Every field and `preset`, in the struct's order.
impl Serialize for PpoConfig {
    fn serialize<S: Serializer>(&self, s: S) -> std::result::Result<S::Ok, S::Error> {
        PpoConfig::serialize(self, s)
    }
}

/// The table's `preset` (default `paper`) first, then every field the table gives over it;
/// those fields are the config's explicit ones.
impl<'de> Deserialize<'de> for PpoConfig {
    fn deserialize<D: Deserializer<'de>>(d: D) -> std::result::Result<Self, D::Error> {
        use serde::de::Error;
        let table = serde_json::Map::<String, serde_json::Value>::deserialize(d)?;
        let name = match table.get("preset") {
            None => "paper",
            Some(serde_json::Value::String(s)) => s.as_str(),
            Some(other) => {
                return Err(D::Error::custom(format!(
                    "agent `ppo`: preset = {other} must be a name (valid: {})",
                    Self::PRESETS.join(", ")
                )));
            }
        };
        let mut merged = fields_json(&Self::preset(name).map_err(D::Error::custom)?);
        merged.extend(table.clone());
        let mut config =
            PpoConfig::deserialize(serde_json::Value::Object(merged)).map_err(D::Error::custom)?;
        config.explicit = ExplicitFields(
            table
                .keys()
                .filter(|k| k.as_str() != "preset")
                .cloned()
                .collect(),
        );
        Ok(config)
    }
}

const KEYS: &str = "preset, n_steps, batch_size, n_epochs, gamma, gae_lambda, clip_range, ent_coef, \
                    vf_coef, q_coef, max_grad_norm, learning_rate, net_arch, activation, \
                    log_std_init, normalize_advantage, ortho_init";

impl PpoConfig {
    pub(super) fn validate(&self) -> Result<()> {
        let bad = |field: &str, want: &str, got: String| {
            Err(MocError::invalid(format!(
                "agent `ppo`: {field} = {got} must be {want}"
            )))
        };
        for (field, v) in [
            ("n_steps", self.n_steps),
            ("batch_size", self.batch_size),
            ("n_epochs", self.n_epochs),
        ] {
            if v == 0 {
                return bad(field, "positive", v.to_string());
            }
        }
        for (field, v) in [("gamma", self.gamma), ("gae_lambda", self.gae_lambda)] {
            if !(0.0..=1.0).contains(&v) {
                return bad(field, "in [0, 1]", v.to_string());
            }
        }
        for (field, v) in [
            ("clip_range", self.clip_range),
            ("learning_rate", self.learning_rate),
            ("max_grad_norm", self.max_grad_norm),
        ] {
            if !(v.is_finite() && v > 0.0) {
                return bad(field, "positive", v.to_string());
            }
        }
        if self.net_arch.contains(&0) {
            return bad("net_arch", "positive sizes", format!("{:?}", self.net_arch));
        }
        Ok(())
    }
}

#[typetag::serde(name = "ppo")]
impl AgentConfig for PpoConfig {
    fn build(&self, init: &AgentInit) -> Result<Box<dyn Agent>> {
        Ok(Box::new(PpoAgent::new(self.clone(), init.clone())?))
    }

    fn set(&mut self, key: &str, value: &str) -> Result<()> {
        fn num<T: std::str::FromStr>(key: &str, v: &str) -> Result<T>
        where
            T::Err: std::fmt::Display,
        {
            v.trim()
                .parse::<T>()
                .map_err(|e| MocError::invalid(format!("--set {key}={v}: {e}")))
        }
        match key {
            "preset" => return self.apply_preset(value),
            "n_steps" => self.n_steps = num(key, value)?,
            "batch_size" => self.batch_size = num(key, value)?,
            "n_epochs" => self.n_epochs = num(key, value)?,
            "gamma" => self.gamma = num(key, value)?,
            "gae_lambda" => self.gae_lambda = num(key, value)?,
            "clip_range" => self.clip_range = num(key, value)?,
            "ent_coef" => self.ent_coef = num(key, value)?,
            "vf_coef" => self.vf_coef = num(key, value)?,
            "q_coef" => self.q_coef = num(key, value)?,
            "max_grad_norm" => self.max_grad_norm = num(key, value)?,
            "learning_rate" => self.learning_rate = num(key, value)?,
            "log_std_init" => self.log_std_init = num(key, value)?,
            "normalize_advantage" => self.normalize_advantage = num(key, value)?,
            "ortho_init" => self.ortho_init = num(key, value)?,
            "net_arch" => {
                self.net_arch = value
                    .trim()
                    .trim_start_matches('[')
                    .trim_end_matches(']')
                    .split(',')
                    .filter(|s| !s.trim().is_empty())
                    .map(|s| num::<usize>(key, s))
                    .collect::<Result<_>>()?
            }
            "activation" => {
                self.activation = match value.trim().to_ascii_lowercase().as_str() {
                    "relu" => Activation::Relu,
                    "tanh" => Activation::Tanh,
                    other => {
                        return Err(MocError::invalid(format!(
                            "--set activation={other}: expected relu or tanh"
                        )));
                    }
                }
            }
            _ => {
                return Err(MocError::invalid(format!(
                    "--set {key}: unknown key for agent `ppo` (valid: {KEYS})"
                )));
            }
        }
        self.explicit.0.insert(key.to_string());
        self.validate()
    }
}

moc_api::register_plugin!(
    Agent,
    "ppo",
    PpoConfig,
    "PPO: Gaussian policy, GAE, clipped surrogate, Adam; with a Q(s, a, c) critic head for MOC"
);
