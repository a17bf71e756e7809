//! The files a run logs, for `moc run` and `moc train --out`, and how they are read back:
//!
//! - `metrics.csv`: one row per evaluation. Its one schema is [`EvalRow`], written and read
//!   with the `csv` crate and serde (columns [`METRICS_COLUMNS`]).
//! - `eval-episodes.jsonl`: one [`EvalEpisode`] per evaluation episode (its goal, start and
//!   outcome: the coverage maps).
//! - `visits.jsonl`: [`VisitLine`]s, sampled from training steps and from episode ends (the
//!   planned goals, for the subgoal pictures); at most [`MAX_VISIT_LINES`].
//! - `visits-grid.json`: a [`VisitGrid`], the positions of the drawn bodies at *every* training
//!   step of every env copy counted on a grid over the env's layout, per third of the budget
//!   (the state-visitation heat maps). Written atomically at each checkpoint and at the end;
//!   the checkpoint holds it too, so a resumed run's grid is the uninterrupted run's.
//! - `events.out.tfevents.moc`: TensorBoard events (training, curriculum and evaluation
//!   scalars against env steps), so `tensorboard --logdir DIR` shows a sweep while it runs.
//!
//! The files are appended to and synced at each checkpoint; [`LogPosition`] records their
//! lengths then (and the visit grid), and a resume cuts them back to it, so a resumed run's
//! files equal an uninterrupted run's (but for wall times).

use std::fs::File;
use std::io::{BufWriter, Write};
use std::path::{Path, PathBuf};
use std::sync::Arc;

use anyhow::Context;
use moc_api::env::SnapshotRole;
use moc_api::{EnvSpec, Environment, EpisodeOutcome, EpisodePlan, LearnStats, StateSnapshot, Step};
use serde::{Deserialize, Serialize};
use syntaxdot_summary::SummaryWriter;

use crate::train::{EvalEpisode, EvalRow};

/// File name of the metrics.
pub const METRICS_FILE: &str = "metrics.csv";
/// File name of the evaluation episodes.
pub const EVAL_EPISODES_FILE: &str = "eval-episodes.jsonl";
/// File name of the visit samples.
pub const VISITS_FILE: &str = "visits.jsonl";
/// File name of the visit grid.
pub const VISIT_GRID_FILE: &str = "visits-grid.json";
/// File name of the TensorBoard events (TensorBoard reads files whose name has `tfevents`).
pub const EVENTS_FILE: &str = "events.out.tfevents.moc";
/// The columns of `metrics.csv`: [`EvalRow`]'s fields, in order.
pub const METRICS_COLUMNS: [&str; 5] = [
    "env_steps",
    "mean_episode_reward",
    "fractional_success",
    "success_rate",
    "wall_seconds",
];
/// At most this many lines in a run's `visits.jsonl`.
pub const MAX_VISIT_LINES: u64 = 10_000;

/// What a line of `visits.jsonl` samples.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "kebab-case")]
pub enum VisitKind {
    /// A training step (every env copy at a sampled step).
    #[default]
    Step,
    /// The end of a training episode (with the episode's plan and outcome).
    Episode,
}

/// One line of `visits.jsonl`.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct VisitLine {
    /// Env steps of training so far (all copies).
    pub t: u64,
    /// A step or an episode end.
    pub kind: VisitKind,
    /// The env copy.
    pub env: usize,
    /// Planned goal of the episode (a curriculum's subgoal), if set.
    pub goal: Option<Vec<f32>>,
    /// Planned initial state, if set.
    pub init: Option<Vec<f32>>,
    /// Whether the task counts as solved at this step (at the episode's end for `episode`).
    pub success: bool,
    /// The env's snapshot: `(role, [x, y, z])`.
    pub points: Vec<(SnapshotRole, [f32; 3])>,
}

/// How often a run samples visits, and the grid it counts every step on.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct VisitSampling {
    /// Every env copy is sampled at the first step after each multiple of this many env steps.
    pub step_stride: u64,
    /// Every this-many-th finished episode is sampled.
    pub episode_stride: u64,
    /// The visit grid, for envs with a layout.
    pub grid: Option<GridSpec>,
}

impl VisitSampling {
    /// About 8,000 step lines and 1,500 episode lines over a run of `budget` env steps on
    /// `n_envs` copies of the env `spec`, and a [`GRID_BINS`]-square grid over its layout.
    pub fn for_run(budget: u64, n_envs: usize, spec: &EnvSpec) -> Self {
        let est_episodes = budget / spec.episode_length.max(1) as u64;
        Self {
            step_stride: (budget.saturating_mul(n_envs as u64) / 8000).max(1),
            episode_stride: (est_episodes / 1500).max(1),
            grid: spec.layout.as_ref().map(|l| GridSpec {
                x_range: l.x_range,
                y_range: l.y_range,
                bins: GRID_BINS,
                budget,
            }),
        }
    }
}

