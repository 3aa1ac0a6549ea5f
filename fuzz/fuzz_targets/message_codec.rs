//! Message decode and encode with any clip table (any f32 bit pattern, NaN and 1.9e38
//! included): never a panic; for clips a spec accepts, finite values within the clip. The same
//! body runs in CI as `runtime/tests/fuzz_paths.rs`.
#![no_main]
use libfuzzer_sys::fuzz_target;

fuzz_target!(|data: &[u8]| {
    let _ = runtime::testing::fuzz::check_codec(data);
});
