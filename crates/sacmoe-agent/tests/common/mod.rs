//! Helpers shared by the agent's tests: gradient checks, small training configs, run logs.

#![allow(clippy::unwrap_used, dead_code)]

use std::path::Path;

use sacmoe_agent::params::{tensor_to_vec, ParamStore};
use sacmoe_agent::train::{RunOptions, TIME_COLUMNS};
use sacmoe_core::config::{Config, RawConfig};
use sacmoe_core::logs::read_csv;
use tch::Tensor;

/// Compares the analytic gradient `grad` with central differences of `f` over every element
/// of `store` (which must hold f64 values: perturbations of 1e-6 are lost in f32).
pub fn check_gradient(store: &ParamStore, grad: &[f32], f: &dyn Fn() -> f64, what: &str) {
    assert_eq!(store.flat().kind(), tch::Kind::Double, "gradient checks need f64 parameters");
    let flat = store.flat().shallow_clone();
    let h = 1e-6;
    assert_eq!(grad.len(), store.numel());
    for (k, &an) in grad.iter().enumerate() {
        let orig = flat.double_value(&[k as i64]);
        let set = |v: f64| {
            let _ = tch::no_grad(|| flat.get(k as i64).fill_(v));
        };
        set(orig + h);
        let up = f();
        set(orig - h);
        let down = f();
        set(orig);
        let fd = (up - down) / (2.0 * h);
        let an = f64::from(an);
        let err = (fd - an).abs() / (1e-4 + fd.abs().max(an.abs()));
        assert!(err < 1e-4, "{what}: parameter {k}: analytic {an}, finite difference {fd}");
    }
}

/// The gradient of `loss` for every parameter of `store`, flattened.
pub fn gradient(store: &ParamStore, loss: &Tensor) -> Vec<f32> {
    let g = Tensor::run_backward(&[loss], &store.grad_inputs(), false, false);
    tensor_to_vec(&store.flatten_grads(&g))
}

/// A small, fast Pendulum config: narrow networks, short logging and evaluation grids.
pub fn small(steps: usize) -> Config {
    small_algo(steps, "sac")
}

pub fn small_algo(steps: usize, algo: &str) -> Config {
    RawConfig::default()
        .with_overrides(&[
            format!("algo={algo:?}"),
            "moe.tokens=4".into(),
            "moe.token_dim=8".into(),
            "moe.expert_hidden=16".into(),
            "moe.encoder_hidden=[32]".into(),
            format!("train.steps={steps}"),
            "sac.actor_hidden=[32, 32]".into(),
            "sac.critic_hidden=[32, 32]".into(),
            "sac.batch_size=32".into(),
            "train.log_every=100".into(),
            "train.eval_every=200".into(),
            "train.eval_episodes=1".into(),
        ])
        .unwrap()
        .validate()
        .unwrap()
}

pub fn opts(out: &Path, seed: u64) -> RunOptions {
    RunOptions { out: out.to_path_buf(), seed, device: tch::Device::Cpu, threads: 1, command_line: "test".into() }
}

/// progress.csv without the wall-time columns.
pub fn progress(dir: &Path) -> Vec<Vec<Option<f64>>> {
    let (cols, rows) = read_csv(&dir.join("progress.csv")).unwrap();
    let keep: Vec<usize> = (0..cols.len()).filter(|&i| !TIME_COLUMNS.contains(&cols[i].as_str())).collect();
    rows.iter().map(|r| keep.iter().map(|&i| r[i]).collect()).collect()
}
