//! `deeprl meta`: gradient-based meta-learning on regression task families (MAML, first-order
//! MAML, Reptile, and the joint-training baseline), with adaptation curves.

use std::path::PathBuf;
use std::process::ExitCode;

use anyhow::{Context, Result, bail};
use clap::Args;
use deeprl_algos::harness::load_config;
use deeprl_algos::harness::plot::plot_lines;
use deeprl_algos::harness::run_dir::write_json_atomic;
use deeprl_algos::meta::maml::{MamlConfig, MetaMethod, MetaOutcome, meta_train};
use deeprl_algos::meta::sinusoid::SinusoidTasks;
use indicatif::{ProgressBar, ProgressStyle};

/// Arguments of `deeprl meta`.
#[derive(Args)]
pub struct MetaArgs {
    /// The task family: sinusoid (regression, Finn et al. 2017: amplitude 0.1–5, phase 0–π, x in
    /// ±5) or navigation (RL: Navigation2D-v0 with a random goal in the unit square per task).
    family: String,
    /// maml (second order), first_order, reptile, pretrained (joint training), or all.
    #[arg(long, default_value = "maml")]
    method: String,
    /// Meta-updates (default: the config's, 70,000 as in the paper).
    #[arg(long)]
    iterations: Option<usize>,
    /// Seed of the initialisation, the training tasks and the evaluation tasks.
    #[arg(long, default_value_t = 0)]
    seed: u64,
    /// TOML file of settings (shots, inner_lr, inner_steps, meta_batch, meta_lr, hidden_sizes, ...).
    #[arg(long, value_name = "FILE")]
    config: Option<PathBuf>,
    /// A setting, e.g. --set shots=5. Repeatable.
    #[arg(long = "set", value_name = "KEY=VALUE")]
    sets: Vec<String>,
    /// Write the adaptation curves as a PNG.
    #[arg(long, value_name = "FILE.png")]
    plot: Option<PathBuf>,
    /// Write the outcomes (curves, training losses, learned parameters) as JSON.
    #[arg(long, value_name = "FILE.json")]
    json: Option<PathBuf>,
    /// No progress bar.
    #[arg(long)]
    quiet: bool,
    /// Threads: 2 computes the meta-batch's tasks on both cores (the same results as 1).
    #[arg(long, default_value_t = 1)]
    threads: usize,
}

/// `deeprl meta`.
pub fn meta(args: &MetaArgs) -> Result<ExitCode> {
    // SAFETY: called at the start of the command, before this process starts any thread.
    unsafe { deeprl_nn::set_num_threads(args.threads) }.context("--threads")?;
    if args.family == "navigation" {
        return navigation(args);
    }
    if args.family != "sinusoid" {
        bail!("unknown task family `{}`: the families are: sinusoid, navigation", args.family);
    }
    let mut config: MamlConfig = load_config(None, args.config.as_deref(), &args.sets)?;
    if let Some(n) = args.iterations {
        config.iterations = n;
    }
    let methods = match args.method.as_str() {
        "all" => vec![MetaMethod::Maml, MetaMethod::FirstOrder, MetaMethod::Reptile, MetaMethod::Pretrained],
        one => vec![
            serde_json::from_value(serde_json::Value::String(one.into()))
                .map_err(|_| anyhow::anyhow!("--method {one}: maml, first_order, reptile, pretrained or all"))?,
        ],
    };
    let mut outcomes: Vec<(MetaMethod, MetaOutcome)> = Vec::new();
    for method in methods {
        let run = MamlConfig { method, ..config.clone() };
        let bar = if args.quiet { ProgressBar::hidden() } else { ProgressBar::new(run.iterations as u64) };
        bar.set_style(
            ProgressStyle::with_template("{msg:>12} [{bar:30}] {pos}/{len} meta-updates, {elapsed} ({eta} left)")?
                .progress_chars("=> "),
        );
        bar.set_message(format!("{method:?}"));
        let outcome = meta_train(&run, &SinusoidTasks, args.seed, &mut |i, loss| {
            bar.set_position(i as u64);
            bar.set_message(format!("loss {loss:.3}"));
        })?;
        bar.finish_and_clear();
        let c = &outcome.curve;
        let one = c.mse.get(1).copied().unwrap_or(f64::NAN);
        let ci = c.ci95.get(1).copied().unwrap_or(f64::NAN);
        println!(
            "{method:?}: MSE before adaptation {:.3}, after 1 step {one:.3} ± {ci:.3}, after {} steps {:.3} ({:.1} s, {} tasks, K = {})",
            c.mse[0], run.eval_steps, c.mse[run.eval_steps], outcome.seconds, run.eval_tasks, run.shots
        );
        outcomes.push((method, outcome));
    }
    if let Some(path) = &args.plot {
        // A curve that diverges (an initialisation tuned for one step can blow up after several)
        // is cut where it leaves twice the error of no adaptation, so the others stay readable.
        let ceiling = 2.0 * outcomes.iter().map(|(_, o)| o.curve.mse[0]).fold(0.0, f64::max);
        let series: Vec<(String, Vec<(f64, f64)>)> = outcomes
            .iter()
            .map(|(m, o)| {
                let line =
                    o.curve.mse.iter().enumerate().map(|(s, &v)| (s as f64, if v <= ceiling { v } else { f64::NAN }));
                (format!("{m:?}"), line.collect())
            })
            .collect();
        let title = format!("{}-shot sinusoid regression: test MSE while adapting", config.shots);
        plot_lines(&series, &title, ("gradient steps on the K points", "mean squared error"), path)?;
        println!("wrote {}", path.display());
    }
    if let Some(path) = &args.json {
        let value: Vec<_> = outcomes
            .iter()
            .map(|(m, o)| serde_json::json!({"method": m, "config": MamlConfig { method: *m, ..config.clone() }, "outcome": o}))
            .collect();
        write_json_atomic(path, &value)?;
    }
    Ok(ExitCode::SUCCESS)
}

