//! Helpers shared by the CLI's test files: run the binary, read its output, check that an
//! error is a clean one (exit 2, a message, no panic).

#![allow(dead_code, clippy::unwrap_used)]

use std::path::Path;
use std::process::{Command, Output};

pub fn sacmoe(args: &[&str]) -> Output {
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

pub fn small_train(out: &Path, extra: &[&str]) -> Output {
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
