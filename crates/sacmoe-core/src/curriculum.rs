//! The curriculum of design §4 (the paper's Algorithm 1): a scheduler over a finite set of
//! contexts. Per episode it samples a context, the episode runs, its outcome updates the
//! context's statistic G, and the sampling distribution follows from G:
//!
//! - **A, uniform**: uniform, never changes;
//! - **B, step balancing**: G = accumulated steps, pick the argmin (ties uniformly at random);
//! - **C, performance aware**: G = mean of the context's last 10 returns; with probability 0.95
//!   the context with the lowest G, otherwise uniform; contexts never visited come first, in
//!   random order.
//! - **D, relative performance aware** [ours]: as C, but G = the mean of the last 10 returns
//!   minus the best such mean the context has had. C's raw returns rank contexts by what they
//!   allow (an all-ice lap earns less than a dry one however well it is driven), so C keeps
//!   choosing the context whose best possible return is lowest; D picks the context where the
//!   agent is furthest below its own best there. The best is a mean of 10, not one episode, so
//!   that a single lucky episode does not set the bar.
//!
//! The whole state (statistics, visits, generator) serialises into checkpoints.

use std::collections::VecDeque;

use rand::Rng as _;
use serde::{Deserialize, Serialize};

use crate::seed::Rng;

/// Which curriculum.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
pub enum CurriculumKind {
    /// A: uniform.
    #[serde(rename = "A", alias = "a", alias = "uniform")]
    Uniform,
    /// B: balance the accumulated steps.
    #[serde(rename = "B", alias = "b", alias = "balance")]
    Balance,
    /// C: performance aware.
    #[serde(rename = "C", alias = "c", alias = "performance")]
    Performance,
    /// D: performance relative to the context's own best [ours].
    #[serde(rename = "D", alias = "d", alias = "relative")]
    Relative,
}

impl CurriculumKind {
    pub fn letter(self) -> &'static str {
        match self {
            CurriculumKind::Uniform => "A",
            CurriculumKind::Balance => "B",
            CurriculumKind::Performance => "C",
            CurriculumKind::Relative => "D",
        }
    }
}

/// Returns kept per context by curriculum C.
pub const WINDOW: usize = 10;
/// Probability with which curriculum C picks the worst context.
pub const GREEDY: f64 = 0.95;

#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct Curriculum {
    pub kind: CurriculumKind,
    /// Episodes per context.
    pub visits: Vec<usize>,
    /// Accumulated steps per context (B's G).
    pub steps: Vec<f64>,
    /// The last [`WINDOW`] returns per context (C's G is their mean).
    pub returns: Vec<VecDeque<f64>>,
    /// The best mean of [`WINDOW`] returns each context has had (D's reference), none before
    /// its first episode (JSON has no -inf: a checkpoint holding one could not be read back).
    #[serde(default)]
    pub best: Vec<Option<f64>>,
    rng: Rng,
}

impl Curriculum {
    /// A scheduler over `n >= 1` contexts drawing from `rng` (the run's curriculum stream).
    pub fn new(kind: CurriculumKind, n: usize, rng: Rng) -> Self {
        assert!(n >= 1, "a curriculum needs at least one context");
        Self {
            kind,
            visits: vec![0; n],
            steps: vec![0.0; n],
            returns: vec![VecDeque::new(); n],
            best: vec![None; n],
            rng,
        }
    }

    pub fn len(&self) -> usize {
        self.visits.len()
    }

    pub fn is_empty(&self) -> bool {
        self.visits.is_empty()
    }

    /// The statistic G of context `c` (NaN for C before its first episode; A has none: NaN).
    pub fn g(&self, c: usize) -> f64 {
        match self.kind {
            CurriculumKind::Uniform => f64::NAN,
            CurriculumKind::Balance => self.steps[c],
            CurriculumKind::Performance => self.recent_mean(c),
            CurriculumKind::Relative => self.recent_mean(c) - self.best.get(c).copied().flatten().unwrap_or(f64::NAN),
        }
    }

