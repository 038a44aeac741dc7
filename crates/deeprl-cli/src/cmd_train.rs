//! `deeprl train`, `eval`, `render`, `plot` and `zoo`: training runs and what is done with them.

use std::path::PathBuf;
use std::process::ExitCode;
use std::time::Duration;

use anyhow::{Context, Result, bail};
use clap::Args;
use deeprl_algos::distributed::{BrokerSettings, run_remote_actor};
use deeprl_algos::harness::config::zoo_envs;
use deeprl_algos::harness::evaluate::{EvalReport, evaluate_agent};
use deeprl_algos::harness::plot::plot_runs;
use deeprl_algos::harness::run_dir::{CheckpointKind, EVAL_FILE};
use deeprl_algos::harness::{ProgressMode, interrupt};
use deeprl_algos::registry::transfer::{parse_ranges, randomized_env_fn};
use deeprl_algos::registry::{
    TrainInfo, TrainRequest, algorithms, eval_seed, load_agent, registry_env_fn, train_request,
};

use crate::cmd_env::parse_options;
use crate::gif_writer::write_gif;
use crate::gym_env::{self, run_dir_of};

/// Sets the number of threads candle uses (`--threads`, default 1) before any tensor work.
fn set_threads(n: usize) -> Result<()> {
    // SAFETY: called at the start of the command, before this process starts any thread.
    unsafe { deeprl_nn::set_num_threads(n) }.context("--threads")
}

