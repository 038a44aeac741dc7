//! Acceptance tests of the tabular methods: dynamic programming against closed forms and
//! across solvers on the toy-text environments and GridWorld, soft value iteration's limits
//! and bounds, Q-learning and SARSA against fixed-seed thresholds, and MaxEnt IRL recovering
//! an expert's behaviour.

use deeprl_algos::tabular::dp::{
    DpOptions, Evaluation, evaluate_deterministic_policy, evaluate_policy_exact, evaluate_policy_iterative,
    policy_iteration, q_from_v, value_iteration,
};
use deeprl_algos::tabular::exploration::{Exploration, Schedule};
use deeprl_algos::tabular::maxent_irl::{
    IrlHorizon, MaxEntIrlOptions, Optimizer, RewardModel, StartDistribution, demonstration_log_likelihood,
    expected_visitation, maxent_irl, sample_demonstrations,
};
use deeprl_algos::tabular::soft_vi::{SoftViOptions, soft_max, soft_value_iteration};
use deeprl_algos::tabular::td::{LearningRate, TdOptions, greedy_rollouts};
use deeprl_algos::tabular::{
    EmpiricalModel, StochasticPolicy, TabularAlgorithm, TabularError, TabularOptions, dyna_q, q_learning,
    run_tabular_on, sarsa,
};
use deeprl_core::Env;
use deeprl_core::seeding::mix64;
use deeprl_core::tabular::{TabularMdp, Transition};
use deeprl_envs::gridworld::GridWorld;
use deeprl_envs::toy_text::{CliffWalking, FrozenLake, FrozenLakeConfig, Taxi, TaxiConfig};

fn t(prob: f64, next_state: usize, reward: f64) -> Transition {
    Transition { prob, next_state, reward, terminated: false }
}

fn frozen_lake(map: &str, slippery: bool) -> FrozenLake {
    FrozenLake::new(&FrozenLakeConfig::map_name(map).unwrap().slippery(slippery)).unwrap()
}

/// Every environment of the acceptance criteria, with its MDP.
fn all_mdps() -> Vec<(&'static str, TabularMdp)> {
    let mdp = |env: &dyn Env| env.mdp().unwrap().clone();
    vec![
        ("FrozenLake 4x4 slippery", mdp(&frozen_lake("4x4", true))),
        ("FrozenLake 4x4", mdp(&frozen_lake("4x4", false))),
        ("FrozenLake 8x8 slippery", mdp(&frozen_lake("8x8", true))),
        ("FrozenLake 8x8", mdp(&frozen_lake("8x8", false))),
        ("CliffWalking", mdp(&CliffWalking::new(false).unwrap())),
        ("Taxi", mdp(&Taxi::new(TaxiConfig::default()).unwrap())),
        ("GridWorld-v0", mdp(&GridWorld::v0().unwrap())),
    ]
}

fn sup(a: &[f64], b: &[f64]) -> f64 {
    a.iter().zip(b).map(|(x, y)| (x - y).abs()).fold(0.0, f64::max)
}

