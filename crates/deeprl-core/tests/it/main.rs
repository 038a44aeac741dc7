//! deeprl-core's integration tests, one binary.

mod buffers;
mod returns;
mod vec_env;
mod wrappers;
