//! The `moc` command line: a thin layer over the host's library functions.

use std::path::PathBuf;
use std::process::ExitCode;

use clap::{Args, Parser, Subcommand};

/// moc: multi-objective automatic curriculum learning for robot RL.
#[derive(Parser, Debug)]
#[command(name = "moc", version, about)]
pub struct Cli {
    /// Load a native plugin library first (repeatable).
    #[arg(long = "plugin", global = true, value_name = "PATH")]
    pub plugins: Vec<PathBuf>,
    #[command(subcommand)]
    pub command: Command,
}

/// Subcommands.
#[derive(Subcommand, Debug)]
pub enum Command {
    /// List every registered plugin: kind, name, description.
    Plugins {
        /// Print a JSON array with kind, name, description and default config.
        #[arg(long)]
        json: bool,
    },
    /// Inspect or benchmark an environment.
    Env {
        #[command(subcommand)]
        command: EnvCommand,
    },
    /// One training run (the single-run form of a manifest).
    Train(TrainArgs),
    /// Run a manifest (methods x tasks x seeds); with no manifest, the built-in quickstart.
    Run(RunArgs),
    /// Merge run directories (also shards) into DIR/report.md with tables and plots.
    Report(ReportArgs),
    /// Benchmarks printed as ratios against a reference measured in the same run.
    Bench(BenchArgs),
}

/// `moc env ...`.
#[derive(Subcommand, Debug)]
pub enum EnvCommand {
    /// Print the env's spec as JSON.
    Describe {
        /// Registered env name, e.g. `trifinger/pushing`.
        name: String,
    },
    /// Step one copy with random actions on one thread; last line is JSON.
    Bench {
        /// Registered env name.
        name: String,
        /// Number of env steps.
        #[arg(long, default_value_t = 10_000)]
        steps: u64,
        /// Seed of the actions and resets.
        #[arg(long, default_value_t = 0)]
        seed: u64,
    },
}

/// `moc train ...`.
#[derive(Args, Debug, Clone)]
pub struct TrainArgs {
    /// Env name.
    #[arg(long)]
    pub env: String,
    /// Agent type.
    #[arg(long, default_value = "ppo")]
    pub agent: String,
    /// Curriculum type (e.g. `moc`).
    #[arg(long, conflicts_with = "teacher")]
    pub curriculum: Option<String>,
    /// Teacher type (e.g. `alp-gmm`).
    #[arg(long)]
    pub teacher: Option<String>,
    /// Env steps budget.
    #[arg(long, default_value_t = 100_000)]
    pub steps: u64,
    /// Seed.
    #[arg(long, default_value_t = 0)]
    pub seed: u64,
    /// `key=value` overrides of the agent config (`agent.` prefix optional), the curriculum or
    /// teacher config (`curriculum.` / `teacher.` prefix) or the run (`n_envs=`).
    #[arg(long = "set", value_name = "KEY=VALUE")]
    pub set: Vec<String>,
    /// Output directory for metrics.
    #[arg(long)]
    pub out: Option<PathBuf>,
}

/// `moc run ...`.
#[derive(Args, Debug, Clone)]
pub struct RunArgs {
    /// Manifest file (TOML); omitted: the built-in quickstart.
    pub manifest: Option<PathBuf>,
    /// Output directory.
    #[arg(long)]
    pub out: Option<PathBuf>,
    /// Parallel runs (default: one per core).
    #[arg(long)]
    pub jobs: Option<usize>,
    /// Run only shard i of n (`i/n`, 0-based).
    #[arg(long)]
    pub shard: Option<String>,
    /// Continue unfinished runs from their checkpoints and skip finished ones.
    #[arg(long)]
    pub resume: bool,
}

/// `moc report ...`.
#[derive(Args, Debug, Clone)]
pub struct ReportArgs {
    /// Output directory of the report; run directories are read from it.
    pub dir: PathBuf,
    /// More directories to merge (e.g. shards from other machines).
    #[arg(long = "merge")]
    pub merge: Vec<PathBuf>,
}

