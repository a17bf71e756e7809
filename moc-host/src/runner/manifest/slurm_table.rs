//! The manifest's `[slurm]` table: extra `#SBATCH` lines for `moc slurm`, validated against
//! sbatch's options with the rest of the manifest (Slurm reads them from here), and the
//! checks of Slurm time limits and partition names that `moc slurm`'s flags share.

use serde::{Deserialize, Serialize};
use serde_json::{Map, Value};

/// One extra `#SBATCH --OPTION[=VALUE]` line from the manifest's `[slurm]` table.
#[derive(Clone, Debug, PartialEq, Eq, Serialize, Deserialize)]
pub struct Directive {
    /// sbatch's long option name, e.g. `account` or `mem-per-cpu`.
    pub option: String,
    /// Its value; `None` for a flag (`exclusive = true`).
    pub value: Option<String>,
}

impl Directive {
    /// The `#SBATCH` line.
    pub fn line(&self) -> String {
        match &self.value {
            Some(v) => format!("#SBATCH --{}={v}", self.option),
            None => format!("#SBATCH --{}", self.option),
        }
    }

    /// The value as a TOML/JSON value (a flag is `true`), for the canonical manifest.
    pub fn toml_value(&self) -> Value {
        match &self.value {
            Some(v) => Value::String(v.clone()),
            None => Value::Bool(true),
        }
    }
}

/// sbatch's long options a `[slurm]` table may set (Slurm 22.05 to 24.x, `man sbatch`).
pub const SBATCH_OPTIONS: &[&str] = &[
    "account",
    "acctg-freq",
    "batch",
    "bb",
    "bbf",
    "begin",
    "chdir",
    "cluster-constraint",
    "clusters",
    "comment",
    "constraint",
    "container",
    "container-id",
    "contiguous",
    "core-spec",
    "cores-per-socket",
    "cpu-freq",
    "cpus-per-gpu",
    "cpus-per-task",
    "deadline",
    "delay-boot",
    "distribution",
    "exclude",
    "exclusive",
    "export",
    "export-file",
    "extra",
    "extra-node-info",
    "get-user-env",
    "gid",
    "gpu-bind",
    "gpu-freq",
    "gpus",
    "gpus-per-node",
    "gpus-per-socket",
    "gpus-per-task",
    "gres",
    "gres-flags",
    "hint",
    "hold",
    "ignore-pbs",
    "job-name",
    "kill-on-invalid-dep",
    "licenses",
    "mail-type",
    "mail-user",
    "mcs-label",
    "mem",
    "mem-bind",
    "mem-per-cpu",
    "mem-per-gpu",
    "mincpus",
    "network",
    "nice",
    "no-kill",
    "no-requeue",
    "nodefile",
    "nodelist",
    "nodes",
    "ntasks",
    "ntasks-per-core",
    "ntasks-per-gpu",
    "ntasks-per-node",
    "ntasks-per-socket",
    "overcommit",
    "oversubscribe",
    "partition",
    "power",
    "prefer",
    "priority",
    "profile",
    "propagate",
    "qos",
    "reboot",
    "requeue",
    "reservation",
    "signal",
    "sockets-per-node",
    "spread-job",
    "switches",
    "thread-spec",
    "threads-per-core",
    "time",
    "time-min",
    "tmp",
    "tres-bind",
    "tres-per-task",
    "uid",
    "use-min-nodes",
    "wckey",
];

/// sbatch options `moc slurm` sets itself (or that would break it), with the reason.
const SET_BY_MOC: &[(&str, &str)] = &[
    ("array", "moc slurm sets it: one task per shard (--shards)"),
    (
        "dependency",
        "moc slurm sets it: the report waits for the array",
    ),
    ("output", "moc slurm sets it: logs go to DIR/slurm/logs/"),
    ("error", "moc slurm sets it: logs go to DIR/slurm/logs/"),
    ("input", "the tasks read no standard input"),
    ("open-mode", "moc slurm sets it: logs go to DIR/slurm/logs/"),
    ("parsable", "moc slurm sets it on its sbatch command line"),
    ("wrap", "the scripts are moc slurm's"),
    ("wait", "moc slurm returns once the jobs are queued"),
    ("test-only", "use moc slurm --dry-run"),
];

