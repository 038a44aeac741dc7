//! `deeprl envs` and `deeprl env`.

use std::path::PathBuf;
use std::process::ExitCode;
use std::time::Instant;

use anyhow::{Context, Result, bail};
use clap::Args;
use deeprl_core::Env;
use deeprl_core::seeding::SeedSequence;
use deeprl_envs::golden::{GoldenFile, replay_file};
use deeprl_envs::registry::{EnvOptions, list_envs, make_with_options};
use indicatif::{ProgressBar, ProgressStyle};

use crate::gif_writer::write_gif;

/// Arguments of `deeprl envs`.
#[derive(Args)]
pub struct EnvsArgs {
    /// Print JSON instead of a table.
    #[arg(long)]
    json: bool,
}

/// Arguments of `deeprl env`.
#[derive(Args)]
pub struct EnvArgs {
    /// Registered environment id, e.g. CartPole-v1 (see `deeprl envs`).
    id: String,
    /// Number of episodes of the random policy.
    #[arg(long, default_value_t = 10)]
    episodes: usize,
    /// Seed for the environment and the random policy.
    #[arg(long, default_value_t = 0)]
    seed: u64,
    /// Write the first episode as an animated GIF.
    #[arg(long, value_name = "FILE")]
    gif: Option<PathBuf>,
    /// Replay every episode of a recording (start state + actions, in the format of
    /// Gymnasium golden files) and report deviations; exits non-zero on a mismatch.
    #[arg(long, value_name = "FILE.json", conflicts_with = "gif")]
    replay: Option<PathBuf>,
    /// Environment option (Gymnasium keyword argument), e.g. --option map_name=8x8. Repeatable.
    #[arg(long = "option", short = 'o', value_name = "KEY=VALUE")]
    options: Vec<String>,
    /// Print nothing but the final JSON summary.
    #[arg(long)]
    quiet: bool,
}

pub fn envs(args: &EnvsArgs) -> Result<ExitCode> {
    let infos = list_envs();
    if args.json {
        println!("{}", serde_json::to_string_pretty(&infos)?);
        return Ok(ExitCode::SUCCESS);
    }
    let limit = |l: Option<usize>| l.map_or("-".to_string(), |l| l.to_string());
    let threshold = |t: Option<f64>| t.map_or("-".to_string(), |t| t.to_string());
    println!("{:<28} {:<34} {:<28} {:>6} {:>9}", "id", "observation space", "action space", "limit", "threshold");
    for info in &infos {
        println!(
            "{:<28} {:<34} {:<28} {:>6} {:>9}",
            info.id,
            truncate(&info.observation_space.to_string(), 34),
            truncate(&info.action_space.to_string(), 28),
            limit(info.max_episode_steps),
            threshold(info.reward_threshold)
        );
        if !info.options.is_empty() {
            let opts: Vec<String> = info.options.iter().map(ToString::to_string).collect();
            println!("{:<28} options: {}", "", opts.join(", "));
        }
        if !info.parameters.is_empty() {
            let params: Vec<String> = info.parameters.iter().map(|(n, v)| format!("{n}={v}")).collect();
            println!("{:<28} parameters (--randomize): {}", "", params.join(", "));
        }
    }
    Ok(ExitCode::SUCCESS)
}

fn truncate(s: &str, n: usize) -> String {
    if s.chars().count() <= n { s.to_string() } else { format!("{}…", s.chars().take(n - 1).collect::<String>()) }
}

/// `KEY=VALUE` pairs of `--option` as environment options.
pub(crate) fn parse_options(pairs: &[String]) -> Result<EnvOptions> {
    let mut options = EnvOptions::new();
    for pair in pairs {
        let Some((key, value)) = pair.split_once('=') else {
            bail!("--option expects KEY=VALUE, got `{pair}`");
        };
        options.insert(key.trim(), value.trim())?;
    }
    Ok(options)
}

