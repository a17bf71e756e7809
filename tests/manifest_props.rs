//! Property test of manifest validation: a valid manifest mutated at random (lines dropped,
//! duplicated or swapped, values replaced by values of other types and signs, keys renamed,
//! bytes cut) never panics the validator: it gives a one-line error naming the file, or a
//! valid plan whose every run builds. Case count: [`CASES`] (recorded in docs/manifest.md).

use std::path::Path;

use std::cell::Cell;

use proptest::prelude::*;
use proptest::test_runner::{Config, RngSeed, TestRunner};

/// Mutated manifests per run of the test.
const CASES: u32 = 1024;

const BASE: &str = r#"name = "props"
seeds = [0, 1]
budget = 400
n_envs = 2
eval = { every = 100, episodes = 2 }
checkpoint_every = 200
tasks = ["testkit/fake-env", { type = "testkit/fake-env", dim = 3, episode_length = 10 }]
agent = { type = "testkit/fake-agent", noise = 0.2, rollout_steps = 8 }
reference = "plain"

[[methods]]
name = "plain"

[[methods]]
name = "random-goals"
teacher = { type = "random" }

[[methods]]
name = "random-starts"
teacher = { type = "random", target = "initial-state" }
agent = { gain = 2.0 }

[[methods]]
name = "grid"
sweep = { mode = "grid", params = { "agent.gain" = [1.0, 3.0] } }

[[methods]]
name = "search"
sweep = { mode = "random", samples = 2, seed = 3, params = { "agent.noise" = { low = 0.01, high = 1.0, log = true } } }
"#;

/// Values of every TOML type, in and out of range.
const VALUES: &[&str] = &[
    "0",
    "-1",
    "1",
    "3",
    "100000",
    "1000000000000",
    "-9223372036854775808",
    "2.5",
    "-0.0",
    "nan",
    "inf",
    "-inf",
    "1e308",
    "\"\"",
    "\"x\"",
    "\"testkit/fake-env\"",
    "\"random\"",
    "\"grid\"",
    "\"initial-state\"",
    "\"goal\"",
    "true",
    "[]",
    "[0, 0]",
    "[1, \"a\"]",
    "{}",
    "{ type = \"random\" }",
    "{ type = 3 }",
    "{ low = 2, high = 1 }",
    "1979-05-27T07:32:00Z",
];

/// Keys a mutation may put anywhere.
const KEYS: &[&str] = &[
    "name",
    "seeds",
    "budget",
    "n_envs",
    "eval",
    "every",
    "episodes",
    "checkpoint_every",
    "tasks",
    "agent",
    "type",
    "reference",
    "teacher",
    "curriculum",
    "sweep",
    "mode",
    "params",
    "samples",
    "seed",
    "gain",
    "noise",
    "rollout_steps",
    "dim",
    "episode_length",
    "panic_at_step",
    "target",
    "unknown_key",
];

#[derive(Clone, Debug)]
enum Mutation {
    DropLine(usize),
    DuplicateLine(usize),
    SwapLines(usize, usize),
    /// Replace the `k`-th value token (after a `=`, or a list element) with a value.
    ReplaceValue(usize, usize),
    /// Rename the key of line `l` to a key.
    RenameKey(usize, usize),
    /// Insert `key = value` after line `l`.
    Insert(usize, usize, usize),
    /// Cut the text at a fraction of its length.
    Truncate(u16),
}

fn mutation() -> impl Strategy<Value = Mutation> {
    let line = 0usize..64;
    prop_oneof![
        line.clone().prop_map(Mutation::DropLine),
        line.clone().prop_map(Mutation::DuplicateLine),
        (line.clone(), line.clone()).prop_map(|(a, b)| Mutation::SwapLines(a, b)),
        (0usize..64, 0..VALUES.len()).prop_map(|(k, v)| Mutation::ReplaceValue(k, v)),
        (line.clone(), 0..KEYS.len()).prop_map(|(l, k)| Mutation::RenameKey(l, k)),
        (line, 0..KEYS.len(), 0..VALUES.len()).prop_map(|(l, k, v)| Mutation::Insert(l, k, v)),
        any::<u16>().prop_map(Mutation::Truncate),
    ]
}

