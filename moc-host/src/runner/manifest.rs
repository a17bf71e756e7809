//! The sweep manifest: its file format (serde derive with `deny_unknown_fields`, every error one
//! line naming the file, the field path and the valid choices), the validated [`Manifest`], and
//! its expansion into runs.

use std::collections::{BTreeMap, BTreeSet};
use std::path::Path;

use moc_api::registry::{PluginKind, typed_config, typed_config_at};
use moc_api::{AgentConfig, CurriculumConfig, EnvConfig, EnvSpec, TeacherConfig};
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;
use serde::{Deserialize, Serialize};
use serde_json::{Map, Value};

/// A validation error: file, field path, message. Displays as one line.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct ManifestError {
    /// The manifest file (as given).
    pub file: String,
    /// Field path, e.g. `methods[2].teacher.fit_rate` (empty for the whole file).
    pub path: String,
    /// What is wrong, with the valid choices where there are any.
    pub message: String,
}

impl std::fmt::Display for ManifestError {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        if self.path.is_empty() {
            write!(f, "{}: {}", self.file, self.message)
        } else {
            write!(f, "{}: {}: {}", self.file, self.path, self.message)
        }
    }
}

impl std::error::Error for ManifestError {}

/// A task: a label (unique in the manifest) and the env config table (with `type`).
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct Task {
    /// Label used in run ids and reports.
    pub label: String,
    /// Env config with `type`.
    pub env: Value,
    /// This task's env steps per run, when `task_budgets` overrides the manifest's `budget`.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub budget: Option<u64>,
}

/// A distribution of one randomly searched hyper-parameter.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(untagged)]
pub enum Dist {
    /// One of these values, uniformly.
    Choice(Vec<Value>),
    /// Uniform in `[low, high]` (log-uniform with `log`, rounded with `int`).
    Range {
        /// Lower bound.
        low: f64,
        /// Upper bound.
        high: f64,
        /// Draw uniformly in log space.
        #[serde(default)]
        log: bool,
        /// Round to an integer.
        #[serde(default)]
        int: bool,
    },
}

/// A hyper-parameter search of one method.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(tag = "mode", rename_all = "kebab-case")]
pub enum Sweep {
    /// Every combination of the listed values.
    Grid {
        /// `"table.field"` -> values.
        params: BTreeMap<String, Vec<Value>>,
    },
    /// `samples` seeded draws.
    Random {
        /// Number of points.
        samples: usize,
        /// Seed of the draws.
        seed: u64,
        /// `"table.field"` -> distribution.
        params: BTreeMap<String, Dist>,
    },
}

/// A compared method.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct Method {
    /// Name (unique).
    pub name: String,
    /// Curriculum config (`type` + fields).
    pub curriculum: Option<Value>,
    /// Teacher config (`type` + fields).
    pub teacher: Option<Value>,
    /// Agent overrides merged over the manifest's `agent`.
    pub agent: Option<Value>,
    /// Hyper-parameter search.
    pub sweep: Option<Sweep>,
}

/// A validated manifest.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct Manifest {
    /// Sweep name.
    pub name: String,
    /// Seeds of every (task, method).
    pub seeds: Vec<u64>,
    /// Env steps per run.
    pub budget: u64,
    /// Env copies per run.
    pub n_envs: usize,
    /// Threads stepping each run's env copies (root key `env_threads`, default 1).
    #[serde(default = "one_thread", skip_serializing_if = "is_one_thread")]
    pub env_threads: usize,
    /// Env steps between evaluations.
    pub eval_every: u64,
    /// Episodes per evaluation.
    pub eval_episodes: usize,
    /// Env steps between checkpoints.
    pub checkpoint_every: u64,
    /// Native plugin libraries, as written (relative to the manifest's directory).
    pub plugins: Vec<String>,
    /// Tasks.
    pub tasks: Vec<Task>,
    /// Agent config (`type` + fields).
    pub agent: Value,
    /// Reference method of the Welch tests.
    pub reference: Option<String>,
    /// Methods.
    pub methods: Vec<Method>,
    /// Extra `#SBATCH` lines for `moc slurm` (the `[slurm]` table); not part of the sweep.
    #[serde(default)]
    pub slurm: Vec<crate::slurm::Directive>,
}

