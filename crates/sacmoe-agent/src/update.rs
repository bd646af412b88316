//! One SAC gradient step, read top to bottom (SPEC §2; stable-baselines3's `SAC.train`).

use tch::{Kind, Tensor};

use crate::gaussian;
use crate::sac::{normal, Sac};
use sacmoe_core::replay::Batch;
use sacmoe_core::seed::Rng;

/// The losses of one step, kept as tensors so that reading them (a device sync) happens only
/// when a log row is written.
pub struct UpdateStats {
    pub actor_loss: Tensor,
    pub critic_loss: Tensor,
    pub ent_coef: f64,
    pub ent_coef_loss: Tensor,
}

impl UpdateStats {
    /// `(actor_loss, critic_loss, ent_coef, ent_coef_loss)`.
    pub fn values(&self) -> (f64, f64, f64, f64) {
        (self.actor_loss.double_value(&[]), self.critic_loss.double_value(&[]), self.ent_coef, self.ent_coef_loss.double_value(&[]))
    }
}

/// The minibatch on the agent's device.
pub struct DeviceBatch {
    pub obs: Tensor,
    pub actions: Tensor,
    pub rewards: Tensor,
    pub next_obs: Tensor,
    pub terminated: Tensor,
}

impl DeviceBatch {
    pub fn new(b: &Batch, obs_dim: usize, act_dim: usize, device: tch::Device) -> Self {
        let t = |v: &[f32], cols: usize| Tensor::from_slice(v).view([-1, cols as i64]).to_device(device);
        Self {
            obs: t(&b.obs, obs_dim),
            actions: t(&b.actions, act_dim),
            rewards: t(&b.rewards, 1),
            next_obs: t(&b.next_obs, obs_dim),
            terminated: t(&b.terminated, 1),
        }
    }
}

impl Sac {
    /// One gradient step on `batch`, with reparameterisation noise from `noise`.
    pub fn update(&mut self, batch: &DeviceBatch, noise: &mut Rng) -> UpdateStats {
        let (bsz, adim) = (batch.obs.size()[0] as usize, self.act_dim);
        let eps_pi = normal(noise, bsz, adim, self.device);
        let eps_next = normal(noise, bsz, adim, self.device);

        // (1) Temperature. alpha for this step is the value before its update (SB3).
        let (mean, log_std) = self.actor.forward(&batch.obs);
        let (a_pi, log_pi) = gaussian::sample(&mean, &log_std, &eps_pi);
        let log_alpha = self.log_alpha.params()[0].shallow_clone();
        let alpha = log_alpha.detach().exp();
        let ent_coef = alpha.double_value(&[0]);
        let ent_coef_loss = -(&log_alpha * (log_pi.detach() + self.target_entropy)).mean(Kind::Float);
        let g = Tensor::run_backward(&[&ent_coef_loss], &[&log_alpha], false, false);
        self.alpha_opt.step(self.log_alpha.flat(), &g[0].reshape([-1]));

        // (2) Target: y = r + gamma (1 - terminated) (min_j Q'_j(s', a') - alpha log pi(a'|s')).
        // Bootstrap on truncation, not on termination: the buffer's mask is `terminated` only.
        let target = tch::no_grad(|| {
            let (m2, ls2) = self.actor.forward(&batch.next_obs);
            let (a2, log_pi2) = gaussian::sample(&m2, &ls2, &eps_next);
            let (q1t, q2t) = self.critic.forward_with(&self.critic_target, &batch.next_obs, &a2);
            let next_q = q1t.minimum(&q2t) - &alpha * log_pi2;
            &batch.rewards + (1.0 - &batch.terminated) * self.cfg.gamma * next_q
        });

        // (3) Critics: 0.5 * sum_j MSE(Q_j(s, a), y).
        let (q1, q2) = self.critic.forward(&batch.obs, &batch.actions);
        let critic_loss = 0.5
            * (q1.mse_loss(&target, tch::Reduction::Mean) + q2.mse_loss(&target, tch::Reduction::Mean));
        let grads = Tensor::run_backward(&[&critic_loss], self.critic.params.params(), false, false);
        self.critic_opt.step(self.critic.params.flat(), &self.critic.params.flatten_grads(&grads));

        // (4) Actor: mean(alpha log pi - min_j Q_j(s, a_pi)), through the just-updated critics.
        // Gradients are taken for the actor's parameters only (SB3 also fills the critics'
        // gradients here and discards them: the same result with less work).
        let (q1p, q2p) = self.critic.forward(&batch.obs, &a_pi);
        let actor_loss = (&alpha * &log_pi - q1p.minimum(&q2p)).mean(Kind::Float);
        let grads = Tensor::run_backward(&[&actor_loss], self.actor.params.params(), false, false);
        self.actor_opt.step(self.actor.params.flat(), &self.actor.params.flatten_grads(&grads));

        // (5) Polyak: target <- (1 - tau) target + tau online (SB3's polyak_update).
        self.polyak(self.cfg.tau);
        self.n_updates += 1;
        UpdateStats { actor_loss: actor_loss.detach(), critic_loss: critic_loss.detach(), ent_coef, ent_coef_loss: ent_coef_loss.detach() }
    }

    pub fn polyak(&self, tau: f64) {
        tch::no_grad(|| {
            let mut t = self.critic_target.flat().shallow_clone();
            let _ = t.g_mul_scalar_(1.0 - tau);
            let _ = t.g_add_(&(self.critic.params.flat() * tau));
        });
    }
}
