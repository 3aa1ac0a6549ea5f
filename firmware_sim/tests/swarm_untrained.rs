//! The shipped untrained models (`models/untrained/<map>.cop`) are exactly what the documented
//! command makes: `runtime::testing::build_random_model(spec_for_map(map), UNTRAINED_SEED)`.
//!
//! Regenerate them (after a model format or spec change) with
//! `COP_WRITE_UNTRAINED=1 cargo test -p firmware_sim --test swarm_untrained`.

use firmware_sim::adapter::spec_for_map;
use firmware_sim::swarm::{untrained_model, UNTRAINED_CLIP, UNTRAINED_MSG_BYTES, UNTRAINED_SEED};
use firmware_sim::world::{MapId, WorldConfig};
use runtime::model::Model;
use runtime::spec::MsgBits;
use runtime::testing::build_random_model;
use std::path::PathBuf;

fn path(map: MapId) -> PathBuf {
    PathBuf::from(env!("CARGO_MANIFEST_DIR"))
        .join("../models/untrained")
        .join(format!("{}.cop", map.name()))
}

#[test]
fn shipped_untrained_models_are_reproducible_and_valid() {
    let write = std::env::var("COP_WRITE_UNTRAINED").is_ok_and(|v| v == "1");
    for map in MapId::ALL {
        let spec = spec_for_map(
            &WorldConfig::new(map),
            UNTRAINED_MSG_BYTES,
            MsgBits::Eight,
            UNTRAINED_CLIP,
        )
        .unwrap();
        let (bytes, _) = build_random_model(&spec, UNTRAINED_SEED);
        assert!(!bytes.is_empty(), "{}: export failed", map.name());
        let m = Model::new_checked(&bytes).unwrap();
        assert_eq!(m.spec(), &spec);
        if write {
            std::fs::write(path(map), &bytes).unwrap();
            eprintln!("wrote {} ({} bytes)", path(map).display(), bytes.len());
            continue;
        }
        let shipped = std::fs::read(path(map)).unwrap();
        assert_eq!(
            shipped,
            bytes,
            "{} differs from what the command makes; regenerate (see this file's docs)",
            path(map).display()
        );
        // The embedded copy is the shipped file.
        assert_eq!(untrained_model(map), &shipped[..]);
    }
}

#[test]
fn spec_for_map_matches_the_runtime_reference_spec_on_1o_10b() {
    // runtime::spec::spec_1o_10b is the runtime's hand-written 1o_10b_vs_1r spec; its layout and
    // dims must agree with the one derived from the world.
    let ours = spec_for_map(&WorldConfig::new(MapId::O1B10VsR1), 8, MsgBits::Eight, 1.0).unwrap();
    let theirs = runtime::spec::spec_1o_10b(8, MsgBits::Eight, 1.0);
    assert_eq!(ours.obs_layout, theirs.obs_layout);
    assert_eq!(
        (ours.obs_dim, ours.ego_dim, ours.n_agents, ours.n_actions),
        (
            theirs.obs_dim,
            theirs.ego_dim,
            theirs.n_agents,
            theirs.n_actions
        )
    );
    assert_eq!(ours.merge.len(), theirs.merge.len());
    for (k, (a, b)) in ours.merge.iter().zip(theirs.merge.iter()).enumerate() {
        assert_eq!(a.unit, b.unit, "dim {k}");
        assert_eq!(a.other_offset, b.other_offset, "dim {k}");
        assert_eq!(a.own_offset, b.own_offset, "dim {k}");
        assert!((a.scale - b.scale).abs() < 1e-6, "dim {k}");
    }
}
