//! Whole training runs through the library: determinism, resume equivalence, checkpoints,
//! and learning on the identity task.

#![allow(clippy::unwrap_used)]

use std::path::Path;

mod common;
use common::{opts, progress, small, small_algo};

use sacmoe_agent::checkpoint::Checkpoint;
use sacmoe_agent::eval::eval_seed_base;
use sacmoe_agent::eval::evaluate;
use sacmoe_agent::run_folder;
use sacmoe_agent::run_folder::{load_agent, make_env};
use sacmoe_agent::train;
use sacmoe_agent::update::DeviceBatch;
use sacmoe_agent::Sac;
use sacmoe_core::config::{Config, RawConfig, SacConfig};
use sacmoe_core::logs::read_csv;
use sacmoe_core::replay::Batch;
use sacmoe_core::seed::stream;
use sacmoe_core::ResetOptions;

fn monitor_rl(dir: &Path) -> Vec<(Option<f64>, Option<f64>)> {
    read_csv(&dir.join("monitor.csv")).unwrap().1.iter().map(|r| (r[0], r[1])).collect()
}

fn eval_rows(dir: &Path) -> Vec<Vec<Option<f64>>> {
    read_csv(&dir.join("eval.csv")).unwrap().1
}

#[test]
fn same_seed_gives_bit_identical_logs() {
    let d = tempfile::tempdir().unwrap();
    let (a, b, c) = (d.path().join("a"), d.path().join("b"), d.path().join("c"));
    train::train(small(500), opts(&a, 3), &mut |_| {}).unwrap();
    train::train(small(500), opts(&b, 3), &mut |_| {}).unwrap();
    train::train(small(500), opts(&c, 4), &mut |_| {}).unwrap();
    let pa = progress(&a);
    assert_eq!(pa.len(), 5);
    assert!(pa.last().unwrap().iter().all(|v| v.is_some()), "every column filled once training has started");
    assert_eq!(pa, progress(&b));
    assert_eq!(eval_rows(&a), eval_rows(&b));
    assert_eq!(monitor_rl(&a), monitor_rl(&b));
    assert_ne!(pa, progress(&c), "a different seed gives a different run");
    // The run folder records the resolved config, the command line and the version.
    let cfg = std::fs::read_to_string(a.join("config.toml")).unwrap();
    assert_eq!(RawConfig::from_toml(&cfg, "x").unwrap(), small(500).raw);
    assert_eq!(std::fs::read_to_string(a.join("command.txt")).unwrap(), "test\n");
    let meta: serde_json::Value = serde_json::from_str(&std::fs::read_to_string(a.join("meta.json")).unwrap()).unwrap();
    assert_eq!(meta["sacmoe_version"], env!("CARGO_PKG_VERSION"));
    assert_eq!(meta["seed"], 3);
    // And what its numbers are bit-identical across: the precision (`auto`, the default, as it
    // resolves here) and the machine type.
    let here = sacmoe_agent::device::resolve_precision(sacmoe_core::config::Precision::Auto, tch::Device::Cpu);
    assert_eq!(meta["precision"], here.name());
    assert_eq!(meta["machine"], sacmoe_agent::device::machine_type());
    assert!(!meta["machine"]["cpu"].as_str().unwrap().is_empty() && meta["machine"]["cpu_features"].is_array());
}

/// A resume with another thread count (or on another machine type or device) than the run
/// started with is recorded in meta.json with its step; one like the start records nothing.
#[test]
fn a_resume_elsewhere_is_recorded_in_meta() {
    let d = tempfile::tempdir().unwrap();
    let meta = |dir: &Path| -> serde_json::Value {
        serde_json::from_str(&std::fs::read_to_string(dir.join("meta.json")).unwrap()).unwrap()
    };
    let (same, other) = (d.path().join("same"), d.path().join("other"));
    for dir in [&same, &other] {
        train::train(small(250), opts(dir, 1), &mut |_| {}).unwrap();
    }
    train::resume(opts(&same, 0), Some(400), &mut |_| {}).unwrap();
    assert!(meta(&same).get("resumed_on").is_none(), "{}", meta(&same));
    let two = train::RunOptions { threads: 2, ..opts(&other, 0) };
    train::resume(two, Some(400), &mut |_| {}).unwrap();
    let m = meta(&other);
    assert_eq!(m["threads"], 1, "the start's entries are kept");
    let resumed = m["resumed_on"].as_array().expect("resumed_on");
    assert_eq!(resumed.len(), 1, "{m}");
    assert_eq!((resumed[0]["step"].clone(), resumed[0]["threads"].clone()), (250.into(), 2.into()));
    assert_eq!(resumed[0]["machine"], m["machine"]);
}

