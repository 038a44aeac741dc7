//! GridWorld, the bandits and LinearGaussian: tables, probabilities, closed forms and
//! validation errors.

use deeprl_core::{Action, CoreError, Env};
use deeprl_envs::bandit::{BernoulliBandit, GaussianBandit};
use deeprl_envs::gridworld::GridWorld;
use deeprl_envs::linear_gaussian::{LinearGaussian, LinearGaussianConfig, Matrix};

fn err_text<T>(r: Result<T, CoreError>) -> String {
    match r {
        Ok(_) => panic!("expected an error"),
        Err(e) => e.to_string(),
    }
}

#[test]
fn gridworld_table_validates_and_slips_as_configured() {
    let g = GridWorld::builder(4, 3).wall(1, 1).goal(2, 3, 1.0).step_reward(-0.1).slip(0.3).build().unwrap();
    let mdp = g.mdp().unwrap();
    mdp.validate().unwrap();
    assert_eq!((mdp.n_states, mdp.n_actions), (12, 4));
    // From (0, 1) moving down (1) hits the wall at (1, 1): stays with 0.7; the other
    // directions: left -> (0, 0), right -> (0, 2), up -> off the grid, stays.
    let s = g.state_of(0, 1).unwrap();
    let p = mdp.next_state_probs(s, 1);
    let slip = 0.3 / 3.0;
    assert!((p[s] - (0.7 + slip)).abs() < 1e-12, "{p:?}");
    assert!((p[0] - slip).abs() < 1e-12 && (p[2] - slip).abs() < 1e-12, "{p:?}");
    assert_eq!(mdp.transitions[s][1][0].prob, 0.7, "intended move first");
    assert_eq!(mdp.transitions[s][1].len(), 4);
    // Entering the goal pays step + goal reward and terminates; the goal is absorbing.
    let before_goal = g.state_of(1, 3).unwrap();
    let t = mdp.transitions[before_goal][1][0];
    assert_eq!((t.next_state, t.reward, t.terminated), (11, -0.1 + 1.0, true));
    assert_eq!(mdp.transitions[11][0].len(), 1);
    assert_eq!((mdp.transitions[11][0][0].next_state, mdp.transitions[11][0][0].reward), (11, 0.0));
    // Default features: one-hot cells.
    let f = mdp.state_features.as_ref().unwrap();
    assert_eq!(f.len(), 12);
    assert!(f.iter().enumerate().all(|(s, v)| v.len() == 12 && v[s] == 1.0 && v.iter().sum::<f64>() == 1.0));
    assert_eq!(mdp.initial[0], 1.0);
}

#[test]
fn gridworld_sampled_slips_match_probabilities() {
    let mut g = GridWorld::builder(3, 3).goal(0, 0, 1.0).slip(0.4).start(1, 1).build().unwrap();
    let mut obs = [0.0];
    g.reset_into(Some(3), &mut obs).unwrap();
    let n = 20_000;
    let mut counts = [0usize; 9];
    for _ in 0..n {
        g.set_state(&[4.0], &mut obs).unwrap();
        g.step_into(&Action::Discrete(2), &mut obs).unwrap();
        counts[obs[0] as usize] += 1;
    }
    // right -> 5 with 0.6; left 3, down 7, up 1 with 0.4/3 each.
    for (s, p) in [(5, 0.6), (3, 0.4 / 3.0), (7, 0.4 / 3.0), (1, 0.4 / 3.0)] {
        let freq = counts[s] as f64 / n as f64;
        let sd = (p * (1.0 - p) / n as f64).sqrt();
        assert!((freq - p).abs() < 5.0 * sd, "state {s}: {freq} vs {p}");
    }
    assert_eq!(counts.iter().sum::<usize>(), counts[1] + counts[3] + counts[5] + counts[7]);
}