/// Arguments of `deeprl train`.
#[derive(Args)]
pub struct TrainArgs {
    /// Algorithm (see `deeprl zoo`), e.g. reinforce. Not needed with --resume.
    #[arg(required_unless_present = "resume")]
    algo: Option<String>,
    /// Environment id, e.g. CartPole-v1 (see `deeprl envs`).
    #[arg(long, required_unless_present = "resume")]
    env: Option<String>,
    /// Environment option (Gymnasium keyword argument), e.g. --option map_name=8x8. Repeatable.
    #[arg(long = "option", short = 'o', value_name = "KEY=VALUE")]
    options: Vec<String>,
    /// TOML file of config keys, layered over the zoo preset.
    #[arg(long, value_name = "FILE")]
    config: Option<PathBuf>,
    /// Config override, layered last, e.g. --set learning_rate=3e-4. Repeatable.
    #[arg(long = "set", value_name = "KEY=VALUE")]
    sets: Vec<String>,
    /// Step budget (absolute: with --resume, the new total). Default: the config's total_steps.
    #[arg(long)]
    steps: Option<u64>,
    /// Run seed.
    #[arg(long, default_value_t = 0)]
    seed: u64,
    /// Print JSON lines (progress and a final summary) instead of a progress bar.
    #[arg(long)]
    quiet: bool,
    /// Folder in which the run directory is created.
    #[arg(long, default_value = "runs", value_name = "DIR")]
    runs_dir: PathBuf,
    /// Steps between evaluations during training (0: none).
    #[arg(long, default_value_t = 10_000)]
    eval_every: u64,
    /// Episodes per evaluation.
    #[arg(long, default_value_t = 10)]
    eval_episodes: usize,
    /// Stop once an evaluation during training reaches this mean return (the budget becomes a
    /// limit), e.g. --stop-at 475 on CartPole-v1.
    #[arg(long, value_name = "RETURN", allow_negative_numbers = true)]
    stop_at: Option<f64>,
    /// Steps between periodic checkpoints (0: only best and final).
    #[arg(long, default_value_t = 50_000)]
    checkpoint_every: u64,
    /// Ignore the zoo preset for this environment.
    #[arg(long)]
    no_zoo: bool,
    /// Leave the run-time state (environments mid-episode, replay buffer) out of checkpoints:
    /// they get smaller, and a later --resume restarts the environments (approximate).
    #[arg(long, conflicts_with = "resume")]
    no_resume_state: bool,
    /// Count the states training visits over observation coordinates 0 and 1 and write
    /// visitation.png (a heatmap) and visitation.json into the run directory
    #[arg(long)]
    visits: bool,
    /// Print where the training time went (environment, forward and backward passes,
    /// optimiser, buffers, logging; evaluations during training included) and write it to
    /// profile.json in the run directory.
    #[arg(long, conflicts_with = "seeds")]
    profile: bool,
    /// Continue this run directory from its latest checkpoint.
    #[arg(long, value_name = "RUN_DIR", conflicts_with_all = ["algo", "env", "config", "sets", "seed", "options"])]
    resume: Option<PathBuf>,
    /// Forward transfer: score RUN's policy on --env as it is (0-shot), then fine-tune a new run
    /// that starts from every layer of RUN that fits (its best checkpoint; its config is the
    /// default config). Written to transfer.json.
    #[arg(long, value_name = "RUN", conflicts_with = "resume")]
    init_from: Option<PathBuf>,
    /// With --init-from: a layer (e.g. pi.2, the policy head) or tensor to leave freshly
    /// initialised. Repeatable, or comma-separated.
    #[arg(long, value_name = "LAYER", value_delimiter = ',', requires = "init_from")]
    reinit: Vec<String>,
    /// Domain randomisation: draw this physical parameter anew each episode, uniformly in
    /// [LOW, HIGH] (NAME=VALUE fixes it), e.g. --randomize length=0.25:1.0. Repeatable; `deeprl
    /// env ID` lists an env's parameters. Evaluation draws from the same ranges.
    #[arg(long, value_name = "NAME=LOW:HIGH", conflicts_with = "resume")]
    randomize: Vec<String>,
    /// With --randomize: append the drawn parameters to every observation, so the policy knows
    /// its task (a contextual, multi-task policy: e.g. Navigation2D-v0's goal_x and goal_y).
    #[arg(long, requires = "randomize")]
    context: bool,
    /// Threads for the neural-network layer.
    #[arg(long, default_value_t = 1)]
    threads: usize,
    /// Train several seeds, one run each: `0..16` (end excluded) or `0,3,7`. Each run is the
    /// one `--seed S` would give.
    #[arg(long, value_name = "SEEDS", conflicts_with_all = ["seed", "resume"])]
    seeds: Option<String>,
    /// With --seeds: runs trained at once, one per core (jobs × threads must fit the cores).
    #[arg(long, default_value_t = 1, requires = "seeds")]
    jobs: usize,
}

/// Parses `--seeds`: `A..B` (B excluded) or a comma-separated list, no repeats.
fn parse_seeds(spec: &str) -> Result<Vec<u64>> {
    let number = |s: &str| s.trim().parse::<u64>().with_context(|| format!("--seeds {spec}: `{s}` is not a seed"));
    let seeds: Vec<u64> = match spec.split_once("..") {
        Some((a, b)) => (number(a)?..number(b)?).collect(),
        None => spec.split(',').map(number).collect::<Result<_>>()?,
    };
    if seeds.is_empty() || seeds.len() > 10_000 {
        bail!("--seeds {spec}: give between 1 and 10,000 seeds, e.g. 0..8");
    }
    let mut sorted = seeds.clone();
    sorted.sort_unstable();
    if let Some(w) = sorted.windows(2).find(|w| w[0] == w[1]) {
        bail!("--seeds {spec}: seed {} appears twice", w[0]);
    }
    Ok(seeds)
}

