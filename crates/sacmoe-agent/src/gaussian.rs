//! The tanh-squashed diagonal Gaussian of SAC (design §2, SB3's `SquashedDiagGaussianDistribution`):
//! `u = mean + std * eps`, `a = tanh(u)`,
//! `log pi(a) = sum_i log N(u_i; mean_i, std_i) - sum_i log(1 - a_i^2 + 1e-6)`.

use tch::Tensor;

const LOG_SQRT_2PI: f64 = 0.918_938_533_204_672_8; // ln(sqrt(2 pi))
/// SB3's `TanhBijector` epsilon.
pub const TANH_EPS: f64 = 1e-6;

/// Reparameterised sample from `(mean, log_std)` with standard-normal noise `eps` (all
/// `[B, A]`): returns `(a [B, A], log_prob [B, 1])`. Since `(u - mean) / std = eps`, the
/// Gaussian term is `-eps^2 / 2 - log_std - ln sqrt(2 pi)`; its gradient equals that of the
/// textbook form through `u`.
pub fn sample(mean: &Tensor, log_std: &Tensor, eps: &Tensor) -> (Tensor, Tensor) {
    let u = mean + log_std.exp() * eps;
    let a = u.tanh();
    let gauss = (eps * eps * -0.5) - log_std - LOG_SQRT_2PI;
    // SB3's order: (1 - a^2) + eps, with 1 - a^2 computed as -(a^2) + 1 (the same IEEE result).
    let correction = ((-(&a * &a) + 1.0) + TANH_EPS).log();
    let log_prob = (gauss - correction).sum_dim_intlist(1, true, mean.kind());
    (a, log_prob)
}

/// The gradient through [`sample`], without autograd: given a loss's gradients `g_a` `[B, A]`
/// in `a` and `g_log_prob` (`[B, 1]`, or one element for all rows) in the log-prob, returns
/// its gradients in `mean` and `log_std`, by the steps autograd takes backward through
/// `sample`'s operations (the correction's `log` and square, `tanh`'s `1 - a^2`, the product
/// `std * eps`, the Gaussian term's `-log_std`). Tested against autograd in `tests/gradients.rs`.
pub fn sample_backward(
    log_std: &Tensor,
    eps: &Tensor,
    a: &Tensor,
    g_a: &Tensor,
    g_log_prob: &Tensor,
) -> (Tensor, Tensor) {
    tch::no_grad(|| {
        let one_minus_a2 = -(a * a) + 1.0;
        // d log_prob / d a = 2 a / ((1 - a^2) + eps), from the correction's -log.
        let d_a = g_a + (a * 2.0) * (g_log_prob / (&one_minus_a2 + TANH_EPS));
        let d_u = d_a * one_minus_a2;
        let d_log_std = &d_u * eps * log_std.exp() - g_log_prob;
        (d_u, d_log_std)
    })
}

/// The same log-prob in f64 for one sample, for tests and rollouts on the host.
pub fn log_prob_f64(mean: &[f64], log_std: &[f64], u: &[f64]) -> f64 {
    mean.iter()
        .zip(log_std)
        .zip(u)
        .map(|((&m, &ls), &u)| {
            let z = (u - m) / ls.exp();
            let a = u.tanh();
            -0.5 * z * z - ls - LOG_SQRT_2PI - (1.0 - a * a + TANH_EPS).ln()
        })
        .sum()
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::params::tensor_to_vec;

    #[test]
    fn log_prob_matches_hand_computation() {
        // One sample, two action dims, computed by hand:
        // dim 0: mean 0.3, log_std -0.5, eps 1.2 -> u = 0.3 + e^-0.5 * 1.2
        let (m, ls, e) = ([0.3f64, -1.0], [-0.5f64, 0.2], [1.2f64, -0.7]);
        let mut expected = 0.0;
        for i in 0..2 {
            let u = m[i] + ls[i].exp() * e[i];
            let a = u.tanh();
            let normal = -(e[i] * e[i]) / 2.0 - ls[i] - (2.0 * std::f64::consts::PI).sqrt().ln();
            expected += normal - (1.0 - a * a + 1e-6).ln();
        }
        let t = |v: [f64; 2]| Tensor::from_slice(&[v[0] as f32, v[1] as f32]).view([1, 2]);
        let (a, lp) = sample(&t(m), &t(ls), &t(e));
        let lp = f64::from(tensor_to_vec(&lp)[0]);
        assert!((lp - expected).abs() < 1e-5, "{lp} vs {expected}");
        let u: Vec<f64> = (0..2).map(|i| m[i] + ls[i].exp() * e[i]).collect();
        assert!((log_prob_f64(&m, &ls, &u) - expected).abs() < 1e-12);
        let a = tensor_to_vec(&a);
        assert!((f64::from(a[0]) - u[0].tanh()).abs() < 1e-6);
    }

    #[test]
    fn log_prob_is_a_density_of_the_squashed_action() {
        // Integrate pi(a) over (-1, 1) numerically for a 1-D Gaussian: it must be about 1.
        let (m, ls) = (0.4f64, -0.3f64);
        let n = 200_000;
        let mut total = 0.0;
        for k in 0..n {
            let a = -1.0 + (k as f64 + 0.5) * 2.0 / n as f64;
            let u = a.atanh();
            // Without the epsilon the change of variables is exact.
            let z = (u - m) / ls.exp();
            let logp = -0.5 * z * z - ls - LOG_SQRT_2PI - (1.0 - a * a).ln();
            total += logp.exp() * 2.0 / n as f64;
        }
        assert!((total - 1.0).abs() < 1e-3, "{total}");
    }
}
