//! Fitted Q-iteration and fitted value iteration (notes §6.3) against value iteration's Q* / V*
//! on a deterministic GridWorld with one-hot features, and FQI on random CartPole data.

use deeprl_algos::tabular::dp::{DpOptions, value_iteration};
use deeprl_algos::value::fqi::{
    FqiConfig, TransitionDataset, dataset_from_deterministic_mdp, fitted_q_iteration, fitted_value_iteration,
    one_hot_features,
};
use deeprl_core::Env;
use deeprl_envs::gridworld::GridWorld;

fn gridworld() -> GridWorld {
    // GridWorld-v0 without slip: deterministic, so each (s, a) has one outcome.
    GridWorld::v0_builder().slip(0.0).build().expect("gridworld")
}

fn config(gamma: f64) -> FqiConfig {
    FqiConfig {
        gamma,
        iterations: 40,
        gradient_steps: 150,
        batch_size: 100,
        learning_rate: 3e-3,
        hidden_sizes: vec![64],
        ..FqiConfig::default()
    }
}

#[test]
fn fitted_q_iteration_converges_to_value_iteration_q_star() {
    let env = gridworld();
    let mdp = env.mdp().expect("tabular MDP");
    let gamma = 0.9;
    let exact = value_iteration(mdp, &DpOptions { gamma, ..DpOptions::default() }).expect("value iteration");
    let data = dataset_from_deterministic_mdp(mdp).expect("dataset");
    assert_eq!(data.len(), mdp.n_states * mdp.n_actions);
    let mut result = fitted_q_iteration(&data, &config(gamma), 0).expect("FQI");
    let features = one_hot_features(mdp.n_states);
    let n = mdp.n_states;
    let q = result.network.q_values(&features, n).expect("Q").to_vec();
    let mut worst = 0.0f64;
    for s in 0..n {
        for a in 0..mdp.n_actions {
            worst = worst.max((f64::from(q[s * mdp.n_actions + a]) - exact.q.get(s, a)).abs());
        }
    }
    assert!(worst < 0.05, "max |Q_fqi − Q*| = {worst}");
    // The targets settle: the last round changes them far less than the first rounds.
    let changes = &result.target_changes;
    assert!(changes[changes.len() - 1] < 0.01 && changes[1] > 0.05, "target changes {changes:?}");
    // And the greedy policy is optimal wherever Q* has a strict preference.
    for s in 0..n {
        let row = &q[s * mdp.n_actions..(s + 1) * mdp.n_actions];
        let greedy = (0..mdp.n_actions).max_by(|&a, &b| row[a].total_cmp(&row[b])).unwrap_or(0);
        let best = exact.q.get(s, exact.policy[s]);
        assert!(best - exact.q.get(s, greedy) < 0.05, "state {s}: greedy {greedy}, optimal {}", exact.policy[s]);
    }
}

#[test]
fn fitted_value_iteration_converges_to_v_star() {
    let env = gridworld();
    let mdp = env.mdp().expect("tabular MDP");
    let gamma = 0.9;
    let exact = value_iteration(mdp, &DpOptions { gamma, ..DpOptions::default() }).expect("value iteration");
    let n = mdp.n_states;
    let features = one_hot_features(n);
    let mut result = fitted_value_iteration(mdp, &features, n, &config(gamma), 1).expect("FVI");
    let v = result.network.q_values(&features, n).expect("V").to_vec();
    let worst = (0..n).map(|s| (f64::from(v[s]) - exact.v[s]).abs()).fold(0.0, f64::max);
    assert!(worst < 0.05, "max |V_fvi − V*| = {worst}");
}

#[test]
fn fitted_q_iteration_on_random_cartpole_data_beats_random_actions() {
    let mut env = deeprl_envs::make("CartPole-v1").expect("CartPole");
    let data = TransitionDataset::collect_random(env.as_mut(), 5_000, 3).expect("dataset");
    let cfg = FqiConfig {
        gamma: 0.98,
        iterations: 30,
        gradient_steps: 100,
        batch_size: 128,
        learning_rate: 1e-3,
        hidden_sizes: vec![64, 64],
        ..FqiConfig::default()
    };
    let mut result = fitted_q_iteration(&data, &cfg, 4).expect("FQI");
    // Greedy episodes with the fitted Q: a random policy lasts about 22 steps.
    let mut obs = vec![0.0f32; 4];
    let mut total = 0.0;
    let episodes = 10;
    for e in 0..episodes {
        env.reset_into(Some(100 + e), &mut obs).expect("reset");
        loop {
            let q = result.network.q_values(&obs, 1).expect("Q");
            let a = usize::from(q[1] > q[0]);
            let out = env.step_into(&deeprl_core::Action::Discrete(a), &mut obs).expect("step");
            total += out.reward;
            if out.done() {
                break;
            }
        }
    }
    let mean = total / episodes as f64;
    assert!(mean > 60.0, "greedy FQI return {mean}");
}

#[test]
fn bad_inputs_are_errors() {
    let mut data = TransitionDataset::new(2, 2).expect("dataset");
    assert!(data.push(&[0.0, 1.0], 2, 0.0, &[0.0, 1.0], false).is_err());
    assert!(data.push(&[0.0], 0, 0.0, &[0.0, 1.0], false).is_err());
    assert!(data.push(&[0.0, 1.0], 0, f32::NAN, &[0.0, 1.0], false).is_err());
    assert!(fitted_q_iteration(&data, &FqiConfig::default(), 0).is_err());
    let bad = FqiConfig { gamma: 2.0, ..FqiConfig::default() };
    data.push(&[0.0, 1.0], 0, 1.0, &[1.0, 0.0], true).expect("push");
    let err = fitted_q_iteration(&data, &bad, 0).expect_err("gamma");
    assert!(err.to_string().contains("gamma"), "{err}");
    let slippery = GridWorld::v0().expect("gridworld");
    assert!(dataset_from_deterministic_mdp(slippery.mdp().expect("mdp")).is_err());
}
