//! FrozenLake, CliffWalking and Taxi against Gymnasium 1.4.0's recorded transition
//! tables (tests/data/golden, copied from shared/golden), plus sampling, seeding and
//! error behaviour.

use deeprl_core::tabular::TabularMdp;
use deeprl_core::{Action, CoreError, Env};
use deeprl_envs::toy_text::{CliffWalking, FrozenLake, FrozenLakeConfig, Taxi, TaxiConfig};
use serde_json::Value;

fn golden(name: &str) -> Value {
    let path = format!("{}/tests/data/golden/{name}", env!("CARGO_MANIFEST_DIR"));
    let text = std::fs::read_to_string(&path).unwrap_or_else(|e| panic!("{path}: {e}"));
    serde_json::from_str(&text).unwrap_or_else(|e| panic!("{path}: {e}"))
}

/// Asserts that `mdp` equals the golden `P` and `initial_state_distrib` bit for bit.
fn assert_table_equals(name: &str, mdp: &TabularMdp) {
    let g = golden(name);
    assert_eq!(g["n_states"].as_u64(), Some(mdp.n_states as u64), "{name}: n_states");
    assert_eq!(g["n_actions"].as_u64(), Some(mdp.n_actions as u64), "{name}: n_actions");
    let initial: Vec<f64> =
        g["initial_state_distrib"].as_array().unwrap().iter().map(|v| v.as_f64().unwrap()).collect();
    assert_eq!(initial, mdp.initial, "{name}: initial_state_distrib");
    let p = g["P"].as_object().unwrap();
    assert_eq!(p.len(), mdp.n_states, "{name}: states in P");
    for s in 0..mdp.n_states {
        let row = p[&s.to_string()].as_object().unwrap();
        assert_eq!(row.len(), mdp.n_actions, "{name}: actions of state {s}");
        for a in 0..mdp.n_actions {
            let expected = row[&a.to_string()].as_array().unwrap();
            let got = &mdp.transitions[s][a];
            assert_eq!(expected.len(), got.len(), "{name}: number of outcomes of P[{s}][{a}]");
            for (k, (e, t)) in expected.iter().zip(got).enumerate() {
                let e = e.as_array().unwrap();
                let what = format!("{name}: P[{s}][{a}][{k}]");
                assert_eq!(e[0].as_f64().unwrap().to_bits(), t.prob.to_bits(), "{what} prob {} vs {}", e[0], t.prob);
                assert_eq!(e[1].as_u64().unwrap() as usize, t.next_state, "{what} next state");
                assert_eq!(e[2].as_f64().unwrap(), t.reward, "{what} reward");
                assert_eq!(e[3].as_bool().unwrap(), t.terminated, "{what} terminated");
            }
        }
    }
}

fn frozen_lake(map: &str, slippery: bool) -> FrozenLake {
    FrozenLake::new(&FrozenLakeConfig::map_name(map).unwrap().slippery(slippery)).unwrap()
}

#[test]
fn frozen_lake_tables_equal_gymnasium() {
    for (map, slippery) in [("4x4", false), ("4x4", true), ("8x8", true)] {
        let name = format!("FrozenLake-v1-map_name={map}-is_slippery={}.json", if slippery { "True" } else { "False" });
        let g = golden(&name);
        assert_eq!(g["kwargs"]["map_name"], map);
        assert_eq!(g["kwargs"]["is_slippery"], slippery);
        assert_table_equals(&name, frozen_lake(map, slippery).mdp().unwrap());
    }
}

#[test]
fn cliff_walking_table_equals_gymnasium() {
    assert_table_equals("CliffWalking-v1.json", CliffWalking::new(false).unwrap().mdp().unwrap());
}

#[test]
fn taxi_table_equals_gymnasium() {
    assert_table_equals("Taxi-v4.json", Taxi::new(TaxiConfig::default()).unwrap().mdp().unwrap());
}

