//! Export round trip: the fused COP network (and with the feature `torch` the tch one) and the
//! runtime's float reference (`runtime::host::FloatAgent`) built from the exported weights
//! compute the same Q values (within 1e-4), actions and message bytes, step by step through
//! world episodes; the spec
//! built from the world's layout matches the runtime's hand-written 1o_10b table; the written
//! file parses and the quantized agents agree with the float ones.

use firmware_sim::laydown::Laydown;
use firmware_sim::world::{MapId, World};
use runtime::codec;
use runtime::host::FloatWeights;
use runtime::spec::{spec_1o_10b, MsgBits, Spec};
use std::sync::Arc;
use trainer::config::TrainConfig;
use trainer::export::{
    build_model, calibrate_in_world, parity_in_world, seeds, spec_and_weights_fused, win_rate,
    world_dims, FloatTeam, FusedTeam, Harness, Msgs, QuantTeam, Team, WorldStep,
};
use trainer::fused::{FusedActor, FusedLearner};
use trainer::methods::cop::cop_spec;
use trainer::runner::Actor;
#[cfg(feature = "torch")]
use {
    tch::{Device, Tensor},
    trainer::export::{spec_and_weights, world_inputs, TchTeam},
    trainer::learner::Nets,
};

fn cfg(bytes: u8, bits: u32) -> TrainConfig {
    let mut c = TrainConfig {
        method: "cop".into(),
        map: "1o_10b_vs_1r".into(),
        ..TrainConfig::default()
    };
    c.cop.message_bytes = bytes;
    c.cop.message_bits = bits;
    c.cop.clip_init = 0.6;
    c
}

/// Serializes seeding and initialisation on torch's global generator: the tests of this file
/// run in parallel and each seeds it, so unguarded they would draw each other's weights.
#[cfg(feature = "torch")]
static TORCH_RNG: std::sync::Mutex<()> = std::sync::Mutex::new(());

#[cfg(feature = "torch")]
fn nets(c: &TrainConfig, seed: i64) -> Nets {
    let _g = TORCH_RNG.lock().unwrap_or_else(|e| e.into_inner());
    tch::manual_seed(seed);
    Nets::new(&world_dims(MapId::O1B10VsR1), c, Device::Cpu).unwrap()
}

/// Fresh fused networks of `c` with the seed `seed`.
fn fused(c: &TrainConfig, seed: u64) -> FusedLearner {
    let c = TrainConfig { seed, ..c.clone() };
    FusedLearner::new(world_dims(MapId::O1B10VsR1), &c).unwrap()
}

/// The float network the export tests start from: the tch one with the feature `torch` (as
/// these tests always did), else the fused one.
enum Float {
    #[cfg(feature = "torch")]
    Tch(Nets),
    #[cfg_attr(feature = "torch", allow(dead_code))]
    Fused(Box<FusedLearner>),
}

impl Float {
    fn new(c: &TrainConfig, seed: i64) -> Self {
        #[cfg(feature = "torch")]
        return Float::Tch(nets(c, seed));
        #[cfg(not(feature = "torch"))]
        Float::Fused(Box::new(fused(c, seed as u64)))
    }

    fn spec_and_weights(&self, c: &TrainConfig) -> (Spec, FloatWeights) {
        match self {
            #[cfg(feature = "torch")]
            Float::Tch(n) => spec_and_weights(n, MapId::O1B10VsR1, c).unwrap(),
            Float::Fused(l) => {
                spec_and_weights_fused(&l.nets, &l.params, MapId::O1B10VsR1, c).unwrap()
            }
        }
    }

    fn team(&self) -> Box<dyn Team + '_> {
        match self {
            #[cfg(feature = "torch")]
            Float::Tch(n) => Box::new(TchTeam::new(n.method.as_ref())),
            Float::Fused(l) => Box::new(FusedTeam::new(&l.nets, &l.params)),
        }
    }
}

fn laydown() -> Arc<Laydown> {
    Arc::new(Laydown::resolve(MapId::O1B10VsR1, "train").unwrap())
}

#[test]
fn world_layout_spec_equals_the_runtime_table() {
    let s = cop_spec(MapId::O1B10VsR1, &cfg(8, 8)).unwrap();
    let r = spec_1o_10b(8, MsgBits::Eight, 0.6);
    assert_eq!(s.obs_layout, r.obs_layout);
    assert_eq!(s.merge, r.merge);
    assert_eq!(s.weight_bytes(), 63_296);
    assert_eq!(s, r);
}

