//! The training loop: starting a run in its folder ([`crate::run_folder`]), the steps, the
//! updates, the logs, the evaluations and the checkpoints, and resuming. Resuming restores everything the loop depends on (agent,
//! optimisers, buffer, every RNG stream, the environment mid-episode, the log files cut back to
//! the checkpoint), so a resumed run writes the same rows as an uninterrupted one.

use std::collections::VecDeque;
use std::path::{Path, PathBuf};
use std::time::Instant;

use crate::checkpoint::Checkpoint;
use crate::error::io;
pub use crate::error::TrainError;
use crate::eval::{eval_seed_base, evaluate, EvalResult};
use crate::run_folder::{
    check_machine, clean_run_folder, holds_run, initial_agent, make_env, restartable, resume_meta, run_seed, unix_now,
    CHECKPOINT_FILE,
};
use crate::sac::Sac;
use crate::update::{DeviceBatch, UpdateStats, UpdateValues};
use rand::Rng as _;
use sacmoe_core::config::{Algo, Config, ConfigError, RawConfig};
use sacmoe_core::curriculum::Curriculum;
use sacmoe_core::logs::CsvLog;
use sacmoe_core::replay::{Batch, ReplayBuffer};
use sacmoe_core::runlock::RunLock;
use sacmoe_core::seed::{self, streams, Rng};
use sacmoe_core::{Env, EnvError, ResetOptions, VecEnv};
use serde::{Deserialize, Serialize};

/// The columns of progress.csv every run has; MoE runs add [`moe_columns`].
pub const PROGRESS_COLUMNS: &[&str] = &[
    "time/total_timesteps",
    "time/episodes",
    "time/fps",
    "time/time_elapsed",
    "rollout/ep_rew_mean",
    "rollout/ep_len_mean",
    "train/actor_loss",
    "train/critic_loss",
    "train/ent_coef",
    "train/ent_coef_loss",
    "train/learning_rate",
    "train/n_updates",
];
/// The MoE actor's columns: the load loss, the fraction of token slots per expert, the mean
/// entropy of the router's softmax, and the router's health on the row's last minibatch
/// ([`crate::update::RouterHealth`], in its field order); with `moe.router_mode_loss` the
/// mode loss after them.
pub fn moe_columns(experts: usize, mode_loss: bool) -> Vec<String> {
    let mut c = vec!["train/load_loss".to_string()];
    c.extend((0..experts).map(|e| format!("moe/expert_frac_{e}")));
    c.push("moe/gate_entropy".into());
    c.extend(HEALTH_COLUMNS.iter().map(|s| s.to_string()));
    if mode_loss {
        c.push("train/mode_loss".into());
    }
    c
}

/// [`crate::update::RouterHealth`]'s columns in progress.csv.
pub const HEALTH_COLUMNS: &[&str] =
    &["moe/logit_margin", "moe/within_noise", "moe/router_grad_actor", "moe/router_grad_load", "moe/expert_spread"];

/// The stream of the router-health measurement at step `step`: its own per step, so the
/// measurement draws nothing from the run's streams and a resumed run logs the same values.
fn health_stream(seed: u64, step: usize) -> Rng {
    seed::stream(seed, &format!("router-health/{step}"))
}

/// What a run steps: one environment (the trainer resets it, with the curriculum's context)
/// or a vector of them (each resets itself).
enum Envs {
    One(Box<dyn Env>),
    Vector(Box<dyn VecEnv>),
}

impl Envs {
    fn dims(&self) -> (usize, usize) {
        match self {
            Envs::One(e) => (e.observation_space().dim(), e.action_space().dim()),
            Envs::Vector(v) => (v.observation_space().dim(), v.action_space().dim()),
        }
    }

    fn save_state(&self) -> serde_json::Value {
        match self {
            Envs::One(e) => e.save_state(),
            Envs::Vector(_) => serde_json::Value::Null,
        }
    }
}

/// A rollout's action in `[-1, 1]^A`: uniform random before learning starts (`random`; SB3:
/// `num_timesteps < learning_starts`), else the policy's sample.
fn rollout_action(sac: &Sac, exploration: &mut Rng, policy: &mut Rng, obs: &[f32], random: bool) -> Vec<f32> {
    if random {
        (0..sac.act_dim).map(|_| exploration.random_range(-1.0f32..=1.0)).collect()
    } else {
        sac.act(obs, Some(policy))
    }
}

/// Whether a grid of period `k` has a point in `(prev, now]` (a step count that moved from
/// `prev` to `now`; one step at a time, that is `now % k == 0`).
fn crossed(prev: usize, now: usize, k: usize) -> bool {
    k > 0 && prev / k != now / k
}

/// All columns of progress.csv for a config: with a curriculum, `curriculum/context` (the
/// current episode's context id) and `curriculum/g_<id>` (each context's statistic G).
pub fn progress_columns(cfg: &RawConfig, contexts: Option<&TrainContexts>) -> Vec<String> {
    let mut c: Vec<String> = PROGRESS_COLUMNS.iter().map(|s| s.to_string()).collect();
    if cfg.algo.is_moe() {
        c.extend(moe_columns(cfg.moe.experts, cfg.moe.router_mode_loss > 0.0));
    }
    if let Some(tc) = contexts {
        c.push("curriculum/context".into());
        c.extend(tc.ids.iter().map(|k| format!("curriculum/g_{k}")));
    }
    c
}

/// The contexts a run trains on: the environment's finite set and the ids of the templates
/// the curriculum picks among (all, `env.racetrack.context_ids` / `env.walker2d.context_ids`, or for `sac-sm` the
/// single-mode ones).
#[derive(Debug, Clone)]
pub struct TrainContexts {
    pub set: sacmoe_envs::contexts::ContextSet,
    pub ids: Vec<usize>,
}

pub fn train_contexts(cfg: &RawConfig) -> Result<Option<TrainContexts>, TrainError> {
    let Some(set) = sacmoe_envs::finite_contexts(&cfg.env)? else {
        if cfg.algo == Algo::SacSm || cfg.algo == Algo::SacSw {
            return Err(TrainError::Resume(format!(
                "{} needs a finite context set with single-mode contexts (e.g. env.racetrack.contexts = \"track1-train\" or env.walker2d.contexts = \"walker-train\"); {} has none",
                cfg.algo.name(),
                cfg.env.name
            )));
        }
        return Ok(None);
    };
    let n = set.len().unwrap_or(0);
    let (key, chosen) = cfg.env.context_ids();
    if let Some(bad) = chosen.iter().find(|&&k| k >= n) {
        return Err(TrainError::Config(ConfigError::Invalid {
            key: key.into(),
            value: bad.to_string(),
            message: match n {
                0 => format!("{} has no contexts", set.name()),
                n => format!("{} has contexts 0 to {}", set.name(), n - 1),
            },
        }));
    }
    let mut ids: Vec<usize> = if chosen.is_empty() { (0..n).collect() } else { chosen.to_vec() };
    if cfg.algo == Algo::SacSm || cfg.algo == Algo::SacSw {
        ids.retain(|&k| set.single_mode(k).is_some());
        if ids.is_empty() {
            return Err(TrainError::Resume(format!(
                "{}: {} has no single-mode contexts to train on",
                cfg.algo.name(),
                set.name()
            )));
        }
    }
    Ok(Some(TrainContexts { set, ids }))
}

