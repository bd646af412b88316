//! One SAC gradient step, read top to bottom (design §2; stable-baselines3's `SAC.train`). The
//! losses are separate functions so that tests can check their gradients numerically.

use std::time::Instant;

use tch::{Kind, Tensor};

use crate::gaussian;
use crate::moe::{routing_stats, MoePass, Routing};
use crate::nets::ActorPass;
use crate::policy::Policy;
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
    /// MoE only: the load loss (unweighted) and the routing of the actor-loss forward pass.
    pub moe: Option<(Tensor, RoutingSnapshot)>,
    /// With `moe.router_mode_loss`: the mode loss (unweighted) of that forward pass.
    pub mode_loss: Option<Tensor>,
    /// Set by the trainer at log rows ([`Sac::router_health`]).
    pub health: Option<RouterHealth>,
}

/// The detached parts of a routing that the logs need.
pub struct RoutingSnapshot {
    pub mask: Tensor,
    pub noisy: Tensor,
}

/// Logged numbers of one update.
#[derive(Debug, Clone, PartialEq, serde::Serialize, serde::Deserialize)]
pub struct UpdateValues {
    pub actor_loss: f64,
    pub critic_loss: f64,
    pub ent_coef: f64,
    pub ent_coef_loss: f64,
    /// MoE only: (load loss, fraction of token slots per expert, mean gate entropy).
    pub moe: Option<(f64, Vec<f64>, f64)>,
    /// MoE only, at log rows: the router's health ([`Sac::router_health`]).
    #[serde(default)]
    pub health: Option<RouterHealth>,
    /// With `moe.router_mode_loss`: the mode loss (unweighted).
    #[serde(default)]
    pub mode_loss: Option<f64>,
}

/// How a router is doing, measured on one minibatch ([`Sac::router_health`]): whether its
/// decisions are firm against the routing noise, what drives its gradient, and whether the
/// experts differ at all. A router that never leaves its initialisation has margins near 0 and
/// experts that stay alike; one that learns and is flattened by the load loss has a load
/// gradient as large as the actor's.
#[derive(Debug, Clone, PartialEq, serde::Serialize, serde::Deserialize)]
pub struct RouterHealth {
    /// Mean over tokens of the k-th minus the (k+1)-th clean logit, in units of the routing
    /// noise's std 1/E (NaN with k = E).
    pub margin: f64,
    /// The fraction of tokens whose margin is under one noise std.
    pub within_noise: f64,
    /// The norm of the router's gradient (weight and bias) from the actor loss alone (the
    /// entropy and Q terms), and from `lambda_load * L_load` alone.
    pub grad_actor: f64,
    pub grad_load: f64,
    /// [`MoeActor::expert_spread`] on the minibatch's tokens.
    ///
    /// [`MoeActor::expert_spread`]: crate::moe::MoeActor::expert_spread
    pub expert_spread: f64,
}

impl UpdateStats {
    pub fn values(&self) -> UpdateValues {
        UpdateValues {
            actor_loss: self.actor_loss.double_value(&[]),
            critic_loss: self.critic_loss.double_value(&[]),
            ent_coef: self.ent_coef,
            ent_coef_loss: self.ent_coef_loss.double_value(&[]),
            moe: self.moe.as_ref().map(|(l, r)| {
                let (fracs, entropy) = routing_stats(&r.mask, &r.noisy);
                (l.double_value(&[]), fracs, entropy)
            }),
            health: self.health.clone(),
            mode_loss: self.mode_loss.as_ref().map(|l| l.double_value(&[])),
        }
    }
}

/// The phases of one update, in order.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Phase {
    /// Drawing the reparameterisation (and routing) noise on the host and uploading it.
    Noise,
    /// The actor on `s`: `a_pi`, `log pi`, the routing.
    ActorForward,
    /// The temperature's loss, gradient and Adam step.
    Temperature,
    /// The actor on `s'` and the target critics, without gradient.
    TdTarget,
    /// The critics on `(s, a)`, their loss and its backward pass.
    CriticLoss,
    CriticAdam,
    /// The critics on `(s, a_pi)`, the actor loss and its backward pass through both nets.
    ActorLoss,
    ActorAdam,
    Polyak,
}

impl Phase {
    pub const ALL: [Phase; 9] = [
        Phase::Noise,
        Phase::ActorForward,
        Phase::Temperature,
        Phase::TdTarget,
        Phase::CriticLoss,
        Phase::CriticAdam,
        Phase::ActorLoss,
        Phase::ActorAdam,
        Phase::Polyak,
    ];

