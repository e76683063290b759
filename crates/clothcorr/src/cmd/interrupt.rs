//! SIGINT (Ctrl-C) for the long jobs (`gen`, `train …`, `eval`): the first one sets the
//! [`Cancel`] the job's library loops check at their unit boundaries (a sample, a step, a
//! round, a case), so the job stops with whole files only; `main` then says how to resume and
//! exits with [`EXIT_INTERRUPTED`]. A second SIGINT quits at once (still safe: every write is
//! atomic, and the next run removes the temporary file it may leave).

use std::sync::OnceLock;
use std::sync::atomic::{AtomicBool, Ordering};

use clothcorr_io::Cancel;

/// The exit code of a job stopped by SIGINT (128 + 2, what a shell reports for it).
pub const EXIT_INTERRUPTED: i32 = 130;

static SIGINT: OnceLock<Cancel> = OnceLock::new();

/// Whether the command is known ([`command_is`]) and whether it stops at unit boundaries.
static KNOWN: AtomicBool = AtomicBool::new(false);
static LONG_JOB: AtomicBool = AtomicBool::new(false);

/// Says whether the command about to run checks [`on_sigint`]'s request (`long`): if so,
/// SIGINT asks it to stop (one that came during start-up included), else SIGINT quits at
/// once, as without a handler (and one that came during start-up quits now).
pub fn command_is(long: bool) {
    LONG_JOB.store(long, Ordering::SeqCst);
    KNOWN.store(true, Ordering::SeqCst);
    if !long && interrupted() {
        std::process::exit(EXIT_INTERRUPTED);
    }
}

/// The stop request SIGINT makes; the handler is installed on the first call (`main` calls
/// it first thing, so that the window in which SIGINT kills the process unhandled is the
/// process's start only). Without a
/// handler (one could not be installed) SIGINT keeps its default and kills the process, which
/// the atomic writes also survive.
pub fn on_sigint() -> Cancel {
    SIGINT
        .get_or_init(|| {
            let cancel = Cancel::new();
            let seen = cancel.clone();
            let installed = ctrlc::set_handler(move || {
                if KNOWN.load(Ordering::SeqCst) && !LONG_JOB.load(Ordering::SeqCst) {
                    // Not a long job: what SIGINT does without a handler.
                    std::process::exit(EXIT_INTERRUPTED);
                }
                if seen.is_cancelled() {
                    eprintln!("\nsecond SIGINT: quitting now");
                    std::process::exit(EXIT_INTERRUPTED);
                }
                eprintln!(
                    "\nSIGINT: stopping at the next unit boundary (Ctrl-C again to quit at once)"
                );
                seen.cancel();
            });
            if let Err(e) = installed {
                tracing::warn!("no SIGINT handler ({e}); Ctrl-C kills the job outright");
            }
            cancel
        })
        .clone()
}

/// Whether SIGINT has asked the job to stop.
pub fn interrupted() -> bool {
    SIGINT.get().is_some_and(Cancel::is_cancelled)
}

/// Removes the temporary files killed writes left in `dir` (see
/// [`clothcorr_io::remove_stale_temps`]), saying which; a folder that cannot be read is left
/// to the write that needs it to say so.
pub fn clean_stale_temps(dir: &std::path::Path) {
    if let Ok(removed) = clothcorr_io::remove_stale_temps(dir) {
        for path in removed {
            tracing::warn!("removed {}, the temporary file of a write cut short", path.display());
        }
    }
}
