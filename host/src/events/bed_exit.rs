//! Bed exit: for each bed zone with a `bed_exit` level, the person lying in it getting out.
//!
//! A bed is occupied once someone has lain in it (floor position inside the outline, head
//! below `lying_head_below_m`) for `in_bed_s`; that track is the bed's occupant. From then on
//! the occupant's posture is read against the bed every update:
//!
//! | stage | posture |
//! |---|---|
//! | `movement` | any joint more than 10 cm past the outline |
//! | `rising` | head up (sitting), hips inside within `edge_m` of the outline, knees or feet past it |
//! | `out_of_bed` | standing (head above `standing_head_above_m`, hips `standing_thigh_drop_m` above the knees) with the body at or past the edge, or the body more than `edge_m` outside |
//!
//! A stage counts once it (or a later one) has held for `hold_s`. The bed exit event is
//! raised once per exit, when the stage of the zone's level is reached (`any-movement`,
//! `rising`, `out-of-bed`; a person who goes straight to standing satisfies every level). It
//! carries every stage reached so far. Lying back in the bed for `in_bed_s` re-arms it; the bed
//! is free again once the occupant has gone from it. Visitors standing by the bed never lay in
//! it and raise nothing.
//!
//! Tracking can break while the occupant gets up (the body changes shape fast between lying and
//! sitting, and a model's estimate jumps with it): the occupant's track is lost and a new one
//! starts at the bed. An exit must not be missed for that, so the occupancy passes to a track
//! first seen after the occupant's last update that comes within `edge_m` of the bed while
//! the occupant has been unseen for [`HANDOVER_AFTER_US`] and for at most
//! [`HANDOVER_WITHIN_US`]. The new track often starts before the occupant's is even lost, so
//! it may take the bed over at any of its updates in that time, not only at its first. A
//! visitor tracked before the occupant vanished never takes it over.
//!
//! Tracks can also swap: the occupant's track takes someone standing by the bed and another
//! track takes the patient still lying in it. The occupant is then out of bed at once, every
//! stage at the same moment, which a patient getting up seldom is. Such an exit must hold
//! [`AT_ONCE_HOLD_US`] before it alarms, and if meanwhile another track is measured lying in
//! the bed, the bed passes to that track instead.

use nalgebra::Point2;
use protocol::{Joint, JOINT_COUNT};

use super::{us, BedStage, EventKind, Forget, History, Sink};
use crate::fusion::{TrackId, TrackSnapshot};
use crate::site::{BedExitLevel, BedExitSettings, Site, Zone, ZoneKind};

/// A joint this far past the outline is "past the edge", m.
const PAST_EDGE_M: f64 = 0.10;
/// A bed exit's evidence starts this long before its first stage, us.
const EVIDENCE_BEFORE_US: i64 = 3_000_000;
/// The occupant unseen this long may hand the bed over to a new track, us (fusion calls a
/// track lost after 0.6 s; a new track is confirmed within a few frames).
pub const HANDOVER_AFTER_US: i64 = 300_000;
/// ... and no longer than this, us.
pub const HANDOVER_WITHIN_US: i64 = 5_000_000;

/// An exit whose every stage began at the same moment holds this long before it alarms, us.
pub const AT_ONCE_HOLD_US: i64 = 1_000_000;

const STAGES: [BedStage; 3] = [BedStage::Movement, BedStage::Rising, BedStage::OutOfBed];

#[derive(Debug, Clone, serde::Serialize, serde::Deserialize, PartialEq)]
enum Phase {
    /// Nobody in the bed; a track lying in it since then may become the occupant.
    Empty { candidate: Option<(TrackId, i64)> },
    /// `occupant` is in the bed.
    Occupied {
        occupant: TrackId,
        /// Each stage's posture (or a later one) held since.
        since: [Option<i64>; 3],
        /// Each stage reached, and when.
        reached: [Option<i64>; 3],
        alerted: bool,
        /// Lying back in the bed since (re-arms after an alert or a partial exit).
        lying_since: Option<i64>,
        /// The occupant's last update, us.
        seen: i64,
        /// The newest track id seen at the occupant's last update: only a newer one may take
        /// the bed over.
        #[serde(default)]
        newest_then: TrackId,
        /// Another track last measured lying in the bed, and when.
        #[serde(default)]
        other_lying: Option<(TrackId, i64)>,
    },
}

#[derive(Debug)]
struct Bed {
    zone: Zone,
    level: BedExitLevel,
    phase: Phase,
}

/// Each bed's phase, by zone name, and the newest track id seen.
#[derive(Debug, Clone, PartialEq, serde::Serialize, serde::Deserialize)]
pub struct BedsState(Vec<(String, Phase)>, TrackId);

/// The bed-exit detector of a site.
#[derive(Debug)]
pub struct Beds {
    cfg: BedExitSettings,
    beds: Vec<Bed>,
    /// The highest track id seen so far (ids are never reused and grow).
    newest: TrackId,
}