#[test]
fn gridworld_custom_features_and_start_distribution() {
    let features: Vec<Vec<f64>> = (0..4).map(|s| vec![s as f64, 1.0]).collect();
    let g = GridWorld::builder(2, 2)
        .goal(1, 1, 2.0)
        .reward_cell(0, 1, 0.5)
        .features(features.clone())
        .start_distribution(vec![0.5, 0.25, 0.25, 0.0])
        .build()
        .unwrap();
    let mdp = g.mdp().unwrap();
    assert_eq!(mdp.state_features.as_ref(), Some(&features));
    assert_eq!(mdp.initial, vec![0.5, 0.25, 0.25, 0.0]);
    // Entering the reward cell (0, 1) pays 0.5 but does not terminate.
    let t = mdp.transitions[0][2][0];
    assert_eq!((t.next_state, t.reward, t.terminated), (1, 0.5, false));
}

#[test]
fn gridworld_builder_rejects_bad_options() {
    let b = || GridWorld::builder(3, 2).goal(1, 2, 1.0);
    assert!(err_text(b().wall(2, 0).build()).contains("wall (2, 0) is outside"));
    assert!(err_text(GridWorld::builder(3, 2).build()).contains("no goal"));
    assert!(err_text(GridWorld::builder(0, 2).build()).contains("at least 1x1"));
    assert!(err_text(b().goal(5, 5, 1.0).build()).contains("goal (5, 5) is outside"));
    assert!(err_text(b().wall(1, 2).build()).contains("on a wall"));
    assert!(err_text(b().goal(1, 2, 3.0).build()).contains("twice"));
    assert!(err_text(b().slip(1.5).build()).contains("slip probability 1.5"));
    assert!(err_text(b().start(1, 2).build()).contains("start (1, 2) is on a wall or goal"));
    assert!(err_text(b().wall(0, 0).build()).contains("start (0, 0)"));
    assert!(err_text(b().start_distribution(vec![1.0; 3]).build()).contains("3 entries for 6 states"));
    assert!(err_text(b().start_distribution(vec![0.5, 0.0, 0.0, 0.0, 0.0, 0.0]).build()).contains("sums to 0.5"));
    assert!(err_text(b().features(vec![vec![1.0]; 5]).build()).contains("5 feature vectors"));
    let ragged = vec![vec![1.0], vec![1.0, 2.0], vec![1.0], vec![1.0], vec![1.0], vec![1.0]];
    assert!(err_text(b().features(ragged).build()).contains("state 1 has 2 values"));
    assert!(GridWorld::v0().unwrap().mdp().unwrap().validate().is_ok());
}

#[test]
fn gridworld_invalid_action_and_episode_to_goal() {
    let mut g = GridWorld::builder(3, 1).goal(0, 2, 1.0).step_reward(-1.0).build().unwrap();
    g.reset(Some(0)).unwrap();
    assert!(matches!(g.step(&Action::Discrete(4)), Err(CoreError::InvalidAction { .. })));
    let a = g.step(&Action::Discrete(2)).unwrap();
    let b = g.step(&Action::Discrete(2)).unwrap();
    assert_eq!((a.obs[0], a.reward, a.terminated), (1.0, -1.0, false));
    assert_eq!((b.obs[0], b.reward, b.terminated), (2.0, 0.0, true));
}

#[test]
fn bandit_optimal_arm_and_regret() {
    let b = BernoulliBandit::new(vec![0.2, 0.7, 0.5, 0.7]).unwrap();
    assert_eq!(b.optimal_arm(), 1, "lowest index among ties");
    assert_eq!(b.arm_means(), &[0.2, 0.7, 0.5, 0.7]);
    assert!((b.regret(0).unwrap() - 0.5).abs() < 1e-12);
    assert_eq!(b.regret(3).unwrap(), 0.0);
    assert!(b.regret(4).is_err());
    let g = GaussianBandit::with_common_std(vec![-1.0, 2.0, 0.5], 1.0).unwrap();
    assert_eq!(g.optimal_arm(), 1);
    assert_eq!(g.regret(0).unwrap(), 3.0);
    assert!(BernoulliBandit::new(vec![1.2]).is_err());
    assert!(BernoulliBandit::new(vec![]).is_err());
    assert!(GaussianBandit::new(vec![0.0, 1.0], vec![1.0]).is_err());
    assert!(GaussianBandit::new(vec![0.0], vec![-1.0]).is_err());
}

