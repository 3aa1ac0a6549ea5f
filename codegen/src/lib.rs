//! Model file to Rust/C source (work in progress: see issue 6).
#![deny(missing_docs)]
