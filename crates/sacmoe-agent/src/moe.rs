//! The Mixture-of-Experts actor of SAC-MoE (design §3):
//!
//! ```text
//! obs -> encoder -> T tokens of d -> per token: router logits z (d -> E), + eps/E in updates,
//!   softmax, top-k, renormalised weights -> sum of the k chosen experts (d -> h -> d)
//!   -> concat (T*d) -> head Linear(T*d, 2|A|) -> mean, log_std
//! ```
//!
//! Top-k breaks ties towards the lower expert index (a stable sort, made on the host). The
//! selection itself is not differentiated; gradients reach the router through the renormalised
//! weights (the softmax over the chosen logits, which equals softmax(z~) renormalised over the
//! top-k), and experts outside a token's top-k get exactly zero weight and zero gradient. With
//! `moe.gate = "softmax"` [ours] the chosen experts keep the softmax's own weights instead (not
//! renormalised, Switch Transformers' form), so that with k = 1 the router still learns.
//!
//! At the default sizes each libtorch op costs more in dispatch and autograd bookkeeping than
//! in arithmetic, so the routing and the gathered dispatch are written to issue few of them:
//! one gather and one split of the tokens, one split per expert parameter, one scatter back.

use tch::{Device, Kind, Tensor};

use crate::kernels::KernelPath;
use crate::nets::{Mlp, MlpPass};
use crate::params::{ParamBuilder, ParamId, ParamStore};
use sacmoe_core::config::{Dispatch, Gate, MoeConfig, RouterInput};
use sacmoe_core::seed::Rng;

/// The routing of a batch of tokens (`N = B * T`). The router computes its logits as `[E, N]`
/// (libtorch's softmax over a short last dimension is about 20x slower than over the first);
/// the `[N, E]` fields are transposed views of those.
pub struct Routing {
    /// Clean router logits `z`, `[N, E]`.
    pub logits: Tensor,
    /// Logits with routing noise `z~` (equal to `logits` without noise), `[N, E]`.
    pub noisy: Tensor,
    /// The chosen experts, best first, `[N, k]` (int64).
    pub topk: Tensor,
    /// 1 for chosen experts, else 0, `[N, E]`.
    pub mask: Tensor,
    /// Renormalised weights: `softmax(z~)` over the chosen experts only, exactly 0 elsewhere.
    pub weights: Tensor,
    /// The load loss's thresholds, `[N, E]`, constants (see [`MoeActor::load_thresholds`]).
    thresholds: Tensor,
    /// The tokens each expert serves: expert 0's in token order, then expert 1's, ... (int64,
    /// `N k` in all), the position of each one's weight in the `[E, N]` weights (`e N + t`),
    /// and how many each expert serves.
    served: Tensor,
    served_weights: Tensor,
    counts: Vec<i64>,
}

/// The selection of a routing, made on the host from the noisy logits `z [E, N]` (row-major)
/// in the network's float type: E is small, and this loop costs less than libtorch's sort,
/// scatter and nonzero on `[N, E]`.
struct Selection<T> {
    /// `[N, k]`, best first; among equal logits the lower expert index comes first.
    topk: Vec<i64>,
    /// `[E, N]`: 1 where chosen, else 0.
    mask: Vec<T>,
    /// `[E, N]`: the (k+1)-th largest logit of the token where chosen, else the k-th.
    thresholds: Vec<T>,
    /// Per expert, the tokens it serves, in token order.
    served: Vec<Vec<i64>>,
}

