//! The files a run writes, in formats other tools already read: `progress.csv` with
//! stable-baselines3's column names, `monitor.csv` in SB3's Monitor format (a `#{json}` line,
//! then `r,l,t`), and `eval.csv`. All are appended to, flushed after every row, and can be cut
//! back to a known row count when a run resumes from a checkpoint.

use std::fs::{File, OpenOptions};
use std::io::Write;
use std::path::{Path, PathBuf};

/// Writes `bytes` to `path` atomically: a temporary file in the same folder, fsync, rename.
/// A reader sees the old file or the new one, never a torn one; on any failure (a full disk)
/// the partial temporary file is removed.
pub fn write_atomic(path: &Path, bytes: &[u8]) -> std::io::Result<()> {
    let dir = path.parent().filter(|p| !p.as_os_str().is_empty()).unwrap_or(Path::new("."));
    let name = path.file_name().map(|n| n.to_string_lossy().into_owned()).unwrap_or_default();
    let tmp = dir.join(format!(".{name}.{}{TMP_SUFFIX}", std::process::id()));
    let written = (|| {
        let mut f = File::create(&tmp)?;
        if injected_write_failure(&name) {
            f.write_all(&bytes[..bytes.len() / 2])?;
            return Err(std::io::Error::from_raw_os_error(28)); // ENOSPC
        }
        f.write_all(bytes)?;
        f.sync_all()?;
        std::fs::rename(&tmp, path)
    })();
    written.inspect_err(|_| {
        let _ = std::fs::remove_file(&tmp);
    })
}

/// The suffix of [`write_atomic`]'s temporary files (`.NAME.PID.tmp`).
pub const TMP_SUFFIX: &str = ".tmp";

/// Removes the temporary files that writers killed mid-write left in `dir` (`.NAME.PID.tmp`),
/// except this process's own; returns the names removed. Call it only while holding the
/// folder's [`crate::runlock::RunLock`], so no live writer's file is touched.
pub fn remove_stale_temporaries(dir: &Path) -> std::io::Result<Vec<String>> {
    let own = format!(".{}{TMP_SUFFIX}", std::process::id());
    let mut removed = Vec::new();
    for entry in std::fs::read_dir(dir)? {
        let name = entry?.file_name().to_string_lossy().into_owned();
        let stale = name.starts_with('.')
            && name.ends_with(TMP_SUFFIX)
            && !name.ends_with(&own)
            && name[..name.len() - TMP_SUFFIX.len()].rsplit('.').next().is_some_and(|pid| pid.parse::<u32>().is_ok());
        if stale {
            std::fs::remove_file(dir.join(&name))?;
            removed.push(name);
        }
    }
    removed.sort();
    Ok(removed)
}

/// A test hook for the full-disk path: `SACMOE_TEST_FAIL_WRITE=PREFIX:N` makes the N-th atomic
/// write (1-based, in this process) of a file whose name starts with PREFIX fail with ENOSPC
/// after writing half its bytes, as a full disk does.
fn injected_write_failure(name: &str) -> bool {
    use std::sync::atomic::{AtomicUsize, Ordering};
    static COUNT: AtomicUsize = AtomicUsize::new(0);
    let Ok(spec) = std::env::var("SACMOE_TEST_FAIL_WRITE") else { return false };
    let Some((prefix, n)) = spec.rsplit_once(':') else { return false };
    if !name.starts_with(prefix) {
        return false;
    }
    COUNT.fetch_add(1, Ordering::SeqCst) + 1 == n.parse::<usize>().unwrap_or(0)
}

/// The whole (newline-ended) lines of `bytes`: a row cut short by a kill or a full disk is not
/// one.
pub fn whole_lines(bytes: &[u8]) -> usize {
    bytes.iter().filter(|&&b| b == b'\n').count()
}

/// A CSV file with a fixed header, appended row by row.
pub struct CsvLog {
    path: PathBuf,
    file: File,
    columns: Vec<String>,
    lines: usize,
}

impl CsvLog {
    /// Creates the file with `header_lines` (e.g. the monitor's `#{...}` line) and the column row.
    pub fn create(path: &Path, header_lines: &[String], columns: &[&str]) -> std::io::Result<Self> {
        let mut file = File::create(path)?;
        for h in header_lines {
            writeln!(file, "{h}")?;
        }
        writeln!(file, "{}", columns.join(","))?;
        file.flush()?;
        Ok(Self {
            path: path.to_path_buf(),
            file,
            columns: columns.iter().map(|c| c.to_string()).collect(),
            lines: header_lines.len() + 1,
        })
    }

    /// Reopens a log for appending after cutting it back to `lines` lines. A log with fewer
    /// whole lines than that (cut inside a row by a full disk or a copy cut short: appending
    /// would glue the next row onto it) or with another header is refused, naming both counts.
    pub fn resume(path: &Path, columns: &[&str], lines: usize) -> std::io::Result<Self> {
        let text = std::fs::read(path)?;
        let whole = whole_lines(&text);
        let invalid = |m: String| std::io::Error::new(std::io::ErrorKind::InvalidData, m);
        if whole < lines {
            return Err(invalid(format!(
                "{whole} whole lines where the checkpoint counts {lines}: the file was cut short (a full disk, a copy \
                 cut off) and rows are lost; put the whole file back, or start the run again"
            )));
        }
        let header = columns.join(",");
        if !String::from_utf8_lossy(&text).lines().take(2).any(|l| l == header) {
            return Err(invalid(format!(
                "its header is not this run's ({header}): put this run's file back, or start the run again"
            )));
        }
        // Rows written after the checkpoint was taken are dropped, so that a resumed run's
        // logs equal an uninterrupted run's: keep the bytes up to the `lines`-th newline.
        let keep = match lines {
            0 => 0,
            n => text.iter().enumerate().filter(|&(_, &b)| b == b'\n').nth(n - 1).map_or(0, |(i, _)| i + 1),
        };
        let file = OpenOptions::new().append(true).open(path)?;
        file.set_len(keep as u64)?;
        Ok(Self { path: path.to_path_buf(), file, columns: columns.iter().map(|c| c.to_string()).collect(), lines })
    }