/// Columns of progress.csv that depend on wall time (excluded from determinism comparisons).
pub const TIME_COLUMNS: &[&str] = &["time/fps", "time/time_elapsed"];
pub const EVAL_COLUMNS: &[&str] =
    &["time/total_timesteps", "eval/mean_reward", "eval/std_reward", "eval/mean_ep_length"];
pub const MONITOR_COLUMNS: &[&str] = &["r", "l", "t"];

/// Checkpoints by wall time: at most every `train.checkpoint_minutes`, and never more often
/// than this many times the last checkpoint's own duration (so writing a large replay buffer
/// costs under 2% of the run).
const CHECKPOINT_COST_FACTOR: f64 = 50.0;

/// How to run, beside the config: where, with which seed, on what.
#[derive(Debug, Clone)]
pub struct RunOptions {
    pub out: PathBuf,
    pub seed: u64,
    pub device: tch::Device,
    pub threads: usize,
    /// The command line, recorded in the run folder.
    pub command_line: String,
}

/// What the loop reports as it goes (drives the progress bar).
#[derive(Debug, Clone, Copy)]
pub struct Progress {
    pub step: usize,
    pub total: usize,
    pub recent_return: Option<f64>,
    /// Episodes finished so far.
    pub episodes: usize,
}

/// The running training as a step hook sees it: the agent as trained so far, and the run
/// folder brought up to this step on request (stable-baselines3's callbacks evaluate and save
/// the model in the middle of `learn`).
pub trait Live {
    fn agent(&self) -> &Sac;
    /// Writes the folder's checkpoint now, as a stop at this step would: the folder is then the
    /// run at this step (what `resume` continues). The training itself is unchanged by it.
    fn checkpoint(&mut self) -> Result<(), TrainError>;
}

/// The caller's function after every step ([`Hooks::on_step`]): false stops the run there.
pub type StepHook<'a> = dyn FnMut(&Progress, &mut dyn Live) -> bool + 'a;

/// What a caller other than the CLI (the Python package) brings to a run: the environment it
/// steps, in place of the config's, and a function called after every step with the running
/// training ([`Live`]) that can stop the run early (stable-baselines3's callbacks). A run with its own environment has no evaluation
/// environment: its evaluations are off (`train.eval_every` and the final one).
#[derive(Default)]
pub struct Hooks<'a> {
    pub make_env: Option<&'a mut dyn FnMut() -> Result<Box<dyn Env>, TrainError>>,
    /// A vector environment instead (its sub-environments reset themselves; no curriculum).
    pub make_vec_env: Option<&'a mut dyn FnMut() -> Result<Box<dyn VecEnv>, TrainError>>,
    pub on_step: Option<&'a mut StepHook<'a>>,
    /// The caller's environment has this many contexts of its own, `0..n`, which the
    /// curriculum picks among (the environment gets `ResetOptions::context` with that id and
    /// no segments), in place of the config's context set.
    pub contexts: Option<usize>,
}

impl Hooks<'_> {
    /// The run's training contexts: the caller's ([`Hooks::contexts`]) or the config's.
    fn contexts(&self, cfg: &RawConfig) -> Result<Option<TrainContexts>, TrainError> {
        match self.contexts {
            Some(0) => Err(TrainError::Resume("the environment's contexts: give at least 1".into())),
            Some(n) => Ok(Some(TrainContexts {
                set: sacmoe_envs::contexts::ContextSet::Templates {
                    name: format!("the environment's {n} contexts"),
                    templates: vec![Vec::new(); n],
                },
                ids: (0..n).collect(),
            })),
            None => train_contexts(cfg),
        }
    }

    /// The run's environment and, when it is the config's, the evaluation environment.
    fn envs(&mut self, cfg: &RawConfig) -> Result<(Envs, Option<Box<dyn Env>>), TrainError> {
        if let Some(make) = self.make_vec_env.as_mut() {
            return Ok((Envs::Vector(make()?), None));
        }
        match self.make_env.as_mut() {
            Some(make) => Ok((Envs::One(make()?), None)),
            None => Ok((Envs::One(make_env(cfg)?), Some(make_env(cfg)?))),
        }
    }
}

/// Everything the loop carries between steps, saved in checkpoints.
#[derive(Debug, Clone, Serialize, Deserialize)]
struct LoopState {
    seed: u64,
    steps: usize,
    episodes: usize,
    exploration: Rng,
    policy: Rng,
    update: Rng,
    buffer: Rng,
    env: serde_json::Value,
    obs: Vec<f32>,
    /// (return, length) of the last 100 episodes, for rollout/ep_rew_mean.
    recent: VecDeque<(f64, usize)>,
    progress_lines: usize,
    monitor_lines: usize,
    eval_lines: usize,
    replay_file: Option<String>,
    /// The checksum `replay_file` was written with: a resume refuses another run's file of
    /// the same name and sizes. (Absent in checkpoints written before it was recorded.)
    #[serde(default)]
    replay_crc: Option<u32>,
    /// The last update's logged values.
    last_losses: Option<UpdateValues>,
    /// The evaluation at `steps` has not run to its end: a signal stopped it, or this is the
    /// checkpoint written before the final evaluation. A resume runs it again where an
    /// uninterrupted run has it (on the `train.eval_every` grid, or the final one).
    #[serde(default)]
    eval_pending: bool,
    /// Present exactly when the run has training contexts.
    #[serde(default)]
    schedule: Option<Schedule>,
    /// With a vector environment: each sub-environment's observation, its episode so far
    /// (return, length), and the vector steps that stored a transition (train_freq counts
    /// them, as stable-baselines3 counts its `VecEnv` steps).
    #[serde(default)]
    vec_obs: Vec<Vec<f32>>,
    #[serde(default)]
    vec_episodes: Vec<(f64, usize)>,
    #[serde(default)]
    vec_steps: usize,
}

