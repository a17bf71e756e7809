//! The sweep manifest: parsing, validation (every error is one line naming the file, the field
//! path and the valid choices) and expansion into runs.

use std::collections::{BTreeMap, BTreeSet};
use std::path::{Path, PathBuf};

use moc_api::registry::{PluginKind, typed_config};
use moc_api::{AgentConfig, CurriculumConfig, EnvConfig, EnvSpec, MocError, TeacherConfig};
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

struct Ctx<'a> {
    file: &'a str,
}

impl Ctx<'_> {
    fn err(&self, path: impl Into<String>, message: impl Into<String>) -> ManifestError {
        ManifestError {
            file: self.file.to_string(),
            path: path.into(),
            message: message.into(),
        }
    }

    fn check_keys(
        &self,
        path: &str,
        table: &Map<String, Value>,
        allowed: &[&str],
    ) -> Result<(), ManifestError> {
        for key in table.keys() {
            if !allowed.contains(&key.as_str()) {
                return Err(self.err(
                    join(path, key),
                    format!("unknown field `{key}` (valid: {})", allowed.join(", ")),
                ));
            }
        }
        Ok(())
    }

    fn positive(&self, path: &str, v: &Value) -> Result<u64, ManifestError> {
        match v.as_i64() {
            Some(n) if n > 0 => Ok(n as u64),
            Some(n) => Err(self.err(path, format!("must be a positive integer, got {n}"))),
            None => Err(self.err(
                path,
                format!("expected a positive integer, got {}", kind_of(v)),
            )),
        }
    }

    fn string<'v>(&self, path: &str, v: &'v Value) -> Result<&'v str, ManifestError> {
        v.as_str()
            .ok_or_else(|| self.err(path, format!("expected a string, got {}", kind_of(v))))
    }

    fn table<'v>(&self, path: &str, v: &'v Value) -> Result<&'v Map<String, Value>, ManifestError> {
        v.as_object()
            .ok_or_else(|| self.err(path, format!("expected a table, got {}", kind_of(v))))
    }

    fn array<'v>(&self, path: &str, v: &'v Value) -> Result<&'v Vec<Value>, ManifestError> {
        v.as_array()
            .ok_or_else(|| self.err(path, format!("expected an array, got {}", kind_of(v))))
    }

    /// Maps a registry error of the plugin table at `path` to a field path and message.
    fn plugin_err(&self, path: &str, e: MocError) -> ManifestError {
        match e {
            MocError::Unknown { .. } => self.err(join(path, "type"), e.to_string()),
            other => {
                let msg = other.to_string();
                if msg.starts_with("type: ") {
                    return self.err(join(path, "type"), msg.trim_start_matches("type: "));
                }
                // "{kind} `{name}`: field `{path}`: {inner}"
                if let Some(start) = msg.find(": field `") {
                    let rest = &msg[start + 9..];
                    if let Some(end) = rest.find("`: ") {
                        let field = &rest[..end];
                        let inner = &rest[end + 3..];
                        return self.err(join(path, field), format!("{}: {inner}", &msg[..start]));
                    }
                }
                if let Some(start) = msg.find("unknown field `") {
                    let rest = &msg[start + 15..];
                    if let Some(end) = rest.find('`') {
                        return self.err(join(path, &rest[..end]), msg.clone());
                    }
                }
                self.err(path, msg)
            }
        }
    }
}

fn join(path: &str, key: &str) -> String {
    if path.is_empty() {
        key.to_string()
    } else {
        format!("{path}.{key}")
    }
}

