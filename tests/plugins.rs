//! Foundation: the registry, typetag configs, native plugins and the `moc plugins` CLI.

use std::process::Command;

use moc_api::registry::{PluginKind, typed_config};
use moc_api::{TaskSpec, Teacher, TeacherConfig};
use moc_integration_tests::{moc_bin, plugin_lib};
use serde::{Deserialize, Serialize};

/// A compiled-in plugin defined right here, as a curriculum author would in one new file.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
struct EchoTeacherConfig {
    /// Goal proposed every time.
    goal: Vec<f32>,
    /// Documented default: 3.
    repeats: u32,
}

impl Default for EchoTeacherConfig {
    fn default() -> Self {
        Self {
            goal: vec![0.5],
            repeats: 3,
        }
    }
}

struct EchoTeacher(Vec<f32>);

impl Teacher for EchoTeacher {
    fn propose(&mut self) -> TaskSpec {
        TaskSpec::with_goal(self.0.clone())
    }
    fn observe(&mut self, _: &TaskSpec, _: &moc_api::EpisodeOutcome) {}
    fn save(&self) -> moc_api::Result<serde_json::Value> {
        Ok(serde_json::Value::Null)
    }
    fn load(&mut self, _: serde_json::Value) -> moc_api::Result<()> {
        Ok(())
    }
}

#[typetag::serde(name = "test/echo")]
impl TeacherConfig for EchoTeacherConfig {
    fn build(&self, _init: &moc_api::TeacherInit) -> moc_api::Result<Box<dyn Teacher>> {
        Ok(Box::new(EchoTeacher(self.goal.clone())))
    }
}

moc_api::register_plugin!(
    Teacher,
    "test/echo",
    EchoTeacherConfig,
    "integration-test teacher"
);

fn toml_to_json(text: &str) -> serde_json::Value {
    let value: toml::Value = toml::from_str(text).expect("valid TOML");
    serde_json::to_value(value).expect("TOML maps to JSON")
}

#[test]
fn compiled_in_plugin_is_found_and_its_config_round_trips_with_defaults() {
    moc_host::link_builtin_plugins();
    let listed = moc_api::registry::plugins();
    let echo = listed
        .iter()
        .find(|p| p.name == "test/echo")
        .expect("test plugin listed");
    assert_eq!(echo.kind, PluginKind::Teacher);
    assert_eq!(echo.config["repeats"], 3);

    // A manifest table that overrides one field: the other is filled with its default.
    let spec = toml_to_json("type = \"test/echo\"\ngoal = [0.25, 0.75]\n");
    let config = typed_config::<dyn TeacherConfig>(PluginKind::Teacher, &spec).unwrap();
    let json = moc_api::registry::config_json(&*config).unwrap();
    assert_eq!(json["type"], "test/echo");
    assert_eq!(json["repeats"], 3);
    assert_eq!(json["goal"], serde_json::json!([0.25, 0.75]));

    // Back to TOML and in again: the same config.
    let text = toml::to_string(&json).unwrap();
    let again =
        typed_config::<dyn TeacherConfig>(PluginKind::Teacher, &toml_to_json(&text)).unwrap();
    assert_eq!(moc_api::registry::config_json(&*again).unwrap(), json);

    // And it builds a working teacher.
    let env = moc_api::testkit::FakeEnv::new(Default::default()).unwrap();
    let mut teacher = config
        .build(&moc_api::TeacherInit::new(
            moc_api::Environment::spec(&env).clone(),
            0,
        ))
        .unwrap();
    assert_eq!(teacher.propose().goal, Some(vec![0.25, 0.75]));
}

#[test]
fn unknown_type_and_bad_field_errors_list_the_valid_choices() {
    moc_host::link_builtin_plugins();
    let err = typed_config::<dyn TeacherConfig>(
        PluginKind::Teacher,
        &serde_json::json!({"type": "no-such-teacher"}),
    )
    .unwrap_err()
    .to_string();
    assert!(err.contains("unknown teacher `no-such-teacher`"), "{err}");
    assert!(err.contains("test/echo"), "lists registered names: {err}");

    let err = typed_config::<dyn TeacherConfig>(
        PluginKind::Teacher,
        &serde_json::json!({"type": "test/echo", "repeat": 2}),
    )
    .unwrap_err()
    .to_string();
    assert!(
        err.contains("unknown field `repeat`") && err.contains("repeats"),
        "{err}"
    );

    let err = typed_config::<dyn TeacherConfig>(
        PluginKind::Teacher,
        &serde_json::json!({"type": "test/echo", "repeats": "many"}),
    )
    .unwrap_err()
    .to_string();
    assert!(err.contains("field `repeats`"), "names the field: {err}");
}

fn moc(args: &[&str], envs: &[(&str, &str)]) -> (i32, String, String) {
    let mut cmd = Command::new(moc_bin());
    cmd.args(args);
    for (k, v) in envs {
        cmd.env(k, v);
    }
    let out = cmd
        .output()
        .expect("moc binary runs (build with cargo test --workspace)");
    (
        out.status.code().unwrap_or(-1),
        String::from_utf8_lossy(&out.stdout).into_owned(),
        String::from_utf8_lossy(&out.stderr).into_owned(),
    )
}

