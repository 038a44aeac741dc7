//! # deeprl-nn
//!
//! Networks, distributions, optimisers and checkpoints for deeprl, on candle (CPU by default).
//!
//! - [`params`]: [`ParamStore`], named trainable parameters in a deterministic order;
//! - [`init`]: orthogonal and torch-default init drawn from our seeded [`DeepRng`];
//! - [`mlp`], [`cnn`], [`gru`]: the [`Mlp`], the Nature-DQN / small-grid [`CnnEncoder`], the [`GruEncoder`];
//! - [`distributions`]: Categorical, DiagGaussian, TanhGaussian, GaussianMixture, Bernoulli;
//! - [`optim`]: Adam, SGD, RMSprop, LR [`Schedule`]s, gradient clipping, target updates, flattening;
//! - [`checkpoint`]: safetensors weights plus a `meta.json`, written atomically and validated on load;
//! - [`hvp`]: an MLP with exact Hessian-vector products of its squared error (second-order MAML);
//! - [`vae`]: variational autoencoders and their conditional form (ELBO, reparameterisation,
//!   analytic KL; notes §12) on the fused MLPs.
//!
//! Every function takes `&Tensor` and returns [`Result`] with [`NnError`].
//!
//! ## Threads
//!
//! candle 0.11 on the CPU decides its parallelism from environment variables, read at use:
//! - matrix products (the `gemm` crate) read `RAYON_NUM_THREADS` on *every* call
//!   (`candle_core::utils::get_num_threads`) and run single-threaded when it is 1, otherwise on
//!   the current rayon pool;
//! - large element-wise ops use candle's own barrier pool, sized once from `CANDLE_NUM_THREADS`
//!   (falling back to `RAYON_NUM_THREADS`, then the number of physical cores);
//! - convolutions use the rayon global pool.
//!
//! Left alone, candle uses every physical core. [`set_num_threads`] sets both variables and
//! builds the rayon global pool with the same count; call it first thing in `main` (deeprl's
//! default is 1 thread). With a fixed thread count and seed, results are bit-for-bit reproducible.
//!
//! [`DeepRng`]: deeprl_core::seeding::DeepRng

pub mod checkpoint;
pub mod cnn;
pub mod conv;
pub mod distributions;
pub mod error;
pub mod fast;
pub mod gru;
pub mod hvp;
pub mod init;
pub mod mlp;
pub mod optim;
pub mod params;
pub mod vae;

pub use checkpoint::{
    CheckpointMeta, load_checkpoint, read_checkpoint_meta, read_checkpoint_tensors, save_checkpoint,
    save_checkpoint_tensors,
};
pub use cnn::{CnnConfig, CnnEncoder, ConvSpec};
pub use distributions::{
    ActionDistribution, Bernoulli, Categorical, DiagGaussian, Distribution, GaussianMixture, TanhGaussian,
};
pub use error::{NnError, Result};
pub use gru::GruEncoder;
pub use hvp::{HvpActivation, HvpMlp};
pub use init::Init;
pub use mlp::{Activation, Linear, Mlp, MlpConfig, MlpInit};
pub use optim::{
    Adam, AdamConfig, Optimizer, RmsProp, Schedule, Sgd, clip_grad_norm, flatten_grads, flatten_params, grad_norm,
    hard_update, polyak_update, unflatten_into,
};
pub use params::ParamStore;
pub use vae::{Decoder, ElboTerms, Vae, VaeConfig};

/// Re-export of candle's core crate, so users need no direct dependency.
pub use candle_core;

/// Keeps the memory the allocator frees for reuse instead of handing it back to the kernel
/// (glibc: a 512 MiB trim threshold, a 64 MiB top pad and buffers up to 32 MiB from the heap
/// rather than their own mappings; a no-op elsewhere). Candle allocates a fresh buffer for every
/// intermediate tensor and frees it at once; with glibc's defaults the top of the heap goes back
/// to the kernel and is faulted in again by the next operation, which made a third of RL²'s
/// training time system time and doubled it. Setting the trim threshold also fixes glibc's
/// mmap threshold at 128 KiB, so without the third setting every CNN activation (MiBs) was
/// mapped and unmapped anew: a quarter of Atari DQN's time. The CLI calls this first.
pub fn retain_freed_memory() {
    #[cfg(all(target_os = "linux", target_env = "gnu"))]
    // SAFETY: mallopt only sets allocator parameters (under glibc's own lock); the values are
    // valid for these options.
    unsafe {
        libc::mallopt(libc::M_TRIM_THRESHOLD, 512 << 20);
        libc::mallopt(libc::M_TOP_PAD, 64 << 20);
        libc::mallopt(libc::M_MMAP_THRESHOLD, 32 << 20);
    }
}

/// Fixes the number of threads candle uses on the CPU to `n` (≥ 1): sets `RAYON_NUM_THREADS`
/// and `CANDLE_NUM_THREADS` and builds the rayon global pool with `n` threads. Also sets the
/// thread count of the hand-written path's matrix products ([`fast::gemm::set_threads`]): with
/// `n > 1` big products are split between the caller and persistent helper threads, with
/// results bit-identical to one thread.
///
/// Errors if `n` is 0. If the rayon global pool was already built (by an earlier call or another
/// library) its size stays as it was; only convolutions use that pool.
///
/// # Safety
///
/// This writes process environment variables, which is undefined behaviour if any other
/// thread may read or write the environment at the same time (see [`std::env::set_var`]).
/// Call it from `main` before starting threads (and before any candle operation, since
/// candle's element-wise pool reads the count only once).
pub unsafe fn set_num_threads(n: usize) -> Result<()> {
    if let Err(deeprl_core::CoreError::InvalidArgument(why)) = deeprl_core::resources::check_threads("thread count", n)
    {
        return Err(NnError::InvalidArgument(why));
    }
    let value = n.to_string();
    // SAFETY: forwarded to the caller (single-threaded at this point, as documented above).
    unsafe {
        std::env::set_var("RAYON_NUM_THREADS", &value);
        std::env::set_var("CANDLE_NUM_THREADS", &value);
    }
    // Builds the rayon global pool from RAYON_NUM_THREADS; a no-op if it already exists.
    candle_core::utils::init_global_threadpool();
    fast::gemm::set_threads(n)
}

/// The number of threads candle's matrix products use now (reads `RAYON_NUM_THREADS`).
pub fn num_threads() -> usize {
    candle_core::utils::get_num_threads()
}
