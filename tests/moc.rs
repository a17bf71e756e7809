//! MOC core, proven step by step on the test kit (no simulator): each test names the broken
//! behaviour it catches. Gradients reach the Hyper-RNN and agree with finite differences; the
//! outer loss falls; the memory uses its slots; shaping is potential-based (or the paper's
//! literal form) and is what the agent learns from inside the real trainer; the soft Bellman
//! target matches the agent; the target task conditions the Hyper-RNN; module combinations
//! are checked at build time; nothing falls back silently; a checkpoint restores everything.

use std::sync::Mutex;

use moc_api::backend::{Tensor, unit_to_box};
use moc_api::burn::tensor::activation::sigmoid;
use moc_api::rand::SeedableRng;
use moc_api::rand_chacha::ChaCha8Rng;
use moc_api::testkit::{FakeAgent, FakeAgentConfig, FakeEnv, FakeEnvConfig};
use moc_api::{
    ActOutput, Agent, AgentConfig, AgentInit, BaseInput, BaseRnnShape, Critic, Curriculum,
    CurriculumConfig, CurriculumInit, CurriculumModule, CurriculumModuleConfig, EnvSpec,
    Environment, EpisodeOutcome, EpisodePlan, LearnStats, MocError, ModuleEffect, Rollout,
    TaskSpec, TaskTarget,
};
use moc_plugins::moc::{MocConfig, MocCurriculum, ShapingConfig, ShapingForm};
use serde::{Deserialize, Serialize};

// ---------------------------------------------------------------------------------------
// A configurable test module (registered by this test crate only: a new module needs no
// host change).
// ---------------------------------------------------------------------------------------

#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
struct ProbeConfig {
    role: String,
    /// `final` (last final state) or `state` (every state).
    input: String,
    /// `goal`, `context`, `memory`, `potential`, `tanh-potential`, `squared-potential`.
    effect: String,
    output: usize,
}

impl Default for ProbeConfig {
    fn default() -> Self {
        Self {
            role: "test/probe".into(),
            input: "final".into(),
            effect: "context".into(),
            output: 3,
        }
    }
}

struct Probe(ProbeConfig);

impl CurriculumModule for Probe {
    fn role(&self) -> &str {
        &self.0.role
    }
    fn shape(&self, env: &EnvSpec) -> moc_api::Result<BaseRnnShape> {
        Ok(BaseRnnShape {
            input: env.observation.dim(),
            hidden: 4,
            output: self.0.output,
        })
    }
    fn input(&self) -> BaseInput {
        if self.0.input == "state" {
            BaseInput::State
        } else {
            BaseInput::LastFinalObservation
        }
    }
    fn effect(&self, env: &EnvSpec, y: Tensor<2>) -> moc_api::Result<ModuleEffect> {
        let [b, o] = y.dims();
        let row = || y.clone().slice([0..1, 0..o]).squeeze_dim::<1>(0);
        let col = || y.clone().slice([0..b, 0..1]).squeeze_dim::<1>(1);
        Ok(match self.0.effect.as_str() {
            "goal" => ModuleEffect::Goal(unit_to_box(row().tanh(), TaskTarget::Goal.space(env)?)),
            "context" => ModuleEffect::Context(row().tanh()),
            "memory" => ModuleEffect::MemoryWrite {
                slots: 3,
                erase: sigmoid(row().slice(0..o / 2)),
                add: row().slice(o / 2..o).tanh(),
            },
            "potential" => ModuleEffect::Potential {
                phi: col(),
                mu: 0.9,
            },
            "tanh-potential" => ModuleEffect::Potential {
                phi: col().tanh(),
                mu: 0.9,
            },
            "squared-potential" => ModuleEffect::Potential {
                phi: col() * col(),
                mu: 0.9,
            },
            // A goal on the build-time dry run (zero outputs), something else afterwards.
            "fickle-context" | "fickle-potential" => {
                let zero = moc_api::backend::to_vec(y.clone())
                    .iter()
                    .all(|v| *v == 0.0);
                if zero {
                    ModuleEffect::Goal(unit_to_box(row().tanh(), TaskTarget::Goal.space(env)?))
                } else if self.0.effect == "fickle-context" {
                    ModuleEffect::Context(row().tanh())
                } else {
                    ModuleEffect::Potential {
                        phi: col(),
                        mu: 0.9,
                    }
                }
            }
            other => return Err(MocError::invalid(format!("test/probe: effect {other}"))),
        })
    }
}

#[typetag::serde(name = "test/probe")]
impl CurriculumModuleConfig for ProbeConfig {
    fn build(&self) -> moc_api::Result<Box<dyn CurriculumModule>> {
        Ok(Box::new(Probe(self.clone())))
    }
}

moc_api::register_plugin!(CurriculumModule, "test/probe", ProbeConfig, "test module");

// ---------------------------------------------------------------------------------------
// Helpers
// ---------------------------------------------------------------------------------------

mod moc_support;
use moc_support::*;

// ---------------------------------------------------------------------------------------
// Item 9: gradients and the outer loss
// ---------------------------------------------------------------------------------------

/// Catches a parameter tensor cut from the graph (a detach too many, a head never used):
/// burn's autodiff gives no gradient (`None`) to a tensor outside the graph and a zero one
/// to a tensor whose path is multiplied away; the float outer step (which gives every tensor
/// a gradient by construction) must give a non-zero one too.
#[test]
fn outer_gradient_reaches_every_parameter_tensor() {
    let mut moc = moc(MocConfig::default());
    let mut agent = agent(moc.context_dim());
    // One outer episode first: at the very first generation the recurrent states are zero, so
    // the recurrent weights cannot get a gradient yet.
    let rollout = inner_loop(&mut moc, &mut agent, 30);
    moc.after_learn(&mut agent, &rollout).unwrap();
    let rollout = inner_loop(&mut moc, &mut agent, 30);
    let idx = moc.eligible_transitions(&rollout).unwrap();
    assert!(!idx.is_empty());
    let names = moc.parameter_names();
    assert_eq!(
        names.len(),
        10 * 2 + 4 * 2,
        "ten HyperLSTM layers and four heads"
    );
    let autodiff = moc
        .outer_gradients_by_autodiff(&agent, &rollout, &idx, 1)
        .unwrap();
    let float = moc.outer_gradients(&agent, &rollout, &idx, 1).unwrap();
    assert_eq!((autodiff.len(), float.len()), (names.len(), names.len()));
    for (t, (name, _)) in names.iter().enumerate() {
        let a = autodiff[t]
            .as_ref()
            .unwrap_or_else(|| panic!("{name}: outside autodiff's graph"));
        let f = float[t]
            .as_ref()
            .expect("the float step covers every tensor");
        for (path, g) in [("autodiff", a), ("float", f)] {
            assert!(
                g.iter().all(|x| x.is_finite()),
                "{name}: non-finite {path} gradient"
            );
            assert!(g.iter().any(|x| *x != 0.0), "{name}: zero {path} gradient");
        }
    }
}

/// Catches a wrong backward anywhere (memory write, Hyper-RNN recurrence, shaping, heads):
/// the gradient of every parameter tensor agrees with a central finite difference of the
/// loss, with all four modules, a written memory, non-zero recurrent states and PPO's
/// non-linear critic (a linear fake critic would hide errors in the critic's input
/// derivatives). Per tensor: its largest entry and up to four more drawn by a seeded RNG
/// among those at least a tenth of it (smaller ones drown in f32 rounding).
#[test]
fn finite_differences_agree_on_every_parameter_tensor_with_memory_and_recurrent_state() {
    use moc_api::rand::Rng;
    use moc_plugins::agents::ppo::{PpoAgent, PpoConfig};
    let mut moc = moc(MocConfig {
        exploration_noise: 0.0,
        ..all_modules_tiny()
    });
    let mut agent = PpoAgent::new(
        PpoConfig {
            n_steps: 12,
            batch_size: 12,
            n_epochs: 2,
            learning_rate: 1e-2,
            ..PpoConfig::default()
        },
        agent_init(moc.context_dim()),
    )
    .unwrap();
    for _ in 0..2 {
        let rollout = inner_loop(&mut moc, &mut agent, 12);
        agent.learn(&rollout).unwrap();
        moc.after_learn(&mut agent, &rollout).unwrap();
    }
    let rollout = inner_loop(&mut moc, &mut agent, 12);
    assert!(
        moc.hyper_state(0).iter().any(|v| v.abs() > 1e-3),
        "recurrent state is non-zero"
    );
    assert!(
        moc.attention(0)
            .iter()
            .any(|a| (a - 1.0 / 3.0).abs() > 1e-4),
        "memory attends"
    );
    let idx = moc.eligible_transitions(&rollout).unwrap();
    let loss_at = |m: &MocCurriculum| m.outer_loss(&agent, &rollout, &idx, 5).unwrap() as f64;
    let grads = moc.outer_gradients(&agent, &rollout, &idx, 5).unwrap();
    let names = moc.parameter_names();
    let mut rng = ChaCha8Rng::seed_from_u64(17);
    let mut checked = 0;
    for (t, (name, _)) in names.iter().enumerate() {
        let g = grads[t].as_ref().unwrap();
        let (largest, _) = g
            .iter()
            .enumerate()
            .max_by(|a, b| a.1.abs().total_cmp(&b.1.abs()))
            .unwrap();
        let big: Vec<usize> = (0..g.len())
            .filter(|&e| e != largest && g[e].abs() >= 0.1 * g[largest].abs())
            .collect();
        let mut entries = vec![largest];
        for _ in 0..4.min(big.len()) {
            entries.push(big[rng.random_range(0..big.len())]);
        }
        for e in entries {
            // f32 losses: keep h * |g| well above rounding noise, h small against curvature.
            let h = (3e-4 / g[e].abs()).clamp(2e-3, 3e-2);
            moc.perturb(t, e, h);
            let up = loss_at(&moc);
            moc.perturb(t, e, -2.0 * h);
            let down = loss_at(&moc);
            moc.perturb(t, e, h);
            let fd = (up - down) / (2.0 * h as f64);
            let ad = g[e] as f64;
            // 3% of the gradient, plus what the f32 rounding of the two losses does to fd.
            let rounding = 4.0 * f32::EPSILON as f64 * up.abs().max(down.abs()) / (2.0 * h as f64);
            let allowed = 3e-2 * ad.abs().max(fd.abs()) + rounding;
            assert!(
                (fd - ad).abs() <= allowed,
                "{name}[{e}]: gradient {ad} vs finite difference {fd} (allowed {allowed})"
            );
            checked += 1;
        }
    }
    assert!(checked > 2 * names.len(), "{checked} entries checked");
}

