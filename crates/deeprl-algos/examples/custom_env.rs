//! Train REINFORCE on your own environment.
//!
//! `WalkToGoal` is a 1-D corridor: the agent starts at 0, steps left or right, and gets +1 for
//! reaching position `GOAL` (−0.01 per step otherwise), within 50 steps. Implementing
//! [`Env`] takes the spec, the two spaces, `reset_into` and `step_into`; the same harness
//! as `deeprl train` then trains it into `runs/`.
//!
//! ```text
//! cargo run --release --example custom_env -p deeprl-algos
//! ```

use std::sync::Arc;

use deeprl_algos::registry::{TrainRequest, train_request};
use deeprl_core::env::check_action;
use deeprl_core::{Action, Env, EnvSpec, Space, StepOutcome};

const GOAL: i32 = 5;

/// A 1-D "walk to the goal" task.
struct WalkToGoal {
    spec: EnvSpec,
    observation_space: Space,
    action_space: Space,
    position: i32,
    steps: usize,
}

impl WalkToGoal {
    fn new() -> Self {
        let spec = EnvSpec { max_episode_steps: Some(50), ..EnvSpec::new("WalkToGoal-v0") };
        Self {
            spec,
            observation_space: Space::Box(deeprl_core::space::BoxSpace::uniform(-1.0, 1.0, &[1])),
            action_space: Space::Discrete(2),
            position: 0,
            steps: 0,
        }
    }
}

impl Env for WalkToGoal {
    fn spec(&self) -> &EnvSpec {
        &self.spec
    }
    fn observation_space(&self) -> &Space {
        &self.observation_space
    }
    fn action_space(&self) -> &Space {
        &self.action_space
    }
    fn reset_into(&mut self, _seed: Option<u64>, obs: &mut [f32]) -> deeprl_core::Result<()> {
        (self.position, self.steps) = (0, 0);
        obs[0] = 0.0;
        Ok(())
    }
    fn step_into(&mut self, action: &Action, obs: &mut [f32]) -> deeprl_core::Result<StepOutcome> {
        check_action(&self.spec.id, &self.action_space, action)?;
        self.position += if action.as_discrete() == Some(1) { 1 } else { -1 };
        self.position = self.position.clamp(-GOAL, GOAL);
        self.steps += 1;
        obs[0] = self.position as f32 / GOAL as f32;
        let terminated = self.position == GOAL;
        let reward = if terminated { 1.0 } else { -0.01 };
        Ok(StepOutcome { reward, terminated, truncated: !terminated && self.steps >= 50 })
    }
}

fn main() -> deeprl_algos::harness::Result<()> {
    // SAFETY: first thing in main, before any thread starts.
    unsafe { deeprl_nn::set_num_threads(1) }
        .map_err(|e| deeprl_algos::harness::HarnessError::algorithm("threads", e))?;
    let mut request = TrainRequest::new("reinforce", "WalkToGoal-v0");
    request.env_fn = Some(Arc::new(|| Ok(Box::new(WalkToGoal::new()) as Box<dyn Env>)));
    request.overrides = vec!["steps_per_batch=1000".into(), "hidden_sizes=[16]".into(), "learning_rate=0.02".into()];
    request.steps = Some(20_000);
    request.runs_dir = std::env::temp_dir().join("deeprl-example-runs");
    request.eval_every = 5_000;
    request.progress = deeprl_algos::harness::ProgressMode::Silent;
    let outcome = train_request(&request)?;
    // The optimal return: 5 steps right, 4 × −0.01 + 1.
    println!("run: {}", outcome.run_dir.display());
    println!("eval return: {:.2} ± {:.2} (optimal 0.96)", outcome.eval.mean, outcome.eval.std);
    Ok(())
}