/// How a run with training contexts picks them: the curriculum, the current episode's index
/// into the training contexts, and the stream that draws friction values within a context's
/// ranges.
#[derive(Debug, Clone, Serialize, Deserialize)]
struct Schedule {
    curriculum: Curriculum,
    context: usize,
    rng: Rng,
}

impl Schedule {
    /// A fresh schedule for run seed `seed` and the reset options of the first episode.
    fn start(tc: &TrainContexts, cfg: &RawConfig, seed: u64) -> (Self, ResetOptions) {
        let curriculum = Curriculum::new(cfg.train.curriculum, tc.ids.len(), seed::stream(seed, streams::CURRICULUM));
        let mut s = Self { curriculum, context: 0, rng: seed::stream(seed, streams::CONTEXTS) };
        let options = s.next(tc);
        (s, options)
    }

    /// Records the finished episode's outcome.
    fn finish(&mut self, ret: f64, len: usize) {
        self.curriculum.update(self.context, ret, len);
    }

    /// Reset options in the current episode's context (friction values drawn anew).
    fn current(&mut self, tc: &TrainContexts) -> ResetOptions {
        ResetOptions { context: Some(tc.set.draw(Some(tc.ids[self.context]), &mut self.rng)) }
    }

    /// Picks the next episode's context and returns its reset options.
    fn next(&mut self, tc: &TrainContexts) -> ResetOptions {
        self.context = self.curriculum.pick();
        ResetOptions { context: Some(tc.set.draw(Some(tc.ids[self.context]), &mut self.rng)) }
    }
}

/// The result of a training run.
#[derive(Debug, Clone)]
pub struct TrainSummary {
    pub steps: usize,
    pub episodes: usize,
    pub final_eval: Option<EvalResult>,
    pub elapsed_s: f64,
}

struct Trainer {
    cfg: Config,
    opts: RunOptions,
    env: Envs,
    /// None when the caller brought its own environment ([`Hooks`]): no evaluations.
    eval_env: Option<Box<dyn Env>>,
    sac: Sac,
    buffer: ReplayBuffer,
    st: LoopState,
    logs: Logs,
    batch: Batch,
    last: Option<UpdateStats>,
    started: Instant,
    steps_at_start: usize,
    t_start: f64,
    contexts: Option<TrainContexts>,
    /// When the last checkpoint was written and how long it took (s).
    last_checkpoint: (Instant, f64),
    /// The step of the folder's checkpoint (none before a fresh run's first).
    checkpoint_step: Option<usize>,
    /// Held for the run's life: no second writer in the folder.
    lock: RunLock,
}

/// The three log files of a run.
struct Logs {
    progress: CsvLog,
    monitor: CsvLog,
    eval: CsvLog,
}

impl Logs {
    fn create(out: &Path, cfg: &RawConfig, contexts: Option<&TrainContexts>, t_start: f64) -> Result<Self, TrainError> {
        let columns = progress_columns(cfg, contexts);
        let columns: Vec<&str> = columns.iter().map(String::as_str).collect();
        let monitor_header = format!("#{}", serde_json::json!({ "t_start": t_start, "env_id": cfg.env.name }));
        Ok(Self {
            progress: CsvLog::create(&out.join("progress.csv"), &[], &columns).map_err(io(out))?,
            monitor: CsvLog::create(&out.join("monitor.csv"), &[monitor_header], MONITOR_COLUMNS).map_err(io(out))?,
            eval: CsvLog::create(&out.join("eval.csv"), &[], EVAL_COLUMNS).map_err(io(out))?,
        })
    }

    /// Reopens the logs, cut back to the line counts recorded in the checkpoint.
    fn resume(
        out: &Path,
        cfg: &RawConfig,
        contexts: Option<&TrainContexts>,
        st: &LoopState,
    ) -> Result<Self, TrainError> {
        let columns = progress_columns(cfg, contexts);
        let columns: Vec<&str> = columns.iter().map(String::as_str).collect();
        let open = |name: &str, columns: &[&str], lines: usize| {
            let path = out.join(name);
            CsvLog::resume(&path, columns, lines)
                .map_err(|err| TrainError::Io { path: path.display().to_string(), err })
        };
        Ok(Self {
            progress: open("progress.csv", &columns, st.progress_lines)?,
            monitor: open("monitor.csv", MONITOR_COLUMNS, st.monitor_lines)?,
            eval: open("eval.csv", EVAL_COLUMNS, st.eval_lines)?,
        })
    }
}

/// Trains from scratch into `opts.out` (which must not hold a run yet).
pub fn train(cfg: Config, opts: RunOptions, on_progress: &mut dyn FnMut(Progress)) -> Result<TrainSummary, TrainError> {
    train_with(cfg, opts, Hooks::default(), on_progress)
}

/// [`train`] with the caller's [`Hooks`].
pub fn train_with(
    cfg: Config,
    opts: RunOptions,
    mut hooks: Hooks<'_>,
    on_progress: &mut dyn FnMut(Progress),
) -> Result<TrainSummary, TrainError> {
    let out = opts.out.clone();
    let exists = || TrainError::RunExists(out.display().to_string());
    // An existing folder is locked first, so a folder in use is reported as such, and a run in
    // it before anything is said about the config.
    let early_lock = if out.is_dir() { Some(RunLock::acquire(&out)?) } else { None };
    if early_lock.is_some() && holds_run(&out) {
        return Err(exists());
    }
    // Everything that can be wrong with the config fails here, before the run folder exists.
    let setup = Setup::new(&cfg, &opts, &mut hooks)?;
    let lock = match early_lock {
        Some(lock) => lock,
        None => {
            std::fs::create_dir_all(&out).map_err(io(&out))?;
            let lock = RunLock::acquire(&out)?;
            // Another process may have created the folder and started in it meanwhile.
            if holds_run(&out) {
                return Err(exists());
            }
            lock
        }
    };
    clean_run_folder(&out, None)?;
    start(cfg, opts, setup, lock, hooks, on_progress)
}

/// What a fresh run builds before it writes anything: its contexts, environments and first
/// observation (each of which may fail on a bad config).
struct Setup {
    contexts: Option<TrainContexts>,
    env: Envs,
    eval_env: Option<Box<dyn Env>>,
    schedule: Option<Schedule>,
    /// The first observation (of each sub-environment, for a vector environment).
    obs: Vec<Vec<f32>>,
}