/// Catches a float outer step that is not the autodiff one (a term of the hand-written
/// Hyper-RNN or potential backward dropped, `dJ/dc` of the wrong rows, a sign): with the PPO
/// agent, whose critic and the Bellman objective have float forms, the loss and the gradient of
/// every parameter tensor equal burn's autodiff through the whole objective (all four modules,
/// a written memory, non-zero recurrent states; Hyper-RNN and independent curricula; both
/// shaping forms; a non-zero entropy weight).
#[test]
fn the_float_outer_step_gives_the_autodiff_gradient_of_every_parameter_tensor() {
    for (hyper_rnn, form, entropy_coef) in [
        (true, ShapingForm::Potential, 0.05),
        (false, ShapingForm::Potential, 0.0),
        (true, ShapingForm::Paper, 0.0),
    ] {
        let config = MocConfig {
            exploration_noise: 0.0,
            hyper_rnn,
            shaping: ShapingConfig { form, weight: 1.0 },
            ..all_modules_tiny()
        };
        moc_plugins::link();
        let moc = MocCurriculum::new(config, &init(GAMMA, entropy_coef)).unwrap();
        float_outer_step_matches_autodiff(moc, &format!("{hyper_rnn} {form:?} {entropy_coef}"));
    }
}

fn float_outer_step_matches_autodiff(mut moc: MocCurriculum, case: &str) {
    use moc_plugins::agents::ppo::{PpoAgent, PpoConfig};
    let mut agent = PpoAgent::new(
        PpoConfig {
            n_steps: 12,
            batch_size: 12,
            n_epochs: 2,
            learning_rate: 1e-2,
            ..PpoConfig::default()
        },
        agent_init(moc.context_dim()),
    )
    .unwrap();
    assert!(
        agent.critic().unwrap().values().is_some(),
        "PPO's critic has a float form"
    );
    // Two outer episodes (the agent learning in between, so its critic is not the initial
    // one): the third batch has written memory and non-zero recurrent states.
    for _ in 0..2 {
        let rollout = inner_loop(&mut moc, &mut agent, 12);
        agent.learn(&rollout).unwrap();
        moc.after_learn(&mut agent, &rollout).unwrap();
    }
    let rollout = inner_loop(&mut moc, &mut agent, 12);
    let idx = moc.eligible_transitions(&rollout).unwrap();
    let (loss, reference_loss) = (
        moc.outer_loss(&agent, &rollout, &idx, 5).unwrap(),
        moc.outer_loss_by_autodiff(&agent, &rollout, &idx, 5)
            .unwrap(),
    );
    assert!(
        (loss - reference_loss).abs() <= 1e-5 * (1.0 + reference_loss.abs()),
        "{case}: loss {loss} vs autodiff {reference_loss}"
    );
    let float = moc.outer_gradients(&agent, &rollout, &idx, 5).unwrap();
    let reference = moc
        .outer_gradients_by_autodiff(&agent, &rollout, &idx, 5)
        .unwrap();
    let names = moc.parameter_names();
    assert_eq!(float.len(), names.len());
    for (t, (name, _)) in names.iter().enumerate() {
        let (f, r) = (float[t].as_ref().unwrap(), reference[t].as_ref().unwrap());
        let scale = r.iter().fold(0.0f32, |m, x| m.max(x.abs()));
        assert!(scale > 0.0, "{case}: {name}: no gradient to compare");
        for (e, (x, y)) in f.iter().zip(r).enumerate() {
            assert!(
                (x - y).abs() <= 1e-4 * scale + 1e-7,
                "{case}: {name}[{e}]: float {x} vs autodiff {y} (largest {scale})"
            );
        }
    }
}

/// Catches a sign-flipped or misrouted gradient: Adam steps on one fixed batch must lower
/// the outer loss on that batch (a flipped sign makes it rise).
#[test]
fn outer_loss_on_a_fixed_batch_falls_over_outer_updates() {
    let mut moc = moc(MocConfig {
        outer_lr: 1e-2,
        ..MocConfig::default()
    });
    let mut agent = agent(moc.context_dim());
    let rollout = inner_loop(&mut moc, &mut agent, 30);
    let idx = moc.eligible_transitions(&rollout).unwrap();
    let losses: Vec<f32> = (0..25)
        .map(|_| moc.outer_update(&agent, &rollout, &idx, 11).unwrap())
        .collect();
    let last = moc.outer_loss(&agent, &rollout, &idx, 11).unwrap();
    let falls = losses.windows(2).filter(|w| w[1] < w[0]).count();
    assert!(
        last < 0.7 * losses[0],
        "loss {} -> {last}: {losses:?}",
        losses[0]
    );
    assert!(
        falls >= 16,
        "only {falls} of 24 steps lowered the loss: {losses:?}"
    );
}

/// Catches curricula that never change: after outer updates every tensor moved, and the
/// subgoal, initial state and potential of the next generation differ from those the same
/// state gives with the initial parameters (a copy carrying the trained one's memory and
/// recurrent states, so only learning differs).
#[test]
fn curricula_learn_over_outer_updates() {
    let config = MocConfig {
        outer_lr: 1e-2,
        exploration_noise: 0.0,
        ..MocConfig::default()
    };
    let mut trained = moc(config.clone());
    let start = trained.parameters();
    let mut agent = agent(trained.context_dim());
    for _ in 0..5 {
        let rollout = inner_loop(&mut trained, &mut agent, 20);
        let stats = trained.after_learn(&mut agent, &rollout).unwrap();
        assert!(stats.contains_key("moc/outer_loss"), "{stats:?}");
    }
    assert_eq!(trained.outer_updates(), 5);
    let moved = trained
        .parameters()
        .iter()
        .zip(&start)
        .filter(|(a, b)| a != b)
        .count();
    assert_eq!(moved, start.len(), "every Hyper-RNN tensor moved");
    // The same state (memory, recurrent states, last final observations) with the initial
    // parameters: a copy of the trained curriculum whose parameters are set back to the
    // start. Only what the outer updates learnt can tell the two apart.
    let mut untrained = moc(config);
    untrained.load(trained.save().unwrap()).unwrap();
    for (t, (now, initial)) in trained.parameters().iter().zip(&start).enumerate() {
        for (e, (x, x0)) in now.iter().zip(initial).enumerate() {
            untrained.perturb(t, e, x0 - x);
        }
    }
    assert!(
        untrained
            .parameters()
            .iter()
            .flatten()
            .zip(start.iter().flatten())
            .all(|(a, b)| (a - b).abs() <= 1e-6 * b.abs().max(1.0)),
        "the copy holds the initial parameters"
    );
    let probe = ([0.1f32, 0.2, 0.3, 0.4], [0.2f32, 0.2, 0.3, 0.4]);
    let mut after = vec![];
    for m in [&mut trained, &mut untrained] {
        m.begin_episode(0, &target(9)).unwrap();
        after.push((
            m.current_goal(0).unwrap(),
            m.current_initial_state(0).unwrap(),
            m.shaping(0, &probe.0, &probe.1, false).unwrap(),
        ));
    }
    let differ = |a: &[f32], b: &[f32]| a.iter().zip(b).any(|(x, y)| (x - y).abs() > 1e-4);
    assert!(differ(&after[0].0, &after[1].0), "subgoal: {:?}", after);
    assert!(
        differ(&after[0].1, &after[1].1),
        "initial state: {:?}",
        after
    );
    assert!(
        (after[0].2 - after[1].2).abs() > 1e-5,
        "potential: {:?}",
        after
    );
}

