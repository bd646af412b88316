//! The local back-end: runs a queue of tasks on worker threads of this process, with progress
//! bars on a terminal.

use std::collections::VecDeque;
use std::io::IsTerminal;
use std::sync::Mutex;
use std::time::Instant;

use anyhow::Result;
use indicatif::{MultiProgress, ProgressBar, ProgressStyle};

use sacmoe_agent::train::Progress;

use super::{Interrupted, Task};

/// Locks a mutex, also when another worker panicked holding it (the data are plain maps).
fn lock<T>(m: &Mutex<T>) -> std::sync::MutexGuard<'_, T> {
    m.lock().unwrap_or_else(std::sync::PoisonError::into_inner)
}

/// Runs `tasks` on `workers` threads (each with `threads` libtorch threads), in order, with a bar for
/// the whole queue and one per worker on a terminal, a line per finished task otherwise.
/// Stops at the first failure and returns it, named by its task; the tasks running then go on
/// to their end (a training a signal stopped writes its checkpoint) and a failure of theirs is
/// said on stderr, so that a stop names every run it checkpointed. A failure that is not a
/// stop is said at once when other tasks still run.
pub(crate) fn run_tasks(tasks: VecDeque<Task<'_>>, workers: usize, threads: usize) -> Result<()> {
    let total = tasks.len();
    if total == 0 {
        return Ok(());
    }
    let tty = std::io::stderr().is_terminal();
    let multi = MultiProgress::new();
    if !tty {
        multi.set_draw_target(indicatif::ProgressDrawTarget::hidden());
    }
    let overall = multi.add(ProgressBar::new(total as u64));
    overall.set_style(
        ProgressStyle::with_template("{elapsed_precise} [{bar:30}] {pos}/{len} jobs  eta {eta}")
            .unwrap_or_else(|_| ProgressStyle::default_bar())
            .progress_chars("=> "),
    );
    let queue = Mutex::new(tasks);
    let failure: Mutex<Option<anyhow::Error>> = Mutex::new(None);
    let done = Mutex::new(0usize);
    let started = Mutex::new(0usize);
    std::thread::scope(|scope| {
        for _ in 0..workers.min(total) {
            scope.spawn(|| {
                sacmoe_agent::device::set_threads(threads);
                let bar = multi.add(ProgressBar::new(1));
                bar.set_style(
                    ProgressStyle::with_template("  {msg} [{bar:20}] {pos}/{len}")
                        .unwrap_or_else(|_| ProgressStyle::default_bar())
                        .progress_chars("=> "),
                );
                loop {
                    if lock(&failure).is_some() {
                        break;
                    }
                    if let Some(signal) = sacmoe_core::interrupt::requested() {
                        lock(&failure).get_or_insert(anyhow::Error::new(Interrupted(signal)));
                        break;
                    }
                    let Some(task) = lock(&queue).pop_front() else { break };
                    *lock(&started) += 1;
                    bar.set_message(task.name.clone());
                    bar.set_length(1);
                    bar.set_position(0);
                    let t = Instant::now();
                    let mut report = |p: Progress| {
                        bar.set_length(p.total as u64);
                        bar.set_position(p.step as u64);
                    };
                    let res = (task.work)(&mut report);
                    let n = {
                        let mut d = lock(&done);
                        *d += 1;
                        *d
                    };
                    match res {
                        Ok(()) => {
                            overall.inc(1);
                            if !tty {
                                eprintln!("  [{n}/{total}] {}: {:.0} s", task.name, t.elapsed().as_secs_f64());
                            }
                        }
                        Err(e) => {
                            // The first failure is returned, and said at once where tasks it did
                            // not stop still run (as make -j does); one that comes after it
                            // (another training the same signal stopped) is said here.
                            let e = e.context(task.name);
                            let stop = super::stop_of(&e).is_some();
                            let mut first = lock(&failure);
                            if first.is_some() {
                                let kind = if stop { "" } else { "error: " };
                                multi.suspend(|| eprintln!("sacmoe: {kind}{}", crate::shared::error_message(&e)));
                                continue;
                            }
                            let running = *lock(&started) - n;
                            if running > 0 && !stop {
                                multi.suspend(|| {
                                    eprintln!(
                                        "sacmoe: error: {}\nsacmoe: waiting for the {running} running task(s) to \
                                         finish (Ctrl-C stops them, each with a checkpoint)",
                                        crate::shared::error_message(&e)
                                    )
                                });
                            }
                            *first = Some(e);
                        }
                    }
                }
                bar.finish_and_clear();
            });
        }
    });
    overall.finish_and_clear();
    match failure.into_inner().unwrap_or_else(std::sync::PoisonError::into_inner) {
        Some(e) => Err(e),
        None => Ok(()),
    }
}