impl Setup {
    fn new(cfg: &Config, opts: &RunOptions, hooks: &mut Hooks<'_>) -> Result<Self, TrainError> {
        let contexts = hooks.contexts(cfg)?;
        let (mut env, eval_env) = hooks.envs(cfg)?;
        let (o, a) = env.dims();
        check_machine(cfg, o, a, opts.device)?;
        let (schedule, options) = match &contexts {
            Some(tc) => {
                let (s, o) = Schedule::start(tc, cfg, opts.seed);
                (Some(s), o)
            }
            None => (None, ResetOptions::default()),
        };
        let first_seed: u64 = seed::stream(opts.seed, streams::ENV).random();
        let obs = match &mut env {
            Envs::One(e) => {
                let (obs, info) = e.reset(Some(first_seed), &options)?;
                if mode_loss_on(cfg) && info.mode.is_none() {
                    return Err(no_mode());
                }
                vec![obs]
            }
            Envs::Vector(_) if contexts.is_some() => return Err(no_vec_curriculum()),
            Envs::Vector(_) if mode_loss_on(cfg) => return Err(no_mode()),
            Envs::Vector(v) => v.reset(first_seed)?,
        };
        Ok(Self { contexts, env, eval_env, schedule, obs })
    }
}

/// Whether the run trains its router on the true mode (`moe.router_mode_loss`).
fn mode_loss_on(cfg: &Config) -> bool {
    cfg.algo == Algo::SacMoe && cfg.moe.router_mode_loss > 0.0
}

fn no_mode() -> TrainError {
    TrainError::Resume(
        "moe.router_mode_loss trains the router on the true mode each step reports, and this environment \
         reports none (a vector or Python environment never does): set moe.router_mode_loss = 0, or train on \
         one of sacmoe's own environments"
            .into(),
    )
}

fn no_vec_curriculum() -> TrainError {
    TrainError::Resume(
        "the curriculum picks each episode's context at its reset, and a vector environment resets its \
         sub-environments itself: train with one environment, or without training contexts"
            .into(),
    )
}

/// Starts the run in the locked, clean folder `opts.out` from step 0.
fn start(
    cfg: Config,
    opts: RunOptions,
    setup: Setup,
    lock: RunLock,
    hooks: Hooks<'_>,
    on_progress: &mut dyn FnMut(Progress),
) -> Result<TrainSummary, TrainError> {
    let out = opts.out.clone();
    crate::device::set_threads(opts.threads);
    tch::manual_seed(opts.seed as i64);
    let Setup { contexts, env, eval_env, schedule, mut obs } = setup;
    let (obs_dim, act_dim) = env.dims();
    let (obs, vec_obs) = match env {
        Envs::One(_) => (obs.remove(0), Vec::new()),
        Envs::Vector(_) => (Vec::new(), obs),
    };
    let vec_episodes = vec![(0.0, 0); vec_obs.len()];
    let sac = initial_agent(&cfg, opts.seed, (obs_dim, act_dim), opts.device);
    let buffer = ReplayBuffer::new(obs_dim, act_dim, cfg.sac.buffer_size.min(cfg.train.steps.max(1)));

    write_run_files(&cfg, &opts)?;
    let t_start = unix_now();
    let logs = Logs::create(&out, &cfg, contexts.as_ref(), t_start)?;
    let st = LoopState {
        seed: opts.seed,
        steps: 0,
        episodes: 0,
        exploration: seed::stream(opts.seed, streams::EXPLORATION),
        policy: seed::stream(opts.seed, streams::POLICY),
        update: seed::stream(opts.seed, streams::UPDATE),
        buffer: seed::stream(opts.seed, streams::BUFFER),
        env: serde_json::Value::Null,
        obs,
        recent: VecDeque::new(),
        progress_lines: logs.progress.lines(),
        monitor_lines: logs.monitor.lines(),
        eval_lines: logs.eval.lines(),
        replay_file: None,
        last_losses: None,
        eval_pending: false,
        replay_crc: None,
        schedule,
        vec_obs,
        vec_episodes,
        vec_steps: 0,
    };
    let trainer = Trainer::new(cfg, opts, (env, eval_env), sac, buffer, st, logs, contexts, t_start, lock);
    trainer.run(hooks.on_step, on_progress)
}

/// Restarts, from step 0, a run that was killed before its first checkpoint: its own config
/// (`config.toml`, with `total_steps` when given) and seed (`meta.json`); the old logs are
/// written anew.
fn restart(
    opts: RunOptions,
    total_steps: Option<usize>,
    lock: RunLock,
    mut hooks: Hooks<'_>,
    on_progress: &mut dyn FnMut(Progress),
) -> Result<TrainSummary, TrainError> {
    let out = opts.out.clone();
    let cfg_path = out.join("config.toml");
    let text = std::fs::read_to_string(&cfg_path).map_err(io(&cfg_path))?;
    let mut raw = RawConfig::from_toml(&text, &cfg_path.display().to_string())?;
    if let Some(total) = total_steps {
        raw.train.steps = total;
    }
    let cfg = raw.validate()?;
    let opts = RunOptions { seed: run_seed(&out)?, ..opts };
    let setup = Setup::new(&cfg, &opts, &mut hooks)?;
    // The old logs are cut to their headers by `start` (its files are created anew).
    clean_run_folder(&out, None)?;
    start(cfg, opts, setup, lock, hooks, on_progress)
}

/// Continues the run in `opts.out` from its checkpoint, up to `total_steps` (the run's
/// configured total when `None`). `opts.seed` is ignored: the run's own seed is used.
pub fn resume(
    opts: RunOptions,
    total_steps: Option<usize>,
    on_progress: &mut dyn FnMut(Progress),
) -> Result<TrainSummary, TrainError> {
    resume_with(opts, total_steps, Hooks::default(), on_progress)
}