// ---------------------------------------------------------------------------------------
// Item 1: the abstract memory uses its K slots
// ---------------------------------------------------------------------------------------

/// Catches a memory that starts at zero (uniform attention, K equal rows forever) and a
/// draw that is not seeded.
#[test]
fn memory_starts_from_a_seeded_draw_and_its_slots_stay_distinct() {
    let config = modules(&[serde_json::json!({"type": "abstract-memory", "slots": 4, "width": 3})]);
    let mut moc = moc(config.clone());
    assert_eq!(
        moc.context_dim(),
        3,
        "c_abs of width 3 is the whole context"
    );
    let m0 = moc.memory_values(0);
    assert_eq!(m0.len(), 12);
    assert_eq!(
        moc.memory_values(0),
        self::moc(config.clone()).memory_values(0),
        "seeded"
    );
    assert_ne!(m0, moc.memory_values(1), "each copy draws its own memory");
    let other_seed = MocCurriculum::new(
        config,
        &CurriculumInit {
            seed: 8,
            ..init(GAMMA, 0.0)
        },
    )
    .unwrap();
    assert_ne!(m0, other_seed.memory_values(0));
    let mut agent = agent(moc.context_dim());
    for write in 1..=2 {
        let rollout = inner_loop(&mut moc, &mut agent, 10);
        let alpha = moc.attention(0);
        assert_eq!(alpha.len(), 4);
        let spread = alpha.iter().fold(0.0f32, |s, a| s.max((a - 0.25).abs()));
        if write == 2 {
            assert!(
                spread > 1e-3,
                "attention after two writes is uniform: {alpha:?}"
            );
        }
        moc.after_learn(&mut agent, &rollout).unwrap();
    }
    let m = moc.memory_values(0);
    assert_ne!(m, m0, "the curriculum wrote the memory");
    for i in 0..4 {
        for j in i + 1..4 {
            assert_ne!(
                m[i * 3..(i + 1) * 3],
                m[j * 3..(j + 1) * 3],
                "rows {i} and {j} equal"
            );
        }
    }
}

/// Catches a pre-training load that does nothing (or restores only the parameters).
#[test]
fn memory_pre_training_starts_a_run_from_the_saved_hyper_rnn_and_memory() {
    let dir = tempfile::tempdir().unwrap();
    let path = dir.path().join("hyper.json").to_string_lossy().into_owned();
    let mut first = moc(MocConfig {
        save_to: Some(path.clone()),
        ..MocConfig::default()
    });
    let mut agent1 = agent(first.context_dim());
    for _ in 0..2 {
        let rollout = inner_loop(&mut first, &mut agent1, 15);
        first.after_learn(&mut agent1, &rollout).unwrap();
    }
    let second = moc(MocConfig {
        pretrained: Some(path.clone()),
        ..MocConfig::default()
    });
    let fresh = moc(MocConfig::default());
    assert!(
        second.parameters() == first.parameters(),
        "Hyper-RNN restored"
    );
    assert!(fresh.parameters() != first.parameters());
    for e in 0..N_ENVS {
        assert!(
            second.memory_values(e) == first.memory_values(e),
            "memory {e} restored"
        );
        assert!(
            fresh.memory_values(e) != first.memory_values(e),
            "and it differs from a fresh one"
        );
    }
    // A missing file is a clear error naming the field and the file.
    let err = build_error(MocConfig {
        pretrained: Some("/no/such/hyper.json".into()),
        ..MocConfig::default()
    });
    assert!(
        err.contains("moc.pretrained") && err.contains("/no/such/hyper.json"),
        "{err}"
    );
}

// ---------------------------------------------------------------------------------------
// Item 2: shaping
// ---------------------------------------------------------------------------------------

/// One episode of copy 0 on the fake env: `(s_0..s_T, F_0..F_{T-1}, terminated)`.
fn episode(
    moc: &mut MocCurriculum,
    steps: usize,
    gain: f32,
    noise: f32,
) -> (Vec<Vec<f32>>, Vec<f32>, bool) {
    let mut agent = FakeAgent::new(
        FakeAgentConfig {
            gain,
            noise,
            ..FakeAgentConfig::default()
        },
        AgentInit {
            obs_dim: 4,
            action: moc_api::BoxSpace::uniform(2, -1.0, 1.0),
            context_dim: moc.context_dim(),
            n_envs: N_ENVS,
            seed: 3,
        },
    );
    let mut env = FakeEnv::new(FakeEnvConfig {
        episode_length: steps,
        ..FakeEnvConfig::default()
    })
    .unwrap();
    let plan = moc.begin_episode(0, &target(1)).unwrap();
    let mut states = vec![env.reset(0, &plan.task).unwrap()];
    let mut f = vec![];
    loop {
        let s = states.last().unwrap().clone();
        let out = agent.act(&s, &plan.context, false);
        let st = env.step(&out.actions).unwrap();
        f.push(moc.shaping(0, &s, &st.obs, st.terminated).unwrap());
        states.push(st.obs.clone());
        if st.done() {
            return (states, f, st.terminated);
        }
    }
}

/// `Phi(s)` as the rollout's `F` has it, without `Shaping::potential`: in the potential form
/// `F(s, s', terminated) = gamma * 0 - Phi(s)` (`Phi(terminal) = 0`).
fn potential_of_f(moc: &mut MocCurriculum, s: &[f32]) -> f32 {
    -moc.shaping(0, s, s, true).unwrap()
}

/// Catches a non-potential-based default (e.g. the old always-positive sigmoid bonus), a
/// potential that is not bounded by `w`, and a `potential()` that is not the `Phi` of `F`:
/// discounted F telescopes to `gamma^T Phi(s_T) - Phi(s_0)` (`Phi(terminal) = 0`) and each F
/// is `gamma Phi(s') - Phi(s)`, `Phi` read off `F` at a terminal step.
#[test]
fn potential_shaping_telescopes_over_an_episode() {
    let mut ends = vec![];
    for (episode_length, gain) in [(15, 0.3), (40, 5.0)] {
        let mut moc = moc(modules(&[serde_json::json!({"type": "reward-shaping"})]));
        let (states, f, terminated) = episode(&mut moc, episode_length, gain, 0.1);
        ends.push(terminated);
        let phi: Vec<f32> = states.iter().map(|s| potential_of_f(&mut moc, s)).collect();
        let t = f.len();
        let discounted: f64 = f
            .iter()
            .enumerate()
            .map(|(k, f)| GAMMA.powi(k as i32) as f64 * *f as f64)
            .sum();
        let end = if terminated { 0.0 } else { phi[t] };
        let want = GAMMA.powi(t as i32) as f64 * end as f64 - phi[0] as f64;
        assert!(
            (discounted - want).abs() < 1e-5,
            "sum {discounted} vs {want} (T = {t})"
        );
        for k in 0..t {
            let next = if terminated && k + 1 == t {
                0.0
            } else {
                phi[k + 1]
            };
            assert!((f[k] - (GAMMA * next - phi[k])).abs() < 1e-6, "step {k}");
        }
        assert!(f.iter().any(|f| *f < 0.0) || f.iter().any(|f| *f > 0.0));
        let bound = moc.shaping_settings().unwrap().weight;
        assert!(phi.iter().all(|p| p.abs() < bound), "Phi is bounded by w");
        for (s, p) in states.iter().zip(&phi) {
            let reported = moc.potential(0, s).unwrap().unwrap();
            assert!(
                (reported - p).abs() < 1e-6,
                "potential() {reported} vs F's {p}"
            );
        }
    }
    assert_eq!(
        ends,
        [false, true],
        "one truncated and one terminated episode"
    );
}

/// Catches a sign error in F: with `gamma = 1`, F is positive exactly where Phi (read off F at
/// a terminal step) rises.
#[test]
fn potential_shaping_follows_the_sign_of_the_potentials_change() {
    moc_plugins::link();
    let mut moc = MocCurriculum::new(
        modules(&[serde_json::json!({"type": "reward-shaping"})]),
        &init(1.0, 0.0),
    )
    .unwrap();
    let (states, f, terminated) = episode(&mut moc, 30, 0.0, 1.0);
    let phi: Vec<f32> = states.iter().map(|s| potential_of_f(&mut moc, s)).collect();
    let mut both = (false, false);
    for k in 0..f.len() {
        if terminated && k + 1 == f.len() {
            continue;
        }
        let d = phi[k + 1] - phi[k];
        assert_eq!(f[k] > 0.0, d > 0.0, "step {k}: F {} vs change {d}", f[k]);
        both = (both.0 || d > 0.0, both.1 || d < 0.0);
    }
    assert!(
        both.0 && both.1,
        "the episode has rising and falling potential"
    );
}

