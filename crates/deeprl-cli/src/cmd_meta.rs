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
    /// ±5), navigation (RL: Navigation2D-v0 with a random goal in the unit square per task) or
    /// bandit (RL²: 5-armed Bernoulli bandits with U(0, 1) arm means, 10 pulls a trial) or mdp
    /// (RL²: random MDPs of 3 states and 2 actions, 10 episodes of 3 steps a trial).
    family: String,
    /// maml (second order), first_order, reptile, pretrained (joint training), or all (default:
    /// maml); pearl on navigation (its own settings: latent_dim, meta_batch, kl_weight, ...); rl2
    /// on bandit and mdp (their only method).
    #[arg(long)]
    method: Option<String>,
    /// Meta-updates (default: the config's, 70,000 as in the paper).
    #[arg(long)]
    iterations: Option<usize>,
    /// Seed of the initialisation, the training tasks and the evaluation tasks.
    #[arg(long, default_value_t = 0)]
    seed: u64,
    /// TOML file of settings (shots, inner_lr, inner_steps, meta_batch, meta_lr, hidden_sizes, ...).
    #[arg(long, value_name = "FILE")]
    config: Option<PathBuf>,
    /// A setting, e.g. --set shots=5. Repeatable. On navigation, --set tasks=skills --set
    /// skills_run=RUN meta-trains on the skills of a DIAYN run instead of goals (unsupervised
    /// meta-RL, §19.4; `deeprl train diayn --env Navigation2D-v0 -o reward_free=true`), still
    /// evaluated on goals; --set arena=1 walls the point in.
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
    match args.family.as_str() {
        "sinusoid" => sinusoid(args),
        "navigation" if args.method.as_deref() == Some("pearl") => pearl(args),
        "navigation" => navigation(args),
        "bandit" | "mdp" => rl2(args),
        other => bail!("unknown task family `{other}`: the families are: sinusoid, navigation, bandit, mdp"),
    }
}

/// The methods `--method` names among `known` (`all`: every one of them).
fn methods(arg: &str, known: &[MetaMethod]) -> Result<Vec<MetaMethod>> {
    let names: Vec<String> =
        known.iter().map(|m| serde_json::to_string(m).unwrap_or_default().replace('"', "")).collect();
    if arg == "all" {
        return Ok(known.to_vec());
    }
    match known.iter().zip(&names).find(|(_, n)| n.as_str() == arg) {
        Some((m, _)) => Ok(vec![*m]),
        None => bail!("--method {arg}: {} or all", names.join(", ")),
    }
}

fn progress_bar(quiet: bool, len: usize, name: String, unit: &str) -> Result<ProgressBar> {
    let bar = if quiet { ProgressBar::hidden() } else { ProgressBar::new(len as u64) };
    bar.set_style(
        ProgressStyle::with_template(&format!(
            "{{msg:>16}} [{{bar:30}}] {{pos}}/{{len}} {unit}, {{elapsed}} ({{eta}} left)"
        ))?
        .progress_chars("=> "),
    );
    bar.set_message(name);
    Ok(bar)
}

/// Writes `--plot` (each method's curve against adaptation steps) and `--json` (each method's
/// config and outcome).
fn write_outputs(
    args: &MetaArgs,
    curves: &[(MetaMethod, Vec<f64>)],
    labels: (&str, (&str, &str)),
    records: Vec<serde_json::Value>,
) -> Result<()> {
    if let Some(path) = &args.plot {
        let series: Vec<(String, Vec<(f64, f64)>)> = curves
            .iter()
            .map(|(m, c)| (format!("{m:?}"), c.iter().enumerate().map(|(s, &v)| (s as f64, v)).collect()))
            .collect();
        plot_lines(&series, labels.0, labels.1, path)?;
        println!("wrote {}", path.display());
    }
    if let Some(path) = &args.json {
        write_json_atomic(path, &records)?;
    }
    Ok(())
}

