//! Radio emulator: delivery model, fault statistics, errors, determinism, bookkeeping.
//!
//! Statistical tests state their bound and its reason (sigma = standard error of the measured
//! rate); bounds are 5 to 7 sigma, so an honest implementation fails them with probability
//! below ~1e-6, and the runs are seeded, so a pass or fail is reproducible.

use firmware_sim::radio::{
    Delivered, GilbertElliott, Profile, Radio, RadioConfig, RadioError, RadioStats,
};
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;

/// All agents at the origin (everyone in range of everyone).
fn huddle(n: usize) -> Vec<(f32, f32)> {
    vec![(0.0, 0.0); n]
}

/// Payload of agent `i` at step `t`: distinct per (sender, step).
fn payload(i: usize, t: u32, len: usize) -> Vec<u8> {
    (0..len)
        .map(|k| (i as u32 * 31 + t * 7 + k as u32 * 13) as u8)
        .collect()
}

/// One receiver-side record: (receiver, sender, seq, sent_step, age, payload).
type Rec = (usize, usize, u32, u32, u32, Vec<u8>);

fn collect(radio: &Radio) -> Vec<Rec> {
    let mut out = Vec::new();
    for j in 0..radio.n_agents() {
        for d in radio.inbox(j) {
            out.push((
                j,
                d.sender,
                d.seq,
                d.sent_step,
                d.age_steps,
                d.payload.to_vec(),
            ));
        }
    }
    out
}

/// Runs `steps` steps with every agent sending `len`-byte payloads; returns the radio and, per
/// step `t`, the records readable after `step(t)`.
fn run_all_send(
    cfg: RadioConfig,
    n: usize,
    len: usize,
    steps: u32,
    seed: u64,
    mut each: impl FnMut(u32, &Radio),
) -> Radio {
    let mut radio = Radio::new(cfg, len, n, seed).unwrap();
    let pos = huddle(n);
    let alive = vec![true; n];
    let mut msgs: Vec<Vec<u8>> = vec![vec![0; len]; n];
    for t in 0..steps {
        for (i, m) in msgs.iter_mut().enumerate() {
            *m = payload(i, t, len);
        }
        let out: Vec<Option<&[u8]>> = msgs.iter().map(|m| Some(m.as_slice())).collect();
        radio.step(t, &pos, &alive, &out).unwrap();
        each(t, &radio);
    }
    radio
}

fn assert_within(what: &str, got: f64, want: f64, tol: f64) {
    assert!(
        (got - want).abs() <= tol,
        "{what}: measured {got:.5}, expected {want:.5} +- {tol}"
    );
}

#[test]
fn bernoulli_loss_0_3_within_0_01_over_100k_frames() {
    // 100,000 frames on one link. sigma = sqrt(0.3 * 0.7 / 1e5) = 0.00145; bound 0.01 ~ 7 sigma.
    let cfg = RadioConfig {
        loss: 0.3,
        ..RadioConfig::default()
    };
    let mut seen = 0u64;
    let radio = run_all_send(cfg, 2, 8, 50_000, 1, |_, r| {
        seen += collect(r).len() as u64;
    });
    let s = radio.stats();
    assert_eq!(s.total.offered, 100_000);
    let rate = s.total.drops.loss as f64 / s.total.offered as f64;
    assert_within("loss rate", rate, 0.3, 0.01);
    assert_eq!(
        seen, s.total.delivered,
        "inbox contents match the delivered counter"
    );
    assert!(s.is_consistent());
}

/// For each link, the lengths of maximal runs of lost frames and of delivered frames, when
/// every agent sends every step.
fn loss_runs(cfg: RadioConfig, n: usize, steps: u32, seed: u64) -> (Vec<u64>, Vec<u64>, Radio) {
    // received[t][link] for the frame sent at step t.
    let mut lost_runs = Vec::new();
    let mut ok_runs = Vec::new();
    let mut cur: Vec<(bool, u64)> = vec![(false, 0); n * n];
    let radio = run_all_send(cfg, n, 4, steps, seed, |_, r| {
        let mut got = vec![false; n * n];
        for j in 0..n {
            for d in r.inbox(j) {
                got[d.sender * n + j] = true;
            }
        }
        for i in 0..n {
            for j in 0..n {
                if i == j {
                    continue;
                }
                let lost = !got[i * n + j];
                let c = &mut cur[i * n + j];
                if c.1 > 0 && c.0 != lost {
                    if c.0 {
                        lost_runs.push(c.1);
                    } else {
                        ok_runs.push(c.1);
                    }
                    c.1 = 0;
                }
                c.0 = lost;
                c.1 += 1;
            }
        }
    });
    (lost_runs, ok_runs, radio)
}

