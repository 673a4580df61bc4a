//! The scenario families of the suite, each randomized by its seed and deterministic for it:
//! a world (the ward's room, bed and chair; 1-4 ceiling units, overlapping or not; people
//! with their timelines) and the events that truly happen in it (falls, bed exits) with their
//! times, so the alarms can be scored.
//!
//! Every family is built from the synthetic world's actions (`world::pose::Action`) and its
//! blending between them: a fall while walking is the world's `Falling` motion; a slow
//! collapse is standing, crouching, then lying on the floor; a slide off a chair is sitting,
//! then lying beside it. Look-alikes (sitting down, lying on the bed, crouching, bending, a
//! patient sitting on the bed's edge and staying) have no true event: any alarm in them is
//! false.

use std::f32::consts::PI;

use anyhow::{Context, Result};
use nalgebra::{Isometry3, Point3, Translation3, Vector3};
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;
use serde::Serialize;

use crate::world::body::{joint, Body, BodyShape, ShapeRanges};
use crate::world::camera::{top_rig, Intrinsics};
use crate::world::look::Look;
use crate::world::pose::{Action, Motion, MotionParams};
use crate::world::scene::{cabinet, Room};
use crate::world::surface::Primitive;
use crate::world::ward::{Doing, ScriptedActor, Stretch, Ward, BLEND_S, WALK_SPEED};

/// A family of scenarios. Its discriminant seeds its scenarios, so each is fixed: a new family
/// changes no other's scenarios.
#[derive(Debug, Clone, Copy, PartialEq, Eq, PartialOrd, Ord, Serialize)]
#[serde(rename_all = "kebab-case")]
pub enum Family {
    /// The patient lies in bed, sits up, gets out, walks, comes back and lies down; a member
    /// of staff may visit. The bed alarms at `rising`.
    BedExit = 0,
    /// The patient sits up on the bed's edge and stays there; the bed alarms only at
    /// `out-of-bed`.
    BedEdgeStays = 1,
    /// A two-bed ward: one patient gets out of bed and stands about beside it or towards the
    /// other bed while the other lies still; staff may tend the one who stays. Only the
    /// bed left alarms.
    TwoBedWard = 15,
    /// Someone walks in and falls while walking (the world's fall, any heading).
    FallWalking = 2,
    /// Someone stands, crouches and collapses slowly to the floor.
    FallSlowCollapse = 3,
    /// Someone sits on the chair and slides off it to the floor.
    FallFromChair = 4,
    /// Someone walks in and falls backwards, landing on the back.
    FallBackward = 10,
    /// Someone walks in and falls sideways, landing on the side.
    FallSideways = 11,
    /// The patient sits up on the bed's edge and slides off it to the floor: a fall, and a
    /// bed exit (measured from the landing).
    FallFromBed = 12,
    /// The bathroom door in the room's far corner: the patient gets out of bed, walks to
    /// the bathroom and in (out of every view), and comes out again; half the time slips
    /// and falls just outside the door, in the corner at the views' edge.
    BathroomDoor = 16,
    /// Look-alikes: sitting down fast on the chair, crouching, bending over, lying down on
    /// the bed; nobody falls.
    LookAlikes = 5,
    /// Look-alikes on the floor: kneeling, and lying down on an exercise mat the site marks
    /// (kneel, sit, lie on the back, get up again); nobody falls.
    LookAlikesFloor = 13,
    /// People at a bedside cabinet that hides their legs from a unit's slanted view: standing
    /// and reaching at it, walking round it, and half the time a fall beside it.
    BehindFurniture = 14,
    /// 5-10 people crossing the ward's room from wall to wall.
    Crossing = 6,
    /// A shop aisle (10 m x 2.6 m, shelving along both long walls, 2-4 units in a row above
    /// it): 5-10 people walk its length both ways at staggered times, passing each other;
    /// some stop to take something off a shelf (reaching, reaching up, bending, crouching).
    Aisle = 17,
    /// A group of 3-4 standing close together, then leaving.
    Group = 7,
    /// One person directly under a unit, then at the edges of the views (partly out of view).
    UnderAndEdges = 8,
    /// Minutes of ordinary ward life with no true event, for the false-alarm rate: the
    /// patient in bed, staff tending, visitors sitting, people passing ([`Scenario::quiet`];
    /// not one of [`Family::ALL`]).
    Quiet = 9,
}

impl Family {
    /// All families, in suite order.
    pub const ALL: [Family; 17] = [
        Family::BedExit,
        Family::BedEdgeStays,
        Family::TwoBedWard,
        Family::FallWalking,
        Family::FallSlowCollapse,
        Family::FallFromChair,
        Family::FallBackward,
        Family::FallSideways,
        Family::FallFromBed,
        Family::BathroomDoor,
        Family::LookAlikes,
        Family::LookAlikesFloor,
        Family::BehindFurniture,
        Family::Crossing,
        Family::Aisle,
        Family::Group,
        Family::UnderAndEdges,
    ];

    /// Its name in tables and JSON.
    pub fn name(self) -> &'static str {
        match self {
            Family::BedExit => "bed-exit",
            Family::BedEdgeStays => "bed-edge-stays",
            Family::TwoBedWard => "two-bed-ward",
            Family::FallWalking => "fall-walking",
            Family::FallSlowCollapse => "fall-slow-collapse",
            Family::FallFromChair => "fall-from-chair",
            Family::FallBackward => "fall-backward",
            Family::FallSideways => "fall-sideways",
            Family::FallFromBed => "fall-from-bed",
            Family::BathroomDoor => "bathroom-door",
            Family::LookAlikes => "look-alikes",
            Family::LookAlikesFloor => "look-alikes-floor",
            Family::BehindFurniture => "behind-furniture",
            Family::Crossing => "crossing",
            Family::Aisle => "aisle",
            Family::Group => "group",
            Family::UnderAndEdges => "under-and-edges",
            Family::Quiet => "quiet",
        }
    }
}

/// What truly happens, for the alarms.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize)]
#[serde(rename_all = "kebab-case")]
pub enum TruthKind {
    /// A fall.
    Fall,
    /// Getting out of bed.
    BedExit,
}

/// A true event, on the scenario's timeline (seconds since the people appear).
#[derive(Debug, Clone, Copy, PartialEq, Serialize)]
pub struct TruthEvent {
    /// What.
    pub kind: TruthKind,
    /// Who (actor index).
    pub actor: usize,
    /// When it begins: a fall's first movement, a patient's sitting up.
    pub begins_s: f64,
    /// The moment it is measured from: a fall's landing on the floor, a patient standing up.
    pub at_s: f64,
    /// The bed a bed exit leaves (an index into the ward's beds; its alarm must name that
    /// bed's zone, [`crate::sim::ward_site::bed_zone_name`]).
    #[serde(skip_serializing_if = "Option::is_none")]
    pub bed: Option<usize>,
}

/// One scenario.
#[derive(Debug, Clone)]
pub struct Scenario {
    /// `family-seed`.
    pub name: String,
    /// Its family.
    pub family: Family,
    /// Its seed.
    pub seed: u64,
    /// Room, furniture, units and people.
    pub world: Ward,
    /// Seconds of timeline with people.
    pub duration_s: f64,
    /// What truly happens.
    pub truth: Vec<TruthEvent>,
    /// The bed zone's alarm level (`rising`, `out-of-bed`).
    pub bed_exit_level: &'static str,
}

/// Floor point (world x, z).
fn fp(x: f32, z: f32) -> Point3<f32> {
    Point3::new(x, 0.0, z)
}

fn hold(action: Action, anchor: Point3<f32>, heading: f32) -> Doing {
    Doing::Hold {
        action,
        anchor,
        heading,
    }
}

/// `action` with `variant` (which way a person lies) and `side` (which side leads).
fn perform(action: Action, variant: f32, side: usize, anchor: Point3<f32>, heading: f32) -> Doing {
    Doing::Perform {
        motion: Motion {
            action,
            params: MotionParams {
                variant,
                side,
                ..MotionParams::default()
            },
        },
        anchor,
        heading,
    }
}

/// [`Action::LieFloor`]'s variant of lying on the back.
const ON_THE_BACK: f32 = 0.85;
/// ... and of lying on the side.
const ON_THE_SIDE: f32 = 0.55;

/// A timeline under construction: stretches appended one after the other.
struct Timeline {
    stretches: Vec<Stretch>,
    t: f32,
    period: f32,
}

impl Timeline {
    /// Absent until `t`, on the demo ward's period.
    fn absent_until(t: f32) -> Self {
        Self::absent_until_in(t, Ward::PERIOD_S)
    }

    /// Absent until `t`, on a timeline of `period` seconds.
    fn absent_until_in(t: f32, period: f32) -> Self {
        let mut tl = Timeline {
            stretches: Vec::new(),
            t: 0.0,
            period,
        };
        if t > 0.0 {
            tl.push(t, Doing::Absent);
        }
        tl
    }

    fn push(&mut self, len: f32, doing: Doing) -> &mut Self {
        let start = self.t;
        self.t += len.max(0.05);
        self.stretches.push(Stretch {
            start,
            end: self.t,
            doing,
        });
        self
    }

    fn walk(&mut self, from: Point3<f32>, to: Point3<f32>) -> &mut Self {
        let len = (to - from).norm() / WALK_SPEED;
        self.push(len, Doing::Walk { from, to })
    }

    /// Walks from `from` to `to` round the ward's beds ([`round_the_beds`]).
    fn walk_round(&mut self, w: &Ward, from: Point3<f32>, to: Point3<f32>) -> &mut Self {
        let mut at = from;
        for p in round_the_beds(w, from, to) {
            self.walk(at, p);
            at = p;
        }
        self
    }

    /// Walks from `from` to the ward's chair, sits on it for `secs` and stands up beside it.
    fn sit_on_chair(&mut self, from: Point3<f32>, secs: f32) -> &mut Self {
        let (chair, by) = (fp(CHAIR[0], CHAIR[1]), fp(BY_CHAIR[0], BY_CHAIR[1]));
        self.walk(from, by)
            .push(secs, hold(Action::SitChair, chair, CHAIR_HEADING))
            .push(1.0, hold(Action::Standing, by, CHAIR_HEADING))
    }

