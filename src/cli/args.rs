//! The command line as clap reads it: global flags and one variant per command.

use caql::backend::device::BackendChoice;
use clap::{Parser, Subcommand, ValueEnum};
use std::path::PathBuf;

#[derive(Parser)]
#[command(
    name = "caql",
    version,
    about = "Coordinated approximate Q-learning for robot teams under partial observability"
)]
pub struct Cli {
    /// No progress bars or step-by-step output.
    #[arg(long, global = true)]
    pub(crate) quiet: bool,
    /// Print a machine-readable JSON summary.
    #[arg(long, global = true)]
    pub(crate) json: bool,
    /// Worker threads (default: all cores; at most 4 per core). Results do not depend on it.
    #[arg(long, global = true)]
    pub(crate) threads: Option<usize>,
    /// Where beliefs and theta live: `auto` takes a hardware GPU adapter when one exists
    /// (and says which), else the CPU; `gpu` takes any adapter, software ones included.
    #[arg(long, global = true, value_enum, default_value_t = BackendArg::Auto)]
    pub(crate) backend: BackendArg,
    #[command(subcommand)]
    pub(crate) cmd: Cmd,
}

#[derive(Subcommand)]
pub(crate) enum Cmd {
    /// List the scenarios with their sizes.
    Scenarios,
    /// Draw a scenario's map with each robot's start and goal.
    Show { scenario: String },
    /// Run a random team and print reward, collisions and the belief step by step.
    Simulate {
        scenario: String,
        /// Steps to print (at most 1 000 000).
        #[arg(long, default_value_t = 20)]
        steps: usize,
        #[arg(long, default_value_t = 1)]
        seed: u64,
        #[arg(long, default_value_t = 2)]
        robots: usize,
        #[arg(long, value_parser = ["camera", "onboard"], default_value = "camera")]
        sensing: String,
    },
    /// Turn a Cassandra navigation `.POMDP` file into a caql map, or check it against one.
    Import {
        file: PathBuf,
        #[arg(short, long)]
        output: Option<PathBuf>,
        /// Regenerate the model from the imported map and report the largest difference.
        #[arg(long)]
        verify: bool,
    },
    /// Learn from a config and write a run folder (checkpoints on the way and on Ctrl-C).
    Train {
        /// The config (not with --resume, which reads the run folder's own).
        config: Option<PathBuf>,
        /// Go on from the run folder's checkpoint, ending as an uninterrupted run would.
        #[arg(long)]
        resume: Option<PathBuf>,
        /// Override a config key, e.g. --set learn.seed=3 (repeatable).
        #[arg(long = "set")]
        set: Vec<String>,
        /// Run folder (default: runs/<scenario>-<method>-s<seed>).
        #[arg(short, long)]
        out: Option<PathBuf>,
        /// Replace a finished or interrupted run in the run folder.
        #[arg(long)]
        force: bool,
        /// One rule per robot, comma-separated (caql, no-coord, greedy, fixed, stubborn,
        /// random): sets team.rules, e.g. --rules caql,fixed.
        #[arg(long)]
        rules: Option<String>,
    },
    /// Evaluate a run folder (its params.bin) or any checkpoint file with the paper's protocol.
    Eval {
        /// A run folder, or a params.bin or checkpoint.bin file.
        run: PathBuf,
        /// Override a config key of the evaluation, e.g. --set eval.trials=500 (repeatable).
        #[arg(long = "set")]
        set: Vec<String>,
        /// Choose joint actions by another method's rule on the same theta and history
        /// (e.g. central: what CAQL's theta is worth with coordination for free).
        #[arg(long, value_enum)]
        method: Option<MethodArg>,
        /// One rule per robot, comma-separated (caql, no-coord, greedy, fixed, stubborn,
        /// random): sets team.rules, e.g. --rules caql,fixed.
        #[arg(long)]
        rules: Option<String>,
    },
    /// Table I and Figure 3: every scenario x every method.
    Reproduce {
        /// A small run that finishes in minutes on 2 cores.
        #[arg(long)]
        quick: bool,
        /// Where the tables, figures and runs go (default: results, or results/quick with
        /// --quick, so that a quick run leaves the full-size tables as they are).
        #[arg(short, long)]
        out: Option<PathBuf>,
        /// Only these scenario ids (default: all six).
        #[arg(long, value_delimiter = ',')]
        scenarios: Vec<String>,
        /// Override a config key in every run, after `--quick`'s sizes (repeatable).
        #[arg(long = "set")]
        set: Vec<String>,
        /// Go on with the runs already in `<out>/runs`: finished ones are read back (and
        /// evaluated again), stopped ones resumed from their checkpoints, the rest trained.
        #[arg(long)]
        resume: bool,
    },
    /// Replay evaluation trials step by step into a JSON-lines trace (trial i is trial i of
    /// `caql eval`).
    Trace {
        /// A run folder, or a params.bin or checkpoint.bin file.
        run: PathBuf,
        /// Trials to keep.
        #[arg(long, default_value_t = 10)]
        trials: usize,
        /// Keep trials from this index on.
        #[arg(long, default_value_t = 0)]
        from: usize,
        /// Keep only trials that fail.
        #[arg(long, conflicts_with_all = ["succeeded", "stalled"])]
        failed: bool,
        /// Keep only trials that reach the goal.
        #[arg(long, conflicts_with = "stalled")]
        succeeded: bool,
        /// Keep only trials that fail stalled.
        #[arg(long)]
        stalled: bool,
        /// Every robot on another method's rule (as `caql eval --method`).
        #[arg(long, value_enum, conflicts_with = "rules")]
        method: Option<MethodArg>,
        /// One rule per robot (as `caql eval --rules`).
        #[arg(long)]
        rules: Option<String>,
        /// Override a config key of the evaluation (repeatable).
        #[arg(long = "set")]
        set: Vec<String>,
        #[arg(short, long)]
        out: PathBuf,
    },
    /// Draw a trace: .svg or .png (one step, or a strip of steps), .gif (an animation), .html
    /// (a self-contained page with a slider).
    Render {
        trace: PathBuf,
        /// The trial to draw (default: the trace's first).
        #[arg(long)]
        trial: Option<usize>,
        /// The step, or a range of steps `a..b` (end excluded) for a strip or an animation
        /// (default: the whole trial; a still picture shows its last step).
        #[arg(long)]
        steps: Option<String>,
        #[arg(short, long)]
        out: PathBuf,
    },
    /// Learning curves of runs (mean and band over seeds of each scenario and method).
    Plot {
        runs: Vec<PathBuf>,
        /// Output path without extension: writes .png and .svg.
        #[arg(short, long, default_value = "curves")]
        out: PathBuf,
    },
    /// Mixed teams: CAQL+X, X+X and CAQL+CAQL for each partner rule X, learnt and judged.
    Teams {
        /// Scenario ids, comma-separated (default: all six).
        #[arg(long, value_delimiter = ',')]
        scenarios: Vec<String>,
        /// Partner rules X, comma-separated.
        #[arg(
            long,
            value_delimiter = ',',
            default_value = "no-coord,fixed,stubborn,random"
        )]
        partners: Vec<String>,
        /// Seeds, comma-separated.
        #[arg(long, value_delimiter = ',', default_value = "1")]
        seeds: Vec<u64>,
        /// A small run that finishes in a minute (for CI).
        #[arg(long)]
        quick: bool,
        /// Override a config key in every run, after `--quick`'s sizes (repeatable).
        #[arg(long = "set")]
        set: Vec<String>,
        #[arg(short, long, default_value = "results/teams")]
        out: PathBuf,
        /// Go on with the runs already in `<out>/runs`: finished ones are read back (and
        /// judged again), stopped ones resumed from their checkpoints, the rest trained.
        #[arg(long)]
        resume: bool,
    },
    /// Seeds x scenarios x methods: here in parallel, or as a Slurm job array (--slurm).
    Sweep {
        #[arg(
            long,
            value_delimiter = ',',
            default_value = "isr,mit,pentagon,cit,suny,cmu"
        )]
        /// Scenario ids, comma-separated.
        scenarios: Vec<String>,
        /// Methods, comma-separated.
        #[arg(
            long,
            value_delimiter = ',',
            default_value = "caql,no-coord,greedy,central,qmdp"
        )]
        methods: Vec<String>,
        /// Seeds, comma-separated.
        #[arg(long, value_delimiter = ',', default_value = "1,2,3")]
        seeds: Vec<u64>,
        /// Runs at once on this machine (default: one per core, each on one thread).
        #[arg(long)]
        jobs: Option<usize>,
        /// Override a config key in every run (repeatable).
        #[arg(long = "set")]
        set: Vec<String>,
        /// The folder that receives one run folder per job.
        #[arg(short, long, default_value = "runs/sweep")]
        out: PathBuf,
        /// Write `<out>/sweep.sbatch` (one array task per run) instead of running.
        #[arg(long)]
        slurm: bool,
        /// Go on with a sweep already in `--out`: finished runs are kept (their missing
        /// evaluations made), stopped ones resumed from their checkpoints, the rest started.
        #[arg(long)]
        resume: bool,
    },
    /// Table I from run folders: mean ± std over seeds per scenario and method.
    Report {
        runs: Vec<PathBuf>,
        /// Also write the table as Markdown and JSON next to this path.
        #[arg(short, long)]
        out: Option<PathBuf>,
    },
    /// Env-steps per second per backend, scenario and number of environments.
    Bench {
        #[arg(long, value_delimiter = ',', default_value = "mit")]
        scenarios: Vec<String>,
        /// Numbers of environments, comma-separated (each at most 65 536).
        #[arg(long, value_delimiter = ',', default_value = "1,16,256,4096")]
        envs: Vec<usize>,
        /// Measured time per figure.
        #[arg(long, default_value_t = 1.0)]
        seconds: f64,
        /// Transitions each training step learns for before it is measured (default: half
        /// the config's learn.transitions, the middle of the run it describes).
        #[arg(long)]
        at: Option<u64>,
        /// Also write the results as JSON here.
        #[arg(short, long)]
        out: Option<PathBuf>,
        /// Instead: seconds of training until CAQL's return reaches this share of QMDP's
        /// (e.g. 0.95), evaluated every --quality-every transitions.
        #[arg(long)]
        quality: Option<f64>,
        /// Transitions between the evaluations of --quality.
        #[arg(long, default_value_t = 50_000)]
        quality_every: u64,
        /// Transitions at most for --quality.
        #[arg(long, default_value_t = 2_000_000)]
        quality_budget: u64,
        /// Trials per evaluation of --quality.
        #[arg(long, default_value_t = 500)]
        quality_trials: usize,
        /// Seeds of the --quality runs, comma-separated: one row per seed.
        #[arg(long, value_delimiter = ',', default_value = "1")]
        quality_seeds: Vec<u64>,
        /// Instead: the nearest-play search alone over this run's saved history, its newest
        /// --envs plays as the queries.
        #[arg(long)]
        history: Option<PathBuf>,
        /// Override a config key of every measured run, e.g. --set abap.m=24 or, for large E
        /// on a large GPU, --set memory_limit_bytes=42949672960 (repeatable).
        #[arg(long = "set")]
        set: Vec<String>,
    },
}

