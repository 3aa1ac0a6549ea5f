//! The deployed COP agent (work in progress: see issue 3).
#![no_std]
#![deny(missing_docs)]

pub mod arch;