#[test]
fn sac_moe_runs_are_deterministic_resumable_and_log_routing() {
    let d = tempfile::tempdir().unwrap();
    let (a, b, split) = (d.path().join("a"), d.path().join("b"), d.path().join("split"));
    train::train(small_algo(400, "sac-moe"), opts(&a, 2), &mut |_| {}).unwrap();
    train::train(small_algo(400, "sac-moe"), opts(&b, 2), &mut |_| {}).unwrap();
    assert_eq!(progress(&a), progress(&b));
    train::train(small_algo(250, "sac-moe"), opts(&split, 2), &mut |_| {}).unwrap();
    train::resume(opts(&split, 0), Some(400), &mut |_| {}).unwrap();
    assert_eq!(progress(&a), progress(&split));
    assert_eq!(eval_rows(&a), eval_rows(&split));
    let (cols, rows) = read_csv(&a.join("progress.csv")).unwrap();
    let col = |name: &str| cols.iter().position(|c| c == name).unwrap_or_else(|| panic!("no column {name}"));
    let last = rows.last().unwrap();
    let fracs: f64 = (0..4).map(|e| last[col(&format!("moe/expert_frac_{e}"))].unwrap()).sum();
    assert!((fracs - 1.0).abs() < 1e-9, "expert fractions sum to 1: {fracs}");
    assert!(last[col("train/load_loss")].unwrap() >= 0.0);
    let entropy = last[col("moe/gate_entropy")].unwrap();
    assert!(entropy > 0.0 && entropy <= 4f64.ln() + 1e-9);
    // Router health on every log row, and deterministic (the comparisons above include it).
    for row in rows.iter().filter(|r| r[col("train/n_updates")].is_some_and(|n| n > 0.0)) {
        let h = |c: &str| row[col(c)].unwrap_or_else(|| panic!("{c} empty"));
        assert!(h("moe/logit_margin") >= 0.0 && (0.0..=1.0).contains(&h("moe/within_noise")));
        assert!(h("moe/router_grad_actor") > 0.0 && h("moe/router_grad_load") > 0.0);
        assert!(h("moe/expert_spread") > 0.0 && h("moe/expert_spread").is_finite());
    }
    let (_, sac, _) = load_agent(&a, tch::Device::Cpu).unwrap();
    assert!(sac.routing(&[0.1, 0.2, 0.3]).is_some(), "the checkpoint restores an MoE actor");
}

/// The f32 products on oneDNN (`sac.kernels`, 256-wide layers so that they are over its
/// threshold): the same seed gives the same run, a resume continues it exactly, meta.json
/// records the path, and MKL's run differs (another summation order), so the path is taken.
#[test]
fn each_kernel_path_is_deterministic_and_resumes_exactly() {
    let cfg = |steps: usize, kernels: &str| {
        let mut raw = small_algo(steps, "sac-moe").raw;
        raw.sac.actor_hidden = vec![256, 256];
        raw.sac.critic_hidden = vec![256, 256];
        raw.moe.encoder_hidden = vec![256];
        raw.sac.kernels = kernels.parse().unwrap();
        // The kernel paths are f32's (bf16 products are oneDNN's inside libtorch on either).
        raw.sac.precision = sacmoe_core::config::Precision::F32;
        raw.validate().unwrap()
    };
    let d = tempfile::tempdir().unwrap();
    let dir = |name: &str| d.path().join(name);
    train::train(cfg(300, "onednn"), opts(&dir("a"), 2), &mut |_| {}).unwrap();
    train::train(cfg(300, "onednn"), opts(&dir("b"), 2), &mut |_| {}).unwrap();
    train::train(cfg(200, "onednn"), opts(&dir("split"), 2), &mut |_| {}).unwrap();
    train::resume(opts(&dir("split"), 0), Some(300), &mut |_| {}).unwrap();
    train::train(cfg(300, "mkl"), opts(&dir("mkl"), 2), &mut |_| {}).unwrap();
    assert_eq!(progress(&dir("a")), progress(&dir("b")));
    assert_eq!(progress(&dir("a")), progress(&dir("split")));
    assert_eq!(eval_rows(&dir("a")), eval_rows(&dir("split")));
    assert_ne!(progress(&dir("a")), progress(&dir("mkl")), "oneDNN's products are MKL's to rounding only");
    let meta = |name: &str| -> serde_json::Value {
        serde_json::from_str(&std::fs::read_to_string(dir(name).join("meta.json")).unwrap()).unwrap()
    };
    assert_eq!((meta("a")["kernels"].clone(), meta("mkl")["kernels"].clone()), ("onednn".into(), "mkl".into()));
    assert!(meta("split").get("resumed_on").is_none(), "the same path on resume");
}

