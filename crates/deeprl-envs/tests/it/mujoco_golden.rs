//! MuJoCo tasks against Gymnasium 1.4.0 recordings (libmujoco 3.17.0): each recorded
//! episode starts from its `(qpos, qvel)`, and the observations (in f64), rewards and
//! episode flags of every step must match to 1e-6 (relative to the value where it exceeds 1).
#![cfg(feature = "mujoco")]

use deeprl_core::{Action, CoreError, Env};
use deeprl_envs::golden::{GoldenFile, Tolerance, replay_episode, replay_file};
use deeprl_envs::mujoco::*;
use deeprl_envs::registry::{make, make_unwrapped, make_with};

const TOLERANCE: f64 = 1e-6;

fn golden(id: &str) -> GoldenFile {
    let path = format!("{}/tests/data/golden/mujoco/{id}.json", env!("CARGO_MANIFEST_DIR"));
    GoldenFile::load(&path).unwrap_or_else(|e| panic!("{e}"))
}

/// Largest error of `ours` against `recorded`, relative to `max(1, |recorded|)`.
fn max_error(ours: &[f64], recorded: &[f64]) -> (f64, usize) {
    assert_eq!(ours.len(), recorded.len(), "observation lengths differ");
    ours.iter().zip(recorded).enumerate().fold((0.0, 0), |worst, (i, (o, r))| {
        let e = (o - r).abs() / r.abs().max(1.0);
        let e = if e.is_nan() { f64::INFINITY } else { e };
        if e > worst.0 { (e, i) } else { worst }
    })
}

/// Replays every recorded episode on the task's environment and checks each value in f64.
fn check_f64<T: MujocoTask>(task: T) {
    let file = golden(T::ID);
    let info = file.mujoco.as_ref().expect("a MuJoCo recording");
    assert_eq!(info.xml, T::XML_NAME);
    let mut env = MujocoEnv::new(task).unwrap();
    assert_eq!(env.dt(), info.timestep * info.frame_skip as f64, "{}: dt", T::ID);
    let mut obs = vec![0.0f32; env.observation_space().flat_dim()];
    for (e, ep) in file.episodes.iter().enumerate() {
        env.reset_into(Some(e as u64), &mut obs).unwrap();
        env.set_state(&ep.state, &mut obs).unwrap();
        let (err, i) = max_error(env.observation_f64(), &ep.obs0);
        assert!(err <= TOLERANCE, "{} episode {e}: obs0[{i}] off by {err:e}", T::ID);
        for (t, recorded) in ep.actions.iter().enumerate() {
            let action = recorded.to_action(env.action_space()).unwrap();
            let out = env.step_into(&action, &mut obs).unwrap();
            let (err, i) = max_error(env.observation_f64(), &ep.obs[t]);
            assert!(err <= TOLERANCE, "{} episode {e} step {t}: obs[{i}] off by {err:e}", T::ID);
            let reward_err = (out.reward - ep.rewards[t]).abs() / ep.rewards[t].abs().max(1.0);
            assert!(
                reward_err <= TOLERANCE,
                "{} episode {e} step {t}: reward {} vs recorded {}",
                T::ID,
                out.reward,
                ep.rewards[t]
            );
            assert_eq!(out.terminated, ep.terminated[t], "{} episode {e} step {t}: terminated", T::ID);
            let truncated = t + 1 == T::MAX_EPISODE_STEPS;
            assert_eq!(truncated, ep.truncated[t], "{} episode {e} step {t}: truncated", T::ID);
        }
    }
}

/// Replays the recording through `make(id)` (time limit and f32 observations included) with
/// the file's own tolerance, as `deeprl env ID --replay FILE` does: f32 observations compared
/// with the recorded f64 values relative to `max(1, |value|)`, which large values (Humanoid's
/// contact forces near 1,000) meet despite f32 rounding.
fn check_registry(id: &str) {
    let file = golden(id);
    let mut env = make(id).unwrap();
    let reports = replay_file(&mut env, &file).unwrap();
    assert_eq!(reports.len(), file.episodes.len());
    for (e, report) in reports.iter().enumerate() {
        assert!(report.passed(), "{id} episode {e} through make(): {report}");
    }
    for (e, ep) in file.episodes.iter().enumerate() {
        let report = replay_episode(&mut env, ep, Tolerance::MUJOCO).unwrap();
        assert!(report.passed(), "{id} episode {e} through make(): {report}");
    }
}

#[test]
fn half_cheetah_matches_gymnasium() {
    check_f64(HalfCheetahTask::default());
    check_registry("HalfCheetah-v5");
}

#[test]
fn inverted_pendulum_matches_gymnasium() {
    check_f64(InvertedPendulumTask::default());
    check_registry("InvertedPendulum-v5");
}