impl<T: Copy + PartialOrd + From<f32>> Selection<T> {
    fn new(z: &[T], n: usize, e: usize, k: usize) -> Self {
        let (zero, one, neg_inf) = (T::from(0.0), T::from(1.0), T::from(f32::NEG_INFINITY));
        let mut sel = Selection {
            topk: Vec::with_capacity(n * k),
            mask: vec![zero; e * n],
            thresholds: vec![zero; e * n],
            served: (0..e).map(|_| Vec::with_capacity(n * k / e + 1)).collect(),
        };
        let mut order: Vec<usize> = (0..e).collect();
        let mut vals = vec![zero; e];
        for t in 0..n {
            for (x, v) in vals.iter_mut().enumerate() {
                let zx = z[x * n + t];
                // A NaN logit (a diverged network) ranks last, so the order stays a permutation.
                *v = if zx.partial_cmp(&zx).is_some() { zx } else { neg_inf };
            }
            // Descending rank without branches (the comparisons of random logits mispredict):
            // expert x is preceded by every larger logit and by equal ones of lower index.
            for x in 0..e {
                let vx = vals[x];
                let rank: usize =
                    vals.iter().enumerate().map(|(j, &vj)| usize::from((vj > vx) | ((j < x) & (vj == vx)))).sum();
                order[rank] = x;
            }
            let kth = vals[order[k - 1]];
            let kplus1 = if k < e { vals[order[k]] } else { neg_inf };
            for (rank, &x) in order.iter().enumerate() {
                let at = x * n + t;
                if rank < k {
                    sel.topk.push(x as i64);
                    sel.mask[at] = one;
                    sel.thresholds[at] = kplus1;
                    sel.served[x].push(t as i64);
                } else {
                    sel.thresholds[at] = kth;
                }
            }
        }
        sel
    }
}

/// A [`Selection`] as tensors on the logits' device (see [`Routing`] for each).
struct Selected {
    topk: Tensor,
    mask: Tensor,
    thresholds: Tensor,
    served: Tensor,
    served_weights: Tensor,
    counts: Vec<i64>,
}

impl Selected {
    /// The top-k selection of noisy logits `z [E, N]`, made on the host.
    fn of(z: &Tensor, k: usize) -> Self {
        if z.kind() == Kind::Double {
            Self::typed::<f64>(z, k)
        } else {
            Self::typed::<f32>(&z.to_kind(Kind::Float), k)
        }
    }

    fn typed<T: tch::kind::Element + Copy + PartialOrd + From<f32>>(z: &Tensor, k: usize) -> Self {
        let (e, n) = (z.size()[0], z.size()[1]);
        let host = z.detach().to_device(Device::Cpu).contiguous().reshape([-1]);
        let values = Vec::<T>::try_from(host).expect("logits of the network's float type");
        let sel = Selection::new(&values, n as usize, e as usize, k);
        let device = z.device();
        let en = |v: &[T]| Tensor::from_slice(v).view([e, n]).to_device(device);
        let weight_pos: Vec<i64> =
            sel.served.iter().enumerate().flat_map(|(x, s)| s.iter().map(move |&t| x as i64 * n + t)).collect();
        Selected {
            topk: Tensor::from_slice(&sel.topk).view([n, k as i64]).to_device(device),
            mask: en(&sel.mask),
            thresholds: en(&sel.thresholds),
            served: Tensor::from_slice(&sel.served.concat()).to_device(device),
            served_weights: Tensor::from_slice(&weight_pos).to_device(device),
            counts: sel.served.iter().map(|s| s.len() as i64).collect(),
        }
    }
}

/// What [`MoeActor::backward`] needs from [`MoeActor::forward_kept`].
pub struct MoePass {
    encoder: MlpPass,
    /// The tokens `[N, d]` and the router's input `[N, in]`.
    h: Tensor,
    x: Tensor,
    experts: ExpertsPass,
    /// The mixture's output as the head reads it, `[B, T d]`.
    y: Tensor,
    /// Where the log_std head was inside the clamp's range.
    unclamped: Tensor,
}

/// The gathered experts' pass: each expert's inputs `[n_e, d]` and ReLU outputs `[n_e, h]`,
/// all their outputs `[N k, d]` and the weights they were scaled by `[N k, 1]`.
struct ExpertsPass {
    inputs: Vec<Tensor>,
    hidden: Vec<Tensor>,
    outputs: Tensor,
    w: Tensor,
}

/// What a forward pass returns besides the action distribution.
pub struct MoeOut {
    pub mean: Tensor,
    pub log_std: Tensor,
    pub routing: Routing,
}

pub struct MoeActor {
    pub params: ParamStore,
    encoder: Mlp,
    /// `weight [E, d]` (`[E, o]` when the router reads the observation), `bias [E]`.
    router: (ParamId, ParamId),
    /// All experts' first layers stacked along the output: `weight [E h, d]`, `bias [E h]`.
    expert_in: (ParamId, ParamId),
    /// All experts' second layers side by side along the input: `weight [d, E h]` (columns
    /// `e h .. (e + 1) h` are expert e's), `bias [E, d]`.
    expert_out: (ParamId, ParamId),
    /// `weight [2|A|, T d]`, `bias [2|A|]`.
    head: (ParamId, ParamId),
    pub cfg: MoeConfig,
    act_dim: usize,
    log_std_range: (f64, f64),
}

