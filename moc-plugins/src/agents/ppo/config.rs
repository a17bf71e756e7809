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
    "PPO: Gaussian policy, GAE, clipped surrogate, Adam; with a Q(s, a, c) critic head for MOC. \
     Presets (`preset = NAME`; fields given override it): `paper` (the default, the MOC \
     paper's table): n_steps 5000, batch_size 128, gamma 0.9995, clip_range 0.3, learning_rate \
     0.00025, max_grad_norm 10, activation relu; `sb3` (Stable-Baselines3's PPO defaults): \
     n_steps 2048, batch_size 64, gamma 0.99, clip_range 0.2, learning_rate 0.0003, \
     max_grad_norm 0.5, activation tanh; both: n_epochs 10, gae_lambda 0.95, ent_coef 0, \
     vf_coef 0.5, q_coef 0.5, net_arch [64,64], log_std_init 0, normalize_advantage true, \
     ortho_init true"
);

#[cfg(test)]
mod tests {
    use super::*;
    use moc_api::registry::{PluginKind, config_json, typed_config};

    /// Stable-Baselines3's defaults by name, as `PPO.__init__` (ppo/ppo.py) and
    /// `ActorCriticPolicy.__init__` (common/policies.py) give them, typed from the source
    /// (SB3 2.9), not from [`PpoConfig::sb3`].
    const SB3_DEFAULTS: &[(&str, &str)] = &[
        ("learning_rate", "0.0003"),
        ("n_steps", "2048"),
        ("batch_size", "64"),
        ("n_epochs", "10"),
        ("gamma", "0.99"),
        ("gae_lambda", "0.95"),
        ("clip_range", "0.2"),
        ("ent_coef", "0.0"),
        ("vf_coef", "0.5"),
        ("max_grad_norm", "0.5"),
        ("normalize_advantage", "true"),
        ("net_arch", "[64,64]"),
        ("activation", "\"tanh\""),
        ("log_std_init", "0.0"),
        ("ortho_init", "true"),
    ];

    /// The MOC paper's table, by name (moc's defaults before the presets).
    const PAPER_TABLE: &[(&str, &str)] = &[
        ("n_steps", "5000"),
        ("batch_size", "128"),
        ("gamma", "0.9995"),
        ("clip_range", "0.3"),
        ("learning_rate", "0.00025"),
        ("max_grad_norm", "10.0"),
        ("activation", "\"relu\""),
    ];

    fn registry_config(table: serde_json::Value) -> Result<Box<dyn AgentConfig>> {
        crate::link();
        typed_config::<dyn AgentConfig>(PluginKind::Agent, &table)
    }

    fn json_of(cfg: &dyn AgentConfig) -> serde_json::Value {
        config_json(cfg).unwrap()
    }

    fn value_of(config: &PpoConfig, key: &str) -> String {
        fields_json(config)[key].to_string()
    }

    #[test]
    fn the_sb3_preset_is_sb3s_named_defaults() {
        let sb3 = PpoConfig::preset("sb3").unwrap();
        for (key, want) in SB3_DEFAULTS {
            let got = value_of(&sb3, key);
            // f32 fields print their f64 widening; compare as numbers where they are numbers.
            match (got.parse::<f64>(), want.parse::<f64>()) {
                (Ok(g), Ok(w)) => assert!((g - w).abs() <= 1e-7 * w.abs(), "sb3 {key}: {g} != {w}"),
                _ => assert_eq!(&got, want, "sb3 {key}"),
            }
        }
        assert_eq!(
            sb3.q_coef, 0.5,
            "moc's own Q head, the same in both presets"
        );
        // Every field of the config is either one of SB3's named defaults or moc's own.
        let named: BTreeSet<&str> = SB3_DEFAULTS.iter().map(|(k, _)| *k).collect();
        for key in fields_json(&sb3).keys() {
            assert!(
                named.contains(key.as_str()) || ["preset", "q_coef"].contains(&key.as_str()),
                "field {key} is not checked against SB3"
            );
        }
    }

    #[test]
    fn the_paper_preset_is_the_table_and_the_default() {
        let paper = PpoConfig::preset("paper").unwrap();
        assert_eq!(paper, PpoConfig::default());
        assert_eq!(PpoConfig::default().preset, "paper");
        for (key, want) in PAPER_TABLE {
            let got = value_of(&paper, key);
            match (got.parse::<f64>(), want.parse::<f64>()) {
                (Ok(g), Ok(w)) => {
                    assert!((g - w).abs() <= 1e-7 * w.abs(), "paper {key}: {g} != {w}")
                }
                _ => assert_eq!(&got, want, "paper {key}"),
            }
        }
        // Outside the table both presets are SB3's.
        let sb3 = fields_json(&PpoConfig::preset("sb3").unwrap());
        let paper = fields_json(&paper);
        for (key, v) in &sb3 {
            if key != "preset" && !PAPER_TABLE.iter().any(|(k, _)| k == key) {
                assert_eq!(&paper[key], v, "{key} is SB3's in the paper preset");
            }
        }
    }

