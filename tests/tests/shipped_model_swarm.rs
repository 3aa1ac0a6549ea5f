//! The shipped models end to end across the deploy crates: `models/<map>.cop` parses with the
//! runtime, fits the world of `firmware_sim`, and its agents, talking only through the radio
//! emulator, play the same episodes for any thread count and win clearly more with messages
//! than without (the paper's message-dropping test; `models/1o_10b_vs_1r/swarm.md` measures
//! 81.4% vs 43.6% on 2,000 training episodes, `models/1o_2r_vs_4r/swarm.md` 89.3% vs 54.4%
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

/// `on_off(map)`, then at least `min_on` % wins with messages and at least `min_gap` points
/// more than without (binomial noise at 120 episodes is about +-5 points).
fn messages_matter(map: MapId, min_on: usize, min_gap: usize) {
    let (w_on, w_off) = on_off(map);
    assert!(
        w_on * 100 >= EPISODES * min_on,
        "{}: {w_on} wins of {EPISODES} with messages",
        map.name()
    );
    assert!(
        w_on * 100 >= (w_off * 100 + EPISODES * min_gap),
        "{}: messages on {w_on} vs off {w_off} wins of {EPISODES}",
        map.name()
    );
}

#[test]
fn the_shipped_model_plays_deterministically_and_its_messages_matter() {
    // A trained model, far above the untrained plumbing model (which wins nothing here);
    // measured 81.4% with and 43.6% without messages (models/1o_10b_vs_1r/swarm.md).
    messages_matter(MapId::O1B10VsR1, 25, 10);
}

#[test]
fn the_shipped_1o_2r_vs_4r_model_plays_deterministically_and_its_messages_matter() {
    // Measured 89.3% with and 54.4% without messages (models/1o_2r_vs_4r/swarm.md).
    messages_matter(MapId::O1R2VsR4, 70, 20);
}

#[test]
fn the_shipped_3s_vs_5z_model_plays_deterministically_and_its_messages_matter() {
    // Measured 93.05% with and 11.8% without messages on 20,000 training episodes
    // (models/3s_vs_5z/swarm.md).
    messages_matter(MapId::S3VsZ5, 80, 50);
}