    /// The mean of context `c`'s last [`WINDOW`] returns (NaN before its first episode).
    fn recent_mean(&self, c: usize) -> f64 {
        let r = &self.returns[c];
        if r.is_empty() {
            f64::NAN
        } else {
            r.iter().sum::<f64>() / r.len() as f64
        }
    }

    fn uniform(&mut self) -> usize {
        self.rng.random_range(0..self.len())
    }

    /// Uniformly among the indices where `key` is smallest.
    fn argmin_by(&mut self, key: impl Fn(&Self, usize) -> f64) -> usize {
        let n = self.len();
        let best = (0..n).map(|c| key(self, c)).fold(f64::INFINITY, f64::min);
        let ties: Vec<usize> = (0..n).filter(|&c| key(self, c) == best).collect();
        ties[self.rng.random_range(0..ties.len())]
    }

    /// The context of the next episode.
    pub fn pick(&mut self) -> usize {
        match self.kind {
            CurriculumKind::Uniform => self.uniform(),
            CurriculumKind::Balance => self.argmin_by(|s, c| s.steps[c]),
            CurriculumKind::Performance | CurriculumKind::Relative => {
                let unvisited: Vec<usize> = (0..self.len()).filter(|&c| self.visits[c] == 0).collect();
                if !unvisited.is_empty() {
                    return unvisited[self.rng.random_range(0..unvisited.len())];
                }
                if self.rng.random_bool(GREEDY) {
                    self.argmin_by(|s, c| s.g(c))
                } else {
                    self.uniform()
                }
            }
        }
    }