/// `--backend`.
#[derive(Debug, Clone, Copy, PartialEq, Eq, ValueEnum)]
pub(crate) enum BackendArg {
    Auto,
    Gpu,
    Cpu,
}

impl BackendArg {
    pub(crate) fn choice(self) -> BackendChoice {
        match self {
            BackendArg::Auto => BackendChoice::Auto,
            BackendArg::Gpu => BackendChoice::Gpu,
            BackendArg::Cpu => BackendChoice::Cpu,
        }
    }
    /// As written on the command line (for the commands a sweep writes).
    pub(crate) fn name(self) -> &'static str {
        match self {
            BackendArg::Auto => "auto",
            BackendArg::Gpu => "gpu",
            BackendArg::Cpu => "cpu",
        }
    }
}

/// A method's rule, as `--method` names it.
#[derive(Debug, Clone, Copy, PartialEq, Eq, ValueEnum)]
pub(crate) enum MethodArg {
    Caql,
    NoCoord,
    Greedy,
    Central,
    Qmdp,
}

impl MethodArg {
    pub(crate) fn name(self) -> &'static str {
        match self {
            MethodArg::Caql => "caql",
            MethodArg::NoCoord => "no-coord",
            MethodArg::Greedy => "greedy",
            MethodArg::Central => "central",
            MethodArg::Qmdp => "qmdp",
        }
    }
}