/// Cells per axis of a run's visit grid.
pub const GRID_BINS: usize = 48;
/// Phases of training a visit grid keeps apart: thirds of the budget.
pub const GRID_PHASES: usize = 3;

/// Where and how finely a visit grid counts.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct GridSpec {
    /// `[x_min, x_max]` (the env layout's).
    pub x_range: [f32; 2],
    /// `[y_min, y_max]`.
    pub y_range: [f32; 2],
    /// Cells per axis.
    pub bins: usize,
    /// The run's budget in env steps (the phases are its thirds).
    pub budget: u64,
}

/// The drawn bodies' positions (every snapshot point but goals and obstacles) at every
/// training step of every env copy, counted on a `bins x bins` grid over the layout, one
/// grid per role and third of the budget. Exact: `steps` is the number of steps counted and
/// every counted point is in a cell or in `outside`.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct VisitGrid {
    /// Cells per axis.
    pub bins: usize,
    /// `[x_min, x_max]` of the grid.
    pub x_range: [f32; 2],
    /// `[y_min, y_max]` of the grid.
    pub y_range: [f32; 2],
    /// The run's budget; env step `t` (1-based) is in phase `min(2, 3 (t - 1) / budget)`.
    pub budget: u64,
    /// Env steps done before counting began: 0, unless the run resumed from a checkpoint
    /// written before runs kept visit grids.
    pub from_env_steps: u64,
    /// Steps counted (one per env copy and step).
    pub steps: u64,
    /// One layer per role, in the order the roles first appeared.
    pub layers: Vec<GridLayer>,
}

/// The counts of one role.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct GridLayer {
    /// What the points are (agent, fingertip, block).
    pub role: SnapshotRole,
    /// `counts[(phase * bins + iy) * bins + ix]`; cell `(ix, iy)` covers
    /// `[x_min + ix dx, x_min + (ix + 1) dx)` (the last cell includes `x_max`), likewise y.
    pub counts: Vec<u64>,
    /// Points outside the grid, per phase.
    pub outside: [u64; GRID_PHASES],
}

impl GridLayer {
    /// The counts of one phase (`bins * bins`, row `iy` after row `iy - 1`).
    pub fn phase(&self, phase: usize, bins: usize) -> &[u64] {
        &self.counts[phase * bins * bins..(phase + 1) * bins * bins]
    }

    /// Every counted point of the layer: in cells and outside.
    pub fn total(&self) -> u64 {
        self.counts.iter().sum::<u64>() + self.outside.iter().sum::<u64>()
    }
}

impl VisitGrid {
    /// An empty grid that starts counting after `from_env_steps` env steps.
    pub fn new(spec: &GridSpec, from_env_steps: u64) -> Self {
        Self {
            bins: spec.bins,
            x_range: spec.x_range,
            y_range: spec.y_range,
            budget: spec.budget,
            from_env_steps,
            steps: 0,
            layers: vec![],
        }
    }

    /// Whether the grid counts on `spec`'s cells and phases.
    pub fn matches(&self, spec: &GridSpec) -> bool {
        self.bins == spec.bins
            && self.x_range == spec.x_range
            && self.y_range == spec.y_range
            && self.budget == spec.budget
    }

    /// The phase of the step that brought the run to `env_steps` env steps.
    pub fn phase_of(&self, env_steps: u64) -> usize {
        let t = env_steps.saturating_sub(1) as u128;
        ((t * GRID_PHASES as u128 / self.budget.max(1) as u128) as usize).min(GRID_PHASES - 1)
    }

    /// The cell of `(x, y)`, `None` outside the grid.
    pub fn cell(&self, x: f32, y: f32) -> Option<usize> {
        let [x0, x1] = self.x_range;
        let [y0, y1] = self.y_range;
        let fx = (x - x0) / (x1 - x0);
        let fy = (y - y0) / (y1 - y0);
        if !(0.0..=1.0).contains(&fx) || !(0.0..=1.0).contains(&fy) {
            return None;
        }
        let b = self.bins;
        let ix = ((fx * b as f32) as usize).min(b - 1);
        let iy = ((fy * b as f32) as usize).min(b - 1);
        Some(iy * b + ix)
    }

