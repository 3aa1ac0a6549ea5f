//! Export of a trained COP run to the runtime's model file (this module), the teams that run
//! in the world (`teams.rs`: the float reference, the deployed int8 agents, the tch network),
//! and the checks of the exported model against the float one (`parity.rs`: calibration,
//! greedy-action parity, its attribution).
//!
//! `cop-train export --run DIR --out MODEL.cop`:
//! 1. loads the run's config and checkpoint (online parameters), builds the runtime [`Spec`]
//!    from the world's ego layout ([`cop_spec`]) with the learned message clips
//!    `c_k = softplus(msg_clip_raw_k)`;
//! 2. maps the tch parameters to [`FloatWeights`] ([`float_weights`]: tch `Linear` weights are
//!    `[out, in]` row-major like the runtime's; GRU `w_ih`/`w_hh` rows are gates r, z, n in both);
//! 3. calibrates the integer path's activation ranges with the runtime's float reference on
//!    greedy episodes in the world on the run's training laydown ([`calibrate_in_world`]);
//! 4. quantizes (`runtime::host::export_model`, int8 `Int8V1`), validates the bytes with
//!    `Model::new_checked`, writes `MODEL.cop.tmp` and renames it over `MODEL.cop`;
//! 5. measures greedy-action agreement of the quantized runtime agents with the float agents
//!    ([`parity_in_world`]).
//!
//! Teams run through the one episode harness, `firmware_sim::harness` (the swarm's): a
//! [`Harness`] holds a world and an ideal radio (range `cop.comm_range`, latency 1), and
//! [`run_episode`] steps a [`Team`] there; a message sent at step t is in the receivers' inbox
//! at t + 1, exactly the inbox the trainer's COP method attends over. The parity check runs
//! the quantized team in lockstep beside the float team (each hearing its own messages) as
//! one harness team.

use crate::config::{ConfigError, TrainConfig};
use crate::env::EnvDims;
use crate::fused::params::Layout;
use crate::fused::FusedLearner;
use crate::gptq::Grams;
use crate::learner::LearnerError;
use crate::methods::cop::cop_spec;
use crate::methods::MethodError;
use firmware_sim::env::EnvError;
use firmware_sim::laydown::{Laydown, LaydownError};
use firmware_sim::radio::RadioError;
use firmware_sim::world::{MapId, World, WorldConfig};
use runtime::agent::AgentError;
use runtime::codec::CodecError;
use runtime::host::{export_model, export_model_with, Calibration, FloatLayer, FloatWeights};
use runtime::model::{Model, ModelError, WriteError};
use runtime::spec::{Layer, LayerPath, QuantScheme, Spec, SpecError};
use std::path::{Path, PathBuf};
use std::sync::Arc;
#[cfg(feature = "torch")]
use {
    crate::learner::{Learner, Nets},
    std::collections::HashMap,
    tch::{Device, Kind, Tensor},
};

mod parity;
mod teams;
pub use parity::*;
pub use teams::*;

