//! Float-reference parity: the quantized runtime against the plain f32 reference
//! (`runtime::host::FloatAgent`) on random models and random inputs.

use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;
use runtime::agent::{Agent, Received};
use runtime::host::FloatAgent;
use runtime::model::Model;
use runtime::spec::{spec_1o_10b, MsgBits, QuantScheme, Spec};
use runtime::testing::{build_random_model, random_avail, random_ego, random_inbox, random_obs};

struct Stats {
    steps: usize,
    agree: usize,
    q_err_max: f32,
    q_err_sum: f64,
    q_range_sum: f64,
    cop_err_max: f32,
    seen_equal: usize,
    units: usize,
}

/// The runtime's inbox entries for `(sender, payload)` pairs (all of age 1).
fn received(inbox: &[(usize, Vec<u8>)]) -> Vec<Received> {
    inbox
        .iter()
        .map(|(s, p)| Received {
            sender: *s as u8,
            age: 1,
            payload: heapless::Vec::from_slice(p).unwrap(),
        })
        .collect()
}

/// Runs `episodes` episodes of `len` steps, both agents fed identical inputs, each carrying its
/// own hidden state (errors may accumulate through the GRU, as in deployment).
fn run(spec: &Spec, seed: u64, episodes: usize, len: usize) -> Stats {
    let (bytes, w) = build_random_model(spec, seed);
    let model = Model::new_checked(&bytes).expect("random model validates");
    let mut rng = ChaCha8Rng::seed_from_u64(seed + 1);
    let mut st = Stats {
        steps: 0,
        agree: 0,
        q_err_max: 0.0,
        q_err_sum: 0.0,
        q_range_sum: 0.0,
        cop_err_max: 0.0,
        seen_equal: 0,
        units: 0,
    };
    for ep in 0..episodes {
        let idx = ep % spec.n_agents as usize;
        let s0 = random_ego(spec, &mut rng);
        let mut qa = Agent::new(&model, idx, &s0).unwrap();
        let mut fa = FloatAgent::new(spec, &w, idx, &s0);
        for _ in 0..len {
            let obs = random_obs(spec, &mut rng);
            let avail = random_avail(spec, &mut rng);
            let inbox = random_inbox(spec, idx, &mut rng);
            let rx = received(&inbox);
            let out = qa.step(&obs, &avail, &rx).unwrap();
            assert_eq!(out.inbox.accepted as usize, inbox.len());
            let fl = fa.step(&obs, &avail, &inbox);
            // Keep the float agent's action history equal to the deployed one's.
            fa.last_action = Some(out.action as usize);
            st.steps += 1;
            st.agree += (out.action as usize == fl.action) as usize;
            let qmax = fl.q.iter().cloned().fold(f32::MIN, f32::max);
            let qmin = fl.q.iter().cloned().fold(f32::MAX, f32::min);
            st.q_range_sum += (qmax - qmin) as f64;
            for (a, b) in qa.q_values().iter().zip(&fl.q) {
                let e = (a - b).abs();
                st.q_err_max = st.q_err_max.max(e);
                st.q_err_sum += e as f64;
            }
            for (a, b) in qa.cop().values().iter().zip(&fl.cop) {
                st.cop_err_max = st.cop_err_max.max((a - b).abs());
            }
            for (u, s) in fl.seen.iter().enumerate() {
                st.units += 1;
                let got = qa.cop().unit(u) == Some(runtime::agent::Provenance::Seen);
                st.seen_equal += (got == *s) as usize;
            }
            assert_eq!(out.payload.len(), spec.msg_bytes as usize);
        }
    }
    st
}

fn report(name: &str, spec: &Spec, st: &Stats) {
    let n_q = st.steps * spec.n_actions as usize;
    println!(
        "{name}: steps {} greedy agreement {:.3} q_err max {:.4} mean {:.4} (mean q range {:.3}) cop_err max {:.4}",
        st.steps,
        st.agree as f64 / st.steps as f64,
        st.q_err_max,
        st.q_err_sum / n_q as f64,
        st.q_range_sum / st.steps as f64,
        st.cop_err_max,
    );
}

