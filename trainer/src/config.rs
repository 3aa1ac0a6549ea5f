//! The one typed training configuration (serde + TOML) with documented defaults.
//!
//! The defaults are the shared learner defaults of `docs/TRAINER.md`, "Config and defaults"
//! (PyMARL / EPyMARL / pymarl2 practice). Every run prints the resolved config and saves it as
//! `config.toml` in its run directory; `--config FILE` loads a partial TOML file over these
//! defaults.

use serde::{Deserialize, Serialize};
use std::path::Path;

/// Errors of loading or saving a config.
#[derive(Debug, thiserror::Error)]
pub enum ConfigError {
    /// The file could not be read or written.
    #[error("config file {path}")]
    Io {
        /// The file.
        path: String,
        /// The cause.
        source: std::io::Error,
    },
    /// The TOML did not parse into a config (unknown key, wrong type, ...).
    #[error("config file {path}: {message}")]
    Parse {
        /// The file.
        path: String,
        /// The parser's message.
        message: String,
    },
    /// A value is out of its valid range.
    #[error("invalid config: {0}")]
    Invalid(String),
}

/// Everything a training run is parameterised by. Field defaults are documented per field.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct TrainConfig {
    /// Map name (`1o_10b_vs_1r`, `1o_2r_vs_4r`, `3s_vs_5z`, or `toy`). Set by `--map`.
    pub map: String,
    /// Method name from the registry (`qmix`, later `cop` and the baselines). Set by `--method`.
    pub method: String,
    /// Training laydown: a built-in name or a laydown file. Default `train`.
    pub laydown: String,
    /// Master seed: every random draw of the run derives from it. Default 1.
    pub seed: u64,
    /// Total environment steps to train for (summed over parallel worlds). Default 2,000,000.
    pub t_max: u64,
    /// Worlds rolled out in parallel; one training step per batch of their episodes. Default 8
    /// (pymarl2's parallel runner).
    pub n_envs: usize,
    /// Torch intra-op threads. Default 1.
    pub torch_threads: usize,
    /// Learner settings.
    pub learner: LearnerConfig,
    /// Agent network settings.
    pub agent: AgentConfig,
    /// Mixer settings.
    pub mixer: MixerConfig,
    /// Exploration schedule.
    pub epsilon: EpsilonConfig,
    /// Test, logging and checkpoint cadence.
    pub schedule: ScheduleConfig,
    /// Auxiliary-loss weights for methods that have them (COP).
    pub aux: AuxConfig,
    /// COP method settings (messages, radio range, attention, COP-formation training mode).
    pub cop: CopConfig,
    /// QMIX_wState baseline settings (`[qmix_wstate]`).
    pub qmix_wstate: QmixWStateConfig,
    /// QMIX-Att baseline settings (`[qmix_att]`).
    pub qmix_att: QmixAttConfig,
    /// TarMAC baseline settings (`[tarmac]`).
    pub tarmac: TarmacConfig,
    /// NDQ baseline settings (`[ndq]`).
    pub ndq: NdqConfig,
    /// MASIA baseline settings (`[masia]`).
    pub masia: MasiaConfig,
    /// World settings that differ from the map's defaults (`[world]`; world maps only, the toy
    /// game ignores them).
    pub world: WorldSettings,
}

/// The world knobs a run may change (`[world]`): today the sight range, for the paper's sight
/// ablation. Every other knob is `firmware_sim::world::WorldConfig::new`'s default.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct WorldSettings {
    /// Observation sight range in map cells (strict `<`). Default 9 (SMAC's, the world's
    /// default). The COP method needs the default: its runtime spec, merge table and
    /// local-consistency loss assume it, so `validate` refuses another value for `cop`.
    pub sight: f32,
}

impl Default for WorldSettings {
    fn default() -> Self {
        WorldSettings {
            sight: default_sight(),
        }
    }
}

/// The world's default sight range (`WorldConfig::new`'s, the same for every map).
pub fn default_sight() -> f32 {
    firmware_sim::world::WorldConfig::new(firmware_sim::world::MapId::ALL[0]).sight
}

impl WorldSettings {
    /// The world configuration of `map` with these settings.
    pub fn world_config(
        &self,
        map: firmware_sim::world::MapId,
    ) -> firmware_sim::world::WorldConfig {
        firmware_sim::world::WorldConfig {
            sight: self.sight,
            ..firmware_sim::world::WorldConfig::new(map)
        }
    }
}