#[test]
fn gilbert_elliott_burst_length_and_stationary_loss() {
    // Classic Gilbert channel: the bad state loses everything, the good state nothing, so loss
    // runs are bad-state sojourns: geometric with mean 1 / p_bg = 4 (sd sqrt(1 - p) / p = 3.46),
    // and delivered runs have mean 1 / p_gb = 20 (sd 19.5).
    // 110 links x 20,000 steps = 2.2M frames, ~92,000 bursts: sigma(mean burst) = 3.46 /
    // sqrt(92e3) = 0.011, bound 0.06; sigma(mean good run) = 19.5 / sqrt(92e3) = 0.064, bound 0.35.
    // Stationary loss p_gb / (p_gb + p_bg) = 1/6; with lag-1 correlation 1 - p_gb - p_bg = 0.7
    // the variance inflates by (1 + 0.7) / (1 - 0.7) = 5.7: sigma = sqrt(0.139 * 5.7 / 2.2e6)
    // = 0.0006, bound 0.003.
    let ge = GilbertElliott {
        p_gb: 0.05,
        p_bg: 0.25,
        loss_good: 0.0,
        loss_bad: 1.0,
    };
    let cfg = RadioConfig {
        burst: Some(ge),
        ..RadioConfig::default()
    };
    let (lost, ok, radio) = loss_runs(cfg, 11, 20_000, 7);
    let mean = |v: &[u64]| v.iter().sum::<u64>() as f64 / v.len() as f64;
    assert!(lost.len() > 80_000, "{} bursts", lost.len());
    assert_within("mean burst length", mean(&lost), ge.mean_bad_steps(), 0.06);
    assert_within("mean good run", mean(&ok), 1.0 / ge.p_gb, 0.35);
    let s = radio.stats();
    let rate = s.total.drops.burst as f64 / s.total.offered as f64;
    assert_within("stationary loss", rate, ge.stationary_loss(), 0.003);
    assert!((ge.stationary_loss() - 1.0 / 6.0).abs() < 1e-12);
    assert!(s.is_consistent());
}

#[test]
fn gilbert_elliott_partial_losses_match_stationary_rate() {
    // Loss 0.02 in good, 0.7 in bad, pi_bad = 0.25: expected 0.75 * 0.02 + 0.25 * 0.7 = 0.19.
    // Variance of the time average: Var(X) = 0.154 plus 2 * pi_g * pi_b * (0.68)^2 * 0.6 / 0.4
    // = 0.26 from the chain's correlation (lambda = 0.6), over 2.2M frames: sigma = 0.00043,
    // bound 0.003.
    let ge = GilbertElliott {
        p_gb: 0.1,
        p_bg: 0.3,
        loss_good: 0.02,
        loss_bad: 0.7,
    };
    let cfg = RadioConfig {
        burst: Some(ge),
        ..RadioConfig::default()
    };
    let radio = run_all_send(cfg, 11, 4, 20_000, 99, |_, _| {});
    let s = radio.stats();
    assert_within("stationary loss", ge.stationary_loss(), 0.19, 1e-12);
    let rate = s.total.drops.burst as f64 / s.total.offered as f64;
    assert_within("burst loss rate", rate, 0.19, 0.003);
}

#[test]
fn latency_k_delivers_exactly_k_steps_later() {
    for k in [1u32, 2, 3, 5] {
        let cfg = RadioConfig {
            latency_steps: k,
            ..RadioConfig::default()
        };
        let mut radio = Radio::new(cfg, 8, 2, 3).unwrap();
        let pos = huddle(2);
        let msg = [0xA5u8; 8];
        let mut seen_at = Vec::new();
        for t in 0..20u32 {
            let out: [Option<&[u8]>; 2] = [(t == 4).then_some(&msg[..]), None];
            radio.step(t, &pos, &[true; 2], &out).unwrap();
            // After step(t) the inbox is what agents read at step t + 1.
            for d in radio.inbox(1) {
                assert_eq!((d.sender, d.sent_step, d.age_steps), (0, 4, k));
                assert_eq!(d.payload, &msg[..]);
                seen_at.push(t + 1);
            }
            assert_eq!(radio.inbox(0).count(), 0);
        }
        assert_eq!(seen_at, vec![4 + k], "latency {k}");

        // Continuous traffic: every frame is exactly k steps old, one per sender per step.
        let cfg = RadioConfig {
            latency_steps: k,
            ..RadioConfig::default()
        };
        run_all_send(cfg, 3, 4, 30, 5, |t, r| {
            let recs = collect(r);
            let expect = if t + 1 >= k { 6 } else { 0 };
            assert_eq!(recs.len(), expect, "step {t}, latency {k}");
            for rec in recs {
                assert_eq!(rec.4, k);
                assert_eq!(rec.3 + k, t + 1);
                assert_eq!(rec.5, payload(rec.1, rec.3, 4));
            }
        });
    }
}