#[test]
fn agent_step_parity_1o_10b_8_bytes() {
    let spec = spec_1o_10b(8, MsgBits::Eight, 2.0);
    let st = run(&spec, 7, 22, 10);
    report("1o_10b 8B/8bit", &spec, &st);
    assert_eq!(st.seen_equal, st.units, "provenance must match exactly");
    assert!(st.agree as f64 / st.steps as f64 >= 0.95);
    let mean_err = st.q_err_sum / (st.steps * spec.n_actions as usize) as f64;
    let mean_range = st.q_range_sum / st.steps as f64;
    assert!(
        mean_err <= 0.01 * mean_range,
        "mean Q error {mean_err} vs range {mean_range}"
    );
    assert!(
        st.q_err_max <= 0.05 * mean_range as f32,
        "max Q error {}",
        st.q_err_max
    );
}

#[test]
fn agent_step_parity_16_bytes_4_bit_4_heads() {
    let spec = spec_1o_10b(16, MsgBits::Four, 1.5);
    assert_eq!(spec.heads, 4);
    let st = run(&spec, 11, 22, 10);
    report("1o_10b 16B/4bit", &spec, &st);
    assert_eq!(st.seen_equal, st.units);
    assert!(st.agree as f64 / st.steps as f64 >= 0.95);
    let mean_err = st.q_err_sum / (st.steps * spec.n_actions as usize) as f64;
    let mean_range = st.q_range_sum / st.steps as f64;
    assert!(
        mean_err <= 0.01 * mean_range,
        "mean Q error {mean_err} vs range {mean_range}"
    );
}

/// The `Int8V2` pipeline (int16 `z_lop` and Q head input, f32 Q head output layers) on the
/// same weights and inputs as `Int8V1`: within the same limits, and closer to the float
/// reference (the reason it exists, docs/RUNTIME.md).
#[test]
fn agent_step_parity_int8v2_is_closer_than_int8v1() {
    let v1 = spec_1o_10b(8, MsgBits::Eight, 2.0);
    let v2 = Spec {
        quant: QuantScheme::Int8V2,
        ..v1.clone()
    };
    let (a, b) = (run(&v1, 7, 22, 10), run(&v2, 7, 22, 10));
    report("1o_10b 8B/8bit Int8V1", &v1, &a);
    report("1o_10b 8B/8bit Int8V2", &v2, &b);
    assert_eq!(b.seen_equal, b.units);
    assert!(b.agree as f64 / b.steps as f64 >= 0.95);
    assert!(b.agree >= a.agree, "agreement {} vs {}", b.agree, a.agree);
    assert!(
        b.q_err_sum < 0.8 * a.q_err_sum,
        "mean Q error Int8V2 {} vs Int8V1 {}",
        b.q_err_sum,
        a.q_err_sum
    );
}

/// The `Int8V3` pipeline (`Int8V2` with the whole LOP autoencoder on the int16 grid) on the
/// same weights and inputs: within the same limits, and no further from the float reference
/// than `Int8V2` (its 8-bit LOP points are what it removes).
#[test]
fn agent_step_parity_int8v3_is_at_least_as_close_as_int8v2() {
    let v1 = spec_1o_10b(8, MsgBits::Eight, 2.0);
    let v2 = Spec {
        quant: QuantScheme::Int8V2,
        ..v1.clone()
    };
    let v3 = Spec {
        quant: QuantScheme::Int8V3,
        ..v1
    };
    let (b, c) = (run(&v2, 7, 22, 10), run(&v3, 7, 22, 10));
    report("1o_10b 8B/8bit Int8V2", &v2, &b);
    report("1o_10b 8B/8bit Int8V3", &v3, &c);
    assert_eq!(c.seen_equal, c.units);
    assert!(c.agree as f64 / c.steps as f64 >= 0.95);
    assert!(c.agree >= b.agree, "agreement {} vs {}", c.agree, b.agree);
    assert!(
        c.q_err_sum < b.q_err_sum,
        "mean Q error Int8V3 {} vs Int8V2 {}",
        c.q_err_sum,
        b.q_err_sum
    );
}

