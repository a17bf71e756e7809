//! `moc env drive`: a line protocol to drive a TriFinger env from another process (the CausalWorld peer
//! comparison in `benches/peers/`): one JSON command per input line, one JSON answer per line.
//!
//! Commands:
//! - `{"reset": {"seed": 0, "initial_state": [...], "goal": [...]}}` (both parts optional);
//! - `{"step": [a0, ..., a8]}`: a normalised action;
//! - `{"targets": [q0, ..., q8]}`: joint-position targets (the action that targets them);
//! - `{"teleport": {"q": [...9], "v": [...9], "blocks": [[x, y, z, qx, qy, qz, qw, vx, vy, vz,
//!   wx, wy, wz], ...]}}`: set the state without stepping and score the change.
//!
//! Every answer has `obs`, `tips`, `q`, `v` and `blocks` (same layout as `teleport`); step-like
//! commands add `reward`, `terms` (the dense terms before weights and dt), `fractional_success`,
//! `success` and `truncated`.

use super::{Task, TriFinger, TriFingerConfig};
use moc_api::{Environment, MocError, Result, Step, TaskSpec};
use rapier3d::prelude::{Rotation, Vector};
use serde::Deserialize;
use serde_json::{Value, json};
use std::io::{BufRead, Write};

#[derive(Deserialize)]
#[serde(rename_all = "snake_case", deny_unknown_fields)]
enum Command {
    Reset {
        #[serde(default)]
        seed: u64,
        #[serde(default)]
        initial_state: Option<Vec<f32>>,
        #[serde(default)]
        goal: Option<Vec<f32>>,
    },
    Step(Vec<f32>),
    Targets([f32; 9]),
    Teleport {
        q: [f32; 9],
        v: [f32; 9],
        #[serde(default)]
        blocks: Vec<[f32; 13]>,
    },
}

/// The task registered as `name`; the error lists the TriFinger names.
pub fn task_named(name: &str) -> Result<Task> {
    Task::named(name).ok_or_else(|| {
        let names: Vec<&str> = Task::all().into_iter().map(Task::name).collect();
        MocError::invalid(format!(
            "unknown TriFinger env `{name}` (one of: {})",
            names.join(", ")
        ))
    })
}

fn state_json(env: &TriFinger, obs: &[f32]) -> Value {
    let (q, v) = env.joint_state();
    let blocks: Vec<Vec<f32>> = (0..env.task().n_blocks())
        .map(|k| {
            let (p, r, lv, av) = env.block_state(k);
            [
                p.to_array().as_slice(),
                &r.to_array(),
                &lv.to_array(),
                &av.to_array(),
            ]
            .concat()
        })
        .collect();
    json!({
        "obs": obs,
        "tips": env.fingertips().map(|p| p.to_array()),
        "q": q,
        "v": v,
        "blocks": blocks,
    })
}

fn step_json(env: &TriFinger, s: &Step) -> Value {
    let mut out = state_json(env, &s.obs);
    let o = out.as_object_mut().expect("object");
    o.insert("reward".into(), json!(s.reward));
    o.insert("terms".into(), json!(env.last_terms()));
    o.insert(
        "fractional_success".into(),
        json!(s.info.fractional_success),
    );
    o.insert("success".into(), json!(s.info.success));
    o.insert("truncated".into(), json!(s.truncated));
    out
}

/// Runs the protocol for env `name` built from `config` (the env table without `type`).
pub fn run(name: &str, config: &Value, input: impl BufRead, mut output: impl Write) -> Result<()> {
    let task = task_named(name)?;
    let config: TriFingerConfig = serde_json::from_value(config.clone())
        .map_err(|e| MocError::invalid(format!("env `{name}` config: {e}")))?;
    let mut env = TriFinger::new(task, &config)?;
    for (n, line) in input.lines().enumerate() {
        let line = line.map_err(|e| MocError::invalid(format!("drive input: {e}")))?;
        if line.trim().is_empty() {
            continue;
        }
        let command: Command = serde_json::from_str(&line)
            .map_err(|e| MocError::invalid(format!("drive input line {}: {e}", n + 1)))?;
        let answer = match answer(&mut env, command) {
            Ok(a) => a,
            // A command the env refuses (an infeasible teleport, a bad task) is answered, not
            // fatal: the driver decides.
            Err(e) => json!({ "error": e.to_string() }),
        };
        writeln!(output, "{answer}")
            .and_then(|_| output.flush())
            .map_err(|e| MocError::invalid(format!("drive output: {e}")))?;
    }
    Ok(())
}

fn answer(env: &mut TriFinger, command: Command) -> Result<Value> {
    Ok(match command {
        Command::Reset {
            seed,
            initial_state,
            goal,
        } => {
            let obs = env.reset(
                seed,
                &TaskSpec {
                    initial_state,
                    goal,
                },
            )?;
            state_json(env, &obs)
        }
        Command::Step(action) => {
            let s = env.step(&action)?;
            step_json(env, &s)
        }
        Command::Targets(q) => {
            let s = env.step(&env.action_for(&q))?;
            step_json(env, &s)
        }
        Command::Teleport { q, v, blocks } => {
            let blocks: Vec<(Vector, Rotation, Vector, Vector)> = blocks
                .iter()
                .map(|b| {
                    (
                        Vector::new(b[0], b[1], b[2]),
                        Rotation::from_xyzw(b[3], b[4], b[5], b[6]).normalize(),
                        Vector::new(b[7], b[8], b[9]),
                        Vector::new(b[10], b[11], b[12]),
                    )
                })
                .collect();
            let s = env.teleport(&q, &v, &blocks)?;
            step_json(env, &s)
        }
    })
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn protocol_round_trip() {
        let input = concat!(
            "{\"reset\": {\"seed\": 3}}\n",
            "{\"targets\": [0, 0.7, -0.7, 0, 0.7, -0.7, 0, 0.7, -0.7]}\n",
            "{\"step\": [0, 0, 0, 0, 0, 0, 0, 0, 0]}\n",
        );
        let mut out = Vec::new();
        run(
            "trifinger/pushing",
            &json!({"skip_frame": 3}),
            input.as_bytes(),
            &mut out,
        )
        .unwrap();
        let lines: Vec<Value> = String::from_utf8(out)
            .unwrap()
            .lines()
            .map(|l| serde_json::from_str(l).unwrap())
            .collect();
        assert_eq!(lines.len(), 3);
        assert_eq!(lines[0]["obs"].as_array().unwrap().len(), 56);
        assert_eq!(lines[1]["terms"].as_array().unwrap().len(), 3);
        assert_eq!(lines[2]["blocks"][0].as_array().unwrap().len(), 13);
        let e = run("trifinger/nope", &json!({}), "".as_bytes(), Vec::new()).unwrap_err();
        assert!(e.to_string().contains("trifinger/pushing"), "{e}");
        let e = run(
            "trifinger/pushing",
            &json!({}),
            "{\"jump\": 1}\n".as_bytes(),
            Vec::new(),
        )
        .unwrap_err();
        assert!(e.to_string().contains("line 1"), "{e}");
        // A refused command is answered with its error and the session goes on.
        let mut out = Vec::new();
        let input = "{\"reset\": {\"goal\": [9, 0, 0, 0]}}\n{\"reset\": {}}\n";
        run("trifinger/pushing", &json!({}), input.as_bytes(), &mut out).unwrap();
        let text = String::from_utf8(out).unwrap();
        let lines: Vec<&str> = text.lines().collect();
        assert!(lines[0].contains("task.goal[0]"), "{}", lines[0]);
        assert!(lines[1].contains("\"obs\""));
    }
}