    /// Sits up on the bed's edge at `edge` (anchor, heading) for `sitting` s, stands, walks to
    /// `beside`, stands there 2-5 s facing the bed, comes back and sits on the edge for 3 s.
    fn out_of_bed_and_back(
        &mut self,
        rng: &mut ChaCha8Rng,
        sitting: f32,
        edge: (Point3<f32>, f32),
        beside: Point3<f32>,
    ) -> &mut Self {
        let (at, heading) = edge;
        self.push(sitting, hold(Action::SitBedEdge, at, heading))
            .push(2.0, hold(Action::Standing, at, heading))
            .walk(at, beside)
            .push(
                rng.random_range(2.0..5.0),
                hold(Action::Standing, beside, facing(beside, at)),
            )
            .walk(beside, at)
            .push(3.0, hold(Action::SitBedEdge, at, heading))
    }

    /// Absent from now to the end of the ward's period.
    fn gone(&mut self) -> Vec<Stretch> {
        self.finish(Doing::Absent)
    }

    /// `last` from now to the end of the ward's period.
    fn finish(&mut self, last: Doing) -> Vec<Stretch> {
        if self.t < self.period {
            let len = self.period - self.t;
            self.push(len, last);
        }
        std::mem::take(&mut self.stretches)
    }
}

/// Heading that faces from `a` to `b` (0 faces world +z).
fn facing(a: Point3<f32>, b: Point3<f32>) -> f32 {
    (b.x - a.x).atan2(b.z - a.z)
}

/// The bed's places in the standard ward: lying (anchor, heading), sitting on its edge.
struct BedPlaces {
    lie: (Point3<f32>, f32),
    edge: (Point3<f32>, f32),
    mattress: f32,
    body: Body,
}

fn bed_places(base: &Ward) -> Result<BedPlaces> {
    let patient = base.actors.first().context("the ward has a patient")?;
    let find = |want: Action| {
        patient.stretches.iter().find_map(|s| match s.doing {
            Doing::Hold {
                action,
                anchor,
                heading,
            } if action == want => Some((anchor, heading)),
            _ => None,
        })
    };
    Ok(BedPlaces {
        lie: find(Action::LieBed).context("the patient lies in bed")?,
        edge: find(Action::SitBedEdge).context("the patient sits on the bed's edge")?,
        mattress: patient.bed_height,
        body: patient.body,
    })
}

/// A random adult.
fn random_body(rng: &mut ChaCha8Rng) -> Result<Body> {
    let shape = BodyShape::random(rng, &ShapeRanges::adults());
    Ok(Body {
        look: Look::random(rng),
        ..Body::new(shape)?
    })
}

fn actor(
    name: &'static str,
    body: Body,
    bed_height: f32,
    stretches: Vec<Stretch>,
) -> ScriptedActor {
    ScriptedActor {
        name,
        body,
        bed_height,
        stretches,
    }
}

/// Where people come in: the ward's door.
const DOOR: [f32; 2] = [0.5, 0.6];
/// The ward's chair (floor point), the heading of someone sitting on it, and where they stand
/// beside it.
const CHAIR: [f32; 2] = [1.2, 1.5];
const CHAIR_HEADING: f32 = PI * 0.5;
const BY_CHAIR: [f32; 2] = [1.6, 1.5];

/// A floor point inside the room, `margin` from the walls.
fn in_room(rng: &mut ChaCha8Rng, w: &Ward, margin: f32) -> Point3<f32> {
    let (a, b) = (w.room.min, w.room.max);
    fp(
        rng.random_range(a.x + margin..b.x - margin),
        rng.random_range(a.z + margin..b.z - margin),
    )
}

/// Every bed's outline as `[min x, max x, min z, max z]`, grown by `m` on every side.
fn bed_boxes(w: &Ward, m: f32) -> Vec<[f32; 4]> {
    w.beds
        .iter()
        .map(|outline| {
            let b = outline
                .iter()
                .fold([f32::MAX, f32::MIN, f32::MAX, f32::MIN], |b, c| {
                    [
                        b[0].min(c[0]),
                        b[1].max(c[0]),
                        b[2].min(c[1]),
                        b[3].max(c[1]),
                    ]
                });
            [b[0] - m, b[1] + m, b[2] - m, b[3] + m]
        })
        .collect()
}

/// Whether the floor segment `a`-`b` passes through box `r` (`[min x, max x, min z, max z]`).
fn crosses(a: Point3<f32>, b: Point3<f32>, r: [f32; 4]) -> bool {
    // Clip the segment against the box's slabs (Liang-Barsky).
    let (mut t0, mut t1) = (0.0f32, 1.0f32);
    for (p, d, lo, hi) in [(a.x, b.x - a.x, r[0], r[1]), (a.z, b.z - a.z, r[2], r[3])] {
        if d.abs() < 1e-6 {
            if p < lo || p > hi {
                return false;
            }
            continue;
        }
        let (u, v) = ((lo - p) / d, (hi - p) / d);
        t0 = t0.max(u.min(v));
        t1 = t1.min(u.max(v));
        if t0 > t1 {
            return false;
        }
    }
    true
}

/// The way from `from` to `to` that walks round every bed, not through it (nor through the
/// patient in it): the points to walk to in turn, `to` last. A straight line that would cross
/// a bed goes by the corners of the bed's outline grown by 0.45 m, the shorter way round.
fn round_the_beds(w: &Ward, from: Point3<f32>, to: Point3<f32>) -> Vec<Point3<f32>> {
    const CLEAR_M: f32 = 0.45;
    for r in bed_boxes(w, CLEAR_M) {
        let inner = shrunk(r);
        if !crosses(from, to, inner) {
            continue;
        }
        let corners = [
            fp(r[0], r[2]),
            fp(r[1], r[2]),
            fp(r[1], r[3]),
            fp(r[0], r[3]),
        ];
        let clear = |a: Point3<f32>, b: Point3<f32>| !crosses(a, b, inner);
        let mut best: Option<(f32, Vec<Point3<f32>>)> = None;
        let mut consider = |way: Vec<Point3<f32>>| {
            let mut at = from;
            let mut len = 0.0;
            for p in way.iter().chain(std::iter::once(&to)) {
                if !clear(at, *p) {
                    return;
                }
                len += (p - at).norm();
                at = *p;
            }
            if best.as_ref().is_none_or(|(l, _)| len < *l) {
                best = Some((len, way));
            }
        };
        for i in 0..4 {
            consider(vec![corners[i]]);
            for j in [(i + 1) % 4, (i + 3) % 4] {
                consider(vec![corners[i], corners[j]]);
            }
        }
        if let Some((_, mut way)) = best {
            way.push(to);
            return way;
        }
    }
    vec![to]
}

/// A grown bed box less a hair, so a way along its edge or by its corner does not count as
/// crossing it.
fn shrunk(r: [f32; 4]) -> [f32; 4] {
    let e = 0.01;
    [r[0] + e, r[1] - e, r[2] + e, r[3] - e]
}

/// A floor point in the open part of the ward, clear of the bed and the chair.
fn open_floor(rng: &mut ChaCha8Rng, w: &Ward) -> Point3<f32> {
    open_floor_within(rng, w, 0.7, 0.0)
}

/// [`open_floor`] at least `margin` from the walls and `room` further from the bed and the
/// chair (space for a cabinet, or a person lying down).
fn open_floor_within(rng: &mut ChaCha8Rng, w: &Ward, margin: f32, room: f32) -> Point3<f32> {
    for _ in 0..100 {
        let p = in_room(rng, w, margin);
        if clear_of_bed_and_chair(w, p, room) {
            return p;
        }
    }
    fp(4.6, 1.8)
}

/// Whether floor point `p` is 0.6 m + `room` from every bed and 0.9 m + `room` from the
/// chair.
fn clear_of_bed_and_chair(w: &Ward, p: Point3<f32>, room: f32) -> bool {
    let in_bed = bed_boxes(w, 0.6 + room)
        .iter()
        .any(|b| p.x > b[0] && p.x < b[1] && p.z > b[2] && p.z < b[3]);
    let by_chair = (p.x - CHAIR[0]).hypot(p.z - CHAIR[1]) < 0.9 + room;
    !in_bed && !by_chair
}

/// The units of a scenario: a subset of the ward's three, or four on a grid, with a small
/// random tilt and turn each.
fn units(rng: &mut ChaCha8Rng, count: usize) -> Result<Vec<Isometry3<f32>>> {
    // A unit 2.9 m up sees about 2.0 m x 1.5 m at a standing person's waist: units 1.4 m
    // apart see one person together, 2.7 m apart hand them over.
    let overlap = rng.random_bool(0.5);
    let spots: &[(f32, f32)] = match (count, overlap) {
        (1, _) => &[(3.3, 2.6)],
        (2, true) => &[(2.6, 2.4), (4.0, 2.4)],
        (2, false) => &[(1.9, 2.0), (4.6, 2.0)],
        (3, true) => &[(2.6, 2.1), (4.0, 2.1), (3.3, 3.3)],
        (3, false) => &[(1.9, 2.0), (4.6, 2.0), (3.3, 4.1)],
        (_, true) => &[(2.5, 1.8), (3.9, 1.8), (2.5, 3.2), (3.9, 3.2)],
        (_, false) => &[(1.8, 1.6), (5.0, 1.6), (1.8, 4.2), (5.0, 4.2)],
    };
    spots
        .iter()
        .map(|&(x, z)| {
            let tilt = rng.random_range(0.0..0.08f32);
            let dir = rng.random_range(0.0..2.0 * PI);
            let up = rng.random_range(-0.3..0.3f32);
            Ok(top_rig(fp(x, z), Ward::UNIT_HEIGHT, tilt, dir, up)?)
        })
        .collect()
}

/// A watched joint keeps this far inside a unit's image, pixels: the people finder and the
/// model's glimpses need a little of the body around it.
const VIEW_MARGIN_PX: f32 = 6.0;

/// Seconds between the moments of a watch that are checked.
const WATCH_STEP_S: f32 = 0.25;

/// Placements of the units tried before a scenario's people are placed anew.
const PLACEMENT_TRIES: usize = 96;

/// What a scenario must keep in view: actor `actor`, whole, over `[from, to]` of the timeline.
#[derive(Debug, Clone, Copy)]
struct Watch {
    actor: usize,
    from: f32,
    to: f32,
}

