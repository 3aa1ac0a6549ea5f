//! `cop-sim run` and `cop-sim sweep-radio`: the deployed swarm in the world behind the radio.

use anyhow::{Context, Result};
use clap::Args;
use firmware_sim::laydown::Laydown;
use firmware_sim::plot::{line_plot, Band, Chart, Legend, Series, PALETTE};
use firmware_sim::radio::{GilbertElliott, Profile, RadioConfig};
use firmware_sim::render::{Image, Rgb};
use firmware_sim::swarm::{render_step, untrained_model, Swarm, SwarmConfig, SwarmSummary};
use firmware_sim::world::{BaneDamage, MapId, WorldConfig};
use runtime::model::Model;
use serde::Serialize;
use std::borrow::Cow;
use std::io::IsTerminal;
use std::path::{Path, PathBuf};
use std::sync::atomic::{AtomicUsize, Ordering};
use std::time::Instant;

/// World settings of the swarm commands.
#[derive(Args, Debug, Clone)]
pub struct SwarmWorldArgs {
    /// Map: 1o_10b_vs_1r, 1o_2r_vs_4r or 3s_vs_5z. Default: the model's map, or 1o_10b_vs_1r
    /// when no --model is given.
    #[arg(long, value_name = "MAP", value_parser = super::parse_map)]
    map: Option<MapId>,
    /// Baneling damage stats: 16 (SC2 4.10, as SMAC; default) or 20 (current game).
    #[arg(long, value_name = "16|20", default_value = "16", value_parser = super::parse_bane)]
    bane_damage: BaneDamage,
    /// Use the `hard` observation preset (sight 2, shoot range 2, no health of other units);
    /// the model must have been trained for it (its observation size differs).
    #[arg(long)]
    hard: bool,
    /// Exact weapon periods: turn off the attack jitter (`U{0,1,2}` extra loops after each
    /// shot, on by default; docs/LAYDOWNS.md "Seeded variation").
    #[arg(long)]
    no_attack_jitter: bool,
    /// Start-jitter radius in cells for every laydown group (0: off); default: the laydown's
    /// own `start_jitter` (0.5 unless the file says otherwise).
    #[arg(long, value_name = "R")]
    start_jitter: Option<f32>,
}

/// Radio settings of the swarm commands.
///
/// The radio config starts from `--radio-config FILE` if given (else from the defaults shown
/// below), and every radio flag given on the command line replaces that field of it.
#[derive(Args, Debug, Clone)]
pub struct RadioArgs {
    /// Radio config file (TOML): the `RadioConfig` fields of docs/RADIO.md (`profile`, `range`,
    /// `loss`, `[burst]` with `p_gb`, `p_bg`, `loss_good`, `loss_bad`, `latency_steps`,
    /// `duplicate_prob`, `reorder_prob`, `ber`, `frame_check`); missing fields take their
    /// defaults, unknown fields are an error. The radio flags below, where given, override the
    /// file's fields (`--burst` replaces the whole `[burst]` table).
    #[arg(long, value_name = "FILE")]
    radio_config: Option<PathBuf>,
    /// Radio profile: nrf24 (32 B payload, range 16), ble-adv (24 B, 8), lora-us915-sf10 (11 B,
    /// 64), ieee802154 (116 B, 12) or ideal (no limit, everyone hears everyone; the default). A
    /// model whose message is larger than the profile's payload is refused at start-up.
    #[arg(long, value_name = "PROFILE")]
    radio: Option<Profile>,
    /// Radio range rho in map cells (a teammate hears a message iff d < rho); default: the
    /// profile's.
    #[arg(long, value_name = "CELLS")]
    range: Option<f32>,
    /// Independent frame loss probability per link and frame, in [0, 1] (default 0).
    #[arg(long, value_name = "P")]
    loss: Option<f64>,
    /// Gilbert-Elliott burst loss `p_gb,p_bg[,loss_bad[,loss_good]]`: per-step probabilities of a
    /// link going bad and of recovering, the loss probability in the bad state (default 1) and
    /// in the good state (default 0).
    #[arg(long, value_name = "P_GB,P_BG[,LOSS_BAD[,LOSS_GOOD]]", value_parser = parse_burst)]
    burst: Option<GilbertElliott>,
    /// Steps from sending to delivery (at least 1; default 1, the paper's setting).
    #[arg(long, value_name = "STEPS")]
    latency: Option<u32>,
    /// Bit error rate on payload bits, in [0, 1] (default 0). With the frame check on (default)
    /// a frame with any flipped bit is dropped.
    #[arg(long, value_name = "P")]
    ber: Option<f64>,
    /// Turn the frame check off: frames with bit errors are delivered garbled to the decoder.
    #[arg(long)]
    no_frame_check: bool,
    /// Probability that a delivered frame arrives twice (default 0).
    #[arg(long, value_name = "P")]
    duplicate: Option<f64>,
    /// Probability that a delivered frame is held back one extra step (default 0).
    #[arg(long, value_name = "P")]
    reorder: Option<f64>,
}

impl RadioArgs {
    /// The file's config (or the defaults) with the given flags applied.
    fn config(&self) -> Result<RadioConfig> {
        let mut c = match &self.radio_config {
            Some(path) => load_radio_config(path)?,
            None => RadioConfig::default(),
        };
        if let Some(p) = self.radio {
            c.profile = p;
        }
        if self.range.is_some() {
            c.range = self.range;
        }
        if let Some(v) = self.loss {
            c.loss = v;
        }
        if self.burst.is_some() {
            c.burst = self.burst;
        }
        if let Some(v) = self.latency {
            c.latency_steps = v;
        }
        if let Some(v) = self.ber {
            c.ber = v;
        }
        if self.no_frame_check {
            c.frame_check = false;
        }
        if let Some(v) = self.duplicate {
            c.duplicate_prob = v;
        }
        if let Some(v) = self.reorder {
            c.reorder_prob = v;
        }
        Ok(c)
    }
}

/// Reads a TOML [`RadioConfig`]; the error names the file (and the TOML line for bad syntax,
/// types or unknown fields).
fn load_radio_config(path: &Path) -> Result<RadioConfig> {
    let text = std::fs::read_to_string(path)
        .with_context(|| format!("--radio-config {}: cannot read the file", path.display()))?;
    toml::from_str(&text).map_err(|e| {
        anyhow::anyhow!(
            "--radio-config {}: not a valid radio config (docs/RADIO.md, \"Config\"): {}",
            path.display(),
            e.to_string().trim_end()
        )
    })
}

