//! Scoring one scenario run as it happens ([`Scorer`], a [`WardObserver`]): tracking against
//! the truth (CLEAR-MOT, IDF1), the fused joints against the best single view, and the
//! alarms against the scenario's true events.
//!
//! - Tracking is sampled every [`SAMPLE_US`] of host time. The objects are the people a unit
//!   can see: torso in some unit's image, or half the joints in one; the hypotheses are the
//!   host's confirmed tracks, moved by their velocity to the sample time. A person in the room
//!   but hidden from every unit is neither an object nor a false track: a track within
//!   [`DONT_CARE_M`] of one is left out. Pairs are made on the floor within [`MATCH_M`] of the
//!   torso.
//! - Fused against single views, where two or more units see a person (half the joints in
//!   each image): the fused error is the
//!   mean joint error of the track paired with the person against the truth at the track's
//!   own time; a unit's error is that of its skeleton nearest the person, against the truth
//!   at its capture. The best single view is, per person, the unit with the lowest mean.
//! - Alarms: a true fall is found by the first fall event from its first movement to
//!   [`FALL_WINDOW_S`] after the landing; a true bed exit by the first bed-exit event from the
//!   patient sitting up to [`BED_EXIT_WINDOW_S`] after standing. Fall and bed-exit events that
//!   find no true event are false alarms.

use std::collections::BTreeMap;

use host::events::{Event, EventKind};
use host::fusion::TrackState;
use serde::Serialize;

use super::mot::{MotAccumulator, MotFrame, MotSummary};
use super::scenario::{Scenario, TruthKind};
use super::views::{self, ViewJoint};
use crate::sim::score::mpjpe;
use crate::sim::ward::{Sample, TruthPerson, ViewSample, WardObserver};

/// Host time between tracking samples, us.
pub const SAMPLE_US: u64 = 100_000;
/// A track within this floor distance of a person's torso may be that person, m.
pub const MATCH_M: f64 = 0.5;
/// A track this near a person no unit can see is neither right nor false, m.
pub const DONT_CARE_M: f64 = 1.0;
/// A fall alarm counts up to this long after the landing, s.
pub const FALL_WINDOW_S: f64 = 10.0;
/// A bed-exit alarm counts up to this long after the patient stood up, s.
pub const BED_EXIT_WINDOW_S: f64 = 10.0;

/// A joint error sum and count.
#[derive(Debug, Clone, Copy, Default, PartialEq, Serialize)]
pub struct ErrorSum {
    /// Sum of mean joint errors, m.
    pub sum_m: f64,
    /// Skeletons.
    pub n: u64,
}

impl ErrorSum {
    fn add(&mut self, e: f64) {
        self.sum_m += e;
        self.n += 1;
    }

    /// The mean, m (`None` without samples).
    pub fn mean(&self) -> Option<f64> {
        (self.n > 0).then(|| self.sum_m / self.n as f64)
    }
}

/// How one true event was met.
#[derive(Debug, Clone, Copy, PartialEq, Serialize)]
pub struct EventOutcome {
    /// What it was.
    pub kind: TruthKind,
    /// Seconds from the measured moment (landing, standing) to the alarm; negative: before
    /// it (a bed exit's lead time is its negation). `None`: missed.
    pub alarm_after_s: Option<f64>,
}

/// The result of one scenario.
#[derive(Debug, Clone, Serialize)]
pub struct ScenarioResult {
    /// Its name.
    pub name: String,
    /// Its family.
    pub family: &'static str,
    /// Units.
    pub units: usize,
    /// People.
    pub people: usize,
    /// Simulated seconds with people (after the empty room).
    pub seconds: f64,
    /// Frames per second each unit processed.
    pub unit_hz: f64,
    /// Tracking.
    pub mot: MotSummary,
    /// Seconds people were in view (objects × sample interval).
    pub person_seconds: f64,
    /// Confirmed track ids that were a false positive in most of their samples.
    pub false_tracks: u64,
    /// Fused error where two or more units see the person.
    pub fused: ErrorSum,
    /// The best single view's error for the same people and moments.
    pub best_single: ErrorSum,
    /// Every true event and how it was met.
    pub events: Vec<EventOutcome>,
    /// Fall and bed-exit alarms that met no true event.
    pub false_alarms: Vec<FalseAlarm>,
    /// Every unit's joints against the truth, where kept ([`Scorer::keeping_view_joints`]).
    #[serde(skip)]
    pub view_joints: Vec<ViewJoint>,
}