#[test]
fn a_bandit_table_holds_its_arms_reward_distributions() {
    let b = BernoulliBandit::new(vec![0.25, 0.75]).unwrap();
    let mdp = b.mdp().expect("bandits have a table");
    mdp.validate().unwrap();
    assert_eq!((mdp.n_states, mdp.n_actions), (1, 2));
    // Arm 0 pays 1 with probability 1/4 and 0 otherwise; one pull ends the episode.
    let arm0: Vec<(f64, f64, bool)> = mdp.transitions[0][0].iter().map(|t| (t.prob, t.reward, t.terminated)).collect();
    assert_eq!(arm0, vec![(0.25, 1.0, true), (0.75, 0.0, true)]);
    assert_eq!(mdp.expected_reward(0, 1), 0.75);
    assert_eq!(b.tabular_state(), Some(0));
    // Several pulls per episode: the one-state table is the continuing problem.
    let g = GaussianBandit::with_common_std(vec![-1.0, 2.0], 1.0).unwrap().with_horizon(5).unwrap();
    let mdp = g.mdp().unwrap();
    assert_eq!((mdp.expected_reward(0, 0), mdp.expected_reward(0, 1)), (-1.0, 2.0));
    assert!(mdp.transitions[0].iter().flatten().all(|t| !t.terminated && t.next_state == 0));
}

#[test]
fn bandit_rewards_have_the_arm_means() {
    let mut b = BernoulliBandit::new(vec![0.1, 0.8]).unwrap();
    let mut g = GaussianBandit::new(vec![1.5, -0.5], vec![2.0, 0.5]).unwrap();
    let n = 20_000;
    let mut obs = [0.0];
    b.reset_into(Some(1), &mut obs).unwrap();
    g.reset_into(Some(1), &mut obs).unwrap();
    let (mut sb, mut sg, mut sg2) = (0.0, 0.0, 0.0);
    for _ in 0..n {
        let o = b.step_into(&Action::Discrete(1), &mut obs).unwrap();
        assert!(o.terminated && obs[0] == 0.0);
        sb += o.reward;
        b.reset_into(None, &mut obs).unwrap();
        let r = g.step_into(&Action::Discrete(0), &mut obs).unwrap().reward;
        sg += r;
        sg2 += r * r;
        g.reset_into(None, &mut obs).unwrap();
    }
    let nf = n as f64;
    assert!((sb / nf - 0.8).abs() < 5.0 * (0.8 * 0.2 / nf).sqrt(), "{}", sb / nf);
    let mean = sg / nf;
    assert!((mean - 1.5).abs() < 5.0 * 2.0 / nf.sqrt(), "{mean}");
    let var = sg2 / nf - mean * mean;
    assert!((var - 4.0).abs() < 0.2, "{var}");
}

