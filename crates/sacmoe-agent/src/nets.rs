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

    /// `x: [batch, inp] -> [batch, out]`, the products in `p`'s compute kind (the hidden
    /// activations too), the output in `x`'s.
    pub fn forward(&self, p: &ParamStore, x: &Tensor) -> Tensor {
        self.layers(p, x).0
    }

    /// [`Mlp::forward`] without autograd's graph, keeping what [`Mlp::backward`] needs.
    pub fn forward_kept(&self, p: &ParamStore, x: &Tensor) -> (Tensor, MlpPass) {
        let (out, inputs) = tch::no_grad(|| self.layers(p, x));
        (out, MlpPass { inputs })
    }

    /// The output and each layer's input (in `p`'s compute kind: `x`, then the ReLU outputs).
    fn layers(&self, p: &ParamStore, x: &Tensor) -> (Tensor, Vec<Tensor>) {
        let last = self.layers.len() - 1;
        let mut inputs = vec![x.to_kind(p.compute())];
        for (i, &(w, b)) in self.layers.iter().enumerate() {
            let z = p.kernels().linear(&inputs[i], p.get_compute(w), Some(p.get_compute(b)));
            if i == last {
                return (z.to_kind(x.kind()), inputs);
            }
            inputs.push(z.relu());
        }
        unreachable!("an MLP has at least one layer")
    }

    /// The gradient of a loss in the parameters of `p`, given its gradient `d_out` in the
    /// output of the forward pass `pass`, flat in `p.flat()`'s layout and kind: the products
    /// autograd would run (in the compute kind; bf16 through the bf16 copy, widened once), none
    /// for the input, and no graph. Only for a store that holds this MLP alone (checked by
    /// [`ParamStore::flatten_grads`]).
    pub fn backward(&self, p: &ParamStore, pass: &MlpPass, d_out: &Tensor) -> Tensor {
        p.flatten_compute_grads(self.gradients(p, pass, d_out))
    }

    /// [`Mlp::backward`]'s gradients, one per parameter of this MLP in the store's order
    /// (weight, bias per layer), in `p`'s compute kind: for an MLP that is part of a network.
    pub fn gradients(&self, p: &ParamStore, pass: &MlpPass, d_out: &Tensor) -> Vec<Tensor> {
        tch::no_grad(|| {
            let (kind, k) = (p.compute(), p.kernels());
            let mut g = d_out.to_kind(kind);
            let mut grads: Vec<Tensor> = Vec::with_capacity(2 * self.layers.len());
            for (i, &(w, _)) in self.layers.iter().enumerate().rev() {
                let input = &pass.inputs[i];
                grads.push(g.sum_dim_intlist(0, false, kind)); // bias [out]
                grads.push(k.mm_tn(&g, input)); // weight [out, in]
                if i > 0 {
                    // Through the product and the ReLU that made this layer's input.
                    g = input.threshold_backward(&k.mm(&g, p.get_compute(w)), 0.0);
                }
            }
            // Collected last layer first, bias before weight: the store's order reversed.
            grads.reverse();
            grads
        })
    }

    /// The number of parameters (weights and biases) of the MLP.
    pub fn n_params(&self) -> usize {
        2 * self.layers.len()
    }

    /// Multiply-adds per sample of a forward pass.
    pub fn macs(&self, p: &ParamStore) -> usize {
        self.layers.iter().map(|&(w, _)| p.get(w).numel()).sum()
    }
}

/// What [`Mlp::backward`] needs from [`Mlp::forward_kept`].
pub struct MlpPass {
    inputs: Vec<Tensor>,
}

/// What [`Actor::backward`] needs from [`Actor::forward_kept`].
pub struct ActorPass {
    mlp: MlpPass,
    /// Where the log_std head was inside the clamp's range (its gradient passes there only).
    unclamped: Tensor,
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

    /// The same actor over `params` (a store of the same layout: [`ParamStore::wide_view`]).
    pub fn with_params(&self, params: ParamStore) -> Self {
        Self { params, net: self.net.clone(), ..*self }
    }

    /// `obs: [B, obs_dim] -> (mean [B, A], log_std [B, A])`, log_std clamped.
    pub fn forward(&self, obs: &Tensor) -> (Tensor, Tensor) {
        let (mean, raw) = self.heads(&self.net.forward(&self.params, obs));
        // SB3: log_std clamped to [-20, 2]
        (mean, raw.clamp(self.log_std_min, self.log_std_max))
    }

    /// The MLP's output split into the mean and the (unclamped) log_std heads.
    fn heads(&self, out: &Tensor) -> (Tensor, Tensor) {
        let a = self.act_dim as i64;
        (out.narrow(1, 0, a), out.narrow(1, a, a))
    }