/// The moments a watch is checked at.
fn watch_times(w: &Watch) -> impl Iterator<Item = f32> + '_ {
    let n = ((w.to - w.from) / WATCH_STEP_S).ceil().max(0.0) as usize;
    (0..=n).map(move |k| (w.from + k as f32 * WATCH_STEP_S).min(w.to))
}

/// Whether one of `units` holds every one of `joints` inside its image, with the margin
/// (the suite's image geometry, [`Intrinsics::itop`]).
fn one_unit_sees_all(units: &[Isometry3<f32>], joints: &[Point3<f32>]) -> bool {
    let k = Intrinsics::itop();
    let (w, h, m) = (k.width as f32, k.height as f32, VIEW_MARGIN_PX);
    units.iter().any(|u| {
        let to_cam = u.inverse();
        joints.iter().all(|j| {
            k.project(&(to_cam * j))
                .is_some_and(|(x, y)| x >= m && y >= m && x < w - m && y < h - m)
        })
    })
}

/// Whether at every moment of every watch some unit sees the whole person.
fn watched(units: &[Isometry3<f32>], actors: &[ScriptedActor], watches: &[Watch]) -> bool {
    watches.iter().all(|w| {
        watch_times(w).all(|t| {
            actors[w.actor]
                .person_at(t)
                .is_none_or(|p| one_unit_sees_all(units, &p.posed(1).joints))
        })
    })
}

/// The mean torso position over the watches (the floor point the units centre on).
fn watch_centre(actors: &[ScriptedActor], watches: &[Watch]) -> Option<Point3<f32>> {
    let (mut sum, mut n) = (Vector3::zeros(), 0.0f32);
    for w in watches {
        for t in watch_times(w) {
            if let Some(p) = actors[w.actor].person_at(t) {
                sum += p.posed(1).joints[joint::TORSO].coords;
                n += 1.0;
            }
        }
    }
    (n > 0.0).then(|| fp(sum.x / n, sum.z / n))
}

/// `count` units that keep `watches` in view: a layout of [`units`] moved so one of its units
/// is above the watched people (within 0.6 m) and every unit stays inside the room, drawn
/// again until the watched people are whole in some unit's image throughout; `None` when no
/// draw does (the caller places its people anew).
fn units_watching(
    rng: &mut ChaCha8Rng,
    count: usize,
    room: &Room,
    actors: &[ScriptedActor],
    watches: &[Watch],
) -> Result<Option<Vec<Isometry3<f32>>>> {
    let Some(centre) = watch_centre(actors, watches) else {
        return Ok(None);
    };
    for _ in 0..PLACEMENT_TRIES {
        let layout = units(rng, count)?;
        let j = rng.random_range(0..layout.len());
        let (r, a) = (
            rng.random_range(0.0..0.6f32),
            rng.random_range(0.0..2.0 * PI),
        );
        let at = layout[j].translation.vector;
        let shift = Vector3::new(
            centre.x + r * a.sin() - at.x,
            0.0,
            centre.z + r * a.cos() - at.z,
        );
        let moved: Vec<Isometry3<f32>> = layout
            .iter()
            .map(|u| {
                Isometry3::from_parts(Translation3::from(u.translation.vector + shift), u.rotation)
            })
            .collect();
        let inside = moved.iter().all(|u| {
            let p = u.translation.vector;
            p.x > room.min.x + 0.3
                && p.x < room.max.x - 0.3
                && p.z > room.min.z + 0.3
                && p.z < room.max.z - 0.3
        });
        if inside && watched(&moved, actors, watches) {
            return Ok(Some(moved));
        }
    }
    Ok(None)
}

/// How far the two-bed ward's second bed stands from the first, along the ward's long wall
/// (world +x), m: beds 2.0 m long with 0.7 m between them, as two-bed rooms place them.
const SECOND_BED_SHIFT_M: f32 = 2.7;
/// The two-bed ward is this much wider than the demo's ward (world x), m.
const TWO_BED_WIDER_M: f32 = 1.4;

/// The demo's ward widened, with a second bed beside the first.
fn two_bed_ward(standard: Ward) -> Result<Ward> {
    let mut w = standard;
    w.room.max.x += TWO_BED_WIDER_M;
    Ok(w.with_second_bed(Vector3::new(SECOND_BED_SHIFT_M, 0.0, 0.0))?)
}

/// The shop aisle's length (world x) and width (world z), m.
const AISLE_LENGTH_M: f32 = 10.0;
const AISLE_WIDTH_M: f32 = 2.6;
/// Depth of the shelving along its walls, m.
const SHELF_DEPTH_M: f32 = 0.4;

/// A shop aisle: a room of its own, the ward's height, with shelving 1.5 m high along both
/// long walls and no bed.
fn aisle(standard: Ward) -> Ward {
    let room = Room {
        min: Point3::new(0.0, 0.0, 0.0),
        max: Point3::new(AISLE_LENGTH_M, standard.room.max.y, AISLE_WIDTH_M),
        ..standard.room
    };
    let mut furniture = Vec::new();
    for (z, yaw) in [
        (SHELF_DEPTH_M / 2.0, 0.0),
        (AISLE_WIDTH_M - SHELF_DEPTH_M / 2.0, PI),
    ] {
        for k in 0..7 {
            let x = 0.9 + k as f32 * 1.35;
            furniture.extend(cabinet(fp(x, z), yaw, 1.2, SHELF_DEPTH_M, 1.5));
        }
    }
    Ward {
        room,
        furniture,
        beds: Vec::new(),
        mats: Vec::new(),
        bathroom_doors: Vec::new(),
        actors: Vec::new(),
        ..standard
    }
}

/// `count` units in a row along the middle of a long room (world x), overlapping (1.4 m
/// apart) or not (2.7 m), each with a small random offset, tilt and turn.
fn units_in_a_row(rng: &mut ChaCha8Rng, count: usize, room: &Room) -> Result<Vec<Isometry3<f32>>> {
    let spacing = if rng.random_bool(0.5) { 1.4 } else { 2.7 };
    let (mid_x, mid_z) = (
        (room.min.x + room.max.x) / 2.0,
        (room.min.z + room.max.z) / 2.0,
    );
    (0..count)
        .map(|k| {
            let x = mid_x
                + (k as f32 - (count as f32 - 1.0) / 2.0) * spacing
                + rng.random_range(-0.2..0.2f32);
            let z = mid_z + rng.random_range(-0.15..0.15f32);
            let tilt = rng.random_range(0.0..0.08f32);
            let dir = rng.random_range(0.0..2.0 * PI);
            let up = rng.random_range(-0.3..0.3f32);
            Ok(top_rig(fp(x, z), Ward::UNIT_HEIGHT, tilt, dir, up)?)
        })
        .collect()
}

/// The bathroom's door (the site marks the floor before it).
const BATHROOM_DOOR: [f32; 2] = Ward::BATHROOM_DOOR;
/// Where someone coming out of the bathroom may slip, in the corner by its door.
const BY_BATHROOM: [f32; 2] = [6.0, 4.6];

/// `count` units (at least one per point of `over`) that keep `watches` in view: one above
/// each point of `over` (within 0.5 m) and the rest anywhere in the room, each with a small
/// random tilt and turn, drawn again until the watched people are whole in some unit's image
/// throughout; `None` when no draw does.
fn units_over(
    rng: &mut ChaCha8Rng,
    count: usize,
    room: &Room,
    actors: &[ScriptedActor],
    watches: &[Watch],
    over: &[Point3<f32>],
) -> Result<Option<Vec<Isometry3<f32>>>> {
    let (a, b) = (room.min, room.max);
    for _ in 0..PLACEMENT_TRIES {
        let mut spots = Vec::new();
        for k in 0..count.max(over.len()) {
            let at = match over.get(k) {
                Some(p) => {
                    let (r, t) = (
                        rng.random_range(0.0..0.5f32),
                        rng.random_range(0.0..2.0 * PI),
                    );
                    fp(
                        (p.x + r * t.sin()).clamp(a.x + 0.3, b.x - 0.3),
                        (p.z + r * t.cos()).clamp(a.z + 0.3, b.z - 0.3),
                    )
                }
                None => fp(
                    rng.random_range(a.x + 1.0..b.x - 1.0),
                    rng.random_range(a.z + 1.0..b.z - 1.0),
                ),
            };
            let tilt = rng.random_range(0.0..0.08f32);
            let dir = rng.random_range(0.0..2.0 * PI);
            let up = rng.random_range(-0.3..0.3f32);
            spots.push(top_rig(at, Ward::UNIT_HEIGHT, tilt, dir, up)?);
        }
        if watched(&spots, actors, watches) {
            return Ok(Some(spots));
        }
    }
    Ok(None)
}

/// A scenario's people before its units are placed: who does what, what truly happens, what
/// must stay in view.
struct Cast {
    actors: Vec<ScriptedActor>,
    truth: Vec<TruthEvent>,
    watches: Vec<Watch>,
    /// Floor points far apart (two beds; a bed and a door) that the site puts a unit above
    /// each of, as a ward installs them; the units of a layout otherwise.
    over: Vec<Point3<f32>>,
    duration_s: f64,
    bed_exit_level: &'static str,
    /// Furniture beyond the ward's own.
    furniture: Vec<Primitive>,
    /// Exercise mats the site marks.
    mats: Vec<[[f32; 2]; 4]>,
}

impl Cast {
    fn new() -> Self {
        Cast {
            actors: Vec::new(),
            truth: Vec::new(),
            watches: Vec::new(),
            over: Vec::new(),
            duration_s: 0.0,
            bed_exit_level: "rising",
            furniture: Vec::new(),
            mats: Vec::new(),
        }
    }

    fn watch(&mut self, actor: usize, from: f32, to: f32) {
        self.watches.push(Watch { actor, from, to });
    }

    /// A true event of `actor` beginning at `begins` and measured from `at` (timeline s); a
    /// bed exit leaves the ward's own bed.
    fn happens(&mut self, kind: TruthKind, actor: usize, begins: f32, at: f32) {
        self.truth.push(TruthEvent {
            kind,
            actor,
            begins_s: f64::from(begins),
            at_s: f64::from(at),
            bed: (kind == TruthKind::BedExit).then_some(0),
        });
    }

