//! `sacmoe serve-env`: one environment behind a line protocol on stdin / stdout, the thin
//! bridge that lets Python learners (stable-baselines3, through `benches/sacmoe_bridge.py`)
//! train on exactly our environments. One JSON object per line each way:
//!
//! - `{"cmd": "spaces"}` -> `{"obs_low", "obs_high", "act_low", "act_high", "reward_terms"}`
//! - `{"cmd": "reset", "seed": 7}` (or `null`: continue the environment's own stream) ->
//!   `{"obs", "info"}`
//! - `{"cmd": "eval_reset", "seed": 0, "episode": 3}` -> evaluation episode 3 of
//!   `--eval-contexts` from evaluation seed 0: the context and start that `sacmoe eval --seed 0`
//!   gives its episode 3
//! - `{"cmd": "step", "action": [...]}` (in the action space's units) ->
//!   `{"obs", "reward", "terminated", "truncated", "info"}`, the info with the reward terms by
//!   name, the mode, the context id and, at an episode's end, `episode` with its return,
//!   length and metrics
//!
//! A request that fails gets `{"error": "..."}` and the server goes on.

use std::io::{BufRead, Write};
use std::path::PathBuf;

use anyhow::{Context as _, Result};
use serde_json::{json, Value};

use sacmoe_agent::eval::episode_reset;
use sacmoe_agent::train::eval_seed_base;
use sacmoe_core::{Env, Info, ResetOptions};

#[derive(clap::Args)]
pub struct ServeEnvArgs {
    /// Environment name (as `train --env`).
    #[arg(long)]
    env: String,
    /// TOML config whose [env] table configures the environment.
    #[arg(long)]
    config: Option<PathBuf>,
    /// Override a config key, e.g. --set env.racetrack.observation=state (repeatable).
    #[arg(long = "set", value_name = "KEY=VALUE")]
    sets: Vec<String>,
    /// The context set of `eval_reset` requests (e.g. track1-eval:LMH).
    #[arg(long)]
    eval_contexts: Option<String>,
}

fn info_json(env: &dyn Env, info: &Info) -> Value {
    let terms: serde_json::Map<String, Value> =
        env.reward_terms().iter().zip(&info.terms).map(|(n, v)| (n.to_string(), json!(v))).collect();
    let episode = info.episode.as_ref().map(|e| {
        let metrics: serde_json::Map<String, Value> = e.metrics.iter().map(|(k, v)| (k.clone(), json!(v))).collect();
        json!({ "r": e.ret, "l": e.len, "metrics": metrics })
    });
    json!({ "terms": terms, "mode": info.mode, "context_id": info.context_id, "episode": episode })
}

pub fn cmd_serve_env(a: ServeEnvArgs) -> Result<()> {
    let mut sets = vec![format!("env.name={:?}", a.env)];
    sets.extend(a.sets.iter().cloned());
    let cfg = crate::load_config(a.config.as_deref(), &sets)?;
    let mut env = sacmoe_envs::make_env(&cfg.env)?;
    let eval_set = a.eval_contexts.as_deref().map(|spec| sacmoe_envs::resolve_contexts(&cfg.env, spec)).transpose()?;
    let stdin = std::io::stdin();
    let mut out = std::io::BufWriter::new(std::io::stdout().lock());
    for line in stdin.lock().lines() {
        let line = line.context("reading a request")?;
        if line.trim().is_empty() {
            continue;
        }
        let reply = match handle(&mut *env, eval_set.as_ref(), &line) {
            Ok(Some(v)) => v,
            Ok(None) => break,
            Err(e) => json!({ "error": format!("{e:#}") }),
        };
        serde_json::to_writer(&mut out, &reply)?;
        out.write_all(b"\n")?;
        out.flush()?;
    }
    Ok(())
}

/// One request; `None` for `close`.
fn handle(
    env: &mut dyn Env,
    eval_set: Option<&sacmoe_envs::contexts::ContextSet>,
    line: &str,
) -> Result<Option<Value>> {
    let req: Value = serde_json::from_str(line).context("not a JSON request")?;
    let reply = match req["cmd"].as_str().unwrap_or("") {
        "spaces" => json!({
            "obs_low": env.observation_space().low(), "obs_high": env.observation_space().high(),
            "act_low": env.action_space().low(), "act_high": env.action_space().high(),
            "reward_terms": env.reward_terms(),
        }),
        "reset" => {
            let (obs, info) = env.reset(req["seed"].as_u64(), &ResetOptions::default())?;
            json!({ "obs": obs, "info": info_json(env, &info) })
        }
        "eval_reset" => {
            let set = eval_set.context("eval_reset needs --eval-contexts")?;
            let base = eval_seed_base(req["seed"].as_u64().unwrap_or(0));
            let i = req["episode"].as_u64().context("eval_reset needs an episode index")? as usize;
            let (seed, options) = episode_reset(Some(set), base, i);
            let (obs, info) = env.reset(Some(seed), &options)?;
            json!({ "obs": obs, "info": info_json(env, &info) })
        }
        "step" => {
            let action: Vec<f32> =
                serde_json::from_value(req["action"].clone()).context("step needs an action array")?;
            let s = env.step(&action)?;
            json!({
                "obs": s.obs, "reward": s.reward, "terminated": s.terminated, "truncated": s.truncated,
                "info": info_json(env, &s.info),
            })
        }
        "close" => return Ok(None),
        other => anyhow::bail!("unknown cmd {other:?} (spaces, reset, eval_reset, step, close)"),
    };
    Ok(Some(reply))
}
