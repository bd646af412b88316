//! `sacmoe serve-env`: one environment behind a line protocol on stdin / stdout, the thin
//! bridge that lets Python learners (stable-baselines3, through `experiments/sacmoe_bridge.py`)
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
use serde::Deserialize;
use serde_json::{json, Value};

use sacmoe_agent::eval::episode_reset;
use sacmoe_agent::eval::eval_seed_base;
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
    let cfg = crate::shared::load_config(a.config.as_deref(), &sets)?;
    let mut env = sacmoe_envs::make_env(&cfg.env)?;
    let eval_set = a.eval_contexts.as_deref().map(|spec| sacmoe_envs::resolve_contexts(&cfg.env, spec)).transpose()?;
    let mut stdin = std::io::stdin().lock();
    let mut out = std::io::BufWriter::new(std::io::stdout().lock());
    let mut bytes = Vec::new();
    loop {
        bytes.clear();
        if stdin.read_until(b'\n', &mut bytes).context("reading a request")? == 0 {
            break;
        }
        // A line that is not UTF-8 is an error reply like any bad request, not the end.
        let reply = match std::str::from_utf8(&bytes) {
            Ok(line) if line.trim().is_empty() => continue,
            Ok(line) => match handle(&mut *env, eval_set.as_ref(), line) {
                Ok(Some(v)) => v,
                Ok(None) => break,
                Err(e) => json!({ "error": format!("{e:#}") }),
            },
            Err(e) => json!({ "error": format!("the request is not UTF-8 text ({e})") }),
        };
        serde_json::to_writer(&mut out, &reply)?;
        out.write_all(b"\n")?;
        out.flush()?;
    }
    Ok(())
}

/// A `reset` request: the seed is a whole number (0 to 2^64 - 1) or null, and no other key.
#[derive(Deserialize)]
#[serde(deny_unknown_fields)]
struct Reset {
    #[serde(default)]
    seed: Option<u64>,
}

/// An `eval_reset` request: the evaluation seed (null: 0) and the episode index.
#[derive(Deserialize)]
#[serde(deny_unknown_fields)]
struct EvalReset {
    #[serde(default)]
    seed: Option<u64>,
    episode: u64,
}

/// A `step` request.
#[derive(Deserialize)]
#[serde(deny_unknown_fields)]
struct Step {
    action: Vec<f32>,
}

/// Request `req` read as `T` (its `cmd` aside), or an error naming the command and what is wrong
/// with it.
fn typed<T: serde::de::DeserializeOwned>(mut req: Value, cmd: &str, expected: &str) -> Result<T> {
    if let Some(fields) = req.as_object_mut() {
        fields.remove("cmd");
    }
    serde_json::from_value(req).with_context(|| format!("{cmd} takes {expected}"))
}

/// One request; `None` for `close`.
fn handle(
    env: &mut dyn Env,
    eval_set: Option<&sacmoe_envs::contexts::ContextSet>,
    line: &str,
) -> Result<Option<Value>> {
    let req: Value = serde_json::from_str(line).context("not a JSON request")?;
    let cmd = req["cmd"].as_str().unwrap_or("").to_string();
    let reply = match cmd.as_str() {
        "spaces" => json!({
            "obs_low": env.observation_space().low(), "obs_high": env.observation_space().high(),
            "act_low": env.action_space().low(), "act_high": env.action_space().high(),
            "reward_terms": env.reward_terms(),
        }),
        "reset" => {
            let r: Reset = typed(req, "reset", "\"seed\": a whole number from 0 to 2^64 - 1, or null")?;
            let (obs, info) = env.reset(r.seed, &ResetOptions::default())?;
            json!({ "obs": obs, "info": info_json(env, &info) })
        }
        "eval_reset" => {
            let set = eval_set.context("eval_reset needs --eval-contexts")?;
            let expected = "\"seed\" (a whole number or null) and \"episode\" (a whole number)";
            let r: EvalReset = typed(req, "eval_reset", expected)?;
            let base = eval_seed_base(r.seed.unwrap_or(0));
            let i = usize::try_from(r.episode).context("eval_reset: episode index too large")?;
            let (seed, options) = episode_reset(Some(set), base, i);
            let (obs, info) = env.reset(Some(seed), &options)?;
            json!({ "obs": obs, "info": info_json(env, &info) })
        }
        "step" => {
            let r: Step = typed(req, "step", "\"action\": an array of numbers")?;
            let s = env.step(&r.action)?;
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
