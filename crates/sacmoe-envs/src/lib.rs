//! The environments of sacmoe, behind one registry: [`make`] builds a wrapped environment by
//! name, [`NAMES`] lists them.

pub mod identity;
pub mod pendulum;
pub mod racetrack;

use sacmoe_core::wrappers::standard;
use sacmoe_core::Env;
use thiserror::Error;

#[derive(Debug, Error)]
pub enum MakeError {
    #[error("unknown environment {name:?}; known: {}", NAMES.join(", "))]
    Unknown { name: String },
}

/// Environment names accepted by [`make`].
pub const NAMES: &[&str] = &["pendulum", "identity"];

/// Builds the environment `name` wrapped with order enforcing, the finiteness check, the time
/// limit (the env's own, or `max_episode_steps` when given) and episode statistics.
pub fn make(name: &str, max_episode_steps: Option<usize>) -> Result<Box<dyn Env>, MakeError> {
    match name {
        "pendulum" | "Pendulum-v1" => Ok(standard(pendulum::Pendulum::new(), max_episode_steps)),
        "identity" => Ok(standard(identity::Identity::new(1), max_episode_steps)),
        _ => Err(MakeError::Unknown { name: name.to_string() }),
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