fn progress_bar(quiet: bool, len: usize, name: String) -> Result<ProgressBar> {
    let bar = if quiet { ProgressBar::hidden() } else { ProgressBar::new(len as u64) };
    bar.set_style(
        ProgressStyle::with_template("{msg:>16} [{bar:30}] {pos}/{len} meta-updates, {elapsed} ({eta} left)")?
            .progress_chars("=> "),
    );
    bar.set_message(name);
    Ok(bar)
}

/// `deeprl meta navigation`: MAML-RL on the 2-D navigation goals.
fn navigation(args: &MetaArgs) -> Result<ExitCode> {
    use deeprl_algos::meta::maml_rl::{MamlRlConfig, MetaRlOutcome, meta_train_navigation};
    let mut config: MamlRlConfig = load_config(None, args.config.as_deref(), &args.sets)?;
    if let Some(n) = args.iterations {
        config.iterations = n;
    }
    let methods = match args.method.as_str() {
        "all" => vec![MetaMethod::Maml, MetaMethod::FirstOrder, MetaMethod::Pretrained],
        "reptile" => bail!("--method reptile: for navigation, maml, first_order, pretrained or all"),
        one => vec![
            serde_json::from_value(serde_json::Value::String(one.into()))
                .map_err(|_| anyhow::anyhow!("--method {one}: maml, first_order, pretrained or all"))?,
        ],
    };
    let mut outcomes: Vec<(MetaMethod, MetaRlOutcome)> = Vec::new();
    for method in methods {
        let run = MamlRlConfig { method, ..config.clone() };
        let bar = progress_bar(args.quiet, run.iterations, format!("{method:?}"))?;
        let outcome = meta_train_navigation(&run, args.seed, &mut |i, ret| {
            bar.set_position(i as u64);
            bar.set_message(format!("return {ret:.1}"));
        })?;
        bar.finish_and_clear();
        let r = &outcome.curve.returns;
        let shown: Vec<String> = r.iter().map(|v| format!("{v:.1}")).collect();
        println!(
            "{method:?}: return before adaptation {:.1}, after 1 step {:.1} (steps 0..{}: {}; {:.1} s, {} goals)",
            r[0],
            r.get(1).copied().unwrap_or(f64::NAN),
            run.eval_steps,
            shown.join(", "),
            outcome.seconds,
            run.eval_tasks
        );
        outcomes.push((method, outcome));
    }
    if let Some(path) = &args.plot {
        let series: Vec<(String, Vec<(f64, f64)>)> = outcomes
            .iter()
            .map(|(m, o)| (format!("{m:?}"), o.curve.returns.iter().enumerate().map(|(s, &v)| (s as f64, v)).collect()))
            .collect();
        plot_lines(
            &series,
            "2-D navigation: return while adapting to a new goal",
            ("policy-gradient steps", "return"),
            path,
        )?;
        println!("wrote {}", path.display());
    }
    if let Some(path) = &args.json {
        let value: Vec<_> = outcomes
            .iter()
            .map(|(m, o)| serde_json::json!({"method": m, "config": MamlRlConfig { method: *m, ..config.clone() }, "outcome": o}))
            .collect();
        write_json_atomic(path, &value)?;
    }
    Ok(ExitCode::SUCCESS)
}
