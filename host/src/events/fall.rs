//! Fall detection: a rapid drop of the head and torso to the floor, followed by lying still.
//!
//! Per track:
//! ```text
//!  up --(head < head_below and torso < torso_below)--> dropped fast enough? --yes--> down?
//!   ^                                                        | no (sat / lay down slowly)
//!   |                                                        v
//!   +---------------(head > recover_head_above)--------- low, no fall
//!  down? --(still for still_s: head within still_m, body within still_floor_m)--> FALL
//!        --(up again first: a stumble)--> up
//!  fallen --(head > recover_head_above for 0.5 s)--> FALL CLEARED, up
//! ```
//! One fall raises one alarm: a fall within `same_fall_m` of one raised in the last
//! `same_fall_s` (a second track of the fallen person: a view that saw them head to foot
//! the other way) joins that fall instead of raising another.
//! "Fast enough": within `drop_window_s` before going down the head was at least `min_drop_m`
//! higher, and its downward speed (over 0.2 s steps) peaked at `min_speed_m_s` or more.
//! Sitting down never takes the head below `head_below_m`; lying down on purpose is slower.
//!
//! Where the person goes down decides the thresholds: a zone with `fall_head_below_m` or
//! `fall_still_s` overrides the site-wide `[events.fall]` values, and a bed zone without its
//! own `fall_head_below_m` detects no falls at all (lying down in bed is not a fall).

use std::collections::BTreeMap;

use nalgebra::Point2;

use super::{secs, us, EventKind, History, Sink, TraceSample};
use crate::fusion::{TrackId, TrackSnapshot};
use crate::site::{FallSettings, Site, Zone, ZoneKind};

/// Speed is measured over steps of at least this long, us (shorter steps measure noise).
const SPEED_STEP_US: i64 = 200_000;
/// The head must stay above the recovery height this long to end a fall, us.
const RECOVER_HOLD_US: i64 = 500_000;
/// A fall's evidence starts this long before the drop, us.
const EVIDENCE_BEFORE_US: i64 = 3_000_000;

#[derive(Debug, Clone, Copy, PartialEq, serde::Serialize, serde::Deserialize)]
enum Phase {
    Up,
    /// Down (since then) without a rapid drop (yet: the head may still be on its way down, so
    /// every update checks again): no fall so far; waits until up again.
    LowNoFall {
        since: i64,
    },
    /// Went down fast at `impact_us`; waiting for the person to lie still.
    Dropped {
        impact_us: i64,
        drop_start_us: i64,
        drop_m: f64,
        peak_speed: f64,
    },
    /// A fall was raised.
    Fallen {
        event: u64,
        impact_us: i64,
        up_since: Option<i64>,
    },
}

#[derive(Debug, Clone, Copy, PartialEq)]
struct Thresholds {
    head_below_m: f64,
    still_s: f64,
    min_speed_m_s: f64,
}

/// A fall raised: its event, when and where.
#[derive(Debug, Clone, Copy, PartialEq, serde::Serialize, serde::Deserialize)]
struct Raised {
    event: u64,
    t_us: i64,
    floor: [f64; 2],
}