/// A trainer network stepped through a world beside the runtime's float agents.
trait NetUnderTest {
    fn reset(&mut self, world: &World);
    /// Q values `[N, A]` and the messages sent `[N, M]` at step `t` after the actions `last`.
    fn step(&mut self, world: &World, t: usize, last: &[Option<usize>]) -> (Vec<f32>, Vec<f32>);
    /// Replaces the messages just sent (what the next step reads) with `m` (`[N, M]`).
    fn set_sent(&mut self, m: &[f32]);
}

struct FusedNet<'a> {
    actor: FusedActor<'a>,
    q: Vec<f32>,
}

impl NetUnderTest for FusedNet<'_> {
    fn reset(&mut self, world: &World) {
        let n = world.n_agents();
        let s0: Vec<f32> = (0..n).flat_map(|i| world.ego_s0(i).to_vec()).collect();
        self.actor.begin(1, &s0);
    }
    fn step(&mut self, world: &World, t: usize, last: &[Option<usize>]) -> (Vec<f32>, Vec<f32>) {
        let inp = WorldStep::of(world, t, last);
        self.actor.step(&inp.view(), &mut self.q);
        (self.q.clone(), self.actor.cop_carry_mut().sent.clone())
    }
    fn set_sent(&mut self, m: &[f32]) {
        self.actor.cop_carry_mut().sent.copy_from_slice(m);
    }
}

#[cfg(feature = "torch")]
struct TchNet<'a> {
    nets: &'a Nets,
    carry: Vec<Tensor>,
}

#[cfg(feature = "torch")]
impl NetUnderTest for TchNet<'_> {
    fn reset(&mut self, world: &World) {
        let n = world.n_agents();
        let s0: Vec<f32> = (0..n).flat_map(|i| world.ego_s0(i).to_vec()).collect();
        self.carry = tch::no_grad(|| {
            self.nets
                .method
                .initial_carry(&Tensor::from_slice(&s0).reshape([1, n as i64, 71]))
        });
    }
    fn step(&mut self, world: &World, t: usize, last: &[Option<usize>]) -> (Vec<f32>, Vec<f32>) {
        let inp = world_inputs(world, t, last);
        let out = tch::no_grad(|| self.nets.method.step(&inp, &self.carry));
        let q = Vec::<f32>::try_from(out.q.flatten(0, -1)).unwrap();
        // The message the tch network sent.
        let sent = Vec::<f32>::try_from(out.carry[1].flatten(0, -1)).unwrap();
        self.carry = out.carry;
        (q, sent)
    }
    fn set_sent(&mut self, m: &[f32]) {
        let n = self.carry[1].size()[1];
        self.carry[1] = Tensor::from_slice(m).reshape([1, n, -1]);
    }
}