/// Errors of exporting or of the world harness.
#[derive(Debug, thiserror::Error)]
pub enum ExportError {
    /// The run directory is not a usable COP run.
    #[error("{0}")]
    Run(String),
    /// The run's `config.toml` could not be loaded (the error names the file).
    #[error(transparent)]
    Config(#[from] ConfigError),
    /// The networks could not be built or loaded.
    #[error(transparent)]
    Learner(#[from] LearnerError),
    /// The method could not be built (spec from the world layout).
    #[error(transparent)]
    Method(#[from] MethodError),
    /// A parameter is missing or has the wrong shape for the spec.
    #[error("parameter {name}: {why}")]
    Param {
        /// Parameter name.
        name: String,
        /// What is wrong.
        why: String,
    },
    /// The learned clips do not fit the runtime's clip table.
    #[error("runtime model: {got} message clips, the runtime holds at most {max}")]
    TooManyClips {
        /// Clips given.
        got: usize,
        /// The runtime's capacity (`MAX_MSG_ELEMS`).
        max: usize,
    },
    /// The runtime rejected the spec (`Spec::validate`).
    #[error("runtime spec")]
    Spec(#[from] SpecError),
    /// The runtime's model writer failed.
    #[error("runtime model writer")]
    Write(#[from] WriteError),
    /// The runtime's validating parser rejected the model.
    #[error("runtime model")]
    Model(#[from] ModelError),
    /// The runtime agent failed to be created or to step.
    #[error("runtime agent")]
    Agent(#[from] AgentError),
    /// The runtime message codec refused a message (element or payload count).
    #[error("runtime message codec")]
    Codec(#[from] CodecError),
    /// The laydown did not resolve.
    #[error("world: laydown")]
    Laydown(#[from] LaydownError),
    /// The world environment could not be built or reset.
    #[error("world: environment")]
    Env(#[from] EnvError),
    /// The radio could not be built or stepped.
    #[error("world: radio")]
    Radio(#[from] RadioError),
    /// File I/O.
    #[error("{path}")]
    Io {
        /// The path.
        path: PathBuf,
        /// The cause.
        source: std::io::Error,
    },
}

#[cfg(feature = "torch")]
pub(super) fn tensor_f32(t: &Tensor) -> Vec<f32> {
    Vec::<f32>::try_from(
        t.detach()
            .to_kind(Kind::Float)
            .to_device(Device::Cpu)
            .flatten(0, -1),
    )
    .expect("f32 tensor to host")
}

/// Named parameters to export from: the shape and values of each full name.
pub trait ParamSource {
    /// The shape and values of the parameter `name`, if there is one.
    fn param(&self, name: &str) -> Option<(Vec<usize>, Vec<f32>)>;
}

#[cfg(feature = "torch")]
impl ParamSource for HashMap<String, Tensor> {
    fn param(&self, name: &str) -> Option<(Vec<usize>, Vec<f32>)> {
        self.get(name).map(|t| {
            (
                t.size().iter().map(|&d| d as usize).collect(),
                tensor_f32(t),
            )
        })
    }
}

/// A fused parameter buffer with its layout (the tch learner's names, [`crate::fused::params`]).
#[derive(Clone, Copy, Debug)]
pub struct FusedParams<'a> {
    /// Names, shapes, offsets.
    pub layout: &'a Layout,
    /// The flat buffer.
    pub data: &'a [f32],
}

impl ParamSource for FusedParams<'_> {
    fn param(&self, name: &str) -> Option<(Vec<usize>, Vec<f32>)> {
        self.layout.find(name).map(|e| {
            (
                e.shape.clone(),
                self.data[e.offset..e.offset + e.len].to_vec(),
            )
        })
    }
}

/// The message clips `c_k = softplus(raw_k)` of a fused COP parameter set, with the fused
/// forward pass's `softplus` (the exact f32 values its training used).
pub fn learned_clips_fused(
    params: &FusedParams<'_>,
    prefix: &str,
) -> Result<Vec<f32>, ExportError> {
    let name = format!("{prefix}msg_clip_raw");
    let (_, raw) = params.param(&name).ok_or(ExportError::Param {
        name,
        why: "missing".into(),
    })?;
    Ok(raw
        .iter()
        .map(|&r| crate::fused::cop::softplus(r).0)
        .collect())
}

/// The message clips `c_k = softplus(raw_k)` of a COP parameter set (the exact f32 values the
/// tch training forward pass used; feature `torch`).
#[cfg(feature = "torch")]
pub fn learned_clips(
    params: &HashMap<String, Tensor>,
    prefix: &str,
) -> Result<Vec<f32>, ExportError> {
    let name = format!("{prefix}msg_clip_raw");
    let raw = params.get(&name).ok_or(ExportError::Param {
        name,
        why: "missing".into(),
    })?;
    Ok(tensor_f32(&tch::no_grad(|| raw.softplus())))
}

/// Maps COP parameters (names as in [`crate::fused::cop::CopNet`] and the tch `CopAgent`,
/// under `prefix`, e.g. `"agent."`) to the runtime's float weights for `spec`, checking every
/// shape.
pub fn float_weights<P: ParamSource + ?Sized>(
    params: &P,
    prefix: &str,
    spec: &Spec,
) -> Result<FloatWeights, ExportError> {
    let get = |n: &str, rows: usize, cols: Option<usize>| -> Result<Vec<f32>, ExportError> {
        let name = format!("{prefix}{n}");
        let (shape, values) = params.param(&name).ok_or_else(|| ExportError::Param {
            name: name.clone(),
            why: "missing".into(),
        })?;
        let want: Vec<usize> = match cols {
            Some(c) => vec![rows, c],
            None => vec![rows],
        };
        if shape != want {
            return Err(ExportError::Param {
                name,
                why: format!("shape {shape:?}, spec wants {want:?}"),
            });
        }
        Ok(values)
    };
    let mut layers = Vec::with_capacity(Layer::COUNT);
    for (layer, rows, cols) in spec.layers() {
        let (w, b) = match layer {
            Layer::LopEnc1 => ("lop_e1.weight", Some("lop_e1.bias")),
            Layer::LopEnc2 => ("lop_e2.weight", Some("lop_e2.bias")),
            Layer::LopDec1 => ("lop_d1.weight", Some("lop_d1.bias")),
            Layer::LopDec2 => ("lop_d2.weight", Some("lop_d2.bias")),
            Layer::Q1 => ("q1.weight", Some("q1.bias")),
            Layer::Q2 => ("q2.weight", Some("q2.bias")),
            Layer::AttQ => ("att_q.weight", None),
            Layer::AttK => ("att_k.weight", None),
            Layer::AttV => ("att_v.weight", None),
            // PyTorch GRUCell rows are gates (r, z, n), the runtime's order.
            Layer::GruIh => ("gru.w_ih", Some("gru.b_ih")),
            Layer::GruHh => ("gru.w_hh", Some("gru.b_hh")),
            Layer::Init => ("init.weight", Some("init.bias")),
            Layer::StateDec => ("state_dec.weight", Some("state_dec.bias")),
            Layer::MsgEnc => ("msg.weight", Some("msg.bias")),
        };
        let w = get(w, rows, Some(cols))?;
        let b = match b {
            Some(b) => get(b, rows, None)?,
            None => vec![0.0; rows],
        };
        layers.push(FloatLayer { rows, cols, w, b });
    }
    Ok(FloatWeights { layers })
}

/// `spec` with its message clip table replaced by `clips`.
pub fn with_clips(spec: &Spec, clips: &[f32]) -> Result<Spec, ExportError> {
    let mut s = spec.clone();
    s.msg_clip.clear();
    for &c in clips {
        s.msg_clip.push(c).map_err(|_| ExportError::TooManyClips {
            got: clips.len(),
            max: runtime::spec::MAX_MSG_ELEMS,
        })?;
    }
    s.validate()?;
    Ok(s)
}

/// A trained COP run loaded for export: config, spec (learned clips), float weights and the
/// networks (fused always, tch with the feature `torch`).
pub struct LoadedRun {
    /// The run's resolved config.
    pub cfg: TrainConfig,
    /// The map.
    pub map: MapId,
    /// The runtime spec with the learned clips.
    pub spec: Spec,
    /// The float weights in the runtime's layout.
    pub weights: FloatWeights,
    /// The fused networks.
    pub fused: crate::fused::Nets,
    /// Their online parameters (of the checkpoint).
    pub params: Vec<f32>,
    /// The tch networks (online parameters of the checkpoint; feature `torch`).
    #[cfg(feature = "torch")]
    pub nets: Nets,
}

/// The trainer's environment dims of a world map (as `crate::sim` reports them).
pub fn world_dims(map: MapId) -> EnvDims {
    let w = World::new(WorldConfig::new(map));
    EnvDims {
        n_agents: w.n_agents(),
        n_actions: w.n_actions(),
        obs_dim: w.obs_dim(),
        state_dim: w.state_dim(),
        ego_dim: w.ego_state_dim(),
        n_units: w.n_agents() + w.n_enemies(),
        episode_limit: map.limit() as usize,
    }
}

/// Loads the online COP networks of the run in `run_dir`.
pub fn load_run(run_dir: &Path) -> Result<LoadedRun, ExportError> {
    load_run_on(run_dir, crate::config::DeviceChoice::Cpu)
}

/// [`load_run`] with the tch networks on `device` (`cuda`: feature `torch` and a GPU libtorch
/// finds; the spec and weights are the same on any device).
pub fn load_run_on(
    run_dir: &Path,
    device: crate::config::DeviceChoice,
) -> Result<LoadedRun, ExportError> {
    crate::backend::check_device(device)?;
    let cfg = TrainConfig::load(&run_dir.join("config.toml"))?;
    if cfg.method != "cop" {
        return Err(ExportError::Run(format!(
            "{}: method is '{}', only cop runs export",
            run_dir.display(),
            cfg.method
        )));
    }
    let map = MapId::from_name(&cfg.map)
        .ok_or_else(|| ExportError::Run(format!("map '{}' has no world", cfg.map)))?;
    let ck = crate::train::find_checkpoint(run_dir)
        .ok_or_else(|| ExportError::Run(format!("{}: no checkpoint", run_dir.display())))?;
    // The training laydown must resolve (calibration runs on it).
    Laydown::resolve(map, &cfg.laydown)?;
    let dims = world_dims(map);
    let path = ck.join("params.safetensors");
    let fe = |e: crate::fused::FusedError| ExportError::Run(e.to_string());
    let fused = crate::fused::Nets::new(dims, &cfg).map_err(fe)?;
    let params = FusedLearner::load_online(&fused, &path).map_err(fe)?;
    // With the feature `torch` the tch networks give the spec and weights, as they always did
    // (the clips by libtorch's softplus); without it the fused ones (the fused softplus).
    #[cfg(feature = "torch")]
    let (nets, (spec, weights)) = {
        let nets = Nets::new(&dims, &cfg, crate::backend::tch_device(device)?)?;
        Learner::load_online(&nets, &path)?;
        let sw = spec_and_weights(&nets, map, &cfg)?;
        (nets, sw)
    };
    #[cfg(not(feature = "torch"))]
    let (spec, weights) = spec_and_weights_fused(&fused, &params, map, &cfg)?;
    Ok(LoadedRun {
        cfg,
        map,
        spec,
        weights,
        fused,
        params,
        #[cfg(feature = "torch")]
        nets,
    })
}

/// The spec (with learned clips) and float weights of fused COP networks `nets` with
/// parameters `params`.
pub fn spec_and_weights_fused(
    nets: &crate::fused::Nets,
    params: &[f32],
    map: MapId,
    cfg: &TrainConfig,
) -> Result<(Spec, FloatWeights), ExportError> {
    let p = FusedParams {
        layout: &nets.layout,
        data: params,
    };
    let spec = with_clips(&cop_spec(map, cfg)?, &learned_clips_fused(&p, "agent.")?)?;
    let weights = float_weights(&p, "agent.", &spec)?;
    Ok((spec, weights))
}

/// The spec (with learned clips) and float weights of tch COP networks (feature `torch`).
#[cfg(feature = "torch")]
pub fn spec_and_weights(
    nets: &Nets,
    map: MapId,
    cfg: &TrainConfig,
) -> Result<(Spec, FloatWeights), ExportError> {
    let params: HashMap<String, Tensor> = nets.vs.variables();
    let spec = with_clips(&cop_spec(map, cfg)?, &learned_clips(&params, "agent.")?)?;
    let weights = float_weights(&params, "agent.", &spec)?;
    Ok((spec, weights))
}

/// Options of [`export_run`].
#[derive(Clone, Debug)]
pub struct ExportOptions {
    /// Greedy calibration episodes on the training laydown. Default 64.
    pub calib_episodes: usize,
    /// Episodes of the parity check after writing. Default 50.
    pub parity_episodes: usize,
    /// Seed of the calibration and parity episode seeds. Default 7.
    pub seed: u64,
    /// Also run [`parity_attribution`] on the parity episodes. Default false.
    pub attribute: bool,
    /// Weight rounding. Default [`Rounding::Gptq`].
    pub rounding: Rounding,
    /// The model file's quantization scheme. Default [`QuantScheme::Int8V3`] (every integer-path
    /// activation int16, f32 Q head output layers; `Int8V2` keeps the LOP autoencoder's points
    /// 8-bit, `Int8V1` is the all-int8 integer path).
    pub scheme: QuantScheme,
}

/// How [`export_run`] rounds the weights to int8 (per-row symmetric scales either way).
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq, serde::Serialize)]
pub enum Rounding {
    /// Each weight to its nearest int8 step.
    Nearest,
    /// GPTQ on the calibration rollouts' layer inputs ([`crate::gptq`]).
    #[default]
    Gptq,
}

impl Default for ExportOptions {
    fn default() -> Self {
        ExportOptions {
            calib_episodes: 64,
            parity_episodes: 50,
            seed: 7,
            attribute: false,
            rounding: Rounding::default(),
            scheme: QuantScheme::Int8V3,
        }
    }
}

/// What [`export_run`] did.
#[derive(Clone, Debug, serde::Serialize)]
pub struct ExportReport {
    /// The model file written.
    pub path: PathBuf,
    /// Its size in bytes.
    pub bytes: usize,
    /// int8 weight bytes (the spec's count).
    pub weight_bytes: usize,
    /// The learned message clips.
    pub clips: Vec<f32>,
    /// Greedy-action agreement, quantized vs float.
    pub parity: Parity,
    /// With [`ExportOptions::attribute`]: [`parity_attribution`]'s rows.
    pub attribution: Vec<(String, Parity)>,
}

/// Quantizes `weights` for `spec` with `cal` and checks the bytes with the runtime's parser.
pub fn build_model(
    spec: &Spec,
    weights: &FloatWeights,
    cal: &Calibration,
) -> Result<Vec<u8>, ExportError> {
    let bytes = export_model(spec, weights, cal)?;
    Model::new_checked(&bytes)?;
    Ok(bytes)
}

/// Like [`build_model`] with the weights rounded by GPTQ on the recorded input statistics
/// `grams` ([`crate::gptq`]); also returns the float weights the int8 values stand for.
pub fn build_model_gptq(
    spec: &Spec,
    weights: &FloatWeights,
    cal: &Calibration,
    grams: &Grams,
) -> Result<(Vec<u8>, FloatWeights), ExportError> {
    let rows = crate::gptq::round_all(weights, grams);
    let bytes = export_model_with(spec, weights, cal, |l, _| rows[l as usize].clone())?;
    Model::new_checked(&bytes)?;
    let mut rounded = crate::gptq::rounded_weights(weights, &rows);
    // A layer the scheme stores in f32 keeps its float weights.
    for l in Layer::ALL {
        if spec.quant.path(l) == LayerPath::Float {
            rounded.layers[l as usize] = weights.layers[l as usize].clone();
        }
    }
    Ok((bytes, rounded))
}

/// [`runtime::host::write_atomic`] with the export error type.
pub fn write_atomic(path: &Path, bytes: &[u8]) -> Result<(), ExportError> {
    runtime::host::write_atomic(path, bytes).map_err(|source| ExportError::Io {
        path: path.to_path_buf(),
        source,
    })
}

/// Exports the COP run in `run_dir` to the model file `out` (see the module docs).
pub fn export_run(
    run_dir: &Path,
    out: &Path,
    opts: &ExportOptions,
) -> Result<ExportReport, ExportError> {
    let mut run = load_run(run_dir)?;
    run.spec.quant = opts.scheme;
    let lay = Arc::new(Laydown::resolve(run.map, &run.cfg.laydown)?);
    let range = run.cfg.cop.comm_range;
    let (cal, grams) = record_in_world(
        &run.spec,
        &run.weights,
        run.map,
        lay.clone(),
        range,
        &seeds(opts.seed, "export-calibration", opts.calib_episodes),
    )?;
    let (bytes, rounded) = match opts.rounding {
        Rounding::Nearest => (
            build_model(&run.spec, &run.weights, &cal)?,
            run.weights.int8_rounded_in(run.spec.quant),
        ),
        Rounding::Gptq => build_model_gptq(&run.spec, &run.weights, &cal, &grams)?,
    };
    write_atomic(out, &bytes)?;
    let parity_seeds = seeds(opts.seed, "export-parity", opts.parity_episodes);
    let parity = parity_in_world(
        &run.spec,
        &run.weights,
        &bytes,
        run.map,
        lay.clone(),
        range,
        &parity_seeds,
    )?;
    let attribution = if opts.attribute {
        parity_attribution(
            &run.spec,
            &run.weights,
            &rounded,
            &cal,
            run.map,
            lay,
            range,
            &parity_seeds,
        )?
    } else {
        Vec::new()
    };
    Ok(ExportReport {
        path: out.to_path_buf(),
        bytes: bytes.len(),
        weight_bytes: run.spec.weight_bytes(),
        clips: run.spec.msg_clip.iter().copied().collect(),
        parity,
        attribution,
    })
}

#[cfg(test)]
mod tests {
    use super::*;
    use runtime::spec::{spec_1o_10b, MsgBits};
    use std::error::Error as _;

    /// `{:#}` of anyhow: each cause once, `": "`-separated.
    fn chain(e: ExportError) -> String {
        format!("{:#}", anyhow::Error::from(e))
    }

    /// Issue 16: the runtime and world errors were flattened to strings; the typed cause is now
    /// kept (matchable, and reachable through `source()`), and printed once.
    #[test]
    fn export_errors_keep_the_typed_source() {
        let spec = spec_1o_10b(8, MsgBits::Eight, 1.0);
        let mut clips = vec![1.0f32; 8];
        clips[7] = 1.9e38;
        let e = with_clips(&spec, &clips).unwrap_err();
        assert!(matches!(
            e,
            ExportError::Spec(SpecError::ClipValue { index: 7 })
        ));
        assert_eq!(
            e.source().and_then(|s| s.downcast_ref::<SpecError>()),
            Some(&SpecError::ClipValue { index: 7 })
        );
        assert_eq!(
            chain(e),
            "runtime spec: message clip 7 is not a finite value in (0, 1e6]"
        );
        let e = with_clips(&spec, &[1.0; 65]).unwrap_err();
        assert!(matches!(e, ExportError::TooManyClips { got: 65, max: 64 }));

        // The validating parser, before any world work.
        let lay = Arc::new(Laydown::resolve(MapId::O1B10VsR1, "train").unwrap());
        let w = FloatWeights::random(&spec, 0);
        let e = parity_in_world(
            &spec,
            &w,
            b"junk",
            MapId::O1B10VsR1,
            lay.clone(),
            16.0,
            &[1],
        )
        .unwrap_err();
        let m = match &e {
            ExportError::Model(m) => *m,
            _ => panic!("{e:?}"),
        };
        assert!(matches!(m, ModelError::HeaderTruncated { .. }), "{m:?}");
        assert_eq!(chain(e), format!("runtime model: {m}"));

        // The world side: laydown, environment, radio.
        let le = Laydown::resolve(MapId::O1B10VsR1, "no-such-laydown").unwrap_err();
        let text = le.to_string();
        let e = ExportError::from(le);
        assert!(e
            .source()
            .is_some_and(|s| s.downcast_ref::<LaydownError>().is_some()));
        let c = chain(e);
        assert!(c.starts_with(&format!("world: laydown: {text}")), "{c}");
        assert_eq!(c.matches(&text).count(), 1, "{c}");
        let other = Laydown::resolve(MapId::O1R2VsR4, "train").unwrap();
        let Err(e) = Harness::new(MapId::O1B10VsR1, Arc::new(other), 16.0, 8) else {
            panic!("a 1o_2r_vs_4r laydown in a 1o_10b_vs_1r world")
        };
        assert!(matches!(e, ExportError::Env(_)), "{e:?}");
        // The harness builds its radio at once: a bad range fails there.
        let Err(e) = Harness::new(MapId::O1B10VsR1, lay, -1.0, 8) else {
            panic!("range -1 accepted")
        };
        assert!(
            matches!(
                e,
                ExportError::Radio(RadioError::InvalidConfig { field: "range", .. })
            ),
            "{e:?}"
        );

        // The runtime agent and codec.
        let e = ExportError::from(AgentError::NoAvailableAction);
        assert!(e
            .source()
            .is_some_and(|s| s.downcast_ref::<AgentError>().is_some()));
        assert_eq!(chain(e), "runtime agent: no action is available");
        let ce = CodecError::PayloadLen { got: 3, want: 8 };
        assert_eq!(
            chain(ExportError::from(ce)),
            format!("runtime message codec: {ce}")
        );

        // A run directory without config.toml: the config error, naming the file, once.
        let dir = tempfile::tempdir().unwrap();
        let Err(e) = load_run(dir.path()) else {
            panic!("loaded an empty run directory")
        };
        assert!(
            matches!(e, ExportError::Config(ConfigError::Io { .. })),
            "{e:?}"
        );
        assert!(chain(e).contains("config.toml"));
    }
}
