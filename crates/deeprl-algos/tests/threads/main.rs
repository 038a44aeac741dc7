//! Tests that set the process-wide network thread count. They take turns through [`THREADS`]
//! (the count is one per process), apart from the other integration tests in `tests/it/`.

use std::sync::{Mutex, MutexGuard};

#[path = "../it/common.rs"]
mod common;
mod dqn_threads;
mod off_policy_threads;

/// Held by each test here for its whole run.
static THREADS: Mutex<()> = Mutex::new(());

/// Takes [`THREADS`] (a failed test does not poison the others).
fn lock_threads() -> MutexGuard<'static, ()> {
    THREADS.lock().unwrap_or_else(std::sync::PoisonError::into_inner)
}