impl MoeActor {
    pub fn new(
        obs_dim: usize,
        act_dim: usize,
        cfg: &MoeConfig,
        log_std_range: (f64, f64),
        rng: &mut Rng,
        device: Device,
        kind: Kind,
    ) -> Self {
        let (t, d, e, h) = (cfg.tokens, cfg.token_dim, cfg.experts, cfg.expert_hidden);
        let mut b = ParamBuilder::new();
        let encoder = Mlp::new(&mut b, "encoder", obs_dim, &cfg.encoder_hidden, t * d, rng);
        let router_in = match cfg.router_input {
            RouterInput::Tokens => d,
            RouterInput::Observation => obs_dim,
        };
        let router = b.linear("router", router_in, e, rng);
        if cfg.router_init_scale != 1.0 {
            // Drawn as always, then scaled: the other parameters' initial values stay the same.
            b.scale(router.0, cfg.router_init_scale as f32);
            b.scale(router.1, cfg.router_init_scale as f32);
        }
        let expert_in = b.stacked_linear("experts.0", e, d, h, rng, false);
        let expert_out = b.side_by_side_linear("experts.1", e, h, d, rng);
        let head = b.linear("head", t * d, 2 * act_dim, rng);
        Self {
            params: b.build(device, kind),
            encoder,
            router,
            expert_in,
            expert_out,
            head,
            cfg: cfg.clone(),
            act_dim,
            log_std_range,
        }
    }

    pub fn act_dim(&self) -> usize {
        self.act_dim
    }

    /// The same actor over `params` (a store of the same layout: [`ParamStore::wide_view`]).
    pub fn with_params(&self, params: ParamStore) -> Self {
        Self { params, encoder: self.encoder.clone(), cfg: self.cfg.clone(), ..*self }
    }

    /// `obs [B, o] -> tokens [B T, d]`.
    pub fn tokens(&self, obs: &Tensor) -> Tensor {
        self.encoder.forward(&self.params, obs).reshape([-1, self.cfg.token_dim as i64])
    }

    /// What the router reads for the tokens `h [B T, d]` of `obs [B, o]`: the tokens, or each
    /// token's observation (`[B T, o]`, repeated over the state's tokens).
    pub fn router_input(&self, obs: &Tensor, h: &Tensor) -> Tensor {
        match self.cfg.router_input {
            RouterInput::Tokens => h.shallow_clone(),
            RouterInput::Observation => obs.repeat_interleave_self_int(self.cfg.tokens as i64, Some(0), None),
        }
    }

    /// Routes tokens given the router's input for them, `h [N, in]` ([`Self::router_input`]);
    /// `noise [N, E]` is standard normal (scaled by 1/E here) or `None` for clean routing. The
    /// top-k selection (not differentiated) is made on the host.
    pub fn route(&self, h: &Tensor, noise: Option<&Tensor>) -> Routing {
        let p = &self.params;
        let (e, k) = (self.cfg.experts, self.cfg.top_k);
        let kind = h.kind();
        // [E, N] = b + W h^T.
        let logits = p.get(self.router.1).unsqueeze(1).addmm(p.get(self.router.0), &h.tr());
        let noisy = match noise {
            Some(eps) => &logits + eps.tr() / e as f64,
            None => logits.shallow_clone(),
        };
        let Selected { topk, mask, thresholds, served, served_weights, counts } = Selected::of(&noisy, k);
        let weights = match self.cfg.gate {
            // probs / (sum of the chosen probs) on the chosen experts is the softmax over the
            // chosen logits alone: unchosen experts' logits set to -inf, so they get exactly 0
            // (the values of noisy + log(mask); libtorch's log of the zeros takes its slow
            // special-value path, 90 µs a batch on Zen 5, 15 softmaxes' worth).
            Gate::Renormalised => noisy.masked_fill(&mask.eq(0.0), f64::NEG_INFINITY).softmax(0, kind),
            Gate::Softmax => noisy.softmax(0, kind) * &mask,
        };
        Routing {
            logits: logits.tr(),
            noisy: noisy.tr(),
            topk,
            mask: mask.tr(),
            weights: weights.tr(),
            thresholds: thresholds.tr(),
            served,
            served_weights,
            counts,
        }
    }

