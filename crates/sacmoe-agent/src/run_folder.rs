//! The run folder: what is in it, how it is checked and how an agent is loaded from it.
//!
//! A run folder holds `config.toml` (the resolved config), `command.txt`, `meta.json` (version,
//! seed, threads, device), `progress.csv`, `monitor.csv`, `eval.csv`, `checkpoint.ckpt` and the
//! replay buffer the checkpoint names. The training loop ([`crate::train`]) writes it;
//! evaluation ([`crate::eval`]) and the commands that read runs load from it through here.

use std::path::Path;

use crate::checkpoint::Checkpoint;
use crate::error::{io, TrainError};
use crate::sac::Sac;
use sacmoe_core::config::{Algo, Config, RawConfig};
use sacmoe_core::seed::{self, streams};
use sacmoe_core::Env;

pub const CHECKPOINT_FILE: &str = "checkpoint.ckpt";

/// Whether `dir` holds a run (`train` refuses to start in it).
pub(crate) fn holds_run(dir: &Path) -> bool {
    has_checkpoint(dir) || dir.join("progress.csv").exists()
}

/// The seed recorded in a run folder's `meta.json`.
pub(crate) fn run_seed(dir: &Path) -> Result<u64, TrainError> {
    let meta = dir.join("meta.json");
    let text = std::fs::read_to_string(&meta).map_err(io(&meta))?;
    serde_json::from_str::<serde_json::Value>(&text).ok().and_then(|v| v["seed"].as_u64()).ok_or_else(|| {
        TrainError::Resume(format!("{}: no seed in it; start a new run with `sacmoe train --out`", meta.display()))
    })
}

/// Whether `dir` holds a run that has written its first checkpoint.
pub fn has_checkpoint(dir: &Path) -> bool {
    dir.join(CHECKPOINT_FILE).exists()
}

/// Whether `dir` holds a run started by `train` that has no checkpoint yet (killed before its
/// first one): `resume` restarts it from step 0 with its own config and seed.
pub fn restartable(dir: &Path) -> bool {
    !has_checkpoint(dir) && dir.join("config.toml").exists() && dir.join("meta.json").exists()
}

/// Removes what killed or failed writers left in a run folder: temporary files of atomic
/// writes, and replay files the checkpoint does not name (`keep`). Call it holding the lock.
pub(crate) fn clean_run_folder(dir: &Path, keep: Option<&str>) -> Result<(), TrainError> {
    sacmoe_core::logs::remove_stale_temporaries(dir).map_err(io(dir))?;
    for entry in std::fs::read_dir(dir).map_err(io(dir))? {
        let name = entry.map_err(io(dir))?.file_name().to_string_lossy().into_owned();
        let replay = name.starts_with("replay-") && name.ends_with(".bin");
        if replay && Some(name.as_str()) != keep {
            std::fs::remove_file(dir.join(&name)).map_err(io(dir))?;
        }
    }
    Ok(())
}

/// Refuses a run this machine cannot make: bf16 products on a CPU without bf16 instructions,
/// or more memory than it has (naming the key to lower).
pub(crate) fn check_machine(cfg: &RawConfig, obs: usize, act: usize, device: tch::Device) -> Result<(), TrainError> {
    crate::device::check_precision(cfg.sac.precision, device)?;
    match crate::memory::available_bytes() {
        Some(avail) => {
            crate::memory::check(cfg, obs, act, avail, device != tch::Device::Cpu).map_err(TrainError::Memory)
        }
        None => Ok(()),
    }
}

/// Refuses to run a policy on an environment whose observation or action size it does not
/// have (it would fail inside the first forward pass).
pub fn check_policy_fits(
    run: &Path,
    trained_on: &str,
    policy_dims: (usize, usize),
    env_name: &str,
    env: &dyn Env,
) -> Result<(), TrainError> {
    let (o, a) = (env.observation_space().dim(), env.action_space().dim());
    if (o, a) == policy_dims {
        return Ok(());
    }
    Err(TrainError::Resume(format!(
        "run {} was trained on {} (obs {}, act {}); {env_name} has obs {o}, act {a}: evaluate it on an environment of the same sizes",
        run.display(),
        trained_on,
        policy_dims.0,
        policy_dims.1
    )))
}

/// Builds the environment of a config (for `sac-uptrue`, observing the active mode too).
pub fn make_env(cfg: &RawConfig) -> Result<Box<dyn Env>, TrainError> {
    let env = sacmoe_envs::make_env(&cfg.env)?;
    Ok(if cfg.algo == Algo::SacUptrue { Box::new(sacmoe_core::wrappers::ModeObservation::new(env)) } else { env })
}

