//! The `sacmoe` binary end to end: train then eval, and bad input giving a clear message
//! (exit code 2, no panic, nothing half-written).

#![allow(clippy::unwrap_used)]

use std::path::Path;
use std::process::{Command, Output};

fn sacmoe(args: &[&str]) -> Output {
    Command::new(env!("CARGO_BIN_EXE_sacmoe")).args(args).output().expect("run sacmoe")
}

fn stderr(o: &Output) -> String {
    String::from_utf8_lossy(&o.stderr).into_owned()
}

fn assert_clean_error(o: &Output, needles: &[&str]) {
    let e = stderr(o);
    assert_eq!(o.status.code(), Some(2), "exit code; stderr: {e}");
    assert!(!e.contains("panicked") && !e.contains("RUST_BACKTRACE"), "panic instead of a message: {e}");
    for n in needles {
        assert!(e.contains(n), "{n:?} not in: {e}");
    }
}

fn small_train(out: &Path, extra: &[&str]) -> Output {
    let mut args = vec![
        "train",
        "--env",
        "pendulum",
        "--algo",
        "sac",
        "--steps",
        "300",
        "--seed",
        "1",
        "--out",
        out.to_str().unwrap(),
        "--set",
        "sac.actor_hidden=[32]",
        "--set",
        "sac.critic_hidden=[32]",
        "--set",
        "train.eval_episodes=2",
    ];
    args.extend_from_slice(extra);
    sacmoe(&args)
}

#[test]
fn train_then_eval_json() {
    let d = tempfile::tempdir().unwrap();
    let run = d.path().join("run");
    let o = small_train(&run, &[]);
    assert!(o.status.success(), "{}", stderr(&o));
    for f in ["config.toml", "command.txt", "meta.json", "progress.csv", "monitor.csv", "eval.csv", "checkpoint.ckpt"] {
        assert!(run.join(f).exists(), "{f} missing");
    }
    let cmd = std::fs::read_to_string(run.join("command.txt")).unwrap();
    assert!(cmd.contains("train --env pendulum"), "{cmd}");
    let monitor = std::fs::read_to_string(run.join("monitor.csv")).unwrap();
    assert!(monitor.starts_with("#{") && monitor.lines().nth(1) == Some("r,l,t"), "{monitor}");
    let o = sacmoe(&["eval", "--run", run.to_str().unwrap(), "--episodes", "3", "--json"]);
    assert!(o.status.success(), "{}", stderr(&o));
    let v: serde_json::Value = serde_json::from_slice(&o.stdout).unwrap();
    assert_eq!(v["returns"].as_array().unwrap().len(), 3);
    assert_eq!(v["lengths"], serde_json::json!([200, 200, 200]));
    assert!(v["mean_return"].as_f64().unwrap().is_finite() && v["std_return"].as_f64().is_some());
    assert_eq!(v["mean_length"], 200.0);
    // Same seed, same numbers.
    let again = sacmoe(&["eval", "--run", run.to_str().unwrap(), "--episodes", "3", "--json"]);
    assert_eq!(again.stdout, o.stdout);
    // A second train into the same folder refuses and leaves the run alone.
    let before = std::fs::read(run.join("checkpoint.ckpt")).unwrap();
    assert_clean_error(&small_train(&run, &[]), &["already holds a run", "--resume"]);
    assert_eq!(std::fs::read(run.join("checkpoint.ckpt")).unwrap(), before);
}

#[test]
fn bad_config_input_names_the_key() {
    let d = tempfile::tempdir().unwrap();
    let run = d.path().join("run");
    assert_clean_error(&small_train(&run, &["--set", "sac.gama=0.9"]), &["sac.gama", "unknown field"]);
    assert_clean_error(&small_train(&run, &["--set", "sac.gamma=1.5"]), &["sac.gamma", "[0, 1]"]);
    assert_clean_error(&small_train(&run, &["--set", "sac.batch_size=many"]), &["sac.batch_size"]);
    let cfg = d.path().join("c.toml");
    std::fs::write(&cfg, "[train]\nstepz = 5\n").unwrap();
    let o = sacmoe(&["train", "--config", cfg.to_str().unwrap(), "--out", run.to_str().unwrap()]);
    assert_clean_error(&o, &["c.toml", "stepz"]);
    let o = sacmoe(&["train", "--env", "pendullum", "--out", run.to_str().unwrap()]);
    assert_clean_error(&o, &["unknown environment", "pendulum"]);
    assert!(!run.exists(), "no run folder is created for rejected input");
}

#[test]
fn damaged_run_folders_are_clear_errors() {
    let d = tempfile::tempdir().unwrap();
    let run = d.path().join("run");
    std::fs::create_dir_all(&run).unwrap();
    let o = sacmoe(&["eval", "--run", run.to_str().unwrap()]);
    assert_clean_error(&o, &["no checkpoint.ckpt"]);
    std::fs::write(run.join("checkpoint.ckpt"), b"SACMOECK\x01\x00\x00\x00truncated").unwrap();
    let o = sacmoe(&["eval", "--run", run.to_str().unwrap()]);
    assert_clean_error(&o, &["truncated or corrupted"]);
    let o = sacmoe(&["train", "--resume", run.to_str().unwrap()]);
    assert_clean_error(&o, &["truncated or corrupted"]);
    let o = sacmoe(&["train", "--env", "pendulum", "--out", "x", "--device", "cuda:7"]);
    assert_eq!(o.status.code(), Some(2), "{}", stderr(&o));
}

#[test]
fn check_env_reports_every_check() {
    let o = sacmoe(&["check-env", "--env", "pendulum"]);
    assert!(o.status.success(), "{}", stderr(&o));
    let out = String::from_utf8_lossy(&o.stdout);
    assert!(out.contains("pass  reward") || out.contains("reward = sum of its terms"), "{out}");
    assert!(out.contains("pendulum: all checks passed"), "{out}");
    assert!(!out.contains("FAIL"));
}
