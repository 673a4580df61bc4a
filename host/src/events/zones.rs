//! Zone occupancy: who is in which zone since when, entries and exits (debounced), dwell
//! alerts (`dwell_alert_s`) and occupancy alerts (`max_occupancy`).
//!
//! A person's place is their floor position (the mean of the body-core joints). Crossing a
//! zone's outline counts only once the person has stayed on the new side for
//! `events.zone_debounce_s`; the entry (exit) is then dated back to the first crossing, so
//! dwell times are not skewed by the debounce. A track that is lost stays in its zones (the
//! person is usually still there, occluded) until fusion deletes it; the exit is then dated to
//! when it was last seen.

use std::collections::BTreeMap;

use nalgebra::Point2;

use super::{secs, us, EventKind, ExitReason, Forget, History, Sink};
use crate::fusion::{TrackId, TrackSnapshot};
use crate::site::{Site, Zone};

#[derive(Debug, Clone, Copy, serde::Serialize, serde::Deserialize, PartialEq)]
struct Member {
    /// Debounced: inside since `entered_us`.
    inside: bool,
    entered_us: i64,
    /// The raw side differs from `inside` since then.
    pending_since: Option<i64>,
    dwell_alerted: bool,
    last_seen_us: i64,
}

#[derive(Debug)]
struct ZoneState {
    zone: Zone,
    members: BTreeMap<TrackId, Member>,
    over_max: bool,
}

impl ZoneState {
    fn count(&self) -> u32 {
        self.members.values().filter(|m| m.inside).count() as u32
    }

    fn occupants(&self) -> Vec<TrackId> {
        self.members
            .iter()
            .filter(|(_, m)| m.inside)
            .map(|(id, _)| *id)
            .collect()
    }

    /// Re-arms the occupancy alert once the count is back within the limit.
    fn settle_max(&mut self) {
        if let Some(max) = self.zone.rules.max_occupancy {
            if self.count() <= max {
                self.over_max = false;
            }
        }
    }
}

/// Who is in which zone, by zone name: what a restarted host resumes from.
#[derive(Debug, Clone, PartialEq, serde::Serialize, serde::Deserialize)]
pub struct ZonesState(Vec<(String, BTreeMap<TrackId, Member>, bool)>);

/// The zone detector of a site.
#[derive(Debug)]
pub struct Zones {
    zones: Vec<ZoneState>,
    debounce_us: i64,
}

/// How far back a zone event's evidence reaches, us.
const EVIDENCE_US: i64 = 2_000_000;

impl Zones {
    /// Every zone of `site`.
    pub fn new(site: &Site) -> Self {
        Zones {
            zones: site
                .zones
                .iter()
                .map(|z| ZoneState {
                    zone: z.clone(),
                    members: BTreeMap::new(),
                    over_max: false,
                })
                .collect(),
            debounce_us: us(site.events.zone_debounce_s),
        }
    }

    /// Takes `site`'s zones and debounce (a reloaded site file); a zone that keeps its name
    /// keeps who is inside it, so nobody is reported entering again.
    pub fn reload(&mut self, site: &Site) {
        let mut fresh = Zones::new(site);
        for z in &mut fresh.zones {
            if let Some(pos) = self.zones.iter().position(|o| o.zone.name == z.zone.name) {
                let old = self.zones.swap_remove(pos);
                z.members = old.members;
                z.over_max = old.over_max;
            }
        }
        *self = fresh;
    }

    /// What to save.
    pub fn state(&self) -> ZonesState {
        ZonesState(
            self.zones
                .iter()
                .map(|z| (z.zone.name.clone(), z.members.clone(), z.over_max))
                .collect(),
        )
    }

    /// Resumes from `state`, zone by zone name (zones no longer in the site are skipped).
    pub fn restore(&mut self, state: ZonesState) {
        for (name, members, over_max) in state.0 {
            if let Some(z) = self.zones.iter_mut().find(|z| z.zone.name == name) {
                z.members = members;
                z.over_max = over_max;
            }
        }
    }

