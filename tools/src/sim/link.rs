//! One simulated network link: what happens to a datagram between a unit and the host (delay,
//! jitter that reorders, loss, duplication, a flipped bit), the same model for every
//! simulation in simulated time.

use rand::Rng;

/// What a link does to the datagrams sent over it (both ways).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct NetFaults {
    /// Probability a datagram is lost.
    pub loss: f64,
    /// Probability a datagram arrives twice.
    pub duplicate: f64,
    /// Probability one byte of a datagram is flipped.
    pub corrupt: f64,
    /// Fixed one-way delay, us.
    pub delay_us: u64,
    /// Extra one-way delay, uniform in `0..jitter_us` (reorders datagrams), us.
    pub jitter_us: u64,
}

impl NetFaults {
    /// A clean link: 2 ms of delay and 1 ms of jitter.
    pub const CLEAN: NetFaults = NetFaults {
        loss: 0.0,
        duplicate: 0.0,
        corrupt: 0.0,
        delay_us: 2_000,
        jitter_us: 1_000,
    };
}

impl Default for NetFaults {
    fn default() -> Self {
        NetFaults::CLEAN
    }
}

/// What links did to the datagrams sent over them.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq)]
pub struct NetStats {
    /// Datagrams sent.
    pub sent: u64,
    /// Lost.
    pub lost: u64,
    /// Delivered twice.
    pub duplicated: u64,
    /// Copies delivered with a flipped bit.
    pub corrupted: u64,
    /// In flight when the host was restarted (lost with it).
    pub lost_in_restart: u64,
}

/// Sends `bytes` over a link with `faults`: the copies that arrive, each with its one-way
/// delay (none when lost, two when duplicated). `stats`, if given, counts what happened.
pub fn transmit<R: Rng>(
    faults: &NetFaults,
    rng: &mut R,
    bytes: Vec<u8>,
    mut stats: Option<&mut NetStats>,
) -> Vec<(u64, Vec<u8>)> {
    let mut count = |f: fn(&mut NetStats) -> &mut u64| {
        if let Some(s) = stats.as_deref_mut() {
            *f(s) += 1;
        }
    };
    count(|n| &mut n.sent);
    let rate = |p: f64| if p.is_nan() { 0.0 } else { p.clamp(0.0, 1.0) };
    // Every draw is made whatever the rates, so a run's randomness does not depend on them.
    if rng.random_bool(rate(faults.loss)) {
        count(|n| &mut n.lost);
        return Vec::new();
    }
    let copies = if rng.random_bool(rate(faults.duplicate)) {
        count(|n| &mut n.duplicated);
        2
    } else {
        1
    };
    let mut out = Vec::with_capacity(copies);
    for _ in 0..copies {
        let mut b = bytes.clone();
        if rng.random_bool(rate(faults.corrupt)) && !b.is_empty() {
            let i = rng.random_range(0..b.len());
            b[i] ^= 1 << rng.random_range(0..8);
            count(|n| &mut n.corrupted);
        }
        let delay = faults.delay_us + rng.random_range(0..faults.jitter_us.max(1));
        out.push((delay, b));
    }
    out
}

#[cfg(test)]
mod tests {
    use super::*;
    use rand::SeedableRng;
    use rand_chacha::ChaCha8Rng;

    #[test]
    fn a_link_loses_duplicates_and_corrupts_at_its_rates_and_delays_within_its_jitter() {
        let faults = NetFaults {
            loss: 0.1,
            duplicate: 0.2,
            corrupt: 0.05,
            delay_us: 2_000,
            jitter_us: 60_000,
        };
        let mut rng = ChaCha8Rng::seed_from_u64(4);
        let mut stats = NetStats::default();
        let sent = vec![0u8; 64];
        let mut arrived = 0u64;
        let mut flipped = 0u64;
        for _ in 0..20_000 {
            for (delay, b) in transmit(&faults, &mut rng, sent.clone(), Some(&mut stats)) {
                assert!((2_000..62_000).contains(&delay));
                arrived += 1;
                let bits: u32 = b.iter().map(|x| x.count_ones()).sum();
                assert!(bits <= 1);
                flipped += u64::from(bits);
            }
        }
        assert_eq!(stats.sent, 20_000);
        assert_eq!(arrived, stats.sent - stats.lost + stats.duplicated);
        assert_eq!(flipped, stats.corrupted);
        let rate = |n: u64, d: u64| n as f64 / d as f64;
        assert!((rate(stats.lost, 20_000) - 0.1).abs() < 0.01, "{stats:?}");
        let kept = stats.sent - stats.lost;
        assert!(
            (rate(stats.duplicated, kept) - 0.2).abs() < 0.015,
            "{stats:?}"
        );
        assert!(
            (rate(stats.corrupted, arrived) - 0.05).abs() < 0.01,
            "{stats:?}"
        );
        // A clean link delivers everything once, unchanged.
        let clean = transmit(&NetFaults::CLEAN, &mut rng, sent.clone(), None);
        assert!(matches!(&clean[..], [(d, b)] if (2_000..3_000).contains(d) && *b == sent));
    }
}