/// `moc bench ...`.
#[derive(Args, Debug, Clone)]
pub struct BenchArgs {
    /// Which benchmark: `ppo`, `ppo-learning`, `sweep`, `moc-overhead`.
    pub which: String,
    /// Env for the training benchmarks.
    #[arg(long, default_value = "classic/pendulum")]
    pub env: String,
    /// Env steps for the training benchmarks (default 20,000; `ppo-learning`: 100,000).
    #[arg(long)]
    pub steps: Option<u64>,
    /// `ppo`: run the peer (SB3) before moc in every pair and print the ratios.
    #[arg(long)]
    pub peer: bool,
    /// `ppo`: measurements (pairs with `--peer`); min / median / max are printed.
    #[arg(long, default_value_t = 5)]
    pub pairs: usize,
    /// `ppo`: threads stepping the env copies of the run.
    #[arg(long, default_value_t = 1)]
    pub threads: usize,
    /// `ppo`: directory of the peer scripts (default `$MOC_PEERS`, else `../shared/peers`).
    #[arg(long)]
    pub peers: Option<PathBuf>,
    /// `ppo`, `ppo-learning`: agent settings over the benchmark's, `KEY=VALUE` (e.g.
    /// `activation=relu`).
    #[arg(long = "set")]
    pub set: Vec<String>,
    /// `ppo-learning`: seeds `0..N` (a side).
    #[arg(long, default_value_t = 10)]
    pub seeds: usize,
    /// `sweep`: parallel runs compared with one at a time.
    #[arg(long, default_value_t = 2)]
    pub jobs: usize,
}

/// Parses the arguments, runs the command, maps every error to one line and exit code 2.
pub fn main() -> ExitCode {
    crate::link_builtin_plugins();
    let cli = Cli::parse();
    match run(cli) {
        Ok(()) => ExitCode::SUCCESS,
        Err(e) => {
            eprintln!("moc: error: {}", one_line(&e));
            ExitCode::from(2)
        }
    }
}

fn one_line(e: &anyhow::Error) -> String {
    let mut s = e.to_string();
    for cause in e.chain().skip(1) {
        let c = cause.to_string();
        if !s.contains(&c) {
            s.push_str(": ");
            s.push_str(&c);
        }
    }
    s.replace('\n', " ")
}

/// Runs a parsed command line.
pub fn run(cli: Cli) -> anyhow::Result<()> {
    for path in &cli.plugins {
        moc_api::native::host::load_plugin(path)?;
    }
    match cli.command {
        Command::Plugins { json } => print_plugins(json),
        Command::Env { command } => match command {
            EnvCommand::Describe { name } => crate::envcmd::describe(&name),
            EnvCommand::Bench { name, steps, seed } => crate::envcmd::bench(&name, steps, seed),
        },
        Command::Train(args) => crate::train::cli_train(&args),
        Command::Run(args) => crate::runner::cli_run(&args),
        Command::Report(args) => crate::report::cli_report(&args),
        Command::Bench(args) => crate::bench::cli_bench(&args),
    }
}

fn print_plugins(json: bool) -> anyhow::Result<()> {
    let plugins = moc_api::registry::plugins();
    if json {
        let list: Vec<serde_json::Value> = plugins
            .iter()
            .map(|p| {
                serde_json::json!({
                    "kind": p.kind,
                    "name": p.name,
                    "description": p.description,
                    "config": p.config,
                    "source": p.source,
                })
            })
            .collect();
        println!("{}", serde_json::to_string_pretty(&list)?);
    } else {
        let width = plugins.iter().map(|p| p.name.len()).max().unwrap_or(0);
        for p in &plugins {
            println!(
                "{:<17} {:<width$}  {}",
                p.kind.as_str(),
                p.name,
                p.description
            );
        }
    }
    Ok(())
}