/// Parses the manifest's `[slurm]` table into `#SBATCH` lines. Keys are sbatch's long option
/// names (`_` may stand for `-`); values are strings, non-negative integers or `true` (a
/// flag). The error is `(field path, message)`.
pub fn parse_table(table: &Map<String, Value>) -> Result<Vec<Directive>, (String, String)> {
    let mut out: Vec<Directive> = Vec::new();
    for (key, value) in table {
        let path = format!("slurm.{key}");
        let option = key.replace('_', "-");
        if let Some((_, why)) = SET_BY_MOC.iter().find(|(o, _)| *o == option) {
            return Err((path, format!("`{option}` cannot be set here: {why}")));
        }
        if !SBATCH_OPTIONS.contains(&option.as_str()) {
            let hint = closest(&option, SBATCH_OPTIONS)
                .map(|c| format!("did you mean `{c}`? "))
                .unwrap_or_default();
            return Err((
                path,
                format!(
                    "unknown sbatch option `{option}` ({hint}valid: {})",
                    SBATCH_OPTIONS.join(", ")
                ),
            ));
        }
        if out.iter().any(|d| d.option == option) {
            return Err((path, format!("`{option}` is set twice")));
        }
        let value = match value {
            Value::Bool(true) => None,
            Value::Bool(false) => {
                return Err((
                    path,
                    "a flag is set with `true`; leave the key out to not set it".into(),
                ));
            }
            Value::Number(n) if n.as_u64().is_some() => Some(n.to_string()),
            Value::String(s) => {
                if s.is_empty() || s.chars().any(char::is_control) {
                    return Err((path, "must be a non-empty single-line string".into()));
                }
                Some(s.clone())
            }
            other => {
                return Err((
                    path,
                    format!(
                        "expected a string, a non-negative integer or true, got {}",
                        match other {
                            Value::Null => "nothing".to_string(),
                            Value::Array(_) => "an array".into(),
                            Value::Object(_) => "a table".into(),
                            v => v.to_string(),
                        }
                    ),
                ));
            }
        };
        match (option.as_str(), &value) {
            ("time" | "time-min", Some(v)) => check_time(v).map_err(|m| (path.clone(), m))?,
            ("partition", Some(v)) => check_partition(v).map_err(|m| (path.clone(), m))?,
            ("cpus-per-task", Some(v)) if !v.parse::<usize>().is_ok_and(|n| n > 0) => {
                return Err((path, format!("expected a positive integer, got {v:?}")));
            }
            ("time" | "time-min" | "partition" | "cpus-per-task", None) => {
                return Err((path, format!("`{option}` needs a value")));
            }
            _ => {}
        }
        out.push(Directive { option, value });
    }
    Ok(out)
}

/// The candidate within edit distance 2 of `word`, if any (the nearest).
fn closest<'a>(word: &str, candidates: &[&'a str]) -> Option<&'a str> {
    candidates
        .iter()
        .map(|c| (edit_distance(word, c), *c))
        .filter(|(d, _)| *d <= 2)
        .min()
        .map(|(_, c)| c)
}

fn edit_distance(a: &str, b: &str) -> usize {
    let b: Vec<char> = b.chars().collect();
    let mut row: Vec<usize> = (0..=b.len()).collect();
    for (i, ca) in a.chars().enumerate() {
        let mut prev = row[0];
        row[0] = i + 1;
        for (j, cb) in b.iter().enumerate() {
            let cur = row[j + 1];
            row[j + 1] = (prev + usize::from(ca != *cb)).min(row[j] + 1).min(cur + 1);
            prev = cur;
        }
    }
    row[b.len()]
}