fn parse_burst(s: &str) -> Result<GilbertElliott, String> {
    const FORM: &str = "p_gb,p_bg[,loss_bad[,loss_good]]";
    let v: Vec<f64> = s
        .split(',')
        .map(|x| x.trim().parse::<f64>())
        .collect::<Result<_, _>>()
        .map_err(|e| format!("--burst {s:?}: {e}; expected {FORM}"))?;
    if !(2..=4).contains(&v.len()) {
        return Err(format!("--burst {s:?}: expected 2 to 4 numbers {FORM}"));
    }
    Ok(GilbertElliott {
        p_gb: v[0],
        p_bg: v[1],
        loss_bad: v.get(2).copied().unwrap_or(1.0),
        loss_good: v.get(3).copied().unwrap_or(0.0),
    })
}

/// One loss rate of `--losses`.
fn parse_probability(s: &str) -> Result<f64, String> {
    let p: f64 = s.trim().parse().map_err(|e| format!("{e}"))?;
    if !(0.0..=1.0).contains(&p) {
        return Err(format!("{p} is not a probability in [0, 1]"));
    }
    Ok(p)
}

/// One range of `--ranges` (map cells).
fn parse_positive(s: &str) -> Result<f64, String> {
    let r: f64 = s.trim().parse().map_err(|e| format!("{e}"))?;
    if !(r.is_finite() && r > 0.0) {
        return Err(format!("{r} must be a finite number > 0"));
    }
    Ok(r)
}

/// `--health-threshold`.
fn parse_finite(s: &str) -> Result<f32, String> {
    let x: f32 = s.trim().parse().map_err(|e| format!("{e}"))?;
    if !x.is_finite() {
        return Err("must be a finite number".into());
    }
    Ok(x)
}

/// `cop-sim run`.
#[derive(Args, Debug)]
pub struct RunArgs {
    /// Model file (.cop, from the trainer's export). Default: models/<map>.cop if it exists
    /// (looked up in ./models and in the repository's models/), else the shipped untrained model
    /// (random weights, reported as UNTRAINED: its numbers are plumbing only).
    #[arg(long, value_name = "FILE")]
    model: Option<PathBuf>,
    #[command(flatten)]
    world: SwarmWorldArgs,
    /// Laydown episodes start from: train, test1, test2, test3, or a laydown file.
    #[arg(long, value_name = "NAME|FILE", default_value = "train")]
    laydown: String,
    /// Number of episodes (episode k starts from `episode_seed(seed, laydown, 0, k)`, the same
    /// episodes `scripted` plays).
    #[arg(long, value_name = "N", default_value_t = 200, value_parser = super::at_least_one)]
    episodes: usize,
    #[command(flatten)]
    radio: RadioArgs,
    /// Deliver no messages at all (every inbox empty): the paper's message-dropping test.
    #[arg(long)]
    no_messages: bool,
    /// Master seed of the episodes (the radio of each episode is seeded from its episode seed).
    #[arg(long, value_name = "SEED", default_value_t = 0)]
    seed: u64,
    /// Worker threads (0: all cores). Results other than timings do not depend on it.
    #[arg(long, value_name = "N", default_value_t = 0)]
    threads: usize,
    /// A unit counts as present in a COP when its predicted health fraction is above this
    /// (for the hallucination counts and the pictures).
    #[arg(long, value_name = "H", default_value_t = 0.1, value_parser = parse_finite)]
    health_threshold: f32,
    /// Print one JSON object instead of the table.
    #[arg(long)]
    json: bool,
    /// Also write PNGs of episode K (the true state beside every agent's COP, one file per
    /// step) into --out.
    #[arg(long, value_name = "K", requires = "out")]
    render_episode: Option<u64>,
    /// Output directory for --render-episode.
    #[arg(long, value_name = "DIR")]
    out: Option<PathBuf>,
    /// Pixels per map cell in the pictures, 2 to 64.
    #[arg(long, value_name = "PX", default_value_t = 8, value_parser = clap::value_parser!(u32).range(2..=64))]
    px: u32,
}

/// `cop-sim sweep-radio`: two sweeps.
/// With one model (or none: the default model) and no `--radios`, the loss and
/// range sweep of that model under one profile (`--radio`, `--losses`, `--range`, `--ranges`).
/// With several `--model`s, or with `--radios`, the payload sweep: every model under every
/// profile of `--radios` at each loss of `--payload-losses` (`--range` or each profile's
/// range), plus each model once without messages.
#[derive(Args, Debug)]
pub struct SweepArgs {
    /// Model file; default as for `run`. Repeat it (`--model a.cop --model b.cop ...`) to
    /// compare models of one map in the payload sweep (see --radios); the same file twice is
    /// an error.
    #[arg(long, value_name = "FILE")]
    model: Vec<PathBuf>,
    #[command(flatten)]
    world: SwarmWorldArgs,
    /// Laydown: train, test1, test2, test3, or a laydown file.
    #[arg(long, value_name = "NAME|FILE", default_value = "train")]
    laydown: String,
    /// Episodes per sweep point (the same episode seeds at every point).
    #[arg(long, value_name = "N", default_value_t = 100, value_parser = super::at_least_one)]
    episodes: usize,
    /// One-model sweep: radio profile of every point (its payload limit applies). Default:
    /// ideal.
    #[arg(long, value_name = "PROFILE")]
    radio: Option<Profile>,
    /// One-model sweep: loss rates of the loss sweep (at --range), comma-separated, each in
    /// [0, 1]. Default: 0,0.1,0.2,0.3,0.4,0.5,0.6,0.7,0.8,0.9.
    #[arg(
        long,
        value_name = "P,...",
        value_delimiter = ',',
        value_parser = parse_probability
    )]
    losses: Option<Vec<f64>>,
    /// Radio range in map cells: of the one-model loss sweep, and of every profile in the
    /// payload sweep. Default: the profile's (nrf24 16, ble-adv 8, lora-us915-sf10 64,
    /// ieee802154 12, ideal 1000000: the whole map).
    #[arg(long, value_name = "CELLS")]
    range: Option<f32>,
    /// One-model sweep: ranges (map cells, each > 0) of the range sweep (at loss 0),
    /// comma-separated. The maps are 32 x 32 cells; sight is 9 by default. Default:
    /// 1,2,4,6,9,12,16,24,32,46.
    #[arg(
        long,
        value_name = "CELLS,...",
        value_delimiter = ',',
        value_parser = parse_positive
    )]
    ranges: Option<Vec<f64>>,
    /// Payload sweep (on with several --model, or with this flag for any number): the radio
    /// profiles, comma-separated, from nrf24 (32 B payload), ble-adv (24 B),
    /// lora-us915-sf10 (11 B), ieee802154 (116 B), ideal (no limit). Each model runs under
    /// each profile at --range or the profile's range, at every loss of --payload-losses. A
    /// model whose message (msg_bytes) is larger than a profile's payload limit does not fit
    /// it: it is not run there, is reported as "does not fit (B > limit)" and is left out of
    /// the plot. Default: all five.
    #[arg(long, value_name = "PROFILE,...", value_delimiter = ',')]
    radios: Option<Vec<Profile>>,
    /// Payload sweep: loss rates, comma-separated, each in [0, 1]. Default: 0,0.3.
    #[arg(
        long,
        value_name = "P,...",
        value_delimiter = ',',
        value_parser = parse_probability
    )]
    payload_losses: Option<Vec<f64>>,
    /// Master seed.
    #[arg(long, value_name = "SEED", default_value_t = 0)]
    seed: u64,
    /// Worker threads (0: all cores).
    #[arg(long, value_name = "N", default_value_t = 0)]
    threads: usize,
    /// Output directory: sweep.md, sweep.json, sweep_loss.png, sweep_range.png (one-model
    /// sweep) or payload.md, payload.json, payload.png (payload sweep).
    #[arg(long, value_name = "DIR")]
    out: PathBuf,
}