#[test]
fn bandit_horizon_seeding_and_errors() {
    let mut b = BernoulliBandit::random(5, 7).unwrap().with_horizon(3).unwrap();
    assert_eq!(b.arm_means(), BernoulliBandit::random(5, 7).unwrap().arm_means());
    assert_ne!(b.arm_means(), BernoulliBandit::random(5, 8).unwrap().arm_means());
    assert!(b.arm_means().iter().all(|p| (0.0..1.0).contains(p)));
    assert!(matches!(b.step(&Action::Discrete(0)), Err(CoreError::NeedsReset { .. })));
    b.reset(Some(0)).unwrap();
    let done: Vec<bool> = (0..3).map(|_| b.step(&Action::Discrete(2)).unwrap().terminated).collect();
    assert_eq!(done, vec![false, false, true]);
    assert!(matches!(b.step(&Action::Discrete(2)), Err(CoreError::NeedsReset { .. })));
    b.reset(None).unwrap();
    assert!(matches!(b.step(&Action::Discrete(5)), Err(CoreError::InvalidAction { .. })));
    let rewards = |seed| {
        let mut g = GaussianBandit::random(10, 3).unwrap().with_horizon(50).unwrap();
        g.reset(Some(seed)).unwrap();
        (0..50).map(|t| g.step(&Action::Discrete(t % 10)).unwrap().reward).collect::<Vec<_>>()
    };
    assert_eq!(rewards(4), rewards(4));
    assert_ne!(rewards(4), rewards(5));
}

fn system(noise: f64) -> LinearGaussianConfig {
    LinearGaussianConfig {
        a: Matrix::from_rows(&[&[0.9, 0.2], &[-0.1, 1.05]]).unwrap(),
        b: Matrix::from_rows(&[&[0.3, 0.0], &[0.1, 0.7]]).unwrap(),
        q: Matrix::from_rows(&[&[2.0, 0.5], &[0.5, 1.0]]).unwrap(),
        r: Matrix::diagonal(&[0.1, 0.4]),
        noise_cov: Matrix::diagonal(&[noise, noise]),
        initial_mean: vec![1.0, -2.0],
        initial_cov: Matrix::zeros(2, 2),
        horizon: Some(4),
    }
}

#[test]
fn linear_gaussian_without_noise_is_exactly_ax_plus_bu() {
    let mut env = LinearGaussian::new(system(0.0)).unwrap();
    let obs = env.reset(Some(0)).unwrap();
    assert_eq!(obs, vec![1.0, -2.0], "zero initial covariance starts at the mean");
    let mut x = [1.0f64, -2.0];
    let controls = [[0.5f32, -1.0], [0.25, 2.0], [-1.5, 0.0], [0.0, 0.75]];
    for (t, u) in controls.iter().enumerate() {
        let step = env.step(&Action::Continuous(u.to_vec())).unwrap();
        let (u0, u1) = (f64::from(u[0]), f64::from(u[1]));
        // cost = ½ xᵀQx + ½ uᵀRu with Q = [[2, .5], [.5, 1]], R = diag(.1, .4)
        let cost = 0.5 * (2.0 * x[0] * x[0] + x[0] * x[1] + x[1] * x[1]) + 0.5 * (0.1 * u0 * u0 + 0.4 * u1 * u1);
        assert!((step.reward + cost).abs() < 1e-12, "reward {} vs -{cost}", step.reward);
        x = [0.9 * x[0] + 0.2 * x[1] + 0.3 * u0, -0.1 * x[0] + 1.05 * x[1] + (0.1 * u0 + 0.7 * u1)];
        assert_eq!(env.state().unwrap(), x.to_vec(), "step {t}");
        assert_eq!(step.obs, vec![x[0] as f32, x[1] as f32]);
        assert!(!step.terminated);
        assert_eq!(step.truncated, t == 3, "horizon 4 truncates the fourth step");
    }
}

#[test]
fn linear_gaussian_noise_has_the_configured_covariance() {
    let mut config = system(0.0);
    config.a = Matrix::zeros(2, 2);
    config.noise_cov = Matrix::from_rows(&[&[1.0, 0.6], &[0.6, 2.0]]).unwrap();
    config.horizon = None;
    let mut env = LinearGaussian::new(config).unwrap();
    env.reset(Some(5)).unwrap();
    // With A = 0 and u = 0, x' = w: its sample covariance estimates Σ_w.
    let n = 40_000;
    let (mut s00, mut s01, mut s11, mut m0) = (0.0, 0.0, 0.0, 0.0);
    for _ in 0..n {
        env.step(&Action::Continuous(vec![0.0, 0.0])).unwrap();
        let x = env.x();
        s00 += x[0] * x[0];
        s01 += x[0] * x[1];
        s11 += x[1] * x[1];
        m0 += x[0];
    }
    let nf = n as f64;
    assert!((m0 / nf).abs() < 0.03, "{}", m0 / nf);
    assert!((s00 / nf - 1.0).abs() < 0.05 && (s01 / nf - 0.6).abs() < 0.05 && (s11 / nf - 2.0).abs() < 0.08);
}

