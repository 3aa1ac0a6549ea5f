//! Compile-time embedding from a user's `build.rs`.
//!
//! In `build.rs` (with `codegen = { path = "...", default-features = false }` in
//! `[build-dependencies]`), inside `fn main`:
//! ```no_run
//! codegen::build::embed("model/agent.cop").expect("embedding the COP model");
//! ```
//! and in the crate: `include!(concat!(env!("OUT_DIR"), "/cop_model.rs"));`, then
//! `cop_model::MODEL`.
//!
//! The pitfall this avoids: a build script that reads a file but does not tell cargo about it
//! is not re-run when the file changes, so the binary silently keeps the old model.
//! [`embed`] prints `cargo:rerun-if-changed=PATH` for the model file (and nothing else, so
//! cargo also stops re-running the script for unrelated source edits; add
//! `cargo:rerun-if-changed=build.rs` yourself if you want that too). The output is written
//! only when its content changes, so an unchanged model does not force a recompile.

use std::io::Write;
use std::path::{Path, PathBuf};

use crate::{read_model, rust, write_atomic, CodegenError};

/// File name written under `OUT_DIR` by [`embed`].
pub const OUT_FILE: &str = "cop_model.rs";

/// Generates Rust source for the model file at `model` into `$OUT_DIR/cop_model.rs`, prints
/// `cargo:rerun-if-changed` for the model file on stdout, and returns the written path.
pub fn embed(model: impl AsRef<Path>) -> Result<PathBuf, CodegenError> {
    let out_dir = std::env::var_os("OUT_DIR").ok_or(CodegenError::NoOutDir)?;
    let out = PathBuf::from(out_dir).join(OUT_FILE);
    let stdout = std::io::stdout();
    embed_to(
        model.as_ref(),
        &out,
        &rust::Options::default(),
        &mut stdout.lock(),
    )?;
    Ok(out)
}

/// [`embed`] with an explicit output file, options and directive sink (testable). The
/// `rerun-if-changed` directive is written first, even if the model is then rejected, so a
/// fixed model file re-runs the script.
pub fn embed_to(
    model: &Path,
    out: &Path,
    opts: &rust::Options,
    directives: &mut impl Write,
) -> Result<(), CodegenError> {
    let _ = writeln!(directives, "cargo:rerun-if-changed={}", model.display());
    let bytes = read_model(model)?;
    let src = rust::generate_with(&bytes, opts)?;
    if std::fs::read(out).ok().as_deref() == Some(src.as_bytes()) {
        return Ok(());
    }
    write_atomic(out, src.as_bytes())
}
