//! Cancellation of long computations: a flag the caller raises and the fit checks.
//!
//! A fit started for a request that has since timed out or gone away must stop rather than
//! keep a core busy. Every long loop checks its [`Cancel`] and returns
//! [`CoreError::Cancelled`]: the hyperparameter search between
//! likelihood evaluations, the GP's Cholesky factorisation between stripes of its blocked
//! solves (`*_cancellable` in [`crate::gp`]), the field's L-BFGS runs before every objective
//! evaluation and its smoothing search between candidates
//! ([`FieldModel::fit_cancellable`](crate::field::FieldModel::fit_cancellable)).

use crate::error::{CoreError, Result};
use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::Arc;

/// A cancellation flag shared between the caller and the computation (cheap to clone).
#[derive(Debug, Clone, Default)]
pub struct Cancel(Arc<AtomicBool>);

impl Cancel {
    /// A flag nobody has raised yet.
    pub fn new() -> Self {
        Self::default()
    }

    /// Raises the flag: the computation stops at its next check.
    pub fn cancel(&self) {
        self.0.store(true, Ordering::Release);
    }

    /// Whether the flag is raised.
    pub fn is_cancelled(&self) -> bool {
        self.0.load(Ordering::Acquire)
    }

    /// `Err(Cancelled)` once the flag is raised.
    pub fn check(&self) -> Result<()> {
        if self.is_cancelled() {
            Err(CoreError::Cancelled)
        } else {
            Ok(())
        }
    }
}

/// Two flags are equal when they are the same flag.
impl PartialEq for Cancel {
    fn eq(&self, other: &Self) -> bool {
        Arc::ptr_eq(&self.0, &other.0)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_raised_flag_is_seen_by_every_clone() {
        let flag = Cancel::new();
        let seen = flag.clone();
        assert!(seen.check().is_ok());
        flag.cancel();
        assert!(matches!(seen.check(), Err(CoreError::Cancelled)));
        assert_eq!(flag, seen);
        assert_ne!(flag, Cancel::new());
    }
}