#[test]
fn linear_gaussian_validates_and_exposes_matrices() {
    let env = LinearGaussian::double_integrator().unwrap();
    assert_eq!(env.a().data(), &[1.0, 0.1, 0.0, 1.0]);
    assert_eq!((env.b().rows(), env.b().cols()), (2, 1));
    assert_eq!(env.q(), &Matrix::identity(2));
    assert_eq!(env.r().data(), &[0.1]);
    assert_eq!((env.state_dim(), env.action_dim(), env.spec().max_episode_steps), (2, 1, Some(100)));
    assert!(env.action_space().as_box().is_some_and(|b| !b.is_bounded()));
    let mut bad = system(0.0);
    bad.b = Matrix::zeros(3, 2);
    assert!(err_text(LinearGaussian::new(bad)).contains("B is 3x2, expected 2x2"));
    let mut bad = system(0.0);
    bad.noise_cov = Matrix::diagonal(&[1.0, -1.0]);
    assert!(err_text(LinearGaussian::new(bad)).contains("noise_cov is not positive semi-definite"));
    let mut bad = system(0.0);
    bad.initial_mean = vec![0.0];
    assert!(err_text(LinearGaussian::new(bad)).contains("initial_mean"));
    let mut env = LinearGaussian::new(system(0.0)).unwrap();
    assert!(matches!(env.step(&Action::Continuous(vec![0.0, 0.0])), Err(CoreError::NeedsReset { .. })));
    env.reset(None).unwrap();
    assert!(matches!(env.step(&Action::Continuous(vec![f32::NAN, 0.0])), Err(CoreError::InvalidAction { .. })));
    assert!(matches!(env.step(&Action::Discrete(0)), Err(CoreError::InvalidAction { .. })));
    let mut obs = [0.0f32; 2];
    env.set_state(&[3.0, 4.0], &mut obs).unwrap();
    assert_eq!(obs, [3.0, 4.0]);
    assert!(env.set_state(&[3.0], &mut obs).is_err());
}

#[test]
fn registry_builds_simple_envs() {
    use deeprl_envs::registry::{make, make_with};
    let g = make("GridWorld-v0").unwrap();
    assert_eq!((g.observation_space().n(), g.spec().max_episode_steps), (Some(25), Some(100)));
    let still = make_with("GridWorld-v0", &[("slip", "0")]).unwrap();
    assert_eq!(still.mdp().unwrap().transitions[0][2].len(), 1);
    let mut b = make_with("BernoulliBandit-v0", &[("k", "4"), ("horizon", "2")]).unwrap();
    assert_eq!(b.action_space().n(), Some(4));
    b.reset(Some(0)).unwrap();
    assert!(!b.step(&Action::Discrete(0)).unwrap().terminated);
    assert!(b.step(&Action::Discrete(0)).unwrap().terminated);
    assert_eq!(make("GaussianBandit-v0").unwrap().action_space().n(), Some(10));
    let mut lq = make_with("LinearGaussian-v0", &[("horizon", "3"), ("noise_std", "0")]).unwrap();
    lq.reset(Some(0)).unwrap();
    let flags: Vec<bool> = (0..3).map(|_| lq.step(&Action::Continuous(vec![0.0])).unwrap().truncated).collect();
    assert_eq!(flags, vec![false, false, true]);
    assert!(make_with("LinearGaussian-v0", &[("noise_std", "-1")]).is_err());
}