/// Where a person is relative to one bed.
#[derive(Debug, Clone, Copy)]
struct Posture {
    lying_in_bed: bool,
    /// The furthest stage the posture shows, if any.
    stage: Option<BedStage>,
}

impl Beds {
    /// Every bed zone of `site` with a `bed_exit` rule.
    pub fn new(site: &Site) -> Self {
        Beds {
            cfg: site.events.bed_exit.clone(),
            beds: site
                .zones
                .iter()
                .filter(|z| z.kind == ZoneKind::Bed)
                .filter_map(|z| {
                    z.rules.bed_exit.map(|level| Bed {
                        zone: z.clone(),
                        level,
                        phase: Phase::Empty { candidate: None },
                    })
                })
                .collect(),
            newest: 0,
        }
    }

    /// What to save.
    pub fn state(&self) -> BedsState {
        BedsState(
            self.beds
                .iter()
                .map(|b| (b.zone.name.clone(), b.phase.clone()))
                .collect(),
            self.newest,
        )
    }

    /// Resumes from `state`, bed by zone name.
    pub fn restore(&mut self, state: BedsState) {
        for (name, phase) in state.0 {
            if let Some(b) = self.beds.iter_mut().find(|b| b.zone.name == name) {
                b.phase = phase;
            }
        }
        self.newest = self.newest.max(state.1);
    }

    /// Takes `site`'s beds and thresholds (a reloaded site file); a bed that keeps its name
    /// keeps its occupant and where its exit stands.
    pub fn reload(&mut self, site: &Site) {
        let mut fresh = Beds::new(site);
        for b in &mut fresh.beds {
            if let Some(pos) = self.beds.iter().position(|o| o.zone.name == b.zone.name) {
                b.phase = self.beds.swap_remove(pos).phase;
            }
        }
        fresh.newest = self.newest;
        *self = fresh;
    }

    /// Takes one confirmed track update.
    pub fn observe(&mut self, t: &TrackSnapshot, h: &History, sink: &mut Sink) {
        let now = t.time_us;
        let hold = us(self.cfg.hold_s);
        let in_bed = us(self.cfg.in_bed_s);
        self.newest = self.newest.max(t.id);
        for bed in &mut self.beds {
            let p = posture(&bed.zone, t, &self.cfg);
            match &mut bed.phase {
                Phase::Empty { candidate } => {
                    if !p.lying_in_bed {
                        if candidate.is_some_and(|(id, _)| id == t.id) {
                            *candidate = None;
                        }
                        continue;
                    }
                    match *candidate {
                        Some((id, since)) if id == t.id => {
                            if now - since >= in_bed {
                                bed.phase = Phase::Occupied {
                                    occupant: t.id,
                                    since: [None; 3],
                                    reached: [None; 3],
                                    alerted: false,
                                    lying_since: Some(since),
                                    seen: now,
                                    newest_then: self.newest,
                                    other_lying: None,
                                };
                            }
                        }
                        // Someone else is already becoming the occupant.
                        Some(_) => {}
                        None => *candidate = Some((t.id, now)),
                    }
                }
                Phase::Occupied {
                    occupant,
                    since,
                    reached,
                    alerted,
                    lying_since,
                    seen,
                    newest_then,
                    other_lying,
                } => {
                    if *occupant != t.id {
                        if p.lying_in_bed {
                            *other_lying = Some((t.id, now));
                        }
                        // A track first seen since the occupant's last update, at the bed,
                        // the occupant gone meanwhile.
                        let unseen = now - *seen;
                        let newer = t.id > *newest_then;
                        let at_bed = outside_by(&bed.zone, t.floor_position()) < self.cfg.edge_m;
                        if !(newer
                            && at_bed
                            && (HANDOVER_AFTER_US..=HANDOVER_WITHIN_US).contains(&unseen))
                        {
                            continue;
                        }
                        // The occupant's track broke: this new one at the bed is them.
                        *occupant = t.id;
                    }
                    if now > *seen {
                        // Only a fresh measurement counts as seen (a coasting track's state
                        // keeps the time of its last one).
                        *newest_then = self.newest;
                    }
                    *seen = now;
                    for (k, s) in STAGES.iter().enumerate() {
                        if p.stage.is_some_and(|ps| ps >= *s) {
                            let from = *since[k].get_or_insert(now);
                            if reached[k].is_none() && now - from >= hold {
                                reached[k] = Some(from);
                            }
                        } else {
                            since[k] = None;
                        }
                    }
                    let want = BedStage::of_level(bed.level);
                    let top = STAGES
                        .iter()
                        .enumerate()
                        .rev()
                        .find(|(k, _)| reached[*k].is_some())
                        .map(|(_, s)| *s);
                    let at_once = reached[0].is_some() && reached.iter().all(|r| *r == reached[0]);
                    if !*alerted && top.is_some_and(|s| s >= want) && at_once {
                        let from = reached[0].unwrap_or(now);
                        if let Some((other, at)) = other_lying.filter(|(_, at)| *at > from) {
                            // The patient lies in the bed under another track: the tracks
                            // swapped, and the bed goes with the patient.
                            *occupant = other;
                            *since = [None; 3];
                            *reached = [None; 3];
                            *lying_since = Some(at);
                            *seen = at;
                            *other_lying = None;
                            continue;
                        }
                        if now - from < AT_ONCE_HOLD_US {
                            continue;
                        }
                    }
                    if !*alerted && top.is_some_and(|s| s >= want) {
                        *alerted = true;
                        let stages: Vec<(BedStage, i64)> = STAGES
                            .iter()
                            .enumerate()
                            .filter_map(|(k, s)| reached[k].map(|at| (*s, at)))
                            .collect();
                        let first = stages.first().map_or(now, |s| s.1);
                        sink.emit(
                            now,
                            t.id,
                            Some(&bed.zone.name),
                            EventKind::BedExit {
                                level: bed.level,
                                stage: top.unwrap_or(want),
                                stages,
                            },
                            h.evidence(first - EVIDENCE_BEFORE_US),
                        );
                    }
                    // Lying back down for a while re-arms the bed.
                    if p.lying_in_bed && p.stage.is_none() {
                        let from = *lying_since.get_or_insert(now);
                        if now - from >= in_bed {
                            *reached = [None; 3];
                            *alerted = false;
                        }
                    } else {
                        *lying_since = None;
                    }
                    // Gone from the bed: it is free again.
                    let [x, y] = t.floor_position();
                    if outside_by(&bed.zone, [x, y]) > self.cfg.edge_m && reached[2].is_some() {
                        bed.phase = Phase::Empty { candidate: None };
                    }
                }
            }
        }
    }

