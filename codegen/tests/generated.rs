//! Generated Rust source: compiles warning-free (this file denies warnings and includes the
//! fixture's generated source), is bit-identical to the parsed file, and its agents produce
//! the same outputs as agents over the parsed model. Also determinism and rustfmt.
#![deny(warnings)]

mod common;

use runtime::model::Model;
use runtime::spec::{spec_1o_10b, ActPoint, Layer, MsgBits};
use runtime::testing::build_random_model;

include!("data/small_model.rs");
include!("data/small_model_v2.rs");
include!("data/small_model_v3.rs");

const SMALL_COP: &[u8] = include_bytes!("data/small.cop");
const SMALL_V2_COP: &[u8] = include_bytes!("data/small_v2.cop");
const SMALL_V3_COP: &[u8] = include_bytes!("data/small_v3.cop");

/// Every tensor view and activation point of a static model equals the parsed file's.
fn assert_views_equal(st: &Model<'_>, parsed: &Model<'_>) {
    assert_eq!(st.spec(), parsed.spec());
    for l in Layer::ALL {
        let (a, b) = (st.layer(l), parsed.layer(l));
        assert_eq!((a.rows, a.cols), (b.rows, b.cols), "{l:?} dims");
        assert_eq!(a.weight, b.weight, "{l:?} weight");
        assert_eq!(a.weight_f32, b.weight_f32, "{l:?} f32 weight");
        assert_eq!(a.bias, b.bias, "{l:?} bias");
        assert_eq!(a.multiplier, b.multiplier, "{l:?} multiplier");
        assert_eq!(a.shift, b.shift, "{l:?} shift");
        assert_eq!(a.scale, b.scale, "{l:?} scale");
    }
    for p in ActPoint::ALL {
        let (a, b) = (st.act(p), parsed.act(p));
        assert_eq!(a.scale.to_bits(), b.scale.to_bits(), "{p:?}");
        assert_eq!(a.zero_point, b.zero_point, "{p:?}");
    }
}

#[test]
fn static_model_equals_parsed_file_bit_for_bit() {
    let parsed = Model::new_checked(SMALL_COP).unwrap();
    assert_views_equal(&cop_model::MODEL, &parsed);
    let parsed_v2 = Model::new_checked(SMALL_V2_COP).unwrap();
    assert_views_equal(&cop_model_v2::MODEL, &parsed_v2);
    // The Int8V2 fixture's last Q layer is f32: its weights are in `weight_f32`.
    let q2 = cop_model_v2::MODEL.layer(Layer::Q2);
    assert!(q2.weight.is_empty());
    assert_eq!(q2.weight_f32.len(), 4 * q2.rows * q2.cols);
    assert_eq!(cop_model_v2::TENSOR_BYTES, parsed_v2.tensor_bytes());
    assert_eq!(cop_model::TENSOR_BYTES, parsed.tensor_bytes());
    assert_eq!(cop_model::MODEL_FILE_BYTES, SMALL_COP.len());
    assert_eq!(cop_model::OBS_DIM, parsed.spec().obs_dim as usize);
    assert_eq!(cop_model::LOP_ENC1_WEIGHT.len(), 8 * 13);
    assert_eq!(cop_model::GRU_IH_ROWS, 3 * 8);
}

/// The swarm checks of one checked-in fixture (`$m`: its generated module, `$cop`: its file
/// bytes): static model views equal the parsed ones, and over 4 seeds x 25 steps the default
/// and the sized generated agents match agents over the parsed file. Returns the model's
/// scratch sizes, which the module's `SCRATCH_*` constants must equal.
macro_rules! fixture_swarms {
    ($m:ident, $cop:expr, $what:expr) => {{
        let parsed = Model::new_checked($cop).unwrap();
        assert_views_equal(&$m::MODEL, &parsed);
        for seed in 0..4 {
            let a = common::swarm(&parsed, seed, 25);
            let b = common::swarm(&$m::MODEL, seed, 25);
            assert_eq!(a.len(), 3 * 25);
            assert_eq!(a, b, "{} seed {seed}", $what);
            let c = common::swarm_sized::<
                { $m::SCRATCH_F32 },
                { $m::SCRATCH_I8 },
                { $m::SCRATCH_I16 },
            >(&$m::MODEL, seed, 25);
            assert_eq!(a, c, "{} seed {seed}, CopAgent", $what);
        }
        let need = runtime::agent::ScratchSizes::of(parsed.spec());
        assert_eq!(
            ($m::SCRATCH_F32, $m::SCRATCH_I8, $m::SCRATCH_I16),
            (need.f32s, need.i8s, need.i16s)
        );
        need
    }};
}

