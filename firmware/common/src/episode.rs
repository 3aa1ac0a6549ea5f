//! The agent stage: runs `runtime::agent::Agent` over the recorded inputs of `episode.bin`
//! and compares every action and payload with the host's golden outputs.

use runtime::agent::{Agent, Inbox, Payload, Received};
use runtime::model::Model;
use runtime::spec::{MAX_ACTIONS, MAX_EGO, MAX_MSG_BYTES, MAX_OBS};

use crate::data::{EpisodeHeader, Reader};
use crate::{Counter, Meter};

/// Outcome of [`run`].
#[derive(Clone, Copy, Debug, Default)]
pub struct EpisodeRun {
    /// False if the model or the episode file was rejected or malformed, or the header does
    /// not match the model.
    pub well_formed: bool,
    /// Agent episodes run (one `Agent::new` region each, followed by its step regions).
    pub records: u32,
    /// Agent steps run.
    pub steps: u32,
    /// Steps whose action differs from the golden one.
    pub action_mismatches: u32,
    /// Steps whose payload differs from the golden one.
    pub payload_mismatches: u32,
    /// Steps that returned an error.
    pub step_errors: u32,
    /// Sum, min and max of the per-step instruction counts.
    pub step_instr_sum: u64,
    /// Fewest instructions of one step.
    pub step_instr_min: u64,
    /// Most instructions of one step.
    pub step_instr_max: u64,
    /// Instructions of the last `Agent::new` (includes the initial-state encoder).
    pub init_instr: u64,
    /// Deepest stack use of one `Agent::step` call below its caller's frame, in bytes.
    pub step_stack_bytes: usize,
    /// Messages in all inboxes.
    pub messages: u32,
    /// Messages the agent accepted (`InboxStats::accepted` summed over the steps).
    pub accepted: u32,
    /// Multiply-accumulates of all steps (`Spec::macs_per_step_with` each step's accepted
    /// messages: rejected ones cost no K/V or attention MACs).
    pub macs: u64,
}

/// Stack probe for the step stack depth: paints below the current stack pointer, returns
/// the painted-from address; [`StackProbe::depth`] scans after the call.
pub trait StackProbe {
    /// Paints the free stack below the caller; returns the top of the painted range.
    fn paint(&self) -> usize;
    /// Bytes of the painted range (top returned by `paint`) that were used since.
    fn depth(&self, top: usize) -> usize;
}

fn read_step<'a>(
    r: &mut Reader<'a>,
    h: &EpisodeHeader,
    obs: &mut [f32; MAX_OBS],
    avail: &mut [bool; MAX_ACTIONS],
    inbox: &mut Inbox,
) -> Option<(u8, &'a [u8])> {
    for v in obs.iter_mut().take(h.obs_dim as usize) {
        *v = r.f32()?;
    }
    for v in avail.iter_mut().take(h.n_actions as usize) {
        *v = r.u8()? != 0;
    }
    inbox.clear();
    let n = r.u8()?;
    for _ in 0..n {
        let sender = r.u8()?;
        let age = r.u8()?;
        let payload = Payload::from_slice(r.take(h.msg_bytes as usize)?).ok()?;
        inbox
            .push(Received {
                sender,
                age,
                payload,
            })
            .ok()?;
    }
    let action = r.u8()?;
    let golden = r.take(h.msg_bytes as usize)?;
    Some((action, golden))
}

/// Runs every recorded agent episode. Each step is one [`Meter`] region.
pub fn run<C: Counter>(
    meter: &Meter<'_, C>,
    probe: &impl StackProbe,
    model_bytes: &[u8],
    episode: &[u8],
) -> EpisodeRun {
    let Ok(model) = Model::new_checked(model_bytes) else {
        return EpisodeRun {
            step_instr_min: u64::MAX,
            ..EpisodeRun::default()
        };
    };
    run_model(meter, probe, &model, episode)
}

/// [`run`] over a model view that is already there (parsed by the caller, or a generated
/// `static` model from `cop-codegen`).
pub fn run_model<C: Counter>(
    meter: &Meter<'_, C>,
    probe: &impl StackProbe,
    model: &Model<'_>,
    episode: &[u8],
) -> EpisodeRun {
    run_model_sized::<
        C,
        { runtime::agent::MAX_F32_SCRATCH },
        { runtime::agent::MAX_I8_SCRATCH },
        { runtime::agent::MAX_I16_SCRATCH },
    >(meter, probe, model, episode)
}