#[test]
fn resume_equals_an_uninterrupted_run() {
    let d = tempfile::tempdir().unwrap();
    let (full, split) = (d.path().join("full"), d.path().join("split"));
    train::train(small(600), opts(&full, 5), &mut |_| {}).unwrap();
    // 250 is off both grids (log 100, eval 200): the first half writes extra end-of-run rows
    // that the resume must drop. The episode in progress (Pendulum: 200 steps) is resumed too.
    train::train(small(250), opts(&split, 5), &mut |_| {}).unwrap();
    let err = train::train(small(600), opts(&split, 5), &mut |_| {}).unwrap_err().to_string();
    assert!(err.contains("already holds a run") && err.contains("--resume"), "{err}");
    train::resume(opts(&split, 0), Some(600), &mut |_| {}).unwrap();
    assert_eq!(progress(&full), progress(&split));
    assert_eq!(eval_rows(&full), eval_rows(&split));
    assert_eq!(monitor_rl(&full), monitor_rl(&split));
    let a = Checkpoint::load(&full.join("checkpoint.ckpt")).unwrap();
    let b = Checkpoint::load(&split.join("checkpoint.ckpt")).unwrap();
    assert_eq!(a.arrays, b.arrays, "same weights, targets, log_alpha and Adam moments");
    // Only the latest replay file is kept.
    let replays: Vec<_> = std::fs::read_dir(&split)
        .unwrap()
        .filter_map(|e| e.ok())
        .filter(|e| e.file_name().to_string_lossy().starts_with("replay-"))
        .collect();
    assert_eq!(replays.len(), 1);
    let err = train::resume(opts(&split, 0), Some(600), &mut |_| {}).unwrap_err().to_string();
    assert!(err.contains("already at step 600"), "{err}");
}

#[test]
fn checkpoints_from_the_step_hook_change_nothing_and_the_hook_sees_the_trained_agent() {
    let d = tempfile::tempdir().unwrap();
    let (plain, hooked) = (d.path().join("plain"), d.path().join("hooked"));
    train::train(small(450), opts(&plain, 6), &mut |_| {}).unwrap();
    let probe = [0.3f32, -0.2, 0.5];
    let (mut actions, mut checkpoints) = (Vec::new(), 0);
    let mut hook = |p: &train::Progress, live: &mut dyn train::Live| -> bool {
        actions.push(live.agent().act(&probe, None));
        // Off every grid (log 100, eval 200, checkpoint): the folder is brought up to the step.
        if p.step.is_multiple_of(37) {
            live.checkpoint().unwrap();
            let ckpt = Checkpoint::load(&hooked.join("checkpoint.ckpt")).unwrap();
            assert_eq!(ckpt.header.trainer["steps"], p.step as u64);
            checkpoints += 1;
        }
        true
    };
    let hooks = train::Hooks { on_step: Some(&mut hook), ..Default::default() };
    train::train_with(small(450), opts(&hooked, 6), hooks, &mut |_| {}).unwrap();
    assert_eq!(checkpoints, 12);
    assert_eq!(progress(&plain), progress(&hooked));
    assert_eq!(eval_rows(&plain), eval_rows(&hooked));
    let a = Checkpoint::load(&plain.join("checkpoint.ckpt")).unwrap();
    let b = Checkpoint::load(&hooked.join("checkpoint.ckpt")).unwrap();
    assert_eq!(a.arrays, b.arrays, "same weights, targets, log_alpha and Adam moments");
    // The hook's agent is the one being trained: its action moves with the updates, and the
    // last one is the saved agent's.
    assert_eq!(actions.len(), 450);
    assert_eq!(actions[0], actions[99], "no update before learning_starts");
    assert_ne!(actions[200], actions[300]);
    let (_, sac, _) = load_agent(&plain, tch::Device::Cpu).unwrap();
    assert_eq!(actions[449], sac.act(&probe, None));
}

