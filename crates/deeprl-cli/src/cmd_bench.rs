//! `deeprl bench`: the benchmark suites of BENCHMARKS.md (see `deeprl_algos::bench`).

use std::path::PathBuf;
use std::process::ExitCode;

use anyhow::{Context, Result, bail};
use clap::Args;
use deeprl_algos::bench::robustness::{self, RobustnessSetup};
use deeprl_algos::bench::{BenchOptions, BenchResult, markdown_table, profile_table, run_job, suite, write_json};

/// Arguments of `deeprl bench`.
#[derive(Args)]
pub struct BenchArgs {
    /// Suite: envs, pg, value, model-based, distributed, exploration, mujoco or all; or
    /// robustness (domain randomisation against nominal training, a table and a plot), or meta
    /// (MAML, first-order MAML and multi-task training on Navigation2D-v0 goals over seeds;
    /// --steps sets the meta-updates, --eval-episodes the evaluation goals).
    suite: String,
    /// Run only the rows whose name (`algo/Env-v0` or `steps/Env-v0`) contains this text.
    #[arg(long, value_name = "TEXT")]
    only: Option<String>,
    /// Seeds per training row (0, 1, ...).
    #[arg(long, default_value_t = 5)]
    seeds: u64,
    /// Override every training row's step budget (a quick check; the reference figures then
    /// do not compare).
    #[arg(long)]
    steps: Option<u64>,
    /// Override every throughput row's step count.
    #[arg(long)]
    throughput_steps: Option<u64>,
    /// Episodes of each final deterministic evaluation.
    #[arg(long, default_value_t = 20)]
    eval_episodes: usize,
    /// Also run the rows marked long (MuJoCo training: hours on two cores).
    #[arg(long)]
    long: bool,
    /// Folder receiving the training runs.
    #[arg(long, default_value = "runs/bench", value_name = "DIR")]
    runs_dir: PathBuf,
    /// Write the results as JSON to this file.
    #[arg(long, value_name = "FILE")]
    json: Option<PathBuf>,
    /// Threads for the neural-network layer.
    #[arg(long, default_value_t = 1)]
    threads: usize,
    /// Exit non-zero when a row misses its target.
    #[arg(long)]
    strict: bool,
    /// Also print where each training row's time went: environment, forward and backward
    /// passes, optimiser, buffers, logging (the fast-path networks; candle's show as other).
    #[arg(long)]
    profile: bool,
    /// robustness: the task (CartPole-v1, its pole length; InvertedPendulum-v5, its motor's
    /// force, MuJoCo's `gain_scale`).
    #[arg(long, default_value = "CartPole-v1", value_name = "ID")]
    env: String,
    /// robustness, meta: where to write the plot (default: robustness.png or meta.png in --runs-dir).
    #[arg(long, value_name = "FILE.png")]
    plot: Option<PathBuf>,
}

/// `deeprl bench`.
pub fn bench(args: &BenchArgs) -> Result<ExitCode> {
    // SAFETY: called at the start of the command, before this process starts any thread.
    unsafe { deeprl_nn::set_num_threads(args.threads) }.context("--threads")?;
    if args.eval_episodes == 0 {
        bail!("--eval-episodes must be at least 1");
    }
    if args.suite != "robustness" && args.env != "CartPole-v1" {
        bail!("--env chooses the task of `deeprl bench robustness` only; suite `{}` has its own", args.suite);
    }
    if args.suite == "robustness" {
        return robustness(args);
    }
    if args.suite == "meta" {
        return meta(args);
    }
    let mut jobs = suite(&args.suite)?;
    let skipped_long = jobs.iter().filter(|j| j.long && !args.long).count();
    jobs.retain(|j| args.long || !j.long);
    if let Some(only) = &args.only {
        jobs.retain(|j| j.name().contains(only.as_str()));
        if jobs.is_empty() {
            bail!("no row of suite `{}` matches --only {only}", args.suite);
        }
    }
    if skipped_long > 0 {
        eprintln!("skipping {skipped_long} long row(s); add --long to run them");
    }
    let options = BenchOptions {
        seeds: args.seeds.max(1),
        steps: args.steps,
        throughput_steps: args.throughput_steps,
        eval_episodes: args.eval_episodes,
        runs_dir: args.runs_dir.clone(),
        profile: args.profile,
    };
    let mut results: Vec<BenchResult> = Vec::new();
    for (i, job) in jobs.iter().enumerate() {
        eprintln!("[{}/{}] {}", i + 1, jobs.len(), job.name());
        let result = run_job(job, &options, &mut |seed| {
            eprintln!(
                "    seed {}: {:.2} s, eval {:.1} ({} steps)",
                seed.seed, seed.train_seconds, seed.eval_return, seed.steps
            )
        })
        .with_context(|| format!("benchmark row {}", job.name()))?;
        if let Some(rate) = result.steps_per_s {
            eprintln!("    {rate:.0} steps/s");
        }
        results.push(result);
        // Keep what finished even if a later row fails or the run is interrupted.
        if let Some(path) = &args.json {
            write_json(&results, path)?;
        }
    }
    println!("{}", markdown_table(&results));
    if args.profile {
        println!("Where the training time went (all seeds):\n\n{}", profile_table(&results));
    }
    let missed: Vec<String> = results.iter().filter(|r| !r.passed).map(|r| r.job.name()).collect();
    if !missed.is_empty() {
        eprintln!("missed target: {}", missed.join(", "));
        if args.strict {
            return Ok(ExitCode::FAILURE);
        }
    }
    Ok(ExitCode::SUCCESS)
}

