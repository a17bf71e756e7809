//! `moc render`: plays evaluation episodes of a run's saved agent and writes them as an
//! animation (GIF, or MP4 through `ffmpeg`); and the animations `moc report --episodes` embeds.
//!
//! The episodes are the evaluation's (deterministic actions, the curriculum's evaluation
//! context) on the env's own target tasks, or on tasks the run's curriculum proposes. Frames
//! come from [`moc_api::Environment::render`], which reads the state only: the episodes are
//! the same bits as without rendering.

use std::path::{Path, PathBuf};

use anyhow::Context;
use moc_api::registry::{PluginKind, typed_config};
use moc_api::{Agent, Curriculum, EnvConfig, Environment, Frame, RenderOptions, TaskSpec};
use rand::SeedableRng;
use rand_chacha::ChaCha8Rng;

use crate::runner::manifest::RunPlan;
use crate::runner::store::{self, CheckpointFile};
use crate::train::{build_learners, mix, streams};

/// Where the episodes' tasks come from.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq)]
pub enum TaskSource {
    /// The env's own distribution (the target tasks evaluations measure).
    #[default]
    Target,
    /// The run's curriculum or teacher (`begin_episode` on a target task, as in training).
    Curriculum,
}

impl TaskSource {
    /// `target` or `curriculum`; the error lists the choices.
    pub fn parse(s: &str) -> anyhow::Result<Self> {
        match s {
            "target" => Ok(Self::Target),
            "curriculum" => Ok(Self::Curriculum),
            _ => anyhow::bail!("--task {s}: expected `target` or `curriculum`"),
        }
    }
}

/// What `moc render` is asked to do, in the library's own types.
#[derive(Clone, Debug, PartialEq)]
pub struct RenderRequest {
    /// The run's directory (`run.json`, `checkpoint.json`).
    pub run_dir: PathBuf,
    /// A checkpoint file other than the run's `checkpoint.json`.
    pub checkpoint: Option<PathBuf>,
    /// Episodes to play, at least 1.
    pub episodes: usize,
    /// Where the tasks come from.
    pub tasks: TaskSource,
    /// Frame size and camera.
    pub options: RenderOptions,
    /// Keep every `every`-th step's frame (1: all), at least 1.
    pub every: usize,
    /// Frames per second of the animation, `1..=100`.
    pub fps: u32,
    /// The animation file: `.gif` or `.mp4`.
    pub out: PathBuf,
}

/// What [`render_run`] played and wrote.
#[derive(Clone, Debug, PartialEq)]
pub struct RenderSummary {
    /// The animation.
    pub out: PathBuf,
    /// Frames written.
    pub frames: usize,
    /// Each episode's return (environment reward) and whether it was solved.
    pub episodes: Vec<(f64, bool)>,
}

/// The animation formats, by file extension.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
enum Format {
    Gif,
    Mp4,
}

fn format_of(path: &Path) -> anyhow::Result<Format> {
    match path.extension().and_then(|e| e.to_str()) {
        Some("gif") => Ok(Format::Gif),
        Some("mp4") => Ok(Format::Mp4),
        other => anyhow::bail!(
            "--out {}: unknown animation format {} (choices: .gif, .mp4)",
            path.display(),
            other.map_or("(no extension)".to_string(), |e| format!("`.{e}`"))
        ),
    }
}

impl RenderRequest {
    /// Checks every argument before anything runs; errors are one line naming the option.
    pub fn validate(&self) -> anyhow::Result<()> {
        format_of(&self.out)?;
        anyhow::ensure!(self.episodes >= 1, "--episodes 0: expected at least 1");
        anyhow::ensure!(self.every >= 1, "--every 0: expected at least 1");
        anyhow::ensure!(
            (1..=100).contains(&self.fps),
            "--fps {}: expected 1..=100",
            self.fps
        );
        self.options
            .validate()
            .map_err(|e| anyhow::anyhow!("{}", e.to_string().replace("render: ", "--")))
    }
}

