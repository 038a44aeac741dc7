//! `deeprl plan`, run as a user would.

use std::process::{Command, Output};

fn deeprl(args: &[&str]) -> Output {
    Command::new(env!("CARGO_BIN_EXE_deeprl")).args(args).output().expect("the deeprl binary runs")
}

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
    assert!(err.contains("random-shooting, cem, mppi, mcts, ilqr"), "{err}");
}