/// One expanded run.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct RunPlan {
    /// Position in the expansion (shards take `index % n == i`).
    pub index: usize,
    /// Stable id, also the run directory's name.
    pub id: String,
    /// Task label.
    pub task: String,
    /// Method name (with `/pK` for sweep point K).
    pub method: String,
    /// Position of the (expanded) method, for report ordering.
    pub method_index: usize,
    /// Sweep point values (`"table.field"` -> value), empty without a sweep.
    pub point: BTreeMap<String, Value>,
    /// Seed.
    pub seed: u64,
    /// Env config.
    pub env: Value,
    /// Agent config.
    pub agent: Value,
    /// Curriculum config.
    pub curriculum: Option<Value>,
    /// Teacher config.
    pub teacher: Option<Value>,
    /// Env steps.
    pub budget: u64,
    /// Env copies.
    pub n_envs: usize,
    /// Threads stepping the env copies (left out of `sweep.json` when 1, so sweeps written
    /// before the field existed resume unchanged).
    #[serde(default = "one_thread", skip_serializing_if = "is_one_thread")]
    pub env_threads: usize,
    /// Evaluation period.
    pub eval_every: u64,
    /// Episodes per evaluation.
    pub eval_episodes: usize,
    /// Checkpoint period.
    pub checkpoint_every: u64,
}

impl RunPlan {
    /// What the trainer needs to run this plan.
    pub fn run_spec(&self) -> crate::train::RunSpec {
        crate::train::RunSpec {
            env: self.env.clone(),
            agent: self.agent.clone(),
            curriculum: self.curriculum.clone(),
            teacher: self.teacher.clone(),
            budget: self.budget,
            seed: self.seed,
            n_envs: self.n_envs,
            env_threads: self.env_threads,
            eval_every: self.eval_every,
            eval_episodes: self.eval_episodes,
            checkpoint_every: self.checkpoint_every,
            run_id: self.id.clone(),
        }
    }
}

fn one_thread() -> usize {
    1
}

fn is_one_thread(n: &usize) -> bool {
    *n == 1
}

/// The whole expansion, written to `DIR/sweep.json`.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct Expanded {
    /// Sweep name.
    pub name: String,
    /// Reference method (expanded name).
    pub reference: Option<String>,
    /// Method names in report order.
    pub methods: Vec<String>,
    /// Task labels in report order.
    pub tasks: Vec<String>,
    /// Env steps per run.
    pub budget: u64,
    /// Every run of the sweep (all shards).
    pub runs: Vec<RunPlan>,
}

// ------------------------------------------------------------------------------------------
// The file format: serde derive with `deny_unknown_fields`; serde_path_to_error gives the path
// of whatever fails. Only what serde cannot say (distinct seeds, names, cross references) is
// checked by hand, in `parse`.
// ------------------------------------------------------------------------------------------

/// At most this many runs in a sweep (and seeds, and random-search samples): a larger one is
/// a mistake, which would otherwise exhaust memory while being expanded.
pub const MAX_RUNS: u64 = 100_000;

/// A manifest file as written.
#[derive(Deserialize)]
#[serde(deny_unknown_fields)]
struct ManifestFile {
    name: String,
    seeds: Seeds,
    budget: Positive,
    /// Task label -> env steps, overriding `budget` for that task.
    #[serde(default)]
    task_budgets: BTreeMap<String, Positive>,
    n_envs: Option<Positive>,
    env_threads: Option<Positive>,
    eval: Option<EvalFile>,
    checkpoint_every: Option<Positive>,
    #[serde(default)]
    plugins: Vec<String>,
    tasks: Vec<PluginTable>,
    agent: PluginTable,
    reference: Option<String>,
    methods: Vec<MethodFile>,
    /// Extra `#SBATCH` lines for `moc slurm` (checked by `crate::slurm::parse_table`).
    slurm: Option<Map<String, Value>>,
}

#[derive(Deserialize)]
#[serde(deny_unknown_fields)]
struct EvalFile {
    every: Option<Positive>,
    episodes: Option<Positive>,
}

#[derive(Deserialize)]
#[serde(deny_unknown_fields)]
struct MethodFile {
    name: String,
    curriculum: Option<PluginTable>,
    teacher: Option<PluginTable>,
    agent: Option<PluginTable>,
    sweep: Option<SweepFile>,
}

#[derive(Deserialize)]
#[serde(rename_all = "kebab-case")]
enum SweepMode {
    Grid,
    Random,
}

#[derive(Deserialize)]
#[serde(deny_unknown_fields)]
struct SweepFile {
    mode: SweepMode,
    params: BTreeMap<String, ParamFile>,
    samples: Option<Positive>,
    seed: Option<u64>,
}

/// A swept parameter: a list of values, or a range `{ low, high, log, int }`.
enum ParamFile {
    List(Vec<Value>),
    Range(RangeFile),
}

#[derive(Deserialize)]
#[serde(deny_unknown_fields)]
struct RangeFile {
    low: f64,
    high: f64,
    #[serde(default)]
    log: bool,
    #[serde(default)]
    int: bool,
}