/// A run's env, agent and curriculum with the checkpoint's state loaded.
pub struct SavedRun {
    /// The run's plan (`run.json`).
    pub plan: RunPlan,
    /// The evaluation env.
    pub env: Box<dyn Environment>,
    /// The agent, as saved.
    pub agent: Box<dyn Agent>,
    /// The curriculum, as saved.
    pub curriculum: Box<dyn Curriculum>,
}

/// Loads `run_dir`'s plan and its checkpoint (or `checkpoint`).
pub fn load_run(run_dir: &Path, checkpoint: Option<&Path>) -> anyhow::Result<SavedRun> {
    let plan_path = run_dir.join("run.json");
    let text = std::fs::read_to_string(&plan_path)
        .with_context(|| format!("{}: not a run directory (no run.json)", run_dir.display()))?;
    let plan: RunPlan = serde_json::from_str(&text)
        .with_context(|| format!("{}: bad run.json", plan_path.display()))?;
    let ck = match checkpoint {
        Some(path) => {
            let bytes = std::fs::read(path)
                .with_context(|| format!("--checkpoint {}: cannot read", path.display()))?;
            serde_json::from_slice::<CheckpointFile>(&bytes)
                .with_context(|| format!("--checkpoint {}: not a checkpoint", path.display()))?
        }
        None => store::read_checkpoint(run_dir)?.ok_or_else(|| {
            anyhow::anyhow!(
                "{}: no {} (the run saved no agent: give it checkpoint_every > 0, or pass \
                 --checkpoint FILE)",
                run_dir.display(),
                store::CHECKPOINT_FILE
            )
        })?,
    };
    let spec = plan.run_spec();
    let env_cfg = typed_config::<dyn EnvConfig>(PluginKind::Env, &spec.env)?;
    let env = env_cfg.build().context("building the env")?;
    let learners = build_learners(&spec, env.spec(), env.as_ref())?;
    let (mut agent, mut curriculum) = (learners.agent, learners.curriculum);
    agent
        .load(&ck.checkpoint.agent)
        .context("checkpoint: agent state")?;
    curriculum
        .load(ck.checkpoint.curriculum)
        .context("checkpoint: curriculum state")?;
    Ok(SavedRun {
        plan,
        env,
        agent,
        curriculum,
    })
}

/// One episode's frames, return and success.
pub struct Episode {
    /// The frame after the reset and after every `every`-th step (and the last).
    pub frames: Vec<Frame>,
    /// Environment reward summed.
    pub episode_return: f64,
    /// Solved at the last step.
    pub success: bool,
}

impl SavedRun {
    /// Plays episode `k` deterministically (its task and reset seed drawn from the run's
    /// seed, so the same request gives the same frames).
    pub fn play(
        &mut self,
        k: usize,
        tasks: TaskSource,
        options: &RenderOptions,
        every: usize,
    ) -> anyhow::Result<Episode> {
        let base = mix(mix(self.plan.seed, streams::EVALUATION), u64::MAX - 1);
        let target = self
            .env
            .sample_task(&mut ChaCha8Rng::seed_from_u64(mix(base, 2 * k as u64 + 1)));
        let (task, ctx): (TaskSpec, Vec<f32>) = match tasks {
            TaskSource::Target => {
                let ctx = self.curriculum.evaluation_context(&target);
                (target, ctx)
            }
            TaskSource::Curriculum => {
                let plan = self.curriculum.begin_episode(0, &target)?;
                (plan.task, plan.context)
            }
        };
        let name = self.env.spec().name.clone();
        let draw = |env: &dyn Environment| -> anyhow::Result<Frame> {
            env.render(options)?
                .ok_or_else(|| anyhow::anyhow!("env `{name}` does not render"))
        };
        let mut obs = self.env.reset(mix(base, 2 * k as u64), &task)?;
        let mut frames = vec![draw(self.env.as_ref())?];
        let (mut ret, mut success) = (0.0f64, false);
        let max_len = self.env.spec().episode_length.saturating_mul(2) + 10;
        for t in 1..=max_len {
            let out = self.agent.act(&obs, &ctx, true);
            let step = self.env.step(&out.actions)?;
            ret += step.reward as f64;
            success = step.info.success;
            let done = step.done();
            if t % every == 0 || done {
                frames.push(draw(self.env.as_ref())?);
            }
            obs = step.obs;
            if done {
                break;
            }
        }
        Ok(Episode {
            frames,
            episode_return: ret,
            success,
        })
    }
}

