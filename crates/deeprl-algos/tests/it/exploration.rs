//! Exploration (notes §17): bandit strategies against their regret guarantees and each
//! other, posterior and information-gain closed forms, and a count bonus that finds a
//! far reward a plain ε-greedy learner never reaches.

use deeprl_algos::exploration::{
    BanditAgent, BanditStrategy, BonusFunction, CountBonus, ExplorationError, RewardModel, StateKey, run_bandit,
};
use deeprl_algos::tabular::{Exploration, LearningRate, Schedule, TdOptions, greedy_rollouts, q_learning};
use deeprl_core::Env;
use deeprl_envs::bandit::{BernoulliBandit, GaussianBandit};
use deeprl_envs::gridworld::GridWorld;

const PROBS: [f64; 4] = [0.9, 0.8, 0.5, 0.3];

/// Mean final pseudo-regret of `strategy` over `seeds` runs of `pulls` pulls on `PROBS`.
fn mean_regret(strategy: BanditStrategy, pulls: usize, seeds: u64) -> f64 {
    let mut total = 0.0;
    for seed in 0..seeds {
        let mut env = BernoulliBandit::new(PROBS.to_vec()).unwrap();
        let mut agent = BanditAgent::new(PROBS.len(), strategy, RewardModel::Bernoulli, seed).unwrap();
        total += run_bandit(&mut env, &mut agent, pulls, 100 + seed).unwrap().final_pseudo_regret();
    }
    total / seeds as f64
}

#[test]
fn ucb_regret_is_within_the_ucb1_bound_and_grows_like_log_t() {
    let pulls = 10_000;
    let mut at_1k = 0.0;
    let mut at_10k = 0.0;
    let seeds = 4;
    for seed in 0..seeds {
        let mut env = BernoulliBandit::new(PROBS.to_vec()).unwrap();
        let mut agent = BanditAgent::new(4, BanditStrategy::Ucb { c: 1.0 }, RewardModel::Bernoulli, seed).unwrap();
        let report = run_bandit(&mut env, &mut agent, pulls, seed).unwrap();
        at_1k += report.pseudo_regret[999] / seeds as f64;
        at_10k += report.final_pseudo_regret() / seeds as f64;
    }
    // Auer et al. (2002): E[Reg(T)] ≤ Σ_{Δ > 0} 8 ln T / Δ + (1 + π²/3) Σ Δ.
    let gaps = [0.1, 0.4, 0.6];
    let t = pulls as f64;
    let bound: f64 = gaps.iter().map(|d| 8.0 * t.ln() / d).sum::<f64>()
        + (1.0 + std::f64::consts::PI.powi(2) / 3.0) * gaps.iter().sum::<f64>();
    assert!(at_10k < bound, "UCB1 regret {at_10k} above the bound {bound}");
    // O(log T): ten times the pulls cost far less than ten times the regret.
    assert!(at_10k < 3.0 * at_1k, "regret {at_1k} at 1k pulls but {at_10k} at 10k: not logarithmic");
}

#[test]
fn epsilon_greedy_regret_grows_linearly() {
    let strategy = BanditStrategy::EpsilonGreedy { epsilon: 0.1 };
    let (half, full) = (mean_regret(strategy, 5_000, 4), mean_regret(strategy, 10_000, 4));
    // Random pulls alone cost ε · mean gap per pull: 0.1 × 0.275 × 5,000 = 137.5 per half.
    let per_half = 0.1 * (0.0 + 0.1 + 0.4 + 0.6) / 4.0 * 5_000.0;
    assert!(full - half > 0.8 * per_half, "regret {half} → {full}: the second half cost less than ε-exploration");
}

#[test]
fn posterior_sampling_and_information_directed_sampling_beat_ucb_and_epsilon_greedy() {
    let pulls = 5_000;
    let ucb = mean_regret(BanditStrategy::Ucb { c: 1.0 }, pulls, 4);
    let greedy = mean_regret(BanditStrategy::EpsilonGreedy { epsilon: 0.1 }, pulls, 4);
    let thompson = mean_regret(BanditStrategy::Thompson, pulls, 4);
    let ids = mean_regret(BanditStrategy::InformationDirected { samples: 128 }, pulls, 4);
    assert!(thompson < 0.6 * ucb, "Thompson {thompson} vs UCB1 {ucb}");
    assert!(ids < 0.8 * ucb, "IDS {ids} vs UCB1 {ucb}");
    assert!(ucb < greedy, "UCB1 {ucb} vs ε-greedy {greedy}");
}

