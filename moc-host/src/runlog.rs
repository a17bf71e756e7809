//! The files a run logs, for `moc run` and `moc train --out`, and how they are read back:
//!
//! - `metrics.csv`: one row per evaluation. Its one schema is [`EvalRow`], written and read
//!   with the `csv` crate and serde (columns [`METRICS_COLUMNS`]).
//! - `visits.jsonl`: [`VisitLine`]s, sampled from every training step (the state-visitation
//!   heat maps) and from episode ends (the planned goals); at most [`MAX_VISIT_LINES`].
//! - `events.out.tfevents.moc`: TensorBoard events (training, curriculum and evaluation
//!   scalars against env steps), so `tensorboard --logdir DIR` shows a sweep while it runs.
//!
//! The files are appended to and synced at each checkpoint; [`LogPosition`] records their
//! lengths then, and a resume cuts them back to it, so a resumed run's files equal an
//! uninterrupted run's (but for wall times).

use std::fs::File;
use std::io::{BufWriter, Write};
use std::path::{Path, PathBuf};
use std::sync::Arc;

use anyhow::Context;
use moc_api::env::SnapshotRole;
use moc_api::{Environment, EpisodeOutcome, EpisodePlan, LearnStats, StateSnapshot, Step};
use serde::{Deserialize, Serialize};
use syntaxdot_summary::SummaryWriter;

use crate::train::EvalRow;

/// File name of the metrics.
pub const METRICS_FILE: &str = "metrics.csv";
/// File name of the visit samples.
pub const VISITS_FILE: &str = "visits.jsonl";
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

/// How often a run samples visits.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct VisitSampling {
    /// Every env copy is sampled at the first step after each multiple of this many env steps.
    pub step_stride: u64,
    /// Every this-many-th finished episode is sampled.
    pub episode_stride: u64,
}

impl VisitSampling {
    /// About 8,000 step lines and 1,500 episode lines over a run of `budget` env steps on
    /// `n_envs` copies with episodes of `episode_length` steps.
    pub fn for_run(budget: u64, n_envs: usize, episode_length: usize) -> Self {
        let est_episodes = budget / episode_length.max(1) as u64;
        Self {
            step_stride: (budget.saturating_mul(n_envs as u64) / 8000).max(1),
            episode_stride: (est_episodes / 1500).max(1),
        }
    }
}

/// Where a run's log files were at a checkpoint.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq, Serialize, Deserialize)]
pub struct LogPosition {
    /// Bytes of `metrics.csv`.
    pub metrics_bytes: u64,
    /// Bytes of `visits.jsonl`.
    pub visits_bytes: u64,
    /// Lines of `visits.jsonl`.
    pub visit_lines: u64,
    /// Bytes of the TensorBoard events.
    pub events_bytes: u64,
    /// Training episodes finished.
    pub episodes: u64,
    /// Env steps done.
    pub env_steps: u64,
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
        let at = resume.copied().unwrap_or_default();
        Ok(Self {
            dir: dir.to_path_buf(),
            metrics,
            visits,
            events,
            events_file,
            sampling,
            visit_lines: at.visit_lines,
            episodes: at.episodes,
            env_steps: at.env_steps,
            step_bucket: at.env_steps / sampling.step_stride,
            sampled_at: u64::MAX,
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

    /// A training step: every copy is sampled at the first step after each multiple of
    /// `step_stride` env steps.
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
        if self.sampled_at == env_steps {
            self.visit(VisitLine {
                t: env_steps,
                kind: VisitKind::Step,
                env: env_index,
                goal: plan.task.goal.clone(),
                init: plan.task.initial_state.clone(),
                success: step.info.success,
                points: env.snapshot().points,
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

    /// Flushes and fsyncs every file and returns where they are (for a checkpoint); the first
    /// write error since the last call is returned instead.
    pub fn sync(&mut self) -> anyhow::Result<LogPosition> {
        if let Some(e) = self.error.take() {
            return Err(e);
        }
        let dir = self.dir.display().to_string();
        self.metrics.flush()?;
        self.visits.flush()?;
        let sync = |f: &File, name: &str| -> anyhow::Result<u64> {
            f.sync_all()
                .with_context(|| format!("{dir}/{name}: cannot sync"))?;
            Ok(f.metadata()?.len())
        };
        Ok(LogPosition {
            metrics_bytes: sync(self.metrics.get_ref(), METRICS_FILE)?,
            visits_bytes: sync(self.visits.get_ref(), VISITS_FILE)?,
            visit_lines: self.visit_lines,
            events_bytes: sync(&self.events_file, EVENTS_FILE)?,
            episodes: self.episodes,
            env_steps: self.env_steps,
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
    let text = match std::fs::read_to_string(path) {
        Ok(t) => t,
        Err(e) if e.kind() == std::io::ErrorKind::NotFound => return Ok(vec![]),
        Err(e) => return Err(e).with_context(|| format!("{}: cannot read", path.display())),
    };
    text.lines()
        .enumerate()
        .map(|(i, l)| {
            serde_json::from_str(l)
                .with_context(|| format!("{}: line {}: not a visit line", path.display(), i + 1))
        })
        .collect()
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
        let sampling = VisitSampling::for_run(100, 1, 10);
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
        assert!(
            read_metrics(&dir.path().join("none.csv"))
                .unwrap()
                .is_empty()
        );
    }
}
