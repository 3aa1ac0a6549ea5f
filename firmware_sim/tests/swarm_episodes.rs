//! Whole swarm episodes: determinism across thread counts, garbled payloads, over-limit
//! payloads, the message-dropping test, model/world mismatches.

use firmware_sim::adapter::{spec_for_map, AdapterError};
use firmware_sim::laydown::Laydown;
use firmware_sim::radio::{Profile, RadioConfig, RadioError};
use firmware_sim::swarm::{untrained_model, EpisodeStats, Swarm, SwarmConfig, SwarmError};
use firmware_sim::world::{MapId, WorldConfig};
use runtime::model::Model;
use runtime::spec::MsgBits;
use runtime::testing::build_random_model;

const MAP: MapId = MapId::O1B10VsR1;

fn cfg(radio: RadioConfig) -> SwarmConfig {
    let mut c = SwarmConfig::new(
        WorldConfig::new(MAP),
        Laydown::builtin(MAP, "train").unwrap(),
        radio,
    );
    c.seed = 7;
    c
}

fn stats(swarm: &Swarm<'_, '_>, episodes: usize, threads: usize) -> Vec<EpisodeStats> {
    swarm
        .run(episodes, threads, &|| {})
        .unwrap()
        .into_iter()
        .map(|r| r.stats)
        .collect()
}

/// Everything about an episode that the agents' behaviour decides (not the radio counters).
fn behaviour(s: &EpisodeStats) -> impl PartialEq + std::fmt::Debug {
    (
        s.won,
        s.timeout,
        s.ret,
        s.steps,
        s.dead_allies,
        s.dead_enemies,
        s.enemy_hp_left.to_bits(),
        s.enemy_hp_max.to_bits(),
        s.agent_steps,
        s.cop,
        s.hallucinations,
        s.action_checksum,
    )
}

#[test]
fn episodes_are_identical_for_1_and_2_threads_with_every_fault_on() {
    let model = Model::new_checked(untrained_model(MAP)).unwrap();
    let radio = RadioConfig {
        range: Some(9.0),
        loss: 0.2,
        burst: Some(Default::default()),
        duplicate_prob: 0.1,
        reorder_prob: 0.1,
        ber: 0.002,
        frame_check: false,
        ..RadioConfig::for_profile(Profile::Nrf24)
    };
    let swarm = Swarm::new(&model, cfg(radio)).unwrap();
    let one = stats(&swarm, 6, 1);
    let two = stats(&swarm, 6, 2);
    assert_eq!(one, two);
    // Episodes differ from each other (seeds are per episode), and a lone rerun of episode 3
    // equals its run in the batch.
    assert!(one
        .windows(2)
        .any(|w| w[0].action_checksum != w[1].action_checksum));
    let again = swarm.run_episode(3, None).unwrap().stats;
    assert_eq!(again, one[3]);
    // Every fault fired somewhere, and the counters add up.
    let total = |f: fn(&EpisodeStats) -> u64| one.iter().map(f).sum::<u64>();
    assert!(total(|s| s.messages.drops.loss) > 0);
    assert!(total(|s| s.messages.drops.out_of_range) > 0);
    assert!(total(|s| s.messages.duplicates) > 0);
    assert!(total(|s| s.messages.reordered) > 0);
    assert!(total(|s| s.messages.corrupted) > 0);
    assert!(total(|s| s.messages.inbox.harness_dropped) > 0);
    for s in &one {
        let m = &s.messages;
        assert_eq!(m.offered, m.delivered + m.drops.total());
        // Every delivered frame (and copy) is either handed to an agent or dropped by the
        // harness as stale/duplicate, except frames still in flight when the episode ended
        // or addressed to agents that died.
        assert!(m.inbox.received + m.inbox.harness_dropped <= m.delivered + m.duplicates);
        // With one frame per sender kept, the agents never see a repeat.
        assert_eq!(m.inbox.duplicate, 0);
        assert_eq!(m.inbox.received, m.inbox.accepted);
    }
}

