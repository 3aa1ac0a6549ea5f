//! The message contract of the baselines on 1o_10b_vs_1r's dims: message sizes (raw, float and
//! budgeted), budgeted messages exactly on the runtime codec's grid within the COP byte budget,
//! and radio masking: the inputs (and carried state) of an out-of-range or dead sender cannot
//! change a receiver's Q values, while an in-range sender's can. QMIX_wState: the `s0` variant
//! never reads the global state, the `st` variant does.
// tch networks and learner: the cargo feature `torch` (docs/TRAINER.md).
#![cfg(feature = "torch")]

use std::sync::{Mutex, MutexGuard};
use tch::{nn, Device, Kind, Tensor};
use trainer::config::{TrainConfig, WStateKind};
use trainer::env::EnvDims;
use trainer::methods::cop::{dequantize_codes, message_codes};
use trainer::methods::qmix_att::{Budget, QmixAttAgent};
use trainer::methods::{self, masia, ndq, qmix_wstate, tarmac, Method, StepInputs};

/// torch's random generator is process-global and libtest runs this file's tests on parallel
/// threads: tests that reseed it (NDQ's sampled messages) hold this lock so that no other test
/// draws from the generator in between.
static TORCH_RNG: Mutex<()> = Mutex::new(());

fn torch_rng() -> MutexGuard<'static, ()> {
    TORCH_RNG.lock().unwrap_or_else(|e| e.into_inner())
}

fn dims() -> EnvDims {
    let f = trainer::sim::factory("1o_10b_vs_1r", "train").unwrap();
    f(0).unwrap().dims()
}

const B: i64 = 2;

/// Agent 0 receives; agent 1 is in range (distance 5 < 16), agent 2 out of range (distance
/// 30), agent 3 is dead next to agent 0; the rest sit far away (distance 100+).
fn inputs(d: &EnvDims, seed: i64) -> StepInputs {
    tch::manual_seed(seed);
    let (n, a) = (d.n_agents as i64, d.n_actions as i64);
    let mut pos = vec![0f32; (B * n * 2) as usize];
    let mut alive = vec![1f32; (B * n) as usize];
    for b in 0..B as usize {
        let at = |i: usize| (b * n as usize + i) * 2;
        pos[at(1)] = 5.0;
        pos[at(2)] = 30.0;
        pos[at(3)] = 1.0;
        alive[b * n as usize + 3] = 0.0;
        for i in 4..n as usize {
            pos[at(i)] = 100.0 + 20.0 * i as f32;
            pos[at(i) + 1] = 50.0;
        }
    }
    let fl = (Kind::Float, Device::Cpu);
    StepInputs {
        obs: Tensor::randn([B, n, d.obs_dim as i64], fl),
        last_action: Tensor::randint(a, [B, n], (Kind::Int64, Device::Cpu))
            .one_hot(a)
            .to_kind(Kind::Float),
        avail: Tensor::ones([B, n, a], (Kind::Bool, Device::Cpu)),
        state: Tensor::randn([B, d.state_dim as i64], fl),
        ego: Tensor::randn([B, n, d.ego_dim as i64], fl),
        vis: Tensor::zeros([B, n, d.n_units as i64], fl),
        pos: Tensor::from_slice(&pos).reshape([B, n, 2]),
        alive: Tensor::from_slice(&alive).reshape([B, n]),
        t: 3,
    }
}

/// Replaces agent `j`'s rows of `x` (`[B, N, ...]`) with fresh random values.
fn perturb(x: &Tensor, j: i64, seed: i64) -> Tensor {
    tch::manual_seed(seed);
    let y = x.copy();
    let row = y.narrow(1, j, 1);
    let fresh = row.randn_like() * 3.0;
    tch::no_grad(|| row.shallow_clone().copy_(&fresh));
    y
}

fn with_sender_changed(inp: &StepInputs, j: i64, seed: i64) -> StepInputs {
    let a = inp.last_action.size()[2];
    let mut la = inp.last_action.copy();
    let other = (inp.last_action.narrow(1, j, 1).argmax(2, false) + 1).remainder(a);
    tch::no_grad(|| {
        la.narrow(1, j, 1)
            .copy_(&other.one_hot(a).to_kind(Kind::Float))
    });
    la = la.detach();
    StepInputs {
        obs: perturb(&inp.obs, j, seed),
        last_action: la,
        avail: inp.avail.copy(),
        state: inp.state.copy(),
        ego: inp.ego.copy(),
        vis: inp.vis.copy(),
        pos: inp.pos.copy(),
        alive: inp.alive.copy(),
        t: inp.t,
    }
}

