//! SIGINT (Ctrl-C) for the long jobs (`gen`, `train …`, `eval`): the first one sets the
//! [`Cancel`] the job's library loops check at their unit boundaries (a sample, a step, a
//! round, a case), so the job stops with whole files only; `main` then says how to resume and
//! exits with [`EXIT_INTERRUPTED`]. A second SIGINT quits at once (still safe: every write is
//! atomic, and the next run removes the temporary file it may leave).

use std::sync::OnceLock;

use clothcorr_io::Cancel;

/// The exit code of a job stopped by SIGINT (128 + 2, what a shell reports for it).
pub const EXIT_INTERRUPTED: i32 = 130;

static SIGINT: OnceLock<Cancel> = OnceLock::new();

/// The stop request SIGINT makes; the handler is installed on the first call. Without a
/// handler (one could not be installed) SIGINT keeps its default and kills the process, which
/// the atomic writes also survive.
pub fn on_sigint() -> Cancel {
    SIGINT
        .get_or_init(|| {
            let cancel = Cancel::new();
            let seen = cancel.clone();
            let installed = ctrlc::set_handler(move || {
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