/// Learner (optimisation) settings.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct LearnerConfig {
    /// Replay capacity in episodes. Default 5000.
    pub buffer_size: usize,
    /// Episodes per training batch. Default 32.
    pub batch_size: usize,
    /// Training steps after each batch of `n_envs` rollout episodes (each on a fresh sample
    /// of `batch_size` episodes). Default 1 (pymarl2's parallel runner); higher values raise
    /// the replay ratio.
    pub updates_per_batch: usize,
    /// Discount. Default 0.99.
    pub gamma: f64,
    /// Adam learning rate. Default 5e-4.
    pub lr: f64,
    /// Linear learning-rate decay: over the first `lr_decay_steps` env steps the rate goes
    /// from `lr` to `lr_final` and stays there. Default 0 (off: `lr` throughout).
    pub lr_decay_steps: u64,
    /// The learning rate at and after `lr_decay_steps` (used only when that is not 0).
    /// Default 0.
    pub lr_final: f64,
    /// Adam beta1. Default 0.9.
    pub adam_beta1: f64,
    /// Adam beta2. Default 0.999.
    pub adam_beta2: f64,
    /// Adam epsilon. Default 1e-8.
    pub adam_eps: f64,
    /// Global gradient-norm clip over all parameters. Default 10.
    pub grad_norm_clip: f64,
    /// Copy the online networks into the target networks every this many *episodes*
    /// collected (PyMARL's `target_update_interval` = 200 episodes). Default 200.
    pub target_update_episodes: u64,
    /// Double Q: the online network picks the next action, the target network values it.
    /// Default true.
    pub double_q: bool,
    /// Bootstrap from the last state when an episode ends by the time limit (PyMARL's
    /// treatment: a timeout is not a terminal). `false` treats every episode end as terminal.
    /// Default true.
    pub bootstrap_timeouts: bool,
    /// TD(lambda) targets (pymarl2's `td_lambda`): each target mixes the one-step bootstrap
    /// with the next step's own target, `y_t = r_t + gamma (1 - d_t) [(1 - lambda) Q'_{t+1} +
    /// lambda y_{t+1}]`, cut at the episode end (where `y_{t+1}` is replaced by `Q'_{t+1}`).
    /// 0 gives the one-step targets of PyMARL's QMIX, 1 Monte Carlo returns bootstrapped at the
    /// episode end. Default 0.
    pub td_lambda: f64,
    /// Which learner trains: `fused` (plain Rust, hand-written backward; COP, QMIX and
    /// QMIX_wState), `tch` (libtorch; every method), or `auto` (default: fused where it
    /// implements the method, tch otherwise). The resolved choice is logged in `run.json`.
    /// `tch` needs a build with the cargo feature `torch`.
    pub backend: BackendChoice,
    /// Where the tch learner computes: `cpu` (default) or `cuda` (the first GPU, where
    /// libtorch finds one: a build with the feature `cuda`). The fused learner runs on the CPU;
    /// `auto` resolves to tch for `cuda`.
    pub device: DeviceChoice,
    /// Where a fresh run's initial parameters come from: `native` (default: each backend its
    /// own, tch from torch's generator, fused from the `fused-init` stream of the seed) or
    /// `fused` (both from the `fused-init` stream, so a tch run and a fused run of one config
    /// and seed start from the same networks: the learning-parity comparison of
    /// docs/RESULTS.md). Only COP, QMIX and QMIX_wState have a fused initialisation. Ignored on
    /// resume (the checkpoint has the parameters).
    pub init: InitChoice,
}

/// [`LearnerConfig::init`].
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum InitChoice {
    /// Each backend draws its own initial parameters.
    #[default]
    Native,
    /// The fused learner's initialisation, whichever backend trains.
    Fused,
}

/// [`LearnerConfig::device`] (and `--device` of `train`, `eval`, `export`).
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum DeviceChoice {
    /// The CPU.
    #[default]
    Cpu,
    /// The first CUDA device (tch learner only).
    Cuda,
}

impl DeviceChoice {
    /// The config and flag spelling.
    pub fn name(self) -> &'static str {
        match self {
            DeviceChoice::Cpu => "cpu",
            DeviceChoice::Cuda => "cuda",
        }
    }

    /// `cpu` or `cuda`.
    pub fn parse(s: &str) -> Option<Self> {
        match s {
            "cpu" => Some(DeviceChoice::Cpu),
            "cuda" => Some(DeviceChoice::Cuda),
            _ => None,
        }
    }
}

/// [`LearnerConfig::backend`].
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum BackendChoice {
    /// The fused learner where it implements the method, else tch.
    #[default]
    Auto,
    /// The fused learner (an error for methods it does not implement).
    Fused,
    /// The tch (libtorch) learner.
    Tch,
}

impl BackendChoice {
    /// `fused` or `tch` for `cfg` (auto: fused unless [`crate::fused::unsupported`] says why
    /// not, or the device is `cuda`).
    pub fn resolve(self, cfg: &TrainConfig) -> BackendChoice {
        match self {
            BackendChoice::Auto
                if cfg.learner.device == DeviceChoice::Cpu
                    && crate::fused::unsupported(cfg).is_none() =>
            {
                BackendChoice::Fused
            }
            BackendChoice::Auto => BackendChoice::Tch,
            other => other,
        }
    }

    /// The config spelling.
    pub fn name(self) -> &'static str {
        match self {
            BackendChoice::Auto => "auto",
            BackendChoice::Fused => "fused",
            BackendChoice::Tch => "tch",
        }
    }
}