    pub fn columns(&self) -> &[String] {
        &self.columns
    }

    /// Lines written so far, headers included (stored in checkpoints).
    pub fn lines(&self) -> usize {
        self.lines
    }

    pub fn path(&self) -> &Path {
        &self.path
    }

    /// Appends one row; `values` are in column order, `None` leaves the cell empty.
    pub fn row(&mut self, values: &[Option<f64>]) -> std::io::Result<()> {
        debug_assert_eq!(values.len(), self.columns.len());
        let cells: Vec<String> = values.iter().map(|v| v.map(format_number).unwrap_or_default()).collect();
        writeln!(self.file, "{}", cells.join(","))?;
        self.file.flush()?;
        self.lines += 1;
        Ok(())
    }
}

/// Integers print without a decimal point; everything else with the shortest exact form.
pub fn format_number(v: f64) -> String {
    if v.fract() == 0.0 && v.abs() < 1e15 {
        format!("{}", v as i64)
    } else {
        format!("{v}")
    }
}

/// A number for a CSV field: empty for NaN (no value).
pub fn csv_number(v: f64) -> String {
    if v.is_nan() {
        String::new()
    } else {
        v.to_string()
    }
}

/// `head` and `records` as CSV text, fields quoted where they need it (a name with a comma:
/// a mixed Walker2d set, `walker-eval:1.0,0.5`).
pub fn csv_text<S: AsRef<str>>(head: &[S], records: &[Vec<String>]) -> String {
    let mut w = csv::Writer::from_writer(Vec::new());
    let head: Vec<&str> = head.iter().map(AsRef::as_ref).collect();
    w.write_record(&head).expect("writing CSV to memory cannot fail");
    for rec in records {
        w.write_record(rec).expect("writing CSV to memory cannot fail");
    }
    String::from_utf8(w.into_inner().expect("flushing CSV to memory cannot fail")).expect("the fields are UTF-8")
}

/// Column names and rows of optional numbers.
pub type CsvTable = (Vec<String>, Vec<Vec<Option<f64>>>);

/// Reads a CSV log back as column names and rows of optional numbers (for tests and tools).
/// A row cut short (the last one, by a kill or a full disk mid-write) reads as the cells it has.
pub fn read_csv(path: &Path) -> Result<CsvTable, csv::Error> {
    let mut reader = csv::ReaderBuilder::new().comment(Some(b'#')).flexible(true).from_path(path)?;
    let columns = reader.headers()?.iter().map(str::to_string).collect();
    let mut rows = Vec::new();
    for rec in reader.records() {
        rows.push(rec?.iter().map(|c| c.parse::<f64>().ok()).collect());
    }
    Ok((columns, rows))
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn csv_log_writes_reads_and_resumes() {
        let dir = tempfile::tempdir().unwrap();
        let p = dir.path().join("monitor.csv");
        let mut log = CsvLog::create(&p, &["#{\"t_start\": 0}".into()], &["r", "l", "t"]).unwrap();
        log.row(&[Some(-1.5), Some(200.0), Some(0.25)]).unwrap();
        let keep = log.lines();
        log.row(&[Some(2.0), None, Some(1.0)]).unwrap();
        drop(log);
        let (cols, rows) = read_csv(&p).unwrap();
        assert_eq!(cols, vec!["r", "l", "t"]);
        assert_eq!(rows, vec![vec![Some(-1.5), Some(200.0), Some(0.25)], vec![Some(2.0), None, Some(1.0)]]);
        let mut log = CsvLog::resume(&p, &["r", "l", "t"], keep).unwrap();
        log.row(&[Some(3.0), Some(1.0), Some(2.0)]).unwrap();
        let text = std::fs::read_to_string(&p).unwrap();
        assert_eq!(text, "#{\"t_start\": 0}\nr,l,t\n-1.5,200,0.25\n3,1,2\n");
    }

    #[test]
    fn atomic_write_replaces_whole_file() {
        let dir = tempfile::tempdir().unwrap();
        let p = dir.path().join("x.bin");
        write_atomic(&p, b"first").unwrap();
        write_atomic(&p, b"second").unwrap();
        assert_eq!(std::fs::read(&p).unwrap(), b"second");
        assert_eq!(std::fs::read_dir(dir.path()).unwrap().count(), 1, "no temporary file left behind");
    }

    #[test]
    fn stale_temporaries_are_removed_but_not_other_files() {
        let dir = tempfile::tempdir().unwrap();
        for name in [".checkpoint.ckpt.4242.tmp", ".replay-100.bin.17.tmp", "keep.tmp", ".hidden", "progress.csv"] {
            std::fs::write(dir.path().join(name), b"x").unwrap();
        }
        let own = format!(".x.{}.tmp", std::process::id());
        std::fs::write(dir.path().join(&own), b"x").unwrap();
        let removed = remove_stale_temporaries(dir.path()).unwrap();
        assert_eq!(removed, vec![".checkpoint.ckpt.4242.tmp", ".replay-100.bin.17.tmp"]);
        let mut left: Vec<String> =
            std::fs::read_dir(dir.path()).unwrap().map(|e| e.unwrap().file_name().to_string_lossy().into()).collect();
        left.sort();
        assert_eq!(left, vec![".hidden".to_string(), own, "keep.tmp".into(), "progress.csv".into()]);
    }
}