    pub fn name(self) -> &'static str {
        match self {
            Phase::Noise => "noise",
            Phase::ActorForward => "actor forward",
            Phase::Temperature => "temperature",
            Phase::TdTarget => "TD target",
            Phase::CriticLoss => "critic loss + backward",
            Phase::CriticAdam => "critic Adam",
            Phase::ActorLoss => "actor loss + backward",
            Phase::ActorAdam => "actor Adam",
            Phase::Polyak => "Polyak",
        }
    }
}

/// Seconds spent in each [`Phase`], summed over the updates timed.
#[derive(Debug, Clone, Default)]
pub struct PhaseTimes(pub [f64; 9]);

/// The minibatch on the agent's device: `obs [B, o]`, `actions [B, a]`, `rewards`,
/// `terminated [B, 1]`, `next_obs [B, o]`; with `moe.router_mode_loss`, each transition's
/// target expert from its true mode `[B]` (int64).
pub struct DeviceBatch {
    pub obs: Tensor,
    pub actions: Tensor,
    pub rewards: Tensor,
    pub next_obs: Tensor,
    pub terminated: Tensor,
    pub mode_experts: Option<Tensor>,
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
            mode_experts: sac.actor.mode_loss().map(|m| {
                let experts: Vec<i64> = b
                    .modes
                    .iter()
                    .map(|mode| {
                        let mode =
                            mode.expect("the trainer stores a mode with every transition (moe.router_mode_loss)");
                        m.cfg.mode_expert(f64::from(mode)) as i64
                    })
                    .collect();
                Tensor::from_slice(&experts).to_device(sac.device)
            }),
        }
    }
}

/// An update's draw of `a_pi ~ pi(.|s)` ([`Sac::actor_sample`]).
pub struct ActorSample {
    pub a: Tensor,
    pub log_pi: Tensor,
    pub routing: Option<Routing>,
    /// What the hand-written backward needs (else autograd's graph is kept).
    kept: Option<Kept>,
}

struct Kept {
    pass: Pass,
    log_std: Tensor,
    eps: Tensor,
}

enum Pass {
    Mlp(ActorPass),
    Moe(MoePass),
}

/// The noise of one step: reparameterisation noise for the actions at `s` and at `s'`, and
/// (MoE with routing noise) standard-normal routing noise for both forward passes.
pub struct StepNoise {
    pub pi: Tensor,
    pub next: Tensor,
    pub route_pi: Option<Tensor>,
    pub route_next: Option<Tensor>,
}

impl Sac {
    pub fn draw_noise(&self, batch: usize, rng: &mut Rng) -> StepNoise {
        let pi = normal(rng, batch, self.act_dim, self.device, self.kind);
        let next = normal(rng, batch, self.act_dim, self.device, self.kind);
        let shape = self.actor.routing_noise_shape(batch);
        let route_pi = shape.map(|(r, c)| normal(rng, r, c, self.device, self.kind));
        let route_next = shape.map(|(r, c)| normal(rng, r, c, self.device, self.kind));
        StepNoise { pi, next, route_pi, route_next }
    }

    /// `a_pi ~ pi(.|s)` and its log-prob `[B, 1]`, differentiable in the actor's parameters,
    /// and the routing (MoE). `routing_noise` is given inside gradient updates only.
    pub fn sample_actions(
        &self,
        obs: &Tensor,
        eps: &Tensor,
        routing_noise: Option<&Tensor>,
    ) -> (Tensor, Tensor, Option<Routing>) {
        let out = self.actor.forward(obs, routing_noise);
        let (a, log_pi) = gaussian::sample(&out.mean, &out.log_std, eps);
        (a, log_pi, out.routing)
    }

