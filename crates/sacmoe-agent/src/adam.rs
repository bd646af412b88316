//! Adam, as `torch.optim.Adam` computes it (default betas 0.9/0.999, eps 1e-8, no weight
//! decay), on one flat parameter tensor. Written out here because its moments must go into our
//! checkpoints, which tch's C++ optimiser wrapper does not expose.

use tch::{Kind, Tensor};

use crate::host::{distinct, f32s, f32s_mut, is_host};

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

    /// One step on `param` (flat, no grad) with gradient `grad` (same shape): on the CPU one
    /// pass over the four vectors, elsewhere [`Adam::step_kernels`].
    ///
    /// The CPU pass is torch's single-tensor Adam element by element (`m = lerp(m, g, 1 -
    /// beta1)`, `v = beta2 v + (1 - beta2) g^2`, `p -= step_size m / (sqrt(v) / sqrt(bc2) +
    /// eps)`, in f32 as torch's CPU kernels do): one read and one write of each vector instead
    /// of eight kernels.
    pub fn step(&mut self, param: &Tensor, grad: &Tensor) {
        if !self.on_host(param, grad) {
            return self.step_kernels(param, grad);
        }
        let (step_size, bc2_sqrt) = self.advance();
        let (w, b2, eps) = ((1.0 - self.beta1) as f32, self.beta2 as f32, self.eps as f32);
        let (one_minus_b2, step_size, bc2_sqrt) = ((1.0 - self.beta2) as f32, step_size as f32, bc2_sqrt as f32);
        // SAFETY: `on_host` checked that the four tensors are contiguous f32 CPU tensors of the
        // same size with distinct memory; nothing else touches them during the loop.
        let (p, g, m, v) =
            unsafe { (f32s_mut(param), f32s(grad), f32s_mut(&self.exp_avg), f32s_mut(&self.exp_avg_sq)) };
        adam_loop(p, g, m, v, [w, b2, one_minus_b2, step_size, bc2_sqrt, eps]);
    }

    /// Whether the step can run as one host loop: parameters, gradient and moments contiguous f32
    /// CPU tensors of one size that share no memory.
    pub fn on_host(&self, param: &Tensor, grad: &Tensor) -> bool {
        let all = [param, grad, &self.exp_avg, &self.exp_avg_sq];
        all.iter().all(|t| is_host(t, Kind::Float) && t.numel() == param.numel()) && distinct(&all)
    }

    /// The step's scalars: the step size `lr / bc1` and `sqrt(bc2)`.
    fn advance(&mut self) -> (f64, f64) {
        self.step += 1;
        let bias_correction1 = 1.0 - self.beta1.powi(self.step as i32);
        let bias_correction2_sqrt = (1.0 - self.beta2.powi(self.step as i32)).sqrt();
        (self.lr / bias_correction1, bias_correction2_sqrt)
    }

    /// The step in libtorch kernels (any device): torch's formula with the scalar factors folded
    /// so that the whole step is eight in-place kernels on the flat tensor (the same value up to
    /// float rounding).
    pub fn step_kernels(&mut self, param: &Tensor, grad: &Tensor) {
        tch::no_grad(|| {
            let (step_size, bias_correction2_sqrt) = self.advance();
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

/// The host step's loop, `c` = [1 - beta1, beta2, 1 - beta2, step size, sqrt(bc2), eps]. With
/// AVX2 where the CPU has it (8 lanes instead of SSE2's 4): the same IEEE operations per element
/// either way (no fused multiply-add), so the same bits on every x86-64 machine.
fn adam_loop(p: &mut [f32], g: &[f32], m: &mut [f32], v: &mut [f32], c: [f32; 6]) {
    #[cfg(target_arch = "x86_64")]
    if std::arch::is_x86_feature_detected!("avx2") {
        // SAFETY: the CPU has AVX2 (checked just above).
        return unsafe { adam_loop_avx2(p, g, m, v, c) };
    }
    adam_body(p, g, m, v, c);
}

#[cfg(target_arch = "x86_64")]
#[target_feature(enable = "avx2")]
unsafe fn adam_loop_avx2(p: &mut [f32], g: &[f32], m: &mut [f32], v: &mut [f32], c: [f32; 6]) {
    adam_body(p, g, m, v, c);
}

#[inline(always)]
fn adam_body(p: &mut [f32], g: &[f32], m: &mut [f32], v: &mut [f32], c: [f32; 6]) {
    let [w, b2, one_minus_b2, step_size, bc2_sqrt, eps] = c;
    let n = p.len();
    let (g, m, v) = (&g[..n], &mut m[..n], &mut v[..n]);
    for i in 0..n {
        let gi = g[i];
        let mi = m[i] + w * (gi - m[i]);
        // In torch's order: mul_(beta2), then addcmul_ (value * g) * g, then addcdiv_
        // (value * m) / denom.
        let vi = v[i] * b2 + one_minus_b2 * gi * gi;
        m[i] = mi;
        v[i] = vi;
        p[i] -= step_size * mi / (vi.sqrt() / bc2_sqrt + eps);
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

    /// The one-loop CPU step and the kernel step agree to float rounding over many steps, with
    /// gradients of very different scales (and zeros), and the moments too.
    #[test]
    fn the_host_loop_equals_the_kernel_step() {
        tch::manual_seed(3);
        let n = 10_010;
        let init = Tensor::randn([n], (Kind::Float, tch::Device::Cpu));
        let (a, b) = (init.copy(), init.copy());
        let (mut host, mut kernels) = (Adam::new(&a, 3e-4), Adam::new(&b, 3e-4));
        for t in 0..50 {
            let scale = 10f64.powi(t % 7 - 3);
            let g = Tensor::randn([n], (Kind::Float, tch::Device::Cpu)) * scale;
            let g = g.where_self(&Tensor::rand([n], (Kind::Float, tch::Device::Cpu)).gt(0.1), &g.zeros_like());
            assert!(host.on_host(&a, &g));
            host.step(&a, &g);
            kernels.step_kernels(&b, &g);
        }
        assert_eq!(host.step, 50);
        for (x, y, what) in
            [(&a, &b, "param"), (&host.exp_avg, &kernels.exp_avg, "m"), (&host.exp_avg_sq, &kernels.exp_avg_sq, "v")]
        {
            let diff = f64::try_from((x - y).abs().max()).unwrap();
            let size = f64::try_from(y.abs().max()).unwrap();
            assert!(diff <= 1e-5 * size, "{what}: max difference {diff} of {size}");
        }
        // A view of the parameters (another shape) or a bf16 gradient takes the kernel path.
        assert!(!host.on_host(&a.view([7, 1430]).tr(), &a));
        assert!(!host.on_host(&a, &a.to_kind(Kind::BFloat16)));
    }

    /// The AVX2 build of the loop gives the plain build's bits (no fused multiply-add, IEEE sqrt
    /// and division in every lane), so runs agree across x86-64 machines.
    #[test]
    fn the_loop_has_the_same_bits_with_and_without_avx2() {
        let n = 1003;
        let vals = |k: u32| {
            (0..n).map(|i| ((i as f32 + 0.5) * 0.37 * k as f32).sin() * 10f32.powi((i % 9) - 4)).collect::<Vec<f32>>()
        };
        let g = vals(1);
        let c = [0.1, 0.999, 0.001, 3e-4 / 0.1, 0.001f32.sqrt(), 1e-8];
        let (mut p1, mut m1, mut v1) = (vals(2), vals(3), vals(4).iter().map(|x| x.abs()).collect::<Vec<_>>());
        let (mut p2, mut m2, mut v2) = (p1.clone(), m1.clone(), v1.clone());
        adam_body(&mut p1, &g, &mut m1, &mut v1, c);
        adam_loop(&mut p2, &g, &mut m2, &mut v2, c);
        let bits = |x: &[f32]| x.iter().map(|v| v.to_bits()).collect::<Vec<_>>();
        assert_eq!((bits(&p1), bits(&m1), bits(&v1)), (bits(&p2), bits(&m2), bits(&v2)));
    }
}