/// An alarm that met no true event.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct FalseAlarm {
    /// `fall`, `bed_exit`.
    pub kind: &'static str,
    /// Seconds into the scenario's timeline.
    pub at_s: f64,
    /// The host's own explanation (the event's numbers).
    pub detail: String,
}

/// Scores one run.
pub struct Scorer {
    mot: MotAccumulator,
    person_samples: u64,
    /// Per track: samples as a false positive, samples confirmed.
    track_samples: BTreeMap<u64, (u64, u64)>,
    /// Per person: fused error where 2+ units see them.
    fused: BTreeMap<usize, ErrorSum>,
    /// Per (person, unit): that unit's error where 2+ units see the person.
    single: BTreeMap<(usize, u16), ErrorSum>,
    /// Fall and bed-exit events, with their host time.
    alarms: Vec<(i64, Event)>,
    /// `WARD_EVAL_DEBUG` set: print every fused sample's errors (stderr).
    debug: bool,
    /// Every unit's joints against the truth, when asked for.
    view_joints: Option<Vec<ViewJoint>>,
}

impl Default for Scorer {
    fn default() -> Self {
        Self::new()
    }
}

fn torso_floor(joints: &[[f64; 3]; protocol::JOINT_COUNT]) -> [f64; 2] {
    let t = joints[protocol::Joint::Torso.index()];
    [t[0], t[1]]
}

fn floor_distance(a: [f64; 2], b: [f64; 2]) -> f64 {
    (a[0] - b[0]).hypot(a[1] - b[1])
}

impl Scorer {
    /// A scorer with nothing seen.
    pub fn new() -> Self {
        Scorer {
            mot: MotAccumulator::new(),
            person_samples: 0,
            track_samples: BTreeMap::new(),
            fused: BTreeMap::new(),
            single: BTreeMap::new(),
            alarms: Vec::new(),
            debug: std::env::var_os("WARD_EVAL_DEBUG").is_some(),
            view_joints: None,
        }
    }

    /// A scorer that also keeps every unit's joints against the truth
    /// ([`ScenarioResult::view_joints`]).
    pub fn keeping_view_joints() -> Self {
        Scorer {
            view_joints: Some(Vec::new()),
            ..Self::new()
        }
    }

    /// The result, with the run's timeline (`host_us` of timeline second 0) and scenario.
    pub fn finish(
        self,
        scenario: &Scenario,
        timeline_zero_us: i64,
        units: usize,
        unit_hz: f64,
    ) -> ScenarioResult {
        let to_timeline = |us: i64| (us - timeline_zero_us) as f64 * 1e-6;
        // Alarms meet true events in order of time.
        let mut used = vec![false; self.alarms.len()];
        let mut events = Vec::new();
        for t in &scenario.truth {
            let (kind, window) = match t.kind {
                TruthKind::Fall => ("fall", FALL_WINDOW_S),
                TruthKind::BedExit => ("bed_exit", BED_EXIT_WINDOW_S),
            };
            let hit = self.alarms.iter().enumerate().find(|(k, (us, e))| {
                let at = to_timeline(*us);
                let zone = t.bed.map(crate::sim::ward_site::bed_zone_name);
                !used[*k]
                    && e.kind.name() == kind
                    && (zone.is_none() || e.zone == zone)
                    && at >= t.begins_s
                    && at <= t.at_s + window
            });
            let alarm_after_s = hit.map(|(k, (us, _))| {
                used[k] = true;
                to_timeline(*us) - t.at_s
            });
            events.push(EventOutcome {
                kind: t.kind,
                alarm_after_s,
            });
        }
        let false_alarms = self
            .alarms
            .iter()
            .zip(&used)
            .filter(|(_, u)| !**u)
            .map(|((us, e), _)| FalseAlarm {
                kind: e.kind.name(),
                at_s: to_timeline(*us),
                detail: format!("{:?}", e.kind),
            })
            .collect();
        let mut best_single = ErrorSum::default();
        let mut fused = ErrorSum::default();
        for (actor, f) in &self.fused {
            // The best unit for this person: the lowest mean over the same stretch.
            let best = self
                .single
                .range((*actor, 0)..=(*actor, u16::MAX))
                .filter_map(|(_, e)| e.mean().map(|m| (m, e.n)))
                .min_by(|a, b| a.0.total_cmp(&b.0));
            if let Some((m, _)) = best {
                // Weighted like the fused samples, so the two means cover the same moments.
                fused.sum_m += f.sum_m;
                fused.n += f.n;
                best_single.sum_m += m * f.n as f64;
                best_single.n += f.n;
            }
        }
        ScenarioResult {
            name: scenario.name.clone(),
            family: scenario.family.name(),
            units,
            people: scenario.world.actors.len(),
            seconds: scenario.duration_s,
            unit_hz,
            mot: self.mot.summary(),
            person_seconds: self.person_samples as f64 * SAMPLE_US as f64 * 1e-6,
            false_tracks: self
                .track_samples
                .values()
                .filter(|(fp, n)| 2 * fp > *n)
                .count() as u64,
            fused,
            best_single,
            events,
            false_alarms,
            view_joints: self.view_joints.unwrap_or_default(),
        }
    }
}