#[test]
fn policy_evaluation_matches_closed_form_on_two_state_mdp() {
    // State 0: both actions pay 1, a0 stays, a1 moves to 1; π(·|0) = (1/2, 1/2).
    // State 1: a0 pays 2 and goes to 0 w.p. 0.2 (listed as two duplicates) else stays;
    // a1 pays 5 and stays; π(·|1) = a0. So P_π = [[.5, .5], [.2, .8]], r_π = [1, 2].
    let mdp = TabularMdp {
        n_states: 2,
        n_actions: 2,
        transitions: vec![
            vec![vec![t(1.0, 0, 1.0)], vec![t(1.0, 1, 1.0)]],
            vec![vec![t(0.1, 0, 2.0), t(0.1, 0, 2.0), t(0.8, 1, 2.0)], vec![t(1.0, 1, 5.0)]],
        ],
        initial: vec![1.0, 0.0],
        state_features: None,
    };
    let policy = StochasticPolicy::from_probs(2, 2, vec![0.5, 0.5, 1.0, 0.0]).unwrap();
    // (I − 0.9 P_π) = [[.55, −.45], [−.18, .28]], det = .073; V = adj · r / det.
    let closed_form = [(0.28 * 1.0 + 0.45 * 2.0) / 0.073, (0.18 * 1.0 + 0.55 * 2.0) / 0.073];
    let exact = evaluate_policy_exact(&mdp, &policy, 0.9).unwrap();
    let options = DpOptions { gamma: 0.9, tolerance: 1e-11, ..DpOptions::default() };
    let iterative = evaluate_policy_iterative(&mdp, &policy, &options).unwrap();
    assert!(sup(&exact, &closed_form) < 1e-12, "{exact:?} vs {closed_form:?}");
    assert!(sup(&iterative, &closed_form) < 1e-10, "{iterative:?} vs {closed_form:?}");
    // Bad inputs are errors, not panics.
    assert!(matches!(evaluate_policy_exact(&mdp, &policy, 1.5), Err(TabularError::InvalidOption { .. })));
    let wrong_shape = StochasticPolicy::uniform(3, 2);
    assert!(evaluate_policy_exact(&mdp, &wrong_shape, 0.9).is_err());
}

#[test]
fn terminal_transitions_do_not_bootstrap() {
    // State 0: w.p. 1/2 pay 1 and terminate (into state 1, whose value is large), else stay.
    // V(0) = 0.5 + γ 0.5 V(0), so V(0) = 0.5 / (1 − 0.5 γ); state 1 must not leak in.
    let mdp = TabularMdp {
        n_states: 2,
        n_actions: 1,
        transitions: vec![
            vec![vec![Transition { prob: 0.5, next_state: 1, reward: 1.0, terminated: true }, t(0.5, 0, 0.0)]],
            vec![vec![t(1.0, 1, 10.0)]],
        ],
        initial: vec![1.0, 0.0],
        state_features: None,
    };
    let gamma = 0.8;
    let v = evaluate_deterministic_policy(&mdp, &[0, 0], gamma).unwrap();
    assert!((v[0] - 0.5 / (1.0 - 0.5 * gamma)).abs() < 1e-12, "{v:?}");
    assert!((v[1] - 10.0 / (1.0 - gamma)).abs() < 1e-10);
    // With γ = 1 the self-loop of state 1 never terminates: a clear singular-system error.
    let err = evaluate_deterministic_policy(&mdp, &[0, 0], 1.0).unwrap_err();
    assert!(err.to_string().contains("never terminates"), "{err}");
}

#[test]
fn policy_and_value_iteration_agree_and_their_greedy_policies_are_optimal() {
    for (name, mdp) in all_mdps() {
        let options = DpOptions { gamma: 0.99, tolerance: 1e-10, ..DpOptions::default() };
        let pi = policy_iteration(&mdp, &options).unwrap();
        let vi = value_iteration(&mdp, &options).unwrap();
        assert!(sup(&pi.v, &vi.v) < 1e-8, "{name}: |V_PI − V_VI| = {}", sup(&pi.v, &vi.v));
        for (solver, solution) in [("PI", &pi), ("VI", &vi)] {
            let v_greedy = evaluate_deterministic_policy(&mdp, &solution.policy, options.gamma).unwrap();
            let gap = sup(&v_greedy, &pi.v);
            assert!(gap < 1e-8, "{name}: {solver} greedy policy is {gap} from V*");
        }
        // V* is a fixed point of the Bellman optimality operator.
        let q = q_from_v(&mdp, &pi.v, options.gamma).unwrap();
        assert!(sup(&q.state_values(), &pi.v) < 1e-9, "{name}: Bellman residual");
        // Iterative evaluation inside policy iteration reaches the same values.
        let pi_iterative = policy_iteration(&mdp, &DpOptions { evaluation: Evaluation::Iterative, ..options }).unwrap();
        assert!(sup(&pi_iterative.v, &pi.v) < 1e-8, "{name}: iterative PI");
    }
}