    /// The mixture `sum_e w_e expert_e(h)` for `h [N, d]`, `-> [N, d]`.
    pub fn experts(&self, h: &Tensor, r: &Routing) -> Tensor {
        match self.cfg.dispatch {
            Dispatch::Dense => self.experts_dense(h, &r.weights.contiguous()),
            Dispatch::Gathered => self.experts_gathered(h, r),
        }
    }

    fn experts_dense(&self, h: &Tensor, weights: &Tensor) -> Tensor {
        // The second layer is linear, so sum_e w_e (W2_e u_e + b2_e) = [w_e u_e]_e W2 + w B2:
        // two plain matrix products over all experts at once, no per-expert intermediate.
        let p = &self.params;
        let (n, e, hid) = (h.size()[0], self.cfg.experts as i64, self.cfg.expert_hidden as i64);
        let u = h.linear(p.get(self.expert_in.0), Some(p.get(self.expert_in.1))).relu(); // [N, E h]
        let scaled = (u.view([n, e, hid]) * weights.unsqueeze(-1)).view([n, e * hid]);
        scaled.linear::<Tensor>(p.get(self.expert_out.0), None) + weights.matmul(p.get(self.expert_out.1))
    }

    fn experts_gathered(&self, h: &Tensor, r: &Routing) -> Tensor {
        self.gathered(h, r, false).0
    }

    /// The gathered mixture, and with `keep` what [`MoeActor::backward`] needs of it.
    fn gathered(&self, h: &Tensor, r: &Routing, keep: bool) -> (Tensor, Option<ExpertsPass>) {
        let p = &self.params;
        let e = self.cfg.experts as i64;
        // One gather, one split and one split per parameter, so the backward pass has a few
        // nodes rather than a few per expert (each costs more than the arithmetic at these sizes).
        // libtorch's products whatever the path: each expert's share of the tokens changes from
        // one batch to the next, and oneDNN builds a kernel for each new shape (twice MKL's
        // time at these sizes, measured with the router's spread of counts).
        let k = KernelPath::Mkl;
        let w_in = p.get(self.expert_in.0).chunk(e, 0); // [h, d] each
        let b_in = p.get(self.expert_in.1).chunk(e, 0);
        let w_out = p.get(self.expert_out.0).chunk(e, 1); // [d, h] each
        let b_out = p.get(self.expert_out.1).unbind(0);
        let inputs = h.index_select(0, &r.served).split_with_sizes(&r.counts, 0);
        let (mut hidden, mut outputs) = (Vec::new(), Vec::with_capacity(inputs.len()));
        for (x, he) in inputs.iter().enumerate() {
            let mut u = k.linear(he, &w_in[x], Some(&b_in[x]));
            let _ = u.relu_();
            outputs.push(k.linear(&u, &w_out[x], Some(&b_out[x])));
            if keep {
                hidden.push(u);
            }
        }
        let w = r.weights.tr().reshape([-1]).index_select(0, &r.served_weights).unsqueeze(-1);
        let out = Tensor::cat(&outputs, 0);
        let y = h.zeros_like().index_add(0, &r.served, &(&out * &w));
        let pass = keep.then(|| ExpertsPass { inputs, hidden, outputs: out, w });
        (y, pass)
    }

    /// `obs [B, o]` -> mean and clamped log_std `[B, A]`, and the routing of its `B T` tokens.
    pub fn forward(&self, obs: &Tensor, noise: Option<&Tensor>) -> MoeOut {
        let bsz = obs.size()[0];
        let h = self.tokens(obs);
        let routing = self.route(&self.router_input(obs, &h), noise);
        let y = self.experts(&h, &routing).reshape([bsz, -1]);
        let (mean, raw) = self.head(&y);
        MoeOut { mean, log_std: raw.clamp(self.log_std_range.0, self.log_std_range.1), routing }
    }