impl<'de> Deserialize<'de> for ParamFile {
    fn deserialize<D: serde::Deserializer<'de>>(d: D) -> Result<Self, D::Error> {
        struct V;
        impl<'de> serde::de::Visitor<'de> for V {
            type Value = ParamFile;
            fn expecting(&self, f: &mut std::fmt::Formatter) -> std::fmt::Result {
                f.write_str("a list of values or a range { low, high, log, int }")
            }
            fn visit_seq<A: serde::de::SeqAccess<'de>>(
                self,
                seq: A,
            ) -> Result<ParamFile, A::Error> {
                Vec::<Value>::deserialize(serde::de::value::SeqAccessDeserializer::new(seq))
                    .map(ParamFile::List)
            }
            fn visit_map<A: serde::de::MapAccess<'de>>(
                self,
                map: A,
            ) -> Result<ParamFile, A::Error> {
                RangeFile::deserialize(serde::de::value::MapAccessDeserializer::new(map))
                    .map(ParamFile::Range)
            }
        }
        d.deserialize_any(V)
    }
}

/// A positive integer (`budget = 0` or `-5` is an error naming the value).
#[derive(Clone, Copy)]
struct Positive(u64);

impl<'de> Deserialize<'de> for Positive {
    fn deserialize<D: serde::Deserializer<'de>>(d: D) -> Result<Self, D::Error> {
        d.deserialize_any(PositiveVisitor)
    }
}

/// `seeds`: a count `n` (seeds `0..n`) or a list.
enum Seeds {
    Count(u64),
    List(Vec<u64>),
}

impl<'de> Deserialize<'de> for Seeds {
    fn deserialize<D: serde::Deserializer<'de>>(d: D) -> Result<Self, D::Error> {
        struct V;
        impl<'de> serde::de::Visitor<'de> for V {
            type Value = Seeds;
            fn expecting(&self, f: &mut std::fmt::Formatter) -> std::fmt::Result {
                f.write_str("a count or a list of non-negative integer seeds")
            }
            fn visit_u64<E: serde::de::Error>(self, v: u64) -> Result<Seeds, E> {
                serde::de::Visitor::visit_u64(PositiveVisitor, v).map(|p| Seeds::Count(p.0))
            }
            fn visit_i64<E: serde::de::Error>(self, v: i64) -> Result<Seeds, E> {
                serde::de::Visitor::visit_i64(PositiveVisitor, v).map(|p| Seeds::Count(p.0))
            }
            fn visit_seq<A: serde::de::SeqAccess<'de>>(self, seq: A) -> Result<Seeds, A::Error> {
                Vec::<u64>::deserialize(serde::de::value::SeqAccessDeserializer::new(seq))
                    .map(Seeds::List)
            }
        }
        d.deserialize_any(V)
    }
}

/// [`Positive`]'s visitor, shared with [`Seeds`].
struct PositiveVisitor;

impl serde::de::Visitor<'_> for PositiveVisitor {
    type Value = Positive;
    fn expecting(&self, f: &mut std::fmt::Formatter) -> std::fmt::Result {
        f.write_str("a positive integer")
    }
    fn visit_u64<E: serde::de::Error>(self, v: u64) -> Result<Positive, E> {
        if v == 0 {
            return Err(E::custom("must be a positive integer, got 0"));
        }
        Ok(Positive(v))
    }
    fn visit_i64<E: serde::de::Error>(self, v: i64) -> Result<Positive, E> {
        if v <= 0 {
            return Err(E::custom(format!("must be a positive integer, got {v}")));
        }
        Ok(Positive(v as u64))
    }
}

/// A plugin table: `"name"` is shorthand for `{ type = "name" }`.
struct PluginTable(Value);

impl<'de> Deserialize<'de> for PluginTable {
    fn deserialize<D: serde::Deserializer<'de>>(d: D) -> Result<Self, D::Error> {
        struct V;
        impl<'de> serde::de::Visitor<'de> for V {
            type Value = PluginTable;
            fn expecting(&self, f: &mut std::fmt::Formatter) -> std::fmt::Result {
                f.write_str("a plugin name or a table with `type`")
            }
            fn visit_str<E: serde::de::Error>(self, v: &str) -> Result<PluginTable, E> {
                Ok(PluginTable(serde_json::json!({ "type": v })))
            }
            fn visit_map<A: serde::de::MapAccess<'de>>(
                self,
                map: A,
            ) -> Result<PluginTable, A::Error> {
                Map::<String, Value>::deserialize(serde::de::value::MapAccessDeserializer::new(map))
                    .map(|m| PluginTable(Value::Object(m)))
            }
        }
        d.deserialize_any(V)
    }
}

