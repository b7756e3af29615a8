//! A cooperative stop signal for long computations.
//!
//! Why: a job must honour a cancel request or its time limit promptly, so every loop whose
//! length scales with the trace (a filter pass, an Allan pass per averaging factor, a
//! likelihood evaluation of a fit) asks an [`Interrupt`] at a fixed stride of samples. The
//! pipeline builds one from its `Control::cancelled`; library callers that never stop pass
//! [`Interrupt::NEVER`].
//!
//! Contract: [`Interrupt::check`] returns `Err(AnalysisError::Cancelled)` once the signal
//! is raised; a computation that sees it returns that error at once and keeps no partial
//! result. The signal is polled, never pushed, so the delay to stop is the work between two
//! polls: [`POLL_STRIDE`] samples of the innermost loop that polls.
//!
//! Complexity: one call of the caller's closure per poll.

use super::AnalysisError;

/// Samples of a per-sample loop between two polls: short enough that the slowest loop that
/// polls (a drift-model filter step) covers it in well under a second, long enough that the
/// poll (an atomic load and a clock read in the service) costs nothing measurable.
pub const POLL_STRIDE: usize = 1 << 16;

/// Asks whether the caller wants the computation to stop.
#[derive(Clone, Copy)]
pub struct Interrupt<'a> {
    raised: Option<&'a (dyn Fn() -> bool + Sync)>,
}

impl<'a> Interrupt<'a> {
    /// Never raised.
    pub const NEVER: Interrupt<'static> = Interrupt { raised: None };

    /// Raised when `raised()` returns true.
    pub fn new(raised: &'a (dyn Fn() -> bool + Sync)) -> Self {
        Interrupt {
            raised: Some(raised),
        }
    }

    /// `Err(Cancelled)` when the signal is raised.
    pub fn check(&self) -> Result<(), AnalysisError> {
        match self.raised {
            Some(raised) if raised() => Err(AnalysisError::Cancelled),
            _ => Ok(()),
        }
    }

    /// Whether the signal is raised (for code that must unwind through a foreign API
    /// before it can return the error).
    pub fn is_raised(&self) -> bool {
        self.check().is_err()
    }
}

impl std::fmt::Debug for Interrupt<'_> {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("Interrupt")
            .field("can_be_raised", &self.raised.is_some())
            .finish()
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn never_is_never_raised_and_a_raised_signal_cancels() {
        assert_eq!(Interrupt::NEVER.check(), Ok(()));
        let raised = || true;
        assert_eq!(
            Interrupt::new(&raised).check(),
            Err(AnalysisError::Cancelled)
        );
        let quiet = || false;
        assert!(!Interrupt::new(&quiet).is_raised());
    }
}
