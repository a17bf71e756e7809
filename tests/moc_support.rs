//! What the MOC integration tests share (tests/moc.rs, tests/moc_unrolled.rs): the fake
//! env's spec, curricula and agents of its sizes, and the trainer's contract by hand.
#![allow(dead_code)] // each test crate uses a part

use moc_api::Curriculum;
use moc_api::rand::SeedableRng;
use moc_api::rand_chacha::ChaCha8Rng;
use moc_api::testkit::{FakeAgent, FakeAgentConfig, FakeEnv, FakeEnvConfig};
use moc_api::{
    Agent, AgentInit, CurriculumInit, EnvSpec, Environment, EpisodeOutcome, Rollout, TaskSpec,
};
use moc_plugins::moc::{MocConfig, MocCurriculum};

pub const N_ENVS: usize = 2;
pub const GAMMA: f32 = 0.9;

pub fn env_spec() -> EnvSpec {
    FakeEnv::new(FakeEnvConfig::default())
        .unwrap()
        .spec()
        .clone()
}

pub fn init(gamma: f32, entropy_coef: f32) -> CurriculumInit {
    CurriculumInit {
        env: env_spec(),
        n_envs: N_ENVS,
        gamma,
        entropy_coef,
        seed: 7,
        run_id: String::new(),
    }
}

pub fn try_moc(config: MocConfig) -> moc_api::Result<MocCurriculum> {
    moc_plugins::link();
    MocCurriculum::new(config, &init(GAMMA, 0.0))
}

pub fn moc(config: MocConfig) -> MocCurriculum {
    try_moc(config).unwrap()
}

pub fn build_error(config: MocConfig) -> String {
    match try_moc(config) {
        Ok(_) => panic!("built"),
        Err(e) => e.to_string(),
    }
}

pub fn modules(specs: &[serde_json::Value]) -> MocConfig {
    MocConfig {
        modules: specs.to_vec(),
        ..MocConfig::default()
    }
}

pub fn probe(role: &str, input: &str, effect: &str, output: usize) -> serde_json::Value {
    serde_json::json!({"type": "test/probe", "role": role, "input": input, "effect": effect, "output": output})
}

/// An agent of the fake env's sizes for contexts of `context_dim`.
pub fn agent_init(context_dim: usize) -> AgentInit {
    AgentInit {
        obs_dim: 4,
        action: moc_api::BoxSpace::uniform(2, -1.0, 1.0),
        context_dim,
        n_envs: N_ENVS,
        seed: 3,
    }
}

pub fn agent(context_dim: usize) -> FakeAgent {
    FakeAgent::new(FakeAgentConfig::default(), agent_init(context_dim))
}

/// A task of the fake env's own distribution, as the trainer draws it.
pub fn target(seed: u64) -> TaskSpec {
    FakeEnv::new(FakeEnvConfig::default())
        .unwrap()
        .sample_task(&mut ChaCha8Rng::seed_from_u64(seed))
}

/// The trainer's contract by hand, for tests that inspect the curriculum between calls (the
/// reward test below runs the real trainer): plan, reset, step with shaping, end episode.
pub fn inner_loop(moc: &mut MocCurriculum, agent: &mut dyn Agent, steps: usize) -> Rollout {
    let cd = moc.context_dim();
    let mut envs: Vec<FakeEnv> = (0..N_ENVS)
        .map(|_| FakeEnv::new(FakeEnvConfig::default()).unwrap())
        .collect();
    let mut plans = Vec::new();
    let mut obs = Vec::new();
    let mut returns = [0.0; N_ENVS];
    for (e, env) in envs.iter_mut().enumerate() {
        let plan = moc.begin_episode(e, &target(e as u64)).unwrap();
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
            r.truncated.push(s.truncated && !s.terminated);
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
                plans[e] = moc.begin_episode(e, &target(100 + t as u64)).unwrap();
                obs[e] = envs[e].reset(100 + t as u64, &plans[e].task).unwrap();
            }
        }
        r.n_steps += 1;
    }
    r.last_values = vec![0.0; N_ENVS];
    r
}

pub fn all_modules_tiny() -> MocConfig {
    MocConfig {
        hyper_hidden: 3,
        hidden: 4,
        embedding: 2,
        modules: vec![
            serde_json::json!({"type": "subgoal", "hidden": 3}),
            serde_json::json!({"type": "initial-state", "hidden": 3}),
            serde_json::json!({"type": "reward-shaping", "hidden": 3}),
            serde_json::json!({"type": "abstract-memory", "hidden": 3, "slots": 3, "width": 2}),
        ],
        ..MocConfig::default()
    }
}
