//! `deeprl bench meta`: the meta-RL methods on the same task family over seeds (notes §18):
//! returns on fresh Navigation2D-v0 goals before and after adaptation (MAML and its relatives),
//! regret on fresh bandits within a trial (RL² against Thompson sampling and UCB1), wall time.

use std::path::Path;

use serde::Serialize;

use crate::harness::Result;
use crate::harness::plot::plot_lines;
use crate::meta::maml::MetaMethod;
use crate::meta::maml_rl::{MamlRlConfig, meta_train_navigation};
use crate::meta::pearl::{GoalFamily, PearlConfig, meta_train_pearl};
use crate::meta::rl2::{Rl2Config, Rl2Outcome, meta_train};

/// One method's results over the seeds.
#[derive(Clone, Debug, Serialize)]
pub struct MetaBenchRow {
    /// The method.
    pub method: MetaMethod,
    /// `returns[seed][s]`: the mean return on the evaluation goals after `s` adaptation steps.
    pub returns: Vec<Vec<f64>>,
    /// Meta-training seconds per seed.
    pub seconds: Vec<f64>,
}

fn mean_sd(v: &[f64]) -> (f64, f64) {
    let n = v.len().max(1) as f64;
    let m = v.iter().sum::<f64>() / n;
    (m, (v.iter().map(|x| (x - m) * (x - m)).sum::<f64>() / n).sqrt())
}

impl MetaBenchRow {
    /// Mean and population sd over seeds of the return after `steps` adaptation steps.
    pub fn after(&self, steps: usize) -> (f64, f64) {
        mean_sd(&self.returns.iter().filter_map(|r| r.get(steps).copied()).collect::<Vec<_>>())
    }
}

/// Hears each finished `(method, seed, returns after 0, 1, … steps, seconds)`.
pub type OnSeed<'a> = dyn FnMut(MetaMethod, u64, &[f64], f64) + 'a;

/// Meta-trains every method of `methods` with `config` for `seeds` seeds (0, 1, …); `on_seed`
/// hears each finished `(method, seed, returns, seconds)`.
pub fn run(
    config: &MamlRlConfig,
    methods: &[MetaMethod],
    seeds: u64,
    on_seed: &mut OnSeed<'_>,
) -> Result<Vec<MetaBenchRow>> {
    let mut rows = Vec::new();
    for &method in methods {
        let run = MamlRlConfig { method, ..config.clone() };
        let mut row = MetaBenchRow { method, returns: Vec::new(), seconds: Vec::new() };
        for seed in 0..seeds {
            let outcome = meta_train_navigation(&run, seed, &mut |_, _| {})?;
            on_seed(method, seed, &outcome.curve.returns, outcome.seconds);
            row.returns.push(outcome.curve.returns);
            row.seconds.push(outcome.seconds);
        }
        rows.push(row);
    }
    Ok(rows)
}

/// The markdown table: returns before, after one and after the last adaptation step (mean ± sd
/// over seeds), and meta-training time per seed.
pub fn markdown(rows: &[MetaBenchRow], eval_steps: usize) -> String {
    let mut out = format!(
        "| method | before adaptation | after 1 step | after {eval_steps} steps | meta-training per seed |\n|---|---|---|---|---|\n"
    );
    for row in rows {
        let cell = |(m, sd): (f64, f64)| format!("{m:.1} ± {sd:.1}");
        let (secs, _) = mean_sd(&row.seconds);
        out.push_str(&format!(
            "| {:?} ({} seeds) | {} | {} | {} | {secs:.1} s |\n",
            row.method,
            row.returns.len(),
            cell(row.after(0)),
            cell(row.after(1)),
            cell(row.after(eval_steps))
        ));
    }
    out
}

/// Each method's mean return against adaptation steps, as a PNG.
pub fn plot(rows: &[MetaBenchRow], out: &Path) -> Result<()> {
    let steps = rows.iter().flat_map(|r| r.returns.iter().map(Vec::len)).max().unwrap_or(0);
    let series: Vec<(String, Vec<(f64, f64)>)> = rows
        .iter()
        .map(|r| (format!("{:?}", r.method), (0..steps).map(|s| (s as f64, r.after(s).0)).collect()))
        .collect();
    plot_lines(
        &series,
        "Navigation2D-v0: mean return on new goals while adapting",
        ("policy-gradient steps", "return"),
        out,
    )
}

/// PEARL's results on one goal family over the seeds.
#[derive(Clone, Debug, Serialize)]
pub struct PearlBenchRow {
    /// The goal family.
    pub goals: GoalFamily,
    /// `returns[seed][k]`: the mean return on the evaluation goals of the episode after `k`
    /// episodes of context.
    pub returns: Vec<Vec<f64>>,
    /// Meta-training seconds per seed.
    pub seconds: Vec<f64>,
}

/// Hears each finished PEARL run: `(goal family, seed, returns of episodes 1, 2, …, seconds)`.
pub type OnPearlSeed<'a> = dyn FnMut(GoalFamily, u64, &[f64], f64) + 'a;