/// `deeprl train --seeds`: the request once per seed, `jobs` runs at a time on their own
/// threads (each run as it would be alone: the network layer's helpers never split a product
/// across two runs), then a table of the runs and their mean.
fn train_seeds(request: &TrainRequest, seeds: &[u64], jobs: usize, threads: usize) -> Result<ExitCode> {
    let cores = deeprl_core::resources::cores();
    if jobs == 0 || jobs * threads > cores {
        bail!(
            "--jobs {jobs} with --threads {threads} needs {} cores; this machine gives the process {cores}",
            jobs * threads
        );
    }
    if request.broker.is_some() {
        bail!("--seeds trains in one process; a learner over Redis takes one --seed");
    }
    let started = std::time::Instant::now();
    let next = std::sync::atomic::AtomicUsize::new(0);
    let results = std::sync::Mutex::new(Vec::new());
    std::thread::scope(|scope| {
        for _ in 0..jobs.min(seeds.len()) {
            scope.spawn(|| {
                loop {
                    let i = next.fetch_add(1, std::sync::atomic::Ordering::Relaxed);
                    let Some(&seed) = seeds.get(i) else { break };
                    let mut one = request.clone();
                    one.seed = seed;
                    let outcome = train_request(&one).map_err(|e| e.to_string());
                    match &outcome {
                        Ok(o) => eprintln!(
                            "seed {seed}: eval {:.2} ± {:.2} ({})",
                            o.eval.mean,
                            o.eval.std,
                            o.run_dir.display()
                        ),
                        Err(e) => eprintln!("seed {seed}: failed: {e}"),
                    }
                    if let Ok(mut r) = results.lock() {
                        r.push((seed, outcome));
                    }
                }
            });
        }
    });
    let mut results = results.into_inner().map_err(|_| anyhow::anyhow!("a training thread panicked"))?;
    results.sort_by_key(|r| r.0);
    println!("{:<8} {:>12} {:>10} {:>9}  run", "seed", "eval mean", "eval std", "time (s)");
    let mut means = Vec::new();
    for (seed, outcome) in &results {
        match outcome {
            Ok(o) => {
                means.push(o.eval.mean);
                let t = o.summary.wall_time_s;
                println!("{seed:<8} {:>12.2} {:>10.2} {t:>9.1}  {}", o.eval.mean, o.eval.std, o.run_dir.display());
            }
            Err(e) => println!("{seed:<8} failed: {e}"),
        }
    }
    let n = means.len().max(1) as f64;
    let mean = means.iter().sum::<f64>() / n;
    let std = (means.iter().map(|m| (m - mean).powi(2)).sum::<f64>() / n).sqrt();
    println!(
        "{} of {} seeds trained: eval {mean:.2} ± {std:.2} across seeds, {:.1} s wall time with {jobs} job(s)",
        means.len(),
        seeds.len(),
        started.elapsed().as_secs_f64()
    );
    if interrupt::interrupted() {
        return Ok(ExitCode::from(130));
    }
    Ok(if means.len() == seeds.len() { ExitCode::SUCCESS } else { ExitCode::FAILURE })
}

/// `deeprl train`.
pub fn train(args: &TrainArgs) -> Result<ExitCode> {
    train_over(args, None)
}

/// Arguments of `deeprl learner`.
#[derive(Args)]
pub struct LearnerArgs {
    #[command(flatten)]
    train: TrainArgs,
    #[command(flatten)]
    broker: BrokerArgs,
}

/// Where the broker is, for `deeprl learner` and `deeprl actor`.
#[derive(Args)]
pub struct BrokerArgs {
    /// Redis URL, e.g. redis://:PASSWORD@10.0.0.5:6379 (default: $DEEPRL_REDIS_URL, which keeps
    /// the password out of the process list). A server on another machine needs a password.
    #[arg(long, value_name = "URL")]
    redis: Option<String>,
    /// Name of the run learner and actors share (the Redis key prefix deeprl:RUN:).
    #[arg(long, default_value = "deeprl", value_name = "RUN")]
    run: String,
    /// Unconsumed messages the stream may hold before actors wait (a learner's value holds
    /// for its actors): more keeps a slow learner busy, fewer keeps the actors' policy
    /// fresher (IMPALA's policy lag is about half of it, in updates; at least twice its
    /// batch_unrolls).
    #[arg(long, default_value_t = 8)]
    max_len: usize,
    /// PEM file of the CA a rediss:// (TLS) server's certificate is signed by, for a private
    /// CA (default: $DEEPRL_REDIS_CA, else the public web roots).
    #[arg(long, value_name = "FILE")]
    redis_ca: Option<std::path::PathBuf>,
}

