//! World throughput benchmark: random valid actions, and every step the obs, state and masks
//! of all agents, as training rollouts need them.

use crate::env::{episode_seed, splitmix64, Env, EnvError};
use crate::laydown::Laydown;
use crate::world::WorldConfig;
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;
use serde::Serialize;
use std::time::Instant;

/// Result of [`bench_world`].
#[derive(Clone, Debug, Serialize)]
pub struct BenchReport {
    /// Map name.
    pub map: &'static str,
    /// Laydown name.
    pub laydown: String,
    /// Env steps taken in total (all threads).
    pub steps: u64,
    /// Episodes finished (all threads).
    pub episodes: u64,
    /// Wall-clock seconds of the stepping loop.
    pub seconds: f64,
    /// `steps / seconds`.
    pub steps_per_sec: f64,
    /// `steps_per_sec / threads`.
    pub steps_per_sec_per_thread: f64,
    /// CPU seconds the workers spent stepping (sum of per-thread CPU clocks). Unlike `seconds`
    /// it does not count time a worker waited for a core, so on a shared machine
    /// `steps_per_cpu_sec` is the honest "per core" figure.
    pub cpu_seconds: f64,
    /// `steps / cpu_seconds`: throughput of one fully used core.
    pub steps_per_cpu_sec: f64,
    /// Worker threads (one env each).
    pub threads: usize,
    /// The world config's stats version.
    pub stats_version: String,
    /// Baneling damage knob.
    pub bane_damage: u32,
    /// Checksum of all rewards and observations seen (keeps the work from being optimized out).
    pub checksum: f64,
}

/// Run `steps` env steps split over `threads` threads, each with its own env on `laydown`.
pub fn bench_world(
    cfg: &WorldConfig,
    laydown: &Laydown,
    steps: u64,
    threads: usize,
    seed: u64,
) -> Result<BenchReport, EnvError> {
    let threads = threads.max(1);
    let mut envs = (0..threads)
        .map(|_| Env::new(cfg.clone(), laydown.clone()))
        .collect::<Result<Vec<_>, _>>()?;
    let per = steps / threads as u64;
    let extra = steps % threads as u64;
    let start = Instant::now();
    let results: Vec<Result<(u64, u64, f64, f64), EnvError>> = std::thread::scope(|s| {
        let handles: Vec<_> = envs
            .iter_mut()
            .enumerate()
            .map(|(w, env)| {
                let n = per + u64::from((w as u64) < extra);
                s.spawn(move || worker(env, n, seed, w as u64))
            })
            .collect();
        handles
            .into_iter()
            .map(|h| h.join().expect("bench worker panicked"))
            .collect()
    });
    let seconds = start.elapsed().as_secs_f64();
    let (mut total, mut episodes, mut checksum, mut cpu) = (0, 0, 0.0, 0.0);
    for r in results {
        let (n, e, c, t) = r?;
        total += n;
        episodes += e;
        checksum += c;
        cpu += t;
    }
    let sps = total as f64 / seconds.max(1e-9);
    Ok(BenchReport {
        map: cfg.map.name(),
        laydown: laydown.name().to_string(),
        steps: total,
        episodes,
        seconds,
        steps_per_sec: sps,
        steps_per_sec_per_thread: sps / threads as f64,
        cpu_seconds: cpu,
        steps_per_cpu_sec: total as f64 / cpu.max(1e-9),
        threads,
        stats_version: cfg.stats_version.clone(),
        bane_damage: match cfg.bane_damage {
            crate::world::BaneDamage::V16 => 16,
            crate::world::BaneDamage::V20 => 20,
        },
        checksum,
    })
}

/// CPU time consumed so far by the calling thread, in seconds.
fn thread_cpu_seconds() -> f64 {
    let mut ts = libc::timespec {
        tv_sec: 0,
        tv_nsec: 0,
    };
    // SAFETY: `ts` is a valid, writable timespec; CLOCK_THREAD_CPUTIME_ID needs no other state.
    let rc = unsafe { libc::clock_gettime(libc::CLOCK_THREAD_CPUTIME_ID, &mut ts) };
    if rc != 0 {
        return f64::NAN;
    }
    ts.tv_sec as f64 + ts.tv_nsec as f64 * 1e-9
}

fn worker(env: &mut Env, steps: u64, seed: u64, w: u64) -> Result<(u64, u64, f64, f64), EnvError> {
    let cpu0 = thread_cpu_seconds();
    let (n, na) = (env.n_agents(), env.n_actions());
    let mut rng = ChaCha8Rng::seed_from_u64(splitmix64(seed ^ w));
    let mut obs = vec![0.0f32; n * env.obs_dim()];
    let mut state = vec![0.0f32; env.state_dim()];
    let mut mask = vec![false; n * na];
    let mut actions = vec![0usize; n];
    let mut episode = 0u64;
    let mut checksum = 0.0f64;
    let name = env.laydown().name().to_string();
    env.reset(episode_seed(seed, &name, w, episode))?;
    for _ in 0..steps {
        let od = env.obs_dim();
        for a in 0..n {
            env.obs_into(a, &mut obs[a * od..(a + 1) * od]);
            let m = &mut mask[a * na..(a + 1) * na];
            env.avail_actions_into(a, m);
            let k = m.iter().filter(|x| **x).count();
            let pick = rng.random_range(0..k);
            actions[a] = m
                .iter()
                .enumerate()
                .filter(|(_, x)| **x)
                .nth(pick)
                .map_or(0, |(i, _)| i);
        }
        env.state_into(&mut state);
        checksum += (obs[0] + state[0]) as f64;
        let out = env.step(&actions);
        checksum += out.reward as f64;
        if out.terminated {
            episode += 1;
            env.reset(episode_seed(seed, &name, w, episode))?;
        }
    }
    Ok((steps, episode, checksum, thread_cpu_seconds() - cpu0))
}
