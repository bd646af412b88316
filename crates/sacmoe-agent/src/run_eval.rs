//! Evaluating any run folder (SAC, SAC-MoE, SAC-UPTrue, SAC-SM, SAC-Sw): its deterministic
//! policy loaded whatever the algorithm, and its evaluation episodes. Above the training loop
//! and SAC-Sw's members (which train through it), so that evaluation itself ([`crate::eval`])
//! depends on neither.

use sacmoe_core::Info;

use crate::error::TrainError;
use crate::eval::{eval_seed_base, evaluate_episodes, EvalSummary};
use crate::run_folder::{check_policy_fits, load_agent, make_env};
use crate::switching::{is_sw_run, SwPolicy};

/// A policy that may read the info of the observation it acts on.
pub type InfoPolicy = dyn FnMut(&[f32], &Info) -> Vec<f32>;

/// A run's config, deterministic policy and (observation, action) sizes.
pub type LoadedPolicy = (sacmoe_core::config::Config, Box<InfoPolicy>, (usize, usize));

/// The deterministic policy of the run in `run` (a SAC, SAC-MoE, SAC-UPTrue, SAC-SM or SAC-Sw
/// run folder), its config and its (observation, action) sizes.
pub fn load_policy(run: &std::path::Path, device: tch::Device) -> Result<LoadedPolicy, TrainError> {
    Ok(if is_sw_run(run) {
        let (cfg, sw) = SwPolicy::load(run, device)?;
        let dims = sw.dims();
        (cfg, Box::new(move |obs: &[f32], info: &Info| sw.act(obs, info)), dims)
    } else {
        let (cfg, sac, _) = load_agent(run, device)?;
        let dims = (sac.obs_dim, sac.act_dim);
        (cfg, Box::new(move |obs: &[f32], _: &Info| sac.act(obs, None)), dims)
    })
}

/// Evaluates the run in `run` (a SAC, SAC-MoE, SAC-UPTrue, SAC-SM or SAC-Sw run folder) with
/// deterministic actions: `episodes` episodes from evaluation seed `seed`, on the context set
/// `contexts` when given (else the environment's own), on environment `env` when given (the
/// run's otherwise; e.g. Track 2 for a policy trained on Track 1).
pub fn eval_run(
    run: &std::path::Path,
    env: Option<&str>,
    contexts: Option<&str>,
    episodes: usize,
    seed: u64,
    device: tch::Device,
) -> Result<EvalSummary, TrainError> {
    let (mut cfg, mut policy, dims) = load_policy(run, device)?;
    let trained_on = cfg.env.name.clone();
    if let Some(name) = env {
        cfg.raw.env.name = name.to_string();
    }
    let set = contexts.map(|spec| sacmoe_envs::resolve_contexts(&cfg.env, spec)).transpose()?;
    let mut e = make_env(&cfg)?;
    check_policy_fits(run, &trained_on, dims, &cfg.env.name, &*e)?;
    let eps = evaluate_episodes(&mut *e, &mut *policy, episodes, eval_seed_base(seed), set.as_ref())?;
    Ok(EvalSummary::new(set.map(|s| s.name().to_string()), eps))
}