impl BrokerArgs {
    /// The checked broker settings (nothing connects yet).
    pub fn settings(&self) -> Result<BrokerSettings> {
        let url = match &self.redis {
            Some(url) => url.clone(),
            None => std::env::var("DEEPRL_REDIS_URL")
                .map_err(|_| anyhow::anyhow!("give --redis URL or set DEEPRL_REDIS_URL"))?,
        };
        if self.max_len == 0 {
            bail!("--max-len must be at least 1");
        }
        let mut settings = BrokerSettings::new(&url, &self.run)?;
        settings.max_len = self.max_len;
        settings.ca_file = self.redis_ca.clone().or_else(|| std::env::var_os("DEEPRL_REDIS_CA").map(Into::into));
        if settings.ca_file.is_some() && !url.starts_with("rediss://") {
            bail!("--redis-ca is for a rediss:// (TLS) URL");
        }
        Ok(settings)
    }
}

/// `deeprl learner`: trains from actors that connect over Redis.
pub fn learner(args: &LearnerArgs) -> Result<ExitCode> {
    let broker = args.broker.settings()?;
    eprintln!(
        "learner: run `{}` on {}; start actors with `deeprl actor --run {}`",
        broker.run,
        broker.redacted_url(),
        broker.run
    );
    train_over(&args.train, Some(broker))
}

/// Arguments of `deeprl actor`.
#[derive(Args)]
pub struct ActorArgs {
    #[command(flatten)]
    broker: BrokerArgs,
    /// This actor's id (its seeds derive from it): give each actor its own.
    #[arg(long, default_value_t = 0)]
    actor_id: u64,
    /// Seed of the actor's environments and action noise.
    #[arg(long, default_value_t = 0)]
    seed: u64,
    /// Stop after sending this many unrolls (default: until the learner finishes).
    #[arg(long)]
    max_unrolls: Option<u64>,
    /// Seconds to wait for a learner to publish the run.
    #[arg(long, default_value_t = 60.0)]
    wait: f64,
}

/// `deeprl actor`: acts for a learner over Redis until it finishes.
pub fn actor(args: &ActorArgs) -> Result<ExitCode> {
    let broker = args.broker.settings()?;
    if !(args.wait.is_finite() && args.wait >= 0.0) {
        bail!("--wait must be a number of seconds >= 0");
    }
    let sent =
        run_remote_actor(&broker, args.actor_id, args.seed, args.max_unrolls, Duration::from_secs_f64(args.wait))?;
    println!("actor {}: sent {sent} messages (unrolls or gradients)", args.actor_id);
    Ok(ExitCode::SUCCESS)
}