/// Agent network settings.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct AgentConfig {
    /// Hidden width of `fc -> GRUCell` (H). Default 64.
    pub hidden: i64,
    /// Append the agent id one-hot to the input. Default true.
    pub agent_id: bool,
    /// Append the last action one-hot to the input. Default true.
    pub last_action: bool,
}

/// QMIX mixer settings.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct MixerConfig {
    /// Mixing embed dim. Default 32.
    pub embed: i64,
    /// Hypernetwork hidden width (2-layer hypernets). Default 64.
    pub hypernet_hidden: i64,
}

/// Linear epsilon decay, per env step.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct EpsilonConfig {
    /// Start value. Default 1.0.
    pub start: f64,
    /// Final value. Default 0.05.
    pub finish: f64,
    /// Env steps of the linear decay. Default 50,000.
    pub anneal_steps: u64,
}

/// Cadence of tests, logs and checkpoints (all in env steps).
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct ScheduleConfig {
    /// Run greedy test episodes every this many env steps. Default 10,000.
    pub test_interval: u64,
    /// Greedy test episodes per test (fixed seed set). Default 32.
    pub test_episodes: usize,
    /// Write a checkpoint every this many env steps (0: only at the end). Default 100,000.
    pub checkpoint_interval: u64,
    /// Laydowns (built-in names or files) played greedily at every test besides the training
    /// laydown, one row each in the run's `track.csv`: the out-of-distribution early warning.
    /// World maps only (the toy game has no laydowns and ignores it). Default `["test3"]`;
    /// `[]` turns tracking off.
    pub track_laydowns: Vec<String>,
    /// Greedy episodes per tracked laydown per test (the test seed set). Default 32.
    pub track_episodes: usize,
}

/// Auxiliary-loss weights (used by methods that define the losses).
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct AuxConfig {
    /// Weight of the LOP reconstruction loss. Default 1.
    pub w_lop: f64,
    /// Weight of the COP (ego state) loss. Default 1.
    pub w_cop: f64,
    /// Weight of the COP method's local-consistency ("disentangle") loss: inside an agent's
    /// sight its state decoding must agree with what it sees, and a unit it does not see must
    /// not be decoded as present within sight (`methods::cop::local_consistency_loss`,
    /// docs/TRAINER.md). Default 1 (on); 0 turns it off.
    pub w_local: f64,
    /// Weight of the COP method's counterfactual-s0 loss: the first step's state decoding,
    /// started from an `s0` whose enemies are moved to random map points, must place every
    /// enemy the agent does not see where that `s0` says
    /// (`methods::cop::CopAgent::counterfactual_s0_loss`, docs/TRAINER.md; issue 18's
    /// diagnosis, docs/RESULTS.md "Does the COP use s0?"). Default 0 (off).
    pub w_s0_counterfactual: f64,
    /// Steps the counterfactual-s0 loss unrolls from the moved `s0` (`K`): 1 asks only the
    /// first step's picture to follow it; `K > 1` also asks agents that have not seen the real
    /// enemy (and hear only agents that have not) to keep the moved enemy where it went, for
    /// `K` steps (both learners; the fused one refuses `K > 1` with message dropout;
    /// docs/TRAINER.md). Default 1.
    pub s0_cf_horizon: u32,
}

impl Default for TrainConfig {
    fn default() -> Self {
        TrainConfig {
            map: "1o_10b_vs_1r".into(),
            method: "qmix".into(),
            laydown: "train".into(),
            seed: 1,
            t_max: 2_000_000,
            n_envs: 8,
            torch_threads: 1,
            learner: LearnerConfig::default(),
            agent: AgentConfig::default(),
            mixer: MixerConfig::default(),
            epsilon: EpsilonConfig::default(),
            schedule: ScheduleConfig::default(),
            aux: AuxConfig::default(),
            cop: CopConfig::default(),
            qmix_wstate: QmixWStateConfig::default(),
            qmix_att: QmixAttConfig::default(),
            tarmac: TarmacConfig::default(),
            ndq: NdqConfig::default(),
            masia: MasiaConfig::default(),
            world: WorldSettings::default(),
        }
    }
}

impl LearnerConfig {
    /// The learning rate after `t_env` env steps (`lr`, or the linear decay to `lr_final` over
    /// `lr_decay_steps`).
    pub fn lr_at(&self, t_env: u64) -> f64 {
        if self.lr_decay_steps == 0 {
            return self.lr;
        }
        let f = (t_env as f64 / self.lr_decay_steps as f64).min(1.0);
        self.lr + (self.lr_final - self.lr) * f
    }
}

impl Default for LearnerConfig {
    fn default() -> Self {
        LearnerConfig {
            buffer_size: 5000,
            batch_size: 32,
            updates_per_batch: 1,
            gamma: 0.99,
            lr: 5e-4,
            lr_decay_steps: 0,
            lr_final: 0.0,
            adam_beta1: 0.9,
            adam_beta2: 0.999,
            adam_eps: 1e-8,
            grad_norm_clip: 10.0,
            target_update_episodes: 200,
            double_q: true,
            td_lambda: 0.0,
            bootstrap_timeouts: true,
            backend: BackendChoice::Auto,
            device: DeviceChoice::Cpu,
            init: InitChoice::Native,
        }
    }
}

