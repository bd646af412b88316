//! Run configuration in two stages, as ripgrep does it: a raw config parsed from TOML (every
//! field defaulted, unknown keys refused) with `--set key=value` overrides applied on top, then
//! validated once into the typed [`Config`] the rest of the code uses. The resolved raw config
//! is what a run folder records, so `--config runs/x/config.toml` repeats a run.

use serde::{Deserialize, Serialize};
use thiserror::Error;

#[derive(Debug, Error)]
pub enum ConfigError {
    #[error("config {source_name}: {message}")]
    Parse { source_name: String, message: String },
    #[error("--set {arg}: expected key=value, e.g. --set sac.gamma=0.98")]
    SetSyntax { arg: String },
    #[error("--set {key}: {message}")]
    SetKey { key: String, message: String },
    #[error("config key {key} = {value}: {message}")]
    Invalid { key: String, value: String, message: String },
}

/// The algorithms `train` knows.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "kebab-case")]
pub enum Algo {
    /// SAC with the MLP actor (design §2).
    Sac,
    /// SAC with the Mixture-of-Experts actor (design §3).
    SacMoe,
    /// SAC whose observation is extended by the active mode's value (the true friction under
    /// the vehicle), in training and evaluation (design §5).
    #[serde(rename = "sac-uptrue")]
    SacUptrue,
    /// SAC trained only on the single-mode contexts of the training set (design §5).
    SacSm,
    /// One SAC per single-mode context; deployed, the policy of the mode closest to the oracle
    /// friction acts (design §5).
    SacSw,
}

impl Algo {
    pub const ALL: [Algo; 5] = [Algo::Sac, Algo::SacMoe, Algo::SacUptrue, Algo::SacSm, Algo::SacSw];

    pub fn name(self) -> &'static str {
        match self {
            Algo::Sac => "sac",
            Algo::SacMoe => "sac-moe",
            Algo::SacUptrue => "sac-uptrue",
            Algo::SacSm => "sac-sm",
            Algo::SacSw => "sac-sw",
        }
    }

    /// Whether the actor is the MoE actor (the others use SAC's MLP actor).
    pub fn is_moe(self) -> bool {
        self == Algo::SacMoe
    }
}

/// The number format of the networks' matrix products (design §2, "Number formats" [ours]).
/// Parameters, Adam moments, losses, log-probabilities, the router and the entropy coefficient
/// stay in f32 either way, every action is taken with f32 products, and checkpoints hold f32.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum Precision {
    /// bf16 on a CPU with bfloat16 matrix instructions (AMX-BF16 or AVX512-BF16), where it
    /// learns as f32 does at twice the speed; f32 elsewhere, GPUs included (where bf16's
    /// parity is not measured). Resolved once per run; meta.json records the result.
    Auto,
    /// Every product in f32.
    F32,
    /// The update's MLP products (the critics, the SAC actor, the MoE encoder) in bfloat16
    /// with f32 accumulation; needs a CPU with AMX-BF16 or AVX512-BF16, or a GPU.
    Bf16,
}

impl Precision {
    pub const ALL: [Precision; 3] = [Precision::Auto, Precision::F32, Precision::Bf16];

    /// The name in configs and on the command line.
    pub fn name(self) -> &'static str {
        match self {
            Precision::Auto => "auto",
            Precision::F32 => "f32",
            Precision::Bf16 => "bf16",
        }
    }
}

impl std::str::FromStr for Precision {
    type Err = String;

    fn from_str(s: &str) -> Result<Self, String> {
        Precision::ALL.into_iter().find(|p| p.name() == s).ok_or_else(|| format!("{s:?}: use auto, f32 or bf16"))
    }
}

/// Which library runs the networks' f32 products on the CPU (design §2, "Kernel paths" [ours]).
/// Both compute the same products in different summation orders: results are bit-identical for
/// a given machine type, precision, path and thread count.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize, Default)]
#[serde(rename_all = "lowercase")]
pub enum Kernels {
    /// oneDNN on AMD Zen 5 and later (where MKL runs at about half the core's peak),
    /// libtorch's default (MKL) elsewhere.
    #[default]
    Auto,
    /// libtorch's default: MKL on x86.
    Mkl,
    /// oneDNN's f32 linear, from the same libtorch.
    Onednn,
}

impl Kernels {
    pub const ALL: [Kernels; 3] = [Kernels::Auto, Kernels::Mkl, Kernels::Onednn];

    /// The name in configs and on the command line.
    pub fn name(self) -> &'static str {
        match self {
            Kernels::Auto => "auto",
            Kernels::Mkl => "mkl",
            Kernels::Onednn => "onednn",
        }
    }
}