    /// A track has ended: a merged occupant lives on in the surviving track; a deleted one
    /// leaves the bed free.
    pub fn forget(&mut self, id: TrackId, why: Forget) {
        for bed in &mut self.beds {
            match &mut bed.phase {
                Phase::Empty { candidate } => {
                    if candidate.is_some_and(|(c, _)| c == id) {
                        *candidate = None;
                    }
                }
                Phase::Occupied { occupant, .. } if *occupant == id => match why {
                    Forget::Merged { into, .. } => *occupant = into,
                    Forget::Deleted { .. } => bed.phase = Phase::Empty { candidate: None },
                },
                Phase::Occupied { .. } => {}
            }
        }
    }
}

fn floor_of(j: [f64; 3]) -> [f64; 2] {
    [j[0], j[1]]
}

/// How far `p` lies outside the zone's outline, m (negative inside: the distance to the edge).
fn outside_by(zone: &Zone, p: [f64; 2]) -> f64 {
    let d = edge_distance(&zone.polygon, p);
    if zone.contains(Point2::new(p[0], p[1])) {
        -d
    } else {
        d
    }
}

/// Distance from `p` to the nearest edge of `poly`.
fn edge_distance(poly: &[Point2<f64>], p: [f64; 2]) -> f64 {
    let p = Point2::new(p[0], p[1]);
    let n = poly.len();
    (0..n)
        .map(|i| {
            let (a, b) = (poly[i], poly[(i + 1) % n]);
            let ab = b - a;
            let len2 = ab.norm_squared();
            let t = if len2 > 0.0 {
                ((p - a).dot(&ab) / len2).clamp(0.0, 1.0)
            } else {
                0.0
            };
            (p - (a + ab * t)).norm()
        })
        .fold(f64::INFINITY, f64::min)
}

fn posture(zone: &Zone, t: &TrackSnapshot, cfg: &BedExitSettings) -> Posture {
    let j = &t.joints;
    let head = j[Joint::Head.index()][2];
    let core = t.floor_position();
    let core_out = outside_by(zone, core);
    let hips = {
        let (r, l) = (j[Joint::RHip.index()], j[Joint::LHip.index()]);
        [(r[0] + l[0]) / 2.0, (r[1] + l[1]) / 2.0]
    };
    let hips_out = outside_by(zone, hips);
    let past = |jt: Joint| outside_by(zone, floor_of(j[jt.index()])) > PAST_EDGE_M;
    let any_past = (0..JOINT_COUNT).filter_map(Joint::from_index).any(&past);
    let legs_over = [Joint::RKnee, Joint::LKnee, Joint::RFoot, Joint::LFoot]
        .into_iter()
        .any(past);
    let lying = head < cfg.lying_head_below_m;
    let z = |jt: Joint| j[jt.index()][2];
    let thigh_drop = (z(Joint::RHip) + z(Joint::LHip) - z(Joint::RKnee) - z(Joint::LKnee)) / 2.0;
    let standing = head > cfg.standing_head_above_m && thigh_drop > cfg.standing_thigh_drop_m;
    let stage = if core_out > cfg.edge_m || (standing && core_out > -cfg.edge_m) {
        Some(BedStage::OutOfBed)
    } else if !lying && hips_out < PAST_EDGE_M && hips_out > -cfg.edge_m && legs_over {
        Some(BedStage::Rising)
    } else if any_past {
        Some(BedStage::Movement)
    } else {
        None
    };
    Posture {
        lying_in_bed: lying && core_out < 0.0,
        stage,
    }
}