    /// The update's draw of `a_pi ~ pi(.|s)` and its log-prob without autograd's graph,
    /// keeping what the hand-written backward of [`Sac::actor_loss_and_grad`] needs; for the
    /// MoE actor with the dense dispatch through autograd ([`Sac::sample_actions`]).
    pub fn actor_sample(&self, obs: &Tensor, eps: &Tensor, routing_noise: Option<&Tensor>) -> ActorSample {
        let kept =
            |pass: Pass, log_std: &Tensor| Kept { pass, log_std: log_std.shallow_clone(), eps: eps.shallow_clone() };
        match &self.actor {
            Policy::Mlp(actor) => {
                let (mean, log_std, pass) = actor.forward_kept(obs);
                let (a, log_pi) = tch::no_grad(|| gaussian::sample(&mean, &log_std, eps));
                ActorSample { a, log_pi, routing: None, kept: Some(kept(Pass::Mlp(pass), &log_std)) }
            }
            Policy::Moe(m) => match m.forward_kept(obs, routing_noise) {
                Some((out, pass)) => {
                    let (a, log_pi) = tch::no_grad(|| gaussian::sample(&out.mean, &out.log_std, eps));
                    let kept = Some(kept(Pass::Moe(pass), &out.log_std));
                    ActorSample { a, log_pi, routing: Some(out.routing), kept }
                }
                None => {
                    let (a, log_pi, routing) = self.sample_actions(obs, eps, routing_noise);
                    ActorSample { a, log_pi, routing, kept: None }
                }
            },
        }
    }

    /// `-mean(log_alpha * (log_pi + target_entropy).detach())`.
    pub fn alpha_loss(&self, log_pi: &Tensor) -> Tensor {
        let log_alpha = &self.log_alpha.params()[0];
        -(log_alpha * (log_pi.detach() + self.target_entropy)).mean(self.kind)
    }

    /// The gradient of [`Sac::alpha_loss`] with respect to `log_alpha`, `-mean(log_pi +
    /// target_entropy)`, as a flat one-element tensor: computed directly (the update's
    /// temperature step), not through autograd's graph.
    pub fn alpha_grad(&self, log_pi: &Tensor) -> Tensor {
        tch::no_grad(|| -(log_pi.detach() + self.target_entropy).mean(self.kind).reshape([1]))
    }

