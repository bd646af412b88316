//! Clean interruption: SIGINT (Ctrl-C), SIGTERM (kill, Slurm's preemption) and SIGUSR1 (the
//! signal Slurm sends before a time limit with `--signal=B:USR1@...`) only record that a stop
//! was asked for; the training loop sees it at the next step boundary, writes a checkpoint and
//! returns. A second signal while the first is pending ends the process at once with the
//! shell's code for it (128 + the signal number).
//!
//! The flag is process-wide (a signal is): [`install`] is called once by the binary; library
//! users who stop a run another way call [`request`].

use std::sync::atomic::{AtomicI32, Ordering};

/// The pending signal number, 0 when none.
static PENDING: AtomicI32 = AtomicI32::new(0);

/// Installs the handlers. Safe to call more than once (later calls change nothing).
pub fn install() -> std::io::Result<()> {
    static INSTALLED: std::sync::Once = std::sync::Once::new();
    let mut result = Ok(());
    INSTALLED.call_once(|| {
        for (sig, _) in signal_numbers() {
            // SAFETY: the action only touches an atomic and, on a second signal, calls
            // `_exit`; both are async-signal-safe.
            let r = unsafe {
                signal_hook::low_level::register(sig, move || {
                    if PENDING.swap(sig, Ordering::SeqCst) != 0 {
                        signal_hook::low_level::exit(128 + sig);
                    }
                })
            };
            if let Err(e) = r {
                result = Err(e);
                return;
            }
        }
    });
    result
}

fn signal_numbers() -> [(i32, &'static str); 3] {
    [
        (signal_hook::consts::SIGINT, "SIGINT"),
        (signal_hook::consts::SIGTERM, "SIGTERM"),
        (signal_hook::consts::SIGUSR1, "SIGUSR1"),
    ]
}

/// The signal a stop was asked for with, if any (it stays pending until [`clear`]).
pub fn requested() -> Option<i32> {
    match PENDING.load(Ordering::SeqCst) {
        0 => None,
        s => Some(s),
    }
}

/// Asks the running loops to stop as if `signal` had arrived.
pub fn request(signal: i32) {
    PENDING.store(signal, Ordering::SeqCst);
}

/// Forgets a pending stop.
pub fn clear() {
    PENDING.store(0, Ordering::SeqCst);
}

/// "SIGINT" for 2, and so on (the number for signals this module does not handle).
pub fn signal_name(signal: i32) -> String {
    signal_numbers()
        .iter()
        .find(|(s, _)| *s == signal)
        .map_or_else(|| format!("signal {signal}"), |(_, n)| n.to_string())
}
