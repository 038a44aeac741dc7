//! The `deeprl` binary's tests, one test binary.

mod bad_input;
mod cli_bandit;
mod cli_bench;
mod cli_env;
mod cli_plan;
mod cli_tabular;
mod cli_train;
mod cli_transfer;
mod cli_vae;
mod common;
mod distributed;
mod kill;
