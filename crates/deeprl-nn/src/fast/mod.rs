//! A hand-written MLP hot path: forward, backward and optimiser steps over flat f32 buffers,
//! with no autograd graph, no tensor allocation and no per-op dispatch.
//!
//! On the small networks of RL the candle path spends most of its time on per-op overhead; here
//! a training step is a handful of GEMMs ([`gemm`], the one module all products go through) with
//! bias and activation fused into one pass over each GEMM's output, and Adam as one loop over
//! the flat parameter vector.
//!
//! - [`FastMlp`]: parameters in one contiguous `Vec<f32>` (per layer `W [out×in]` row-major, then
//!   `b [out]`), [`FastMlp::forward`] into a reusable [`Workspace`], [`FastMlp::backward`] into a
//!   flat gradient of the same layout (and optionally the input gradient), conversion to and from
//!   candle tensors named `{prefix}.{i}.weight` / `{prefix}.{i}.bias` like [`crate::Mlp`]'s;
//! - [`Adam`], [`Sgd`], [`clip_grad_norm`], [`grad_norm`], [`polyak_update`], [`hard_update`]:
//!   in-place updates of flat buffers;
//! - [`FlushSubnormals`]: flush-to-zero / denormals-are-zero, held by the forward, backward and
//!   Adam steps so dead units' decaying Adam moments never hit the slow subnormal path.
//!
//! - [`parallel::join`]: two halves of a training step on the two cores, on the products' helper
//!   threads.
//!
//! Everything runs on the calling thread unless [`gemm::set_threads`] says otherwise, and is
//! deterministic: same weights and inputs give bit-identical results.

pub mod adam;
pub mod flush;
pub mod gemm;
pub mod mlp;
mod multiversion;
pub mod parallel;

pub use adam::{Adam, Sgd, add_and_sum_of_squares, clip_grad_norm, grad_norm, hard_update, polyak_update};
pub use flush::FlushSubnormals;
pub use mlp::{FastMlp, LayerLayout, Workspace};
