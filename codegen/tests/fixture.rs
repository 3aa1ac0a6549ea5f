//! The checked-in fixtures: `tests/data/small.cop` (a random `Int8V1` model of
//! `common::small_spec`) and `tests/data/small_model.rs`, the Rust source `cop-codegen rust`
//! generates from it; `tests/data/small_v2.cop` / `small_model_v2.rs` the same for the `Int8V2`
//! spec `common::small_spec_v2` (module `cop_model_v2`), and `small_v3.cop` /
//! `small_model_v3.rs` for the `Int8V3` spec `common::small_spec_v3` (module `cop_model_v3`).
//! All three are included and run by `tests/generated.rs`. Regenerate them with `COP_BLESS=1 cargo test -p codegen --test fixture`.

mod common;

use std::path::PathBuf;

fn data(name: &str) -> PathBuf {
    PathBuf::from(env!("CARGO_MANIFEST_DIR"))
        .join("tests/data")
        .join(name)
}

/// Checks (or with `COP_BLESS` rewrites) one fixture pair.
fn check_fixture(spec: runtime::spec::Spec, seed: u64, cop: &str, src: &str, module: &str) {
    let opts = codegen::rust::Options {
        module: module.to_string(),
        ..codegen::rust::Options::default()
    };
    if std::env::var_os("COP_BLESS").is_some() {
        let (bytes, _) = runtime::testing::build_random_model(&spec, seed);
        std::fs::write(data(cop), &bytes).unwrap();
        let generated = codegen::rust::generate_with(&bytes, &opts).unwrap();
        std::fs::write(data(src), generated).unwrap();
    }
    let bytes = std::fs::read(data(cop)).unwrap();
    let model = runtime::model::Model::new_checked(&bytes).unwrap();
    assert_eq!(model.spec(), &spec);
    let want = std::fs::read_to_string(data(src)).unwrap();
    let got = codegen::rust::generate_with(&bytes, &opts).unwrap();
    assert!(
        got == want,
        "tests/data/{src} is stale: COP_BLESS=1 cargo test -p codegen --test fixture"
    );
}

#[test]
fn fixture_source_is_what_codegen_generates() {
    check_fixture(
        common::small_spec(),
        common::SMALL_SEED,
        "small.cop",
        "small_model.rs",
        "cop_model",
    );
    check_fixture(
        common::small_spec_v2(),
        common::SMALL_V2_SEED,
        "small_v2.cop",
        "small_model_v2.rs",
        common::SMALL_V2_MODULE,
    );
    check_fixture(
        common::small_spec_v3(),
        common::SMALL_V3_SEED,
        "small_v3.cop",
        "small_model_v3.rs",
        common::SMALL_V3_MODULE,
    );
}