#[test]
fn specs_follow_gymnasium_registration() {
    let lake = frozen_lake("4x4", true);
    assert_eq!((lake.spec().id.as_str(), lake.spec().max_episode_steps), ("FrozenLake-v1", Some(100)));
    assert_eq!(lake.spec().reward_threshold, Some(0.70));
    let big = FrozenLake::eight_by_eight(true).unwrap();
    assert_eq!((big.spec().id.as_str(), big.spec().max_episode_steps), ("FrozenLake8x8-v1", Some(200)));
    assert_eq!(big.spec().reward_threshold, Some(0.85));
    let cliff = CliffWalking::new(false).unwrap();
    assert_eq!((cliff.spec().max_episode_steps, cliff.spec().reward_threshold), (None, None));
    let taxi = Taxi::new(TaxiConfig::default()).unwrap();
    assert_eq!((taxi.spec().max_episode_steps, taxi.spec().reward_threshold), (Some(200), Some(8.0)));
    assert_eq!(taxi.observation_space().n(), Some(500));
    assert_eq!(taxi.action_space().n(), Some(6));
}

/// Chi-square statistic of observed counts against expected probabilities (cells with
/// zero probability must have zero count).
fn chi_square(counts: &[usize], probs: &[f64], n: usize) -> f64 {
    counts
        .iter()
        .zip(probs)
        .map(|(&c, &p)| {
            if p == 0.0 {
                assert_eq!(c, 0, "an outcome of probability 0 occurred");
                0.0
            } else {
                let e = p * n as f64;
                (c as f64 - e).powi(2) / e
            }
        })
        .sum()
}

#[test]
fn sampled_steps_follow_the_table() {
    // Slippery FrozenLake (duplicates summed by next_state_probs), slippery CliffWalking
    // and rainy Taxi: every (s, a) sampled from its state, compared by chi-square.
    let mut envs: Vec<Box<dyn Env>> = vec![
        Box::new(frozen_lake("4x4", true)),
        Box::new(CliffWalking::new(true).unwrap()),
        Box::new(Taxi::new(TaxiConfig { is_rainy: true, ..TaxiConfig::default() }).unwrap()),
    ];
    let draws = 3000;
    let mut obs = [0.0f32];
    for env in &mut envs {
        let mdp = env.mdp().unwrap().clone();
        env.reset(Some(11)).unwrap();
        let cases = [(0, 0), (1, 1), (6, 2), (9, 3), (14, 2), (2, 0)];
        for &(s, a) in &cases {
            let probs = mdp.next_state_probs(s, a);
            let mut counts = vec![0usize; mdp.n_states];
            for _ in 0..draws {
                env.set_state(&[s as f64], &mut obs).unwrap();
                env.step_into(&Action::Discrete(a), &mut obs).unwrap();
                counts[obs[0] as usize] += 1;
            }
            let support = probs.iter().filter(|p| **p > 0.0).count();
            let stat = chi_square(&counts, &probs, draws);
            // dof = support - 1 <= 2 here; 20 is far beyond the 99.99% quantile.
            assert!(stat < 20.0, "{}: s={s} a={a} chi2 {stat} with {support} outcomes", env.spec().id);
        }
    }
}

#[test]
fn taxi_resets_follow_initial_distribution() {
    let mut taxi = Taxi::new(TaxiConfig::default()).unwrap();
    let initial = taxi.mdp().unwrap().initial.clone();
    let n = 30_000;
    let mut counts = vec![0usize; 500];
    taxi.reset(Some(2)).unwrap();
    for _ in 0..n {
        let obs = taxi.reset(None).unwrap();
        counts[obs[0] as usize] += 1;
    }
    let stat = chi_square(&counts, &initial, n);
    // 299 degrees of freedom: mean 299, sd ~24.5.
    assert!(stat < 299.0 + 6.0 * 24.5, "chi2 {stat}");
    assert!(stat > 299.0 - 6.0 * 24.5, "suspiciously uniform: chi2 {stat}");
}