#[test]
fn save_load_gives_the_same_actions() {
    let d = tempfile::tempdir().unwrap();
    let cfg = SacConfig { actor_hidden: vec![16], critic_hidden: vec![16], ..SacConfig::default() };
    let mut sac = Sac::new(3, 1, &cfg, &mut stream(0, "init"), tch::Device::Cpu);
    let b = Batch {
        obs: vec![0.1; 12],
        actions: vec![0.2; 4],
        rewards: vec![1.0; 4],
        next_obs: vec![0.3; 12],
        terminated: vec![0.0; 4],
        modes: vec![],
    };
    let b = DeviceBatch::new(&b, &sac);
    let mut noise = stream(0, "update");
    for _ in 0..5 {
        sac.update(&b, &mut noise);
    }
    let path = d.path().join("x.ckpt");
    let raw = RawConfig { sac: cfg.clone(), ..RawConfig::default() };
    Checkpoint::from_agent(&sac, raw.to_toml(), serde_json::json!({})).save(&path).unwrap();
    let mut back = Sac::new(3, 1, &cfg, &mut stream(99, "init"), tch::Device::Cpu);
    let obs: Vec<Vec<f32>> = (0..10).map(|i| vec![i as f32 * 0.1 - 0.5, 0.3, -0.2]).collect();
    assert_ne!(
        obs.iter().map(|o| sac.act(o, None)).collect::<Vec<_>>(),
        obs.iter().map(|o| back.act(o, None)).collect::<Vec<_>>()
    );
    Checkpoint::load(&path).unwrap().restore_agent(&mut back, &path).unwrap();
    for o in &obs {
        assert_eq!(sac.act(o, None), back.act(o, None));
        assert_eq!(sac.act(o, Some(&mut stream(1, "p"))), back.act(o, Some(&mut stream(1, "p"))));
    }
    assert_eq!(back.n_updates, 5);
    assert_eq!(back.alpha(), sac.alpha());
}

#[test]
fn damaged_checkpoints_are_clear_errors() {
    let d = tempfile::tempdir().unwrap();
    let run = d.path().join("run");
    train::train(small(150), opts(&run, 0), &mut |_| {}).unwrap();
    let path = run.join("checkpoint.ckpt");
    let good = std::fs::read(&path).unwrap();
    assert!(load_agent(&run, tch::Device::Cpu).is_ok());

    std::fs::write(&path, &good[..good.len() / 2]).unwrap();
    let err = load_agent(&run, tch::Device::Cpu).err().unwrap().to_string();
    assert!(err.contains("truncated or corrupted"), "{err}");

    let mut flipped = good.clone();
    let mid = flipped.len() / 2;
    flipped[mid] ^= 0x40;
    std::fs::write(&path, &flipped).unwrap();
    let err = load_agent(&run, tch::Device::Cpu).err().unwrap().to_string();
    assert!(err.contains("truncated or corrupted"), "{err}");

    std::fs::write(&path, b"PK\x03\x04 this is a zip file, not a checkpoint").unwrap();
    let err = load_agent(&run, tch::Device::Cpu).err().unwrap().to_string();
    assert!(err.contains("not a sacmoe checkpoint"), "{err}");

    std::fs::write(&path, b"").unwrap();
    assert!(load_agent(&run, tch::Device::Cpu).err().unwrap().to_string().contains("not a sacmoe checkpoint"));

    let err = load_agent(&d.path().join("nowhere"), tch::Device::Cpu).err().unwrap().to_string();
    assert!(err.contains("no checkpoint.ckpt"), "{err}");
}