/// `moc render`: plays the episodes and writes the animation atomically.
pub fn render_run(req: &RenderRequest) -> anyhow::Result<RenderSummary> {
    req.validate()?;
    let mut run = load_run(&req.run_dir, req.checkpoint.as_deref())?;
    let mut frames = vec![];
    let mut episodes = vec![];
    for k in 0..req.episodes {
        let e = run
            .play(k, req.tasks, &req.options, req.every)
            .with_context(|| format!("episode {k}"))?;
        episodes.push((e.episode_return, e.success));
        frames.extend(e.frames);
    }
    write_animation(&req.out, &frames, req.fps)?;
    Ok(RenderSummary {
        out: req.out.clone(),
        frames: frames.len(),
        episodes,
    })
}

/// Writes `frames` as a GIF or (through `ffmpeg` on `PATH`) an MP4, by `path`'s extension.
pub fn write_animation(path: &Path, frames: &[Frame], fps: u32) -> anyhow::Result<()> {
    anyhow::ensure!(!frames.is_empty(), "{}: no frames to write", path.display());
    let bytes = match format_of(path)? {
        Format::Gif => gif_bytes(frames, fps)?,
        Format::Mp4 => mp4_bytes(frames, fps)?,
    };
    store::write_atomic(path, &bytes)
}

/// The 6 x 7 x 6 colour cube every GIF frame is mapped to (one global palette: no flicker
/// between frames, and the same bytes for the same frames).
const LEVELS: [usize; 3] = [6, 7, 6];

fn palette() -> Vec<u8> {
    let mut p = Vec::with_capacity(3 * 256);
    for r in 0..LEVELS[0] {
        for g in 0..LEVELS[1] {
            for b in 0..LEVELS[2] {
                for (v, n) in [(r, LEVELS[0]), (g, LEVELS[1]), (b, LEVELS[2])] {
                    p.push((v * 255 / (n - 1)) as u8);
                }
            }
        }
    }
    p
}

fn palette_index(px: &[u8]) -> u8 {
    let q = |v: u8, n: usize| (v as usize * (n - 1) + 127) / 255;
    let (r, g, b) = (
        q(px[0], LEVELS[0]),
        q(px[1], LEVELS[1]),
        q(px[2], LEVELS[2]),
    );
    ((r * LEVELS[1] + g) * LEVELS[2] + b) as u8
}

fn gif_bytes(frames: &[Frame], fps: u32) -> anyhow::Result<Vec<u8>> {
    let (w, h) = (frames[0].width, frames[0].height);
    anyhow::ensure!(
        w <= u16::MAX as u32 && h <= u16::MAX as u32,
        "GIF frames are at most 65535 pixels wide"
    );
    let mut out = Vec::new();
    {
        let mut enc = gif::Encoder::new(&mut out, w as u16, h as u16, &palette())?;
        enc.set_repeat(gif::Repeat::Infinite)?;
        for f in frames {
            anyhow::ensure!(
                (f.width, f.height) == (w, h),
                "frames of different sizes ({}x{} and {w}x{h})",
                f.width,
                f.height
            );
            let indices: Vec<u8> = f.rgb.chunks_exact(3).map(palette_index).collect();
            let frame = gif::Frame {
                width: w as u16,
                height: h as u16,
                buffer: indices.into(),
                delay: (100 / fps).max(1) as u16,
                ..gif::Frame::default()
            };
            enc.write_frame(&frame)?;
        }
    }
    Ok(out)
}

