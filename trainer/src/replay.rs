//! Episodes, the episode replay buffer and padded episode batches.
//!
//! Every episode is stored padded to the time limit `T`: per-step fields have `T + 1` slots
//! (the observation after the last transition included), per-transition fields have `T`.
//! `filled[t]` marks real transitions; `alive[t][i]` marks agents alive at step `t`.

use crate::env::EnvDims;
use rand::Rng;
use rand_chacha::ChaCha8Rng;
use std::io::{Read, Write};
#[cfg(feature = "torch")]
use tch::{Device, Kind, Tensor};

/// Errors of reading or writing a replay buffer file.
#[derive(Debug, thiserror::Error)]
pub enum ReplayError {
    /// File I/O failed.
    #[error("replay file: {0}")]
    Io(#[from] std::io::Error),
    /// The file is not a replay buffer of these dims.
    #[error("replay file: {0}")]
    Format(String),
}

/// One episode, padded to the time limit.
#[derive(Clone, Debug, PartialEq)]
pub struct Episode {
    /// Observations `[T+1, N, O]`.
    pub obs: Vec<f32>,
    /// Global states `[T+1, S]`.
    pub state: Vec<f32>,
    /// Available actions `[T+1, N, A]` (0/1).
    pub avail: Vec<u8>,
    /// Actions taken `[T, N]`.
    pub actions: Vec<u16>,
    /// Team rewards `[T]`.
    pub reward: Vec<f32>,
    /// True terminal (win or loss, not a timeout) after transition t `[T]` (0/1).
    pub terminated: Vec<u8>,
    /// Real (not padding) transition `[T]` (0/1).
    pub filled: Vec<u8>,
    /// Agent alive at step t `[T+1, N]` (0/1).
    pub alive: Vec<u8>,
    /// True egocentric states `[T+1, N, E]`.
    pub ego: Vec<f32>,
    /// Egocentric initial states `[N, E]`.
    pub ego_s0: Vec<f32>,
    /// Visibility of unit slots `[T+1, N, U]` (0/1).
    pub vis: Vec<u8>,
    /// Agent positions `[T+1, N, 2]`.
    pub pos: Vec<f32>,
    /// Transitions actually taken.
    pub len: usize,
    /// The episode ended in a win.
    pub won: bool,
    /// The episode ended by the time limit.
    pub timeout: bool,
}

impl Episode {
    /// Ends this episode after `len` transitions (`1 <= len <= self.len`; the last one
    /// terminal or not) and zero-pads the rest as the buffer stores padding: episodes cut short
    /// for tests of the learners' masks.
    pub fn truncate(&mut self, len: usize, terminal: bool, d: &EnvDims) {
        assert!(
            (1..=self.len).contains(&len),
            "truncate to {len} of {}",
            self.len
        );
        let empty = Episode::empty(d);
        let n = d.n_agents;
        let cut = |v: &mut [f32], z: &[f32], per: usize| {
            v[(len + 1) * per..].copy_from_slice(&z[(len + 1) * per..])
        };
        cut(&mut self.obs, &empty.obs, n * d.obs_dim);
        cut(&mut self.state, &empty.state, d.state_dim);
        cut(&mut self.ego, &empty.ego, n * d.ego_dim);
        cut(&mut self.pos, &empty.pos, n * 2);
        let cutu = |v: &mut [u8], per: usize| v[(len + 1) * per..].fill(0);
        cutu(&mut self.avail, n * d.n_actions);
        cutu(&mut self.alive, n);
        cutu(&mut self.vis, n * d.n_units);
        self.actions[len * n..].fill(0);
        self.reward[len..].fill(0.0);
        self.terminated.fill(0);
        self.terminated[len - 1] = u8::from(terminal);
        self.filled[len..].fill(0);
        self.len = len;
    }

    /// An all-zero (all padding) episode of these dims.
    pub fn empty(d: &EnvDims) -> Self {
        let t1 = d.episode_limit + 1;
        let (n, t) = (d.n_agents, d.episode_limit);
        Episode {
            obs: vec![0.0; t1 * n * d.obs_dim],
            state: vec![0.0; t1 * d.state_dim],
            avail: vec![0; t1 * n * d.n_actions],
            actions: vec![0; t * n],
            reward: vec![0.0; t],
            terminated: vec![0; t],
            filled: vec![0; t],
            alive: vec![0; t1 * n],
            ego: vec![0.0; t1 * n * d.ego_dim],
            ego_s0: vec![0.0; n * d.ego_dim],
            vis: vec![0; t1 * n * d.n_units],
            pos: vec![0.0; t1 * n * 2],
            len: 0,
            won: false,
            timeout: false,
        }
    }

