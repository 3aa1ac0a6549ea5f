//! `cop-codegen`: model file to Rust source, C headers, or a resource report.
//!
//! ```text
//! cop-codegen rust MODEL.cop [--out model.rs] [--module NAME]
//! cop-codegen c MODEL.cop --out-dir DIR
//! cop-codegen report MODEL.cop [--json]
//! ```
//! A rejected model file prints the parser's reason and exits 1, writing nothing; outputs are
//! written to a temporary file and renamed into place.

use std::io::Write;
use std::path::PathBuf;
use std::process::ExitCode;

use anyhow::{Context, Result};
use clap::{Parser, Subcommand};
use codegen::{c, read_model, report::Report, rust, write_atomic};

#[derive(Parser)]
#[command(
    name = "cop-codegen",
    version,
    about = "COP model file to Rust/C source, and a resource report"
)]
struct Cli {
    #[command(subcommand)]
    cmd: Cmd,
}

#[derive(Subcommand)]
enum Cmd {
    /// Rust source with static tensors and a `static MODEL` (no parsing at boot).
    Rust {
        /// The model file.
        model: PathBuf,
        /// Output file (default: standard output).
        #[arg(long)]
        out: Option<PathBuf>,
        /// Name of the generated module.
        #[arg(long, default_value = "cop_model")]
        module: String,
    },
    /// C headers: `cop.h` (the C API of the cop-capi staticlib) and `cop_model.h` (weights).
    C {
        /// The model file.
        model: PathBuf,
        /// Directory for the headers (created if missing).
        #[arg(long)]
        out_dir: PathBuf,
    },
    /// Flash, RAM, MACs per step by layer, message bytes and target chips.
    Report {
        /// The model file.
        model: PathBuf,
        /// One JSON object instead of text.
        #[arg(long)]
        json: bool,
    },
}

fn run(cli: Cli) -> Result<()> {
    match cli.cmd {
        Cmd::Rust { model, out, module } => {
            let bytes = read_model(&model)?;
            let opts = rust::Options {
                module,
                ..rust::Options::default()
            };
            let src = rust::generate_with(&bytes, &opts)
                .with_context(|| format!("{}", model.display()))?;
            match out {
                Some(out) => write_atomic(&out, src.as_bytes())?,
                None => std::io::stdout().write_all(src.as_bytes())?,
            }
        }
        Cmd::C { model, out_dir } => {
            let bytes = read_model(&model)?;
            let files = c::generate(&bytes).with_context(|| format!("{}", model.display()))?;
            std::fs::create_dir_all(&out_dir)
                .with_context(|| format!("creating {}", out_dir.display()))?;
            for (name, text) in files {
                write_atomic(&out_dir.join(name), text.as_bytes())?;
            }
        }
        Cmd::Report { model, json } => {
            let bytes = read_model(&model)?;
            let r = Report::new(&bytes).with_context(|| format!("{}", model.display()))?;
            let text = if json { r.to_json() } else { r.to_text() };
            println!("{}", text.trim_end());
        }
    }
    Ok(())
}

fn main() -> ExitCode {
    match run(Cli::parse()) {
        Ok(()) => ExitCode::SUCCESS,
        Err(e) => {
            eprintln!("cop-codegen: error: {e:#}");
            ExitCode::FAILURE
        }
    }
}