    /// The head on the mixture's output `y [B, T d]`: the mean and the log_std before its clamp.
    fn head(&self, y: &Tensor) -> (Tensor, Tensor) {
        let p = &self.params;
        let out = p.kernels().linear(y, p.get(self.head.0), Some(p.get(self.head.1)));
        let a = self.act_dim as i64;
        (out.narrow(1, 0, a), out.narrow(1, a, a))
    }

    /// [`MoeActor::forward`] without autograd's graph (the same operations, so the same values),
    /// keeping what [`MoeActor::backward`] needs; None with the dense dispatch, whose backward
    /// is autograd's.
    pub fn forward_kept(&self, obs: &Tensor, noise: Option<&Tensor>) -> Option<(MoeOut, MoePass)> {
        if self.cfg.dispatch != Dispatch::Gathered {
            return None;
        }
        let (enc, encoder) = self.encoder.forward_kept(&self.params, obs);
        Some(tch::no_grad(|| {
            let bsz = obs.size()[0];
            let h = enc.reshape([-1, self.cfg.token_dim as i64]);
            let x = self.router_input(obs, &h);
            let routing = self.route(&x, noise);
            let (y, experts) = self.gathered(&h, &routing, true);
            let y = y.reshape([bsz, -1]);
            let (mean, raw) = self.head(&y);
            let (lo, hi) = self.log_std_range;
            let unclamped = raw.ge(lo).logical_and(&raw.le(hi));
            let out = MoeOut { mean, log_std: raw.clamp(lo, hi), routing };
            let experts = experts.expect("kept");
            (out, MoePass { encoder, h, x, experts, y, unclamped })
        }))
    }