#[test]
fn hello_curriculum_loads_and_is_listed_as_curriculum_module() {
    let lib = plugin_lib("hello-curriculum");
    assert!(
        lib.exists(),
        "{} is built by cargo test --workspace",
        lib.display()
    );
    let lib = lib.to_string_lossy().into_owned();
    let (code, stdout, stderr) = moc(&["--plugin", &lib, "plugins", "--json"], &[]);
    assert_eq!(code, 0, "{stderr}");
    let list: Vec<serde_json::Value> = serde_json::from_str(&stdout).unwrap();
    let hello = list
        .iter()
        .find(|p| p["name"] == "hello-curriculum")
        .expect("native plugin listed");
    assert_eq!(hello["kind"], "curriculum-module");
    assert_eq!(hello["config"]["width"], 2);
    // The plain listing shows it too, one line per plugin.
    let (code, stdout, _) = moc(&["--plugin", &lib, "plugins"], &[]);
    assert_eq!(code, 0);
    let line = stdout
        .lines()
        .find(|l| l.contains("hello-curriculum"))
        .unwrap();
    assert!(line.starts_with("curriculum-module"), "{line}");
}

#[test]
fn native_module_builds_and_declares_its_shape_in_process() {
    let lib = plugin_lib("hello-curriculum");
    moc_api::native::host::load_plugin(&lib).unwrap();
    let config = moc_api::native::host::native_module_config(&serde_json::json!({
        "type": "hello-curriculum", "width": 3
    }))
    .unwrap();
    let module = config.build().unwrap();
    assert_eq!(module.role(), "hello");
    let env = moc_api::testkit::FakeEnv::new(Default::default()).unwrap();
    let shape = module.shape(moc_api::Environment::spec(&env)).unwrap();
    assert_eq!((shape.input, shape.hidden, shape.output), (4, 8, 3));
    // A bad field is the plugin's own error, reported with the path.
    let err = moc_api::native::host::native_module_config(&serde_json::json!({
        "type": "hello-curriculum", "width": 0
    }))
    .expect_err("width 0 rejected")
    .to_string();
    assert!(err.contains("width and hidden must be positive"), "{err}");

    // Inside MOC: the native module gets a one-hot slot and its tanh context (width 3) is
    // generated by the Hyper-RNN like any built-in module's.
    moc_host::link_builtin_plugins();
    let init = moc_api::CurriculumInit {
        env: moc_api::Environment::spec(&env).clone(),
        n_envs: 1,
        gamma: 0.99,
        entropy_coef: 0.0,
        seed: 1,
        run_id: String::new(),
    };
    let mut moc = moc_plugins::moc::MocCurriculum::new(
        moc_plugins::moc::MocConfig {
            modules: vec![
                serde_json::json!({"type": "subgoal"}),
                serde_json::json!({"type": "hello-curriculum", "width": 3}),
            ],
            ..Default::default()
        },
        &init,
    )
    .unwrap();
    assert_eq!(
        moc.roles(),
        vec!["subgoal".to_string(), "hello".to_string()]
    );
    assert_eq!(moc_api::Curriculum::context_dim(&moc), 2 + 3);
    let mut rng =
        <moc_api::rand_chacha::ChaCha8Rng as moc_api::rand::SeedableRng>::seed_from_u64(0);
    let target = moc_api::Environment::sample_task(&env, &mut rng);
    let plan = moc_api::Curriculum::begin_episode(&mut moc, 0, &target).unwrap();
    let hello = &plan.context[2..];
    assert!(hello.iter().all(|v| v.abs() < 1.0) && hello.iter().any(|v| *v != 0.0));
}

#[test]
fn native_plugin_failures_exit_2_with_one_line_naming_path_and_cause() {
    let faulty = plugin_lib("faulty-plugin").to_string_lossy().into_owned();
    // (library path, environment of the moc process, expected cause)
    type Case<'a> = (String, Vec<(&'a str, &'a str)>, &'a str);
    let cases: Vec<Case> = vec![
        ("/no/such/plugin.so".into(), vec![], "no such file"),
        (
            faulty.clone(),
            vec![("MOC_FAULTY_MODE", "abi")],
            "ABI version 42",
        ),
        (
            faulty.clone(),
            vec![("MOC_FAULTY_MODE", "panic")],
            "panicked",
        ),
    ];
    for (path, envs, cause) in cases {
        let (code, stdout, stderr) = moc(&["--plugin", &path, "plugins"], &envs);
        assert_eq!(code, 2, "{path}: {stderr}");
        assert!(stdout.is_empty(), "nothing listed on failure");
        let lines: Vec<&str> = stderr.lines().collect();
        assert_eq!(lines.len(), 1, "one line: {stderr}");
        assert!(
            lines[0].contains(&path) && lines[0].contains(cause),
            "{stderr}"
        );
    }
}

#[test]
fn library_without_entry_symbol_is_rejected() {
    // Any shared library of the system lacks moc's symbols.
    let candidates = [
        "/lib/x86_64-linux-gnu/libm.so.6",
        "/usr/lib/x86_64-linux-gnu/libm.so.6",
        "/lib64/libm.so.6",
    ];
    let Some(lib) = candidates.iter().find(|p| std::path::Path::new(p).exists()) else {
        return;
    };
    let (code, _, stderr) = moc(&["--plugin", lib, "plugins"], &[]);
    assert_eq!(code, 2);
    assert!(
        stderr.contains("no `moc_plugin_abi_version` symbol"),
        "{stderr}"
    );
}
