//! One writer per run folder: an exclusive OS file lock (`flock` on Linux, through
//! `std::fs::File::try_lock`) on `DIR/.sacmoe.lock`, held for as long as the [`RunLock`] lives
//! and released by the OS when the process ends in any way (kill -9 included), so there is
//! never a stale lock to clean up by hand. The file also records who holds it (process id,
//! start time, command line) for the message a second writer gets.
//!
//! Readers (`eval`, `analyze`, `render`, `plot`) take no lock: every file they read is either
//! written atomically (checkpoints, caches) or appended row by row (the CSV logs).

use std::fs::{File, OpenOptions, TryLockError};
use std::io::{Read, Seek, SeekFrom, Write};
use std::path::{Path, PathBuf};

use thiserror::Error;

/// The lock file inside a run folder.
pub const LOCK_FILE: &str = ".sacmoe.lock";

#[derive(Debug, Error)]
pub enum LockError {
    #[error(
        "run folder {dir} is in use by {holder}; wait for it to finish (or stop it) and retry, or pick another folder"
    )]
    InUse { dir: String, holder: Holder },
    #[error("cannot lock run folder {dir}: {err}")]
    Io { dir: String, err: std::io::Error },
    /// The lock file was deleted or replaced while this process held it, and another process
    /// has locked the new one: both may write the folder, so this one stops writing.
    #[error(
        "{dir}/{LOCK_FILE} was deleted or replaced while this process wrote the folder, and {holder} has locked it \
         since: stopped without writing more; let one of them finish, then resume"
    )]
    Lost { dir: String, holder: Holder },
}

/// An exclusive lock on a folder; dropping it releases the lock.
#[derive(Debug)]
pub struct RunLock {
    file: File,
    dir: PathBuf,
}

impl RunLock {
    /// Locks `dir` (which must exist) or reports who holds it.
    pub fn acquire(dir: &Path) -> Result<Self, LockError> {
        let io = |err| LockError::Io { dir: dir.display().to_string(), err };
        let mut file = Self::lock_file(dir)?;
        let record = format!(
            "pid {}\nstarted {}\ncommand {}\n",
            std::process::id(),
            now_utc(),
            std::env::args().collect::<Vec<_>>().join(" ")
        );
        file.set_len(0).and_then(|()| file.seek(SeekFrom::Start(0))).map_err(io)?;
        file.write_all(record.as_bytes()).and_then(|()| file.flush()).map_err(io)?;
        Ok(Self { file, dir: dir.to_path_buf() })
    }

    /// Checks that the lock file in the folder is still the one this lock holds (a user may
    /// delete it; a second writer would then lock a new one). Deleted, or replaced by a file
    /// nobody holds: it is locked again, and the message for a warning is returned. Replaced
    /// by one another process holds: [`LockError::Lost`]. Call it before each write.
    pub fn verify(&mut self) -> Result<Option<String>, LockError> {
        if self.is_current() {
            return Ok(None);
        }
        match Self::acquire(&self.dir) {
            Ok(lock) => {
                *self = lock;
                Ok(Some(format!(
                    "{}/{LOCK_FILE} was deleted or replaced while this process wrote the folder; locked again",
                    self.dir.display()
                )))
            }
            Err(LockError::InUse { dir, holder }) => Err(LockError::Lost { dir, holder }),
            Err(e) => Err(e),
        }
    }

    /// Whether the folder's lock file is the file this lock holds (same device and inode).
    fn is_current(&self) -> bool {
        #[cfg(unix)]
        {
            use std::os::unix::fs::MetadataExt;
            let (Ok(held), Ok(there)) = (self.file.metadata(), std::fs::metadata(self.dir.join(LOCK_FILE))) else {
                return false;
            };
            (held.dev(), held.ino()) == (there.dev(), there.ino())
        }
        #[cfg(not(unix))]
        {
            self.dir.join(LOCK_FILE).exists()
        }
    }

    /// The lock file of `dir`, locked by this process, or who holds it.
    fn lock_file(dir: &Path) -> Result<File, LockError> {
        let io = |err| LockError::Io { dir: dir.display().to_string(), err };
        // Not truncated on open: the holder's record must survive a failed attempt.
        let mut file = OpenOptions::new()
            .read(true)
            .write(true)
            .create(true)
            .truncate(false)
            .open(dir.join(LOCK_FILE))
            .map_err(io)?;
        match file.try_lock() {
            Ok(()) => Ok(file),
            Err(TryLockError::WouldBlock) => {
                let mut text = String::new();
                let _ = file.read_to_string(&mut text);
                Err(LockError::InUse { dir: dir.display().to_string(), holder: Holder::from_record(&text) })
            }
            Err(TryLockError::Error(e)) => Err(io(e)),
        }
    }