#[test]
fn garbled_payloads_reach_the_decoder_without_panics_and_are_counted() {
    let model = Model::new_checked(untrained_model(MAP)).unwrap();
    let radio = RadioConfig {
        ber: 0.05,
        frame_check: false,
        ..RadioConfig::default()
    };
    let swarm = Swarm::new(&model, cfg(radio)).unwrap();
    let runs = stats(&swarm, 3, 1);
    let corrupted: u64 = runs.iter().map(|s| s.messages.corrupted).sum();
    let delivered: u64 = runs.iter().map(|s| s.messages.delivered).sum();
    let accepted: u64 = runs.iter().map(|s| s.messages.inbox.accepted).sum();
    // 64 payload bits at 5 %: almost every frame is hit.
    assert!(corrupted > delivered / 2, "{corrupted} of {delivered}");
    assert!(runs.iter().all(|s| s.messages.drops.crc == 0));
    // Garbled payloads have the right length, so the agents decode and use them.
    assert!(accepted > 0);
    // Same BER with the frame check on: the corrupted frames are dropped instead.
    let checked = RadioConfig {
        ber: 0.05,
        ..RadioConfig::default()
    };
    let swarm = Swarm::new(&model, cfg(checked)).unwrap();
    let runs = stats(&swarm, 3, 1);
    assert!(runs.iter().map(|s| s.messages.drops.crc).sum::<u64>() > 0);
    assert!(runs.iter().all(|s| s.messages.corrupted == 0));
}

#[test]
fn over_limit_payload_is_refused_at_start_up_with_the_radio_error() {
    let spec = spec_for_map(&WorldConfig::new(MAP), 32, MsgBits::Eight, 1.0).unwrap();
    let (bytes, _) = build_random_model(&spec, 11);
    let model = Model::new_checked(&bytes).unwrap();
    let lora = RadioConfig::for_profile(Profile::LoraUs915Sf10);
    match Swarm::new(&model, cfg(lora)) {
        Err(SwarmError::Radio(RadioError::PayloadOverProfileLimit {
            profile,
            payload_bytes,
            limit,
        })) => {
            assert_eq!(profile, Profile::LoraUs915Sf10);
            assert_eq!((payload_bytes, limit), (32, 11));
        }
        Err(e) => panic!("wrong error: {e}"),
        Ok(_) => panic!("a 32-byte model on an 11-byte link was accepted"),
    }
    // The same model fits nrf24's 32 bytes and runs.
    let swarm = Swarm::new(&model, cfg(RadioConfig::for_profile(Profile::Nrf24))).unwrap();
    let s = swarm.run_episode(0, None).unwrap().stats;
    assert_eq!(
        s.messages.payload_bytes_on_air,
        32 * s.messages.frames_on_air
    );
}

#[test]
fn no_messages_delivers_nothing_and_matches_loss_one() {
    let model = Model::new_checked(untrained_model(MAP)).unwrap();
    let mut quiet = cfg(RadioConfig::default());
    quiet.no_messages = true;
    let swarm = Swarm::new(&model, quiet).unwrap();
    // Every agent's inbox is empty at every step (observed through the counters of every
    // agent step, and through the agents' own inbox statistics).
    let silent = stats(&swarm, 4, 2);
    for s in &silent {
        assert!(s.agent_steps > 0);
        assert_eq!(s.messages.inbox.received, 0);
        assert_eq!(s.messages.inbox.accepted, 0);
        assert_eq!(s.messages.inbox.empty, s.agent_steps);
        assert_eq!(s.messages.frames_on_air, 0);
        assert_eq!(s.messages.delivered, 0);
        assert_eq!(s.messages.suppressed, s.agent_steps);
    }
    let lost = RadioConfig {
        loss: 1.0,
        ..RadioConfig::default()
    };
    let swarm = Swarm::new(&model, cfg(lost)).unwrap();
    let dropped = stats(&swarm, 4, 2);
    for (a, b) in silent.iter().zip(&dropped) {
        assert_eq!(behaviour(a), behaviour(b));
        assert!(b.messages.frames_on_air > 0);
        assert_eq!(b.messages.delivered, 0);
        // Every offered frame is lost (or addressed to a dead teammate, which comes first).
        let d = &b.messages.drops;
        assert_eq!(d.loss + d.dead_receiver, b.messages.offered);
    }
    // And messages do change what the agents do: with delivery on, the trajectories differ.
    let swarm = Swarm::new(&model, cfg(RadioConfig::default())).unwrap();
    let talking = stats(&swarm, 4, 2);
    assert!(talking.iter().all(|s| s.messages.inbox.accepted > 0));
    assert!(talking
        .iter()
        .zip(&silent)
        .any(|(a, b)| a.action_checksum != b.action_checksum || a.cop != b.cop));
}

