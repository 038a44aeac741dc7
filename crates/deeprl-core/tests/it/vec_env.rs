//! Vectorized environments: auto-reset, final observations, episode statistics,
//! sync/threaded agreement, seeding and errors, on a tiny deterministic environment.

use deeprl_core::env::check_action;
use deeprl_core::seeding::{DeepRng, SeedSequence, rng_from_seed};
use deeprl_core::vec_env::{FinishedEpisode, SyncVecEnv, ThreadedVecEnv, VecBatch, VecEnv, actions_from_flat};
use deeprl_core::wrappers::EnvExt;
use deeprl_core::{Action, BoxSpace, CoreError, Env, EnvSpec, Result, Space, StepOutcome};
use rand::RngExt;
use std::alloc::{GlobalAlloc, Layout, System};
use std::cell::Cell;

thread_local! {
    /// Heap allocations made by the current thread (each test runs on its own thread).
    static ALLOCATIONS: Cell<usize> = const { Cell::new(0) };
}

/// The system allocator, counting allocations per thread so tests can assert that a
/// hot loop allocates nothing.
struct CountingAllocator;

// SAFETY: every call is forwarded unchanged to `System`; the counter is a const-initialised
// thread-local `Cell`, which never allocates or re-enters the allocator.
unsafe impl GlobalAlloc for CountingAllocator {
    unsafe fn alloc(&self, layout: Layout) -> *mut u8 {
        let _ = ALLOCATIONS.try_with(|c| c.set(c.get() + 1));
        // SAFETY: same contract as the caller's.
        unsafe { System.alloc(layout) }
    }
    unsafe fn dealloc(&self, ptr: *mut u8, layout: Layout) {
        // SAFETY: same contract as the caller's.
        unsafe { System.dealloc(ptr, layout) }
    }
    unsafe fn realloc(&self, ptr: *mut u8, layout: Layout, new_size: usize) -> *mut u8 {
        let _ = ALLOCATIONS.try_with(|c| c.set(c.get() + 1));
        // SAFETY: same contract as the caller's.
        unsafe { System.realloc(ptr, layout, new_size) }
    }
}

#[global_allocator]
static ALLOCATOR: CountingAllocator = CountingAllocator;

fn allocations() -> usize {
    ALLOCATIONS.with(Cell::get)
}

/// Each episode starts at a random `s` in `0..1000` drawn from the env's generator;
/// after `t` steps the observation is `[s + t, t]`. Action `a` earns reward `a + 1`;
/// the episode terminates after `length` steps; action 2 panics (to test workers).
#[derive(Clone, Debug)]
struct Countdown {
    spec: EnvSpec,
    obs_space: Space,
    act_space: Space,
    rng: DeepRng,
    start: f32,
    t: usize,
    length: usize,
}

impl Countdown {
    fn new(length: usize) -> Self {
        Self {
            spec: EnvSpec::new("Countdown-v0"),
            obs_space: Space::Box(BoxSpace::uniform(0.0, 1e6, &[2])),
            act_space: Space::Discrete(3),
            rng: rng_from_seed(0),
            start: 0.0,
            t: 0,
            length,
        }
    }
}

impl Env for Countdown {
    fn spec(&self) -> &EnvSpec {
        &self.spec
    }
    fn observation_space(&self) -> &Space {
        &self.obs_space
    }
    fn action_space(&self) -> &Space {
        &self.act_space
    }
    fn reset_into(&mut self, seed: Option<u64>, obs: &mut [f32]) -> Result<()> {
        if let Some(s) = seed {
            self.rng = rng_from_seed(s);
        }
        self.start = self.rng.random_range(0..1000) as f32;
        self.t = 0;
        obs.copy_from_slice(&[self.start, 0.0]);
        Ok(())
    }
    fn step_into(&mut self, action: &Action, obs: &mut [f32]) -> Result<StepOutcome> {
        check_action(&self.spec.id, &self.act_space, action)?;
        let a = action.as_discrete().unwrap_or(0);
        assert!(a != 2, "action 2 makes Countdown panic");
        self.t += 1;
        obs.copy_from_slice(&[self.start + self.t as f32, self.t as f32]);
        Ok(StepOutcome { reward: a as f64 + 1.0, terminated: self.t == self.length, truncated: false })
    }
}

