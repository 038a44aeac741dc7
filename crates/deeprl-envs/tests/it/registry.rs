//! The registry and the behaviour every classic-control environment shares: invalid
//! actions, seeding, time limits, rendering, state get/set and cloning.

use deeprl_core::{Action, CoreError, Env, Space};
use deeprl_envs::registry::{self, EnvOptions, make_unwrapped, make_with};
use deeprl_envs::{list_envs, make};

const CLASSIC: [&str; 6] =
    ["CartPole-v1", "CartPole-v0", "Acrobot-v1", "MountainCar-v0", "MountainCarContinuous-v0", "Pendulum-v1"];

/// A fixed, valid action sequence for `space` (alternating discrete actions, a swept torque).
fn actions(space: &Space, n: usize) -> Vec<Action> {
    (0..n)
        .map(|t| match space {
            Space::Discrete(k) => Action::Discrete((t * 7 + t / 3) % k),
            Space::Box(b) => Action::Continuous(vec![b.high[0] * ((t as f32) * 0.37).sin()]),
            other => panic!("unexpected space {other}"),
        })
        .collect()
}

fn trajectory(env: &mut dyn Env, seed: Option<u64>, n: usize) -> Vec<f32> {
    let mut out = env.reset(seed).unwrap();
    for a in actions(env.action_space(), n) {
        let step = env.step(&a).unwrap();
        out.extend(step.obs);
        if step.terminated || step.truncated {
            break;
        }
    }
    out
}

#[test]
fn registry_lists_gymnasium_specs() {
    let infos = list_envs();
    let find = |id: &str| infos.iter().find(|i| i.id == id).unwrap_or_else(|| panic!("{id} not listed"));
    let expected = [
        ("CartPole-v1", Some(500), Some(475.0), Space::Discrete(2), 4),
        ("CartPole-v0", Some(200), Some(195.0), Space::Discrete(2), 4),
        ("Acrobot-v1", Some(500), Some(-100.0), Space::Discrete(3), 6),
        ("MountainCar-v0", Some(200), Some(-110.0), Space::Discrete(3), 2),
        ("Pendulum-v1", Some(200), None, Space::Box(deeprl_core::BoxSpace::uniform(-2.0, 2.0, &[1])), 3),
        (
            "MountainCarContinuous-v0",
            Some(999),
            Some(90.0),
            Space::Box(deeprl_core::BoxSpace::uniform(-1.0, 1.0, &[1])),
            2,
        ),
    ];
    for (id, steps, threshold, action_space, obs_dim) in expected {
        let info = find(id);
        assert_eq!(info.max_episode_steps, steps, "{id}");
        assert_eq!(info.reward_threshold, threshold, "{id}");
        assert_eq!(info.action_space, action_space, "{id}");
        assert_eq!(info.observation_space.flat_dim(), obs_dim, "{id}");
        assert!(!info.description.is_empty());
        let env = make(id).unwrap();
        assert_eq!(env.spec().id, id);
        assert_eq!(env.spec().max_episode_steps, steps);
    }
    assert_eq!(infos.len(), registry::entries().len(), "every registry row builds with default options");
    let cartpole = find("CartPole-v1").observation_space.as_box().unwrap().clone();
    assert_eq!(cartpole.high[0], 4.8);
    assert_eq!(cartpole.high[2], (12.0 * 2.0 * std::f64::consts::PI / 360.0 * 2.0) as f32);
    assert!(cartpole.high[1].is_infinite());
}

#[test]
fn unknown_ids_suggest_the_closest() {
    let msg = make("CartPole-v2").err().unwrap().to_string();
    assert!(msg.contains("`CartPole-v2`") && msg.contains("did you mean CartPole-v1"), "{msg}");
    let msg = make("pendulum-v1").err().unwrap().to_string();
    assert!(msg.contains("did you mean Pendulum-v1"), "{msg}");
    let msg = make("MountainCarContinuous").err().unwrap().to_string();
    assert!(msg.contains("MountainCarContinuous-v0"), "{msg}");
    let msg = make("Breakout-v5").err().unwrap().to_string();
    assert!(msg.contains("registered ids:") && msg.contains("Acrobot-v1"), "{msg}");
    assert!(matches!(make("CartPole-v2"), Err(CoreError::InvalidArgument(_))));
}