fn rollout(env: &mut dyn Env, seed: u64, steps: usize) -> Vec<(f32, f64, bool)> {
    let mut obs = vec![0.0; 1];
    env.reset_into(Some(seed), &mut obs).unwrap();
    let n = env.action_space().n().unwrap();
    (0..steps)
        .map(|t| {
            let out = env.step_into(&Action::Discrete((t * 7 + 3) % n), &mut obs).unwrap();
            if out.terminated {
                env.reset_into(None, &mut obs).unwrap();
            }
            (obs[0], out.reward, out.terminated)
        })
        .collect()
}

#[test]
fn same_seed_same_trajectory() {
    let mut a = frozen_lake("8x8", true);
    let mut b = frozen_lake("8x8", true);
    let ta = rollout(&mut a, 42, 300);
    assert_eq!(ta, rollout(&mut b, 42, 300));
    assert_ne!(ta, rollout(&mut b, 43, 300), "a different seed should change a 300-step slippery walk");
    let mut taxi = Taxi::new(TaxiConfig { is_rainy: true, fickle_passenger: true, ..TaxiConfig::default() }).unwrap();
    let tt = rollout(&mut taxi, 5, 300);
    assert_eq!(tt, rollout(&mut taxi, 5, 300));
}

#[test]
fn boxed_clone_and_set_state_continue_identically() {
    let mut env = frozen_lake("4x4", true);
    let mut obs = [0.0];
    env.reset_into(Some(9), &mut obs).unwrap();
    env.step_into(&Action::Discrete(2), &mut obs).unwrap();
    let mut copy = env.boxed_clone().unwrap();
    for a in [1, 2, 1, 2, 1] {
        let x = env.step(&Action::Discrete(a)).unwrap();
        let y = copy.step(&Action::Discrete(a)).unwrap();
        assert_eq!(x, y);
    }
    env.set_state(&[10.0], &mut obs).unwrap();
    assert_eq!((obs[0], env.tabular_state(), env.state()), (10.0, Some(10), Some(vec![10.0])));
    assert!(matches!(env.set_state(&[16.0], &mut obs), Err(CoreError::InvalidState { .. })));
    assert!(matches!(env.set_state(&[1.5], &mut obs), Err(CoreError::InvalidState { .. })));
}

#[test]
fn non_slippery_path_reaches_goal() {
    let mut env = frozen_lake("4x4", false);
    assert_eq!(env.reset(Some(0)).unwrap(), vec![0.0]);
    // right, right, down, down, down, right: 0 -> 1 -> 2 -> 6 -> 10 -> 14 -> 15
    let path = [(2, 1.0), (2, 2.0), (1, 6.0), (1, 10.0), (1, 14.0), (2, 15.0)];
    for (i, (a, s)) in path.iter().enumerate() {
        let step = env.step(&Action::Discrete(*a)).unwrap();
        assert_eq!(step.obs, vec![*s]);
        let last = i == path.len() - 1;
        assert_eq!((step.reward, step.terminated, step.truncated), (if last { 1.0 } else { 0.0 }, last, false));
    }
    // Falling into the hole at 5 terminates with reward 0.
    env.reset(None).unwrap();
    let step = env.step(&Action::Discrete(1)).unwrap();
    let step2 = env.step(&Action::Discrete(2)).unwrap();
    assert_eq!((step.obs[0], step.terminated), (4.0, false));
    assert_eq!((step2.obs[0], step2.reward, step2.terminated), (5.0, 0.0, true));
}

