//! Model file (`docs/FORMAT.md`) to source code with static weights, plus a resource report.
//!
//! - [`rust::generate`]: Rust source defining the model as `static` tensors with exact `const`
//!   dims and a `static MODEL: runtime::model::Model<'static>` built at compile time by
//!   `Model::from_static_parts` (no parsing, no CRC at boot; the view itself is in flash).
//! - [`build::embed`]: the same from a user's `build.rs`, writing `$OUT_DIR/cop_model.rs` and
//!   printing `cargo:rerun-if-changed` for the model file, so the crate rebuilds when the model
//!   changes.
//! - [`c::generate`]: a C header with the weights, dims and a tensor table, plus the C API
//!   header (`cop.h`) implemented by the `cop-capi` staticlib (`firmware/capi`).
//! - [`report::Report`]: flash and RAM bytes, MACs per step by layer, message bytes, and which
//!   of a few named chips the model fits.
//!
//! Every generator validates the file with `runtime::model::Model::new_checked` first and is
//! deterministic: the same file gives the same bytes. The `cop-codegen` binary (feature `cli`)
//! wraps them and writes outputs atomically ([`write_atomic`]).
#![deny(missing_docs)]

use std::io;
use std::path::{Path, PathBuf};

use runtime::model::{Model, ModelError};
use runtime::spec::Spec;
use sha2::{Digest, Sha256};

pub mod build;
pub mod c;
pub mod report;
pub mod rust;

/// Why code generation failed.
///
/// The `Display` text is this layer's context only; the cause (the I/O or parser error) is the
/// [`source`](std::error::Error::source), so a chain printer (`anyhow`'s `{:#}`, as
/// `cop-codegen` uses) shows each cause exactly once.
#[derive(Debug, thiserror::Error)]
#[non_exhaustive]
pub enum CodegenError {
    /// The model file could not be read.
    #[error("reading {path}")]
    Read {
        /// The file.
        path: PathBuf,
        /// The I/O error.
        source: io::Error,
    },
    /// The model file was rejected by the runtime's parser.
    #[error("invalid model file")]
    Model(#[from] ModelError),
    /// An output could not be written.
    #[error("writing {path}")]
    Write {
        /// The file.
        path: PathBuf,
        /// The I/O error.
        source: io::Error,
    },
    /// [`build::embed`] was called outside a build script (`OUT_DIR` is not set).
    #[error("OUT_DIR is not set: codegen::build::embed must run in a build script")]
    NoOutDir,
}

impl CodegenError {
    /// This error and its causes, `": "`-separated, each once (what `anyhow`'s `{:#}` prints):
    /// for callers without a chain printer, such as a build script's `panic!`.
    pub fn display_chain(&self) -> String {
        let mut text = self.to_string();
        let mut cause = std::error::Error::source(self);
        while let Some(c) = cause {
            text.push_str(": ");
            text.push_str(&c.to_string());
            cause = c.source();
        }
        text
    }
}

/// A validated model file with the facts every generator prints.
#[derive(Debug)]
pub struct Loaded<'a> {
    /// The validated view.
    pub model: Model<'a>,
    /// The whole file.
    pub bytes: &'a [u8],
    /// SHA-256 of the file, lowercase hex.
    pub sha256: String,
    /// The CRC-32 trailer.
    pub crc32: u32,
}

impl<'a> Loaded<'a> {
    /// Validates `bytes` with `Model::new_checked`.
    pub fn new(bytes: &'a [u8]) -> Result<Self, CodegenError> {
        let model = Model::new_checked(bytes)?;
        let sha256 = Sha256::digest(bytes)
            .iter()
            .map(|b| format!("{b:02x}"))
            .collect();
        let n = bytes.len();
        let crc32 = u32::from_le_bytes([bytes[n - 4], bytes[n - 3], bytes[n - 2], bytes[n - 1]]);
        Ok(Loaded {
            model,
            bytes,
            sha256,
            crc32,
        })
    }