#[test]
fn options_are_applied_and_unknown_keys_rejected() {
    let msg = make_with("Pendulum-v1", &[("gravity", "9.81")]).err().unwrap().to_string();
    assert!(msg.contains("unknown option `gravity`") && msg.contains("g (default 10.0)"), "{msg}");
    let msg = make_with("Acrobot-v1", &[("x", "1")]).err().unwrap().to_string();
    assert!(msg.contains("takes no options"), "{msg}");
    let msg = make_with("CartPole-v1", &[("sutton_barto_reward", "maybe")]).err().unwrap().to_string();
    assert!(msg.contains("sutton_barto_reward=maybe"), "{msg}");

    // Sutton-Barto reward: 0 per step until termination, then -1.
    let mut env = make_with("CartPole-v1", &[("sutton_barto_reward", "true")]).unwrap();
    env.reset(Some(3)).unwrap();
    let mut rewards = Vec::new();
    loop {
        let s = env.step(&Action::Discrete(1)).unwrap();
        rewards.push(s.reward);
        if s.terminated {
            break;
        }
    }
    assert!(rewards[..rewards.len() - 1].iter().all(|r| *r == 0.0));
    assert_eq!(rewards.last(), Some(&-1.0));

    // A goal velocity the car cannot reach at the flag keeps the episode going.
    let opts = EnvOptions::parse("goal_velocity=0.5").unwrap();
    let mut strict = registry::make_unwrapped_with_options("MountainCar-v0", &opts).unwrap();
    let mut obs = vec![0.0; 2];
    strict.set_state(&[0.49, 0.06], &mut obs).unwrap();
    assert!(!strict.step(&Action::Discrete(2)).unwrap().terminated);
    let mut default = make_unwrapped("MountainCar-v0").unwrap();
    default.set_state(&[0.49, 0.06], &mut obs).unwrap();
    assert!(default.step(&Action::Discrete(2)).unwrap().terminated);

    // Heavier gravity pulls the pendulum down faster.
    let mut light = make("Pendulum-v1").unwrap();
    let mut heavy = make_with("Pendulum-v1", &[("g", "20")]).unwrap();
    let mut o = vec![0.0; 3];
    light.set_state(&[0.5, 0.0], &mut o).unwrap();
    heavy.set_state(&[0.5, 0.0], &mut o).unwrap();
    let zero = Action::Continuous(vec![0.0]);
    let (a, b) = (light.step(&zero).unwrap().obs[2], heavy.step(&zero).unwrap().obs[2]);
    assert!((b - 2.0 * a).abs() < 1e-6 && a > 0.0, "{a} {b}");
}

#[test]
fn invalid_actions_are_errors_naming_env_space_and_value() {
    for id in CLASSIC {
        let mut env = make(id).unwrap();
        env.reset(Some(0)).unwrap();
        let space = env.action_space().clone();
        let bad: Vec<(Action, &str)> = match &space {
            Space::Discrete(n) => vec![
                (Action::Discrete(*n), "out of range"),
                (Action::Discrete(usize::MAX), "out of range"),
                (Action::Continuous(vec![0.0]), "does not belong"),
                (Action::MultiDiscrete(vec![0]), "does not belong"),
            ],
            _ => vec![
                (Action::Continuous(vec![f32::NAN]), "not finite"),
                (Action::Continuous(vec![f32::INFINITY]), "not finite"),
                (Action::Continuous(vec![0.0, 0.0]), "expected 1 values"),
                (Action::Continuous(vec![]), "expected 1 values"),
                (Action::Discrete(0), "does not belong"),
            ],
        };
        for (action, reason) in bad {
            let err = env.step(&action).err().unwrap_or_else(|| panic!("{id} accepted {action:?}"));
            let CoreError::InvalidAction { .. } = &err else { panic!("{id}: {err:?}") };
            let msg = err.to_string();
            assert!(msg.contains(id) && msg.contains(&space.to_string()) && msg.contains(&action.to_string()), "{msg}");
            assert!(msg.contains(reason), "{msg} should say {reason:?}");
        }
        // The env is still usable after rejecting actions.
        assert!(env.step(&actions(&space, 1)[0]).is_ok());
    }
}

