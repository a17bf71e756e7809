//! MOC core, proven step by step on the test kit (no simulator): gradients reach the
//! Hyper-RNN, the curricula learn, each curriculum reaches the environment, new modules get
//! their own one-hot slot.

use moc_api::backend::{Tensor, to_vec};
use moc_api::testkit::{FakeAgent, FakeAgentConfig, FakeEnv, FakeEnvConfig};
use moc_api::{
    Agent, AgentInit, BaseRnnShape, Curriculum, CurriculumInit, CurriculumModule,
    CurriculumModuleConfig, EnvSpec, Environment, EpisodeOutcome, ModuleEffect, Rollout,
};
use moc_host::moc::{MocConfig, MocCurriculum};
use serde::{Deserialize, Serialize};

/// A fifth module, registered by this test crate only: the host must give it a slot.
#[derive(Debug, Clone, Default, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
struct TempoConfig {}

struct Tempo;

impl CurriculumModule for Tempo {
    fn role(&self) -> &str {
        "test/tempo"
    }
    fn shape(&self, env: &EnvSpec) -> moc_api::Result<BaseRnnShape> {
        Ok(BaseRnnShape {
            input: env.observation.dim(),
            hidden: 4,
            output: 3,
        })
    }
    fn effect(&self, _env: &EnvSpec, y: Tensor<2>) -> moc_api::Result<ModuleEffect> {
        Ok(ModuleEffect::Context(
            y.slice(0..1).squeeze_dim::<1>(0).tanh(),
        ))
    }
}

#[typetag::serde(name = "test/tempo")]
impl CurriculumModuleConfig for TempoConfig {
    fn build(&self) -> moc_api::Result<Box<dyn CurriculumModule>> {
        Ok(Box::new(Tempo))
    }
}

moc_api::register_plugin!(CurriculumModule, "test/tempo", TempoConfig, "test module");

const N_ENVS: usize = 2;

fn env_spec() -> EnvSpec {
    FakeEnv::new(FakeEnvConfig::default())
        .unwrap()
        .spec()
        .clone()
}

fn moc(config: MocConfig) -> MocCurriculum {
    moc_host::link_builtin_plugins();
    let init = CurriculumInit {
        env: env_spec(),
        n_envs: N_ENVS,
        gamma: 0.9,
        seed: 7,
        run_id: String::new(),
    };
    MocCurriculum::new(config, &init).unwrap()
}

fn agent(context_dim: usize) -> FakeAgent {
    FakeAgent::new(
        FakeAgentConfig::default(),
        AgentInit {
            obs_dim: 4,
            action: moc_api::BoxSpace::uniform(2, -1.0, 1.0),
            context_dim,
            n_envs: N_ENVS,
            seed: 3,
        },
    )
}

/// Runs the trainer's contract by hand: plan, reset, step with shaping, end episode.
/// Returns the rollout and, per step, (env reward, shaping) for checking.
fn inner_loop(
    moc: &mut MocCurriculum,
    agent: &mut FakeAgent,
    steps: usize,
) -> (Rollout, Vec<FakeEnv>) {
    let cd = moc.context_dim();
    let mut envs: Vec<FakeEnv> = (0..N_ENVS)
        .map(|_| FakeEnv::new(FakeEnvConfig::default()).unwrap())
        .collect();
    let mut plans = Vec::new();
    let mut obs = Vec::new();
    let mut returns = [0.0; N_ENVS];
    for (e, env) in envs.iter_mut().enumerate() {
        let plan = moc.begin_episode(e, &moc_api::TaskSpec::default()).unwrap();
        obs.push(env.reset(e as u64, &plan.task).unwrap());
        plans.push(plan);
    }
    let mut r = Rollout::with_capacity(N_ENVS, steps, 4, 2, cd);
    for t in 0..steps {
        for e in 0..N_ENVS {
            let out = agent.act(&obs[e], &plans[e].context, false);
            let s = envs[e].step(&out.actions).unwrap();
            let f = moc.shaping(e, &obs[e], &s.obs, s.terminated).unwrap();
            r.obs.extend(&obs[e]);
            r.contexts.extend(&plans[e].context);
            r.actions.extend(&out.actions);
            r.log_probs.push(out.log_probs[0]);
            r.values.push(0.0);
            r.rewards.push(s.reward + f);
            r.shaping.push(f);
            r.tags.push(plans[e].tag);
            r.terminated.push(s.terminated);
            r.truncated.push(s.truncated);
            r.truncation_values.push(0.0);
            r.next_obs.extend(&s.obs);
            returns[e] += s.reward;
            obs[e] = s.obs.clone();
            if s.done() {
                let outcome = EpisodeOutcome {
                    episode_return: returns[e],
                    fractional_success: s.info.fractional_success,
                    success: s.info.success,
                    length: t + 1,
                    final_obs: s.obs.clone(),
                    achieved_goal: s.info.achieved_goal.clone(),
                };
                moc.end_episode(e, &plans[e], &outcome);
                returns[e] = 0.0;
                plans[e] = moc.begin_episode(e, &moc_api::TaskSpec::default()).unwrap();
                obs[e] = envs[e].reset(100 + t as u64, &plans[e].task).unwrap();
            }
        }
        r.n_steps += 1;
    }
    r.last_values = vec![0.0; N_ENVS];
    (r, envs)
}