/// Catches a paper form that is not the paper's text, `F = w sigmoid(mu phi(s') - phi(s))`
/// (`mu` on the wrong side, no sigmoid, no weight): `phi` is read off `F(s, s) = w sigmoid((mu
/// - 1) phi(s))`, not from `Shaping::potential`, and predicts F on every step.
#[test]
fn paper_shaping_is_the_papers_normalised_term() {
    let (w, mu) = (0.5f32, 0.8f32);
    let mut moc = moc(MocConfig {
        shaping: ShapingConfig {
            form: ShapingForm::Paper,
            weight: w,
        },
        ..modules(&[serde_json::json!({"type": "reward-shaping", "mu": mu})])
    });
    let (states, f, _) = episode(&mut moc, 20, 0.0, 1.0);
    let phi: Vec<f32> = states
        .iter()
        .map(|s| {
            let same = moc.shaping(0, s, s, false).unwrap() as f64 / w as f64;
            ((same / (1.0 - same)).ln() / (mu as f64 - 1.0)) as f32
        })
        .collect();
    assert!(phi.iter().any(|p| p.abs() > 0.05), "phi varies: {phi:?}");
    for k in 0..f.len() {
        let want = w / (1.0 + (-(mu * phi[k + 1] - phi[k])).exp());
        assert!(
            (f[k] - want).abs() < 1e-5 && (0.0..=w).contains(&f[k]),
            "step {k}: F {} vs {want}",
            f[k]
        );
    }
}

/// Catches a float path that drifts from the tensor path (the outer step would then train a
/// different F than the episodes ran under), also for a potential that squashes its output.
#[test]
fn the_outer_step_recomputes_exactly_the_f_the_rollout_stored() {
    for potential in [
        serde_json::json!({"type": "reward-shaping"}),
        probe("test/tanh-potential", "state", "tanh-potential", 1),
    ] {
        for form in [ShapingForm::Potential, ShapingForm::Paper] {
            let mut moc = moc(MocConfig {
                shaping: ShapingConfig { form, weight: 0.5 },
                ..modules(&[serde_json::json!({"type": "subgoal"}), potential.clone()])
            });
            let mut agent = agent(moc.context_dim());
            let rollout = inner_loop(&mut moc, &mut agent, 25);
            let idx = moc.eligible_transitions(&rollout).unwrap();
            let again = moc.recomputed_shaping(&rollout, &idx).unwrap();
            for (j, &i) in idx.iter().enumerate() {
                assert!(
                    (again[j] - rollout.shaping[i]).abs() < 1e-5,
                    "{potential} {form:?} row {i}: {} vs {}",
                    again[j],
                    rollout.shaping[i]
                );
            }
            assert!(rollout.shaping.iter().any(|f| *f != 0.0));
        }
    }
}

// --- inside the real trainer: a recording agent and a recording wrapper around `moc` -----

type ShapingCall = (usize, Vec<f32>, Vec<f32>, bool, f32);

static SHAPING_CALLS: Mutex<Vec<ShapingCall>> = Mutex::new(Vec::new());
static LEARNED_FROM: Mutex<Vec<Rollout>> = Mutex::new(Vec::new());
static RECOMPUTED_GAP: Mutex<Vec<(usize, f32)>> = Mutex::new(Vec::new());

/// `moc` itself, built from `inner`, recording what its `shaping` returned and how far the
/// outer step's recomputed F is from the rollout's.
#[derive(Debug, Clone, Default, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
struct RecordingMocConfig {
    inner: MocConfig,
}

struct RecordingMoc(MocCurriculum);

impl Curriculum for RecordingMoc {
    fn context_dim(&self) -> usize {
        self.0.context_dim()
    }
    fn begin_episode(&mut self, e: usize, target: &TaskSpec) -> moc_api::Result<EpisodePlan> {
        self.0.begin_episode(e, target)
    }
    fn shaping(&mut self, e: usize, s: &[f32], n: &[f32], d: bool) -> moc_api::Result<f32> {
        let f = self.0.shaping(e, s, n, d)?;
        SHAPING_CALLS
            .lock()
            .unwrap()
            .push((e, s.to_vec(), n.to_vec(), d, f));
        Ok(f)
    }
    fn evaluation_context(&self, task: &TaskSpec) -> Vec<f32> {
        self.0.evaluation_context(task)
    }
    fn end_episode(&mut self, e: usize, plan: &EpisodePlan, outcome: &EpisodeOutcome) {
        self.0.end_episode(e, plan, outcome)
    }
    fn task_rejected(&mut self, e: usize, plan: &EpisodePlan, reason: &MocError) {
        self.0.task_rejected(e, plan, reason)
    }
    fn after_learn(
        &mut self,
        agent: &mut dyn Agent,
        rollout: &Rollout,
    ) -> moc_api::Result<LearnStats> {
        let idx = self.0.eligible_transitions(rollout)?;
        let again = self.0.recomputed_shaping(rollout, &idx)?;
        let gap = idx
            .iter()
            .zip(&again)
            .map(|(&i, f)| (f - rollout.shaping[i]).abs())
            .fold(0.0f32, f32::max);
        RECOMPUTED_GAP.lock().unwrap().push((idx.len(), gap));
        self.0.after_learn(agent, rollout)
    }
    fn save(&self) -> moc_api::Result<serde_json::Value> {
        self.0.save()
    }
    fn load(&mut self, state: serde_json::Value) -> moc_api::Result<()> {
        self.0.load(state)
    }
}

#[typetag::serde(name = "test/recording-moc")]
impl CurriculumConfig for RecordingMocConfig {
    fn build(&self, init: &CurriculumInit) -> moc_api::Result<Box<dyn Curriculum>> {
        Ok(Box::new(RecordingMoc(MocCurriculum::new(
            self.inner.clone(),
            init,
        )?)))
    }
}

moc_api::register_plugin!(
    Curriculum,
    "test/recording-moc",
    RecordingMocConfig,
    "test: moc, recorded"
);

/// The fake agent, recording every rollout it learns from.
#[derive(Debug, Clone, Default, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
struct RecordingAgentConfig {}

struct RecordingAgent(FakeAgent);

impl Agent for RecordingAgent {
    fn act(&mut self, obs: &[f32], context: &[f32], deterministic: bool) -> ActOutput {
        self.0.act(obs, context, deterministic)
    }
    fn values(&mut self, obs: &[f32], context: &[f32]) -> Vec<f32> {
        self.0.values(obs, context)
    }
    fn rollout_steps(&self) -> usize {
        self.0.rollout_steps()
    }
    fn learn(&mut self, rollout: &Rollout) -> moc_api::Result<LearnStats> {
        LEARNED_FROM.lock().unwrap().push(rollout.clone());
        self.0.learn(rollout)
    }
    fn critic(&self) -> Option<&dyn Critic> {
        self.0.critic()
    }
    fn save(&self) -> moc_api::Result<Vec<u8>> {
        self.0.save()
    }
    fn load(&mut self, bytes: &[u8]) -> moc_api::Result<()> {
        self.0.load(bytes)
    }
}

#[typetag::serde(name = "test/recording-agent")]
impl AgentConfig for RecordingAgentConfig {
    fn build(&self, init: &AgentInit) -> moc_api::Result<Box<dyn Agent>> {
        Ok(Box::new(RecordingAgent(FakeAgent::new(
            FakeAgentConfig::default(),
            init.clone(),
        ))))
    }
    fn set(&mut self, key: &str, _value: &str) -> moc_api::Result<()> {
        Err(MocError::invalid(format!(
            "--set {key}: unknown key (valid: none)"
        )))
    }
}

moc_api::register_plugin!(
    Agent,
    "test/recording-agent",
    RecordingAgentConfig,
    "test: recorded fake agent"
);

