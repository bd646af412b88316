//! The environments of sacmoe, behind one registry: [`make`] builds a wrapped environment by
//! name, [`NAMES`] lists them.

pub mod bicycle;
pub mod contexts;
pub mod identity;
pub mod pendulum;
pub mod racetrack;
#[cfg(feature = "mujoco")]
pub mod walker2d;

use sacmoe_core::config::EnvConfig;
use sacmoe_core::wrappers::standard;
use sacmoe_core::Env;
use thiserror::Error;

use crate::bicycle::{Bicycle, Workspace};
use crate::racetrack::{Racetrack, TrackId};

#[derive(Debug, Error)]
pub enum MakeError {
    #[error("unknown environment {name:?}; known: {}", NAMES.join(", "))]
    Unknown { name: String },
    #[error("{key}: {err}")]
    Contexts { key: &'static str, err: contexts::ContextError },
    #[error(
        "{name} needs MuJoCo, and this binary was built without it: run through ./sacmoe (it installs MuJoCo 3.17.0 and builds with it), or `source scripts/env.sh && cargo build --release --features mujoco`"
    )]
    NeedsMujoco { name: String },
    #[cfg(feature = "mujoco")]
    #[error(transparent)]
    Walker2d(#[from] walker2d::Walker2dError),
}

impl From<contexts::ContextError> for MakeError {
    fn from(err: contexts::ContextError) -> Self {
        MakeError::Contexts { key: "env.racetrack.contexts", err }
    }
}

/// The environments that need MuJoCo (built with the `mujoco` feature).
pub const MUJOCO_NAMES: &[&str] = &["walker2d"];

/// Environment names accepted by [`make`].
#[cfg(not(feature = "mujoco"))]
pub const NAMES: &[&str] =
    &["pendulum", "identity", "racetrack-track1", "racetrack-track2", "bicycle", "bicycle-mode1", "bicycle-mode2"];
/// Environment names accepted by [`make`].
#[cfg(feature = "mujoco")]
pub const NAMES: &[&str] = &[
    "pendulum",
    "identity",
    "racetrack-track1",
    "racetrack-track2",
    "bicycle",
    "bicycle-mode1",
    "bicycle-mode2",
    "walker2d",
];

/// The stretch of x the Walker2d contexts cover, and their stretch lengths.
fn walker_set(cfg: &EnvConfig, spec: &str) -> Result<contexts::ContextSet, MakeError> {
    let w = &cfg.walker2d;
    contexts::walker_set(spec, WALKER_FLOOR_EXTENT, (w.stretch[0], w.stretch[1]))
        .map_err(|err| MakeError::Contexts { key: "env.walker2d.contexts", err })
}

/// The stretch of x (m) the Walker2d floor tiles cover; the walker starts at 0.
pub const WALKER_FLOOR_EXTENT: (f64, f64) = (-5.0, 80.0);

/// The racetrack's track for an environment name, if it is one.
pub fn racetrack_id(name: &str) -> Option<TrackId> {
    match name {
        "racetrack-track1" | "racetrack" => Some(TrackId::Track1),
        "racetrack-track2" => Some(TrackId::Track2),
        _ => None,
    }
}

/// Builds the environment `name` with its default options, wrapped with order enforcing, the
/// finiteness check, the time limit (the env's own, or `max_episode_steps` when given) and
/// episode statistics.
pub fn make(name: &str, max_episode_steps: Option<usize>) -> Result<Box<dyn Env>, MakeError> {
    let cfg =
        EnvConfig { name: name.to_string(), max_episode_steps: max_episode_steps.unwrap_or(0), ..EnvConfig::default() };
    make_env(&cfg)
}

/// The finite context set a run trains on (a curriculum picks among its contexts), or `None`
/// when the environment has none (Pendulum) or its set is a sampler.
pub fn finite_contexts(cfg: &EnvConfig) -> Result<Option<contexts::ContextSet>, MakeError> {
    if cfg.is_walker2d() {
        return walker_set(cfg, &cfg.walker2d.contexts).map(Some);
    }
    let Some(id) = racetrack_id(&cfg.name) else { return Ok(None) };
    let set = racetrack::regions::resolve(id.context_spec(&cfg.racetrack), &id.track())?;
    Ok(set.len().is_some().then_some(set))
}

/// Resolves a context-set spec (a named set or a layout file) for the environment of `cfg`;
/// errors name `--contexts`, where such a spec comes from.
pub fn resolve_contexts(cfg: &EnvConfig, spec: &str) -> Result<contexts::ContextSet, MakeError> {
    let named = |err| MakeError::Contexts { key: "--contexts", err };
    if cfg.is_walker2d() {
        let w = &cfg.walker2d;
        return contexts::walker_set(spec, WALKER_FLOOR_EXTENT, (w.stretch[0], w.stretch[1])).map_err(named);
    }
    let id = racetrack_id(&cfg.name).ok_or_else(|| {
        let message = format!("{} has no friction contexts (the racetracks and walker2d have)", cfg.name);
        named(contexts::ContextError::Layout { source_name: spec.to_string(), message })
    })?;
    racetrack::regions::resolve(spec, &id.track()).map_err(named)
}

/// Builds the environment a run's `[env]` table describes, wrapped as [`make`] does.
pub fn make_env(cfg: &EnvConfig) -> Result<Box<dyn Env>, MakeError> {
    let limit = (cfg.max_episode_steps > 0).then_some(cfg.max_episode_steps);
    if let Some(id) = racetrack_id(&cfg.name) {
        return Ok(standard(Racetrack::new(id, &cfg.racetrack)?, limit));
    }
    match cfg.name.as_str() {
        "pendulum" | "Pendulum-v1" => Ok(standard(pendulum::Pendulum::new(), limit)),
        "identity" => Ok(standard(identity::Identity::new(1), limit)),
        "bicycle" => Ok(standard(Bicycle::new(Workspace::Mixed), limit)),
        "bicycle-mode1" => Ok(standard(Bicycle::new(Workspace::Mode1), limit)),
        "bicycle-mode2" => Ok(standard(Bicycle::new(Workspace::Mode2), limit)),
        #[cfg(feature = "mujoco")]
        "walker2d" => Ok(standard(walker2d::Walker2d::new(&cfg.walker2d)?, limit)),
        name if MUJOCO_NAMES.contains(&name) => Err(MakeError::NeedsMujoco { name: name.to_string() }),
        _ => Err(MakeError::Unknown { name: cfg.name.clone() }),
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use sacmoe_core::check::{check_env, Outcome};
    use sacmoe_core::ResetOptions;

    #[test]
    fn every_registered_env_passes_check_env() {
        for name in NAMES {
            let checks = check_env(&|| make(name, None).unwrap(), &ResetOptions::default());
            for c in &checks {
                assert!(!matches!(c.outcome, Outcome::Fail(_)), "{name}: {}: {:?}", c.name, c.outcome);
            }
        }
    }

    #[test]
    fn unknown_names_list_the_known_ones() {
        let err = make("pendullum", None).err().unwrap().to_string();
        assert!(err.contains("pendulum") && err.contains("identity"), "{err}");
    }
}