/// [`resume`] with the caller's [`Hooks`]. An environment that cannot restore its state
/// ([`EnvError::NoState`]: one from Python without `sacmoe_load_state`) starts a new episode
/// instead, as stable-baselines3 does after `load`; the run is then no longer bit-identical to
/// an uninterrupted one.
pub fn resume_with(
    opts: RunOptions,
    total_steps: Option<usize>,
    mut hooks: Hooks<'_>,
    on_progress: &mut dyn FnMut(Progress),
) -> Result<TrainSummary, TrainError> {
    let out = opts.out.clone();
    if !out.is_dir() {
        return Err(TrainError::Resume(format!(
            "{} is not a run folder; start a run with `sacmoe train --out`",
            out.display()
        )));
    }
    let lock = RunLock::acquire(&out)?;
    if restartable(&out) {
        return restart(opts, total_steps, lock, hooks, on_progress);
    }
    let ckpt_path = out.join(CHECKPOINT_FILE);
    if !ckpt_path.exists() {
        return Err(TrainError::Resume(format!(
            "{} holds no run to resume (no {CHECKPOINT_FILE}, no config.toml); start one with `sacmoe train --out`",
            out.display()
        )));
    }
    let ckpt = Checkpoint::load(&ckpt_path)?;
    let mut raw = RawConfig::from_toml(&ckpt.header.config, &ckpt_path.display().to_string())?;
    if let Some(total) = total_steps {
        raw.train.steps = total;
    }
    let cfg = raw.validate()?;
    let mut st: LoopState = serde_json::from_value(ckpt.header.trainer.clone())
        .map_err(|e| TrainError::Resume(format!("{}: trainer state unreadable: {e}", ckpt_path.display())))?;
    // A run stopped in its final evaluation resumes to run that evaluation alone; one whose
    // final evaluation's row is in eval.csv (whole lines past the checkpoint's) is finished.
    let eval_rows = std::fs::read(out.join("eval.csv")).map_or(0, |b| sacmoe_core::logs::whole_lines(&b));
    let final_eval_left = st.eval_pending && eval_rows <= st.eval_lines;
    if cfg.train.steps < st.steps || (cfg.train.steps == st.steps && !final_eval_left) {
        return Err(TrainError::AlreadyAt { dir: out.display().to_string(), step: st.steps });
    }
    crate::device::set_threads(opts.threads);
    resume_meta(&out, &cfg, st.seed, st.steps, opts.device, opts.threads)?;
    let contexts = hooks.contexts(&cfg)?;
    if contexts.is_some() != st.schedule.is_some() {
        return Err(TrainError::Resume(format!(
            "{}: the checkpoint's curriculum state does not match the run's context set",
            ckpt_path.display()
        )));
    }
    let (mut env, eval_env) = hooks.envs(&cfg).map_err(|e| crate::run_folder::python_only(&out, e))?;
    // An environment that cannot restore its state starts new episodes, from a seed of the
    // resume's own.
    let seed: u64 = seed::stream(st.seed, &format!("{}-resume-{}", streams::ENV, st.steps)).random();
    match &mut env {
        Envs::Vector(_) if contexts.is_some() => return Err(no_vec_curriculum()),
        Envs::Vector(v) => {
            st.vec_obs = v.reset(seed)?;
            st.vec_episodes = vec![(0.0, 0); st.vec_obs.len()];
        }
        Envs::One(e) => {
            let restored = if st.vec_obs.is_empty() {
                // A run trained from Python on one of our environments holds that
                // environment's own state inside the Python one's: restore from it.
                e.load_state(&st.env).or_else(|err| match crate::run_folder::python_env_state(&st.env) {
                    Some(inner) => e.load_state(&inner),
                    None => Err(err),
                })
            } else {
                Err(EnvError::NoState)
            };
            match restored {
                Ok(()) => {}
                Err(EnvError::NoState) => {
                    let options = match (st.schedule.as_mut(), &contexts) {
                        (Some(schedule), Some(tc)) => schedule.current(tc),
                        _ => ResetOptions::default(),
                    };
                    st.obs = e.reset(Some(seed), &options)?.0;
                    st.vec_obs.clear();
                    st.vec_episodes.clear();
                }
                Err(e) => return Err(e.into()),
            }
        }
    }
    let (obs_dim, act_dim) = env.dims();
    check_machine(&cfg, obs_dim, act_dim, opts.device)?;
    clean_run_folder(&out, st.replay_file.as_deref())?;
    let mut sac = initial_agent(&cfg, st.seed, (obs_dim, act_dim), opts.device);
    ckpt.restore_agent(&mut sac, &ckpt_path)?;

    let replay_name = st.replay_file.clone().ok_or_else(|| {
        TrainError::Resume(format!(
            "{} was saved without its replay buffer (train.save_replay = false); it cannot be resumed exactly",
            out.display()
        ))
    })?;
    let replay_path = out.join(&replay_name);
    let saved = ReplayBuffer::load(&replay_path)?;
    if (saved.obs_dim(), saved.act_dim()) != (obs_dim, act_dim) {
        return Err(TrainError::Resume(format!(
            "{} holds transitions of obs {}, act {}; the run's environment has obs {obs_dim}, act {act_dim}: it is \
             another run's file; put this run's {replay_name} back, or start a new run",
            replay_path.display(),
            saved.obs_dim(),
            saved.act_dim()
        )));
    }
    if let Some(expected) = st.replay_crc {
        let found = sacmoe_core::replay::file_checksum(&replay_path)?;
        if found != expected {
            return Err(TrainError::Resume(format!(
                "{} is not the replay buffer {CHECKPOINT_FILE} was written with (checksum {found:08x}, the checkpoint \
                 names {expected:08x}): another run's file? Put this run's {replay_name} back, or start a new run",
                replay_path.display()
            )));
        }
    }
    let capacity = cfg.sac.buffer_size.min(cfg.train.steps.max(1));
    let mut buffer = ReplayBuffer::new(obs_dim, act_dim, capacity.max(saved.capacity()));
    if saved.len() != st.steps.min(saved.capacity()) {
        return Err(TrainError::Resume(format!(
            "{} holds {} transitions, the checkpoint expects {}",
            replay_path.display(),
            saved.len(),
            st.steps
        )));
    }
    if saved.capacity() == buffer.capacity() {
        buffer = saved;
    } else {
        // The run was started with a shorter total: grow the buffer, keeping the order.
        if saved.len() == saved.capacity() && saved.capacity() < st.steps {
            return Err(TrainError::Resume("the replay buffer has already wrapped; cannot grow it".into()));
        }
        for (k, (o, a, r, n, t, u)) in saved.rows().into_iter().enumerate() {
            buffer.push_with_mode(&o, &a, r, &n, t, u, saved.mode(k))?;
        }
    }
    let logs = Logs::resume(&out, &cfg, contexts.as_ref(), &st)?;
    // Record the continuation's command line beside the original.
    let cmd = out.join("command.txt");
    let mut text = std::fs::read_to_string(&cmd).unwrap_or_default();
    text.push_str(&format!("{}\n", opts.command_line));
    std::fs::write(&cmd, text).map_err(io(&cmd))?;
    st.env = serde_json::Value::Null;
    let trainer = Trainer::new(cfg, opts, (env, eval_env), sac, buffer, st, logs, contexts, unix_now(), lock);
    trainer.run(hooks.on_step, on_progress)
}

