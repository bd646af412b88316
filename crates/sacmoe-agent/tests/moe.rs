//! The MoE actor: top-k routing and renormalisation by hand (ties included), the load loss by
//! hand and by finite differences, the whole SAC-MoE actor loss by finite differences, the
//! E = 1 / k = 1 reduction, invariance under permuting experts, dense = gathered dispatch.

#![allow(clippy::unwrap_used)]

mod common;

use tch::{Device, Kind, Tensor};

use sacmoe_agent::moe::MoeActor;
use sacmoe_agent::params::tensor_to_vec;
use sacmoe_agent::policy::Policy;
use sacmoe_agent::update::DeviceBatch;
use sacmoe_agent::Sac;
use sacmoe_core::config::{Algo, Dispatch, Gate, MoeConfig, RawConfig, RouterInput};
use sacmoe_core::replay::Batch;
use sacmoe_core::seed::stream;

fn t64(v: &[f64], shape: &[i64]) -> Tensor {
    Tensor::from_slice(v).view(shape)
}

/// An MoE actor with d = E = 4 whose router is the identity, so token values are the logits.
fn identity_router(k: usize, dispatch: Dispatch) -> MoeActor {
    let cfg = MoeConfig {
        tokens: 1,
        token_dim: 4,
        experts: 4,
        top_k: k,
        expert_hidden: 3,
        encoder_hidden: vec![5],
        dispatch,
        ..MoeConfig::default()
    };
    let m = MoeActor::new(2, 1, &cfg, (-20.0, 2.0), &mut stream(0, "init"), Device::Cpu, Kind::Double);
    m.params.set("router.weight", &Tensor::eye(4, (Kind::Double, Device::Cpu))).unwrap();
    m.params.set("router.bias", &Tensor::zeros([4], (Kind::Double, Device::Cpu))).unwrap();
    m
}

#[test]
fn top_k_and_renormalisation_by_hand_with_ties() {
    let m = identity_router(2, Dispatch::Dense);
    let h = t64(
        &[
            1.0, 3.0, 2.0, 0.5, /**/ 2.0, 2.0, 2.0, 1.0, /**/ 0.0, 0.0, 0.0, 0.0, /**/ -1.0, 5.0, 5.0,
            7.0,
        ],
        &[4, 4],
    );
    let r = m.route(&h, None);
    let topk: Vec<i64> = Vec::try_from(r.topk.reshape([-1])).unwrap();
    // Best first; ties go to the lower expert index.
    assert_eq!(topk, vec![1, 2, /**/ 0, 1, /**/ 0, 1, /**/ 3, 1]);
    let w = tensor_to_vec(&r.weights);
    let (e3, e2) = (3f64.exp(), 2f64.exp());
    let expected = [
        0.0,
        e3 / (e3 + e2),
        e2 / (e3 + e2),
        0.0, //
        0.5,
        0.5,
        0.0,
        0.0, //
        0.5,
        0.5,
        0.0,
        0.0, //
        0.0,
        5f64.exp() / (5f64.exp() + 7f64.exp()),
        0.0,
        7f64.exp() / (5f64.exp() + 7f64.exp()),
    ];
    for (i, (&got, &want)) in w.iter().zip(&expected).enumerate() {
        assert!((f64::from(got) - want).abs() < 1e-6, "weight {i}: {got} vs {want}");
        if want == 0.0 {
            assert_eq!(got, 0.0, "weight {i} outside the top-k must be exactly zero");
        }
    }
    for row in w.chunks(4) {
        assert!((row.iter().map(|&v| f64::from(v)).sum::<f64>() - 1.0).abs() < 1e-6);
    }
}

