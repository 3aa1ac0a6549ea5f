//! Export round trip: the tch COP network and the runtime's float reference
//! (`runtime::host::FloatAgent`) built from the exported weights compute the same Q values
//! (within 1e-4), actions and message bytes, step by step through world episodes; the spec
//! built from the world's layout matches the runtime's hand-written 1o_10b table; the written
//! file parses and the quantized agents agree with the float ones.

use firmware_sim::laydown::Laydown;
use firmware_sim::world::MapId;
use runtime::codec;
use runtime::spec::{spec_1o_10b, MsgBits};
use std::sync::Arc;
use tch::{Device, Kind, Tensor};
use trainer::config::TrainConfig;
use trainer::export::{
    build_model, calibrate_in_world, parity_in_world, seeds, spec_and_weights, win_rate,
    world_dims, world_inputs, FloatTeam, Harness, Msgs, QuantTeam, TchTeam, Team,
};
use trainer::learner::Nets;
use trainer::methods::cop::cop_spec;

fn cfg(bytes: u8, bits: u32) -> TrainConfig {
    let mut c = TrainConfig {
        method: "cop".into(),
        map: "1o_10b_vs_1r".into(),
        ..TrainConfig::default()
    };
    c.cop.message_bytes = bytes;
    c.cop.message_bits = bits;
    c.cop.clip_init = 0.6;
    c
}

/// Serializes seeding and initialisation on torch's global generator: the tests of this file
/// run in parallel and each seeds it, so unguarded they would draw each other's weights.
static TORCH_RNG: std::sync::Mutex<()> = std::sync::Mutex::new(());

fn nets(c: &TrainConfig, seed: i64) -> Nets {
    let _g = TORCH_RNG.lock().unwrap_or_else(|e| e.into_inner());
    tch::manual_seed(seed);
    Nets::new(&world_dims(MapId::O1B10VsR1), c, Device::Cpu).unwrap()
}

fn laydown() -> Arc<Laydown> {
    Arc::new(Laydown::resolve(MapId::O1B10VsR1, "train").unwrap())
}

#[test]
fn world_layout_spec_equals_the_runtime_table() {
    let s = cop_spec(MapId::O1B10VsR1, &cfg(8, 8)).unwrap();
    let r = spec_1o_10b(8, MsgBits::Eight, 0.6);
    assert_eq!(s.obs_layout, r.obs_layout);
    assert_eq!(s.merge, r.merge);
    assert_eq!(s.weight_bytes(), 63_296);
    assert_eq!(s, r);
}