/// The starts of the first `episodes` episodes of env `index` under run seed `seed`.
fn starts(seed: u64, index: usize, episodes: usize) -> Vec<f32> {
    let mut rng = rng_from_seed(SeedSequence::new(seed).env_seed(index));
    (0..episodes).map(|_| rng.random_range(0..1000) as f32).collect()
}

fn discrete(actions: &[usize]) -> Vec<Action> {
    actions.iter().map(|a| Action::Discrete(*a)).collect()
}

#[test]
fn auto_reset_returns_the_next_first_observation_and_keeps_the_final_one() -> Result<()> {
    let mut venv = SyncVecEnv::new(vec![Countdown::new(2), Countdown::new(3)])?;
    let (s0, s1) = (starts(7, 0, 2), starts(7, 1, 2));
    let batch = venv.reset(Some(7))?;
    assert_eq!(batch.obs(), &[s0[0], 0.0, s1[0], 0.0]);
    assert!(batch.episodes().is_empty());

    let batch = venv.step(&discrete(&[1, 0]))?;
    assert_eq!(batch.obs(), &[s0[0] + 1.0, 1.0, s1[0] + 1.0, 1.0]);
    assert_eq!(batch.rewards(), &[2.0, 1.0]);
    assert_eq!(batch.terminated(), &[false, false]);
    assert_eq!(batch.final_obs(0), None);

    // Env 0 ends: its row is the first observation of episode 2, the real last one is kept.
    let batch = venv.step(&discrete(&[0, 1]))?;
    assert_eq!(batch.terminated(), &[true, false]);
    assert_eq!(batch.truncated(), &[false, false]);
    assert!(batch.done(0) && !batch.done(1));
    assert_eq!(batch.obs_row(0), Some(&[s0[1], 0.0][..]));
    assert_eq!(batch.final_obs(0), Some(&[s0[0] + 2.0, 2.0][..]));
    assert_eq!(batch.obs_row(1), Some(&[s1[0] + 2.0, 2.0][..]));
    assert_eq!(batch.final_obs(1), None);
    assert_eq!(
        batch.episodes(),
        &[FinishedEpisode { env_index: 0, episode_return: 3.0, length: 2, terminated: true, recorded: None }]
    );

    let batch = venv.step(&discrete(&[0, 0]))?;
    assert_eq!(batch.obs(), &[s0[1] + 1.0, 1.0, s1[1], 0.0]);
    assert_eq!(batch.final_obs(1), Some(&[s1[0] + 3.0, 3.0][..]));
    assert_eq!(batch.final_obs(0), None, "final observations only live for the step that ended");
    assert_eq!(batch.episodes().len(), 1);
    assert_eq!((batch.episodes()[0].env_index, batch.episodes()[0].episode_return), (1, 4.0));
    assert_eq!(batch.obs_row(2), None);
    Ok(())
}

#[test]
fn truncation_keeps_the_final_obs_and_wrapper_statistics() -> Result<()> {
    let make = |_| Ok(Countdown::new(100).time_limit(2).record_stats().transform_reward(|r| 10.0 * r).boxed());
    let mut venv = SyncVecEnv::from_fn(1, make)?;
    let s = starts(3, 0, 2);
    venv.reset(Some(3))?;
    venv.step(&discrete(&[1]))?;
    let batch = venv.step(&discrete(&[0]))?;
    assert_eq!((batch.terminated()[0], batch.truncated()[0]), (false, true));
    assert_eq!(batch.final_obs(0), Some(&[s[0] + 2.0, 2.0][..]), "bootstrap from the truncated state");
    assert_eq!(batch.obs_row(0), Some(&[s[1], 0.0][..]));
    // The vector env sums the rewards it returned (scaled by 10); the inner recorder saw raw ones.
    assert_eq!(
        batch.episodes(),
        &[FinishedEpisode {
            env_index: 0,
            episode_return: 30.0,
            length: 2,
            terminated: false,
            recorded: Some((3.0, 2))
        }]
    );
    Ok(())
}