#[test]
fn optimal_values_match_hand_derived_path_lengths() {
    // FrozenLake 4x4, not slippery: the goal is 6 moves away and pays 1 on the 6th: V* = γ^5.
    let mdp = frozen_lake("4x4", false).mdp().unwrap().clone();
    let options = DpOptions { gamma: 0.9, ..DpOptions::default() };
    let vi = value_iteration(&mdp, &options).unwrap();
    assert!((vi.v[0] - 0.9f64.powi(5)).abs() < 1e-9, "{}", vi.v[0]);
    // CliffWalking: the shortest safe path along the cliff takes 13 steps of −1.
    let mdp = CliffWalking::new(false).unwrap().mdp().unwrap().clone();
    let vi = value_iteration(&mdp, &options).unwrap();
    let start = 36;
    assert!((vi.v[start] + (1.0 - 0.9f64.powi(13)) / 0.1).abs() < 1e-9, "{}", vi.v[start]);
}

#[test]
fn soft_value_iteration_has_the_closed_form_on_one_state() {
    // One state, two self-loop actions paying 1 and 0: V = α log(e^{1/α} + 1) / (1 − γ).
    let mdp = TabularMdp {
        n_states: 1,
        n_actions: 2,
        transitions: vec![vec![vec![t(1.0, 0, 1.0)], vec![t(1.0, 0, 0.0)]]],
        initial: vec![1.0],
        state_features: None,
    };
    let (alpha, gamma) = (0.5, 0.9);
    let soft =
        soft_value_iteration(&mdp, &SoftViOptions { gamma, temperature: alpha, ..SoftViOptions::default() }).unwrap();
    let want = alpha * ((1.0 / alpha).exp() + 1.0).ln() / (1.0 - gamma);
    assert!((soft.v[0] - want).abs() < 1e-9, "{} vs {want}", soft.v[0]);
    // π(a) = exp((Q(a) − V) / α): Q differs by exactly 1 between the actions.
    let p0 = soft.policy.prob(0, 0);
    assert!((p0 - 1.0 / (1.0 + (-1.0 / alpha).exp())).abs() < 1e-12, "{p0}");
}

#[test]
fn soft_value_iteration_tends_to_hard_and_respects_its_bounds() {
    for (name, mdp) in all_mdps() {
        let gamma = 0.95;
        let hard = value_iteration(&mdp, &DpOptions { gamma, tolerance: 1e-11, ..DpOptions::default() }).unwrap();
        let log_a = (mdp.n_actions as f64).ln();
        let mut previous_gap = f64::INFINITY;
        for alpha in [1.0, 0.1, 0.01, 1e-3, 1e-5] {
            let options = SoftViOptions { gamma, temperature: alpha, tolerance: 1e-11, ..SoftViOptions::default() };
            let soft = soft_value_iteration(&mdp, &options).unwrap();
            let bound = alpha * log_a / (1.0 - gamma);
            for (s, (vs, vh)) in soft.v.iter().zip(&hard.v).enumerate() {
                assert!(*vs >= vh - 1e-9 && *vs <= vh + bound + 1e-9, "{name} α={alpha} s={s}: {vs} vs {vh}");
            }
            // Soft fixed point: V = α log Σ exp(Q / α), and π's rows are distributions.
            for s in 0..mdp.n_states {
                assert!((soft_max(soft.q.row(s), alpha) - soft.v[s]).abs() < 1e-8);
                assert!((soft.policy.row(s).iter().sum::<f64>() - 1.0).abs() < 1e-12);
            }
            let gap = sup(&soft.v, &hard.v);
            assert!(gap < previous_gap || gap < 1e-9, "{name}: gap {gap} at α={alpha} after {previous_gap}");
            previous_gap = gap;
        }
        assert!(previous_gap < 1e-3, "{name}: gap {previous_gap} at α=1e-5");
    }
}