#[test]
fn inverted_double_pendulum_matches_gymnasium() {
    check_f64(InvertedDoublePendulumTask::default());
    check_registry("InvertedDoublePendulum-v5");
}

#[test]
fn reacher_matches_gymnasium() {
    check_f64(ReacherTask::default());
    check_registry("Reacher-v5");
}

#[test]
fn swimmer_matches_gymnasium() {
    check_f64(SwimmerTask::default());
    check_registry("Swimmer-v5");
}

#[test]
fn hopper_matches_gymnasium() {
    check_f64(HopperTask::default());
    check_registry("Hopper-v5");
}

#[test]
fn walker2d_matches_gymnasium() {
    check_f64(Walker2dTask::default());
    check_registry("Walker2d-v5");
}

#[test]
fn ant_matches_gymnasium() {
    check_f64(AntTask::default());
    check_registry("Ant-v5");
}

#[test]
fn humanoid_matches_gymnasium() {
    check_f64(HumanoidTask::default());
    check_registry("Humanoid-v5");
}

// Behaviour beyond the recordings.

#[test]
fn bad_actions_are_errors_naming_the_env() {
    let mut env = make("Hopper-v5").unwrap();
    env.reset(Some(0)).unwrap();
    for action in [Action::Continuous(vec![0.0; 2]), Action::Continuous(vec![0.0, f32::NAN, 0.0]), Action::Discrete(1)]
    {
        let err = env.step(&action).unwrap_err();
        assert!(matches!(err, CoreError::InvalidAction { .. }), "{err}");
        assert!(err.to_string().starts_with("Hopper-v5:"), "{err}");
    }
    let mut fresh = HalfCheetah::new(HalfCheetahTask::default()).unwrap();
    let err = fresh.step(&Action::Continuous(vec![0.0; 6])).unwrap_err();
    assert!(matches!(err, CoreError::NeedsReset { .. }), "step before reset: {err}");
}

#[test]
fn spaces_limits_and_options_follow_gymnasium() {
    let expected = [
        ("InvertedPendulum-v5", 4, 1, 1000, Some(950.0)),
        ("InvertedDoublePendulum-v5", 9, 1, 1000, Some(9100.0)),
        ("Reacher-v5", 10, 2, 50, Some(-3.75)),
        ("Swimmer-v5", 8, 2, 1000, Some(360.0)),
        ("HalfCheetah-v5", 17, 6, 1000, Some(4800.0)),
        ("Hopper-v5", 11, 3, 1000, Some(3800.0)),
        ("Walker2d-v5", 17, 6, 1000, None),
        ("Ant-v5", 105, 8, 1000, Some(6000.0)),
        ("Humanoid-v5", 348, 17, 1000, None),
    ];
    for (id, obs_dim, act_dim, limit, threshold) in expected {
        let env = make(id).unwrap();
        assert_eq!(env.observation_space().flat_dim(), obs_dim, "{id}");
        assert_eq!(env.action_space().flat_dim(), act_dim, "{id}");
        assert_eq!(env.spec().max_episode_steps, Some(limit), "{id}");
        assert_eq!(env.spec().reward_threshold, threshold, "{id}");
    }
    let hopper = make("Hopper-v5").unwrap();
    let bounds = hopper.action_space().as_box().unwrap();
    assert_eq!((bounds.low.clone(), bounds.high.clone()), (vec![-1.0; 3], vec![1.0; 3]));
    // Keeping the x (and y) positions lengthens the observation, as in Gymnasium.
    let with_x = make_with("HalfCheetah-v5", &[("exclude_current_positions_from_observation", "false")]).unwrap();
    assert_eq!(with_x.observation_space().flat_dim(), 18);
    let ant = make_with("Ant-v5", &[("include_cfrc_ext_in_observation", "false")]).unwrap();
    assert_eq!(ant.observation_space().flat_dim(), 27);
    let err = make_with("Ant-v5", &[("ctrl_cost", "1")]).err().unwrap().to_string();
    assert!(err.contains("unknown option `ctrl_cost`") && err.contains("ctrl_cost_weight"), "{err}");
    assert!(make_with("HalfCheetah-v5", &[("frame_skip", "0")]).err().unwrap().to_string().contains("frame_skip"));
    assert!(make_with("Hopper-v5", &[("healthy_z_range", "0.7")]).err().unwrap().to_string().contains("low:high"));
    assert!(make_with("Ant-v5", &[("main_body", "no_such_body")]).err().unwrap().to_string().contains("no_such_body"));
    assert!(make_with("Ant-v5", &[("main_body", "torso")]).is_ok());
}