impl std::str::FromStr for Kernels {
    type Err = String;

    fn from_str(s: &str) -> Result<Self, String> {
        Kernels::ALL.into_iter().find(|k| k.name() == s).ok_or_else(|| format!("{s:?}: use auto, mkl or onednn"))
    }
}

/// How the MoE actor evaluates its experts; both give the same result.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "kebab-case")]
pub enum Dispatch {
    /// Every expert on every token, weighted by the (mostly zero) routing weights.
    Dense,
    /// Each expert only on the tokens routed to it (gather, compute, scatter-add).
    Gathered,
}

/// What the MoE actor's router reads.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "kebab-case")]
pub enum RouterInput {
    /// Each token (the paper's): tokens of one state can go to different experts.
    Tokens,
    /// The observation [ours]: every token of a state gets the same logits, so experts can be
    /// told apart by the state only, not by the token's position.
    Observation,
}

/// How the MoE actor weighs a token's chosen experts.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "kebab-case")]
pub enum Gate {
    /// The paper's: the softmax renormalised over the k chosen experts (weights sum to 1). With
    /// k = 1 the weight is 1 whatever the logits, so the actor loss gives the router no gradient.
    Renormalised,
    /// [ours] The softmax over all experts, kept on the chosen ones (Switch Transformers' form):
    /// weights sum to less than 1, and with k = 1 the router learns from the actor loss.
    Softmax,
}

/// The MoE actor of design §3 (used when `algo = "sac-moe"`).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct MoeConfig {
    /// T: tokens per observation (the paper's heads).
    pub tokens: usize,
    /// d: width of a token.
    pub token_dim: usize,
    /// E: number of experts.
    pub experts: usize,
    /// k: experts per token.
    pub top_k: usize,
    /// Hidden width of an expert (d -> h -> d).
    pub expert_hidden: usize,
    /// Hidden layers of the encoder obs -> ... -> T*d.
    pub encoder_hidden: Vec<usize>,
    /// Weight of the load-balancing loss in the actor loss.
    pub lambda_load: f64,
    /// Noisy top-k routing (noise N(0, 1/E^2)) inside gradient updates.
    pub routing_noise: bool,
    pub dispatch: Dispatch,
    /// What the router reads: `tokens` (the paper's) or `observation` [ours].
    pub router_input: RouterInput,
    /// How the chosen experts are weighed: `renormalised` (the paper's) or `softmax` [ours].
    pub gate: Gate,
    /// [ours] The router's initial weights and bias times this (1: PyTorch's default init, the
    /// paper's; 0: every expert equally likely at the start, the routing noise's alone).
    pub router_init_scale: f64,
    /// [ours] Weight of the router's mode loss (0: off, the paper's): in training only, a
    /// cross-entropy pulling each state's routing mass (the clean softmax averaged over its
    /// tokens) towards the expert of the true mode the environment reported (privileged, as
    /// SAC-UPTrue's observation; the policy never reads it). Tells a router that cannot find a
    /// split from experts whose split does not help.
    pub router_mode_loss: f64,
    /// [ours] With `router_mode_loss`: the friction cuts that give each mode its expert (a mode
    /// below `cuts[0]` goes to expert 0, one in `[cuts[i-1], cuts[i])` to expert i); 1 to E-1
    /// ascending values.
    pub router_mode_cuts: Vec<f64>,
}

impl Default for MoeConfig {
    fn default() -> Self {
        Self {
            tokens: 8,
            token_dim: 32,
            experts: 4,
            top_k: 2,
            expert_hidden: 64,
            encoder_hidden: vec![256],
            lambda_load: 0.01,
            routing_noise: true,
            dispatch: Dispatch::Gathered,
            router_input: RouterInput::Tokens,
            gate: Gate::Renormalised,
            router_init_scale: 1.0,
            router_mode_loss: 0.0,
            router_mode_cuts: Vec::new(),
        }
    }
}

impl MoeConfig {
    /// The expert [`MoeConfig::router_mode_cuts`] give a mode.
    pub fn mode_expert(&self, mode: f64) -> usize {
        self.router_mode_cuts.iter().take_while(|&&c| mode >= c).count()
    }
}

#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct RawConfig {
    pub algo: Algo,
    pub env: EnvConfig,
    pub sac: SacConfig,
    pub moe: MoeConfig,
    pub train: TrainConfig,
}