#[test]
fn a_nan_logit_ranks_last_and_the_selection_stays_a_permutation() {
    // NaN through the router's matrix product reaches every logit of its token (NaN * 0), so
    // single NaN logits come from the routing noise, which is added after it.
    let m = identity_router(2, Dispatch::Gathered);
    let h = t64(&[3.0, 1.0, 2.0, 0.0, /**/ 1.0, 5.0, 4.0, 1.0], &[2, 4]);
    let nan = f64::NAN;
    let r = m.route(&h, Some(&t64(&[nan, 0.0, 0.0, 0.0, /**/ 0.0, nan, nan, 0.0], &[2, 4])));
    let topk: Vec<i64> = Vec::try_from(r.topk.reshape([-1])).unwrap();
    assert_eq!(topk, vec![2, 1, /**/ 0, 3]);
    let mask = tensor_to_vec(&r.mask);
    assert_eq!(mask, vec![0.0, 1.0, 1.0, 0.0, /**/ 1.0, 0.0, 0.0, 1.0]);
}

#[test]
fn experts_outside_the_top_k_get_zero_gradient() {
    for dispatch in [Dispatch::Dense, Dispatch::Gathered] {
        let m = identity_router(2, dispatch);
        // One token choosing experts 1 and 2.
        let h = t64(&[1.0, 3.0, 2.0, 0.5], &[1, 4]);
        let r = m.route(&h, None);
        let y = m.experts(&h, &r).sum(Kind::Double);
        let names = ["experts.0.weight", "experts.0.bias", "experts.1.weight", "experts.1.bias"];
        let params: Vec<&Tensor> = names.iter().map(|n| m.params.by_name(n).unwrap()).collect();
        let grads = Tensor::run_backward(&[&y], &params, false, false);
        // experts.0.weight stacks experts along rows (3 each), experts.1.weight along columns.
        for e in 0..4i64 {
            let g_in = grads[0].narrow(0, 3 * e, 3).abs().sum(Kind::Double).double_value(&[]);
            let g_out = grads[2].narrow(1, 3 * e, 3).abs().sum(Kind::Double).double_value(&[])
                + grads[3].get(e).abs().sum(Kind::Double).double_value(&[]);
            if e == 1 || e == 2 {
                assert!(g_in > 0.0 || g_out > 0.0, "{dispatch:?}: chosen expert {e} gets a gradient");
            } else {
                assert_eq!((g_in, g_out), (0.0, 0.0), "{dispatch:?}: expert {e} is not chosen");
            }
        }
    }
}

fn libm_phi(x: f64) -> f64 {
    0.5 * (1.0 + libm::erf(x / std::f64::consts::SQRT_2))
}

#[test]
fn load_loss_by_hand() {
    // E = 4, k = 2, three tokens with fixed routing noise (scaled by 1/E inside the router).
    let m = identity_router(2, Dispatch::Dense);
    let z = [[1.0, 3.0, 2.0, 0.5], [0.2, -0.1, 0.4, 0.3], [2.0, 2.0, -1.0, 0.0]];
    let eps = [[0.4, -1.2, 0.3, 2.0], [-0.5, 0.1, 0.9, -0.2], [0.0, 0.0, 1.0, -1.0]];
    let flat = |a: &[[f64; 4]; 3]| a.iter().flatten().copied().collect::<Vec<_>>();
    let r = m.route(&t64(&flat(&z), &[3, 4]), Some(&t64(&flat(&eps), &[3, 4])));
    let got = m.load_loss(&r).double_value(&[]);

    // The formula of design §3, in f64.
    let mut load = [0.0f64; 4];
    for b in 0..3 {
        let noisy: Vec<f64> = (0..4).map(|e| z[b][e] + eps[b][e] / 4.0).collect();
        let mut sorted = noisy.clone();
        sorted.sort_by(|x, y| y.total_cmp(x));
        let (kth, kplus1) = (sorted[1], sorted[2]);
        let mut order: Vec<usize> = (0..4).collect();
        order.sort_by(|&i, &j| noisy[j].total_cmp(&noisy[i]).then(i.cmp(&j)));
        for e in 0..4 {
            let in_topk = order[..2].contains(&e);
            let thr = if in_topk { kplus1 } else { kth };
            load[e] += libm_phi((z[b][e] - thr) * 4.0);
        }
    }
    let mean = load.iter().sum::<f64>() / 4.0;
    let var = load.iter().map(|l| (l - mean).powi(2)).sum::<f64>() / 4.0;
    let expected = var / (mean * mean + 1e-10);
    assert!((got - expected).abs() < 1e-9, "{got} vs {expected}");
    assert!(expected > 0.01, "the example is not trivially balanced");
}

