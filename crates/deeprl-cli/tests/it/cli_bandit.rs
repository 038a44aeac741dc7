//! `deeprl bandit`, run as a user would.

use crate::common::deeprl;

#[test]
fn bandit_compares_every_strategy_by_regret() {
    let out = deeprl(&["bandit", "--option", "k=5", "--pulls", "2000", "--seeds", "2", "--json"]);
    assert!(out.status.success(), "{}", String::from_utf8_lossy(&out.stderr));
    let lines: Vec<serde_json::Value> =
        String::from_utf8_lossy(&out.stdout).lines().map(|l| serde_json::from_str(l).expect("JSON line")).collect();
    let names: Vec<&str> = lines.iter().map(|l| l["strategy"].as_str().unwrap()).collect();
    assert_eq!(names, ["epsilon-greedy", "ucb", "thompson", "ids"]);
    let regret =
        |name: &str| lines.iter().find(|l| l["strategy"] == name).unwrap()["pseudo_regret_mean"].as_f64().unwrap();
    assert!(regret("thompson") < regret("epsilon-greedy"), "{lines:?}");
    assert_eq!(lines[0]["pseudo_regrets"].as_array().unwrap().len(), 2);

    // The table form, one strategy, a Gaussian bandit (Normal posterior).
    let out = deeprl(&["bandit", "--env", "GaussianBandit-v0", "--strategy", "ucb", "--pulls", "500", "--seeds", "1"]);
    assert!(out.status.success(), "{}", String::from_utf8_lossy(&out.stderr));
    let text = String::from_utf8_lossy(&out.stdout);
    assert!(text.contains("GaussianBandit-v0: 10 arms") && text.contains("ucb"), "{text}");
}

#[test]
fn bandit_refuses_what_is_not_a_bandit_and_unknown_strategies() {
    let out = deeprl(&["bandit", "--env", "CartPole-v1"]);
    assert!(!out.status.success());
    assert!(String::from_utf8_lossy(&out.stderr).contains("not a bandit"));
    let out = deeprl(&["bandit", "--strategy", "softmax"]);
    assert!(!out.status.success());
    assert!(String::from_utf8_lossy(&out.stderr).contains("epsilon-greedy, ucb, thompson, ids"));
}
