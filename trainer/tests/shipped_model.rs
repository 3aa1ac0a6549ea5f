//! The shipped model `models/1o_10b_vs_1r.cop` against the float network it was exported from
//! (`models/1o_10b_vs_1r/checkpoint`): `cop-train export`'s defaults reproduce the file byte for
//! byte, and on recorded world episodes the quantized runtime agents pick the float agents'
//! greedy action in at least 97% of alive-agent steps (issue 4's parity target).

use std::path::Path;
use trainer::export::{export_run, ExportOptions};

#[test]
fn shipped_model_is_reproducible_and_meets_the_parity_target() {
    let root = Path::new(env!("CARGO_MANIFEST_DIR")).join("..");
    let run = root.join("models/1o_10b_vs_1r");
    let shipped = std::fs::read(root.join("models/1o_10b_vs_1r.cop")).unwrap();
    let dir = tempfile::tempdir().unwrap();
    let out = dir.path().join("m.cop");
    // The options of the shipped export (models/1o_10b_vs_1r/README.md).
    let opts = ExportOptions {
        parity_episodes: 100,
        ..ExportOptions::default()
    };
    let r = export_run(&run, &out, &opts).unwrap();
    let bytes = std::fs::read(&out).unwrap();
    assert!(
        bytes == shipped,
        "re-export differs from the shipped model file"
    );
    eprintln!(
        "shipped model parity: {:.4} of {} alive-agent steps ({} episodes), decisive {:.4} of {}, mean |dQ| {:.5}",
        r.parity.share(),
        r.parity.steps,
        r.parity.episodes,
        r.parity.decisive_share(),
        r.parity.decisive_steps,
        r.parity.mean_abs_q_err
    );
    assert_eq!(r.parity.episodes, 100);
    assert!(r.parity.steps > 10_000);
    assert!(r.parity.share() >= 0.97, "agreement {}", r.parity.share());
}
