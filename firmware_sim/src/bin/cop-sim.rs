//! `cop-sim`: the world's command line (benchmarks, pictures, scripted baselines).
//!
//! Each subcommand is an args struct plus a `run` function; to add one, add a variant to
//! [`Command`] (with an example in its `after_help`) and a match arm in `main`. The flag names,
//! the error line and the exit statuses follow docs/CLI.md, shared with `cop-train` and
//! `cop-codegen`.

use anyhow::{Context, Result};
use clap::{Args, Parser, Subcommand};
use firmware_sim::bench::bench_world;
use firmware_sim::env::{episode_seed, Env};
use firmware_sim::laydown::Laydown;
use firmware_sim::render::{render_grid, Panel, RenderUnit};
use firmware_sim::scripted::{evaluate, summarize, Controller, Policy};
use firmware_sim::world::{BaneDamage, MapId, WorldConfig};
use std::path::PathBuf;
use std::process::ExitCode;
use std::time::Instant;

// The swarm subcommands (`run`, `sweep-radio`) live in their own file.
#[path = "cop-sim/swarm_cli.rs"]
mod swarm_cli;
use swarm_cli::{RunArgs, SweepArgs};

/// Deterministic SMAC-like world of the COP paper's three maps: benchmark it, draw its
/// states, and measure scripted baseline policies.
///
/// Laydowns (initial-state distributions) are the built-in `train`, `test1`, `test2`, `test3`
/// of each map or a TOML file of your own (see docs/LAYDOWNS.md). Episode k of a run with
/// `--seed S` starts from `episode_seed(S, laydown name, 0, k)`, so `render` and `scripted`
/// with the same seed show and play the same episodes.
#[derive(Parser, Debug)]
#[command(
    name = "cop-sim",
    version,
    propagate_version = true,
    after_help = "Examples:
  cop-sim scripted --map 3s_vs_5z --policy kite --episodes 1000 --json
  cop-sim run --model models/1o_10b_vs_1r.cop --laydown test2 --loss 0.3

Exit status: 0 success, 1 runtime failure, 2 usage error. Errors print one line on stderr,
`cop-sim: error: <message>: <cause>...` (docs/CLI.md)."
)]
struct Cli {
    #[command(subcommand)]
    command: Command,
}

#[derive(Subcommand, Debug)]
enum Command {
    /// Throughput benchmarks (build with --release for meaningful numbers).
    #[command(
        subcommand,
        after_help = "Example:\n  cop-sim bench world --map 3s_vs_5z --steps 200000 --threads 1 --json"
    )]
    Bench(BenchCommand),
    /// Draw a world state (or a grid of sampled initial states) to a PNG.
    #[command(after_help = "Examples:
  cop-sim render --map 1o_10b_vs_1r --laydown test2 --seed 3 --out state.png
  cop-sim render --map 1o_2r_vs_4r --laydown my.toml --grid 16 --out draws.png")]
    Render(RenderArgs),
    /// Win rate, return and timeout rate of a scripted ally policy over many episodes.
    #[command(after_help = "Example:
  cop-sim scripted --map 1o_2r_vs_4r --laydown test2 --policy attack-nearest --episodes 2000 --json")]
    Scripted(ScriptedArgs),
    /// The main job: run the deployed agents (one runtime instance per ally, from a model file)
    /// in the world behind the radio emulator; report win rate, COP error, hallucinations,
    /// message statistics and per-step inference time.
    #[command(after_help = "Examples:
  cop-sim run --model models/1o_10b_vs_1r.cop --laydown test2 --episodes 2000 --json
  cop-sim run --model my.cop --radio nrf24 --range 16 --loss 0.3 --threads 0
  cop-sim run --model my.cop --episodes 10 --render-episode 0 --out frames/")]
    Run(RunArgs),
    /// Win rate and COP error of the swarm against radio loss rate and range (one model), or
    /// of several models against message size under each radio profile's payload limit and
    /// loss (the payload sweep: several --model, or --radios): a markdown table, JSON and PNG
    /// plots in --out.
    #[command(after_help = "Examples:
  cop-sim sweep-radio --model models/1o_10b_vs_1r.cop --episodes 100 --losses 0,0.3,0.6 --out sweep/
  cop-sim sweep-radio --model m4.cop --model m8.cop --model m32.cop \\
      --radios nrf24,ble-adv,lora-us915-sf10,ieee802154,ideal --payload-losses 0,0.3 --episodes 200 --out payload/")]
    SweepRadio(SweepArgs),
}