/// Catches a trainer that learns from the env reward alone, adds F twice, or stores another
/// F than the curriculum computed; and an outer step that trains another F than the rollout's.
#[test]
fn inside_the_trainer_the_agent_learns_from_env_reward_plus_f_step_by_step() {
    moc_plugins::link();
    let spec = moc_host::train::RunSpec {
        env: serde_json::json!({"type": "testkit/fake-env"}),
        agent: serde_json::json!({"type": "test/recording-agent"}),
        curriculum: Some(serde_json::json!({"type": "test/recording-moc"})),
        teacher: None,
        budget: 400,
        seed: 3,
        n_envs: N_ENVS,
        env_threads: 1,
        eval_every: 0,
        eval_episodes: 0,
        checkpoint_every: 0,
        run_id: String::new(),
    };
    moc_host::train::train(&spec, None, &mut moc_host::train::NoObserver).unwrap();
    let calls = SHAPING_CALLS.lock().unwrap();
    let rollouts = LEARNED_FROM.lock().unwrap();
    let rows: usize = rollouts.iter().map(|r| r.len()).sum();
    assert!(
        rows >= 400 && calls.len() == rows,
        "{} shaping calls, {rows} rows",
        calls.len()
    );
    let mut j = 0;
    for r in rollouts.iter() {
        for i in 0..r.len() {
            let (e, s, n, d, f) = &calls[j];
            j += 1;
            assert_eq!(*e, i % r.n_envs);
            assert_eq!(
                (&r.obs[i * 4..(i + 1) * 4], &r.next_obs[i * 4..(i + 1) * 4]),
                (&s[..], &n[..])
            );
            assert_eq!(r.terminated[i], *d);
            // The fake env's reward, from the next observation [position, goal].
            let dist = (0..2)
                .map(|k| (n[k] - n[2 + k]) * (n[k] - n[2 + k]))
                .sum::<f32>()
                .sqrt();
            assert_eq!(r.shaping[i], *f, "row {i}: stored F");
            assert_eq!(r.rewards[i], -dist + f, "row {i}: reward = env reward + F");
        }
    }
    assert!(
        calls.iter().filter(|c| c.4 != 0.0).count() > rows / 2,
        "F is not inert"
    );
    let gaps = RECOMPUTED_GAP.lock().unwrap();
    assert_eq!(gaps.len(), rollouts.len());
    assert!(
        gaps.iter().all(|(n, gap)| *n > 0 && *gap < 1e-5),
        "{gaps:?}"
    );
}

// ---------------------------------------------------------------------------------------
// Item 3: the soft Bellman target matches the agent
// ---------------------------------------------------------------------------------------

/// `Q = q`, `log pi = logp` everywhere: the exact soft value of a constant reward `r` when
/// `q = (r - gamma alpha logp) / (1 - gamma)`.
struct ConstCritic {
    q: f32,
    logp: f32,
    act_dim: usize,
}

impl Critic for ConstCritic {
    fn q_value(&self, obs: Tensor<2>, _a: Tensor<2>, _c: Tensor<2>) -> Tensor<1> {
        Tensor::zeros([obs.dims()[0]], &obs.device()) + self.q
    }
    fn sample_action(&self, obs: Tensor<2>, _c: Tensor<2>, _seed: u64) -> (Tensor<2>, Tensor<1>) {
        let b = obs.dims()[0];
        (
            Tensor::zeros([b, self.act_dim], &obs.device()),
            Tensor::zeros([b], &obs.device()) + self.logp,
        )
    }
    fn value(&self, obs: Tensor<2>, _c: Tensor<2>) -> Tensor<1> {
        Tensor::zeros([obs.dims()[0]], &obs.device()) + self.q
    }
    fn log_prob(&self, obs: Tensor<2>, _c: Tensor<2>, _a: Tensor<2>) -> Tensor<1> {
        Tensor::zeros([obs.dims()[0]], &obs.device()) + self.logp
    }
}

struct CriticOnly(ConstCritic);

impl Agent for CriticOnly {
    fn act(&mut self, _: &[f32], _: &[f32], _: bool) -> ActOutput {
        unreachable!()
    }
    fn values(&mut self, _: &[f32], _: &[f32]) -> Vec<f32> {
        unreachable!()
    }
    fn rollout_steps(&self) -> usize {
        1
    }
    fn learn(&mut self, _: &Rollout) -> moc_api::Result<LearnStats> {
        unreachable!()
    }
    fn critic(&self) -> Option<&dyn Critic> {
        Some(&self.0)
    }
    fn save(&self) -> moc_api::Result<Vec<u8>> {
        Ok(vec![])
    }
    fn load(&mut self, _: &[u8]) -> moc_api::Result<()> {
        Ok(())
    }
}

/// Catches an entropy weight that does not follow the agent (the old default 1): with a
/// critic that is exactly the agent's soft Q, the Bellman error of the target is zero.
#[test]
fn with_a_perfect_critic_the_bellman_error_of_the_target_is_zero() {
    moc_plugins::link();
    let (r, logp) = (0.3f32, -1.7f32);
    for (entropy_coef, objective, perfect) in [
        (0.0, serde_json::json!({"type": "bellman"}), true),
        (0.05, serde_json::json!({"type": "bellman"}), true),
        // The paper's weight 1 against an agent with ent_coef 0.05: a constant shift.
        (
            0.05,
            serde_json::json!({"type": "bellman", "entropy_weight": 1.0}),
            false,
        ),
    ] {
        let mut moc = MocCurriculum::new(
            MocConfig {
                objective,
                ..modules(&[serde_json::json!({"type": "subgoal"})])
            },
            &init(GAMMA, entropy_coef),
        )
        .unwrap();
        assert_eq!(moc.entropy_coef(), entropy_coef);
        let plans: Vec<EpisodePlan> = (0..N_ENVS)
            .map(|e| moc.begin_episode(e, &target(e as u64)).unwrap())
            .collect();
        let n = 6 * N_ENVS;
        let mut ro = Rollout::with_capacity(N_ENVS, 6, 4, 2, moc.context_dim());
        for i in 0..n {
            let p = &plans[i % N_ENVS];
            ro.obs.extend([0.1 * i as f32, 0.2, -0.3, 0.4]);
            ro.next_obs.extend([0.1 * i as f32 + 0.05, 0.2, -0.3, 0.4]);
            ro.contexts.extend(&p.context);
            ro.actions.extend([0.5, -0.5]);
            ro.log_probs.push(logp);
            ro.values.push(0.0);
            ro.rewards.push(r);
            ro.shaping.push(0.0);
            ro.tags.push(p.tag);
            ro.terminated.push(false);
            ro.truncated.push(false);
            ro.truncation_values.push(0.0);
        }
        ro.n_steps = 6;
        ro.last_values = vec![0.0; N_ENVS];
        let q = (r - GAMMA * entropy_coef * logp) / (1.0 - GAMMA);
        let agent = CriticOnly(ConstCritic {
            q,
            logp,
            act_dim: 2,
        });
        let idx = moc.eligible_transitions(&ro).unwrap();
        assert_eq!(idx.len(), n);
        let loss = moc.outer_loss(&agent, &ro, &idx, 0).unwrap();
        if perfect {
            assert!(
                loss < 1e-8 * q * q,
                "ent_coef {entropy_coef}: Bellman error {loss}"
            );
        } else {
            assert!(loss > 1e-2, "a mismatched weight shows: {loss}");
        }
    }
}

// ---------------------------------------------------------------------------------------
// Item 4: Algorithm 1 step 1, the target task conditions the Hyper-RNN
// ---------------------------------------------------------------------------------------

/// Catches a target that never reaches the Hyper-RNN: the same state with another target
/// gives another subgoal; without conditioning the subgoal ignores it.
#[test]
fn the_target_task_conditions_the_generated_subgoal() {
    let first_goal = |condition: bool, target: &TaskSpec| {
        let mut m = moc(MocConfig {
            condition_on_target: condition,
            exploration_noise: 0.0,
            ..modules(&[serde_json::json!({"type": "subgoal"})])
        });
        assert_eq!(m.input_width(), 4 + if condition { 4 } else { 0 } + 1);
        m.begin_episode(0, target).unwrap();
        m.current_goal(0).unwrap()
    };
    let (a, b) = (target(1), target(2));
    assert_ne!(a, b);
    assert_eq!(first_goal(true, &a), first_goal(true, &a), "deterministic");
    assert_ne!(
        first_goal(true, &a),
        first_goal(true, &b),
        "the target reaches I"
    );
    assert_eq!(
        first_goal(false, &a),
        first_goal(false, &b),
        "unconditioned ablation"
    );
    // A target without the parts the env can set is refused, not encoded as zeros.
    let mut m = moc(MocConfig::default());
    let err = m
        .begin_episode(0, &TaskSpec::default())
        .unwrap_err()
        .to_string();
    assert!(err.contains("target task has no goal"), "{err}");
}

/// Catches parts no module sets that ignore the target (Algorithm 1 step 1): without a goal
/// module the episode pursues the target's goal.
#[test]
fn parts_no_module_sets_come_from_the_target_task() {
    let mut m = moc(modules(&[serde_json::json!({"type": "initial-state"})]));
    let t = target(5);
    let plan = m.begin_episode(0, &t).unwrap();
    assert_eq!(plan.task.goal, t.goal);
    assert_ne!(
        plan.task.initial_state, t.initial_state,
        "the module sets the start"
    );
}

// ---------------------------------------------------------------------------------------
// Item 5: module combinations are checked when the curriculum is built
// ---------------------------------------------------------------------------------------

