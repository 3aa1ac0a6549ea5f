//! Gradient checks of the COP module's pieces against central finite differences, in f64:
//! LOP autoencoder, attention with masked senders, GRU tracker (and `h_0`), COP merge.
// tch networks and learner: the cargo feature `torch` (docs/TRAINER.md).
#![cfg(feature = "torch")]

use firmware_sim::world::MapId;
use tch::{nn, Device, Kind, Tensor};
use trainer::config::TrainConfig;
use trainer::export::world_dims;
use trainer::methods::cop::CopAgent;

fn agent() -> (nn::VarStore, CopAgent) {
    tch::manual_seed(5);
    let mut vs = nn::VarStore::new(Device::Cpu);
    let cfg = TrainConfig {
        method: "cop".into(),
        ..TrainConfig::default()
    };
    let a = CopAgent::new(&(vs.root() / "agent"), &world_dims(MapId::O1B10VsR1), &cfg).unwrap();
    vs.set_kind(Kind::Double);
    (vs, a)
}

fn rand(shape: &[i64]) -> Tensor {
    Tensor::randn(shape, (Kind::Double, Device::Cpu))
}

/// Checks d(sum(f(x) * r))/dx at `probes` coordinates of `x` against central differences.
fn check(name: &str, x: &Tensor, f: &dyn Fn(&Tensor) -> Tensor, probes: &[i64]) {
    let x = x.detach().set_requires_grad(true);
    let y0 = f(&x);
    let r = Tensor::randn_like(&y0);
    (&y0 * &r).sum(Kind::Double).backward();
    let g = x.grad().flatten(0, -1);
    let eps = 1e-6;
    for &p in probes {
        let p = p % x.numel() as i64;
        let xd = x.detach().flatten(0, -1);
        let plus = xd.copy();
        let _ = plus.get(p).f_add_scalar_(eps).unwrap();
        let minus = xd.copy();
        let _ = minus.get(p).f_sub_scalar_(eps).unwrap();
        let shape = x.size();
        let lp = (f(&plus.reshape(&shape)) * &r)
            .sum(Kind::Double)
            .double_value(&[]);
        let lm = (f(&minus.reshape(&shape)) * &r)
            .sum(Kind::Double)
            .double_value(&[]);
        let fd = (lp - lm) / (2.0 * eps);
        let an = g.double_value(&[p]);
        assert!(
            (fd - an).abs() <= 1e-6 + 1e-5 * fd.abs().max(an.abs()),
            "{name}[{p}]: analytic {an}, numeric {fd}"
        );
    }
}

fn probes(n: i64) -> Vec<i64> {
    (0..n).map(|i| i * 7919 + 13).collect()
}

#[test]
fn lop_autoencoder_gradients() {
    let (_vs, a) = agent();
    let obs = rand(&[2, 11, 84]);
    check("lop o'", &obs, &|o| a.lop(o).1, &probes(24));
    check("lop z", &obs, &|o| a.lop(o).0, &probes(24));
}

#[test]
fn attention_gradients_and_masking() {
    let (_vs, a) = agent();
    let (b, n) = (2, 11);
    let z = rand(&[b, n, 32]);
    let h = rand(&[b, n, 64]).tanh();
    let msgs = rand(&[b, n, 8]);
    // Random links, no self links; receiver 3 of world 0 gets nothing.
    tch::manual_seed(9);
    let link: Tensor = Tensor::rand([b, n, n], (Kind::Double, Device::Cpu))
        .gt(0.5)
        .to_kind(Kind::Double)
        * (1.0 - Tensor::eye(n, (Kind::Double, Device::Cpu)).unsqueeze(0));
    let _ = link.get(0).get(3).fill_(0.0);
    check(
        "att msgs",
        &msgs,
        &|m| a.attend(&z, &h, m, &link),
        &probes(40),
    );
    check(
        "att z",
        &z,
        &|zz| a.attend(zz, &h, &msgs, &link),
        &probes(20),
    );
    check(
        "att h",
        &h,
        &|hh| a.attend(&z, hh, &msgs, &link),
        &probes(20),
    );
    // An empty inbox gives z_cop = 0.
    let out = a.attend(&z, &h, &msgs, &link);
    assert_eq!(out.get(0).get(3).abs().max().double_value(&[]), 0.0);
    // A masked sender's message has no influence on the receiver.
    let m = msgs.detach().set_requires_grad(true);
    let out = a.attend(&z, &h, &m, &link);
    out.get(1).get(4).sum(Kind::Double).backward();
    let g = m
        .grad()
        .get(1)
        .abs()
        .sum_dim_intlist(-1, false, Kind::Double);
    for j in 0..n {
        let linked = link.double_value(&[1, 4, j]) > 0.5;
        let gj = g.double_value(&[j]);
        assert_eq!(gj == 0.0, !linked, "sender {j}: linked {linked}, grad {gj}");
    }
}