impl Default for AgentConfig {
    fn default() -> Self {
        AgentConfig {
            // The agent GRU of every method; COP's is the runtime's (one definition).
            hidden: i64::from(runtime::spec::DEFAULT_WIDTHS.hidden),
            agent_id: true,
            last_action: true,
        }
    }
}

impl Default for MixerConfig {
    fn default() -> Self {
        MixerConfig {
            embed: 32,
            hypernet_hidden: 64,
        }
    }
}

impl Default for EpsilonConfig {
    fn default() -> Self {
        EpsilonConfig {
            start: 1.0,
            finish: 0.05,
            anneal_steps: 50_000,
        }
    }
}

impl Default for ScheduleConfig {
    fn default() -> Self {
        ScheduleConfig {
            test_interval: 10_000,
            test_episodes: 32,
            checkpoint_interval: 100_000,
            track_laydowns: vec!["test3".to_string()],
            track_episodes: 32,
        }
    }
}

impl Default for AuxConfig {
    fn default() -> Self {
        AuxConfig {
            w_lop: 1.0,
            w_cop: 1.0,
            w_local: 1.0,
            w_s0_counterfactual: 0.0,
            s0_cf_horizon: 1,
        }
    }
}

/// Which parameters the TD loss trains in the COP method (the paper notes the COP formation
/// can also be trained under a fixed policy).
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum TdGradient {
    /// TD gradients reach everything (Q head, COP merge, tracker, LOP, messages). Default.
    All,
    /// TD trains only the Q head: its input `[cop, h]` is detached, so the COP formation
    /// (LOP, messages, attention, tracker, state decoder) learns from the auxiliary losses only.
    QHead,
    /// No TD gradient reaches the agent network (Q values detached): only the auxiliary
    /// losses train, i.e. the COP formation under a fixed policy. For a behaviour policy that
    /// is truly fixed, also set `epsilon.start = epsilon.finish = 1` (uniform random actions).
    None,
}

/// COP method settings (`[cop]`; see `docs/TRAINER.md`, "COP").
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct CopConfig {
    /// Message payload bytes B (1..=32). Default 8.
    pub message_bytes: u8,
    /// Bits per message element (8 or 4). Default 8.
    pub message_bits: u32,
    /// Radio range rho in map cells: j hears i iff `d(i, j) < rho` at the send step. Default
    /// 16 (the nRF24 profile's default range; the map's sight is 9).
    pub comm_range: f32,
    /// Probability of dropping each delivered message in training unrolls (not in rollouts or
    /// tests). Default 0.
    pub message_dropout: f64,
    /// Attention heads K; 0 picks the architecture's rule (1 for B <= 8, else 4). Default 0.
    pub heads: u8,
    /// Attention head dim Dh. Default 32.
    pub head_dim: i64,
    /// LOP autoencoder hidden width. Default 64.
    pub lop_hidden: i64,
    /// LOP latent L (z_lop). Default 32.
    pub z_lop: i64,
    /// Q head hidden width. Default 64.
    pub q_hidden: i64,
    /// Initial message clip c_k (the learned clips start here). Default 1.
    pub clip_init: f64,
    /// Learn the message clips c_k (PACT-style gradient through the straight-through
    /// quantizer); false keeps them at `clip_init`. Default true.
    pub learn_clip: bool,
    /// What the TD loss trains. Default `all`.
    pub td_gradient: TdGradient,
}

impl Default for CopConfig {
    fn default() -> Self {
        CopConfig {
            message_bytes: 8,
            message_bits: 8,
            comm_range: 16.0,
            message_dropout: 0.0,
            heads: 0,
            head_dim: i64::from(runtime::spec::DEFAULT_WIDTHS.head_dim),
            lop_hidden: i64::from(runtime::spec::DEFAULT_WIDTHS.lop_hidden),
            z_lop: i64::from(runtime::spec::DEFAULT_WIDTHS.z_lop),
            q_hidden: i64::from(runtime::spec::DEFAULT_WIDTHS.q_hidden),
            clip_init: 1.0,
            learn_clip: true,
            td_gradient: TdGradient::All,
        }
    }
}

impl CopConfig {
    /// Attention heads actually used (`heads`, or the architecture's rule when 0).
    pub fn resolved_heads(&self) -> u8 {
        if self.heads == 0 {
            runtime::spec::heads_for(self.message_bytes)
        } else {
            self.heads
        }
    }
}

impl EpsilonConfig {
    /// Epsilon after `t` env steps: linear from `start` to `finish` over `anneal_steps`.
    pub fn at(&self, t: u64) -> f64 {
        if self.anneal_steps == 0 || t >= self.anneal_steps {
            return self.finish;
        }
        let frac = t as f64 / self.anneal_steps as f64;
        self.start + (self.finish - self.start) * frac
    }
}

