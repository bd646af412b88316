//! The actor of a SAC agent: SB3's MLP actor or the MoE actor; both give the mean and log_std
//! of the pre-squash Gaussian, the MoE actor also its routing.

use tch::Tensor;

use crate::moe::{MoeActor, Routing};
use crate::nets::Actor;
use crate::params::ParamStore;

pub enum Policy {
    Mlp(Actor),
    Moe(MoeActor),
}

pub struct PolicyOut {
    pub mean: Tensor,
    pub log_std: Tensor,
    pub routing: Option<Routing>,
}

impl Policy {
    pub fn params(&self) -> &ParamStore {
        match self {
            Policy::Mlp(a) => &a.params,
            Policy::Moe(m) => &m.params,
        }
    }

    pub fn params_mut(&mut self) -> &mut ParamStore {
        match self {
            Policy::Mlp(a) => &mut a.params,
            Policy::Moe(m) => &mut m.params,
        }
    }

    /// The same policy over [`ParamStore::wide_view`] of its parameters: the products in the
    /// parameters' own kind (f32) whatever the update's compute kind.
    pub fn wide_view(&self) -> Policy {
        match self {
            Policy::Mlp(a) => Policy::Mlp(a.with_params(a.params.wide_view())),
            Policy::Moe(m) => Policy::Moe(m.with_params(m.params.wide_view())),
        }
    }

    /// `obs [B, o]`; `routing_noise [B T, E]` (standard normal) only inside gradient updates.
    pub fn forward(&self, obs: &Tensor, routing_noise: Option<&Tensor>) -> PolicyOut {
        match self {
            Policy::Mlp(a) => {
                let (mean, log_std) = a.forward(obs);
                PolicyOut { mean, log_std, routing: None }
            }
            Policy::Moe(m) => {
                let out = m.forward(obs, routing_noise);
                PolicyOut { mean: out.mean, log_std: out.log_std, routing: Some(out.routing) }
            }
        }
    }

    /// The shape `(B T, E)` of the routing noise an update needs at batch size `b`, if any.
    pub fn routing_noise_shape(&self, b: usize) -> Option<(usize, usize)> {
        match self {
            Policy::Moe(m) if m.cfg.routing_noise => Some((b * m.cfg.tokens, m.cfg.experts)),
            _ => None,
        }
    }

    /// The MoE actor when its router's mode loss is on (`moe.router_mode_loss > 0`).
    pub fn mode_loss(&self) -> Option<&MoeActor> {
        match self {
            Policy::Moe(m) if m.cfg.router_mode_loss > 0.0 => Some(m),
            _ => None,
        }
    }

    /// `lambda_load * L_load` of a routing, for the actor loss.
    pub fn weighted_load_loss(&self, routing: Option<&Routing>) -> Option<(Tensor, Tensor)> {
        match (self, routing) {
            (Policy::Moe(m), Some(r)) => {
                let l = m.load_loss(r);
                Some((&l * m.cfg.lambda_load, l))
            }
            _ => None,
        }
    }

    pub fn experts(&self) -> usize {
        match self {
            Policy::Mlp(_) => 0,
            Policy::Moe(m) => m.cfg.experts,
        }
    }

    /// Multiply-adds per sample of a forward pass as computed (the MoE's dense dispatch runs
    /// every expert).
    pub fn macs(&self) -> usize {
        match self {
            Policy::Mlp(a) => a.macs(),
            Policy::Moe(m) => m.macs(m.cfg.dispatch == sacmoe_core::config::Dispatch::Dense),
        }
    }
}