    /// Counts the snapshot of the step that brought the run to `env_steps` env steps.
    pub fn add(&mut self, env_steps: u64, snapshot: &StateSnapshot) {
        self.steps += 1;
        let phase = self.phase_of(env_steps);
        let cells = self.bins * self.bins;
        for (role, p) in &snapshot.points {
            if matches!(role, SnapshotRole::Goal | SnapshotRole::Obstacle) {
                continue;
            }
            let cell = self.cell(p[0], p[1]);
            let layer = match self.layers.iter().position(|l| l.role == *role) {
                Some(i) => &mut self.layers[i],
                None => {
                    self.layers.push(GridLayer {
                        role: *role,
                        counts: vec![0; GRID_PHASES * cells],
                        outside: [0; GRID_PHASES],
                    });
                    self.layers.last_mut().expect("just pushed")
                }
            };
            match cell {
                Some(c) => layer.counts[phase * cells + c] += 1,
                None => layer.outside[phase] += 1,
            }
        }
    }

    /// Sums `other` (another run on the same grid) into this one.
    pub fn merge(&mut self, other: &VisitGrid) -> anyhow::Result<()> {
        anyhow::ensure!(
            self.bins == other.bins
                && self.x_range == other.x_range
                && self.y_range == other.y_range,
            "visit grids over different cells"
        );
        self.steps += other.steps;
        self.from_env_steps += other.from_env_steps;
        for l in &other.layers {
            match self.layers.iter_mut().find(|m| m.role == l.role) {
                Some(m) => {
                    for (a, b) in m.counts.iter_mut().zip(&l.counts) {
                        *a += b;
                    }
                    for (a, b) in m.outside.iter_mut().zip(&l.outside) {
                        *a += b;
                    }
                }
                None => self.layers.push(l.clone()),
            }
        }
        Ok(())
    }

    fn check(&self) -> anyhow::Result<()> {
        anyhow::ensure!(self.bins > 0, "bins = 0");
        anyhow::ensure!(
            self.x_range[0] < self.x_range[1] && self.y_range[0] < self.y_range[1],
            "empty x_range or y_range"
        );
        let cells = GRID_PHASES * self.bins * self.bins;
        for (i, l) in self.layers.iter().enumerate() {
            anyhow::ensure!(
                l.counts.len() == cells,
                "layers[{i}]: {} counts, expected {cells} ({GRID_PHASES} phases x {} x {})",
                l.counts.len(),
                self.bins,
                self.bins
            );
            anyhow::ensure!(
                !self.layers[..i].iter().any(|m| m.role == l.role),
                "layers[{i}]: role {:?} twice",
                l.role
            );
        }
        Ok(())
    }
}

/// Where a run's log files were at a checkpoint.
#[derive(Clone, Debug, Default, PartialEq, Serialize, Deserialize)]
pub struct LogPosition {
    /// Bytes of `metrics.csv`.
    pub metrics_bytes: u64,
    /// Bytes of `visits.jsonl`.
    pub visits_bytes: u64,
    /// Bytes of `eval-episodes.jsonl` (0 in checkpoints from before the file).
    #[serde(default)]
    pub eval_episodes_bytes: u64,
    /// Lines of `visits.jsonl`.
    pub visit_lines: u64,
    /// Bytes of the TensorBoard events.
    pub events_bytes: u64,
    /// Training episodes finished.
    pub episodes: u64,
    /// Env steps done.
    pub env_steps: u64,
    /// The visit grid (for envs with a layout; absent in checkpoints from before grids).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub grid: Option<VisitGrid>,
}

/// A file shared by the TensorBoard writer (which owns its writer) and the log (which syncs
/// it and reads its length).
struct SharedFile(Arc<File>);

impl Write for SharedFile {
    fn write(&mut self, buf: &[u8]) -> std::io::Result<usize> {
        (&*self.0).write(buf)
    }
    fn flush(&mut self) -> std::io::Result<()> {
        (&*self.0).flush()
    }
}

/// The open log files of a run.
pub struct RunLog {
    dir: PathBuf,
    metrics: csv::Writer<File>,
    eval_episodes: BufWriter<File>,
    visits: BufWriter<File>,
    events: SummaryWriter<BufWriter<SharedFile>>,
    events_file: Arc<File>,
    sampling: VisitSampling,
    visit_lines: u64,
    episodes: u64,
    env_steps: u64,
    /// `env_steps / step_stride` of the last sampled step, and that step.
    step_bucket: u64,
    sampled_at: u64,
    grid: Option<VisitGrid>,
    error: Option<anyhow::Error>,
}