/// Catches combinations read wrong silently or failing late: each is a one-line error at
/// build time naming the module.
#[test]
fn module_combinations_are_checked_when_the_curriculum_is_built() {
    let subgoal = serde_json::json!({"type": "subgoal"});
    let shaping = serde_json::json!({"type": "reward-shaping"});
    let memory = serde_json::json!({"type": "abstract-memory"});
    let cases: Vec<(Vec<serde_json::Value>, &str)> = vec![
        (
            vec![subgoal.clone(), probe("test/goal2", "final", "goal", 2)],
            "moc.modules[1] (test/goal2): a second goal module (moc.modules[0] (subgoal)",
        ),
        (
            vec![shaping.clone(), probe("test/phi2", "state", "potential", 1)],
            "moc.modules[1] (test/phi2): a second potential module",
        ),
        (
            vec![memory.clone(), probe("test/mem2", "final", "memory", 4)],
            "moc.modules[1] (test/mem2): a second memory module",
        ),
        (
            vec![probe("test/wide", "state", "potential", 2)],
            "moc.modules[0] (test/wide): a potential has exactly one output, this module declares 2",
        ),
        (
            vec![probe("test/state-ctx", "state", "context", 3)],
            "moc.modules[0] (test/state-ctx): a module reading every state (input = state) can only emit a potential",
        ),
        (
            vec![probe("test/final-phi", "final", "potential", 1)],
            "moc.modules[0] (test/final-phi): a potential must read every state",
        ),
        (
            vec![probe("test/squared", "state", "squared-potential", 1)],
            "moc.modules[0] (test/squared): the potential's phi must be y, tanh(y) or sigmoid(y)",
        ),
        (
            vec![subgoal.clone(), subgoal.clone()],
            "role `subgoal` appears twice",
        ),
        (
            vec![serde_json::json!({"type": "no-such-module"})],
            "moc.modules[0]",
        ),
    ];
    for (specs, want) in cases {
        let err = build_error(modules(&specs));
        assert!(err.contains(want), "{specs:?}: {err}");
        assert!(!err.contains('\n'), "one line: {err}");
    }
    let err = build_error(MocConfig {
        random_goal: true,
        ..modules(&[subgoal])
    });
    assert!(
        err.contains("moc.random_goal: moc.modules[0] (subgoal) already sets it"),
        "{err}"
    );
    // A potential from any origin is accepted when it reads every state: here one whose phi
    // is tanh(y) (as a native module's squash gives), beside a built-in subgoal.
    let m = moc(modules(&[
        serde_json::json!({"type": "subgoal"}),
        probe("test/tanh-phi", "state", "tanh-potential", 1),
    ]));
    assert_eq!(
        m.context_dim(),
        2,
        "a potential adds nothing to the context"
    );
}

// ---------------------------------------------------------------------------------------
// Item 7: no silent fallbacks
// ---------------------------------------------------------------------------------------

/// Catches fallbacks: `hidden = 0` used as 1, a wrong-length final observation or context
/// used as zeros, an effect of another kind than at build time used anyway, a checkpoint with a
/// missing counter restored as 0.
#[test]
fn bad_values_are_errors_not_fallbacks() {
    for (config, want) in [
        (
            MocConfig {
                hidden: 0,
                ..MocConfig::default()
            },
            "moc.hidden: must be a positive integer, got 0",
        ),
        (
            MocConfig {
                outer_steps: 0,
                ..MocConfig::default()
            },
            "moc.outer_steps",
        ),
        (
            modules(&[serde_json::json!({"type": "subgoal", "hidden": 0})]),
            "subgoal.hidden: must be a positive integer",
        ),
        (
            modules(&[serde_json::json!({"type": "initial-state", "hidden": 0})]),
            "initial-state.hidden",
        ),
        (
            modules(&[serde_json::json!({"type": "reward-shaping", "hidden": 0})]),
            "reward-shaping.hidden",
        ),
        (
            MocConfig {
                exploration_noise: -0.1,
                ..MocConfig::default()
            },
            "moc.exploration_noise",
        ),
    ] {
        let err = build_error(config);
        assert!(err.contains(want), "{err}");
    }
    // A final observation of the wrong length is reported by the next call that can.
    let mut m = moc(MocConfig::default());
    let plan = m.begin_episode(0, &target(0)).unwrap();
    let outcome = EpisodeOutcome {
        episode_return: 0.0,
        fractional_success: 0.0,
        success: false,
        length: 3,
        final_obs: vec![0.0; 3],
        achieved_goal: vec![],
    };
    m.end_episode(0, &plan, &outcome);
    let err = m.begin_episode(0, &target(0)).unwrap_err().to_string();
    assert!(
        err.contains("final observation of env copy 0 has 3 values"),
        "{err}"
    );
    // A module whose effect at run time is another kind than at build time.
    for (effect, want) in [
        (
            "fickle-context",
            "built as a goal (Goal(2)), now returns a context",
        ),
        (
            "fickle-potential",
            "unexpected effect: a potential from a per-episode module",
        ),
    ] {
        let mut m = moc(modules(&[probe("test/fickle", "final", effect, 2)]));
        let err = m.begin_episode(0, &target(0)).unwrap_err().to_string();
        assert!(
            err.contains("moc.modules[0] (test/fickle)") && err.contains(want),
            "{effect}: {err}"
        );
    }
    // A rollout whose contexts have another width than the curriculum's.
    let mut m = moc(MocConfig::default());
    let mut agent = agent(m.context_dim());
    let mut rollout = inner_loop(&mut m, &mut agent, 5);
    rollout.context_dim -= 1;
    let err = m.after_learn(&mut agent, &rollout).unwrap_err().to_string();
    assert!(err.contains("contexts of"), "{err}");
    // A checkpoint without its id counter.
    let mut m = moc(MocConfig::default());
    let mut state = m.save().unwrap();
    state.as_object_mut().unwrap().remove("next_tag");
    let err = m.load(state).unwrap_err().to_string();
    assert!(
        err.contains("moc checkpoint") && err.contains("next_tag"),
        "{err}"
    );
}

/// Catches hidden noise: with `exploration_noise = 0` every plan carries exactly the
/// generated goal and start; after rejections only the named `rejection_noise` moves them
/// (with it 0, nothing does).
#[test]
fn zero_exploration_noise_gives_exactly_the_deterministic_curricula() {
    let mut m = moc(MocConfig {
        exploration_noise: 0.0,
        ..MocConfig::default()
    });
    let first = m.begin_episode(0, &target(0)).unwrap();
    assert_eq!(first.task.goal, m.current_goal(0));
    assert_eq!(first.context, m.current_context(0).unwrap());
    assert_eq!(
        m.begin_episode(0, &target(1)).unwrap(),
        first,
        "no draw, no drift"
    );
    m.task_rejected(0, &first, &MocError::invalid("inside a wall"));
    assert_ne!(
        m.begin_episode(0, &target(2)).unwrap().task.goal,
        first.task.goal
    );
    let mut m = moc(MocConfig {
        exploration_noise: 0.0,
        rejection_noise: 0.0,
        ..MocConfig::default()
    });
    let first = m.begin_episode(0, &target(0)).unwrap();
    let (goal, init) = (
        m.current_goal(0).unwrap(),
        m.current_initial_state(0).unwrap(),
    );
    assert_eq!(first.task.goal.as_ref(), Some(&goal));
    assert_eq!(first.task.initial_state.as_ref(), Some(&init));
    assert_eq!(first.context, m.current_context(0).unwrap());
    let reason = MocError::invalid("inside a wall");
    for k in 0..4 {
        m.task_rejected(0, &first, &reason);
        let again = m.begin_episode(0, &target(10 + k)).unwrap();
        assert_eq!(again, first, "after {} rejections", k + 1);
    }
}

