//! The environment interface the learner rolls out in, and a tiny deterministic toy
//! environment for tests.
//!
//! The trainer talks to worlds only through [`MarlEnv`], so the learner, replay and methods are
//! tested without the full simulator; [`crate::sim`] adapts `firmware_sim`'s world to it.

use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;

/// Errors an environment reports.
#[derive(Debug, thiserror::Error)]
pub enum EnvError {
    /// Resetting to a sampled scenario failed.
    #[error("reset failed: {0}")]
    Reset(String),
    /// Stepping failed (bad action vector, stepping a finished episode, ...).
    #[error("step failed: {0}")]
    Step(String),
    /// The map, laydown or file could not be resolved.
    #[error("setup failed: {0}")]
    Setup(String),
}

/// Sizes of everything an environment emits.
#[derive(Clone, Copy, Debug, PartialEq, Eq, serde::Serialize, serde::Deserialize)]
pub struct EnvDims {
    /// Agents (N).
    pub n_agents: usize,
    /// Actions per agent (A).
    pub n_actions: usize,
    /// Observation length per agent (O).
    pub obs_dim: usize,
    /// Global state length (S).
    pub state_dim: usize,
    /// Egocentric state length per agent (the COP target).
    pub ego_dim: usize,
    /// Unit slots in a visibility vector per agent.
    pub n_units: usize,
    /// Maximum transitions per episode (the time limit).
    pub episode_limit: usize,
}

/// What one step returns.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct StepResult {
    /// Team reward of the step.
    pub reward: f32,
    /// The episode is over (win, loss or timeout).
    pub done: bool,
    /// The episode ended by the time limit (not a true terminal state for bootstrapping).
    pub timeout: bool,
    /// The allies won.
    pub won: bool,
}

/// A multi-agent episodic environment as the learner sees it.
///
/// All `*_into` methods write the value for the current step; buffers have the lengths given
/// by [`MarlEnv::dims`].
pub trait MarlEnv: Send {
    /// Sizes.
    fn dims(&self) -> EnvDims;
    /// Starts a new episode from a seed (scenario sampling and world randomness).
    fn reset(&mut self, seed: u64) -> Result<(), EnvError>;
    /// Applies one joint action.
    fn step(&mut self, actions: &[usize]) -> Result<StepResult, EnvError>;
    /// Agent `agent`'s observation (O).
    fn obs_into(&self, agent: usize, out: &mut [f32]);
    /// The global state (S).
    fn state_into(&self, out: &mut [f32]);
    /// Agent `agent`'s available actions (A).
    fn avail_into(&self, agent: usize, out: &mut [bool]);
    /// Agent `agent`'s true egocentric state (ego_dim).
    fn ego_state_into(&self, agent: usize, out: &mut [f32]);
    /// Agent `agent`'s egocentric state at the episode's start (ego_dim).
    fn ego_s0_into(&self, agent: usize, out: &mut [f32]);
    /// Which unit slots agent `agent` sees now (n_units).
    fn visibility_into(&self, agent: usize, out: &mut [bool]);
    /// Agent positions `[x0, y0, x1, y1, ...]` (2 N), for radio-range inbox masks.
    fn positions_into(&self, out: &mut [f32]);
    /// Whether agent `agent` is alive.
    fn alive(&self, agent: usize) -> bool;
}

/// A small deterministic guessing game with the features the learner must handle: per-agent
/// observations, unavailable actions, an agent that dies mid-episode, variable episode
/// lengths (padding) and a time limit.
///
/// Each step every agent sees a one-hot cue (first `n_actions` obs entries); the team reward is
/// the fraction of alive agents whose action equals their cue, so greedy Q-learning can reach
/// a return of about one per step. The last agent dies after step 2 (only no-op available).
#[derive(Clone, Debug)]
pub struct ToyEnv {
    n_agents: usize,
    n_actions: usize,
    limit: usize,
    rng: ChaCha8Rng,
    cues: Vec<usize>,
    t: usize,
    len: usize,
    done: bool,
}

impl ToyEnv {
    /// A toy env with `n_agents` agents, `n_actions` actions and a time limit of `limit` steps.
    pub fn new(n_agents: usize, n_actions: usize, limit: usize) -> Self {
        assert!(n_agents >= 2 && n_actions >= 2 && limit >= 2);
        ToyEnv {
            n_agents,
            n_actions,
            limit,
            rng: ChaCha8Rng::seed_from_u64(0),
            cues: vec![0; n_agents],
            t: 0,
            len: limit,
            done: true,
        }
    }

    fn draw_cues(&mut self) {
        for i in 0..self.n_agents {
            self.cues[i] = self.rng.random_range(0..self.n_actions);
        }
    }