#[derive(Subcommand, Debug)]
enum BenchCommand {
    /// Env steps per second with random valid actions, reading obs, state and action masks of
    /// every agent each step; prints one JSON line with --json.
    #[command(after_help = "Example:
  cop-sim bench world --map 3s_vs_5z --steps 200000 --threads 1 --json")]
    World(BenchWorldArgs),
}

/// World settings shared by every subcommand.
#[derive(Args, Debug, Clone)]
struct WorldArgs {
    /// Map: 1o_10b_vs_1r, 1o_2r_vs_4r or 3s_vs_5z.
    #[arg(long, value_name = "MAP", value_parser = parse_map)]
    map: MapId,
    /// Baneling damage stats: 16 (SC2 4.10, as SMAC; default) or 20 (current game).
    #[arg(long, value_name = "16|20", default_value = "16", value_parser = parse_bane)]
    bane_damage: BaneDamage,
    /// Use the `hard` observation preset (sight 2, shoot range 2, no health of other units)
    /// instead of SMAC's default (sight 9, shoot range 6).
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

impl WorldArgs {
    fn config(&self) -> WorldConfig {
        let mut cfg = if self.hard {
            WorldConfig::hard(self.map)
        } else {
            WorldConfig::new(self.map)
        };
        cfg.bane_damage = self.bane_damage;
        cfg.attack_jitter = !self.no_attack_jitter;
        cfg.start_jitter = self.start_jitter;
        cfg
    }
}

#[derive(Args, Debug)]
struct BenchWorldArgs {
    #[command(flatten)]
    world: WorldArgs,
    /// Laydown episodes start from: train, test1, test2, test3, or a laydown file.
    #[arg(long, value_name = "NAME|FILE", default_value = "train")]
    laydown: String,
    /// Total env steps over all threads (at least 1).
    #[arg(long, value_name = "N", default_value_t = 200_000, value_parser = at_least_one_u64)]
    steps: u64,
    /// Worker threads, one env each (0: all cores).
    #[arg(long, value_name = "N", default_value_t = 1)]
    threads: usize,
    /// Master seed of the episodes and of the random actions.
    #[arg(long, value_name = "SEED", default_value_t = 0)]
    seed: u64,
    /// Print one JSON line instead of a sentence.
    #[arg(long)]
    json: bool,
}

#[derive(Args, Debug)]
struct RenderArgs {
    #[command(flatten)]
    world: WorldArgs,
    /// Laydown: train, test1, test2, test3, or a laydown file.
    #[arg(long, value_name = "NAME|FILE", default_value = "train")]
    laydown: String,
    /// Master seed: panel k shows the episode seeded `episode_seed(seed, laydown, 0, k)`,
    /// the same episodes `scripted --seed` plays.
    #[arg(long, value_name = "SEED", default_value_t = 0)]
    seed: u64,
    /// Output PNG file.
    #[arg(long, value_name = "FILE")]
    out: PathBuf,
    /// Draw K sampled states side by side (episodes 0..K of the seed) to see the laydown's
    /// distribution.
    #[arg(long, value_name = "K", default_value_t = 1, value_parser = at_least_one)]
    grid: usize,
    /// Advance each episode this many env steps before drawing.
    #[arg(long, value_name = "N", default_value_t = 0)]
    steps: u32,
    /// Ally policy used for --steps (attack-nearest, stand, random, kite).
    #[arg(long, value_name = "POLICY", default_value = "attack-nearest", value_parser = parse_policy)]
    policy: Policy,
    /// Pixels per map cell, 4 to 64 (default 20 for one panel, 10 for a grid).
    #[arg(long, value_name = "PX", value_parser = clap::value_parser!(u32).range(4..=64))]
    px: Option<u32>,
}

#[derive(Args, Debug)]
struct ScriptedArgs {
    #[command(flatten)]
    world: WorldArgs,
    /// Laydown: train, test1, test2, test3, or a laydown file.
    #[arg(long, value_name = "NAME|FILE", default_value = "train")]
    laydown: String,
    /// Ally policy: attack-nearest (armed allies attack the nearest attackable enemy, else
    /// everyone moves toward the nearest enemy the team knows of), stand, random, or kite
    /// (attack-nearest, but step away from the nearest enemy while the weapon cools down;
    /// meant for the stalkers of 3s_vs_5z).
    #[arg(long, value_name = "POLICY", value_parser = parse_policy)]
    policy: Policy,
    /// Number of episodes (episode k starts from `episode_seed(seed, laydown, 0, k)`).
    #[arg(long, value_name = "N", default_value_t = 1000, value_parser = at_least_one)]
    episodes: usize,
    /// Master seed.
    #[arg(long, value_name = "SEED", default_value_t = 0)]
    seed: u64,
    /// Worker threads (0: all cores). Results do not depend on it.
    #[arg(long, value_name = "N", default_value_t = 0)]
    threads: usize,
    /// Print one JSON line instead of a sentence.
    #[arg(long)]
    json: bool,
}

fn parse_map(s: &str) -> Result<MapId, String> {
    MapId::from_name(s).ok_or_else(|| {
        format!(
            "unknown map {s:?}; expected one of: {}",
            MapId::ALL.map(MapId::name).join(", ")
        )
    })
}

fn parse_bane(s: &str) -> Result<BaneDamage, String> {
    match s {
        "16" => Ok(BaneDamage::V16),
        "20" => Ok(BaneDamage::V20),
        _ => Err(format!("bane damage must be 16 or 20, not {s:?}")),
    }
}

fn parse_policy(s: &str) -> Result<Policy, String> {
    Policy::from_name(s).ok_or_else(|| {
        format!(
            "unknown policy {s:?}; expected one of: {}",
            Policy::ALL.map(Policy::name).join(", ")
        )
    })
}

fn bane_number(b: BaneDamage) -> u32 {
    match b {
        BaneDamage::V16 => 16,
        BaneDamage::V20 => 20,
    }
}

/// A count that must be at least 1 (`--episodes`, `--grid`).
fn at_least_one(s: &str) -> Result<usize, String> {
    match s.parse::<usize>().map_err(|e| e.to_string())? {
        0 => Err("must be at least 1".into()),
        n => Ok(n),
    }
}

/// As [`at_least_one`], for `u64` counts (`--steps`).
fn at_least_one_u64(s: &str) -> Result<u64, String> {
    match s.parse::<u64>().map_err(|e| e.to_string())? {
        0 => Err("must be at least 1".into()),
        n => Ok(n),
    }
}

/// `--threads N`: N worker threads, 0 for all cores (rayon's count, which
/// `RAYON_NUM_THREADS` may set).
fn resolve_threads(n: usize) -> usize {
    if n == 0 {
        rayon::current_num_threads()
    } else {
        n
    }
}

fn main() -> ExitCode {
    let cli = match Cli::try_parse() {
        Ok(cli) => cli,
        Err(e) => return cli_error::clap_exit(e),
    };
    let result = match cli.command {
        Command::Bench(BenchCommand::World(a)) => run_bench_world(a),
        Command::Render(a) => run_render(a),
        Command::Scripted(a) => run_scripted(a),
        Command::Run(a) => swarm_cli::run(a),
        Command::SweepRadio(a) => swarm_cli::sweep(a),
    };
    cli_error::exit(result)
}

/// The error line and exit statuses of docs/CLI.md (one file for the three binaries).
#[path = "../../../cli/error.rs"]
mod cli_error;

/// A built-in laydown or a file (its errors name the file, field and reason).
fn load_laydown(map: MapId, name: &str) -> Result<Laydown> {
    Ok(Laydown::resolve(map, name)?)
}

fn run_bench_world(a: BenchWorldArgs) -> Result<()> {
    let cfg = a.world.config();
    let lay = load_laydown(cfg.map, &a.laydown)?;
    let r = bench_world(&cfg, &lay, a.steps, resolve_threads(a.threads), a.seed)?;
    if cfg!(debug_assertions) {
        eprintln!("cop-sim: warning: debug build; benchmark numbers need --release");
    }
    if a.json {
        println!("{}", serde_json_line(&r)?);
    } else {
        println!(
            "{} / {}: {} steps in {:.3} s = {:.0} steps/s ({:.0} per thread, {} threads), stats {}",
            r.map,
            r.laydown,
            r.steps,
            r.seconds,
            r.steps_per_sec,
            r.steps_per_sec_per_thread,
            r.threads,
            r.stats_version
        );
    }
    Ok(())
}

/// One compact JSON line.
fn serde_json_line<T: serde::Serialize>(v: &T) -> Result<String> {
    serde_json::to_string(v).context("serializing the report")
}

fn run_render(a: RenderArgs) -> Result<()> {
    let cfg = a.world.config();
    let lay = load_laydown(cfg.map, &a.laydown)?;
    let mut env = Env::new(cfg.clone(), lay)?;
    let name = env.laydown().name().to_string();
    let terrain = env.terrain().clone();
    let mut panels = Vec::with_capacity(a.grid);
    for k in 0..a.grid as u64 {
        let seed = episode_seed(a.seed, &name, 0, k);
        env.reset(seed)?;
        let mut ctl = Controller::new(a.policy, &env, seed);
        let mut actions = vec![0; env.n_agents()];
        let mut taken = 0;
        while taken < a.steps && !env.world().terminated() {
            ctl.act(&env, &mut actions);
            env.step(&actions);
            taken += 1;
        }
        let mut title = format!("{} {} seed {} ep {k}", cfg.map.name(), name, a.seed);
        if a.steps > 0 {
            title.push_str(&format!(" step {taken}"));
        }
        panels.push(Panel {
            terrain: &terrain,
            units: env.units().map(RenderUnit::from).collect(),
            sight: cfg.sight,
            title,
        });
    }
    let cols = (a.grid as f64).sqrt().ceil() as usize;
    let px = a.px.unwrap_or(if a.grid == 1 { 20 } else { 10 });
    let img = render_grid(&panels, cols, px);
    img.write_png(&a.out)?;
    eprintln!(
        "wrote {} ({} x {} px, {} panel(s))",
        a.out.display(),
        img.width,
        img.height,
        panels.len()
    );
    Ok(())
}

#[derive(serde::Serialize)]
struct ScriptedReport<'a> {
    map: &'static str,
    laydown: &'a str,
    policy: &'static str,
    seed: u64,
    #[serde(flatten)]
    summary: firmware_sim::scripted::Summary,
    stats_version: &'a str,
    bane_damage: u32,
    sight: f64,
    /// The world's attack jitter (on by default).
    attack_jitter: bool,
    /// `--start-jitter`: `null` when each laydown group uses its own radius.
    start_jitter: Option<f32>,
    threads: usize,
    seconds: f64,
}