#[test]
fn load_loss_gradient_matches_finite_differences_with_the_noise_fixed() {
    // Through the encoder and the router, with the noise and the (constant) thresholds fixed.
    let sac = tiny_moe(Dispatch::Dense, 0.01);
    let m = moe_of(&sac);
    let mut r = stream(7, "data");
    let obs = sacmoe_agent::sac::normal(&mut r, 6, 3, Device::Cpu, Kind::Double);
    let noise = sacmoe_agent::sac::normal(&mut r, 12, 3, Device::Cpu, Kind::Double);
    let thr = m.load_thresholds(&m.forward(&obs, Some(&noise)).routing);
    let loss = || m.load_loss_given(&m.forward(&obs, Some(&noise)).routing, &thr);
    assert_eq!(loss().double_value(&[]), m.load_loss(&m.forward(&obs, Some(&noise)).routing).double_value(&[]));
    let g = common::gradient(&m.params, &loss());
    assert!(g.iter().any(|v| *v != 0.0), "the load loss reaches the router and encoder");
    common::check_gradient(&m.params, &g, &|| tch::no_grad(|| loss().double_value(&[])), "load loss");
}

fn tiny_moe(dispatch: Dispatch, lambda: f64) -> Sac {
    let mut raw = RawConfig { algo: Algo::SacMoe, ..RawConfig::default() };
    raw.sac.critic_hidden = vec![6];
    raw.moe = MoeConfig {
        tokens: 2,
        token_dim: 3,
        experts: 3,
        top_k: 2,
        expert_hidden: 4,
        encoder_hidden: vec![5],
        lambda_load: lambda,
        dispatch,
        ..MoeConfig::default()
    };
    Sac::from_config_with_kind(3, 2, &raw, &mut stream(1, "init"), Device::Cpu, Kind::Double)
}

fn batch(sac: &Sac, n: usize) -> DeviceBatch {
    use rand::Rng as _;
    let mut r = stream(2, "data");
    let mut v = |k: usize| (0..k).map(|_| r.random_range(-1.0f32..1.0)).collect::<Vec<_>>();
    let b = Batch {
        obs: v(n * 3),
        actions: v(n * 2),
        rewards: v(n),
        next_obs: v(n * 3),
        terminated: vec![0.0; n],
        modes: vec![],
    };
    DeviceBatch::new(&b, sac)
}

#[test]
fn whole_actor_loss_gradient_matches_finite_differences() {
    for dispatch in [Dispatch::Dense, Dispatch::Gathered] {
        // lambda_load = 0: the load term's thresholds move with the parameters under finite
        // differences but are constants of the analytic gradient; it is checked on its own above.
        let sac = tiny_moe(dispatch, 0.0);
        let b = batch(&sac, 5);
        let eps = sac.draw_noise(5, &mut stream(3, "update"));
        assert!(eps.route_pi.is_some(), "routing noise is drawn for updates");
        let alpha = Tensor::from_slice(&[0.3f64]);
        let loss = || {
            let (a, lp, routing) = sac.sample_actions(&b.obs, &eps.pi, eps.route_pi.as_ref());
            let (loss, load) = sac.actor_loss(&b, &a, &lp, &alpha, routing.as_ref());
            assert!(load.is_some());
            loss
        };
        let g = common::gradient(sac.actor.params(), &loss());
        common::check_gradient(sac.actor.params(), &g, &|| tch::no_grad(|| loss().double_value(&[])), "actor loss");
    }
}