#[test]
fn dense_kernels_match_float() {
    use runtime::kernels::{dense_dequant, dense_hybrid, dense_requant};
    use runtime::quant::{dequantize_i8, quantize_i8, quantize_multiplier};
    let mut rng = ChaCha8Rng::seed_from_u64(3);
    for trial in 0..50 {
        let (rows, cols) = (rng.random_range(1..70), rng.random_range(1..130));
        let w: Vec<f32> = (0..rows * cols)
            .map(|_| rng.random_range(-0.3..0.3))
            .collect();
        let b: Vec<f32> = (0..rows).map(|_| rng.random_range(-0.5..0.5)).collect();
        let x: Vec<f32> = (0..cols).map(|_| rng.random_range(-1.0..2.0)).collect();
        let want: Vec<f32> = (0..rows)
            .map(|r| (0..cols).map(|c| w[r * cols + c] * x[c]).sum::<f32>() + b[r])
            .collect();
        // Per-channel symmetric weights.
        let mut wq = vec![0i8; rows * cols];
        let mut sw = vec![0f32; rows];
        for r in 0..rows {
            let amax = w[r * cols..(r + 1) * cols]
                .iter()
                .fold(1e-9f32, |m, v| m.max(v.abs()));
            sw[r] = amax / 127.0;
            for c in 0..cols {
                wq[r * cols + c] = (w[r * cols + c] / sw[r]).round() as i8;
            }
        }
        let bound: f32 = want.iter().fold(0.0f32, |m, v| m.max(v.abs())) * 0.03 + 0.02;
        // Hybrid.
        let mut out = vec![0f32; rows];
        let mut xq = vec![0i8; cols];
        let bias: &[f32] = &b;
        dense_hybrid(&wq, cols, &x, &sw[..], Some(&bias), &mut xq, &mut out);
        for (o, wv) in out.iter().zip(&want) {
            assert!((o - wv).abs() <= bound, "hybrid trial {trial}: {o} vs {wv}");
        }
        // Integer path with asymmetric input and output.
        let (s_in, zp_in) = (3.0 / 255.0, -43);
        let xi: Vec<i8> = x.iter().map(|&v| quantize_i8(v, s_in, zp_in)).collect();
        let (lo, hi) = want
            .iter()
            .fold((0f32, 0f32), |(a, c), &v| (a.min(v), c.max(v)));
        let s_out = (hi - lo).max(1e-3) / 255.0;
        let zp_out = (-128.0 - lo / s_out).round() as i32;
        let bi: Vec<i32> = (0..rows)
            .map(|r| {
                let sum: i32 = wq[r * cols..(r + 1) * cols].iter().map(|&v| v as i32).sum();
                (b[r] / (s_in * sw[r])).round() as i32 - zp_in * sum
            })
            .collect();
        let ms: Vec<(i32, i32)> = sw
            .iter()
            .map(|s| quantize_multiplier((s_in * s / s_out) as f64))
            .collect();
        let m: Vec<i32> = ms.iter().map(|p| p.0).collect();
        let sh: Vec<i32> = ms.iter().map(|p| p.1).collect();
        let mut oq = vec![0i8; rows];
        dense_requant(
            &wq,
            cols,
            &xi,
            &bi[..],
            &m[..],
            &sh[..],
            zp_out,
            false,
            &mut oq,
        );
        for (o, wv) in oq.iter().zip(&want) {
            let got = dequantize_i8(*o, s_out, zp_out);
            assert!(
                (got - wv).abs() <= bound + 2.0 * s_out,
                "requant trial {trial}: {got} vs {wv}"
            );
        }
        let sc: Vec<f32> = sw.iter().map(|s| s * s_in).collect();
        let mut of = vec![0f32; rows];
        dense_dequant(&wq, cols, &xi, &bi[..], &sc[..], &mut of);
        for (o, wv) in of.iter().zip(&want) {
            assert!(
                (o - wv).abs() <= bound,
                "dequant trial {trial}: {o} vs {wv}"
            );
        }
    }
}

