//! The SAC losses' gradients against central finite differences, in f64 on a tiny network;
//! the TD target by hand; Polyak's edge cases.

#![allow(clippy::unwrap_used)]

mod common;

use tch::{Device, Kind, Tensor};

use sacmoe_agent::params::tensor_to_vec;
use sacmoe_agent::update::DeviceBatch;
use sacmoe_agent::Sac;
use sacmoe_core::config::SacConfig;
use sacmoe_core::replay::Batch;
use sacmoe_core::seed::stream;

const B: usize = 6;
const OBS: usize = 3;
const ACT: usize = 2;

fn tiny_config() -> SacConfig {
    SacConfig { actor_hidden: vec![8, 8], critic_hidden: vec![8, 8], ..SacConfig::default() }
}

fn tiny() -> Sac {
    tiny_with(&tiny_config())
}

fn tiny_with(cfg: &SacConfig) -> Sac {
    let sac = Sac::with_kind(OBS, ACT, cfg, &mut stream(1, "init"), Device::Cpu, Kind::Double);
    // Make the targets differ from the critics, so that mixing them up would show.
    let t: Vec<f32> =
        sac.critic_target.to_vec().iter().enumerate().map(|(i, v)| v + 0.05 * ((i % 7) as f32 - 3.0)).collect();
    sac.critic_target.load(&t).unwrap();
    sac
}

fn batch(sac: &Sac) -> DeviceBatch {
    use rand::Rng as _;
    let mut r = stream(2, "data");
    let mut v = |n: usize| (0..n).map(|_| r.random_range(-1.0f32..1.0)).collect::<Vec<_>>();
    let b = Batch {
        obs: v(B * OBS),
        actions: v(B * ACT),
        rewards: v(B),
        next_obs: v(B * OBS),
        terminated: vec![0.0, 1.0, 0.0, 0.0, 1.0, 0.0],
        // True modes for the router's mode loss (cuts [0.3, 0.7] give experts 0, 2, 1, ...).
        modes: (0..B).map(|i| Some([0.1, 1.0, 0.5][i % 3])).collect(),
    };
    DeviceBatch::new(&b, sac)
}

#[test]
fn critic_loss_gradient_matches_finite_differences() {
    let sac = tiny();
    let b = batch(&sac);
    let eps = sac.draw_noise(B, &mut stream(3, "update"));
    let alpha = Tensor::from_slice(&[0.3f64]);
    let target = sac.td_target(&b, &eps, &alpha);
    let grad = common::gradient(&sac.critic.params, &sac.critic_loss(&b, &target));
    common::check_gradient(
        &sac.critic.params,
        &grad,
        &|| tch::no_grad(|| sac.critic_loss(&b, &target).double_value(&[])),
        "critic loss",
    );
}

#[test]
fn actor_loss_gradient_matches_finite_differences() {
    let sac = tiny();
    let b = batch(&sac);
    let eps = sac.draw_noise(B, &mut stream(3, "update"));
    let alpha = Tensor::from_slice(&[0.3f64]);
    let loss = || {
        let (a, lp, _) = sac.sample_actions(&b.obs, &eps.pi, None);
        sac.actor_loss(&b, &a, &lp, &alpha, None).0
    };
    let grad = common::gradient(sac.actor.params(), &loss());
    common::check_gradient(sac.actor.params(), &grad, &|| tch::no_grad(|| loss().double_value(&[])), "critic loss");
}

#[test]
fn alpha_loss_gradient_is_minus_mean_of_log_pi_plus_target() {
    let sac = tiny();
    let b = batch(&sac);
    let eps = sac.draw_noise(B, &mut stream(3, "update"));
    let (_, lp, _) = sac.sample_actions(&b.obs, &eps.pi, None);
    let grad = common::gradient(&sac.log_alpha, &sac.alpha_loss(&lp));
    // The update's direct gradient is autograd's.
    let direct = tensor_to_vec(&sac.alpha_grad(&lp));
    assert!((direct[0] - grad[0]).abs() <= 1e-6 * grad[0].abs().max(1.0), "{direct:?} vs {grad:?}");
    let lp = tensor_to_vec(&lp);
    let expected = -(lp.iter().map(|&v| f64::from(v)).sum::<f64>() / B as f64 + sac.target_entropy);
    assert!((f64::from(grad[0]) - expected).abs() < 1e-5, "{} vs {expected}", grad[0]);
    assert_eq!(sac.target_entropy, -(ACT as f64), "target entropy defaults to -dim(A)");
    common::check_gradient(
        &sac.log_alpha,
        &grad,
        &|| {
            tch::no_grad(|| {
                sac.alpha_loss(&Tensor::from_slice(&lp).view([-1, 1]).to_kind(Kind::Double)).double_value(&[])
            })
        },
        "critic loss",
    );
}