#[test]
fn q_learning_finds_the_six_step_path_on_deterministic_frozen_lake() {
    let mut env = frozen_lake("4x4", false);
    let options = TdOptions {
        episodes: 2000,
        gamma: 0.95,
        learning_rate: LearningRate::Constant { value: 0.5 },
        exploration: Exploration::EpsilonGreedy { epsilon: Schedule::Linear { start: 1.0, end: 0.05, steps: 1000 } },
        max_steps_per_episode: 100,
        seed: 11,
        ..TdOptions::default()
    };
    let result = q_learning(&mut env, &options).unwrap();
    let rollout = greedy_rollouts(&mut env, &result.policy, 1, 0, 100).unwrap();
    assert_eq!(rollout, vec![(1.0, 6)], "greedy policy {:?}", result.policy);
    // The learned start value approaches the optimum γ^5.
    assert!((result.q.max_value(0) - 0.95f64.powi(5)).abs() < 0.05, "{}", result.q.max_value(0));
    // Same seed, same run.
    assert_eq!(q_learning(&mut env, &options).unwrap(), result);
}

#[test]
fn dyna_q_without_planning_is_q_learning() {
    let mut env = frozen_lake("4x4", false);
    let options = TdOptions {
        episodes: 300,
        gamma: 0.95,
        learning_rate: LearningRate::Constant { value: 0.5 },
        max_steps_per_episode: 100,
        seed: 11,
        ..TdOptions::default()
    };
    assert_eq!(dyna_q(&mut env, &options, 0).unwrap(), q_learning(&mut env, &options).unwrap());
}

/// Sutton & Barto's Dyna maze (Example 8.1): 9 x 6 cells, start (2, 0), goal (0, 8) paying 1,
/// walls in columns 2, 5 and 7; the shortest path takes 14 steps.
fn dyna_maze() -> GridWorld {
    GridWorld::builder(9, 6)
        .walls([(1, 2), (2, 2), (3, 2), (4, 5), (0, 7), (1, 7), (2, 7)])
        .start(2, 0)
        .goal(0, 8, 1.0)
        .step_reward(0.0)
        .max_episode_steps(None)
        .build()
        .unwrap()
}

#[test]
fn dyna_q_planning_learns_from_far_fewer_episodes_than_q_learning() {
    // Reward only at the goal: Q-learning moves its value back one step per visit, Dyna's
    // simulated updates carry it back along the whole remembered path (§11.4.1).
    let mut env = dyna_maze();
    let options = TdOptions {
        episodes: 8,
        gamma: 0.95,
        learning_rate: LearningRate::Constant { value: 0.1 },
        exploration: Exploration::EpsilonGreedy { epsilon: Schedule::Constant { value: 0.1 } },
        max_steps_per_episode: 5000,
        seed: 0,
        ..TdOptions::default()
    };
    let dyna = dyna_q(&mut env, &options, 50).unwrap();
    let plain = q_learning(&mut env, &options).unwrap();
    let report = format!("episode lengths: Dyna-Q {:?}, Q-learning {:?}", dyna.episode_lengths, plain.episode_lengths);
    eprintln!("{report}");
    // Dyna-Q's greedy path is within two steps of the shortest (14) after eight episodes.
    let (ret, len) = greedy_rollouts(&mut env, &dyna.policy, 1, 0, 100).unwrap()[0];
    assert!(ret == 1.0 && len <= 16, "Dyna-Q greedy rollout ({ret}, {len}); {report}");
    let (plain_ret, plain_len) = greedy_rollouts(&mut env, &plain.policy, 1, 0, 100).unwrap()[0];
    assert!(plain_ret == 0.0 || plain_len > len, "Q-learning greedy rollout ({plain_ret}, {plain_len}); {report}");
    let (dyna_steps, plain_steps): (usize, usize) =
        (dyna.episode_lengths.iter().sum(), plain.episode_lengths.iter().sum());
    assert!(2 * dyna_steps < plain_steps, "steps over 8 episodes: Dyna-Q {dyna_steps}, Q-learning {plain_steps}");
}