/// SAC and SAC-MoE solve the one-step identity task within 1000 environment steps. The
/// entropy coefficient starts at 0.1 instead of 1: with alpha = 1 the entropy bonus (tanh
/// saturation costs entropy) still pulls the mean towards 0 after 900 updates, and the task is
/// about precision (SAC: mean return 0.81 at alpha_0 = 1, 0.99 at 0.1 on seed 0).
fn learns_identity(algo: &str) -> f64 {
    let d = tempfile::tempdir().unwrap();
    let cfg = RawConfig::default()
        .with_overrides(&[
            format!("algo={algo:?}"),
            "env.name=\"identity\"".into(),
            "train.steps=1000".into(),
            "train.eval_every=0".into(),
            "sac.ent_coef_init=0.1".into(),
        ])
        .unwrap()
        .validate()
        .unwrap();
    train::train(cfg, opts(&d.path().join("id"), 0), &mut |_| {}).unwrap();
    let (cfg, sac, _) = load_agent(&d.path().join("id"), tch::Device::Cpu).unwrap();
    let mut env = make_env(&cfg).unwrap();
    let mut policy = |o: &[f32]| sac.act(o, None);
    // reward = 1 - |a - target|; random actions score about 0.33, a perfect match 1.
    evaluate(&mut *env, &mut policy, 200, eval_seed_base(0), &ResetOptions::default()).unwrap().mean_return
}

#[test]
fn sac_learns_identity_within_1000_steps() {
    let r = learns_identity("sac");
    assert!(r > 0.95, "identity not solved: mean return {r}");
}

#[test]
fn sac_moe_learns_identity_within_1000_steps() {
    let r = learns_identity("sac-moe");
    assert!(r > 0.95, "identity not solved: mean return {r}");
}

fn racetrack(steps: usize, algo: &str, curriculum: &str) -> Config {
    let mut raw = small_algo(steps, algo).raw;
    raw.env.name = "racetrack-track1".into();
    raw.env.racetrack.observation = sacmoe_core::config::RacetrackObservation::State;
    raw.train.curriculum = serde_json::from_value(serde_json::json!(curriculum)).unwrap();
    raw.validate().unwrap()
}

#[test]
fn curriculum_runs_are_deterministic_resumable_and_logged() {
    let d = tempfile::tempdir().unwrap();
    let (a, b, split) = (d.path().join("a"), d.path().join("b"), d.path().join("split"));
    train::train(racetrack(600, "sac", "C"), opts(&a, 3), &mut |_| {}).unwrap();
    train::train(racetrack(600, "sac", "C"), opts(&b, 3), &mut |_| {}).unwrap();
    assert_eq!(progress(&a), progress(&b));
    let (cols, rows) = read_csv(&a.join("progress.csv")).unwrap();
    let ctx = cols.iter().position(|c| c == "curriculum/context").unwrap();
    assert!(cols.iter().any(|c| c == "curriculum/g_8"), "{cols:?}");
    assert!(rows.iter().all(|r| r[ctx].is_some_and(|c| (0.0..9.0).contains(&c))));
    // Resumed mid-run, the curriculum continues where it was.
    train::train(racetrack(250, "sac", "C"), opts(&split, 3), &mut |_| {}).unwrap();
    train::resume(opts(&split, 0), Some(600), &mut |_| {}).unwrap();
    assert_eq!(progress(&a), progress(&split));
    assert_eq!(monitor_rl(&a), monitor_rl(&split));
    // Also from a checkpoint written before every context has had an episode (one such could
    // not be read back), with each curriculum.
    for curriculum in ["A", "B", "C", "D"] {
        let (whole, early) =
            (d.path().join(format!("whole-{curriculum}")), d.path().join(format!("early-{curriculum}")));
        train::train(racetrack(200, "sac", curriculum), opts(&whole, 3), &mut |_| {}).unwrap();
        train::train(racetrack(20, "sac", curriculum), opts(&early, 3), &mut |_| {}).unwrap();
        let (_, monitor) = read_csv(&early.join("monitor.csv")).unwrap();
        assert!(monitor.len() < 9, "{curriculum}: {} episodes in 20 steps", monitor.len());
        train::resume(opts(&early, 0), Some(200), &mut |_| {}).unwrap_or_else(|e| panic!("{curriculum}: {e}"));
        assert_eq!(progress(&whole), progress(&early), "{curriculum}");
    }
}

