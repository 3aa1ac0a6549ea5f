//! The shipped models `models/<map>.cop` against the float networks they were exported from
//! (`models/<map>/checkpoint`): `cop-train export`'s defaults (with the shipped export's 100
//! parity episodes and the file's scheme) reproduce each file byte for byte, and on recorded world episodes the
//! quantized runtime agents pick the float agents' greedy action as often as each model's
//! README measured (issue 4's 97% target on 1o_10b_vs_1r; the near-tied steps of the other
//! maps keep theirs at 95.67% and 91.15%, with all of their decisive steps agreeing).

use std::path::Path;
use trainer::export::{export_run, ExportOptions, ExportReport};

fn reexport(map: &str) -> ExportReport {
    let root = Path::new(env!("CARGO_MANIFEST_DIR")).join("..");
    let run = root.join("models").join(map);
    let shipped = std::fs::read(root.join(format!("models/{map}.cop"))).unwrap();
    let dir = tempfile::tempdir().unwrap();
    let out = dir.path().join("m.cop");
    // The options of the shipped export (models/<map>/README.md): the defaults, 100 parity
    // episodes, and the file's own quantization scheme (`--scheme`).
    let scheme = runtime::model::Model::new_checked(&shipped)
        .expect("the shipped model file validates")
        .spec()
        .quant;
    let opts = ExportOptions {
        parity_episodes: 100,
        scheme,
        ..ExportOptions::default()
    };
    let r = export_run(&run, &out, &opts).unwrap();
    let bytes = std::fs::read(&out).unwrap();
    assert!(
        bytes == shipped,
        "{map}: re-export differs from the shipped model file"
    );
    eprintln!(
        "{map} shipped model parity: {:.4} of {} alive-agent steps ({} episodes), decisive {:.4} of {}, mean |dQ| {:.5}",
        r.parity.share(),
        r.parity.steps,
        r.parity.episodes,
        r.parity.decisive_share(),
        r.parity.decisive_steps,
        r.parity.mean_abs_q_err
    );
    assert_eq!(r.parity.episodes, 100);
    r
}

#[test]
fn shipped_model_is_reproducible_and_meets_the_parity_target() {
    let r = reexport("1o_10b_vs_1r");
    assert!(r.parity.steps > 10_000);
    assert!(r.parity.share() >= 0.97, "agreement {}", r.parity.share());
}

/// A model whose steps are mostly near-ties: agreement over all steps at least `share`, and at
/// least 99% on the (at least `decisive`) steps where the best action leads by 0.05.
fn check_near_tied(map: &str, share: f64, decisive: u64) {
    let r = reexport(map);
    assert!(r.parity.steps > 10_000);
    assert!(r.parity.share() >= share, "agreement {}", r.parity.share());
    assert!(r.parity.decisive_steps >= decisive);
    assert!(
        r.parity.decisive_share() >= 0.99,
        "decisive agreement {}",
        r.parity.decisive_share()
    );
}

#[test]
fn shipped_1o_2r_vs_4r_model_is_reproducible_and_agrees_on_decisive_steps() {
    // models/1o_2r_vs_4r/export.log: 95.67% of 10,299 steps, all of the 7 decisive ones (the
    // rest are near-ties, mean |dQ| 0.0013).
    check_near_tied("1o_2r_vs_4r", 0.95, 5);
}

#[test]
fn shipped_3s_vs_5z_model_is_reproducible_and_agrees_on_decisive_steps() {
    // models/3s_vs_5z/export.log: 91.15% of 43,134 steps, all of the 2,212 decisive ones (the
    // rest are near-ties, mean |dQ| 0.0034).
    check_near_tied("3s_vs_5z", 0.91, 2_000);
}