    /// Sum of rewards.
    pub fn ret(&self) -> f32 {
        self.reward[..self.len].iter().sum()
    }

    fn write_to(&self, w: &mut impl Write) -> std::io::Result<()> {
        for v in [
            &self.obs,
            &self.state,
            &self.reward,
            &self.ego,
            &self.ego_s0,
            &self.pos,
        ] {
            write_f32s(w, v)?;
        }
        for v in [
            &self.avail,
            &self.terminated,
            &self.filled,
            &self.alive,
            &self.vis,
        ] {
            w.write_all(v)?;
        }
        for a in &self.actions {
            w.write_all(&a.to_le_bytes())?;
        }
        w.write_all(&(self.len as u64).to_le_bytes())?;
        w.write_all(&[u8::from(self.won), u8::from(self.timeout)])
    }

    fn read_from(d: &EnvDims, r: &mut impl Read) -> std::io::Result<Self> {
        let mut e = Episode::empty(d);
        for v in [
            &mut e.obs,
            &mut e.state,
            &mut e.reward,
            &mut e.ego,
            &mut e.ego_s0,
            &mut e.pos,
        ] {
            read_f32s(r, v)?;
        }
        for v in [
            &mut e.avail,
            &mut e.terminated,
            &mut e.filled,
            &mut e.alive,
            &mut e.vis,
        ] {
            r.read_exact(v)?;
        }
        let mut b2 = [0u8; 2];
        for a in e.actions.iter_mut() {
            r.read_exact(&mut b2)?;
            *a = u16::from_le_bytes(b2);
        }
        let mut b8 = [0u8; 8];
        r.read_exact(&mut b8)?;
        e.len = u64::from_le_bytes(b8) as usize;
        r.read_exact(&mut b2)?;
        e.won = b2[0] != 0;
        e.timeout = b2[1] != 0;
        Ok(e)
    }
}

fn write_f32s(w: &mut impl Write, v: &[f32]) -> std::io::Result<()> {
    let mut buf = Vec::with_capacity(v.len() * 4);
    for x in v {
        buf.extend_from_slice(&x.to_le_bytes());
    }
    w.write_all(&buf)
}

fn read_f32s(r: &mut impl Read, v: &mut [f32]) -> std::io::Result<()> {
    let mut buf = vec![0u8; v.len() * 4];
    r.read_exact(&mut buf)?;
    for (x, c) in v.iter_mut().zip(buf.chunks_exact(4)) {
        *x = f32::from_le_bytes([c[0], c[1], c[2], c[3]]);
    }
    Ok(())
}

/// A ring buffer of the most recent `capacity` episodes.
#[derive(Clone, Debug)]
pub struct ReplayBuffer {
    dims: EnvDims,
    capacity: usize,
    episodes: Vec<Episode>,
    next: usize,
    total_inserted: u64,
}

const MAGIC: &[u8; 8] = b"COPRPL01";

impl ReplayBuffer {
    /// An empty buffer holding at most `capacity` episodes of `dims`.
    pub fn new(dims: EnvDims, capacity: usize) -> Self {
        assert!(capacity > 0);
        ReplayBuffer {
            dims,
            capacity,
            episodes: Vec::new(),
            next: 0,
            total_inserted: 0,
        }
    }

    /// Episodes held.
    pub fn len(&self) -> usize {
        self.episodes.len()
    }

    /// True when no episode is held.
    pub fn is_empty(&self) -> bool {
        self.episodes.is_empty()
    }

    /// Episodes ever inserted.
    pub fn total_inserted(&self) -> u64 {
        self.total_inserted
    }

    /// Adds an episode, evicting the oldest when full.
    pub fn push(&mut self, ep: Episode) {
        if self.episodes.len() < self.capacity {
            self.episodes.push(ep);
        } else {
            self.episodes[self.next] = ep;
        }
        self.next = (self.next + 1) % self.capacity;
        self.total_inserted += 1;
    }