/// Every track's fall phase, and the falls raised lately.
#[derive(Debug, Clone, PartialEq, serde::Serialize, serde::Deserialize)]
pub struct FallsState(BTreeMap<TrackId, Phase>, #[serde(default)] Vec<Raised>);

/// The fall detector of a site.
#[derive(Debug)]
pub struct Falls {
    cfg: FallSettings,
    zones: Vec<Zone>,
    phases: BTreeMap<TrackId, Phase>,
    /// Falls raised within the last `same_fall_s`.
    raised: Vec<Raised>,
}

impl Falls {
    /// With the site's `[events.fall]` thresholds and its zones' overrides.
    pub fn new(site: &Site) -> Self {
        Falls {
            cfg: site.events.fall.clone(),
            zones: site.zones.clone(),
            phases: BTreeMap::new(),
            raised: Vec::new(),
        }
    }

    /// What to save.
    pub fn state(&self) -> FallsState {
        FallsState(self.phases.clone(), self.raised.clone())
    }

    /// Resumes from `state`.
    pub fn restore(&mut self, state: FallsState) {
        self.phases = state.0;
        self.raised = state.1;
    }

    /// The fall raised lately near `floor` at `t_us`, if any.
    fn same_fall(&mut self, t_us: i64, floor: [f64; 2]) -> Option<u64> {
        let keep = us(self.cfg.same_fall_s);
        self.raised.retain(|r| t_us - r.t_us <= keep);
        self.raised
            .iter()
            .find(|r| (r.floor[0] - floor[0]).hypot(r.floor[1] - floor[1]) <= self.cfg.same_fall_m)
            .map(|r| r.event)
    }

    /// Takes `site`'s thresholds and zones (a reloaded site file); falls under way stay
    /// under way.
    pub fn reload(&mut self, site: &Site) {
        self.cfg = site.events.fall.clone();
        self.zones = site.zones.clone();
    }

    /// The thresholds at floor point `p`; `None` where falls are not detected.
    fn at(&self, p: [f64; 2]) -> Option<Thresholds> {
        let mut th = Thresholds {
            head_below_m: self.cfg.head_below_m,
            still_s: self.cfg.still_s,
            min_speed_m_s: self.cfg.min_speed_m_s,
        };
        // The first zone (in file order) that says anything about falls decides.
        for z in &self.zones {
            if !z.contains(Point2::new(p[0], p[1])) {
                continue;
            }
            let r = &z.rules;
            if z.kind == ZoneKind::Bed && r.fall_head_below_m.is_none() {
                return None;
            }
            if r.fall_head_below_m.is_some()
                || r.fall_still_s.is_some()
                || r.fall_min_speed_m_s.is_some()
            {
                th.head_below_m = r.fall_head_below_m.unwrap_or(th.head_below_m);
                th.still_s = r.fall_still_s.unwrap_or(th.still_s);
                th.min_speed_m_s = r.fall_min_speed_m_s.unwrap_or(th.min_speed_m_s);
                break;
            }
        }
        Some(th)
    }

    /// Takes one confirmed track update.
    pub fn observe(&mut self, t: &TrackSnapshot, h: &History, sink: &mut Sink) {
        let Some(now) = h.last().copied() else {
            return;
        };
        let cfg = &self.cfg;
        let th = self.at(now.floor);
        let phase = self.phases.get(&t.id).copied().unwrap_or(Phase::Up);
        let down = |th: Option<Thresholds>| {
            th.is_some_and(|th| now.head_m < th.head_below_m && now.torso_m < cfg.torso_below_m)
        };
        let up = now.head_m > cfg.recover_head_above_m;
        let next = match phase {
            Phase::Up | Phase::LowNoFall { .. } if up => Phase::Up,
            Phase::Up | Phase::LowNoFall { .. } if down(th) => {
                let since = match phase {
                    Phase::LowNoFall { since } => since,
                    _ => now.t_us,
                };
                let min_speed = th.map_or(cfg.min_speed_m_s, |th| th.min_speed_m_s);
                match rapid_drop(h, now, cfg, min_speed) {
                    Some((drop_start_us, drop_m, peak_speed)) => Phase::Dropped {
                        impact_us: since,
                        drop_start_us,
                        drop_m,
                        peak_speed,
                    },
                    None => Phase::LowNoFall { since },
                }
            }
            Phase::Up | Phase::LowNoFall { .. } => phase,
            Phase::Dropped { .. } if up => Phase::Up,
            Phase::Dropped {
                impact_us,
                drop_start_us,
                drop_m,
                peak_speed,
            } => match th {
                // Moved into a bed zone while down (rolled onto a low bed): not a fall.
                None => Phase::LowNoFall { since: impact_us },
                Some(th) if still(h, now, th, cfg) => {
                    if let Some(event) = self.same_fall(now.t_us, now.floor) {
                        // The same person's fall, seen as another track: no second alarm.
                        self.phases.insert(
                            t.id,
                            Phase::Fallen {
                                event,
                                impact_us,
                                up_since: None,
                            },
                        );
                        return;
                    }
                    let event = sink.emit(
                        now.t_us,
                        t.id,
                        zone_at(&self.zones, now.floor),
                        EventKind::Fall {
                            impact_us,
                            drop_m,
                            peak_speed_m_s: peak_speed,
                            head_m: now.head_m,
                            position: now.floor,
                        },
                        h.evidence(drop_start_us - EVIDENCE_BEFORE_US),
                    );
                    self.raised.push(Raised {
                        event,
                        t_us: now.t_us,
                        floor: now.floor,
                    });
                    Phase::Fallen {
                        event,
                        impact_us,
                        up_since: None,
                    }
                }
                Some(_) => phase,
            },
            Phase::Fallen {
                event,
                impact_us,
                up_since,
            } => {
                if !up {
                    Phase::Fallen {
                        event,
                        impact_us,
                        up_since: None,
                    }
                } else {
                    let since = up_since.unwrap_or(now.t_us);
                    if now.t_us - since >= RECOVER_HOLD_US {
                        sink.emit(
                            now.t_us,
                            t.id,
                            zone_at(&self.zones, now.floor),
                            EventKind::FallCleared {
                                fall_event: event,
                                down_s: secs(impact_us, since),
                            },
                            h.evidence(since - 1_000_000),
                        );
                        Phase::Up
                    } else {
                        Phase::Fallen {
                            event,
                            impact_us,
                            up_since: Some(since),
                        }
                    }
                }
            }
        };
        self.phases.insert(t.id, next);
    }

    /// A track has ended.
    pub fn forget(&mut self, id: TrackId) {
        self.phases.remove(&id);
    }

    /// Track `to` (its head at `head_m`) is `from` again: a fall under way or raised carries
    /// over to it if it is down too, unless `to` has one of its own.
    pub fn take_over(&mut self, from: TrackId, to: TrackId, head_m: f64) {
        if head_m > self.cfg.recover_head_above_m {
            return;
        }
        if matches!(
            self.phases.get(&to),
            Some(Phase::Dropped { .. } | Phase::Fallen { .. })
        ) {
            return;
        }
        if let Some(p @ (Phase::Dropped { .. } | Phase::Fallen { .. })) = self.phases.get(&from) {
            let p = *p;
            self.phases.remove(&from);
            self.phases.insert(to, p);
        }
    }
}

/// The first zone containing `p`, for naming where an event happened.
fn zone_at(zones: &[Zone], p: [f64; 2]) -> Option<&str> {
    zones
        .iter()
        .find(|z| z.contains(Point2::new(p[0], p[1])))
        .map(|z| z.name.as_str())
}

/// Whether the head came down fast from high enough just before `now`: the start of the
/// drop, its height and its peak speed.
fn rapid_drop(
    h: &History,
    now: TraceSample,
    cfg: &FallSettings,
    min_speed_m_s: f64,
) -> Option<(i64, f64, f64)> {
    let from = now.t_us - us(cfg.drop_window_s);
    let window: Vec<&TraceSample> = h.since(from).collect();
    let top = window
        .iter()
        .copied()
        .max_by(|a, b| a.head_m.total_cmp(&b.head_m))?;
    let drop_m = top.head_m - now.head_m;
    if drop_m < cfg.min_drop_m {
        return None;
    }
    // Peak downward speed over steps of at least SPEED_STEP_US (two pointers).
    let mut peak = 0.0f64;
    let mut j = 0;
    for i in 0..window.len() {
        j = j.max(i);
        while j < window.len() && window[j].t_us - window[i].t_us < SPEED_STEP_US {
            j += 1;
        }
        let Some(b) = window.get(j) else {
            break;
        };
        let a = window[i];
        peak = peak.max((a.head_m - b.head_m) / secs(a.t_us, b.t_us));
    }
    (peak >= min_speed_m_s).then_some((top.t_us, drop_m, peak))
}

/// Whether the person has lain still, down, for the whole of the last `still_s`.
fn still(h: &History, now: TraceSample, th: Thresholds, cfg: &FallSettings) -> bool {
    let from = now.t_us - us(th.still_s);
    if !h.covers(from) {
        return false;
    }
    let (mut lo, mut hi) = (f64::INFINITY, f64::NEG_INFINITY);
    for s in h.since(from) {
        if s.head_m >= th.head_below_m {
            return false;
        }
        lo = lo.min(s.head_m);
        hi = hi.max(s.head_m);
        let moved = (s.floor[0] - now.floor[0]).hypot(s.floor[1] - now.floor[1]);
        if moved > cfg.still_floor_m {
            return false;
        }
    }
    hi - lo <= cfg.still_m
}