    /// Takes one confirmed track update.
    pub fn observe(&mut self, t: &TrackSnapshot, h: &History, sink: &mut Sink) {
        let [x, y] = t.floor_position();
        let now = t.time_us;
        for zs in &mut self.zones {
            let raw = zs.zone.contains(Point2::new(x, y));
            let m = zs.members.entry(t.id).or_insert(Member {
                inside: false,
                entered_us: now,
                pending_since: None,
                dwell_alerted: false,
                last_seen_us: now,
            });
            m.last_seen_us = now;
            if raw == m.inside {
                m.pending_since = None;
            } else {
                let since = *m.pending_since.get_or_insert(now);
                if now - since >= self.debounce_us {
                    m.pending_since = None;
                    m.inside = raw;
                    if raw {
                        m.entered_us = since;
                        m.dwell_alerted = false;
                        let occupancy = zs.count();
                        sink.emit(
                            now,
                            t.id,
                            Some(&zs.zone.name),
                            EventKind::ZoneEntered {
                                entered_us: since,
                                occupancy,
                            },
                            h.evidence(now - EVIDENCE_US),
                        );
                        if let Some(max) = zs.zone.rules.max_occupancy {
                            if occupancy > max && !zs.over_max {
                                zs.over_max = true;
                                sink.emit(
                                    now,
                                    t.id,
                                    Some(&zs.zone.name),
                                    EventKind::OccupancyExceeded {
                                        occupancy,
                                        max,
                                        occupants: zs.occupants(),
                                    },
                                    Vec::new(),
                                );
                            }
                        }
                    } else {
                        let entered = m.entered_us;
                        zs.members.remove(&t.id);
                        let occupancy = zs.count();
                        sink.emit(
                            now,
                            t.id,
                            Some(&zs.zone.name),
                            EventKind::ZoneExited {
                                entered_us: entered,
                                exited_us: since,
                                dwell_s: secs(entered, since),
                                occupancy,
                                reason: ExitReason::Left,
                            },
                            h.evidence(now - EVIDENCE_US),
                        );
                        zs.settle_max();
                        continue;
                    }
                }
            }
            let Some(m) = zs.members.get_mut(&t.id) else {
                continue;
            };
            if !m.inside {
                if m.pending_since.is_none() {
                    // Outside and settled: nothing to remember.
                    zs.members.remove(&t.id);
                }
                continue;
            }
            if let Some(limit) = zs.zone.rules.dwell_alert_s {
                let dwell = secs(m.entered_us, now);
                if !m.dwell_alerted && dwell >= limit {
                    m.dwell_alerted = true;
                    let entered_us = m.entered_us;
                    sink.emit(
                        now,
                        t.id,
                        Some(&zs.zone.name),
                        EventKind::DwellExceeded {
                            entered_us,
                            dwell_s: dwell,
                            limit_s: limit,
                        },
                        h.evidence(now - EVIDENCE_US),
                    );
                }
            }
        }
    }

    /// A track has ended: it leaves every zone it was in.
    pub fn forget(&mut self, id: TrackId, why: Forget, h: &History, sink: &mut Sink) {
        let (reason, at_us) = match why {
            Forget::Deleted { at_us } => (ExitReason::TrackEnded, at_us),
            Forget::Merged { at_us, .. } => (ExitReason::Merged, at_us),
        };
        for zs in &mut self.zones {
            let Some(m) = zs.members.remove(&id) else {
                continue;
            };
            if !m.inside {
                continue;
            }
            let exited = m.last_seen_us.max(m.entered_us);
            let occupancy = zs.count();
            sink.emit(
                at_us.max(exited),
                id,
                Some(&zs.zone.name),
                EventKind::ZoneExited {
                    entered_us: m.entered_us,
                    exited_us: exited,
                    dwell_s: secs(m.entered_us, exited),
                    occupancy,
                    reason,
                },
                h.evidence(exited - EVIDENCE_US),
            );
            zs.settle_max();
        }
    }

    /// People in each zone: (zone name, track ids).
    pub fn occupancy(&self) -> Vec<(String, Vec<TrackId>)> {
        self.zones
            .iter()
            .map(|z| (z.zone.name.clone(), z.occupants()))
            .collect()
    }
}
