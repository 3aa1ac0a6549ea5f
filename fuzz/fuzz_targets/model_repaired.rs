//! Arbitrary bytes with the header and CRC-32 repaired, so they reach the spec, table and value
//! checks; a model that validates then runs `Agent::new` and a few steps with NaN/Inf
//! observations and 0..=32-byte messages from any sender (bytes after `file_len` drive them).
//! Seed the corpus with model files, e.g. `codegen/tests/data/small.cop`; valid models pass
//! the repair unchanged. The same body runs in CI as `runtime/tests/fuzz_paths.rs`.
#![no_main]
use libfuzzer_sys::fuzz_target;

fuzz_target!(|data: &[u8]| {
    let _ = runtime::testing::fuzz::repair_and_run(data);
});
