//! `deeprl plan`, run as a user would.

use crate::common::deeprl;

#[test]
fn cem_mpc_controls_pendulum_and_writes_a_gif() {
    let dir = std::env::temp_dir().join(format!("deeprl-cli-plan-{}", std::process::id()));
    std::fs::create_dir_all(&dir).unwrap();
    let gif = dir.join("pendulum.gif");
    let out =
        deeprl(&["plan", "cem", "--env", "Pendulum-v1", "--seed", "1", "--quiet", "--gif", gif.to_str().unwrap()]);
    assert!(out.status.success(), "{}", String::from_utf8_lossy(&out.stderr));
    let report: serde_json::Value = serde_json::from_slice(&out.stdout).expect("JSON report");
    assert_eq!(report["episode_lengths"][0], 200);
    // A random policy scores about -1200 on Pendulum; CEM-MPC with the true model swings up.
    assert!(report["mean_return"].as_f64().unwrap() > -400.0, "{report}");
    assert!(report["seconds_per_step"].as_f64().unwrap() > 0.0);
    assert_eq!(&std::fs::read(&gif).unwrap()[..6], b"GIF89a");
    std::fs::remove_dir_all(&dir).ok();
}

#[test]
fn unknown_planner_lists_the_planners() {
    let out = deeprl(&["plan", "dijkstra", "--env", "CartPole-v1"]);
    assert!(!out.status.success());
    let err = String::from_utf8_lossy(&out.stderr);
    assert!(err.contains("random-shooting, cem, mppi, mcts, ilqr, collocation, lqr"), "{err}");
}

/// The `return X` of each `episode i:` line and the `mean return Y` of the text report.
fn text_returns(stdout: &str) -> (Vec<f64>, f64) {
    let number = |s: &str| s.trim_end_matches([',', ';']).parse::<f64>().unwrap_or_else(|e| panic!("{s}: {e}"));
    let episodes = stdout
        .lines()
        .filter(|l| l.trim_start().starts_with("episode "))
        .map(|l| number(l.split("return ").nth(1).and_then(|r| r.split_whitespace().next()).unwrap()))
        .collect();
    let mean_line = stdout.lines().find(|l| l.contains("mean return ")).expect("a mean return line");
    let mean = number(mean_line.split("mean return ").nth(1).and_then(|r| r.split_whitespace().next()).unwrap());
    (episodes, mean)
}

#[test]
fn lqr_controls_linear_gaussian_better_than_zero_and_random_actions() {
    let out = deeprl(&["plan", "lqr", "--env", "LinearGaussian-v0", "--episodes", "3"]);
    assert!(out.status.success(), "{}", String::from_utf8_lossy(&out.stderr));
    let stdout = String::from_utf8_lossy(&out.stdout);
    assert!(stdout.starts_with("lqr on LinearGaussian-v0 (3 episodes, seed 0):"), "{stdout}");
    assert!(stdout.contains("planning per control step"), "{stdout}");
    let (returns, mean) = text_returns(&stdout);
    assert_eq!(returns.len(), 3, "{stdout}");
    assert!(stdout.matches(", 100 steps").count() == 3, "{stdout}");
    assert!((returns.iter().sum::<f64>() / 3.0 - mean).abs() < 0.01, "{stdout}");
    // Zero force from the same start states (`deeprl plan` resets episode i with env_seed(i)).
    let seeds = deeprl_core::seeding::SeedSequence::new(0);
    let mut env = deeprl_envs::make("LinearGaussian-v0").unwrap();
    let mut obs = [0.0f32; 2];
    let zero_action = deeprl_core::Action::Continuous(vec![0.0]);
    for (i, lqr_return) in returns.iter().enumerate() {
        env.reset_into(Some(seeds.env_seed(i)), &mut obs).unwrap();
        let mut zero_return = 0.0;
        loop {
            let outcome = env.step_into(&zero_action, &mut obs).unwrap();
            zero_return += outcome.reward;
            if outcome.done() {
                break;
            }
        }
        // The double integrator drifts off under zero force: its cost grows with t².
        assert!(*lqr_return > 0.5 * zero_return, "episode {i}: LQR {lqr_return}, zero force {zero_return}");
    }
    // `deeprl env` runs the random policy.
    let random = deeprl(&["env", "LinearGaussian-v0", "--episodes", "3", "--quiet"]);
    assert!(random.status.success(), "{}", String::from_utf8_lossy(&random.stderr));
    let random: serde_json::Value = serde_json::from_slice(&random.stdout).expect("JSON summary");
    let random_mean = random["mean_return"].as_f64().unwrap();
    assert!(mean > 0.5 * random_mean && mean > random_mean + 10.0, "LQR {mean}, random {random_mean}");
}

#[test]
fn lqr_on_a_nonlinear_env_is_a_clear_error() {
    let out = deeprl(&["plan", "lqr", "--env", "Pendulum-v1"]);
    assert!(!out.status.success());
    assert!(out.stdout.is_empty(), "{}", String::from_utf8_lossy(&out.stdout));
    let err = String::from_utf8_lossy(&out.stderr);
    assert!(err.contains("lqr plans on LinearGaussian-v0") && err.contains("not Pendulum-v1"), "{err}");
}

#[test]
fn collocation_mpc_swings_up_pendulum_and_reports_its_time_per_step() {
    let out = deeprl(&["plan", "collocation", "--env", "Pendulum-v1", "--episodes", "1", "--horizon", "20"]);
    assert!(out.status.success(), "{}", String::from_utf8_lossy(&out.stderr));
    let stdout = String::from_utf8_lossy(&out.stdout);
    assert!(stdout.starts_with("collocation on Pendulum-v1 (1 episodes, seed 0):"), "{stdout}");
    assert!(stdout.contains(", 200 steps"), "{stdout}");
    let (returns, mean) = text_returns(&stdout);
    assert_eq!(returns.len(), 1, "{stdout}");
    // A random policy scores about -1200 on Pendulum (`deeprl env Pendulum-v1`).
    assert!(mean > -400.0, "{stdout}");
    let ms: f64 = stdout
        .split("; ")
        .nth(1)
        .and_then(|t| t.strip_suffix(" ms planning per control step\n"))
        .unwrap_or_else(|| panic!("no time per step in ms: {stdout}"))
        .parse()
        .unwrap();
    assert!(ms > 0.0, "{stdout}");
}

/// With no flags, `deeprl plan mcts --env CartPole-v1` takes its preset, says so, and balances
/// the pole for the whole episode.
#[test]
fn mcts_with_its_preset_and_no_flags_solves_cart_pole() {
    let out = deeprl(&["plan", "mcts", "--env", "CartPole-v1"]);
    let err = String::from_utf8_lossy(&out.stderr);
    assert!(out.status.success(), "{err}");
    assert!(err.contains("using the mcts preset for CartPole-v1 (horizon 100"), "{err}");
    let stdout = String::from_utf8_lossy(&out.stdout);
    assert!(stdout.contains("episode 0: return 500.00"), "{stdout}");
}