/// Loss rates of the one-model loss sweep without `--losses`.
const DEFAULT_LOSSES: [f64; 10] = [0.0, 0.1, 0.2, 0.3, 0.4, 0.5, 0.6, 0.7, 0.8, 0.9];
/// Ranges of the one-model range sweep without `--ranges`.
const DEFAULT_RANGES: [f64; 10] = [1.0, 2.0, 4.0, 6.0, 9.0, 12.0, 16.0, 24.0, 32.0, 46.0];
/// Loss rates of the payload sweep without `--payload-losses`.
const DEFAULT_PAYLOAD_LOSSES: [f64; 2] = [0.0, 0.3];

/// A loaded model file and where it came from.
struct LoadedModel {
    bytes: Cow<'static, [u8]>,
    source: String,
    untrained: bool,
    map: MapId,
}

/// The default model file of `map`, if one is shipped.
fn default_model_path(map: MapId) -> Option<PathBuf> {
    let name = format!("{}.cop", map.name());
    let repo = Path::new(env!("CARGO_MANIFEST_DIR"))
        .join("..")
        .join("models");
    [PathBuf::from("models"), repo]
        .into_iter()
        .map(|d| d.join(&name))
        .find(|p| p.is_file())
}

fn load_model(path: Option<&Path>, map: Option<MapId>) -> Result<LoadedModel> {
    let (bytes, source, untrained, default_map) = match path {
        Some(p) => {
            let b = std::fs::read(p).with_context(|| format!("reading model {}", p.display()))?;
            (Cow::Owned(b), p.display().to_string(), false, None)
        }
        None => {
            let m = map.unwrap_or(MapId::O1B10VsR1);
            match default_model_path(m) {
                Some(p) => {
                    let b = std::fs::read(&p)
                        .with_context(|| format!("reading model {}", p.display()))?;
                    (Cow::Owned(b), p.display().to_string(), false, Some(m))
                }
                None => (
                    Cow::Borrowed(untrained_model(m)),
                    format!("models/untrained/{}.cop (built in)", m.name()),
                    true,
                    Some(m),
                ),
            }
        }
    };
    let model = Model::new_checked(&bytes)
        .map_err(|e| anyhow::anyhow!("model {source} is not a valid model file: {e}"))?;
    // A copy of a shipped untrained model is still untrained.
    let untrained = untrained
        || MapId::ALL
            .into_iter()
            .any(|m| untrained_model(m) == &bytes[..]);
    let spec_map = model.spec().map.as_str().to_string();
    let map = match map.or(default_map) {
        Some(m) => m,
        None => MapId::from_name(&spec_map).with_context(|| {
            format!("model {source} is for map {spec_map:?}, which this build does not know; pass --map")
        })?,
    };
    Ok(LoadedModel {
        bytes,
        source,
        untrained,
        map,
    })
}

fn world_config(w: &SwarmWorldArgs, map: MapId) -> WorldConfig {
    let mut cfg = if w.hard {
        WorldConfig::hard(map)
    } else {
        WorldConfig::new(map)
    };
    cfg.bane_damage = w.bane_damage;
    cfg.attack_jitter = !w.no_attack_jitter;
    cfg.start_jitter = w.start_jitter;
    cfg
}

#[derive(Serialize)]
struct ModelInfo {
    source: String,
    untrained: bool,
    label: &'static str,
    file_bytes: usize,
    msg_bytes: u8,
    msg_bits: u32,
    heads: u8,
    hidden: u16,
}

impl ModelInfo {
    fn new(m: &LoadedModel, model: &Model<'_>) -> ModelInfo {
        let s = model.spec();
        ModelInfo {
            source: m.source.clone(),
            untrained: m.untrained,
            label: if m.untrained {
                "UNTRAINED (random weights: numbers are plumbing only)"
            } else {
                "trained"
            },
            file_bytes: m.bytes.len(),
            msg_bytes: s.msg_bytes,
            msg_bits: s.msg_bits.bits(),
            heads: s.heads,
            hidden: s.hidden,
        }
    }
}

#[derive(Serialize)]
struct RunReport<'a> {
    command: &'static str,
    map: &'static str,
    laydown: &'a str,
    model: ModelInfo,
    /// The world's knobs (stats version, bane damage, sight...), logged with every result.
    world: &'a firmware_sim::world::WorldConfig,
    radio: RadioConfig,
    no_messages: bool,
    seed: u64,
    episodes: usize,
    threads: usize,
    seconds: f64,
    episodes_per_s: f64,
    warnings: &'a [String],
    #[serde(flatten)]
    summary: SwarmSummary,
}

/// A progress line on stderr (only when stderr is a terminal).
struct Progress {
    done: AtomicUsize,
    total: usize,
    label: String,
    on: bool,
    start: Instant,
}

impl Progress {
    fn new(label: String, total: usize) -> Progress {
        Progress {
            done: AtomicUsize::new(0),
            total,
            label,
            on: std::io::stderr().is_terminal(),
            start: Instant::now(),
        }
    }
    fn tick(&self) {
        let d = self.done.fetch_add(1, Ordering::Relaxed) + 1;
        let step = (self.total / 100).max(1);
        if self.on && (d.is_multiple_of(step) || d == self.total) {
            let rate = d as f64 / self.start.elapsed().as_secs_f64().max(1e-9);
            eprint!(
                "\r{}: {d}/{} episodes ({rate:.1}/s)   ",
                self.label, self.total
            );
            if d == self.total {
                eprintln!();
            }
        }
    }
}