/// Opens `path` for appending, cut back to `len` bytes (an error if it is shorter: something
/// was lost after the checkpoint that recorded `len`), or created empty.
fn open_at(path: &Path, len: Option<u64>) -> anyhow::Result<File> {
    let file = std::fs::OpenOptions::new()
        .create(true)
        .append(true)
        .open(path)
        .with_context(|| format!("{}: cannot open", path.display()))?;
    let keep = len.unwrap_or(0);
    let have = file.metadata()?.len();
    if have < keep {
        anyhow::bail!(
            "{}: {have} bytes, but the checkpoint recorded {keep}: the file lost data",
            path.display()
        );
    }
    file.set_len(keep)
        .with_context(|| format!("{}: cannot truncate", path.display()))?;
    Ok(file)
}

impl RunLog {
    /// Opens the log files in `dir`: new ones, or (with `resume`) the existing ones cut back
    /// to where the checkpoint left them.
    pub fn open(
        dir: &Path,
        resume: Option<&LogPosition>,
        sampling: VisitSampling,
    ) -> anyhow::Result<Self> {
        std::fs::create_dir_all(dir)
            .with_context(|| format!("{}: cannot create", dir.display()))?;
        let metrics_file = open_at(&dir.join(METRICS_FILE), resume.map(|p| p.metrics_bytes))?;
        let mut metrics = csv::WriterBuilder::new()
            .has_headers(false)
            .from_writer(metrics_file);
        if resume.is_none() {
            metrics.write_record(METRICS_COLUMNS)?;
            metrics.flush()?;
        }
        let eval_episodes = BufWriter::new(open_at(
            &dir.join(EVAL_EPISODES_FILE),
            resume.map(|p| p.eval_episodes_bytes),
        )?);
        let visits = BufWriter::new(open_at(
            &dir.join(VISITS_FILE),
            resume.map(|p| p.visits_bytes),
        )?);
        let events_file = Arc::new(open_at(
            &dir.join(EVENTS_FILE),
            resume.map(|p| p.events_bytes),
        )?);
        let events = SummaryWriter::new(BufWriter::new(SharedFile(events_file.clone())))
            .with_context(|| format!("{}: cannot write", dir.join(EVENTS_FILE).display()))?;
        let at = resume.cloned().unwrap_or_default();
        let grid = match (sampling.grid, at.grid) {
            (None, _) => None,
            (Some(spec), Some(grid)) => {
                anyhow::ensure!(
                    grid.matches(&spec),
                    "{}: the checkpoint's visit grid has other cells or budget than the run",
                    dir.display()
                );
                Some(grid)
            }
            (Some(spec), None) => Some(VisitGrid::new(&spec, at.env_steps)),
        };
        Ok(Self {
            dir: dir.to_path_buf(),
            metrics,
            eval_episodes,
            visits,
            events,
            events_file,
            sampling,
            visit_lines: at.visit_lines,
            episodes: at.episodes,
            env_steps: at.env_steps,
            step_bucket: at.env_steps / sampling.step_stride,
            sampled_at: u64::MAX,
            grid,
            error: None,
        })
    }

    /// Keeps the first write error (the observer callbacks cannot return one).
    fn keep<T, E: Into<anyhow::Error>>(&mut self, what: &str, r: Result<T, E>) {
        if let Err(e) = r
            && self.error.is_none()
        {
            let e: anyhow::Error = e.into();
            self.error = Some(e.context(format!("{}: cannot write {what}", self.dir.display())));
        }
    }

    /// The first write error so far, if any (taken: reported once).
    pub fn take_error(&mut self) -> Option<anyhow::Error> {
        self.error.take()
    }

    /// Appends an evaluation row to `metrics.csv` and its scalars to the events.
    pub fn eval(&mut self, row: &EvalRow) {
        let r = self
            .metrics
            .serialize(row)
            .and_then(|()| Ok(self.metrics.flush()?));
        self.keep(METRICS_FILE, r);
        let step = row.env_steps as i64;
        for (tag, v) in [
            ("eval/mean_episode_reward", row.mean_episode_reward),
            ("eval/fractional_success", row.fractional_success),
            ("eval/success_rate", row.success_rate),
        ] {
            let r = self.events.write_scalar(tag, step, v as f32);
            self.keep(EVENTS_FILE, r);
        }
    }

    /// Appends an evaluation's episodes to `eval-episodes.jsonl`.
    pub fn eval_episodes(&mut self, episodes: &[EvalEpisode]) {
        let mut r = Ok(());
        for e in episodes {
            r = serde_json::to_writer(&mut self.eval_episodes, e)
                .map_err(anyhow::Error::from)
                .and_then(|()| Ok(self.eval_episodes.write_all(b"\n")?));
            if r.is_err() {
                break;
            }
        }
        self.keep(EVAL_EPISODES_FILE, r);
    }