#[test]
fn outer_gradient_reaches_every_hyper_rnn_parameter() {
    let mut moc = moc(MocConfig::default());
    let mut agent = agent(moc.context_dim());
    // One outer update first: at the very first step the recurrent states are zero, so the
    // recurrent weights cannot get a gradient yet.
    let (rollout, _) = inner_loop(&mut moc, &mut agent, 30);
    moc.after_learn(&mut agent, &rollout).unwrap();
    let (rollout, _) = inner_loop(&mut moc, &mut agent, 30);
    let idx = moc.current_transitions(&rollout);
    assert!(!idx.is_empty());
    let loss = moc.outer_loss(&agent, &rollout, &idx, 1).unwrap().unwrap();
    let grads = moc.gradients(loss);
    assert!(grads.len() > 20, "all HyperLSTM layers and 4 heads");
    for (i, g) in grads.iter().enumerate() {
        let g = g
            .as_ref()
            .unwrap_or_else(|| panic!("no gradient for parameter tensor {i}"));
        assert!(
            g.iter().all(|x| x.is_finite()),
            "tensor {i}: non-finite gradient"
        );
        assert!(g.iter().any(|x| *x != 0.0), "tensor {i}: zero gradient");
    }
}

#[test]
fn autodiff_gradient_agrees_with_central_finite_difference() {
    let tiny = MocConfig {
        hyper_hidden: 3,
        hidden: 4,
        embedding: 2,
        shaping_weight: Some(1.0),
        modules: vec![
            serde_json::json!({"type": "subgoal", "hidden": 3}),
            serde_json::json!({"type": "reward-shaping", "hidden": 3}),
        ],
        ..MocConfig::default()
    };
    let mut moc = moc(tiny);
    let mut agent = agent(moc.context_dim());
    let (rollout, _) = inner_loop(&mut moc, &mut agent, 12);
    let idx = moc.current_transitions(&rollout);
    let loss_at = |m: &MocCurriculum| {
        to_vec(m.outer_loss(&agent, &rollout, &idx, 5).unwrap().unwrap())[0] as f64
    };
    let grads = moc.gradients(moc.outer_loss(&agent, &rollout, &idx, 5).unwrap().unwrap());
    let params = moc.parameters();
    let mut checked = 0;
    // The last tensors are the heads (largest effect); check a few elements of several tensors.
    for t in [0, 5, 8, params.len() - 2, params.len() - 1] {
        let g = grads[t].as_ref().unwrap();
        let (e, _) = g
            .iter()
            .enumerate()
            .max_by(|a, b| a.1.abs().total_cmp(&b.1.abs()))
            .unwrap();
        // f32 losses: keep h * |g| well above rounding noise, h small against curvature.
        let h = (2e-4 / g[e].abs()).clamp(3e-3, 5e-2);
        moc.perturb(t, e, h);
        let up = loss_at(&moc);
        moc.perturb(t, e, -2.0 * h);
        let down = loss_at(&moc);
        moc.perturb(t, e, h);
        let fd = (up - down) / (2.0 * h as f64);
        let ad = g[e] as f64;
        let rel = (fd - ad).abs() / ad.abs().max(fd.abs()).max(1e-6);
        assert!(
            rel < 1e-2,
            "tensor {t}[{e}]: autodiff {ad} vs finite difference {fd} (rel {rel})"
        );
        checked += 1;
    }
    assert_eq!(checked, 5);
}

