//! Bounds on the counts a user gives, checked before any work starts (docs/usage.md, "What
//! happens when"): episodes against the memory their outcomes take, thread and job counts
//! against the CPUs this process may use, a table's runs against the memory their bookkeeping
//! takes and the disk their folders take. A count past its bound is an error naming the
//! option and what the machine has, never an allocation that aborts or a machine that stops
//! answering.

use std::path::Path;

use anyhow::{bail, Result};
use sacmoe_agent::memory::{check_count, estimate, human, EPISODE_BYTES};
use sacmoe_core::config::Config;

/// Bytes `reproduce` keeps per run while it plans, reports and writes the table (paths, its
/// status line, its row of `-seeds.csv`; on the high side).
pub(crate) const RUN_BYTES: f64 = 4096.0;

/// The CPUs this process may use (its affinity mask and cgroup quota, as Slurm sets them).
pub(crate) fn cpus() -> usize {
    std::thread::available_parallelism().map_or(1, |n| n.get())
}

/// `flag`'s episode count: at least 1, and their outcomes fit in memory.
pub(crate) fn episodes(flag: &str, n: usize) -> Result<()> {
    if n == 0 {
        bail!("{flag} must be at least 1");
    }
    check_count(flag, n, n as f64 * EPISODE_BYTES, &format!("the outcomes of {n} episodes")).map_err(anyhow::Error::msg)
}

/// A count of threads or of parallel jobs: at least 1 and at most the CPUs this process may
/// use (more only wait on each other, and each thread costs memory and start-up time).
pub(crate) fn parallel(flag: &str, n: usize) -> Result<()> {
    if n == 0 {
        bail!("{flag} must be at least 1");
    }
    let cpus = cpus();
    if n > cpus {
        bail!("{flag} {n}: this process may use {cpus} CPUs; give at most {cpus} (more only wait on each other)");
    }
    Ok(())
}

/// `--seeds`: the bookkeeping of the `runs` it makes fits in memory.
pub(crate) fn seeds(seeds: u64, runs: u64) -> Result<()> {
    check_count("--seeds", seeds, runs as f64 * RUN_BYTES, &format!("the bookkeeping of {runs} runs"))
        .map_err(anyhow::Error::msg)
}

/// What one training of `cfg` leaves on disk: its replay file and its checkpoint, with the
/// replay file's successor written beside it before the old one goes (on the high side).
pub(crate) fn run_disk_bytes(cfg: &Config, obs: usize, act: usize) -> f64 {
    let need = estimate(&cfg.raw, obs, act);
    need.replay + need.networks
}

/// Free bytes on the file system that holds `path` (or its nearest existing ancestor);
/// `None` where unknown.
pub(crate) fn free_disk_bytes(path: &Path) -> Option<f64> {
    // A relative path's last ancestor is "": the current folder.
    let dir =
        path.ancestors().map(|p| if p.as_os_str().is_empty() { Path::new(".") } else { p }).find(|p| p.exists())?;
    let c = std::ffi::CString::new(dir.as_os_str().as_encoded_bytes()).ok()?;
    // SAFETY: statvfs writes into the zeroed struct we own; `c` is a NUL-terminated path.
    let mut s: libc::statvfs = unsafe { std::mem::zeroed() };
    if unsafe { libc::statvfs(c.as_ptr(), &mut s) } != 0 {
        return None;
    }
    Some(s.f_bavail as f64 * s.f_frsize as f64)
}

/// The trainings about to run need `need` bytes of disk under `out`: refused, naming `--seeds`,
/// where the file system has less free.
pub(crate) fn disk(out: &Path, runs: usize, need: f64) -> Result<()> {
    match free_disk_bytes(out) {
        Some(free) if need > free => bail!(
            "the {runs} trainings to run would take about {} of disk for their replay files and checkpoints, but the \
             disk that holds {} has {} free: lower --seeds, or give --out a folder on a larger disk",
            human(need),
            out.display(),
            human(free)
        ),
        _ => Ok(()),
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn counts_past_the_machine_are_refused_by_name() {
        assert!(parallel("--threads", 1).is_ok());
        let err = parallel("--threads", 100_000).unwrap_err().to_string();
        assert!(err.starts_with("--threads 100000: this process may use") && err.contains("give at most"), "{err}");
        assert!(parallel("--jobs", 0).unwrap_err().to_string().contains("at least 1"));
        assert!(episodes("--episodes", 20).is_ok());
        let err = episodes("--episodes", 1_000_000_000_000).unwrap_err().to_string();
        assert!(
            err.contains("the outcomes of 1000000000000 episodes would take about") && err.contains("lower --episodes"),
            "{err}"
        );
        let err = seeds(1_000_000_000, 16_000_000_000).unwrap_err().to_string();
        assert!(err.starts_with("--seeds 1000000000: the bookkeeping of 16000000000 runs"), "{err}");
    }

    #[test]
    fn free_disk_is_read_from_the_nearest_existing_folder() {
        let dir = tempfile::tempdir().unwrap();
        let free = free_disk_bytes(&dir.path().join("not/yet/made")).unwrap();
        // A relative folder that does not exist yet is on the current folder's disk.
        assert!(free_disk_bytes(Path::new("not/yet/made/here")).is_some());
        assert!(free > 0.0);
        assert!(disk(dir.path(), 3, 1.0).is_ok());
        let err = disk(&dir.path().join("out"), 3, free * 10.0 + 1e12).unwrap_err().to_string();
        assert!(err.contains("the 3 trainings to run would take about") && err.contains("lower --seeds"), "{err}");
    }
}
