//! deeprl-envs' integration tests, one binary.

mod classic_golden;
mod mujoco_golden;
mod registry;
mod simple_envs;
mod snapshot;
mod toy_text_golden;
