//! Host-side world for the COP toolkit: a deterministic SMAC-like combat simulator of the
//! paper's three maps (`world`), laydowns as data (`laydown`), and later the radio emulator
//! and the swarm harness that runs one `runtime::Agent` per unit.
#![deny(missing_docs)]

pub mod world;
