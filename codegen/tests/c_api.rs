//! The C path end to end: `cop-codegen c` headers + the `cop-capi` staticlib (built here for
//! the host from `firmware/`) + `tests/c/main.c`, compiled and linked with the system C
//! compiler (`cc`, C11, `-Wall -Wextra -Werror`), must print exactly what the Rust runtime
//! computes on the same inputs, over both the header's static tensors and the model file.
//! Skipped (with a message) when there is no C compiler.

use std::fmt::Write as _;
use std::path::{Path, PathBuf};
use std::process::Command;

use runtime::agent::{Agent, Payload, Received};
use runtime::model::Model;
use runtime::spec::{spec_1o_10b, MsgBits};

const STEPS: usize = 12;
const SEED: u64 = 4242;

struct Lcg(u64);

impl Lcg {
    fn u32(&mut self) -> u32 {
        self.0 = self
            .0
            .wrapping_mul(6364136223846793005)
            .wrapping_add(1442695040888963407);
        (self.0 >> 32) as u32
    }
    fn f32(&mut self) -> f32 {
        (self.u32() >> 8) as f32 * (1.0 / 16777216.0) * 2.0 - 1.0
    }
}

/// What main.c prints for one model, computed with the Rust runtime.
fn rust_lines(model: &Model<'_>, which: u32) -> String {
    let spec = model.spec();
    let (n, o, a, b) = (
        spec.n_agents as usize,
        spec.obs_dim as usize,
        spec.n_actions as usize,
        spec.msg_bytes as usize,
    );
    let mut rng = Lcg(SEED);
    let mut agents: Vec<Agent<'_, '_>> = (0..n)
        .map(|i| {
            let s0: Vec<f32> = (0..spec.ego_dim).map(|_| rng.f32()).collect();
            Agent::new(model, i, &s0).unwrap()
        })
        .collect();
    let mut last = vec![vec![0u8; b]; n];
    let mut out = String::new();
    for t in 0..STEPS {
        let mut next = last.clone();
        for (i, agent) in agents.iter_mut().enumerate() {
            let obs: Vec<f32> = (0..o)
                .map(|_| {
                    if rng.u32().is_multiple_of(4) {
                        0.0
                    } else {
                        rng.f32()
                    }
                })
                .collect();
            let avail: Vec<bool> = (0..a)
                .map(|k| k == 0 || !rng.u32().is_multiple_of(3))
                .collect();
            let mut inbox = Vec::new();
            for (j, payload) in last.iter().enumerate() {
                if j == i || t == 0 || rng.u32().is_multiple_of(5) {
                    continue;
                }
                inbox.push(Received {
                    sender: j as u8,
                    age: 1,
                    payload: Payload::from_slice(payload).unwrap(),
                });
            }
            let st = agent.step(&obs, &avail, &inbox).unwrap();
            let _ = write!(out, "{which} {t} {i} {} ", st.action);
            for byte in &st.payload {
                let _ = write!(out, "{byte:02x}");
            }
            for q in agent.q_values() {
                let _ = write!(out, " {:08x}", q.to_bits());
            }
            out.push('\n');
            next[i] = st.payload.to_vec();
        }
        last = next;
    }
    out
}

fn staticlib() -> PathBuf {
    let root = Path::new(env!("CARGO_MANIFEST_DIR")).join("..");
    let target = Path::new(env!("CARGO_TARGET_TMPDIR")).join("capi-host");
    let cargo = std::env::var("CARGO").unwrap_or_else(|_| "cargo".into());
    let st = Command::new(cargo)
        .args(["build", "--quiet", "-p", "cop-capi", "--manifest-path"])
        .arg(root.join("firmware/Cargo.toml"))
        .env("CARGO_TARGET_DIR", &target)
        .status()
        .unwrap();
    assert!(st.success(), "building the cop-capi staticlib failed");
    target.join("debug/libcop_capi.a")
}

#[test]
fn c_program_matches_rust_runtime() {
    if Command::new("cc").arg("--version").output().is_err() {
        eprintln!("SKIPPED: no C compiler (cc)");
        return;
    }
    let lib = staticlib();
    let (big, _) = runtime::testing::build_random_model(&spec_1o_10b(8, MsgBits::Eight, 1.0), 77);
    let small = include_bytes!("data/small.cop").to_vec();
    for (name, bytes) in [("small", small), ("1o_10b", big)] {
        let dir = tempfile::tempdir().unwrap();
        let d = dir.path();
        for (file, text) in codegen::c::generate(&bytes).unwrap() {
            std::fs::write(d.join(file), text).unwrap();
        }
        let model_path = d.join("model.cop");
        std::fs::write(&model_path, &bytes).unwrap();
        let exe = d.join("cop_check");
        let out = Command::new("cc")
            .args(["-std=c11", "-O1", "-Wall", "-Wextra", "-Werror", "-o"])
            .arg(&exe)
            .arg(Path::new(env!("CARGO_MANIFEST_DIR")).join("tests/c/main.c"))
            .arg("-I")
            .arg(d)
            .arg(&lib)
            .args(["-lpthread", "-ldl", "-lm"])
            .output()
            .unwrap();
        assert!(
            out.status.success(),
            "{name}: cc failed:\n{}",
            String::from_utf8_lossy(&out.stderr)
        );
        let run = Command::new(&exe)
            .arg(&model_path)
            .arg(SEED.to_string())
            .arg(STEPS.to_string())
            .output()
            .unwrap();
        assert!(
            run.status.success(),
            "{name}: C program failed ({:?}): {}",
            run.status,
            String::from_utf8_lossy(&run.stderr)
        );
        let stdout = String::from_utf8(run.stdout).unwrap();
        let model = Model::new_checked(&bytes).unwrap();
        let want = format!(
            "{}{}corrupt -2 CRC-32 mismatch",
            rust_lines(&model, 0),
            rust_lines(&model, 1)
        );
        let n = model.spec().n_agents as usize * STEPS * 2;
        assert_eq!(stdout.lines().count(), n + 2, "{name}");
        assert!(
            stdout.starts_with(&want),
            "{name}: C output differs from Rust:\n{stdout}"
        );
        assert!(stdout.ends_with("uninit 0\n"), "{name}");
    }
}
