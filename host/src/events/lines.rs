//! Count lines: a zone's `count_line` (two floor points A, B) counts people crossing it, with
//! direction. Seen from above along A -> B, crossing from the left side to the right side is
//! `in`, the other way `out` (in the example site the door's line runs along the wall, so
//! walking into the room is `in`).
//!
//! A person's side only counts once they are `events.line_hysteresis_m` clear of the line, so
//! standing on it and swaying counts nothing; a crossing counts when the settled side changes
//! and the path between the two settled positions passes through the segment A-B itself
//! (walking round the end of a line is not a crossing).

use std::collections::BTreeMap;

use super::{Direction, EventKind, History, Sink};
use crate::fusion::{TrackId, TrackSnapshot};
use crate::site::Site;

#[derive(Debug, Clone, Copy, PartialEq, Eq, serde::Serialize, serde::Deserialize)]
enum Side {
    Left,
    Right,
}

#[derive(Debug, Clone, Copy, serde::Serialize, serde::Deserialize, PartialEq)]
struct Settled {
    side: Side,
    /// The last position on that side, clear of the line, and when.
    at: [f64; 2],
    t_us: i64,
    /// Signed distance there, m.
    dist: f64,
}

#[derive(Debug)]
struct Line {
    zone: String,
    a: [f64; 2],
    b: [f64; 2],
    count_in: u64,
    count_out: u64,
    people: BTreeMap<TrackId, Settled>,
}

impl Line {
    fn len(&self) -> f64 {
        (self.b[0] - self.a[0]).hypot(self.b[1] - self.a[1])
    }

    /// Signed distance of `p` from the line, positive on the left.
    fn signed(&self, p: [f64; 2]) -> f64 {
        let d = [self.b[0] - self.a[0], self.b[1] - self.a[1]];
        (d[0] * (p[1] - self.a[1]) - d[1] * (p[0] - self.a[0])) / self.len()
    }

    /// Position along A -> B of the projection of `p`, 0 at A and 1 at B.
    fn along(&self, p: [f64; 2]) -> f64 {
        let d = [self.b[0] - self.a[0], self.b[1] - self.a[1]];
        ((p[0] - self.a[0]) * d[0] + (p[1] - self.a[1]) * d[1]) / (d[0] * d[0] + d[1] * d[1])
    }
}

/// Each count line's counts and who is on which side, by zone name.
#[derive(Debug, Clone, PartialEq, serde::Serialize, serde::Deserialize)]
pub struct LinesState(Vec<(String, u64, u64, BTreeMap<TrackId, Settled>)>);

/// The count lines of a site.
#[derive(Debug)]
pub struct Lines {
    lines: Vec<Line>,
    hysteresis_m: f64,
}

/// Evidence of a crossing reaches this far back, us.
const EVIDENCE_US: i64 = 2_000_000;

impl Lines {
    /// Every zone's count line.
    pub fn new(site: &Site) -> Self {
        Lines {
            lines: site
                .zones
                .iter()
                .filter_map(|z| {
                    z.rules.count_line.map(|[a, b]| Line {
                        zone: z.name.clone(),
                        a,
                        b,
                        count_in: 0,
                        count_out: 0,
                        people: BTreeMap::new(),
                    })
                })
                .collect(),
            hysteresis_m: site.events.line_hysteresis_m,
        }
    }

    /// Takes `site`'s count lines (a reloaded site file); a line that keeps its zone's name
    /// keeps its counts and which side everyone is on.
    pub fn reload(&mut self, site: &Site) {
        let mut fresh = Lines::new(site);
        for l in &mut fresh.lines {
            if let Some(pos) = self.lines.iter().position(|o| o.zone == l.zone) {
                let old = self.lines.swap_remove(pos);
                l.count_in = old.count_in;
                l.count_out = old.count_out;
                if (old.a, old.b) == (l.a, l.b) {
                    l.people = old.people;
                }
            }
        }
        *self = fresh;
    }

    /// What to save.
    pub fn state(&self) -> LinesState {
        LinesState(
            self.lines
                .iter()
                .map(|l| (l.zone.clone(), l.count_in, l.count_out, l.people.clone()))
                .collect(),
        )
    }

    /// Resumes from `state`, line by zone name.
    pub fn restore(&mut self, state: LinesState) {
        for (zone, count_in, count_out, people) in state.0 {
            if let Some(l) = self.lines.iter_mut().find(|l| l.zone == zone) {
                l.count_in = count_in;
                l.count_out = count_out;
                l.people = people;
            }
        }
    }

    /// Takes one confirmed track update.
    pub fn observe(&mut self, t: &TrackSnapshot, h: &History, sink: &mut Sink) {
        let p = t.floor_position();
        let now = t.time_us;
        for line in &mut self.lines {
            let dist = line.signed(p);
            if dist.abs() < self.hysteresis_m {
                continue;
            }
            let side = if dist > 0.0 { Side::Left } else { Side::Right };
            let here = Settled {
                side,
                at: p,
                t_us: now,
                dist,
            };
            let Some(prev) = line.people.insert(t.id, here) else {
                continue;
            };
            if prev.side == side {
                continue;
            }
            // Where the straight path between the two settled positions meets the line.
            let f = prev.dist / (prev.dist - dist);
            let q = [
                prev.at[0] + f * (p[0] - prev.at[0]),
                prev.at[1] + f * (p[1] - prev.at[1]),
            ];
            let u = line.along(q);
            // A little slack at the ends: the line ends at a wall or door frame and a person
            // brushing past the end still went through.
            let slack = self.hysteresis_m / line.len();
            if !(-slack..=1.0 + slack).contains(&u) {
                continue;
            }
            let direction = if prev.side == Side::Left {
                line.count_in += 1;
                Direction::In
            } else {
                line.count_out += 1;
                Direction::Out
            };
            let crossed_us = prev.t_us + ((now - prev.t_us) as f64 * f).round() as i64;
            sink.emit(
                now,
                t.id,
                Some(&line.zone),
                EventKind::LineCrossed {
                    direction,
                    crossed_us,
                    point: q,
                    count_in: line.count_in,
                    count_out: line.count_out,
                },
                h.evidence(now - EVIDENCE_US),
            );
        }
    }

    /// A track has ended.
    pub fn forget(&mut self, id: TrackId) {
        for l in &mut self.lines {
            l.people.remove(&id);
        }
    }

    /// (zone, in, out) per line.
    pub fn counts(&self) -> Vec<(String, u64, u64)> {
        self.lines
            .iter()
            .map(|l| (l.zone.clone(), l.count_in, l.count_out))
            .collect()
    }
}
