//! Per-unit clock models: what a unit's clock reads at a given host time, learnt from the
//! NTP-style exchange ([`protocol::TimeSample`]), and the mapping of capture timestamps from
//! the unit clock to the host clock.
//!
//! Each sample's offset is wrong by up to half its round-trip delay (the paths are not known to
//! be symmetric), and delays vary with network load, so the model trusts fast exchanges:
//! samples are split into time bins, the fastest exchange of each bin is kept, and a line
//! (offset + drift) is fitted through those with a weighted least squares, refitted once
//! without outliers. Until the samples span long enough to see drift, the offset of the
//! fastest exchange alone is used. Host time is microseconds on the host's monotonic clock.

use std::collections::VecDeque;

use protocol::TimeSample;

/// Tuning of a [`ClockModel`].
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct ClockConfig {
    /// Most samples kept (the oldest are forgotten first).
    pub max_samples: usize,
    /// Exchanges slower than this round trip are refused: their offset could be off by half.
    pub max_delay_us: i64,
    /// Drift is only fitted once the kept samples span at least this long.
    pub min_drift_span_us: i64,
    /// Number of time bins whose fastest exchange enters the fit.
    pub bins: usize,
    /// Drifts beyond this are treated as a bad fit (quartz clocks are within ~100 ppm).
    pub max_drift_ppm: f64,
}

impl Default for ClockConfig {
    fn default() -> Self {
        ClockConfig {
            max_samples: 256,
            max_delay_us: 500_000,
            min_drift_span_us: 20_000_000,
            bins: 16,
            max_drift_ppm: 500.0,
        }
    }
}

/// Why a time sample was not used.
#[derive(Debug, Clone, Copy, PartialEq, Eq, thiserror::Error)]
#[non_exhaustive]
pub enum SampleRejected {
    /// The host stamps run backwards (t4 < t1), or the unit's do (t3 < t2).
    #[error("time sample stamps out of order (t1 {t1}, t2 {t2}, t3 {t3}, t4 {t4})")]
    OutOfOrder {
        /// Host send.
        t1: u64,
        /// Unit receive.
        t2: u64,
        /// Unit send.
        t3: u64,
        /// Host receive.
        t4: u64,
    },
    /// The round trip was too slow to say anything useful about the offset.
    #[error("time sample round trip of {delay_us} us exceeds the limit of {max_us} us")]
    TooSlow {
        /// The sample's delay.
        delay_us: i64,
        /// The configured limit.
        max_us: i64,
    },
}

#[derive(Debug, Clone, Copy, PartialEq)]
struct Sample {
    /// Host time halfway through the exchange, when the offset was (on average) measured.
    mid_us: i64,
    offset_us: i64,
    delay_us: i64,
}

/// The current estimate: `unit - host = offset + drift * (host - t_ref)`.
#[derive(Debug, Clone, Copy, PartialEq)]
struct Fit {
    t_ref: i64,
    offset_us: f64,
    drift: f64,
    uncertainty_us: f64,
}

/// One unit's clock relative to the host clock.
#[derive(Debug, Clone)]
pub struct ClockModel {
    cfg: ClockConfig,
    samples: VecDeque<Sample>,
    fit: Option<Fit>,
}

impl Default for ClockModel {
    fn default() -> Self {
        ClockModel::new(ClockConfig::default())
    }
}

impl ClockModel {
    /// A model with no samples.
    pub fn new(cfg: ClockConfig) -> Self {
        ClockModel {
            cfg,
            samples: VecDeque::new(),
            fit: None,
        }
    }

    /// Forgets everything (the unit rebooted and its clock restarted).
    pub fn reset(&mut self) {
        self.samples.clear();
        self.fit = None;
    }

    /// Adds one exchange and refits.
    ///
    /// # Errors
    /// [`SampleRejected`] for impossible or too slow exchanges; the model is then unchanged.
    pub fn add(&mut self, s: TimeSample) -> Result<(), SampleRejected> {
        if s.t4 < s.t1 || s.t3 < s.t2 {
            return Err(SampleRejected::OutOfOrder {
                t1: s.t1,
                t2: s.t2,
                t3: s.t3,
                t4: s.t4,
            });
        }
        let delay_us = s.delay_us();
        if delay_us > self.cfg.max_delay_us || delay_us < 0 {
            return Err(SampleRejected::TooSlow {
                delay_us,
                max_us: self.cfg.max_delay_us,
            });
        }
        let mid = s.t1 / 2 + s.t4 / 2 + (s.t1 % 2 + s.t4 % 2) / 2;
        let sample = Sample {
            mid_us: i64::try_from(mid).unwrap_or(i64::MAX),
            offset_us: s.offset_us(),
            delay_us,
        };
        if self.samples.len() >= self.cfg.max_samples.max(1) {
            self.samples.pop_front();
        }
        self.samples.push_back(sample);
        self.refit();
        Ok(())
    }