#[test]
fn td_target_bootstraps_unless_terminated() {
    let sac = tiny();
    let b = batch(&sac);
    let eps = sac.draw_noise(B, &mut stream(3, "update"));
    let alpha = Tensor::from_slice(&[0.3f64]);
    let y = tensor_to_vec(&sac.td_target(&b, &eps, &alpha));
    // By hand: next actions from the actor, min over the *target* critics, minus alpha log pi.
    let (a2, lp2, _) = sac.sample_actions(&b.next_obs, &eps.next, None);
    let (q1, q2) = sac.critic.forward_with(&sac.critic_target, &b.next_obs, &a2);
    let (q1, q2, lp2) = (tensor_to_vec(&q1), tensor_to_vec(&q2), tensor_to_vec(&lp2));
    let r = tensor_to_vec(&b.rewards);
    let term = tensor_to_vec(&b.terminated);
    for i in 0..B {
        let soft = f64::from(q1[i].min(q2[i])) - 0.3 * f64::from(lp2[i]);
        let expected = f64::from(r[i]) + if term[i] == 1.0 { 0.0 } else { 0.99 * soft };
        assert!((f64::from(y[i]) - expected).abs() < 1e-5, "row {i}: {} vs {expected}", y[i]);
    }
}

#[test]
fn polyak_edge_cases() {
    let sac = tiny();
    let before = sac.critic_target.to_vec();
    sac.polyak(0.0);
    assert_eq!(sac.critic_target.to_vec(), before, "tau = 0 leaves the targets unchanged");
    sac.polyak(1.0);
    assert_eq!(sac.critic_target.to_vec(), sac.critic.params.to_vec(), "tau = 1 copies the critics");
    let sac = tiny();
    let (t0, c) = (sac.critic_target.to_vec(), sac.critic.params.to_vec());
    sac.polyak(0.25);
    for ((t1, t0), c) in sac.critic_target.to_vec().iter().zip(&t0).zip(&c) {
        assert!((t1 - (0.75 * t0 + 0.25 * c)).abs() < 1e-6);
    }
}

#[test]
fn an_update_moves_every_network() {
    let mut sac = tiny();
    let b = batch(&sac);
    let (a0, c0, t0, l0) =
        (sac.actor.params().to_vec(), sac.critic.params.to_vec(), sac.critic_target.to_vec(), sac.alpha());
    let mut noise = stream(4, "update");
    for _ in 0..50 {
        sac.update(&b, &mut noise);
    }
    assert_ne!(sac.actor.params().to_vec(), a0);
    assert_ne!(sac.critic.params.to_vec(), c0);
    assert_ne!(sac.critic_target.to_vec(), t0);
    assert_ne!(sac.alpha(), l0);
    assert_eq!(sac.n_updates, 50);
    assert_eq!((sac.actor_opt.step, sac.critic_opt.step, sac.alpha_opt.step), (50, 50, 50));
}