#[test]
fn out_of_bound_torques_are_clipped_not_rejected() {
    for id in ["Pendulum-v1", "MountainCarContinuous-v0"] {
        let mut a = make(id).unwrap();
        let mut b = make(id).unwrap();
        a.reset(Some(5)).unwrap();
        b.reset(Some(5)).unwrap();
        let high = a.action_space().as_box().unwrap().high[0];
        let sa = a.step(&Action::Continuous(vec![high * 10.0])).unwrap();
        let sb = b.step(&Action::Continuous(vec![high])).unwrap();
        assert_eq!(sa.obs, sb.obs, "{id}: the force is clipped to the bound");
        if id == "MountainCarContinuous-v0" {
            // The energy penalty uses the unclipped action.
            assert!((sa.reward - (-0.1 * 100.0)).abs() < 1e-9 && (sb.reward + 0.1).abs() < 1e-9);
        }
    }
}

#[test]
fn seeding_reproduces_and_separates_trajectories() {
    for id in CLASSIC {
        let mut a = make(id).unwrap();
        let mut b = make(id).unwrap();
        assert_eq!(trajectory(a.as_mut(), Some(42), 50), trajectory(b.as_mut(), Some(42), 50), "{id}");
        let other = trajectory(b.as_mut(), Some(43), 50);
        assert_ne!(trajectory(a.as_mut(), Some(42), 50), other, "{id}");
        // An unseeded reset continues the generator: a new start, the same on both copies.
        let (ra, rb) = (a.reset(None).unwrap(), b.reset(Some(42)).and_then(|_| b.reset(None)).unwrap());
        assert_eq!(ra, rb, "{id}");
        assert_ne!(ra, a.reset(Some(42)).unwrap(), "{id}");
        // Fresh environments are deterministic too.
        assert_eq!(make(id).unwrap().reset(None).unwrap(), make(id).unwrap().reset(None).unwrap(), "{id}");
    }
}

#[test]
fn reset_distributions_match_gymnasium_ranges() {
    for (id, lo, hi) in [
        ("CartPole-v1", vec![-0.05; 4], vec![0.05; 4]),
        ("Acrobot-v1", vec![-0.1; 4], vec![0.1; 4]),
        ("MountainCar-v0", vec![-0.6, 0.0], vec![-0.4, 0.0]),
        ("MountainCarContinuous-v0", vec![-0.6, 0.0], vec![-0.4, 0.0]),
        ("Pendulum-v1", vec![-std::f64::consts::PI, -1.0], vec![std::f64::consts::PI, 1.0]),
    ] {
        let mut env = make(id).unwrap();
        let (mut min, mut max) = (vec![f64::INFINITY; lo.len()], vec![f64::NEG_INFINITY; lo.len()]);
        for seed in 0..300 {
            env.reset(Some(seed)).unwrap();
            let s = env.state().unwrap();
            for i in 0..s.len() {
                assert!(s[i] >= lo[i] && s[i] <= hi[i], "{id} seed {seed}: {s:?}");
                min[i] = min[i].min(s[i]);
                max[i] = max[i].max(s[i]);
            }
        }
        for i in 0..lo.len() {
            // 300 uniform draws cover all but a few percent of the range at each end.
            let width = hi[i] - lo[i];
            assert!(min[i] <= lo[i] + 0.05 * width && max[i] >= hi[i] - 0.05 * width, "{id}: {min:?} {max:?}");
        }
    }
}