#[test]
fn range_delivered_iff_distance_below_rho() {
    let n = 11;
    let rho = 7.5f32;
    let cfg = RadioConfig {
        range: Some(rho),
        ..RadioConfig::default()
    };
    let mut radio = Radio::new(cfg, 8, n, 11).unwrap();
    let mut rng = ChaCha8Rng::seed_from_u64(2024);
    let msgs: Vec<Vec<u8>> = (0..n).map(|i| vec![i as u8; 8]).collect();
    let out: Vec<Option<&[u8]>> = msgs.iter().map(|m| Some(m.as_slice())).collect();
    let (mut near, mut far) = (0, 0);
    for t in 0..300u32 {
        let pos: Vec<(f32, f32)> = (0..n)
            .map(|_| (rng.random_range(0.0..32.0), rng.random_range(0.0..32.0)))
            .collect();
        radio.step(t, &pos, &[true; 11], &out).unwrap();
        for j in 0..n {
            let heard: Vec<usize> = radio.inbox(j).map(|d| d.sender).collect();
            let expect: Vec<usize> = (0..n)
                .filter(|&i| {
                    let dx = f64::from(pos[i].0) - f64::from(pos[j].0);
                    let dy = f64::from(pos[i].1) - f64::from(pos[j].1);
                    i != j && dx.hypot(dy) < f64::from(rho)
                })
                .collect();
            near += expect.len();
            far += n - 1 - expect.len();
            assert_eq!(heard, expect, "step {t}, receiver {j}");
        }
    }
    assert!(
        near > 1000 && far > 1000,
        "both cases exercised: {near} {far}"
    );
    assert_eq!(
        radio.stats().total.drops.out_of_range,
        far as u64,
        "every miss is counted out of range"
    );

    // The boundary itself: d == rho is out (strict <), just inside is in.
    let cfg = RadioConfig {
        range: Some(5.0),
        ..RadioConfig::default()
    };
    let mut radio = Radio::new(cfg, 1, 3, 0).unwrap();
    let pos = [(0.0, 0.0), (3.0, 4.0), (3.0, 3.999)];
    radio
        .step(0, &pos, &[true; 3], &[Some(&[1u8][..]), None, None])
        .unwrap();
    assert_eq!(radio.inbox(1).count(), 0, "d = 5 = rho is not heard");
    assert_eq!(radio.inbox(2).count(), 1, "d < rho is heard");
}

#[test]
fn profile_default_ranges_apply_when_range_unset() {
    for p in Profile::ALL {
        let radio =
            Radio::new(RadioConfig::for_profile(p), 8.min(p.payload_limit()), 2, 0).unwrap();
        assert_eq!(radio.range(), p.default_range());
        assert_eq!(
            radio.config().range,
            Some(p.default_range()),
            "resolved config shows it"
        );
    }
}

#[test]
fn dead_senders_are_silent_and_dead_receivers_hear_nothing() {
    let n = 6;
    let mut radio = Radio::new(RadioConfig::default(), 4, n, 8).unwrap();
    let mut rng = ChaCha8Rng::seed_from_u64(5);
    let msgs: Vec<Vec<u8>> = (0..n).map(|i| vec![i as u8; 4]).collect();
    let out: Vec<Option<&[u8]>> = msgs.iter().map(|m| Some(m.as_slice())).collect();
    let (mut on_air, mut dead_tx, mut dead_rx) = (0u64, 0u64, 0u64);
    for t in 0..200u32 {
        let alive: Vec<bool> = (0..n).map(|_| rng.random_bool(0.6)).collect();
        radio.step(t, &huddle(n), &alive, &out).unwrap();
        for j in 0..n {
            let heard: Vec<usize> = radio.inbox(j).map(|d| d.sender).collect();
            let expect: Vec<usize> = if alive[j] {
                (0..n).filter(|&i| i != j && alive[i]).collect()
            } else {
                vec![]
            };
            assert_eq!(heard, expect, "step {t}, receiver {j}, alive {alive:?}");
        }
        let a = alive.iter().filter(|&&x| x).count() as u64;
        on_air += a;
        dead_tx += (n as u64 - a) * (n as u64 - 1);
        dead_rx += a * (n as u64 - a);
    }
    let s = radio.stats();
    assert_eq!(s.frames_on_air, on_air, "dead senders put nothing on air");
    assert_eq!(s.payload_bytes_on_air, on_air * 4);
    assert_eq!(s.total.drops.dead_sender, dead_tx);
    assert_eq!(s.total.drops.dead_receiver, dead_rx);
    assert!(s.is_consistent());
}

