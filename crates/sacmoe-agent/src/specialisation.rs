//! How a router's choices are counted, and how far the count depends on a mode
//! (docs/results/router/README.md). One routing can be counted four ways, and they answer
//! different questions: the share of top-k token slots (at most 1/k per expert and token, so
//! an expert can never carry more than 50% with k = 2), each token's top-1 expert, each
//! state's expert with the most routing weight summed over its tokens (the count of the
//! paper's figure, where one expert carries 78%), and the routing weight's mass (the router's
//! softmax over all experts, noise off). Every count gives each state the weight 1, spread
//! over experts.

use std::collections::BTreeMap;

use sacmoe_core::stats::{js_divergence_bits, mutual_information_bits};

use crate::sac::TokenRouting;

/// A way to count a routing.
#[derive(Debug, Clone, Copy, PartialEq, Eq, PartialOrd, Ord)]
pub enum Count {
    /// The share of the state's top-k token slots each expert fills.
    Slots,
    /// The share of the state's tokens whose best expert (largest clean logit) it is.
    TokenTop1,
    /// 1 for the expert with the most renormalised routing weight summed over the state's tokens.
    StateTop1,
    /// The router's softmax over all experts (clean logits), averaged over the state's tokens.
    Mass,
}

impl Count {
    pub const ALL: [Count; 4] = [Count::Slots, Count::TokenTop1, Count::StateTop1, Count::Mass];

    /// Its name in CSV files and figures.
    pub fn name(self) -> &'static str {
        match self {
            Count::Slots => "slots",
            Count::TokenTop1 => "token_top1",
            Count::StateTop1 => "state_top1",
            Count::Mass => "mass",
        }
    }

    pub fn describe(self) -> &'static str {
        match self {
            Count::Slots => "share of top-k token slots",
            Count::TokenTop1 => "share of tokens' top-1 choices",
            Count::StateTop1 => "share of states' top-1 expert (summed weight; the paper's figure)",
            Count::Mass => "share of routing-weight mass (softmax over all experts)",
        }
    }

    /// Whether the count is made per token (so it has a mix per token index).
    pub fn per_token(self) -> bool {
        self != Count::StateTop1
    }
}

/// The index of the largest value (the lowest index among equal ones).
fn argmax(v: &[f64]) -> usize {
    v.iter().enumerate().fold(0, |best, (i, &x)| if x > v[best] { i } else { best })
}

/// Token `(b, t)`'s mix under a per-token count: E values summing to 1.
fn token_mix(r: &TokenRouting, count: Count, b: usize, t: usize) -> Vec<f64> {
    let (e, k) = (r.n_experts, r.top_k);
    let mut mix = vec![0.0; e];
    let slot = (b * r.tokens + t) * k;
    let logits = &r.logits[(b * r.tokens + t) * e..(b * r.tokens + t + 1) * e];
    match count {
        Count::Slots => r.experts[slot..slot + k].iter().for_each(|&x| mix[x] += 1.0 / k as f64),
        // The selection lists the best first (ties to the lower index, as the router's own).
        Count::TokenTop1 => mix[r.experts[slot]] = 1.0,
        Count::Mass => {
            let top = logits.iter().fold(f32::NEG_INFINITY, |a, &z| a.max(z));
            let exp: Vec<f64> = logits.iter().map(|&z| f64::from(z - top).exp()).collect();
            let sum: f64 = exp.iter().sum();
            mix.iter_mut().zip(exp).for_each(|(m, x)| *m = x / sum);
        }
        Count::StateTop1 => unreachable!("a per-state count"),
    }
    mix
}

/// Each state's expert mix under `count`: one row of `n_experts` values summing to 1 per state
/// of the routing.
pub fn state_mixes(r: &TokenRouting, count: Count) -> Vec<Vec<f64>> {
    (0..r.batch)
        .map(|b| {
            let e = r.n_experts;
            if count == Count::StateTop1 {
                let mut weight = vec![0.0; e];
                let slots = b * r.tokens * r.top_k..(b + 1) * r.tokens * r.top_k;
                for (&x, &w) in r.experts[slots.clone()].iter().zip(&r.weights[slots]) {
                    weight[x] += f64::from(w);
                }
                let mut mix = vec![0.0; e];
                mix[argmax(&weight)] = 1.0;
                return mix;
            }
            let mut mix = vec![0.0; e];
            for t in 0..r.tokens {
                for (m, x) in mix.iter_mut().zip(token_mix(r, count, b, t)) {
                    *m += x / r.tokens as f64;
                }
            }
            mix
        })
        .collect()
}

/// A per-token count's mixes summed over the routing's states, one row per token index
/// (`[tokens][n_experts]`, each row summing to the number of states); None for a per-state
/// count.
pub fn token_mixes(r: &TokenRouting, count: Count) -> Option<Vec<Vec<f64>>> {
    count.per_token().then(|| {
        (0..r.tokens)
            .map(|t| {
                let mut row = vec![0.0; r.n_experts];
                for b in 0..r.batch {
                    row.iter_mut().zip(token_mix(r, count, b, t)).for_each(|(a, x)| *a += x);
                }
                row
            })
            .collect()
    })
}

/// Expert mixes summed per mode (any ordered key: a friction's bin, a class), each row the sum
/// of its states' mixes.
pub type ModeTable = BTreeMap<i64, Vec<f64>>;

/// How far a table's expert mix depends on the mode: the Jensen-Shannon divergence between the
/// lowest and the highest mode's mixes and the mutual information I(expert; mode), in bits.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct ModeDependence {
    pub lowest: i64,
    pub highest: i64,
    pub js_low_high_bits: f64,
    pub mutual_information_bits: f64,
}