#[test]
fn gaussian_posterior_methods_beat_epsilon_greedy_on_the_ten_armed_testbed() {
    let mut env = deeprl_envs::registry::make_with("GaussianBandit-v0", &[("k", "10"), ("seed", "4")]).unwrap();
    let model = RewardModel::Gaussian { noise_std: 1.0, prior_std: 1.0 };
    let mut greedy = BanditAgent::new(10, BanditStrategy::EpsilonGreedy { epsilon: 0.1 }, model, 0).unwrap();
    let greedy = run_bandit(env.as_mut(), &mut greedy, 4_000, 0).unwrap();
    for strategy in [BanditStrategy::Thompson, BanditStrategy::InformationDirected { samples: 64 }] {
        let mut agent = BanditAgent::new(10, strategy, model, 0).unwrap();
        let report = run_bandit(env.as_mut(), &mut agent, 4_000, 0).unwrap();
        // The testbed's best arms are 0.17 apart (1.46 and 1.28): ε-greedy costs 739 here.
        let (regret, best) = (report.final_pseudo_regret(), report.optimal_fraction());
        assert!(
            regret < 0.5 * greedy.final_pseudo_regret(),
            "{}: regret {regret} vs ε-greedy's {}",
            report.strategy,
            greedy.final_pseudo_regret()
        );
        assert!(best > 0.6, "{}: best arm pulled {best:.2} of the time", report.strategy);
        // §17.1's regret (with the rewards received) and the pseudo-regret agree to noise.
        assert!((report.regret - report.final_pseudo_regret()).abs() < 4.0 * 4_000f64.sqrt());
    }
}

#[test]
fn posteriors_and_information_gain_match_hand_values() {
    let mut beta = BanditAgent::new(2, BanditStrategy::Thompson, RewardModel::Bernoulli, 0).unwrap();
    // Beta(1, 1) → H = 0; after one pull Beta(2, 1) or Beta(1, 2), each with H = ½ − ln 2.
    assert!((beta.information_gain(0) - (2f64.ln() - 0.5)).abs() < 1e-12);
    for r in [1.0, 0.0, 1.0] {
        beta.update(0, r).unwrap();
    }
    assert!((beta.posterior_mean(0) - 0.6).abs() < 1e-15, "Beta(3, 2) has mean 3/5");
    assert!(beta.information_gain(0) < 2f64.ln() - 0.5, "more data, less to learn");
    assert_eq!(beta.empirical_mean(0), 2.0 / 3.0);

    let model = RewardModel::Gaussian { noise_std: 1.0, prior_std: 1.0 };
    let mut normal = BanditAgent::new(1, BanditStrategy::Thompson, model, 0).unwrap();
    // Prior variance 1, noise 1: one reward halves the variance, g = ½ ln 2.
    assert!((normal.information_gain(0) - 0.5 * 2f64.ln()).abs() < 1e-12);
    normal.update(0, 2.0).unwrap();
    normal.update(0, 4.0).unwrap();
    // Precision 1 + 2 = 3, mean (2 + 4) / 3.
    assert!((normal.posterior_mean(0) - 2.0).abs() < 1e-12);
    assert!((normal.information_gain(0) - 0.5 * (4.0f64 / 3.0).ln()).abs() < 1e-12);
}

#[test]
fn bandit_runs_are_reproducible_and_bad_input_is_an_error() {
    let run = || {
        let mut env = BernoulliBandit::new(PROBS.to_vec()).unwrap();
        let mut agent = BanditAgent::new(4, BanditStrategy::Thompson, RewardModel::Bernoulli, 9).unwrap();
        run_bandit(&mut env, &mut agent, 500, 3).unwrap()
    };
    assert_eq!(run(), run());

    let mut agent = BanditAgent::new(2, BanditStrategy::Thompson, RewardModel::Bernoulli, 0).unwrap();
    let err = agent.update(0, 2.0).unwrap_err().to_string();
    assert!(err.contains("outside [0, 1]") && err.contains("Gaussian"), "{err}");
    assert!(agent.update(5, 1.0).is_err());
    assert!(BanditAgent::new(0, BanditStrategy::Thompson, RewardModel::Bernoulli, 0).is_err());
    assert!(BanditAgent::new(2, BanditStrategy::EpsilonGreedy { epsilon: 1.5 }, RewardModel::Bernoulli, 0).is_err());
    let bad_noise = RewardModel::Gaussian { noise_std: 0.0, prior_std: 1.0 };
    assert!(BanditAgent::new(2, BanditStrategy::Thompson, bad_noise, 0).is_err());
    assert!(BanditStrategy::parse("softmax").unwrap_err().to_string().contains("thompson"));

    // A bandit agent on a Gaussian bandit with a Bernoulli model, on a non-bandit, with the
    // wrong number of arms: each an error that says what is wrong.
    let mut gaussian = GaussianBandit::with_common_std(vec![3.0, 5.0], 1.0).unwrap();
    let mut beta = BanditAgent::new(2, BanditStrategy::Ucb { c: 1.0 }, RewardModel::Bernoulli, 0).unwrap();
    assert!(run_bandit(&mut gaussian, &mut beta, 10, 0).unwrap_err().to_string().contains("outside [0, 1]"));
    let mut cartpole = deeprl_envs::make("CartPole-v1").unwrap();
    let err = run_bandit(cartpole.as_mut(), &mut beta, 10, 0).unwrap_err();
    assert!(matches!(err, ExplorationError::NotABandit { .. }), "{err}");
    let mut three = BernoulliBandit::new(vec![0.1, 0.2, 0.3]).unwrap();
    assert!(run_bandit(&mut three, &mut beta, 10, 0).unwrap_err().to_string().contains("2 arms"));
}