fn apply(text: &str, m: &Mutation) -> String {
    let mut lines: Vec<String> = text.lines().map(str::to_string).collect();
    let n = lines.len();
    match *m {
        Mutation::DropLine(l) => {
            lines.remove(l % n);
        }
        Mutation::DuplicateLine(l) => {
            let line = lines[l % n].clone();
            lines.insert(l % n, line);
        }
        Mutation::SwapLines(a, b) => lines.swap(a % n, b % n),
        Mutation::ReplaceValue(k, v) => {
            // Value tokens start after `= ` or `[` or `, ` and end at `,`, `]`, `}` or the
            // line's end.
            let mut starts = vec![];
            for (li, line) in lines.iter().enumerate() {
                let b = line.as_bytes();
                for i in 0..b.len() {
                    let after_eq = i >= 2 && &b[i - 2..i] == b"= ";
                    let after_sep =
                        i >= 1 && (b[i - 1] == b'[' || (i >= 2 && &b[i - 2..i] == b", "));
                    if (after_eq || after_sep) && b[i] != b'[' && b[i] != b'{' {
                        starts.push((li, i));
                    }
                }
            }
            if !starts.is_empty() {
                let (li, i) = starts[k % starts.len()];
                let line = &lines[li];
                let rest = &line[i..];
                let mut end = rest.len();
                let mut in_str = false;
                for (j, c) in rest.char_indices() {
                    match c {
                        '"' => in_str = !in_str,
                        ',' | ']' | '}' if !in_str => {
                            end = j;
                            break;
                        }
                        _ => {}
                    }
                }
                lines[li] = format!("{}{}{}", &line[..i], VALUES[v], &rest[end..]);
            }
        }
        Mutation::RenameKey(l, k) => {
            let line = &lines[l % n];
            if let Some((_, value)) = line.split_once(" = ") {
                lines[l % n] = format!("{} = {value}", KEYS[k]);
            }
        }
        Mutation::Insert(l, k, v) => {
            lines.insert(l % (n + 1), format!("{} = {}", KEYS[k], VALUES[v]))
        }
        Mutation::Truncate(f) => {
            let joined = lines.join("\n");
            let mut cut = joined.len() * f as usize / u16::MAX as usize;
            while !joined.is_char_boundary(cut) {
                cut -= 1;
            }
            return joined[..cut].to_string();
        }
    }
    lines.join("\n") + "\n"
}

#[test]
fn the_base_manifest_is_valid() {
    moc_host::link_builtin_plugins();
    let p = moc_host::runner::prepare("props.toml", BASE, Path::new(".")).unwrap();
    assert_eq!(p.expanded.runs.len(), 2 * 7 * 2);
}

#[test]
fn mutated_manifests_give_an_error_or_a_valid_plan() {
    moc_host::link_builtin_plugins();
    let mut runner = TestRunner::new(Config {
        cases: CASES,
        rng_seed: RngSeed::Fixed(18),
        failure_persistence: None,
        ..Config::default()
    });
    let (valid, invalid) = (Cell::new(0u32), Cell::new(0u32));
    let strategy = proptest::collection::vec(mutation(), 1..4);
    let result = runner.run(&strategy, |mutations| {
        let mut text = BASE.to_string();
        for m in &mutations {
            text = apply(&text, m);
        }
        match moc_host::runner::prepare("props.toml", &text, Path::new(".")) {
            Err(e) => {
                invalid.set(invalid.get() + 1);
                let msg = e.to_string();
                prop_assert!(!msg.contains('\n'), "not one line: {msg}");
                prop_assert!(msg.starts_with("props.toml: "), "no file: {msg}");
            }
            Ok(p) => {
                valid.set(valid.get() + 1);
                // A valid plan: every run's spec names its task's env and agent, and its
                // manifest round-trips through its canonical TOML.
                prop_assert!(!p.expanded.runs.is_empty());
                for run in &p.expanded.runs {
                    prop_assert!(p.specs.contains_key(&run.task));
                    prop_assert!(run.agent.get("type").is_some());
                    prop_assert!(run.budget > 0 && run.n_envs > 0 && run.eval_episodes > 0);
                }
                let again = moc_host::runner::manifest::parse(
                    "canonical.toml",
                    &p.manifest.to_toml(),
                    Path::new("."),
                )
                .map_err(|e| e.to_string());
                prop_assert_eq!(again.as_ref(), Ok(&p.manifest));
            }
        }
        Ok(())
    });
    if let Err(e) = result {
        panic!("{e}");
    }
    // Both outcomes are exercised (the mutations are neither all fatal nor all harmless).
    let (valid, invalid) = (valid.get(), invalid.get());
    eprintln!("{valid} valid plans, {invalid} errors");
    assert!(
        valid >= CASES / 20 && invalid >= CASES / 2,
        "{valid} valid, {invalid} errors"
    );
}