/// Checks a Slurm time limit: `M`, `M:S`, `H:M:S`, `D-H`, `D-H:M`, `D-H:M:S`, `UNLIMITED` or
/// `INFINITE`.
pub fn check_time(t: &str) -> Result<(), String> {
    let bad = || {
        format!(
            "time limit {t:?}: expected MINUTES, MINUTES:SECONDS, HOURS:MINUTES:SECONDS, \
             DAYS-HOURS, DAYS-HOURS:MINUTES, DAYS-HOURS:MINUTES:SECONDS or UNLIMITED"
        )
    };
    if ["unlimited", "infinite"].contains(&t.to_ascii_lowercase().as_str()) {
        return Ok(());
    }
    let number = |s: &str| !s.is_empty() && s.chars().all(|c| c.is_ascii_digit());
    let (days, rest) = match t.split_once('-') {
        Some((d, r)) => (Some(d), r),
        None => (None, t),
    };
    let parts: Vec<&str> = rest.split(':').collect();
    // Without days: M, M:S, H:M:S; with days: D-H, D-H:M, D-H:M:S.
    let ok = days.is_none_or(number)
        && parts.iter().all(|p| number(p))
        && (1..=3).contains(&parts.len());
    if ok { Ok(()) } else { Err(bad()) }
}

/// Checks a partition name (or a comma-separated list of them).
pub fn check_partition(p: &str) -> Result<(), String> {
    let ok = !p.is_empty()
        && p.split(',').all(|name| {
            !name.is_empty()
                && name
                    .chars()
                    .all(|c| c.is_ascii_alphanumeric() || "_-.".contains(c))
        });
    if ok {
        Ok(())
    } else {
        Err(format!(
            "partition {p:?}: expected a name of letters, digits, `_`, `-`, `.` (or a comma-separated list)"
        ))
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn table(toml_text: &str) -> Map<String, Value> {
        let t: toml::Table = toml::from_str(toml_text).unwrap();
        serde_json::to_value(t)
            .unwrap()
            .as_object()
            .unwrap()
            .clone()
    }

    #[test]
    fn table_becomes_sbatch_lines_and_bad_keys_name_the_field() {
        let d = parse_table(&table(
            "account = \"proj\"\nmem_per_cpu = \"2G\"\nexclusive = true\nnodes = 1",
        ))
        .unwrap();
        let lines: Vec<String> = d.iter().map(Directive::line).collect();
        assert_eq!(
            lines,
            [
                "#SBATCH --account=proj",
                "#SBATCH --exclusive",
                "#SBATCH --mem-per-cpu=2G",
                "#SBATCH --nodes=1"
            ]
        );
        let err = |t: &str| parse_table(&table(t)).unwrap_err();
        let (path, msg) = err("acount = \"x\"");
        assert_eq!(path, "slurm.acount");
        assert!(msg.contains("did you mean `account`?"), "{msg}");
        assert!(msg.contains("valid: account, acctg-freq"), "{msg}");
        let (path, msg) = err("array = \"0-3\"");
        assert_eq!(path, "slurm.array");
        assert!(msg.contains("--shards"), "{msg}");
        assert!(err("exclusive = false").1.contains("leave the key out"));
        assert!(err("mem = [1]").1.contains("an array"));
        assert!(err("mem = -1").1.contains("non-negative"));
        assert!(err("comment = \"a\\nb\"").1.contains("single-line"));
        assert_eq!(err("time = \"1:2:3:4\"").0, "slurm.time");
        assert!(err("partition = \"a b\"").1.contains("partition"));
        assert!(err("cpus-per-task = 0").1.contains("positive"));
        assert!(err("cpus-per-task = true").1.contains("needs a value"));
        let (path, msg) = err("mem = \"1G\"\nmem-per-cpu=1\nmem_per_cpu=2");
        assert_eq!(
            (path.as_str(), msg.as_str()),
            ("slurm.mem_per_cpu", "`mem-per-cpu` is set twice")
        );
    }

    #[test]
    fn time_limits_follow_slurm_formats() {
        for ok in [
            "30",
            "30:00",
            "1:30:00",
            "2-0",
            "2-12:30",
            "2-12:30:00",
            "UNLIMITED",
            "infinite",
        ] {
            assert!(check_time(ok).is_ok(), "{ok}");
        }
        for bad in ["", "1h", "1:2:3:4", "-5", "2-", "1-2:3:4:5", "1.5", "a-1"] {
            assert!(check_time(bad).is_err(), "{bad}");
        }
    }
}