/// `err`, or for a run folder that a Python training on an environment sacmoe does not have
/// wrote (its meta.json names the Gymnasium id), the error that says so.
pub(crate) fn python_only(run: &Path, err: TrainError) -> TrainError {
    if !matches!(err, TrainError::Make(sacmoe_envs::MakeError::Unknown { .. })) {
        return err;
    }
    match read_meta(run).get("gymnasium").and_then(|g| g["id"].as_str()) {
        Some(id) => TrainError::PythonOnly { run: run.display().to_string(), id: id.to_string() },
        None => err,
    }
}

/// The state of one of our environments saved by a training from Python (`sacmoe.SAC` on
/// `gym.make("sacmoe/...")`): the Python environment's `sacmoe_save_state` text, kept under a
/// `python` key inside the trainer's wrappers, is `{"env": state, "resets": n}`.
pub(crate) fn python_env_state(v: &serde_json::Value) -> Option<serde_json::Value> {
    match v {
        serde_json::Value::Object(m) => match m.get("python").and_then(serde_json::Value::as_str) {
            Some(text) => serde_json::from_str::<serde_json::Value>(text).ok()?.get("env").cloned(),
            None => m.values().find_map(python_env_state),
        },
        _ => None,
    }
}

pub(crate) fn unix_now() -> f64 {
    std::time::SystemTime::now().duration_since(std::time::UNIX_EPOCH).map(|d| d.as_secs_f64()).unwrap_or(0.0)
}

/// A run folder's meta.json as a JSON object: empty where it is missing, unreadable or not an
/// object.
fn read_meta(dir: &Path) -> serde_json::Map<String, serde_json::Value> {
    match std::fs::read_to_string(dir.join("meta.json")).map(|t| serde_json::from_str(&t)) {
        Ok(Ok(serde_json::Value::Object(m))) => m,
        _ => serde_json::Map::new(),
    }
}

/// Brings `meta.json` up to a resume at step `step` with `device` and `threads`, and rewrites
/// it (once) if anything changed:
/// - it says what the checkpoint says (the seed, the algorithm, the environment), the
///   checkpoint being the record the run continues from: a file that is missing, unreadable or
///   edited is mended, with a warning naming what changed; its other entries are kept;
/// - a resume on another machine type, device, thread count, number format (`auto` resolves
///   per machine) or kernel path than the run started with is recorded (`resumed_on`, one
///   entry with its step per such resume), with a warning that from there on the run is not
///   bit-identical to an uninterrupted one. A meta.json from before the
///   machine was recorded says nothing to compare with.
pub(crate) fn resume_meta(
    out: &Path,
    cfg: &Config,
    seed: u64,
    step: usize,
    device: tch::Device,
    threads: usize,
) -> Result<(), TrainError> {
    let path = out.join("meta.json");
    let mut meta = read_meta(out);
    let truth =
        [("seed", serde_json::json!(seed)), ("algo", cfg.algo.name().into()), ("env", cfg.env.name.clone().into())];
    let mut changed = Vec::new();
    for (key, value) in truth {
        match meta.get(key) {
            Some(v) if *v == value => {}
            old => {
                let was = old.map_or_else(|| "nothing".to_string(), |v| v.to_string());
                changed.push(format!("{key} {value} (it said {was})"));
                meta.insert(key.to_string(), value);
            }
        }
    }
    if !changed.is_empty() {
        eprintln!(
            "sacmoe: warning: {} did not match the checkpoint the run continues from; rewritten with {}",
            path.display(),
            changed.join(", ")
        );
    }
    let resumed = match meta.get("machine") {
        Some(started) => {
            let kernels = crate::kernels::KernelPath::resolve(cfg.raw.sac.kernels, device).name();
            let precision = crate::device::resolve_precision(cfg.raw.sac.precision, device).name();
            let now = serde_json::json!({
                "machine": crate::device::machine_type(),
                "device": format!("{device:?}"),
                "threads": threads,
                "precision": precision,
                "kernels": kernels,
            });
            // A run from before meta.json recorded the kernel path took MKL's.
            let was_kernels = meta.get("kernels").cloned().unwrap_or_else(|| "mkl".into());
            let was = serde_json::json!({
                "machine": started, "device": meta["device"], "threads": meta["threads"],
                "precision": meta.get("precision").cloned().unwrap_or_else(|| precision.into()), "kernels": was_kernels,
            });
            (now != was).then_some((was, now))
        }
        None => None,
    };
    if let Some((was, now)) = &resumed {
        let describe = |v: &serde_json::Value| {
            format!(
                "{}, {}, {} thread(s), {} products ({})",
                machine_words(&v["machine"]),
                v["device"].as_str().unwrap_or("?"),
                v["threads"],
                v["precision"].as_str().unwrap_or("?"),
                v["kernels"].as_str().unwrap_or("?")
            )
        };
        eprintln!(
            "sacmoe: warning: {} started on {} and continues at step {step} on {}: from here on it is not bit-identical to an uninterrupted run",
            out.display(),
            describe(was),
            describe(now)
        );
        let mut entry = now.clone();
        entry["step"] = step.into();
        match meta.get_mut("resumed_on").and_then(serde_json::Value::as_array_mut) {
            Some(list) => list.push(entry),
            None => {
                meta.insert("resumed_on".into(), serde_json::Value::Array(vec![entry]));
            }
        }
    }
    if changed.is_empty() && resumed.is_none() {
        return Ok(());
    }
    let text = serde_json::to_string_pretty(&serde_json::Value::Object(meta)).unwrap_or_default();
    sacmoe_core::logs::write_atomic(&path, text.as_bytes()).map_err(io(&path))
}