fn write_run_files(cfg: &Config, opts: &RunOptions) -> Result<(), TrainError> {
    let out = &opts.out;
    let put = |name: &str, text: String| -> Result<(), TrainError> {
        let p = out.join(name);
        std::fs::write(&p, text).map_err(io(&p))
    };
    put("config.toml", cfg.raw.to_toml())?;
    put("command.txt", format!("{}\n", opts.command_line))?;
    let meta = serde_json::json!({
        "sacmoe_version": env!("CARGO_PKG_VERSION"),
        "seed": opts.seed,
        "threads": opts.threads,
        "device": format!("{:?}", opts.device),
        "precision": crate::device::resolve_precision(cfg.raw.sac.precision, opts.device).name(),
        "kernels": crate::kernels::KernelPath::resolve(cfg.raw.sac.kernels, opts.device).name(),
        "machine": crate::device::machine_type(),
        "algo": cfg.algo.name(),
        "env": cfg.env.name,
        "started_unix": unix_now(),
        "checkpoint_format": crate::checkpoint::FORMAT_VERSION,
    });
    put("meta.json", serde_json::to_string_pretty(&meta).unwrap_or_default())
}

impl Trainer {
    #[allow(clippy::too_many_arguments)]
    fn new(
        cfg: Config,
        opts: RunOptions,
        (env, eval_env): (Envs, Option<Box<dyn Env>>),
        sac: Sac,
        buffer: ReplayBuffer,
        st: LoopState,
        logs: Logs,
        contexts: Option<TrainContexts>,
        t_start: f64,
        lock: RunLock,
    ) -> Self {
        let steps_at_start = st.steps;
        Self {
            last_checkpoint: (Instant::now(), 0.0),
            checkpoint_step: (steps_at_start > 0).then_some(steps_at_start),
            lock,
            contexts,
            cfg,
            opts,
            env,
            eval_env,
            sac,
            buffer,
            st,
            logs,
            batch: Batch::default(),
            last: None,
            started: Instant::now(),
            steps_at_start,
            t_start,
        }
    }

    fn run(
        mut self,
        mut on_step: Option<&mut StepHook<'_>>,
        on_progress: &mut dyn FnMut(Progress),
    ) -> Result<TrainSummary, TrainError> {
        let total = self.cfg.train.steps;
        let sac_cfg = self.cfg.sac.clone();
        let mut tcfg = self.cfg.train.clone();
        if self.eval_env.is_none() {
            tcfg.eval_every = 0;
        }
        let mut final_eval = None;
        // A resumed run whose evaluation at this step did not finish runs it now if an
        // uninterrupted run has one here on the grid; the final one comes after the loop.
        if std::mem::take(&mut self.st.eval_pending)
            && tcfg.eval_every > 0
            && self.st.steps.is_multiple_of(tcfg.eval_every)
        {
            final_eval = Some(self.evaluate_or_stop()?);
        }
        while self.st.steps < total {
            let prev = self.st.steps;
            // The rollout's step count, which train_freq counts: environment steps with one
            // environment, vector steps with a vector of them.
            let rollout = match self.env {
                Envs::One(_) => {
                    self.step_one()?;
                    self.st.steps
                }
                Envs::Vector(_) => {
                    if !self.step_vector()? {
                        continue;
                    }
                    self.st.vec_steps
                }
            };
            if self.st.steps > sac_cfg.learning_starts && rollout.is_multiple_of(sac_cfg.train_freq) {
                for _ in 0..sac_cfg.gradient_steps {
                    self.buffer.sample_into(sac_cfg.batch_size, &mut self.st.buffer, &mut self.batch)?;
                    let batch = DeviceBatch::new(&self.batch, &self.sac);
                    self.last = Some(self.sac.update(&batch, &mut self.st.update));
                    if crossed(prev, self.st.steps, tcfg.log_every) || self.st.steps >= total {
                        let mut rng = health_stream(self.st.seed, self.st.steps);
                        if let Some(stats) = self.last.as_mut() {
                            stats.health = self.sac.router_health(&batch, &mut rng);
                        }
                    }
                }
            }

            let s = self.st.steps;
            if crossed(prev, s, tcfg.log_every) {
                self.log_progress()?;
                self.st.progress_lines = self.logs.progress.lines();
            }
            if crossed(prev, s, tcfg.eval_every) {
                final_eval = Some(self.evaluate_or_stop()?);
            }
            let by_steps = crossed(prev, s, tcfg.checkpoint_every);
            if (by_steps || self.checkpoint_due()) && s < total {
                self.save_checkpoint()?;
            }
            if let Some(signal) = sacmoe_core::interrupt::requested() {
                if s < total {
                    self.save_checkpoint()?;
                    return Err(TrainError::Interrupted {
                        signal,
                        step: s,
                        total,
                        dir: self.opts.out.display().to_string(),
                    });
                }
            }
            let report = crossed(prev, s, 100) || s >= total;
            if report || on_step.is_some() {
                let p = self.progress();
                if report {
                    on_progress(p);
                }
                if on_step.as_mut().is_some_and(|hook| !hook(&p, &mut self)) {
                    break;
                }
            }
        }
        // Rows off the logging grid are not counted in the checkpoint's line counts, so that a
        // resumed run drops them and writes exactly the rows an uninterrupted run would.
        if !self.st.steps.is_multiple_of(tcfg.log_every) {
            self.log_progress()?;
        }
        if self.eval_env.is_none() {
            self.save_checkpoint()?;
        } else if tcfg.eval_every == 0 || !self.st.steps.is_multiple_of(tcfg.eval_every) {
            // The checkpoint comes first, so that a stop or a crash during the final
            // evaluation loses no training: a resume runs only the evaluation again.
            self.st.eval_pending = true;
            self.save_checkpoint()?;
            final_eval = Some(self.evaluate_or_stop()?);
        } else {
            self.save_checkpoint()?;
        }
        Ok(TrainSummary {
            steps: self.st.steps,
            episodes: self.st.episodes,
            final_eval,
            elapsed_s: self.started.elapsed().as_secs_f64(),
        })
    }