#[test]
fn sac_sm_trains_on_single_mode_contexts_only_and_uptrue_observes_the_friction() {
    let d = tempfile::tempdir().unwrap();
    let sm = d.path().join("sm");
    train::train(racetrack(400, "sac-sm", "B"), opts(&sm, 1), &mut |_| {}).unwrap();
    let (cols, rows) = read_csv(&sm.join("progress.csv")).unwrap();
    let g: Vec<&String> = cols.iter().filter(|c| c.starts_with("curriculum/g_")).collect();
    assert_eq!(g, ["curriculum/g_0", "curriculum/g_1", "curriculum/g_2"], "the single-mode ids of track1-train");
    let ctx = cols.iter().position(|c| c == "curriculum/context").unwrap();
    assert!(rows.iter().all(|r| r[ctx].is_some_and(|c| c < 3.0)));
    let cfg = racetrack(10, "sac-uptrue", "A");
    let mut env = run_folder::make_env(&cfg).unwrap();
    let base = run_folder::make_env(&racetrack(10, "sac", "A")).unwrap();
    assert_eq!(env.observation_space().dim(), base.observation_space().dim() + 1);
    let (obs, info) = env.reset(Some(0), &Default::default()).unwrap();
    assert_eq!(f64::from(*obs.last().unwrap()), info.mode.unwrap() as f32 as f64);
    let step = env.step(&[0.5, 0.0]).unwrap();
    assert_eq!(*step.obs.last().unwrap(), step.info.mode.unwrap() as f32);
}

/// `moe.router_mode_loss` [ours] through the trainer: each transition's true mode goes into the
/// replay file with it, the loss changes the training (the same run without it differs), a run
/// resumed mid-way equals an uninterrupted one, and an environment that reports no mode is
/// refused before any step, naming the fix.
#[test]
fn the_router_mode_loss_trains_on_stored_modes_and_resumes_exactly() {
    let with = |steps: usize| {
        let mut raw = racetrack(steps, "sac-moe", "A").raw;
        raw.moe.router_mode_loss = 1.0;
        raw.moe.router_mode_cuts = vec![0.4, 0.7];
        raw.validate().unwrap()
    };
    let d = tempfile::tempdir().unwrap();
    let (full, split, off) = (d.path().join("full"), d.path().join("split"), d.path().join("off"));
    train::train(with(500), opts(&full, 4), &mut |_| {}).unwrap();
    train::train(racetrack(500, "sac-moe", "A"), opts(&off, 4), &mut |_| {}).unwrap();
    assert_ne!(progress(&full), progress(&off), "the mode loss is part of the update");
    train::train(with(250), opts(&split, 4), &mut |_| {}).unwrap();
    train::resume(opts(&split, 0), Some(500), &mut |_| {}).unwrap();
    assert_eq!(progress(&full), progress(&split));
    let replay = sacmoe_core::replay::ReplayBuffer::load(&full.join("replay-500.bin")).unwrap();
    let modes: Vec<f64> = (0..replay.len()).map(|k| replay.mode(k).expect("every step reports its mode")).collect();
    assert!(modes.iter().all(|mu| (0.2..=1.0).contains(mu)), "track1-train's frictions: {modes:?}");
    assert!(modes.iter().any(|&mu| mu < 0.4) && modes.iter().any(|&mu| mu >= 0.7), "more than one surface");
    // progress.csv logs the mode loss (and only a run with it on has the column).
    let (cols, rows) = read_csv(&full.join("progress.csv")).unwrap();
    let at = cols.iter().position(|c| c == "train/mode_loss").expect("a train/mode_loss column");
    let logged: Vec<f64> = rows.iter().filter_map(|r| r[at]).collect();
    assert!(logged.len() >= 2 && logged.iter().all(|l| l.is_finite() && *l > 0.0), "{logged:?}");
    assert!(logged.last().unwrap() < logged.first().unwrap(), "the mode loss falls: {logged:?}");
    let (off_cols, _) = read_csv(&off.join("progress.csv")).unwrap();
    assert!(!off_cols.iter().any(|c| c == "train/mode_loss"));

    let mut raw = small_algo(50, "sac-moe").raw;
    raw.moe.router_mode_loss = 1.0;
    raw.moe.router_mode_cuts = vec![0.5];
    let err = train::train(raw.validate().unwrap(), opts(&d.path().join("pendulum"), 0), &mut |_| {}).unwrap_err();
    let err = err.to_string();
    assert!(err.contains("reports none") && err.contains("moe.router_mode_loss = 0"), "{err}");
}