impl Default for RawConfig {
    fn default() -> Self {
        Self {
            algo: Algo::Sac,
            env: EnvConfig::default(),
            sac: SacConfig::default(),
            moe: MoeConfig::default(),
            train: TrainConfig::default(),
        }
    }
}

#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct EnvConfig {
    /// Environment name, as listed by `sacmoe check-env --help`.
    pub name: String,
    /// Overrides the environment's own episode limit (0 keeps the environment's).
    pub max_episode_steps: usize,
    /// Options of the racetrack environments (`racetrack-track1`, `racetrack-track2`).
    pub racetrack: RacetrackOptions,
    /// Options of the Walker2d environment (`walker2d`, needs MuJoCo).
    pub walker2d: Walker2dOptions,
}

impl Default for EnvConfig {
    fn default() -> Self {
        Self {
            name: "pendulum".into(),
            max_episode_steps: 0,
            racetrack: RacetrackOptions::default(),
            walker2d: Walker2dOptions::default(),
        }
    }
}

impl EnvConfig {
    /// Whether this is a Walker2d environment (its contexts live in `env.walker2d`).
    pub fn is_walker2d(&self) -> bool {
        self.name.starts_with("walker2d")
    }

    /// The config key and value of the chosen training contexts (empty: all).
    pub fn context_ids(&self) -> (&'static str, &[usize]) {
        if self.is_walker2d() {
            ("env.walker2d.context_ids", &self.walker2d.context_ids)
        } else {
            ("env.racetrack.context_ids", &self.racetrack.context_ids)
        }
    }

    /// Sets the chosen training contexts of the environment's own options.
    pub fn set_context_ids(&mut self, ids: Vec<usize>) {
        if self.is_walker2d() {
            self.walker2d.context_ids = ids;
        } else {
            self.racetrack.context_ids = ids;
        }
    }
}

/// The floor of the Walker2d environment.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "kebab-case")]
pub enum Walker2dFloor {
    /// Gymnasium's plane (friction 0.7 against the feet's 1.9: MuJoCo takes the larger);
    /// contexts have no effect. For the equivalence check with Gymnasium.
    Stock,
    /// Box tiles along x with `priority = 1`, so each tile's friction is the contact's (design §6.2).
    Tiles,
}

/// The Walker2d environment's options; the defaults are design §6.2's.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct Walker2dOptions {
    /// Contexts drawn at a reset that names none: `walker-train` (all 1.0, all 0.1, and
    /// alternating 1.0 / 0.1 stretches), `walker-eval:MU` (one friction everywhere) or
    /// `walker-eval:MU1,MU2` (alternating stretches of random length, starting with either).
    pub contexts: String,
    /// Train only on these contexts of the set (ids as in the set; empty: all). `sac-sm` and
    /// `sac-sw` set the single-mode ones themselves.
    pub context_ids: Vec<usize>,
    pub floor: Walker2dFloor,
    /// Length of a floor tile along x (m).
    pub tile_length: f64,
    /// The stretches of a mixed context are uniform in this range of lengths (m).
    pub stretch: [f64; 2],
    /// Healthy while the torso angle is within (-healthy_angle, healthy_angle) rad (the
    /// paper's 0.8; Gymnasium's Walker2d-v5 uses 1).
    pub healthy_angle: f64,
}

impl Default for Walker2dOptions {
    fn default() -> Self {
        Self {
            contexts: "walker-train".into(),
            context_ids: Vec::new(),
            floor: Walker2dFloor::Tiles,
            tile_length: 0.5,
            stretch: [2.0, 6.0],
            healthy_angle: 0.8,
        }
    }
}

/// What the racetrack's policy observes (design §6.1).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "kebab-case")]
pub enum RacetrackObservation {
    /// The (2, 12, 12) ego-aligned occupancy grid, then the ego state (design §6.1).
    GridState,
    /// The occupancy grid alone (the paper's observation).
    Grid,
    /// The ego state and a preview of the road (offset, heading error, curvature ahead): small
    /// and fast, for quick experiments.
    State,
}