    /// Who holds the lock on `dir` now, if anyone (for messages; the answer may be stale by
    /// the time it is read). Asking leaves the record of the last holder as it is.
    pub fn holder(dir: &Path) -> Option<Holder> {
        match Self::lock_file(dir) {
            Err(LockError::InUse { holder, .. }) => Some(holder),
            _ => None,
        }
    }

    pub fn dir(&self) -> &Path {
        &self.dir
    }
}

/// Who holds a lock, from its file's record: the process id, when it started and its command
/// line; shown as "process N (started T: command)".
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct Holder {
    pub pid: Option<String>,
    started: Option<String>,
    command: Option<String>,
}

impl Holder {
    fn from_record(text: &str) -> Self {
        let field = |name: &str| {
            text.lines().find_map(|l| l.strip_prefix(name).map(|v| v.trim().to_string())).filter(|v| !v.is_empty())
        };
        Self { pid: field("pid "), started: field("started "), command: field("command ") }
    }
}

impl std::fmt::Display for Holder {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        match (&self.pid, &self.started) {
            (Some(pid), Some(t)) => {
                let cmd = self.command.as_ref().map(|c| format!(": {c}")).unwrap_or_default();
                write!(f, "process {pid} (started {t}{cmd})")
            }
            (Some(pid), None) => write!(f, "process {pid}"),
            _ => f.write_str("another process"),
        }
    }
}

/// The current time as `YYYY-MM-DD HH:MM:SS UTC` (civil-from-days, no time crate needed).
pub fn now_utc() -> String {
    let secs = std::time::SystemTime::now().duration_since(std::time::UNIX_EPOCH).map(|d| d.as_secs()).unwrap_or(0);
    let (days, rem) = ((secs / 86_400) as i64, secs % 86_400);
    // Howard Hinnant's days_from_civil inverse.
    let z = days + 719_468;
    let era = z.div_euclid(146_097);
    let doe = z - era * 146_097;
    let yoe = (doe - doe / 1460 + doe / 36_524 - doe / 146_096) / 365;
    let doy = doe - (365 * yoe + yoe / 4 - yoe / 100);
    let mp = (5 * doy + 2) / 153;
    let d = doy - (153 * mp + 2) / 5 + 1;
    let m = if mp < 10 { mp + 3 } else { mp - 9 };
    let y = yoe + era * 400 + i64::from(m <= 2);
    format!("{y:04}-{m:02}-{d:02} {:02}:{:02}:{:02} UTC", rem / 3600, rem % 3600 / 60, rem % 60)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_second_lock_names_the_holder_and_dropping_releases() {
        let dir = tempfile::tempdir().unwrap();
        let first = RunLock::acquire(dir.path()).unwrap();
        let err = RunLock::acquire(dir.path()).unwrap_err().to_string();
        assert!(err.contains("is in use by process") && err.contains(&std::process::id().to_string()), "{err}");
        assert!(err.contains("started 20"), "{err}");
        drop(first);
        let again = RunLock::acquire(dir.path()).unwrap();
        assert_eq!(again.dir(), dir.path());
    }

    #[test]
    fn a_deleted_lock_file_is_taken_again_or_lost_to_its_new_holder() {
        let dir = tempfile::tempdir().unwrap();
        let mut first = RunLock::acquire(dir.path()).unwrap();
        assert_eq!(first.verify().unwrap(), None);
        std::fs::remove_file(dir.path().join(LOCK_FILE)).unwrap();
        assert!(first.verify().unwrap().unwrap().contains("locked again"));
        // The folder is held again: a second writer is refused.
        assert!(matches!(RunLock::acquire(dir.path()), Err(LockError::InUse { .. })));
        std::fs::remove_file(dir.path().join(LOCK_FILE)).unwrap();
        let second = RunLock::acquire(dir.path()).unwrap();
        let err = first.verify().unwrap_err();
        assert!(matches!(err, LockError::Lost { .. }), "{err}");
        assert!(err.to_string().contains("stopped without writing more"), "{err}");
        drop(second);
    }

    #[test]
    fn civil_time_is_formatted() {
        let t = now_utc();
        assert_eq!(t.len(), "2026-12-16 13:52:08 UTC".len(), "{t}");
        assert!(t.ends_with(" UTC") && t.starts_with("20"), "{t}");
    }
}