    /// The gradient in the actor's parameters (flat, in the store's layout) of a loss whose
    /// gradients in the pass's mean and clamped log_std are `d_mean` and `d_log_std`, plus a
    /// term of the routing `r`'s clean logits whose gradient in them is `d_logits` `[N, E]` (the
    /// weighted load loss's, [`MoeActor::load_loss_and_logit_grad`]): design §3's network backwards
    /// (the head, the gathered experts and their weights, the gate's softmax, the load loss's
    /// erf, the router, the encoder) in the products autograd would run, without its graph.
    /// Tested against autograd in f64, f32 and bf16 (`tests/gradients.rs`).
    pub fn backward(
        &self,
        pass: &MoePass,
        r: &Routing,
        d_mean: &Tensor,
        d_log_std: &Tensor,
        d_logits: Option<&Tensor>,
    ) -> Tensor {
        tch::no_grad(|| {
            let p = &self.params;
            let (e, d) = (self.cfg.experts as i64, self.cfg.token_dim as i64);
            let (kind, k) = (pass.y.kind(), p.kernels());
            // The head: out = y W^T + b.
            let d_out = Tensor::cat(&[d_mean, &(d_log_std * &pass.unclamped)], 1);
            let g_head_w = k.mm_tn(&d_out, &pass.y);
            let g_head_b = d_out.sum_dim_intlist(0, false, kind);
            // Into the mixture's output, per token: [N, d].
            let dy = k.mm(&d_out, p.get(self.head.0)).view([-1, d]);
            // The experts: y = sum over the served (token, expert) pairs of w * expert(h).
            let ep = &pass.experts;
            let dy_served = dy.index_select(0, &r.served);
            let d_w = (&dy_served * &ep.outputs).sum_dim_intlist(1, false, kind); // [N k]
            let d_o = (&dy_served * &ep.w).split_with_sizes(&r.counts, 0);
            let w_in = p.get(self.expert_in.0).chunk(e, 0); // [h, d] each
            let w_out = p.get(self.expert_out.0).chunk(e, 1); // [d, h] each
            let (mut g_in_w, mut g_in_b, mut g_out_w, mut g_out_b, mut d_he) =
                (Vec::new(), Vec::new(), Vec::new(), Vec::new(), Vec::new());
            // The experts' products on libtorch's path, as their forward ([`Self::gathered`]).
            let k_experts = KernelPath::Mkl;
            for (x, d_ox) in d_o.iter().enumerate() {
                let u = &ep.hidden[x];
                g_out_w.push(k_experts.mm_tn(d_ox, u)); // [d, h]
                g_out_b.push(d_ox.sum_dim_intlist(0, false, kind));
                let d_u = u.threshold_backward(&k_experts.mm(d_ox, &w_out[x]), 0.0);
                g_in_w.push(k_experts.mm_tn(&d_u, &ep.inputs[x])); // [h, d]
                g_in_b.push(d_u.sum_dim_intlist(0, false, kind));
                d_he.push(k_experts.mm(&d_u, &w_in[x]));
            }
            let mut dh = pass.h.zeros_like().index_add(0, &r.served, &Tensor::cat(&d_he, 0));
            // The weights, [E, N] as the router makes them (zero where not chosen).
            let n = pass.h.size()[0];
            let dw =
                Tensor::zeros([e * n], (kind, pass.h.device())).index_copy(0, &r.served_weights, &d_w).view([e, n]);
            let w = r.weights.tr();
            let dz = match self.cfg.gate {
                // w = softmax over the chosen experts: dz = w (dw - sum_e w dw).
                Gate::Renormalised => &w * (&dw - (&w * &dw).sum_dim_intlist(0, true, kind)),
                // w = softmax(z~) * mask: dz = q (dq - sum_e q dq), dq = dw * mask.
                Gate::Softmax => {
                    let q = r.noisy.tr().softmax(0, kind);
                    let dq = &dw * r.mask.tr();
                    &q * (&dq - (&q * &dq).sum_dim_intlist(0, true, kind))
                }
            };
            let dz = match d_logits {
                Some(g) => dz + g.tr(),
                None => dz,
            };
            // The router: z [E, N] = b + W x^T.
            let g_router_w = dz.mm(&pass.x);
            let g_router_b = dz.sum_dim_intlist(1, false, kind);
            if self.cfg.router_input == RouterInput::Tokens {
                dh += dz.tr().mm(p.get(self.router.0));
            }
            // The encoder, in its compute kind (through its compute copy in bf16).
            let encoder = self.encoder.gradients(p, &pass.encoder, &dh.reshape([pass.y.size()[0], -1]));
            let rest = [
                g_router_w,
                g_router_b,
                Tensor::cat(&g_in_w, 0),
                Tensor::cat(&g_in_b, 0),
                Tensor::cat(&g_out_w, 1),
                Tensor::stack(&g_out_b, 0),
                g_head_w,
                g_head_b,
            ];
            let (n_enc, n_rest) = (self.encoder.n_params(), rest.len());
            if p.compute_flat().is_some() {
                // The encoder's are its compute copy's, the rest the parameters' own.
                let mut both: Vec<Tensor> = (0..n_enc).map(|_| Tensor::new()).collect();
                both.extend(rest);
                both.extend(encoder);
                both.extend((0..n_rest).map(|_| Tensor::new()));
                p.flatten_grads(&both)
            } else {
                let mut grads = encoder;
                grads.extend(rest);
                p.flatten_grads(&grads)
            }
        })
    }

    /// The load loss ([`MoeActor::load_loss`], the same value) and, with a nonzero `weight`,
    /// `weight` times its gradient in the clean logits `[N, E]`: `dL/dload_e * dload_e/dz_ne`,
    /// `dload_e/dz_ne = E / sqrt(2 pi) exp(-x^2)`, `x = (z - thr) E / sqrt 2`.
    pub fn load_loss_and_logit_grad(&self, r: &Routing, weight: f64) -> (Tensor, Option<Tensor>) {
        let e = self.cfg.experts as f64;
        let (x, load) = self.load_of(r, &r.thresholds);
        let kind = load.kind();
        let mean = load.mean(kind);
        let centred = &load - &mean;
        let var = centred.square().mean(kind);
        let denom = mean.square() + 1e-10;
        let loss = &var / &denom;
        let grad = (weight != 0.0).then(|| {
            // L = var / denom: dvar/dload = 2 (load - mean) / E, dmean/dload = 1 / E.
            let d_load = &centred * (2.0 / e) / &denom - &var * &mean * (2.0 / e) / denom.square();
            (-x.square()).exp() * (e / (2.0 * std::f64::consts::PI).sqrt()) * d_load.unsqueeze(0) * weight
        });
        (loss, grad)
    }