    /// Number of samples kept.
    pub fn samples(&self) -> usize {
        self.samples.len()
    }

    /// Whether at least one sample arrived, so capture times can be mapped.
    pub fn is_synced(&self) -> bool {
        self.fit.is_some()
    }

    /// Unit clock minus host clock at host time `host_us`, microseconds.
    pub fn offset_at(&self, host_us: i64) -> Option<f64> {
        self.fit
            .map(|f| f.offset_us + f.drift * (host_us - f.t_ref) as f64)
    }

    /// The offset at the newest sample, microseconds.
    pub fn offset_us(&self) -> Option<f64> {
        let t = self.samples.back()?.mid_us;
        self.offset_at(t)
    }

    /// Drift of the unit clock against the host clock, parts per million (positive: the unit
    /// clock runs fast).
    pub fn drift_ppm(&self) -> Option<f64> {
        self.fit.map(|f| f.drift * 1e6)
    }

    /// Bound on the offset error from the fastest exchange used: half its round trip.
    pub fn uncertainty_us(&self) -> Option<f64> {
        self.fit.map(|f| f.uncertainty_us)
    }

    /// Host time of a unit clock reading, microseconds; `None` before the first sample.
    pub fn unit_to_host(&self, unit_us: u64) -> Option<i64> {
        let f = self.fit?;
        let unit = i64::try_from(unit_us).ok()? as f64;
        // unit = host + offset + drift * (host - t_ref), solved for host.
        let host = f.t_ref as f64 + (unit - f.offset_us - f.t_ref as f64) / (1.0 + f.drift);
        host.is_finite().then_some(host.round() as i64)
    }

    /// Unit clock reading at host time `host_us` (what a unit would stamp now).
    pub fn host_to_unit(&self, host_us: i64) -> Option<i64> {
        self.offset_at(host_us).map(|o| host_us + o.round() as i64)
    }

    fn refit(&mut self) {
        let (Some(first), Some(last)) = (self.samples.front(), self.samples.back()) else {
            self.fit = None;
            return;
        };
        let span = last.mid_us - first.mid_us;
        // The fastest of the recent exchanges only: one lucky (or bogus) sample must not
        // pin the offset for ever.
        let fastest = self
            .samples
            .iter()
            .rev()
            .take(RECENT)
            .min_by_key(|s| s.delay_us)
            .copied()
            .unwrap_or(*last);
        let simple = Fit {
            t_ref: fastest.mid_us,
            offset_us: fastest.offset_us as f64,
            drift: 0.0,
            uncertainty_us: fastest.delay_us as f64 / 2.0,
        };
        if span < self.cfg.min_drift_span_us {
            self.fit = Some(simple);
            return;
        }
        // The fastest exchange of each time bin.
        let bins = self.cfg.bins.max(2);
        let mut best: Vec<Option<Sample>> = vec![None; bins];
        for s in &self.samples {
            let b = (((s.mid_us - first.mid_us) as f64 / span as f64) * bins as f64) as usize;
            let slot = &mut best[b.min(bins - 1)];
            if slot.is_none_or(|o| s.delay_us < o.delay_us) {
                *slot = Some(*s);
            }
        }
        let mut pts: Vec<Sample> = best.into_iter().flatten().collect();
        let mut fit = line_fit(&pts, last.mid_us);
        if let Some(f) = fit {
            // One refit without the points far off the first line (a congested bin).
            let mut res: Vec<f64> = pts.iter().map(|p| residual(&f, p).abs()).collect();
            res.sort_by(f64::total_cmp);
            let mad = res.get(res.len() / 2).copied().unwrap_or(0.0);
            let limit = (3.0 * mad).max(50.0);
            pts.retain(|p| residual(&f, p).abs() <= limit);
            if pts.len() >= 2 {
                fit = line_fit(&pts, last.mid_us);
            }
        }
        self.fit = match fit {
            Some(f) if f.drift.abs() * 1e6 <= self.cfg.max_drift_ppm => Some(Fit {
                uncertainty_us: simple.uncertainty_us,
                ..f
            }),
            _ => Some(simple),
        };
    }
}

/// How many of the newest samples the drift-free estimate chooses from.
const RECENT: usize = 16;

fn residual(f: &Fit, p: &Sample) -> f64 {
    p.offset_us as f64 - (f.offset_us + f.drift * (p.mid_us - f.t_ref) as f64)
}