/// `cop-sim run`.
pub fn run(a: RunArgs) -> Result<()> {
    let lm = load_model(a.model.as_deref(), a.world.map)?;
    let model = Model::new_checked(&lm.bytes).expect("validated in load_model");
    let cfg_world = world_config(&a.world, lm.map);
    let laydown = Laydown::resolve(lm.map, &a.laydown)?;
    let radio = a.radio.config()?;
    if let Some(path) = &a.radio.radio_config {
        // The swarm would refuse it too; here the error names the file.
        radio
            .validate(model.spec().msg_bytes as usize)
            .with_context(|| {
                format!(
                    "--radio-config {} (with any radio flags applied)",
                    path.display()
                )
            })?;
    }
    let mut cfg = SwarmConfig::new(cfg_world, laydown, radio);
    cfg.no_messages = a.no_messages;
    cfg.seed = a.seed;
    cfg.health_threshold = a.health_threshold;
    let swarm = Swarm::new(&model, cfg)?;
    for w in swarm.warnings() {
        eprintln!("cop-sim: warning: {w}");
    }
    if lm.untrained && !a.json {
        eprintln!(
            "cop-sim: UNTRAINED model (no models/{}.cop found): random weights, the numbers below are plumbing only",
            lm.map.name()
        );
    }
    let progress = Progress::new(format!("run {}", lm.map.name()), a.episodes);
    let t0 = Instant::now();
    let runs = swarm.run(a.episodes, a.threads, &|| progress.tick())?;
    let seconds = t0.elapsed().as_secs_f64();
    let summary = swarm.summarize(&runs);
    if let (Some(k), Some(dir)) = (a.render_episode, a.out.as_ref()) {
        render_episode(&swarm, k, dir, a.px)?;
    }
    let threads = super::resolve_threads(a.threads);
    let report = RunReport {
        command: "run",
        map: lm.map.name(),
        laydown: swarm.config().laydown.name(),
        model: ModelInfo::new(&lm, &model),
        world: &swarm.config().world,
        radio: swarm.radio_config(),
        no_messages: a.no_messages,
        seed: a.seed,
        episodes: a.episodes,
        threads,
        seconds,
        episodes_per_s: a.episodes as f64 / seconds.max(1e-9),
        warnings: swarm.warnings(),
        summary,
    };
    if cfg!(debug_assertions) {
        eprintln!("cop-sim: warning: debug build; timings need --release");
    }
    if a.json {
        println!(
            "{}",
            serde_json::to_string(&report).context("serializing the report")?
        );
    } else {
        print_table(&report);
    }
    Ok(())
}

fn render_episode(swarm: &Swarm<'_, '_>, k: u64, dir: &Path, px: u32) -> Result<()> {
    std::fs::create_dir_all(dir).with_context(|| format!("creating {}", dir.display()))?;
    let mut written = 0usize;
    let mut failure: Option<anyhow::Error> = None;
    let mut observe = |v: &firmware_sim::swarm::StepView<'_, '_, '_>| {
        if failure.is_some() {
            return;
        }
        let img = render_step(swarm, v, px);
        let path = dir.join(format!("episode{k}_t{:03}.png", v.step));
        match img.write_png(&path) {
            Ok(()) => written += 1,
            Err(e) => failure = Some(e.into()),
        }
    };
    swarm.run_episode(k, Some(&mut observe))?;
    if let Some(e) = failure {
        return Err(e);
    }
    eprintln!(
        "wrote {written} PNGs of episode {k} to {} (true state beside each agent's COP)",
        dir.display()
    );
    Ok(())
}

fn radio_line(r: &RadioConfig, no_messages: bool) -> String {
    let mut s = format!(
        "{} range {} loss {} latency {}",
        r.profile,
        r.resolved_range(),
        r.loss,
        r.latency_steps
    );
    if let Some(b) = r.burst {
        s.push_str(&format!(
            " burst p_gb {} p_bg {} loss_good {} loss_bad {}",
            b.p_gb, b.p_bg, b.loss_good, b.loss_bad
        ));
    }
    if r.ber > 0.0 {
        s.push_str(&format!(
            " ber {} frame check {}",
            r.ber,
            if r.frame_check { "on" } else { "off" }
        ));
    }
    if r.duplicate_prob > 0.0 || r.reorder_prob > 0.0 {
        s.push_str(&format!(
            " duplicate {} reorder {}",
            r.duplicate_prob, r.reorder_prob
        ));
    }
    if no_messages {
        s.push_str("; --no-messages: nothing delivered");
    }
    s
}

fn print_table(r: &RunReport<'_>) {
    let s = &r.summary;
    let o = &s.outcome;
    let m = &s.messages;
    let h = &s.hallucinations;
    let t = &s.timing;
    let inf = &t.inference;
    println!(
        "swarm run: {} / {}, {} episodes, seed {}, {} threads, {:.2} s ({:.1} episodes/s)",
        r.map, r.laydown, r.episodes, r.seed, r.threads, r.seconds, r.episodes_per_s
    );
    println!(
        "model:          {} [{}], {} B messages x {} bit, {} heads",
        r.model.source, r.model.label, r.model.msg_bytes, r.model.msg_bits, r.model.heads
    );
    println!("radio:          {}", radio_line(&r.radio, r.no_messages));
    println!(
        "win rate:       {:.4}  (95% Wilson [{:.4}, {:.4}], {} of {})",
        o.win_rate, o.win_rate_lo, o.win_rate_hi, o.wins, o.episodes
    );
    println!(
        "return:         {:.3} +- {:.3}   timeouts {:.4}   mean length {:.1} steps",
        o.mean_return, o.std_return, o.timeout_rate, o.mean_steps
    );
    let nw = &s.non_wins;
    if nw.episodes > 0 {
        let b = &nw.enemy_hp_left_buckets;
        println!(
            "non-wins:       {}: enemy HP left {:.1} on average ({:.1}% of max); <=10% {}, 10-25% {}, 25-50% {}, 50-99% {}, untouched {}; {:.1} allies dead",
            nw.episodes,
            nw.mean_enemy_hp_left,
            100.0 * nw.mean_enemy_hp_left_fraction,
            b[0],
            b[1],
            b[2],
            b[3],
            b[4],
            nw.mean_dead_allies
        );
    }
    println!(
        "COP MSE:        all {:.5}   seen {:.5}   tracked {:.5}   (seen entries {:.1}%)",
        s.cop.mse,
        s.cop.mse_seen,
        s.cop.mse_tracked,
        100.0 * s.cop.seen_fraction
    );
    println!(
        "hallucinations: {:.4} within sight, {:.4} beyond sight per agent step ({:.3} per env step, team); missed {:.4} per agent step (health > {})",
        h.within_sight_per_agent_step,
        h.beyond_sight_per_agent_step,
        h.per_env_step,
        h.missed_per_agent_step,
        h.health_threshold
    );
    let d = &m.drops;
    println!(
        "messages:       {} frames on air ({} B payload, {} B with frame overhead); {} offered to links, {} delivered, {} dropped (range {}, loss {}, burst {}, crc {}, dead {}); {} corrupted ({} bits), {} duplicates, {} reordered{}",
        m.frames_on_air,
        m.payload_bytes_on_air,
        m.bytes_on_air,
        m.offered,
        m.delivered,
        d.total(),
        d.out_of_range,
        d.loss,
        d.burst,
        d.crc,
        d.dead_sender + d.dead_receiver,
        m.corrupted,
        m.bits_flipped,
        m.duplicates,
        m.reordered,
        if m.suppressed > 0 {
            format!("; {} payloads withheld (--no-messages)", m.suppressed)
        } else {
            String::new()
        }
    );
    let ib = &m.inbox;
    println!(
        "inboxes:        {} messages to agents, {} accepted, {} rejected (length {}, sender {}, repeat {}), {} dropped by the harness (stale/duplicate); {} of {} agent steps with an empty inbox",
        ib.received,
        ib.accepted,
        ib.wrong_len + ib.bad_sender + ib.duplicate,
        ib.wrong_len,
        ib.bad_sender,
        ib.duplicate,
        ib.harness_dropped,
        ib.empty,
        s.agent_steps
    );
    println!(
        "inference:      Agent::step mean {:.2} us, p50 {:.2}, p90 {:.2}, p99 {:.2}, max {:.2} ({} calls)",
        inf.mean_us, inf.p50_us, inf.p90_us, inf.p99_us, inf.max_us, inf.samples
    );
    println!(
        "time split:     Agent::step {:.1}%, world {:.1}%, radio + harness {:.1}%; {:.2} episodes/s per core",
        100.0 * t.agent_share,
        100.0 * t.world_share,
        100.0 * t.radio_harness_share,
        t.episodes_per_core_s
    );
    for w in r.warnings {
        println!("warning:        {w}");
    }
}

