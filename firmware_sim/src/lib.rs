//! Host-side world for the COP toolkit: a deterministic SMAC-like combat simulator of the
//! paper's three maps (`world`), laydowns as data (`laydown`), an episode wrapper with seeded
//! resets (`env`), the one episode harness (a team in the world behind the radio, `harness`),
//! episode outcomes and their intervals (`outcome`), scripted reference policies
//! (`scripted`), a PNG renderer (`render`) and line charts on it (`plot`), a world
//! benchmark (`bench`), the radio-range emulator (`radio`), the world-to-agent adapter (`adapter`:
//! the runtime spec of a world, the model check), and the swarm harness that runs
//! deployed runtime agents in the world behind the radio (`swarm`). The `cop-sim` binary wraps
//! them in a command line.
#![deny(missing_docs)]

pub mod adapter;
pub mod bench;
pub mod env;
pub mod harness;
pub mod laydown;
pub mod outcome;
pub mod plot;
pub mod radio;
pub mod render;
pub mod scripted;
pub mod swarm;
pub mod world;
