//! `cop-codegen`: model file to Rust source, C headers, or a resource report.
//!
//! ```text
//! cop-codegen rust --model MODEL.cop [--out model.rs] [--module NAME]
//! cop-codegen c --model MODEL.cop --out DIR
//! cop-codegen report --model MODEL.cop [--json]
//! ```
//! A rejected model file prints the parser's reason and exits 1, writing nothing; outputs are
//! written to a temporary file and renamed into place. Flag names, the error line and the exit
//! statuses follow docs/CLI.md (shared with `cop-sim` and `cop-train`); the old spellings (the
//! model as a positional argument, `c --out-dir`) are hidden aliases until 0.2.

use std::io::Write;
use std::path::PathBuf;
use std::process::ExitCode;

use anyhow::{Context, Result};
use clap::{Args, Parser, Subcommand};
use codegen::{c, read_model, report::Report, rust, write_atomic};

#[derive(Parser)]
#[command(
    name = "cop-codegen",
    version,
    propagate_version = true,
    about = "COP model file to Rust/C source, and a resource report",
    after_help = "Examples:
  cop-codegen report --model models/1o_10b_vs_1r.cop
  cop-codegen rust --model my.cop --out src/model.rs

Exit status: 0 success, 1 runtime failure, 2 usage error. Errors print one line on stderr,
`cop-codegen: error: <message>: <cause>...` (docs/CLI.md)."
)]
struct Cli {
    #[command(subcommand)]
    cmd: Cmd,
}

/// The model file: `--model FILE`, or (old spelling, hidden until 0.2) a positional argument.
#[derive(Args)]
struct ModelArg {
    /// The model file (.cop, from `cop-train export`).
    #[arg(
        long,
        value_name = "FILE",
        required_unless_present = "model_positional"
    )]
    model: Option<PathBuf>,
    /// The model file as a positional argument (before 0.2's `--model`).
    #[arg(value_name = "MODEL", hide = true, conflicts_with = "model")]
    model_positional: Option<PathBuf>,
}

impl ModelArg {
    fn path(self) -> PathBuf {
        self.model
            .or(self.model_positional)
            .expect("clap requires --model or the positional model")
    }
}

#[derive(Subcommand)]
enum Cmd {
    /// Rust source with static tensors and a `static MODEL` (no parsing at boot).
    #[command(after_help = "Examples:
  cop-codegen rust --model models/1o_10b_vs_1r.cop --out src/model.rs
  cop-codegen rust --model my.cop --module swarm_model > model.rs")]
    Rust {
        #[command(flatten)]
        model: ModelArg,
        /// Output file (default: standard output).
        #[arg(long, value_name = "FILE")]
        out: Option<PathBuf>,
        /// Name of the generated module.
        #[arg(long, value_name = "NAME", default_value = "cop_model")]
        module: String,
    },
    /// C headers: `cop.h` (the C API of the cop-capi staticlib) and `cop_model.h` (weights).
    #[command(after_help = "Example:
  cop-codegen c --model models/1o_10b_vs_1r.cop --out include/")]
    C {
        #[command(flatten)]
        model: ModelArg,
        /// Directory for the headers (created if missing).
        #[arg(long, value_name = "DIR", alias = "out-dir")]
        out: PathBuf,
    },
    /// Flash, RAM, MACs per step by layer, message bytes and target chips.
    #[command(after_help = "Examples:
  cop-codegen report --model models/1o_10b_vs_1r.cop
  cop-codegen report --model my.cop --json")]
    Report {
        #[command(flatten)]
        model: ModelArg,
        /// One JSON object instead of text.
        #[arg(long)]
        json: bool,
    },
}

fn run(cli: Cli) -> Result<()> {
    match cli.cmd {
        Cmd::Rust { model, out, module } => {
            let model = model.path();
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
        Cmd::C {
            model,
            out: out_dir,
        } => {
            let model = model.path();
            let bytes = read_model(&model)?;
            let files = c::generate(&bytes).with_context(|| format!("{}", model.display()))?;
            std::fs::create_dir_all(&out_dir)
                .with_context(|| format!("creating {}", out_dir.display()))?;
            for (name, text) in files {
                write_atomic(&out_dir.join(name), text.as_bytes())?;
            }
        }
        Cmd::Report { model, json } => {
            let model = model.path();
            let bytes = read_model(&model)?;
            let r = Report::new(&bytes).with_context(|| format!("{}", model.display()))?;
            let text = if json { r.to_json() } else { r.to_text() };
            println!("{}", text.trim_end());
        }
    }
    Ok(())
}

fn main() -> ExitCode {
    let cli = match Cli::try_parse() {
        Ok(cli) => cli,
        Err(e) => return cli_error::clap_exit(e),
    };
    cli_error::exit(run(cli))
}

/// The error line and exit statuses of docs/CLI.md (one file for the three binaries).
#[path = "../../../cli/error.rs"]
mod cli_error;