impl TrainConfig {
    /// Parses a (possibly partial) TOML text over the defaults.
    pub fn from_toml_str(text: &str, path: &str) -> Result<Self, ConfigError> {
        let cfg: TrainConfig = toml::from_str(text).map_err(|e| ConfigError::Parse {
            path: path.into(),
            message: e.to_string(),
        })?;
        cfg.validate()?;
        Ok(cfg)
    }

    /// Loads a (possibly partial) TOML file over the defaults.
    pub fn load(path: &Path) -> Result<Self, ConfigError> {
        let p = path.display().to_string();
        let text = std::fs::read_to_string(path).map_err(|source| ConfigError::Io {
            path: p.clone(),
            source,
        })?;
        let mut cfg = Self::from_toml_str(&text, &p)?;
        if let Some(dir) = path.parent() {
            cfg.anchor_laydown_paths(dir);
        }
        Ok(cfg)
    }

    /// Relative laydown paths (`laydown` and `schedule.track_laydowns`) name files relative to
    /// the working directory, as on the command line; one that is not there but is found
    /// relative to `dir` (the directory of the config file it was read from) is taken from
    /// there. So a run directory whose `config.toml` says
    /// `laydown = "../../firmware_sim/laydowns/M/L.toml"` evaluates and exports from any working
    /// directory, while configs saved by runs started in the repository root keep their meaning.
    /// Built-in names and paths found nowhere are left as they are (the laydown's own error
    /// names them when it is resolved).
    pub fn anchor_laydown_paths(&mut self, dir: &Path) {
        let anchor = |l: &mut String| {
            let p = Path::new(l.as_str());
            if firmware_sim::laydown::BUILTIN_NAMES.contains(&l.as_str())
                || p.is_absolute()
                || p.exists()
            {
                return;
            }
            let there = dir.join(p);
            if there.is_file() {
                *l = there.display().to_string();
            }
        };
        anchor(&mut self.laydown);
        self.schedule.track_laydowns.iter_mut().for_each(anchor);
    }

    /// The resolved config as TOML (what runs print and save).
    pub fn to_toml(&self) -> String {
        toml::to_string(self).expect("a TrainConfig always serialises")
    }

    /// Writes the resolved config as TOML.
    pub fn save(&self, path: &Path) -> Result<(), ConfigError> {
        std::fs::write(path, self.to_toml()).map_err(|source| ConfigError::Io {
            path: path.display().to_string(),
            source,
        })
    }

    /// Checks ranges that would otherwise fail deep inside training.
    pub fn validate(&self) -> Result<(), ConfigError> {
        let bad = |m: &str| Err(ConfigError::Invalid(m.into()));
        if self.n_envs == 0 {
            return bad("n_envs must be >= 1");
        }
        if self.torch_threads == 0 {
            return bad("torch_threads must be >= 1");
        }
        if self.learner.batch_size == 0 || self.learner.buffer_size < self.learner.batch_size {
            return bad("need 1 <= learner.batch_size <= learner.buffer_size");
        }
        if !(1..=64).contains(&self.learner.updates_per_batch) {
            return bad("need 1 <= learner.updates_per_batch <= 64");
        }
        if !(self.learner.lr_final >= 0.0 && self.learner.lr_final <= self.learner.lr) {
            return bad("need 0 <= learner.lr_final <= learner.lr");
        }
        if self.learner.backend == BackendChoice::Fused {
            if let Some(why) = crate::fused::unsupported(self) {
                let note = if cfg!(feature = "torch") {
                    ""
                } else {
                    " (the tch learner needs a build with `--features torch`, docs/TRAINER.md)"
                };
                return Err(ConfigError::Invalid(format!(
                    "learner.backend = \"fused\" does not implement {why}; use \"tch\" or \"auto\"{note}"
                )));
            }
            if self.learner.device == DeviceChoice::Cuda {
                return bad(
                    "learner.device = \"cuda\" needs the tch learner (learner.backend = \"tch\" or \"auto\"): the fused learner runs on the CPU",
                );
            }
        }
        if !self.schedule.track_laydowns.is_empty() && self.schedule.track_episodes == 0 {
            return bad("schedule.track_episodes must be >= 1 when schedule.track_laydowns is set");
        }
        if !(0.0..=1.0).contains(&self.learner.td_lambda) {
            return bad("learner.td_lambda must be in [0, 1]");
        }
        if !(0.0..=1.0).contains(&self.learner.gamma) {
            return bad("learner.gamma must be in [0, 1]");
        }
        if self.learner.lr <= 0.0 {
            return bad("learner.lr must be > 0");
        }
        if self.agent.hidden <= 0 || self.mixer.embed <= 0 || self.mixer.hypernet_hidden <= 0 {
            return bad("network widths must be > 0");
        }
        if !(0.0..=1.0).contains(&self.epsilon.start) || !(0.0..=1.0).contains(&self.epsilon.finish)
        {
            return bad("epsilon values must be in [0, 1]");
        }
        if self.learner.target_update_episodes == 0 {
            return bad("learner.target_update_episodes must be >= 1");
        }
        let a = &self.aux;
        if ![a.w_lop, a.w_cop, a.w_local, a.w_s0_counterfactual]
            .iter()
            .all(|w| w.is_finite() && *w >= 0.0)
        {
            return bad("aux weights must be finite and >= 0");
        }
        if !(1..=1000).contains(&a.s0_cf_horizon) {
            return bad("aux.s0_cf_horizon must be in 1..=1000");
        }
        let c = &self.cop;
        if !(1..=32).contains(&c.message_bytes) {
            return bad("cop.message_bytes must be in 1..=32");
        }
        if c.message_bits != 8 && c.message_bits != 4 {
            return bad("cop.message_bits must be 8 or 4");
        }
        if !(c.comm_range.is_finite() && c.comm_range >= 0.0) {
            return bad("cop.comm_range must be finite and >= 0");
        }
        if !(0.0..=1.0).contains(&c.message_dropout) {
            return bad("cop.message_dropout must be in [0, 1]");
        }
        if !(c.clip_init.is_finite() && c.clip_init > 0.0) {
            return bad("cop.clip_init must be > 0");
        }
        if c.head_dim <= 0 || c.lop_hidden <= 0 || c.z_lop <= 0 || c.q_hidden <= 0 || c.heads > 4 {
            return bad("cop widths must be > 0 and cop.heads <= 4");
        }
        let sight = self.world.sight;
        if !(sight.is_finite() && sight > 0.0) {
            return bad("world.sight must be finite and > 0");
        }
        if self.method == "cop" && sight != default_sight() {
            return Err(ConfigError::Invalid(format!(
                "world.sight = {sight}: the COP method needs the default sight {} (its runtime spec, merge table and local-consistency loss assume it); another sight is for the other methods",
                default_sight()
            )));
        }
        Ok(())
    }
}

