//! Asking a long job (dataset generation, training, evaluation) to stop at its next unit
//! boundary: the binary sets a [`Cancel`] from its SIGINT handler and passes it into the
//! library loops, which check it between samples, steps, rounds or cases and return
//! [`Cancelled`]. Libraries never read a global: a caller that does not want to stop passes
//! [`Cancel::never`].

use std::sync::Arc;
use std::sync::atomic::{AtomicBool, Ordering};

/// A shared stop request: clones see the same flag. The default ([`Cancel::never`]) is never
/// cancelled.
///
/// It is not a setting: it compares equal to every other `Cancel` and is skipped when a
/// configuration holding it is stored, so a run's checkpoint does not depend on it.
#[derive(Clone, Default)]
pub struct Cancel {
    flag: Option<Arc<AtomicBool>>,
}

/// What a loop returns when its [`Cancel`] was set: the work done up to the last unit boundary
/// is on disk (whole files only), the current unit was abandoned.
#[derive(Debug, Clone, Copy, PartialEq, Eq, thiserror::Error)]
#[error(
    "interrupted: stopped at a unit boundary, no partial file written; rerun the same command to resume"
)]
pub struct Cancelled;

impl Cancel {
    /// A request that is never made (the default).
    pub fn never() -> Self {
        Self { flag: None }
    }

    /// A fresh request, not yet made; [`Cancel::cancel`] on it or a clone makes it.
    pub fn new() -> Self {
        Self { flag: Some(Arc::new(AtomicBool::new(false))) }
    }

    /// Makes the request (a no-op on [`Cancel::never`]); safe from a signal-handling thread.
    pub fn cancel(&self) {
        if let Some(flag) = &self.flag {
            flag.store(true, Ordering::SeqCst);
        }
    }

    /// Whether the request has been made.
    pub fn is_cancelled(&self) -> bool {
        self.flag.as_ref().is_some_and(|f| f.load(Ordering::SeqCst))
    }

    /// `Err(Cancelled)` once the request has been made: `cancel.check()?` at a unit boundary.
    pub fn check(&self) -> Result<(), Cancelled> {
        if self.is_cancelled() { Err(Cancelled) } else { Ok(()) }
    }
}

impl std::fmt::Debug for Cancel {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        write!(f, "Cancel({})", if self.is_cancelled() { "cancelled" } else { "not cancelled" })
    }
}

/// Every `Cancel` equals every other: a stop request is not part of what a configuration means.
impl PartialEq for Cancel {
    fn eq(&self, _: &Self) -> bool {
        true
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn clones_share_the_request_and_never_stays_unset() {
        let c = Cancel::new();
        let seen_by_loop = c.clone();
        assert!(seen_by_loop.check().is_ok());
        c.cancel();
        assert_eq!(seen_by_loop.check(), Err(Cancelled));
        let never = Cancel::never();
        never.cancel();
        assert!(!never.is_cancelled());
        assert_eq!(Cancel::default(), c);
        assert!(Cancelled.to_string().contains("rerun the same command"));
    }
}