#[test]
fn tch_forward_equals_the_float_reference() {
    for (bytes, bits, heads) in [(8u8, 8u32, 1i64), (16, 4, 4)] {
        let c = cfg(bytes, bits);
        let nets = nets(&c, 21);
        let (spec, w) = spec_and_weights(&nets, MapId::O1B10VsR1, &c).unwrap();
        assert_eq!(spec.heads as i64, heads);
        let mut h = Harness::new(
            MapId::O1B10VsR1,
            laydown(),
            c.cop.comm_range,
            spec.msg_bytes as usize,
        )
        .unwrap();
        let (mut steps, mut max_err) = (0usize, 0.0f32);
        let (mut flips, mut elems) = (0usize, 0usize);
        for seed in seeds(3, "roundtrip", 3) {
            h.reset(seed).unwrap();
            let mut ft = FloatTeam::new(&spec, &w, false);
            ft.reset(h.world()).unwrap();
            let n = h.world().n_agents();
            let s0: Vec<f32> = (0..n).flat_map(|i| h.world().ego_s0(i).to_vec()).collect();
            let mut carry = tch::no_grad(|| {
                nets.method
                    .initial_carry(&Tensor::from_slice(&s0).reshape([1, n as i64, 71]))
            });
            let mut radio = h.radio().unwrap();
            let mut inbox: Vec<Msgs> = vec![Vec::new(); n];
            let mut last = vec![None; n];
            for t in 0..h.limit() {
                let inp = world_inputs(h.world(), t, &last);
                let out = tch::no_grad(|| nets.method.step(&inp, &carry));
                let q = Vec::<f32>::try_from(out.q.flatten(0, -1)).unwrap();
                // The message the tch network sent, as the runtime's payload bytes.
                let sent = Vec::<f32>::try_from(out.carry[1].flatten(0, -1)).unwrap();
                carry = out.carry;
                let (fa, fp) = ft.act(h.world(), t, &inbox).unwrap();
                let m = spec.msg_elems();
                let mut all_dec = Vec::with_capacity(n * m);
                for i in 0..n {
                    for a in 0..7 {
                        max_err = max_err.max((q[i * 7 + a] - ft.last_q[i][a]).abs());
                    }
                    let mut dec = vec![0f32; m];
                    codec::decode(&fp[i], &spec.msg_clip, spec.msg_bits, &mut dec).unwrap();
                    for (k, (&a, &b)) in sent[i * m..(i + 1) * m].iter().zip(&dec).enumerate() {
                        if a != b {
                            // A raw value within float rounding of a code boundary may round
                            // either way in the two implementations: at most one code apart,
                            // and rare.
                            let step = 2.0 * spec.msg_clip[k] / spec.msg_bits.max_code() as f32;
                            assert!(
                                ((a - b).abs() - step).abs() < 1e-5,
                                "message of agent {i} at step {t}, element {k}: {a} vs {b}"
                            );
                            flips += 1;
                        }
                    }
                    all_dec.extend_from_slice(&dec);
                    elems += m;
                }
                // Both teams go on with the float team's payloads (what the radio carries).
                carry[1] = Tensor::from_slice(&all_dec).reshape([1, n as i64, m as i64]);
                let actions: Vec<usize> = (0..n)
                    .map(|i| {
                        let mut avail = vec![false; 7];
                        h.world().avail_actions_into(i, &mut avail);
                        trainer::runner::greedy_action(&q[i * 7..(i + 1) * 7], &avail).unwrap()
                    })
                    .collect();
                assert_eq!(actions, fa, "step {t}");
                steps += 1;
                // Deliver the float agents' payloads (equal to the tch ones, checked above).
                let (pos, alive) = h.positions();
                let outgoing: Vec<Option<&[u8]>> = fp
                    .iter()
                    .zip(&alive)
                    .map(|(p, &a)| a.then_some(p.as_slice()))
                    .collect();
                radio.step(t as u32, &pos, &alive, &outgoing).unwrap();
                inbox = (0..n)
                    .map(|i| {
                        radio
                            .inbox(i)
                            .map(|d| (d.sender, d.payload.to_vec()))
                            .collect()
                    })
                    .collect();
                last = actions.iter().map(|&a| Some(a)).collect();
                if h.step(&actions).terminated {
                    break;
                }
            }
        }
        assert!(steps > 20);
        assert!(
            flips * 1000 <= elems,
            "B={bytes} bits={bits}: {flips} of {elems} message elements one code apart"
        );
        assert!(
            max_err < 1e-4,
            "B={bytes} bits={bits}: max |q_tch - q_float| = {max_err}"
        );
        eprintln!(
            "B={bytes} bits={bits}: {steps} steps, max |q_tch - q_float| = {max_err:e}, \
             {flips} of {elems} message elements one code apart"
        );
    }
}

