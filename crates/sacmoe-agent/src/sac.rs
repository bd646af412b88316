//! The SAC agent: actor, twin critic and its Polyak target, the entropy temperature, their
//! optimisers, and acting. The gradient step itself is in [`crate::update`].

use rand_distr::{Distribution, StandardNormal};
use tch::{Device, Kind, Tensor};

use crate::adam::Adam;
use crate::kernels::KernelPath;
use crate::moe::MoeActor;
use crate::nets::{Actor, TwinCritic};
use crate::params::{tensor_to_vec, ParamBuilder, ParamStore};
use crate::policy::Policy;
use sacmoe_core::config::{Algo, Precision, RawConfig, SacConfig};
use sacmoe_core::seed::Rng;

pub struct Sac {
    pub cfg: SacConfig,
    pub device: Device,
    /// Float for training; Double for gradient checks.
    pub kind: Kind,
    pub obs_dim: usize,
    pub act_dim: usize,
    pub actor: Policy,
    /// With bf16 products (`sac.precision = "bf16"`, or `auto` on a CPU with bf16 instructions):
    /// the actor over its f32 parameters ([`Policy::wide_view`]), which every action and routing
    /// read (rollouts, evaluation, analysis) while the update's products run in bf16 (design §2,
    /// "Number formats").
    acting: Option<Policy>,
    pub critic: TwinCritic,
    pub critic_target: ParamStore,
    /// `log_alpha`, one value.
    pub log_alpha: ParamStore,
    pub actor_opt: Adam,
    pub critic_opt: Adam,
    pub alpha_opt: Adam,
    pub target_entropy: f64,
    pub n_updates: u64,
}

/// Per-token routing of a batch: `experts[(b * tokens + t) * top_k + j]` is the j-th choice of
/// token t of observation b, `weights[...]` its weight (the k weights of a token sum to 1);
/// `logits[(b * tokens + t) * n_experts + e]` is the clean router logit of expert e for it,
/// `token_values[(b * tokens + t) * token_dim ..][..token_dim]` the token itself (the encoder's
/// output the router read, for probes).
#[derive(Debug, Clone, PartialEq, serde::Serialize)]
pub struct TokenRouting {
    pub batch: usize,
    pub tokens: usize,
    pub top_k: usize,
    pub n_experts: usize,
    pub experts: Vec<usize>,
    pub weights: Vec<f32>,
    pub logits: Vec<f32>,
    pub token_values: Vec<f32>,
}

/// Standard-normal noise `[rows, cols]` from a named host stream, uploaded to `device`. All
/// randomness of updates and rollouts comes from such streams, never from torch's generator.
pub fn normal(rng: &mut Rng, rows: usize, cols: usize, device: Device, kind: Kind) -> Tensor {
    let v: Vec<f32> = (0..rows * cols).map(|_| StandardNormal.sample(rng)).collect();
    Tensor::from_slice(&v).view([rows as i64, cols as i64]).to_kind(kind).to_device(device)
}

impl Sac {
    pub fn new(obs_dim: usize, act_dim: usize, cfg: &SacConfig, init_rng: &mut Rng, device: Device) -> Self {
        Self::with_kind(obs_dim, act_dim, cfg, init_rng, device, Kind::Float)
    }

    pub fn with_kind(
        obs_dim: usize,
        act_dim: usize,
        cfg: &SacConfig,
        init_rng: &mut Rng,
        device: Device,
        kind: Kind,
    ) -> Self {
        let log_std_range = (cfg.log_std_min, cfg.log_std_max);
        let actor = Policy::Mlp(Actor::new(obs_dim, act_dim, &cfg.actor_hidden, log_std_range, init_rng, device, kind));
        Self::with_policy(obs_dim, act_dim, cfg, actor, init_rng, device, kind)
    }

    /// The agent of a config: the MLP actor for `sac`, the MoE actor for `sac-moe`.
    pub fn from_config(obs_dim: usize, act_dim: usize, raw: &RawConfig, init_rng: &mut Rng, device: Device) -> Self {
        Self::from_config_with_kind(obs_dim, act_dim, raw, init_rng, device, Kind::Float)
    }

    pub fn from_config_with_kind(
        obs_dim: usize,
        act_dim: usize,
        raw: &RawConfig,
        init_rng: &mut Rng,
        device: Device,
        kind: Kind,
    ) -> Self {
        let cfg = &raw.sac;
        match raw.algo {
            Algo::Sac | Algo::SacUptrue | Algo::SacSm | Algo::SacSw => {
                Self::with_kind(obs_dim, act_dim, cfg, init_rng, device, kind)
            }
            Algo::SacMoe => {
                let range = (cfg.log_std_min, cfg.log_std_max);
                let actor = Policy::Moe(MoeActor::new(obs_dim, act_dim, &raw.moe, range, init_rng, device, kind));
                Self::with_policy(obs_dim, act_dim, cfg, actor, init_rng, device, kind)
            }
        }
    }

