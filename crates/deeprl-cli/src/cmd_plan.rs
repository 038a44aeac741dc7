//! `deeprl plan`: a planner with a known model (a copy of the simulator) as the controller.

use std::path::PathBuf;
use std::process::ExitCode;

use anyhow::{Result, bail};
use clap::Args;
use deeprl_algos::planning::{PLANNERS, PlannerOptions, planner_preset, run_planner_with};
use indicatif::{ProgressBar, ProgressStyle};

use crate::gif_writer::write_gif;

/// Arguments of `deeprl plan`.
#[derive(Args)]
pub struct PlanArgs {
    /// Planner: random-shooting, cem, mppi, mcts, ilqr, collocation or lqr (LinearGaussian-v0).
    planner: String,
    /// Registered environment id (the planner plans on a copy of it).
    #[arg(long)]
    env: String,
    /// Planning horizon (rollout depth for MCTS); lqr plans over the whole episode. Unset
    /// options come from the planner's preset for the env (printed), else the defaults.
    #[arg(long)]
    horizon: Option<usize>,
    /// Candidate sequences (random shooting, CEM), samples (MPPI), simulations (MCTS) per step,
    /// or the random-shooting rollouts that initialise collocation.
    #[arg(long)]
    budget: Option<usize>,
    /// Optimisation rounds per control step (CEM, MPPI, iLQR, collocation).
    #[arg(long)]
    iterations: Option<usize>,
    /// UCT exploration constant (MCTS).
    #[arg(long)]
    exploration: Option<f64>,
    /// Episodes to run.
    #[arg(long, default_value_t = 1)]
    episodes: usize,
    /// Cap on steps per episode (the env's own time limit applies too).
    #[arg(long)]
    max_steps: Option<usize>,
    /// Seed of the planner and of the episodes' start states.
    #[arg(long, default_value_t = 0)]
    seed: u64,
    /// Write the first episode as an animated GIF.
    #[arg(long, value_name = "FILE")]
    gif: Option<PathBuf>,
    /// Print only a JSON summary.
    #[arg(long)]
    quiet: bool,
}

pub fn plan(args: &PlanArgs) -> Result<ExitCode> {
    if !PLANNERS.contains(&args.planner.as_str()) {
        bail!("unknown planner `{}`; choose one of {}", args.planner, PLANNERS.join(", "));
    }
    let preset = planner_preset(&args.planner, &args.env);
    let defaults = preset.map(PlannerOptions::from_preset).unwrap_or_default();
    let options = PlannerOptions {
        horizon: args.horizon.unwrap_or(defaults.horizon),
        budget: args.budget.unwrap_or(defaults.budget),
        iterations: args.iterations.unwrap_or(defaults.iterations),
        exploration: args.exploration.unwrap_or(defaults.exploration),
        episodes: args.episodes,
        max_steps: args.max_steps,
        seed: args.seed,
    };
    if let (Some(p), false) = (preset, args.quiet) {
        eprintln!(
            "using the {} preset for {} (horizon {}, budget {}, iterations {}, exploration {}; flags override it)",
            p.planner, p.env_id, p.horizon, p.budget, p.iterations, p.exploration
        );
    }
    let bar = if args.quiet {
        ProgressBar::hidden()
    } else {
        let bar = ProgressBar::new_spinner();
        bar.set_style(ProgressStyle::with_template("{spinner} episode {msg}  {pos} steps  {per_sec}")?);
        bar
    };
    let mut frames = Vec::new();
    let want_gif = args.gif.is_some();
    let report = run_planner_with(&args.planner, &args.env, &options, &mut |episode, env| {
        bar.set_message(format!("{}/{}", episode + 1, args.episodes));
        bar.inc(1);
        if want_gif && episode == 0 {
            frames.extend(env.render());
        }
    })?;
    bar.finish_and_clear();
    if args.quiet {
        println!("{}", serde_json::to_string(&report_json(&report))?);
    } else {
        println!("{} on {} ({} episodes, seed {}):", report.planner, report.env_id, args.episodes, args.seed);
        for (i, (r, l)) in report.episode_returns.iter().zip(&report.episode_lengths).enumerate() {
            println!("  episode {i}: return {r:.2}, {l} steps");
        }
        // LQR's table look-up takes well under a microsecond: show it in µs, not as 0.000 ms.
        let ms = report.seconds_per_step * 1e3;
        let timing = if ms >= 0.01 { format!("{ms:.3} ms") } else { format!("{:.2} µs", ms * 1e3) };
        println!("  mean return {:.2}; {timing} planning per control step", report.mean_return);
    }
    if let Some(path) = &args.gif {
        if frames.is_empty() {
            bail!("{} cannot render itself, so --gif is not available for it", args.env);
        }
        write_gif(path, &frames, 30)?;
        if !args.quiet {
            println!("  wrote {} ({} frames)", path.display(), frames.len());
        }
    }
    Ok(ExitCode::SUCCESS)
}

fn report_json(r: &deeprl_algos::planning::PlanReport) -> serde_json::Value {
    serde_json::json!({
        "planner": r.planner, "env": r.env_id, "episode_returns": r.episode_returns,
        "episode_lengths": r.episode_lengths, "mean_return": r.mean_return,
        "seconds_per_step": r.seconds_per_step,
    })
}