fn run_scripted(a: ScriptedArgs) -> Result<()> {
    let cfg = a.world.config();
    let lay = load_laydown(cfg.map, &a.laydown)?;
    let t0 = Instant::now();
    let results = evaluate(&cfg, &lay, a.policy, a.seed, a.episodes, a.threads)?;
    let seconds = t0.elapsed().as_secs_f64();
    let s = summarize(&results);
    let threads = resolve_threads(a.threads);
    if a.json {
        let r = ScriptedReport {
            map: cfg.map.name(),
            laydown: lay.name(),
            policy: a.policy.name(),
            seed: a.seed,
            summary: s,
            stats_version: &cfg.stats_version,
            bane_damage: bane_number(cfg.bane_damage),
            sight: cfg.sight as f64,
            attack_jitter: cfg.attack_jitter,
            start_jitter: cfg.start_jitter,
            threads,
            seconds,
        };
        println!("{}", serde_json_line(&r)?);
    } else {
        println!(
            "{} / {} / {}: win rate {:.4} [{:.4}, {:.4}] over {} episodes, return {:.3} +- {:.3}, timeouts {:.4}, mean length {:.1} steps (stats {}, bane {}, attack jitter {}, start jitter {})",
            cfg.map.name(),
            lay.name(),
            a.policy.name(),
            s.win_rate,
            s.win_rate_lo,
            s.win_rate_hi,
            s.episodes,
            s.mean_return,
            s.std_return,
            s.timeout_rate,
            s.mean_steps,
            cfg.stats_version,
            bane_number(cfg.bane_damage),
            if cfg.attack_jitter { "on" } else { "off" },
            match cfg.start_jitter {
                Some(r) => format!("{r}"),
                None => "per laydown".to_string(),
            }
        );
    }
    Ok(())
}
