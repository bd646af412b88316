//! Linear probes: can the friction class be read off what a router sees? A multinomial
//! logistic regression (standardised features, L2 penalty, full-batch Adam from zero weights:
//! the problem is convex, so the start only sets the path) is fitted on the rollouts of some
//! episodes and scored on the others, so a probe cannot pass by remembering an episode. No
//! router can split on what its input does not carry; a probe that reads the class is the
//! evidence that the input carries it.

use anyhow::{bail, Result};
use tch::{Device, Kind, Tensor};

/// Features of the visited states (`rows[i]`, all of one length), the class of each, and the
/// episode it came from (the split).
pub(crate) struct ProbeData {
    pub rows: Vec<Vec<f32>>,
    pub class: Vec<i64>,
    pub episode: Vec<usize>,
}

/// A probe's held-out score: the accuracy beside the share of the commonest class in the
/// held-out states (what always guessing it scores), and the balanced accuracy (the mean of
/// the classes' recalls) beside its chance level 1 / classes.
#[derive(Debug, Clone, Copy, PartialEq)]
pub(crate) struct ProbeScore {
    pub dim: usize,
    pub train: usize,
    pub test: usize,
    pub classes: usize,
    pub accuracy: f64,
    pub majority: f64,
    pub balanced_accuracy: f64,
    pub chance: f64,
}

/// Episodes with `episode % 4 == 3` are held out; at most `max_train` training states, evenly
/// spaced, are fitted.
pub(crate) fn probe(data: &ProbeData, max_train: usize) -> Result<ProbeScore> {
    let mut classes: Vec<i64> = data.class.clone();
    classes.sort_unstable();
    classes.dedup();
    if classes.len() < 2 {
        bail!("a probe needs at least two friction classes in the rollouts (found {})", classes.len());
    }
    let label: Vec<i64> = data.class.iter().map(|c| classes.binary_search(c).expect("a known class") as i64).collect();
    let held_out = |i: usize| data.episode[i] % 4 == 3;
    let all_train: Vec<usize> = (0..data.rows.len()).filter(|&i| !held_out(i)).collect();
    let test: Vec<usize> = (0..data.rows.len()).filter(|&i| held_out(i)).collect();
    if all_train.is_empty() || test.is_empty() {
        bail!("a probe needs at least 4 episodes (one in four is held out); run more --episodes");
    }
    let train: Vec<usize> = if all_train.len() > max_train {
        (0..max_train).map(|k| all_train[k * all_train.len() / max_train]).collect()
    } else {
        all_train
    };
    let dim = data.rows[0].len();
    let matrix = |idx: &[usize]| {
        let flat: Vec<f32> = idx.iter().flat_map(|&i| data.rows[i].iter().copied()).collect();
        Tensor::from_slice(&flat).view([idx.len() as i64, dim as i64]).to_kind(Kind::Double)
    };
    let targets = |idx: &[usize]| Tensor::from_slice(&idx.iter().map(|&i| label[i]).collect::<Vec<_>>());
    let (x, y) = (matrix(&train), targets(&train));
    let mean = x.mean_dim(0, true, Kind::Double);
    let std = x.std_dim(0, false, true).clamp_min(1e-6);
    let x = (&x - &mean) / &std;
    let c = classes.len() as i64;
    let w = Tensor::zeros([dim as i64, c], (Kind::Double, Device::Cpu)).set_requires_grad(true);
    let b = Tensor::zeros([c], (Kind::Double, Device::Cpu)).set_requires_grad(true);
    // Adam on the two leaves, full batch, 400 steps.
    let (mut m_w, mut v_w) = (w.zeros_like(), w.zeros_like());
    let (mut m_b, mut v_b) = (b.zeros_like(), b.zeros_like());
    let (b1, b2, lr, eps, l2) = (0.9f64, 0.999f64, 0.05f64, 1e-8f64, 1e-3f64);
    for step in 1..=400 {
        let logits = x.matmul(&w) + &b;
        let loss = logits.cross_entropy_for_logits(&y) + (&w * &w).sum(Kind::Double) * (0.5 * l2);
        let grads = Tensor::run_backward(&[loss], &[&w, &b], false, false);
        tch::no_grad(|| {
            for (p, g, m, v) in [(&w, &grads[0], &mut m_w, &mut v_w), (&b, &grads[1], &mut m_b, &mut v_b)] {
                *m = &*m * b1 + g * (1.0 - b1);
                *v = &*v * b2 + g * g * (1.0 - b2);
                let mh = &*m / (1.0 - b1.powi(step));
                let vh = &*v / (1.0 - b2.powi(step));
                let mut p = p.shallow_clone();
                p -= mh / (vh.sqrt() + eps) * lr;
            }
        });
    }
    let xt = (matrix(&test) - &mean) / &std;
    let pred: Vec<i64> = tch::no_grad(|| Vec::try_from((xt.matmul(&w) + &b).argmax(1, false)))?;
    let truth: Vec<i64> = test.iter().map(|&i| label[i]).collect();
    let correct = pred.iter().zip(&truth).filter(|(p, t)| p == t).count();
    let mut per_class = vec![(0usize, 0usize); classes.len()];
    for (p, t) in pred.iter().zip(&truth) {
        per_class[*t as usize].1 += 1;
        if p == t {
            per_class[*t as usize].0 += 1;
        }
    }
    let present: Vec<&(usize, usize)> = per_class.iter().filter(|c| c.1 > 0).collect();
    let balanced = present.iter().map(|c| c.0 as f64 / c.1 as f64).sum::<f64>() / present.len() as f64;
    let majority = per_class.iter().map(|c| c.1).max().unwrap_or(0) as f64 / truth.len() as f64;
    Ok(ProbeScore {
        dim,
        train: train.len(),
        test: test.len(),
        classes: classes.len(),
        accuracy: correct as f64 / truth.len() as f64,
        majority,
        balanced_accuracy: balanced,
        chance: 1.0 / present.len() as f64,
    })
}

#[cfg(test)]
mod tests {
    use super::*;

    /// Two classes that a line separates in one feature (the other is noise), and the same
    /// features with classes drawn apart from them.
    fn data(informative: bool) -> ProbeData {
        use rand::Rng as _;
        let mut rng = sacmoe_core::seed::stream(7, "probe-test");
        let (mut rows, mut class, mut episode) = (Vec::new(), Vec::new(), Vec::new());
        for ep in 0..8 {
            for _ in 0..200 {
                let c: i64 = rng.random_range(0..2);
                let shown = if informative { c } else { rng.random_range(0..2) };
                rows.push(vec![shown as f32 * 2.0 - 1.0 + rng.random_range(-0.8..0.8), rng.random_range(-1.0..1.0)]);
                class.push(c);
                episode.push(ep);
            }
        }
        ProbeData { rows, class, episode }
    }

    #[test]
    fn reads_a_class_that_is_there_and_not_one_that_is_not() {
        let s = probe(&data(true), 10_000).unwrap();
        assert_eq!((s.dim, s.classes, s.train, s.test), (2, 2, 1200, 400));
        assert!(s.accuracy > 0.97 && s.balanced_accuracy > 0.97, "{s:?}");
        let s = probe(&data(false), 10_000).unwrap();
        assert!((s.balanced_accuracy - 0.5).abs() < 0.08, "{s:?}");
        assert!(s.accuracy <= s.majority + 0.08, "{s:?}");
    }
}