/// The critic's hand-written backward ([`TwinCritic::loss_and_grad`], what the update uses)
/// gives autograd's loss and gradient: to 1e-12 in f64, to float rounding in f32, and within
/// bf16's precision in bf16 (where both take the gradient through the bf16 copy); for one and
/// for three hidden layers.
#[test]
fn the_critics_hand_written_backward_equals_autograd() {
    use sacmoe_agent::nets::TwinCritic;
    let cases = [
        (Kind::Double, vec![8, 8], 1e-12, 1e-12),
        (Kind::Float, vec![64, 64], 1e-5, 1e-5),
        (Kind::Float, vec![32], 1e-5, 1e-5),
        (Kind::Float, vec![16, 24, 8], 1e-5, 1e-5),
        (Kind::BFloat16, vec![64, 64], 2e-2, 2e-2),
        // On oneDNN (the written-out passes; autograd's stay libtorch's): 256-wide, batch 256.
        (Kind::Float, vec![256, 256], 1e-5, 1e-5),
    ];
    for (kind, hidden, loss_tol, grad_tol) in cases {
        let store_kind = if kind == Kind::Double { Kind::Double } else { Kind::Float };
        let mut critic = TwinCritic::new(5, 3, &hidden, &mut stream(4, "init"), Device::Cpu, store_kind);
        if kind == Kind::BFloat16 {
            critic.params.set_compute(Kind::BFloat16);
        }
        let bsz = if hidden[0] == 256 { 256 } else { 33 };
        if bsz == 256 {
            critic.params.set_kernels(sacmoe_agent::kernels::KernelPath::Onednn);
        }
        let o = (store_kind, Device::Cpu);
        let (obs, act, y) = (Tensor::randn([bsz, 5], o), Tensor::randn([bsz, 3], o), Tensor::randn([bsz, 1], o));
        let (q1, q2) = critic.forward(&obs, &act);
        let loss = 0.5 * (q1.mse_loss(&y, tch::Reduction::Mean) + q2.mse_loss(&y, tch::Reduction::Mean));
        let inputs = critic.params.grad_inputs();
        let grads = Tensor::run_backward(&[&loss], &inputs, false, false);
        let auto = critic.params.flatten_grads(&grads);
        let (manual_loss, manual) = critic.loss_and_grad(&obs, &act, &y);
        let rel = |a: &Tensor, b: &Tensor| {
            f64::try_from((a - b).abs().max()).unwrap() / f64::try_from(b.abs().max()).unwrap().max(1e-30)
        };
        assert_eq!(manual.size(), auto.size());
        assert_eq!(manual.kind(), store_kind);
        assert!(rel(&manual_loss, &loss) < loss_tol, "{kind:?} {hidden:?}: loss");
        assert!(rel(&manual, &auto) < grad_tol, "{kind:?} {hidden:?}: gradient off by {}", rel(&manual, &auto));
        // Every parameter has a gradient (a misplaced piece would leave zeros or mismatch).
        let cos = f64::try_from((&manual * &auto).sum(store_kind)).unwrap()
            / (f64::try_from(manual.norm()).unwrap() * f64::try_from(auto.norm()).unwrap());
        assert!(cos > 0.999, "{kind:?} {hidden:?}: cosine {cos}");
    }
}

