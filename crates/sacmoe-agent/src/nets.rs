//! The networks of SAC: an MLP, the squashed-Gaussian actor and the twin Q critic.

use tch::{Device, Kind, Tensor};

use crate::params::{ParamBuilder, ParamId, ParamStore};
use sacmoe_core::seed::Rng;

/// Layer handles of an MLP inside some [`ParamStore`]; ReLU between layers, none after the last.
#[derive(Debug, Clone)]
pub struct Mlp {
    layers: Vec<(ParamId, ParamId)>,
}

impl Mlp {
    /// Registers `inp -> hidden... -> out` in `b` under `name.{i}`.
    pub fn new(b: &mut ParamBuilder, name: &str, inp: usize, hidden: &[usize], out: usize, rng: &mut Rng) -> Self {
        let mut sizes = vec![inp];
        sizes.extend_from_slice(hidden);
        sizes.push(out);
        let layers =
            sizes.windows(2).enumerate().map(|(i, w)| b.linear(&format!("{name}.{i}"), w[0], w[1], rng)).collect();
        Self { layers }
    }

    /// `x: [batch, inp] -> [batch, out]`.
    pub fn forward(&self, p: &ParamStore, x: &Tensor) -> Tensor {
        let last = self.layers.len() - 1;
        let mut h = x.shallow_clone();
        for (i, &(w, b)) in self.layers.iter().enumerate() {
            h = h.linear(p.get(w), Some(p.get(b)));
            if i < last {
                h = h.relu();
            }
        }
        h
    }

    /// Multiply-adds per sample of a forward pass.
    pub fn macs(&self, p: &ParamStore) -> usize {
        self.layers.iter().map(|&(w, _)| p.get(w).numel()).sum()
    }
}

/// SB3's SAC actor: an MLP trunk and a linear head giving the mean and log_std of the
/// pre-squash Gaussian (one `Linear(h, 2|A|)`, which is SB3's two heads stacked).
pub struct Actor {
    pub params: ParamStore,
    net: Mlp,
    act_dim: usize,
    log_std_min: f64,
    log_std_max: f64,
}

impl Actor {
    pub fn new(
        obs_dim: usize,
        act_dim: usize,
        hidden: &[usize],
        log_std_range: (f64, f64),
        rng: &mut Rng,
        device: Device,
        kind: Kind,
    ) -> Self {
        let mut b = ParamBuilder::new();
        let net = Mlp::new(&mut b, "actor", obs_dim, hidden, 2 * act_dim, rng);
        Self { params: b.build(device, kind), net, act_dim, log_std_min: log_std_range.0, log_std_max: log_std_range.1 }
    }

    /// `obs: [B, obs_dim] -> (mean [B, A], log_std [B, A])`, log_std clamped.
    pub fn forward(&self, obs: &Tensor) -> (Tensor, Tensor) {
        let out = self.net.forward(&self.params, obs);
        let mean = out.narrow(1, 0, self.act_dim as i64);
        // SB3: log_std clamped to [-20, 2]
        let log_std = out.narrow(1, self.act_dim as i64, self.act_dim as i64).clamp(self.log_std_min, self.log_std_max);
        (mean, log_std)
    }

    pub fn act_dim(&self) -> usize {
        self.act_dim
    }

    pub fn macs(&self) -> usize {
        self.net.macs(&self.params)
    }
}

/// Two Q networks on `concat(obs, action)`, in one parameter store (one optimiser, as SB3).
pub struct TwinCritic {
    pub params: ParamStore,
    q1: Mlp,
    q2: Mlp,
}

impl TwinCritic {
    pub fn new(obs_dim: usize, act_dim: usize, hidden: &[usize], rng: &mut Rng, device: Device, kind: Kind) -> Self {
        let mut b = ParamBuilder::new();
        let q1 = Mlp::new(&mut b, "qf0", obs_dim + act_dim, hidden, 1, rng);
        let q2 = Mlp::new(&mut b, "qf1", obs_dim + act_dim, hidden, 1, rng);
        Self { params: b.build(device, kind), q1, q2 }
    }

    /// `(obs [B, o], action [B, a]) -> (q1 [B, 1], q2 [B, 1])`, with the given parameters (the
    /// online ones or the target copy, which share the layout).
    pub fn forward_with(&self, p: &ParamStore, obs: &Tensor, action: &Tensor) -> (Tensor, Tensor) {
        let x = Tensor::cat(&[obs, action], 1);
        (self.q1.forward(p, &x), self.q2.forward(p, &x))
    }

    pub fn forward(&self, obs: &Tensor, action: &Tensor) -> (Tensor, Tensor) {
        self.forward_with(&self.params, obs, action)
    }

    pub fn macs(&self) -> usize {
        self.q1.macs(&self.params) + self.q2.macs(&self.params)
    }
}