#[test]
fn sequence_numbers_count_transmissions_per_sender() {
    let mut radio = Radio::new(RadioConfig::default(), 2, 2, 0).unwrap();
    let msg = [9u8, 9];
    let mut seqs = Vec::new();
    for t in 0..10u32 {
        // Agent 0 talks on even steps, and is dead on step 4 (no transmission, no number used).
        let out: [Option<&[u8]>; 2] = [(t % 2 == 0).then_some(&msg[..]), None];
        radio.step(t, &huddle(2), &[t != 4, true], &out).unwrap();
        seqs.extend(radio.inbox(1).map(|d| (d.sent_step, d.seq)));
    }
    assert_eq!(seqs, vec![(0, 0), (2, 1), (6, 2), (8, 3)]);
}

#[test]
fn ber_with_frame_check_drops_expected_fraction() {
    // P(drop) = 1 - (1 - ber)^(8 * bytes). 20 links x 10,000 steps = 200,000 frames.
    // 8 B, ber 1e-3: p = 0.0620, sigma = 0.00054, bound 0.003.
    // 32 B, ber 5e-4: p = 0.1201, sigma = 0.00073, bound 0.004.
    for (len, ber, tol) in [(8usize, 1e-3f64, 0.003), (32, 5e-4, 0.004)] {
        let cfg = RadioConfig {
            profile: Profile::Nrf24,
            ber,
            frame_check: true,
            ..RadioConfig::default()
        };
        let mut delivered = 0u64;
        let radio = run_all_send(cfg, 5, len, 10_000, 21, |t, r| {
            for rec in collect(r) {
                assert_eq!(rec.5, payload(rec.1, t, len), "a delivered frame is intact");
                delivered += 1;
            }
        });
        let s = radio.stats();
        assert_eq!(s.total.offered, 200_000);
        let want = 1.0 - (1.0 - ber).powi(8 * len as i32);
        let got = s.total.drops.crc as f64 / s.total.offered as f64;
        assert_within(
            &format!("crc drop rate ({len} B, ber {ber})"),
            got,
            want,
            tol,
        );
        assert_eq!(delivered, s.total.delivered);
        assert_eq!(s.total.corrupted, 0);
        assert_eq!(s.total.bits_flipped, 0);
    }
}

#[test]
fn ber_without_frame_check_delivers_garbled_payloads() {
    // 8 B at ber 0.01 over 200,000 frames. Flips per frame ~ Binomial(64, 0.01): mean 0.64,
    // sigma of the mean sqrt(0.634 / 2e5) = 0.0018, bound 0.01. Corrupted fraction
    // 1 - 0.99^64 = 0.4744, sigma 0.0011, bound 0.006. Each of the 64 bit positions flips in
    // ~2,000 of the frames (sigma 44.5), bound 250: catches a biased gap sampler.
    let (len, ber) = (8usize, 0.01f64);
    let cfg = RadioConfig {
        profile: Profile::Nrf24,
        ber,
        frame_check: false,
        ..RadioConfig::default()
    };
    let mut flips = 0u64;
    let mut corrupted = 0u64;
    let mut per_bit = vec![0u64; len * 8];
    let radio = run_all_send(cfg, 5, len, 10_000, 22, |t, r| {
        for rec in collect(r) {
            let sent = payload(rec.1, t, len);
            let mut f = 0;
            for (k, (a, b)) in sent.iter().zip(&rec.5).enumerate() {
                let x = a ^ b;
                f += x.count_ones();
                for bit in 0..8 {
                    per_bit[k * 8 + bit] += u64::from((x >> bit) & 1);
                }
            }
            flips += u64::from(f);
            corrupted += u64::from(f > 0);
        }
    });
    let s = radio.stats();
    assert_eq!(s.total.offered, 200_000);
    assert_eq!(
        s.total.delivered, 200_000,
        "nothing dropped without the frame check"
    );
    assert_eq!(s.total.drops.crc, 0);
    assert_eq!(
        s.total.bits_flipped, flips,
        "flips counted = flips observed"
    );
    assert_eq!(s.total.corrupted, corrupted);
    assert_within(
        "flips per frame",
        flips as f64 / 200_000.0,
        ber * 64.0,
        0.01,
    );
    assert_within(
        "corrupted fraction",
        corrupted as f64 / 200_000.0,
        1.0 - (1.0 - ber).powi(64),
        0.006,
    );
    for (b, &c) in per_bit.iter().enumerate() {
        assert!(
            (c as f64 - 2000.0).abs() <= 250.0,
            "bit {b} flipped {c} times, expected 2000 +- 250"
        );
    }
    assert!(s.is_consistent());
}