#[test]
fn curricula_learn_over_outer_updates() {
    let mut moc = moc(MocConfig {
        outer_lr: 1e-2,
        ..MocConfig::default()
    });
    let mut agent = agent(moc.context_dim());
    let probe = ([0.1f32, 0.2, 0.3, 0.4], [0.2f32, 0.2, 0.3, 0.4]);
    let start = (
        moc.current_goal(0).unwrap(),
        moc.current_initial_state(0).unwrap(),
        moc.shaping_of(0, &probe.0, &probe.1).unwrap(),
        moc.parameters(),
    );
    for _ in 0..5 {
        let (rollout, _) = inner_loop(&mut moc, &mut agent, 20);
        let stats = moc.after_learn(&mut agent, &rollout).unwrap();
        assert!(stats.contains_key("moc/outer_loss"), "{stats:?}");
    }
    assert_eq!(moc.outer_updates(), 5);
    assert_ne!(moc.current_goal(0).unwrap(), start.0, "subgoal moved");
    assert_ne!(
        moc.current_initial_state(0).unwrap(),
        start.1,
        "initial state moved"
    );
    assert_ne!(
        moc.shaping_of(0, &probe.0, &probe.1).unwrap(),
        start.2,
        "potential moved"
    );
    let moved = moc
        .parameters()
        .iter()
        .zip(&start.3)
        .filter(|(a, b)| a != b)
        .count();
    assert_eq!(moved, start.3.len(), "every Hyper-RNN tensor moved");
}

#[test]
fn each_curriculum_reaches_the_environment() {
    let mut moc = moc(MocConfig {
        exploration_noise: 0.0,
        ..MocConfig::default()
    });
    let mut agent = agent(moc.context_dim());
    let goal_space = env_spec().goal.unwrap();
    for e in 0..N_ENVS {
        let plan = moc.begin_episode(e, &moc_api::TaskSpec::default()).unwrap();
        let mut env = FakeEnv::new(FakeEnvConfig::default()).unwrap();
        env.reset(0, &plan.task).unwrap();
        // Reset state = generated initial state; env goal = generated subgoal.
        assert_eq!(env.position(), &moc.current_initial_state(e).unwrap()[..]);
        assert_eq!(env.goal(), &moc.current_goal(e).unwrap()[..]);
        assert!(goal_space.contains(env.goal()));
        // The agent's context carries the subgoal first.
        assert_eq!(&plan.context[..2], env.goal());
    }
    // Every step's reward = env reward + F with F in [0, 1].
    let (rollout, _) = inner_loop(&mut moc, &mut agent, 25);
    let mut env = FakeEnv::new(FakeEnvConfig::default()).unwrap();
    let plan = moc.begin_episode(0, &moc_api::TaskSpec::default()).unwrap();
    let obs = env.reset(0, &plan.task).unwrap();
    let s = env.step(&[0.5, -0.5]).unwrap();
    let f = moc.shaping(0, &obs, &s.obs, s.terminated).unwrap();
    assert!((0.0..=1.0).contains(&f) && f != 0.0, "F = {f}");
    assert_eq!(rollout.rewards.len(), 25 * N_ENVS);
}

#[test]
fn abstract_memory_is_written_by_the_curriculum_and_read_into_the_context() {
    let mut moc = moc(MocConfig {
        modules: vec![serde_json::json!({"type": "abstract-memory", "slots": 3, "width": 2})],
        ..MocConfig::default()
    });
    assert_eq!(
        moc.context_dim(),
        2,
        "c_abs of width 2 is the whole context"
    );
    let before = moc.memory_values(0);
    assert_eq!(before.len(), 6);
    let mut agent = agent(moc.context_dim());
    let (rollout, _) = inner_loop(&mut moc, &mut agent, 10);
    moc.after_learn(&mut agent, &rollout).unwrap();
    assert_ne!(
        moc.memory_values(0),
        before,
        "the outer episode wrote the memory"
    );
}