    #[test]
    fn explicit_fields_override_the_preset_in_either_order() {
        // On the command line (`--set`), both orders.
        for order in [["preset=sb3", "gamma=0.9"], ["gamma=0.9", "preset=sb3"]] {
            let mut cfg = registry_config(serde_json::json!({ "type": "ppo" })).unwrap();
            for kv in order {
                let (k, v) = kv.split_once('=').unwrap();
                cfg.set(k, v).unwrap();
            }
            let j = json_of(&*cfg);
            assert_eq!(j["preset"], "sb3", "{order:?}");
            assert!(
                (j["gamma"].as_f64().unwrap() - 0.9).abs() < 1e-6,
                "{order:?}: {j}"
            );
            assert_eq!(j["n_steps"], 2048, "{order:?}: the rest is sb3's");
            assert_eq!(j["activation"], "tanh", "{order:?}");
        }
        // In a manifest's table, both orders of the keys.
        for text in [
            "type = \"ppo\"\npreset = \"sb3\"\nn_steps = 512\n",
            "type = \"ppo\"\nn_steps = 512\npreset = \"sb3\"\n",
        ] {
            let table: serde_json::Value = toml::from_str(text).unwrap();
            let j = json_of(&*registry_config(table).unwrap());
            assert_eq!(j["n_steps"], 512, "{text}");
            assert_eq!(j["batch_size"], 64, "{text}: the rest is sb3's");
        }
        // A field from the table survives a preset given later by `--set`.
        let table: serde_json::Value = toml::from_str("type = \"ppo\"\nn_steps = 512\n").unwrap();
        let mut cfg = registry_config(table).unwrap();
        cfg.set("preset", "sb3").unwrap();
        let j = json_of(&*cfg);
        assert_eq!(
            (j["n_steps"].as_u64(), j["batch_size"].as_u64()),
            (Some(512), Some(64))
        );
        // And going back to paper keeps it too.
        cfg.set("preset", "paper").unwrap();
        let j = json_of(&*cfg);
        assert_eq!(
            (j["n_steps"].as_u64(), j["batch_size"].as_u64()),
            (Some(512), Some(128))
        );
    }

    #[test]
    fn an_unknown_preset_is_one_line_listing_the_valid_ones() {
        let mut cfg = registry_config(serde_json::json!({ "type": "ppo" })).unwrap();
        let e = cfg.set("preset", "cleanrl").unwrap_err().to_string();
        assert!(e.contains("cleanrl") && e.contains("paper, sb3"), "{e}");
        assert!(!e.contains('\n'), "{e}");
        let e = registry_config(serde_json::json!({ "type": "ppo", "preset": "zoo" }))
            .err()
            .unwrap()
            .to_string();
        assert!(
            e.contains("preset") && e.contains("zoo") && e.contains("paper, sb3"),
            "{e}"
        );
        assert!(!e.contains('\n'), "{e}");
        let e = registry_config(serde_json::json!({ "type": "ppo", "preset": 3 }))
            .err()
            .unwrap()
            .to_string();
        assert!(e.contains("preset") && e.contains("paper, sb3"), "{e}");
    }

    #[test]
    fn a_config_round_trips_with_its_preset_and_fields() {
        let table: serde_json::Value =
            toml::from_str("type = \"ppo\"\npreset = \"sb3\"\nlearning_rate = 0.001\n").unwrap();
        let cfg = registry_config(table).unwrap();
        let j = json_of(&*cfg);
        let back = json_of(&*registry_config(j.clone()).unwrap());
        assert_eq!(back, j);
        assert_eq!(j["preset"], "sb3");
        assert!((j["learning_rate"].as_f64().unwrap() - 1e-3).abs() < 1e-9);
        // Through TOML text, as a manifest stores it.
        let text = toml::to_string(&j).unwrap();
        let again: serde_json::Value = toml::from_str(&text).unwrap();
        assert_eq!(json_of(&*registry_config(again).unwrap()), j);
    }

    #[test]
    fn moc_plugins_lists_both_presets_with_their_values() {
        crate::link();
        let info = moc_api::registry::plugins()
            .into_iter()
            .find(|p| p.name == "ppo")
            .unwrap();
        let d = &info.description;
        let (paper, sb3) = (
            fields_json(&PpoConfig::preset("paper").unwrap()),
            fields_json(&PpoConfig::preset("sb3").unwrap()),
        );
        let segment = |name: &str| {
            let start = d
                .find(name)
                .unwrap_or_else(|| panic!("{name} missing in: {d}"));
            let rest = &d[start..];
            rest[..rest.find(';').unwrap_or(rest.len())].to_string()
        };
        let (in_paper, in_sb3, in_both) = (segment("`paper`"), segment("`sb3`"), segment("both:"));
        for (key, p) in &paper {
            if key == "preset" {
                continue;
            }
            let show = |v: &serde_json::Value| match v {
                serde_json::Value::Number(n) => {
                    let x = n.as_f64().unwrap();
                    format!("{key} {}", x as f32)
                }
                serde_json::Value::String(s) => format!("{key} {s}"),
                other => format!("{key} {other}"),
            };
            if p == &sb3[key] {
                assert!(
                    in_both.contains(&show(p)),
                    "`{}` not in: {in_both}",
                    show(p)
                );
            } else {
                assert!(
                    in_paper.contains(&show(p)),
                    "`{}` not in: {in_paper}",
                    show(p)
                );
                assert!(
                    in_sb3.contains(&show(&sb3[key])),
                    "`{}` not in: {in_sb3}",
                    show(&sb3[key])
                );
            }
        }
    }
}
