//! Host-side check of the agent stage's accounting: MACs follow the messages the agent
//! accepted, not the inbox length (issue 16: self, duplicate and out-of-range senders were
//! counted as if attention had run over them).

use fw_common::data::EpisodeHeader;
use fw_common::episode::{run, StackProbe};
use fw_common::{Counter, Meter};
use runtime::agent::{Agent, Payload, Received};
use runtime::model::Model;
use runtime::spec::{spec_1o_10b, MsgBits};
use runtime::testing::build_random_model;

struct NoCounter;
impl Counter for NoCounter {
    fn read(&self) -> u64 {
        0
    }
    fn instructions(&self, raw: u64) -> u64 {
        raw
    }
    fn method(&self) -> &'static str {
        "none"
    }
}

struct NoProbe;
impl StackProbe for NoProbe {
    fn paint(&self) -> usize {
        0
    }
    fn depth(&self, _top: usize) -> usize {
        0
    }
}

#[test]
fn macs_count_accepted_messages_only() {
    let spec = spec_1o_10b(8, MsgBits::Eight, 1.0);
    let (model_bytes, _) = build_random_model(&spec, 5);
    let model = Model::new_checked(&model_bytes).unwrap();
    let (o, a, s, b) = (
        spec.obs_dim as usize,
        spec.n_actions as usize,
        spec.ego_dim as usize,
        spec.msg_bytes as usize,
    );
    let payload = |v: u8| Payload::from_slice(&[v; 8][..b]).unwrap();
    let msg = |sender: u8| Received {
        sender,
        age: 1,
        payload: payload(sender.wrapping_mul(37)),
    };
    // Agent 0's inboxes: sender 1, its duplicate, itself and an out-of-range id (1 accepted of
    // 4); an empty one; three good senders (3 of 3).
    let inboxes = [
        vec![msg(1), msg(1), msg(0), msg(200)],
        vec![],
        vec![msg(1), msg(2), msg(3)],
    ];
    let s0 = vec![0.25f32; s];
    let mut host = Agent::new(&model, 0, &s0).unwrap();
    let mut file = Vec::new();
    EpisodeHeader {
        records: 1,
        steps: inboxes.len() as u16,
        obs_dim: o as u16,
        n_actions: a as u16,
        ego_dim: s as u16,
        msg_bytes: b as u16,
    }
    .write(&mut file);
    file.push(0);
    file.extend(s0.iter().flat_map(|v| v.to_le_bytes()));
    let mut want_macs = 0u64;
    let mut want_accepted = 0u32;
    for (t, inbox) in inboxes.iter().enumerate() {
        let obs: Vec<f32> = (0..o).map(|k| ((k + t) % 5) as f32 * 0.2).collect();
        let avail = vec![true; a];
        let out = host.step(&obs, &avail, inbox).unwrap();
        want_accepted += u32::from(out.inbox.accepted);
        want_macs += spec.macs_per_step_with(out.inbox.accepted as usize) as u64;
        file.extend(obs.iter().flat_map(|v| v.to_le_bytes()));
        file.extend(avail.iter().map(|&v| u8::from(v)));
        file.push(inbox.len() as u8);
        for m in inbox {
            file.extend([m.sender, m.age]);
            file.extend_from_slice(&m.payload);
        }
        file.push(out.action);
        file.extend_from_slice(&out.payload);
    }
    assert_eq!(want_accepted, 4);

    let counter = NoCounter;
    let meter = Meter::new(&counter);
    let ep = run(&meter, &NoProbe, &model_bytes, &file);
    assert!(ep.well_formed);
    assert_eq!((ep.records, ep.steps, ep.step_errors), (1, 3, 0));
    assert_eq!((ep.action_mismatches, ep.payload_mismatches), (0, 0));
    assert_eq!(ep.messages, 7);
    assert_eq!(ep.accepted, 4);
    assert_eq!(ep.macs, want_macs);
    assert_eq!(
        want_macs,
        (spec.macs_per_step_with(1) + spec.macs_per_step_with(0) + spec.macs_per_step_with(3))
            as u64
    );
}