/// Catches noise that lies to the agent: the context carries the noisy goal the env got, and
/// the noisy episodes still train theta_h.
#[test]
fn exploration_noise_moves_the_task_and_the_context_tells_the_agent_the_truth() {
    let mut m = moc(MocConfig {
        exploration_noise: 0.3,
        ..MocConfig::default()
    });
    let goal_space = env_spec().goal.unwrap();
    let plan = m.begin_episode(0, &target(0)).unwrap();
    let goal = plan.task.goal.clone().unwrap();
    assert!(goal_space.contains(&goal));
    assert_ne!(
        goal,
        m.current_goal(0).unwrap(),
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
    let mut agent = agent(m.context_dim());
    let rollout = inner_loop(&mut m, &mut agent, 20);
    let idx = m.eligible_transitions(&rollout).unwrap();
    assert_eq!(
        idx.len(),
        rollout.len(),
        "every transition ran under this outer episode"
    );
    let grads = m.outer_gradients(&agent, &rollout, &idx, 0).unwrap();
    assert!(
        grads
            .iter()
            .flatten()
            .filter(|g| g.iter().any(|x| *x != 0.0))
            .count()
            > 10
    );
}

// ---------------------------------------------------------------------------------------
// Item 8: exact resume (unit level; the `moc run` test with SIGKILL is below)
// ---------------------------------------------------------------------------------------

/// Catches a checkpoint that drops Adam's moments, recurrent states, the memory, the
/// previous add vector, the current curricula or the outer episode's generations: a copy
/// restored mid outer episode continues bit for bit like the original.
#[test]
fn a_checkpoint_mid_outer_episode_continues_bit_for_bit() {
    let config = MocConfig::default();
    let mut a = moc(config.clone());
    let mut agent_a = agent(a.context_dim());
    for _ in 0..2 {
        let rollout = inner_loop(&mut a, &mut agent_a, 15);
        a.after_learn(&mut agent_a, &rollout).unwrap();
    }
    // Mid outer episode: copy 0 has generated, copy 1 not yet.
    a.begin_episode(0, &target(4)).unwrap();
    let (steps, moments) = a.adam_moments();
    assert!(steps == 2 && moments.iter().flatten().any(|m| *m != 0.0));
    let text = serde_json::to_string(&a.save().unwrap()).unwrap();
    let mut b = moc(config);
    b.load(serde_json::from_str(&text).unwrap()).unwrap();
    let mut agent_b = agent(b.context_dim());
    agent_b.load(&agent_a.save().unwrap()).unwrap();
    for _ in 0..2 {
        let ra = inner_loop(&mut a, &mut agent_a, 15);
        let rb = inner_loop(&mut b, &mut agent_b, 15);
        assert!(ra == rb, "same rollouts (plans, contexts, F)");
        let (sa, sb) = (
            a.after_learn(&mut agent_a, &ra).unwrap(),
            b.after_learn(&mut agent_b, &rb).unwrap(),
        );
        assert_eq!(
            sa["moc/outer_loss"].to_bits(),
            sb["moc/outer_loss"].to_bits()
        );
    }
    assert!(a.parameters() == b.parameters() && a.adam_moments() == b.adam_moments());
    assert!(
        (0..N_ENVS)
            .all(|e| a.memory_values(e) == b.memory_values(e)
                && a.hyper_state(e) == b.hyper_state(e))
    );
}

fn metrics_and_visits(dir: &std::path::Path) -> Vec<(String, String, String)> {
    let mut out = vec![];
    for e in std::fs::read_dir(dir.join("runs")).unwrap() {
        let run = e.unwrap().path();
        let metrics: String = std::fs::read_to_string(run.join("metrics.csv"))
            .unwrap()
            .lines()
            .map(|l| l.rsplit_once(',').unwrap().0.to_string() + "\n")
            .collect();
        let visits = std::fs::read_to_string(run.join("visits.jsonl")).unwrap_or_default();
        out.push((
            run.file_name().unwrap().to_string_lossy().into_owned(),
            metrics,
            visits,
        ));
    }
    out.sort();
    out
}

/// Catches any part of MOC's state a resume loses: a `moc run` of MOC with PPO, killed with
/// SIGKILL after its first checkpoint and continued with `--resume`, ends with the metrics and
/// planned goals of an uninterrupted run (uses the built `moc` binary: `cargo build
/// --workspace` first).
#[test]
fn a_moc_run_killed_after_a_checkpoint_resumes_to_the_metrics_of_an_uninterrupted_one() {
    use std::process::Command;
    use std::time::{Duration, Instant};
    let bin = moc_integration_tests::moc_bin();
    assert!(
        bin.exists(),
        "{} missing: cargo build --workspace first",
        bin.display()
    );
    let tmp = tempfile::tempdir().unwrap();
    let manifest = tmp.path().join("m.toml");
    std::fs::write(
        &manifest,
        r#"
name = "moc-resume"
seeds = [0]
budget = 12000
n_envs = 2
eval = { every = 1500, episodes = 3 }
checkpoint_every = 1500
tasks = ["testkit/fake-env"]
agent = { type = "ppo", n_steps = 32, batch_size = 32, n_epochs = 2, net_arch = [16, 16], learning_rate = 1e-3 }

[[methods]]
name = "moc"
curriculum = { type = "moc", outer_lr = 1e-2 }
"#,
    )
    .unwrap();
    let (killed, whole) = (tmp.path().join("killed"), tmp.path().join("whole"));
    let args = |out: &std::path::Path| {
        vec![
            "run".to_string(),
            manifest.display().to_string(),
            "--out".into(),
            out.display().to_string(),
        ]
    };
    let mut child = Command::new(&bin).args(args(&killed)).spawn().unwrap();
    let start = Instant::now();
    let ck = killed
        .join("runs")
        .join("testkit-fake-env__moc__s0")
        .join("checkpoint.json");
    while !ck.exists() {
        assert!(
            start.elapsed() < Duration::from_secs(300),
            "no checkpoint appeared"
        );
        assert!(
            child.try_wait().unwrap().is_none(),
            "finished before the first checkpoint"
        );
        std::thread::sleep(Duration::from_millis(2));
    }
    child.kill().unwrap(); // SIGKILL
    child.wait().unwrap();
    let status =
        std::fs::read_to_string(killed.join("runs/testkit-fake-env__moc__s0/status.json")).unwrap();
    assert!(
        !status.contains("done"),
        "the run finished before the kill: {status}"
    );
    let resumed = Command::new(&bin)
        .args(args(&killed))
        .arg("--resume")
        .status()
        .unwrap();
    assert!(resumed.success());
    assert!(
        Command::new(&bin)
            .args(args(&whole))
            .status()
            .unwrap()
            .success()
    );
    let (k, w) = (metrics_and_visits(&killed), metrics_and_visits(&whole));
    assert_eq!(
        w[0].1.lines().count(),
        1 + 1 + 8,
        "header, the step-0 evaluation and 8 more"
    );
    assert!(
        w[0].1.lines().nth(1).unwrap().starts_with("0,"),
        "{}",
        w[0].1
    );
    assert!(w[0].2.lines().count() > 10, "planned goals recorded");
    assert_eq!(k.len(), w.len());
    for (k, w) in k.iter().zip(&w) {
        assert_eq!((&k.0, &k.1), (&w.0, &w.1), "run and metrics");
        // The visit logs are long: name the first line that differs.
        let first = k.2.lines().zip(w.2.lines()).position(|(a, b)| a != b);
        assert!(
            first.is_none() && k.2.lines().count() == w.2.lines().count(),
            "{}: planned goals differ from line {first:?}",
            k.0
        );
    }
}

// ---------------------------------------------------------------------------------------
// Structure: new modules, ablations, evaluation
// ---------------------------------------------------------------------------------------

/// Catches a module that needs a host edit: a fifth module (registered here) gets its own
/// one-hot slot, context range and head.
#[test]
fn a_fifth_module_gets_its_own_one_hot_slot_without_host_change() {
    let mut config = MocConfig::default();
    config
        .modules
        .push(probe("test/tempo", "final", "context", 3));
    let mut m = moc(config);
    assert_eq!(m.one_hot_width(), 5);
    assert_eq!(m.roles()[4], "test/tempo");
    // goal 2 + initial state 2 + memory 4 + tempo 3.
    assert_eq!(m.context_dim(), 11);
    let plan = m.begin_episode(0, &target(0)).unwrap();
    let tempo = &plan.context[8..];
    assert!(tempo.iter().all(|v| v.abs() < 1.0) && tempo.iter().any(|v| *v != 0.0));
    let mut agent = agent(m.context_dim());
    let rollout = inner_loop(&mut m, &mut agent, 10);
    let idx = m.eligible_transitions(&rollout).unwrap();
    let grads = m.outer_gradients(&agent, &rollout, &idx, 0).unwrap();
    let names = m.parameter_names();
    let head = names
        .iter()
        .position(|(n, _)| n == "head[4].weight")
        .unwrap();
    assert!(grads[head].as_ref().unwrap().iter().any(|g| *g != 0.0));
}

/// Catches an outer batch that takes transitions of another outer episode: rows tagged with a
/// previous outer episode's generation (episodes that began under the old parameters) or with
/// tag 0 (a target after repeated rejections) are left out, every other row is kept.
#[test]
fn the_outer_batch_holds_exactly_the_rows_tagged_with_this_outer_episodes_generations() {
    let mut m = moc(MocConfig::default());
    let mut agent = agent(m.context_dim());
    let old = inner_loop(&mut m, &mut agent, 12);
    assert_eq!(m.eligible_transitions(&old).unwrap().len(), old.len());
    m.after_learn(&mut agent, &old).unwrap();
    assert!(
        m.eligible_transitions(&old).unwrap().is_empty(),
        "the previous outer episode's rows after its outer step"
    );
    let mut now = inner_loop(&mut m, &mut agent, 12);
    assert!(now.tags.iter().all(|t| !old.tags.contains(t)), "fresh ids");
    for i in (0..now.len()).step_by(3) {
        now.tags[i] = if i % 2 == 0 { old.tags[i] } else { 0 };
    }
    let want: Vec<usize> = (0..now.len()).filter(|i| i % 3 != 0).collect();
    assert_eq!(m.eligible_transitions(&now).unwrap(), want);
}

/// Catches an ablation that still uses the Hyper-RNN.
#[test]
fn independent_curricula_ablation_trains_its_own_base_rnn_parameters() {
    let mut m = moc(MocConfig {
        hyper_rnn: false,
        ..modules(&[
            serde_json::json!({"type": "subgoal"}),
            serde_json::json!({"type": "initial-state"}),
        ])
    });
    let names: Vec<String> = m.parameter_names().into_iter().map(|(n, _)| n).collect();
    assert_eq!(
        names,
        ["theta[0]", "theta[1]"],
        "one theta_b per module, no Hyper-RNN"
    );
    let before = m.parameters();
    let mut agent = agent(m.context_dim());
    let rollout = inner_loop(&mut m, &mut agent, 20);
    m.after_learn(&mut agent, &rollout).unwrap();
    assert_ne!(m.parameters()[0], before[0]);
}

/// Counts the updates whose stats carry MOC's outer loss.
struct OuterSteps(usize);

impl moc_host::train::TrainObserver for OuterSteps {
    fn on_update(&mut self, _env_steps: u64, stats: &moc_api::LearnStats) {
        if stats.contains_key("curriculum/moc/outer_loss") {
            self.0 += 1;
        }
    }
    fn show_progress(&self) -> bool {
        false
    }
}

/// Catches a manifest entry that does not build or never reaches the outer step: every entry
/// of the ablations manifest, memory pre-training included, runs a few outer episodes.
#[test]
fn every_ablation_runs_a_few_outer_episodes_on_point_maze_from_the_manifest() {
    moc_plugins::link();
    let docs = std::path::Path::new(env!("CARGO_MANIFEST_DIR")).join("../docs/manifests");
    let tmp = tempfile::tempdir().unwrap();
    let dir = format!("{}/", tmp.path().display());
    let saved = tmp.path().join("memory.point-maze__pretrain__s0.json");
    let tiny = |name: &str| {
        std::fs::read_to_string(docs.join(name))
            .unwrap()
            .replace("seeds = 3", "seeds = 1")
            .replace("budget = 200000", "budget = 768")
            .replace("budget = 100000", "budget = 768")
            .replace(
                "n_steps = 512, batch_size = 256",
                "n_steps = 64, batch_size = 128",
            )
            .replace("runs/memory-pretraining/", &dir)
    };
    let mut ran = vec![];
    // Stage 1 (pre-training) first: stage 2's entry starts from the file it writes.
    for name in [
        "memory-pretraining.toml",
        "memory-pretrained.toml",
        "ablations.toml",
    ] {
        // Stage 2 validates (its learners built) once stage 1 has written its file.
        moc_host::runner::prepare(name, &tiny(name), &docs).unwrap_or_else(|e| panic!("{e}"));
        let manifest = moc_host::runner::manifest::parse(name, &tiny(name), &docs)
            .unwrap_or_else(|e| panic!("{e}"));
        for plan in &manifest.expand().runs {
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
                assert!(seen.0 > 0, "{}: no outer step", plan.method);
            }
            ran.push(plan.method.clone());
        }
    }
    assert!(saved.exists(), "stage 1 wrote {}", saved.display());
    // The paper's method names, as docs/manifests/paper-claims.toml uses them.
    for want in [
        "pretrain",
        "moc",
        "moc-paper",
        "memory-minus",
        "memory-hyper-minus",
        "goal-plus",
        "rand-init",
        "fix-init",
        "random",
        "moc-pretrained-memory",
        "ppo",
    ] {
        assert!(ran.iter().any(|m| m == want), "{want} in {ran:?}");
    }
    assert_eq!(ran.len(), 1 + 2 + 16, "every entry");
}