    /// `actor` leaves bed `bed`: sits up at `begins`, stands at `at`.
    fn leaves_bed(&mut self, actor: usize, bed: usize, begins: f32, at: f32) {
        self.happens(TruthKind::BedExit, actor, begins, at);
        if let Some(e) = self.truth.last_mut() {
            e.bed = Some(bed);
        }
    }
}

/// Times the people of an event scenario are placed anew before giving up.
const CAST_TRIES: usize = 24;

impl Scenario {
    /// The scenario of `family` for `seed`. Every true event, and every look-alike that must
    /// not alarm, happens in full view of a unit: the units are placed over it (people out
    /// of view are `under-and-edges`' concern).
    ///
    /// # Errors
    /// Only if the world refuses a body or a placement (a bug, not an input).
    pub fn generate(family: Family, seed: u64) -> Result<Scenario> {
        Self::generate_in(family, seed, Ward::PERIOD_S)
    }

    /// A quiet scenario ([`Family::Quiet`]) of `period_s` seconds for `seed`.
    ///
    /// # Errors
    /// As [`Scenario::generate`].
    pub fn quiet(seed: u64, period_s: f32) -> Result<Scenario> {
        Self::generate_in(Family::Quiet, seed, period_s)
    }

    fn generate_in(family: Family, seed: u64, period: f32) -> Result<Scenario> {
        let mut rng = ChaCha8Rng::seed_from_u64(seed ^ (family as u64) << 48);
        let standard = Ward::standard().context("building the ward")?;
        let bed = bed_places(&standard)?;
        let base = match family {
            Family::TwoBedWard => two_bed_ward(standard)?,
            Family::Aisle => aisle(standard),
            _ => standard,
        };
        let unit_count = match family {
            Family::UnderAndEdges => rng.random_range(1..=2),
            // Two places far apart: two beds, a bed and the bathroom door.
            Family::Crossing
            | Family::Group
            | Family::TwoBedWard
            | Family::BathroomDoor
            | Family::Aisle => rng.random_range(2..=4),
            _ => rng.random_range(1..=4),
        };
        for _ in 0..CAST_TRIES {
            // The people at the views' edges are placed relative to the units.
            let first = if family == Family::UnderAndEdges {
                Some(units(&mut rng, unit_count)?)
            } else {
                None
            };
            let cast = cast(family, &mut rng, &base, &bed, first.as_deref(), period)?;
            let placed = match first {
                Some(u) => Some(u),
                None if family == Family::Aisle => {
                    Some(units_in_a_row(&mut rng, unit_count, &base.room)?)
                }
                None if cast.watches.is_empty() => Some(units(&mut rng, unit_count)?),
                None if !cast.over.is_empty() => units_over(
                    &mut rng,
                    unit_count,
                    &base.room,
                    &cast.actors,
                    &cast.watches,
                    &cast.over,
                )?,
                None => units_watching(
                    &mut rng,
                    unit_count,
                    &base.room,
                    &cast.actors,
                    &cast.watches,
                )?,
            };
            if let Some(units) = placed {
                let mut furniture = base.furniture.clone();
                furniture.extend(cast.furniture);
                return Ok(Scenario {
                    name: format!("{}-{seed}", family.name()),
                    family,
                    seed,
                    world: Ward {
                        units,
                        actors: cast.actors,
                        period_s: period,
                        furniture,
                        mats: cast.mats,
                        ..base
                    },
                    duration_s: cast.duration_s.min(f64::from(period) - 1.0),
                    truth: cast.truth,
                    bed_exit_level: cast.bed_exit_level,
                });
            }
        }
        anyhow::bail!(
            "{}-{seed}: no placement of {unit_count} units keeps its events in view",
            family.name()
        )
    }
}