    /// The spec section's postcard bytes (the C API decodes them).
    pub fn spec_bytes(&self) -> &'a [u8] {
        let len = u32::from_le_bytes([
            self.bytes[16],
            self.bytes[17],
            self.bytes[18],
            self.bytes[19],
        ]);
        &self.bytes[runtime::model::HEADER_LEN..runtime::model::HEADER_LEN + len as usize]
    }

    /// One line naming the spec, for header comments.
    pub fn spec_line(&self) -> String {
        let s = self.model.spec();
        format!(
            "map `{}`, agents {}, enemies {}, obs {}, ego {}, actions {}, LOP {}x{}, hidden {}, \
             heads {}x{}, Q hidden {}, message {} B at {} bit ({} elements), {:?}",
            s.map,
            s.n_agents,
            s.n_enemies,
            s.obs_dim,
            s.ego_dim,
            s.n_actions,
            s.lop_hidden,
            s.z_lop,
            s.hidden,
            s.heads,
            s.head_dim,
            s.q_hidden,
            s.msg_bytes,
            s.msg_bits.bits(),
            s.msg_elems(),
            s.quant
        )
    }
}

/// Reads a model file.
pub fn read_model(path: &Path) -> Result<Vec<u8>, CodegenError> {
    std::fs::read(path).map_err(|source| CodegenError::Read {
        path: path.to_owned(),
        source,
    })
}

/// [`runtime::host::write_atomic`] (a temporary file beside `path`, flushed, renamed over it;
/// removed on error) with codegen's error type.
pub fn write_atomic(path: &Path, bytes: &[u8]) -> Result<(), CodegenError> {
    runtime::host::write_atomic(path, bytes).map_err(|source| CodegenError::Write {
        path: path.to_owned(),
        source,
    })
}

/// `LopEnc1` -> `LOP_ENC1`: an upper-case identifier from a `CamelCase` name.
pub(crate) fn screaming(name: &str) -> String {
    let mut out = String::new();
    let mut prev_lower = false;
    for ch in name.chars() {
        if ch.is_ascii_uppercase() && prev_lower {
            out.push('_');
        }
        prev_lower = ch.is_ascii_lowercase() || ch.is_ascii_digit();
        out.push(ch.to_ascii_uppercase());
    }
    out
}

/// One dimension of a spec as the generators print it: `name` (the Rust `const`; the C macro
/// is `COP_{name}`), its value, and the doc line of the Rust `const`.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub(crate) struct SpecDim {
    pub(crate) name: &'static str,
    pub(crate) value: usize,
    pub(crate) doc: &'static str,
}

/// The spec's dimensions, in the order both the Rust and the C output list them.
pub(crate) fn spec_dims(spec: &Spec) -> [SpecDim; 15] {
    let d = |name, value: usize, doc| SpecDim { name, value, doc };
    [
        d("N_AGENTS", spec.n_agents as usize, "Agents N."),
        d("N_ENEMIES", spec.n_enemies as usize, "Enemies."),
        d("OBS_DIM", spec.obs_dim as usize, "Observation size O."),
        d(
            "EGO_DIM",
            spec.ego_dim as usize,
            "Egocentric state (COP) size S.",
        ),
        d("N_ACTIONS", spec.n_actions as usize, "Actions A."),
        d(
            "LOP_HIDDEN",
            spec.lop_hidden as usize,
            "LOP autoencoder hidden width.",
        ),
        d("Z_LOP", spec.z_lop as usize, "LOP latent L."),
        d("HIDDEN", spec.hidden as usize, "GRU hidden H."),
        d("HEADS", spec.heads as usize, "Attention heads K."),
        d(
            "HEAD_DIM",
            spec.head_dim as usize,
            "Attention head dimension Dh.",
        ),
        d(
            "COP_DIM",
            spec.cop_dim(),
            "Attention output (z_cop) size D = K * Dh.",
        ),
        d("Q_HIDDEN", spec.q_hidden as usize, "Q head hidden width."),
        d(
            "MSG_BYTES",
            spec.msg_bytes as usize,
            "Message payload bytes B.",
        ),
        d(
            "MSG_BITS",
            spec.msg_bits.bits() as usize,
            "Bits per message element.",
        ),
        d(
            "MSG_ELEMS",
            spec.msg_elems(),
            "Message elements M = B * 8 / bits.",
        ),
    ]
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn screaming_names() {
        assert_eq!(screaming("LopEnc1"), "LOP_ENC1");
        assert_eq!(screaming("Q1"), "Q1");
        assert_eq!(screaming("AttQ"), "ATT_Q");
        assert_eq!(screaming("StateDec"), "STATE_DEC");
    }
}