/// A 1×30 corridor: a small reward one step left of the start, a large one 28 steps right.
fn corridor() -> GridWorld {
    GridWorld::builder(30, 1).start(0, 1).goal(0, 0, 0.05).goal(0, 29, 1.0).max_episode_steps(Some(60)).build().unwrap()
}

fn corridor_options(seed: u64) -> TdOptions {
    TdOptions {
        episodes: 1000,
        gamma: 0.99,
        learning_rate: LearningRate::Constant { value: 0.5 },
        exploration: Exploration::EpsilonGreedy { epsilon: Schedule::Linear { start: 1.0, end: 0.05, steps: 150 } },
        initial_q: 0.0,
        max_steps_per_episode: 60,
        seed,
    }
}

#[test]
fn a_count_bonus_finds_the_far_reward_that_epsilon_greedy_misses() {
    for seed in 0..3 {
        // Plain ε-greedy: a random walk from the start hits the near goal long before the far one.
        let plain = q_learning(&mut corridor(), &corridor_options(seed)).unwrap();
        let plain_return = greedy_rollouts(&mut corridor(), &plain.policy, 1, 0, 60).unwrap()[0].0;
        assert_eq!(plain_return, 0.05, "seed {seed}: ε-greedy learned the near goal");

        // r⁺ = r + 1 / N(s') (BEB, §17.2.3): novelty pays until the corridor is explored.
        let mut bonus = CountBonus::new(corridor(), StateKey::Exact, BonusFunction::Beb, 1.0).unwrap();
        let explored = q_learning(&mut bonus, &corridor_options(seed)).unwrap();
        assert_eq!(bonus.counts().distinct(), 30, "seed {seed}: every cell reached");
        let (ret, len) = greedy_rollouts(&mut corridor(), &explored.policy, 1, 0, 60).unwrap()[0];
        assert_eq!((ret, len), (1.0, 28), "seed {seed}: greedy policy after the bonus");
    }
}

#[test]
fn the_count_bonus_adds_its_bonus_to_the_reward_and_counts_states() {
    let mut env = CountBonus::new(corridor(), StateKey::Exact, BonusFunction::Beb, 0.5).unwrap();
    let mut obs = vec![0.0; 1];
    env.reset_into(Some(0), &mut obs).unwrap();
    let right = deeprl_core::Action::Discrete(2);
    // States are counted on arrival: 2 (new: 0.5 / 1), 1 (new), 2 again (0.5 / 2).
    assert_eq!(env.step_into(&right, &mut obs).unwrap().reward, 0.5);
    let left = deeprl_core::Action::Discrete(0);
    assert_eq!(env.step_into(&left, &mut obs).unwrap().reward, 0.5, "the start, first arrival");
    assert_eq!(env.step_into(&right, &mut obs).unwrap().reward, 0.25, "state 2 again");
    assert_eq!((env.counts().total(), env.counts().distinct()), (3, 2));
    // Per state-action pair: (1, right) was taken twice.
    let mut pairs = CountBonus::new(corridor(), StateKey::Exact, BonusFunction::Beb, 0.5).unwrap().per_action(true);
    pairs.reset_into(Some(0), &mut obs).unwrap();
    for expected in [0.5, 0.5, 0.25] {
        let action = if expected == 0.5 && obs[0] == 2.0 { &left } else { &right };
        assert_eq!(pairs.step_into(action, &mut obs).unwrap().reward, expected);
    }
    assert!(env.mdp().is_none(), "the bonus changes the rewards, so the table would lie");
    assert!(CountBonus::new(corridor(), StateKey::Exact, BonusFunction::Beb, -1.0).is_err());
    // A continuous task gets a SimHash of its (bounded) box; a hash of another size is an error.
    let cartpole = deeprl_envs::make("CartPole-v1").unwrap();
    let key = StateKey::for_space(cartpole.observation_space(), 16, 0).unwrap();
    assert!(matches!(key, StateKey::SimHash(_)));
    assert_eq!(StateKey::for_space(corridor().observation_space(), 16, 0).unwrap(), StateKey::Exact);
    let wrong = StateKey::SimHash(deeprl_algos::exploration::SimHash::new(3, 16, 0).unwrap());
    let err = CountBonus::new(cartpole, wrong, BonusFunction::Beb, 1.0).err().map(|e| e.to_string());
    assert!(err.is_some_and(|e| e.contains("SimHash expects 3")));
    let mut unreset = CountBonus::new(corridor(), StateKey::Exact, BonusFunction::Beb, 1.0).unwrap();
    assert!(unreset.step(&right).is_err(), "step before reset");
}