fn train_over(args: &TrainArgs, broker: Option<BrokerSettings>) -> Result<ExitCode> {
    set_threads(args.threads)?;
    if args.eval_episodes == 0 {
        bail!("--eval-episodes must be at least 1");
    }
    let mut request = TrainRequest::new(args.algo.as_deref().unwrap_or(""), args.env.as_deref().unwrap_or(""));
    request.env_options = parse_options(&args.options)?;
    request.config_file = args.config.clone();
    request.overrides = args.sets.clone();
    request.steps = args.steps;
    request.seed = args.seed;
    request.runs_dir = args.runs_dir.clone();
    request.resume = args.resume.clone();
    request.progress =
        if args.quiet { ProgressMode::JsonLines { min_interval: Duration::from_secs(1) } } else { ProgressMode::Bar };
    request.eval_every = args.eval_every;
    request.eval_episodes = args.eval_episodes;
    request.stop_at = args.stop_at;
    request.checkpoint_every = args.checkpoint_every;
    request.use_zoo = !args.no_zoo;
    request.resume_state = !args.no_resume_state;
    request.record_visits = args.visits;
    request.init_from = args.init_from.clone();
    request.reinit = args.reinit.clone();
    request.randomize = parse_ranges(&args.randomize)?;
    request.randomize_context = args.context;
    request.broker = broker;
    if let Some(id) = args.env.as_deref().and_then(gym_env::gym_id) {
        gym_env::check_no_options(id, &args.options, &args.randomize)?;
        request.env_fn = Some(gym_env::env_fn(id)?);
    } else if let Some(run) = &args.resume
        && args.env.is_none()
    {
        request.env_fn = gym_env::recorded_env_fn(run)?;
    }
    if let Some(spec) = &args.seeds {
        request.progress = ProgressMode::Silent;
        return train_seeds(&request, &parse_seeds(spec)?, args.jobs, args.threads);
    }
    deeprl_core::profile::enable(args.profile);
    let outcome = train_request(&request);
    deeprl_core::profile::enable(false);
    let outcome = outcome?;
    let s = &outcome.summary;
    let interrupted = interrupt::interrupted();
    let profile = s.profile.map(|p| profile_json(&p, s.wall_time_s));
    if let Some(profile) = &profile {
        deeprl_algos::harness::run_dir::write_json_atomic(&outcome.run_dir.join("profile.json"), profile)?;
    }
    if args.quiet {
        let line = serde_json::json!({
            "event": "done",
            "run_dir": outcome.run_dir.display().to_string(),
            "steps": s.steps,
            "episodes": s.episodes,
            "train_mean_return": s.mean_return,
            "eval_mean_return": outcome.eval.mean,
            "eval_std_return": outcome.eval.std,
            "stopped": s.stop_reason.as_ref().map(ToString::to_string),
            "wall_time_s": s.wall_time_s,
        });
        let mut line = line;
        if let Some(profile) = profile {
            line["profile"] = profile;
        }
        println!("{line}");
    } else {
        println!("run: {}", outcome.run_dir.display());
        println!("steps: {}  episodes: {}  time: {:.1} s", s.steps, s.episodes, s.wall_time_s);
        if let Some(reason) = &s.stop_reason {
            println!("stopped early: {reason}");
        }
        println!(
            "eval: {:.2} ± {:.2} over {} episodes",
            outcome.eval.mean,
            outcome.eval.std,
            outcome.eval.returns.len()
        );
        if let Some(p) = &s.profile {
            let share = |x: f64| if s.wall_time_s > 0.0 { 100.0 * x / s.wall_time_s } else { 0.0 };
            let phases: Vec<String> = deeprl_core::profile::Phase::ALL
                .iter()
                .map(|&ph| format!("{} {:.2} s ({:.0}%)", ph.name(), p.of(ph), share(p.of(ph))))
                .collect();
            let other = (s.wall_time_s - p.sum()).max(0.0);
            println!("profile: {}, other {other:.2} s ({:.0}%)", phases.join(", "), share(other));
        }
        if interrupted {
            println!("resume with: deeprl train --resume {}", outcome.run_dir.display());
        }
    }
    Ok(if interrupted { ExitCode::from(130) } else { ExitCode::SUCCESS })
}

/// The profile of a run as JSON: seconds and scope counts per phase, and the rest of the wall time.
fn profile_json(p: &deeprl_core::profile::Totals, wall_time_s: f64) -> serde_json::Value {
    let mut phases = serde_json::Map::new();
    for (i, phase) in deeprl_core::profile::Phase::ALL.iter().enumerate() {
        phases.insert(phase.name().into(), serde_json::json!({ "seconds": p.seconds[i], "calls": p.calls[i] }));
    }
    serde_json::json!({
        "wall_time_s": wall_time_s,
        "phases": phases,
        "other_seconds": (wall_time_s - p.sum()).max(0.0),
    })
}