/// The racetrack's options; the defaults are design §6.1's.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct RacetrackOptions {
    pub observation: RacetrackObservation,
    /// Contexts drawn (uniformly, from the environment's stream) at a reset that names none:
    /// a named set (`track1-train`, `track1-eval:LM`, `uniform:0.3`, ...) or a layout file
    /// (`path/to/layout.toml`); empty takes the track's default (`track1-train`,
    /// `track2-eval:LMH`).
    pub contexts: String,
    /// Train only on these contexts of the set (ids as in the set; empty: all). `sac-sm` sets
    /// the single-mode ones itself.
    pub context_ids: Vec<usize>,
    /// Reference speed of the progress term: driving `v_ref` m/s along the lap earns 1 per step.
    pub v_ref: f64,
    /// Weight of the lane-centering term `1 / (1 + 4 d^2)` (d: distance to the nearest lane centre).
    pub centering_weight: f64,
    /// Weight of the action-change penalty `|a_t - a_{t-1}|^2` (actions in [-1, 1]).
    pub action_change_weight: f64,
    /// Reward of leaving the road (the episode terminates).
    pub crash_reward: f64,
    /// Integration sub-steps per 0.2 s policy step (12: 60 Hz).
    pub substeps: usize,
}

impl Default for RacetrackOptions {
    fn default() -> Self {
        Self {
            observation: RacetrackObservation::GridState,
            contexts: String::new(),
            context_ids: Vec::new(),
            v_ref: 10.0,
            centering_weight: 0.1,
            action_change_weight: 0.05,
            crash_reward: -1.0,
            substeps: 12,
        }
    }
}

/// SAC's hyper-parameters; defaults are stable-baselines3 2.x's (design §2).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct SacConfig {
    /// Adam step size for actor, critics and log_alpha.
    pub learning_rate: f64,
    pub buffer_size: usize,
    pub batch_size: usize,
    pub gamma: f64,
    /// Polyak coefficient: target <- tau * online + (1 - tau) * target.
    pub tau: f64,
    /// Environment steps of uniform random actions before learning starts.
    pub learning_starts: usize,
    /// Environment steps between gradient phases.
    pub train_freq: usize,
    /// Gradient steps per gradient phase.
    pub gradient_steps: usize,
    /// Initial entropy coefficient alpha = exp(log_alpha).
    pub ent_coef_init: f64,
    /// Target entropy; unset means -dim(A).
    pub target_entropy: Option<f64>,
    pub log_std_min: f64,
    pub log_std_max: f64,
    pub actor_hidden: Vec<usize>,
    pub critic_hidden: Vec<usize>,
    /// The number format of the matrix products (`--precision` sets it; `auto` by default).
    pub precision: Precision,
    /// The library of the f32 products on the CPU (`--kernels` sets it) [ours].
    pub kernels: Kernels,
}

impl Default for SacConfig {
    fn default() -> Self {
        Self {
            learning_rate: 3e-4,
            buffer_size: 1_000_000,
            batch_size: 256,
            gamma: 0.99,
            tau: 0.005,
            learning_starts: 100,
            train_freq: 1,
            gradient_steps: 1,
            ent_coef_init: 1.0,
            target_entropy: None,
            log_std_min: -20.0,
            log_std_max: 2.0,
            actor_hidden: vec![256, 256],
            critic_hidden: vec![256, 256],
            precision: Precision::Auto,
            kernels: Kernels::Auto,
        }
    }
}

#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct TrainConfig {
    /// Total environment steps (`--steps` sets it).
    pub steps: usize,
    /// Environment steps between evaluations (0: only at the end).
    pub eval_every: usize,
    pub eval_episodes: usize,
    /// Environment steps between rows of progress.csv.
    pub log_every: usize,
    /// Environment steps between checkpoints (0: none by steps).
    pub checkpoint_every: usize,
    /// Minutes of wall time between checkpoints (0: none by time). Never more often than 50
    /// times the last checkpoint's own duration, so that checkpointing costs under 2% of a run.
    /// A run also checkpoints at its end and when interrupted (SIGINT, SIGTERM, SIGUSR1).
    pub checkpoint_minutes: f64,
    /// Save the replay buffer beside the checkpoint (needed for an exact resume).
    pub save_replay: bool,
    /// How episodes pick their context from a finite context set (the racetrack's
    /// `env.racetrack.contexts`): "A" uniform, "B" step balancing, "C" performance aware (design §4).
    pub curriculum: crate::curriculum::CurriculumKind,
}

impl Default for TrainConfig {
    fn default() -> Self {
        Self {
            steps: 15_000,
            eval_every: 5_000,
            eval_episodes: 5,
            log_every: 1_000,
            checkpoint_every: 0,
            checkpoint_minutes: 10.0,
            save_replay: true,
            curriculum: crate::curriculum::CurriculumKind::Uniform,
        }
    }
}

/// The validated configuration. Field meanings are those of [`RawConfig`].
#[derive(Debug, Clone, PartialEq)]
pub struct Config {
    pub raw: RawConfig,
}

impl std::ops::Deref for Config {
    type Target = RawConfig;
    fn deref(&self) -> &RawConfig {
        &self.raw
    }
}