/// A serde_path_to_error path as the docs write it: `methods[1].sweep.params."agent.lr"`.
fn path_string(path: &serde_path_to_error::Path) -> String {
    use serde_path_to_error::Segment;
    let mut out = String::new();
    for segment in path {
        match segment {
            Segment::Seq { index } => out.push_str(&format!("[{index}]")),
            Segment::Map { key } | Segment::Enum { variant: key } => {
                if !out.is_empty() {
                    out.push('.');
                }
                if key
                    .chars()
                    .all(|c| c.is_ascii_alphanumeric() || c == '_' || c == '-')
                {
                    out.push_str(key);
                } else {
                    out.push_str(&format!("{key:?}"));
                }
            }
            Segment::Unknown => out.push_str(if out.is_empty() { "?" } else { ".?" }),
        }
    }
    out
}

/// The file and the error maker of one parse.
struct Ctx<'a> {
    file: &'a str,
}

impl Ctx<'_> {
    fn err(&self, path: impl Into<String>, message: impl Into<String>) -> ManifestError {
        ManifestError {
            file: self.file.to_string(),
            path: path.into(),
            message: message.into().replace('\n', " "),
        }
    }

    /// Deserialises the plugin table at `path` through the registry (`type` registered for
    /// `kind`, fields of the right types); the error names the failing field's path.
    fn check_plugin(
        &self,
        path: &str,
        kind: PluginKind,
        spec: &Value,
        note: &str,
    ) -> Result<(), ManifestError> {
        let r = match kind {
            PluginKind::Env => typed_config_at::<dyn EnvConfig>(kind, spec).map(drop),
            PluginKind::Agent => typed_config_at::<dyn AgentConfig>(kind, spec).map(drop),
            PluginKind::Curriculum => typed_config_at::<dyn CurriculumConfig>(kind, spec).map(drop),
            PluginKind::Teacher => typed_config_at::<dyn TeacherConfig>(kind, spec).map(drop),
            other => unreachable!("a manifest names no {other} at the top of a table"),
        };
        r.map_err(|e| self.err(join(path, &e.field), format!("{}{note}", e.error)))
    }
}

fn join(path: &str, key: &str) -> String {
    match (path.is_empty(), key.is_empty()) {
        (_, true) => path.to_string(),
        (true, false) => key.to_string(),
        (false, false) => format!("{path}.{key}"),
    }
}

/// Reads and validates a manifest file (loading its native plugins first).
pub fn load(path: &Path) -> Result<Manifest, ManifestError> {
    let file = path.display().to_string();
    let text = std::fs::read_to_string(path).map_err(|e| ManifestError {
        file: file.clone(),
        path: String::new(),
        message: format!("cannot read: {e}"),
    })?;
    let base = path.parent().map(Path::to_path_buf).unwrap_or_default();
    parse(&file, &text, &base)
}

