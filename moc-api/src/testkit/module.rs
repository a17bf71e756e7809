//! [`check_module`]: the contract of a MOC curriculum module, checked without the host: the
//! test kit generates the Base-RNN's weights itself (seeded, as the Hyper-RNN would), runs the
//! module's effect and differentiates through it.

use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;

use crate::backend::{Tensor, device, tensor1, tensor2, to_vec};
use crate::curriculum::{BaseInput, BaseRnn, CurriculumModule, ModuleEffect};
use crate::env::EnvSpec;
use crate::error::{MocError, Result};

/// Rows of the state batch a [`BaseInput::State`] module is evaluated on.
const STATE_ROWS: usize = 3;

/// Checks `module` on `env`; the error names the module's role and the broken rule. The rules:
///
/// - a non-empty role; a Base-RNN shape whose input is the observation size and whose hidden
///   and output sizes are positive;
/// - the effect of generated weights is well formed: a goal or initial state inside the env's
///   box, of its size; a non-empty context; memory erase in `(0, 1)` and add in `(-1, 1)` of one
///   size; one potential per state row; all finite;
/// - a [`BaseInput::State`] module is a potential and a potential reads the state (a per-step
///   input cannot make a per-episode effect);
/// - the effect is a function of the Base-RNN output (twice the same input, the same effect)
///   and differentiable: a gradient reaches every generated weight of the output layer.
pub fn check_module(module: &dyn CurriculumModule, env: &EnvSpec) -> Result<()> {
    let role = module.role().to_string();
    let fail = |rule: &str, detail: String| {
        Err(MocError::invalid(format!(
            "check_module `{role}`: {rule}: {detail}"
        )))
    };
    if role.is_empty() {
        return fail("role", "the role is empty".into());
    }
    let shape = module.shape(env)?;
    if shape.input != env.observation.dim() || shape.hidden == 0 || shape.output == 0 {
        return fail(
            "shape",
            format!(
                "{shape:?}: input must be the observation size {} and hidden, output positive",
                env.observation.dim()
            ),
        );
    }
    let dev = device();
    let mut rng = ChaCha8Rng::seed_from_u64(17);
    let n = shape.param_count();
    let theta = tensor1(
        (0..n).map(|_| rng.random_range(-0.3f32..=0.3)).collect(),
        &dev,
    )
    .require_grad();
    let base = BaseRnn::new(shape);
    let rows = match module.input() {
        BaseInput::State => STATE_ROWS,
        BaseInput::LastFinalObservation => 1,
    };
    let x: Vec<f32> = (0..rows * shape.input)
        .map(|_| rng.random_range(-1.0f32..=1.0))
        .collect();
    let run = || {
        let h0 = Tensor::zeros([rows, shape.hidden], &dev);
        // One generated theta_b shared by every row (`[1, P]`).
        let (y, _) = base.step(
            theta.clone().unsqueeze_dim::<2>(0),
            tensor2(x.clone(), rows, shape.input, &dev),
            h0,
        );
        module.effect(env, y)
    };
    let effect = run()?;
    let again = run()?;
    let (tensors, problem) = inspect(&effect, env, module.input(), rows);
    if let Some(p) = problem {
        return fail("effect", p);
    }
    let (repeat, _) = inspect(&again, env, module.input(), rows);
    let same = tensors
        .iter()
        .zip(&repeat)
        .all(|(a, b)| to_vec(a.clone()) == to_vec(b.clone()));
    if !same {
        return fail(
            "effect",
            "two evaluations of one Base-RNN output differ".into(),
        );
    }
    let loss = tensors
        .into_iter()
        .map(|t| t.sum())
        .reduce(|a, b| a + b)
        .expect("an effect has a tensor");
    if !loss.is_tracked() {
        return fail(
            "gradient",
            "the effect is not differentiable in the Base-RNN output (detached from y)".into(),
        );
    }
    let grads = loss.backward();
    let Some(g) = theta.grad(&grads) else {
        return fail(
            "gradient",
            "no gradient reaches the generated weights (the effect is detached from y)".into(),
        );
    };
    let g = to_vec(g);
    // The output layer W_o, b_o is the last `hidden * output + output` weights.
    let out_layer = &g[n - (shape.hidden * shape.output + shape.output)..];
    if out_layer.iter().all(|v| *v == 0.0) || g.iter().any(|v| !v.is_finite()) {
        return fail(
            "gradient",
            "the gradient on the output layer is zero or not finite".into(),
        );
    }
    Ok(())
}

