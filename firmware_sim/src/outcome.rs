//! How a set of episodes ended: one [`Outcome`] type and one [`wilson`] interval, used by the
//! scripted evaluator, the swarm and the trainer's evaluation, so every table and JSON names the
//! same numbers the same way (`episodes`, `wins`, `win_rate`, `win_rate_lo`, `win_rate_hi`,
//! `mean_return`, `std_return`, `timeout_rate`, `mean_steps`).

use serde::{Deserialize, Serialize};

/// The end of one episode, as the outcome counts it.
#[derive(Clone, Copy, Debug, Default, PartialEq)]
pub struct EpisodeEnd {
    /// The allies won.
    pub won: bool,
    /// It ended at the step limit.
    pub timeout: bool,
    /// Sum of rewards.
    pub ret: f64,
    /// Steps taken.
    pub steps: u64,
}

/// Win, return and timeouts over a set of episodes.
#[derive(Clone, Debug, Default, PartialEq, Serialize, Deserialize)]
pub struct Outcome {
    /// Episodes.
    pub episodes: usize,
    /// Won.
    pub wins: usize,
    /// `wins / episodes` (0 for no episodes).
    pub win_rate: f64,
    /// 95% Wilson score interval of the win rate, lower bound ([`wilson`]).
    pub win_rate_lo: f64,
    /// 95% Wilson score interval of the win rate, upper bound.
    pub win_rate_hi: f64,
    /// Mean return.
    pub mean_return: f64,
    /// Standard deviation of the return (population).
    pub std_return: f64,
    /// Fraction of episodes that ended at the step limit.
    pub timeout_rate: f64,
    /// Mean length in steps.
    pub mean_steps: f64,
}

impl Outcome {
    /// The outcome of `episodes`, summed in their order (so the result does not depend on how
    /// they were computed in parallel, only on the order they are given in).
    pub fn of(episodes: impl IntoIterator<Item = EpisodeEnd>) -> Outcome {
        let eps: Vec<EpisodeEnd> = episodes.into_iter().collect();
        let n = eps.len();
        let nf = n.max(1) as f64;
        let wins = eps.iter().filter(|e| e.won).count();
        let mean = eps.iter().map(|e| e.ret).sum::<f64>() / nf;
        let var = eps.iter().map(|e| (e.ret - mean).powi(2)).sum::<f64>() / nf;
        let (lo, hi) = wilson(wins, n);
        Outcome {
            episodes: n,
            wins,
            win_rate: wins as f64 / nf,
            win_rate_lo: lo,
            win_rate_hi: hi,
            mean_return: mean,
            std_return: var.sqrt(),
            timeout_rate: eps.iter().filter(|e| e.timeout).count() as f64 / nf,
            mean_steps: eps.iter().map(|e| e.steps as f64).sum::<f64>() / nf,
        }
    }
}

/// 95% Wilson score interval (z = 1.96) of `wins` successes in `n` trials: exactly 0 below at
/// no wins and exactly 1 above at all wins (no rounding residue), `(0, 1)` for `n = 0`.
pub fn wilson(wins: usize, n: usize) -> (f64, f64) {
    if n == 0 {
        return (0.0, 1.0);
    }
    let z = 1.959_963_984_540_054_f64;
    let (nf, p) = (n as f64, wins as f64 / n as f64);
    let denom = 1.0 + z * z / nf;
    let center = (p + z * z / (2.0 * nf)) / denom;
    let half = z * (p * (1.0 - p) / nf + z * z / (4.0 * nf * nf)).sqrt() / denom;
    let lo = if wins == 0 {
        0.0
    } else {
        (center - half).max(0.0)
    };
    let hi = if wins >= n {
        1.0
    } else {
        (center + half).min(1.0)
    };
    (lo, hi)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn wilson_matches_known_values_and_is_exact_at_the_ends() {
        // 8 of 10: [0.490, 0.943] (Wilson 1927; any statistics table).
        let (lo, hi) = wilson(8, 10);
        assert!(
            (lo - 0.4902).abs() < 1e-3 && (hi - 0.9433).abs() < 1e-3,
            "{lo} {hi}"
        );
        assert_eq!(wilson(0, 3).0, 0.0);
        assert_eq!(wilson(3, 3).1, 1.0);
        assert_eq!(wilson(0, 0), (0.0, 1.0));
        // 50 / 100: [0.4038, 0.5962]; 0 / 20: [0, 0.1611] (standard tables).
        let (lo, hi) = wilson(50, 100);
        assert!(
            (lo - 0.4038).abs() < 1e-3 && (hi - 0.5962).abs() < 1e-3,
            "{lo} {hi}"
        );
        let (lo, hi) = wilson(0, 20);
        assert!(lo == 0.0 && (hi - 0.1611).abs() < 1e-3, "{hi}");
    }

    #[test]
    fn an_outcome_counts_and_averages_in_order() {
        let e = |won, timeout, ret, steps| EpisodeEnd {
            won,
            timeout,
            ret,
            steps,
        };
        let o = Outcome::of([
            e(true, false, 4.0, 10),
            e(false, true, 0.0, 30),
            e(false, false, 2.0, 20),
        ]);
        assert_eq!((o.episodes, o.wins), (3, 1));
        assert!((o.win_rate - 1.0 / 3.0).abs() < 1e-12);
        assert!((o.mean_return - 2.0).abs() < 1e-12);
        assert!((o.std_return - (8.0f64 / 3.0).sqrt()).abs() < 1e-12);
        assert!((o.timeout_rate - 1.0 / 3.0).abs() < 1e-12 && (o.mean_steps - 20.0).abs() < 1e-12);
        assert_eq!((o.win_rate_lo, o.win_rate_hi), wilson(1, 3));
        let none = Outcome::of([]);
        assert_eq!(
            (none.episodes, none.win_rate, none.win_rate_hi),
            (0, 0.0, 1.0)
        );
    }
}
