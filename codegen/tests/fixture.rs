//! The checked-in fixture: `tests/data/small.cop` (a random model of `common::small_spec`) and
//! `tests/data/small_model.rs`, the Rust source `cop-codegen rust` generates from it (included
//! and run by `tests/generated.rs`). Regenerate both with
//! `COP_BLESS=1 cargo test -p codegen --test fixture`.

mod common;

use std::path::PathBuf;

fn data(name: &str) -> PathBuf {
    PathBuf::from(env!("CARGO_MANIFEST_DIR"))
        .join("tests/data")
        .join(name)
}

#[test]
fn fixture_source_is_what_codegen_generates() {
    if std::env::var_os("COP_BLESS").is_some() {
        let (bytes, _) =
            runtime::testing::build_random_model(&common::small_spec(), common::SMALL_SEED);
        std::fs::write(data("small.cop"), &bytes).unwrap();
        let src = codegen::rust::generate(&bytes).unwrap();
        std::fs::write(data("small_model.rs"), src).unwrap();
    }
    let bytes = std::fs::read(data("small.cop")).unwrap();
    let model = runtime::model::Model::new_checked(&bytes).unwrap();
    assert_eq!(model.spec(), &common::small_spec());
    let want = std::fs::read_to_string(data("small_model.rs")).unwrap();
    let got = codegen::rust::generate(&bytes).unwrap();
    assert!(
        got == want,
        "tests/data/small_model.rs is stale: COP_BLESS=1 cargo test -p codegen --test fixture"
    );
}
