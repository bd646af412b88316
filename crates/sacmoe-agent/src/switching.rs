//! SAC-Sw (design §5): one SAC policy per single-mode training context, and at deployment the
//! policy whose training friction is closest to the oracle's (the active mode in the info;
//! ties go to the earlier member). A SAC-Sw run folder holds its config, `sw.json` (the
//! members) and one ordinary SAC run folder per member (`mode-<context id>/`).

use std::path::{Path, PathBuf};

use serde::{Deserialize, Serialize};

use crate::run_folder::{self, load_agent};
use crate::sac::Sac;
use crate::train::{self, train_contexts, Progress, RunOptions, TrainError, TrainSummary};
use sacmoe_core::config::{Algo, Config, RawConfig};
use sacmoe_core::runlock::RunLock;
use sacmoe_core::Info;

pub const SW_FILE: &str = "sw.json";
const CONFIG_FILE: &str = "config.toml";

#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct SwMember {
    pub context_id: usize,
    pub mu: f64,
    /// The member's run folder, relative to the SAC-Sw run folder.
    pub dir: String,
}

#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct SwManifest {
    pub members: Vec<SwMember>,
}

/// Whether `run` is a SAC-Sw run folder.
pub fn is_sw_run(run: &Path) -> bool {
    run.join(SW_FILE).exists()
}

fn io(path: &Path) -> impl FnOnce(std::io::Error) -> TrainError + '_ {
    move |err| TrainError::Io { path: path.display().to_string(), err }
}

/// Starts a SAC-Sw run in `opts.out`: checks the config, writes `config.toml`, `command.txt`
/// and `meta.json` (with the seed), then trains every member (each the full `train.steps`, on
/// its own context only, with the run seed). `on_progress(member, members, progress)` reports
/// as each trains.
pub fn train_sw(
    cfg: Config,
    opts: RunOptions,
    on_progress: &mut dyn FnMut(usize, usize, Progress),
) -> Result<Vec<TrainSummary>, TrainError> {
    let out = opts.out.clone();
    let early_lock = if out.is_dir() { Some(RunLock::acquire(&out)?) } else { None };
    if out.join(CONFIG_FILE).exists() {
        return Err(TrainError::RunExists(out.display().to_string()));
    }
    members(&cfg)?;
    run_folder::make_env(&cfg)?;
    let _lock = match early_lock {
        Some(lock) => lock,
        None => {
            std::fs::create_dir_all(&out).map_err(io(&out))?;
            RunLock::acquire(&out)?
        }
    };
    let put = |name: &str, text: String| -> Result<(), TrainError> {
        let p = out.join(name);
        std::fs::write(&p, text).map_err(io(&p))
    };
    put("command.txt", format!("{}\n", opts.command_line))?;
    put("meta.json", serde_json::json!({ "algo": "sac-sw", "seed": opts.seed }).to_string())?;
    // Written last: a folder with config.toml is a SAC-Sw run that `resume_sw` continues.
    put(CONFIG_FILE, cfg.raw.to_toml())?;
    train_members(&cfg, &opts, on_progress)
}

/// The run's config when `run` is a SAC-Sw run folder (finished or not).
pub fn sw_config(run: &Path) -> Option<Config> {
    let text = std::fs::read_to_string(run.join(CONFIG_FILE)).ok()?;
    let raw = RawConfig::from_toml(&text, CONFIG_FILE).ok()?;
    (raw.algo == Algo::SacSw).then(|| raw.validate().ok()).flatten()
}

/// Continues the SAC-Sw run in `opts.out` (up to `total_steps` per member, the run's own total
/// when `None`): members trained to the end are skipped, interrupted ones resumed. `opts.seed`
/// is ignored: the run's own is used.
pub fn resume_sw(
    opts: RunOptions,
    total_steps: Option<usize>,
    on_progress: &mut dyn FnMut(usize, usize, Progress),
) -> Result<Vec<TrainSummary>, TrainError> {
    let out = &opts.out;
    let _lock = RunLock::acquire(out)?;
    let mut cfg =
        sw_config(out).ok_or_else(|| TrainError::Resume(format!("{} is not a SAC-Sw run folder", out.display())))?;
    if let Some(steps) = total_steps {
        cfg.raw.train.steps = steps;
    }
    train_members(&cfg, &RunOptions { seed: run_folder::run_seed(out)?, ..opts.clone() }, on_progress)
}

/// The members of a SAC-Sw config: one per single-mode training context.
fn members(cfg: &Config) -> Result<Vec<SwMember>, TrainError> {
    let tc = train_contexts(cfg)?
        .ok_or_else(|| TrainError::Resume("sac-sw needs a finite context set with single-mode contexts".into()))?;
    Ok(tc
        .ids
        .iter()
        .map(|&k| SwMember { context_id: k, mu: tc.set.single_mode(k).unwrap_or(f64::NAN), dir: format!("mode-{k}") })
        .collect())
}