/// The actor's gradient with the backward pass written out ([`Sac::actor_loss_and_grad`], what
/// the update uses: through the critics for both actors, through SB3's MLP actor and its
/// squashed Gaussian too) is autograd's through [`Sac::actor_loss`], with the same actions,
/// log-probs and loss value: SAC and SAC-MoE in f64 (to 1e-12; SAC also with log_stds at the
/// clamp's bounds, SAC-MoE with each gate, router input and k, with and without routing noise
/// and load loss, with an expert that serves no token), SAC and SAC-MoE (with its load loss
/// and routing noise) in f32 and in bf16; and with twin
/// critics made equal, where
/// every `min` is a tie (torch splits its gradient in half: a tie rule whose shares do not sum
/// to one would double or drop the gradient).
#[test]
fn the_actors_hand_written_backward_equals_autograd() {
    use sacmoe_core::config::{Precision, RawConfig};
    let small = |algo: &str, precision: Precision| {
        let mut raw = RawConfig::default()
            .with_overrides(&[
                format!("algo={algo:?}"),
                "sac.actor_hidden=[32, 32]".into(),
                "sac.critic_hidden=[24, 16]".into(),
                "moe.encoder_hidden=[32]".into(),
                "moe.expert_hidden=16".into(),
            ])
            .unwrap();
        raw.sac.precision = precision;
        Sac::from_config(OBS, ACT, &raw, &mut stream(8, "init"), Device::Cpu)
    };
    // 256-wide layers: products over oneDNN's threshold even on a batch of B (6 x 256 x 256).
    let wide = |algo: &str| {
        let raw = RawConfig::default()
            .with_overrides(&[
                format!("algo={algo:?}"),
                "moe.encoder_hidden=[256]".into(),
                "sac.kernels=\"onednn\"".into(),
                "sac.precision=\"f32\"".into(),
            ])
            .unwrap();
        Sac::from_config(OBS, ACT, &raw, &mut stream(8, "init"), Device::Cpu)
    };
    let eps_of = |sac: &Sac| sac.draw_noise(B, &mut stream(3, "update"));
    let tied = {
        let sac = tiny();
        // Q2's parameters := Q1's (the stacked first layer's rows, then each [2, ...] pair).
        for t in sac.critic.params.grad_inputs() {
            tch::no_grad(|| {
                let n = t.size()[0];
                t.narrow(0, n / 2, n / 2).copy_(&t.narrow(0, 0, n / 2));
            });
        }
        sac.critic.params.refresh();
        let b = batch(&sac);
        let (a, _, _) = sac.sample_actions(&b.obs, &eps_of(&sac).pi, None);
        let (q1, q2) = sac.critic.forward(&b.obs, &a);
        assert_eq!(tensor_to_vec(&q1), tensor_to_vec(&q2), "the tied critics differ");
        sac
    };
    // Heads outside [-0.1, 0.1] are clamped: the clamp's gradient mask is exercised.
    let clamped = {
        let sac = tiny_with(&SacConfig { log_std_min: -0.1, log_std_max: 0.1, ..tiny_config() });
        let (_, log_std) = match &sac.actor {
            sacmoe_agent::policy::Policy::Mlp(actor) => actor.forward(&batch(&sac).obs),
            _ => unreachable!(),
        };
        let at_bound = tensor_to_vec(&log_std).iter().filter(|v| v.abs() == 0.1f32).count();
        assert!(at_bound > 0 && at_bound < B * ACT, "{at_bound} of the log_stds clamped");
        sac
    };
    // SAC-MoE in f64: each gate, each router input, with and without routing noise, k < E and
    // k = E, the load loss weighted, and an expert that serves no token.
    let moe64 = |sets: &[&str]| {
        let mut over: Vec<String> = [
            "algo=\"sac-moe\"",
            "sac.critic_hidden=[6]",
            "moe.tokens=3",
            "moe.token_dim=4",
            "moe.experts=4",
            "moe.top_k=2",
            "moe.expert_hidden=5",
            "moe.encoder_hidden=[7]",
            "moe.lambda_load=0.3",
        ]
        .iter()
        .map(|s| s.to_string())
        .collect();
        over.extend(sets.iter().map(|s| s.to_string()));
        let raw = RawConfig::default().with_overrides(&over).unwrap();
        Sac::from_config_with_kind(OBS, ACT, &raw, &mut stream(8, "init"), Device::Cpu, Kind::Double)
    };
    let starved = {
        // Expert 3's router row pushed far down: it is in no token's top 2.
        let sac = moe64(&["moe.routing_noise=false"]);
        let w = sac.actor.params().by_name("router.bias").unwrap();
        let _ = tch::no_grad(|| w.get(3).fill_(-50.0));
        sac.actor.params().refresh();
        let r = sac.actor.forward(&batch(&sac).obs, None).routing.unwrap();
        assert_eq!(r.mask.sum_dim_intlist(0, false, Kind::Double).double_value(&[3]), 0.0, "expert 3 serves no token");
        sac
    };
    let cases = [
        ("sac-moe f64", moe64(&[]), 1e-12),
        ("sac-moe f64, softmax gate", moe64(&["moe.gate=\"softmax\""]), 1e-12),
        ("sac-moe f64, k = 1 softmax gate", moe64(&["moe.gate=\"softmax\"", "moe.top_k=1"]), 1e-12),
        ("sac-moe f64, observation router", moe64(&["moe.router_input=\"observation\""]), 1e-12),
        (
            "sac-moe f64, router mode loss",
            moe64(&["moe.router_mode_loss=0.7", "moe.router_mode_cuts=[0.3, 0.7]"]),
            1e-12,
        ),
        (
            "sac-moe f64, router mode loss, k = 1 softmax gate, no load loss",
            moe64(&[
                "moe.router_mode_loss=2.0",
                "moe.router_mode_cuts=[0.3]",
                "moe.gate=\"softmax\"",
                "moe.top_k=1",
                "moe.lambda_load=0.0",
            ]),
            1e-12,
        ),
        (
            "sac-moe f64, no routing noise, no load loss",
            moe64(&["moe.routing_noise=false", "moe.lambda_load=0.0"]),
            1e-12,
        ),
        ("sac-moe f64, k = E", moe64(&["moe.top_k=4"]), 1e-12),
        ("sac-moe f64, an expert unused", starved, 1e-12),
        ("sac-moe f64, dense dispatch (autograd)", moe64(&["moe.dispatch=\"dense\""]), 1e-12),
        ("sac f64", tiny(), 1e-12),
        ("sac f64, log_std clamped", clamped, 1e-12),
        ("sac f64, tied critics", tied, 1e-12),
        ("sac f32", small("sac", Precision::F32), 1e-5),
        ("sac-moe f32", small("sac-moe", Precision::F32), 1e-5),
        ("sac bf16", small("sac", Precision::Bf16), 2e-2),
        ("sac-moe bf16", small("sac-moe", Precision::Bf16), 2e-2),
        // The hand-written passes on oneDNN, autograd's on libtorch's own products (the
        // operator has no backward): the same actions and gradients to f32 rounding.
        ("sac f32 onednn", wide("sac"), 1e-5),
        ("sac-moe f32 onednn", wide("sac-moe"), 1e-5),
    ];
    for (name, sac, tol) in cases {
        let b = batch(&sac);
        let eps = eps_of(&sac);
        let alpha = Tensor::from_slice(&[0.3f64]).to_kind(sac.kind);
        let (a, lp, r) = sac.sample_actions(&b.obs, &eps.pi, eps.route_pi.as_ref());
        let (loss, load) = sac.actor_loss(&b, &a, &lp, &alpha, r.as_ref());
        let auto = common::gradient(sac.actor.params(), &loss);
        let sample = sac.actor_sample(&b.obs, &eps.pi, eps.route_pi.as_ref());
        if name.ends_with("onednn") {
            assert!(sample.a.allclose(&a, 1e-5, 1e-5, false), "{name}: actions");
            assert!(sample.log_pi.allclose(&lp, 1e-4, 1e-4, false), "{name}: log-probs");
        } else {
            assert_eq!(tensor_to_vec(&sample.a), tensor_to_vec(&a), "{name}: actions");
            assert_eq!(tensor_to_vec(&sample.log_pi), tensor_to_vec(&lp), "{name}: log-probs");
        }
        let (manual_loss, manual_load, manual) = sac.actor_loss_and_grad(&b, &sample, &alpha);
        let manual = tensor_to_vec(&manual);
        let rel = |x: f64, y: f64| (x - y).abs() / y.abs().max(1e-30);
        assert!(rel(manual_loss.double_value(&[]), loss.double_value(&[])) < tol, "{name}: loss");
        assert_eq!(manual_load.is_some(), load.is_some(), "{name}: load loss");
        if let (Some(m), Some(l)) = (manual_load, load) {
            assert_eq!(m.double_value(&[]), l.double_value(&[]), "{name}: load loss");
        }
        assert_eq!(manual.len(), auto.len());
        let scale = auto.iter().map(|g| f64::from(g.abs())).fold(0.0, f64::max);
        let off = manual.iter().zip(&auto).map(|(m, a)| f64::from((m - a).abs())).fold(0.0, f64::max) / scale;
        assert!(off < tol, "{name}: gradient off by {off} of its largest entry");
        let dot: f64 = manual.iter().zip(&auto).map(|(m, a)| f64::from(*m) * f64::from(*a)).sum();
        let norm = |v: &[f32]| v.iter().map(|x| f64::from(*x).powi(2)).sum::<f64>().sqrt();
        let cos = dot / (norm(&manual) * norm(&auto));
        assert!(cos > 0.999, "{name}: cosine {cos}");
    }
}
