//! The two batch scripts of a submission and what goes into them: the manifest's `[slurm]`
//! table (extra `#SBATCH` lines, validated against sbatch's options), time limits, partitions,
//! shell quoting.

use std::path::{Path, PathBuf};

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

/// `arg` quoted for a POSIX shell (single quotes).
pub fn shell_quote(arg: &str) -> String {
    if !arg.is_empty()
        && arg
            .chars()
            .all(|c| c.is_ascii_alphanumeric() || "/._-+=:,@".contains(c))
    {
        return arg.to_string();
    }
    format!("'{}'", arg.replace('\'', "'\\''"))
}

/// Index list of `--array`: ascending indices with runs collapsed, e.g. `0-3,5,7-8`.
pub fn array_spec(tasks: &[usize]) -> String {
    let mut parts = Vec::new();
    let mut i = 0;
    while i < tasks.len() {
        let mut j = i;
        while j + 1 < tasks.len() && tasks[j + 1] == tasks[j] + 1 {
            j += 1;
        }
        parts.push(if i == j {
            tasks[i].to_string()
        } else {
            format!("{}-{}", tasks[i], tasks[j])
        });
        i = j + 1;
    }
    parts.join(",")
}

/// Everything the two scripts are written from (paths absolute: every node sees them).
#[derive(Clone, Debug)]
pub struct ScriptInput {
    /// The `moc` binary.
    pub moc: PathBuf,
    /// Native plugin libraries given with `moc --plugin`.
    pub plugins: Vec<PathBuf>,
    /// The manifest.
    pub manifest: PathBuf,
    /// The shared output directory.
    pub out: PathBuf,
    /// Sweep name (job names).
    pub name: String,
    /// Number of shards `N` (`--shard i/N`).
    pub shards: usize,
    /// Array indices (shards) to run.
    pub tasks: Vec<usize>,
    /// `--partition`.
    pub partition: Option<String>,
    /// `--time`.
    pub time: Option<String>,
    /// `--cpus-per-task`.
    pub cpus_per_task: Option<usize>,
    /// Extra lines from the manifest's `[slurm]` table.
    pub directives: Vec<Directive>,
}

/// Where the logs of the jobs go: `DIR/slurm/logs/`.
pub fn log_dir(out: &Path) -> PathBuf {
    out.join("slurm").join("logs")
}

/// Log file of array task `task` of array job `job`.
pub fn task_log(out: &Path, job: &str, task: usize) -> PathBuf {
    log_dir(out).join(format!("array-{job}_{task}.log"))
}

/// Start of the line the array script writes last into its log, before the exit status.
pub const EXIT_MARK: &str = "moc-slurm: exit status ";
/// Written by the array script when Slurm sends SIGTERM (scancel, time limit, preemption).
pub const SIGTERM_MARK: &str = "moc-slurm: SIGTERM";

impl ScriptInput {
    /// The site's `#SBATCH` lines: the command-line flags (`--partition`, `--time`,
    /// `--cpus-per-task`) and the `[slurm]` table, a flag winning over the same table key.
    /// The report job (`with_cpus = false`) runs on one CPU.
    fn site_lines(&self, with_cpus: bool) -> Vec<String> {
        let flags = [
            ("partition", self.partition.clone()),
            ("time", self.time.clone()),
            ("cpus-per-task", self.cpus_per_task.map(|c| c.to_string())),
        ];
        let mut lines = Vec::new();
        for (option, value) in &flags {
            if let Some(v) = value
                && (with_cpus || *option != "cpus-per-task")
            {
                lines.push(format!("#SBATCH --{option}={v}"));
            }
        }
        for d in &self.directives {
            let overridden = flags.iter().any(|(o, v)| *o == d.option && v.is_some());
            let own = d.option == "job-name" || (!with_cpus && d.option == "cpus-per-task");
            if !overridden && !own {
                lines.push(d.line());
            }
        }
        lines
    }

    fn job_name(&self, suffix: &str) -> String {
        let from_table = self
            .directives
            .iter()
            .find(|d| d.option == "job-name")
            .and_then(|d| d.value.clone());
        let base = from_table
            .unwrap_or_else(|| format!("moc-{}", crate::runner::manifest::sanitize(&self.name)));
        format!("{base}{suffix}")
    }