fn kind_of(v: &Value) -> String {
    match v {
        Value::Null => "nothing".into(),
        Value::Bool(b) => format!("boolean {b}"),
        Value::Number(n) => format!("number {n}"),
        Value::String(s) => format!("string {s:?}"),
        Value::Array(_) => "an array".into(),
        Value::Object(_) => "a table".into(),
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

/// A plugin table: a string is shorthand for `{ type = "..." }`.
fn plugin_table(ctx: &Ctx, path: &str, v: &Value) -> Result<Value, ManifestError> {
    match v {
        Value::String(s) => Ok(serde_json::json!({ "type": s })),
        Value::Object(_) => Ok(v.clone()),
        other => Err(ctx.err(
            path,
            format!(
                "expected a plugin name or a table with `type`, got {}",
                kind_of(other)
            ),
        )),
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

/// Parses and validates manifest `text`; `file` names it in errors, `base` resolves `plugins`.
/// Native plugins are loaded (once per process) before plugin names are checked.
pub fn parse(file: &str, text: &str, base: &Path) -> Result<Manifest, ManifestError> {
    let ctx = Ctx { file };
    let table: toml::Table = toml::from_str(text).map_err(|e| {
        let msg = e.message().replace('\n', " ");
        let at = e
            .span()
            .map(|s| {
                let line = text[..s.start.min(text.len())].matches('\n').count() + 1;
                format!("line {line}: ")
            })
            .unwrap_or_default();
        ctx.err("", format!("{at}invalid TOML: {msg}"))
    })?;
    let root =
        serde_json::to_value(&table).map_err(|e| ctx.err("", format!("invalid TOML: {e}")))?;
    let root = ctx.table("", &root)?;
    ctx.check_keys(
        "",
        root,
        &[
            "name",
            "seeds",
            "budget",
            "n_envs",
            "env_threads",
            "eval",
            "checkpoint_every",
            "plugins",
            "tasks",
            "agent",
            "reference",
            "methods",
        ],
    )?;
    let need = |k: &str| root.get(k).ok_or_else(|| ctx.err(k, "missing (required)"));

    let name = ctx.string("name", need("name")?)?.to_string();
    if name.is_empty() {
        return Err(ctx.err("name", "must not be empty"));
    }
    let seeds = match need("seeds")? {
        Value::Array(list) => {
            let mut seeds = Vec::new();
            for (i, s) in list.iter().enumerate() {
                let p = format!("seeds[{i}]");
                match s.as_i64() {
                    Some(n) if n >= 0 => {
                        if seeds.contains(&(n as u64)) {
                            return Err(ctx.err(p, format!("seed {n} is listed twice")));
                        }
                        seeds.push(n as u64)
                    }
                    _ => {
                        return Err(ctx.err(
                            p,
                            format!("expected a non-negative integer, got {}", kind_of(s)),
                        ));
                    }
                }
            }
            if seeds.is_empty() {
                return Err(ctx.err("seeds", "must list at least one seed"));
            }
            seeds
        }
        v @ Value::Number(_) => (0..ctx.positive("seeds", v)?).collect(),
        other => {
            return Err(ctx.err(
                "seeds",
                format!(
                    "expected a count or a list of seeds, got {}",
                    kind_of(other)
                ),
            ));
        }
    };
    let budget = ctx.positive("budget", need("budget")?)?;
    let n_envs = match root.get("n_envs") {
        Some(v) => ctx.positive("n_envs", v)? as usize,
        None => 1,
    };
    let env_threads = match root.get("env_threads") {
        Some(v) => ctx.positive("env_threads", v)? as usize,
        None => 1,
    };
    if env_threads > n_envs {
        return Err(ctx.err(
            "env_threads",
            format!("{env_threads} threads for {n_envs} env copies: expected 1..={n_envs}"),
        ));
    }
    let (mut eval_every, mut eval_episodes) = ((budget / 10).max(1), 10usize);
    if let Some(v) = root.get("eval") {
        let t = ctx.table("eval", v)?;
        ctx.check_keys("eval", t, &["every", "episodes"])?;
        if let Some(v) = t.get("every") {
            eval_every = ctx.positive("eval.every", v)?;
        }
        if let Some(v) = t.get("episodes") {
            eval_episodes = ctx.positive("eval.episodes", v)? as usize;
        }
    }
    let checkpoint_every = match root.get("checkpoint_every") {
        Some(v) => ctx.positive("checkpoint_every", v)?,
        None => eval_every,
    };

    let mut plugins = Vec::new();
    if let Some(v) = root.get("plugins") {
        for (i, p) in ctx.array("plugins", v)?.iter().enumerate() {
            let path = format!("plugins[{i}]");
            let rel = ctx.string(&path, p)?;
            let full = base.join(rel);
            if !full.exists() {
                return Err(ctx.err(
                    path,
                    format!("native library {} does not exist", full.display()),
                ));
            }
            load_native(&full).map_err(|e| ctx.err(&path, e))?;
            plugins.push(rel.to_string());
        }
    }

    // Tasks.
    let task_list = ctx.array("tasks", need("tasks")?)?;
    if task_list.is_empty() {
        return Err(ctx.err("tasks", "must list at least one task"));
    }
    let mut tasks: Vec<Task> = Vec::new();
    for (i, t) in task_list.iter().enumerate() {
        let path = format!("tasks[{i}]");
        let env = plugin_table(&ctx, &path, t)?;
        check_plugin(&ctx, &path, PluginKind::Env, &env)?;
        let ty = env["type"].as_str().unwrap_or_default().to_string();
        tasks.push(Task { label: ty, env });
    }
    let mut counts: BTreeMap<String, usize> = BTreeMap::new();
    for t in &tasks {
        *counts.entry(t.label.clone()).or_default() += 1;
    }
    let mut seen: BTreeMap<String, usize> = BTreeMap::new();
    for t in &mut tasks {
        if counts[&t.label] > 1 {
            let k = seen.entry(t.label.clone()).or_default();
            let label = format!("{}#{k}", t.label);
            *k += 1;
            t.label = label;
        }
    }

    let agent = plugin_table(&ctx, "agent", need("agent")?)?;
    check_plugin(&ctx, "agent", PluginKind::Agent, &agent)?;

    // Methods.
    let method_list = ctx.array("methods", need("methods")?)?;
    if method_list.is_empty() {
        return Err(ctx.err("methods", "must list at least one [[methods]] table"));
    }
    let mut methods = Vec::new();
    let mut names = BTreeSet::new();
    for (i, m) in method_list.iter().enumerate() {
        let path = format!("methods[{i}]");
        let t = ctx.table(&path, m)?;
        ctx.check_keys(
            &path,
            t,
            &["name", "curriculum", "teacher", "agent", "sweep"],
        )?;
        let name_path = format!("{path}.name");
        let name = ctx
            .string(
                &name_path,
                t.get("name")
                    .ok_or_else(|| ctx.err(&name_path, "missing (required)"))?,
            )?
            .to_string();
        if name.is_empty() || name.contains('/') {
            return Err(ctx.err(name_path, "must be non-empty and contain no `/`"));
        }
        if !names.insert(name.clone()) {
            return Err(ctx.err(name_path, format!("method `{name}` is defined twice")));
        }
        let curriculum = t
            .get("curriculum")
            .map(|v| plugin_table(&ctx, &format!("{path}.curriculum"), v))
            .transpose()?;
        let teacher = t
            .get("teacher")
            .map(|v| plugin_table(&ctx, &format!("{path}.teacher"), v))
            .transpose()?;
        if curriculum.is_some() && teacher.is_some() {
            return Err(ctx.err(&path, "set either `curriculum` or `teacher`, not both"));
        }
        let agent_over = t
            .get("agent")
            .map(|v| plugin_table(&ctx, &format!("{path}.agent"), v))
            .transpose()?;
        let sweep = t
            .get("sweep")
            .map(|v| parse_sweep(&ctx, &format!("{path}.sweep"), v))
            .transpose()?;
        let method = Method {
            name,
            curriculum,
            teacher,
            agent: agent_over,
            sweep,
        };
        for (k, point) in sweep_points(&method).into_iter().enumerate() {
            let configs = method_configs(&method, &agent, &point)
                .map_err(|(p, msg)| ctx.err(format!("{path}.{p}"), msg))?;
            let where_ = if method.sweep.is_some() {
                format!("{path}(sweep point {k})")
            } else {
                path.clone()
            };
            check_method(&ctx, &where_, &configs)?;
        }
        methods.push(method);
    }

    let manifest_partial = Manifest {
        name,
        seeds,
        budget,
        n_envs,
        env_threads,
        eval_every,
        eval_episodes,
        checkpoint_every,
        plugins,
        tasks,
        agent,
        reference: None,
        methods,
    };
    let expanded_names = manifest_partial.method_names();
    let reference = match root.get("reference") {
        Some(v) => {
            let r = ctx.string("reference", v)?;
            if !expanded_names.iter().any(|n| n == r) {
                return Err(ctx.err(
                    "reference",
                    format!("no method `{r}` (methods: {})", expanded_names.join(", ")),
                ));
            }
            Some(r.to_string())
        }
        None => None,
    };
    Ok(Manifest {
        reference,
        ..manifest_partial
    })
}

fn load_native(path: &Path) -> Result<(), String> {
    use std::sync::Mutex;
    static LOADED: Mutex<Vec<PathBuf>> = Mutex::new(Vec::new());
    let canon = path.canonicalize().unwrap_or_else(|_| path.to_path_buf());
    let mut loaded = LOADED.lock().unwrap_or_else(|e| e.into_inner());
    if loaded.contains(&canon) {
        return Ok(());
    }
    moc_api::native::host::load_plugin(path).map_err(|e| e.to_string())?;
    loaded.push(canon);
    Ok(())
}

fn parse_sweep(ctx: &Ctx, path: &str, v: &Value) -> Result<Sweep, ManifestError> {
    let t = ctx.table(path, v)?;
    let mode_path = format!("{path}.mode");
    let mode = ctx.string(
        &mode_path,
        t.get("mode")
            .ok_or_else(|| ctx.err(&mode_path, "missing (valid: grid, random)"))?,
    )?;
    let params_path = format!("{path}.params");
    let params = ctx.table(
        &params_path,
        t.get("params")
            .ok_or_else(|| ctx.err(&params_path, "missing (a table \"table.field\" = values)"))?,
    )?;
    if params.is_empty() {
        return Err(ctx.err(&params_path, "must name at least one parameter"));
    }
    for key in params.keys() {
        let head = key.split('.').next().unwrap_or_default();
        if !["curriculum", "teacher", "agent"].contains(&head) || !key.contains('.') {
            return Err(ctx.err(
                format!("{params_path}.\"{key}\""),
                "a parameter is `curriculum.FIELD`, `teacher.FIELD` or `agent.FIELD`",
            ));
        }
    }
    match mode {
        "grid" => {
            ctx.check_keys(path, t, &["mode", "params"])?;
            let mut out = BTreeMap::new();
            for (k, v) in params {
                let p = format!("{params_path}.\"{k}\"");
                let list = ctx.array(&p, v)?;
                if list.is_empty() {
                    return Err(ctx.err(p, "must list at least one value"));
                }
                out.insert(k.clone(), list.clone());
            }
            Ok(Sweep::Grid { params: out })
        }
        "random" => {
            ctx.check_keys(path, t, &["mode", "params", "samples", "seed"])?;
            let sp = format!("{path}.samples");
            let samples = ctx.positive(
                &sp,
                t.get("samples")
                    .ok_or_else(|| ctx.err(&sp, "missing (required for mode = \"random\")"))?,
            )? as usize;
            let seed = match t.get("seed") {
                Some(v) => v.as_u64().ok_or_else(|| {
                    ctx.err(
                        format!("{path}.seed"),
                        format!("expected a non-negative integer, got {}", kind_of(v)),
                    )
                })?,
                None => 0,
            };
            let mut out = BTreeMap::new();
            for (k, v) in params {
                let p = format!("{params_path}.\"{k}\"");
                let dist = match v {
                    Value::Array(list) if !list.is_empty() => Dist::Choice(list.clone()),
                    Value::Object(r) => {
                        ctx.check_keys(&p, r, &["low", "high", "log", "int"])?;
                        let num = |f: &str| {
                            r.get(f).and_then(Value::as_f64).ok_or_else(|| {
                                ctx.err(format!("{p}.{f}"), "expected a number (required)")
                            })
                        };
                        let flag = |f: &str| match r.get(f) {
                            None => Ok(false),
                            Some(Value::Bool(b)) => Ok(*b),
                            Some(o) => Err(ctx.err(
                                format!("{p}.{f}"),
                                format!("expected a boolean, got {}", kind_of(o)),
                            )),
                        };
                        let (low, high, log, int) =
                            (num("low")?, num("high")?, flag("log")?, flag("int")?);
                        if low > high || (log && low <= 0.0) {
                            return Err(
                                ctx.err(&p, "need low <= high (and low > 0 with log = true)")
                            );
                        }
                        Dist::Range {
                            low,
                            high,
                            log,
                            int,
                        }
                    }
                    other => {
                        return Err(ctx.err(
                            p,
                            format!(
                                "expected a non-empty list or {{ low, high, log, int }}, got {}",
                                kind_of(other)
                            ),
                        ));
                    }
                };
                out.insert(k.clone(), dist);
            }
            Ok(Sweep::Random {
                samples,
                seed,
                params: out,
            })
        }
        other => Err(ctx.err(
            mode_path,
            format!("unknown mode `{other}` (valid: grid, random)"),
        )),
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
fn method_configs(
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

#[allow(clippy::type_complexity)]
fn check_method(
    ctx: &Ctx,
    path: &str,
    configs: &(Value, Option<Value>, Option<Value>),
) -> Result<(), ManifestError> {
    let (agent, curriculum, teacher) = configs;
    check_plugin(ctx, &format!("{path}.agent"), PluginKind::Agent, agent)?;
    if let Some(c) = curriculum {
        check_plugin(
            ctx,
            &format!("{path}.curriculum"),
            PluginKind::Curriculum,
            c,
        )?;
    }
    if let Some(t) = teacher {
        check_plugin(ctx, &format!("{path}.teacher"), PluginKind::Teacher, t)?;
    }
    Ok(())
}

fn typed_check(kind: PluginKind, spec: &Value) -> Result<(), MocError> {
    match kind {
        PluginKind::Env => typed_config::<dyn EnvConfig>(kind, spec).map(drop),
        PluginKind::Agent => typed_config::<dyn AgentConfig>(kind, spec).map(drop),
        PluginKind::Curriculum => typed_config::<dyn CurriculumConfig>(kind, spec).map(drop),
        PluginKind::Teacher => typed_config::<dyn TeacherConfig>(kind, spec).map(drop),
        other => Err(MocError::invalid(format!(
            "a manifest cannot name a {other} here"
        ))),
    }
}

/// Deserialises a plugin table through the registry; on an error without a field path (the
/// typetag content buffer loses it) finds the offending field by trying each one alone over
/// the plugin's default config.
fn check_plugin(
    ctx: &Ctx,
    path: &str,
    kind: PluginKind,
    spec: &Value,
) -> Result<(), ManifestError> {
    let Err(e) = typed_check(kind, spec) else {
        return Ok(());
    };
    let first = ctx.plugin_err(path, e);
    if first.path != path {
        return Err(first);
    }
    let name = spec.get("type").and_then(Value::as_str).unwrap_or_default();
    let default = moc_api::registry::plugins()
        .into_iter()
        .find(|p| p.kind == kind && p.name == name)
        .map(|p| p.config);
    if let (Some(Value::Object(default)), Some(fields)) = (default, spec.as_object()) {
        for (k, v) in fields {
            if k == "type" {
                continue;
            }
            let mut one = default.clone();
            one.insert(k.clone(), v.clone());
            if let Err(e) = typed_check(kind, &Value::Object(one)) {
                let located = ctx.plugin_err(path, e);
                if located.path == path {
                    return Err(ctx.err(join(path, k), located.message));
                }
                return Err(located);
            }
        }
    }
    Err(first)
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
                            budget: self.budget,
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
        toml::to_string(&Value::Object(root)).expect("manifest serialises to TOML")
    }
}