/// `deeprl bench robustness`: PPO on CartPole-v1 trained on the nominal pole and with its length
/// randomised, both scored across the range.
fn robustness(args: &BenchArgs) -> Result<ExitCode> {
    let mut setup = RobustnessSetup::for_env(&args.env)?;
    if let Some(steps) = args.steps {
        setup.steps = steps;
    }
    eprintln!(
        "robustness: {} on {}, {} steps per policy, nominal against {}, {} seeds",
        setup.algo, setup.env_id, setup.steps, setup.range, args.seeds
    );
    let report = robustness::run(&setup, args.seeds.max(1), args.eval_episodes, &args.runs_dir)?;
    println!("{}", report.markdown());
    println!(
        "training time: nominal {:.1} s, randomised {:.1} s (all seeds)",
        report.train_seconds.0, report.train_seconds.1
    );
    let plot = args.plot.clone().unwrap_or_else(|| args.runs_dir.join("robustness.png"));
    report.plot(&plot)?;
    println!("wrote {}", plot.display());
    if let Some(path) = &args.json {
        deeprl_algos::harness::run_dir::write_json_atomic(path, &report)?;
    }
    Ok(ExitCode::SUCCESS)
}

/// `deeprl bench meta`: the meta-RL methods over seeds: MAML and its relatives on
/// Navigation2D-v0 goals, RL² on random bandits.
fn meta(args: &BenchArgs) -> Result<ExitCode> {
    use deeprl_algos::bench::meta;
    use deeprl_algos::meta::maml::MetaMethod;
    use deeprl_algos::meta::maml_rl::MamlRlConfig;
    let mut config = MamlRlConfig::default();
    if let Some(steps) = args.steps {
        config.iterations = usize::try_from(steps).context("--steps")?;
    }
    config.eval_tasks = args.eval_episodes;
    let methods = [MetaMethod::Maml, MetaMethod::FirstOrder, MetaMethod::Pretrained];
    eprintln!(
        "meta: Navigation2D-v0, {} meta-updates of {} goals, {} evaluation goals, {} seeds, {} threads",
        config.iterations, config.meta_batch, config.eval_tasks, args.seeds, args.threads
    );
    let rows = meta::run(&config, &methods, args.seeds.max(1), &mut |method, seed, returns, seconds| {
        let shown: Vec<String> = returns.iter().map(|r| format!("{r:.1}")).collect();
        eprintln!("    {method:?} seed {seed}: {} ({seconds:.1} s)", shown.join(" → "));
    })?;
    println!("{}", meta::markdown(&rows, config.eval_steps));
    let plot = args.plot.clone().unwrap_or_else(|| args.runs_dir.join("meta.png"));
    if let Some(dir) = plot.parent().filter(|d| !d.as_os_str().is_empty()) {
        std::fs::create_dir_all(dir).with_context(|| dir.display().to_string())?;
    }
    meta::plot(&rows, &plot)?;
    println!("wrote {}", plot.display());
    // PEARL on its own goal family (the paper's semicircle) and on MAML's square.
    use deeprl_algos::meta::pearl::{GoalFamily, PearlConfig};
    let mut pearl = PearlConfig { eval_tasks: args.eval_episodes.max(1), ..PearlConfig::default() };
    if let Some(steps) = args.steps {
        pearl.iterations = usize::try_from(steps).context("--steps")?;
    }
    eprintln!(
        "meta: PEARL on Navigation2D-v0, {} rounds of {} gradient steps, {} evaluation goals",
        pearl.iterations, pearl.gradient_steps, pearl.eval_tasks
    );
    let families = [GoalFamily::Semicircle, GoalFamily::Square];
    let pearl_rows = meta::run_pearl(&pearl, &families, args.seeds.max(1), &mut |goals, seed, returns, seconds| {
        let shown: Vec<String> = returns.iter().map(|r| format!("{r:.1}")).collect();
        eprintln!("    PEARL {goals:?} seed {seed}: {} ({seconds:.1} s)", shown.join(" → "));
    })?;
    println!("{}", meta::pearl_markdown(&pearl_rows, pearl.eval_episodes));
    // RL² on the bandit family: --steps sets its PPO iterations too, --eval-episodes its
    // evaluation bandits (×100: a trial is a handful of pulls).
    let mut rl2 = deeprl_algos::meta::rl2::Rl2Config::default();
    if let Some(steps) = args.steps {
        rl2.iterations = usize::try_from(steps).context("--steps")?;
    }
    rl2.eval_trials = 100 * args.eval_episodes.max(1);
    eprintln!(
        "meta: RL² on {}-armed Bernoulli bandits, {} pulls, {} PPO iterations of {} trials, {} evaluation bandits",
        rl2.actions, rl2.episodes, rl2.iterations, rl2.trials_per_batch, rl2.eval_trials
    );
    let bandit_rows = meta::run_rl2(&rl2, args.seeds.max(1), &mut |seed, outcome| {
        let shown: Vec<String> =
            outcome.curves.iter().map(|c| format!("{} {:.3}", c.strategy, c.final_regret())).collect();
        eprintln!("    RL² seed {seed}: regret per trial {} ({:.1} s)", shown.join(", "), outcome.seconds);
    })?;
    println!("{}", meta::rl2_markdown(&bandit_rows, &rl2));
    if let Some(path) = &args.json {
        let value = serde_json::json!({"navigation": rows, "pearl": pearl_rows, "bandit": bandit_rows});
        deeprl_algos::harness::run_dir::write_json_atomic(path, &value)?;
    }
    Ok(ExitCode::SUCCESS)
}