/// Steps `net` beside the runtime's float agents of `(spec, w)` through world episodes: the
/// same Q values (within 1e-4), actions and (but for rare one-code flips at a rounding
/// boundary) message bytes. Returns (steps, max |dq|, flips, message elements).
fn check_against_the_float_reference(
    net: &mut dyn NetUnderTest,
    spec: &Spec,
    w: &FloatWeights,
    c: &TrainConfig,
) -> (usize, f32, usize, usize) {
    let mut h = Harness::new(
        MapId::O1B10VsR1,
        laydown(),
        c.cop.comm_range,
        spec.msg_bytes as usize,
    )
    .unwrap();
    let (mut steps, mut max_err) = (0usize, 0.0f32);
    let (mut flips, mut elems) = (0usize, 0usize);
    for seed in seeds(3, "roundtrip", 3) {
        h.reset(seed).unwrap();
        let mut ft = FloatTeam::new(spec, w, false);
        ft.reset(h.world()).unwrap();
        let n = h.world().n_agents();
        net.reset(h.world());
        let mut radio = h.radio().unwrap();
        let mut inbox: Vec<Msgs> = vec![Vec::new(); n];
        let mut last = vec![None; n];
        for t in 0..h.limit() {
            let (q, sent) = net.step(h.world(), t, &last);
            let (fa, fp) = ft.act(h.world(), t, &inbox).unwrap();
            let m = spec.msg_elems();
            let mut all_dec = Vec::with_capacity(n * m);
            for i in 0..n {
                for a in 0..7 {
                    max_err = max_err.max((q[i * 7 + a] - ft.last_q[i][a]).abs());
                }
                let mut dec = vec![0f32; m];
                codec::decode(&fp[i], &spec.msg_clip, spec.msg_bits, &mut dec).unwrap();
                for (k, (&a, &b)) in sent[i * m..(i + 1) * m].iter().zip(&dec).enumerate() {
                    if a != b {
                        // A raw value within float rounding of a code boundary may round
                        // either way in the two implementations: at most one code apart,
                        // and rare.
                        let step = 2.0 * spec.msg_clip[k] / spec.msg_bits.max_code() as f32;
                        assert!(
                            ((a - b).abs() - step).abs() < 1e-5,
                            "message of agent {i} at step {t}, element {k}: {a} vs {b}"
                        );
                        flips += 1;
                    }
                }
                all_dec.extend_from_slice(&dec);
                elems += m;
            }
            // Both teams go on with the float team's payloads (what the radio carries).
            net.set_sent(&all_dec);
            let actions: Vec<usize> = (0..n)
                .map(|i| {
                    let mut avail = vec![false; 7];
                    h.world().avail_actions_into(i, &mut avail);
                    trainer::runner::greedy_action(&q[i * 7..(i + 1) * 7], &avail).unwrap()
                })
                .collect();
            assert_eq!(actions, fa, "step {t}");
            steps += 1;
            // Deliver the float agents' payloads (equal to the network's, checked above).
            let (pos, alive) = h.positions();
            let outgoing: Vec<Option<&[u8]>> = fp
                .iter()
                .zip(&alive)
                .map(|(p, &a)| a.then_some(p.as_slice()))
                .collect();
            radio.step(t as u32, &pos, &alive, &outgoing).unwrap();
            inbox = (0..n)
                .map(|i| {
                    radio
                        .inbox(i)
                        .map(|d| (d.sender, d.payload.to_vec()))
                        .collect()
                })
                .collect();
            last = actions.iter().map(|&a| Some(a)).collect();
            if h.step(&actions).terminated {
                break;
            }
        }
    }
    (steps, max_err, flips, elems)
}

fn assert_round_trip(label: &str, (steps, max_err, flips, elems): (usize, f32, usize, usize)) {
    assert!(steps > 20);
    assert!(
        flips * 1000 <= elems,
        "{label}: {flips} of {elems} message elements one code apart"
    );
    assert!(max_err < 1e-4, "{label}: max |q - q_float| = {max_err}");
    eprintln!(
        "{label}: {steps} steps, max |q - q_float| = {max_err:e}, \
         {flips} of {elems} message elements one code apart"
    );
}

/// The fused network (what trains COP by default, and what `eval` and `export` run without
/// the feature `torch`) against the runtime's float reference.
#[test]
fn fused_forward_equals_the_float_reference() {
    for (bytes, bits, heads) in [(8u8, 8u32, 1u8), (16, 4, 4)] {
        let c = cfg(bytes, bits);
        let l = fused(&c, 21);
        let (spec, w) = spec_and_weights_fused(&l.nets, &l.params, MapId::O1B10VsR1, &c).unwrap();
        assert_eq!(spec.heads, heads);
        let mut net = FusedNet {
            actor: FusedActor::new(&l.nets, &l.params),
            q: Vec::new(),
        };
        let r = check_against_the_float_reference(&mut net, &spec, &w, &c);
        assert_round_trip(&format!("fused B={bytes} bits={bits}"), r);
    }
}

#[cfg(feature = "torch")]
#[test]
fn tch_forward_equals_the_float_reference() {
    for (bytes, bits, heads) in [(8u8, 8u32, 1u8), (16, 4, 4)] {
        let c = cfg(bytes, bits);
        let nets = nets(&c, 21);
        let (spec, w) = spec_and_weights(&nets, MapId::O1B10VsR1, &c).unwrap();
        assert_eq!(spec.heads, heads);
        let mut net = TchNet {
            nets: &nets,
            carry: Vec::new(),
        };
        let r = check_against_the_float_reference(&mut net, &spec, &w, &c);
        assert_round_trip(&format!("tch B={bytes} bits={bits}"), r);
    }
}

