//! One-product throughput of `deeprl_nn::fast::gemm::matmul` at the shapes the fused MLP issues
//! (DQN 4-256-256-2 at batch 64, SAC 256-256 and TD3 400-300 at batch 256, PPO 64-64), in its
//! three patterns: forward `H·Wᵀ` (NT), data gradient `dZ·W` (NN), weight gradient `dZᵀ·H` (TN).
//! Each row alternates the `gemm` crate alone (`Kernel::GemmCrateOnly`) and the default kernels
//! in one process, on 1 and 2 threads, and prints the best GFLOP/s of several windows of each
//! (on a shared machine the fastest window is the least disturbed). Run with
//! `cargo bench -p deeprl-nn --bench gemm` (`-- FILTER` keeps rows whose label contains FILTER).

use std::time::{Duration, Instant};

use deeprl_nn::Result;
use deeprl_nn::fast::gemm::{Kernel, Mat, matmul, set_kernel, set_threads};

/// Windows per kernel (alternating), and the length of each: short windows, so that on a loaded
/// machine some of them run undisturbed by the scheduler.
const ROUNDS: usize = 150;
const WINDOW: Duration = Duration::from_millis(1);

/// A product pattern of the fused MLP.
#[derive(Clone, Copy)]
enum Pattern {
    /// `C = A·Bᵀ`, A `m × k`, B stored `n × k` (forward `Z = H·Wᵀ`).
    Nt,
    /// `C = A·B`, A `m × k`, B `k × n` (data gradient `dH = dZ·W`).
    Nn,
    /// `C = Aᵀ·B`, A stored `k × m`, B `k × n` (weight gradient `dW = dZᵀ·H`).
    Tn,
}

impl Pattern {
    fn name(self) -> &'static str {
        match self {
            Pattern::Nt => "NT",
            Pattern::Nn => "NN",
            Pattern::Tn => "TN",
        }
    }
}

/// Deterministic values in [-1, 1).
fn values(seed: u64, n: usize) -> Vec<f32> {
    let mut state = seed.wrapping_mul(0x9e37_79b9_7f4a_7c15) | 1;
    (0..n)
        .map(|_| {
            state ^= state << 13;
            state ^= state >> 7;
            state ^= state << 17;
            (state >> 40) as f32 / (1u64 << 23) as f32 - 1.0
        })
        .collect()
}

/// Calls per second of `f` in one window of about [`WINDOW`].
fn rate(f: &mut impl FnMut() -> Result<()>) -> Result<f64> {
    let start = Instant::now();
    let mut calls = 0u64;
    while start.elapsed() < WINDOW {
        f()?;
        calls += 1;
    }
    Ok(calls as f64 / start.elapsed().as_secs_f64())
}

/// Best GFLOP/s of the crate alone, of `Kernel::Blocked` and of the default kernels for one
/// product, alternating.
fn measure(m: usize, n: usize, k: usize, pattern: Pattern, beta: f32, threads: usize) -> Result<[f64; 3]> {
    let a = values(1, m * k);
    let b = values(2, k * n);
    let mut c = values(3, m * n);
    let mut product = || -> Result<()> {
        let (a, b) = match pattern {
            Pattern::Nt => (Mat::new(&a, m, k)?, Mat::new(&b, n, k)?.t()),
            Pattern::Nn => (Mat::new(&a, m, k)?, Mat::new(&b, k, n)?),
            Pattern::Tn => (Mat::new(&a, k, m)?.t(), Mat::new(&b, k, n)?),
        };
        // Alternating signs keep C bounded when β = 1 accumulates.
        matmul(1.0, a, b, beta, &mut c)
    };
    set_threads(threads)?;
    let mut best = [0.0f64; 3];
    for _ in 0..ROUNDS {
        for (slot, kernel) in [Kernel::GemmCrateOnly, Kernel::Blocked, Kernel::GemmCrate].into_iter().enumerate() {
            set_kernel(kernel);
            product()?;
            best[slot] = best[slot].max(rate(&mut product)?);
        }
    }
    set_kernel(Kernel::default());
    set_threads(1)?;
    let gflops = |calls_per_s: f64| calls_per_s * 2.0 * (m * n * k) as f64 / 1e9;
    Ok(best.map(gflops))
}

fn main() -> Result<()> {
    let filter = std::env::args().skip(1).find(|a| !a.starts_with('-'));
    let rows: [(&str, usize, usize, usize, Pattern, f32); 15] = [
        ("DQN b64 forward", 64, 256, 256, Pattern::Nt, 0.0),
        ("DQN b64 data grad", 64, 256, 256, Pattern::Nn, 0.0),
        ("DQN b64 weight grad", 256, 256, 64, Pattern::Tn, 0.0),
        ("SAC b256 forward", 256, 256, 256, Pattern::Nt, 0.0),
        ("SAC b256 data grad", 256, 256, 256, Pattern::Nn, 0.0),
        ("SAC b256 weight grad", 256, 256, 256, Pattern::Tn, 0.0),
        ("SAC b256 weight grad acc", 256, 256, 256, Pattern::Tn, 1.0),
        ("TD3 b256 forward", 256, 300, 400, Pattern::Nt, 0.0),
        ("TD3 b256 data grad", 256, 400, 300, Pattern::Nn, 0.0),
        ("TD3 b256 weight grad", 300, 400, 256, Pattern::Tn, 0.0),
        ("PPO b256 forward", 256, 64, 64, Pattern::Nt, 0.0),
        ("PPO b256 data grad", 256, 64, 64, Pattern::Nn, 0.0),
        ("PPO b256 weight grad", 64, 64, 256, Pattern::Tn, 0.0),
        ("DQN b256 forward", 256, 256, 256, Pattern::Nt, 0.5),
        ("DQN b64 weight grad acc", 256, 256, 64, Pattern::Tn, 1.0),
    ];
    println!(
        "GFLOP/s, best of {ROUNDS} alternating windows; crate = Kernel::GemmCrateOnly, blocked = Kernel::Blocked, \
         default = Kernel::GemmCrate (x = default / crate)"
    );
    println!(
        "{:<26} {:>13} {:>3} {:>4} | {:>8} {:>8} {:>8} {:>5} | {:>8} {:>8} {:>8} {:>5}",
        "product",
        "m x n x k",
        "op",
        "beta",
        "crate 1t",
        "blckd 1t",
        "dflt 1t",
        "x",
        "crate 2t",
        "blckd 2t",
        "dflt 2t",
        "x"
    );
    for (label, m, n, k, pattern, beta) in rows {
        if filter.as_deref().is_some_and(|f| !label.contains(f)) {
            continue;
        }
        let [crate1, blocked1, ours1] = measure(m, n, k, pattern, beta, 1)?;
        let [crate2, blocked2, ours2] = measure(m, n, k, pattern, beta, 2)?;
        println!(
            "{label:<26} {:>13} {:>3} {beta:>4} | {crate1:>8.1} {blocked1:>8.1} {ours1:>8.1} {:>5.2} | \
             {crate2:>8.1} {blocked2:>8.1} {ours2:>8.1} {:>5.2}",
            format!("{m}x{n}x{k}"),
            pattern.name(),
            ours1 / crate1,
            ours2 / crate2
        );
    }
    Ok(())
}