/// The error for `key` set to `value`, with what it must be.
fn bad<T>(key: &str, value: &dyn std::fmt::Display, message: &str) -> Result<T, ConfigError> {
    Err(ConfigError::Invalid { key: key.into(), value: value.to_string(), message: message.into() })
}

impl RawConfig {
    /// Parses TOML text; `source_name` names it in errors (a path, or "defaults").
    pub fn from_toml(text: &str, source_name: &str) -> Result<Self, ConfigError> {
        toml::from_str(text).map_err(|e| ConfigError::Parse { source_name: source_name.into(), message: e.to_string() })
    }

    /// Applies `key=value` overrides (dotted keys, TOML values; a bare word is a string).
    pub fn with_overrides(&self, sets: &[String]) -> Result<Self, ConfigError> {
        let mut table = toml::Value::try_from(self)
            .map_err(|e| ConfigError::Parse { source_name: "resolved config".into(), message: e.to_string() })?;
        for arg in sets {
            let (key, value) = arg.split_once('=').ok_or_else(|| ConfigError::SetSyntax { arg: arg.clone() })?;
            let key = key.trim();
            let value = value.trim();
            let parsed = toml::from_str::<toml::Table>(&format!("v = {value}")).ok().and_then(|mut t| t.remove("v"));
            // A whole number TOML cannot hold is that, not a string.
            let digits = value.strip_prefix(['-', '+']).unwrap_or(value).replace('_', "");
            if parsed.is_none() && !digits.is_empty() && digits.bytes().all(|b| b.is_ascii_digit()) {
                return Err(ConfigError::SetKey {
                    key: key.into(),
                    message: format!("{value} is too large for a whole number (at most {})", i64::MAX),
                });
            }
            let parsed = parsed.unwrap_or_else(|| toml::Value::String(value.to_string()));
            set_path(&mut table, key, parsed)?;
            // Deserialise after each override so that the error names the key just set.
            Self::deserialize(table.clone())
                .map_err(|e| ConfigError::SetKey { key: key.into(), message: e.to_string() })?;
        }
        Self::deserialize(table).map_err(|e| ConfigError::Parse { source_name: "--set".into(), message: e.to_string() })
    }

    pub fn to_toml(&self) -> String {
        toml::to_string_pretty(self).unwrap_or_default()
    }

    /// Checks every value once; the error names the key and says what is allowed.
    pub fn validate(self) -> Result<Config, ConfigError> {
        self.check_sac()?;
        self.check_widths()?;
        self.check_moe()?;
        self.check_env()?;
        self.check_train()?;
        Ok(Config { raw: self })
    }

    /// `[sac]`: rates, sizes and ranges.
    fn check_sac(&self) -> Result<(), ConfigError> {
        let s = &self.sac;
        if !(s.learning_rate > 0.0 && s.learning_rate.is_finite()) {
            return bad("sac.learning_rate", &s.learning_rate, "must be a positive number");
        }
        if s.buffer_size == 0 {
            return bad("sac.buffer_size", &s.buffer_size, "must be at least 1");
        }
        if s.batch_size == 0 {
            return bad("sac.batch_size", &s.batch_size, "must be at least 1");
        }
        if !(0.0..=1.0).contains(&s.gamma) {
            return bad("sac.gamma", &s.gamma, "must be in [0, 1]");
        }
        if !(0.0..=1.0).contains(&s.tau) {
            return bad("sac.tau", &s.tau, "must be in [0, 1] (1 copies the critics into the targets)");
        }
        if s.batch_size > s.buffer_size {
            return bad(
                "sac.batch_size",
                &s.batch_size,
                &format!("must not exceed sac.buffer_size = {} (batches are sampled from the buffer)", s.buffer_size),
            );
        }
        if s.gradient_steps == 0 {
            return bad("sac.gradient_steps", &s.gradient_steps, "must be at least 1 (0 would learn nothing)");
        }
        if s.train_freq == 0 {
            return bad("sac.train_freq", &s.train_freq, "must be at least 1");
        }
        if !(s.ent_coef_init > 0.0 && s.ent_coef_init.is_finite()) {
            return bad("sac.ent_coef_init", &s.ent_coef_init, "must be a positive number (alpha = exp(log_alpha))");
        }
        if let Some(t) = s.target_entropy {
            if !t.is_finite() {
                return bad("sac.target_entropy", &t, "must be finite (leave it unset for -dim(A))");
            }
        }
        if s.log_std_min.partial_cmp(&s.log_std_max) != Some(std::cmp::Ordering::Less) {
            return bad("sac.log_std_min", &s.log_std_min, "must be below sac.log_std_max");
        }
        Ok(())
    }