#[test]
fn a_model_for_another_map_or_preset_is_a_clear_error() {
    let other = Model::new_checked(untrained_model(MapId::O1R2VsR4)).unwrap();
    let e = Swarm::new(&other, cfg(RadioConfig::default()))
        .err()
        .expect("wrong map accepted");
    assert!(
        matches!(
            e,
            SwarmError::Adapter(AdapterError::ModelMismatch { field: "map", .. })
        ),
        "{e}"
    );
    let model = Model::new_checked(untrained_model(MAP)).unwrap();
    let mut hard = cfg(RadioConfig::default());
    hard.world = WorldConfig::hard(MAP);
    let e = Swarm::new(&model, hard)
        .err()
        .expect("hard preset accepted");
    assert!(
        matches!(
            e,
            SwarmError::Adapter(AdapterError::ModelMismatch {
                field: "obs_dim",
                ..
            })
        ),
        "{e}"
    );
    assert!(e.to_string().contains("hard preset"), "{e}");
}

#[test]
fn cop_error_and_hallucinations_are_scored_on_every_alive_agent_step() {
    let model = Model::new_checked(untrained_model(MAP)).unwrap();
    let swarm = Swarm::new(&model, cfg(RadioConfig::default())).unwrap();
    let s = swarm.run_episode(0, None).unwrap().stats;
    let ego = 71u64;
    assert_eq!(s.cop.n_seen + s.cop.n_tracked, s.agent_steps * ego);
    // The agent's own row (6 dims) is always seen.
    assert!(s.cop.n_seen >= s.agent_steps * 6);
    let units_per_step = 11 - 1 + 1;
    let h = s.hallucinations;
    assert!(h.within_sight + h.beyond_sight + h.missed <= s.agent_steps * units_per_step);
    assert!(s.cop.sum_sq_seen.is_finite() && s.cop.sum_sq_tracked.is_finite());
}

#[test]
fn non_wins_record_what_the_roach_had_left() {
    let model = Model::new_checked(untrained_model(MAP)).unwrap();
    let swarm = Swarm::new(&model, cfg(RadioConfig::default())).unwrap();
    let runs = swarm.run(6, 1, &|| {}).unwrap();
    for r in &runs {
        let s = &r.stats;
        // One roach: 145 HP, no shields (SC2 4.10 stats).
        assert_eq!(s.enemy_hp_max, 145.0, "episode {}", s.episode);
        assert!(
            (0.0..=145.0).contains(&s.enemy_hp_left),
            "{}",
            s.enemy_hp_left
        );
        assert_eq!(s.won, s.enemy_hp_left == 0.0, "episode {}", s.episode);
        assert_eq!(s.dead_enemies == 1, s.enemy_hp_left == 0.0);
    }
    let nw = swarm.summarize(&runs).non_wins;
    let lost: Vec<_> = runs.iter().filter(|r| !r.stats.won).collect();
    assert_eq!(nw.episodes, lost.len());
    assert_eq!(nw.enemy_hp_left_buckets.iter().sum::<usize>(), lost.len());
    let mean = lost
        .iter()
        .map(|r| f64::from(r.stats.enemy_hp_left))
        .sum::<f64>()
        / lost.len().max(1) as f64;
    assert!((nw.mean_enemy_hp_left - mean).abs() < 1e-9);
}

#[test]
fn a_radio_range_over_the_whole_map_is_warned_about() {
    let model = Model::new_checked(untrained_model(MAP)).unwrap();
    let warns = |range: Option<f32>, no_messages: bool| {
        let mut c = cfg(RadioConfig {
            profile: Profile::Ideal,
            range,
            ..RadioConfig::default()
        });
        c.no_messages = no_messages;
        let swarm = Swarm::new(&model, c).unwrap();
        swarm
            .warnings()
            .iter()
            .any(|w| w.contains("covers the whole map"))
    };
    // The ideal profile's default range is unlimited.
    assert!(warns(None, false));
    assert!(warns(Some(64.0), false));
    assert!(!warns(Some(16.0), false));
    // Nothing is heard anyway.
    assert!(!warns(None, true));
}