    /// `DIR/slurm/array.sbatch`: one array task per shard, each running
    /// `moc run MANIFEST --out DIR --shard $SLURM_ARRAY_TASK_ID/N --resume`.
    pub fn array_script(&self) -> String {
        let mut s = String::from("#!/bin/bash\n");
        s.push_str(&format!(
            "# Written by `moc slurm` for sweep `{}`: one array task per shard of the sweep, each\n\
             # running its runs into the shared output directory (each run has its own directory;\n\
             # --resume continues a run from its checkpoint when a task is submitted again).\n",
            self.name
        ));
        s.push_str(&format!("#SBATCH --job-name={}\n", self.job_name("")));
        s.push_str(&format!("#SBATCH --array={}\n", array_spec(&self.tasks)));
        s.push_str(&format!(
            "#SBATCH --output={}/array-%A_%a.log\n",
            log_dir(&self.out).display()
        ));
        for line in self.site_lines(true) {
            s.push_str(&line);
            s.push('\n');
        }
        s.push_str("set -u\n");
        s.push_str(&format!(
            "trap 'echo \"{SIGTERM_MARK} (scancel, time limit or preemption)\"; exit 143' TERM\n"
        ));
        let mut cmd = vec![shell_quote(&self.moc.display().to_string())];
        for p in &self.plugins {
            cmd.push("--plugin".into());
            cmd.push(shell_quote(&p.display().to_string()));
        }
        cmd.extend([
            "run".into(),
            shell_quote(&self.manifest.display().to_string()),
            "--out".into(),
            shell_quote(&self.out.display().to_string()),
            "--shard".into(),
            format!("\"$SLURM_ARRAY_TASK_ID/{}\"", self.shards),
            "--jobs".into(),
            "\"${SLURM_CPUS_PER_TASK:-1}\"".into(),
            "--resume".into(),
            "--no-report".into(),
        ]);
        s.push_str(&cmd.join(" "));
        s.push('\n');
        s.push_str("status=$?\n");
        s.push_str(&format!("echo \"{EXIT_MARK}$status\"\n"));
        s.push_str("exit $status\n");
        s
    }

    /// `DIR/slurm/report.sbatch`: `moc report DIR`, submitted to run after the array.
    pub fn report_script(&self) -> String {
        let mut s = String::from("#!/bin/bash\n");
        s.push_str(&format!(
            "# Written by `moc slurm` for sweep `{}`: its report, once every array task ended\n\
             # (submitted with --dependency=afterany on the array job).\n",
            self.name
        ));
        s.push_str(&format!(
            "#SBATCH --job-name={}\n",
            self.job_name("-report")
        ));
        s.push_str(&format!(
            "#SBATCH --output={}/report-%j.log\n",
            log_dir(&self.out).display()
        ));
        for line in self.site_lines(false) {
            s.push_str(&line);
            s.push('\n');
        }
        s.push_str(&format!(
            "exec {} report {}\n",
            shell_quote(&self.moc.display().to_string()),
            shell_quote(&self.out.display().to_string())
        ));
        s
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

    #[test]
    fn quoting_and_array_lists() {
        assert_eq!(shell_quote("/a/b-c.toml"), "/a/b-c.toml");
        assert_eq!(shell_quote("/a b/it's"), "'/a b/it'\\''s'");
        assert_eq!(shell_quote(""), "''");
        assert_eq!(array_spec(&[0, 1, 2, 3, 5, 7, 8]), "0-3,5,7-8");
        assert_eq!(array_spec(&[4]), "4");
    }

    fn input() -> ScriptInput {
        ScriptInput {
            moc: "/opt/moc bin/moc".into(),
            plugins: vec!["/p/libx.so".into()],
            manifest: "/m/sweep.toml".into(),
            out: "/shared/out".into(),
            name: "my sweep".into(),
            shards: 4,
            tasks: vec![0, 2, 3],
            partition: Some("gpu".into()),
            time: None,
            cpus_per_task: Some(2),
            directives: parse_table(&table(
                "partition = \"cpu\"\ntime = \"1:00:00\"\naccount = \"proj\"\ncpus-per-task = 8",
            ))
            .unwrap(),
        }
    }

    #[test]
    fn array_script_runs_one_shard_per_task_with_flags_over_the_table() {
        let s = input().array_script();
        let expected_lines = [
            "#SBATCH --job-name=moc-my-sweep",
            "#SBATCH --array=0,2-3",
            "#SBATCH --output=/shared/out/slurm/logs/array-%A_%a.log",
            "#SBATCH --partition=gpu",
            "#SBATCH --cpus-per-task=2",
            "#SBATCH --account=proj",
            "#SBATCH --time=1:00:00",
            "'/opt/moc bin/moc' --plugin /p/libx.so run /m/sweep.toml --out /shared/out --shard \
             \"$SLURM_ARRAY_TASK_ID/4\" --jobs \"${SLURM_CPUS_PER_TASK:-1}\" --resume --no-report",
        ];
        for l in expected_lines {
            assert!(s.lines().any(|x| x == l), "missing {l:?} in\n{s}");
        }
        // The flags win over the table: no second partition or cpus line.
        assert_eq!(s.matches("--partition").count(), 1, "{s}");
        assert_eq!(s.matches("--cpus-per-task").count(), 1, "{s}");
        // Every #SBATCH line comes before the first command (sbatch stops reading there).
        let first_cmd = s.lines().position(|l| l == "set -u").unwrap();
        assert!(
            s.lines().skip(first_cmd).all(|l| !l.starts_with("#SBATCH")),
            "{s}"
        );
    }

    #[test]
    fn report_script_runs_moc_report_with_the_site_lines_but_one_cpu() {
        let s = input().report_script();
        assert!(
            s.contains("#SBATCH --job-name=moc-my-sweep-report\n"),
            "{s}"
        );
        assert!(s.contains("#SBATCH --output=/shared/out/slurm/logs/report-%j.log\n"));
        assert!(
            s.contains("#SBATCH --partition=gpu\n#SBATCH --account=proj\n#SBATCH --time=1:00:00\n"),
            "{s}"
        );
        assert!(!s.contains("cpus-per-task"), "{s}");
        assert!(
            s.ends_with("exec '/opt/moc bin/moc' report /shared/out\n"),
            "{s}"
        );
    }
}