/// None for a table without modes.
pub fn mode_dependence(table: &ModeTable) -> Option<ModeDependence> {
    let (lo, hi) = (table.iter().next()?, table.iter().next_back()?);
    let rows: Vec<Vec<f64>> = table.values().cloned().collect();
    Some(ModeDependence {
        lowest: *lo.0,
        highest: *hi.0,
        js_low_high_bits: js_divergence_bits(lo.1, hi.1),
        mutual_information_bits: mutual_information_bits(&rows),
    })
}

/// The dependence on the mode within groups (stretches of a track, say: places met under
/// several modes), so that what the groups differ in besides the mode cannot show as a
/// dependence on it: I(expert; mode | group) = sum over groups of P(group) I(expert; mode |
/// that group), and the JS divergence between the lowest and the highest mode of each group
/// that met at least two, averaged with the groups' numbers of states as weights. NaN for the
/// JS when no group met two modes.
pub fn within_groups(groups: &BTreeMap<i64, ModeTable>) -> (f64, f64) {
    let mass = |t: &ModeTable| t.values().flatten().sum::<f64>();
    let total: f64 = groups.values().map(mass).sum();
    let (mut mi, mut js, mut js_weight) = (0.0, 0.0, 0.0);
    for table in groups.values() {
        let (w, Some(d)) = (mass(table), mode_dependence(table)) else { continue };
        mi += w / total * d.mutual_information_bits;
        if table.len() >= 2 {
            js += w * d.js_low_high_bits;
            js_weight += w;
        }
    }
    (mi, if js_weight > 0.0 { js / js_weight } else { f64::NAN })
}

#[cfg(test)]
mod tests {
    use super::*;

    /// Two states of two tokens, three experts, k = 2, with the selections and weights made
    /// by hand from the logits.
    fn routing() -> TokenRouting {
        TokenRouting {
            batch: 2,
            tokens: 2,
            top_k: 2,
            n_experts: 3,
            // state 0: token 0 -> (2, 0), token 1 -> (1, 2); state 1: (0, 1), (0, 2)
            experts: vec![2, 0, 1, 2, 0, 1, 0, 2],
            weights: vec![0.9, 0.1, 0.6, 0.4, 0.5, 0.5, 0.7, 0.3],
            logits: vec![0.0, -1.0, 2.0, -5.0, 1.0, 0.5, 1.0, 1.0, -3.0, 2.0, -1.0, 1.0],
            token_values: vec![],
        }
    }

    #[test]
    fn counts_by_hand() {
        let r = routing();
        assert_eq!(state_mixes(&r, Count::Slots), vec![vec![0.25, 0.25, 0.5], vec![0.5, 0.25, 0.25]]);
        assert_eq!(state_mixes(&r, Count::TokenTop1), vec![vec![0.0, 0.5, 0.5], vec![1.0, 0.0, 0.0]]);
        // state 0: expert 2 has 0.9 + 0.4 = 1.3; state 1: expert 0 has 0.5 + 0.7 = 1.2.
        assert_eq!(state_mixes(&r, Count::StateTop1), vec![vec![0.0, 0.0, 1.0], vec![1.0, 0.0, 0.0]]);
        let mass = state_mixes(&r, Count::Mass);
        let soft = |z: [f64; 3]| {
            let s: f64 = z.iter().map(|x| x.exp()).sum();
            z.map(|x| x.exp() / s)
        };
        let (a, b) = (soft([0.0, -1.0, 2.0]), soft([-5.0, 1.0, 0.5]));
        for e in 0..3 {
            assert!((mass[0][e] - (a[e] + b[e]) / 2.0).abs() < 1e-6);
        }
        assert!(mass.iter().all(|m| (m.iter().sum::<f64>() - 1.0).abs() < 1e-9));
        assert_eq!(token_mixes(&r, Count::TokenTop1), Some(vec![vec![1.0, 0.0, 1.0], vec![1.0, 1.0, 0.0]]));
        assert_eq!(token_mixes(&r, Count::StateTop1), None);
    }

    #[test]
    fn dependence_on_the_mode() {
        // Mode 0 always expert 0, mode 5 always expert 1: 1 bit each way.
        let table: ModeTable = [(0, vec![4.0, 0.0]), (5, vec![0.0, 4.0])].into();
        let d = mode_dependence(&table).unwrap();
        assert_eq!((d.lowest, d.highest), (0, 5));
        assert!((d.js_low_high_bits - 1.0).abs() < 1e-12 && (d.mutual_information_bits - 1.0).abs() < 1e-12);
        // The same split explained by the group: mode 0 met only in group 0 (expert 0), mode 5
        // only in group 1 (expert 1). Pooled it looks like 1 bit; within groups it is 0.
        let groups: BTreeMap<i64, ModeTable> =
            [(0, [(0, vec![4.0, 0.0])].into()), (1, [(5, vec![0.0, 4.0])].into())].into();
        let (mi, js) = within_groups(&groups);
        assert_eq!(mi, 0.0);
        assert!(js.is_nan(), "no group met two modes");
        // Within one group the split stays.
        let groups: BTreeMap<i64, ModeTable> =
            [(0, table.clone()), (1, [(0, vec![1.0, 1.0]), (5, vec![1.0, 1.0])].into())].into();
        let (mi, js) = within_groups(&groups);
        assert!((mi - 8.0 / 12.0).abs() < 1e-12, "{mi}");
        assert!((js - 8.0 / 12.0).abs() < 1e-12, "{js}");
    }
}
