//! The parts of sacmoe that need no tensor library: the Gymnasium-shaped environment API and its
//! wrappers, the environment checker, the replay buffer, named seed streams, the run
//! configuration and the log files (`progress.csv`, `monitor.csv`, `eval.csv`).
//!
//! Everything here compiles and tests in seconds, which is where RL bugs are cheapest to catch.

pub mod check;
pub mod config;
pub mod curriculum;
pub mod env;
pub mod interrupt;
pub mod logs;
pub mod replay;
pub mod runlock;
pub mod seed;
pub mod space;
pub mod stats;
pub mod wrappers;

pub use env::{Context, Env, EnvError, Info, ResetOptions, Segment, Step, Transition, VecEnv, VecStep};
pub use space::BoxSpace;