#[test]
fn tracker_gradients() {
    let (_vs, a) = agent();
    let (b, n) = (2, 11);
    let z = rand(&[b, n, 32]);
    let zc = rand(&[b, n, 32]);
    let la = Tensor::zeros([b, n, 7], (Kind::Double, Device::Cpu));
    let _ = la.get(0).get(2).get(5).fill_(1.0);
    let h = rand(&[b, n, 64]).tanh();
    check("gru h", &h, &|hh| a.track(&z, &zc, &la, hh), &probes(30));
    check("gru z", &z, &|zz| a.track(zz, &zc, &la, &h), &probes(30));
    check("gru zcop", &zc, &|c| a.track(&z, c, &la, &h), &probes(30));
    let s0 = rand(&[b, n, 71]);
    check("h0", &s0, &|s| a.initial_hidden(s), &probes(30));
    check("state dec", &h, &|hh| a.decode_state(hh), &probes(30));
}

#[test]
fn merge_gradients_follow_the_visibility_mask() {
    let (_vs, a) = agent();
    let mt = a.merge_tables().unwrap();
    let (b, n) = (2, 11);
    // Observations with some unit blocks zeroed (not visible).
    let obs = rand(&[b, n, 84]);
    let _ = obs.get(0).get(0).narrow(0, 4, 7).fill_(0.0); // agent 0 does not see the enemy
    let _ = obs.get(1).get(5).narrow(0, 11, 14).fill_(0.0); // agent 5 does not see allies 0, 1
    let ohat = rand(&[b, n, 84]);
    let s_hat = rand(&[b, n, 71]);
    check(
        "merge o'",
        &ohat,
        &|o| mt.merge(&obs, o, &s_hat),
        &probes(40),
    );
    check(
        "merge s'",
        &s_hat,
        &|s| mt.merge(&obs, &ohat, s),
        &probes(40),
    );
    let cop = mt.merge(&obs, &ohat, &s_hat);
    // Enemy health (ego dim 66) of agent 0 in world 0 is tracked: it equals s'.
    assert_eq!(
        cop.double_value(&[0, 0, 66]),
        s_hat.double_value(&[0, 0, 66])
    );
    // Agent 1 of world 0 sees the enemy (its block is random, non-zero): health from o'[4 + 4].
    assert_eq!(cop.double_value(&[0, 1, 66]), ohat.double_value(&[0, 1, 8]));
    // Cooldowns never come from the observation.
    assert_eq!(cop.double_value(&[0, 1, 1]), s_hat.double_value(&[0, 1, 1]));
    // Agent 5 in world 1 tracks ally 0 (ego dims 0..6) and sees ally 2 (x: o'[block + 2] * 9/32).
    assert_eq!(cop.double_value(&[1, 5, 2]), s_hat.double_value(&[1, 5, 2]));
    let x2 = ohat.double_value(&[1, 5, 11 + 2 * 7 + 2]) * f64::from(9.0f32 / 32.0);
    assert!((cop.double_value(&[1, 5, 2 * 6 + 2]) - x2).abs() < 1e-12);
    // The agent's own health comes from its own block; its own position from s'.
    assert_eq!(
        cop.double_value(&[1, 5, 5 * 6]),
        ohat.double_value(&[1, 5, 81])
    );
    assert_eq!(
        cop.double_value(&[1, 5, 5 * 6 + 2]),
        s_hat.double_value(&[1, 5, 5 * 6 + 2])
    );
}