/// Which state QMIX_wState's agents see (see `docs/BASELINES.md`).
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize)]
pub enum WStateKind {
    /// The agent's egocentric initial state `s0_i` (the knowledge COP's `h_0` gets). Default.
    #[serde(rename = "s0")]
    S0,
    /// The current global state `s_t` (an oracle).
    #[serde(rename = "st")]
    St,
}

/// QMIX_wState baseline (`[qmix_wstate]`; methods `qmix-wstate`, `qmix-wstate-s0`,
/// `qmix-wstate-st`, the last two fixing `state`).
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct QmixWStateConfig {
    /// `"s0"` (egocentric initial state) or `"st"` (current global state, oracle). Default
    /// `"s0"`.
    pub state: WStateKind,
}

impl Default for QmixWStateConfig {
    fn default() -> Self {
        QmixWStateConfig {
            state: WStateKind::S0,
        }
    }
}

/// QMIX-Att baseline (`[qmix_att]`). Radio range and byte budget are `[cop]`'s.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct QmixAttConfig {
    /// Attention heads. Default 4.
    pub heads: i64,
    /// Total attention embed width (split over the heads). Default 32.
    pub embed: i64,
    /// First hidden width of the Q MLP on `[h, attention]`. Default 128.
    pub mlp_hidden1: i64,
    /// Second hidden width of the Q MLP. Default 64.
    pub mlp_hidden2: i64,
    /// Send a quantized message of the COP byte budget instead of the raw input. Default false.
    pub budget: bool,
}

impl Default for QmixAttConfig {
    fn default() -> Self {
        QmixAttConfig {
            heads: 4,
            embed: 32,
            mlp_hidden1: 128,
            mlp_hidden2: 64,
            budget: false,
        }
    }
}

/// TarMAC baseline (`[tarmac]`). Radio range and byte budget are `[cop]`'s.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct TarmacConfig {
    /// Value width. Default 10.
    pub value_dim: i64,
    /// Signature and query width. Default 32.
    pub key_dim: i64,
    /// Signature + value become one quantized message of the COP byte budget. Default false.
    pub budget: bool,
}

impl Default for TarmacConfig {
    fn default() -> Self {
        TarmacConfig {
            value_dim: 10,
            key_dim: 32,
            budget: false,
        }
    }
}

/// NDQ baseline (`[ndq]`). Radio range and byte budget are `[cop]`'s.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct NdqConfig {
    /// Message elements addressed to each receiver. Default 3.
    pub msg_dim: i64,
    /// Hidden width of the message encoder and the inference MLP. Default 64.
    pub enc_hidden: i64,
    /// Sample messages `N(mu, 1)` (false: send `mu`). Default true.
    pub sample: bool,
    /// Weight of the whole communication loss. Default 0.1.
    pub comm_weight: f64,
    /// Weight of the expressiveness (cross-entropy) term inside it. Default 1.
    pub expr_weight: f64,
    /// Weight of the compactness (KL) term inside it. Default 1e-4.
    pub kl_weight: f64,
    /// One broadcast message of the COP byte budget, quantized. Default false.
    pub budget: bool,
}

impl Default for NdqConfig {
    fn default() -> Self {
        NdqConfig {
            msg_dim: 3,
            enc_hidden: 64,
            sample: true,
            comm_weight: 0.1,
            expr_weight: 1.0,
            kl_weight: 1e-4,
            budget: false,
        }
    }
}

