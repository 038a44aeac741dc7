//! Skew-Fit (notes §19.2): its weights against the closed form `p^α / Σ p^α`; on the U maze
//! without its goal, skewing the goal VAE (α = −1) makes the agent cover more of the maze and
//! keeps the proposed goals' entropy above plain maximum likelihood's (α = 0); config checks.

use std::path::Path;

use crate::common::one_thread;

use deeprl_algos::continuous::skew_fit::skew_weights;
use deeprl_algos::continuous::{SkewFit, SkewFitConfig};
use deeprl_algos::harness::{Agent, AlgoConfig, ProgressMode};
use deeprl_algos::registry::{TrainRequest, train_request};
use deeprl_core::{Action, Env};
use deeprl_envs::registry::EnvOptions;

#[test]
fn skew_weights_are_the_density_to_the_alpha_normalised() {
    let log_p = [0.5f64.ln(), 0.25f64.ln(), 0.25f64.ln()];
    // α = −1: w ∝ 1/p = (2, 4, 4).
    let w = skew_weights(&log_p, -1.0);
    for (got, want) in w.iter().zip([0.2, 0.4, 0.4]) {
        assert!((got - want).abs() < 1e-12, "{w:?}");
    }
    // α = −0.5: w ∝ p^−½ = (√2, 2, 2).
    let w = skew_weights(&log_p, -0.5);
    let total = 2f64.sqrt() + 4.0;
    assert!((w[0] - 2f64.sqrt() / total).abs() < 1e-12 && (w[1] - 2.0 / total).abs() < 1e-12, "{w:?}");
    // α = 0 is plain maximum likelihood: uniform resampling.
    assert!(skew_weights(&log_p, 0.0).iter().all(|v| (v - 1.0 / 3.0).abs() < 1e-12));
    // Log densities far below zero do not underflow.
    let w = skew_weights(&[-2000.0, -2001.0], -1.0);
    assert!((w[1] - std::f64::consts::E / (1.0 + std::f64::consts::E)).abs() < 1e-12, "{w:?}");
}

/// A seed-0 run of `steps` on the goal-less U maze: (maze cells visited, the last goal and state
/// entropies logged).
fn maze_run(alpha: &str, steps: u64, runs: &Path) -> (u64, f64, f64) {
    let mut request = TrainRequest::new("skew_fit", "PointMaze-v0");
    (request.steps, request.runs_dir, request.progress) = (Some(steps), runs.to_path_buf(), ProgressMode::Silent);
    (request.eval_every, request.checkpoint_every, request.eval_episodes) = (0, 0, 1);
    request.record_visits = true;
    request.env_options = EnvOptions::from_pairs(&[("goal", "false")]).unwrap();
    request.overrides = vec![format!("skew_alpha={alpha}")];
    let run = train_request(&request).unwrap().run_dir;
    let visits: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(run.join("visitation.json")).unwrap()).unwrap();
    let metrics = std::fs::read_to_string(run.join("metrics.csv")).unwrap();
    let last = |key: &str| {
        let line = metrics.lines().rfind(|l| l.split(',').nth(2) == Some(key)).unwrap();
        line.rsplit(',').next().unwrap().parse::<f64>().unwrap()
    };
    (visits["covered_cells"].as_u64().unwrap(), last("train/goal_entropy"), last("train/state_entropy"))
}

#[test]
fn skewed_goals_cover_more_of_the_maze_than_maximum_likelihood_goals() {
    one_thread();
    let runs = std::env::temp_dir().join(format!("deeprl-skew-fit-{}", std::process::id()));
    let _ = std::fs::remove_dir_all(&runs);
    // 10k steps, seed 0: 811 cells with α = −1 against 577 with α = 0 (of 4096); goal entropy
    // 4.76 against 3.94 nats, replayed states' 3.69 against 3.41.
    let (cells_skew, goals_skew, states_skew) = maze_run("-1.0", 10_000, &runs);
    let (cells_mle, goals_mle, states_mle) = maze_run("0.0", 10_000, &runs);
    eprintln!(
        "U maze: α = −1 {cells_skew} cells, H(goals) {goals_skew:.2}, H(states) {states_skew:.2}; \
         α = 0 {cells_mle} cells, {goals_mle:.2}, {states_mle:.2}"
    );
    assert!(cells_skew as f64 > 1.2 * cells_mle as f64, "cells: skewed {cells_skew}, MLE {cells_mle}");
    assert!(goals_skew > goals_mle + 0.3, "goal entropy: skewed {goals_skew}, MLE {goals_mle}");
    assert!(states_skew > states_mle, "state entropy: skewed {states_skew}, MLE {states_mle}");
    std::fs::remove_dir_all(&runs).unwrap();
}

#[test]
fn skew_fit_refuses_bad_configs_and_pursues_a_set_goal_on_plain_observations() {
    let maze = || deeprl_envs::make("PointMaze-v0").unwrap();
    for (bad, key) in [
        (SkewFitConfig { skew_alpha: 0.5, ..SkewFitConfig::default() }, "skew_alpha"),
        (SkewFitConfig { vae_every: 0, ..SkewFitConfig::default() }, "vae_every"),
        (SkewFitConfig { relabel_fraction: 1.5, ..SkewFitConfig::default() }, "relabel_fraction"),
    ] {
        let err = bad.validate().unwrap_err();
        assert!(err.contains(key), "{err}");
    }
    let mut with_bonus = SkewFitConfig::default();
    with_bonus.sac.exploration_bonus = deeprl_algos::nets::bonus::ExplorationBonus::Rnd;
    assert!(with_bonus.validate().unwrap_err().contains("exploration_bonus"));
    let wrong_goal = SkewFitConfig { eval_goal: vec![1.0, 2.0, 3.0], ..SkewFitConfig::default() };
    let err = SkewFit::new(wrong_goal, maze(), 0).unwrap_err().to_string();
    assert!(err.contains("eval_goal"), "{err}");
    let mut agent = SkewFit::new(SkewFitConfig::default(), maze(), 0).unwrap();
    assert!(agent.set_goal(&[1.0]).is_err());
    agent.set_goal(&[3.5, 3.5]).unwrap();
    let mut env = maze();
    let mut obs = vec![0.0; 2];
    env.reset_into(Some(0), &mut obs).unwrap();
    let Action::Continuous(a) = agent.act(&obs, true).unwrap() else { panic!("a Box action") };
    assert_eq!(a.len(), 2);
    assert!(agent.act(&[1.5, 1.5, 3.5, 3.5], true).is_ok(), "a goal-conditioned observation as it is");
}