#[test]
fn dense_and_gathered_dispatch_agree() {
    let (dense, gathered) = (tiny_moe(Dispatch::Dense, 0.01), tiny_moe(Dispatch::Gathered, 0.01));
    assert_eq!(dense.actor.params().to_vec(), gathered.actor.params().to_vec());
    let b = batch(&dense, 7);
    let eps = dense.draw_noise(7, &mut stream(3, "update"));
    let alpha = Tensor::from_slice(&[0.3f64]);
    let run = |sac: &Sac| {
        let (a, lp, routing) = sac.sample_actions(&b.obs, &eps.pi, eps.route_pi.as_ref());
        let (loss, _) = sac.actor_loss(&b, &a, &lp, &alpha, routing.as_ref());
        (tensor_to_vec(&a), common::gradient(sac.actor.params(), &loss))
    };
    let ((a1, g1), (a2, g2)) = (run(&dense), run(&gathered));
    for (x, y) in a1.iter().zip(&a2).chain(g1.iter().zip(&g2)) {
        assert!((x - y).abs() < 1e-6, "{x} vs {y}");
    }
}

fn moe_of(sac: &Sac) -> &MoeActor {
    match &sac.actor {
        Policy::Moe(m) => m,
        Policy::Mlp(_) => panic!("not an MoE actor"),
    }
}

#[test]
fn one_expert_top_one_is_the_network_without_a_router() {
    let mut raw = RawConfig { algo: Algo::SacMoe, ..RawConfig::default() };
    raw.moe = MoeConfig {
        tokens: 3,
        token_dim: 4,
        experts: 1,
        top_k: 1,
        expert_hidden: 5,
        encoder_hidden: vec![6],
        ..MoeConfig::default()
    };
    let sac = Sac::from_config_with_kind(3, 2, &raw, &mut stream(1, "init"), Device::Cpu, Kind::Double);
    let m = moe_of(&sac);
    let obs = sacmoe_agent::sac::normal(&mut stream(5, "x"), 4, 3, Device::Cpu, Kind::Double);
    let noise = sacmoe_agent::sac::normal(&mut stream(6, "x"), 12, 1, Device::Cpu, Kind::Double);
    // Encoder, the one expert on every token, head: written out from the parameters.
    let p = |n: &str| m.params.by_name(n).unwrap().shallow_clone();
    let h = m.tokens(&obs); // [B T, d]
    let u = h.linear(&p("experts.0.weight"), Some(&p("experts.0.bias"))).relu();
    let y = u.linear(&p("experts.1.weight"), Some(&p("experts.1.bias").view([4]))).reshape([4, 12]);
    let out = y.linear(&p("head.weight"), Some(&p("head.bias")));
    for noise in [None, Some(&noise)] {
        let got = m.forward(&obs, noise);
        let want_mean = tensor_to_vec(&out.narrow(1, 0, 2));
        let want_log_std = tensor_to_vec(&out.narrow(1, 2, 2));
        assert_eq!(tensor_to_vec(&got.mean), want_mean);
        assert_eq!(tensor_to_vec(&got.log_std), want_log_std);
        assert_eq!(m.load_loss(&got.routing).double_value(&[]), 0.0, "one expert is always balanced");
    }
}

