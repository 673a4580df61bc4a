//! Unit liveness: from the ingest's per-unit health to the changes an operator must hear
//! about (a unit gone silent, a sensor fault, a reboot) and their clearing.
//!
//! ```text
//! Ingest::health() at host time now -> Liveness::poll -> [UnitSignal] -> pipeline input
//!                                                            -> Events -> unit_* events
//! ```
//!
//! Sans-I/O like the ingest: the service polls it on its tick with the host clock, tests
//! with simulated time. Its signals enter the pipeline as inputs, so the recorder stores them
//! and a replay raises the same events.

use std::collections::BTreeMap;

use protocol::{SensorState, UnitId};
use serde::{Deserialize, Serialize};

use crate::ingest::UnitHealth;

/// When a change is reported.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct LivenessConfig {
    /// A unit silent this long is offline, us (units send `Status` every second).
    pub offline_after_us: u64,
    /// A unit never heard from this long after the host started is offline, us.
    pub never_seen_after_us: u64,
    /// A sensor state other than streaming for this long is a fault, us.
    pub sensor_fault_after_us: u64,
}

impl Default for LivenessConfig {
    fn default() -> Self {
        // Within 5 s of the last frame: 3 s of silence and a poll every 20 ms; a sensor fault
        // shows in the next `Status` (1 s) and is reported after 2 s more.
        LivenessConfig {
            offline_after_us: 3_000_000,
            never_seen_after_us: 10_000_000,
            sensor_fault_after_us: 2_000_000,
        }
    }
}

/// What changed about a unit.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(tag = "change", rename_all = "snake_case")]
pub enum UnitChange {
    /// Nothing heard for `offline_after_us` (or never since the host started).
    Offline {
        /// Host time of its last accepted frame, us (`None`: never heard from).
        last_seen_us: Option<u64>,
    },
    /// Heard from again.
    Online {
        /// Since when it was offline (its last frame before), us.
        silent_since_us: Option<u64>,
    },
    /// Its sensor reports a state other than streaming (disconnected, stalled, fault).
    SensorFault {
        /// The state's wire code (`protocol::SensorState`).
        state: u8,
    },
    /// Its sensor streams again.
    SensorRecovered,
    /// It started a new boot epoch (rebooted, or restarted its process).
    Rebooted {
        /// The new epoch.
        epoch: u32,
        /// The one before.
        previous: u32,
    },
}

/// One change of one unit at host time `time_us`.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
pub struct UnitSignal {
    /// Host time, us.
    pub time_us: i64,
    /// The unit.
    pub unit: u16,
    /// What changed.
    #[serde(flatten)]
    pub change: UnitChange,
}

#[derive(Debug, Clone, Default)]
struct Watched {
    offline: bool,
    /// Its last frame before it went offline.
    silent_since_us: Option<u64>,
    epoch: Option<u32>,
    /// Since when the sensor has not streamed, and whether that was reported.
    sensor_bad_since: Option<u64>,
    sensor_fault: bool,
}

/// The liveness of every unit with a key.
#[derive(Debug, Clone)]
pub struct Liveness {
    cfg: LivenessConfig,
    started_us: u64,
    units: BTreeMap<UnitId, Watched>,
}

fn streaming(s: SensorState) -> bool {
    // Before its first `Status` the host does not know the sensor's state: not a fault.
    s == SensorState::STREAMING || s == SensorState::UNKNOWN || s == SensorState::STARTING
}

impl Liveness {
    /// Watching from host time `started_us`.
    pub fn new(cfg: LivenessConfig, started_us: u64) -> Self {
        Liveness {
            cfg,
            started_us,
            units: BTreeMap::new(),
        }
    }