impl WardObserver for Scorer {
    fn sample_every_us(&self) -> Option<u64> {
        Some(SAMPLE_US)
    }

    fn sample(&mut self, s: &Sample<'_>) {
        let visible = |p: &&TruthPerson| p.torso_seen || !p.seen_by.is_empty();
        let seen: Vec<&TruthPerson> = s.truth.iter().filter(visible).collect();
        let unseen: Vec<[f64; 2]> = s
            .truth
            .iter()
            .filter(|p| !visible(p))
            .map(|p| torso_floor(&p.joints))
            .collect();
        let objects: Vec<(u64, [f64; 2])> = seen
            .iter()
            .map(|p| (p.actor as u64, torso_floor(&p.joints)))
            .collect();
        let confirmed: Vec<_> = s
            .tracks
            .iter()
            .filter(|t| t.state == TrackState::Confirmed)
            .collect();
        let mut hypotheses = Vec::new();
        for t in &confirmed {
            let dt = (s.host_us - t.time_us) as f64 * 1e-6;
            let f = t.floor_position();
            let at = [f[0] + t.velocity[0] * dt, f[1] + t.velocity[1] * dt];
            let near_object = objects
                .iter()
                .any(|(_, o)| floor_distance(*o, at) < MATCH_M);
            let near_unseen = unseen.iter().any(|u| floor_distance(*u, at) < DONT_CARE_M);
            if near_unseen && !near_object {
                continue;
            }
            hypotheses.push((t.id, at));
        }
        self.person_samples += objects.len() as u64;
        self.mot
            .update(&MotFrame::from_positions(&objects, &hypotheses, MATCH_M));
        let pairs = self.mot.last_pairs().to_vec();
        for (id, _) in &hypotheses {
            let e = self.track_samples.entry(*id).or_default();
            e.1 += 1;
            if !pairs.iter().any(|(_, h)| h == id) {
                e.0 += 1;
            }
        }
        // Fused error of people two or more units see, against the truth at the track's time.
        for (object, hyp) in pairs {
            let actor = object as usize;
            let Some(person) = seen.iter().find(|p| p.actor == actor) else {
                continue;
            };
            if person.seen_by.len() < 2 {
                continue;
            }
            let Some(track) = confirmed.iter().find(|t| t.id == hyp) else {
                continue;
            };
            let then = (s.truth_at)(track.time_us);
            if let Some(truth) = then.iter().find(|p| p.actor == actor) {
                let e = mpjpe(&track.joints, &truth.joints);
                if self.debug {
                    let d = |j: usize| {
                        let (a, b) = (track.joints[j], truth.joints[j]);
                        ((a[0] - b[0]).powi(2) + (a[1] - b[1]).powi(2) + (a[2] - b[2]).powi(2))
                            .sqrt()
                    };
                    eprintln!(
                        "fused t={:.2} actor={actor} {:?} track={} units={:?} age={:.0}ms mpjpe={:.1}cm (sides exchanged {:.1}cm) joints(cm)={:?}",
                        s.host_us as f64 * 1e-6,
                        truth.action,
                        track.id,
                        track.units,
                        (s.host_us - track.time_us) as f64 * 1e-3,
                        e * 100.0,
                        mpjpe(&views::swap_sides(&track.joints), &truth.joints) * 100.0,
                        (0..protocol::JOINT_COUNT).map(|j| (d(j) * 100.0).round() as i32).collect::<Vec<_>>()
                    );
                }
                self.fused.entry(actor).or_default().add(e);
            }
        }
    }

