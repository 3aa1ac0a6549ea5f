//! The deployed COP agent: `no_std`, no heap, fixed-size buffers.
//!
//! One [`Agent`](agent::Agent) per unit runs the COP pipeline of `docs/RUNTIME.md` every env
//! step: LOP autoencoder, attention over teammates' messages, GRU tracking from the known
//! initial state, state decoder, COP merge, Q head, outgoing message. Weights come from a model
//! file ([`model`], byte layout in `docs/FORMAT.md`) validated once into a zero-copy view.
//!
//! Dependencies and what each is used for:
//! - `heapless`: fixed-capacity vectors and strings in the [`spec::Spec`] (map name, clip
//!   table, merge table), the inbox ([`agent::Inbox`]) and outgoing payloads.
//! - `micromath`: `F32Ext::exp` (softmax weights; sigmoid and tanh are a table, see
//!   [`kernels::sigmoid`]) and `sqrt`.
//! - `postcard` (`heapless-v0_9`, no defaults): the spec section of the model file and COP
//!   frames ([`agent::Cop::to_frame`]).
//! - No linear-algebra crate: every vector is a fixed array or a slice of one of the agent's
//!   arenas, and every product runs through the int8 layer kernel ([`arch::matvec_i8`]);
//!   `nalgebra` held only the 64-float hidden state and was dropped (`docs/RUNTIME.md`).
//! - `serde` (no defaults, derive) and `thiserror` (no defaults): the spec's wire form and the
//!   error enums (`Display` + `core::error::Error`).
//!
//! Features: `std` (nothing but `extern crate std`), `host` (std; host-side tooling the
//! production pipeline uses, [`host`]: the float reference, calibration, int8 export, atomic
//! writes), `test-util` (host plus test-only helpers in `testing`: random models, inputs and
//! the fuzz bodies).
#![no_std]
#![deny(missing_docs)]

#[cfg(any(test, feature = "std"))]
extern crate std;

pub mod agent;
pub mod arch;
pub mod codec;
#[cfg(feature = "host")]
pub mod host;
pub mod kernels;
pub mod model;
pub mod model_static;
pub mod quant;
pub mod spec;
#[cfg(feature = "test-util")]
pub mod testing;
