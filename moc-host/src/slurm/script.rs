//! The two batch scripts of a submission and what goes into them: the manifest's `[slurm]`
//! table (extra `#SBATCH` lines; parsed and checked with the manifest,
//! `crate::runner::manifest`), time limits, partitions, shell quoting.

use std::path::PathBuf;

pub use crate::rundir::submissions::{EXIT_MARK, SIGTERM_MARK, log_dir, task_log};
pub use crate::runner::manifest::{
    Directive, SBATCH_OPTIONS, check_partition, check_time, parse_table,
};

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
    use serde_json::{Map, Value};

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