    /// One step of the one environment: the action, the transition stored, the episode's end
    /// (its monitor row, the curriculum's next context and the reset).
    fn step_one(&mut self) -> Result<(), TrainError> {
        let random = self.st.steps < self.cfg.sac.learning_starts;
        let action = rollout_action(&self.sac, &mut self.st.exploration, &mut self.st.policy, &self.st.obs, random);
        let Envs::One(env) = &mut self.env else { unreachable!("step_one on a vector environment") };
        let env_action = env.action_space().unscale(&action);
        let step = match env.step(&env_action) {
            Err(EnvError::NonFinite { what: "action", index, value, .. }) => {
                return Err(self.diverged(format!("the policy's action is {value} (component {index})")))
            }
            step => step.map_err(|err| TrainError::EnvAt { step: self.st.steps + 1, call: "env.step()", err })?,
        };
        // The stored successor is the step's own observation, also on truncation.
        let (reward, mode) = (step.reward as f32, step.info.mode);
        if mode.is_none() && mode_loss_on(&self.cfg) {
            return Err(no_mode());
        }
        self.buffer.push_with_mode(&self.st.obs, &action, reward, &step.obs, step.terminated, step.truncated, mode)?;
        self.st.steps += 1;
        if step.done() {
            let ep = step.info.episode.as_ref().map_or((f64::NAN, 0), |e| (e.ret, e.len));
            self.episode_end(ep)?;
            let options = match (self.st.schedule.as_mut(), &self.contexts) {
                (Some(schedule), Some(tc)) => {
                    schedule.finish(ep.0, ep.1);
                    schedule.next(tc)
                }
                _ => ResetOptions::default(),
            };
            let Envs::One(env) = &mut self.env else { unreachable!() };
            let at = self.st.steps;
            self.st.obs = env
                .reset(None, &options)
                .map_err(|err| TrainError::EnvAt { step: at, call: "env.reset() after it", err })?
                .0;
        } else {
            self.st.obs = step.obs;
        }
        Ok(())
    }

    /// One step of every sub-environment, in order: actions drawn as [`Self::step_one`] draws
    /// them, each transition stored, each finished episode logged. Whether any transition was
    /// stored (a vector step that only reset sub-environments is not a rollout step).
    fn step_vector(&mut self) -> Result<bool, TrainError> {
        let learning_starts = self.cfg.sac.learning_starts;
        let random = self.st.steps < learning_starts;
        let Envs::Vector(v) = &self.env else { unreachable!("step_vector on one environment") };
        let resetting: Vec<bool> = (0..self.st.vec_obs.len()).map(|i| v.resets_next(i)).collect();
        let actions: Vec<Vec<f32>> = self
            .st
            .vec_obs
            .iter()
            .zip(&resetting)
            .map(|(obs, &resets)| {
                if resets {
                    // Ignored by the environment: no random numbers are spent on it.
                    vec![0.0; self.sac.act_dim]
                } else {
                    rollout_action(&self.sac, &mut self.st.exploration, &mut self.st.policy, obs, random)
                }
            })
            .collect();
        if let Some((i, a)) = actions.iter().enumerate().find(|(_, a)| a.iter().any(|x| !x.is_finite())) {
            let bad = a.iter().find(|x| !x.is_finite()).copied().unwrap_or(f32::NAN);
            return Err(self.diverged(format!("the policy's action for sub-environment {i} is {bad}")));
        }
        let Envs::Vector(v) = &mut self.env else { unreachable!("step_vector on one environment") };
        let env_actions: Vec<Vec<f32>> = actions.iter().map(|a| v.action_space().unscale(a)).collect();
        let at = self.st.steps + 1;
        let steps =
            v.step(&env_actions).map_err(|err| TrainError::EnvAt { step: at, call: "the vector env.step()", err })?;
        if steps.len() != actions.len() {
            return Err(TrainError::Env(EnvError::External(format!(
                "the vector environment returned {} sub-environment steps for {} actions",
                steps.len(),
                actions.len()
            ))));
        }
        let mut stored = false;
        for (i, (out, action)) in steps.into_iter().zip(&actions).enumerate() {
            if let Some(t) = out.transition {
                self.buffer.push(&self.st.vec_obs[i], action, t.reward as f32, &t.obs, t.terminated, t.truncated)?;
                self.st.steps += 1;
                stored = true;
                let ep = &mut self.st.vec_episodes[i];
                *ep = (ep.0 + t.reward, ep.1 + 1);
                if t.terminated || t.truncated {
                    let done = std::mem::take(&mut self.st.vec_episodes[i]);
                    self.episode_end(done)?;
                }
            }
            self.st.vec_obs[i] = out.next_obs;
        }
        self.st.vec_steps += usize::from(stored);
        Ok(stored)
    }

    /// A finished episode (return, length): counted, in the recent window, in monitor.csv.
    fn episode_end(&mut self, ep: (f64, usize)) -> Result<(), TrainError> {
        self.st.episodes += 1;
        self.st.recent.push_back(ep);
        if self.st.recent.len() > 100 {
            self.st.recent.pop_front();
        }
        let t = unix_now() - self.t_start;
        self.logs
            .monitor
            .row(&[Some(round6(ep.0)), Some(ep.1 as f64), Some(round6(t))])
            .map_err(io(self.logs.monitor.path()))?;
        self.st.monitor_lines = self.logs.monitor.lines();
        Ok(())
    }

    fn progress(&self) -> Progress {
        Progress {
            step: self.st.steps,
            total: self.cfg.train.steps,
            recent_return: self.recent_mean().map(|m| m.0),
            episodes: self.st.episodes,
        }
    }

    fn recent_mean(&self) -> Option<(f64, f64)> {
        if self.st.recent.is_empty() {
            return None;
        }
        let n = self.st.recent.len() as f64;
        Some((
            self.st.recent.iter().map(|r| r.0).sum::<f64>() / n,
            self.st.recent.iter().map(|r| r.1 as f64).sum::<f64>() / n,
        ))
    }

    /// The losses of the last update (fetched from the device), an error where one is not finite.
    fn fetch_losses(&mut self) -> Result<(), TrainError> {
        let Some(stats) = self.last.take() else { return Ok(()) };
        let l = stats.values();
        let named = [
            ("the actor loss", l.actor_loss),
            ("the critic loss", l.critic_loss),
            ("the entropy coefficient", l.ent_coef),
            ("the entropy coefficient's loss", l.ent_coef_loss),
        ];
        if let Some((name, v)) = named.iter().find(|(_, v)| !v.is_finite()) {
            return Err(self.diverged(format!("{name} is {v}")));
        }
        self.st.last_losses = Some(l);
        Ok(())
    }

    /// The error of a run whose `what` is no longer finite, saying which checkpoint is kept.
    fn diverged(&self, what: String) -> TrainError {
        let kept = match self.checkpoint_step {
            Some(at) => format!("the checkpoint of step {at} in {} is kept", self.opts.out.display()),
            None => "no checkpoint had been written".into(),
        };
        TrainError::Diverged { step: self.st.steps, what, kept }
    }

    /// Before a write: the folder's lock file is still ours ([`RunLock::verify`]).
    fn verify_lock(&mut self) -> Result<(), TrainError> {
        if let Some(warning) = self.lock.verify()? {
            eprintln!("sacmoe: warning: {warning}");
        }
        Ok(())
    }