    /// Writes an update's statistics to the events: the curriculum's under their own
    /// `curriculum/` names, the trainer's rollout statistics under `rollout/`, the agent's
    /// under `train/` (SB3's and CleanRL's layout).
    pub fn update(&mut self, env_steps: u64, stats: &LearnStats) {
        const ROLLOUT: [&str; 5] = [
            "episode_reward",
            "fractional_success",
            "success_rate",
            "env_steps_per_second",
            "rejected_tasks",
        ];
        for (k, v) in stats {
            let tag = if k.starts_with("curriculum/") {
                k.clone()
            } else if ROLLOUT.contains(&k.as_str()) {
                format!("rollout/{k}")
            } else {
                format!("train/{k}")
            };
            let r = self.events.write_scalar(tag, env_steps as i64, *v as f32);
            self.keep(EVENTS_FILE, r);
        }
    }

    fn visit(&mut self, line: VisitLine) {
        if self.visit_lines >= MAX_VISIT_LINES {
            return;
        }
        let mut s = serde_json::to_string(&line).expect("a visit line serialises");
        s.push('\n');
        let r = self.visits.write_all(s.as_bytes());
        self.keep(VISITS_FILE, r);
        self.visit_lines += 1;
    }

    /// A training step: counted on the visit grid; every copy is also sampled at the first
    /// step after each multiple of `step_stride` env steps.
    pub fn step(
        &mut self,
        env_steps: u64,
        env_index: usize,
        env: &dyn Environment,
        plan: &EpisodePlan,
        step: &Step,
    ) {
        self.env_steps = env_steps;
        let bucket = env_steps / self.sampling.step_stride;
        if bucket > self.step_bucket {
            self.step_bucket = bucket;
            self.sampled_at = env_steps;
        }
        let sampled = self.sampled_at == env_steps;
        if self.grid.is_none() && !sampled {
            return;
        }
        let snapshot = env.snapshot();
        if let Some(grid) = &mut self.grid {
            grid.add(env_steps, &snapshot);
        }
        if sampled {
            self.visit(VisitLine {
                t: env_steps,
                kind: VisitKind::Step,
                env: env_index,
                goal: plan.task.goal.clone(),
                init: plan.task.initial_state.clone(),
                success: step.info.success,
                points: snapshot.points,
            });
        }
    }

    /// A finished episode: every `episode_stride`-th is sampled.
    pub fn episode(
        &mut self,
        env_index: usize,
        plan: &EpisodePlan,
        outcome: &EpisodeOutcome,
        snapshot: &StateSnapshot,
    ) {
        self.episodes += 1;
        if self.episodes.is_multiple_of(self.sampling.episode_stride) {
            self.visit(VisitLine {
                t: self.env_steps,
                kind: VisitKind::Episode,
                env: env_index,
                goal: plan.task.goal.clone(),
                init: plan.task.initial_state.clone(),
                success: outcome.success,
                points: snapshot.points.clone(),
            });
        }
    }

    /// Flushes and fsyncs every file, writes the visit grid, and returns where they are (for
    /// a checkpoint); the first write error since the last call is returned instead.
    pub fn sync(&mut self) -> anyhow::Result<LogPosition> {
        if let Some(e) = self.error.take() {
            return Err(e);
        }
        if let Some(grid) = &self.grid {
            let path = self.dir.join(VISIT_GRID_FILE);
            crate::fsutil::write_atomic(&path, &serde_json::to_vec(grid)?)
                .with_context(|| format!("{}: cannot write", path.display()))?;
        }
        let dir = self.dir.display().to_string();
        self.metrics.flush()?;
        self.eval_episodes.flush()?;
        self.visits.flush()?;
        let sync = |f: &File, name: &str| -> anyhow::Result<u64> {
            f.sync_all()
                .with_context(|| format!("{dir}/{name}: cannot sync"))?;
            Ok(f.metadata()?.len())
        };
        Ok(LogPosition {
            metrics_bytes: sync(self.metrics.get_ref(), METRICS_FILE)?,
            visits_bytes: sync(self.visits.get_ref(), VISITS_FILE)?,
            eval_episodes_bytes: sync(self.eval_episodes.get_ref(), EVAL_EPISODES_FILE)?,
            visit_lines: self.visit_lines,
            events_bytes: sync(&self.events_file, EVENTS_FILE)?,
            episodes: self.episodes,
            env_steps: self.env_steps,
            grid: self.grid.clone(),
        })
    }
}