#[test]
fn ber_one_flips_every_bit() {
    let cfg = RadioConfig {
        ber: 1.0,
        frame_check: false,
        ..RadioConfig::default()
    };
    run_all_send(cfg, 2, 3, 5, 0, |t, r| {
        for rec in collect(r) {
            let inv: Vec<u8> = payload(rec.1, t, 3).iter().map(|b| !b).collect();
            assert_eq!(rec.5, inv);
        }
    });
}

#[test]
fn duplicates_follow_their_original() {
    // 20 links x 5,000 steps = 100,000 delivered frames; duplicate rate 0.2 has
    // sigma = sqrt(0.16 / 1e5) = 0.0013, bound 0.008.
    let cfg = RadioConfig {
        duplicate_prob: 0.2,
        ..RadioConfig::default()
    };
    let mut extra = 0u64;
    let radio = run_all_send(cfg, 5, 4, 5_000, 3, |_, r| {
        for j in 0..5 {
            let v: Vec<Delivered> = r.inbox(j).collect();
            let mut k = 0;
            while k < v.len() {
                if k + 1 < v.len() && v[k].sender == v[k + 1].sender {
                    assert_eq!(v[k], v[k + 1], "a duplicate is an identical copy");
                    extra += 1;
                    k += 2;
                } else {
                    k += 1;
                }
            }
        }
    });
    let s = radio.stats();
    assert_eq!(s.total.duplicates, extra);
    assert_eq!(s.total.delivered, 100_000);
    assert_within("duplicate rate", extra as f64 / 100_000.0, 0.2, 0.008);
}

#[test]
fn reordered_frames_arrive_one_step_late_after_the_newer_ones() {
    // Rate 0.3 over 100,000 frames: sigma 0.00145, bound 0.008.
    let latency = 2;
    let cfg = RadioConfig {
        reorder_prob: 0.3,
        latency_steps: latency,
        ..RadioConfig::default()
    };
    let mut late = 0u64;
    let mut inversions = 0u64;
    let radio = run_all_send(cfg, 5, 4, 5_000, 4, |t, r| {
        for j in 0..5 {
            let v: Vec<Delivered> = r.inbox(j).collect();
            // On-time frames first (age = latency), then late ones (age = latency + 1).
            let first_late = v
                .iter()
                .position(|d| d.age_steps != latency)
                .unwrap_or(v.len());
            assert!(v[..first_late].iter().all(|d| d.age_steps == latency));
            assert!(v[first_late..].iter().all(|d| d.age_steps == latency + 1));
            for d in &v {
                assert_eq!(d.sent_step + d.age_steps, t + 1);
                assert_eq!(d.payload, payload(d.sender, d.sent_step, 4).as_slice());
            }
            late += (v.len() - first_late) as u64;
            // A late frame listed after its sender's newer frame is an inversion a consumer
            // taking "the last frame per sender" would get wrong.
            for (a, da) in v.iter().enumerate() {
                inversions += v[a + 1..]
                    .iter()
                    .filter(|db| db.sender == da.sender && db.seq < da.seq)
                    .count() as u64;
            }
        }
    });
    let s = radio.stats();
    // Late frames sent in the last two steps (20 links each) are still in flight.
    let in_flight = s.total.reordered - late;
    assert!(
        in_flight <= 40,
        "{in_flight} reordered frames unaccounted for"
    );
    assert_within("reorder rate", late as f64 / 100_000.0, 0.3, 0.008);
    assert!(
        inversions > 10_000,
        "reordering is visible in inbox order ({inversions})"
    );
}