#[test]
fn permuting_experts_with_the_router_rows_leaves_actions_unchanged() {
    let sac = tiny_moe(Dispatch::Dense, 0.01);
    let m = moe_of(&sac);
    let obs = sacmoe_agent::sac::normal(&mut stream(5, "x"), 6, 3, Device::Cpu, Kind::Double);
    let before = m.forward(&obs, None);
    let perm = Tensor::from_slice(&[2i64, 0, 1]);
    let p = |n: &str| m.params.by_name(n).unwrap().detach().copy();
    let (e, hid) = (3i64, 4i64);
    // Router rows and biases, each expert's stacked rows of layer one, layer two's batch entries.
    m.params.set("router.weight", &p("router.weight").index_select(0, &perm)).unwrap();
    m.params.set("router.bias", &p("router.bias").index_select(0, &perm)).unwrap();
    let rows =
        |w: Tensor| Tensor::cat(&(0..e).map(|i| w.narrow(0, perm.int64_value(&[i]) * hid, hid)).collect::<Vec<_>>(), 0);
    m.params.set("experts.0.weight", &rows(p("experts.0.weight"))).unwrap();
    m.params.set("experts.0.bias", &rows(p("experts.0.bias"))).unwrap();
    let cols =
        |w: Tensor| Tensor::cat(&(0..e).map(|i| w.narrow(1, perm.int64_value(&[i]) * hid, hid)).collect::<Vec<_>>(), 1);
    m.params.set("experts.1.weight", &cols(p("experts.1.weight"))).unwrap();
    m.params.set("experts.1.bias", &p("experts.1.bias").index_select(0, &perm)).unwrap();
    let after = m.forward(&obs, None);
    for (x, y) in tensor_to_vec(&before.mean).iter().zip(&tensor_to_vec(&after.mean)) {
        assert!((x - y).abs() < 1e-6, "{x} vs {y}");
    }
    for (x, y) in tensor_to_vec(&before.log_std).iter().zip(&tensor_to_vec(&after.log_std)) {
        assert!((x - y).abs() < 1e-6, "{x} vs {y}");
    }
    assert_ne!(
        tensor_to_vec(&before.routing.weights),
        tensor_to_vec(&after.routing.weights),
        "the permutation did something"
    );
}

#[test]
fn rollouts_route_cleanly_and_deterministically() {
    let sac = tiny_moe(Dispatch::Dense, 0.01);
    let obs = [0.3f32, -0.2, 0.9];
    assert_eq!(sac.act(&obs, None), sac.act(&obs, None));
    assert_eq!(sac.act(&obs, Some(&mut stream(1, "p"))), sac.act(&obs, Some(&mut stream(1, "p"))));
    // Routing noise changes the training forward pass (so it is really applied there).
    let m = moe_of(&sac);
    let x = Tensor::from_slice(&obs).view([1, 3]).to_kind(Kind::Double);
    let noise = sacmoe_agent::sac::normal(&mut stream(9, "x"), 2, 3, Device::Cpu, Kind::Double) * 5.0;
    assert_ne!(
        tensor_to_vec(&m.forward(&x, None).routing.noisy),
        tensor_to_vec(&m.forward(&x, Some(&noise)).routing.noisy)
    );
    assert_eq!(tensor_to_vec(&m.forward(&x, None).mean), tensor_to_vec(&m.forward(&x, None).mean));
}

#[test]
fn routing_api_reports_choices_and_weights_per_token() {
    let sac = tiny_moe(Dispatch::Gathered, 0.01);
    let obs = [0.3f32, -0.2, 0.9, /**/ -1.0, 0.5, 0.1];
    let r = sac.routing(&obs).unwrap();
    assert_eq!((r.batch, r.tokens, r.top_k), (2, 2, 2));
    assert_eq!(r.experts.len(), 8);
    for tok in 0..4 {
        let e = &r.experts[2 * tok..2 * tok + 2];
        assert!(e[0] != e[1] && e.iter().all(|&x| x < 3));
        let w = &r.weights[2 * tok..2 * tok + 2];
        assert!((w[0] + w[1] - 1.0).abs() < 1e-6 && w[0] >= w[1]);
    }
    let plain = Sac::new(3, 2, &sacmoe_core::config::SacConfig::default(), &mut stream(0, "init"), Device::Cpu);
    assert!(plain.routing(&obs).is_none());
}

