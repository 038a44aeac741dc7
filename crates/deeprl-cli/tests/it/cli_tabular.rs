//! `deeprl tabular`, run as a user would.

use std::process::Output;

use crate::common::deeprl;

fn json_report(out: &Output) -> serde_json::Value {
    assert!(out.status.success(), "{}", String::from_utf8_lossy(&out.stderr));
    serde_json::from_slice(&out.stdout).expect("JSON report")
}

#[test]
fn value_iteration_and_q_learning_solve_deterministic_frozen_lake() {
    let env = ["--env", "FrozenLake-v1", "--option", "is_slippery=false"];
    let vi = json_report(&deeprl(&[&["tabular", "value-iteration"], &env[..], &["--json"]].concat()));
    // Six steps to the goal, reward 1 on arrival: V(start) = γ⁵ with the default γ = 0.99.
    let v0 = vi["greedy_start_value"].as_f64().unwrap();
    assert!((v0 - 0.99f64.powi(5)).abs() < 1e-6, "{v0}");
    let learned = json_report(&deeprl(
        &[&["tabular", "q-learning"], &env[..], &["--set", "episodes=1500", "--set", "seed=1", "--json"]].concat(),
    ));
    let returns = learned["eval_returns"].as_array().unwrap();
    assert!(returns.iter().all(|r| r.as_f64() == Some(1.0)), "greedy Q-learning policy reaches the goal");
    assert_eq!(learned["episode_returns"].as_array().unwrap().len(), 1500);

    let text = deeprl(&[&["tabular", "dyna-q"], &env[..], &["--set", "episodes=200"]].concat());
    assert!(text.status.success(), "{}", String::from_utf8_lossy(&text.stderr));
    let text = String::from_utf8_lossy(&text.stdout);
    assert!(text.contains("dyna-q on FrozenLake-v1") && text.contains("greedy policy"), "{text}");
}

#[test]
fn tabular_errors_name_what_is_wrong() {
    let out = deeprl(&["tabular", "monte-carlo", "--env", "FrozenLake-v1"]);
    assert!(!out.status.success());
    assert!(String::from_utf8_lossy(&out.stderr).contains("policy-iteration, value-iteration"));
    let out = deeprl(&["tabular", "q-learning", "--env", "FrozenLake-v1", "--set", "alpha=0.1"]);
    assert!(!out.status.success());
    assert!(String::from_utf8_lossy(&out.stderr).contains("learning-rate"));
    let out = deeprl(&["tabular", "value-iteration", "--env", "CartPole-v1"]);
    assert!(!out.status.success());
    assert!(String::from_utf8_lossy(&out.stderr).contains("not tabular"));
}

#[test]
fn empowerment_of_the_deterministic_lake_corner_is_log_three() {
    let out = deeprl(&[
        "tabular",
        "empowerment",
        "--env",
        "FrozenLake-v1",
        "--option",
        "is_slippery=false",
        "--set",
        "horizon=1",
        "--json",
    ]);
    assert!(out.status.success(), "{}", String::from_utf8_lossy(&out.stderr));
    let report: serde_json::Value = serde_json::from_slice(&out.stdout).unwrap();
    let corner = &report["states"][0];
    // From the top-left cell left and up stay, right and down move: three distinct outcomes.
    let exact = corner["empowerment"].as_f64().unwrap();
    assert!((exact - 3f64.ln()).abs() < 1e-6, "{corner}");
    let bound = corner["variational_bound"].as_f64().unwrap();
    assert!(bound < exact + 0.05 && bound > exact - 0.1, "{corner}");
    let out = deeprl(&["tabular", "empowerment", "--env", "FrozenLake-v1", "--set", "steps=3"]);
    assert!(String::from_utf8_lossy(&out.stderr).contains("horizon and seed"));
    let out = deeprl(&["tabular", "empowerment", "--env", "CartPole-v1"]);
    assert!(String::from_utf8_lossy(&out.stderr).contains("no transition table"));
}

#[test]
fn fitted_q_and_value_iteration_find_the_optimal_lake_policy() {
    // Notes §6.3: the neural fits on one-hot states, scored against value iteration.
    let fast =
        ["--set", "gamma=0.9", "--set", "iterations=30", "--set", "learning_rate=3e-3", "--set", "hidden_sizes=[64]"];
    let env = ["--env", "FrozenLake-v1", "--option", "is_slippery=false"];
    let fqi = json_report(&deeprl(&[&["tabular", "fqi"], &env[..], &fast[..], &["--json"]].concat()));
    assert!(fqi["max_error"].as_f64().unwrap() < 0.05, "{fqi}");
    let (greedy, optimal) = (fqi["greedy_start_value"].as_f64().unwrap(), fqi["optimal_start_value"].as_f64().unwrap());
    assert!((greedy - optimal).abs() < 1e-9 && optimal > 0.5, "{greedy} vs {optimal}");
    assert!(fqi["eval_returns"].as_array().unwrap().iter().all(|r| r.as_f64() == Some(1.0)), "{fqi}");

    // The slippery lake: FVI uses the model; FQI regresses on 300 sampled outcomes per pair.
    let slippery = ["--env", "FrozenLake-v1"];
    for method in ["fitted-value-iteration", "fqi"] {
        let report = json_report(&deeprl(&[&["tabular", method], &slippery[..], &fast[..], &["--json"]].concat()));
        let greedy = report["greedy_start_value"].as_f64().unwrap();
        let optimal = report["optimal_start_value"].as_f64().unwrap();
        assert!(greedy > optimal - 0.005 && report["max_error"].as_f64().unwrap() < 0.08, "{method}: {report}");
    }
    let text = deeprl(&[&["tabular", "fvi"], &slippery[..], &fast[..]].concat());
    assert!(text.status.success(), "{}", String::from_utf8_lossy(&text.stderr));
    assert!(String::from_utf8_lossy(&text.stdout).contains("fitted-value-iteration on FrozenLake-v1"));

    let out = deeprl(&["tabular", "fqi", "--env", "FrozenLake-v1", "--set", "hidden=[8]"]);
    assert!(!out.status.success() && String::from_utf8_lossy(&out.stderr).contains("hidden_sizes"));
    let out = deeprl(&["tabular", "fqi", "--env", "CartPole-v1"]);
    assert!(String::from_utf8_lossy(&out.stderr).contains("no transition table"));
}