#[test]
fn payload_over_profile_limit_is_rejected_at_configuration() {
    for p in Profile::ALL {
        let cfg = RadioConfig::for_profile(p);
        let limit = p.payload_limit();
        assert!(
            Radio::new(cfg.clone(), limit, 4, 0).is_ok(),
            "{p}: limit fits"
        );
        let err = Radio::new(cfg, limit + 1, 4, 0).unwrap_err();
        assert_eq!(
            err,
            RadioError::PayloadOverProfileLimit {
                profile: p,
                payload_bytes: limit + 1,
                limit
            }
        );
        assert!(err.to_string().contains(p.name()), "{err}");
    }
    let limits: Vec<_> = Profile::ALL.iter().map(|p| p.payload_limit()).collect();
    assert_eq!(limits, [32, 24, 11, 116, 65_535]);
}

#[test]
fn payload_over_budget_at_send_time_is_a_typed_error_and_changes_nothing() {
    let cfg = RadioConfig::for_profile(Profile::BleAdv);
    let mut radio = Radio::new(cfg, 8, 3, 0).unwrap();
    let ok = [1u8; 8];
    let big = [2u8; 9];
    radio
        .step(0, &huddle(3), &[true; 3], &[Some(&ok[..]), None, None])
        .unwrap();
    let before = radio.stats().clone();
    let inbox_before = collect(&radio);
    let err = radio
        .step(
            1,
            &huddle(3),
            &[true; 3],
            &[Some(&ok[..]), None, Some(&big[..])],
        )
        .unwrap_err();
    assert_eq!(
        err,
        RadioError::PayloadTooLarge {
            sender: 2,
            len: 9,
            max: 8
        }
    );
    assert_eq!(radio.stats(), &before);
    assert_eq!(collect(&radio), inbox_before, "inbox untouched");
    // Step 1 is still the next step; shorter payloads are fine.
    radio
        .step(1, &huddle(3), &[true; 3], &[None, Some(&ok[..5]), None])
        .unwrap();
    assert_eq!(radio.inbox(0).next().unwrap().payload, &ok[..5]);
}

#[test]
fn bad_inputs_and_configs_are_typed_errors() {
    let mut radio = Radio::new(RadioConfig::default(), 4, 3, 0).unwrap();
    let none: [Option<&[u8]>; 3] = [None; 3];
    assert!(matches!(
        radio.step(0, &huddle(2), &[true; 3], &none),
        Err(RadioError::InputLength {
            input: "positions",
            got: 2,
            expected: 3
        })
    ));
    assert!(matches!(
        radio.step(0, &huddle(3), &[true; 4], &none),
        Err(RadioError::InputLength { input: "alive", .. })
    ));
    assert!(matches!(
        radio.step(0, &huddle(3), &[true; 3], &none[..1]),
        Err(RadioError::InputLength {
            input: "outgoing",
            ..
        })
    ));
    let mut pos = huddle(3);
    pos[1].0 = f32::NAN;
    assert_eq!(
        radio.step(0, &pos, &[true; 3], &none),
        Err(RadioError::NonFinitePosition { agent: 1 })
    );
    // A dead agent's position does not matter.
    radio.step(5, &pos, &[true, false, true], &none).unwrap();
    assert_eq!(
        radio.step(7, &huddle(3), &[true; 3], &none),
        Err(RadioError::StepOutOfOrder {
            expected: 6,
            got: 7
        })
    );
    assert!(radio.step(5, &huddle(3), &[true; 3], &none).is_err());
    radio.step(6, &huddle(3), &[true; 3], &none).unwrap();

    let bad = |c: RadioConfig| Radio::new(c, 4, 3, 0).unwrap_err();
    let d = RadioConfig::default;
    for (cfg, field) in [
        (RadioConfig { loss: 1.5, ..d() }, "loss"),
        (
            RadioConfig {
                loss: f64::NAN,
                ..d()
            },
            "loss",
        ),
        (RadioConfig { ber: -0.1, ..d() }, "ber"),
        (
            RadioConfig {
                duplicate_prob: 2.0,
                ..d()
            },
            "duplicate_prob",
        ),
        (
            RadioConfig {
                reorder_prob: -1.0,
                ..d()
            },
            "reorder_prob",
        ),
        (
            RadioConfig {
                latency_steps: 0,
                ..d()
            },
            "latency_steps",
        ),
        (
            RadioConfig {
                range: Some(-1.0),
                ..d()
            },
            "range",
        ),
        (
            RadioConfig {
                range: Some(f32::INFINITY),
                ..d()
            },
            "range",
        ),
        (
            RadioConfig {
                burst: Some(GilbertElliott {
                    p_bg: 1.1,
                    ..GilbertElliott::default()
                }),
                ..d()
            },
            "burst.p_bg",
        ),
    ] {
        match bad(cfg) {
            RadioError::InvalidConfig { field: f, .. } => assert_eq!(f, field),
            e => panic!("{field}: unexpected {e:?}"),
        }
    }
    assert!(matches!(
        Radio::new(d(), 0, 3, 0),
        Err(RadioError::InvalidConfig {
            field: "payload_bytes",
            ..
        })
    ));
    assert_eq!(
        Radio::new(d(), 4, 0, 0).unwrap_err(),
        RadioError::TeamSize { n_agents: 0 }
    );
    assert_eq!(
        Radio::new(d(), 4, 257, 0).unwrap_err(),
        RadioError::TeamSize { n_agents: 257 }
    );
}

