//! The environments of sacmoe, behind one registry: [`make`] builds a wrapped environment by
//! name, [`NAMES`] lists them.

pub mod bicycle;
pub mod contexts;
pub mod identity;
pub mod pendulum;
pub mod racetrack;

use sacmoe_core::config::{EnvConfig, RacetrackOptions};
use sacmoe_core::wrappers::standard;
use sacmoe_core::Env;
use thiserror::Error;

use crate::bicycle::{Bicycle, Workspace};
use crate::racetrack::{Racetrack, TrackId};

#[derive(Debug, Error)]
pub enum MakeError {
    #[error("unknown environment {name:?}; known: {}", NAMES.join(", "))]
    Unknown { name: String },
    #[error("env.racetrack.contexts: {0}")]
    Contexts(#[from] contexts::ContextError),
}

/// Environment names accepted by [`make`].
pub const NAMES: &[&str] =
    &["pendulum", "identity", "racetrack-track1", "racetrack-track2", "bicycle", "bicycle-mode1", "bicycle-mode2"];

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
    let cfg = EnvConfig {
        name: name.to_string(),
        max_episode_steps: max_episode_steps.unwrap_or(0),
        racetrack: RacetrackOptions::default(),
    };
    make_env(&cfg)
}

/// The finite context set a run trains on (a curriculum picks among its contexts), or `None`
/// when the environment has none (Pendulum) or its set is a sampler.
pub fn finite_contexts(cfg: &EnvConfig) -> Result<Option<contexts::ContextSet>, MakeError> {
    let Some(id) = racetrack_id(&cfg.name) else { return Ok(None) };
    let set = racetrack::regions::resolve(id.context_spec(&cfg.racetrack), &id.track())?;
    Ok(set.len().is_some().then_some(set))
}

/// Resolves a context-set spec (a named set or a layout file) for the environment of `cfg`.
pub fn resolve_contexts(cfg: &EnvConfig, spec: &str) -> Result<contexts::ContextSet, MakeError> {
    let id = racetrack_id(&cfg.name).ok_or_else(|| {
        MakeError::Contexts(contexts::ContextError::Layout {
            source_name: spec.to_string(),
            message: format!("{} has no friction contexts (the racetracks have)", cfg.name),
        })
    })?;
    Ok(racetrack::regions::resolve(spec, &id.track())?)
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