    /// Samples `n` distinct episodes uniformly (or all held episodes when fewer), in a
    /// deterministic order given the RNG.
    pub fn sample<'a>(&'a self, n: usize, rng: &mut ChaCha8Rng) -> Vec<&'a Episode> {
        let m = self.episodes.len();
        let n = n.min(m);
        // Partial Fisher-Yates over indices.
        let mut idx: Vec<usize> = (0..m).collect();
        for i in 0..n {
            let j = rng.random_range(i..m);
            idx.swap(i, j);
        }
        idx[..n].iter().map(|&i| &self.episodes[i]).collect()
    }

    /// Writes the whole buffer (episodes, ring position, counters) to `w`.
    pub fn write_to(&self, w: &mut impl Write) -> Result<(), ReplayError> {
        w.write_all(MAGIC)?;
        let header = serde_json::to_vec(&(
            &self.dims,
            self.capacity,
            self.episodes.len(),
            self.next,
            self.total_inserted,
        ))
        .map_err(|e| ReplayError::Format(e.to_string()))?;
        w.write_all(&(header.len() as u64).to_le_bytes())?;
        w.write_all(&header)?;
        for e in &self.episodes {
            e.write_to(w)?;
        }
        Ok(())
    }

    /// Reads a buffer written by [`ReplayBuffer::write_to`].
    pub fn read_from(r: &mut impl Read) -> Result<Self, ReplayError> {
        let mut magic = [0u8; 8];
        r.read_exact(&mut magic)?;
        if &magic != MAGIC {
            return Err(ReplayError::Format("bad magic".into()));
        }
        let mut b8 = [0u8; 8];
        r.read_exact(&mut b8)?;
        let hlen = u64::from_le_bytes(b8) as usize;
        if hlen > 1 << 20 {
            return Err(ReplayError::Format("header too long".into()));
        }
        let mut header = vec![0u8; hlen];
        r.read_exact(&mut header)?;
        let (dims, capacity, count, next, total_inserted): (EnvDims, usize, usize, usize, u64) =
            serde_json::from_slice(&header).map_err(|e| ReplayError::Format(e.to_string()))?;
        if count > capacity || next >= capacity.max(1) {
            return Err(ReplayError::Format("inconsistent header".into()));
        }
        let mut episodes = Vec::with_capacity(count);
        for _ in 0..count {
            episodes.push(Episode::read_from(&dims, r)?);
        }
        Ok(ReplayBuffer {
            dims,
            capacity,
            episodes,
            next,
            total_inserted,
        })
    }
}

/// A batch of `B` padded episodes as tensors (time-major inside each episode), for the tch
/// learner (feature `torch`; the fused learner's is [`crate::fused::batch::Batch`]).
#[cfg(feature = "torch")]
#[derive(Debug)]
pub struct EpisodeBatch {
    /// Sizes.
    pub dims: EnvDims,
    /// Episodes `B`.
    pub b: i64,
    /// Observations `[B, T+1, N, O]`.
    pub obs: Tensor,
    /// States `[B, T+1, S]`.
    pub state: Tensor,
    /// Available actions `[B, T+1, N, A]` (bool).
    pub avail: Tensor,
    /// Actions `[B, T, N]` (int64).
    pub actions: Tensor,
    /// Rewards `[B, T]`.
    pub reward: Tensor,
    /// True terminals `[B, T]` (float 0/1).
    pub terminated: Tensor,
    /// Real transitions `[B, T]` (float 0/1).
    pub filled: Tensor,
    /// Alive agents `[B, T+1, N]` (float 0/1).
    pub alive: Tensor,
    /// Ego states `[B, T+1, N, E]`.
    pub ego: Tensor,
    /// Ego initial states `[B, N, E]`.
    pub ego_s0: Tensor,
    /// Visibility `[B, T+1, N, U]` (float 0/1).
    pub vis: Tensor,
    /// Positions `[B, T+1, N, 2]`.
    pub pos: Tensor,
}

#[cfg(feature = "torch")]
fn f32s(parts: &[&Episode], f: impl Fn(&Episode) -> &[f32], shape: &[i64]) -> Tensor {
    let mut v = Vec::new();
    for e in parts {
        v.extend_from_slice(f(e));
    }
    Tensor::from_slice(&v).reshape(shape)
}

#[cfg(feature = "torch")]
fn u8s(parts: &[&Episode], f: impl Fn(&Episode) -> &[u8], shape: &[i64]) -> Tensor {
    let mut v = Vec::new();
    for e in parts {
        v.extend_from_slice(f(e));
    }
    Tensor::from_slice(&v).reshape(shape)
}

