//! `moc bench render`: milliseconds per 320 x 240 frame of every built-in env (TriFinger from
//! each camera), frames drawn along a seeded random-action episode so the bodies move.
//! Rendering off costs nothing by construction: no step calls the renderer.

use std::time::Instant;

use moc_api::registry::{PluginKind, typed_config};
use moc_api::{EnvConfig, RenderOptions, TaskSpec};
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;

use super::{Samples, load_average, show_load};

/// Frames timed per repeat and case.
const FRAMES: usize = 60;

/// Runs the benchmark `repeats` times per case and prints min / median / max ms per frame.
pub fn run(repeats: usize) -> anyhow::Result<()> {
    anyhow::ensure!(repeats >= 1, "--pairs 0: need at least one measurement");
    let cases: [(&str, Option<&str>); 7] = [
        ("trifinger/pushing", None),
        ("trifinger/pushing", Some("camera-0")),
        ("trifinger/pushing", Some("camera-1")),
        ("trifinger/pushing", Some("camera-2")),
        ("trifinger/reaching", None),
        ("point-maze", None),
        ("classic/pendulum", None),
    ];
    println!(
        "moc bench render: ms per 320x240 frame, min / median / max of {repeats} repeats of \
         {FRAMES} frames; {}",
        show_load(load_average())
    );
    println!("  wall ms, then on-CPU ms of the rendering thread (/proc/thread-self/schedstat)");
    for (env, camera) in cases {
        let (wall, cpu) = time_case(env, camera, repeats)?;
        println!(
            "  {env:<20} {:<9} wall {}  cpu {}",
            camera.unwrap_or("default"),
            wall.show(3),
            cpu.show(3)
        );
    }
    Ok(())
}

/// Nanoseconds this thread has run on a CPU (Linux; `None` elsewhere): on a loaded machine
/// the frame's own cost, without the time other processes took the core.
fn thread_cpu_ns() -> Option<u64> {
    let s = std::fs::read_to_string("/proc/thread-self/schedstat").ok()?;
    s.split_whitespace().next()?.parse().ok()
}

/// Wall and on-CPU milliseconds per frame of `repeats` runs of [`FRAMES`] frames, one random
/// step between frames (the steps are not timed; CPU samples are NaN without schedstat).
fn time_case(
    env: &str,
    camera: Option<&str>,
    repeats: usize,
) -> anyhow::Result<(Samples, Samples)> {
    let cfg = typed_config::<dyn EnvConfig>(PluginKind::Env, &serde_json::json!({"type": env}))?;
    let mut e = cfg.build()?;
    let options = RenderOptions {
        camera: camera.map(str::to_string),
        ..RenderOptions::default()
    };
    let dim = e.spec().action.dim();
    let mut rng = ChaCha8Rng::seed_from_u64(7);
    let (mut wall, mut cpu) = (Samples::default(), Samples::default());
    for r in 0..repeats {
        e.reset(r as u64, &TaskSpec::default())?;
        let (mut seconds, mut cpu_ns) = (0.0, Some(0u64));
        for _ in 0..FRAMES {
            let action: Vec<f32> = (0..dim).map(|_| rng.random_range(-1.0..1.0)).collect();
            if e.step(&action)?.done() {
                e.reset(r as u64 + 1000, &TaskSpec::default())?;
            }
            let (start, cpu_start) = (Instant::now(), thread_cpu_ns());
            let frame = e.render(&options)?;
            seconds += start.elapsed().as_secs_f64();
            cpu_ns = match (cpu_ns, cpu_start, thread_cpu_ns()) {
                (Some(sum), Some(a), Some(b)) => Some(sum + b.saturating_sub(a)),
                _ => None,
            };
            anyhow::ensure!(frame.is_some(), "env `{env}` does not render");
        }
        wall.0.push(1e3 * seconds / FRAMES as f64);
        cpu.0
            .push(cpu_ns.map_or(f64::NAN, |ns| ns as f64 / 1e6 / FRAMES as f64));
    }
    Ok((wall, cpu))
}
