//! The arithmetic of one NTP-style clock exchange between the host and a unit.
//!
//! The host sends [`TimeRequest`](crate::TimeRequest) at host time t1, the unit receives it at
//! unit time t2 and answers at t3 with [`TimeResponse`](crate::TimeResponse), the host receives
//! the answer at t4. Drift is estimated by the host from many samples over time.

/// The four timestamps of one exchange, microseconds (t1, t4 host clock; t2, t3 unit clock).
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
#[cfg_attr(feature = "defmt", derive(defmt::Format))]
pub struct TimeSample {
    /// Host clock at request send.
    pub t1: u64,
    /// Unit clock at request receipt.
    pub t2: u64,
    /// Unit clock at response send.
    pub t3: u64,
    /// Host clock at response receipt.
    pub t4: u64,
}

fn sat(v: i128) -> i64 {
    v.clamp(i128::from(i64::MIN), i128::from(i64::MAX)) as i64
}

impl TimeSample {
    /// Unit clock minus host clock, microseconds, assuming symmetric path delays:
    /// `((t2 - t1) + (t3 - t4)) / 2`. Add it to a host time to get unit time.
    pub fn offset_us(&self) -> i64 {
        let (t1, t2, t3, t4) = (
            i128::from(self.t1),
            i128::from(self.t2),
            i128::from(self.t3),
            i128::from(self.t4),
        );
        sat(((t2 - t1) + (t3 - t4)).div_euclid(2))
    }

    /// Round-trip network delay, microseconds: `(t4 - t1) - (t3 - t2)`. The offset's error is
    /// at most half of this, so filters prefer samples with small delays.
    pub fn delay_us(&self) -> i64 {
        let (t1, t2, t3, t4) = (
            i128::from(self.t1),
            i128::from(self.t2),
            i128::from(self.t3),
            i128::from(self.t4),
        );
        sat((t4 - t1) - (t3 - t2))
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn known_offset_and_delay() {
        // Unit clock is 200 ms ahead; 3 ms each way; the unit takes 1 ms to answer.
        let s = TimeSample {
            t1: 1_000_000,
            t2: 1_203_000,
            t3: 1_204_000,
            t4: 1_007_000,
        };
        assert_eq!(s.offset_us(), 200_000);
        assert_eq!(s.delay_us(), 6_000);
        let extreme = TimeSample {
            t1: 0,
            t2: u64::MAX,
            t3: u64::MAX,
            t4: 0,
        };
        assert_eq!(extreme.offset_us(), i64::MAX);
    }
}