#[test]
fn logit_margins_by_hand() {
    // E = 4, k = 2: sorted rows (3, 1, 0.5, 0) and (2, 2, 2, -1); margins (1 - 0.5) * 4, 0.
    let z = t64(&[0.0, 3.0, 0.5, 1.0, 2.0, -1.0, 2.0, 2.0], &[2, 4]);
    assert_eq!(sacmoe_agent::moe::logit_margins(&z, 2), vec![2.0, 0.0]);
    assert_eq!(sacmoe_agent::moe::logit_margins(&z, 1), vec![8.0, 0.0]);
    assert!(sacmoe_agent::moe::logit_margins(&z, 4).is_empty(), "k = E decides nothing");
}

#[test]
fn router_health_measures_without_changing_anything() {
    for lambda in [0.0, 0.01] {
        let mut sac = tiny_moe(Dispatch::Gathered, lambda);
        let b = batch(&sac, 9);
        sac.update(&b, &mut stream(4, "update"));
        let before: Vec<Vec<f32>> = [sac.actor.params(), &sac.critic.params].iter().map(|p| p.to_vec()).collect();
        let h = sac.router_health(&b, &mut stream(5, "health")).unwrap();
        let again = sac.router_health(&b, &mut stream(5, "health")).unwrap();
        assert_eq!(h, again, "the same stream, the same measurement");
        let after: Vec<Vec<f32>> = [sac.actor.params(), &sac.critic.params].iter().map(|p| p.to_vec()).collect();
        assert_eq!(before, after, "no parameter moves");
        assert!(h.grad_actor > 0.0 && h.expert_spread > 0.0, "{h:?}");
        assert_eq!(h.grad_load == 0.0, lambda == 0.0, "the load loss's share of the gradient: {h:?}");
        // The margin is the clean routing's, by hand from the logits.
        let m = moe_of(&sac);
        let clean = m.route(&m.router_input(&b.obs, &m.tokens(&b.obs)), None);
        let by_hand = sacmoe_agent::moe::logit_margins(&clean.logits, 2);
        let mean = by_hand.iter().sum::<f64>() / by_hand.len() as f64;
        assert!((h.margin - mean).abs() < 1e-9, "{} vs {mean}", h.margin);
    }
}

#[test]
fn an_observation_router_routes_every_token_of_a_state_alike_and_its_gradient_checks() {
    let mut sac = tiny_moe(Dispatch::Gathered, 0.0);
    let mut raw = RawConfig { algo: Algo::SacMoe, ..RawConfig::default() };
    raw.sac.critic_hidden = vec![6];
    raw.moe = MoeConfig { router_input: RouterInput::Observation, ..moe_of(&sac).cfg.clone() };
    sac = Sac::from_config_with_kind(3, 2, &raw, &mut stream(1, "init"), Device::Cpu, Kind::Double);
    let b = batch(&sac, 5);
    let m = moe_of(&sac);
    let r = m.route(&m.router_input(&b.obs, &m.tokens(&b.obs)), None);
    let logits: Vec<f64> = Vec::try_from(r.logits.reshape([-1])).unwrap();
    for state in logits.chunks(2 * 3) {
        assert_eq!(state[..3], state[3..], "the state's two tokens get the same logits");
    }
    let eps = sac.draw_noise(5, &mut stream(3, "update"));
    let alpha = Tensor::from_slice(&[0.3f64]);
    let loss = || {
        let (a, lp, routing) = sac.sample_actions(&b.obs, &eps.pi, eps.route_pi.as_ref());
        sac.actor_loss(&b, &a, &lp, &alpha, routing.as_ref()).0
    };
    let g = common::gradient(sac.actor.params(), &loss());
    common::check_gradient(sac.actor.params(), &g, &|| tch::no_grad(|| loss().double_value(&[])), "actor loss");
}