#[test]
fn invalid_actions_and_missing_reset_are_errors() {
    let mut lake = frozen_lake("4x4", true);
    assert!(matches!(lake.step(&Action::Discrete(0)), Err(CoreError::NeedsReset { .. })));
    lake.reset(Some(0)).unwrap();
    let err = lake.step(&Action::Discrete(4)).unwrap_err();
    assert!(matches!(err, CoreError::InvalidAction { .. }), "{err}");
    assert!(err.to_string().contains("FrozenLake-v1"), "{err}");
    let mut taxi = Taxi::new(TaxiConfig::default()).unwrap();
    taxi.reset(Some(0)).unwrap();
    assert!(matches!(taxi.step(&Action::Continuous(vec![1.0])), Err(CoreError::InvalidAction { .. })));
    assert!(matches!(taxi.step(&Action::Discrete(6)), Err(CoreError::InvalidAction { .. })));
    let mut cliff = CliffWalking::new(false).unwrap();
    cliff.reset(None).unwrap();
    assert!(matches!(cliff.step(&Action::Discrete(9)), Err(CoreError::InvalidAction { .. })));
    let mut short = [0.0f32; 0];
    assert!(matches!(cliff.reset_into(None, &mut short), Err(CoreError::Shape(_))));
}

#[test]
fn renders_have_expected_sizes() {
    let mut envs: Vec<Box<dyn Env>> = vec![
        Box::new(frozen_lake("8x8", true)),
        Box::new(CliffWalking::new(false).unwrap()),
        Box::new(Taxi::new(TaxiConfig::default()).unwrap()),
    ];
    let sizes = [(512, 512), (720, 240), (320, 320)];
    for (env, size) in envs.iter_mut().zip(sizes) {
        env.reset(Some(1)).unwrap();
        let f = env.render().unwrap();
        assert_eq!((f.width, f.height), size, "{}", env.spec().id);
        assert_eq!(f.pixels.len(), f.width * f.height * 3);
        let first = f.get(0, 0);
        assert!((0..f.height).any(|y| (0..f.width).any(|x| f.get(x, y) != first)), "a blank frame");
    }
}

#[test]
fn registry_builds_toy_text_with_options() {
    use deeprl_envs::registry::{make, make_with};
    let mut lake = make_with("FrozenLake-v1", &[("map_name", "8x8"), ("is_slippery", "false")]).unwrap();
    assert_table_equals(
        "FrozenLake-v1-map_name=4x4-is_slippery=False.json",
        make_with("FrozenLake-v1", &[("is_slippery", "False")]).unwrap().mdp().unwrap(),
    );
    assert_eq!(lake.observation_space().n(), Some(64));
    assert_eq!(lake.spec().max_episode_steps, Some(100), "Gymnasium keeps FrozenLake-v1's limit for 8x8");
    // Walking into the top wall forever is truncated by the registry's time limit.
    lake.reset(Some(0)).unwrap();
    let last = (0..100).map(|_| lake.step(&Action::Discrete(3)).unwrap()).last().unwrap();
    assert!(last.truncated && !last.terminated);
    let custom = make_with("FrozenLake-v1", &[("desc", "SH/FG"), ("is_slippery", "false")]).unwrap();
    let mdp = custom.mdp().unwrap();
    assert_eq!((mdp.n_states, mdp.transitions[2][2][0].next_state, mdp.transitions[2][2][0].reward), (4, 3, 1.0));
    assert!(make_with("FrozenLake-v1", &[("desc", "SX/FG")]).is_err());
    let unknown = make_with("FrozenLake-v1", &[("map_size", "8x8")]).err().map(|e| e.to_string());
    assert!(unknown.is_some_and(|e| e.contains("map_name")));
    assert_eq!(make("FrozenLake8x8-v1").unwrap().spec().max_episode_steps, Some(200));
    assert_table_equals("CliffWalking-v1.json", make("CliffWalking-v1").unwrap().mdp().unwrap());
    let slippery = make("CliffWalkingSlippery-v1").unwrap();
    assert_eq!(slippery.mdp().unwrap().transitions[0][0].len(), 3);
    assert_table_equals("Taxi-v4.json", make("Taxi-v4").unwrap().mdp().unwrap());
    let rainy = make_with("Taxi-v4", &[("is_rainy", "true")]).unwrap();
    assert_eq!(rainy.mdp().unwrap().transitions[0][0].len(), 3);
}
