//! The error line and exit statuses of docs/CLI.md, one source file shared by the three
//! binaries (`cop-sim`, `cop-train`, `cop-codegen`), each of which includes it with
//! `#[path = ".../cli/error.rs"] mod cli_error;`: `<binary>: error: <message>: <cause>...` on
//! stderr, exit status 0 (success, help, version), 1 (runtime failure), 2 (usage error).

use std::process::ExitCode;

/// The binary that includes this file (`cop-sim`, `cop-train` or `cop-codegen`).
const BIN: &str = env!("CARGO_BIN_NAME");
/// A runtime failure: a file that cannot be read, written or is invalid, a failed run.
const FAILURE: u8 = 1;
/// A command line that is wrong in itself (clap's status for its own errors).
const USAGE: u8 = 2;

/// A command-line error found after parsing (flags that do not go together): exit
/// status 2, like clap's own.
#[derive(Debug)]
struct UsageError(String);

impl std::fmt::Display for UsageError {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.write_str(&self.0)
    }
}

impl std::error::Error for UsageError {}

/// A [`UsageError`] (exit status 2). Not every binary finds usage errors after parsing.
#[allow(dead_code)]
pub fn usage(msg: impl Into<String>) -> anyhow::Error {
    UsageError(msg.into()).into()
}

/// `e` and its causes on one line, joined by `: `. A cause whose text is already on
/// the line (an error that also prints its source in its own message) is left out, so
/// each cause shows once.
pub fn error_line(e: &anyhow::Error) -> String {
    let mut line = String::new();
    for cause in e.chain() {
        let text = cause.to_string();
        let text = text.trim_end();
        if text.is_empty() || line.contains(text) {
            continue;
        }
        if !line.is_empty() {
            line.push_str(": ");
        }
        line.push_str(text);
    }
    line
}

/// Prints `<binary>: error: ...` for a failed command; 1, or 2 for a usage error.
pub fn exit(result: anyhow::Result<()>) -> ExitCode {
    match result {
        Ok(()) => ExitCode::SUCCESS,
        Err(e) => {
            eprintln!("{BIN}: error: {}", error_line(&e));
            ExitCode::from(if e.downcast_ref::<UsageError>().is_some() {
                USAGE
            } else {
                FAILURE
            })
        }
    }
}

/// `--help` and `--version` on stdout with status 0; clap's usage errors on stderr as
/// `<binary>: error: ...` (with clap's tip and usage lines) and status 2; the help
/// that stands in for a missing subcommand on stderr, also with status 2.
pub fn clap_exit(e: clap::Error) -> ExitCode {
    if !e.use_stderr() {
        // Help or version: nothing useful to do if stdout is closed.
        let _ = e.print();
        return ExitCode::SUCCESS;
    }
    let text = e.render().to_string();
    match text.strip_prefix("error: ") {
        Some(rest) => eprint!("{BIN}: error: {rest}"),
        None => eprint!("{text}"),
    }
    ExitCode::from(USAGE)
}