fn run(venv: &mut dyn VecEnv, seed: u64, steps: usize) -> Result<Vec<VecBatch>> {
    let mut out = vec![venv.reset(Some(seed))?.clone()];
    for k in 0..steps {
        let actions: Vec<Action> = (0..venv.num_envs()).map(|i| Action::Discrete((i + k) % 2)).collect();
        out.push(venv.step(&actions)?.clone());
    }
    Ok(out)
}

fn boxed_envs() -> Vec<Box<dyn Env>> {
    (0..5).map(|i| Countdown::new(2 + i).boxed()).collect()
}

#[test]
fn sync_and_threaded_agree_for_a_seed_and_seeds_differ() -> Result<()> {
    let sync = run(&mut SyncVecEnv::new(boxed_envs())?, 11, 25)?;
    for workers in [1, 2, 5, 8] {
        let mut threaded = ThreadedVecEnv::new(boxed_envs(), workers)?;
        assert_eq!(threaded.num_workers(), workers.min(5));
        assert_eq!(run(&mut threaded, 11, 25)?, sync, "{workers} workers");
    }
    assert!(sync.iter().any(|b| b.episodes().len() > 1), "several episodes end in one step somewhere");
    assert_eq!(run(&mut SyncVecEnv::new(boxed_envs())?, 11, 25)?, sync, "same seed, same run");
    let other = run(&mut SyncVecEnv::new(boxed_envs())?, 12, 25)?;
    assert_ne!(other[0].obs(), sync[0].obs(), "another seed gives other episodes");
    // Env i starts from the stream of `env_seed(i)`, so the envs start in different places.
    let first_starts: Vec<f32> = (0..5).map(|i| sync[0].obs()[2 * i]).collect();
    assert_eq!(first_starts, (0..5).map(|i| starts(11, i, 1)[0]).collect::<Vec<_>>());
    assert!(first_starts.windows(2).any(|w| w[0] != w[1]), "{first_starts:?}");
    Ok(())
}

#[test]
fn invalid_actions_name_the_env_and_step_nothing() -> Result<()> {
    let mut sync = SyncVecEnv::new(vec![Countdown::new(5), Countdown::new(5)])?;
    let mut threaded = ThreadedVecEnv::new(vec![Countdown::new(5), Countdown::new(5)], 2)?;
    for venv in [&mut sync as &mut dyn VecEnv, &mut threaded] {
        assert!(matches!(venv.step(&discrete(&[0, 0])), Err(CoreError::NeedsReset { .. })), "step before reset");
        venv.reset(Some(1))?;
        let err = venv.step(&discrete(&[0, 7])).map(|_| ()).unwrap_err();
        assert!(matches!(err, CoreError::InvalidAction { .. }), "{err}");
        assert!(err.to_string().contains("[env 1]"), "{err}");
        let err = venv.step(&discrete(&[0])).map(|_| ()).unwrap_err();
        assert!(matches!(err, CoreError::Shape(_)), "{err}");
        let err = venv.step(&[Action::Discrete(0), Action::Continuous(vec![0.0])]).map(|_| ()).unwrap_err();
        assert!(err.to_string().contains("[env 1]"), "{err}");
        // Nothing stepped: the next valid step is the first of the episode.
        assert_eq!(venv.step(&discrete(&[0, 0]))?.obs()[1], 1.0);
    }
    Ok(())
}