#[derive(Serialize)]
struct SweepPoint {
    loss: f64,
    range: f32,
    no_messages: bool,
    win_rate: f64,
    win_rate_lo: f64,
    win_rate_hi: f64,
    mean_return: f64,
    cop_mse: f64,
    cop_mse_seen: f64,
    cop_mse_tracked: f64,
    hallucinations_within_sight_per_agent_step: f64,
    hallucinations_beyond_sight_per_agent_step: f64,
    delivered: u64,
    offered: u64,
}

impl SweepPoint {
    fn new(loss: f64, range: f32, no_messages: bool, s: &SwarmSummary) -> SweepPoint {
        SweepPoint {
            loss,
            range,
            no_messages,
            win_rate: s.outcome.win_rate,
            win_rate_lo: s.outcome.win_rate_lo,
            win_rate_hi: s.outcome.win_rate_hi,
            mean_return: s.outcome.mean_return,
            cop_mse: s.cop.mse,
            cop_mse_seen: s.cop.mse_seen,
            cop_mse_tracked: s.cop.mse_tracked,
            hallucinations_within_sight_per_agent_step: s
                .hallucinations
                .within_sight_per_agent_step,
            hallucinations_beyond_sight_per_agent_step: s
                .hallucinations
                .beyond_sight_per_agent_step,
            delivered: s.messages.delivered,
            offered: s.messages.offered,
        }
    }
}

#[derive(Serialize)]
struct SweepReport<'a> {
    command: &'static str,
    map: &'static str,
    laydown: &'a str,
    model: ModelInfo,
    profile: Profile,
    episodes_per_point: usize,
    seed: u64,
    no_messages: SweepPoint,
    loss_sweep: Vec<SweepPoint>,
    range_sweep: Vec<SweepPoint>,
    seconds: f64,
}

/// `cop-sim sweep-radio`: the payload sweep with several models or `--radios`, else the
/// one-model loss and range sweep.
pub fn sweep(a: SweepArgs) -> Result<()> {
    if a.model.len() > 1 || a.radios.is_some() {
        for (given, flag) in [
            (a.radio.is_some(), "--radio"),
            (a.losses.is_some(), "--losses"),
            (a.ranges.is_some(), "--ranges"),
        ] {
            if given {
                return Err(super::cli_error::usage(format!(
                    "{flag} is an option of the one-model loss and range sweep; with several \
                     --model or with --radios (the payload sweep) give the profiles with \
                     --radios and the loss rates with --payload-losses"
                )));
            }
        }
        return payload_sweep(&a);
    }
    if a.payload_losses.is_some() {
        return Err(super::cli_error::usage(
            "--payload-losses is an option of the payload sweep: give several --model or --radios",
        ));
    }
    let losses = a.losses.clone().unwrap_or_else(|| DEFAULT_LOSSES.to_vec());
    let ranges = a.ranges.clone().unwrap_or_else(|| DEFAULT_RANGES.to_vec());
    let profile = a.radio.unwrap_or(Profile::Ideal);
    let lm = load_model(a.model.first().map(PathBuf::as_path), a.world.map)?;
    let model = Model::new_checked(&lm.bytes).expect("validated in load_model");
    let world = world_config(&a.world, lm.map);
    let laydown = Laydown::resolve(lm.map, &a.laydown)?;
    std::fs::create_dir_all(&a.out).with_context(|| format!("creating {}", a.out.display()))?;
    if lm.untrained {
        eprintln!(
            "cop-sim: UNTRAINED model (no models/{}.cop found): random weights, the sweep is plumbing only",
            lm.map.name()
        );
    }
    let t0 = Instant::now();
    let base = RadioConfig {
        range: a.range,
        ..RadioConfig::for_profile(profile)
    };
    let point = |radio: RadioConfig, no_messages: bool, label: String| -> Result<SwarmSummary> {
        let mut cfg = SwarmConfig::new(world.clone(), laydown.clone(), radio);
        cfg.no_messages = no_messages;
        cfg.seed = a.seed;
        let swarm = Swarm::new(&model, cfg)?;
        let progress = Progress::new(label, a.episodes);
        let runs = swarm.run(a.episodes, a.threads, &|| progress.tick())?;
        Ok(swarm.summarize(&runs))
    };
    let base_range = base.resolved_range();
    let silent = SweepPoint::new(
        0.0,
        base_range,
        true,
        &point(base.clone(), true, "no messages".into())?,
    );
    let mut loss_sweep = Vec::new();
    for &l in &losses {
        let cfg = RadioConfig {
            loss: l,
            ..base.clone()
        };
        let s = point(cfg, false, format!("loss {l}"))?;
        loss_sweep.push(SweepPoint::new(l, base_range, false, &s));
    }
    let mut range_sweep = Vec::new();
    for &r in &ranges {
        let cfg = RadioConfig {
            range: Some(r as f32),
            ..base.clone()
        };
        let s = point(cfg, false, format!("range {r}"))?;
        range_sweep.push(SweepPoint::new(0.0, r as f32, false, &s));
    }
    let report = SweepReport {
        command: "sweep-radio",
        map: lm.map.name(),
        laydown: laydown.name(),
        model: ModelInfo::new(&lm, &model),
        profile,
        episodes_per_point: a.episodes,
        seed: a.seed,
        no_messages: silent,
        loss_sweep,
        range_sweep,
        seconds: t0.elapsed().as_secs_f64(),
    };
    let json = serde_json::to_string_pretty(&report).context("serializing the sweep")?;
    write(&a.out.join("sweep.json"), json.as_bytes())?;
    let md = sweep_markdown(&report);
    write(&a.out.join("sweep.md"), md.as_bytes())?;
    let tag = if lm.untrained { " UNTRAINED" } else { "" };
    plots(
        &report.loss_sweep,
        |p| p.loss,
        &report.no_messages,
        &format!("vs loss{tag}"),
        "loss rate",
    )
    .write_png(a.out.join("sweep_loss.png"))?;
    plots(
        &report.range_sweep,
        |p| f64::from(p.range),
        &report.no_messages,
        &format!("vs range{tag}"),
        "range (cells)",
    )
    .write_png(a.out.join("sweep_range.png"))?;
    print!("{md}");
    eprintln!(
        "wrote sweep.md, sweep.json, sweep_loss.png, sweep_range.png to {}",
        a.out.display()
    );
    Ok(())
}

