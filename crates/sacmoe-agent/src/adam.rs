//! Adam, as `torch.optim.Adam` computes it (default betas 0.9/0.999, eps 1e-8, no weight
//! decay), on one flat parameter tensor. Written out here because its moments must go into our
//! checkpoints, which tch's C++ optimiser wrapper does not expose.

use tch::Tensor;

pub struct Adam {
    pub lr: f64,
    pub beta1: f64,
    pub beta2: f64,
    pub eps: f64,
    pub step: u64,
    pub exp_avg: Tensor,
    pub exp_avg_sq: Tensor,
}

impl Adam {
    pub fn new(like: &Tensor, lr: f64) -> Self {
        Self {
            lr,
            beta1: 0.9,
            beta2: 0.999,
            eps: 1e-8,
            step: 0,
            exp_avg: like.zeros_like(),
            exp_avg_sq: like.zeros_like(),
        }
    }

    /// One step on `param` (flat, no grad) with gradient `grad` (same shape).
    ///
    /// torch computes `param -= lr / bc1 * m / (sqrt(v) / sqrt(bc2) + eps)`; here the scalar
    /// factors are folded so that the whole step is eight in-place kernels on the flat tensor
    /// (the same value up to float rounding).
    pub fn step(&mut self, param: &Tensor, grad: &Tensor) {
        tch::no_grad(|| {
            self.step += 1;
            let bias_correction1 = 1.0 - self.beta1.powi(self.step as i32);
            let bias_correction2_sqrt = (1.0 - self.beta2.powi(self.step as i32)).sqrt();
            let step_size = self.lr / bias_correction1;
            // m = lerp(m, g, 1 - beta1); v = beta2 v + (1 - beta2) g^2
            let _ = self.exp_avg.lerp_(grad, 1.0 - self.beta1);
            let _ = self.exp_avg_sq.g_mul_scalar_(self.beta2);
            let scaled = grad * (1.0 - self.beta2).sqrt();
            let _ = self.exp_avg_sq.addcmul_(&scaled, &scaled);
            // denom' = -(sqrt(v) + eps sqrt(bc2)) / (step_size sqrt(bc2)), then p += m / denom'
            let mut denom = self.exp_avg_sq.sqrt();
            let _ = denom.g_add_scalar_(self.eps * bias_correction2_sqrt);
            let _ = denom.g_mul_scalar_(-1.0 / (step_size * bias_correction2_sqrt));
            let _ = param.shallow_clone().addcdiv_(&self.exp_avg, &denom);
        });
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::params::tensor_to_vec;

    #[test]
    fn matches_the_adam_formula_in_f64() {
        let p = Tensor::from_slice(&[1.0f32, -2.0]);
        let mut adam = Adam::new(&p, 0.1);
        let grads = [[0.5f64, -1.0], [0.25, 2.0], [-1.0, 0.0]];
        let (mut m, mut v, mut x) = ([0.0f64; 2], [0.0f64; 2], [1.0f64, -2.0]);
        for (t, g) in grads.iter().enumerate() {
            adam.step(&p, &Tensor::from_slice(&[g[0] as f32, g[1] as f32]));
            for i in 0..2 {
                m[i] = 0.9 * m[i] + 0.1 * g[i];
                v[i] = 0.999 * v[i] + 0.001 * g[i] * g[i];
                let mh = m[i] / (1.0 - 0.9f64.powi(t as i32 + 1));
                let vh = v[i] / (1.0 - 0.999f64.powi(t as i32 + 1));
                x[i] -= 0.1 * mh / (vh.sqrt() + 1e-8);
            }
        }
        let got = tensor_to_vec(&p);
        for i in 0..2 {
            assert!((f64::from(got[i]) - x[i]).abs() < 1e-5, "{got:?} vs {x:?}");
        }
    }
}