/// MASIA baseline (`[masia]`). Radio range and byte budget are `[cop]`'s.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct MasiaConfig {
    /// Query/key width of the encoder's attention. Default 16.
    pub qk_dim: i64,
    /// Value width of the encoder's attention. Default 32.
    pub v_dim: i64,
    /// Encoder GRUCell width. Default 32.
    pub hidden: i64,
    /// Per-agent state representation z. Default 8.
    pub z_dim: i64,
    /// Projection (self-predictive latent) width. Default 32.
    pub proj_dim: i64,
    /// Hidden width of the decoder, projection, prediction, transition and reward MLPs.
    /// Default 64.
    pub mlp_hidden: i64,
    /// Momentum of the self-predictive target. Default 0.99.
    pub momentum: f64,
    /// State reconstruction weight. Default 1.
    pub w_state: f64,
    /// Self-predictive loss weight. Default 1.
    pub w_spr: f64,
    /// Reward prediction weight. Default 1.
    pub w_reward: f64,
    /// Send a quantized message of the COP byte budget instead of the raw input. Default false.
    pub budget: bool,
}

impl Default for MasiaConfig {
    fn default() -> Self {
        MasiaConfig {
            qk_dim: 16,
            v_dim: 32,
            hidden: 32,
            z_dim: 8,
            proj_dim: 32,
            mlp_hidden: 64,
            momentum: 0.99,
            w_state: 1.0,
            w_spr: 1.0,
            w_reward: 1.0,
            budget: false,
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_missing_config_file_names_its_cause_once() {
        let e = TrainConfig::load(Path::new("/nonexistent/cop/config.toml")).unwrap_err();
        let mut chain = e.to_string();
        let mut src = std::error::Error::source(&e);
        while let Some(s) = src {
            chain += &format!(": {s}");
            src = s.source();
        }
        let io = std::error::Error::source(&e)
            .expect("the io error is the source")
            .to_string();
        assert_eq!(
            chain,
            format!("config file /nonexistent/cop/config.toml: {io}")
        );
        assert_eq!(chain.matches(&io).count(), 1, "{chain}");
    }

    #[test]
    fn laydown_paths_are_found_next_to_the_config_file() {
        let dir = tempfile::tempdir().unwrap();
        let sub = dir.path().join("run");
        std::fs::create_dir(&sub).unwrap();
        std::fs::write(dir.path().join("spread.toml"), "not parsed here").unwrap();
        let cfg = sub.join("config.toml");
        std::fs::write(
            &cfg,
            "map = \"1o_10b_vs_1r\"\nlaydown = \"../spread.toml\"\n\
             [schedule]\ntrack_laydowns = [\"test3\", \"../spread.toml\", \"nowhere.toml\"]\n",
        )
        .unwrap();
        let c = TrainConfig::load(&cfg).unwrap();
        let want = sub.join("../spread.toml").display().to_string();
        assert_eq!(c.laydown, want);
        assert_eq!(c.schedule.track_laydowns, ["test3", &want, "nowhere.toml"]);
        assert!(Path::new(&c.laydown).is_file());
        // A path that exists from the working directory keeps its meaning.
        let mut here = TrainConfig {
            laydown: "Cargo.toml".into(),
            ..TrainConfig::default()
        };
        here.anchor_laydown_paths(&sub);
        assert_eq!(here.laydown, "Cargo.toml");
    }

    #[test]
    fn defaults_match_the_spec() {
        let c = TrainConfig::default();
        assert_eq!(c.learner.buffer_size, 5000);
        assert_eq!(c.learner.batch_size, 32);
        assert_eq!(c.learner.updates_per_batch, 1);
        assert_eq!(c.learner.lr, 5e-4);
        assert_eq!(c.learner.grad_norm_clip, 10.0);
        assert_eq!(c.mixer.embed, 32);
        assert_eq!(c.mixer.hypernet_hidden, 64);
        assert_eq!(c.agent.hidden, 64);
        assert_eq!(c.epsilon.anneal_steps, 50_000);
        c.validate().unwrap();
    }

    #[test]
    fn toml_round_trip_and_partial_files() {
        let c = TrainConfig::default();
        let back = TrainConfig::from_toml_str(&c.to_toml(), "x").unwrap();
        assert_eq!(c, back);
        let partial =
            TrainConfig::from_toml_str("seed = 7\n[learner]\nbatch_size = 4\n", "x").unwrap();
        assert_eq!(partial.seed, 7);
        assert_eq!(partial.learner.batch_size, 4);
        assert_eq!(partial.learner.buffer_size, 5000);
    }

    #[test]
    fn unknown_keys_and_bad_values_are_errors() {
        assert!(matches!(
            TrainConfig::from_toml_str("sede = 7\n", "x"),
            Err(ConfigError::Parse { .. })
        ));
        assert!(matches!(
            TrainConfig::from_toml_str("n_envs = 0\n", "x"),
            Err(ConfigError::Invalid(_))
        ));
        assert!(matches!(
            TrainConfig::from_toml_str("[learner]\nupdates_per_batch = 0\n", "x"),
            Err(ConfigError::Invalid(_))
        ));
        let c = TrainConfig::from_toml_str("[learner]\nupdates_per_batch = 4\n", "x").unwrap();
        assert_eq!(c.learner.updates_per_batch, 4);
    }

    #[test]
    fn learning_rate_is_constant_or_decays_linearly_then_stays() {
        let l = LearnerConfig::default();
        assert_eq!(l.lr_at(0), 5e-4);
        assert_eq!(l.lr_at(5_000_000), 5e-4);
        let c = TrainConfig::from_toml_str(
            "[learner]\nlr_decay_steps = 2000000\nlr_final = 0.0001\n",
            "x",
        )
        .unwrap();
        let l = &c.learner;
        assert_eq!(l.lr_at(0), 5e-4);
        assert!((l.lr_at(1_000_000) - 3e-4).abs() < 1e-15);
        assert!((l.lr_at(2_000_000) - 1e-4).abs() < 1e-15);
        assert!((l.lr_at(9_000_000) - 1e-4).abs() < 1e-15);
        // A final rate above the start, or negative, is refused.
        assert_learner_invalid(&["lr_final = 0.001", "lr_final = -0.1"]);
    }

    #[test]
    fn td_lambda_defaults_to_one_step_and_is_checked() {
        assert_eq!(LearnerConfig::default().td_lambda, 0.0);
        let c = TrainConfig::from_toml_str("[learner]\ntd_lambda = 0.6\n", "x").unwrap();
        assert_eq!(c.learner.td_lambda, 0.6);
        assert_learner_invalid(&["td_lambda = 1.5", "td_lambda = -0.1"]);
    }

    /// Each `[learner]` line is refused by validation.
    fn assert_learner_invalid(lines: &[&str]) {
        for bad in lines {
            assert!(
                matches!(
                    TrainConfig::from_toml_str(&format!("[learner]\n{bad}\n"), "x"),
                    Err(ConfigError::Invalid(_))
                ),
                "{bad} accepted"
            );
        }
    }

    #[test]
    fn local_consistency_weight_defaults_on_and_is_checked() {
        assert_eq!(AuxConfig::default().w_local, 1.0);
        // Old run configs (no key) get the default; 0 turns it off.
        let c = TrainConfig::from_toml_str("[aux]\nw_lop = 1.0\nw_cop = 1.0\n", "x").unwrap();
        assert_eq!(c.aux.w_local, 1.0);
        let c = TrainConfig::from_toml_str("[aux]\nw_local = 0.0\n", "x").unwrap();
        assert_eq!(c.aux.w_local, 0.0);
        assert_eq!(AuxConfig::default().w_s0_counterfactual, 0.0);
        assert_eq!(AuxConfig::default().s0_cf_horizon, 1);
        for bad in [
            "w_local = -1.0",
            "w_local = nan",
            "w_cop = -0.5",
            "w_s0_counterfactual = -1.0",
            "s0_cf_horizon = 0",
            "s0_cf_horizon = 1001",
        ] {
            assert!(
                matches!(
                    TrainConfig::from_toml_str(&format!("[aux]\n{bad}\n"), "x"),
                    Err(ConfigError::Invalid(_))
                ),
                "{bad}"
            );
        }
    }

    #[test]
    fn world_sight_defaults_to_the_worlds_and_is_checked() {
        let c = TrainConfig::default();
        assert_eq!(c.world.sight, 9.0);
        let w = c.world.world_config(firmware_sim::world::MapId::ALL[0]);
        assert_eq!(
            w,
            firmware_sim::world::WorldConfig::new(firmware_sim::world::MapId::ALL[0])
        );
        // Old run configs (no [world]) load with the default.
        let c = TrainConfig::from_toml_str("seed = 2\n", "x").unwrap();
        assert_eq!(c.world.sight, 9.0);
        let c = TrainConfig::from_toml_str("[world]\nsight = 15.0\n", "x").unwrap();
        assert_eq!(
            c.world
                .world_config(firmware_sim::world::MapId::ALL[0])
                .sight,
            15.0
        );
        for bad in [
            "[world]\nsight = 0.0\n",
            "method = \"cop\"\n[world]\nsight = 5.0\n",
        ] {
            assert!(
                matches!(
                    TrainConfig::from_toml_str(bad, "x"),
                    Err(ConfigError::Invalid(_))
                ),
                "{bad}"
            );
        }
        let c = TrainConfig::from_toml_str("method = \"cop\"\n[world]\nsight = 9.0\n", "x");
        assert!(c.is_ok());
    }

    #[test]
    fn epsilon_is_linear_then_flat() {
        let e = EpsilonConfig::default();
        assert_eq!(e.at(0), 1.0);
        assert!((e.at(25_000) - 0.525).abs() < 1e-12);
        assert_eq!(e.at(50_000), 0.05);
        assert_eq!(e.at(10_000_000), 0.05);
    }
}