    fn log_progress(&mut self) -> Result<(), TrainError> {
        self.verify_lock()?;
        self.fetch_losses()?;
        let elapsed = self.started.elapsed().as_secs_f64();
        let fps = (self.st.steps - self.steps_at_start) as f64 / elapsed.max(1e-9);
        let recent = self.recent_mean();
        let l = self.st.last_losses.as_ref();
        let mut row = vec![
            Some(self.st.steps as f64),
            Some(self.st.episodes as f64),
            Some(fps.floor()),
            Some(elapsed.floor()),
            recent.map(|r| r.0),
            recent.map(|r| r.1),
            l.map(|l| l.actor_loss),
            l.map(|l| l.critic_loss),
            l.map(|l| l.ent_coef),
            l.map(|l| l.ent_coef_loss),
            Some(self.cfg.sac.learning_rate),
            Some(self.sac.n_updates as f64),
        ];
        let experts = self.sac.actor.experts();
        if experts > 0 {
            let moe = l.and_then(|l| l.moe.as_ref());
            row.push(moe.map(|m| m.0));
            row.extend((0..experts).map(|e| moe.map(|m| m.1[e])));
            row.push(moe.map(|m| m.2));
            let h = l.and_then(|l| l.health.as_ref());
            row.extend([
                h.map(|h| h.margin),
                h.map(|h| h.within_noise),
                h.map(|h| h.grad_actor),
                h.map(|h| h.grad_load),
                h.map(|h| h.expert_spread),
            ]);
            if self.sac.actor.mode_loss().is_some() {
                row.push(l.and_then(|l| l.mode_loss));
            }
        }
        if let (Some(tc), Some(schedule)) = (&self.contexts, &self.st.schedule) {
            let cur = &schedule.curriculum;
            row.push(Some(tc.ids[schedule.context] as f64));
            row.extend((0..cur.len()).map(|c| Some(cur.g(c)).filter(|g| !g.is_nan())));
        }
        self.logs.progress.row(&row).map_err(io(self.logs.progress.path()))
    }

    /// The evaluation at this step, its row in eval.csv counted in the checkpoints from now on.
    /// A signal stops it at the end of an episode: the checkpoint is written with the
    /// evaluation pending (a resume runs it again) and the run returns
    /// [`TrainError::Interrupted`].
    fn evaluate_or_stop(&mut self) -> Result<EvalResult, TrainError> {
        match self.evaluate() {
            Err(TrainError::EvalInterrupted(i)) => {
                self.st.eval_pending = true;
                self.save_checkpoint()?;
                Err(TrainError::Interrupted {
                    signal: i.signal,
                    step: self.st.steps,
                    total: self.cfg.train.steps,
                    dir: self.opts.out.display().to_string(),
                })
            }
            Ok(res) => {
                // (The final evaluation's checkpoint, written before it, keeps the flag.)
                self.st.eval_pending = false;
                self.st.eval_lines = self.logs.eval.lines();
                Ok(res)
            }
            Err(e) => Err(e),
        }
    }

    fn evaluate(&mut self) -> Result<EvalResult, TrainError> {
        let sac = &self.sac;
        let mut policy = |obs: &[f32]| sac.act(obs, None);
        let eval_env = self.eval_env.as_mut().expect("evaluations run only with the config's environments");
        let res = evaluate(
            &mut **eval_env,
            &mut policy,
            self.cfg.train.eval_episodes,
            eval_seed_base(self.st.seed),
            &ResetOptions::default(),
        )?;
        self.logs
            .eval
            .row(&[Some(self.st.steps as f64), Some(res.mean_return), Some(res.std_return), Some(res.mean_length)])
            .map_err(io(self.logs.eval.path()))?;
        Ok(res)
    }

    /// Whether the wall-time checkpoint interval has passed (see [`CHECKPOINT_COST_FACTOR`]).
    fn checkpoint_due(&self) -> bool {
        let minutes = self.cfg.train.checkpoint_minutes;
        if minutes <= 0.0 {
            return false;
        }
        let (at, cost) = self.last_checkpoint;
        at.elapsed().as_secs_f64() >= (minutes * 60.0).max(CHECKPOINT_COST_FACTOR * cost)
    }

    fn save_checkpoint(&mut self) -> Result<(), TrainError> {
        // A diverged run keeps its last good checkpoint: its losses are checked before anything
        // is written, its weights and optimiser state before the checkpoint replaces the old one.
        self.verify_lock()?;
        self.fetch_losses()?;
        let t = Instant::now();
        let out = self.opts.out.clone();
        let (old, old_crc) = (self.st.replay_file.clone(), self.st.replay_crc);
        let mut new_replay = None;
        if self.cfg.train.save_replay {
            // A new file per checkpoint; the old one is removed only after the checkpoint that
            // names the new one is in place, so a crash at any point leaves a consistent pair.
            let name = format!("replay-{}.bin", self.st.steps);
            if Some(&name) != old.as_ref() {
                self.st.replay_crc = Some(self.buffer.save(&out.join(&name))?);
                new_replay = Some(name.clone());
            }
            self.st.replay_file = Some(name);
        }
        self.st.env = self.env.save_state();
        let trainer = serde_json::to_value(&self.st).map_err(|e| TrainError::Resume(e.to_string()));
        self.st.env = serde_json::Value::Null;
        let saved = trainer.and_then(|trainer| {
            let ckpt = Checkpoint::from_agent(&self.sac, self.cfg.raw.to_toml(), trainer);
            if let Some(name) = ckpt.non_finite() {
                return Err(self.diverged(format!("the {name} values are no longer finite")));
            }
            ckpt.save(&out.join(CHECKPOINT_FILE)).map_err(TrainError::from)
        });
        if let Err(e) = saved {
            // The old checkpoint still names the old replay file: drop the new one, so that a
            // failed write (a full disk) leaves no orphan behind.
            if let Some(name) = new_replay {
                let _ = std::fs::remove_file(out.join(name));
            }
            self.st.replay_file = old;
            self.st.replay_crc = old_crc;
            return Err(e);
        }
        if let Some(old) = old.filter(|o| Some(o) != self.st.replay_file.as_ref()) {
            let _ = std::fs::remove_file(out.join(old));
        }
        self.last_checkpoint = (Instant::now(), t.elapsed().as_secs_f64());
        self.checkpoint_step = Some(self.st.steps);
        Ok(())
    }
}

impl Live for Trainer {
    fn agent(&self) -> &Sac {
        &self.sac
    }

    fn checkpoint(&mut self) -> Result<(), TrainError> {
        self.save_checkpoint()
    }
}

/// SB3's Monitor rounds r and t to 6 decimals.
fn round6(x: f64) -> f64 {
    (x * 1e6).round() / 1e6
}
