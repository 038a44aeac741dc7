//! Tests of the fused MLP and of the thread split: some change the process-wide thread count.

mod fast_mlp;
mod two_threads;