/// `deeprl meta sinusoid`: MAML and its relatives on the sinusoid regression tasks.
fn sinusoid(args: &MetaArgs) -> Result<ExitCode> {
    let mut config: MamlConfig = load_config(None, args.config.as_deref(), &args.sets)?;
    if let Some(n) = args.iterations {
        config.iterations = n;
    }
    let known = [MetaMethod::Maml, MetaMethod::FirstOrder, MetaMethod::Reptile, MetaMethod::Pretrained];
    let (mut curves, mut records) = (Vec::new(), Vec::new());
    for method in methods(args.method.as_deref().unwrap_or("maml"), &known)? {
        let run = MamlConfig { method, ..config.clone() };
        let bar = progress_bar(args.quiet, run.iterations, format!("{method:?}"), "meta-updates")?;
        let outcome: MetaOutcome = meta_train(&run, &SinusoidTasks, args.seed, &mut |i, loss| {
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
        curves.push((method, c.mse.clone()));
        records.push(serde_json::json!({"method": method, "config": run, "outcome": outcome}));
    }
    // A curve that diverges (an initialisation tuned for one step can blow up after several)
    // is cut where it leaves twice the error of no adaptation, so the others stay readable.
    let ceiling = 2.0 * curves.iter().map(|(_, c)| c[0]).fold(0.0, f64::max);
    for (_, c) in &mut curves {
        c.iter_mut().filter(|v| v.is_nan() || **v > ceiling).for_each(|v| *v = f64::NAN);
    }
    let title = format!("{}-shot sinusoid regression: test MSE while adapting", config.shots);
    write_outputs(args, &curves, (&title, ("gradient steps on the K points", "mean squared error")), records)?;
    Ok(ExitCode::SUCCESS)
}

/// `deeprl meta navigation`: MAML-RL on the 2-D navigation goals.
fn navigation(args: &MetaArgs) -> Result<ExitCode> {
    use deeprl_algos::meta::maml_rl::{MamlRlConfig, meta_train_navigation};
    let mut config: MamlRlConfig = load_config(None, args.config.as_deref(), &args.sets)?;
    if let Some(n) = args.iterations {
        config.iterations = n;
    }
    let known = [MetaMethod::Maml, MetaMethod::FirstOrder, MetaMethod::Pretrained];
    let (mut curves, mut records) = (Vec::new(), Vec::new());
    let chosen = methods(args.method.as_deref().unwrap_or("maml"), &known)
        .map_err(|e| anyhow::anyhow!("{e}; or pearl (on its own: its settings differ)"))?;
    for method in chosen {
        let run = MamlRlConfig { method, ..config.clone() };
        let bar = progress_bar(args.quiet, run.iterations, format!("{method:?}"), "meta-updates")?;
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
        curves.push((method, r.clone()));
        records.push(serde_json::json!({"method": method, "config": run, "outcome": outcome}));
    }
    let labels = ("2-D navigation: return while adapting to a new goal", ("policy-gradient steps", "return"));
    write_outputs(args, &curves, labels, records)?;
    Ok(ExitCode::SUCCESS)
}

/// `deeprl meta navigation --method pearl`: PEARL on the 2-D navigation goals, its return on
/// fresh goals against the episodes of context it has seen.
fn pearl(args: &MetaArgs) -> Result<ExitCode> {
    use deeprl_algos::meta::pearl::{PearlConfig, meta_train_pearl};
    let mut config: PearlConfig = load_config(None, args.config.as_deref(), &args.sets)?;
    if let Some(n) = args.iterations {
        config.iterations = n;
    }
    let bar = progress_bar(args.quiet, config.iterations, "PEARL".into(), "rounds")?;
    let outcome = meta_train_pearl(&config, args.seed, &mut |round, ret| {
        bar.set_position(round as u64);
        bar.set_message(format!("return {ret:.1}"));
    })?;
    bar.finish_and_clear();
    let r = &outcome.returns;
    let shown: Vec<String> = r.iter().map(|v| format!("{v:.1}")).collect();
    println!(
        "PEARL: return before adaptation (z from the prior) {:.1}, after 1 episode of context {:.1} (episodes 1..{}: {}; {:.1} s, {} goals)",
        r[0],
        r.get(1).copied().unwrap_or(f64::NAN),
        r.len(),
        shown.join(", "),
        outcome.seconds,
        config.eval_tasks
    );
    if let Some(path) = &args.plot {
        let series = vec![("PEARL".to_string(), r.iter().enumerate().map(|(k, &v)| (k as f64, v)).collect())];
        plot_lines(&series, "2-D navigation: PEARL on new goals", ("episodes of context", "return"), path)?;
        println!("wrote {}", path.display());
    }
    if let Some(path) = &args.json {
        write_json_atomic(path, &serde_json::json!({"method": "pearl", "config": config, "outcome": outcome}))?;
    }
    Ok(ExitCode::SUCCESS)
}

/// `deeprl meta bandit|mdp`: RL² on random Bernoulli bandits or random tabular MDPs, against
/// the baselines that learn within a trial (Thompson sampling and UCB1, or PSRL; and uniform
/// actions) on the same evaluation tasks.
fn rl2(args: &MetaArgs) -> Result<ExitCode> {
    use deeprl_algos::meta::rl2::{Rl2Config, meta_train};
    let family = args.family.as_str();
    if let Some(method) = args.method.as_deref().filter(|m| !matches!(*m, "rl2" | "all")) {
        bail!("--method {method}: the {family} family has one method, rl2");
    }
    let mut config = Rl2Config::load(family == "mdp", args.config.as_deref(), &args.sets)?;
    if let Some(n) = args.iterations {
        config.iterations = n;
    }
    let bar = progress_bar(args.quiet, config.iterations, "RL²".into(), "meta-updates")?;
    let (_, outcome) = meta_train(&config, args.seed, &mut |i, regret| {
        bar.set_position(i as u64);
        bar.set_message(format!("regret {regret:.2}"));
    })?;
    bar.finish_and_clear();
    let shown: Vec<String> = outcome.curves.iter().map(|c| format!("{} {:.3}", c.strategy, c.final_regret())).collect();
    let (task, unit) = if config.is_bandit() {
        (format!("{}-armed bandits, {} pulls", config.actions, config.episodes), "pull")
    } else {
        let (s, a, e, h) = (config.states, config.actions, config.episodes, config.episode_steps);
        (format!("MDPs of {s} states and {a} actions, {e} episodes of {h} steps"), "episode")
    };
    println!(
        "RL² on {task}: mean regret per trial {} ({:.1} s, {} evaluation tasks)",
        shown.join(", "),
        outcome.seconds,
        config.eval_trials
    );
    if let Some(path) = &args.plot {
        let series: Vec<(String, Vec<(f64, f64)>)> = outcome
            .curves
            .iter()
            .map(|c| (c.strategy.clone(), c.regret.iter().enumerate().map(|(t, &r)| ((t + 1) as f64, r)).collect()))
            .collect();
        let title = format!("RL² on {task}: regret within a trial");
        plot_lines(&series, &title, (unit, "mean cumulative regret"), path)?;
        println!("wrote {}", path.display());
    }
    if let Some(path) = &args.json {
        write_json_atomic(path, &serde_json::json!({"method": "rl2", "config": config, "outcome": outcome}))?;
    }
    Ok(ExitCode::SUCCESS)
}