#[test]
fn static_agents_match_parsed_agents() {
    // Per fixture: the generated agents (default and sized to the model) play the same swarm
    // steps as agents over the parsed file, and the emitted scratch sizes are the model's.
    let v1 = fixture_swarms!(cop_model, SMALL_COP, "Int8V1");
    let v2 = fixture_swarms!(cop_model_v2, SMALL_V2_COP, "Int8V2");
    let v3 = fixture_swarms!(cop_model_v3, SMALL_V3_COP, "Int8V3");
    // Int8V2 uses the i16 arena; Int8V3 moves the LOP buffers there from the i8 one.
    assert_eq!(v1.i16s, 0);
    assert!(v2.i16s > 0);
    assert!(v3.i16s > v2.i16s && v3.i8s < v2.i8s);
    assert!(
        core::mem::size_of::<cop_model::CopAgent<'static>>()
            < core::mem::size_of::<runtime::agent::Agent<'static, 'static>>()
    );
}

#[test]
fn generation_is_deterministic() {
    for (spec, seed) in [
        (common::small_spec(), 1),
        (spec_1o_10b(8, MsgBits::Eight, 1.0), 2),
        (spec_1o_10b(16, MsgBits::Four, 1.5), 3),
    ] {
        let (bytes, _) = build_random_model(&spec, seed);
        let a = codegen::rust::generate(&bytes).unwrap();
        let b = codegen::rust::generate(&bytes).unwrap();
        assert!(a == b, "Rust source differs between two runs");
        let c1 = codegen::c::generate(&bytes).unwrap();
        let c2 = codegen::c::generate(&bytes).unwrap();
        assert!(c1 == c2, "C headers differ between two runs");
        // Another model gives another source (the hash is in it).
        let (other, _) = build_random_model(&spec, seed + 100);
        assert_ne!(codegen::rust::generate(&other).unwrap(), a);
    }
}

#[test]
fn generated_source_is_rustfmt_clean() {
    let (bytes, _) = build_random_model(&spec_1o_10b(8, MsgBits::Eight, 1.0), 5);
    let src = codegen::rust::generate(&bytes).unwrap();
    let dir = tempfile::tempdir().unwrap();
    let path = dir.path().join("model.rs");
    std::fs::write(&path, &src).unwrap();
    let out = match std::process::Command::new("rustfmt")
        .args(["--edition", "2021", "--check"])
        .arg(&path)
        .output()
    {
        Ok(out) => out,
        Err(e) => {
            eprintln!("SKIPPED: rustfmt not runnable ({e})");
            return;
        }
    };
    assert!(
        out.status.success(),
        "rustfmt --check failed:\n{}",
        String::from_utf8_lossy(&out.stdout)
    );
    // The fixtures too.
    for fixture in [
        concat!(env!("CARGO_MANIFEST_DIR"), "/tests/data/small_model.rs"),
        concat!(env!("CARGO_MANIFEST_DIR"), "/tests/data/small_model_v2.rs"),
    ] {
        let st = std::process::Command::new("rustfmt")
            .args(["--edition", "2021", "--check", fixture])
            .status()
            .unwrap();
        assert!(st.success(), "{fixture}");
    }
}

#[test]
fn header_names_hash_and_spec() {
    let src = codegen::rust::generate(SMALL_COP).unwrap();
    let head: String = src.lines().take(8).collect::<Vec<_>>().join("\n");
    assert!(head.contains(cop_model::MODEL_SHA256), "{head}");
    assert!(head.contains("map `small_fixture`"), "{head}");
    assert!(head.contains("obs 13"), "{head}");
}