    /// The hidden layers of the actor, the critics and the MoE encoder.
    fn check_widths(&self) -> Result<(), ConfigError> {
        for (key, widths) in [
            ("sac.actor_hidden", &self.sac.actor_hidden),
            ("sac.critic_hidden", &self.sac.critic_hidden),
            ("moe.encoder_hidden", &self.moe.encoder_hidden),
        ] {
            if widths.contains(&0) {
                return bad(key, &format!("{widths:?}"), "layer widths must be positive");
            }
            if widths.iter().any(|&w| w > MAX_WIDTH) {
                return bad(key, &format!("{widths:?}"), &format!("layer widths must be at most {MAX_WIDTH}"));
            }
        }
        Ok(())
    }

    /// `[moe]`: the token, expert and router sizes, the load-loss weight.
    fn check_moe(&self) -> Result<(), ConfigError> {
        let m = &self.moe;
        for (key, v) in [
            ("moe.tokens", m.tokens),
            ("moe.token_dim", m.token_dim),
            ("moe.experts", m.experts),
            ("moe.top_k", m.top_k),
            ("moe.expert_hidden", m.expert_hidden),
        ] {
            if v == 0 {
                return bad(key, &v, "must be at least 1");
            }
        }
        if m.top_k > m.experts {
            return bad("moe.top_k", &m.top_k, &format!("must not exceed moe.experts = {}", m.experts));
        }
        for (key, v) in [
            ("moe.tokens", m.tokens),
            ("moe.token_dim", m.token_dim),
            ("moe.experts", m.experts),
            ("moe.expert_hidden", m.expert_hidden),
        ] {
            if v > MAX_WIDTH {
                return bad(key, &v, &format!("must be at most {MAX_WIDTH}"));
            }
        }
        if !(m.lambda_load >= 0.0 && m.lambda_load.is_finite()) {
            return bad("moe.lambda_load", &m.lambda_load, "must be a non-negative number");
        }
        if !(m.router_init_scale >= 0.0 && m.router_init_scale.is_finite()) {
            return bad(
                "moe.router_init_scale",
                &m.router_init_scale,
                "must be a non-negative number (1: the default init)",
            );
        }
        if !(m.router_mode_loss >= 0.0 && m.router_mode_loss.is_finite()) {
            return bad("moe.router_mode_loss", &m.router_mode_loss, "must be a non-negative number (0: off)");
        }
        let cuts = &m.router_mode_cuts;
        let shown = format!("{cuts:?}");
        if m.router_mode_loss > 0.0 && (cuts.is_empty() || cuts.len() >= m.experts) {
            return bad(
                "moe.router_mode_cuts",
                &shown,
                &format!(
                    "must give 1 to {} frictions (moe.experts - 1) with moe.router_mode_loss > 0, e.g. [0.3] for the \
                     floors 0.1 and 1.0",
                    m.experts - 1
                ),
            );
        }
        if cuts.iter().any(|c| !c.is_finite()) || cuts.windows(2).any(|w| w[0] >= w[1]) {
            return bad("moe.router_mode_cuts", &shown, "must be finite and strictly ascending");
        }
        Ok(())
    }

    /// `[env]`: a name, and the racetrack's and Walker2d's options.
    fn check_env(&self) -> Result<(), ConfigError> {
        if self.env.name.trim().is_empty() {
            return bad("env.name", &"\"\"", "must name an environment");
        }
        let rt = &self.env.racetrack;
        if !(rt.v_ref > 0.0 && rt.v_ref.is_finite()) {
            return bad("env.racetrack.v_ref", &rt.v_ref, "must be a positive speed in m/s");
        }
        for (key, w) in [
            ("env.racetrack.centering_weight", rt.centering_weight),
            ("env.racetrack.action_change_weight", rt.action_change_weight),
        ] {
            if !(w >= 0.0 && w.is_finite()) {
                return bad(key, &w, "must be finite and >= 0");
            }
        }
        if !rt.crash_reward.is_finite() {
            return bad("env.racetrack.crash_reward", &rt.crash_reward, "must be finite");
        }
        if !(1..=1000).contains(&rt.substeps) {
            return bad("env.racetrack.substeps", &rt.substeps, "must be in 1..=1000 (12 integrates at 60 Hz)");
        }
        let w = &self.env.walker2d;
        if !(w.tile_length >= 0.05 && w.tile_length <= 10.0) {
            return bad("env.walker2d.tile_length", &w.tile_length, "must be in [0.05, 10] m");
        }
        if !(w.stretch[0] > 0.0 && w.stretch[0] <= w.stretch[1] && w.stretch[1].is_finite()) {
            return bad(
                "env.walker2d.stretch",
                &format!("{:?}", w.stretch),
                "must be [min, max] lengths in m with 0 < min <= max",
            );
        }
        if !(w.healthy_angle > 0.0 && w.healthy_angle.is_finite()) {
            return bad("env.walker2d.healthy_angle", &w.healthy_angle, "must be a positive angle in rad");
        }
        Ok(())
    }