/// Parses manifest `text` and checks every field and every plugin table against the registry
/// (`type` registered, fields of the right types; every sweep point too); `file` names it in
/// errors, `base` resolves `plugins`, which are loaded (once per process) before plugin names
/// are checked. Building the plugins against each task is [`crate::runner::prepare`]'s part.
pub fn parse(file: &str, text: &str, base: &Path) -> Result<Manifest, ManifestError> {
    let ctx = Ctx { file };
    let table: toml::Table = toml::from_str(text).map_err(|e| {
        let at = e
            .span()
            .map(|s| {
                let line = text[..s.start.min(text.len())].matches('\n').count() + 1;
                format!("line {line}: ")
            })
            .unwrap_or_default();
        ctx.err("", format!("{at}invalid TOML: {}", e.message()))
    })?;
    let root =
        serde_json::to_value(&table).map_err(|e| ctx.err("", format!("invalid TOML: {e}")))?;
    let raw: ManifestFile = serde_path_to_error::deserialize(root)
        .map_err(|e| ctx.err(path_string(e.path()), e.into_inner().to_string()))?;

    if raw.name.is_empty() {
        return Err(ctx.err("name", "must not be empty"));
    }
    let seeds = match raw.seeds {
        Seeds::Count(n) if n > MAX_RUNS => {
            return Err(ctx.err("seeds", format!("{n} seeds: at most {MAX_RUNS}")));
        }
        Seeds::Count(n) => (0..n).collect(),
        Seeds::List(list) => {
            if list.is_empty() {
                return Err(ctx.err("seeds", "must list at least one seed"));
            }
            for (i, s) in list.iter().enumerate() {
                if list[..i].contains(s) {
                    return Err(ctx.err(format!("seeds[{i}]"), format!("seed {s} is listed twice")));
                }
            }
            list
        }
    };
    let budget = raw.budget.0;
    let n_envs = raw.n_envs.map_or(1, |p| p.0 as usize);
    let env_threads = raw.env_threads.map_or(1, |p| p.0 as usize);
    if env_threads > n_envs {
        return Err(ctx.err(
            "env_threads",
            format!("{env_threads} threads for {n_envs} env copies: expected 1..={n_envs}"),
        ));
    }
    let eval = raw.eval.unwrap_or(EvalFile {
        every: None,
        episodes: None,
    });
    let eval_every = eval.every.map_or((budget / 10).max(1), |p| p.0);
    let eval_episodes = eval.episodes.map_or(10, |p| p.0 as usize);
    let checkpoint_every = raw.checkpoint_every.map_or(eval_every, |p| p.0);

    for (i, rel) in raw.plugins.iter().enumerate() {
        let path = format!("plugins[{i}]");
        let full = base.join(rel);
        if !full.exists() {
            return Err(ctx.err(
                path,
                format!("native library {} does not exist", full.display()),
            ));
        }
        load_native(&full).map_err(|e| ctx.err(&path, e))?;
    }

    if raw.tasks.is_empty() {
        return Err(ctx.err("tasks", "must list at least one task"));
    }
    let mut tasks: Vec<Task> = Vec::new();
    for (i, t) in raw.tasks.into_iter().enumerate() {
        let env = t.0;
        ctx.check_plugin(&format!("tasks[{i}]"), PluginKind::Env, &env, "")?;
        let label = env["type"].as_str().unwrap_or_default().to_string();
        tasks.push(Task {
            label,
            env,
            budget: None,
        });
    }
    let mut counts: BTreeMap<String, usize> = BTreeMap::new();
    for t in &tasks {
        *counts.entry(t.label.clone()).or_default() += 1;
    }
    let mut seen: BTreeMap<String, usize> = BTreeMap::new();
    for t in &mut tasks {
        if counts[&t.label] > 1 {
            let k = seen.entry(t.label.clone()).or_default();
            t.label = format!("{}#{k}", t.label);
            *k += 1;
        }
    }

    for (label, steps) in &raw.task_budgets {
        let Some(task) = tasks.iter_mut().find(|t| &t.label == label) else {
            let labels: Vec<&str> = tasks.iter().map(|t| t.label.as_str()).collect();
            return Err(ctx.err(
                format!("task_budgets.{label:?}"),
                format!("no task `{label}` (tasks: {})", labels.join(", ")),
            ));
        };
        task.budget = Some(steps.0);
    }

    let agent = raw.agent.0;
    ctx.check_plugin("agent", PluginKind::Agent, &agent, "")?;

    if raw.methods.is_empty() {
        return Err(ctx.err("methods", "must list at least one [[methods]] table"));
    }
    let mut methods = Vec::new();
    let mut names = BTreeSet::new();
    let mut total_points = 0u64;
    for (i, m) in raw.methods.into_iter().enumerate() {
        let path = format!("methods[{i}]");
        if m.name.is_empty() || m.name.contains('/') {
            return Err(ctx.err(
                format!("{path}.name"),
                "must be non-empty and contain no `/`",
            ));
        }
        if !names.insert(m.name.clone()) {
            return Err(ctx.err(
                format!("{path}.name"),
                format!("method `{}` is defined twice", m.name),
            ));
        }
        if m.curriculum.is_some() && m.teacher.is_some() {
            return Err(ctx.err(&path, "set either `curriculum` or `teacher`, not both"));
        }
        let sweep = m
            .sweep
            .map(|s| sweep_from_file(&ctx, &format!("{path}.sweep"), s))
            .transpose()?;
        let method = Method {
            name: m.name,
            curriculum: m.curriculum.map(|t| t.0),
            teacher: m.teacher.map(|t| t.0),
            agent: m.agent.map(|t| t.0),
            sweep,
        };
        let points = point_count(&method);
        total_points = total_points.saturating_add(points);
        let runs = total_points
            .saturating_mul(tasks.len() as u64)
            .saturating_mul(seeds.len() as u64);
        if runs > MAX_RUNS {
            return Err(ctx.err(
                &path,
                format!("the sweep grows to more than {MAX_RUNS} runs ({runs} so far)"),
            ));
        }
        for (k, point) in sweep_points(&method).into_iter().enumerate() {
            let (agent, curriculum, teacher) = method_configs(&method, &agent, &point)
                .map_err(|(p, msg)| ctx.err(format!("{path}.{p}"), msg))?;
            let note = point_note(k, &point);
            ctx.check_plugin(&format!("{path}.agent"), PluginKind::Agent, &agent, &note)?;
            if let Some(c) = &curriculum {
                let p = format!("{path}.curriculum");
                ctx.check_plugin(&p, PluginKind::Curriculum, c, &note)?;
            }
            if let Some(t) = &teacher {
                ctx.check_plugin(&format!("{path}.teacher"), PluginKind::Teacher, t, &note)?;
            }
        }
        methods.push(method);
    }

    let slurm = match &raw.slurm {
        Some(table) => {
            crate::slurm::parse_table(table).map_err(|(path, message)| ctx.err(path, message))?
        }
        None => Vec::new(),
    };
    let manifest = Manifest {
        name: raw.name,
        seeds,
        budget,
        n_envs,
        env_threads,
        eval_every,
        eval_episodes,
        checkpoint_every,
        plugins: raw.plugins,
        tasks,
        agent,
        reference: None,
        methods,
        slurm,
    };
    let expanded_names = manifest.method_names();
    if let Some(r) = &raw.reference
        && !expanded_names.iter().any(|n| n == r)
    {
        return Err(ctx.err(
            "reference",
            format!("no method `{r}` (methods: {})", expanded_names.join(", ")),
        ));
    }
    Ok(Manifest {
        reference: raw.reference,
        ..manifest
    })
}

