//! docs/CLI.md's conventions as checks on one binary, shared by the `cli_conventions` tests of
//! `firmware_sim` (`cop-sim`), `codegen` (`cop-codegen`) and `trainer` (`cop-train`), which
//! include this file, so the three read docs/CLI.md and `--help` the same way.

#![allow(dead_code)] // each binary's test uses its own subset

use std::collections::{BTreeMap, BTreeSet};
use std::path::Path;
use std::process::{Command, Output};
use std::sync::Mutex;

/// `--help` texts already read, by binary and command path (`cop-train` takes most of a
/// second to start: it loads libtorch).
static HELP: Mutex<BTreeMap<(&'static str, Vec<String>), String>> = Mutex::new(BTreeMap::new());

/// A binary under test: its name (as printed in errors) and path.
pub struct Bin {
    pub name: &'static str,
    pub path: &'static str,
}

impl Bin {
    /// Runs the binary; `RUST_BACKTRACE=1` so a backtrace, if anything printed one, shows.
    pub fn run(&self, args: &[&str]) -> Output {
        Command::new(self.path)
            .args(args)
            .env("RUST_BACKTRACE", "1")
            .output()
            .unwrap_or_else(|e| panic!("running {} {args:?}: {e}", self.name))
    }

    /// `--help` of a (sub)command; it must succeed with the text on stdout.
    pub fn help(&self, path: &[&str]) -> String {
        let key = (self.path, path.iter().map(|p| p.to_string()).collect());
        if let Some(h) = HELP.lock().unwrap().get(&key) {
            return h.clone();
        }
        let mut args = path.to_vec();
        args.push("--help");
        let o = self.run(&args);
        assert_eq!(o.status.code(), Some(0), "{} {args:?}", self.name);
        assert!(
            o.stderr.is_empty(),
            "{} {args:?}: help on stderr",
            self.name
        );
        let h = String::from_utf8(o.stdout).unwrap();
        HELP.lock().unwrap().insert(key, h.clone());
        h
    }

    /// Every command path with subcommands of its own, the top level (`[]`) included.
    pub fn groups(&self) -> Vec<Vec<String>> {
        let mut out = Vec::new();
        self.walk(Vec::new(), &mut out, true);
        out
    }

    /// Every leaf command (one that takes flags, not subcommands), e.g. `["bench", "world"]`.
    pub fn leaves(&self) -> Vec<Vec<String>> {
        let mut out = Vec::new();
        self.walk(Vec::new(), &mut out, false);
        out
    }

    fn walk(&self, path: Vec<String>, out: &mut Vec<Vec<String>>, groups: bool) {
        let p: Vec<&str> = path.iter().map(String::as_str).collect();
        let subs = subcommands(&self.help(&p));
        if subs.is_empty() {
            if !groups {
                out.push(path);
            }
            return;
        }
        if groups {
            out.push(path.clone());
        }
        for s in subs {
            let mut q = path.clone();
            q.push(s);
            self.walk(q, out, groups);
        }
    }

    /// The rows of docs/CLI.md's "Every command and its flags" table for this binary: the
    /// subcommand path and its flags.
    pub fn documented(&self) -> BTreeMap<Vec<String>, BTreeSet<String>> {
        let doc =
            std::fs::read_to_string(Path::new(env!("CARGO_MANIFEST_DIR")).join("../docs/CLI.md"))
                .expect("docs/CLI.md");
        let start = doc
            .find("## Every command and its flags")
            .expect("docs/CLI.md has the command table");
        let section = &doc[start..];
        let end = section[3..].find("\n## ").map_or(section.len(), |e| e + 3);
        let mut rows = BTreeMap::new();
        for line in section[..end].lines() {
            let cells: Vec<&str> = line.trim().trim_matches('|').split('|').collect();
            let Some(cmd) = cells.first().map(|c| c.trim().trim_matches('`')) else {
                continue;
            };
            let mut words = cmd.split_whitespace();
            if words.next() != Some(self.name) {
                continue;
            }
            let path: Vec<String> = words.map(String::from).collect();
            let flags: BTreeSet<String> = cells
                .last()
                .unwrap()
                .split_whitespace()
                .map(|f| f.trim_matches('`'))
                .filter(|f| f.starts_with("--"))
                .map(String::from)
                .collect();
            assert!(
                rows.insert(path.clone(), flags).is_none(),
                "docs/CLI.md: two rows for {} {path:?}",
                self.name
            );
        }
        assert!(!rows.is_empty(), "docs/CLI.md has no row for {}", self.name);
        rows
    }
}

/// The subcommand names in a help text's `Commands:` section (without `help`).
pub fn subcommands(help: &str) -> Vec<String> {
    let Some(start) = help.find("\nCommands:\n") else {
        return Vec::new();
    };
    help[start + 11..]
        .lines()
        .take_while(|l| !l.trim().is_empty())
        .filter(|l| l.starts_with("  ") && !l.starts_with("      "))
        .filter_map(|l| l.split_whitespace().next())
        .filter(|n| *n != "help")
        .map(String::from)
        .collect()
}

/// The long flags of a help text's `Options:` lines, `--help` and `--version` left out.
pub fn flags(help: &str) -> BTreeSet<String> {
    help.lines()
        .filter(|l| {
            let indent = l.len() - l.trim_start().len();
            (1..=6).contains(&indent) && l.trim_start().starts_with('-')
        })
        .filter_map(|l| {
            l.split(|c: char| c.is_whitespace() || c == ',')
                .find(|w| w.starts_with("--"))
                .map(|w| w.split(['<', '=', '[']).next().unwrap().to_string())
        })
        .filter(|f| f != "--help" && f != "--version")
        .collect()
}

/// The option line of `flag` in a help text, with its description (the lines up to the next
/// option).
pub fn flag_text(help: &str, flag: &str) -> String {
    let lines: Vec<&str> = help.lines().collect();
    let is_option = |l: &str| {
        let indent = l.len() - l.trim_start().len();
        (1..=6).contains(&indent) && l.trim_start().starts_with('-')
    };
    let i = lines
        .iter()
        .position(|l| {
            is_option(l)
                && l.split(|c: char| c.is_whitespace() || c == ',')
                    .any(|w| w == flag || w.starts_with(&format!("{flag}=")))
        })
        .unwrap_or_else(|| panic!("no {flag} in\n{help}"));
    let mut text = lines[i].to_string();
    for l in &lines[i + 1..] {
        if is_option(l) || l.trim().is_empty() {
            break;
        }
        text.push(' ');
        text.push_str(l.trim());
    }
    text
}

/// Every leaf command's `--help` flags equal its row of docs/CLI.md, and the binary has no
/// leaf command without a row (nor a row without a command).
pub fn check_matches_docs(bin: &Bin) {
    let documented = bin.documented();
    let leaves: BTreeSet<Vec<String>> = bin.leaves().into_iter().collect();
    let rows: BTreeSet<Vec<String>> = documented.keys().cloned().collect();
    assert_eq!(
        leaves, rows,
        "{}: the subcommands of --help vs the rows of docs/CLI.md",
        bin.name
    );
    for (path, want) in &documented {
        let p: Vec<&str> = path.iter().map(String::as_str).collect();
        let got = flags(&bin.help(&p));
        assert_eq!(
            &got, want,
            "{} {path:?}: --help flags vs docs/CLI.md (only in --help: {:?}; only in the doc: {:?})",
            bin.name,
            got.difference(want).collect::<Vec<_>>(),
            want.difference(&got).collect::<Vec<_>>()
        );
    }
}

/// The shared concepts: where a command has the flag, it has docs/CLI.md's value name and
/// meaning; the old spellings are not shown.
pub fn check_shared_flags(bin: &Bin) {
    for path in bin.leaves() {
        let p: Vec<&str> = path.iter().map(String::as_str).collect();
        let help = bin.help(&p);
        let has = |f: &str| flags(&help).contains(f);
        let what = format!("{} {path:?}", bin.name);
        // `cop-train sweep --jobs N` is not threads but runs at once (docs/CLI.md, "Runs at
        // once"); everywhere else `--jobs` is an old spelling of `--threads`.
        let sweep = bin.name == "cop-train" && path == ["sweep"];
        for old in [
            "--comm-range",
            "--out-dir",
            "--output",
            "--jobs",
            "--nthreads",
        ] {
            if old == "--jobs" && sweep {
                continue;
            }
            assert!(!has(old), "{what}: shows the old spelling {old}");
        }
        assert!(
            !(has("--laydown") && has("--laydowns")),
            "{what}: both --laydown and --laydowns"
        );
        let value = |f: &str, names: &[&str]| {
            if has(f) {
                let t = flag_text(&help, f);
                assert!(
                    names.iter().any(|n| t.contains(&format!("{f} <{n}>"))),
                    "{what}: {f} should take {names:?}: {t}"
                );
            }
        };
        value("--model", &["FILE"]);
        value("--map", &["MAP"]);
        value("--laydown", &["NAME|FILE"]);
        value("--laydowns", &["NAME|FILE,...", "NAME|FILE"]);
        value("--range", &["CELLS"]);
        value("--seed", &["SEED"]);
        value("--threads", &["N"]);
        value("--episodes", &["N"]);
        value("--out", &["FILE", "DIR"]);
        value("--run", &["DIR"]);
        if has("--threads") {
            let t = flag_text(&help, "--threads");
            assert!(t.contains("0: all cores"), "{what}: --threads: {t}");
        }
        if has("--json") {
            assert!(
                !flag_text(&help, "--json").contains('<'),
                "{what}: --json takes no value"
            );
        }
    }
}

/// Every command's `--help` (the groups' and the top level's too) ends with an example, and
/// the top level states the exit statuses.
pub fn check_examples(bin: &Bin) {
    let mut all = bin.leaves();
    all.extend(bin.groups());
    for path in all {
        let p: Vec<&str> = path.iter().map(String::as_str).collect();
        let help = bin.help(&p);
        let at = help
            .find("\nExample:\n")
            .or_else(|| help.find("\nExamples:\n"))
            .unwrap_or_else(|| panic!("{} {path:?}: no example in --help", bin.name));
        let first = help[at..].lines().nth(2).unwrap_or("");
        assert!(
            first.trim_start().starts_with(bin.name),
            "{} {path:?}: the example should be a {} command line: {first:?}",
            bin.name,
            bin.name
        );
    }
    let top = bin.help(&[]);
    assert!(
        top.contains("Exit status: 0 success, 1 runtime failure, 2 usage error"),
        "{}: exit statuses in --help",
        bin.name
    );
}

/// An unknown flag on every leaf command: status 2, `<bin>: error: unexpected argument ...`
/// on stderr, nothing on stdout.
pub fn check_bad_flag(bin: &Bin) {
    for path in bin.leaves() {
        let mut args: Vec<&str> = path.iter().map(String::as_str).collect();
        args.push("--no-such-flag");
        let o = bin.run(&args);
        let err = String::from_utf8_lossy(&o.stderr);
        assert_eq!(o.status.code(), Some(2), "{} {args:?}: {err}", bin.name);
        assert!(
            err.starts_with(&format!(
                "{}: error: unexpected argument '--no-such-flag' found",
                bin.name
            )),
            "{} {args:?}: {err}",
            bin.name
        );
        assert_eq!(err.matches("error:").count(), 1, "{err}");
        assert!(o.stdout.is_empty(), "{} {args:?}", bin.name);
    }
    // No subcommand: the help, on stderr, status 2.
    let o = bin.run(&[]);
    assert_eq!(
        o.status.code(),
        Some(2),
        "{} without a subcommand",
        bin.name
    );
    assert!(String::from_utf8_lossy(&o.stderr).contains("Usage:"));
    // Help and version: stdout, status 0.
    let o = bin.run(&["--version"]);
    assert_eq!(o.status.code(), Some(0));
    assert!(String::from_utf8_lossy(&o.stdout).starts_with(&format!("{} ", bin.name)));
}

/// A usage error: status 2 and stderr starting with `<bin>: error: <message>`.
pub fn assert_usage_error(bin: &Bin, args: &[&str], message: &str) {
    let o = bin.run(args);
    let err = String::from_utf8_lossy(&o.stderr);
    assert_eq!(o.status.code(), Some(2), "{} {args:?}: {err}", bin.name);
    let want = format!("{}: error: {message}", bin.name);
    assert!(
        err.starts_with(&want),
        "{} {args:?}: {err:?}, want {want:?}",
        bin.name
    );
    assert_eq!(err.matches("error:").count(), 1, "{err}");
}

/// A runtime failure: status 1 and the error last on stderr, `<bin>: error: <message>`, with
/// no backtrace, no `Caused by:` and no cause twice; one line unless a cause's own text spans
/// lines (a TOML parse error shows the offending line). Returns the message after the prefix.
pub fn assert_runtime_error(bin: &Bin, args: &[&str]) -> String {
    let o = bin.run(args);
    let err = String::from_utf8_lossy(&o.stderr).into_owned();
    assert_eq!(o.status.code(), Some(1), "{} {args:?}: {err}", bin.name);
    let prefix = format!("{}: error: ", bin.name);
    assert_eq!(
        err.matches(&prefix).count(),
        1,
        "{} {args:?}: {err}",
        bin.name
    );
    assert!(err.ends_with('\n'), "{err}");
    let at = err
        .find(&format!("\n{prefix}"))
        .map(|i| i + 1)
        .or_else(|| err.starts_with(&prefix).then_some(0))
        .unwrap_or_else(|| {
            panic!(
                "{} {args:?}: no line starts with {prefix:?}: {err}",
                bin.name
            )
        });
    for bad in ["Caused by", "Stack backtrace", "Error: "] {
        assert!(!err.contains(bad), "{} {args:?}: {bad} in {err}", bin.name);
    }
    let msg = err[at + prefix.len()..].trim_end().to_string();
    let causes: Vec<&str> = msg.split(": ").collect();
    for (i, c) in causes.iter().enumerate() {
        assert!(
            !causes[i + 1..].contains(c),
            "{} {args:?}: {c:?} twice in {msg}",
            bin.name
        );
    }
    msg
}
