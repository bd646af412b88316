//! `sac.precision = "bf16"`: the update's products really run in bfloat16 (the values move, by
//! about bf16's rounding and no more) while acting stays f32, gradients reach the f32 parameters, reruns are bit-identical,
//! resume and save -> load hold, and the agents still learn. Skipped (with a line saying so)
//! on a CPU without bf16 instructions, where training refuses bf16.

#![allow(clippy::unwrap_used)]

mod common;
use common::{opts, progress};

use tch::{Device, Kind, Tensor};

use sacmoe_agent::checkpoint::Checkpoint;
use sacmoe_agent::device::cpu_has_bf16;
use sacmoe_agent::eval::eval_seed_base;
use sacmoe_agent::eval::evaluate;
use sacmoe_agent::params::tensor_to_vec;
use sacmoe_agent::policy::Policy;
use sacmoe_agent::run_folder::{load_agent, make_env};
use sacmoe_agent::train;
use sacmoe_agent::update::DeviceBatch;
use sacmoe_agent::Sac;
use sacmoe_core::config::{Precision, RawConfig};
use sacmoe_core::replay::Batch;
use sacmoe_core::seed::stream;
use sacmoe_core::ResetOptions;

fn bf16_here() -> bool {
    let ok = cpu_has_bf16();
    if !ok {
        eprintln!("skipped: this CPU has no bf16 instructions (bf16 training is refused here)");
    }
    ok
}

/// SAC (or SAC-MoE) at the paper's network sizes on `obs`-dimensional observations.
fn agent(algo: &str, precision: Precision, obs: usize, act: usize) -> Sac {
    let mut raw = RawConfig::default().with_overrides(&[format!("algo={algo:?}")]).unwrap();
    raw.sac.precision = precision;
    Sac::from_config(obs, act, &raw, &mut stream(5, "init"), Device::Cpu)
}

fn batch(sac: &Sac, n: usize) -> DeviceBatch {
    use rand::Rng as _;
    let mut r = stream(6, "data");
    let mut v = |k: usize| (0..k).map(|_| r.random_range(-1.0f32..1.0)).collect::<Vec<_>>();
    let b = Batch {
        obs: v(n * sac.obs_dim),
        actions: v(n * sac.act_dim),
        rewards: v(n),
        next_obs: v(n * sac.obs_dim),
        terminated: vec![0.0; n],
        modes: vec![],
    };
    DeviceBatch::new(&b, sac)
}

fn max_rel_diff(a: &[f32], b: &[f32]) -> f64 {
    let scale = a.iter().map(|x| f64::from(x.abs())).fold(0.0, f64::max).max(1e-12);
    a.iter().zip(b).map(|(x, y)| f64::from((x - y).abs())).fold(0.0, f64::max) / scale
}

fn cosine(a: &[f32], b: &[f32]) -> f64 {
    let dot: f64 = a.iter().zip(b).map(|(x, y)| f64::from(*x) * f64::from(*y)).sum();
    let norm = |v: &[f32]| v.iter().map(|x| f64::from(*x).powi(2)).sum::<f64>().sqrt();
    dot / (norm(a) * norm(b))
}