/// Raw RGB frames piped through `ffmpeg` (H.264, yuv420p: what browsers and RecordVideo's
/// files play).
fn mp4_bytes(frames: &[Frame], fps: u32) -> anyhow::Result<Vec<u8>> {
    use std::io::Write;
    let (w, h) = (frames[0].width, frames[0].height);
    let tmp = tempfile::Builder::new().suffix(".mp4").tempfile()?;
    let mut child = std::process::Command::new("ffmpeg")
        .args([
            "-loglevel",
            "error",
            "-y",
            "-f",
            "rawvideo",
            "-pix_fmt",
            "rgb24",
        ])
        .args(["-s", &format!("{w}x{h}"), "-r", &fps.to_string(), "-i", "-"])
        .args([
            "-pix_fmt",
            "yuv420p",
            "-vf",
            "pad=ceil(iw/2)*2:ceil(ih/2)*2",
        ])
        .arg(tmp.path())
        .stdin(std::process::Stdio::piped())
        .stderr(std::process::Stdio::piped())
        .spawn()
        .map_err(|e| {
            anyhow::anyhow!("writing .mp4 needs `ffmpeg` on PATH ({e}); write a .gif instead")
        })?;
    {
        let mut stdin = child.stdin.take().expect("piped stdin");
        for f in frames {
            stdin.write_all(&f.rgb)?;
        }
    }
    let out = child.wait_with_output()?;
    anyhow::ensure!(
        out.status.success(),
        "ffmpeg failed: {}",
        String::from_utf8_lossy(&out.stderr).trim()
    );
    Ok(std::fs::read(tmp.path())?)
}

/// Size and pacing of the report's animations.
const REPORT_OPTIONS: RenderOptions = RenderOptions {
    width: 240,
    height: 180,
    camera: None,
};

/// The `## Episodes` section of `moc report --episodes N`: for every task and method, the
/// first seed's saved agent playing `episodes` evaluation episodes, written to
/// `DIR/animations/TASK-METHOD.gif`. A method without a saved agent gets a line saying why.
pub fn report_section(
    merged: &crate::report::Merged,
    dirs: &[PathBuf],
    out_dir: &Path,
    episodes: usize,
) -> anyhow::Result<String> {
    use std::fmt::Write as _;
    let sanitize = crate::runner::manifest::sanitize;
    let anim_dir = out_dir.join("animations");
    std::fs::create_dir_all(&anim_dir)
        .with_context(|| format!("{}: cannot create", anim_dir.display()))?;
    let mut md = format!(
        "## Episodes\n\n{episodes} evaluation episode(s) of each method's first seed on target \
         tasks (deterministic actions, the run's last checkpoint).\n\n"
    );
    for task in &merged.sweep.tasks {
        let _ = writeln!(md, "### Task `{task}`\n");
        for method in &merged.sweep.methods {
            let mut runs: Vec<_> = merged
                .runs
                .values()
                .filter(|r| &r.plan.task == task && &r.plan.method == method)
                .collect();
            runs.sort_by_key(|r| r.plan.seed);
            let dir = runs.iter().find_map(|r| {
                dirs.iter()
                    .map(|d| d.join("runs").join(&r.plan.id))
                    .find(|d| d.join(store::CHECKPOINT_FILE).exists())
            });
            let Some(dir) = dir else {
                let _ = writeln!(
                    md,
                    "- `{method}`: no animation (no run saved a checkpoint)\n"
                );
                continue;
            };
            let name = format!("{}-{}.gif", sanitize(task), sanitize(method));
            let req = RenderRequest {
                run_dir: dir,
                checkpoint: None,
                episodes,
                tasks: TaskSource::Target,
                options: REPORT_OPTIONS,
                every: 2,
                fps: 20,
                out: anim_dir.join(&name),
            };
            match render_run(&req) {
                Ok(s) => {
                    let solved = s.episodes.iter().filter(|e| e.1).count();
                    let _ = writeln!(
                        md,
                        "- `{method}` ({solved} of {} solved):\n\n  ![{method} on {task}](animations/{name})\n",
                        s.episodes.len()
                    );
                }
                Err(e) => {
                    let why = format!("{e:#}").replace('\n', " ");
                    let _ = writeln!(md, "- `{method}`: no animation ({why})\n");
                }
            }
        }
    }
    Ok(md)
}