/// With k = 1 the paper's renormalised weight is 1 whatever the logits, so the actor loss gives
/// the router no gradient at all; the softmax gate [ours] keeps softmax(z~) on the chosen
/// expert, its weights are that by hand, the router gets a gradient, and it checks against
/// finite differences.
#[test]
fn with_one_expert_per_token_only_the_softmax_gate_trains_the_router() {
    let mut grads = Vec::new();
    for gate in [Gate::Renormalised, Gate::Softmax] {
        let mut raw = RawConfig { algo: Algo::SacMoe, ..RawConfig::default() };
        raw.sac.critic_hidden = vec![6];
        raw.moe =
            MoeConfig { top_k: 1, gate, lambda_load: 0.0, ..moe_of(&tiny_moe(Dispatch::Gathered, 0.0)).cfg.clone() };
        let sac = Sac::from_config_with_kind(3, 2, &raw, &mut stream(1, "init"), Device::Cpu, Kind::Double);
        let b = batch(&sac, 5);
        let m = moe_of(&sac);
        let r = m.route(&m.router_input(&b.obs, &m.tokens(&b.obs)), None);
        let by_hand = match gate {
            Gate::Renormalised => r.mask.shallow_clone(),
            Gate::Softmax => r.logits.softmax(-1, Kind::Double) * &r.mask,
        };
        assert!(f64::try_from((&r.weights - by_hand).abs().max()).unwrap() < 1e-12, "{gate:?} weights by hand");
        let eps = sac.draw_noise(5, &mut stream(3, "update"));
        let alpha = Tensor::from_slice(&[0.3f64]);
        let loss = || {
            let (a, lp, routing) = sac.sample_actions(&b.obs, &eps.pi, eps.route_pi.as_ref());
            sac.actor_loss(&b, &a, &lp, &alpha, routing.as_ref()).0
        };
        let router = Tensor::run_backward(&[loss()], &m.router_params(), false, false);
        let size = |g: &Tensor| if g.defined() { g.abs().sum(Kind::Double).double_value(&[]) } else { 0.0 };
        grads.push(router.iter().map(size).sum::<f64>());
        if gate == Gate::Softmax {
            let g = common::gradient(sac.actor.params(), &loss());
            common::check_gradient(sac.actor.params(), &g, &|| tch::no_grad(|| loss().double_value(&[])), "actor loss");
        }
    }
    assert_eq!(grads[0], 0.0, "renormalised top-1: the router's gradient");
    assert!(grads[1] > 1e-6, "softmax gate: the router's gradient {}", grads[1]);
}

/// `moe.router_init_scale` [ours] scales the router's initial weights and bias alone: at 0.1
/// they are a tenth of the default's, every other parameter is the default's bit for bit; at
/// 0 every token's logits are equal (the routing noise alone picks at first).
#[test]
fn the_router_init_scale_scales_the_router_alone() {
    let make = |scale: f64| {
        let mut raw = RawConfig { algo: Algo::SacMoe, ..RawConfig::default() };
        raw.sac.critic_hidden = vec![6];
        raw.moe = MoeConfig { router_init_scale: scale, ..moe_of(&tiny_moe(Dispatch::Gathered, 0.0)).cfg.clone() };
        Sac::from_config_with_kind(3, 2, &raw, &mut stream(1, "init"), Device::Cpu, Kind::Double)
    };
    let (base, tenth, zero) = (make(1.0), make(0.1), make(0.0));
    let store = |s: &Sac| {
        s.actor
            .params()
            .names()
            .iter()
            .cloned()
            .zip(s.actor.params().params().iter().map(tensor_to_vec))
            .collect::<Vec<_>>()
    };
    for ((name, b), (_, t)) in store(&base).into_iter().zip(store(&tenth)) {
        if name.starts_with("router.") {
            for (x, y) in b.iter().zip(&t) {
                assert!((y - 0.1 * x).abs() <= 1e-7 * x.abs().max(1.0), "{name}: {y} is not a tenth of {x}");
            }
            assert!(b.iter().any(|x| *x != 0.0), "{name} is drawn");
        } else {
            assert_eq!(b, t, "{name} does not depend on the router's scale");
        }
    }
    let b = batch(&zero, 4);
    let m = moe_of(&zero);
    let r = m.route(&m.router_input(&b.obs, &m.tokens(&b.obs)), None);
    let logits: Vec<f64> = Vec::try_from(r.logits.reshape([-1])).unwrap();
    assert!(logits.iter().all(|z| *z == 0.0), "{logits:?}");
    let mut raw = RawConfig { algo: Algo::SacMoe, ..RawConfig::default() };
    raw.moe.router_init_scale = -1.0;
    assert!(raw.validate().unwrap_err().to_string().contains("moe.router_init_scale"));
}