/// Which checkpoint of a run to load.
#[derive(Clone, Copy, Debug, PartialEq, Eq, clap::ValueEnum)]
pub enum WhichCheckpoint {
    /// The end of training (or where it was interrupted).
    Final,
    /// The best evaluation during training (falls back to final).
    Best,
}

impl WhichCheckpoint {
    fn kind(self) -> CheckpointKind {
        match self {
            WhichCheckpoint::Final => CheckpointKind::Final,
            WhichCheckpoint::Best => CheckpointKind::Best,
        }
    }
}

/// Arguments of `deeprl eval`.
#[derive(Args)]
pub struct EvalArgs {
    /// A run directory (or a checkpoint folder inside one).
    run: PathBuf,
    /// Episodes to run.
    #[arg(long, default_value_t = 10)]
    episodes: usize,
    /// Seed of the first episode (episode i is reset with seed + i). Default: the run's
    /// evaluation seed.
    #[arg(long)]
    seed: Option<u64>,
    /// Which checkpoint of the run.
    #[arg(long, value_enum, default_value_t = WhichCheckpoint::Final)]
    checkpoint: WhichCheckpoint,
    /// Print the report as JSON.
    #[arg(long)]
    json: bool,
    /// Evaluate on this environment instead of the run's own (direct transfer, notes §15.1);
    /// its spaces must fit the agent's networks. The run's eval.json is left as it is.
    #[arg(long)]
    env: Option<String>,
    /// With --env: an option of that environment, e.g. --option g=12. Repeatable.
    #[arg(long = "option", short = 'o', value_name = "KEY=VALUE", requires = "env")]
    options: Vec<String>,
    /// Physical parameters for the evaluation episodes instead of the run's (NAME=VALUE, or
    /// NAME=LOW:HIGH drawn each episode), e.g. --randomize length=1.5. Repeatable.
    #[arg(long, value_name = "NAME=LOW:HIGH")]
    randomize: Vec<String>,
    /// Threads for the neural-network layer.
    #[arg(long, default_value_t = 1)]
    threads: usize,
}

/// `deeprl eval`.
pub fn eval(args: &EvalArgs) -> Result<ExitCode> {
    set_threads(args.threads)?;
    if args.episodes == 0 {
        bail!("--episodes must be at least 1");
    }
    let other_env = if let Some(id) = args.env.as_deref().and_then(gym_env::gym_id) {
        gym_env::check_no_options(id, &args.options, &args.randomize)?;
        Some(gym_env::env_fn(id)?)
    } else if args.env.is_some() || !args.randomize.is_empty() {
        let info = TrainInfo::read(&run_dir_of(&args.run)).ok();
        let context = info.as_ref().is_some_and(|i| i.randomize_context);
        let (id, options) = match (&args.env, &info) {
            (Some(id), _) => (id.clone(), parse_options(&args.options)?),
            (None, Some(info)) => (info.env_id.clone(), info.options()?),
            (None, None) => bail!("--randomize: {} has no train.json naming its env; give --env", args.run.display()),
        };
        let ranges = match (&args.randomize[..], &info) {
            ([], Some(info)) => info.ranges()?,
            (specs, _) => parse_ranges(specs)?,
        };
        Some(randomized_env_fn(&registry_env_fn(&id, &options), &ranges, context, None))
    } else {
        gym_env::recorded_env_fn(&args.run)?
    };
    // A gym: run's own env (made again from its train.json) is no transfer.
    let transfer = args.env.is_some() || !args.randomize.is_empty();
    // The loader cannot make a custom env to compare spaces with; a gym: run's can be.
    if transfer
        && let Some(other) = &other_env
        && let Some(own) = gym_env::recorded_env_fn(&args.run)?
        && let Ok(info) = TrainInfo::read(&run_dir_of(&args.run))
    {
        deeprl_algos::registry::refuse_other_spaces(&args.run, &info.algo, &own, other)?;
    }
    let mut loaded = load_agent(&args.run, args.checkpoint.kind(), other_env).with_context(|| match &args.env {
        Some(id) => format!("loading {} to act on {id}", args.run.display()),
        None => format!("loading {}", args.run.display()),
    })?;
    for note in &loaded.notes {
        eprintln!("note: {note}");
    }
    let seed = args.seed.unwrap_or_else(|| eval_seed(loaded.info.as_ref().map_or(0, |i| i.seed)));
    let mut env = (loaded.env_fn)()?;
    let report = evaluate_agent(env.as_mut(), loaded.agent.as_mut(), args.episodes, seed)?;
    // eval.json is the run's score on its own environment; a transfer score is only printed.
    if let Some(run) = loaded.run_dir.as_ref().filter(|_| !transfer) {
        report.write_json(&run.join(EVAL_FILE))?;
    }
    print_report(&report, &loaded.checkpoint, args.json)?;
    Ok(ExitCode::SUCCESS)
}