    fn with_policy(
        obs_dim: usize,
        act_dim: usize,
        cfg: &SacConfig,
        mut actor: Policy,
        init_rng: &mut Rng,
        device: Device,
        kind: Kind,
    ) -> Self {
        let mut critic = TwinCritic::new(obs_dim, act_dim, &cfg.critic_hidden, init_rng, device, kind);
        let bf16 = crate::device::resolve_precision(cfg.precision, device) == Precision::Bf16;
        if bf16 {
            actor.params_mut().set_compute(Kind::BFloat16);
            critic.params.set_compute(Kind::BFloat16);
        }
        let path = KernelPath::resolve(cfg.kernels, device);
        actor.params_mut().set_kernels(path);
        critic.params.set_kernels(path);
        let acting = bf16.then(|| actor.wide_view());
        let critic_target = critic.params.duplicate();
        let mut b = ParamBuilder::new();
        b.value("log_alpha", &[1], &[cfg.ent_coef_init.ln() as f32]);
        let log_alpha = b.build(device, kind);
        let lr = cfg.learning_rate;
        Self {
            actor_opt: Adam::new(actor.params().flat(), lr),
            critic_opt: Adam::new(critic.params.flat(), lr),
            alpha_opt: Adam::new(log_alpha.flat(), lr),
            target_entropy: cfg.target_entropy.unwrap_or(-(act_dim as f64)),
            cfg: cfg.clone(),
            device,
            kind,
            obs_dim,
            act_dim,
            actor,
            acting,
            critic,
            critic_target,
            log_alpha,
            n_updates: 0,
        }
    }

    /// The actor that acts: [`Sac::actor`] itself, or in bf16 the same parameters with f32
    /// products. An action is a batch-1 forward, where bf16 saves nothing, and its rounding
    /// moves the MoE actor's top-k cut: evaluated with bf16 products, SAC-MoE policies trained
    /// in f32 lost 0.53 m on Walker2d, while bf16-trained ones acting in f32 were level with the
    /// f32-trained (docs/results/speed, "bf16 parity").
    pub fn acting_policy(&self) -> &Policy {
        self.acting.as_ref().unwrap_or(&self.actor)
    }

    pub fn alpha(&self) -> f64 {
        f64::from(tensor_to_vec(self.log_alpha.flat())[0]).exp()
    }

    /// The action in `[-1, 1]^A` for one observation: `tanh(mean)` when `noise` is `None`
    /// (evaluation), else a sample with noise drawn from the given stream (rollouts).
    pub fn act(&self, obs: &[f32], noise: Option<&mut Rng>) -> Vec<f32> {
        let (mean, log_std) = tch::no_grad(|| {
            let x = Tensor::from_slice(obs).view([1, obs.len() as i64]).to_kind(self.kind).to_device(self.device);
            let out = self.acting_policy().forward(&x, None);
            (tensor_to_vec(&out.mean), tensor_to_vec(&out.log_std))
        });
        match noise {
            None => mean.iter().map(|m| m.tanh()).collect(),
            Some(rng) => mean
                .iter()
                .zip(&log_std)
                .map(|(&m, &ls)| {
                    let e: f32 = StandardNormal.sample(rng);
                    (m + ls.exp() * e).tanh()
                })
                .collect(),
        }
    }

    /// The clean routing of a batch of observations `[B, obs_dim]` (row-major), `None` for the
    /// MLP actor: for each observation and token, the chosen experts (best first) and their
    /// renormalised weights. The router analysis builds on this.
    pub fn routing(&self, obs: &[f32]) -> Option<TokenRouting> {
        let Policy::Moe(m) = self.acting_policy() else { return None };
        tch::no_grad(|| {
            let x = Tensor::from_slice(obs).view([-1, self.obs_dim as i64]).to_kind(self.kind).to_device(self.device);
            let h = m.tokens(&x);
            let r = m.route(&m.router_input(&x, &h), None);
            let (b, t, k) = (x.size()[0] as usize, m.cfg.tokens, m.cfg.top_k);
            let idx: Vec<i64> = Vec::try_from(r.topk.to_device(Device::Cpu).reshape([-1])).unwrap_or_default();
            let w = tensor_to_vec(&r.weights.gather(1, &r.topk, false));
            Some(TokenRouting {
                batch: b,
                tokens: t,
                top_k: k,
                n_experts: m.cfg.experts,
                experts: idx.into_iter().map(|e| e as usize).collect(),
                weights: w,
                logits: tensor_to_vec(&r.logits),
                token_values: tensor_to_vec(&h),
            })
        })
    }

    /// Deterministic actions for a batch `[B, obs_dim]` (row-major) -> `[B, act_dim]`.
    pub fn act_batch(&self, obs: &[f32]) -> Vec<f32> {
        tch::no_grad(|| {
            let x = Tensor::from_slice(obs).view([-1, self.obs_dim as i64]).to_kind(self.kind).to_device(self.device);
            tensor_to_vec(&self.acting_policy().forward(&x, None).mean.tanh())
        })
    }

    /// Multiply-adds of one gradient step at batch size `b` (matrix products only): forward
    /// and backward of every network pass the update makes. Used for the GFLOP/s figure.
    pub fn update_macs(&self, b: usize) -> usize {
        let (a, q) = (self.actor.macs(), self.critic.macs());
        // actor on s (fwd + bwd through weights and inputs, ~3x), actor on s' (fwd),
        // target critics (fwd), critics on (s, a) (fwd + weight bwd, ~2x + input-free first
        // layer), critics on (s, a_pi) (fwd + input bwd, ~2x).
        b * (3 * a + a + q + 2 * q + 2 * q)
    }
}