#[test]
fn bf16_products_differ_from_f32_by_rounding_only() {
    if !bf16_here() {
        return;
    }
    for algo in ["sac", "sac-moe"] {
        let (f, h) = (agent(algo, Precision::F32, 17, 6), agent(algo, Precision::Bf16, 17, 6));
        assert_eq!(f.actor.params().to_vec(), h.actor.params().to_vec(), "{algo}: same initial parameters");
        let (bf, bh) = (batch(&f, 256), batch(&h, 256));
        // Critic values and the actor's mean: not bit-equal (else the bf16 path is not taken),
        // within a few bf16 roundings (8 significant bits) of the f32 ones.
        let (qf, _) = f.critic.forward(&bf.obs, &bf.actions);
        let (qh, _) = h.critic.forward(&bh.obs, &bh.actions);
        assert_eq!(qh.kind(), Kind::Float, "the critic's values come back in f32");
        let (qf, qh) = (tensor_to_vec(&qf), tensor_to_vec(&qh));
        let d = max_rel_diff(&qf, &qh);
        assert!(d > 0.0 && d < 0.03, "{algo}: critic values differ by {d} (relative to their largest)");
        match (&f.actor, &h.actor) {
            (Policy::Moe(mf), Policy::Moe(mh)) => {
                // The encoder's tokens move by rounding; a token near a tie between experts may
                // switch experts (the mixture is discontinuous there), but few do.
                let d = max_rel_diff(&tensor_to_vec(&mf.tokens(&bf.obs)), &tensor_to_vec(&mh.tokens(&bh.obs)));
                assert!(d > 0.0 && d < 0.03, "{algo}: tokens differ by {d}");
                // The update's routing in bf16 moves by rounding: few tokens switch experts.
                let (rf, rh) = (mf.route(&mf.tokens(&bf.obs), None), mh.route(&mh.tokens(&bh.obs), None));
                let same = rf.topk.eq_tensor(&rh.topk).sum(Kind::Int64).int64_value(&[]);
                assert!(
                    same > 0 && same as f64 > 0.95 * rf.topk.numel() as f64,
                    "{algo}: {same} of {} choices agree",
                    rf.topk.numel()
                );
            }
            _ => {
                let mf = tensor_to_vec(&f.actor.forward(&bf.obs, None).mean);
                let mh = tensor_to_vec(&h.actor.forward(&bh.obs, None).mean);
                let d = max_rel_diff(&mf, &mh);
                assert!(d > 0.0 && d < 0.03, "{algo}: actor means differ by {d}");
            }
        }
        // Acting reads the f32 parameters with f32 products: actions (deterministic and
        // sampled) and the analysis's routing are the f32 agent's, bit for bit.
        let obs = tensor_to_vec(&bf.obs);
        assert_eq!(f.act_batch(&obs), h.act_batch(&obs), "{algo}: deterministic actions in f32");
        let one = &obs[..f.obs_dim];
        let (mut nf, mut nh) = (stream(8, "rollout"), stream(8, "rollout"));
        assert_eq!(f.act(one, Some(&mut nf)), h.act(one, Some(&mut nh)), "{algo}: sampled action in f32");
        assert_eq!(f.routing(&obs), h.routing(&obs), "{algo}: the analysis's routing in f32");
        // Gradients flow through the casts into the f32 parameters and point the same way.
        let eps_f = f.draw_noise(256, &mut stream(7, "update"));
        let eps_h = h.draw_noise(256, &mut stream(7, "update"));
        let alpha = Tensor::from_slice(&[0.2f32]);
        for (name, lf, lh, store_f, store_h) in [
            (
                "critic",
                f.critic_loss(&bf, &f.td_target(&bf, &eps_f, &alpha)),
                h.critic_loss(&bh, &h.td_target(&bh, &eps_h, &alpha)),
                &f.critic.params,
                &h.critic.params,
            ),
            (
                "actor",
                {
                    let (a, lp, r) = f.sample_actions(&bf.obs, &eps_f.pi, eps_f.route_pi.as_ref());
                    f.actor_loss(&bf, &a, &lp, &alpha, r.as_ref()).0
                },
                {
                    let (a, lp, r) = h.sample_actions(&bh.obs, &eps_h.pi, eps_h.route_pi.as_ref());
                    h.actor_loss(&bh, &a, &lp, &alpha, r.as_ref()).0
                },
                f.actor.params(),
                h.actor.params(),
            ),
        ] {
            assert_eq!(lh.kind(), Kind::Float, "{algo} {name}: the loss is computed in f32");
            let (vf, vh) = (lf.double_value(&[]), lh.double_value(&[]));
            assert!((vf - vh).abs() <= 0.02 * vf.abs().max(1e-3), "{algo} {name} loss: f32 {vf}, bf16 {vh}");
            let (gf, gh) = (common::gradient(store_f, &lf), common::gradient(store_h, &lh));
            let c = cosine(&gf, &gh);
            assert!(c > 0.99 && gf != gh, "{algo} {name}: gradient cosine {c} between f32 and bf16");
        }
    }
}

