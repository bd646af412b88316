//! Helpers shared by the CLI's test files: run the binary, read its output, check that an
//! error is a clean one (exit 2, a message, no panic).

#![allow(dead_code, clippy::unwrap_used)]

use std::path::Path;
use std::process::{Command, Output};

pub fn sacmoe<S: AsRef<std::ffi::OsStr>>(args: &[S]) -> Output {
    Command::new(env!("CARGO_BIN_EXE_sacmoe")).args(args).output().expect("run sacmoe")
}

pub fn stderr(o: &Output) -> String {
    String::from_utf8_lossy(&o.stderr).into_owned()
}

pub fn assert_clean_error(o: &Output, needles: &[&str]) {
    let e = stderr(o);
    assert_eq!(o.status.code(), Some(2), "exit code; stderr: {e}");
    assert!(!e.contains("panicked") && !e.contains("RUST_BACKTRACE"), "panic instead of a message: {e}");
    for n in needles {
        assert!(e.contains(n), "{n:?} not in: {e}");
    }
}

/// The arguments of a `train` on Pendulum with small networks ([32] actor and critic, 2
/// evaluation episodes) into `out`, with `extra` appended.
pub fn pendulum_train_args(out: &Path, steps: usize, seed: u64, extra: &[&str]) -> Vec<String> {
    let (steps, seed) = (steps.to_string(), seed.to_string());
    let mut args = vec!["train", "--env", "pendulum", "--algo", "sac", "--steps", &steps, "--seed", &seed, "--out"];
    args.push(out.to_str().unwrap());
    for set in ["sac.actor_hidden=[32]", "sac.critic_hidden=[32]", "train.eval_episodes=2"] {
        args.extend(["--set", set]);
    }
    args.extend_from_slice(extra);
    args.into_iter().map(String::from).collect()
}

pub fn small_train(out: &Path, extra: &[&str]) -> Output {
    sacmoe(&pendulum_train_args(out, 300, 1, extra))
}

/// A short racetrack run on the state observation (one evaluation episode), with `sets`.
pub fn racetrack_train(out: &Path, algo: &str, steps: &str, sets: &[&str]) -> Output {
    let mut args = vec!["train", "--env", "racetrack-track1", "--algo", algo, "--steps", steps, "--out"];
    args.push(out.to_str().unwrap());
    for set in ["env.racetrack.observation=\"state\"", "train.eval_episodes=1"].iter().chain(sets) {
        args.extend(["--set", set]);
    }
    sacmoe(&args)
}

/// `base.toml` in `dir` for a test's own table file: SAC on Track 1 with the state observation.
pub fn write_table_base(dir: &Path) {
    let base = "algo = \"sac\"\n[env]\nname = \"racetrack-track1\"\n[env.racetrack]\nobservation = \"state\"\n";
    std::fs::write(dir.join("base.toml"), base).unwrap();
}