fn write(path: &Path, bytes: &[u8]) -> Result<()> {
    std::fs::write(path, bytes).with_context(|| format!("writing {}", path.display()))
}

fn sweep_markdown(r: &SweepReport<'_>) -> String {
    let mut s = format!(
        "# Radio sweep: {} / {}, model {} [{}]\n\n{} episodes per point, seed {}, profile {}. \
         COP MSE is per element against the true egocentric state.\n\n",
        r.map, r.laydown, r.model.source, r.model.label, r.episodes_per_point, r.seed, r.profile
    );
    let header = "| win rate [95% CI] | return | COP MSE | seen | tracked | halluc. in sight / step | beyond / step | delivered / offered |\n";
    let row = |p: &SweepPoint| {
        format!(
            "| {:.3} [{:.3}, {:.3}] | {:.3} | {:.5} | {:.5} | {:.5} | {:.4} | {:.4} | {} / {} |\n",
            p.win_rate,
            p.win_rate_lo,
            p.win_rate_hi,
            p.mean_return,
            p.cop_mse,
            p.cop_mse_seen,
            p.cop_mse_tracked,
            p.hallucinations_within_sight_per_agent_step,
            p.hallucinations_beyond_sight_per_agent_step,
            p.delivered,
            p.offered
        )
    };
    s.push_str(&format!(
        "## Loss rate (range {})\n\n| loss {header}|---|---|---|---|---|---|---|---|---|\n",
        r.no_messages.range
    ));
    s.push_str(&format!(
        "| none delivered (--no-messages) {}",
        row(&r.no_messages)
    ));
    for p in &r.loss_sweep {
        s.push_str(&format!("| {} {}", p.loss, row(p)));
    }
    s.push_str(&format!(
        "\n## Range (loss 0)\n\n| range {header}|---|---|---|---|---|---|---|---|---|\n"
    ));
    for p in &r.range_sweep {
        s.push_str(&format!("| {} {}", p.range, row(p)));
    }
    s
}

const BLUE: Rgb = [38, 92, 214];
const RED: Rgb = [208, 48, 38];
const GREEN: Rgb = [40, 150, 60];
const GREY: Rgb = [140, 140, 140];

fn plots(
    pts: &[SweepPoint],
    x: impl Fn(&SweepPoint) -> f64,
    silent: &SweepPoint,
    what: &str,
    x_label: &str,
) -> Image {
    let xs: Vec<f64> = pts.iter().map(&x).collect();
    let flat = |v: f64| xs.iter().map(|&x| (x, v)).collect::<Vec<_>>();
    let win = line_plot(
        &format!("win rate {what}"),
        x_label,
        "win rate",
        &[
            Series {
                label: "messages".into(),
                color: BLUE,
                points: pts.iter().map(|p| (x(p), p.win_rate)).collect(),
            },
            Series {
                label: "none".into(),
                color: GREY,
                points: flat(silent.win_rate),
            },
        ],
        Some((0.0, 1.0)),
    );
    let cop = line_plot(
        &format!("cop mse {what}"),
        x_label,
        "mse",
        &[
            Series {
                label: "all".into(),
                color: BLUE,
                points: pts.iter().map(|p| (x(p), p.cop_mse)).collect(),
            },
            Series {
                label: "tracked".into(),
                color: RED,
                points: pts.iter().map(|p| (x(p), p.cop_mse_tracked)).collect(),
            },
            Series {
                label: "seen".into(),
                color: GREEN,
                points: pts.iter().map(|p| (x(p), p.cop_mse_seen)).collect(),
            },
            Series {
                label: "all, none".into(),
                color: GREY,
                points: flat(silent.cop_mse),
            },
        ],
        None,
    );
    let mut img = Image::new(win.width + cop.width, win.height.max(cop.height), [255; 3]);
    img.blit(&win, 0, 0);
    img.blit(&cop, win.width, 0);
    img
}

/// One radio profile of one model in the payload sweep.
#[derive(Serialize)]
struct PayloadProfile {
    profile: Profile,
    /// The profile's payload limit in bytes.
    payload_limit: usize,
    /// The range the points ran at (`--range` or the profile's).
    range: f32,
    /// Whether the model's message fits the profile's payload (`msg_bytes <= payload_limit`).
    fits: bool,
    /// Why the profile was not run (`"does not fit (32 B > 11 B)"`), or `null`.
    not_run: Option<String>,
    /// One point per loss rate of `losses`; empty when the model does not fit.
    points: Vec<SweepPoint>,
}

/// One model of the payload sweep.
#[derive(Serialize)]
struct PayloadModel {
    model: ModelInfo,
    /// The model with nothing delivered (`--no-messages`): one run, no profile or loss applies.
    no_messages: SweepPoint,
    /// One entry per profile of `profiles`, in that order.
    profiles: Vec<PayloadProfile>,
}