    fn view(&mut self, v: &ViewSample<'_>) {
        if let Some(rows) = &mut self.view_joints {
            let to_camera = v.camera_to_host.inverse();
            for p in v.truth.iter().filter(|p| p.seen_by.contains(&v.unit)) {
                let torso = torso_floor(&p.joints);
                let nearest = v
                    .seen
                    .iter()
                    .zip(v.reported)
                    .map(|(sk, r)| (floor_distance(torso_floor(sk), torso), sk, r))
                    .min_by(|a, b| a.0.total_cmp(&b.0));
                if let Some((d, sk, r)) = nearest {
                    if d < MATCH_M {
                        rows.extend(views::rows(v.unit.0, p, sk, r, &to_camera));
                    }
                }
            }
        }
        for p in v
            .truth
            .iter()
            .filter(|p| p.seen_by.len() >= 2 && p.seen_by.contains(&v.unit))
        {
            let torso = torso_floor(&p.joints);
            let nearest = v
                .seen
                .iter()
                .map(|sk| (floor_distance(torso_floor(sk), torso), sk))
                .min_by(|a, b| a.0.total_cmp(&b.0));
            if let Some((d, sk)) = nearest {
                if d < MATCH_M {
                    let e = mpjpe(sk, &p.joints);
                    if self.debug {
                        eprintln!(
                            "view  t={:.2} actor={} {:?} unit={} mpjpe={:.1}cm (sides exchanged {:.1}cm)",
                            v.capture_us as f64 * 1e-6,
                            p.actor,
                            p.action,
                            v.unit.0,
                            e * 100.0,
                            mpjpe(&views::swap_sides(sk), &p.joints) * 100.0
                        );
                    }
                    self.single.entry((p.actor, v.unit.0)).or_default().add(e);
                }
            }
        }
    }

    fn event(&mut self, e: &Event, host_us: i64) {
        if self.debug {
            eprintln!(
                "event t={:.2} track={:?} {:?}",
                host_us as f64 * 1e-6,
                e.track,
                e.kind
            );
        }
        if matches!(e.kind, EventKind::Fall { .. } | EventKind::BedExit { .. }) {
            self.alarms.push((host_us, e.clone()));
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::ward_eval::scenario::Family;
    use host::events::BedStage;
    use host::site::BedExitLevel;

    fn event(id: u64, kind: EventKind) -> Event {
        Event {
            id,
            time_us: 0,
            track: Some(1),
            unit: None,
            zone: None,
            kind,
            evidence: Vec::new(),
        }
    }

    fn fall() -> EventKind {
        EventKind::Fall {
            impact_us: 0,
            drop_m: 1.2,
            peak_speed_m_s: 3.0,
            head_m: 0.2,
            position: [1.0, 1.0],
        }
    }

    #[test]
    fn alarms_meet_true_events_within_their_windows_and_the_rest_are_false() {
        let s = Scenario::generate(Family::FallWalking, 9).unwrap();
        let landed = s.truth[0].at_s;
        let zero_us = 3_500_000;
        let at = |secs: f64| zero_us + (secs * 1e6) as i64;
        let mut scorer = Scorer::new();
        // Not an alarm.
        scorer.event(
            &event(
                1,
                EventKind::FallCleared {
                    fall_event: 0,
                    down_s: 1.0,
                },
            ),
            at(1.0),
        );
        scorer.event(&event(2, fall()), at(landed + 0.5));
        // A second alarm for the same fall, and one long after it: both false.
        scorer.event(&event(3, fall()), at(landed + 1.0));
        scorer.event(&event(4, fall()), at(landed + FALL_WINDOW_S + 1.0));
        // A bed exit where nobody got out of bed.
        scorer.event(
            &event(
                5,
                EventKind::BedExit {
                    level: BedExitLevel::Rising,
                    stage: BedStage::Rising,
                    stages: Vec::new(),
                },
            ),
            at(2.0),
        );
        let r = scorer.finish(&s, zero_us, 2, 10.0);
        assert_eq!(r.events.len(), 1);
        let after = r.events[0].alarm_after_s.unwrap();
        assert!((after - 0.5).abs() < 1e-6, "{after}");
        let kinds: Vec<_> = r.false_alarms.iter().map(|a| a.kind).collect();
        assert_eq!(kinds, ["fall", "fall", "bed_exit"]);
        // Nothing sampled: no tracking figures, no fused error.
        assert_eq!(r.mot.objects, 0);
        assert_eq!(r.fused.mean(), None);
    }

    #[test]
    fn a_missed_fall_is_a_miss() {
        let s = Scenario::generate(Family::FallSlowCollapse, 2).unwrap();
        let mut scorer = Scorer::new();
        // Raised before the person began to fall: not this fall.
        let early = 3_500_000 + ((s.truth[0].begins_s - 0.5) * 1e6) as i64;
        scorer.event(&event(1, fall()), early);
        let r = scorer.finish(&s, 3_500_000, 1, 10.0);
        assert_eq!(r.events[0].alarm_after_s, None);
        assert_eq!(r.false_alarms.len(), 1);
    }
}