/// The people of one draw of `family` on a timeline of `period` seconds; `units` are the
/// scenario's units where the people are placed relative to them.
fn cast(
    family: Family,
    rng: &mut ChaCha8Rng,
    base: &Ward,
    bed: &BedPlaces,
    units: Option<&[Isometry3<f32>]>,
    period: f32,
) -> Result<Cast> {
    let mut c = Cast::new();
    let door = fp(DOOR[0], DOOR[1]);
    match family {
        Family::BedExit => {
            let sit = rng.random_range(6.0..10.0f32);
            let stand = sit + rng.random_range(2.5..6.0f32);
            let (edge, heading) = bed.edge;
            let beside = edge
                + Vector3::new(heading.sin(), 0.0, heading.cos()) * rng.random_range(1.0..1.6f32);
            let mut p = Timeline::absent_until(0.0);
            p.push(sit, hold(Action::LieBed, bed.lie.0, bed.lie.1))
                .out_of_bed_and_back(rng, stand - sit, (edge, heading), beside);
            let back = p.t;
            let stretches = p.finish(hold(Action::LieBed, bed.lie.0, bed.lie.1));
            c.actors
                .push(actor("patient", bed.body, bed.mattress, stretches));
            c.happens(TruthKind::BedExit, 0, sit, stand);
            // In bed, sitting up and standing beside it.
            c.watch(0, sit - 1.0, stand + 2.0);
            if rng.random_bool(0.5) {
                // A member of staff visits while the patient is in bed.
                let at = edge + Vector3::new(-0.9, 0.0, -0.7);
                let mut s = Timeline::absent_until(rng.random_range(0.0..2.0));
                s.walk(door, at)
                    .push(3.0, hold(Action::ReachForward, at, facing(at, bed.lie.0)))
                    .walk(at, door);
                c.actors
                    .push(actor("staff", random_body(rng)?, 0.55, s.gone()));
            }
            c.duration_s = f64::from(back) + 4.0;
        }
        Family::BedEdgeStays => {
            c.bed_exit_level = "out-of-bed";
            let sit = rng.random_range(6.0..10.0f32);
            let mut p = Timeline::absent_until(0.0);
            p.push(sit, hold(Action::LieBed, bed.lie.0, bed.lie.1));
            let stretches = p.finish(hold(Action::SitBedEdge, bed.edge.0, bed.edge.1));
            c.actors
                .push(actor("patient", bed.body, bed.mattress, stretches));
            c.watch(0, sit - 1.0, sit + 4.0);
            c.duration_s = f64::from(sit) + rng.random_range(10.0..16.0);
        }
        Family::FallWalking
        | Family::FallSlowCollapse
        | Family::FallBackward
        | Family::FallSideways => {
            let spot = open_floor(rng, base);
            let heading = rng.random_range(0.0..2.0 * PI);
            let mut p = Timeline::absent_until(rng.random_range(0.0..1.5));
            p.walk(door, spot).push(
                rng.random_range(1.0..3.0),
                hold(Action::Standing, spot, heading),
            );
            let begins = p.t;
            let landed = if family == Family::FallSlowCollapse {
                p.push(
                    rng.random_range(1.0..2.5),
                    hold(Action::Crouching, spot, heading),
                );
                p.t + BLEND_S
            } else {
                // The world's falls: standing to lying in 1.2 s.
                begins + 1.2
            };
            let last = match family {
                Family::FallWalking => hold(Action::Falling, spot, heading),
                Family::FallSlowCollapse => hold(Action::LieFloor, spot, heading),
                Family::FallBackward => perform(
                    Action::FallingBackward,
                    ON_THE_BACK,
                    rng.random_range(0..2),
                    spot,
                    heading,
                ),
                _ => perform(
                    Action::FallingSideways,
                    ON_THE_SIDE,
                    rng.random_range(0..2),
                    spot,
                    heading,
                ),
            };
            let stretches = p.finish(last);
            c.actors
                .push(actor("faller", random_body(rng)?, 0.55, stretches));
            c.happens(TruthKind::Fall, 0, begins, landed);
            c.watch(0, begins - 1.0, landed + 3.0);
            c.duration_s = f64::from(landed) + 8.0;
        }
        Family::FallFromChair => {
            let (chair, heading) = (fp(CHAIR[0], CHAIR[1]), CHAIR_HEADING);
            let by = fp(BY_CHAIR[0], BY_CHAIR[1]);
            let floor = fp(1.9, 1.5 + rng.random_range(-0.3..0.3f32));
            let mut p = Timeline::absent_until(rng.random_range(0.0..1.0));
            p.walk(door, by).push(
                rng.random_range(3.0..6.0),
                hold(Action::SitChair, chair, heading),
            );
            let begins = p.t;
            let stretches = p.finish(hold(
                Action::LieFloor,
                floor,
                heading + rng.random_range(-0.6..0.6f32),
            ));
            c.actors
                .push(actor("faller", random_body(rng)?, 0.55, stretches));
            c.happens(TruthKind::Fall, 0, begins, begins + BLEND_S);
            c.watch(0, begins - 1.0, begins + BLEND_S + 3.0);
            c.duration_s = f64::from(begins + BLEND_S) + 8.0;
        }
        Family::FallFromBed => {
            // In bed, sits up on the edge, slides off it onto the floor beside the bed.
            let sit = rng.random_range(6.0..10.0f32);
            let slide = sit + rng.random_range(2.0..5.0f32);
            let (edge, heading) = bed.edge;
            let floor = edge
                + Vector3::new(heading.sin(), 0.0, heading.cos()) * rng.random_range(0.6..0.8f32);
            let mut p = Timeline::absent_until(0.0);
            p.push(sit, hold(Action::LieBed, bed.lie.0, bed.lie.1))
                .push(slide - sit, hold(Action::SitBedEdge, edge, heading));
            let lying = perform(
                Action::LieFloor,
                [ON_THE_SIDE, ON_THE_BACK, 0.0][rng.random_range(0..3)],
                rng.random_range(0..2),
                floor,
                heading + rng.random_range(-0.6..0.6f32),
            );
            let stretches = p.finish(lying);
            c.actors
                .push(actor("patient", bed.body, bed.mattress, stretches));
            let landed = slide + BLEND_S;
            // Out of the bed, though never standing: its lead time counts to the landing.
            c.happens(TruthKind::BedExit, 0, sit, landed);
            c.happens(TruthKind::Fall, 0, slide, landed);
            c.watch(0, sit - 1.0, landed + 3.0);
            c.duration_s = f64::from(landed) + 8.0;
        }
        Family::TwoBedWard => {
            let shift = Vector3::new(SECOND_BED_SHIFT_M, 0.0, 0.0);
            let leaver = rng.random_range(0..2usize);
            let sit = rng.random_range(6.0..10.0f32);
            let stand = sit + rng.random_range(2.5..6.0f32);
            let mut back = stand;
            for k in 0..2 {
                let d = shift * k as f32;
                let lie = hold(Action::LieBed, bed.lie.0 + d, bed.lie.1);
                // The second patient is built like the first (so lies on the bed the same
                // way), dressed differently.
                let body = if k == 0 {
                    bed.body
                } else {
                    Body {
                        look: Look::random(rng),
                        ..bed.body
                    }
                };
                let mut p = Timeline::absent_until(0.0);
                if k == leaver {
                    let (edge, heading) = (bed.edge.0 + d, bed.edge.1);
                    // Out into the room, or part of the way towards the other bed.
                    let towards = if k == 0 { shift } else { -shift };
                    let beside = edge
                        + Vector3::new(heading.sin(), 0.0, heading.cos())
                            * rng.random_range(1.0..1.4f32)
                        + towards * rng.random_range(0.0..0.5f32);
                    p.push(sit, lie)
                        .out_of_bed_and_back(rng, stand - sit, (edge, heading), beside);
                    back = p.t;
                }
                let name = ["patient-1", "patient-2"][k];
                c.actors
                    .push(actor(name, body, bed.mattress, p.finish(lie)));
            }
            c.leaves_bed(leaver, leaver, sit, stand);
            // Both beds in view while one patient gets up: the other must stay quiet.
            c.watch(0, sit - 1.0, stand + 2.0);
            c.watch(1, sit - 1.0, stand + 2.0);
            c.over = vec![bed.lie.0, bed.lie.0 + shift];
            if rng.random_bool(0.5) {
                // Staff tend the patient who stays.
                let stays = 1 - leaver;
                let edge = bed.edge.0 + shift * stays as f32;
                let at = edge + Vector3::new(if stays == 0 { -0.9 } else { 0.9 }, 0.0, -0.7);
                let lie_at = bed.lie.0 + shift * stays as f32;
                let mut s = Timeline::absent_until(rng.random_range(0.0..3.0));
                s.walk(door, at)
                    .push(
                        rng.random_range(3.0..8.0),
                        hold(Action::ReachForward, at, facing(at, lie_at)),
                    )
                    .walk(at, door);
                c.actors
                    .push(actor("staff", random_body(rng)?, 0.55, s.gone()));
            }
            c.duration_s = f64::from(back) + 4.0;
        }
        Family::BathroomDoor => {
            // Out of bed (a bed exit), to the bathroom and in, out again after a while, and
            // back to bed, or a slip in the corner by the door.
            let sit = rng.random_range(5.0..8.0f32);
            let stand = sit + rng.random_range(2.0..4.0f32);
            let (edge, heading) = bed.edge;
            let (door_in, by) = (
                fp(BATHROOM_DOOR[0], BATHROOM_DOOR[1]),
                fp(BY_BATHROOM[0], BY_BATHROOM[1]),
            );
            c.happens(TruthKind::BedExit, 0, sit, stand);
            let mut p = Timeline::absent_until(0.0);
            p.push(sit, hold(Action::LieBed, bed.lie.0, bed.lie.1))
                .push(stand - sit, hold(Action::SitBedEdge, edge, heading))
                .push(1.5, hold(Action::Standing, edge, heading))
                .walk(edge, by)
                .walk(by, door_in)
                .push(1.0, hold(Action::Standing, door_in, PI * 0.5))
                .push(rng.random_range(8.0..25.0), Doing::Absent)
                .push(1.0, hold(Action::Standing, door_in, -PI * 0.5))
                .walk(door_in, by);
            let falls = rng.random_bool(0.5);
            let (stretches, end) = if falls {
                p.push(0.5, hold(Action::Standing, by, PI * 1.25));
                let begins = p.t;
                // Forwards into the room, or backwards facing the door.
                let last = if rng.random_bool(0.5) {
                    hold(Action::Falling, by, PI * rng.random_range(1.05..1.4f32))
                } else {
                    perform(
                        Action::FallingBackward,
                        ON_THE_BACK,
                        rng.random_range(0..2),
                        by,
                        PI * rng.random_range(0.1..0.4f32),
                    )
                };
                c.happens(TruthKind::Fall, 0, begins, begins + 1.2);
                c.watch(0, begins - 1.0, begins + 4.2);
                (p.finish(last), begins + 1.2 + 8.0)
            } else {
                p.walk(by, edge)
                    .push(3.0, hold(Action::SitBedEdge, edge, heading));
                let end = p.t + 4.0;
                (p.finish(hold(Action::LieBed, bed.lie.0, bed.lie.1)), end)
            };
            c.actors
                .push(actor("patient", bed.body, bed.mattress, stretches));
            c.watch(0, sit - 1.0, stand + 1.5);
            // A unit over the bed and one over the corner by the bathroom.
            c.over = vec![edge, by];
            c.duration_s = f64::from(end);
        }
        Family::LookAlikesFloor => {
            // Kneels (to look under something), gets up, then lies down on an exercise mat:
            // crouch, sit, lie on the back, and up again the same way.
            let spot = open_floor(rng, base);
            let h = rng.random_range(0.0..2.0 * PI);
            let on_mat = open_floor_within(rng, base, 1.3, 0.6);
            let mh = rng.random_range(0.0..2.0 * PI);
            let mut p = Timeline::absent_until(0.0);
            p.walk(door, spot);
            let kneel = p.t;
            p.push(rng.random_range(3.0..6.0), hold(Action::Kneeling, spot, h))
                .push(1.5, hold(Action::Standing, spot, h))
                .walk(spot, on_mat);
            let down = p.t;
            // Down by a crouch (kneeling to sitting would pass through standing in the
            // world's joint-space blend), and up the same way.
            p.push(
                rng.random_range(1.5..3.0),
                hold(Action::Crouching, on_mat, mh),
            )
            .push(
                rng.random_range(1.5..3.0),
                hold(Action::SitFloor, on_mat, mh),
            )
            .push(
                rng.random_range(8.0..15.0),
                perform(Action::LieFloor, ON_THE_BACK, 0, on_mat, mh),
            )
            .push(2.0, hold(Action::SitFloor, on_mat, mh))
            .push(1.5, hold(Action::Crouching, on_mat, mh))
            .push(1.5, hold(Action::Standing, on_mat, mh));
            let up = p.t;
            p.walk(on_mat, door);
            let end = p.t;
            c.actors
                .push(actor("exerciser", random_body(rng)?, 0.55, p.gone()));
            c.watch(0, kneel, kneel + 3.0);
            c.watch(0, down, up);
            // The mat: the lying body's head lies about 0.85 m behind the anchor, the feet
            // about 0.95 m in front of it.
            let (fwd, side) = (
                Vector3::new(mh.sin(), 0.0, mh.cos()),
                Vector3::new(mh.cos(), 0.0, -mh.sin()),
            );
            let corner = |f: f32, s: f32| {
                let q = on_mat + fwd * f + side * s;
                [q.x, q.z]
            };
            c.mats.push([
                corner(-1.1, -0.6),
                corner(1.1, -0.6),
                corner(1.1, 0.6),
                corner(-1.1, 0.6),
            ]);
            c.duration_s = f64::from(end) + 1.0;
        }
        Family::BehindFurniture => {
            // A cabinet in the open floor; someone stands at it reaching, bends over it, walks
            // round to its far side and reaches again; half the time falls beside it.
            let at = open_floor_within(rng, base, 1.1, 0.7);
            let yaw = rng.random_range(0.0..2.0 * PI);
            let fwd = Vector3::new(yaw.sin(), 0.0, yaw.cos());
            c.furniture.extend(cabinet(at, yaw, 0.8, 0.5, 0.85));
            let (near, far) = (at - fwd * 0.55, at + fwd * 0.55);
            let around = at + Vector3::new(yaw.cos(), 0.0, -yaw.sin()) * 0.8;
            let mut p = Timeline::absent_until(rng.random_range(0.0..1.0));
            p.walk(door, near);
            let arrived = p.t;
            p.push(
                rng.random_range(3.0..6.0),
                hold(Action::ReachForward, near, facing(near, at)),
            )
            .push(
                rng.random_range(2.0..4.0),
                hold(Action::Bending, near, facing(near, at)),
            )
            .walk(near, around)
            .walk(around, far)
            .push(
                rng.random_range(3.0..5.0),
                hold(Action::ReachForward, far, facing(far, at)),
            );
            let falls = rng.random_bool(0.5);
            let (stretches, end) = if falls {
                // Forward, away from the cabinet.
                p.push(1.0, hold(Action::Standing, far, facing(at, far)));
                let begins = p.t;
                c.happens(TruthKind::Fall, 0, begins, begins + 1.2);
                c.watch(0, begins - 1.0, begins + 4.2);
                let end = begins + 1.2 + 8.0;
                (p.finish(hold(Action::Falling, far, facing(at, far))), end)
            } else {
                p.walk(far, door);
                let end = p.t + 1.0;
                (p.gone(), end)
            };
            c.watch(0, arrived + BLEND_S, arrived + 5.0);
            c.actors
                .push(actor("worker", random_body(rng)?, 0.55, stretches));
            // Someone walks past the cabinet's side on the way across.
            let past = at - Vector3::new(yaw.cos(), 0.0, -yaw.sin()) * 1.0;
            let mut q = Timeline::absent_until(rng.random_range(3.0..8.0));
            q.walk(door, past).walk(past, open_floor(rng, base));
            c.actors
                .push(actor("passer", random_body(rng)?, 0.55, q.gone()));
            c.duration_s = f64::from(end);
        }
        Family::LookAlikes => {
            // One person: sits down fast on the chair, gets up, crouches, bends over.
            let by = fp(BY_CHAIR[0], BY_CHAIR[1]);
            let spot = open_floor(rng, base);
            let h = rng.random_range(0.0..2.0 * PI);
            let mut p = Timeline::absent_until(0.0);
            p.sit_on_chair(door, rng.random_range(3.0..5.0))
                .walk(by, spot);
            let crouch = p.t;
            p.push(rng.random_range(3.0..5.0), hold(Action::Crouching, spot, h))
                .push(1.5, hold(Action::Standing, spot, h))
                .push(rng.random_range(3.0..5.0), hold(Action::Bending, spot, h));
            let bent = p.t;
            p.push(1.0, hold(Action::Standing, spot, h))
                .walk(spot, door);
            let end = p.t;
            c.actors
                .push(actor("sitter", random_body(rng)?, 0.55, p.gone()));
            // The crouching and bending over are what a fall detector might take for a fall.
            c.watch(0, crouch, bent + 0.5);
            // Another lies down on the bed (the patient getting into bed).
            let (edge, eh) = bed.edge;
            let near = edge + Vector3::new(eh.sin(), 0.0, eh.cos()) * 1.2;
            let mut q = Timeline::absent_until(rng.random_range(1.0..4.0));
            q.walk(door, near)
                .walk(near, edge)
                .push(3.0, hold(Action::SitBedEdge, edge, eh));
            let lay = q.t;
            let stretches = q.finish(hold(Action::LieBed, bed.lie.0, bed.lie.1));
            c.actors
                .push(actor("patient", bed.body, bed.mattress, stretches));
            c.duration_s = f64::from(end.max(lay + 6.0)) + 1.0;
        }
        Family::Crossing => {
            let n = rng.random_range(5..=10);
            let (a, b) = (base.room.min, base.room.max);
            let mut last = 0.0f32;
            for k in 0..n {
                // From one wall to the opposite one, at staggered times.
                let along_x = rng.random_bool(0.5);
                let u = rng.random_range(0.15..0.85f32);
                let (from, to) = if along_x {
                    let z = a.z + (b.z - a.z) * u;
                    (
                        fp(a.x + 0.3, z),
                        fp(b.x - 0.3, z + rng.random_range(-1.0..1.0f32)),
                    )
                } else {
                    let x = a.x + (b.x - a.x) * u;
                    (
                        fp(x, a.z + 0.3),
                        fp(x + rng.random_range(-1.0..1.0f32), b.z - 0.3),
                    )
                };
                let (from, to) = if rng.random_bool(0.5) {
                    (to, from)
                } else {
                    (from, to)
                };
                let mut p = Timeline::absent_until(k as f32 * rng.random_range(0.8..2.0));
                p.walk(from, to);
                last = last.max(p.t);
                let name = ["p1", "p2", "p3", "p4", "p5", "p6", "p7", "p8", "p9", "p10"][k];
                c.actors
                    .push(actor(name, random_body(rng)?, 0.55, p.gone()));
            }
            c.duration_s = f64::from(last) + 1.0;
        }
        Family::Aisle => {
            let n = rng.random_range(5..=10);
            let (a, b) = (base.room.min, base.room.max);
            let walkway = (a.z + SHELF_DEPTH_M + 0.3, b.z - SHELF_DEPTH_M - 0.3);
            let mut last = 0.0f32;
            for k in 0..n {
                let lane = rng.random_range(walkway.0..walkway.1);
                let drift = rng.random_range(-0.3..0.3f32);
                let ends = (
                    fp(a.x + 0.3, lane),
                    fp(b.x - 0.3, (lane + drift).clamp(walkway.0, walkway.1)),
                );
                let (from, to) = if rng.random_bool(0.5) {
                    ends
                } else {
                    (ends.1, ends.0)
                };
                let mut p = Timeline::absent_until(k as f32 * rng.random_range(0.8..2.0));
                if rng.random_bool(0.4) {
                    // Stops partway at a shelf, facing it, to take something off it.
                    let x = from.x + (to.x - from.x) * rng.random_range(0.3..0.7f32);
                    let (at, shelf) = if rng.random_bool(0.5) {
                        (fp(x, walkway.0), fp(x, a.z))
                    } else {
                        (fp(x, walkway.1), fp(x, b.z))
                    };
                    let act = [
                        Action::ReachForward,
                        Action::ReachUp,
                        Action::Bending,
                        Action::Crouching,
                    ][rng.random_range(0..4)];
                    p.walk(from, at)
                        .push(rng.random_range(2.0..5.0), hold(act, at, facing(at, shelf)))
                        .walk(at, to);
                } else {
                    p.walk(from, to);
                }
                last = last.max(p.t);
                let name = ["p1", "p2", "p3", "p4", "p5", "p6", "p7", "p8", "p9", "p10"][k];
                c.actors
                    .push(actor(name, random_body(rng)?, 0.55, p.gone()));
            }
            c.duration_s = f64::from(last) + 1.0;
        }
        Family::Group => {
            let n = rng.random_range(3..=4);
            let centre = open_floor(rng, base);
            let mut last = 0.0f32;
            for k in 0..n {
                let angle = k as f32 / n as f32 * 2.0 * PI + rng.random_range(-0.3..0.3f32);
                let r = rng.random_range(0.3..0.45f32);
                let spot = centre + Vector3::new(angle.sin() * r, 0.0, angle.cos() * r);
                let act = [
                    Action::Standing,
                    Action::ArmsCrossed,
                    Action::PhoneAtEar,
                    Action::HandsOnHips,
                ][k % 4];
                let mut p = Timeline::absent_until(k as f32 * 0.7);
                p.walk(door, spot);
                let arrived = p.t;
                p.push(
                    rng.random_range(8.0..12.0),
                    hold(act, spot, facing(spot, centre)),
                );
                let leaves = p.t;
                p.walk(spot, door);
                last = last.max(p.t);
                let name = ["g1", "g2", "g3", "g4"][k];
                c.actors
                    .push(actor(name, random_body(rng)?, 0.55, p.gone()));
                // Everyone of the group while they stand together.
                c.watch(k, arrived + BLEND_S, leaves);
            }
            // From when the last has joined.
            let joined = c.watches.iter().map(|w| w.from).fold(0.0f32, f32::max);
            for w in &mut c.watches {
                w.from = joined;
            }
            c.duration_s = f64::from(last) + 1.0;
        }
        Family::UnderAndEdges => {
            let below = units
                .and_then(|u| u.first())
                .context("the people under a unit are placed after the units")?
                .translation
                .vector;
            let under = fp(below.x, below.z);
            let mut p = Timeline::absent_until(0.0);
            p.walk(door, under)
                .push(
                    4.0,
                    hold(Action::Waving, under, rng.random_range(0.0..2.0 * PI)),
                )
                .push(3.0, hold(Action::ReachUp, under, 0.0));
            // Then along the walls, where the views end.
            let (a, b) = (base.room.min, base.room.max);
            let corners = [
                fp(b.x - 0.4, a.z + 0.4),
                fp(b.x - 0.4, b.z - 0.4),
                fp(a.x + 0.4, b.z - 0.4),
            ];
            let mut at = under;
            for corner in corners {
                p.walk(at, corner)
                    .push(2.0, hold(Action::Standing, corner, facing(corner, under)));
                at = corner;
            }
            let end = p.t;
            c.actors.push(actor(
                "walker",
                random_body(rng)?,
                0.55,
                p.finish(hold(Action::Standing, at, 0.0)),
            ));
            c.duration_s = f64::from(end) + 1.0;
        }
        Family::Quiet => quiet_cast(&mut c, rng, base, bed, period)?,
    }
    Ok(c)
}