/// ` (sweep point pK: a = 1, b = 2)` for a sweep point, empty without a sweep.
pub(crate) fn point_note(k: usize, point: &BTreeMap<String, Value>) -> String {
    if point.is_empty() {
        return String::new();
    }
    let kv: Vec<String> = point.iter().map(|(k, v)| format!("{k} = {v}")).collect();
    format!(" (sweep point p{k}: {})", kv.join(", "))
}

/// A sweep as written, checked: parameter keys name a table, grid values are non-empty
/// lists, ranges are ordered (and positive with `log`), `samples` only and always for
/// `random`.
fn sweep_from_file(ctx: &Ctx, path: &str, s: SweepFile) -> Result<Sweep, ManifestError> {
    let params_path = format!("{path}.params");
    if s.params.is_empty() {
        return Err(ctx.err(&params_path, "must name at least one parameter"));
    }
    let key_path = |k: &str| format!("{params_path}.{k:?}");
    for key in s.params.keys() {
        let head = key.split('.').next().unwrap_or_default();
        if !["curriculum", "teacher", "agent"].contains(&head) || !key.contains('.') {
            return Err(ctx.err(
                key_path(key),
                "a parameter is `curriculum.FIELD`, `teacher.FIELD` or `agent.FIELD`",
            ));
        }
    }
    match s.mode {
        SweepMode::Grid => {
            for (field, given) in [("samples", s.samples.is_some()), ("seed", s.seed.is_some())] {
                if given {
                    return Err(ctx.err(
                        format!("{path}.{field}"),
                        "only for mode = \"random\" (a grid takes every combination)",
                    ));
                }
            }
            let mut params = BTreeMap::new();
            for (k, v) in s.params {
                match v {
                    ParamFile::List(list) if !list.is_empty() => {
                        params.insert(k, list);
                    }
                    ParamFile::List(_) => {
                        return Err(ctx.err(key_path(&k), "must list at least one value"));
                    }
                    ParamFile::Range(_) => {
                        return Err(ctx.err(
                            key_path(&k),
                            "a grid takes a list of values (ranges are for mode = \"random\")",
                        ));
                    }
                }
            }
            Ok(Sweep::Grid { params })
        }
        SweepMode::Random => {
            let samples = s.samples.ok_or_else(|| {
                ctx.err(
                    format!("{path}.samples"),
                    "missing (required for mode = \"random\")",
                )
            })?;
            if samples.0 > MAX_RUNS {
                return Err(ctx.err(
                    format!("{path}.samples"),
                    format!("{} samples: at most {MAX_RUNS}", samples.0),
                ));
            }
            let mut params = BTreeMap::new();
            for (k, v) in s.params {
                let dist = match v {
                    ParamFile::List(list) if !list.is_empty() => Dist::Choice(list),
                    ParamFile::List(_) => {
                        return Err(ctx.err(key_path(&k), "must list at least one value"));
                    }
                    ParamFile::Range(r) => {
                        let ok = r.low.is_finite()
                            && r.high.is_finite()
                            && r.low <= r.high
                            && (!r.log || r.low > 0.0);
                        if !ok {
                            return Err(ctx.err(
                                key_path(&k),
                                "need finite low <= high (and low > 0 with log = true)",
                            ));
                        }
                        Dist::Range {
                            low: r.low,
                            high: r.high,
                            log: r.log,
                            int: r.int,
                        }
                    }
                };
                params.insert(k, dist);
            }
            Ok(Sweep::Random {
                samples: samples.0 as usize,
                seed: s.seed.unwrap_or(0),
                params,
            })
        }
    }
}

/// Deep-merges `over` into `base` (tables merge key by key; a different `type` replaces).
pub fn merge(base: &Value, over: &Value) -> Value {
    match (base, over) {
        (Value::Object(b), Value::Object(o)) => {
            if let (Some(bt), Some(ot)) = (b.get("type"), o.get("type"))
                && bt != ot
            {
                return over.clone();
            }
            let mut out = b.clone();
            for (k, v) in o {
                let merged = match out.get(k) {
                    Some(existing) => merge(existing, v),
                    None => v.clone(),
                };
                out.insert(k.clone(), merged);
            }
            Value::Object(out)
        }
        _ => over.clone(),
    }
}