    fn agent_alive(&self, agent: usize) -> bool {
        agent + 1 < self.n_agents || self.t < 2
    }
}

impl MarlEnv for ToyEnv {
    fn dims(&self) -> EnvDims {
        EnvDims {
            n_agents: self.n_agents,
            n_actions: self.n_actions,
            obs_dim: self.n_actions + 1,
            state_dim: self.n_agents * self.n_actions + 1,
            ego_dim: self.n_actions + 1,
            n_units: self.n_agents,
            episode_limit: self.limit,
        }
    }

    fn reset(&mut self, seed: u64) -> Result<(), EnvError> {
        self.rng = ChaCha8Rng::seed_from_u64(seed);
        self.t = 0;
        // Half the episodes end early: exercises padding.
        self.len = if self.rng.random_bool(0.5) {
            self.limit
        } else {
            self.rng.random_range(2..=self.limit)
        };
        self.done = false;
        self.draw_cues();
        Ok(())
    }

    fn step(&mut self, actions: &[usize]) -> Result<StepResult, EnvError> {
        if self.done {
            return Err(EnvError::Step("episode is over".into()));
        }
        if actions.len() != self.n_agents {
            return Err(EnvError::Step(format!(
                "{} actions for {} agents",
                actions.len(),
                self.n_agents
            )));
        }
        let mut avail = vec![false; self.n_actions];
        let mut hits = 0usize;
        let mut alive = 0usize;
        for (i, &a) in actions.iter().enumerate() {
            self.avail_into(i, &mut avail);
            if a >= self.n_actions || !avail[a] {
                return Err(EnvError::Step(format!(
                    "agent {i}: action {a} not available"
                )));
            }
            if self.agent_alive(i) {
                alive += 1;
                hits += usize::from(a == self.cues[i]);
            }
        }
        let reward = hits as f32 / alive as f32;
        self.t += 1;
        let done = self.t >= self.len;
        let timeout = done && self.len == self.limit;
        self.done = done;
        self.draw_cues();
        Ok(StepResult {
            reward,
            done,
            timeout,
            won: done && !timeout,
        })
    }

    fn obs_into(&self, agent: usize, out: &mut [f32]) {
        out.fill(0.0);
        if self.agent_alive(agent) {
            out[self.cues[agent]] = 1.0;
            out[self.n_actions] = self.t as f32 / self.limit as f32;
        }
    }

    fn state_into(&self, out: &mut [f32]) {
        out.fill(0.0);
        for i in 0..self.n_agents {
            if self.agent_alive(i) {
                out[i * self.n_actions + self.cues[i]] = 1.0;
            }
        }
        out[self.n_agents * self.n_actions] = self.t as f32 / self.limit as f32;
    }

    fn avail_into(&self, agent: usize, out: &mut [bool]) {
        if !self.agent_alive(agent) {
            out.fill(false);
            out[0] = true;
            return;
        }
        out.fill(true);
        // Agent 0 can never use the last action while its cue is not that action.
        if agent == 0 && self.cues[0] != self.n_actions - 1 {
            out[self.n_actions - 1] = false;
        }
    }

    fn ego_state_into(&self, agent: usize, out: &mut [f32]) {
        self.obs_into(agent, out);
    }

    fn ego_s0_into(&self, _agent: usize, out: &mut [f32]) {
        out.fill(0.0);
    }

    fn visibility_into(&self, agent: usize, out: &mut [bool]) {
        out.fill(false);
        out[agent] = true;
    }

    fn positions_into(&self, out: &mut [f32]) {
        for i in 0..self.n_agents {
            out[2 * i] = i as f32;
            out[2 * i + 1] = 0.0;
        }
    }

    fn alive(&self, agent: usize) -> bool {
        self.agent_alive(agent)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn toy_env_is_deterministic_and_masks_the_dead() {
        let mut a = ToyEnv::new(3, 4, 6);
        let mut b = ToyEnv::new(3, 4, 6);
        a.reset(9).unwrap();
        b.reset(9).unwrap();
        let mut oa = vec![0.0; 5];
        let mut ob = vec![0.0; 5];
        let mut steps = 0;
        loop {
            a.obs_into(0, &mut oa);
            b.obs_into(0, &mut ob);
            assert_eq!(oa, ob);
            let r = a.step(&[0, 0, 0]).unwrap();
            assert_eq!(r, b.step(&[0, 0, 0]).unwrap());
            steps += 1;
            if r.done {
                break;
            }
            if steps >= 2 {
                assert!(!a.alive(2));
                let mut av = vec![false; 4];
                a.avail_into(2, &mut av);
                assert_eq!(av, vec![true, false, false, false]);
            }
        }
        assert!(steps <= 6);
        assert!(a.step(&[0, 0, 0]).is_err());
    }
}