fn faulty() -> RadioConfig {
    RadioConfig {
        profile: Profile::Nrf24,
        range: Some(10.0),
        loss: 0.1,
        burst: Some(GilbertElliott::default()),
        latency_steps: 2,
        duplicate_prob: 0.05,
        reorder_prob: 0.1,
        ber: 2e-3,
        frame_check: false,
    }
}

/// Runs a faulty scenario with moving agents, some deaths and silences; returns every
/// inbox record and the stats.
fn scenario(cfg: RadioConfig, n: usize, seed: u64, steps: u32) -> (Vec<(u32, Rec)>, RadioStats) {
    let mut radio = Radio::new(cfg, 8, n, seed).unwrap();
    let mut log = Vec::new();
    for t in 0..steps {
        let pos: Vec<(f32, f32)> = (0..n)
            .map(|i| {
                let a = t as f32 * 0.05 + i as f32;
                (16.0 + 9.0 * a.cos(), 16.0 + 9.0 * (1.3 * a).sin())
            })
            .collect();
        let alive: Vec<bool> = (0..n).map(|i| !(i == 3 && t > 100)).collect();
        let msgs: Vec<Vec<u8>> = (0..n).map(|i| payload(i, t, 8)).collect();
        let out: Vec<Option<&[u8]>> = msgs
            .iter()
            .enumerate()
            .map(|(i, m)| (!(t + i as u32).is_multiple_of(7)).then_some(m.as_slice()))
            .collect();
        radio.step(t, &pos, &alive, &out).unwrap();
        log.extend(collect(&radio).into_iter().map(|r| (t, r)));
    }
    (log, radio.stats().clone())
}

#[test]
fn same_seed_same_deliveries_different_seed_different() {
    let (a, sa) = scenario(faulty(), 11, 77, 400);
    let (b, sb) = scenario(faulty(), 11, 77, 400);
    assert!(a.len() > 1000);
    assert_eq!(a, b);
    assert_eq!(sa, sb);
    let (c, _) = scenario(faulty(), 11, 78, 400);
    assert_ne!(a, c);
}

#[test]
fn a_links_outcomes_do_not_depend_on_other_agents() {
    // Link 0 -> 1 draws from its own streams: a 3-agent and an 11-agent team with agents 0
    // and 1 on the same paths give that link identical deliveries.
    let link01 = |log: Vec<(u32, Rec)>| -> Vec<(u32, Rec)> {
        log.into_iter()
            .filter(|(_, r)| r.0 == 1 && r.1 == 0)
            .collect()
    };
    let (small, _) = scenario(faulty(), 3, 5, 400);
    let (big, _) = scenario(faulty(), 11, 5, 400);
    let (s, b) = (link01(small), link01(big));
    assert!(s.len() > 50, "{}", s.len());
    assert_eq!(s, b);
}

#[test]
fn reset_equals_a_fresh_radio() {
    let cfg = faulty();
    let mut radio = Radio::new(cfg.clone(), 8, 4, 1).unwrap();
    let msgs: Vec<Vec<u8>> = (0..4).map(|i| payload(i, 0, 8)).collect();
    let out: Vec<Option<&[u8]>> = msgs.iter().map(|m| Some(m.as_slice())).collect();
    let drive = |r: &mut Radio| -> Vec<Rec> {
        let mut log = Vec::new();
        for t in 0..300 {
            r.step(t, &huddle(4), &[true; 4], &out).unwrap();
            log.extend(collect(r));
        }
        log
    };
    drive(&mut radio);
    radio.reset(9);
    assert_eq!(radio.stats().total.offered, 0);
    assert_eq!(radio.inbox(0).count(), 0);
    let after_reset = drive(&mut radio);
    let mut fresh = Radio::new(cfg, 8, 4, 9).unwrap();
    assert_eq!(after_reset, drive(&mut fresh));
    assert_eq!(radio.stats(), fresh.stats());
}