#[test]
fn empirical_model_holds_the_observed_outcome_frequencies() {
    let mut model = EmpiricalModel::default();
    for (next, reward) in [(1, 0.0), (2, 0.0), (1, 0.0), (1, 1.0)] {
        model.record(0, 3, reward, next, false);
    }
    model.record(4, 0, -1.0, 5, true);
    assert_eq!(model.visited_pairs(), 2);
    assert_eq!(model.probability(0, 3, 1, 0.0, false), 0.5);
    assert_eq!(model.probability(0, 3, 2, 0.0, false), 0.25);
    assert_eq!(model.probability(0, 3, 1, 1.0, false), 0.25);
    assert_eq!(model.probability(4, 0, 5, -1.0, true), 1.0);
    assert_eq!(model.probability(4, 0, 5, -1.0, false), 0.0, "terminated is part of the outcome");
    assert_eq!(model.probability(1, 1, 0, 0.0, false), 0.0, "unvisited pair");
}

#[test]
fn q_learning_with_boltzmann_exploration_reaches_the_goal() {
    let mut env = frozen_lake("4x4", false);
    let options = TdOptions {
        episodes: 2000,
        gamma: 0.95,
        learning_rate: LearningRate::InverseVisits { power: 0.8 },
        exploration: Exploration::Boltzmann {
            temperature: Schedule::Exponential { start: 1.0, end: 0.01, decay: 0.995 },
        },
        max_steps_per_episode: 100,
        seed: 5,
        ..TdOptions::default()
    };
    let result = q_learning(&mut env, &options).unwrap();
    let rollout = greedy_rollouts(&mut env, &result.policy, 1, 0, 100).unwrap();
    assert_eq!(rollout, vec![(1.0, 6)], "greedy policy {:?}", result.policy);
}

#[test]
fn sarsa_learns_the_safe_cliff_path_and_beats_q_learning_online() {
    // Sutton & Barto, Example 6.6: ε = 0.1, step size 0.5, undiscounted.
    let mut env = CliffWalking::new(false).unwrap();
    let options = TdOptions {
        episodes: 500,
        gamma: 1.0,
        learning_rate: LearningRate::Constant { value: 0.5 },
        exploration: Exploration::EpsilonGreedy { epsilon: Schedule::constant(0.1) },
        max_steps_per_episode: 1000,
        seed: 3,
        ..TdOptions::default()
    };
    let sarsa_run = sarsa(&mut env, &options).unwrap();
    let rollout = greedy_rollouts(&mut env, &sarsa_run.policy, 1, 0, 200).unwrap();
    let (ret, len) = rollout[0];
    // Reaches the goal without touching the cliff, in at most the 17 steps of the top-row path.
    assert!(ret >= -17.0 && len as f64 == -ret, "greedy return {ret} in {len} steps");
    let online = |r: &[f64]| r[r.len() - 100..].iter().sum::<f64>() / 100.0;
    let q_run = q_learning(&mut env, &options).unwrap();
    let (sarsa_online, q_online) = (online(&sarsa_run.episode_returns), online(&q_run.episode_returns));
    assert!(sarsa_online > -30.0, "SARSA online return {sarsa_online}");
    assert!(sarsa_online > q_online, "SARSA {sarsa_online} vs Q-learning {q_online}");
}