/// Reads `metrics.csv` (a missing file is no rows); a malformed line is an error naming the
/// file and the line.
pub fn read_metrics(path: &Path) -> anyhow::Result<Vec<EvalRow>> {
    let file = match File::open(path) {
        Ok(f) => f,
        Err(e) if e.kind() == std::io::ErrorKind::NotFound => return Ok(vec![]),
        Err(e) => return Err(e).with_context(|| format!("{}: cannot read", path.display())),
    };
    let mut reader = csv::Reader::from_reader(file);
    let header = reader
        .headers()
        .with_context(|| format!("{}: cannot read the header", path.display()))?;
    if header.iter().ne(METRICS_COLUMNS) {
        anyhow::bail!(
            "{}: header `{}`, expected `{}`",
            path.display(),
            header.iter().collect::<Vec<_>>().join(","),
            METRICS_COLUMNS.join(",")
        );
    }
    reader
        .deserialize::<EvalRow>()
        .map(|r| {
            r.map_err(|e| {
                let line = e.position().map(|p| p.line()).unwrap_or(0);
                anyhow::anyhow!("{}: line {line}: {e}", path.display())
            })
        })
        .collect()
}

/// Reads `visits.jsonl` (a missing file is no lines); a malformed line is an error naming the
/// file and the line.
pub fn read_visits(path: &Path) -> anyhow::Result<Vec<VisitLine>> {
    read_json_lines(path, "a visit line")
}

/// Reads a JSON-lines file of `T`s (a missing file is none); a malformed line is an error
/// naming the file, the line and what it should have been.
fn read_json_lines<T: serde::de::DeserializeOwned>(
    path: &Path,
    what: &str,
) -> anyhow::Result<Vec<T>> {
    let text = match std::fs::read_to_string(path) {
        Ok(t) => t,
        Err(e) if e.kind() == std::io::ErrorKind::NotFound => return Ok(vec![]),
        Err(e) => return Err(e).with_context(|| format!("{}: cannot read", path.display())),
    };
    text.lines()
        .enumerate()
        .map(|(i, l)| {
            serde_json::from_str(l)
                .with_context(|| format!("{}: line {}: not {what}", path.display(), i + 1))
        })
        .collect()
}

/// Reads `eval-episodes.jsonl` (a missing file is no episodes: runs from before it); a
/// malformed line is an error naming the file and the line.
pub fn read_eval_episodes(path: &Path) -> anyhow::Result<Vec<EvalEpisode>> {
    read_json_lines(path, "an evaluation episode")
}