/// A carry with random rows (so a sender's carried state is not trivially zero).
fn random_carry(m: &dyn Method, d: &EnvDims) -> Vec<Tensor> {
    tch::manual_seed(99);
    let s0 = Tensor::randn(
        [B, d.n_agents as i64, d.ego_dim as i64],
        (Kind::Float, Device::Cpu),
    );
    m.initial_carry(&s0)
        .iter()
        .map(|c| {
            if c.size().len() == 3 {
                c.randn_like()
            } else {
                c.copy()
            }
        })
        .collect()
}

/// Q values of agent 0 `[B, A]`, with torch's generator reset so stochastic messages (NDQ)
/// draw the same noise.
fn q0(m: &dyn Method, inp: &StepInputs, carry: &[Tensor]) -> Tensor {
    tch::manual_seed(1234);
    tch::no_grad(|| m.step(inp, carry).q.select(1, 0))
}

fn max_diff(a: &Tensor, b: &Tensor) -> f64 {
    (a - b).abs().max().double_value(&[])
}

/// Sender 2 (out of range) and sender 3 (dead) cannot change receiver 0's Q values, inputs or
/// carried state; sender 1 (in range) does.
fn check_masking(m: &dyn Method, d: &EnvDims, label: &str) {
    let inp = inputs(d, 7);
    let carry = random_carry(m, d);
    let base = q0(m, &inp, &carry);
    for (j, seed) in [(2, 21), (3, 22)] {
        let changed = with_sender_changed(&inp, j, seed);
        let carry_j: Vec<Tensor> = carry
            .iter()
            .map(|c| {
                if c.size().len() == 3 {
                    perturb(c, j, seed + 100)
                } else {
                    c.copy()
                }
            })
            .collect();
        assert_eq!(
            max_diff(&base, &q0(m, &changed, &carry_j)),
            0.0,
            "{label}: sender {j} (out of range / dead) changed receiver 0's Q"
        );
    }
    let changed = with_sender_changed(&inp, 1, 23);
    assert!(
        max_diff(&base, &q0(m, &changed, &carry)) > 1e-6,
        "{label}: the in-range sender 1 does not reach receiver 0"
    );
}

fn build(cfg: &TrainConfig, d: &EnvDims) -> (nn::VarStore, Box<dyn Method>) {
    tch::manual_seed(3);
    let vs = nn::VarStore::new(Device::Cpu);
    let m = methods::build(&cfg.method, &(vs.root() / "agent"), d, cfg).unwrap();
    (vs, m)
}

fn cfg(method: &str, budget: bool) -> TrainConfig {
    let mut c = TrainConfig {
        method: method.into(),
        ..TrainConfig::default()
    };
    c.qmix_att.budget = budget;
    c.tarmac.budget = budget;
    c.ndq.budget = budget;
    c.masia.budget = budget;
    c
}

#[test]
fn out_of_range_and_dead_senders_are_masked() {
    let _rng = torch_rng();
    tch::set_num_threads(1);
    let d = dims();
    for method in ["qmix-att", "tarmac", "ndq", "masia"] {
        for budget in [false, true] {
            let c = cfg(method, budget);
            let (_vs, m) = build(&c, &d);
            check_masking(m.as_ref(), &d, &format!("{method} budget={budget}"));
        }
    }
}

#[test]
fn message_sizes_without_a_budget() {
    let _rng = torch_rng();
    tch::set_num_threads(1);
    let d = dims();
    let n = d.n_agents as i64;
    let raw = (d.obs_dim + d.n_agents + d.n_actions) as i64;
    let inp = inputs(&d, 8);
    for (method, width) in [
        ("qmix-att", raw),
        ("tarmac", 32 + 10),
        ("ndq", 3 * n),
        ("masia", raw),
    ] {
        let (_vs, m) = build(&cfg(method, false), &d);
        let carry = m.initial_carry(&inp.ego);
        let out = tch::no_grad(|| m.step(&inp, &carry));
        assert_eq!(out.aux[0].size(), vec![B, n, width], "{method}");
        assert_eq!(out.q.size(), vec![B, n, d.n_actions as i64], "{method}");
    }
    // The typed constructors agree on the widths.
    let c = cfg("tarmac", false);
    let vs = nn::VarStore::new(Device::Cpu);
    assert_eq!(
        tarmac::TarmacAgent::new(&vs.root(), &d, &c)
            .unwrap()
            .message_dim(),
        42
    );
    assert_eq!(
        ndq::NdqAgent::new(&(vs.root() / "n"), &d, &c)
            .unwrap()
            .message_dim(),
        3 * n
    );
}

