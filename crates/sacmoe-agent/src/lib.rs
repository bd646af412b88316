//! SAC on libtorch (tch): parameter stores, Adam, the actor and critics, the squashed Gaussian,
//! the gradient step, checkpoints, the training loop and evaluation. The only sacmoe crate that
//! depends on the tensor library.

pub mod adam;
pub mod checkpoint;
pub mod device;
pub mod error;
pub mod eval;
pub mod gaussian;
mod host;
pub mod kernels;
pub mod memory;
pub mod moe;
pub mod nets;
pub mod params;
pub mod policy;
pub mod run_eval;
pub mod run_folder;
pub mod sac;
pub mod specialisation;
pub mod switching;
pub mod train;
pub mod update;

pub use sac::Sac;