/// Loads a native library (a library already loaded, e.g. by `--plugin`, is not loaded again).
fn load_native(path: &Path) -> Result<(), String> {
    moc_api::native::host::load_plugin(path)
        .map(|_| ())
        .map_err(|e| e.to_string())
}

/// How many points [`sweep_points`] gives (without making them).
fn point_count(method: &Method) -> u64 {
    match &method.sweep {
        None => 1,
        Some(Sweep::Grid { params }) => params
            .values()
            .fold(1u64, |n, v| n.saturating_mul(v.len() as u64)),
        Some(Sweep::Random { samples, .. }) => *samples as u64,
    }
}

/// The points of a method's sweep (one empty point without a sweep), deterministic.
pub fn sweep_points(method: &Method) -> Vec<BTreeMap<String, Value>> {
    match &method.sweep {
        None => vec![BTreeMap::new()],
        Some(Sweep::Grid { params }) => {
            let mut points = vec![BTreeMap::new()];
            for (k, values) in params {
                points = points
                    .into_iter()
                    .flat_map(|p| {
                        values.iter().map(move |v| {
                            let mut q = p.clone();
                            q.insert(k.clone(), v.clone());
                            q
                        })
                    })
                    .collect();
            }
            points
        }
        Some(Sweep::Random {
            samples,
            seed,
            params,
        }) => {
            let mut rng = ChaCha8Rng::seed_from_u64(*seed);
            (0..*samples)
                .map(|_| {
                    params
                        .iter()
                        .map(|(k, d)| {
                            let v = match d {
                                Dist::Choice(list) => list[rng.random_range(0..list.len())].clone(),
                                Dist::Range {
                                    low,
                                    high,
                                    log,
                                    int,
                                } => {
                                    let u: f64 = rng.random();
                                    let x = if *log {
                                        (low.ln() + u * (high.ln() - low.ln())).exp()
                                    } else {
                                        low + u * (high - low)
                                    };
                                    if *int {
                                        Value::from(x.round() as i64)
                                    } else {
                                        serde_json::Number::from_f64(x)
                                            .map(Value::Number)
                                            .unwrap_or(Value::Null)
                                    }
                                }
                            };
                            (k.clone(), v)
                        })
                        .collect()
                })
                .collect()
        }
    }
}

/// The (agent, curriculum, teacher) configs of a method at a sweep point; the error carries
/// the sub-path and message.
#[allow(clippy::type_complexity)]
pub(crate) fn method_configs(
    method: &Method,
    base_agent: &Value,
    point: &BTreeMap<String, Value>,
) -> Result<(Value, Option<Value>, Option<Value>), (String, String)> {
    let mut agent = match &method.agent {
        Some(over) => merge(base_agent, over),
        None => base_agent.clone(),
    };
    let mut curriculum = method.curriculum.clone();
    let mut teacher = method.teacher.clone();
    for (key, value) in point {
        let (head, rest) = key.split_once('.').unwrap_or((key, ""));
        let target = match head {
            "agent" => Some(&mut agent),
            "curriculum" => curriculum.as_mut(),
            "teacher" => teacher.as_mut(),
            _ => None,
        };
        let Some(target) = target else {
            return Err((
                format!("sweep.params.\"{key}\""),
                format!("the method has no `{head}` table to set `{rest}` in"),
            ));
        };
        set_path(target, rest, value.clone());
    }
    Ok((agent, curriculum, teacher))
}

fn set_path(target: &mut Value, path: &str, value: Value) {
    let mut cur = target;
    let parts: Vec<&str> = path.split('.').collect();
    for (i, part) in parts.iter().enumerate() {
        if !cur.is_object() {
            *cur = Value::Object(Map::new());
        }
        let obj = cur.as_object_mut().expect("object");
        if i + 1 == parts.len() {
            obj.insert(part.to_string(), value);
            return;
        }
        cur = obj
            .entry(part.to_string())
            .or_insert_with(|| Value::Object(Map::new()));
    }
}

/// Builds one copy of a task's env to read its spec (layout, episode length).
pub fn env_spec(env: &Value) -> anyhow::Result<EnvSpec> {
    let config = typed_config::<dyn EnvConfig>(PluginKind::Env, env)?;
    let built = config.build()?;
    Ok(built.spec().clone())
}

/// Replaces every character outside `[A-Za-z0-9._-]` with `-`.
pub fn sanitize(s: &str) -> String {
    s.chars()
        .map(|c| {
            if c.is_ascii_alphanumeric() || "._-".contains(c) {
                c
            } else {
                '-'
            }
        })
        .collect()
}

