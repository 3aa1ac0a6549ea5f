//! The fused learner: COP, QMIX and QMIX_wState trained in plain Rust, with the forward and
//! backward of every block written by hand and batched over the `B N` agent rows of a step
//! (and over all steps wherever the recurrence allows), on flat parameter buffers.
//!
//! - [`params`]: one flat buffer with named views (the tch learner's parameter names).
//! - [`linalg`]: strided views and the three GEMM shapes of a linear layer (`matrixmultiply`).
//! - [`layers`]: linear layers and the GRU cell, forward and backward.
//! - [`kernels`]: vectorised elementwise kernels (`exp`, the GRU gates, short dot products).
//! - [`batch`]: a replay batch laid out time-major.
//! - [`rnn`], [`cop`], [`mixer`]: the networks.
//! - [`learner`]: loss, targets, gradient, clipping, Adam, target updates.
//! - [`actor`]: the networks acting in rollouts, one step at a time.

pub mod actor;
pub mod batch;
pub mod cop;
pub mod kernels;
pub mod layers;
pub mod learner;
pub mod linalg;
pub mod mixer;
pub mod params;
pub mod rnn;

pub use actor::FusedActor;
pub use learner::{unsupported, FusedError, FusedLearner, Nets, FUSED_METHODS};