    /// `[train]`: steps, logging, checkpoints, evaluation.
    fn check_train(&self) -> Result<(), ConfigError> {
        let t = &self.train;
        if t.steps == 0 {
            return bad("train.steps", &t.steps, "must be at least 1");
        }
        if t.log_every == 0 {
            return bad("train.log_every", &t.log_every, "must be at least 1");
        }
        if !(t.checkpoint_minutes >= 0.0 && t.checkpoint_minutes.is_finite()) {
            return bad(
                "train.checkpoint_minutes",
                &t.checkpoint_minutes,
                "must be a finite number of minutes >= 0 (0: no checkpoints by time)",
            );
        }
        if t.eval_episodes == 0 {
            return bad("train.eval_episodes", &t.eval_episodes, "must be at least 1");
        }
        Ok(())
    }
}

impl RawConfig {
    /// Warnings for keys that are set (differ from their defaults) but that this run does not
    /// use: `[moe]` without the MoE actor, `env.racetrack.*` or `env.walker2d.*` on another
    /// environment, a curriculum without a context set. They are ignored, not refused, so
    /// that one base config can serve several algorithms and environments.
    pub fn unused_keys(&self) -> Vec<String> {
        let mut out = Vec::new();
        let racetrack = self.env.name.starts_with("racetrack");
        let walker = self.env.is_walker2d();
        let mut section = |set: Vec<String>, why: String| {
            if !set.is_empty() {
                out.push(format!("{} {} ignored: {why}", set.join(", "), if set.len() == 1 { "is" } else { "are" }));
            }
        };
        if !self.algo.is_moe() {
            section(
                changed_keys("moe", &self.moe, &MoeConfig::default()),
                format!("algo = {:?} has no MoE actor", self.algo.name()),
            );
        }
        if !racetrack {
            let set = changed_keys("env.racetrack", &self.env.racetrack, &RacetrackOptions::default());
            section(set, format!("env.name = {:?} is not a racetrack", self.env.name));
        }
        if !walker {
            let set = changed_keys("env.walker2d", &self.env.walker2d, &Walker2dOptions::default());
            section(set, format!("env.name = {:?} is not walker2d", self.env.name));
        }
        if !racetrack && !walker && self.train.curriculum != crate::curriculum::CurriculumKind::Uniform {
            out.push(format!(
                "train.curriculum is ignored: {:?} has no finite context set to pick from (the racetracks and walker2d have)",
                self.env.name
            ));
        }
        out
    }
}

/// The dotted keys under `prefix` whose values in `a` differ from `b`'s.
fn changed_keys<T: Serialize>(prefix: &str, a: &T, b: &T) -> Vec<String> {
    let (Ok(toml::Value::Table(a)), Ok(toml::Value::Table(b))) = (toml::Value::try_from(a), toml::Value::try_from(b))
    else {
        return Vec::new();
    };
    let mut keys: Vec<String> =
        a.iter().filter(|(k, v)| b.get(*k) != Some(*v)).map(|(k, _)| format!("{prefix}.{k}")).collect();
    keys.extend(b.keys().filter(|k| !a.contains_key(*k)).map(|k| format!("{prefix}.{k}")));
    keys.sort();
    keys
}

/// The widest layer a config may ask for (absurd sizes are refused before anything is
/// allocated; what fits the machine's memory is checked when a run starts).
pub const MAX_WIDTH: usize = 1 << 20;

