//! One SAC gradient step, read top to bottom (SPEC §2; stable-baselines3's `SAC.train`). The
//! losses are separate functions so that tests can check their gradients numerically.

use tch::Tensor;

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
        (
            self.actor_loss.double_value(&[]),
            self.critic_loss.double_value(&[]),
            self.ent_coef,
            self.ent_coef_loss.double_value(&[]),
        )
    }
}

/// The minibatch on the agent's device: `obs [B, o]`, `actions [B, a]`, `rewards`,
/// `terminated [B, 1]`, `next_obs [B, o]`.
pub struct DeviceBatch {
    pub obs: Tensor,
    pub actions: Tensor,
    pub rewards: Tensor,
    pub next_obs: Tensor,
    pub terminated: Tensor,
}

impl DeviceBatch {
    pub fn new(b: &Batch, sac: &Sac) -> Self {
        let t = |v: &[f32], cols: usize| {
            Tensor::from_slice(v).view([-1, cols as i64]).to_kind(sac.kind).to_device(sac.device)
        };
        Self {
            obs: t(&b.obs, sac.obs_dim),
            actions: t(&b.actions, sac.act_dim),
            rewards: t(&b.rewards, 1),
            next_obs: t(&b.next_obs, sac.obs_dim),
            terminated: t(&b.terminated, 1),
        }
    }
}

/// The reparameterisation noise of one step: for the actions at `s` and at `s'`.
pub struct StepNoise {
    pub pi: Tensor,
    pub next: Tensor,
}

impl Sac {
    pub fn draw_noise(&self, batch: usize, rng: &mut Rng) -> StepNoise {
        StepNoise {
            pi: normal(rng, batch, self.act_dim, self.device, self.kind),
            next: normal(rng, batch, self.act_dim, self.device, self.kind),
        }
    }

    /// `a_pi ~ pi(.|s)` and its log-prob `[B, 1]`, differentiable in the actor's parameters.
    pub fn sample_actions(&self, obs: &Tensor, eps: &Tensor) -> (Tensor, Tensor) {
        let (mean, log_std) = self.actor.forward(obs);
        gaussian::sample(&mean, &log_std, eps)
    }

    /// `-mean(log_alpha * (log_pi + target_entropy).detach())`.
    pub fn alpha_loss(&self, log_pi: &Tensor) -> Tensor {
        let log_alpha = &self.log_alpha.params()[0];
        -(log_alpha * (log_pi.detach() + self.target_entropy)).mean(self.kind)
    }

    /// `y = r + gamma (1 - terminated) (min_j Q'_j(s', a') - alpha log pi(a'|s'))`, no gradient.
    /// Bootstrap on truncation, not on termination: the buffer's mask is `terminated` only.
    pub fn td_target(&self, batch: &DeviceBatch, eps_next: &Tensor, alpha: &Tensor) -> Tensor {
        tch::no_grad(|| {
            let (a2, log_pi2) = self.sample_actions(&batch.next_obs, eps_next);
            let (q1t, q2t) = self.critic.forward_with(&self.critic_target, &batch.next_obs, &a2);
            let next_q = q1t.minimum(&q2t) - alpha * log_pi2;
            &batch.rewards + (1.0 - &batch.terminated) * self.cfg.gamma * next_q
        })
    }

    /// `0.5 * sum_j MSE(Q_j(s, a), y)`.
    pub fn critic_loss(&self, batch: &DeviceBatch, target: &Tensor) -> Tensor {
        let (q1, q2) = self.critic.forward(&batch.obs, &batch.actions);
        0.5 * (q1.mse_loss(target, tch::Reduction::Mean) + q2.mse_loss(target, tch::Reduction::Mean))
    }

    /// `mean(alpha log pi(a_pi|s) - min_j Q_j(s, a_pi))`.
    pub fn actor_loss(&self, obs: &Tensor, a_pi: &Tensor, log_pi: &Tensor, alpha: &Tensor) -> Tensor {
        let (q1p, q2p) = self.critic.forward(obs, a_pi);
        (alpha * log_pi - q1p.minimum(&q2p)).mean(self.kind)
    }

    /// One gradient step on `batch`, with reparameterisation noise from `noise`.
    pub fn update(&mut self, batch: &DeviceBatch, noise: &mut Rng) -> UpdateStats {
        let eps = self.draw_noise(batch.obs.size()[0] as usize, noise);

        // (1) Temperature. alpha for this step is the value before its update (SB3).
        let (a_pi, log_pi) = self.sample_actions(&batch.obs, &eps.pi);
        let alpha = self.log_alpha.params()[0].detach().exp();
        let ent_coef = alpha.double_value(&[0]);
        let ent_coef_loss = self.alpha_loss(&log_pi);
        let g = Tensor::run_backward(&[&ent_coef_loss], self.log_alpha.params(), false, false);
        self.alpha_opt.step(self.log_alpha.flat(), &g[0].reshape([-1]));

        // (2) The TD target, from the target critics and the current actor.
        let target = self.td_target(batch, &eps.next, &alpha);

        // (3) Critics.
        let critic_loss = self.critic_loss(batch, &target);
        let grads = Tensor::run_backward(&[&critic_loss], self.critic.params.params(), false, false);
        self.critic_opt.step(self.critic.params.flat(), &self.critic.params.flatten_grads(&grads));

        // (4) Actor, through the just-updated critics. Gradients are taken for the actor's
        // parameters only (SB3 also fills the critics' gradients here and discards them).
        let actor_loss = self.actor_loss(&batch.obs, &a_pi, &log_pi, &alpha);
        let grads = Tensor::run_backward(&[&actor_loss], self.actor.params.params(), false, false);
        self.actor_opt.step(self.actor.params.flat(), &self.actor.params.flatten_grads(&grads));

        // (5) Polyak: target <- (1 - tau) target + tau online (SB3's polyak_update).
        self.polyak(self.cfg.tau);
        self.n_updates += 1;
        UpdateStats {
            actor_loss: actor_loss.detach(),
            critic_loss: critic_loss.detach(),
            ent_coef,
            ent_coef_loss: ent_coef_loss.detach(),
        }
    }

    pub fn polyak(&self, tau: f64) {
        tch::no_grad(|| {
            let mut t = self.critic_target.flat().shallow_clone();
            let _ = t.g_mul_scalar_(1.0 - tau);
            let _ = t.g_add_(&(self.critic.params.flat() * tau));
        });
    }
}
