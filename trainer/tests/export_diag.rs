//! Diagnostics of a real run's export (ignored unless `COP_DIAG_RUN` names a run directory):
//! calibration ranges per activation point and parity under min/max vs trimmed ranges.

use firmware_sim::laydown::Laydown;
use std::sync::Arc;
use trainer::export::{build_model, calibrate_in_world, load_run, parity_in_world, seeds};

#[test]
#[ignore = "needs COP_DIAG_RUN=<run dir>"]
fn diagnose_run_export() {
    let dir = std::env::var("COP_DIAG_RUN").expect("COP_DIAG_RUN");
    let run = load_run(std::path::Path::new(&dir)).unwrap();
    let lay = Arc::new(Laydown::resolve(run.map, &run.cfg.laydown).unwrap());
    let r = run.cfg.cop.comm_range;
    let cal = calibrate_in_world(
        &run.spec,
        &run.weights,
        run.map,
        lay.clone(),
        r,
        &seeds(7, "export-calibration", 32),
    )
    .unwrap();
    eprintln!("ranges {:?}", cal.ranges);
    let s = seeds(7, "export-parity", 20);
    for shrink in [1.0f32] {
        let mut c = cal.clone();
        for (i, rg) in c.ranges.iter_mut().enumerate() {
            if i != 0 {
                rg.0 *= shrink;
                rg.1 *= shrink;
            }
        }
        let bytes = build_model(&run.spec, &run.weights, &c).unwrap();
        let p =
            parity_in_world(&run.spec, &run.weights, &bytes, run.map, lay.clone(), r, &s).unwrap();
        eprintln!(
            "shrink {shrink}: parity {:.4} of {} steps, mean |dQ| {:.5}; decisive {:.4} of {}",
            p.share(),
            p.steps,
            p.mean_abs_q_err,
            p.decisive_share(),
            p.decisive_steps
        );
    }
}