/// Meta-trains PEARL with `config` on each goal family of `families` for `seeds` seeds;
/// `on_seed` hears each finished `(family, seed, returns, seconds)`.
pub fn run_pearl(
    config: &PearlConfig,
    families: &[GoalFamily],
    seeds: u64,
    on_seed: &mut OnPearlSeed<'_>,
) -> Result<Vec<PearlBenchRow>> {
    let mut rows = Vec::new();
    for &goals in families {
        let run = PearlConfig { goals, ..config.clone() };
        let mut row = PearlBenchRow { goals, returns: Vec::new(), seconds: Vec::new() };
        for seed in 0..seeds {
            let outcome = meta_train_pearl(&run, seed, &mut |_, _| {})?;
            on_seed(goals, seed, &outcome.returns, outcome.seconds);
            row.returns.push(outcome.returns);
            row.seconds.push(outcome.seconds);
        }
        rows.push(row);
    }
    Ok(rows)
}

/// The markdown table of [`run_pearl`]'s rows: the return of each episode on a fresh goal
/// (mean ± population sd over seeds), and meta-training time per seed.
pub fn pearl_markdown(rows: &[PearlBenchRow], episodes: usize) -> String {
    let mut out = String::from("| goals | episode 1 (z from the prior) |");
    for k in 1..episodes {
        out.push_str(&format!(" after {k} episode{} of context |", if k == 1 { "" } else { "s" }));
    }
    out.push_str(" meta-training per seed |\n|---|");
    out.push_str(&"---|".repeat(episodes + 1));
    out.push('\n');
    for row in rows {
        out.push_str(&format!("| {:?} ({} seeds) |", row.goals, row.returns.len()));
        for k in 0..episodes {
            let (m, sd) = mean_sd(&row.returns.iter().filter_map(|r| r.get(k).copied()).collect::<Vec<_>>());
            out.push_str(&format!(" {m:.1} ± {sd:.1} |"));
        }
        out.push_str(&format!(" {:.1} s |\n", mean_sd(&row.seconds).0));
    }
    out
}

/// One strategy's trial regret on RL²'s task family over the seeds (RL² and the baselines).
#[derive(Clone, Debug, Serialize)]
pub struct Rl2BenchRow {
    /// `rl2`, `thompson`, `ucb`, `psrl` or `uniform`.
    pub strategy: String,
    /// Mean regret of a whole trial on the evaluation tasks, per seed.
    pub regret: Vec<f64>,
    /// Mean regret after the first episode, per seed.
    pub first_episode: Vec<f64>,
    /// RL²'s meta-training seconds per seed (empty for the baselines).
    pub seconds: Vec<f64>,
}

/// Meta-trains RL² with `config` for `seeds` seeds (0, 1, …) and gathers every strategy's regret
/// on each seed's evaluation tasks; `on_seed` hears each finished `(seed, outcome)`.
pub fn run_rl2(config: &Rl2Config, seeds: u64, on_seed: &mut dyn FnMut(u64, &Rl2Outcome)) -> Result<Vec<Rl2BenchRow>> {
    let mut rows: Vec<Rl2BenchRow> = Vec::new();
    for seed in 0..seeds {
        let (_, outcome) = meta_train(config, seed, &mut |_, _| {})?;
        on_seed(seed, &outcome);
        for curve in &outcome.curves {
            let row = match rows.iter_mut().position(|r| r.strategy == curve.strategy) {
                Some(i) => &mut rows[i],
                None => {
                    rows.push(Rl2BenchRow {
                        strategy: curve.strategy.clone(),
                        regret: Vec::new(),
                        first_episode: Vec::new(),
                        seconds: Vec::new(),
                    });
                    rows.last_mut().expect("just pushed")
                }
            };
            row.regret.push(curve.final_regret());
            row.first_episode.push(curve.regret.first().copied().unwrap_or(0.0));
            if curve.strategy == "rl2" {
                row.seconds.push(outcome.seconds);
            }
        }
    }
    Ok(rows)
}

/// The markdown table of [`run_rl2`]' rows (mean ± population sd over seeds).
pub fn rl2_markdown(rows: &[Rl2BenchRow], config: &Rl2Config) -> String {
    let mut out = format!(
        "| strategy | regret after episode 1 | regret per trial ({} episodes) | meta-training per seed |\n|---|---|---|---|\n",
        config.episodes
    );
    for row in rows {
        let cell = |v: &[f64]| {
            let (m, sd) = mean_sd(v);
            format!("{m:.3} ± {sd:.3}")
        };
        let secs = if row.seconds.is_empty() { "–".to_string() } else { format!("{:.1} s", mean_sd(&row.seconds).0) };
        out.push_str(&format!(
            "| {} ({} seeds) | {} | {} | {secs} |\n",
            row.strategy,
            row.regret.len(),
            cell(&row.first_episode),
            cell(&row.regret)
        ));
    }
    out
}
