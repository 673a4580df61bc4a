//! Replay protection: a sliding window of accepted sequence numbers per sender and epoch.
//!
//! A sender's frames carry (boot epoch, sequence). A receiver accepts each pair at most once,
//! tolerates reordering within [`REPLAY_WINDOW`] frames (about 4 s at 30 Hz), refuses anything
//! older, and on a newer epoch (the sender rebooted) starts a fresh window. Only frames whose
//! tag verified may move the window, or a forger could push it forward.
//!
//! A window lives in memory, so a receiver that restarts would accept a captured frame of the
//! sender's current epoch once more. A receiver that persists the highest epoch it accepted
//! resumes with [`ReplayWindow::closed_through`]: everything of that epoch and earlier is
//! refused ([`ReplayKind::ClosedEpoch`]) until the sender starts a new one.

use crate::error::ReplayKind;

/// How many sequence numbers behind the newest one are still accepted (out of order).
pub const REPLAY_WINDOW: u32 = 128;

/// Accepted-sequence state for one sender in one direction.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
#[cfg_attr(feature = "defmt", derive(defmt::Format))]
pub struct ReplayWindow {
    /// (epoch, newest sequence accepted, bitmap: bit i = `newest - i` accepted).
    state: Option<(u32, u32, u128)>,
    /// Epochs up to and including this one are refused (closed by a restart).
    closed_through: Option<u32>,
}

impl ReplayWindow {
    /// A window that has accepted nothing yet.
    pub const fn new() -> Self {
        ReplayWindow {
            state: None,
            closed_through: None,
        }
    }

    /// A window that refuses every frame of `epoch` and earlier: how a receiver resumes after a
    /// restart, given the highest epoch it had accepted before.
    pub const fn closed_through(epoch: u32) -> Self {
        ReplayWindow {
            state: None,
            closed_through: Some(epoch),
        }
    }

    /// The newest (epoch, sequence) accepted, if any.
    pub fn newest(&self) -> Option<(u32, u32)> {
        self.state.map(|(e, s, _)| (e, s))
    }

    /// Whether (epoch, seq) would be accepted, without recording it.
    ///
    /// # Errors
    /// The [`ReplayKind`] that refuses it.
    pub fn check(&self, epoch: u32, seq: u32) -> Result<(), ReplayKind> {
        if self.closed_through.is_some_and(|c| epoch <= c) {
            return Err(ReplayKind::ClosedEpoch);
        }
        let Some((e, top, bits)) = self.state else {
            return Ok(());
        };
        if epoch < e {
            return Err(ReplayKind::StaleEpoch);
        }
        if epoch > e || seq > top {
            return Ok(());
        }
        let back = top - seq;
        if back >= REPLAY_WINDOW {
            return Err(ReplayKind::TooOld);
        }
        if bits & (1u128 << back) != 0 {
            return Err(ReplayKind::Duplicate);
        }
        Ok(())
    }

    /// Checks (epoch, seq) and records it if accepted.
    ///
    /// # Errors
    /// The [`ReplayKind`] that refuses it; the window is then unchanged.
    pub fn accept(&mut self, epoch: u32, seq: u32) -> Result<(), ReplayKind> {
        self.check(epoch, seq)?;
        self.state = Some(match self.state {
            Some((e, top, bits)) if e == epoch => {
                if seq > top {
                    let shift = seq - top;
                    let moved = if shift >= REPLAY_WINDOW {
                        0
                    } else {
                        bits << shift
                    };
                    (epoch, seq, moved | 1)
                } else {
                    (epoch, top, bits | (1u128 << (top - seq)))
                }
            }
            _ => (epoch, seq, 1),
        });
        Ok(())
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn window_rules() {
        let mut w = ReplayWindow::new();
        assert_eq!(w.accept(1, 10), Ok(()));
        assert_eq!(w.accept(1, 10), Err(ReplayKind::Duplicate));
        assert_eq!(w.accept(1, 8), Ok(()));
        assert_eq!(w.accept(1, 8), Err(ReplayKind::Duplicate));
        assert_eq!(w.accept(1, 9), Ok(()));
        assert_eq!(w.accept(1, 200), Ok(()));
        assert_eq!(w.check(1, 200 - 127), Ok(()));
        assert_eq!(w.check(1, 200 - 128), Err(ReplayKind::TooOld));
        assert_eq!(w.check(1, 10), Err(ReplayKind::TooOld));
        assert_eq!(w.accept(0, 500), Err(ReplayKind::StaleEpoch));
        // A reboot: new epoch, sequence restarts.
        assert_eq!(w.accept(2, 0), Ok(()));
        assert_eq!(w.newest(), Some((2, 0)));
        assert_eq!(w.accept(1, 201), Err(ReplayKind::StaleEpoch));
        // The last sequence number of an epoch is usable.
        assert_eq!(w.accept(2, u32::MAX), Ok(()));
        assert_eq!(w.accept(2, u32::MAX), Err(ReplayKind::Duplicate));
    }

    #[test]
    fn a_window_closed_through_an_epoch_refuses_it_and_earlier_until_a_new_epoch() {
        let mut w = ReplayWindow::closed_through(7);
        assert_eq!(w.accept(7, 100), Err(ReplayKind::ClosedEpoch));
        assert_eq!(w.accept(7, u32::MAX), Err(ReplayKind::ClosedEpoch));
        assert_eq!(w.accept(3, 0), Err(ReplayKind::ClosedEpoch));
        assert_eq!(w.newest(), None);
        assert_eq!(w.accept(8, 0), Ok(()));
        assert_eq!(w.accept(8, 0), Err(ReplayKind::Duplicate));
        assert_eq!(w.accept(7, 101), Err(ReplayKind::ClosedEpoch));
    }

    #[test]
    fn a_refused_frame_leaves_the_window_unchanged() {
        let mut w = ReplayWindow::new();
        w.accept(3, 5).unwrap();
        let before = w;
        assert!(w.accept(3, 5).is_err());
        assert!(w.accept(2, 50).is_err());
        assert_eq!(w, before);
    }
}
