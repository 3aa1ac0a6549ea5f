//! Host-side world for the COP toolkit: a deterministic SMAC-like combat simulator of the
//! paper's three maps (`world`), laydowns as data (`laydown`), an episode wrapper (`env`),
//! and the radio-range emulator (`radio`).
#![deny(missing_docs)]

pub mod env;
pub mod laydown;
pub mod radio;
pub mod world;