#[cfg(feature = "torch")]
impl EpisodeBatch {
    /// Stacks episodes into tensors on `device`.
    pub fn from_episodes(dims: EnvDims, eps: &[&Episode], device: Device) -> Self {
        let b = eps.len() as i64;
        let t = dims.episode_limit as i64;
        let n = dims.n_agents as i64;
        let fl = Kind::Float;
        let acts: Vec<i64> = eps
            .iter()
            .flat_map(|e| e.actions.iter().map(|&a| a as i64))
            .collect();
        EpisodeBatch {
            dims,
            b,
            obs: f32s(eps, |e| &e.obs, &[b, t + 1, n, dims.obs_dim as i64]).to_device(device),
            state: f32s(eps, |e| &e.state, &[b, t + 1, dims.state_dim as i64]).to_device(device),
            avail: u8s(eps, |e| &e.avail, &[b, t + 1, n, dims.n_actions as i64])
                .to_kind(Kind::Bool)
                .to_device(device),
            actions: Tensor::from_slice(&acts)
                .reshape([b, t, n])
                .to_device(device),
            reward: f32s(eps, |e| &e.reward, &[b, t]).to_device(device),
            terminated: u8s(eps, |e| &e.terminated, &[b, t])
                .to_kind(fl)
                .to_device(device),
            filled: u8s(eps, |e| &e.filled, &[b, t])
                .to_kind(fl)
                .to_device(device),
            alive: u8s(eps, |e| &e.alive, &[b, t + 1, n])
                .to_kind(fl)
                .to_device(device),
            ego: f32s(eps, |e| &e.ego, &[b, t + 1, n, dims.ego_dim as i64]).to_device(device),
            ego_s0: f32s(eps, |e| &e.ego_s0, &[b, n, dims.ego_dim as i64]).to_device(device),
            vis: u8s(eps, |e| &e.vis, &[b, t + 1, n, dims.n_units as i64])
                .to_kind(fl)
                .to_device(device),
            pos: f32s(eps, |e| &e.pos, &[b, t + 1, n, 2]).to_device(device),
        }
    }

    /// Number of time slots `T + 1`.
    pub fn steps(&self) -> i64 {
        self.dims.episode_limit as i64 + 1
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use rand::SeedableRng;

    fn dims() -> EnvDims {
        EnvDims {
            n_agents: 2,
            n_actions: 3,
            obs_dim: 4,
            state_dim: 5,
            ego_dim: 3,
            n_units: 2,
            episode_limit: 4,
        }
    }

    fn ep(tag: f32) -> Episode {
        let mut e = Episode::empty(&dims());
        e.obs[0] = tag;
        e.len = 2;
        e.filled[..2].fill(1);
        e.reward[0] = tag;
        e.actions[1] = 2;
        e.won = true;
        e
    }

    #[test]
    fn ring_evicts_oldest_and_sampling_is_seeded() {
        let mut rb = ReplayBuffer::new(dims(), 3);
        for i in 0..5 {
            rb.push(ep(i as f32));
        }
        assert_eq!(rb.len(), 3);
        assert_eq!(rb.total_inserted(), 5);
        let mut held: Vec<f32> = rb.episodes.iter().map(|e| e.obs[0]).collect();
        held.sort_by(f32::total_cmp);
        assert_eq!(held, vec![2.0, 3.0, 4.0]);
        let s1: Vec<f32> = rb
            .sample(2, &mut ChaCha8Rng::seed_from_u64(1))
            .iter()
            .map(|e| e.obs[0])
            .collect();
        let s2: Vec<f32> = rb
            .sample(2, &mut ChaCha8Rng::seed_from_u64(1))
            .iter()
            .map(|e| e.obs[0])
            .collect();
        assert_eq!(s1, s2);
        assert_ne!(s1[0], s1[1]);
    }

    #[test]
    fn file_round_trip_is_exact() {
        let mut rb = ReplayBuffer::new(dims(), 3);
        for i in 0..4 {
            rb.push(ep(i as f32 + 0.5));
        }
        let mut bytes = Vec::new();
        rb.write_to(&mut bytes).unwrap();
        let back = ReplayBuffer::read_from(&mut bytes.as_slice()).unwrap();
        assert_eq!(back.episodes, rb.episodes);
        assert_eq!(
            (back.next, back.total_inserted, back.capacity),
            (rb.next, 4, 3)
        );
        bytes[0] = b'X';
        assert!(ReplayBuffer::read_from(&mut bytes.as_slice()).is_err());
        assert!(ReplayBuffer::read_from(&mut &bytes[..20]).is_err());
    }

    #[cfg(feature = "torch")]
    #[test]
    fn batch_has_the_documented_shapes() {
        let (a, b) = (ep(1.0), ep(2.0));
        let batch = EpisodeBatch::from_episodes(dims(), &[&a, &b], Device::Cpu);
        assert_eq!(batch.obs.size(), vec![2, 5, 2, 4]);
        assert_eq!(batch.state.size(), vec![2, 5, 5]);
        assert_eq!(batch.actions.size(), vec![2, 4, 2]);
        assert_eq!(batch.filled.sum(Kind::Float).double_value(&[]), 4.0);
        assert_eq!(batch.actions.int64_value(&[1, 0, 1]), 2);
        assert_eq!(batch.obs.double_value(&[1, 0, 0, 0]), 2.0);
        assert_eq!(batch.ego_s0.size(), vec![2, 2, 3]);
        assert_eq!(batch.vis.size(), vec![2, 5, 2, 2]);
    }
}