#[derive(Serialize)]
struct PayloadReport<'a> {
    command: &'static str,
    /// `"payload"` (the one-model sweep's sweep.json has no `mode`).
    mode: &'static str,
    map: &'static str,
    laydown: &'a str,
    episodes_per_point: usize,
    seed: u64,
    profiles: Vec<Profile>,
    losses: Vec<f64>,
    /// `--range`, or `null`: each profile ran at its own default range.
    range: Option<f32>,
    /// In the order of the `--model` flags.
    models: Vec<PayloadModel>,
    seconds: f64,
}

/// The models of a payload sweep: the `--model` files (or the default model), each loaded and
/// validated, all for one map, no file twice.
fn load_payload_models(a: &SweepArgs) -> Result<Vec<LoadedModel>> {
    if a.model.is_empty() {
        return Ok(vec![load_model(None, a.world.map)?]);
    }
    let mut loaded: Vec<LoadedModel> = Vec::new();
    let mut canon: Vec<Option<PathBuf>> = Vec::new();
    for p in &a.model {
        let lm = load_model(Some(p), a.world.map)?;
        let c = std::fs::canonicalize(p).ok();
        for (prev, prev_c) in loaded.iter().zip(&canon) {
            if c.is_some() && *prev_c == c {
                return Err(super::cli_error::usage(format!(
                    "--model {} and --model {} are the same file; give each model once",
                    prev.source, lm.source
                )));
            }
            if prev.bytes == lm.bytes {
                anyhow::bail!(
                    "--model {} and --model {} have identical contents (the same model twice); \
                     give each model once",
                    prev.source,
                    lm.source
                );
            }
        }
        loaded.push(lm);
        canon.push(c);
    }
    let map_of = |lm: &LoadedModel| {
        Model::new_checked(&lm.bytes)
            .expect("validated in load_model")
            .spec()
            .map
            .as_str()
            .to_string()
    };
    let first = map_of(&loaded[0]);
    for lm in &loaded[1..] {
        let m = map_of(lm);
        if m != first {
            anyhow::bail!(
                "the models are for different maps: --model {} is for map {first}, --model {} \
                 for map {m}; a payload sweep compares models of one map",
                loaded[0].source,
                lm.source
            );
        }
    }
    Ok(loaded)
}

/// The payload sweep of `cop-sim sweep-radio` (several `--model`, or `--radios`).
fn payload_sweep(a: &SweepArgs) -> Result<()> {
    let profiles = a.radios.clone().unwrap_or_else(|| Profile::ALL.to_vec());
    for (k, p) in profiles.iter().enumerate() {
        if profiles[..k].contains(p) {
            return Err(super::cli_error::usage(format!(
                "--radios lists {p} twice; give each profile once"
            )));
        }
    }
    let losses = a
        .payload_losses
        .clone()
        .unwrap_or_else(|| DEFAULT_PAYLOAD_LOSSES.to_vec());
    for (k, l) in losses.iter().enumerate() {
        if losses[..k].contains(l) {
            return Err(super::cli_error::usage(format!(
                "--payload-losses lists {l} twice; give each loss rate once"
            )));
        }
    }
    let loaded = load_payload_models(a)?;
    let models: Vec<Model<'_>> = loaded
        .iter()
        .map(|lm| Model::new_checked(&lm.bytes).expect("validated in load_model"))
        .collect();
    let map = loaded[0].map;
    let world = world_config(&a.world, map);
    let laydown = Laydown::resolve(map, &a.laydown)?;
    let silent_radio = RadioConfig {
        range: a.range,
        ..RadioConfig::for_profile(Profile::Ideal)
    };
    let config = |radio: RadioConfig, no_messages: bool| {
        let mut cfg = SwarmConfig::new(world.clone(), laydown.clone(), radio);
        cfg.no_messages = no_messages;
        cfg.seed = a.seed;
        cfg
    };
    // Every model against the world (and --range) before anything runs.
    for (lm, model) in loaded.iter().zip(&models) {
        Swarm::new(model, config(silent_radio.clone(), true))
            .with_context(|| format!("model {}", lm.source))?;
    }
    std::fs::create_dir_all(&a.out).with_context(|| format!("creating {}", a.out.display()))?;
    for lm in loaded.iter().filter(|lm| lm.untrained) {
        eprintln!(
            "cop-sim: UNTRAINED model {}: random weights, its rows are plumbing only",
            lm.source
        );
    }
    let fits = |model: &Model<'_>, p: Profile| model.spec().msg_bytes as usize <= p.payload_limit();
    let total: usize = models
        .iter()
        .map(|m| 1 + losses.len() * profiles.iter().filter(|&&p| fits(m, p)).count())
        .sum();
    let t0 = Instant::now();
    let mut done = 0usize;
    let mut warned: Vec<String> = Vec::new();
    let mut point = |model: &Model<'_>, radio: RadioConfig, no_messages: bool, label: &str| {
        let swarm = Swarm::new(model, config(radio, no_messages))?;
        for w in swarm.warnings() {
            if !warned.contains(w) {
                eprintln!("cop-sim: warning: {w}");
                warned.push(w.clone());
            }
        }
        done += 1;
        let progress = Progress::new(format!("[{done}/{total}] {label}"), a.episodes);
        let runs = swarm.run(a.episodes, a.threads, &|| progress.tick())?;
        anyhow::Ok(swarm.summarize(&runs))
    };
    let mut rows = Vec::new();
    for (lm, model) in loaded.iter().zip(&models) {
        let name = Path::new(&lm.source)
            .file_name()
            .map_or(lm.source.clone(), |n| n.to_string_lossy().into_owned());
        let s = point(
            model,
            silent_radio.clone(),
            true,
            &format!("{name} no messages"),
        )?;
        let no_messages = SweepPoint::new(0.0, silent_radio.resolved_range(), true, &s);
        let msg_bytes = model.spec().msg_bytes as usize;
        let mut per_profile = Vec::new();
        for &p in &profiles {
            let base = RadioConfig {
                range: a.range,
                ..RadioConfig::for_profile(p)
            };
            let range = base.resolved_range();
            let limit = p.payload_limit();
            let mut entry = PayloadProfile {
                profile: p,
                payload_limit: limit,
                range,
                fits: fits(model, p),
                not_run: None,
                points: Vec::new(),
            };
            if !entry.fits {
                entry.not_run = Some(format!("does not fit ({msg_bytes} B > {limit} B)"));
            } else {
                for &l in &losses {
                    let radio = RadioConfig {
                        loss: l,
                        ..base.clone()
                    };
                    let s = point(model, radio, false, &format!("{name} {p} loss {l}"))?;
                    entry.points.push(SweepPoint::new(l, range, false, &s));
                }
            }
            per_profile.push(entry);
        }
        rows.push(PayloadModel {
            model: ModelInfo::new(lm, model),
            no_messages,
            profiles: per_profile,
        });
    }
    let report = PayloadReport {
        command: "sweep-radio",
        mode: "payload",
        map: map.name(),
        laydown: laydown.name(),
        episodes_per_point: a.episodes,
        seed: a.seed,
        profiles,
        losses,
        range: a.range,
        models: rows,
        seconds: t0.elapsed().as_secs_f64(),
    };
    let json = serde_json::to_string_pretty(&report).context("serializing the sweep")?;
    write(&a.out.join("payload.json"), json.as_bytes())?;
    let md = payload_markdown(&report);
    write(&a.out.join("payload.md"), md.as_bytes())?;
    payload_plot(&report).write_png(a.out.join("payload.png"))?;
    print!("{md}");
    eprintln!(
        "wrote payload.md, payload.json, payload.png to {}",
        a.out.display()
    );
    Ok(())
}