/// Ward life without a true event over `period` seconds.
fn quiet_cast(
    c: &mut Cast,
    rng: &mut ChaCha8Rng,
    base: &Ward,
    bed: &BedPlaces,
    period: f32,
) -> Result<()> {
    let door = fp(DOOR[0], DOOR[1]);
    // Half the beds alarm only when the patient leaves them: those patients sit on the edge
    // now and then, which must not alarm.
    let sits_up = rng.random_bool(0.5);
    if sits_up {
        c.bed_exit_level = "out-of-bed";
    }
    let lie = hold(Action::LieBed, bed.lie.0, bed.lie.1);
    let mut p = Timeline::absent_until_in(0.0, period);
    loop {
        let stay = rng.random_range(60.0..240.0f32);
        if p.t + stay > period - 60.0 {
            break;
        }
        p.push(stay, lie);
        if sits_up {
            p.push(
                rng.random_range(10.0..40.0),
                hold(Action::SitBedEdge, bed.edge.0, bed.edge.1),
            );
        }
    }
    c.actors
        .push(actor("patient", bed.body, bed.mattress, p.finish(lie)));
    // A unit watches the bed, as a ward installs them.
    c.watch(0, 1.0, 5.0);
    let by_chair = fp(BY_CHAIR[0], BY_CHAIR[1]);
    let bedside = bed.edge.0 + Vector3::new(-0.9, 0.0, -0.7);
    let mut start = rng.random_range(5.0..40.0f32);
    while start < period - 60.0 {
        let mut v = Timeline::absent_until_in(start, period);
        let name = match rng.random_range(0..3) {
            0 => {
                // Staff tend the patient: reach, bend over the bed, crouch for something
                // dropped, reach again.
                let face = facing(bedside, bed.lie.0);
                v.walk_round(base, door, bedside).push(
                    rng.random_range(10.0..40.0),
                    hold(Action::ReachForward, bedside, face),
                );
                v.push(
                    rng.random_range(2.0..6.0),
                    hold(Action::Bending, bedside, face),
                );
                if rng.random_bool(0.5) {
                    v.push(
                        rng.random_range(2.0..5.0),
                        hold(Action::Crouching, bedside, face),
                    );
                }
                v.push(2.0, hold(Action::Standing, bedside, face)).push(
                    rng.random_range(5.0..20.0),
                    hold(Action::ReachForward, bedside, face),
                );
                v.walk_round(base, bedside, door);
                "staff"
            }
            1 => {
                // A visitor sits on the chair, then stands about and leaves.
                let spot = open_floor(rng, base);
                v.sit_on_chair(door, rng.random_range(30.0..150.0))
                    .walk_round(base, by_chair, spot);
                let act = [
                    Action::Standing,
                    Action::PhoneAtEar,
                    Action::ArmsCrossed,
                    Action::HandsOnHips,
                ][rng.random_range(0..4)];
                v.push(
                    rng.random_range(5.0..30.0),
                    hold(act, spot, facing(spot, bed.lie.0)),
                )
                .walk_round(base, spot, door);
                "visitor"
            }
            _ => {
                // Someone passes through, stopping to pick something up or reach for a shelf.
                let mut at = door;
                for _ in 0..rng.random_range(2..=4) {
                    let spot = open_floor(rng, base);
                    let act = [
                        Action::Standing,
                        Action::Bending,
                        Action::Crouching,
                        Action::ReachUp,
                        Action::ReachSide,
                    ][rng.random_range(0..5)];
                    let h = facing(at, spot);
                    v.walk_round(base, at, spot)
                        .push(rng.random_range(2.0..8.0), hold(act, spot, h));
                    at = spot;
                }
                v.walk_round(base, at, door);
                "passer"
            }
        };
        let len = v.t - start;
        c.actors
            .push(actor(name, random_body(rng)?, 0.55, v.gone()));
        // Visits sometimes overlap.
        start += rng.random_range(10.0..len + 90.0);
    }
    c.duration_s = f64::from(period) - 1.0;
    Ok(())
}