/// Budgeted messages have exactly `M = B * 8 / bits` elements and every element is a value the
/// runtime codec decodes from a code, for the clips the method holds.
fn check_on_grid(sent: &Tensor, budget: &Budget, m_expected: i64, label: &str) {
    assert_eq!(budget.m(), m_expected, "{label}");
    assert_eq!(*sent.size().last().unwrap(), m_expected, "{label}");
    let clip = budget.clip().detach();
    let codes = message_codes(&sent.detach(), &clip, budget.bits());
    let back = dequantize_codes(&codes, &clip, budget.bits());
    assert_eq!(
        max_diff(&back, &sent.detach()),
        0.0,
        "{label}: off the codec grid"
    );
    let max_code = budget.bits().max_code() as f64;
    assert!(codes.max().double_value(&[]) <= max_code, "{label}");
}

#[test]
fn budgeted_messages_fit_the_cop_byte_budget_on_the_codec_grid() {
    let _rng = torch_rng();
    tch::set_num_threads(1);
    let d = dims();
    let inp = inputs(&d, 9);
    for (bytes, bits) in [(8u8, 8u32), (4, 4), (16, 8)] {
        let m_el = bytes as i64 * 8 / bits as i64;
        let mut c = cfg("x", true);
        c.cop.message_bytes = bytes;
        c.cop.message_bits = bits;
        let label = |m: &str| format!("{m} B={bytes} bits={bits}");
        let vs = nn::VarStore::new(Device::Cpu);
        let att = QmixAttAgent::new(&(vs.root() / "att"), &d, &c).unwrap();
        let tm = tarmac::TarmacAgent::new(&(vs.root() / "tm"), &d, &c).unwrap();
        let nd = ndq::NdqAgent::new(&(vs.root() / "nd"), &d, &c).unwrap();
        let ma = masia::MasiaAgent::new(&(vs.root() / "ma"), &d, &c).unwrap();
        let cases: [(&dyn Method, &Budget, &str); 4] = [
            (&att, att.budget().unwrap(), "qmix-att"),
            (&tm, tm.budget().unwrap(), "tarmac"),
            (&nd, nd.budget().unwrap(), "ndq"),
            (&ma, ma.budget().unwrap(), "masia"),
        ];
        for (m, bg, name) in cases {
            let carry = m.initial_carry(&inp.ego);
            let out = tch::no_grad(|| m.step(&inp, &carry));
            check_on_grid(&out.aux[0], bg, m_el, &label(name));
        }
    }
}

#[test]
fn qmix_wstate_s0_reads_only_s0_and_st_reads_the_state() {
    let _rng = torch_rng();
    tch::set_num_threads(1);
    let d = dims();
    let inp = inputs(&d, 10);
    let vs = nn::VarStore::new(Device::Cpu);
    let c = TrainConfig::default();
    for kind in [WStateKind::S0, WStateKind::St] {
        let m = qmix_wstate::QmixWStateAgent::new(&(vs.root() / format!("{kind:?}")), &d, &c, kind);
        let carry = m.initial_carry(&inp.ego);
        let q = |i: &StepInputs, c: &[Tensor]| tch::no_grad(|| m.step(i, c).q);
        let base = q(&inp, &carry);
        let mut other_state = with_sender_changed(&inp, 0, 1);
        other_state.obs = inp.obs.copy();
        other_state.last_action = inp.last_action.copy();
        other_state.state = inp.state.randn_like();
        let d_state = max_diff(&base, &q(&other_state, &carry));
        let other_s0 = m.initial_carry(&inp.ego.randn_like());
        let d_s0 = max_diff(&base, &q(&inp, &other_s0));
        match kind {
            WStateKind::S0 => {
                assert_eq!(d_state, 0.0, "s0 variant read the global state");
                assert!(d_s0 > 1e-6, "s0 variant ignores s0");
            }
            WStateKind::St => {
                assert!(d_state > 1e-6, "st variant ignores the state");
                assert_eq!(d_s0, 0.0, "st variant read s0");
            }
        }
        assert_eq!(
            m.name(),
            if kind == WStateKind::S0 {
                "qmix-wstate-s0"
            } else {
                "qmix-wstate-st"
            }
        );
    }
}