#[test]
fn a_fifth_module_gets_its_own_one_hot_slot_without_host_change() {
    let mut config = MocConfig::default();
    config
        .modules
        .push(serde_json::json!({"type": "test/tempo"}));
    let mut moc = moc(config);
    assert_eq!(moc.one_hot_width(), 5);
    assert_eq!(moc.roles()[4], "test/tempo");
    // goal 2 + initial state 2 + memory 4 + tempo 3.
    assert_eq!(moc.context_dim(), 11);
    let tempo = &moc.current_context(0)[8..];
    assert!(tempo.iter().all(|v| v.abs() < 1.0) && tempo.iter().any(|v| *v != 0.0));
    let mut agent = agent(moc.context_dim());
    let (rollout, _) = inner_loop(&mut moc, &mut agent, 10);
    let idx = moc.current_transitions(&rollout);
    let grads = moc.gradients(moc.outer_loss(&agent, &rollout, &idx, 0).unwrap().unwrap());
    let head = grads
        .last()
        .unwrap()
        .as_ref()
        .expect("the fifth head gets a gradient");
    assert!(head.iter().any(|g| *g != 0.0));
}

#[test]
fn independent_curricula_ablation_trains_its_own_base_rnn_parameters() {
    let mut moc = moc(MocConfig {
        hyper_rnn: false,
        modules: vec![
            serde_json::json!({"type": "subgoal"}),
            serde_json::json!({"type": "initial-state"}),
        ],
        ..MocConfig::default()
    });
    let before = moc.parameters();
    assert_eq!(
        before.len(),
        4,
        "one (weight, bias) pair per module, no Hyper-RNN"
    );
    let mut agent = agent(moc.context_dim());
    let (rollout, _) = inner_loop(&mut moc, &mut agent, 20);
    moc.after_learn(&mut agent, &rollout).unwrap();
    assert_ne!(moc.parameters()[0], before[0]);
}

#[test]
fn bad_module_configs_are_clear_errors() {
    moc_host::link_builtin_plugins();
    let init = CurriculumInit {
        env: env_spec(),
        n_envs: 1,
        gamma: 0.9,
        seed: 0,
        run_id: String::new(),
    };
    let err = MocCurriculum::new(
        MocConfig {
            modules: vec![serde_json::json!({"type": "no-such-module"})],
            ..MocConfig::default()
        },
        &init,
    )
    .err()
    .unwrap()
    .to_string();
    assert!(
        err.contains("moc.modules[0]") && err.contains("subgoal"),
        "{err}"
    );
    let err = MocCurriculum::new(
        MocConfig {
            modules: vec![
                serde_json::json!({"type": "subgoal"}),
                serde_json::json!({"type": "subgoal"}),
            ],
            ..MocConfig::default()
        },
        &init,
    )
    .err()
    .unwrap()
    .to_string();
    assert!(err.contains("appears twice"), "{err}");
}

/// Counts the updates whose stats carry MOC's outer loss.
struct OuterSteps(usize);

impl moc_host::train::TrainObserver for OuterSteps {
    fn on_update(&mut self, _env_steps: u64, stats: &moc_api::LearnStats) {
        if stats.contains_key("curriculum/moc/outer_loss") {
            self.0 += 1;
        }
    }
}

#[test]
fn every_ablation_runs_a_few_outer_episodes_on_point_maze_from_the_manifest() {
    moc_host::link_builtin_plugins();
    let path =
        std::path::Path::new(env!("CARGO_MANIFEST_DIR")).join("../docs/manifests/ablations.toml");
    let text = std::fs::read_to_string(&path).unwrap();
    // Same entries, tiny budget: 3 agent updates (= outer episodes) of 4 x 64 steps.
    let text = text
        .replace("seeds = 3", "seeds = 1")
        .replace("budget = 200000", "budget = 768")
        .replace(
            "n_steps = 512, batch_size = 256",
            "n_steps = 64, batch_size = 128",
        );
    let manifest =
        moc_host::runner::manifest::parse("ablations.toml", &text, path.parent().unwrap())
            .unwrap_or_else(|e| panic!("{e}"));
    let expanded = manifest.expand();
    assert_eq!(expanded.runs.len(), 14, "every ablation entry");
    for plan in &expanded.runs {
        let spec = moc_host::train::RunSpec {
            eval_every: 0,
            eval_episodes: 2,
            checkpoint_every: 0,
            ..plan.run_spec()
        };
        let mut seen = OuterSteps(0);
        let summary = moc_host::train::train(&spec, None, &mut seen)
            .unwrap_or_else(|e| panic!("{}: {e:#}", plan.method));
        assert!(
            summary.env_steps >= 768,
            "{}: {} steps",
            plan.method,
            summary.env_steps
        );
        if plan.curriculum.is_some() {
            // The outer step ran (MOC's loss is among some update's stats).
            assert!(seen.0 > 0, "{}: no outer step", plan.method);
        }
    }
}