#[test]
fn td_options_are_validated_with_named_errors() {
    let mut env = frozen_lake("4x4", false);
    let bad_lr = TdOptions { learning_rate: LearningRate::Constant { value: 0.0 }, ..TdOptions::default() };
    let err = q_learning(&mut env, &bad_lr).unwrap_err().to_string();
    assert!(err.contains("learning_rate"), "{err}");
    let bad_eps = TdOptions {
        exploration: Exploration::EpsilonGreedy { epsilon: Schedule::constant(1.5) },
        ..TdOptions::default()
    };
    let err = sarsa(&mut env, &bad_eps).unwrap_err().to_string();
    assert!(err.contains("epsilon"), "{err}");
}

#[test]
fn run_tabular_runs_every_algorithm_and_rejects_bad_input() {
    let mut options = TabularOptions::default();
    options.set("gamma", "0.95").unwrap();
    options.set("episodes", "2000").unwrap();
    options.set("learning_rate", "0.5").unwrap();
    options.set("exploration", "epsilon:linear:1:0.05:1000").unwrap();
    options.set("max-steps-per-episode", "100").unwrap();
    options.set("seed", "11").unwrap();
    options.set("eval-episodes", "3").unwrap();
    options.set("temperature", "0.001").unwrap();
    let optimum = 0.95f64.powi(5);
    for algorithm in TabularAlgorithm::ALL {
        let mut env = frozen_lake("4x4", false);
        let report = run_tabular_on(algorithm, &mut env, &options).unwrap();
        assert_eq!(report.eval_returns, vec![1.0; 3], "{algorithm}");
        let v0 = report.greedy_start_value.unwrap();
        assert!((v0 - optimum).abs() < 1e-9, "{algorithm}: {v0}");
        assert_eq!(
            report.soft_policy.is_some(),
            matches!(algorithm, TabularAlgorithm::SoftValueIteration | TabularAlgorithm::MaxEntIrl)
        );
        assert!(!report.summary().is_empty());
    }
    assert!(matches!("q_learning".parse::<TabularAlgorithm>(), Ok(TabularAlgorithm::QLearning)));
    let err = "dqn".parse::<TabularAlgorithm>().unwrap_err().to_string();
    assert!(err.contains("policy-iteration") && err.contains("sarsa"), "{err}");
    assert!(options.set("gama", "0.9").unwrap_err().to_string().contains("unknown option"));
    assert!(options.set("gamma", "high").unwrap_err().to_string().contains("expected a number"));
    assert!(options.set("exploration", "greedy").is_err());
    options.set("gamma", "1.5").unwrap();
    let mut env = frozen_lake("4x4", false);
    let err = run_tabular_on(TabularAlgorithm::ValueIteration, &mut env, &options).unwrap_err().to_string();
    assert!(err.contains("gamma"), "{err}");
}

/// An 8x8 deterministic grid with a terminal goal in the corner, episodes starting anywhere,
/// and three "terrain" features per state (one-hot); the hidden reward penalises terrain.
fn irl_grid() -> (TabularMdp, Vec<f64>) {
    let (w, h) = (8, 8);
    let goal = w * h - 1;
    let features: Vec<Vec<f64>> = (0..w * h)
        .map(|s| {
            let mut f = vec![0.0; 3];
            f[(mix64(s as u64 * 7 + 1) % 3) as usize] = 1.0;
            f
        })
        .collect();
    let mut start = vec![1.0 / (w * h - 1) as f64; w * h];
    start[goal] = 0.0;
    let grid = GridWorld::builder(w, h)
        .goal(h - 1, w - 1, 0.0)
        .start_distribution(start)
        .features(features.clone())
        .build()
        .unwrap();
    let mut mdp = grid.mdp().unwrap().clone();
    let theta = [-0.05, -1.0, -0.3];
    // The hidden reward of acting in state s: θ · f(s).
    let hidden: Vec<f64> = (0..w * h)
        .flat_map(|s| {
            let r: f64 = features[s].iter().zip(&theta).map(|(x, c)| x * c).sum();
            std::iter::repeat_n(r, 4)
        })
        .collect();
    for (s, row) in mdp.transitions.iter_mut().enumerate() {
        for outcomes in row.iter_mut() {
            for o in outcomes.iter_mut() {
                o.reward = hidden[s * 4];
            }
        }
    }
    (mdp, hidden)
}