#[test]
fn time_limits_truncate_as_gymnasium() {
    // Actions that never finish the episode: coasting in the valley, hanging still, no torque.
    for (id, action, limit) in [
        ("MountainCar-v0", Action::Discrete(1), 200),
        ("Acrobot-v1", Action::Discrete(1), 500),
        ("Pendulum-v1", Action::Continuous(vec![0.0]), 200),
        ("MountainCarContinuous-v0", Action::Continuous(vec![0.0]), 999),
    ] {
        let mut env = make(id).unwrap();
        for episode in 0..2 {
            env.reset(Some(episode)).unwrap();
            for t in 1..=limit {
                let s = env.step(&action).unwrap();
                assert!(!s.terminated, "{id} step {t}");
                assert_eq!(s.truncated, t == limit, "{id} step {t}");
                assert_eq!(env.elapsed_steps(), Some(t));
            }
        }
        let mut unwrapped = make_unwrapped(id).unwrap();
        unwrapped.reset(Some(0)).unwrap();
        assert!((0..limit + 10).all(|_| !unwrapped.step(&action).unwrap().truncated), "{id} unwrapped");
        assert_eq!(unwrapped.elapsed_steps(), None);
    }
    // CartPole can be stepped past termination (reward 0 from then on) until the limit.
    for (id, limit) in [("CartPole-v1", 500), ("CartPole-v0", 200)] {
        let mut env = make(id).unwrap();
        env.reset(Some(0)).unwrap();
        let mut first_terminal = None;
        for t in 1..=limit {
            let s = env.step(&Action::Discrete(1)).unwrap();
            if s.terminated && first_terminal.is_none() {
                first_terminal = Some(t);
                assert_eq!(s.reward, 1.0);
            } else if first_terminal.is_some() {
                assert_eq!(s.reward, 0.0, "{id} step {t}");
            }
            assert_eq!(s.truncated, t == limit, "{id} step {t}");
        }
        assert!(first_terminal.is_some_and(|t| t < limit), "{id}");
    }
}

#[test]
fn step_before_reset_and_bad_states_are_errors() {
    for id in CLASSIC {
        let mut env = make_unwrapped(id).unwrap();
        let a = actions(env.action_space(), 1).remove(0);
        assert!(matches!(env.step(&a), Err(CoreError::NeedsReset { .. })), "{id}");
        let n = env.state().unwrap().len();
        let mut obs = vec![0.0; env.observation_space().flat_dim()];
        assert!(matches!(env.set_state(&vec![0.0; n + 1], &mut obs), Err(CoreError::InvalidState { .. })));
        let mut nan = vec![0.0; n];
        nan[0] = f64::NAN;
        assert!(matches!(env.set_state(&nan, &mut obs), Err(CoreError::InvalidState { .. })));
        assert!(matches!(env.reset_into(None, &mut [0.0; 9]), Err(CoreError::Shape(_))), "{id}");
        env.set_state(&vec![0.01; n], &mut obs).unwrap();
        assert_eq!(env.state().unwrap(), vec![0.01; n]);
        assert!(env.step(&a).is_ok(), "set_state readies the env");
    }
}

#[test]
fn clones_continue_identically() {
    for id in CLASSIC {
        let mut env = make(id).unwrap();
        env.reset(Some(9)).unwrap();
        let acts = actions(env.action_space(), 30);
        for a in &acts[..10] {
            env.step(a).unwrap();
        }
        let mut copy = env.boxed_clone().unwrap();
        assert_eq!(copy.state(), env.state());
        assert_eq!(copy.elapsed_steps(), env.elapsed_steps());
        for a in &acts[10..] {
            assert_eq!(copy.step(a).unwrap(), env.step(a).unwrap(), "{id}");
        }
        // The copy's generator is independent but identical.
        assert_eq!(copy.reset(None).unwrap(), env.reset(None).unwrap());
    }
}