    /// [`Actor::forward`] without autograd's graph, keeping what [`Actor::backward`] needs.
    pub fn forward_kept(&self, obs: &Tensor) -> (Tensor, Tensor, ActorPass) {
        let (out, mlp) = self.net.forward_kept(&self.params, obs);
        tch::no_grad(|| {
            let (mean, raw) = self.heads(&out);
            let unclamped = raw.ge(self.log_std_min).logical_and(&raw.le(self.log_std_max));
            (mean, raw.clamp(self.log_std_min, self.log_std_max), ActorPass { mlp, unclamped })
        })
    }

    /// The gradient in the actor's parameters (flat) of a loss whose gradients in the mean and
    /// the (clamped) log_std of the pass are `d_mean` and `d_log_std`; the clamp passes the
    /// gradient where the head was inside its range, as torch's `clamp`.
    pub fn backward(&self, pass: &ActorPass, d_mean: &Tensor, d_log_std: &Tensor) -> Tensor {
        let d_out = tch::no_grad(|| Tensor::cat(&[d_mean, &(d_log_std * &pass.unclamped)], 1));
        self.net.backward(&self.params, &pass.mlp, &d_out)
    }

    pub fn act_dim(&self) -> usize {
        self.act_dim
    }

    pub fn macs(&self) -> usize {
        self.net.macs(&self.params)
    }
}

/// Two Q networks on `concat(obs, action)`, in one parameter store (one optimiser, as SB3),
/// evaluated together: the first layers of both nets are stacked into one `Linear(in, 2h)` and
/// each later layer is a batched matrix product over the pair (`[2, B, h]`). Same function as
/// two separate MLPs, with half the kernel launches and larger matrix products.
pub struct TwinCritic {
    pub params: ParamStore,
    /// `weight [2 h1, in]`, `bias [2 h1]`: rows `0..h1` are Q1's, `h1..2 h1` Q2's.
    first: (ParamId, ParamId),
    /// `weight [2, out, in]`, `bias [2, 1, out]`.
    rest: Vec<(ParamId, ParamId)>,
    hidden: Vec<usize>,
    inp: usize,
}

impl TwinCritic {
    pub fn new(obs_dim: usize, act_dim: usize, hidden: &[usize], rng: &mut Rng, device: Device, kind: Kind) -> Self {
        assert!(!hidden.is_empty(), "the critic needs at least one hidden layer");
        let inp = obs_dim + act_dim;
        let mut b = ParamBuilder::new();
        let first = b.stacked_linear("qf.0", 2, inp, hidden[0], rng, false);
        let mut sizes = hidden.to_vec();
        sizes.push(1);
        let rest = sizes
            .windows(2)
            .enumerate()
            .map(|(i, w)| b.stacked_linear(&format!("qf.{}", i + 1), 2, w[0], w[1], rng, true))
            .collect();
        Self { params: b.build(device, kind), first, rest, hidden: hidden.to_vec(), inp }
    }

    /// `(obs [B, o], action [B, a]) -> (q1 [B, 1], q2 [B, 1])`, with the given parameters (the
    /// online ones or the target copy, which share the layout).
    /// The products run in `p`'s compute kind; the values come back in `obs`'s kind.
    pub fn forward_with(&self, p: &ParamStore, obs: &Tensor, action: &Tensor) -> (Tensor, Tensor) {
        let (_, _, q) = self.layers(p, obs, action);
        let q = q.to_kind(obs.kind());
        (q.get(0), q.get(1))
    }

    /// The forward pass in `p`'s compute kind: the input `[B, in]`, each batched layer's input
    /// (`[2, B, h]`: the stacked first layer's ReLU output, then each hidden layer's) and both
    /// nets' values `[2, B, 1]`.
    fn layers(&self, p: &ParamStore, obs: &Tensor, action: &Tensor) -> (Tensor, Vec<Tensor>, Tensor) {
        let x = Tensor::cat(&[obs, action], 1).to_kind(p.compute());
        let bsz = x.size()[0];
        let (w, k) = (|id: ParamId| p.get_compute(id), p.kernels());
        // [B, 2 h1] -> [2, B, h1]
        let first = k.linear(&x, w(self.first.0), Some(w(self.first.1))).relu();
        let mut inputs = vec![first.view([bsz, 2, self.hidden[0] as i64]).transpose(0, 1)];
        let last = self.rest.len() - 1;
        let mut q = Tensor::new();
        for (i, &(wi, bi)) in self.rest.iter().enumerate() {
            let z = k.linear_stacked(&inputs[i], w(wi), w(bi));
            if i < last {
                inputs.push(z.relu());
            } else {
                q = z;
            }
        }
        (x, inputs, q)
    }

