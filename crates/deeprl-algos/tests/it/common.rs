//! Helpers the algorithm test files share (each declares `mod common;` and uses what it needs).

// Each test binary compiles this module and uses only some of it.
#![allow(dead_code)]

use std::path::Path;

use deeprl_algos::harness::callbacks::{TrainContext, TrainOptions};
use deeprl_algos::harness::progress::ProgressMode;
use deeprl_algos::harness::{Agent, Result};
use deeprl_core::{Action, Env};

/// One NN thread, as the CLI runs by default (the fixed-seed thresholds were measured so).
pub fn one_thread() {
    // SAFETY: called first in each test, before any other thread of the test reads the environment.
    unsafe { deeprl_nn::set_num_threads(1) }.unwrap();
}

/// Options for `total` steps without progress output, Ctrl-C handling or a final checkpoint.
pub fn quiet_options(total: u64) -> TrainOptions {
    let mut options = TrainOptions::new(total);
    options.progress = ProgressMode::Silent;
    options.stop_on_ctrl_c = false;
    options.save_final = false;
    options
}

/// A [`TrainContext`] in memory with [`quiet_options`].
pub fn quiet(total: u64) -> TrainContext {
    TrainContext::in_memory(quiet_options(total))
}

/// What the checkpoint round trip compares of an off-policy agent.
pub trait Inspect: Agent {
    /// Environment steps taken.
    fn steps(&self) -> u64;
    /// Gradient updates taken.
    fn updates(&self) -> u64;
    /// The trained network's parameters.
    fn params(&self) -> Vec<f32>;
}

/// Checks that `new` (an agent's constructor on the given env) refuses CartPole-v1's discrete
/// actions with an error naming the env, the space it needs and `algo`.
pub fn check_rejects_discrete_actions<A>(algo: &str, new: impl FnOnce(Box<dyn Env>) -> Result<A>) {
    let env = deeprl_envs::make("CartPole-v1").unwrap();
    let err = new(env).err().expect("a discrete action space is refused").to_string();
    assert!(err.contains("CartPole-v1") && err.contains("Box") && err.contains(algo), "{err}");
}

/// Trains two agents made by `make` for `steps` steps each and checks that both took `updates`
/// gradient updates and ended with bit-identical parameters.
pub fn check_same_seed_gives_identical_training<A: Inspect>(make: impl Fn() -> A, steps: u64, updates: u64) {
    let run = || {
        let mut agent = make();
        agent.learn(steps, &mut quiet(steps)).unwrap();
        agent
    };
    let (a, b) = (run(), run());
    assert_eq!(a.updates(), updates);
    assert_eq!(a.params(), b.params());
}

/// Saves `agent` (trained for 400 steps on Pendulum-v1) into a fresh folder named after `algo`,
/// loads it back with `load` and checks that the copy has the same counters, weights and
/// deterministic and stochastic actions, that the original rejects a wrong observation width,
/// that the copy resumes training to 450 steps, and that `load_other` (another algorithm's
/// loader, returning its error text if it fails) refuses the checkpoint naming `algo`. Returns the loaded
/// copy, for the caller's own checks.
pub fn check_pendulum_round_trip<A: Inspect>(
    algo: &str,
    agent: &mut A,
    load: impl Fn(&Path) -> Result<A>,
    load_other: impl Fn(&Path) -> Option<String>,
) -> A {
    assert_eq!(agent.steps(), 400, "the agent given has trained 400 steps");
    let dir = std::env::temp_dir().join(format!("deeprl-{algo}-ckpt-{}", std::process::id()));
    let _ = std::fs::remove_dir_all(&dir);
    agent.save(&dir).unwrap();
    let mut loaded = load(&dir).unwrap();
    assert_eq!(loaded.steps(), 400);
    assert_eq!(loaded.updates(), agent.updates());
    assert_eq!(loaded.params(), agent.params());
    let obs = [0.3f32, -0.9, 0.5];
    let (a, b) = (agent.act(&obs, true).unwrap(), loaded.act(&obs, true).unwrap());
    assert_eq!(a, b);
    assert_eq!(agent.act(&obs, false).unwrap(), loaded.act(&obs, false).unwrap());
    assert!(matches!(a, Action::Continuous(ref v) if v.len() == 1 && v[0].abs() <= 2.0));
    assert!(agent.act(&[0.0; 2], true).is_err(), "a wrong observation width is an error");
    loaded.learn(450, &mut quiet(450)).unwrap();
    assert_eq!(loaded.steps(), 450);
    let err = load_other(&dir).expect("another algorithm's loader refuses the checkpoint");
    assert!(err.contains(algo), "{err}");
    std::fs::remove_dir_all(&dir).unwrap();
    loaded
}