/// `moe.router_mode_loss` [ours] by hand: two states of two tokens each, the router the
/// identity (token values are the logits), targets experts 2 and 0; the loss is minus the mean
/// over states of the log of the state's softmax mass (averaged over its tokens) on its target.
/// The cuts give each mode its expert, and bad cuts are refused by name.
#[test]
fn the_router_mode_loss_by_hand() {
    let cfg = MoeConfig {
        tokens: 2,
        token_dim: 4,
        experts: 4,
        expert_hidden: 3,
        encoder_hidden: vec![5],
        ..MoeConfig::default()
    };
    let m = MoeActor::new(2, 1, &cfg, (-20.0, 2.0), &mut stream(0, "init"), Device::Cpu, Kind::Double);
    m.params.set("router.weight", &Tensor::eye(4, (Kind::Double, Device::Cpu))).unwrap();
    m.params.set("router.bias", &Tensor::zeros([4], (Kind::Double, Device::Cpu))).unwrap();
    let z = [[1.0, 3.0, 2.0, 0.5], [0.0, 0.0, 0.0, 0.0], [-1.0, 5.0, 5.0, 7.0], [2.0, -2.0, 1.0, 0.0]];
    let h = t64(&z.concat(), &[4, 4]);
    let r = m.route(&h, None);
    let softmax = |row: &[f64; 4], j: usize| row[j].exp() / row.iter().map(|x| x.exp()).sum::<f64>();
    let mass = |state: usize, j: usize| (softmax(&z[2 * state], j) + softmax(&z[2 * state + 1], j)) / 2.0;
    let expected = -(mass(0, 2).ln() + mass(1, 0).ln()) / 2.0;
    let targets = Tensor::from_slice(&[2i64, 0]);
    let loss = m.mode_loss(&r, &targets).double_value(&[]);
    assert!((loss - expected).abs() < 1e-12, "{loss} against {expected} by hand");
    let (again, grad) = m.mode_loss_and_logit_grad(&r, &targets, 0.5);
    assert_eq!(again.double_value(&[]), loss);
    assert_eq!(grad.size(), vec![4, 4]);

    let cuts = MoeConfig { router_mode_cuts: vec![0.2, 0.5, 0.8], ..MoeConfig::default() };
    let experts: Vec<usize> = [0.01, 0.2, 0.3, 0.5, 0.79, 0.8, 1.0].iter().map(|&mu| cuts.mode_expert(mu)).collect();
    assert_eq!(experts, vec![0, 1, 1, 2, 2, 3, 3]);
    for (cuts, needle) in [
        (vec![], "must give 1 to 3 frictions"),
        (vec![0.1, 0.2, 0.3, 0.4], "must give 1 to 3 frictions"),
        (vec![0.5, 0.2], "strictly ascending"),
        (vec![f64::NAN], "finite"),
    ] {
        let mut raw = RawConfig { algo: Algo::SacMoe, ..RawConfig::default() };
        raw.moe.router_mode_loss = 1.0;
        raw.moe.router_mode_cuts = cuts;
        let err = raw.validate().unwrap_err().to_string();
        assert!(err.contains("moe.router_mode_cuts") && err.contains(needle), "{err}");
    }
    let mut raw = RawConfig { algo: Algo::SacMoe, ..RawConfig::default() };
    raw.moe.router_mode_loss = -1.0;
    assert!(raw.validate().unwrap_err().to_string().contains("moe.router_mode_loss"));
}
