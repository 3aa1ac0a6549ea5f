//! Properties: arbitrary bytes never panic the parser, the decoder or an agent step.

use proptest::prelude::*;
use runtime::agent::{Agent, Received};
use runtime::codec::decode;
use runtime::model::Model;
use runtime::spec::{spec_1o_10b, MsgBits};
use runtime::testing::build_random_model;
use std::sync::OnceLock;

fn model_bytes() -> &'static [u8] {
    static B: OnceLock<Vec<u8>> = OnceLock::new();
    B.get_or_init(|| build_random_model(&spec_1o_10b(8, MsgBits::Eight, 2.0), 9).0)
}

proptest! {
    #[test]
    fn parser_never_panics_on_arbitrary_bytes(bytes in proptest::collection::vec(any::<u8>(), 0..4096)) {
        let _ = Model::new_checked(&bytes);
    }

    #[test]
    fn parser_never_panics_on_mutated_models(edits in proptest::collection::vec((any::<usize>(), any::<u8>()), 1..8), cut in any::<usize>()) {
        let mut b = model_bytes().to_vec();
        for (at, v) in edits {
            let n = b.len();
            b[at % n] = v;
        }
        let n = b.len();
        b.truncate(n - cut % 64);
        prop_assert!(Model::new_checked(&b).is_err());
    }

    #[test]
    fn decoder_gives_finite_values_or_a_length_error(payload in proptest::collection::vec(any::<u8>(), 0..40), four in any::<bool>()) {
        let bits = if four { MsgBits::Four } else { MsgBits::Eight };
        let clip = [0.5f32, 1.0, 2.0, 4.0, 1.0, 1.0, 1.0, 1.0];
        let mut out = [0f32; 8];
        match decode(&payload, &clip, bits, &mut out) {
            Ok(()) => prop_assert!(out.iter().zip(&clip).all(|(v, c)| v.is_finite() && v.abs() <= *c)),
            Err(_) => {
                let want = if four { 4 } else { 8 };
                prop_assert!(payload.len() != want)
            }
        }
    }

    #[test]
    fn agent_step_survives_garbage_inboxes(msgs in proptest::collection::vec((any::<u8>(), proptest::collection::vec(any::<u8>(), 0..32)), 0..16), obs_seed in any::<u64>()) {
        let model = Model::new_checked(model_bytes()).unwrap();
        let spec = model.spec().clone();
        let mut agent = Agent::new(&model, 3, &vec![0.1; spec.ego_dim as usize]).unwrap();
        let obs: Vec<f32> = (0..spec.obs_dim as u64).map(|i| ((obs_seed.wrapping_mul(i + 1) % 200) as f32 - 100.0) / 50.0).collect();
        let inbox: Vec<Received> = msgs.iter().map(|(s, p)| Received { sender: *s % 20, age: 1, payload: heapless::Vec::from_slice(p).unwrap() }).collect();
        let out = agent.step(&obs, &[true; 7], &inbox).unwrap();
        let st = out.inbox;
        prop_assert_eq!((st.accepted + st.wrong_len + st.bad_sender + st.duplicate) as usize, inbox.len());
        prop_assert!(agent.q_values().iter().all(|q| q.is_finite()));
        prop_assert_eq!(out.payload.len(), 8);
    }
}

proptest! {
    /// One agent slot reused in place (`Agent::blank`, then `start` per episode, any agent
    /// index) runs exactly like a fresh `Agent::new` for that index and initial state; a
    /// refused `start` leaves the agent as it was.
    #[test]
    fn a_blank_agent_started_in_place_steps_like_a_new_one(
        first in 0usize..11, second in 0usize..11, s0_seed in any::<u64>(), bad in 11usize..64,
    ) {
        let model = Model::new_checked(model_bytes()).unwrap();
        let spec = model.spec().clone();
        let e = spec.ego_dim as usize;
        let s0 = |k: u64| -> Vec<f32> {
            (0..e as u64).map(|i| ((s0_seed ^ k).wrapping_mul(i + 7) % 100) as f32 / 50.0 - 1.0).collect()
        };
        let obs: Vec<f32> = (0..spec.obs_dim as u64).map(|i| (i % 5) as f32 / 4.0).collect();
        let avail = [true; 7];
        let mut slot = Agent::blank(&model);
        for (index, k) in [(first, 1u64), (second, 2u64)] {
            slot.start(index, &s0(k)).unwrap();
            let mut fresh = Agent::new(&model, index, &s0(k)).unwrap();
            prop_assert_eq!(slot.hidden(), fresh.hidden());
            for _ in 0..3 {
                let a = slot.step(&obs, &avail, &[]).unwrap();
                let b = fresh.step(&obs, &avail, &[]).unwrap();
                prop_assert_eq!(a.action, b.action);
                prop_assert_eq!(a.payload, b.payload);
                prop_assert_eq!(slot.cop().values(), fresh.cop().values());
            }
        }
        let before = (slot.index(), slot.hidden().to_vec(), slot.last_action());
        prop_assert!(slot.start(bad, &s0(3)).is_err());
        prop_assert!(slot.start(0, &s0(3)[..e - 1]).is_err());
        prop_assert_eq!(before, (slot.index(), slot.hidden().to_vec(), slot.last_action()));
    }
}
