//! Exact resume of environments: a snapshot taken mid-episode and loaded into a fresh
//! environment continues bit for bit (observations, rewards, flags, resets after the
//! episode ends, so the random generator too), alone and inside vector envs.

use deeprl_core::snapshot::{SnapshotReader, SnapshotWriter};
use deeprl_core::vec_env::{SyncVecEnv, ThreadedVecEnv, VecEnv};
use deeprl_core::wrappers::EnvExt;
use deeprl_core::{Action, Env};
use deeprl_envs::registry::{entries, make};
use rand::SeedableRng;

/// Steps `env` with actions drawn from `rng` (resetting after each episode) and returns every
/// observation, reward and flag as bits.
fn trace(env: &mut dyn Env, rng: &mut rand_chacha::ChaCha8Rng, steps: usize) -> Vec<u64> {
    let mut out = Vec::new();
    let mut obs = vec![0.0; env.observation_space().flat_dim()];
    for _ in 0..steps {
        let action: Action = env.action_space().sample(rng);
        let o = env.step_into(&action, &mut obs).expect("step");
        out.extend(obs.iter().map(|v| u64::from(v.to_bits())));
        out.extend([o.reward.to_bits(), u64::from(o.terminated), u64::from(o.truncated)]);
        if o.done() {
            env.reset_into(None, &mut obs).expect("reset");
            out.extend(obs.iter().map(|v| u64::from(v.to_bits())));
        }
    }
    out
}

fn is_mujoco(id: &str) -> bool {
    id.ends_with("-v5")
}

/// Checks every registered env `select` picks: a snapshot taken after 37 steps and loaded into
/// a fresh env (reset with another seed) continues for 400 steps exactly as the original;
/// returns how many were checked.
fn check_snapshots(select: impl Fn(&str) -> bool) -> usize {
    let mut checked = 0;
    for entry in entries().iter().filter(|e| select(e.id)) {
        let mut env = make(entry.id).expect("make").record_stats();
        env.reset(Some(3)).expect("reset");
        let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(5);
        trace(&mut env, &mut rng, 37);
        let mut w = SnapshotWriter::new();
        env.save_snapshot(&mut w).unwrap_or_else(|e| panic!("{}: {e}", entry.id));
        let bytes = w.into_bytes();
        let mut after = rng.clone();
        let expected = trace(&mut env, &mut after, 400);

        let mut fresh = make(entry.id).expect("make").record_stats();
        fresh.reset(Some(999)).expect("reset");
        let mut r = SnapshotReader::new(&bytes);
        fresh.load_snapshot(&mut r).unwrap_or_else(|e| panic!("{}: {e}", entry.id));
        r.finish().expect("nothing left over");
        let got = trace(&mut fresh, &mut rng, 400);
        let first = got.iter().zip(&expected).position(|(a, b)| a != b);
        assert!(
            got.len() == expected.len() && first.is_none(),
            "{} diverged after its snapshot at value {first:?}",
            entry.id
        );
        assert_eq!(fresh.last_episode(), env.last_episode(), "{}", entry.id);
        checked += 1;
    }
    checked
}

#[test]
fn every_non_mujoco_env_continues_bit_for_bit_from_a_snapshot() {
    let checked = check_snapshots(|id| !is_mujoco(id));
    assert!(checked >= 10, "only {checked} envs checked");
}

#[cfg(feature = "mujoco")]
#[test]
fn every_mujoco_env_continues_bit_for_bit_from_a_snapshot() {
    // The whole simulator data goes into the snapshot: the derived quantities the next reward
    // reads (body positions, contact forces) as well as the state and the solver's warm start.
    let checked = check_snapshots(is_mujoco);
    assert_eq!(checked, 9, "the nine v5 tasks");
}

#[test]
fn a_snapshot_of_another_env_or_stack_is_refused_naming_both() {
    let mut cart = make("CartPole-v1").expect("make");
    cart.reset(Some(1)).expect("reset");
    let mut w = SnapshotWriter::new();
    cart.save_snapshot(&mut w).expect("save");
    let bytes = w.into_bytes();
    let mut pendulum = make("Pendulum-v1").expect("make");
    let err = pendulum.load_snapshot(&mut SnapshotReader::new(&bytes)).expect_err("foreign snapshot").to_string();
    assert!(err.contains("Pendulum-v1") && err.contains("CartPole-v1"), "{err}");
    let mut stacked = make("CartPole-v1").expect("make").record_stats();
    let err = stacked.load_snapshot(&mut SnapshotReader::new(&bytes)).expect_err("short snapshot").to_string();
    assert!(err.contains("RecordEpisodeStatistics"), "{err}");
}