    /// The router's mode loss (`moe.router_mode_loss` [ours], design §3) of a routing of `B`
    /// states' tokens, given each state's target expert `experts [B]` (int64, from the true mode):
    /// `-mean_b log m_b[c_b]`, `m_b = mean_t softmax(z_bt)` the state's routing mass on the clean
    /// logits (what `analyze`'s `mass` count reads). Computed as `logsumexp_t log p_bt[c] - log T`
    /// so that a mass near zero stays finite.
    pub fn mode_loss(&self, r: &Routing, experts: &Tensor) -> Tensor {
        self.mode_terms(r, experts).0
    }

    /// [`MoeActor::mode_loss`] (the same value) and `weight` times its gradient in the clean
    /// logits `[N, E]`: `dL/dz_btj = w_bt (p_btj - [j = c_b]) / B`, with `w_bt = p_bt[c] /
    /// (T m_b[c])` (a softmax over the state's tokens). Tested against autograd.
    pub fn mode_loss_and_logit_grad(&self, r: &Routing, experts: &Tensor, weight: f64) -> (Tensor, Tensor) {
        let (loss, logp, target, lpc) = self.mode_terms(r, experts);
        let (n, b) = (logp.size()[0], experts.size()[0]);
        let w = lpc.view([b, -1]).softmax(1, logp.kind()).view([n, 1]);
        let onehot = logp.zeros_like().scatter_value(1, &target, 1.0);
        let grad = w * (logp.exp() - onehot) * (weight / b as f64);
        (loss, grad)
    }

    /// The loss, `log softmax(z) [N, E]`, each token's target `[N, 1]` and its log-probability
    /// `[N, 1]`.
    fn mode_terms(&self, r: &Routing, experts: &Tensor) -> (Tensor, Tensor, Tensor, Tensor) {
        let t = self.cfg.tokens as i64;
        let b = experts.size()[0];
        let logp = r.logits.log_softmax(1, r.logits.kind());
        let target = experts.repeat_interleave_self_int(t, Some(0), None).unsqueeze(1);
        let lpc = logp.gather(1, &target, false);
        let log_mass = lpc.view([b, t]).logsumexp([1], false) - (t as f64).ln();
        (-log_mass.mean(logp.kind()), logp, target, lpc)
    }

    /// `x = (z - thr) E / sqrt 2` `[N, E]` and each expert's load `(N + sum_n erf x) / 2` `[E]`:
    /// `Phi(x sqrt 2)` summed over the N tokens.
    fn load_of(&self, r: &Routing, thresholds: &Tensor) -> (Tensor, Tensor) {
        let e = self.cfg.experts as f64;
        let n = r.logits.size()[0] as f64;
        let x = (&r.logits - thresholds) * (e / std::f64::consts::SQRT_2);
        let load = (x.erf().sum_dim_intlist(0, false, r.logits.kind()) + n) * 0.5;
        (x, load)
    }

    /// The load-balancing loss of design §3 (Shazeer et al.'s estimator):
    /// `p_e(b) = Phi((z_be - thr_be) E)`, `load_e = sum_b p_e(b)`,
    /// `L = var_pop(load) / (mean(load)^2 + 1e-10)`, with the thresholds of [`Self::load_thresholds`].
    pub fn load_loss(&self, r: &Routing) -> Tensor {
        self.load_loss_given(r, &self.load_thresholds(r))
    }

    /// The thresholds `thr [N, E]` of the load loss, constants (no gradient): for an expert
    /// outside the token's top-k the k-th largest noisy logit, inside it the (k+1)-th (the one
    /// it must stay above if its own noise were drawn again). With k = E every expert is always
    /// chosen, and the threshold is -inf (probability 1).
    pub fn load_thresholds(&self, r: &Routing) -> Tensor {
        r.thresholds.shallow_clone()
    }

    /// The load loss with given thresholds (for gradient checks that hold them fixed).
    pub fn load_loss_given(&self, r: &Routing, thresholds: &Tensor) -> Tensor {
        // Phi(x) = (1 + erf(x / sqrt 2)) / 2, summed over the N tokens: load = (N + sum erf) / 2.
        let (_, load) = self.load_of(r, thresholds);
        let mean = load.mean(load.kind());
        let var = (&load - &mean).square().mean(load.kind());
        var / (mean.square() + 1e-10)
    }

