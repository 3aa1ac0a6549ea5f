//! Radio cost per step for an 11-agent team with 8-byte payloads: one JSON line per scenario.
//!
//! `cargo run -p firmware_sim --release --example radio_bench [steps [scenario]]`
//!
//! Each step is `Radio::step` plus reading all 11 inboxes (summing payload bytes, so the reads
//! are not optimized away). Agents random-walk on a 32 x 32 map; positions are precomputed so
//! only the radio is timed. Five repetitions per scenario; reports the median and the best.

use std::hint::black_box;
use std::time::Instant;

use firmware_sim::radio::{GilbertElliott, Profile, Radio, RadioConfig};
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;

const N: usize = 11;
const BYTES: usize = 8;

fn main() {
    let steps: u32 = std::env::args()
        .nth(1)
        .map(|s| s.parse().expect("steps: a positive integer"))
        .unwrap_or(50_000);
    let only = std::env::args().nth(2);
    let mut rng = ChaCha8Rng::seed_from_u64(1);
    let mut p = [(16.0f32, 16.0f32); N];
    let walk: Vec<[(f32, f32); N]> = (0..steps)
        .map(|_| {
            for q in &mut p {
                q.0 = (q.0 + rng.random_range(-0.5..0.5)).clamp(0.0, 32.0);
                q.1 = (q.1 + rng.random_range(-0.5..0.5)).clamp(0.0, 32.0);
            }
            p
        })
        .collect();
    let scenarios = [
        ("ideal", RadioConfig::default()),
        (
            "nrf24-range8",
            RadioConfig {
                range: Some(8.0),
                ..RadioConfig::for_profile(Profile::Nrf24)
            },
        ),
        (
            "nrf24-all-faults",
            RadioConfig {
                profile: Profile::Nrf24,
                range: Some(8.0),
                loss: 0.1,
                burst: Some(GilbertElliott::default()),
                latency_steps: 2,
                duplicate_prob: 0.05,
                reorder_prob: 0.05,
                ber: 1e-3,
                frame_check: true,
            },
        ),
    ];
    let msgs: Vec<[u8; BYTES]> = (0..N).map(|i| [i as u8; BYTES]).collect();
    let out: Vec<Option<&[u8]>> = msgs.iter().map(|m| Some(&m[..])).collect();
    let alive = [true; N];
    for (name, cfg) in scenarios {
        if only.as_deref().is_some_and(|o| o != name) {
            continue;
        }
        let mut times = Vec::new();
        let mut deliveries = 0u64;
        for rep in 0..5u64 {
            let mut radio = Radio::new(cfg.clone(), BYTES, N, rep).unwrap();
            let mut sum = 0usize;
            let t0 = Instant::now();
            for (t, pos) in walk.iter().enumerate() {
                radio.step(t as u32, pos, &alive, &out).unwrap();
                for j in 0..N {
                    sum += radio.inbox(j).map(|d| d.payload.len()).sum::<usize>();
                }
            }
            times.push(t0.elapsed().as_nanos() as f64 / f64::from(steps));
            black_box(sum);
            deliveries = radio.stats().total.delivered + radio.stats().total.duplicates;
        }
        times.sort_by(f64::total_cmp);
        println!(
            "{{\"bench\":\"radio_step\",\"scenario\":\"{name}\",\"agents\":{N},\"payload_bytes\":{BYTES},\
\"steps\":{steps},\"reps\":5,\"ns_per_step_median\":{:.1},\"ns_per_step_min\":{:.1},\
\"deliveries_per_step\":{:.2}}}",
            times[2],
            times[0],
            deliveries as f64 / f64::from(steps)
        );
    }
}