fn vec_trace(venv: &mut dyn VecEnv, rng: &mut rand_chacha::ChaCha8Rng, steps: usize) -> Vec<u64> {
    let mut out = Vec::new();
    for _ in 0..steps {
        let actions: Vec<Action> = (0..venv.num_envs()).map(|_| venv.action_space().sample(rng)).collect();
        let b = venv.step(&actions).expect("step");
        out.extend(b.obs().iter().map(|v| u64::from(v.to_bits())));
        out.extend(b.rewards().iter().map(|r| r.to_bits()));
        out.extend(b.episodes().iter().map(|e| e.episode_return.to_bits()));
    }
    out
}

#[test]
fn vector_envs_continue_bit_for_bit_and_threaded_equals_sync() {
    let make_sync = || SyncVecEnv::from_fn(5, |_| make("Acrobot-v1")).expect("sync");
    let make_threaded = || ThreadedVecEnv::from_fn(5, 2, |_| make("Acrobot-v1")).expect("threaded");
    let mut venvs: Vec<(Box<dyn VecEnv>, Box<dyn VecEnv>)> =
        vec![(Box::new(make_sync()), Box::new(make_sync())), (Box::new(make_threaded()), Box::new(make_threaded()))];
    let mut traces = Vec::new();
    for (venv, fresh) in &mut venvs {
        venv.reset(Some(11)).expect("reset");
        let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(2);
        vec_trace(venv.as_mut(), &mut rng, 123);
        let mut w = SnapshotWriter::new();
        venv.save_snapshot(&mut w).expect("save");
        let bytes = w.into_bytes();
        let obs_at_snapshot = venv.batch().obs().to_vec();
        let expected = vec_trace(venv.as_mut(), &mut rng.clone(), 300);
        fresh.reset(Some(12)).expect("reset");
        let mut r = SnapshotReader::new(&bytes);
        fresh.load_snapshot(&mut r).expect("load");
        r.finish().expect("nothing left over");
        assert_eq!(fresh.batch().obs(), &obs_at_snapshot[..]);
        assert_eq!(vec_trace(fresh.as_mut(), &mut rng, 300), expected);
        traces.push(expected);
    }
    assert_eq!(traces[0], traces[1], "threaded and sync vectors stepped apart");
}

#[cfg(feature = "mujoco")]
#[test]
fn randomised_mujoco_physics_continue_bit_for_bit_from_a_snapshot() {
    use deeprl_core::wrappers::{DomainRandomization, ParameterRange};
    // The scaled model is not in the env's snapshot: the randomisation wrapper's draws are, and
    // loading sets them again, so the rebuilt model simulates the same steps.
    let randomised = || {
        let ranges: Vec<ParameterRange> = ["mass_scale=0.5:2", "gain_scale=0.5:1.5", "friction_scale=0.5:1.5"]
            .iter()
            .map(|r| r.parse().unwrap())
            .collect();
        DomainRandomization::new(make("Hopper-v5").expect("make"), ranges).expect("Hopper's parameters")
    };
    let mut env = randomised();
    env.reset(Some(3)).expect("reset");
    let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(5);
    // Past the first episode's end, so a second draw is in use at the snapshot.
    trace(&mut env, &mut rng, 150);
    let drawn = env.parameters();
    assert!(drawn.iter().all(|(_, v)| *v != 1.0), "drawn parameters in use: {drawn:?}");
    let mut w = SnapshotWriter::new();
    env.save_snapshot(&mut w).expect("save");
    let bytes = w.into_bytes();
    let mut after = rng.clone();
    let expected = trace(&mut env, &mut after, 400);

    let mut fresh = randomised();
    fresh.reset(Some(999)).expect("reset");
    let mut r = SnapshotReader::new(&bytes);
    fresh.load_snapshot(&mut r).expect("load");
    r.finish().expect("nothing left over");
    assert_eq!(fresh.parameters(), drawn);
    let got = trace(&mut fresh, &mut rng, 400);
    assert!(
        got == expected,
        "diverged after the snapshot at value {:?}",
        got.iter().zip(&expected).position(|(a, b)| a != b)
    );
}