    /// The changes since the last poll, at host time `now_us`.
    pub fn poll(&mut self, now_us: u64, health: &[UnitHealth]) -> Vec<UnitSignal> {
        let mut out = Vec::new();
        let at = i64::try_from(now_us).unwrap_or(i64::MAX);
        for h in health {
            let w = self.units.entry(h.unit).or_default();
            let signal = |change| UnitSignal {
                time_us: at,
                unit: h.unit.0,
                change,
            };
            let silent = match h.last_seen_us {
                Some(t) => now_us.saturating_sub(t) >= self.cfg.offline_after_us,
                None => now_us.saturating_sub(self.started_us) >= self.cfg.never_seen_after_us,
            };
            if silent && !w.offline {
                w.offline = true;
                w.silent_since_us = h.last_seen_us;
                out.push(signal(UnitChange::Offline {
                    last_seen_us: h.last_seen_us,
                }));
            } else if !silent && w.offline && h.last_seen_us.is_some() {
                w.offline = false;
                out.push(signal(UnitChange::Online {
                    silent_since_us: w.silent_since_us.take(),
                }));
            }
            if let (Some(before), Some(now)) = (w.epoch, h.epoch) {
                if now != before {
                    out.push(signal(UnitChange::Rebooted {
                        epoch: now,
                        previous: before,
                    }));
                    // A new epoch starts with an unknown sensor state.
                    w.sensor_bad_since = None;
                }
            }
            if h.epoch.is_some() {
                w.epoch = h.epoch;
            }
            if w.offline {
                continue;
            }
            if streaming(h.sensor) {
                w.sensor_bad_since = None;
                if w.sensor_fault {
                    w.sensor_fault = false;
                    out.push(signal(UnitChange::SensorRecovered));
                }
            } else {
                let since = *w.sensor_bad_since.get_or_insert(now_us);
                if !w.sensor_fault && now_us.saturating_sub(since) >= self.cfg.sensor_fault_after_us
                {
                    w.sensor_fault = true;
                    out.push(signal(UnitChange::SensorFault { state: h.sensor.0 }));
                }
            }
        }
        out
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn health(unit: u16, last_seen_us: Option<u64>, epoch: u32, sensor: SensorState) -> UnitHealth {
        UnitHealth {
            unit: UnitId(unit),
            addr: None,
            epoch: Some(epoch),
            last_seen_us,
            received: 0,
            frame_rate_hz: 0.0,
            loss_network: 0.0,
            loss_unit: 0.0,
            reported_fps: None,
            sensor,
            temperature_c: None,
            latency_us: None,
            unit_latency_us: None,
            clock_offset_us: None,
            clock_drift_ppm: None,
            clock_uncertainty_us: None,
            hello: None,
            dropped_time: 0,
        }
    }

    fn changes(s: &[UnitSignal]) -> Vec<(u16, UnitChange)> {
        s.iter().map(|s| (s.unit, s.change)).collect()
    }

    #[test]
    fn a_silent_unit_is_offline_within_5_s_once_and_online_when_heard_again() {
        let mut l = Liveness::new(LivenessConfig::default(), 0);
        let ok = SensorState::STREAMING;
        assert!(l
            .poll(1_000_000, &[health(1, Some(1_000_000), 1, ok)])
            .is_empty());
        // Its last frame at 1 s: still online at 3.9 s, offline by 4 s (< 5 s after).
        assert!(l
            .poll(3_900_000, &[health(1, Some(1_000_000), 1, ok)])
            .is_empty());
        let s = l.poll(4_000_000, &[health(1, Some(1_000_000), 1, ok)]);
        assert_eq!(
            changes(&s),
            [(
                1,
                UnitChange::Offline {
                    last_seen_us: Some(1_000_000)
                }
            )]
        );
        assert!(l
            .poll(9_000_000, &[health(1, Some(1_000_000), 1, ok)])
            .is_empty());
        let s = l.poll(9_100_000, &[health(1, Some(9_050_000), 1, ok)]);
        assert_eq!(
            changes(&s),
            [(
                1,
                UnitChange::Online {
                    silent_since_us: Some(1_000_000)
                }
            )]
        );
    }

    #[test]
    fn sensor_faults_reboots_and_never_seen_units_are_reported() {
        let mut l = Liveness::new(LivenessConfig::default(), 0);
        let (ok, gone) = (SensorState::STREAMING, SensorState::DISCONNECTED);
        let never = UnitHealth {
            last_seen_us: None,
            epoch: None,
            ..health(2, None, 0, SensorState::UNKNOWN)
        };
        assert!(l
            .poll(
                1_000_000,
                &[health(1, Some(1_000_000), 1, gone), never.clone()]
            )
            .is_empty());
        let s = l.poll(
            3_000_000,
            &[health(1, Some(3_000_000), 1, gone), never.clone()],
        );
        assert_eq!(
            changes(&s),
            [(
                1,
                UnitChange::SensorFault {
                    state: SensorState::DISCONNECTED.0
                }
            )]
        );
        let s = l.poll(10_000_000, &[health(1, Some(10_000_000), 1, ok), never]);
        assert_eq!(
            changes(&s),
            [
                (1, UnitChange::SensorRecovered),
                (2, UnitChange::Offline { last_seen_us: None })
            ]
        );
        let s = l.poll(11_000_000, &[health(1, Some(11_000_000), 2, ok)]);
        assert_eq!(
            changes(&s),
            [(
                1,
                UnitChange::Rebooted {
                    epoch: 2,
                    previous: 1
                }
            )]
        );
    }
}