/// Reads `visits-grid.json` (`None` when the run has none); a malformed file is an error
/// naming it.
pub fn read_visit_grid(path: &Path) -> anyhow::Result<Option<VisitGrid>> {
    let text = match std::fs::read_to_string(path) {
        Ok(t) => t,
        Err(e) if e.kind() == std::io::ErrorKind::NotFound => return Ok(None),
        Err(e) => return Err(e).with_context(|| format!("{}: cannot read", path.display())),
    };
    let grid: VisitGrid = serde_json::from_str(&text)
        .with_context(|| format!("{}: not a visit grid", path.display()))?;
    grid.check()
        .with_context(|| format!("{}: not a visit grid", path.display()))?;
    Ok(Some(grid))
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn metrics_columns_are_the_eval_row_fields() {
        let mut w = csv::Writer::from_writer(vec![]);
        w.serialize(EvalRow {
            env_steps: 1,
            mean_episode_reward: 0.5,
            fractional_success: 0.25,
            success_rate: 1.0,
            wall_seconds: 2.0,
        })
        .unwrap();
        let text = String::from_utf8(w.into_inner().unwrap()).unwrap();
        assert_eq!(text.lines().next().unwrap(), METRICS_COLUMNS.join(","));
    }

    fn row(t: u64, x: f64) -> EvalRow {
        EvalRow {
            env_steps: t,
            mean_episode_reward: -x,
            fractional_success: x / 3.0,
            success_rate: x,
            wall_seconds: 0.1,
        }
    }

    #[test]
    fn metrics_round_trip_and_a_resume_cuts_back_to_the_checkpoint() {
        let dir = tempfile::tempdir().unwrap();
        let sampling = VisitSampling::for_run(100, 1, &fake_spec());
        let mut log = RunLog::open(dir.path(), None, sampling).unwrap();
        log.eval(&row(10, 0.1));
        let at = log.sync().unwrap();
        log.eval(&row(20, 0.7));
        log.sync().unwrap();
        drop(log);
        let path = dir.path().join(METRICS_FILE);
        let rows = read_metrics(&path).unwrap();
        assert_eq!(
            rows,
            [row(10, 0.1), row(20, 0.7)],
            "exact floats through CSV"
        );
        // A resume from the first checkpoint forgets the second row, then appends.
        let mut log = RunLog::open(dir.path(), Some(&at), sampling).unwrap();
        log.eval(&row(30, 0.2));
        log.sync().unwrap();
        assert_eq!(read_metrics(&path).unwrap(), [row(10, 0.1), row(30, 0.2)]);
        // A file shorter than its checkpoint says is an error, not a silent restart.
        std::fs::write(&path, "env_steps\n").unwrap();
        let err = RunLog::open(dir.path(), Some(&at), sampling).err().unwrap();
        assert!(format!("{err:#}").contains("lost data"), "{err:#}");
    }

    fn episode(t: u64, k: usize, success: bool) -> EvalEpisode {
        EvalEpisode {
            env_steps: t,
            episode: k,
            goal: Some(vec![k as f32 * 0.3, -0.1]),
            initial_state: None,
            success,
            fractional_success: 0.3,
            episode_return: -1.5 * k as f64,
        }
    }

    #[test]
    fn eval_episodes_round_trip_and_a_resume_cuts_them_back_to_the_checkpoint() {
        let dir = tempfile::tempdir().unwrap();
        let sampling = VisitSampling::for_run(100, 1, &fake_spec());
        let mut log = RunLog::open(dir.path(), None, sampling).unwrap();
        let first = [episode(10, 0, true), episode(10, 1, false)];
        log.eval_episodes(&first);
        let at = log.sync().unwrap();
        log.eval_episodes(&[episode(20, 0, false)]);
        log.sync().unwrap();
        drop(log);
        let path = dir.path().join(EVAL_EPISODES_FILE);
        let mut all = first.to_vec();
        all.push(episode(20, 0, false));
        assert_eq!(read_eval_episodes(&path).unwrap(), all);
        // Resumed from the first checkpoint: the second evaluation's episode is gone.
        let mut log = RunLog::open(dir.path(), Some(&at), sampling).unwrap();
        log.eval_episodes(&[episode(30, 0, true)]);
        log.sync().unwrap();
        let mut want = first.to_vec();
        want.push(episode(30, 0, true));
        assert_eq!(read_eval_episodes(&path).unwrap(), want);
        // A checkpoint from before the file (no field): the file starts empty.
        let old: LogPosition =
            serde_json::from_value(serde_json::json!({ "metrics_bytes": 0, "visits_bytes": 0,
                "visit_lines": 0, "events_bytes": 0, "episodes": 0, "env_steps": 0 }))
            .unwrap();
        assert_eq!(old.eval_episodes_bytes, 0);
        std::fs::write(&path, "{not json\n").unwrap();
        let err = read_eval_episodes(&path).unwrap_err();
        assert!(
            format!("{err:#}").contains("line 1: not an evaluation episode"),
            "{err:#}"
        );
    }

    fn fake_spec() -> EnvSpec {
        moc_api::testkit::FakeEnv::new(Default::default())
            .unwrap()
            .spec()
            .clone()
    }

    /// Steps a fake env from `from + 1` to `to` env steps (alternating two copies' indices),
    /// logging each step; the env walks diagonally and restarts in the corner when done.
    fn drive(log: &mut RunLog, env: &mut moc_api::testkit::FakeEnv, from: u64, to: u64) {
        let plan = EpisodePlan::default();
        let corner = moc_api::TaskSpec {
            initial_state: Some(vec![-0.95, -0.95]),
            goal: Some(vec![0.9, 0.8]),
        };
        if from == 0 {
            env.reset(0, &corner).unwrap();
        }
        for t in from + 1..=to {
            let st = env.step(&[1.0, 0.7]).unwrap();
            log.step(t, (t % 2) as usize, env, &plan, &st);
            if st.done() {
                env.reset(t, &corner).unwrap();
            }
        }
    }

    #[test]
    fn the_visit_grid_counts_every_step_and_a_resume_continues_it_exactly() {
        let spec = fake_spec();
        let sampling = VisitSampling::for_run(600, 2, &spec);
        let dir = tempfile::tempdir().unwrap();
        let mut log = RunLog::open(dir.path(), None, sampling).unwrap();
        let mut env = moc_api::testkit::FakeEnv::new(Default::default()).unwrap();
        drive(&mut log, &mut env, 0, 250);
        let at = log.sync().unwrap();
        drive(&mut log, &mut env, 250, 600);
        let end = log.sync().unwrap();
        let grid = end.grid.clone().unwrap();
        let path = dir.path().join(VISIT_GRID_FILE);
        assert_eq!(read_visit_grid(&path).unwrap().as_ref(), Some(&grid));
        // Every step counted once: one agent point per step (the goal is not a visit), a
        // third of the budget in each phase (a grid of sampled steps has far fewer).
        assert_eq!(grid.steps, 600);
        assert_eq!(grid.from_env_steps, 0);
        assert_eq!(grid.layers.len(), 1);
        let agent = &grid.layers[0];
        assert_eq!(agent.role, SnapshotRole::Agent);
        assert_eq!(agent.total(), 600);
        for phase in 0..GRID_PHASES {
            let n = agent.phase(phase, grid.bins).iter().sum::<u64>() + agent.outside[phase];
            assert_eq!(n, 200, "phase {phase}");
        }
        // The walk from the corner covers the diagonal: many cells, not one.
        assert!(agent.counts.iter().filter(|&&c| c > 0).count() > 20);
        // Resumed at the checkpoint (files cut back, grid from the checkpoint) and driven
        // through the same steps: the same grid, in the file too.
        let mut env2 = moc_api::testkit::FakeEnv::new(Default::default()).unwrap();
        drive(
            &mut RunLog::open(tempfile::tempdir().unwrap().path(), None, sampling).unwrap(),
            &mut env2,
            0,
            250,
        );
        let mut resumed = RunLog::open(dir.path(), Some(&at), sampling).unwrap();
        drive(&mut resumed, &mut env2, 250, 600);
        assert_eq!(resumed.sync().unwrap().grid.unwrap(), grid);
        assert_eq!(read_visit_grid(&path).unwrap().unwrap(), grid);
        // A checkpoint from before grids: the grid says where it started counting.
        let old = LogPosition {
            grid: None,
            ..at.clone()
        };
        let mut late = RunLog::open(dir.path(), Some(&old), sampling).unwrap();
        drive(&mut late, &mut env2, 250, 260);
        let g = late.sync().unwrap().grid.unwrap();
        assert_eq!((g.from_env_steps, g.steps), (250, 10));
    }

    #[test]
    fn grid_cells_and_phases_are_where_the_docs_say() {
        let g = VisitGrid::new(
            &GridSpec {
                x_range: [-1.0, 1.0],
                y_range: [0.0, 4.0],
                bins: 4,
                budget: 600,
            },
            0,
        );
        assert_eq!(g.cell(-1.0, 0.0), Some(0));
        assert_eq!(g.cell(-0.49, 0.0), Some(1));
        assert_eq!(g.cell(-1.0, 1.0), Some(4), "row iy = 1");
        assert_eq!(
            g.cell(1.0, 4.0),
            Some(15),
            "the upper edge is in the last cell"
        );
        assert_eq!(g.cell(1.01, 0.0), None);
        assert_eq!(g.cell(0.0, -0.1), None);
        let phases: Vec<usize> = [1, 200, 201, 400, 401, 600, 700]
            .iter()
            .map(|&t| g.phase_of(t))
            .collect();
        assert_eq!(phases, [0, 0, 1, 1, 2, 2, 2]);
    }

    #[test]
    fn malformed_metrics_and_visits_lines_are_errors_with_the_line() {
        let dir = tempfile::tempdir().unwrap();
        let path = dir.path().join(METRICS_FILE);
        std::fs::write(
            &path,
            format!(
                "{}\n10,0.5,0.5,1,2\n20,0.5,oops,1,2\n",
                METRICS_COLUMNS.join(",")
            ),
        )
        .unwrap();
        let err = format!("{:#}", read_metrics(&path).unwrap_err());
        assert!(err.contains("line 3"), "{err}");
        std::fs::write(&path, "steps,reward\n1,2\n").unwrap();
        let err = format!("{:#}", read_metrics(&path).unwrap_err());
        assert!(err.contains("header"), "{err}");
        let visits = dir.path().join(VISITS_FILE);
        std::fs::write(&visits, "{\"t\": 1}\n").unwrap();
        let err = format!("{:#}", read_visits(&visits).unwrap_err());
        assert!(err.contains("line 1"), "{err}");
        let grid = dir.path().join(VISIT_GRID_FILE);
        std::fs::write(
            &grid,
            r#"{"bins":2,"x_range":[0,1],"y_range":[0,1],"budget":9,"from_env_steps":0,"steps":1,"layers":[{"role":"agent","counts":[1,0],"outside":[0,0,0]}]}"#,
        )
        .unwrap();
        let err = format!("{:#}", read_visit_grid(&grid).unwrap_err());
        assert!(
            err.contains("visits-grid.json") && err.contains("2 counts"),
            "{err}"
        );
        assert!(
            read_metrics(&dir.path().join("none.csv"))
                .unwrap()
                .is_empty()
        );
    }
}