fn set_path(root: &mut toml::Value, key: &str, value: toml::Value) -> Result<(), ConfigError> {
    let mut node = root;
    let parts: Vec<&str> = key.split('.').collect();
    for (i, part) in parts.iter().enumerate() {
        let table = node.as_table_mut().ok_or_else(|| ConfigError::SetKey {
            key: key.into(),
            message: format!("{} is not a section", parts[..i].join(".")),
        })?;
        if i + 1 == parts.len() {
            table.insert(part.to_string(), value);
            return Ok(());
        }
        node = table.entry(part.to_string()).or_insert_with(|| toml::Value::Table(toml::Table::new()));
    }
    Err(ConfigError::SetSyntax { arg: key.into() })
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn defaults_are_sb3s_and_round_trip() {
        let c = RawConfig::default();
        assert_eq!((c.sac.batch_size, c.sac.gamma, c.sac.tau, c.sac.learning_starts), (256, 0.99, 0.005, 100));
        let back = RawConfig::from_toml(&c.to_toml(), "x").unwrap();
        assert_eq!(back, c);
        assert_eq!(RawConfig::from_toml("", "empty").unwrap(), c);
    }

    #[test]
    fn unknown_keys_are_named() {
        let err = RawConfig::from_toml("[sac]\ngama = 0.9\n", "my.toml").unwrap_err().to_string();
        assert!(err.contains("my.toml") && err.contains("gama"), "{err}");
        let err = RawConfig::default().with_overrides(&["sac.gama=0.9".into()]).unwrap_err().to_string();
        assert!(err.contains("sac.gama") && err.contains("unknown field"), "{err}");
        let err = RawConfig::default().with_overrides(&["nosuch.x=1".into()]).unwrap_err().to_string();
        assert!(err.contains("nosuch"), "{err}");
    }

    #[test]
    fn wrong_types_are_named() {
        let err = RawConfig::from_toml("[sac]\nbatch_size = \"big\"\n", "c.toml").unwrap_err().to_string();
        assert!(err.contains("batch_size"), "{err}");
        let err = RawConfig::default().with_overrides(&["sac.batch_size=big".into()]).unwrap_err().to_string();
        assert!(err.contains("sac.batch_size"), "{err}");
        assert!(matches!(
            RawConfig::default().with_overrides(&["sac.batch_size".into()]),
            Err(ConfigError::SetSyntax { .. })
        ));
    }

    #[test]
    fn overrides_apply() {
        let c = RawConfig::default()
            .with_overrides(&["sac.gamma=0.98".into(), "env.name=identity".into(), "sac.actor_hidden=[64, 64]".into()])
            .unwrap();
        assert_eq!(c.sac.gamma, 0.98);
        assert_eq!(c.env.name, "identity");
        assert_eq!(c.sac.actor_hidden, vec![64, 64]);
    }

    #[test]
    fn keys_a_run_does_not_use_are_reported() {
        assert!(RawConfig::default().unused_keys().is_empty());
        let c = RawConfig::default()
            .with_overrides(&[
                "moe.experts=8".into(),
                "env.racetrack.v_ref=12.0".into(),
                "train.curriculum=\"C\"".into(),
            ])
            .unwrap();
        let w = c.unused_keys();
        assert_eq!(w.len(), 3, "{w:?}");
        assert!(w[0].contains("moe.experts") && w[0].contains("no MoE actor"), "{w:?}");
        assert!(w[1].contains("env.racetrack.v_ref") && w[1].contains("not a racetrack"), "{w:?}");
        assert!(w[2].contains("train.curriculum"), "{w:?}");
        let used = RawConfig::default()
            .with_overrides(&[
                "algo=sac-moe".into(),
                "moe.experts=8".into(),
                "env.name=racetrack-track1".into(),
                "env.racetrack.v_ref=12.0".into(),
                "train.curriculum=\"C\"".into(),
            ])
            .unwrap();
        assert!(used.unused_keys().is_empty(), "{:?}", used.unused_keys());
    }

    #[test]
    fn impossible_values_are_named() {
        for (set, key) in [
            ("sac.gamma=1.5", "sac.gamma"),
            ("sac.tau=-0.1", "sac.tau"),
            ("sac.batch_size=0", "sac.batch_size"),
            ("sac.learning_rate=0", "sac.learning_rate"),
            ("sac.log_std_min=3", "sac.log_std_min"),
            ("sac.critic_hidden=[256, 0]", "sac.critic_hidden"),
            ("train.steps=0", "train.steps"),
            ("moe.top_k=5", "moe.top_k"),
            ("moe.experts=0", "moe.experts"),
            ("moe.lambda_load=-1", "moe.lambda_load"),
            ("sac.gradient_steps=0", "sac.gradient_steps"),
            ("sac.batch_size=2000000", "sac.buffer_size"),
            ("train.checkpoint_minutes=-1", "train.checkpoint_minutes"),
        ] {
            let err = RawConfig::default().with_overrides(&[set.into()]).unwrap().validate().unwrap_err().to_string();
            assert!(err.contains(key), "{set}: {err}");
        }
    }
}
