//! The one episode harness: a team of agents in the world, their messages delivered by the
//! radio between steps. The swarm (`crate::swarm`, deployed runtime agents), the scripted
//! baselines (`crate::scripted`), the trainer's export calibration and parity checks, and its
//! float/tch comparison teams all run through [`run_episode`], so every one of them sees the
//! same step order:
//!
//! 1. the agents' positions and alive flags are read from the world;
//! 2. the team acts ([`Team::act`]): every agent reads its observation from the world and its
//!    inbox from the radio (what teammates in range sent at the previous step) and chooses an
//!    action and an outgoing payload (empty: nothing sent; dead agents send nothing);
//! 3. the radio puts the payloads on air with the positions and alive flags of this step;
//! 4. the world advances with everyone's action.
//!
//! The episode ends when the world says so (win, loss or the step limit).
//!
//! The trainer's learning loop (`trainer::runner`: rollouts, greedy tests, `cop-train eval`)
//! is the one other episode loop, by design: it batches many worlds through the learner's
//! network with messages passed inside the network as in training (docs/ARCHITECTURE.md,
//! "Where episodes are played").

use crate::env::{Env, EnvError};
use crate::radio::{Radio, RadioError};
use crate::world::Info;
use std::time::Instant;

/// What a team sees at step `t`.
pub struct StepIo<'a> {
    /// Env step index (0 at the first step).
    pub t: u32,
    /// The world, as it is before this step's actions.
    pub env: &'a Env,
    /// The radio: `radio.inbox(i)` is agent `i`'s inbox at this step.
    pub radio: &'a Radio,
    /// Alive flags of the agents.
    pub alive: &'a [bool],
}

/// A team of agents controlled together: one action and one payload per agent per step.
pub trait Team {
    /// The team's error type (it also carries the world's and the radio's).
    type Error: From<EnvError> + From<RadioError>;
    /// Starts an episode in `env`, just reset.
    fn reset(&mut self, env: &Env) -> Result<(), Self::Error>;
    /// Step `io.t`: sets `actions[i]` for every agent (the world ignores the dead's) and
    /// `payloads[i]` (cleared before the call; left empty, nothing is sent).
    fn act(
        &mut self,
        io: &StepIo<'_>,
        actions: &mut [usize],
        payloads: &mut [Vec<u8>],
    ) -> Result<(), Self::Error>;
}

/// How an episode ended, and the harness's own time.
#[derive(Clone, Copy, Debug, Default, PartialEq)]
pub struct EpisodeEnd {
    /// Steps taken.
    pub steps: u32,
    /// Sum of rewards.
    pub ret: f64,
    /// The world's end-of-episode information (won, timeout, dead units).
    pub info: Info,
    /// Wall clock of the world's calls made by the harness (reading positions, stepping), ns.
    pub world_ns: u64,
    /// Wall clock of the radio's step, ns.
    pub radio_ns: u64,
}

/// Runs episode `seed` of `env` with `team`, the radio reset with `radio_seed` first.
pub fn run_episode<T: Team>(
    env: &mut Env,
    radio: &mut Radio,
    team: &mut T,
    seed: u64,
    radio_seed: u64,
) -> Result<EpisodeEnd, T::Error> {
    let t0 = Instant::now();
    env.reset(seed)?;
    let mut end = EpisodeEnd {
        world_ns: t0.elapsed().as_nanos() as u64,
        ..EpisodeEnd::default()
    };
    radio.reset(radio_seed);
    team.reset(env)?;
    let n = env.n_agents();
    let mut positions = vec![(0.0f32, 0.0f32); n];
    let mut alive = vec![false; n];
    let mut actions = vec![0usize; n];
    let mut payloads: Vec<Vec<u8>> = vec![Vec::new(); n];
    // The outgoing list's allocation, reused every step (`relend` detaches its lifetime).
    let mut spare: Vec<Option<&[u8]>> = Vec::with_capacity(n);
    let mut t: u32 = 0;
    loop {
        let t0 = Instant::now();
        for (i, u) in env.units().take(n).enumerate() {
            positions[i] = (u.x, u.y);
            alive[i] = u.alive;
        }
        end.world_ns += t0.elapsed().as_nanos() as u64;
        actions.iter_mut().for_each(|a| *a = 0);
        payloads.iter_mut().for_each(Vec::clear);
        let io = StepIo {
            t,
            env,
            radio,
            alive: &alive,
        };
        team.act(&io, &mut actions, &mut payloads)?;
        let t1 = Instant::now();
        let mut outgoing = relend(std::mem::take(&mut spare));
        outgoing.extend(
            payloads
                .iter()
                .zip(&alive)
                .map(|(p, &a)| (a && !p.is_empty()).then_some(p.as_slice())),
        );
        radio.step(t, &positions, &alive, &outgoing)?;
        spare = relend(outgoing);
        let t2 = Instant::now();
        end.radio_ns += (t2 - t1).as_nanos() as u64;
        let o = env.step(&actions);
        end.world_ns += t2.elapsed().as_nanos() as u64;
        end.ret += f64::from(o.reward);
        t += 1;
        if o.terminated {
            end.info = o.info;
            break;
        }
    }
    end.steps = t;
    Ok(end)
}

/// Empties `v` and gives its allocation back with a fresh borrow lifetime (the in-place
/// `collect` reuses the buffer: both element types have the same layout).
fn relend<'b>(mut v: Vec<Option<&[u8]>>) -> Vec<Option<&'b [u8]>> {
    v.clear();
    v.into_iter().map(|_| None).collect()
}