    /// Records the outcome of an episode in context `c`.
    pub fn update(&mut self, c: usize, ret: f64, len: usize) {
        self.visits[c] += 1;
        self.steps[c] += len as f64;
        let r = &mut self.returns[c];
        r.push_back(ret);
        if r.len() > WINDOW {
            r.pop_front();
        }
        if self.best.len() == self.visits.len() {
            let mean = self.recent_mean(c);
            self.best[c] = Some(self.best[c].map_or(mean, |b| b.max(mean)));
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::seed::stream;

    #[test]
    fn a_is_uniform_by_chi_square() {
        let n = 9;
        let mut cur = Curriculum::new(CurriculumKind::Uniform, n, stream(1, "curriculum"));
        let draws = 9000;
        let mut counts = vec![0usize; n];
        for _ in 0..draws {
            let c = cur.pick();
            counts[c] += 1;
            // Outcomes do not move A.
            cur.update(c, if c == 0 { -100.0 } else { 100.0 }, 10 * c + 1);
        }
        let expected = draws as f64 / n as f64;
        let chi2: f64 = counts.iter().map(|&k| (k as f64 - expected).powi(2) / expected).sum();
        // 8 degrees of freedom: the 99.9% quantile is 26.12.
        assert!(chi2 < 26.12, "chi-square {chi2} for {counts:?}");
    }

    #[test]
    fn b_keeps_accumulated_steps_within_one_episode_length() {
        let n = 5;
        let mut cur = Curriculum::new(CurriculumKind::Balance, n, stream(2, "curriculum"));
        let mut rng = stream(3, "lengths");
        let max_len = 250;
        for _ in 0..2000 {
            let c = cur.pick();
            let len = rng.random_range(1..=max_len);
            cur.update(c, 0.0, len);
            let (lo, hi) = cur.steps.iter().fold((f64::INFINITY, 0.0f64), |(a, b), &s| (a.min(s), b.max(s)));
            assert!(hi - lo <= max_len as f64, "steps spread {} > one episode: {:?}", hi - lo, cur.steps);
        }
    }

    #[test]
    fn c_visits_every_context_first_then_picks_the_worst_95_percent_of_the_time() {
        let n = 6;
        let mut cur = Curriculum::new(CurriculumKind::Performance, n, stream(4, "curriculum"));
        let mut first: Vec<usize> = (0..n)
            .map(|_| {
                let c = cur.pick();
                cur.update(c, 10.0 * c as f64, 100);
                c
            })
            .collect();
        first.sort_unstable();
        assert_eq!(first, (0..n).collect::<Vec<_>>(), "every context once, before any repeats");
        // Fixed returns: context 0 is the worst.
        let draws = 10_000;
        let worst = (0..draws).filter(|_| cur.pick() == 0).count() as f64 / draws as f64;
        // Greedy 0.95 plus the uniform share 0.05 / 6 of picking it anyway.
        let expect = GREEDY + (1.0 - GREEDY) / n as f64;
        assert!((worst - expect).abs() < 0.02, "picked the worst {worst}, expected {expect}");
    }

    #[test]
    fn c_uses_the_mean_of_the_last_ten_returns() {
        let mut cur = Curriculum::new(CurriculumKind::Performance, 2, stream(5, "curriculum"));
        for k in 0..15 {
            cur.update(0, k as f64, 1);
        }
        // Returns 5..=14 remain: mean 9.5.
        assert_eq!(cur.g(0), 9.5);
        assert!(cur.g(1).is_nan());
        assert_eq!(cur.returns[0].len(), WINDOW);
    }

    #[test]
    fn d_picks_the_context_furthest_below_its_own_best() {
        let mut cur = Curriculum::new(CurriculumKind::Relative, 3, stream(7, "curriculum"));
        // Context 0: always 10 (low, but at its best); 1: 100 then falls to 60; 2: steady 80.
        for k in 0..20 {
            cur.update(0, 10.0, 1);
            cur.update(1, if k < 10 { 100.0 } else { 60.0 }, 1);
            cur.update(2, 80.0, 1);
        }
        assert_eq!((cur.g(0), cur.g(1), cur.g(2)), (0.0, -40.0, 0.0));
        let draws = 10_000;
        let picked = (0..draws).filter(|_| cur.pick() == 1).count() as f64 / draws as f64;
        let expect = GREEDY + (1.0 - GREEDY) / 3.0;
        assert!((picked - expect).abs() < 0.02, "picked the fallen context {picked}, expected {expect}");
        // C, on the same returns, picks the intrinsically low context 0 instead.
        let mut c = Curriculum { kind: CurriculumKind::Performance, ..cur.clone() };
        assert_eq!(c.g(0), 10.0);
        assert!((0..100).filter(|_| c.pick() == 0).count() > 80);
    }

    #[test]
    fn state_round_trips_through_json_and_continues_identically() {
        let mut a = Curriculum::new(CurriculumKind::Performance, 4, stream(6, "curriculum"));
        for _ in 0..20 {
            let c = a.pick();
            a.update(c, c as f64, 3);
        }
        let mut b: Curriculum = serde_json::from_str(&serde_json::to_string(&a).unwrap()).unwrap();
        assert_eq!(a, b);
        let xs: Vec<usize> = (0..50).map(|_| a.pick()).collect();
        let ys: Vec<usize> = (0..50).map(|_| b.pick()).collect();
        assert_eq!(xs, ys);
    }

    /// Every curriculum's state reads back at every point of a run, also before each context
    /// has had an episode (D's best of an unvisited context was -inf, which JSON writes as
    /// null: a run checkpointed then could not be resumed).
    #[test]
    fn state_round_trips_before_every_context_has_had_an_episode() {
        for kind in
            [CurriculumKind::Uniform, CurriculumKind::Balance, CurriculumKind::Performance, CurriculumKind::Relative]
        {
            let mut a = Curriculum::new(kind, 5, stream(3, "curriculum"));
            for episode in 0..8 {
                let text = serde_json::to_string(&a).unwrap();
                let b: Curriculum =
                    serde_json::from_str(&text).unwrap_or_else(|e| panic!("{kind:?} after {episode} episodes: {e}"));
                assert_eq!(a, b, "{kind:?} after {episode} episodes");
                let c = a.pick();
                a.update(c, -(episode as f64), 2);
            }
        }
    }
}