/// [`run_model`] with an agent of scratch arenas `F` (f32), `B` (i8) and `W` (i16): a generated
/// model's `CopAgent` (`SCRATCH_F32`, `SCRATCH_I8`, `SCRATCH_I16`).
pub fn run_model_sized<C: Counter, const F: usize, const B: usize, const W: usize>(
    meter: &Meter<'_, C>,
    probe: &impl StackProbe,
    model: &Model<'_>,
    episode: &[u8],
) -> EpisodeRun {
    let mut out = EpisodeRun {
        step_instr_min: u64::MAX,
        ..EpisodeRun::default()
    };
    let spec = model.spec();
    let mut r = Reader::new(episode);
    let Some(h) = EpisodeHeader::read(&mut r) else {
        return out;
    };
    let (o, a, s) = (h.obs_dim as usize, h.n_actions as usize, h.ego_dim as usize);
    if o != spec.obs_dim as usize
        || a != spec.n_actions as usize
        || s != spec.ego_dim as usize
        || h.msg_bytes as usize != spec.msg_bytes as usize
        || o > MAX_OBS
        || a > MAX_ACTIONS
        || s > MAX_EGO
        || h.msg_bytes as usize > MAX_MSG_BYTES
    {
        return out;
    }
    let mut obs = [0.0f32; MAX_OBS];
    let mut avail = [false; MAX_ACTIONS];
    let mut s0 = [0.0f32; MAX_EGO];
    let mut inbox = Inbox::new();
    let mut agent = Agent::<F, B, W>::blank_sized(model);
    for _ in 0..h.records {
        let Some(index) = r.u8() else { return out };
        for v in s0.iter_mut().take(s) {
            let Some(x) = r.f32() else { return out };
            *v = x;
        }
        // One agent slot for all records, built in place ([`Agent::blank`]); each record
        // starts it as its agent (`Agent::start`: what `Agent::new` computes).
        let (started, init) = meter.measure(|| agent.start(index as usize, &s0[..s]));
        out.init_instr = init;
        out.records += 1;
        if started.is_err() {
            return out;
        }
        for _ in 0..h.steps {
            let Some((action, golden)) = read_step(&mut r, &h, &mut obs, &mut avail, &mut inbox)
            else {
                return out;
            };
            out.messages += inbox.len() as u32;
            let top = probe.paint();
            let (res, n) = meter.measure(|| agent.step(&obs[..o], &avail[..a], &inbox));
            out.step_stack_bytes = out.step_stack_bytes.max(probe.depth(top));
            out.steps += 1;
            out.step_instr_sum += n;
            out.step_instr_min = out.step_instr_min.min(n);
            out.step_instr_max = out.step_instr_max.max(n);
            match res {
                Ok(st) => {
                    // K/V and attention run only for the messages the agent accepted (rejected
                    // senders, duplicates and wrong lengths are skipped before any MAC).
                    out.accepted += u32::from(st.inbox.accepted);
                    out.macs += spec.macs_per_step_with(st.inbox.accepted as usize) as u64;
                    out.action_mismatches += u32::from(st.action != action);
                    out.payload_mismatches += u32::from(st.payload.as_slice() != golden);
                }
                Err(_) => {
                    // No inbox stats: count the message-free MACs (a lower bound; a run with
                    // step errors fails the verdict anyway).
                    out.step_errors += 1;
                    out.macs += spec.macs_per_step_with(0) as u64;
                }
            }
        }
    }
    out.well_formed = r.remaining() == 0;
    out
}

/// `size_of` of one agent with arenas `F`, `B` (its whole state, scratch included) and of the
/// parsed model view.
pub fn sizes<const F: usize, const B: usize, const W: usize>() -> (usize, usize) {
    (
        core::mem::size_of::<Agent<'static, 'static, F, B, W>>(),
        core::mem::size_of::<Model<'static>>(),
    )
}

/// `(int8 weight bytes, tensor payload bytes, MACs of a step with a full inbox)` of a model.
pub fn model_numbers(model_bytes: &[u8]) -> Option<(usize, usize, usize)> {
    let model = Model::new_checked(model_bytes).ok()?;
    let spec = model.spec();
    Some((
        spec.weight_bytes(),
        model.tensor_bytes(),
        spec.macs_per_step(),
    ))
}

/// Bytes of all tensors a model view points at (weights, biases, multipliers, shifts,
/// scales and the activation table): the file's tensor payload bytes, also for a generated
/// `static` model that has no file.
pub fn view_tensor_bytes(model: &Model<'_>) -> usize {
    let layers: usize = runtime::spec::Layer::ALL
        .iter()
        .map(|&l| {
            let v = model.layer(l);
            v.weight.len() + v.bias.len() + v.multiplier.len() + v.shift.len() + v.scale.len()
        })
        .sum();
    layers + runtime::spec::ActPoint::COUNT * 2 * 4
}