#[test]
fn options_change_the_dynamics_and_rewards() {
    // A Hopper whose healthy height range excludes its start terminates on the first step.
    let mut strict = make_with("Hopper-v5", &[("healthy_z_range", "1.3:inf")]).unwrap();
    strict.reset(Some(1)).unwrap();
    let step = strict.step(&Action::Continuous(vec![0.0; 3])).unwrap();
    assert!(step.terminated);
    assert_eq!(step.reward.round(), 0.0, "no healthy reward while unhealthy: {}", step.reward);
    // Without termination the same step goes on.
    let mut lenient =
        make_with("Hopper-v5", &[("healthy_z_range", "1.3:inf"), ("terminate_when_unhealthy", "false")]).unwrap();
    lenient.reset(Some(1)).unwrap();
    assert!(!lenient.step(&Action::Continuous(vec![0.0; 3])).unwrap().terminated);
    // HalfCheetah's control cost: zero forward weight leaves -0.1 * sum(a²) = -0.1 * 6 * 0.25.
    let mut cheetah = make_with("HalfCheetah-v5", &[("forward_reward_weight", "0")]).unwrap();
    cheetah.reset(Some(0)).unwrap();
    let r = cheetah.step(&Action::Continuous(vec![0.5; 6])).unwrap().reward;
    assert!((r + 0.15).abs() < 1e-6, "{r}");
}

#[test]
fn seeded_resets_are_reproducible_and_noisy() {
    let mut a = make("Walker2d-v5").unwrap();
    let mut b = make("Walker2d-v5").unwrap();
    let (oa, ob) = (a.reset(Some(3)).unwrap(), b.reset(Some(3)).unwrap());
    assert_eq!(oa, ob);
    let other = a.reset(Some(4)).unwrap();
    assert_ne!(oa, other);
    // The noise is at most reset_noise_scale = 0.005 around the model's initial state.
    let init = make_with("Walker2d-v5", &[("reset_noise_scale", "0")]).unwrap().reset(Some(3)).unwrap();
    assert!(oa.iter().zip(&init).all(|(x, y)| (x - y).abs() <= 0.005 + 1e-6), "{oa:?} vs {init:?}");
    assert!(oa.iter().zip(&init).any(|(x, y)| x != y));
    // Reacher's goal lies in the disc of radius 0.2.
    let mut reacher = Reacher::new(ReacherTask::default()).unwrap();
    for seed in 0..20 {
        reacher.reset(Some(seed)).unwrap();
        let qpos = reacher.data().qpos();
        assert!(qpos[2].hypot(qpos[3]) < 0.2);
        assert_eq!(&reacher.data().qvel()[2..], &[0.0, 0.0]);
    }
}

#[test]
fn state_round_trips_and_clones_are_independent() {
    let mut env = make_unwrapped("Ant-v5").unwrap();
    env.reset(Some(5)).unwrap();
    let action = Action::Continuous(vec![0.3, -0.2, 0.1, 0.5, -0.4, 0.2, 0.0, -0.1]);
    for _ in 0..5 {
        env.step(&action).unwrap();
    }
    let state = env.state().unwrap();
    assert_eq!(state.len(), 15 + 14);
    let mut copy = env.boxed_clone().unwrap();
    let ahead: Vec<_> = (0..10).map(|_| env.step(&action).unwrap()).collect();
    // The copy did not move while the original stepped, and replays the same future.
    assert_eq!(copy.state().unwrap(), state);
    let replay: Vec<_> = (0..10).map(|_| copy.step(&action).unwrap()).collect();
    assert_eq!(ahead, replay);
    // Restoring a state twice gives the same future both times (set_state starts from
    // fresh simulator data, warm start included).
    let mut obs = vec![0.0; env.observation_space().flat_dim()];
    let mut futures = Vec::new();
    for _ in 0..2 {
        env.set_state(&state, &mut obs).unwrap();
        assert_eq!(env.state().unwrap(), state);
        futures.push((0..10).map(|_| env.step(&action).unwrap()).collect::<Vec<_>>());
    }
    assert_eq!(futures[0], futures[1]);
    let err = env.set_state(&state[..3], &mut obs).unwrap_err();
    assert!(err.to_string().contains("Ant-v5") && err.to_string().contains("expected 29"), "{err}");
}

#[test]
fn render_draws_the_model() {
    for id in ["HalfCheetah-v5", "Reacher-v5", "Humanoid-v5", "InvertedPendulum-v5"] {
        let mut env = make(id).unwrap();
        env.reset(Some(0)).unwrap();
        let frame = env.render().unwrap();
        assert_eq!(frame.pixels.len(), frame.width * frame.height * 3);
        let background = frame.get(0, 0).unwrap();
        let drawn = frame.pixels.chunks(3).filter(|p| *p != background).count();
        assert!(drawn > 500, "{id}: only {drawn} pixels differ from the background");
    }
}