/// A model's row label: message size, file, and whether it is untrained.
fn model_label(m: &ModelInfo) -> String {
    format!(
        "{} B x {} bit, {}{}",
        m.msg_bytes,
        m.msg_bits,
        m.source,
        if m.untrained { " [UNTRAINED]" } else { "" }
    )
}

fn payload_markdown(r: &PayloadReport<'_>) -> String {
    let range = match r.range {
        Some(x) => format!("range {x} cells for every profile (--range)"),
        None => "each profile at its own range".into(),
    };
    let mut s = format!(
        "# Payload sweep: {} / {}, {} models x {} radio profiles x {} loss rates\n\n\
         {} episodes per point (the same episode seeds at every point), seed {}, {range}. \
         A model whose message (msg_bytes) is larger than a profile's payload limit does not \
         fit that profile and was not run there. The no-messages row is one run per model \
         with nothing delivered (no profile or loss applies), repeated under each loss. COP \
         MSE is per element against the true egocentric state.\n\n",
        r.map,
        r.laydown,
        r.models.len(),
        r.profiles.len(),
        r.losses.len(),
        r.episodes_per_point,
        r.seed
    );
    s.push_str("| model | radio (payload, range) |");
    for l in &r.losses {
        s.push_str(&format!(
            " loss {l}: win rate [95% CI] | loss {l}: COP MSE | loss {l}: delivered / offered |"
        ));
    }
    s.push_str("\n|---|---|");
    for _ in &r.losses {
        s.push_str("---|---|---|");
    }
    s.push('\n');
    let cells = |p: &SweepPoint| {
        format!(
            " {:.3} [{:.3}, {:.3}] | {:.5} | {} / {} |",
            p.win_rate, p.win_rate_lo, p.win_rate_hi, p.cop_mse, p.delivered, p.offered
        )
    };
    for m in &r.models {
        let label = model_label(&m.model);
        for p in &m.profiles {
            s.push_str(&format!(
                "| {label} | {} ({} B, range {}) |",
                p.profile, p.payload_limit, p.range
            ));
            match &p.not_run {
                Some(why) => {
                    for _ in &r.losses {
                        s.push_str(&format!(" {why} | - | - |"));
                    }
                }
                None => {
                    for q in &p.points {
                        s.push_str(&cells(q));
                    }
                }
            }
            s.push('\n');
        }
        s.push_str(&format!("| {label} | none delivered (--no-messages) |"));
        for _ in &r.losses {
            s.push_str(&cells(&m.no_messages));
        }
        s.push('\n');
    }
    s
}

/// `c` mixed with white, `t` in `[0, 1]` (0: `c`).
fn lighten(c: Rgb, t: f32) -> Rgb {
    c.map(|v| (f32::from(v) + (255.0 - f32::from(v)) * t).round() as u8)
}

/// payload.png: win rate (with 95% CI bands) and COP MSE against the message size, one line
/// per profile and loss rate over the models that fit the profile, and the no-messages line.
fn payload_plot(r: &PayloadReport<'_>) -> Image {
    // Lines go left to right: models in order of message size (stable for equal sizes).
    let mut order: Vec<&PayloadModel> = r.models.iter().collect();
    order.sort_by_key(|m| m.model.msg_bytes);
    let tag = if r.models.iter().any(|m| m.model.untrained) {
        " (UNTRAINED models)"
    } else {
        ""
    };
    let x_label = "message bytes (msg_bytes)";
    let mut win = Chart::new(
        &format!("win rate vs message size{tag}"),
        x_label,
        "win rate",
    );
    let mut mse = Chart::new(&format!("cop mse vs message size{tag}"), x_label, "mse");
    for c in [&mut win, &mut mse] {
        (c.width, c.height) = (640, 440);
        c.markers = true;
    }
    (win.y_min, win.y_max) = (Some(0.0), Some(1.0));
    mse.legend = Legend::Hidden;
    // A hue per profile (the palette without its grey), lighter for higher loss rates.
    let hues: Vec<Rgb> = PALETTE
        .iter()
        .enumerate()
        .filter(|&(k, _)| k != 7)
        .map(|(_, &c)| c)
        .collect();
    let mut add = |label: String, color: Rgb, pts: Vec<(f64, &SweepPoint)>| {
        if pts.is_empty() {
            return;
        }
        win.series.push(Series {
            label: label.clone(),
            color,
            points: pts.iter().map(|(x, p)| (*x, p.win_rate)).collect(),
        });
        win.bands.push(Band {
            alpha: 0.10,
            ..Band::new(
                color,
                pts.iter()
                    .map(|(x, p)| (*x, p.win_rate_lo, p.win_rate_hi))
                    .collect(),
            )
        });
        mse.series.push(Series {
            label,
            color,
            points: pts.iter().map(|(x, p)| (*x, p.cop_mse)).collect(),
        });
    };
    let steps = r.losses.len().saturating_sub(1).max(1) as f32;
    for (pi, profile) in r.profiles.iter().enumerate() {
        for (li, loss) in r.losses.iter().enumerate() {
            let color = lighten(hues[pi % hues.len()], 0.55 * li as f32 / steps);
            let pts = order
                .iter()
                .filter(|m| m.profiles[pi].fits)
                .map(|m| (f64::from(m.model.msg_bytes), &m.profiles[pi].points[li]))
                .collect();
            add(format!("{profile} loss {loss}"), color, pts);
        }
    }
    add(
        "no messages".into(),
        GREY,
        order
            .iter()
            .map(|m| (f64::from(m.model.msg_bytes), &m.no_messages))
            .collect(),
    );
    let (win, mse) = (win.draw(), mse.draw());
    let mut img = Image::new(win.width + mse.width, win.height.max(mse.height), [255; 3]);
    img.blit(&win, 0, 0);
    img.blit(&mse, win.width, 0);
    img
}
