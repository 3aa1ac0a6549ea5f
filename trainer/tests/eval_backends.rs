//! The fused and the tch networks evaluate a run alike (feature `torch`): on the shipped
//! model's run (trained by the tch learner) `evaluate_with` gives the same greedy episodes and,
//! to float rounding, the same COP MSE and hallucination counts with either backend; so does the
//! export's parameter path (the spec and float weights). Without the feature the fused path is
//! the only one (`backend_cli.rs`, `shipped_model.rs`).
#![cfg(feature = "torch")]

use std::path::Path;
use trainer::config::DeviceChoice;
use trainer::eval::{evaluate_with, EvalBackend};
use trainer::export::{load_run, spec_and_weights_fused};

fn run_dir() -> std::path::PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR")).join("../models/1o_10b_vs_1r")
}

#[test]
fn fused_and_tch_evaluations_of_a_run_agree() {
    let make = trainer::sim::factory("1o_10b_vs_1r", "test3").unwrap();
    let lays = [("test3".to_string(), make.as_ref())];
    let eval = |b| evaluate_with(&run_dir(), &lays, 16, 8, 20_000, b).unwrap();
    let (f, t) = (
        eval(EvalBackend::Fused),
        eval(EvalBackend::Tch(DeviceChoice::Cpu)),
    );
    assert_eq!(f[0].outcome, t[0].outcome);
    let (mf, mt) = (f[0].metric.unwrap(), t[0].metric.unwrap());
    assert!(
        (mf - mt).abs() <= 1e-5 * mt,
        "COP MSE fused {mf} vs tch {mt}"
    );
    let (hf, ht) = (
        f[0].hallucinations.as_ref().unwrap(),
        t[0].hallucinations.as_ref().unwrap(),
    );
    // Counts are of thresholds on float values (health > 0.1, distance < sight): a value at a
    // boundary may fall either way (measured: one of 14,406 present dead units moved between
    // within and beyond sight).
    let close = |a: f64, b: f64| (a - b).abs() <= 2.0 + 1e-3 * a.max(b);
    let (cf, ct) = (hf.counts, ht.counts);
    assert_eq!(cf.agent_steps, ct.agent_steps);
    assert!(
        close(cf.within_sight, ct.within_sight)
            && close(cf.beyond_sight, ct.beyond_sight)
            && close(cf.missed, ct.missed),
        "fused {cf:?} vs tch {ct:?}"
    );
    eprintln!(
        "16 episodes on test3: win rate {} both, COP MSE fused {mf} / tch {mt}, \
         hallucinations fused {cf:?} / tch {ct:?}",
        f[0].outcome.win_rate
    );
}

#[test]
fn fused_and_tch_export_the_same_weights() {
    let run = load_run(&run_dir()).unwrap();
    let (spec, w) = spec_and_weights_fused(&run.fused, &run.params, run.map, &run.cfg).unwrap();
    assert_eq!(w.layers, run.weights.layers);
    assert_eq!(spec.msg_clip, run.spec.msg_clip, "softplus of the clips");
    assert_eq!(spec, run.spec);
}