/// The suite: `per_family` scenarios of every family, seeds from `seed` on.
///
/// # Errors
/// As [`Scenario::generate`].
pub fn suite(per_family: usize, seed: u64) -> Result<Vec<Scenario>> {
    let mut v = Vec::new();
    for k in 0..per_family as u64 {
        for f in Family::ALL {
            v.push(Scenario::generate(f, seed + k)?);
        }
    }
    Ok(v)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn scenarios_are_deterministic_for_their_seed_and_vary_with_it() {
        let generate = |f: Family, seed: u64| {
            if f == Family::Quiet {
                Scenario::quiet(seed, 300.0).unwrap()
            } else {
                Scenario::generate(f, seed).unwrap()
            }
        };
        for f in Family::ALL.into_iter().chain([Family::Quiet]) {
            let a = generate(f, 3);
            let b = generate(f, 3);
            let c = generate(f, 4);
            assert_eq!(a.world, b.world, "{}", a.name);
            assert_eq!(a.truth, b.truth);
            assert_ne!(a.world, c.world, "{}", a.name);
            assert!(!a.world.actors.is_empty() && !a.world.units.is_empty());
            assert!(a.duration_s > 5.0 && a.duration_s < f64::from(a.world.period_s));
            for actor in &a.world.actors {
                // Timelines are in order and cover the ward's period.
                let s = &actor.stretches;
                assert!(
                    s.windows(2).all(|w| (w[0].end - w[1].start).abs() < 1e-4),
                    "{}",
                    a.name
                );
                assert!(
                    s.last().unwrap().end >= a.world.period_s - 1e-3,
                    "{}",
                    a.name
                );
            }
        }
    }

    #[test]
    fn true_events_are_where_the_timelines_put_them() {
        let s = Scenario::generate(Family::FallWalking, 9).unwrap();
        let [e] = s.truth[..] else {
            panic!("{:?}", s.truth)
        };
        assert_eq!(e.kind, TruthKind::Fall);
        // Standing just before the fall begins, lying on the floor once landed.
        let a = &s.world.actors[e.actor];
        assert_eq!(a.action_at(e.begins_s as f32 - 0.1), Some(Action::Standing));
        assert_eq!(a.action_at(e.at_s as f32 + 0.5), Some(Action::Falling));
        let p = a.person_at(e.at_s as f32 + 0.5).unwrap().posed(1);
        let head = p.joints[crate::world::body::joint::HEAD];
        assert!(head.y < 0.5, "head {head:?} after the landing");

        let s = Scenario::generate(Family::BedExit, 9).unwrap();
        let e = s.truth[0];
        let a = &s.world.actors[e.actor];
        assert_eq!(
            a.action_at(e.begins_s as f32 + 0.1),
            Some(Action::SitBedEdge)
        );
        assert_eq!(a.action_at(e.at_s as f32 + 0.1), Some(Action::Standing));
        assert!(Scenario::generate(Family::LookAlikes, 9)
            .unwrap()
            .truth
            .is_empty());
    }

    /// Whether floor point (x, z) lies inside the convex outline `o`.
    fn inside(o: &[[f32; 2]; 4], x: f32, z: f32) -> bool {
        let sides = (0..4).map(|i| {
            let (a, b) = (o[i], o[(i + 1) % 4]);
            (b[0] - a[0]) * (z - a[1]) - (b[1] - a[1]) * (x - a[0])
        });
        let s: Vec<f32> = sides.collect();
        s.iter().all(|v| *v >= 0.0) || s.iter().all(|v| *v <= 0.0)
    }

    #[test]
    fn the_new_falls_land_the_way_they_are_named() {
        use crate::world::body::joint;
        for seed in 1..=6 {
            for f in [Family::FallBackward, Family::FallSideways] {
                let s = Scenario::generate(f, seed).unwrap();
                let [e] = s.truth[..] else {
                    panic!("{:?}", s.truth)
                };
                let a = &s.world.actors[e.actor];
                let before = a.person_at(e.begins_s as f32 - 0.1).unwrap();
                let after = a.person_at(e.at_s as f32 + 0.5).unwrap();
                let j = after.posed(1).joints;
                assert!(
                    j[joint::HEAD].y < 0.5,
                    "{}: head {:?}",
                    s.name,
                    j[joint::HEAD]
                );
                // Where the head went, in the person's own frame before the fall.
                let h = before.heading;
                let moved = j[joint::HEAD] - before.posed(1).joints[joint::HEAD];
                let forward = moved.x * h.sin() + moved.z * h.cos();
                let sideways = moved.x * h.cos() - moved.z * h.sin();
                if f == Family::FallBackward {
                    assert!(after.pose.pitch < -1.2, "{}: on the back", s.name);
                    assert!(forward < -0.5, "{}: head {forward:.2} m forward", s.name);
                } else {
                    assert!(after.pose.roll.abs() > 1.2, "{}: on the side", s.name);
                    assert!(
                        sideways.abs() > 0.5 && sideways.abs() > forward.abs(),
                        "{}: head {sideways:.2} m sideways, {forward:.2} m forward",
                        s.name
                    );
                }
            }
            // Off the bed's edge onto the floor beside it: a fall and a bed exit.
            let s = Scenario::generate(Family::FallFromBed, seed).unwrap();
            let kinds: Vec<TruthKind> = s.truth.iter().map(|e| e.kind).collect();
            assert_eq!(kinds, [TruthKind::BedExit, TruthKind::Fall], "{}", s.name);
            let a = &s.world.actors[0];
            assert_eq!(
                a.action_at(s.truth[1].begins_s as f32 - 0.1),
                Some(Action::SitBedEdge)
            );
            let j = a
                .person_at(s.truth[1].at_s as f32 + 0.5)
                .unwrap()
                .posed(1)
                .joints;
            let torso = j[joint::TORSO];
            assert!(
                j[joint::HEAD].y < 0.5,
                "{}: head {:?}",
                s.name,
                j[joint::HEAD]
            );
            assert!(
                !inside(&s.world.beds[0], torso.x, torso.z),
                "{}: torso {torso:?} on the bed",
                s.name
            );
        }
    }

    #[test]
    fn the_floor_look_alikes_lie_on_their_mat_and_the_cabinet_stands_clear() {
        use crate::world::body::joint;
        for seed in 1..=6 {
            let s = Scenario::generate(Family::LookAlikesFloor, seed).unwrap();
            assert!(s.truth.is_empty());
            let [mat] = s.world.mats[..] else {
                panic!("{:?}", s.world.mats)
            };
            let r = &s.world.room;
            for c in mat {
                assert!(c[0] > r.min.x && c[0] < r.max.x && c[1] > r.min.z && c[1] < r.max.z);
                assert!(!inside(&s.world.beds[0], c[0], c[1]), "{}", s.name);
            }
            let a = &s.world.actors[0];
            let kinds = [
                Action::Kneeling,
                Action::Crouching,
                Action::SitFloor,
                Action::LieFloor,
            ];
            let (mut seen, mut prev) = (Vec::new(), None);
            for k in 0..600 {
                let act = a.action_at(k as f32 * 0.1);
                if act != prev && act.is_some_and(|x| kinds.contains(&x)) {
                    seen.extend(act);
                }
                prev = act;
            }
            // Kneels (off the mat), then crouch, sit, lie, sit, crouch on it.
            assert_eq!(seen.len(), 6, "{}: {seen:?}", s.name);
            let lying = a
                .stretches
                .iter()
                .find(|st| matches!(st.doing, Doing::Perform { .. }))
                .unwrap();
            // Getting down on purpose goes down: the head never rises far on the way (a blend
            // through standing would make a fall-like drop after it).
            let head_at = |t: f32| a.person_at(t).unwrap().posed(1).joints[joint::HEAD].y;
            let crouch = a
                .stretches
                .iter()
                .rev()
                .find(|st| {
                    st.end <= lying.start
                        && matches!(
                            st.doing,
                            Doing::Hold {
                                action: Action::Crouching,
                                ..
                            }
                        )
                })
                .unwrap();
            let (mut low, mut t) = (head_at(crouch.start + BLEND_S), crouch.start + BLEND_S);
            while t < lying.start + 2.0 {
                let h = head_at(t);
                assert!(
                    h < low + 0.15,
                    "{}: the head rises to {h:.2} m at {t:.1} s",
                    s.name
                );
                low = low.min(h);
                t += 0.05;
            }
            let j = a
                .person_at(0.5 * (lying.start + lying.end))
                .unwrap()
                .posed(1)
                .joints;
            assert!(
                j[joint::HEAD].y < 0.4,
                "{}: head {:?}",
                s.name,
                j[joint::HEAD]
            );
            // The body on the mat (the hands may reach past it).
            let hands_and_elbows = [joint::R_HAND, joint::L_HAND, joint::R_ELBOW, joint::L_ELBOW];
            for (i, p) in j.iter().enumerate() {
                if !hands_and_elbows.contains(&i) {
                    assert!(
                        inside(&mat, p.x, p.z),
                        "{}: joint {i} {p:?} off the mat",
                        s.name
                    );
                }
            }

            let s = Scenario::generate(Family::BehindFurniture, seed).unwrap();
            let extra = s.world.furniture.len() - Ward::standard().unwrap().furniture.len();
            assert_eq!(extra, 2, "{}: the cabinet's body and top", s.name);
            let worker = &s.world.actors[0];
            for k in 0..400 {
                let Some(p) = worker.person_at(k as f32 * 0.1) else {
                    continue;
                };
                let torso = p.posed(1).joints[joint::TORSO];
                assert!(
                    !inside(&s.world.beds[0], torso.x, torso.z),
                    "{}: in the bed",
                    s.name
                );
            }
        }
    }

    /// The actor's joints at timeline time `t` in the image of unit `i`, counted with the
    /// ward's own test ([`Ward::in_unit_view`], no margin).
    fn joints_in_view(s: &Scenario, actor: usize, t: f64, i: usize) -> usize {
        let truth = s.world.truth_at(Ward::EMPTY_S + t as f32);
        let Some(g) = truth.iter().find(|g| g.actor == actor) else {
            return 0;
        };
        g.joints
            .iter()
            .filter(|j| s.world.in_unit_view(j, i, Intrinsics::itop()))
            .count()
    }

    #[test]
    fn the_two_bed_ward_and_the_bathroom_door_do_what_they_are_named() {
        use crate::sim::ward_site::site_toml;
        for seed in 1..=8 {
            let s = Scenario::generate(Family::TwoBedWard, seed).unwrap();
            assert_eq!(s.world.beds.len(), 2, "{}", s.name);
            let [e] = s.truth[..] else {
                panic!("{}: {:?}", s.name, s.truth)
            };
            let (leaver, stays) = (e.actor, 1 - e.actor);
            assert_eq!((e.kind, e.bed), (TruthKind::BedExit, Some(leaver)));
            // Each patient lies in their own bed; the one who stays lies there throughout.
            for (k, bed) in s.world.beds.iter().enumerate() {
                let torso = s.world.actors[k].person_at(1.0).unwrap().posed(1).joints[joint::TORSO];
                assert!(inside(bed, torso.x, torso.z), "{}: patient {k}", s.name);
            }
            let mut t = 0.0;
            while t < s.duration_s as f32 {
                assert_eq!(
                    s.world.actors[stays].action_at(t),
                    Some(Action::LieBed),
                    "{} at {t}",
                    s.name
                );
                t += 0.5;
            }
            let a = &s.world.actors[leaver];
            assert_eq!(a.action_at(e.at_s as f32 + 0.1), Some(Action::Standing));
            // The site names the second bed's zone, as the alarm must.
            let site = host::site::Site::parse(
                &site_toml(&s.world, s.world.units.len(), s.bed_exit_level),
                std::path::Path::new("site.toml"),
            )
            .unwrap();
            let beds: Vec<&str> = site
                .zones
                .iter()
                .filter(|z| z.kind == host::site::ZoneKind::Bed)
                .map(|z| z.name.as_str())
                .collect();
            assert_eq!(beds, ["bed", "bed-2"]);

            let s = Scenario::generate(Family::BathroomDoor, seed).unwrap();
            let a = &s.world.actors[0];
            assert_eq!(s.truth[0].kind, TruthKind::BedExit);
            // Gone into the bathroom for a while, from its door, and back out of it.
            let stand = s.truth[0].at_s as f32;
            let gone: Vec<f32> = (0..400)
                .map(|i| i as f32 * 0.1)
                .filter(|&t| t > stand && a.person_at(t).is_none())
                .collect();
            let (first, last) = (gone[0], gone[gone.len() - 1]);
            assert!(last - first > 7.0, "{}: in for {first}-{last}", s.name);
            for t in [first - 0.3, last + 0.3] {
                let torso = a.person_at(t).unwrap().posed(1).joints[joint::TORSO];
                let at_door = (torso.x - BATHROOM_DOOR[0]).hypot(torso.z - BATHROOM_DOOR[1]);
                assert!(at_door < 0.3, "{}: {at_door} m from the door", s.name);
            }
            if let Some(f) = s.truth.iter().find(|e| e.kind == TruthKind::Fall) {
                assert!(f.begins_s > f64::from(last));
                let j = a.person_at(f.at_s as f32 + 0.5).unwrap().posed(1).joints;
                let (head, r) = (j[joint::HEAD], &s.world.room);
                assert!(head.y < 0.5, "{}: head {head:?}", s.name);
                assert!(
                    head.x > r.min.x && head.x < r.max.x && head.z > r.min.z && head.z < r.max.z
                );
            }
        }
    }

    #[test]
    fn the_aisle_is_a_long_room_of_shelves_walked_end_to_end() {
        for seed in 1..=8 {
            let s = Scenario::generate(Family::Aisle, seed).unwrap();
            let (w, r) = (&s.world, &s.world.room);
            assert!((r.max.x - r.min.x - AISLE_LENGTH_M).abs() < 1e-4);
            assert!((r.max.z - r.min.z - AISLE_WIDTH_M).abs() < 1e-4);
            assert!(w.beds.is_empty() && s.truth.is_empty());
            assert_eq!(w.furniture.len(), 2 * 7 * 2, "{}: shelving", s.name);
            assert!((5..=10).contains(&w.actors.len()));
            // The units in a row down the middle.
            for u in &w.units {
                let p = u.translation.vector;
                assert!((p.z - AISLE_WIDTH_M / 2.0).abs() < 0.2, "{}: {p:?}", s.name);
            }
            // Everyone walks (nearly) its whole length, on the floor between the shelves.
            for a in &w.actors {
                let xs: Vec<f32> = (0..1200)
                    .filter_map(|i| a.person_at(i as f32 * 0.05))
                    .map(|p| {
                        let t = p.posed(1).joints[joint::TORSO];
                        assert!(t.z > SHELF_DEPTH_M && t.z < AISLE_WIDTH_M - SHELF_DEPTH_M);
                        t.x
                    })
                    .collect();
                let span = xs.iter().fold(f32::MIN, |m, &x| m.max(x))
                    - xs.iter().fold(f32::MAX, |m, &x| m.min(x));
                assert!(span > 8.5, "{}: {} walks {span} m", s.name, a.name);
            }
        }
    }

    #[test]
    fn every_true_event_happens_whole_in_a_units_view() {
        for seed in 1..=12 {
            for f in Family::ALL {
                let s = Scenario::generate(f, seed).unwrap();
                for e in &s.truth {
                    // From just before it begins to the moment it is measured from and on.
                    let mut t = e.begins_s - 0.5;
                    while t <= e.at_s + 2.0 {
                        let best = (0..s.world.units.len())
                            .map(|i| joints_in_view(&s, e.actor, t, i))
                            .max()
                            .unwrap_or(0);
                        assert_eq!(best, 15, "{} at {t:.2} s: {e:?}", s.name);
                        t += 0.5;
                    }
                }
            }
        }
    }

    #[test]
    fn quiet_hours_have_no_true_event_and_keep_the_patient_in_bed_in_view() {
        for seed in 1..=4 {
            let s = Scenario::quiet(seed, 600.0).unwrap();
            assert!(s.truth.is_empty());
            assert_eq!(s.world.period_s, 600.0);
            assert!(s.duration_s > 590.0, "{}", s.duration_s);
            // Visitors come and go over the ten minutes.
            assert!(s.world.actors.len() >= 4, "{} actors", s.world.actors.len());
            let patient = &s.world.actors[0];
            for t in [2.0, 100.0, 400.0] {
                let a = patient.action_at(t).unwrap();
                assert!(
                    matches!(a, Action::LieBed | Action::SitBedEdge),
                    "{a:?} at {t}"
                );
                if s.bed_exit_level == "rising" {
                    assert_eq!(a, Action::LieBed, "a patient of a rising alarm stays lying");
                }
            }
            let seen = (0..s.world.units.len()).map(|i| joints_in_view(&s, 0, 3.0, i));
            assert_eq!(seen.max(), Some(15), "{}", s.name);
        }
    }

    #[test]
    fn nobody_but_the_patient_walks_through_the_bed_in_the_quiet_hours() {
        // Visitors, staff and passers-by walk round the bed (and the patient in it), as people
        // do; a way straight through it would put them on top of the patient.
        for seed in 1..=30 {
            let s = Scenario::quiet(seed, 600.0).unwrap();
            let bed = bed_boxes(&s.world, 0.0)[0];
            for k in 0..1200 {
                let t = Ward::EMPTY_S + k as f32 * 0.5;
                for g in s.world.truth_at(t).iter().filter(|g| g.actor != 0) {
                    let p = g.joints[joint::TORSO];
                    let inside = p.x > bed[0] && p.x < bed[1] && p.z > bed[2] && p.z < bed[3];
                    assert!(
                        !inside,
                        "{}: actor {} in the bed at {t} s ({p:?})",
                        s.name, g.actor
                    );
                }
            }
        }
    }
}