fn print_report(report: &EvalReport, checkpoint: &std::path::Path, json: bool) -> Result<()> {
    if json {
        println!("{}", serde_json::to_string(report)?);
    } else {
        println!("checkpoint: {}", checkpoint.display());
        println!(
            "{}: {:.2} ± {:.2} over {} episodes (mean length {:.1})",
            report.env_id,
            report.mean,
            report.std,
            report.returns.len(),
            report.mean_length()
        );
    }
    Ok(())
}

/// Arguments of `deeprl render`.
#[derive(Args)]
pub struct RenderArgs {
    /// A run directory (or a checkpoint folder inside one).
    run: PathBuf,
    /// The GIF to write.
    #[arg(long, value_name = "FILE")]
    gif: PathBuf,
    /// Episodes to record, one after another.
    #[arg(long, default_value_t = 1)]
    episodes: usize,
    /// Seed of the first episode.
    #[arg(long, default_value_t = 0)]
    seed: u64,
    /// Which checkpoint of the run.
    #[arg(long, value_enum, default_value_t = WhichCheckpoint::Final)]
    checkpoint: WhichCheckpoint,
    /// Frames per second of the GIF (default: 4 for grid worlds, 30 otherwise).
    #[arg(long)]
    fps: Option<u32>,
    /// Threads for the neural-network layer.
    #[arg(long, default_value_t = 1)]
    threads: usize,
}

/// `deeprl render`: the deterministic policy's episodes as an animated GIF.
pub fn render(args: &RenderArgs) -> Result<ExitCode> {
    set_threads(args.threads)?;
    if args.episodes == 0 {
        bail!("--episodes must be at least 1");
    }
    let mut loaded = load_agent(&args.run, args.checkpoint.kind(), gym_env::recorded_env_fn(&args.run)?)?;
    for note in &loaded.notes {
        eprintln!("note: {note}");
    }
    let mut env = (loaded.env_fn)()?;
    let id = env.spec().id.clone();
    let limit = env.spec().max_episode_steps.unwrap_or(deeprl_algos::harness::evaluate::DEFAULT_MAX_EPISODE_STEPS);
    let mut obs = vec![0.0f32; env.observation_space().flat_dim()];
    let mut frames = Vec::new();
    let mut returns = Vec::new();
    for episode in 0..args.episodes {
        env.reset_into(Some(args.seed + episode as u64), &mut obs)?;
        loaded.agent.start_episode();
        let Some(first) = env.render() else { bail!("{id} cannot render itself, so it cannot be recorded") };
        frames.push(first);
        let mut total = 0.0;
        for _ in 0..limit {
            let action = loaded.agent.act(&obs, true)?;
            let outcome = env.step_into(&action, &mut obs)?;
            total += outcome.reward;
            frames.extend(env.render());
            if outcome.done() {
                break;
            }
        }
        returns.push(total);
    }
    let fps = args.fps.unwrap_or(if ["FrozenLake", "CliffWalking", "Taxi"].iter().any(|p| id.starts_with(p)) {
        4
    } else {
        30
    });
    write_gif(&args.gif, &frames, fps)?;
    let shown: Vec<String> = returns.iter().map(|r| format!("{r:.2}")).collect();
    println!("wrote {} ({} frames), returns: {}", args.gif.display(), frames.len(), shown.join(", "));
    Ok(ExitCode::SUCCESS)
}

