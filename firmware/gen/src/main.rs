//! `fw-gen`: writes the data files the firmware images embed and check (see
//! `fw_common::data` for the byte layouts):
//!
//! - `dot.bin`: random int8 vector pairs (every length 0..=40, then random lengths up to 130,
//!   full range including -128, some all-extreme cases) with `dot_i8_portable` results;
//! - `bench.bin`: 64x64 int8 weights and a 64-element input for the kernel benchmark.
//!
//! Usage: `fw-gen OUT_DIR [SEED]`. Every random draw comes from `ChaCha8Rng` seeded with
//! `SEED` (default [`DEFAULT_SEED`]).

use std::path::{Path, PathBuf};

use anyhow::{bail, Context, Result};
use fw_common::data::DOT_MAGIC;
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;
use runtime::arch::dot_i8_portable;

/// Seed used when none is given on the command line.
const DEFAULT_SEED: u64 = 0xC0_FFEE;

/// Number of random-length dot cases after the exhaustive short lengths.
const RANDOM_DOT_CASES: usize = 160;

fn main() -> Result<()> {
    let mut args = std::env::args().skip(1);
    let Some(out) = args.next() else {
        bail!("usage: fw-gen OUT_DIR [SEED]");
    };
    let seed = match args.next() {
        Some(s) => s.parse().context("SEED must be an integer")?,
        None => DEFAULT_SEED,
    };
    let out = PathBuf::from(out);
    std::fs::create_dir_all(&out).with_context(|| format!("creating {}", out.display()))?;
    let mut rng = ChaCha8Rng::seed_from_u64(seed);
    write(&out.join("dot.bin"), &dot_file(&mut rng))?;
    write(
        &out.join("bench.bin"),
        &random_i8_bytes(&mut rng, 64 * 64 + 64),
    )?;
    println!("fw-gen: wrote {} (seed {seed})", out.display());
    Ok(())
}

fn write(path: &Path, bytes: &[u8]) -> Result<()> {
    std::fs::write(path, bytes).with_context(|| format!("writing {}", path.display()))
}

fn random_i8_bytes(rng: &mut ChaCha8Rng, n: usize) -> Vec<u8> {
    (0..n).map(|_| rng.random::<u8>()).collect()
}

/// The `dot.bin` file: lengths 0..=40 in order, then [`RANDOM_DOT_CASES`] random lengths in
/// 0..=130; every 16th random case uses only the extreme values -128 and 127.
fn dot_file(rng: &mut ChaCha8Rng) -> Vec<u8> {
    let lengths: Vec<usize> = (0..=40)
        .chain((0..RANDOM_DOT_CASES).map(|_| rng.random_range(0..=130)))
        .collect();
    let mut f = Vec::new();
    f.extend_from_slice(&DOT_MAGIC);
    f.extend_from_slice(&(lengths.len() as u32).to_le_bytes());
    for (k, &len) in lengths.iter().enumerate() {
        let extreme = k % 16 == 15;
        let mut draw = |rng: &mut ChaCha8Rng| -> Vec<i8> {
            (0..len)
                .map(|_| {
                    if extreme {
                        if rng.random::<bool>() {
                            -128
                        } else {
                            127
                        }
                    } else {
                        rng.random::<i8>()
                    }
                })
                .collect()
        };
        let a = draw(rng);
        let b = draw(rng);
        f.extend_from_slice(&(len as u16).to_le_bytes());
        f.extend(a.iter().map(|&v| v as u8));
        f.extend(b.iter().map(|&v| v as u8));
        f.extend_from_slice(&dot_i8_portable(&a, &b).to_le_bytes());
    }
    f
}