#[test]
fn stats_add_up_per_link_and_in_total() {
    let (log, s) = scenario(faulty(), 11, 123, 600);
    assert!(s.is_consistent());
    assert_eq!(s.links.len(), 110);
    let mut sum_offered = 0;
    for r in &s.links {
        let l = &r.stats;
        assert_eq!(
            l.offered,
            l.delivered + l.drops.total(),
            "link {} -> {}",
            r.from,
            r.to
        );
        assert_eq!(s.link(r.from, r.to), Some(l));
        sum_offered += l.offered;
    }
    assert_eq!(sum_offered, s.total.offered);
    assert_eq!(s.steps, 600);
    let d = &s.total.drops;
    for (cause, v) in [
        ("dead_sender", d.dead_sender),
        ("out_of_range", d.out_of_range),
        ("loss", d.loss),
        ("burst", d.burst),
    ] {
        assert!(v > 0, "scenario exercises {cause}");
    }
    assert!(s.total.duplicates > 0 && s.total.reordered > 0 && s.total.corrupted > 0);
    // Every transmission is offered to the 10 teammates; dead senders' frames are offered but
    // not on air.
    assert_eq!(s.frames_on_air * 10, s.total.offered - d.dead_sender);
    assert_eq!(s.payload_bytes_on_air, s.frames_on_air * 8);
    assert_eq!(
        s.bytes_on_air,
        s.frames_on_air * (8 + Profile::Nrf24.frame_overhead_bytes() as u64)
    );
    // What receivers saw: deliveries plus duplicates, minus the frames still in flight at the
    // end (sent in the last latency / reorder window).
    let in_flight = s.total.delivered + s.total.duplicates - log.len() as u64;
    assert!(
        in_flight < 2 * 110 * 2,
        "{in_flight} frames still in flight"
    );
    assert_eq!(s.link(0, 0), None);
    assert_eq!(s.link(0, 11), None);
}

#[test]
fn crc_drops_are_counted() {
    let cfg = RadioConfig {
        frame_check: true,
        ..faulty()
    };
    let (_, s) = scenario(cfg, 11, 5, 300);
    assert!(s.total.drops.crc > 0);
    assert_eq!(s.total.corrupted, 0);
    assert!(s.is_consistent());
}

#[test]
fn config_and_stats_serialize() {
    let cfg = faulty();
    let json = serde_json::to_string(&cfg).unwrap();
    assert!(json.contains("\"profile\":\"nrf24\""), "{json}");
    let back: RadioConfig = serde_json::from_str(&json).unwrap();
    assert_eq!(back, cfg);
    // Partial configs take the defaults; names parse both ways.
    let partial: RadioConfig =
        serde_json::from_str(r#"{"profile":"lora-us915-sf10","loss":0.2}"#).unwrap();
    assert_eq!(partial.profile, Profile::LoraUs915Sf10);
    assert_eq!(partial.latency_steps, 1);
    assert!(partial.frame_check);
    assert!(serde_json::from_str::<RadioConfig>(r#"{"los":0.2}"#).is_err());
    for p in Profile::ALL {
        assert_eq!(p.name().parse::<Profile>().unwrap(), p);
        assert_eq!(serde_json::to_string(&p).unwrap(), format!("\"{p}\""));
    }
    assert!("wifi".parse::<Profile>().is_err());

    let (_, s) = scenario(faulty(), 4, 1, 50);
    let json = serde_json::to_string(&s).unwrap();
    assert!(json.contains("\"out_of_range\""));
    let back: RadioStats = serde_json::from_str(&json).unwrap();
    assert_eq!(back, s);
}

#[test]
fn raising_loss_only_adds_losses() {
    // Common random numbers: the same seed at loss 0.2 delivers a subset of what it delivers
    // at 0.1 (other faults on, without bit errors, whose draws are sequential).
    let cfg = |loss| RadioConfig {
        loss,
        ber: 0.0,
        ..faulty()
    };
    let (lo, _) = scenario(cfg(0.1), 6, 3, 500);
    let (hi, _) = scenario(cfg(0.2), 6, 3, 500);
    assert!(hi.len() < lo.len());
    let lo_set: std::collections::HashSet<_> = lo.iter().collect();
    assert!(hi.iter().all(|r| lo_set.contains(r)));
}