    pub fn forward(&self, obs: &Tensor, action: &Tensor) -> (Tensor, Tensor) {
        self.forward_with(&self.params, obs, action)
    }

    /// The critic loss `0.5 * sum_j MSE(Q_j(s, a), y)` and its gradient with respect to the
    /// online parameters, flat in `params.flat()`'s layout and kind, with the backward pass
    /// written out (the products autograd would run, in the same compute kind, but without its
    /// graph: about a quarter less time for this phase). In bf16 the gradient is taken in bf16
    /// through the bf16 copy, as autograd does, and widened once at the end. Tested against
    /// autograd (f64, f32 and bf16) in `tests/gradients.rs`.
    pub fn loss_and_grad(&self, obs: &Tensor, action: &Tensor, target: &Tensor) -> (Tensor, Tensor) {
        tch::no_grad(|| {
            let p = &self.params;
            let (kind, k) = (p.compute(), p.kernels());
            let w = |id: ParamId| p.get_compute(id);
            let (x, inputs, q) = self.layers(p, obs, action);
            let (bsz, h1) = (x.size()[0], self.hidden[0] as i64);
            // [2, B, 1] in the parameters' kind; d = Q_j - y.
            let d = q.to_kind(obs.kind()) - target;
            let loss = d.square().mean_dim(&[1i64, 2][..], false, obs.kind()).sum(obs.kind()) * 0.5;
            // dL/dQ_j = (Q_j - y) / B.
            let mut g = (d / bsz as f64).to_kind(kind);
            let mut grads: Vec<Tensor> = Vec::with_capacity(2 * (self.rest.len() + 1));
            for (i, &(wi, _)) in self.rest.iter().enumerate().rev() {
                let input = &inputs[i];
                grads.push(g.sum_dim_intlist(1, true, kind)); // bias [2, 1, out]
                grads.push(k.bmm_tn(&g, input)); // weight [2, out, in]
                                                 // Through the product and the ReLU that made this layer's input.
                g = input.threshold_backward(&k.bmm(&g, w(wi)), 0.0);
            }
            let g = g.transpose(0, 1).reshape([bsz, 2 * h1]);
            grads.push(g.sum_dim_intlist(0, false, kind));
            grads.push(k.mm_tn(&g, &x));
            // Collected last layer first, bias before weight: the store's order reversed.
            grads.reverse();
            (loss, p.flatten_compute_grads(grads))
        })
    }

    /// `min_j Q_j(s, a)` `[B, 1]` and its gradient with respect to the action, `[B, A]` (row
    /// `i`: `d min_j Q_j(s_i, a_i) / d a_i`), with the backward pass written out: the actor loss
    /// needs the critics' gradient in the action only, so this runs one product per layer
    /// (none for the weights) and no graph. The minimum's gradient goes to the smaller value
    /// and is split in half on a tie, as torch's `minimum` does (ties are common in bf16). In
    /// bf16 the backward runs through the bf16 copy, as autograd's would. Tested against
    /// autograd in `tests/gradients.rs`.
    pub fn min_q_and_action_grad(&self, obs: &Tensor, action: &Tensor) -> (Tensor, Tensor) {
        tch::no_grad(|| {
            let p = &self.params;
            let (kind, k) = (p.compute(), p.kernels());
            let w = |id: ParamId| p.get_compute(id);
            let (x, inputs, q) = self.layers(p, obs, action);
            let (bsz, h1, obs_dim) = (x.size()[0], self.hidden[0] as i64, obs.size()[1]);
            let q = q.to_kind(obs.kind());
            let (q1, q2) = (q.get(0), q.get(1));
            let first = q1.lt_tensor(&q2).to_kind(obs.kind()) + q1.eq_tensor(&q2).to_kind(obs.kind()) * 0.5;
            let second = 1.0 - &first;
            let mut g = Tensor::stack(&[first, second], 0).to_kind(kind);
            for (i, &(wi, _)) in self.rest.iter().enumerate().rev() {
                g = inputs[i].threshold_backward(&k.bmm(&g, w(wi)), 0.0);
            }
            let g = g.transpose(0, 1).reshape([bsz, 2 * h1]);
            // Only the first layer's action columns: x = [obs, action].
            let w_action = w(self.first.0).narrow(1, obs_dim, self.inp as i64 - obs_dim);
            (q1.minimum(&q2), k.mm(&g, &w_action).to_kind(obs.kind()))
        })
    }

    /// Multiply-adds per sample of one forward pass of both nets.
    pub fn macs(&self) -> usize {
        let mut sizes = vec![self.inp];
        sizes.extend_from_slice(&self.hidden);
        sizes.push(1);
        2 * sizes.windows(2).map(|w| w[0] * w[1]).sum::<usize>()
    }
}
