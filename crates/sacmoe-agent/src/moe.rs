//! The Mixture-of-Experts actor of SAC-MoE (SPEC §3):
//!
//! ```text
//! obs -> encoder -> T tokens of d -> per token: router logits z (d -> E), + eps/E in updates,
//!   softmax, top-k, renormalised weights -> sum of the k chosen experts (d -> h -> d)
//!   -> concat (T*d) -> head Linear(T*d, 2|A|) -> mean, log_std
//! ```
//!
//! Top-k breaks ties towards the lower expert index (a stable sort). The selection itself is
//! not differentiated; gradients reach the router through the renormalised weights, and
//! experts outside a token's top-k get exactly zero weight and zero gradient from it.

use tch::{Device, Kind, Tensor};

use crate::nets::Mlp;
use crate::params::{ParamBuilder, ParamId, ParamStore};
use sacmoe_core::config::{Dispatch, MoeConfig};
use sacmoe_core::seed::Rng;

/// The routing of a batch of tokens (`N = B * T`).
pub struct Routing {
    /// Clean router logits `z`, `[N, E]`.
    pub logits: Tensor,
    /// Logits with routing noise `z~` (equal to `logits` without noise), `[N, E]`.
    pub noisy: Tensor,
    /// `softmax(z~)`, `[N, E]`.
    pub probs: Tensor,
    /// The chosen experts, best first, `[N, k]` (int64).
    pub topk: Tensor,
    /// 1 for chosen experts, else 0, `[N, E]`.
    pub mask: Tensor,
    /// Renormalised weights: `probs / sum of chosen probs` on chosen experts, exactly 0 elsewhere.
    pub weights: Tensor,
    /// `z~` sorted in descending order, `[N, E]` (for the load loss's thresholds).
    sorted: Tensor,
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
    /// `weight [E, d]`, `bias [E]`.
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

/// Standard normal CDF through erf.
fn phi(x: &Tensor) -> Tensor {
    ((x / std::f64::consts::SQRT_2).erf() + 1.0) * 0.5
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
        let router = b.linear("router", d, e, rng);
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

    /// `obs [B, o] -> tokens [B T, d]`.
    pub fn tokens(&self, obs: &Tensor) -> Tensor {
        self.encoder.forward(&self.params, obs).reshape([-1, self.cfg.token_dim as i64])
    }

    /// Routes tokens `h [N, d]`; `noise [N, E]` is standard normal (scaled by 1/E here) or
    /// `None` for clean routing.
    pub fn route(&self, h: &Tensor, noise: Option<&Tensor>) -> Routing {
        let p = &self.params;
        let e = self.cfg.experts as f64;
        let logits = h.linear(p.get(self.router.0), Some(p.get(self.router.1)));
        let noisy = match noise {
            Some(eps) => &logits + eps / e,
            None => logits.shallow_clone(),
        };
        let probs = noisy.softmax(-1, noisy.kind());
        // Stable descending sort: among equal logits the lower expert index comes first.
        let (sorted, order) = noisy.detach().sort_stable(true, -1, true);
        let topk = order.narrow(1, 0, self.cfg.top_k as i64);
        let mask = noisy.zeros_like().detach().scatter_value(1, &topk, 1.0);
        let chosen = &probs * &mask;
        let weights = &chosen / chosen.sum_dim_intlist(-1, true, chosen.kind());
        Routing { logits, noisy, probs, topk, mask, weights, sorted }
    }

    /// The mixture `sum_e w_e expert_e(h)` for `h [N, d]`, `-> [N, d]`.
    pub fn experts(&self, h: &Tensor, r: &Routing) -> Tensor {
        match self.cfg.dispatch {
            Dispatch::Dense => self.experts_dense(h, &r.weights),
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
        let p = &self.params;
        let hid = self.cfg.expert_hidden as i64;
        let (w_in, b_in) = (p.get(self.expert_in.0), p.get(self.expert_in.1));
        let (w_out, b_out) = (p.get(self.expert_out.0), p.get(self.expert_out.1));
        let mut y = h.zeros_like();
        for e in 0..self.cfg.experts as i64 {
            let idx = r.mask.select(1, e).nonzero().view([-1]);
            if idx.numel() == 0 {
                continue;
            }
            let he = h.index_select(0, &idx);
            let u = he.linear(&w_in.narrow(0, e * hid, hid), Some(&b_in.narrow(0, e * hid, hid))).relu();
            let out = u.linear(&w_out.narrow(1, e * hid, hid), Some(&b_out.get(e)));
            let w = r.weights.select(1, e).index_select(0, &idx).unsqueeze(-1);
            y = y.index_add(0, &idx, &(out * w));
        }
        y
    }

    /// `obs [B, o]` -> mean and clamped log_std `[B, A]`, and the routing of its `B T` tokens.
    pub fn forward(&self, obs: &Tensor, noise: Option<&Tensor>) -> MoeOut {
        let bsz = obs.size()[0];
        let h = self.tokens(obs);
        let routing = self.route(&h, noise);
        let y = self.experts(&h, &routing).reshape([bsz, -1]);
        let out = y.linear(self.params.get(self.head.0), Some(self.params.get(self.head.1)));
        let a = self.act_dim as i64;
        let mean = out.narrow(1, 0, a);
        let log_std = out.narrow(1, a, a).clamp(self.log_std_range.0, self.log_std_range.1);
        MoeOut { mean, log_std, routing }
    }

    /// The load-balancing loss of SPEC §3 (Shazeer et al.'s estimator):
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
        let (e, k) = (self.cfg.experts as i64, self.cfg.top_k as i64);
        let kth = r.sorted.narrow(1, k - 1, 1).expand_as(&r.logits);
        let kplus1 =
            if k < e { r.sorted.narrow(1, k, 1).expand_as(&r.logits) } else { r.logits.full_like(f64::NEG_INFINITY) };
        kplus1.where_self(&r.mask.gt(0.5), &kth).detach()
    }

    /// The load loss with given thresholds (for gradient checks that hold them fixed).
    pub fn load_loss_given(&self, r: &Routing, thresholds: &Tensor) -> Tensor {
        let p = phi(&((&r.logits - thresholds) * self.cfg.experts as f64));
        let load = p.sum_dim_intlist(0, false, p.kind());
        let mean = load.mean(load.kind());
        let var = (&load - &mean).square().mean(load.kind());
        var / (mean.square() + 1e-10)
    }

    /// Multiply-adds per sample of a forward pass (dense: every expert on every token).
    pub fn macs(&self, dense: bool) -> usize {
        let (t, d, e, h, k) =
            (self.cfg.tokens, self.cfg.token_dim, self.cfg.experts, self.cfg.expert_hidden, self.cfg.top_k);
        let enc = self.encoder.macs(&self.params);
        let per_expert = 2 * d * h;
        enc + t * (d * e + if dense { e } else { k } * per_expert) + t * d * 2 * self.act_dim
    }
}

/// Routing statistics of a batch: the fraction of token slots routed to each expert, and the
/// mean entropy of the router's softmax.
pub fn routing_stats(mask: &Tensor, probs: &Tensor) -> (Vec<f64>, f64) {
    let slots = mask.sum(mask.kind()).double_value(&[]).max(1.0);
    let per = mask.sum_dim_intlist(0, false, mask.kind());
    let fracs = crate::params::tensor_to_vec(&per).iter().map(|&c| f64::from(c) / slots).collect();
    let probs = probs.detach();
    let entropy = -(&probs * (&probs + 1e-12).log()).sum_dim_intlist(-1, false, probs.kind()).mean(probs.kind());
    (fracs, entropy.double_value(&[]))
}
