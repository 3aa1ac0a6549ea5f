//! The shipped models end to end across the deploy crates: `models/<map>.cop` parses with the
//! runtime, fits the world of `firmware_sim`, and its agents, talking only through the radio
//! emulator, play the same episodes for any thread count and win clearly more with messages
//! than without (the paper's message-dropping test; `models/1o_10b_vs_1r/swarm.md` measures
//! 74.4% vs 42.1% on 2,000 training episodes, `models/1o_2r_vs_4r/swarm.md` 89.3% vs 54.4%
//! and `models/3s_vs_5z/swarm.md` 93.05% vs 11.8% on 20,000).

use firmware_sim::laydown::Laydown;
use firmware_sim::radio::{Profile, RadioConfig};
use firmware_sim::swarm::{EpisodeStats, Swarm, SwarmConfig};
use firmware_sim::world::{MapId, WorldConfig};
use runtime::model::Model;

const EPISODES: usize = 120;

fn shipped(map: MapId) -> Vec<u8> {
    let path = format!(
        "{}/../models/{}.cop",
        env!("CARGO_MANIFEST_DIR"),
        map.name()
    );
    std::fs::read(path).expect("the shipped model file")
}

fn config(map: MapId, no_messages: bool) -> SwarmConfig {
    let radio = RadioConfig {
        profile: Profile::Ideal,
        // The range the model was trained with.
        range: Some(16.0),
        ..RadioConfig::default()
    };
    let mut c = SwarmConfig::new(
        WorldConfig::new(map),
        Laydown::builtin(map, "train").unwrap(),
        radio,
    );
    c.seed = 20_000;
    c.no_messages = no_messages;
    c
}

fn play(map: MapId, model: &Model<'_>, no_messages: bool, threads: usize) -> Vec<EpisodeStats> {
    let swarm = Swarm::new(model, config(map, no_messages)).unwrap();
    assert!(swarm.warnings().is_empty(), "{:?}", swarm.warnings());
    swarm
        .run(EPISODES, threads, &|| {})
        .unwrap()
        .into_iter()
        .map(|r| r.stats)
        .collect()
}

fn wins(s: &[EpisodeStats]) -> usize {
    s.iter().filter(|e| e.won).count()
}

/// Plays `map`'s shipped model on `train` with messages (1 and 2 threads) and without; checks
/// the two thread counts agree and every message-free episode ends properly; returns the wins
/// with and without messages.
fn on_off(map: MapId) -> (usize, usize) {
    let bytes = shipped(map);
    let model = Model::new_checked(&bytes).unwrap();
    assert_eq!(model.spec().msg_bytes, 8);

    let on = play(map, &model, false, 1);
    let on2 = play(map, &model, false, 2);
    let key = |s: &EpisodeStats| (s.won, s.steps, s.ret.to_bits(), s.action_checksum);
    assert_eq!(
        on.iter().map(key).collect::<Vec<_>>(),
        on2.iter().map(key).collect::<Vec<_>>(),
        "episodes differ between 1 and 2 threads"
    );

    let off = play(map, &model, true, 2);
    // Without messages nothing is delivered, yet every episode still ends properly.
    for s in &off {
        assert_eq!(s.messages.delivered, 0);
        assert!(s.won || s.timeout || s.dead_allies == map.n_agents());
    }
    (wins(&on), wins(&off))
}

#[test]
fn the_shipped_model_plays_deterministically_and_its_messages_matter() {
    let (w_on, w_off) = on_off(MapId::O1B10VsR1);
    // A trained model: far above the untrained plumbing model, which wins nothing here.
    assert!(
        w_on * 4 >= EPISODES,
        "{w_on} wins of {EPISODES} with messages"
    );
    // Binomial noise at 120 episodes is about +-5 points; the measured gap is 32
    // (models/1o_10b_vs_1r/swarm.md).
    assert!(
        w_on >= w_off + EPISODES / 10,
        "messages on {w_on} vs off {w_off} wins of {EPISODES}"
    );
}

#[test]
fn the_shipped_1o_2r_vs_4r_model_plays_deterministically_and_its_messages_matter() {
    let (w_on, w_off) = on_off(MapId::O1R2VsR4);
    // Measured 89.3% with and 54.4% without messages (models/1o_2r_vs_4r/swarm.md).
    assert!(
        w_on * 10 >= EPISODES * 7,
        "{w_on} wins of {EPISODES} with messages"
    );
    assert!(
        w_on >= w_off + EPISODES / 5,
        "messages on {w_on} vs off {w_off} wins of {EPISODES}"
    );
}

#[test]
fn the_shipped_3s_vs_5z_model_plays_deterministically_and_its_messages_matter() {
    let (w_on, w_off) = on_off(MapId::S3VsZ5);
    // Measured 93.05% with and 11.8% without messages on 20,000 training episodes
    // (models/3s_vs_5z/swarm.md).
    assert!(
        w_on * 10 >= EPISODES * 8,
        "{w_on} wins of {EPISODES} with messages"
    );
    assert!(
        w_on >= w_off + EPISODES / 2,
        "messages on {w_on} vs off {w_off} wins of {EPISODES}"
    );
}