#[test]
fn exported_model_parses_and_agrees_with_the_float_model() {
    let c = cfg(8, 8);
    let nets = nets(&c, 22);
    let (spec, w) = spec_and_weights(&nets, MapId::O1B10VsR1, &c).unwrap();
    let lay = laydown();
    let cal = calibrate_in_world(
        &spec,
        &w,
        MapId::O1B10VsR1,
        lay.clone(),
        c.cop.comm_range,
        &seeds(1, "cal", 16),
    )
    .unwrap();
    let bytes = build_model(&spec, &w, &cal).unwrap();
    let model = runtime::model::Model::new_checked(&bytes).unwrap();
    assert_eq!(model.spec(), &spec);
    let p = parity_in_world(
        &spec,
        &w,
        &bytes,
        MapId::O1B10VsR1,
        lay.clone(),
        c.cop.comm_range,
        &seeds(2, "par", 8),
    )
    .unwrap();
    eprintln!(
        "untrained model parity: {:.4} of {} steps, mean |dQ| {:.5}",
        p.share(),
        p.steps,
        p.mean_abs_q_err
    );
    // An untrained network has near-tied Q values, so this bound is looser than the 97% a
    // trained model is held to (reported by `cop-train export`).
    assert!(p.share() >= 0.9, "agreement {}", p.share());
    // Win rates of the tch float model and the exported model on the same episodes.
    let s = seeds(3, "wr", 16);
    let (wq, _) = win_rate(
        MapId::O1B10VsR1,
        lay.clone(),
        c.cop.comm_range,
        8,
        &s,
        || Box::new(QuantTeam::new(&model)),
    )
    .unwrap();
    let mut h = Harness::new(MapId::O1B10VsR1, lay, c.cop.comm_range, 8).unwrap();
    let mut wf = 0.0;
    for &sd in &s {
        let mut team = TchTeam::new(nets.method.as_ref());
        wf += f64::from(u8::from(
            trainer::export::run_episode(&mut h, &mut team as &mut dyn Team, sd)
                .unwrap()
                .info
                .won,
        ));
    }
    wf /= s.len() as f64;
    eprintln!("win rate over {} episodes: float {wf}, int8 {wq}", s.len());
    assert!((wf - wq).abs() <= 0.25);
    let _ = Kind::Float;
}

#[test]
fn atomic_write_replaces_the_file() {
    let dir = tempfile::tempdir().unwrap();
    let p = dir.path().join("m.cop");
    trainer::export::write_atomic(&p, b"first").unwrap();
    trainer::export::write_atomic(&p, b"second").unwrap();
    assert_eq!(std::fs::read(&p).unwrap(), b"second");
    assert!(!dir.path().join("m.cop.tmp").exists());
}

#[test]
fn gptq_export_parses_and_lowers_the_weight_rounding_error() {
    use trainer::export::{agreement_in_world, build_model_gptq, record_in_world};
    let c = cfg(8, 8);
    let nets = nets(&c, 23);
    let (spec, w) = spec_and_weights(&nets, MapId::O1B10VsR1, &c).unwrap();
    let lay = laydown();
    let range = c.cop.comm_range;
    let (cal, grams) = record_in_world(
        &spec,
        &w,
        MapId::O1B10VsR1,
        lay.clone(),
        range,
        &seeds(1, "cal", 12),
    )
    .unwrap();
    // Every layer saw inputs on the calibration rollouts.
    for l in runtime::spec::Layer::ALL {
        assert!(grams.get(l).is_some_and(|g| g.n > 0), "{l:?}");
    }
    let (bytes, rounded) = build_model_gptq(&spec, &w, &cal, &grams).unwrap();
    let model = runtime::model::Model::new_checked(&bytes).unwrap();
    assert_eq!(model.spec(), &spec);
    assert_eq!(bytes.len(), build_model(&spec, &w, &cal).unwrap().len());
    assert_ne!(bytes, build_model(&spec, &w, &cal).unwrap());
    // Float agents on the GPTQ-rounded weights stay closer to the float model than agents on
    // round-to-nearest weights (fresh episodes, not the calibration ones).
    let s = seeds(2, "par", 6);
    let nearest = w.int8_rounded();
    let err = |ww: &runtime::host::FloatWeights| {
        agreement_in_world(
            &spec,
            &w,
            || FloatTeam::new(&spec, ww, false),
            MapId::O1B10VsR1,
            lay.clone(),
            range,
            &s,
        )
        .unwrap()
        .mean_abs_q_err
    };
    let (e_gptq, e_near) = (err(&rounded), err(&nearest));
    eprintln!("weights-only mean |dQ|: gptq {e_gptq:.6}, nearest {e_near:.6}");
    assert!(e_gptq < e_near, "gptq {e_gptq} vs nearest {e_near}");
    // The quantized runtime agents still parse and act on this model.
    let p = parity_in_world(&spec, &w, &bytes, MapId::O1B10VsR1, lay, range, &s).unwrap();
    assert!(p.steps > 0 && p.share() >= 0.9, "agreement {}", p.share());
}