/// The effect's tensors, and what is wrong with them (if anything).
fn inspect(
    effect: &ModuleEffect,
    env: &EnvSpec,
    input: BaseInput,
    rows: usize,
) -> (Vec<Tensor<1>>, Option<String>) {
    let finite = |t: &Tensor<1>| to_vec(t.clone()).iter().all(|v| v.is_finite());
    let in_box = |t: &Tensor<1>, space: &Option<crate::BoxSpace>, what: &str| {
        let v = to_vec(t.clone());
        match space {
            None => Some(format!(
                "a {what} effect, but env `{}` has no {what} box",
                env.name
            )),
            Some(s) if !s.contains(&v) => Some(format!(
                "the {what} {v:?} is outside the box [{:?}, {:?}]",
                s.low, s.high
            )),
            _ => None,
        }
    };
    let per_episode = |what: &str| {
        (input == BaseInput::State)
            .then(|| format!("a State-input module cannot make a per-episode {what} effect"))
    };
    match effect {
        ModuleEffect::Goal(t) => (
            vec![t.clone()],
            per_episode("goal").or_else(|| in_box(t, &env.goal, "goal")),
        ),
        ModuleEffect::InitialState(t) => (
            vec![t.clone()],
            per_episode("initial-state").or_else(|| in_box(t, &env.initial_state, "initial_state")),
        ),
        ModuleEffect::Context(t) => {
            let problem = per_episode("context")
                .or_else(|| (t.dims()[0] == 0).then(|| "an empty context".to_string()))
                .or_else(|| (!finite(t)).then(|| "a non-finite context".to_string()));
            (vec![t.clone()], problem)
        }
        ModuleEffect::MemoryWrite { slots, erase, add } => {
            let (e, a) = (to_vec(erase.clone()), to_vec(add.clone()));
            let problem = per_episode("memory")
                .or_else(|| (*slots == 0).then(|| "a memory of 0 slots".to_string()))
                .or_else(|| {
                    (e.len() != a.len() || e.is_empty())
                        .then(|| format!("erase has {} values, add {}", e.len(), a.len()))
                })
                .or_else(|| {
                    (!e.iter().all(|v| *v > 0.0 && *v < 1.0))
                        .then(|| format!("erase {e:?} is not inside (0, 1)"))
                })
                .or_else(|| {
                    (!a.iter().all(|v| *v > -1.0 && *v < 1.0))
                        .then(|| format!("add {a:?} is not inside (-1, 1)"))
                });
            (vec![erase.clone(), add.clone()], problem)
        }
        ModuleEffect::Potential { phi, mu } => {
            let problem = (input != BaseInput::State)
                .then(|| "a potential must read the state (input() = BaseInput::State)".to_string())
                .or_else(|| {
                    (phi.dims()[0] != rows)
                        .then(|| format!("{} potentials for {rows} states", phi.dims()[0]))
                })
                .or_else(|| {
                    (!finite(phi) || !mu.is_finite()).then(|| "a non-finite potential".to_string())
                });
            (vec![phi.clone()], problem)
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::Environment;
    use crate::curriculum::BaseRnnShape;
    use crate::testkit::{FakeEnv, FakeEnvConfig};

    fn env() -> EnvSpec {
        FakeEnv::new(FakeEnvConfig::default())
            .unwrap()
            .spec()
            .clone()
    }

    /// A goal module (tanh into the box) with one fault switchable at a time.
    struct GoalModule {
        fault: Option<&'static str>,
    }

    impl CurriculumModule for GoalModule {
        fn role(&self) -> &str {
            "test-goal"
        }
        fn shape(&self, env: &EnvSpec) -> Result<BaseRnnShape> {
            Ok(BaseRnnShape {
                input: env.observation.dim() + usize::from(self.fault == Some("shape")),
                hidden: 4,
                output: 2,
            })
        }
        fn input(&self) -> BaseInput {
            if self.fault == Some("state-input") {
                BaseInput::State
            } else {
                BaseInput::LastFinalObservation
            }
        }
        fn effect(&self, env: &EnvSpec, y: Tensor<2>) -> Result<ModuleEffect> {
            let row = y.slice(0..1).squeeze_dim::<1>(0);
            let u = match self.fault {
                Some("detached") => Tensor::from_data(row.into_data(), &device()),
                Some("outside") => row.tanh() + 2.5,
                _ => row.tanh(),
            };
            let space = env.goal.as_ref().unwrap();
            Ok(ModuleEffect::Goal(crate::backend::unit_to_box(u, space)))
        }
    }

    #[test]
    fn a_good_module_passes_and_each_fault_is_named() {
        let env = env();
        check_module(&GoalModule { fault: None }, &env).unwrap();
        for (fault, rule) in [
            ("shape", "shape"),
            ("state-input", "per-episode goal"),
            ("detached", "gradient"),
            ("outside", "outside the box"),
        ] {
            let err = check_module(&GoalModule { fault: Some(fault) }, &env)
                .expect_err(fault)
                .to_string();
            assert!(
                err.contains(rule) && err.contains("`test-goal`"),
                "{fault}: {err}"
            );
        }
    }
}