/// Arguments of `deeprl plot`.
#[derive(Args)]
pub struct PlotArgs {
    /// Run directories; runs of the same algorithm, env and config are averaged over seeds
    /// (configs that differ are separate curves, labelled by the keys that differ).
    #[arg(required = true)]
    runs: Vec<PathBuf>,
    /// The PNG to write.
    #[arg(long, default_value = "curves.png", value_name = "FILE")]
    out: PathBuf,
    /// The metric to plot, e.g. rollout/episode_return (default: evaluation returns when every
    /// run has two, else the running mean of training returns).
    #[arg(long, value_name = "KEY")]
    metric: Option<String>,
}

/// `deeprl plot`.
pub fn plot(args: &PlotArgs) -> Result<ExitCode> {
    match &args.metric {
        Some(key) => deeprl_algos::harness::plot::plot_runs_metric(&args.runs, key, &args.out)?,
        None => plot_runs(&args.runs, &args.out)?,
    }
    println!("wrote {}", args.out.display());
    Ok(ExitCode::SUCCESS)
}

/// Arguments of `deeprl zoo`.
#[derive(Args)]
pub struct ZooArgs {
    /// Print JSON instead of a table.
    #[arg(long)]
    json: bool,
}

/// `deeprl zoo`: the algorithms and the environments each has a tuned preset for.
pub fn zoo(args: &ZooArgs) -> Result<ExitCode> {
    let mut rows = Vec::new();
    for entry in algorithms() {
        rows.push((entry.name, entry.description, zoo_envs(entry.name)?));
    }
    if args.json {
        let value: Vec<_> = rows
            .iter()
            .map(|(name, description, envs)| serde_json::json!({"algo": name, "description": description, "presets": envs}))
            .collect();
        println!("{}", serde_json::to_string_pretty(&value)?);
        return Ok(ExitCode::SUCCESS);
    }
    for (name, description, envs) in rows {
        println!("{name:<12} {description}");
        let presets = if envs.is_empty() { "(none)".to_string() } else { envs.join(", ") };
        println!("{:<12} presets: {presets}", "");
    }
    // The methods with commands of their own, so the zoo lists everything the library runs.
    let mut tabular: Vec<&str> = deeprl_algos::tabular::TabularAlgorithm::ALL.iter().map(|a| a.name()).collect();
    tabular.extend(deeprl_algos::value::fqi::FittedMethod::ALL.iter().map(|m| m.name()));
    tabular.push("empowerment");
    println!("\ntabular methods (deeprl tabular METHOD --env ID): {}", tabular.join(", "));
    let presets: Vec<String> =
        deeprl_algos::planning::PLANNER_PRESETS.iter().map(|p| format!("{} on {}", p.planner, p.env_id)).collect();
    println!("planners (deeprl plan PLANNER --env ID): {}", deeprl_algos::planning::PLANNERS.join(", "));
    println!("{:<12} presets: {}", "", presets.join(", "));
    println!(
        "meta-learners (deeprl meta FAMILY --method M): maml, first_order, reptile, pretrained on sinusoid; \
         maml, first_order, pretrained on navigation (Navigation2D-v0 goals); \
         rl2 on bandit (5-armed Bernoulli bandits, 10 pulls a trial) and mdp (random 3-state MDPs, 10 episodes)"
    );
    Ok(ExitCode::SUCCESS)
}