/// A machine type of meta.json ([`crate::device::machine_type`]) in words: "AMD EPYC 7B13
/// (avx2)".
fn machine_words(machine: &serde_json::Value) -> String {
    let features: Vec<&str> =
        machine["cpu_features"].as_array().into_iter().flatten().filter_map(|f| f.as_str()).collect();
    format!("{} ({})", machine["cpu"].as_str().unwrap_or("?"), features.join(" "))
}

/// What a run's numbers are bit-identical across, from its meta.json, in words: "f32 (onednn),
/// 1 thread, Cpu on AMD EPYC 7B13 (avx2)"; "resumed elsewhere" where a resume was on another
/// machine type, device or thread count; None for a run from before meta.json recorded it.
pub fn provenance(run: &Path) -> Option<String> {
    let meta = serde_json::Value::Object(read_meta(run));
    let precision = meta["precision"].as_str()?;
    meta["machine"]["cpu"].as_str()?;
    let threads = meta["threads"].as_u64().unwrap_or(0);
    // Runs from before meta.json recorded the kernel path took MKL's.
    let kernels = meta["kernels"].as_str().unwrap_or("mkl");
    let mut s = format!(
        "{precision} ({kernels}), {threads} thread{}, {} on {}",
        if threads == 1 { "" } else { "s" },
        meta["device"].as_str().unwrap_or("?"),
        machine_words(&meta["machine"])
    );
    if meta["resumed_on"].as_array().is_some_and(|r| !r.is_empty()) {
        s.push_str(", resumed elsewhere");
    }
    Some(s)
}

/// The agent of a run's config as its seed initialises it, before any training (the
/// baseline of `sacmoe analyze`).
pub fn initial_agent(cfg: &Config, seed: u64, dims: (usize, usize), device: tch::Device) -> Sac {
    Sac::from_config(dims.0, dims.1, cfg, &mut seed::stream(seed, streams::INIT), device)
}

/// Loads the agent of a finished (or checkpointed) run for evaluation: its config, the agent
/// and the run's seed.
pub fn load_agent(run: &Path, device: tch::Device) -> Result<(Config, Sac, u64), TrainError> {
    let path = run.join(CHECKPOINT_FILE);
    if !path.exists() {
        return Err(TrainError::Resume(format!(
            "{} has no {CHECKPOINT_FILE}: is it a run folder written by `sacmoe train`?",
            run.display()
        )));
    }
    let ckpt = Checkpoint::load(&path)?;
    let cfg = RawConfig::from_toml(&ckpt.header.config, &path.display().to_string())?.validate()?;
    let env = make_env(&cfg).map_err(|e| python_only(run, e))?;
    let dims = (env.observation_space().dim(), env.action_space().dim());
    agent_of(&ckpt, &path, cfg, dims, device)
}

/// The agent a loaded checkpoint (read from `path`) holds, for observations and actions of
/// `dims` (the run's environment's, or a Python environment's): its config, the agent and the
/// run's seed.
pub fn agent_of(
    ckpt: &Checkpoint,
    path: &Path,
    cfg: Config,
    dims: (usize, usize),
    device: tch::Device,
) -> Result<(Config, Sac, u64), TrainError> {
    let seed = ckpt.header.trainer.get("seed").and_then(|s| s.as_u64()).unwrap_or(0);
    let mut sac = initial_agent(&cfg, seed, dims, device);
    ckpt.restore_agent(&mut sac, path)?;
    Ok((cfg, sac, seed))
}