pub fn env(args: &EnvArgs) -> Result<ExitCode> {
    let options = parse_options(&args.options)?;
    let mut env = make_with_options(&args.id, &options)?;
    if let Some(path) = &args.replay {
        return replay(&mut env, &args.id, path);
    }
    if args.episodes == 0 {
        bail!("--episodes must be at least 1");
    }
    let seeds = SeedSequence::new(args.seed);
    let mut policy_rng = seeds.rng("random-policy");
    let action_space = env.action_space().clone();
    let mut obs = vec![0.0f32; env.observation_space().flat_dim()];
    let mut frames = Vec::new();
    let want_gif = args.gif.is_some();
    if want_gif && env.render().is_none() {
        bail!("{} cannot render itself, so --gif is not available for it", args.id);
    }
    let bar = if args.quiet || args.episodes < 20 {
        ProgressBar::hidden()
    } else {
        let bar = ProgressBar::new(args.episodes as u64);
        bar.set_style(
            ProgressStyle::with_template("{bar:40} {pos}/{len} episodes  {per_sec}  eta {eta}")
                .context("progress bar template")?,
        );
        bar
    };
    let (mut returns, mut lengths) = (Vec::new(), Vec::new());
    let start = Instant::now();
    let mut total_steps = 0usize;
    for episode in 0..args.episodes {
        env.reset_into(Some(seeds.env_seed(episode)), &mut obs)?;
        if want_gif && episode == 0 {
            frames.extend(env.render());
        }
        let (mut ret, mut len) = (0.0f64, 0usize);
        loop {
            let action = action_space.sample(&mut policy_rng);
            let out = env.step_into(&action, &mut obs)?;
            ret += out.reward;
            len += 1;
            if want_gif && episode == 0 {
                frames.extend(env.render());
            }
            if out.done() {
                break;
            }
            if len >= 1_000_000 {
                bail!("{}: episode {episode} did not end within 1,000,000 steps", args.id);
            }
        }
        total_steps += len;
        returns.push(ret);
        lengths.push(len as f64);
        bar.inc(1);
    }
    bar.finish_and_clear();
    let secs = start.elapsed().as_secs_f64();
    let (mean_r, std_r) = mean_std(&returns);
    let (mean_l, _) = mean_std(&lengths);
    let min_r = returns.iter().copied().fold(f64::INFINITY, f64::min);
    let max_r = returns.iter().copied().fold(f64::NEG_INFINITY, f64::max);
    let summary = serde_json::json!({
        "env": args.id, "episodes": args.episodes, "seed": args.seed,
        "mean_return": mean_r, "std_return": std_r, "min_return": min_r, "max_return": max_r,
        "mean_length": mean_l, "steps": total_steps, "steps_per_s": total_steps as f64 / secs.max(1e-9),
    });
    if args.quiet {
        println!("{summary}");
    } else {
        println!("{} with a random policy, {} episodes (seed {}):", args.id, args.episodes, args.seed);
        println!("  return  {mean_r:.2} ± {std_r:.2}  (min {min_r:.2}, max {max_r:.2})");
        println!("  length  {mean_l:.1} steps on average, {total_steps} steps in all");
    }
    if let Some(path) = &args.gif {
        write_gif(path, &frames, env_fps(&args.id))?;
        if !args.quiet {
            println!("  wrote {} ({} frames)", path.display(), frames.len());
        }
    }
    Ok(ExitCode::SUCCESS)
}

fn env_fps(id: &str) -> u32 {
    if id.starts_with("FrozenLake") || id.starts_with("CliffWalking") || id.starts_with("Taxi") { 4 } else { 30 }
}

fn mean_std(xs: &[f64]) -> (f64, f64) {
    let n = xs.len().max(1) as f64;
    let mean = xs.iter().sum::<f64>() / n;
    let var = xs.iter().map(|x| (x - mean) * (x - mean)).sum::<f64>() / n;
    (mean, var.sqrt())
}

fn replay(env: &mut Box<dyn Env>, id: &str, path: &PathBuf) -> Result<ExitCode> {
    let file = GoldenFile::load(path)?;
    if file.env != id {
        eprintln!("note: {} was recorded from {}, replaying it against {id}", path.display(), file.env);
    }
    let reports = replay_file(env, &file)?;
    let mut failed = 0;
    for (i, report) in reports.iter().enumerate() {
        println!("episode {i}: {report}");
        if !report.passed() {
            failed += 1;
        }
    }
    println!("{} of {} episodes match {}", reports.len() - failed, reports.len(), path.display());
    println!("tolerance: {}", file.tolerance());
    Ok(if failed == 0 { ExitCode::SUCCESS } else { ExitCode::FAILURE })
}