/// Catches a claim about a method no manifest entry defines (the paper's sweep is built from
/// the ablations manifest's entries): every `method` and `than` of
/// docs/manifests/paper-claims.toml names an entry of docs/manifests/ablations.toml.
#[test]
fn every_method_of_the_paper_claims_is_an_entry_of_the_ablations_manifest() {
    let docs = std::path::Path::new(env!("CARGO_MANIFEST_DIR")).join("../docs/manifests");
    let read = |name: &str| -> toml::Value {
        toml::from_str(&std::fs::read_to_string(docs.join(name)).unwrap()).unwrap()
    };
    let entries: Vec<String> = read("ablations.toml")["methods"]
        .as_array()
        .unwrap()
        .iter()
        .map(|m| m["name"].as_str().unwrap().to_string())
        .collect();
    let mut named = vec![];
    for claim in read("paper-claims.toml")["claims"].as_array().unwrap() {
        named.push(claim["method"].as_str().unwrap().to_string());
        if let Some(than) = claim.get("than") {
            named.extend(
                than.as_array()
                    .unwrap()
                    .iter()
                    .map(|t| t.as_str().unwrap().into()),
            );
        }
    }
    for want in [
        "moc",
        "memory-minus",
        "memory-hyper-minus",
        "goal-plus",
        "rand-init",
        "fix-init",
    ] {
        assert!(named.iter().any(|n| n == want), "the claims name {want}");
    }
    for name in &named {
        assert!(
            entries.contains(name),
            "claimed method `{name}` not in ablations.toml: {entries:?}"
        );
    }
}

/// Catches an evaluation context that keeps a training subgoal.
#[test]
fn evaluation_context_carries_the_evaluation_task_goal() {
    let mut m = moc(MocConfig::default());
    m.begin_episode(0, &target(0)).unwrap();
    let task = TaskSpec {
        initial_state: Some(vec![0.1, 0.2]),
        goal: Some(vec![-0.3, 0.4]),
    };
    let c = m.evaluation_context(&task);
    assert_eq!(c.len(), m.context_dim());
    assert_eq!(&c[..4], &[-0.3, 0.4, 0.1, 0.2], "goal then initial state");
    assert_eq!(
        &c[4..],
        &m.current_context(0).unwrap()[4..],
        "memory read as now"
    );
}

/// Records the curriculum's statistics of every update.
struct StatsLog(Vec<(u64, moc_api::LearnStats)>);

impl moc_host::train::TrainObserver for StatsLog {
    fn on_update(&mut self, env_steps: u64, stats: &moc_api::LearnStats) {
        self.0.push((env_steps, stats.clone()));
    }
    fn show_progress(&self) -> bool {
        false
    }
}

/// A measurement (docs/moc.md), run with
/// `cargo test --workspace --test moc -- --ignored --nocapture`: on the quickstart's point
/// maze, the potential trained by the Bellman error of Q learns to cancel the sparse success
/// reward (F at the success step near -1), which is why MOC with its reward curriculum loses to
/// plain PPO there.
#[test]
#[ignore]
fn measured_the_bellman_trained_potential_cancels_the_success_reward_on_point_maze() {
    moc_plugins::link();
    let mut results = vec![];
    for modules in [
        serde_json::json!([{"type": "reward-shaping"}]),
        serde_json::json!([{"type": "subgoal"}, {"type": "initial-state"}, {"type": "reward-shaping"}, {"type": "abstract-memory"}]),
    ] {
        let spec = moc_host::train::RunSpec {
            env: serde_json::json!({"type": "point-maze"}),
            agent: serde_json::json!({"type": "ppo", "n_steps": 500}),
            curriculum: Some(serde_json::json!({"type": "moc", "modules": modules})),
            teacher: None,
            budget: 30_000,
            seed: 0,
            n_envs: 4,
            env_threads: 1,
            eval_every: 0,
            eval_episodes: 0,
            checkpoint_every: 0,
            run_id: String::new(),
        };
        let mut log = StatsLog(vec![]);
        moc_host::train::train(&spec, None, &mut log).unwrap();
        println!("modules {modules}");
        println!("env_steps success_rate F_mean F_at_success env_reward_at_success");
        let get = |s: &moc_api::LearnStats, k: &str| s.get(k).copied().unwrap_or(f64::NAN);
        for (steps, s) in log.0.iter().step_by(3) {
            println!(
                "{steps} {:.2} {:.4} {:.3} {:.2}",
                get(s, "success_rate"),
                get(s, "curriculum/moc/shaping_mean"),
                get(s, "curriculum/moc/shaping_at_termination"),
                get(s, "curriculum/moc/env_reward_at_termination"),
            );
        }
        let f_at_success = |part: &[(u64, moc_api::LearnStats)]| {
            let v: Vec<f64> = part
                .iter()
                .filter_map(|(_, s)| s.get("curriculum/moc/shaping_at_termination").copied())
                .collect();
            v.iter().sum::<f64>() / v.len() as f64
        };
        let n = log.0.len();
        let (early, late) = (
            f_at_success(&log.0[..n / 4]),
            f_at_success(&log.0[3 * n / 4..]),
        );
        println!("mean F at success: first quarter {early:.3}, last quarter {late:.3}");
        results.push((early, late));
    }
    for (early, late) in results {
        assert!(
            late < -0.2 && late < early - 0.1,
            "F at success {early} -> {late}"
        );
    }
}