/// Weighted least-squares line through the samples (weight: inverse squared delay), with the
/// intercept expressed at `t_ref`.
fn line_fit(pts: &[Sample], t_ref: i64) -> Option<Fit> {
    if pts.len() < 2 {
        return None;
    }
    let (mut sw, mut sx, mut sy, mut sxx, mut sxy) = (0.0, 0.0, 0.0, 0.0, 0.0);
    for p in pts {
        // +100 us keeps a near-zero loopback delay from taking all the weight.
        let w = 1.0 / (p.delay_us as f64 + 100.0).powi(2);
        let x = (p.mid_us - t_ref) as f64;
        let y = p.offset_us as f64;
        sw += w;
        sx += w * x;
        sy += w * y;
        sxx += w * x * x;
        sxy += w * x * y;
    }
    let det = sw * sxx - sx * sx;
    if det.abs() < f64::EPSILON * sw * sxx.max(1.0) || !det.is_finite() {
        return None;
    }
    let drift = (sw * sxy - sx * sy) / det;
    let offset = (sy - drift * sx) / sw;
    Some(Fit {
        t_ref,
        offset_us: offset,
        drift,
        uncertainty_us: 0.0,
    })
}

#[cfg(test)]
mod tests {
    use super::*;

    /// A deterministic exchange: unit clock = host * (1 + drift) + offset, with given one-way
    /// delays.
    fn exchange(host_t1: u64, offset: f64, drift: f64, up_us: u64, down_us: u64) -> TimeSample {
        let unit = |h: u64| (h as f64 * (1.0 + drift) + offset).round() as u64;
        let t2h = host_t1 + down_us;
        let t3h = t2h + 300;
        TimeSample {
            t1: host_t1,
            t2: unit(t2h),
            t3: unit(t3h),
            t4: t3h + up_us,
        }
    }

    #[test]
    fn picks_the_fastest_exchange_before_drift_is_visible() {
        let mut m = ClockModel::default();
        assert_eq!(m.unit_to_host(5), None);
        // Unit 200 ms ahead. Slow, asymmetric exchanges (offset error up to 20 ms), one fast.
        let base = 1_000_000_000;
        m.add(exchange(base, 200_000.0, 0.0, 40_000, 2_000))
            .unwrap();
        m.add(exchange(base + 1_000_000, 200_000.0, 0.0, 1_000, 1_200))
            .unwrap();
        m.add(exchange(base + 2_000_000, 200_000.0, 0.0, 2_000, 30_000))
            .unwrap();
        let o = m.offset_us().unwrap();
        assert!((o - 200_000.0).abs() <= 150.0, "offset {o}");
        assert!(m.uncertainty_us().unwrap() <= 1_300.0);
        let h = m.unit_to_host(base + 5_200_000).unwrap();
        assert!((h - (base as i64 + 5_000_000)).abs() <= 150, "host {h}");
    }

    #[test]
    fn fits_drift_and_ignores_congested_samples() {
        // -200 ms and +40 ppm; one exchange a second for two minutes; every third one is
        // congested on the way back (60 ms), which biases its offset by -30 ms.
        let (offset, drift) = (-200_000.0, 40e-6);
        let mut m = ClockModel::default();
        for i in 0..120u64 {
            let up = if i % 3 == 0 {
                60_000
            } else {
                800 + (i * 37) % 500
            };
            let down = 800 + (i * 53) % 500;
            m.add(exchange(
                10_000_000 + i * 1_000_000,
                offset,
                drift,
                up,
                down,
            ))
            .unwrap();
        }
        let ppm = m.drift_ppm().unwrap();
        assert!((ppm - 40.0).abs() < 3.0, "drift {ppm} ppm");
        let host = 130_000_000i64;
        let expect_unit = host as f64 * (1.0 + drift) + offset;
        let got = m.host_to_unit(host).unwrap() as f64;
        assert!((got - expect_unit).abs() < 300.0, "{got} vs {expect_unit}");
        let back = m.unit_to_host(expect_unit as u64).unwrap();
        assert!((back - host).abs() < 300, "{back} vs {host}");
    }

    #[test]
    fn refuses_impossible_samples() {
        let mut m = ClockModel::default();
        let bad = TimeSample {
            t1: 10,
            t2: 0,
            t3: 0,
            t4: 5,
        };
        assert!(matches!(m.add(bad), Err(SampleRejected::OutOfOrder { .. })));
        let slow = exchange(0, 0.0, 0.0, 400_000, 400_000);
        assert!(matches!(m.add(slow), Err(SampleRejected::TooSlow { .. })));
        assert!(!m.is_synced());
        m.add(exchange(0, 5.0, 0.0, 10, 10)).unwrap();
        assert!(m.is_synced());
        m.reset();
        assert!(!m.is_synced());
    }
}