#[test]
fn a_panicking_env_comes_back_as_a_worker_error() -> Result<()> {
    let mut venv = ThreadedVecEnv::new(vec![Countdown::new(5), Countdown::new(5), Countdown::new(5)], 2)?;
    venv.reset(Some(2))?;
    // The calling thread steps envs [0, 1], the worker thread env [2]: a panic on either
    // comes back as a worker error naming the env's slice, and the vector needs a reset.
    for (actions, index, watched_obs) in [([0, 0, 2], 2, 5), ([2, 0, 0], 0, 1)] {
        let err = venv.step(&discrete(&actions)).map(|_| ()).unwrap_err();
        match &err {
            CoreError::Worker { index: got, reason } => {
                assert_eq!(*got, index);
                assert!(reason.contains("action 2 makes Countdown panic"), "{reason}");
            }
            other => panic!("expected a worker error, got {other}"),
        }
        assert!(matches!(venv.step(&discrete(&[0, 0, 0])), Err(CoreError::NeedsReset { .. })));
        venv.reset(Some(2))?;
        assert_eq!(venv.step(&discrete(&[0, 0, 0]))?.obs()[watched_obs], 1.0, "usable again after a reset");
    }
    Ok(())
}

#[test]
fn construction_errors_and_flat_actions() -> Result<()> {
    assert!(SyncVecEnv::<Countdown>::new(Vec::new()).is_err());
    assert!(ThreadedVecEnv::new(vec![Countdown::new(2)], 0).is_err());
    let mut odd = Countdown::new(2);
    odd.act_space = Space::Discrete(4);
    let err = SyncVecEnv::new(vec![Countdown::new(2), odd]).err().map(|e| e.to_string()).unwrap_or_default();
    assert!(err.contains("env 1"), "{err}");

    let space = Space::Box(BoxSpace::uniform(-1.0, 1.0, &[2]));
    let mut actions = Vec::new();
    actions_from_flat(&space, &[0.1, 0.2, 0.3, 0.4, 0.5, 0.6], &mut actions)?;
    assert_eq!(
        actions,
        vec![
            Action::Continuous(vec![0.1, 0.2]),
            Action::Continuous(vec![0.3, 0.4]),
            Action::Continuous(vec![0.5, 0.6])
        ]
    );
    actions_from_flat(&space, &[1.0, 2.0], &mut actions)?;
    assert_eq!(actions, vec![Action::Continuous(vec![1.0, 2.0])]);
    assert!(actions_from_flat(&space, &[1.0, 2.0, 3.0], &mut actions).is_err());
    actions_from_flat(&Space::Discrete(3), &[2.0, 0.0], &mut actions)?;
    assert_eq!(actions, discrete(&[2, 0]));
    assert!(actions_from_flat(&Space::Discrete(3), &[3.0], &mut actions).is_err());
    Ok(())
}

#[test]
fn stepping_wrapped_envs_allocates_nothing() -> Result<()> {
    let make = |i: usize| {
        Ok(Countdown::new(3 + i)
            .time_limit(4)
            .record_stats()
            .normalize_obs()?
            .normalize_reward(0.99)?
            .frame_stack(3)?
            .transform_reward(|r| 0.5 * r)
            .boxed())
    };
    let actions = discrete(&[0, 1, 0]);
    let mut sync = SyncVecEnv::from_fn(3, make)?;
    let mut threaded = ThreadedVecEnv::from_fn(3, 2, make)?;
    for (name, venv) in [("sync", &mut sync as &mut dyn VecEnv), ("threaded", &mut threaded)] {
        venv.reset(Some(5))?;
        // Warm-up: the threaded env copies its first actions.
        venv.step(&actions)?;
        let before = allocations();
        let mut episodes = 0;
        for _ in 0..40 {
            episodes += venv.step(&actions)?.episodes().len();
        }
        let allocated = allocations() - before;
        // The threaded env may allocate once per channel the first time the main thread
        // blocks on it (std's waker list grows), never per step.
        let allowed = if name == "sync" { 0 } else { 4 };
        assert!(allocated <= allowed, "{name}: 40 steps with {episodes} auto-resets allocated {allocated} times");
        assert!(episodes >= 20);
    }
    Ok(())
}