#[test]
fn maxent_irl_recovers_the_experts_behaviour_on_a_grid_world() {
    let (mdp, _) = irl_grid();
    let gamma = 0.9;
    let expert = value_iteration(&mdp, &DpOptions { gamma, ..DpOptions::default() }).unwrap();
    let expert_policy = StochasticPolicy::from_deterministic(&expert.policy, 4).unwrap();
    let demos = sample_demonstrations(&mdp, &expert_policy, 300, 60, 2024).unwrap();
    let options = MaxEntIrlOptions {
        reward_model: RewardModel::StateFeatures,
        horizon: IrlHorizon::Discounted { gamma },
        // A deterministic expert pushes the reward's scale up without bound; 500 Adam
        // steps get the behaviour right long before that matters.
        iterations: 500,
        optimizer: Optimizer::Adam { learning_rate: 0.3 },
        ..MaxEntIrlOptions::default()
    };
    let result = maxent_irl(&mdp, &demos, &options).unwrap();
    let ll = &result.log_likelihoods;
    assert!(ll[ll.len() - 1] > ll[0] + 1.0, "log-likelihood {} -> {}", ll[0], ll[ll.len() - 1]);
    // The soft-optimal policy of the learned reward picks an expert-optimal action (one
    // tied for the maximum of the hidden Q*) in at least 95% of the non-goal states.
    let learned = result.policy.mode();
    let goal = mdp.n_states - 1;
    let agree = (0..mdp.n_states)
        .filter(|&s| s != goal)
        .filter(|&s| expert.q.get(s, learned[s]) >= expert.q.max_value(s) - 1e-9)
        .count();
    let fraction = agree as f64 / (mdp.n_states - 1) as f64;
    assert!(fraction >= 0.95, "agreement {fraction}; params {:?}", result.params);
    // The costliest terrain is learned as the worst.
    assert!(result.params[1] < result.params[0] && result.params[1] < result.params[2], "{:?}", result.params);
}

#[test]
fn maxent_gradient_matches_finite_differences_of_the_likelihood() {
    // Finite horizon, deterministic dynamics, forward pass from the demonstrations' starts:
    // the MaxEnt gradient (expert − expected counts) is exactly ∇ of the log-likelihood.
    let (mdp, _) = irl_grid();
    let horizon = IrlHorizon::Finite { steps: 12 };
    let uniform = StochasticPolicy::uniform(mdp.n_states, 4);
    let demos = sample_demonstrations(&mdp, &uniform, 20, 12, 9).unwrap();
    let eta = 1e-3;
    let options = MaxEntIrlOptions {
        reward_model: RewardModel::TabularState,
        horizon,
        temperature: 0.7,
        iterations: 1,
        optimizer: Optimizer::GradientAscent { learning_rate: eta },
        start: StartDistribution::Demonstrations,
        ..MaxEntIrlOptions::default()
    };
    let one_step = maxent_irl(&mdp, &demos, &options).unwrap();
    let gradient: Vec<f64> = one_step.params.iter().map(|p| p / eta).collect();
    let h = 1e-5;
    for s in [0, 9, 27, 40, 62] {
        let mut plus = vec![0.0; mdp.n_states * 4];
        let mut minus = plus.clone();
        for a in 0..4 {
            plus[s * 4 + a] = h;
            minus[s * 4 + a] = -h;
        }
        let lp = demonstration_log_likelihood(&mdp, &demos, &plus, horizon, 0.7).unwrap();
        let lm = demonstration_log_likelihood(&mdp, &demos, &minus, horizon, 0.7).unwrap();
        let numeric = (lp - lm) / (2.0 * h);
        assert!((numeric - gradient[s]).abs() < 1e-6, "state {s}: numeric {numeric} vs analytic {}", gradient[s]);
    }
    // Visitation over a horizon of T from a distribution sums to T where nothing terminates
    // early; here the goal can end some trajectories, so at most T.
    let v = expected_visitation(&mdp, &vec![0.0; mdp.n_states * 4], horizon, 1.0, &mdp.initial).unwrap();
    let total: f64 = v.states.iter().sum();
    assert!(total <= 12.0 + 1e-9 && total > 11.0, "{total}");
}