#[test]
fn exported_model_parses_and_agrees_with_the_float_model() {
    let c = cfg(8, 8);
    let float = Float::new(&c, 22);
    let (spec, w) = float.spec_and_weights(&c);
    let lay = laydown();
    let cal = calibrate_in_world(
        &spec,
        &w,
        MapId::O1B10VsR1,
        lay.clone(),
        c.cop.comm_range,
        &seeds(1, "cal", 16),
    )
    .unwrap();
    let bytes = build_model(&spec, &w, &cal).unwrap();
    let model = runtime::model::Model::new_checked(&bytes).unwrap();
    assert_eq!(model.spec(), &spec);
    let p = parity_in_world(
        &spec,
        &w,
        &bytes,
        MapId::O1B10VsR1,
        lay.clone(),
        c.cop.comm_range,
        &seeds(2, "par", 8),
    )
    .unwrap();
    eprintln!(
        "untrained model parity: {:.4} of {} steps, mean |dQ| {:.5}",
        p.share(),
        p.steps,
        p.mean_abs_q_err
    );
    // An untrained network has near-tied Q values, so this bound is looser than the 97% a
    // trained model is held to (reported by `cop-train export`).
    assert!(p.share() >= 0.9, "agreement {}", p.share());
    // Win rates of the float model and the exported model on the same episodes.
    let s = seeds(3, "wr", 16);
    let (wq, _) = win_rate(
        MapId::O1B10VsR1,
        lay.clone(),
        c.cop.comm_range,
        8,
        &s,
        || Box::new(QuantTeam::new(&model)),
    )
    .unwrap();
    let mut h = Harness::new(MapId::O1B10VsR1, lay, c.cop.comm_range, 8).unwrap();
    let mut wf = 0.0;
    for &sd in &s {
        let mut team = float.team();
        wf += f64::from(u8::from(
            trainer::export::run_episode(&mut h, team.as_mut(), sd)
                .unwrap()
                .info
                .won,
        ));
    }
    wf /= s.len() as f64;
    eprintln!("win rate over {} episodes: float {wf}, int8 {wq}", s.len());
    assert!((wf - wq).abs() <= 0.25);
}

#[test]
fn atomic_write_replaces_the_file() {
    let dir = tempfile::tempdir().unwrap();
    let p = dir.path().join("m.cop");
    trainer::export::write_atomic(&p, b"first").unwrap();
    trainer::export::write_atomic(&p, b"second").unwrap();
    assert_eq!(std::fs::read(&p).unwrap(), b"second");
    assert!(!dir.path().join("m.cop.tmp").exists());
}

#[test]
fn gptq_export_parses_and_lowers_the_weight_rounding_error() {
    use trainer::export::{agreement_in_world, build_model_gptq, record_in_world};
    let c = cfg(8, 8);
    let (spec, w) = Float::new(&c, 23).spec_and_weights(&c);
    let lay = laydown();
    let range = c.cop.comm_range;
    let (cal, grams) = record_in_world(
        &spec,
        &w,
        MapId::O1B10VsR1,
        lay.clone(),
        range,
        &seeds(1, "cal", 12),
    )
    .unwrap();
    // Every layer saw inputs on the calibration rollouts.
    for l in runtime::spec::Layer::ALL {
        assert!(grams.get(l).is_some_and(|g| g.n > 0), "{l:?}");
    }
    let (bytes, rounded) = build_model_gptq(&spec, &w, &cal, &grams).unwrap();
    let model = runtime::model::Model::new_checked(&bytes).unwrap();
    assert_eq!(model.spec(), &spec);
    assert_eq!(bytes.len(), build_model(&spec, &w, &cal).unwrap().len());
    assert_ne!(bytes, build_model(&spec, &w, &cal).unwrap());
    // Float agents on the GPTQ-rounded weights stay closer to the float model than agents on
    // round-to-nearest weights (fresh episodes, not the calibration ones).
    let s = seeds(2, "par", 6);
    let nearest = w.int8_rounded();
    let err = |ww: &runtime::host::FloatWeights| {
        agreement_in_world(
            &spec,
            &w,
            || FloatTeam::new(&spec, ww, false),
            MapId::O1B10VsR1,
            lay.clone(),
            range,
            &s,
        )
        .unwrap()
        .mean_abs_q_err
    };
    let (e_gptq, e_near) = (err(&rounded), err(&nearest));
    eprintln!("weights-only mean |dQ|: gptq {e_gptq:.6}, nearest {e_near:.6}");
    assert!(e_gptq < e_near, "gptq {e_gptq} vs nearest {e_near}");
    // The quantized runtime agents still parse and act on this model.
    let p = parity_in_world(&spec, &w, &bytes, MapId::O1B10VsR1, lay, range, &s).unwrap();
    assert!(p.steps > 0 && p.share() >= 0.9, "agreement {}", p.share());
}