#[cfg(test)]
mod facing_tests {
    use super::*;
    use crate::sim::score::truth_in_host;

    /// The host turns a walking track whose right x up points against its motion
    /// (`host::fusion`): the world's people face where they walk by that rule (its frames,
    /// like ITOP's camera, have X right, Y up, Z forward).
    #[test]
    fn the_worlds_walkers_face_where_they_go_with_right_cross_up_in_the_host_frame() {
        let s = Scenario::generate(Family::Crossing, 5).unwrap();
        let mut checked = 0;
        for k in 0..200 {
            let t = Ward::EMPTY_S + k as f32 * 0.1;
            let (a, b) = (s.world.truth_at(t), s.world.truth_at(t + 0.1));
            let (ha, hb) = (truth_in_host(&a), truth_in_host(&b));
            for (i, g) in a.iter().enumerate() {
                if g.action != Action::Walking {
                    continue;
                }
                let Some(j) = b.iter().position(|h| h.actor == g.actor) else {
                    continue;
                };
                let v = |x: [f64; 3]| Vector3::new(x[0], x[1], x[2]);
                let p = &ha[i];
                let hips = (v(p[joint::R_HIP]) + v(p[joint::L_HIP])) / 2.0;
                let up = v(p[joint::NECK]) - hips;
                let right = (v(p[joint::R_SHOULDER]) - v(p[joint::L_SHOULDER]))
                    + (v(p[joint::R_HIP]) - v(p[joint::L_HIP]));
                let forward = right.cross(&up);
                let motion = v(hb[j][joint::TORSO]) - v(p[joint::TORSO]);
                if motion.xy().norm() < 0.05 {
                    continue;
                }
                assert!(
                    forward.xy().dot(&motion.xy()) > 0.0,
                    "{} walks backwards by its sides at {t}",
                    g.actor
                );
                checked += 1;
            }
        }
        assert!(checked > 100, "{checked} walking moments");
    }
}