#[test]
fn maxent_irl_rejects_bad_demonstrations() {
    let (mdp, _) = irl_grid();
    let options = MaxEntIrlOptions::default();
    let err = maxent_irl(&mdp, &[vec![(0, 7)]], &options).unwrap_err().to_string();
    assert!(err.contains("action 7"), "{err}");
    assert!(maxent_irl(&mdp, &[], &options).is_err());
    let finite = MaxEntIrlOptions { horizon: IrlHorizon::Finite { steps: 1 }, ..options };
    let err = maxent_irl(&mdp, &[vec![(0, 1), (8, 1)]], &finite).unwrap_err().to_string();
    assert!(err.contains("horizon"), "{err}");
}

#[test]
fn run_tabular_makes_registered_envs_by_id_and_names_what_is_wrong() {
    use deeprl_algos::tabular::{run_tabular, run_tabular_with};
    use deeprl_envs::registry::EnvOptions;
    let mut options = TabularOptions { gamma: 0.9, eval_episodes: 2, ..TabularOptions::default() };
    let env_options = EnvOptions::parse("map_name=4x4,is_slippery=false").unwrap();
    let report = run_tabular_with("value-iteration", "FrozenLake-v1", &env_options, &options).unwrap();
    assert!((report.greedy_start_value.unwrap() - 0.9f64.powi(5)).abs() < 1e-9);
    assert_eq!(report.eval_returns, vec![1.0, 1.0]);
    // Q-learning through `make`, time limit included, with the default slippery lake: it
    // must at least beat the uniform random policy's success rate (about 1.5%).
    options.episodes = 3000;
    options.eval_episodes = 200;
    let report = run_tabular("q-learning", "FrozenLake-v1", &options).unwrap();
    assert!(report.mean_eval_return().unwrap() > 0.3, "{}", report.summary());
    assert_eq!(report.episode_returns.len(), 3000);
    let report = run_tabular("dyna-q", "FrozenLake-v1", &options).unwrap();
    assert!(report.mean_eval_return().unwrap() > 0.3, "{}", report.summary());
    let err = run_tabular("sarsa", "CartPole-v1", &options).unwrap_err().to_string();
    assert!(err.contains("not tabular") && err.contains("Discrete"), "{err}");
    let err = run_tabular("value-iteration", "FrozenLak-v1", &options).unwrap_err().to_string();
    assert!(err.contains("FrozenLake-v1"), "{err}");
    let err = run_tabular("value-iteration", "Taxi-v4", &TabularOptions { tolerance: -1.0, ..options }).unwrap_err();
    assert!(err.to_string().contains("tolerance"), "{err}");
}

/// `deeprl tabular maxent-irl`: a reward learned from 100 demonstrations of the optimal
/// CliffWalking policy alone, whose greedy policy walks the optimal path (return −13) in the
/// real environment.
#[test]
fn maxent_irl_from_the_command_line_entry_point_recovers_the_optimal_path() {
    let mut options = deeprl_algos::tabular::TabularOptions { episodes: 100, ..Default::default() };
    options.eval_episodes = 5;
    let report = deeprl_algos::tabular::run_tabular("maxent-irl", "CliffWalking-v1", &options).unwrap();
    assert_eq!(report.mean_eval_return(), Some(-13.0), "{}", report.summary());
    assert!(report.soft_policy.is_some());
    let err = deeprl_algos::tabular::run_tabular("maxent-irl", "CartPole-v1", &options).unwrap_err().to_string();
    assert!(err.contains("CartPole-v1"), "{err}");
}