fn train_members(
    cfg: &Config,
    opts: &RunOptions,
    on_progress: &mut dyn FnMut(usize, usize, Progress),
) -> Result<Vec<TrainSummary>, TrainError> {
    let out = &opts.out;
    let members = members(cfg)?;
    let mut summaries = Vec::new();
    let n = members.len();
    for (i, m) in members.iter().enumerate() {
        let mut raw: RawConfig = cfg.raw.clone();
        raw.algo = Algo::Sac;
        raw.env.set_context_ids(vec![m.context_id]);
        let sub = raw.validate()?;
        let sub_opts = RunOptions { out: out.join(&m.dir), ..opts.clone() };
        let report = &mut |p: Progress| on_progress(i, n, p);
        // A member killed before its first checkpoint restarts from step 0.
        let summary = if run_folder::has_checkpoint(&sub_opts.out) || run_folder::restartable(&sub_opts.out) {
            match train::resume(sub_opts, Some(cfg.train.steps), report) {
                Err(TrainError::AlreadyAt { .. }) => continue,
                other => other?,
            }
        } else {
            train::train(sub, sub_opts, report)?
        };
        summaries.push(summary);
    }
    // Written last: a folder with sw.json is complete.
    let path = out.join(SW_FILE);
    let text = serde_json::to_string_pretty(&SwManifest { members }).unwrap_or_default();
    sacmoe_core::logs::write_atomic(&path, text.as_bytes()).map_err(io(&path))?;
    Ok(summaries)
}

/// The index of the mode in `modes` closest to `mu`; ties (within rounding: 0.4 is as far
/// from 0.3 as from 0.5) go to the earlier one.
pub fn closest_mode(modes: impl IntoIterator<Item = f64>, mu: f64) -> usize {
    let mut best = (0, f64::INFINITY);
    for (i, m) in modes.into_iter().enumerate() {
        let d = (m - mu).abs();
        if d < best.1 - 1e-9 {
            best = (i, d);
        }
    }
    best.0
}

/// The deployed SAC-Sw policy.
pub struct SwPolicy {
    pub members: Vec<(SwMember, Sac)>,
}

impl SwPolicy {
    /// Loads a SAC-Sw run folder: its config and every member's agent.
    pub fn load(run: &Path, device: tch::Device) -> Result<(Config, Self), TrainError> {
        let path = run.join(SW_FILE);
        let text = std::fs::read_to_string(&path).map_err(io(&path))?;
        let manifest: SwManifest = serde_json::from_str(&text)
            .map_err(|e| TrainError::Resume(format!("{}: not a SAC-Sw manifest: {e}", path.display())))?;
        let cfg_path = run.join("config.toml");
        let cfg_text = std::fs::read_to_string(&cfg_path).map_err(io(&cfg_path))?;
        let cfg = RawConfig::from_toml(&cfg_text, &cfg_path.display().to_string())?.validate()?;
        let mut members = Vec::new();
        for m in manifest.members {
            let dir: PathBuf = run.join(&m.dir);
            let (_, sac, _) = load_agent(&dir, device)?;
            members.push((m, sac));
        }
        if members.is_empty() {
            return Err(TrainError::Resume(format!("{} lists no members", path.display())));
        }
        Ok((cfg, Self { members }))
    }

    /// The member for the active mode `mu`: the closest training friction, ties to the
    /// earlier member.
    pub fn choose(&self, mu: f64) -> usize {
        closest_mode(self.members.iter().map(|(m, _)| m.mu), mu)
    }

    /// The observation and action sizes of the members (all trained on one environment).
    pub fn dims(&self) -> (usize, usize) {
        self.members.first().map_or((0, 0), |(_, sac)| (sac.obs_dim, sac.act_dim))
    }

    /// The deterministic action for `obs`, by the member the oracle mode in `info` selects
    /// (the first member when the environment reports no mode).
    pub fn act(&self, obs: &[f32], info: &Info) -> Vec<f32> {
        let i = info.mode.map_or(0, |mu| self.choose(mu));
        self.members[i].1.act(obs, None)
    }
}

#[cfg(test)]
mod tests {
    use super::closest_mode;

    #[test]
    fn the_closest_mode_acts_and_ties_go_to_the_earlier() {
        let modes = [1.0, 0.5, 0.3];
        assert_eq!(closest_mode(modes, 0.95), 0);
        assert_eq!(closest_mode(modes, 0.55), 1);
        assert_eq!(closest_mode(modes, 0.25), 2);
        assert_eq!(closest_mode(modes, 0.75), 0, "halfway between 1.0 and 0.5");
        assert_eq!(closest_mode(modes, 0.4), 1, "halfway between 0.5 and 0.3");
        assert_eq!(closest_mode([0.3, 0.5], 0.4), 0);
    }
}