#[test]
fn evaluation_context_carries_the_evaluation_task_goal() {
    let moc = moc(MocConfig::default());
    let task = moc_api::TaskSpec {
        initial_state: Some(vec![0.1, 0.2]),
        goal: Some(vec![-0.3, 0.4]),
    };
    let c = moc.evaluation_context(&task);
    assert_eq!(c.len(), moc.context_dim());
    assert_eq!(&c[..4], &[-0.3, 0.4, 0.1, 0.2], "goal then initial state");
    assert_eq!(&c[4..], &moc.current_context(0)[4..], "memory read as now");
}

#[test]
fn exploration_noise_moves_the_task_and_the_context_tells_the_agent_the_truth() {
    let mut moc = moc(MocConfig {
        exploration_noise: 0.3,
        ..MocConfig::default()
    });
    let goal_space = env_spec().goal.unwrap();
    let plan = moc.begin_episode(0, &moc_api::TaskSpec::default()).unwrap();
    let goal = plan.task.goal.clone().unwrap();
    assert!(goal_space.contains(&goal));
    assert_ne!(
        goal,
        moc.current_goal(0).unwrap(),
        "noise moved the generated goal"
    );
    assert_eq!(
        &plan.context[..2],
        &goal[..],
        "the context carries the goal actually set"
    );
    let mut env = FakeEnv::new(FakeEnvConfig::default()).unwrap();
    env.reset(0, &plan.task).unwrap();
    assert_eq!(env.goal(), &goal[..]);
    // Noisy episodes still count for the outer step, whose gradient still reaches theta_h.
    let mut agent = agent(moc.context_dim());
    let (rollout, _) = inner_loop(&mut moc, &mut agent, 20);
    let idx = moc.current_transitions(&rollout);
    assert_eq!(
        idx.len(),
        rollout.len(),
        "every transition ran under this outer episode"
    );
    let loss = moc.outer_loss(&agent, &rollout, &idx, 0).unwrap().unwrap();
    assert!(moc.gradients(loss).iter().flatten().count() > 10);
}

#[test]
fn memory_pre_training_starts_a_run_from_a_saved_hyper_rnn_and_memory() {
    let dir = tempfile::tempdir().unwrap();
    let path = dir.path().join("hyper.json").to_string_lossy().into_owned();
    let mut first = moc(MocConfig {
        save_to: Some(path.clone()),
        ..MocConfig::default()
    });
    let mut agent1 = agent(first.context_dim());
    for _ in 0..2 {
        let (rollout, _) = inner_loop(&mut first, &mut agent1, 15);
        first.after_learn(&mut agent1, &rollout).unwrap();
    }
    let second = moc(MocConfig {
        pretrained: Some(path.clone()),
        ..MocConfig::default()
    });
    assert!(
        second.parameters() == first.parameters(),
        "Hyper-RNN restored"
    );
    // The saved memory is the one the first run ended with; the second run starts from it
    // (its first generation then writes on top of it, unlike a fresh run's empty memory).
    let saved: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(&path).unwrap()).unwrap();
    let saved_memory: Vec<f32> = serde_json::from_value(saved["memory"][0].clone()).unwrap();
    assert!(saved_memory == first.memory_values(0), "memory saved");
    let fresh = moc(MocConfig::default());
    assert!(fresh.parameters() != first.parameters());
    assert!(
        second.memory_values(0) != fresh.memory_values(0),
        "memory restored"
    );
    // A missing checkpoint is a clear error naming the field and the file.
    let err = MocCurriculum::new(
        MocConfig {
            pretrained: Some("/no/such/hyper.json".into()),
            ..MocConfig::default()
        },
        &CurriculumInit {
            env: env_spec(),
            n_envs: N_ENVS,
            gamma: 0.9,
            seed: 7,
            run_id: String::new(),
        },
    )
    .err()
    .unwrap()
    .to_string();
    assert!(
        err.contains("moc.pretrained") && err.contains("/no/such/hyper.json"),
        "{err}"
    );
}