#[test]
fn gru_kernel_matches_float() {
    use runtime::kernels::gru_update;
    let mut rng = ChaCha8Rng::seed_from_u64(5);
    for _ in 0..100 {
        let hn = 64;
        let gi: Vec<f32> = (0..3 * hn).map(|_| rng.random_range(-4.0..4.0)).collect();
        let gh: Vec<f32> = (0..3 * hn).map(|_| rng.random_range(-4.0..4.0)).collect();
        let h0: Vec<f32> = (0..hn).map(|_| rng.random_range(-1.0..1.0)).collect();
        let mut h = h0.clone();
        gru_update(&gi, &gh, &mut h);
        for k in 0..hn {
            let sg = |x: f32| 1.0 / (1.0 + (-x).exp());
            let r = sg(gi[k] + gh[k]);
            let z = sg(gi[hn + k] + gh[hn + k]);
            let n = (gi[2 * hn + k] + r * gh[2 * hn + k]).tanh();
            let want = (1.0 - z) * n + z * h0[k];
            assert!((h[k] - want).abs() < 2e-3, "{} vs {want}", h[k]);
        }
    }
}

/// `FakeQuant::all` on int8-rounded weights (the float emulation `cop-train export
/// --attribute` builds on) tracks the quantized agent much more closely than the plain float
/// reference does: it imitates the rounding steps that matter.
#[test]
fn fake_quant_emulation_tracks_the_quantized_agent() {
    emulation_tracks(QuantScheme::Int8V1);
    emulation_tracks(QuantScheme::Int8V2);
    emulation_tracks(QuantScheme::Int8V3);
}

fn emulation_tracks(scheme: QuantScheme) {
    use runtime::host::{export_model, FakeQuant, FloatWeights};
    use runtime::testing::calibrate;
    let spec = Spec {
        quant: scheme,
        ..spec_1o_10b(8, MsgBits::Eight, 2.0)
    };
    let w = FloatWeights::random(&spec, 19);
    let cal = calibrate(&spec, &w, 19 ^ 0x5eed, 24);
    let bytes = export_model(&spec, &w, &cal).unwrap();
    let model = Model::new_checked(&bytes).unwrap();
    let wq = w.int8_rounded_in(scheme);
    let mut rng = ChaCha8Rng::seed_from_u64(20);
    let (mut e_plain, mut e_emul, mut n) = (0.0f64, 0.0f64, 0usize);
    for ep in 0..12 {
        let idx = ep % spec.n_agents as usize;
        let s0 = random_ego(&spec, &mut rng);
        let mut qa = Agent::new(&model, idx, &s0).unwrap();
        let mut fa = FloatAgent::new(&spec, &w, idx, &s0);
        let mut ea =
            FloatAgent::with_fake_quant(&spec, &wq, idx, &s0, FakeQuant::all_in(&cal, scheme));
        for _ in 0..10 {
            let obs = random_obs(&spec, &mut rng);
            let avail = random_avail(&spec, &mut rng);
            let inbox = random_inbox(&spec, idx, &mut rng);
            let rx = received(&inbox);
            let out = qa.step(&obs, &avail, &rx).unwrap();
            let (fl, em) = (fa.step(&obs, &avail, &inbox), ea.step(&obs, &avail, &inbox));
            fa.last_action = Some(out.action as usize);
            ea.last_action = Some(out.action as usize);
            for ((q, f), e) in qa.q_values().iter().zip(&fl.q).zip(&em.q) {
                e_plain += f64::from((q - f).abs());
                e_emul += f64::from((q - e).abs());
                n += 1;
            }
        }
    }
    let (e_plain, e_emul) = (e_plain / n as f64, e_emul / n as f64);
    println!("{scheme:?} mean |Q - Q_quant|: plain float {e_plain:.6}, emulation {e_emul:.6}");
    assert!(
        e_emul < 0.5 * e_plain,
        "emulation {e_emul} vs plain {e_plain}"
    );
}