    /// The router's parameters, `weight [E, d]` and `bias [E]` (for its gradient alone).
    pub fn router_params(&self) -> [Tensor; 2] {
        [self.params.get(self.router.0).shallow_clone(), self.params.get(self.router.1).shallow_clone()]
    }

    /// How different the experts are on the same tokens `h [N, d]`: every expert's output
    /// `y_e(h_n)` computed (all of them, not the chosen ones), then
    /// `sqrt(mean_{n,e} |y_e - ybar|^2 / mean_{n,e} |y_e|^2)` with `ybar` the experts' mean on
    /// token n: 0 when the experts compute the same function, 1 when their outputs cancel.
    pub fn expert_spread(&self, h: &Tensor) -> f64 {
        tch::no_grad(|| {
            let p = &self.params;
            let (n, e, hid) = (h.size()[0], self.cfg.experts as i64, self.cfg.expert_hidden as i64);
            let d = self.cfg.token_dim as i64;
            let u = h.linear(p.get(self.expert_in.0), Some(p.get(self.expert_in.1))).relu().view([n, e, hid]);
            // Expert x's second layer: columns x h .. (x + 1) h of weight [d, E h].
            let w_out = p.get(self.expert_out.0).view([d, e, hid]).permute([1, 2, 0]); // [E, h, d]
            let y = u.transpose(0, 1).bmm(&w_out) + p.get(self.expert_out.1).unsqueeze(1); // [E, N, d]
            let mean = y.mean_dim(0, true, y.kind());
            let spread = (&y - mean).square().mean(y.kind()).double_value(&[]);
            let size = y.square().mean(y.kind()).double_value(&[]);
            if size > 0.0 {
                (spread / size).sqrt()
            } else {
                0.0
            }
        })
    }

    /// Multiply-adds per sample of a forward pass (dense: every expert on every token).
    pub fn macs(&self, dense: bool) -> usize {
        let (t, d, e, h, k) =
            (self.cfg.tokens, self.cfg.token_dim, self.cfg.experts, self.cfg.expert_hidden, self.cfg.top_k);
        let enc = self.encoder.macs(&self.params);
        let per_expert = 2 * d * h;
        let router_in = self.params.get(self.router.0).size()[1] as usize;
        enc + t * (router_in * e + if dense { e } else { k } * per_expert) + t * d * 2 * self.act_dim
    }
}

/// Routing statistics of a batch from its mask and noisy logits `z~` (a routing's `[N, E]`
/// fields): the fraction of token slots routed to each expert, and the mean entropy of the
/// router's softmax (computed here, when a log row needs it, not in every forward pass).
pub fn routing_stats(mask: &Tensor, noisy: &Tensor) -> (Vec<f64>, f64) {
    let slots = mask.sum(mask.kind()).double_value(&[]).max(1.0);
    let per = mask.sum_dim_intlist(0, false, mask.kind());
    let fracs = crate::params::tensor_to_vec(&per).iter().map(|&c| f64::from(c) / slots).collect();
    // Over experts, in the router's [E, N] layout (`noisy` is its transposed view).
    let probs = noisy.detach().tr().softmax(0, noisy.kind()).tr();
    let entropy = -(&probs * (&probs + 1e-12).log()).sum_dim_intlist(-1, false, probs.kind()).mean(probs.kind());
    (fracs, entropy.double_value(&[]))
}

/// The clean-logit margin of each token's routing decision, `z_(k) - z_(k+1)` (its k-th and
/// (k+1)-th largest clean logits) in units of the routing noise's std `1/E`, for logits
/// `[N, E]`; empty when `k = E` (nothing to decide). A margin under 1 is a choice the noise
/// flips often; a router that never leaves its initialisation keeps margins near 0.
pub fn logit_margins(logits: &Tensor, k: usize) -> Vec<f64> {
    let e = logits.size()[1] as usize;
    if k >= e {
        return Vec::new();
    }
    let (sorted, _) = logits.detach().to_kind(Kind::Double).sort(1, true);
    let gap = sorted.narrow(1, k as i64 - 1, 1) - sorted.narrow(1, k as i64, 1);
    let gap: Vec<f64> = Vec::try_from(gap.reshape([-1]).to_device(Device::Cpu)).unwrap_or_default();
    gap.into_iter().map(|g| g * e as f64).collect()
}
