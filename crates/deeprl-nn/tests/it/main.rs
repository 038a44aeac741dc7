//! deeprl-nn's integration tests, one binary. The tests that change the thread count are in `tests/threads/`.

mod checkpoint;
mod distributions;
mod networks;
mod optim;
mod vae;
