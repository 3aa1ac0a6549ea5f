//! The shipped model end to end across the deploy crates: `models/1o_10b_vs_1r.cop` parses with
//! the runtime, fits the world of `firmware_sim`, and its agents, talking only through the
//! radio emulator, play the same episodes for any thread count and win clearly more with
//! messages than without (the paper's message-dropping test; `docs/RESULTS.md` measures
//! 42.2% vs 14.1% on 2,000 training episodes).

use firmware_sim::laydown::Laydown;
use firmware_sim::radio::{Profile, RadioConfig};
use firmware_sim::swarm::{EpisodeStats, Swarm, SwarmConfig};
use firmware_sim::world::{MapId, WorldConfig};
use runtime::model::Model;

const MAP: MapId = MapId::O1B10VsR1;
const EPISODES: usize = 120;

fn shipped() -> Vec<u8> {
    let path = concat!(env!("CARGO_MANIFEST_DIR"), "/../models/1o_10b_vs_1r.cop");
    std::fs::read(path).expect("the shipped model file")
}

fn config(no_messages: bool) -> SwarmConfig {
    let radio = RadioConfig {
        profile: Profile::Ideal,
        // The range the model was trained with.
        range: Some(16.0),
        ..RadioConfig::default()
    };
    let mut c = SwarmConfig::new(
        WorldConfig::new(MAP),
        Laydown::builtin(MAP, "train").unwrap(),
        radio,
    );
    c.seed = 20_000;
    c.no_messages = no_messages;
    c
}

fn play(model: &Model<'_>, no_messages: bool, threads: usize) -> Vec<EpisodeStats> {
    let swarm = Swarm::new(model, config(no_messages)).unwrap();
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

#[test]
fn the_shipped_model_plays_deterministically_and_its_messages_matter() {
    let bytes = shipped();
    let model = Model::new_checked(&bytes).unwrap();
    assert_eq!(model.spec().msg_bytes, 8);

    let on = play(&model, false, 1);
    let on2 = play(&model, false, 2);
    let key = |s: &EpisodeStats| (s.won, s.steps, s.ret.to_bits(), s.action_checksum);
    assert_eq!(
        on.iter().map(key).collect::<Vec<_>>(),
        on2.iter().map(key).collect::<Vec<_>>(),
        "episodes differ between 1 and 2 threads"
    );

    let off = play(&model, true, 2);
    let (w_on, w_off) = (wins(&on), wins(&off));
    // A trained model: far above the untrained plumbing model, which wins nothing here.
    assert!(
        w_on * 4 >= EPISODES,
        "{w_on} wins of {EPISODES} with messages"
    );
    // Binomial noise at 120 episodes is about +-5 points; the measured gap is 28.
    assert!(
        w_on >= w_off + EPISODES / 10,
        "messages on {w_on} vs off {w_off} wins of {EPISODES}"
    );
    // Without messages nothing is delivered, yet every episode still ends properly.
    for s in &off {
        assert_eq!(s.messages.delivered, 0);
        assert!(s.won || s.timeout || s.dead_allies == 11);
    }
}