    /// `y = r + gamma (1 - terminated) (min_j Q'_j(s', a') - alpha log pi(a'|s'))`, no gradient.
    /// Bootstrap on truncation, not on termination: the buffer's mask is `terminated` only.
    pub fn td_target(&self, batch: &DeviceBatch, noise: &StepNoise, alpha: &Tensor) -> Tensor {
        tch::no_grad(|| {
            let (a2, log_pi2, _) = self.sample_actions(&batch.next_obs, &noise.next, noise.route_next.as_ref());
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

    /// `mean(alpha log pi(a_pi|s) - min_j Q_j(s, a_pi)) + lambda_load L_load (+
    /// router_mode_loss L_mode)`, the MoE's terms from this same forward pass's routing on
    /// `batch.obs`. Returns the loss and the unweighted load loss.
    pub fn actor_loss(
        &self,
        batch: &DeviceBatch,
        a_pi: &Tensor,
        log_pi: &Tensor,
        alpha: &Tensor,
        routing: Option<&Routing>,
    ) -> (Tensor, Option<Tensor>) {
        let (q1p, q2p) = self.critic.forward(&batch.obs, a_pi);
        let mut loss = (alpha * log_pi - q1p.minimum(&q2p)).mean(self.kind);
        if let (Some(m), Some(r), Some(c)) = (self.actor.mode_loss(), routing, &batch.mode_experts) {
            loss += m.mode_loss(r, c) * m.cfg.router_mode_loss;
        }
        match self.actor.weighted_load_loss(routing) {
            Some((weighted, raw)) => (loss + weighted, Some(raw)),
            None => (loss, None),
        }
    }

    /// [`Sac::actor_loss`] (its value, detached, and the unweighted load loss) for the draw
    /// `s` from [`Sac::actor_sample`], and its gradient in the actor's parameters, flat in
    /// their layout. The critics' part of the backward pass is written out
    /// ([`TwinCritic::min_q_and_action_grad`]); SB3's MLP actor's too (the squashed Gaussian,
    /// the clamp, the MLP: [`gaussian::sample_backward`], [`Actor::backward`]). The MoE actor
    /// keeps autograd, on the surrogate `mean(alpha log_pi) - sum(a_pi * g) / B + lambda_load
    /// L_load` with `g = d min_j Q_j / d a` held fixed, whose gradient in the actor's
    /// parameters is the actor loss's. Tested against autograd on [`Sac::actor_loss`].
    ///
    /// [`TwinCritic::min_q_and_action_grad`]: crate::nets::TwinCritic::min_q_and_action_grad
    /// [`Actor::backward`]: crate::nets::Actor::backward
    pub fn actor_loss_and_grad(
        &self,
        batch: &DeviceBatch,
        s: &ActorSample,
        alpha: &Tensor,
    ) -> (Tensor, Option<Tensor>, Tensor) {
        let (min_q, dq_da) = self.critic.min_q_and_action_grad(&batch.obs, &s.a.detach());
        let bsz = s.a.size()[0] as f64;
        let loss = tch::no_grad(|| (alpha * s.log_pi.detach()).mean(self.kind) - min_q.mean(self.kind));
        if let Some(k) = &s.kept {
            let (d_mean, d_log_std) = tch::no_grad(|| {
                let g_a = &dq_da * (-1.0 / bsz);
                let g_log_pi = alpha / bsz;
                gaussian::sample_backward(&k.log_std, &k.eps, &s.a, &g_a, &g_log_pi)
            });
            match (&k.pass, &self.actor, s.routing.as_ref()) {
                (Pass::Mlp(pass), Policy::Mlp(actor), _) => {
                    return (loss, None, actor.backward(pass, &d_mean, &d_log_std))
                }
                (Pass::Moe(pass), Policy::Moe(m), Some(r)) => {
                    let lambda = m.cfg.lambda_load;
                    let (raw, mut d_logits) = tch::no_grad(|| m.load_loss_and_logit_grad(r, lambda));
                    let mut loss = tch::no_grad(|| &loss + &raw * lambda);
                    if let (Some(c), true) = (&batch.mode_experts, m.cfg.router_mode_loss > 0.0) {
                        let weight = m.cfg.router_mode_loss;
                        let (mode, d_mode) = tch::no_grad(|| m.mode_loss_and_logit_grad(r, c, weight));
                        loss = tch::no_grad(|| &loss + mode * weight);
                        d_logits = Some(match d_logits {
                            Some(d) => d + d_mode,
                            None => d_mode,
                        });
                    }
                    return (loss, Some(raw), m.backward(pass, r, &d_mean, &d_log_std, d_logits.as_ref()));
                }
                _ => unreachable!("a kept pass is the actor's own"),
            }
        }
        let entropy = (alpha * &s.log_pi).mean(self.kind);
        let mut surrogate = entropy - (&s.a * dq_da).sum(self.kind) / bsz;
        let mut loss = loss;
        let load = self.actor.weighted_load_loss(s.routing.as_ref()).map(|(weighted, raw)| {
            surrogate = &surrogate + &weighted;
            loss = &loss + weighted.detach();
            raw
        });
        if let (Some(m), Some(r), Some(c)) = (self.actor.mode_loss(), s.routing.as_ref(), &batch.mode_experts) {
            let weighted = m.mode_loss(r, c) * m.cfg.router_mode_loss;
            surrogate = &surrogate + &weighted;
            loss = &loss + weighted.detach();
        }
        let params = self.actor.params();
        let grads = Tensor::run_backward(&[&surrogate], &params.grad_inputs(), false, false);
        (loss, load, params.flatten_grads(&grads))
    }

    /// One gradient step on `batch`, with reparameterisation noise from `noise`.
    pub fn update(&mut self, batch: &DeviceBatch, noise: &mut Rng) -> UpdateStats {
        self.update_timed(batch, noise, &mut PhaseTimes::default())
    }

    /// [`Sac::update`], adding the wall time of each phase to `times` (for `bench --breakdown`;
    /// on a GPU the phases overlap unless the device is synchronised, so read them on the CPU).
    pub fn update_timed(&mut self, batch: &DeviceBatch, noise: &mut Rng, times: &mut PhaseTimes) -> UpdateStats {
        let mut clock = Instant::now();
        let mut lap = |phase: Phase| {
            let now = Instant::now();
            times.0[phase as usize] += (now - clock).as_secs_f64();
            clock = now;
        };
        let eps = self.draw_noise(batch.obs.size()[0] as usize, noise);
        lap(Phase::Noise);

        // (1) Temperature. alpha for this step is the value before its update (SB3).
        let sample = self.actor_sample(&batch.obs, &eps.pi, eps.route_pi.as_ref());
        let log_pi = &sample.log_pi;
        lap(Phase::ActorForward);
        let alpha = self.log_alpha.params()[0].detach().exp();
        let ent_coef = alpha.double_value(&[0]);
        let ent_coef_loss = tch::no_grad(|| self.alpha_loss(log_pi));
        self.alpha_opt.step(self.log_alpha.flat(), &self.alpha_grad(log_pi));
        lap(Phase::Temperature);

        // (2) The TD target, from the target critics and the current actor.
        let target = self.td_target(batch, &eps, &alpha);
        lap(Phase::TdTarget);

        // (3) Critics.
        let (critic_loss, grads) = self.critic.loss_and_grad(&batch.obs, &batch.actions, &target);
        lap(Phase::CriticLoss);
        self.critic_opt.step(self.critic.params.flat(), &grads);
        self.critic.params.refresh();
        lap(Phase::CriticAdam);

        // (4) Actor, through the just-updated critics. Gradients are taken for the actor's
        // parameters only (SB3 also fills the critics' gradients here and discards them), with
        // the backward pass written out except through the MoE actor.
        // MoE: plus lambda_load * L_load from this forward pass (not from the target's).
        let (actor_loss, load_loss, grads) = self.actor_loss_and_grad(batch, &sample, &alpha);
        let mode_loss = match (self.actor.mode_loss(), sample.routing.as_ref(), &batch.mode_experts) {
            (Some(m), Some(r), Some(c)) => Some(tch::no_grad(|| m.mode_loss(r, c))),
            _ => None,
        };
        lap(Phase::ActorLoss);
        let params = self.actor.params();
        self.actor_opt.step(params.flat(), &grads);
        params.refresh();
        lap(Phase::ActorAdam);

        // (5) Polyak: target <- (1 - tau) target + tau online (SB3's polyak_update).
        self.polyak(self.cfg.tau);
        lap(Phase::Polyak);
        self.n_updates += 1;
        UpdateStats {
            actor_loss: actor_loss.detach(),
            critic_loss: critic_loss.detach(),
            ent_coef,
            ent_coef_loss: ent_coef_loss.detach(),
            moe: load_loss
                .zip(sample.routing)
                .map(|(l, r)| (l.detach(), RoutingSnapshot { mask: r.mask.detach(), noisy: r.noisy.detach() })),
            mode_loss,
            health: None,
        }
    }

    /// The router's health on `batch` ([`RouterHealth`]; None for an MLP actor): one more
    /// forward pass of the actor as the update makes it (routing noise from `rng` when the
    /// config routes with noise), its actor loss and load loss differentiated separately, in
    /// the router's parameters only. Changes nothing: no parameter, no optimiser state, no
    /// stream of the run (the trainer passes a stream of its own).
    pub fn router_health(&self, batch: &DeviceBatch, rng: &mut Rng) -> Option<RouterHealth> {
        let Policy::Moe(m) = &self.actor else { return None };
        let bsz = batch.obs.size()[0];
        let noise = self.draw_noise(bsz as usize, rng);
        let h = m.tokens(&batch.obs);
        let spread = m.expert_spread(&h.detach());
        let out = m.forward(&batch.obs, noise.route_pi.as_ref());
        let (a, log_pi) = gaussian::sample(&out.mean, &out.log_std, &noise.pi);
        let alpha = self.log_alpha.params()[0].detach().exp();
        let (_, dq_da) = self.critic.min_q_and_action_grad(&batch.obs, &a.detach());
        let surrogate = (&alpha * &log_pi).mean(self.kind) - (&a * dq_da).sum(self.kind) / bsz as f64;
        let load = m.load_loss(&out.routing) * m.cfg.lambda_load;
        let router = m.router_params();
        let norm = |loss: &Tensor, keep: bool| -> f64 {
            let grads = Tensor::run_backward(&[loss], &router, keep, false);
            grads
                .iter()
                .filter(|g| g.defined())
                .map(|g| g.square().sum(Kind::Double).double_value(&[]))
                .sum::<f64>()
                .sqrt()
        };
        let grad_actor = norm(&surrogate, true);
        let grad_load = if m.cfg.lambda_load == 0.0 { 0.0 } else { norm(&load, false) };
        let margins = crate::moe::logit_margins(&out.routing.logits, m.cfg.top_k);
        let n = margins.len() as f64;
        let (margin, within_noise) = if margins.is_empty() {
            (f64::NAN, f64::NAN)
        } else {
            (margins.iter().sum::<f64>() / n, margins.iter().filter(|&&g| g < 1.0).count() as f64 / n)
        };
        Some(RouterHealth { margin, within_noise, grad_actor, grad_load, expert_spread: spread })
    }

    pub fn polyak(&self, tau: f64) {
        let (target, online) = (self.critic_target.flat(), self.critic.params.flat());
        // On the CPU one pass with the kernels' bits; elsewhere two kernels.
        if !crate::host::polyak(target, online, tau) {
            tch::no_grad(|| {
                let mut t = target.shallow_clone();
                let _ = t.g_mul_scalar_(1.0 - tau);
                let _ = t.g_add_(&(online * tau));
            });
        }
        self.critic_target.refresh();
    }
}
