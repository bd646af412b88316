//! What the commands share, below all of them: the error message, config loading, the command
//! line a run records, and the render command's arguments (the racetrack's and Walker2d's
//! renderers both take them).

use std::path::PathBuf;

use anyhow::{Context, Result};
use sacmoe_core::config::RawConfig;

/// The error and its causes joined by ": ", each cause once: a cause whose text the message
/// already holds (an error that prints its source) is not repeated.
pub(crate) fn error_message(e: &anyhow::Error) -> String {
    let mut message = String::new();
    for cause in e.chain() {
        let text = cause.to_string();
        if message.contains(&text) {
            continue;
        }
        if !message.is_empty() {
            message.push_str(": ");
        }
        message.push_str(&text);
    }
    message
}

/// A config file (or the defaults) with `key=value` overrides on top, validated.
pub(crate) fn load_config(file: Option<&std::path::Path>, sets: &[String]) -> Result<sacmoe_core::config::Config> {
    let raw = match file {
        Some(p) => {
            let text = std::fs::read_to_string(p).with_context(|| format!("reading config {}", p.display()))?;
            RawConfig::from_toml(&text, &p.display().to_string())?
        }
        None => RawConfig::default(),
    };
    Ok(raw.with_overrides(sets)?.validate()?)
}

/// This process's command line, as a run folder records it (`command.txt`).
pub(crate) fn command_line() -> String {
    std::env::args().map(|a| if a.contains(' ') { format!("{a:?}") } else { a }).collect::<Vec<_>>().join(" ")
}

/// A run folder's name in figures: `cell/seed_N` for a run of `reproduce`, else the folder's.
pub(crate) fn run_label(run: &std::path::Path) -> String {
    let name = run.file_name().map_or_else(|| run.display().to_string(), |n| n.to_string_lossy().into_owned());
    match run.parent().and_then(|p| p.file_name()) {
        Some(cell) if name.starts_with("seed_") => format!("{}/{name}", cell.to_string_lossy()),
        _ => name,
    }
}

#[derive(clap::Args)]
pub struct RenderArgs {
    /// racetrack-track1 or racetrack-track2; or walker2d: the torso angle of each --policy over
    /// the episode, the friction under the torso and its switches marked (the paper's Figure 5;
    /// a CSV beside the PNG).
    #[arg(long, default_value = "racetrack-track1")]
    pub(crate) env: String,
    /// Context set to draw the episode's context from (see `drive --help`; walker2d:
    /// walker-eval:MU or walker-eval:MU1,MU2).
    #[arg(long = "contexts", visible_alias = "context")]
    pub(crate) context: Option<String>,
    /// A run folder (SAC-Sw's too): drive with its policy (deterministic actions); repeat to
    /// draw several policies on the same episode (the same context and start).
    #[arg(long)]
    pub(crate) policy: Vec<PathBuf>,
    /// Also (or, without --policy, instead: default 1.0) drive with the reference driver
    /// assuming this friction; repeat for several trajectories in one picture.
    #[arg(long)]
    pub(crate) assumed_mu: Vec<f64>,
    /// Evaluation seed and episode index: the same episode (context, start) as `drive`'s / `eval`'s.
    #[arg(long, default_value_t = 0)]
    pub(crate) seed: u64,
    #[arg(long, default_value_t = 0)]
    pub(crate) episode: usize,
    /// PNG to write.
    #[arg(long)]
    pub(crate) out: PathBuf,
    /// Also write the first trajectory's episode as an animated GIF here.
    #[arg(long)]
    pub(crate) gif: Option<PathBuf>,
}