impl Manifest {
    /// Method names after sweep expansion (`name`, or `name/pK` per sweep point).
    pub fn method_names(&self) -> Vec<String> {
        self.methods
            .iter()
            .flat_map(|m| {
                let n = sweep_points(m).len();
                (0..n).map(move |k| {
                    if m.sweep.is_some() {
                        format!("{}/p{k}", m.name)
                    } else {
                        m.name.clone()
                    }
                })
            })
            .collect()
    }

    /// Env steps per run of `task`: its `task_budgets` entry, else `budget`.
    pub fn budget_of(&self, task: &Task) -> u64 {
        task.budget.unwrap_or(self.budget)
    }

    /// Expands methods x tasks x seeds (x sweep points) into runs, in a stable order.
    pub fn expand(&self) -> Expanded {
        let mut runs = Vec::new();
        let mut ids = BTreeSet::new();
        let names = self.method_names();
        for task in &self.tasks {
            let mut mi = 0;
            for method in &self.methods {
                for point in sweep_points(method) {
                    let (agent, curriculum, teacher) =
                        method_configs(method, &self.agent, &point).expect("validated manifest");
                    let mname = &names[mi];
                    for &seed in &self.seeds {
                        let index = runs.len();
                        let mut id = sanitize(&format!("{}__{}__s{seed}", task.label, mname));
                        if !ids.insert(id.clone()) {
                            id = format!("{id}__{index}");
                            ids.insert(id.clone());
                        }
                        runs.push(RunPlan {
                            index,
                            id,
                            task: task.label.clone(),
                            method: mname.clone(),
                            method_index: mi,
                            point: point.clone(),
                            seed,
                            env: task.env.clone(),
                            agent: agent.clone(),
                            curriculum: curriculum.clone(),
                            teacher: teacher.clone(),
                            budget: self.budget_of(task),
                            n_envs: self.n_envs,
                            env_threads: self.env_threads,
                            eval_every: self.eval_every,
                            eval_episodes: self.eval_episodes,
                            checkpoint_every: self.checkpoint_every,
                        });
                    }
                    mi += 1;
                }
            }
        }
        Expanded {
            name: self.name.clone(),
            reference: self.reference.clone(),
            methods: names,
            tasks: self.tasks.iter().map(|t| t.label.clone()).collect(),
            budget: self.budget,
            runs,
        }
    }

    /// The manifest as TOML; parsing it again gives an equal manifest.
    pub fn to_toml(&self) -> String {
        let mut root = Map::new();
        root.insert("name".into(), self.name.clone().into());
        root.insert("seeds".into(), self.seeds.clone().into());
        root.insert("budget".into(), self.budget.into());
        let task_budgets: Map<String, Value> = self
            .tasks
            .iter()
            .filter_map(|t| Some((t.label.clone(), t.budget?.into())))
            .collect();
        if !task_budgets.is_empty() {
            root.insert("task_budgets".into(), task_budgets.into());
        }
        root.insert("n_envs".into(), self.n_envs.into());
        if self.env_threads != 1 {
            root.insert("env_threads".into(), self.env_threads.into());
        }
        root.insert("checkpoint_every".into(), self.checkpoint_every.into());
        if let Some(r) = &self.reference {
            root.insert("reference".into(), r.clone().into());
        }
        root.insert("plugins".into(), self.plugins.clone().into());
        root.insert(
            "eval".into(),
            serde_json::json!({ "every": self.eval_every, "episodes": self.eval_episodes }),
        );
        root.insert(
            "tasks".into(),
            self.tasks.iter().map(|t| t.env.clone()).collect(),
        );
        root.insert("agent".into(), self.agent.clone());
        let methods: Vec<Value> = self
            .methods
            .iter()
            .map(|m| {
                let mut t = Map::new();
                t.insert("name".into(), m.name.clone().into());
                for (k, v) in [
                    ("curriculum", &m.curriculum),
                    ("teacher", &m.teacher),
                    ("agent", &m.agent),
                ] {
                    if let Some(v) = v {
                        t.insert(k.into(), v.clone());
                    }
                }
                if let Some(s) = &m.sweep {
                    t.insert(
                        "sweep".into(),
                        serde_json::to_value(s).expect("sweep serialises"),
                    );
                }
                Value::Object(t)
            })
            .collect();
        root.insert("methods".into(), methods.into());
        if !self.slurm.is_empty() {
            let table: Map<String, Value> = self
                .slurm
                .iter()
                .map(|d| (d.option.clone(), d.toml_value()))
                .collect();
            root.insert("slurm".into(), table.into());
        }
        toml::to_string(&Value::Object(root)).expect("manifest serialises to TOML")
    }
}
