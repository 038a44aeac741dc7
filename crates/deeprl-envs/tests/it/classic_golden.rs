//! Classic-control environments against trajectories recorded from Gymnasium 1.4.0
//! (`gymnasium.make(id)`, so the default time limits apply).

use deeprl_core::{Action, Env, Result, StepOutcome};
use deeprl_envs::classic::{MountainCarContinuous, Pendulum};
use deeprl_envs::golden::{GoldenAction, GoldenFile, Tolerance, replay_episode, replay_episode_with, replay_file};
use deeprl_envs::make;

fn golden(id: &str) -> GoldenFile {
    let path = format!("{}/tests/data/golden/{id}.json", env!("CARGO_MANIFEST_DIR"));
    GoldenFile::load(&path).unwrap_or_else(|e| panic!("{e}"))
}

/// Replays every recorded episode of `id` on `make(id)` and asserts each one matches:
/// obs0 and every observation to 1e-5, rewards to 1e-6 (relative), flags exactly.
fn check(id: &str) {
    let file = golden(id);
    assert_eq!(file.env, id);
    assert!(!file.episodes.is_empty(), "{id}: no episodes recorded");
    let mut env = make(id).unwrap();
    for (i, ep) in file.episodes.iter().enumerate() {
        let report = replay_episode(&mut env, ep, Tolerance::CLASSIC).unwrap();
        eprintln!("{id} episode {i}: {report}");
        assert!(report.passed(), "{id} episode {i}: {report}");
        assert_eq!(report.replayed_steps, ep.actions.len());
        let last = ep.actions.len() - 1;
        assert!(ep.terminated[last] || ep.truncated[last], "{id} episode {i}: the recording ends mid-episode");
    }
}

#[test]
fn cartpole_v1_matches_gymnasium() {
    check("CartPole-v1");
}

#[test]
fn acrobot_v1_matches_gymnasium() {
    check("Acrobot-v1");
}

#[test]
fn mountain_car_v0_matches_gymnasium() {
    check("MountainCar-v0");
}

/// For continuous-action envs: replays every episode with the recorded f64 actions (as
/// Gymnasium received them) through the env's f64 step `step_f64`, strictly; then checks
/// that `make(id)` driven through the `Env` API (whose actions are f32) is bit-identical
/// to the same env fed the f32-rounded actions, truncation included.
fn check_with_f64_actions<E: Env + Clone>(
    id: &str,
    env: E,
    step_f64: fn(&mut E, f64, &mut [f32]) -> Result<StepOutcome>,
) {
    let file = golden(id);
    let limit = make(id).unwrap().spec().max_episode_steps.unwrap();
    for (i, ep) in file.episodes.iter().enumerate() {
        let mut direct = env.clone();
        let report = replay_episode_with(&mut direct, ep, Tolerance::CLASSIC, |env, t, action, obs| {
            let GoldenAction::Continuous(u) = action else { panic!("{id}: discrete action in the recording") };
            let mut outcome = step_f64(env, u[0], obs)?;
            outcome.truncated = t + 1 >= limit;
            Ok(outcome)
        })
        .unwrap();
        eprintln!("{id} episode {i} (f64 actions): {report}");
        assert!(report.passed(), "{id} episode {i} (f64 actions): {report}");

        let (mut made, mut direct) = (make(id).unwrap(), env.clone());
        let n = made.observation_space().flat_dim();
        let (mut obs_made, mut obs_direct) = (vec![0.0; n], vec![0.0; n]);
        made.reset_into(None, &mut obs_made).unwrap();
        direct.reset_into(None, &mut obs_direct).unwrap();
        made.set_state(&ep.state, &mut obs_made).unwrap();
        direct.set_state(&ep.state, &mut obs_direct).unwrap();
        for (t, action) in ep.actions.iter().enumerate() {
            let GoldenAction::Continuous(u) = action else { panic!("{id}: discrete action in the recording") };
            let u32 = u[0] as f32;
            let a = made.step_into(&Action::Continuous(vec![u32]), &mut obs_made).unwrap();
            let b = step_f64(&mut direct, f64::from(u32), &mut obs_direct).unwrap();
            assert_eq!(obs_made, obs_direct, "{id} episode {i} step {t}");
            assert_eq!((a.reward, a.terminated), (b.reward, b.terminated), "{id} episode {i} step {t}");
            assert_eq!(a.truncated, ep.truncated[t], "{id} episode {i} step {t}: time limit");
            if a.done() {
                assert_eq!(t + 1, ep.actions.len());
            }
        }
    }
}

#[test]
fn mountain_car_continuous_v0_matches_gymnasium() {
    check("MountainCarContinuous-v0");
    check_with_f64_actions("MountainCarContinuous-v0", MountainCarContinuous::new(), MountainCarContinuous::step_force);
}

#[test]
fn pendulum_v1_matches_gymnasium() {
    // Near the upright position the pendulum amplifies the float32 rounding of the
    // recorded (float64) torques past 1e-5 in two of the four episodes, so the strict
    // comparison uses the f64 torques; the `Env`-API path is checked bit for bit against it.
    check_with_f64_actions("Pendulum-v1", Pendulum::new(), Pendulum::step_torque);
    let file = golden("Pendulum-v1");
    let mut env = make("Pendulum-v1").unwrap();
    let report = replay_episode(&mut env, &file.episodes[0], Tolerance::CLASSIC).unwrap();
    assert!(report.passed(), "Pendulum-v1 episode 0 (f32 actions): {report}");
}

#[test]
fn replay_file_checks_the_env_id_and_catches_a_wrong_port() {
    let file = golden("Pendulum-v1");
    let mut other = make("CartPole-v1").unwrap();
    assert!(replay_file(&mut other, &file).unwrap_err().to_string().contains("Pendulum-v1"));
    // Pendulum with another gravity replays, but the report must flag the differences.
    let mut heavier = deeprl_envs::registry::make_with("Pendulum-v1", &[("g", "9.81")]).unwrap();
    let reports = replay_file(&mut heavier, &file).unwrap();
    assert!(reports.iter().all(|r| !r.passed() && !r.obs_mismatches.is_empty() && !r.reward_mismatches.is_empty()));
    assert!(reports[0].to_string().starts_with("MISMATCH"), "{}", reports[0]);
}

#[test]
fn mujoco_recordings_parse() {
    let path = format!("{}/tests/data/golden/mujoco/InvertedPendulum-v5.json", env!("CARGO_MANIFEST_DIR"));
    let file = GoldenFile::load(&path).unwrap_or_else(|e| panic!("{e}"));
    let info = file.mujoco.as_ref().unwrap();
    assert_eq!((info.nq, info.nv, info.nu, info.frame_skip), (2, 2, 1, 2));
    assert_eq!(file.episodes.len(), 3);
    let ep = &file.episodes[0];
    assert_eq!(ep.state.len(), info.nq + info.nv);
    // The observation of InvertedPendulum is qpos ++ qvel, so state and obs0 agree.
    assert_eq!(ep.state, ep.obs0);
    assert_eq!(file.tolerance(), Tolerance::MUJOCO);
}

/// Continuous-action envs through `make(id)` and the `Env` API: `replay_episode` applies the
/// recorded f64 actions via `Env::step_f64_into`, forwarded by the time limit, so every
/// episode matches as it does for the discrete envs.
#[test]
fn continuous_envs_match_gymnasium_through_make() {
    check("Pendulum-v1");
    check("MountainCarContinuous-v0");
}