#[test]
fn renders_have_gymnasium_sizes_and_content() {
    for (id, w, h) in [
        ("CartPole-v1", 600, 400),
        ("Acrobot-v1", 500, 500),
        ("MountainCar-v0", 600, 400),
        ("MountainCarContinuous-v0", 600, 400),
        ("Pendulum-v1", 500, 500),
    ] {
        let mut env = make(id).unwrap();
        env.reset(Some(1)).unwrap();
        let a = actions(env.action_space(), 1).remove(0);
        env.step(&a).unwrap();
        let frame = env.render().unwrap_or_else(|| panic!("{id} does not render"));
        assert_eq!((frame.width, frame.height, frame.pixels.len()), (w, h, w * h * 3), "{id}");
        let white = frame.pixels.chunks(3).filter(|p| *p == [255, 255, 255]).count();
        assert!(white > w * h / 2, "{id}: background should be white");
        assert!(white < w * h - 500, "{id}: the scene should cover some pixels");
    }
    // The picture follows the state: the cart is drawn where it is.
    let mut env = make("CartPole-v1").unwrap();
    let mut obs = vec![0.0; 4];
    let dark_columns = |env: &dyn Env| {
        let f = env.render().unwrap();
        // Row 295 (y-down) crosses the cart body, 100..130 px above the bottom.
        (0..f.width).filter(|&x| f.get(x, 400 - 100 - 5).unwrap() == [0, 0, 0]).collect::<Vec<_>>()
    };
    env.set_state(&[0.0; 4], &mut obs).unwrap();
    let centre = dark_columns(env.as_ref());
    env.set_state(&[1.0, 0.0, 0.0, 0.0], &mut obs).unwrap();
    let right = dark_columns(env.as_ref());
    assert!(!centre.is_empty() && centre.iter().all(|x| (270..=330).contains(x)), "{centre:?}");
    assert!(right.iter().all(|x| (395..=455).contains(x)), "{right:?}");
}

#[test]
fn every_env_takes_pixels_and_frame_stack() {
    // Grey 32×32 renders, the last two stacked: a [2, 32, 32] box in [0, 1].
    let mut env = make_with("CartPole-v1", &[("pixels", "32"), ("frame_stack", "2")]).unwrap();
    let space = env.observation_space().as_box().unwrap().clone();
    assert_eq!(space.shape, vec![2, 32, 32]);
    assert!(space.low.iter().all(|&v| v == 0.0) && space.high.iter().all(|&v| v == 1.0));
    let obs = env.reset(Some(4)).unwrap();
    assert_eq!(obs.len(), 2 * 32 * 32);
    assert_eq!(obs[..1024], obs[1024..], "reset padding repeats the first frame");
    let (lo, hi) = obs.iter().fold((1.0f32, 0.0f32), |(a, b), &v| (a.min(v), b.max(v)));
    assert!(lo < 0.6 && hi == 1.0, "a dark cart on a white background: {lo}..{hi}");
    // The newest frame is the downsampled render of the state reached.
    let step = env.step(&Action::Discrete(1)).unwrap();
    let mut want = vec![0.0f32; 1024];
    deeprl_core::wrappers::grey_downsample(&env.render().unwrap(), 32, &mut want);
    assert_eq!(step.obs[1024..], want[..]);
    assert_eq!(step.obs[..1024], obs[..1024], "the older frame moved one slot back");
    // The pixels of the same seed's unwrapped env, drawn by hand.
    let mut plain = make("CartPole-v1").unwrap();
    plain.reset(Some(4)).unwrap();
    deeprl_core::wrappers::grey_downsample(&plain.render().unwrap(), 32, &mut want);
    assert_eq!(obs[..1024], want[..]);
    let msg = make_with("CartPole-v1", &[("pixels", "0")]).err().unwrap().to_string();
    assert!(msg.contains("pixels must lie in 1..=256"), "{msg}");
    let msg = make_with("CartPole-v1", &[("frame_stack", "many")]).err().unwrap().to_string();
    assert!(msg.contains("frame_stack"), "{msg}");
    let msg = make_with("Acrobot-v1", &[("x", "1")]).err().unwrap().to_string();
    assert!(msg.contains("every env also takes pixels, frame_stack"), "{msg}");
}