#[test]
fn bf16_updates_keep_f32_parameters_and_reruns_are_bit_identical() {
    if !bf16_here() {
        return;
    }
    for algo in ["sac", "sac-moe"] {
        let run = || {
            let mut sac = agent(algo, Precision::Bf16, 17, 6);
            let b = batch(&sac, 64);
            let mut noise = stream(8, "update");
            for _ in 0..5 {
                sac.update(&b, &mut noise);
            }
            sac
        };
        let (a, b) = (run(), run());
        assert_eq!(a.actor.params().flat().kind(), Kind::Float, "master weights stay f32");
        assert_eq!(a.critic_opt.exp_avg.kind(), Kind::Float, "Adam's moments stay f32");
        assert_eq!(a.actor.params().to_vec(), b.actor.params().to_vec(), "{algo}: actor");
        assert_eq!(a.critic.params.to_vec(), b.critic.params.to_vec(), "{algo}: critics");
        assert_eq!(a.critic_target.to_vec(), b.critic_target.to_vec(), "{algo}: targets");
        assert_ne!(a.actor.params().to_vec(), agent(algo, Precision::Bf16, 17, 6).actor.params().to_vec());
        // The bf16 copies the products read are the current values after every kind of change.
        let fresh = |store: &sacmoe_agent::params::ParamStore, what: &str| {
            let copy = store.compute_flat().unwrap_or_else(|| panic!("{algo} {what}: no bf16 copy"));
            assert_eq!(copy.kind(), Kind::BFloat16);
            assert!(copy.equal(&store.flat().to_kind(Kind::BFloat16)), "{algo} {what}: stale bf16 copy");
        };
        fresh(a.actor.params(), "actor after Adam");
        fresh(&a.critic.params, "critics after Adam");
        fresh(&a.critic_target, "targets after Polyak");
        // A bf16 agent saved and loaded acts as before (the checkpoint holds the f32 values).
        let d = tempfile::tempdir().unwrap();
        let path = d.path().join("x.ckpt");
        let mut raw = RawConfig::default().with_overrides(&[format!("algo={algo:?}")]).unwrap();
        raw.sac.precision = Precision::Bf16;
        Checkpoint::from_agent(&a, raw.to_toml(), serde_json::json!({})).save(&path).unwrap();
        let mut back = agent(algo, Precision::Bf16, 17, 6);
        Checkpoint::load(&path).unwrap().restore_agent(&mut back, &path).unwrap();
        fresh(back.actor.params(), "actor after loading");
        fresh(&back.critic_target, "targets after loading");
        let obs: Vec<f32> = (0..17).map(|i| i as f32 * 0.1 - 0.8).collect();
        assert_eq!(a.act(&obs, None), back.act(&obs, None), "{algo}: same actions after save -> load");
    }
}

/// The shared small Pendulum config of SAC, with bf16 products.
fn small_bf16(steps: usize) -> sacmoe_core::config::Config {
    let mut cfg = common::small(steps);
    cfg.raw.sac.precision = Precision::Bf16;
    cfg
}

#[test]
fn bf16_runs_are_deterministic_and_resumable() {
    if !bf16_here() {
        return;
    }
    let d = tempfile::tempdir().unwrap();
    let (a, b, split) = (d.path().join("a"), d.path().join("b"), d.path().join("split"));
    train::train(small_bf16(400), opts(&a, 2), &mut |_| {}).unwrap();
    train::train(small_bf16(400), opts(&b, 2), &mut |_| {}).unwrap();
    train::train(small_bf16(250), opts(&split, 2), &mut |_| {}).unwrap();
    train::resume(opts(&split, 0), Some(400), &mut |_| {}).unwrap();
    assert_eq!(progress(&a), progress(&b));
    assert_eq!(progress(&a), progress(&split));
    let f32_run = d.path().join("f32");
    let mut f32_cfg = common::small(400);
    f32_cfg.raw.sac.precision = Precision::F32;
    train::train(f32_cfg, opts(&f32_run, 2), &mut |_| {}).unwrap();
    assert_ne!(progress(&a), progress(&f32_run), "bf16 is a different computation from f32");
}

#[test]
fn bf16_agents_learn_the_identity_task() {
    if !bf16_here() {
        return;
    }
    for algo in ["sac", "sac-moe"] {
        let d = tempfile::tempdir().unwrap();
        let cfg = RawConfig::default()
            .with_overrides(&[
                format!("algo={algo:?}"),
                "sac.precision=\"bf16\"".into(),
                "env.name=\"identity\"".into(),
                "train.steps=1000".into(),
                "train.eval_every=0".into(),
                "sac.ent_coef_init=0.1".into(),
            ])
            .unwrap()
            .validate()
            .unwrap();
        train::train(cfg, opts(&d.path().join("id"), 0), &mut |_| {}).unwrap();
        let (cfg, sac, _) = load_agent(&d.path().join("id"), Device::Cpu).unwrap();
        let mut env = make_env(&cfg).unwrap();
        let mut policy = |o: &[f32]| sac.act(o, None);
        let r = evaluate(&mut *env, &mut policy, 200, eval_seed_base(0), &ResetOptions::default()).unwrap().mean_return;
        assert!(r > 0.95, "{algo} in bf16: identity not solved, mean return {r}");
    }
}
