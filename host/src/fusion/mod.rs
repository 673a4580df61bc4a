//! Multi-view fusion and tracking: every view's skeletons in the world frame, associated to
//! tracks, filtered joint by joint, with a lifecycle and stable ids.
//!
//! This module owns the tracks. Its input is one [`ViewFrame`] at a time, in arrival order,
//! with capture times already on the host clock (the ingest's job); its output is a
//! [`FusedUpdate`] per frame for consumers (logging today; events, dashboard, recording later).
//!
//! Per frame:
//! 1. Each person's joints go from millimetres in the camera frame to metres in the world,
//!    each with a measurement variance from the measured error model of a view
//!    ([`view_error`]: by joint, visibility and the person's angle off the unit's optical
//!    axis) and where in the unit's image it lies (a joint placed at or past the image's edge
//!    is the model's guess; a person half out of the image is a poor measurement of every
//!    joint).
//! 2. Association is global (Hungarian) on the Mahalanobis distance between each person's and
//!    each track's ground-plane centroid, predicted to the frame's capture time, gated by a
//!    chi-square bound and a hard distance.
//! 3. Matched tracks run one constant-velocity Kalman update per joint, every variance of a
//!    view that disagrees with the track as a whole grown (a robust weight per view). Views are not
//!    synchronised: each frame updates the tracks at its own capture time, and a frame older
//!    than a track's state is moved forward along the track's velocity instead of rewinding.
//! 4. Bone lengths are learnt per track and enforced softly after each update, moving each end
//!    of a bone in proportion to its uncertainty.
//! 5. Lifecycle: tentative until enough hits, confirmed, lost when unseen, deleted later;
//!    a track lost at a door into a room no unit sees (a site's `bathroom` zone) is away and
//!    kept far longer, for the person who comes back out of that door. Two
//!    tracks that sit on one spot without ever being seen apart by one view are one person
//!    seen twice (the duplicate-at-the-camera-boundary failure of earlier systems) and are
//!    merged into the older id.

pub mod hungarian;
pub mod kalman;
pub mod view_error;

use std::collections::HashMap;

use nalgebra::{Isometry3, Point2, Point3};
use protocol::{Joint, UnitId, VisibilityMask, BONES, JOINT_COUNT};

use crate::ingest::ViewFrame;
use crate::site::{point_in_polygon, Site, ZoneKind};
use kalman::JointFilter;
use view_error::{off_axis_deg, ViewErrorModel};

/// A track's id: unique for the life of the host process, never reused.
pub type TrackId = u64;

/// Where a track is in its life.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, serde::Serialize, serde::Deserialize)]
pub enum TrackState {
    /// Seen too few times to be trusted as a person.
    Tentative,
    /// A person, being seen.
    Confirmed,
    /// A confirmed person not seen for a while; still predicted and matched.
    Lost,
    /// Gone; the id will not come back.
    Deleted,
}

impl TrackState {
    /// Lower-case name for logs.
    pub const fn name(self) -> &'static str {
        match self {
            TrackState::Tentative => "tentative",
            TrackState::Confirmed => "confirmed",
            TrackState::Lost => "lost",
            TrackState::Deleted => "deleted",
        }
    }
}

/// A change of a track's life, reported in the update where it happened.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Lifecycle {
    /// A new tentative track.
    Created(TrackId),
    /// Tentative to confirmed.
    Confirmed(TrackId),
    /// Confirmed to lost.
    Lost(TrackId),
    /// Lost to confirmed again.
    Recovered(TrackId),
    /// Deleted (timed out).
    Deleted(TrackId),
    /// `from` was a duplicate of `into` and is gone.
    Merged {
        /// The removed duplicate.
        from: TrackId,
        /// The surviving track.
        into: TrackId,
    },
}

/// Fusion tuning. The defaults follow OpenPTrack's published parameters where it has one.
#[derive(Debug, Clone, PartialEq)]
pub struct FusionConfig {
    /// Hard gate: a person further than this (ground plane) from a track never matches it, m.
    pub gate_m: f64,
    /// Chi-square gate on the squared Mahalanobis distance (2 degrees of freedom, p = 0.999).
    pub gate_chi2: f64,
    /// Standard deviation added to every association distance: how far apart two views'
    /// centroids of one person can be (calibration, model bias), m.
    pub assoc_floor_m: f64,
    /// Largest standard deviation of a track's place that association allows for, m. A
    /// track whose recent views all disagreed with it (down-weighted as a whole: arms
    /// reaching into the image from someone outside it) knows its place ever less;
    /// uncapped, its distance to anyone shrinks toward nothing and it takes the measurement
    /// of a well-placed track nearer the person (a patient sitting up in bed, whose place
    /// moves half a metre). About a body's width: past it, a track's spread no longer says
    /// whom it may be.
    pub assoc_track_sigma_cap_m: f64,
    /// A person with a lower score does not start a track (but may update one).
    pub new_track_min_score: u8,
    /// Usable joints a person needs to take part at all.
    pub min_joints: u32,
    /// Updates after which a tentative track is confirmed.
    pub confirm_hits: u32,
    /// A tentative track not confirmed within this long is deleted, us.
    pub tentative_timeout_us: i64,
    /// A confirmed track not updated for this long is lost, us.
    pub lost_after_us: i64,
    /// A track not updated for this long is deleted, us.
    pub delete_after_us: i64,
    /// ... unless it was lost at a door into a room no unit sees (a `bathroom` zone): then it
    /// is away, kept this long for whoever comes out of that door next, us.
    pub away_hold_us: i64,
    /// Two tracks closer than this (ground plane) are merge candidates, m.
    pub merge_m: f64,
    /// ... and are merged after staying that close for this long, us.
    pub merge_hold_us: i64,
    /// Two tracks whose heads are both below this (people lying or sitting on the floor) ...
    pub low_head_m: f64,
    /// ... are merge candidates this far apart, m: views of a body lying on the floor
    /// disagree most on where it is (0.35 m between two pairs of units in the suite's falls).
    pub merge_low_m: f64,
    /// Two tracks matched by one view frame within this long are known to be two people, us
    /// ...
    pub apart_memory_us: i64,
    /// ... unless their body cores coincide, within this on average, m (two bodies cannot
    /// fill one space; people side by side are 0.3 m or more apart).
    pub coincide_m: f64,
    /// What a view's joints are worth: their error by joint, visibility and the person's
    /// angle off the unit's optical axis, measured in the ward suite.
    pub view_error: ViewErrorModel,
    /// Acceleration spectral density of body-core joints (head, neck, shoulders, torso, hips), m²/s³.
    pub q_core: f64,
    /// ... of elbows and knees.
    pub q_mid: f64,
    /// ... of hands and feet.
    pub q_end: f64,
    /// A joint no view saw within this long is reported as predicted, us.
    pub seen_within_us: i64,
    /// Bone lengths are enforced once learnt from this many frames.
    pub bone_min_samples: u32,
    /// Frames older than the newest capture time by more than this are dropped, us.
    pub max_lateness_us: i64,
    /// A joint's variance grows by this times the square of how far past 3/4 of the way from
    /// the image centre to its edge the unit placed it (in quarters of that way): 1x inside,
    /// 1 + this at the edge, more beyond it (a joint outside the image is the model's guess).
    /// Needs the frame's intrinsics (its unit's `Hello`).
    pub edge_gain: f64,
    /// A view's joints all grow by (1 + this x the share of its joints outside the image)²:
    /// a person half out of the image is a poor measurement of every joint.
    pub truncation_gain: f64,
    /// A view's joints all grow by (255 / its score) to this power: the unit's own word
    /// that the region is small or cut by its image's border (`protocol::Person::score`).
    pub score_power: f64,
    /// A view whose joints' mean squared residual against the track (per axis, in units of
    /// the predicted variance plus the measurement's) exceeds this has every variance grown
    /// by the square of the excess (a view that disagrees as a whole counts for little). The
    /// measured error model makes a view that fits its track about 1 on average, so any
    /// excess counts against it.
    pub robust_chi2: f64,
    /// A view's skeleton whose residual against its track, with left and right exchanged,
    /// is below this share of its residual as sent has its sides exchanged (seen from the
    /// ceiling, the model often takes a person's left for their right).
    pub mirror_ratio: f64,
    /// A track moving faster than this over the floor (and not falling) is walking, and faces
    /// where it goes, m/s.
    pub walking_mps: f64,
    /// A walking track whose left and right make it face backwards for this long has them the
    /// wrong way round and exchanges them, us.
    pub backwards_hold_us: i64,
    /// A track lost while walking may take back someone first seen ahead on its way, up to
    /// this far per second unseen beyond `gate_m` (the gap between two units' views), m/s ...
    pub handoff_mps: f64,
    /// ... within this of its line of walk, m ...
    pub handoff_m: f64,
    /// ... for this long after its last update, us; a confirmed track no view updated for
    /// `handoff_idle_us` may, before it is lost.
    pub handoff_within_us: i64,
    /// See `handoff_within_us`, us.
    pub handoff_idle_us: i64,
}

impl Default for FusionConfig {
    fn default() -> Self {
        FusionConfig {
            gate_m: 1.0,
            gate_chi2: 13.816,
            assoc_floor_m: 0.15,
            assoc_track_sigma_cap_m: 0.3,
            new_track_min_score: 64,
            min_joints: 4,
            confirm_hits: 3,
            tentative_timeout_us: 1_200_000,
            lost_after_us: 600_000,
            delete_after_us: 8_000_000,
            away_hold_us: 3_600_000_000,
            merge_m: 0.3,
            merge_hold_us: 300_000,
            low_head_m: 0.8,
            merge_low_m: 0.7,
            apart_memory_us: 2_000_000,
            coincide_m: 0.15,
            view_error: ViewErrorModel::default(),
            q_core: 1.0,
            q_mid: 8.0,
            q_end: 20.0,
            seen_within_us: 150_000,
            bone_min_samples: 15,
            max_lateness_us: 500_000,
            edge_gain: 20.0,
            truncation_gain: 4.0,
            score_power: 2.0,
            robust_chi2: 1.0,
            mirror_ratio: 0.5,
            walking_mps: 0.6,
            backwards_hold_us: 1_000_000,
            handoff_mps: 2.0,
            handoff_m: 0.5,
            handoff_within_us: 2_000_000,
            handoff_idle_us: 200_000,
        }
    }
}

/// What fusion did with its input, counted.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq)]
pub struct FusionStats {
    /// View frames fused.
    pub frames: u64,
    /// People in those frames.
    pub people: u64,
    /// People matched to an existing track.
    pub matched: u64,
    /// Frames from units the site file does not place (dropped).
    pub unplaced: u64,
    /// Frames later than [`FusionConfig::max_lateness_us`] (dropped).
    pub late: u64,
    /// People with too few usable joints (ignored).
    pub too_few_joints: u64,
    /// Tracks started.
    pub created: u64,
    /// Duplicate tracks merged away.
    pub merged: u64,
    /// Views whose left and right were exchanged to fit their track.
    pub sides_exchanged: u64,
    /// Tracks that exchanged their own left and right, walking backwards by them.
    pub tracks_turned: u64,
}

/// One track as reported to consumers.
#[derive(Debug, Clone, PartialEq)]
pub struct TrackSnapshot {
    /// Stable id.
    pub id: TrackId,
    /// Life state.
    pub state: TrackState,
    /// Host time of this state, us.
    pub time_us: i64,
    /// Joint positions, world metres, ITOP order.
    pub joints: [[f64; 3]; JOINT_COUNT],
    /// Per-joint position standard deviation, m.
    pub sigma_m: [f64; JOINT_COUNT],
    /// Joints some view saw recently; the others are predicted.
    pub observed: VisibilityMask,
    /// Velocity of the torso, m/s.
    pub velocity: [f64; 3],
    /// Units that updated the track in the last second.
    pub units: Vec<UnitId>,
    /// Updates so far.
    pub hits: u32,
}

impl TrackSnapshot {
    /// Whether joint `j` is a prediction only (no view saw it recently).
    pub fn is_predicted(&self, j: Joint) -> bool {
        !self.observed.is_visible(j)
    }

    /// Ground-plane position (mean of the body-core joints), m.
    pub fn floor_position(&self) -> [f64; 2] {
        let mut s = [0.0; 2];
        for j in CORE {
            s[0] += self.joints[j.index()][0];
            s[1] += self.joints[j.index()][1];
        }
        [s[0] / CORE.len() as f64, s[1] / CORE.len() as f64]
    }
}

/// What one view frame changed.
#[derive(Debug, Clone, PartialEq, Default)]
pub struct FusedUpdate {
    /// Capture time of the frame on the host clock, us.
    pub time_us: i64,
    /// The unit whose frame this was.
    pub unit: Option<UnitId>,
    /// The tracks this frame updated or created, after the update.
    pub tracks: Vec<TrackSnapshot>,
    /// Lifecycle changes, in order.
    pub changes: Vec<Lifecycle>,
}

/// The joints whose mean is a person's ground-plane position.
const CORE: [Joint; 6] = [
    Joint::Neck,
    Joint::RShoulder,
    Joint::LShoulder,
    Joint::Torso,
    Joint::RHip,
    Joint::LHip,
];

#[derive(Debug, Clone, Copy)]
struct UnitView {
    pose: Isometry3<f64>,
    max_range_m: f64,
    noise_var_scale: f64,
}

/// One person in one view, in the world frame.
#[derive(Debug, Clone, Copy)]
struct Observation {
    pos: [[f64; 3]; JOINT_COUNT],
    /// Measurement variance per joint; `None` for joints not usable.
    var: [Option<f64>; JOINT_COUNT],
    visible: VisibilityMask,
    /// Core joints present (bit per joint index).
    core_mask: u16,
    centroid: [f64; 2],
    centroid_var: f64,
    score: u8,
}

#[derive(Debug, Clone, Copy, Default, serde::Serialize, serde::Deserialize, PartialEq)]
struct BoneStat {
    mean: f64,
    n: u32,
}

#[derive(Debug, Clone, serde::Serialize, serde::Deserialize, PartialEq)]
struct Track {
    id: TrackId,
    state: TrackState,
    created_us: i64,
    /// Time of the filter state.
    t_us: i64,
    last_update_us: i64,
    hits: u32,
    joints: [JointFilter; JOINT_COUNT],
    last_seen_us: [i64; JOINT_COUNT],
    bones: [BoneStat; JOINT_COUNT - 1],
    units: Vec<(UnitId, i64)>,
    /// Other tracks one view frame matched together with this one, and when.
    apart: Vec<(TrackId, i64)>,
    /// A track sitting on this one, and since when.
    merge_with: Option<(TrackId, i64)>,
    /// Since when the track walks backwards by its own left and right.
    #[serde(default)]
    backwards_since_us: Option<i64>,
}

fn q_of(cfg: &FusionConfig, j: usize) -> f64 {
    match Joint::from_index(j) {
        Some(Joint::RElbow | Joint::LElbow | Joint::RKnee | Joint::LKnee) => cfg.q_mid,
        Some(Joint::RHand | Joint::LHand | Joint::RFoot | Joint::LFoot) => cfg.q_end,
        _ => cfg.q_core,
    }
}

impl Track {
    fn centroid_over(&self, mask: u16, dt: f64) -> [f64; 2] {
        let (mut s, mut n) = ([0.0; 2], 0.0);
        for j in CORE {
            if mask & (1 << j.index()) != 0 {
                let f = &self.joints[j.index()];
                s[0] += f.pos[0] + f.vel[0] * dt;
                s[1] += f.pos[1] + f.vel[1] * dt;
                n += 1.0;
            }
        }
        if n == 0.0 {
            return [f64::NAN; 2];
        }
        [s[0] / n, s[1] / n]
    }

    /// Where on the floor the track was last placed (its body core, without its motion).
    fn resting(&self) -> [f64; 2] {
        self.centroid_over(u16::MAX, 0.0)
    }

    fn snapshot(&self, cfg: &FusionConfig) -> TrackSnapshot {
        let mut joints = [[0.0; 3]; JOINT_COUNT];
        let mut sigma = [0.0; JOINT_COUNT];
        let mut seen = [false; JOINT_COUNT];
        for j in 0..JOINT_COUNT {
            joints[j] = self.joints[j].pos;
            sigma[j] = self.joints[j].pos_var().max(0.0).sqrt();
            seen[j] = self.t_us - self.last_seen_us[j] <= cfg.seen_within_us;
        }
        let mut units: Vec<UnitId> = self
            .units
            .iter()
            .filter(|(_, t)| self.t_us - t <= 1_000_000)
            .map(|(u, _)| *u)
            .collect();
        units.sort_unstable();
        TrackSnapshot {
            id: self.id,
            state: self.state,
            time_us: self.t_us,
            joints,
            sigma_m: sigma,
            observed: VisibilityMask::from_flags(&seen),
            velocity: self.joints[Joint::Torso.index()].vel,
            units,
            hits: self.hits,
        }
    }
}

/// What the tracker knows, saved so a restarted host continues its tracks with their ids.
#[derive(Debug, Clone, PartialEq, serde::Serialize, serde::Deserialize)]
pub struct FusionState {
    tracks: Vec<Track>,
    next_id: TrackId,
    now_us: i64,
    last_capture: Vec<(UnitId, i64, Vec<TrackId>)>,
}

impl FusionState {
    /// The newest capture time it had fused, us.
    pub fn time_us(&self) -> i64 {
        self.now_us
    }

    /// Its tracks' ids.
    pub fn track_ids(&self) -> Vec<TrackId> {
        self.tracks.iter().map(|t| t.id).collect()
    }
}

/// The tracker: all tracks of a site.
#[derive(Debug)]
pub struct Fusion {
    cfg: FusionConfig,
    units: HashMap<UnitId, UnitView>,
    /// Floor outlines of the site's doors into rooms no unit sees (its `bathroom` zones).
    away_doors: Vec<Vec<Point2<f64>>>,
    tracks: Vec<Track>,
    next_id: TrackId,
    /// Newest capture time fused so far.
    now_us: i64,
    stats: FusionStats,
    /// Per unit, the capture time of its last frame and the tracks that frame updated: a unit
    /// sends more than 4 people as several frames of one capture time, and the people of one
    /// capture are distinct, so a later part may not update those tracks again.
    last_capture: HashMap<UnitId, (i64, Vec<TrackId>)>,
    // Scratch space kept between frames so the hot path does not allocate for it.
    obs: Vec<Observation>,
    costs: Vec<f64>,
}

impl Fusion {
    /// A tracker for the units `site` places.
    pub fn new(site: &Site, cfg: FusionConfig) -> Self {
        Fusion {
            cfg,
            units: Self::views(site),
            away_doors: Self::away_doors(site),
            tracks: Vec::new(),
            next_id: 1,
            now_us: i64::MIN,
            stats: FusionStats::default(),
            last_capture: HashMap::new(),
            obs: Vec::new(),
            costs: Vec::new(),
        }
    }

    fn views(site: &Site) -> HashMap<UnitId, UnitView> {
        site.units
            .iter()
            .map(|u| {
                (
                    u.id,
                    UnitView {
                        pose: u.camera_to_world,
                        max_range_m: u.max_range_m,
                        noise_var_scale: u.noise_scale * u.noise_scale,
                    },
                )
            })
            .collect()
    }

    fn away_doors(site: &Site) -> Vec<Vec<Point2<f64>>> {
        site.zones
            .iter()
            .filter(|z| z.kind == ZoneKind::Bathroom)
            .map(|z| z.polygon.clone())
            .collect()
    }

    /// Which away door (index into `away_doors`) a lost track at floor point `p` went
    /// through, if any.
    fn away_door_at(&self, p: [f64; 2]) -> Option<usize> {
        door_at(&self.away_doors, p)
    }

    /// What to save.
    pub fn state(&self) -> FusionState {
        let mut last_capture: Vec<_> = self
            .last_capture
            .iter()
            .map(|(u, (t, ids))| (*u, *t, ids.clone()))
            .collect();
        last_capture.sort_by_key(|(u, _, _)| *u);
        FusionState {
            tracks: self.tracks.clone(),
            next_id: self.next_id,
            now_us: self.now_us,
            last_capture,
        }
    }

    /// Resumes from `state`: its tracks, with their ids, and the ids after them.
    pub fn restore(&mut self, state: FusionState) {
        self.tracks = state.tracks;
        self.next_id = self.next_id.max(state.next_id);
        self.now_us = self.now_us.max(state.now_us);
        self.last_capture = state
            .last_capture
            .into_iter()
            .map(|(u, t, ids)| (u, (t, ids)))
            .collect();
    }

    /// Takes the unit placements of `site` (a reloaded site file); every track stays. Frames
    /// of a unit the site no longer places are dropped from now on.
    pub fn reload(&mut self, site: &Site) {
        self.units = Self::views(site);
        self.away_doors = Self::away_doors(site);
    }

    /// The configuration.
    pub fn config(&self) -> &FusionConfig {
        &self.cfg
    }

    /// Counters.
    pub fn stats(&self) -> FusionStats {
        self.stats
    }

    /// Every live track, in id order.
    pub fn tracks(&self) -> Vec<TrackSnapshot> {
        let mut v: Vec<TrackSnapshot> = self.tracks.iter().map(|t| t.snapshot(&self.cfg)).collect();
        v.sort_by_key(|t| t.id);
        v
    }

    /// Advances lifecycles to host time `now_us` without a frame (called periodically, so
    /// tracks age out when no unit sends anything).
    pub fn tick(&mut self, now_us: i64) -> Vec<Lifecycle> {
        let mut changes = Vec::new();
        if now_us > self.now_us {
            self.now_us = now_us;
        }
        self.maintain(&mut changes);
        changes
    }

    /// Fuses one view frame.
    pub fn update(&mut self, frame: &ViewFrame) -> FusedUpdate {
        let mut out = FusedUpdate {
            time_us: frame.capture_us,
            unit: Some(frame.unit),
            ..FusedUpdate::default()
        };
        let Some(view) = self.units.get(&frame.unit).copied() else {
            self.stats.unplaced += 1;
            return out;
        };
        let t = frame.capture_us;
        if self.now_us != i64::MIN && t < self.now_us - self.cfg.max_lateness_us {
            self.stats.late += 1;
            return out;
        }
        self.stats.frames += 1;
        self.now_us = self.now_us.max(t);
        self.maintain(&mut out.changes);

        self.observe(frame, &view);
        let n = self.obs.len();
        let m = self.tracks.len();

        // Association cost: squared Mahalanobis distance of the ground-plane centroids.
        self.costs.clear();
        self.costs.resize(n * m, hungarian::FORBIDDEN);
        let floor2 = self.cfg.assoc_floor_m * self.cfg.assoc_floor_m;
        let gate2 = self.cfg.gate_m * self.cfg.gate_m;
        let cap2 = self.cfg.assoc_track_sigma_cap_m * self.cfg.assoc_track_sigma_cap_m;
        // The tracks earlier parts of this same capture updated (a unit seeing more than 4
        // people); the unit's list is reused from frame to frame, not reallocated.
        let mut capture = match self.last_capture.remove(&frame.unit) {
            Some((at, ids)) if at == t => ids,
            Some((_, mut ids)) => {
                ids.clear();
                ids
            }
            None => Vec::new(),
        };
        for (i, o) in self.obs.iter().enumerate() {
            for (k, tr) in self.tracks.iter().enumerate() {
                if capture.contains(&tr.id) {
                    continue;
                }
                let dt = ((t - tr.t_us) as f64 / 1e6).max(0.0);
                let c = tr.centroid_over(o.core_mask, dt);
                let d2 = (c[0] - o.centroid[0]).powi(2) + (c[1] - o.centroid[1]).powi(2);
                if d2.is_nan() || d2 > gate2 {
                    continue;
                }
                let torso = &tr.joints[Joint::Torso.index()];
                let var =
                    torso.predicted_var(dt, self.cfg.q_core).min(cap2) + o.centroid_var + floor2;
                self.costs[i * m + k] = d2 / var;
            }
        }
        let mut assignment = hungarian::assign(&self.costs, n, m, self.cfg.gate_chi2);
        self.recover_lost(&mut assignment, &capture, t);

        let mut touched: Vec<usize> = Vec::with_capacity(n);
        for (i, a) in assignment.iter().enumerate() {
            let o = self.obs[i];
            match a {
                Some(k) => {
                    self.stats.matched += 1;
                    let cfg = &self.cfg;
                    let tr = &mut self.tracks[*k];
                    let turned = update_track(cfg, tr, &o, t, frame.unit, &mut out.changes);
                    self.stats.sides_exchanged += u64::from(turned.view);
                    self.stats.tracks_turned += u64::from(turned.track);
                    touched.push(*k);
                }
                None if o.score >= self.cfg.new_track_min_score => {
                    let id = self.next_id;
                    self.next_id += 1;
                    self.stats.created += 1;
                    self.tracks
                        .push(new_track(&self.cfg, id, &o, t, frame.unit));
                    out.changes.push(Lifecycle::Created(id));
                    touched.push(self.tracks.len() - 1);
                }
                None => {}
            }
        }
        // One capture saw these people side by side: they are distinct.
        capture.extend(touched.iter().map(|&k| self.tracks[k].id));
        if capture.len() > 1 {
            for tr in self.tracks.iter_mut().filter(|tr| capture.contains(&tr.id)) {
                let me = tr.id;
                for &other in &capture {
                    if other != me {
                        note_apart(&mut tr.apart, other, t);
                    }
                }
            }
        }
        self.last_capture.insert(frame.unit, (t, capture));
        self.merge_duplicates(&touched, t, &mut out.changes);
        for &k in &touched {
            if let Some(tr) = self.tracks.get(k) {
                if tr.state != TrackState::Deleted {
                    out.tracks.push(tr.snapshot(&self.cfg));
                }
            }
        }
        self.tracks.retain(|t| t.state != TrackState::Deleted);
        out
    }

    /// Gives each person no track took to the nearest lost track within `gate_m` that may have
    /// been them: one that left the views and came back (to the bed from beyond a unit's
    /// image). While lost a track's person may have stopped or turned back, so its motion
    /// counts only up to being lost (by its speed it would have walked on metres). Its reach
    /// grows only straight ahead of a track that was walking, and only for a while (someone
    /// crossing the gap between two units' views, whose track no view updates meanwhile):
    /// people crossing a room or an aisle would take each other's ids. Only people the
    /// association left without a track get here, so a lost track takes no one a live track
    /// took.
    fn recover_lost(&self, assignment: &mut [Option<usize>], capture: &[TrackId], t: i64) {
        let cfg = &self.cfg;
        let lost_after_s = cfg.lost_after_us as f64 / 1e6;
        for i in 0..assignment.len() {
            if assignment[i].is_some() {
                continue;
            }
            let o = &self.obs[i];
            let door_here = self.away_door_at(o.centroid);
            let mut best: Option<(f64, usize)> = None;
            for (k, tr) in self.tracks.iter().enumerate() {
                let idle = t - tr.last_update_us;
                let coasting = tr.state == TrackState::Confirmed && idle >= cfg.handoff_idle_us;
                if !(tr.state == TrackState::Lost || coasting)
                    || capture.contains(&tr.id)
                    || assignment.contains(&Some(k))
                {
                    continue;
                }
                let dt = ((t - tr.t_us) as f64 / 1e6).max(0.0);
                let c = tr.centroid_over(o.core_mask, dt.min(lost_after_s));
                let mut d = (c[0] - o.centroid[0]).hypot(c[1] - o.centroid[1]);
                // Someone walking out of one unit's view shows in the next one's further on
                // their way, past where their speed (lagging behind them at the view's edge,
                // where views count for little) would carry the track.
                let v = tr.joints[Joint::Torso.index()].vel;
                let speed = v[0].hypot(v[1]);
                if coasting {
                    d = f64::INFINITY;
                }
                if speed >= cfg.walking_mps && idle <= cfg.handoff_within_us {
                    let (ux, uy) = (v[0] / speed, v[1] / speed);
                    let (ex, ey) = (o.centroid[0] - c[0], o.centroid[1] - c[1]);
                    let along = ex * ux + ey * uy;
                    let reach = cfg.gate_m + cfg.handoff_mps * dt;
                    if along > 0.0 && along <= reach {
                        let across = (ex * uy - ey * ux).abs();
                        if across <= cfg.handoff_m {
                            d = d.min(across);
                        }
                    }
                }
                // Whoever first shows at the door an away track went through is taken to be
                // them coming back out.
                let door = self.away_door_at(tr.resting());
                let back_out = door.is_some() && door_here == door;
                if (d <= cfg.gate_m || back_out) && best.is_none_or(|(bd, _)| d < bd) {
                    best = Some((d, k));
                }
            }
            assignment[i] = best.map(|(_, k)| k);
        }
    }

    /// Converts a frame's people into world-frame observations in `self.obs`.
    fn observe(&mut self, frame: &ViewFrame, view: &UnitView) {
        self.obs.clear();
        let cfg = &self.cfg;
        for p in &frame.skeletons.people {
            self.stats.people += 1;
            let mut o = Observation {
                pos: [[0.0; 3]; JOINT_COUNT],
                var: [None; JOINT_COUNT],
                visible: p.visible,
                core_mask: 0,
                centroid: [0.0; 2],
                centroid_var: 0.0,
                score: p.score,
            };
            let mut usable = 0u32;
            let mut outside = 0u32;
            let cam_of = |j: usize| {
                let mm = p.joints.0[j];
                Point3::new(
                    f64::from(mm[0]) / 1000.0,
                    f64::from(mm[1]) / 1000.0,
                    f64::from(mm[2]) / 1000.0,
                )
            };
            // Where the person is in this view: the torso's angle off the optical axis.
            let torso = cam_of(Joint::Torso.index());
            let off_axis = off_axis_deg(torso.x, torso.y, torso.z);
            for j in 0..JOINT_COUNT {
                let cam = cam_of(j);
                let range = cam.coords.norm();
                let visible = p.visible.bits() & (1 << j) != 0;
                if (!visible && p.confidence[j] == 0) || range > view.max_range_m || range < 0.05 {
                    continue;
                }
                let w = view.pose * cam;
                o.pos[j] = [w.x, w.y, w.z];
                let sigma = cfg.view_error.sigma(j, visible, off_axis);
                let edge = frame.intrinsics.map_or(0.0, |k| image_edge(&k, &cam));
                outside += u32::from(edge > 1.0);
                let past = ((edge - 0.75) / 0.25).clamp(0.0, 4.0);
                let var =
                    sigma * sigma * view.noise_var_scale * (1.0 + cfg.edge_gain * past * past);
                o.var[j] = Some(var);
                usable += 1;
            }
            if usable > 0 && outside > 0 {
                let share = f64::from(outside) / f64::from(usable);
                let f = (1.0 + cfg.truncation_gain * share).powi(2);
                for v in o.var.iter_mut().flatten() {
                    *v *= f;
                }
            }
            if usable < cfg.min_joints {
                self.stats.too_few_joints += 1;
                continue;
            }
            let (mut s, mut n, mut v) = ([0.0; 2], 0.0, 0.0);
            for j in CORE {
                if let Some(var) = o.var[j.index()] {
                    o.core_mask |= 1 << j.index();
                    s[0] += o.pos[j.index()][0];
                    s[1] += o.pos[j.index()][1];
                    v += var;
                    n += 1.0;
                }
            }
            if n == 0.0 {
                self.stats.too_few_joints += 1;
                continue;
            }
            o.centroid = [s[0] / n, s[1] / n];
            o.centroid_var = v / (n * n);
            self.obs.push(o);
        }
    }

    /// Time-driven lifecycle changes at `self.now_us`.
    fn maintain(&mut self, changes: &mut Vec<Lifecycle>) {
        let now = self.now_us;
        let doors = &self.away_doors;
        for tr in &mut self.tracks {
            let idle = now - tr.last_update_us;
            match tr.state {
                TrackState::Tentative
                    if now - tr.created_us > self.cfg.tentative_timeout_us
                        || idle > self.cfg.lost_after_us =>
                {
                    tr.state = TrackState::Deleted;
                    changes.push(Lifecycle::Deleted(tr.id));
                }
                TrackState::Confirmed if idle > self.cfg.lost_after_us => {
                    tr.state = TrackState::Lost;
                    changes.push(Lifecycle::Lost(tr.id));
                }
                TrackState::Lost
                    if idle > self.cfg.away_hold_us
                        || (idle > self.cfg.delete_after_us
                            && door_at(doors, tr.resting()).is_none()) =>
                {
                    tr.state = TrackState::Deleted;
                    changes.push(Lifecycle::Deleted(tr.id));
                }
                _ => {}
            }
        }
        self.tracks.retain(|t| t.state != TrackState::Deleted);
    }

    /// Merges tracks updated in this frame with any track sitting on them that no view has
    /// ever seen apart from them.
    fn merge_duplicates(&mut self, touched: &[usize], t: i64, changes: &mut Vec<Lifecycle>) {
        let low = |tr: &Track| tr.joints[Joint::Head.index()].pos[2] < self.cfg.low_head_m;
        for &k in touched {
            if self.tracks[k].state == TrackState::Deleted {
                continue;
            }
            let mine = self.tracks[k].centroid_over(CORE_MASK, 0.0);
            let mine_low = low(&self.tracks[k]);
            let mut close: Option<usize> = None;
            for (o, other) in self.tracks.iter().enumerate() {
                if o == k || other.state == TrackState::Deleted {
                    continue;
                }
                let dt = ((t - other.t_us) as f64 / 1e6).max(0.0);
                let c = other.centroid_over(CORE_MASK, dt);
                let d2 = (c[0] - mine[0]).powi(2) + (c[1] - mine[1]).powi(2);
                let m = if mine_low && low(other) {
                    self.cfg.merge_low_m
                } else {
                    self.cfg.merge_m
                };
                let merge2 = m * m;
                let apart = self.tracks[k]
                    .apart
                    .iter()
                    .any(|(id, at)| *id == other.id && t - at <= self.cfg.apart_memory_us);
                // Two bodies cannot fill one space: a track whose core coincides with where
                // another's was last placed is that person, even if a view once split them (a
                // falling person's region cut in two, one part's track left behind).
                let coincide = || core_distance(&self.tracks[k], other) <= self.cfg.coincide_m;
                if d2 <= merge2 && (!apart || coincide()) {
                    close = Some(o);
                    break;
                }
            }
            let Some(o) = close else {
                self.tracks[k].merge_with = None;
                continue;
            };
            let other = self.tracks[o].id;
            match self.tracks[k].merge_with {
                Some((id, since)) if id == other => {
                    if t - since >= self.cfg.merge_hold_us {
                        // Keep the more established track: confirmed over tentative, then older.
                        let rank = |tr: &Track| (tr.state == TrackState::Tentative, tr.id);
                        let (keep, drop) = if rank(&self.tracks[k]) <= rank(&self.tracks[o]) {
                            (k, o)
                        } else {
                            (o, k)
                        };
                        let (from, into) = (self.tracks[drop].id, self.tracks[keep].id);
                        let hits = self.tracks[drop].hits;
                        let units = self.tracks[drop].units.clone();
                        let dropped = self.tracks[drop].joints;
                        self.tracks[drop].state = TrackState::Deleted;
                        let survivor = &mut self.tracks[keep];
                        // Two estimates of one person: the survivor takes the other's joints
                        // as a measurement, so it sits where both views put the person and
                        // both keep updating it.
                        for (f, d) in survivor.joints.iter_mut().zip(dropped) {
                            f.update(d.pos, d.pos_var());
                        }
                        survivor.hits += hits;
                        for (u, at) in units {
                            note_unit(&mut survivor.units, u, at);
                        }
                        survivor.merge_with = None;
                        if survivor.state == TrackState::Tentative
                            && survivor.hits >= self.cfg.confirm_hits
                        {
                            survivor.state = TrackState::Confirmed;
                            changes.push(Lifecycle::Confirmed(into));
                        }
                        self.stats.merged += 1;
                        changes.push(Lifecycle::Merged { from, into });
                    }
                }
                _ => self.tracks[k].merge_with = Some((other, t)),
            }
        }
    }
}

const CORE_MASK: u16 = {
    let mut m = 0u16;
    let mut i = 0;
    while i < CORE.len() {
        m |= 1 << CORE[i] as u16;
        i += 1;
    }
    m
};

/// Which of `doors` (floor outlines) holds floor point `p`, if any.
fn door_at(doors: &[Vec<Point2<f64>>], p: [f64; 2]) -> Option<usize> {
    let p = Point2::new(p[0], p[1]);
    doors.iter().position(|d| point_in_polygon(d, p))
}

/// Mean distance between the body-core joints of `a` and `b` as last placed, m.
fn core_distance(a: &Track, b: &Track) -> f64 {
    let sum: f64 = CORE
        .iter()
        .map(|j| dist(&a.joints[j.index()].pos, &b.joints[j.index()].pos))
        .sum();
    sum / CORE.len() as f64
}

fn note_apart(list: &mut Vec<(TrackId, i64)>, other: TrackId, t: i64) {
    match list.iter_mut().find(|(id, _)| *id == other) {
        Some(e) => e.1 = e.1.max(t),
        None => list.push((other, t)),
    }
}

fn note_unit(list: &mut Vec<(UnitId, i64)>, unit: UnitId, t: i64) {
    match list.iter_mut().find(|(u, _)| *u == unit) {
        Some(e) => e.1 = e.1.max(t),
        None => list.push((unit, t)),
    }
}

fn new_track(cfg: &FusionConfig, id: TrackId, o: &Observation, t: i64, unit: UnitId) -> Track {
    // Joints the first view could not give start at the centroid with a large variance, so
    // the first view that sees them takes them over completely.
    let fallback = {
        let c = o.centroid;
        let z = o.var[Joint::Torso.index()].map_or(1.0, |_| o.pos[Joint::Torso.index()][2]);
        [c[0], c[1], z]
    };
    let joints = std::array::from_fn(|j| match o.var[j] {
        Some(v) => JointFilter::new(o.pos[j], v, 1.5),
        None => JointFilter::new(fallback, 1.0, 1.5),
    });
    let mut last_seen = [i64::MIN / 2; JOINT_COUNT];
    for (j, s) in last_seen.iter_mut().enumerate() {
        if o.var[j].is_some() && o.visible.bits() & (1 << j) != 0 {
            *s = t;
        }
    }
    let mut tr = Track {
        id,
        state: TrackState::Tentative,
        created_us: t,
        t_us: t,
        last_update_us: t,
        hits: 1,
        joints,
        last_seen_us: last_seen,
        bones: [BoneStat::default(); JOINT_COUNT - 1],
        units: vec![(unit, t)],
        apart: Vec::new(),
        merge_with: None,
        backwards_since_us: None,
    };
    if tr.hits >= cfg.confirm_hits {
        tr.state = TrackState::Confirmed;
    }
    tr
}

/// Which sides an update exchanged.
#[derive(Debug, Clone, Copy, Default)]
struct Turned {
    /// The view's skeleton, to fit the track.
    view: bool,
    /// The track's own, walking backwards by them.
    track: bool,
}

fn update_track(
    cfg: &FusionConfig,
    tr: &mut Track,
    o: &Observation,
    t: i64,
    unit: UnitId,
    changes: &mut Vec<Lifecycle>,
) -> Turned {
    // A frame captured before the track's state (another unit's newer frame was fused first):
    // move the measurement forward along the track's velocity instead of rewinding the filter.
    let behind = ((tr.t_us - t) as f64 / 1e6).max(0.0);
    let dt = ((t - tr.t_us) as f64 / 1e6).max(0.0);
    // Back after a while lost: where the person went meanwhile is unknown, and the speed they
    // had then would carry the prediction off.
    if tr.state == TrackState::Lost && t - tr.last_update_us > 2 * cfg.lost_after_us {
        for f in &mut tr.joints {
            f.vel = [0.0; 3];
        }
    }
    let body_vel = body_velocity(cfg, tr, t);
    let mut turned = Turned::default();
    let mirrored;
    // The track's sides are those of the view that began it until walking says otherwise.
    let o = if residual(cfg, tr, &o.mirrored(), dt, behind).0
        < cfg.mirror_ratio * residual(cfg, tr, o, dt, behind).0
    {
        turned.view = true;
        mirrored = o.mirrored();
        &mirrored
    } else {
        o
    };
    // The unit's word that the region is partial weighs on top of how far the view is
    // off: inflating the variance first would make it look less far off.
    let robust = robust_scale(cfg, tr, o, dt, behind) * partial_scale(cfg, o.score);
    for j in 0..JOINT_COUNT {
        let f = &mut tr.joints[j];
        f.predict(dt, q_of(cfg, j));
        // A joint nobody has seen for a while moves with the body, not on its own momentum.
        if t - tr.last_seen_us[j] > 2 * cfg.seen_within_us {
            f.vel = body_vel;
        }
        if let Some(var) = o.var[j] {
            let mut z = o.pos[j];
            for (a, za) in z.iter_mut().enumerate() {
                *za += f.vel[a] * behind;
            }
            f.update(z, var * robust);
            if o.visible.bits() & (1 << j) != 0 {
                tr.last_seen_us[j] = tr.last_seen_us[j].max(t);
            }
        }
    }
    tr.t_us = tr.t_us.max(t);
    tr.last_update_us = tr.last_update_us.max(t);
    tr.hits = tr.hits.saturating_add(1);
    note_unit(&mut tr.units, unit, t);
    enforce_bones(cfg, tr, o);
    turned.track = face_where_walking(cfg, tr, t);
    match tr.state {
        TrackState::Tentative if tr.hits >= cfg.confirm_hits => {
            tr.state = TrackState::Confirmed;
            changes.push(Lifecycle::Confirmed(tr.id));
        }
        TrackState::Lost => {
            tr.state = TrackState::Confirmed;
            changes.push(Lifecycle::Recovered(tr.id));
        }
        _ => {}
    }
    turned
}

/// How much a view's variances grow for its score: (255 / score) to `score_power`.
fn partial_scale(cfg: &FusionConfig, score: u8) -> f64 {
    (255.0 / f64::from(score.max(1))).powf(cfg.score_power)
}

/// How the body moves, for the joints no view has seen lately: over the floor as the torso
/// (or, unseen itself, as the joints seen lately on average), never up or down. An unseen
/// joint that kept a vertical speed would carry on through the ceiling or the floor: a
/// view's brief mistake (a person entering its image) can leave the torso rising at 1 m/s.
fn body_velocity(cfg: &FusionConfig, tr: &Track, t: i64) -> [f64; 3] {
    let recent = |j: usize| t - tr.last_seen_us[j] <= 2 * cfg.seen_within_us;
    let torso = Joint::Torso.index();
    let [vx, vy] = if recent(torso) {
        let v = tr.joints[torso].vel;
        [v[0], v[1]]
    } else {
        let (mut sum, mut n) = ([0.0; 2], 0.0);
        for j in (0..JOINT_COUNT).filter(|&j| recent(j)) {
            sum[0] += tr.joints[j].vel[0];
            sum[1] += tr.joints[j].vel[1];
            n += 1.0;
        }
        if n > 0.0 {
            [sum[0] / n, sum[1] / n]
        } else {
            [0.0; 2]
        }
    };
    [vx, vy, 0.0]
}

/// The index of joint index `j`'s mirror.
fn mirror_index(j: usize) -> usize {
    Joint::from_index(j).map_or(j, |jj| jj.mirror().index())
}

impl Observation {
    /// The same skeleton with left and right exchanged.
    fn mirrored(&self) -> Observation {
        let bits = self.visible.bits();
        let flags: [bool; JOINT_COUNT] =
            std::array::from_fn(|j| bits & (1 << mirror_index(j)) != 0);
        let mut core_mask = 0;
        for j in 0..JOINT_COUNT {
            if self.core_mask & (1 << mirror_index(j)) != 0 {
                core_mask |= 1 << j;
            }
        }
        Observation {
            pos: std::array::from_fn(|j| self.pos[mirror_index(j)]),
            var: std::array::from_fn(|j| self.var[mirror_index(j)]),
            visible: VisibilityMask::from_flags(&flags),
            core_mask,
            ..*self
        }
    }
}

/// A view's squared residual against the track's prediction, summed over its joints in
/// units of the innovation variance, and the number of joints.
fn residual(cfg: &FusionConfig, tr: &Track, o: &Observation, dt: f64, behind: f64) -> (f64, u32) {
    let (mut sum, mut n) = (0.0, 0);
    for j in 0..JOINT_COUNT {
        let Some(var) = o.var[j] else { continue };
        let f = &tr.joints[j];
        let s = f.predicted_var(dt, q_of(cfg, j)) + var;
        let mut d2 = 0.0;
        for a in 0..3 {
            let pred = f.pos[a] + f.vel[a] * dt;
            let z = o.pos[j][a] + f.vel[a] * behind;
            d2 += (z - pred).powi(2);
        }
        sum += d2 / s;
        n += 1;
    }
    (sum, n)
}

/// A walking person faces where they go. Right (the right shoulder and hip from the left
/// ones) crossed with up (neck over the hips) is the way a skeleton faces: the units' camera
/// frame is ITOP's (X right, Y up, Z forward) and the site frame a rotation of it, so a
/// person's own right, up and forward follow the same rule as X, Y and Z. A walking track
/// that faces backwards by its own sides for [`FusionConfig::backwards_hold_us`] took a view's
/// mistaken left and right at its start, and exchanges them. Returns whether it did.
fn face_where_walking(cfg: &FusionConfig, tr: &mut Track, t: i64) -> bool {
    let v = tr.joints[Joint::Torso.index()].vel;
    let speed = v[0].hypot(v[1]);
    if tr.state == TrackState::Tentative || speed < cfg.walking_mps || v[2].abs() > 0.5 * speed {
        tr.backwards_since_us = None;
        return false;
    }
    let p = |j: Joint| tr.joints[j.index()].pos;
    let sub = |a: [f64; 3], b: [f64; 3]| [a[0] - b[0], a[1] - b[1], a[2] - b[2]];
    let (rh, lh) = (p(Joint::RHip), p(Joint::LHip));
    let hips = [
        (rh[0] + lh[0]) / 2.0,
        (rh[1] + lh[1]) / 2.0,
        (rh[2] + lh[2]) / 2.0,
    ];
    let up = sub(p(Joint::Neck), hips);
    let (rs, rp) = (sub(p(Joint::RShoulder), p(Joint::LShoulder)), sub(rh, lh));
    let right = [rs[0] + rp[0], rs[1] + rp[1], rs[2] + rp[2]];
    // Horizontal part of right x up.
    let forward = [
        right[1] * up[2] - right[2] * up[1],
        right[2] * up[0] - right[0] * up[2],
    ];
    let norm = forward[0].hypot(forward[1]);
    if norm < 1e-6 {
        return false;
    }
    let cos = (forward[0] * v[0] + forward[1] * v[1]) / (norm * speed);
    if cos > -0.5 {
        tr.backwards_since_us = None;
        return false;
    }
    let since = *tr.backwards_since_us.get_or_insert(t);
    if t - since < cfg.backwards_hold_us {
        return false;
    }
    tr.backwards_since_us = None;
    let (joints, seen, bones) = (tr.joints, tr.last_seen_us, tr.bones);
    for j in 0..JOINT_COUNT {
        tr.joints[j] = joints[mirror_index(j)];
        tr.last_seen_us[j] = seen[mirror_index(j)];
    }
    for (b, (pa, ch)) in BONES.iter().enumerate() {
        let m = (pa.mirror(), ch.mirror());
        if let Some(k) = BONES.iter().position(|x| *x == m) {
            tr.bones[b] = bones[k];
        }
    }
    true
}

/// Where in image `k` a camera-frame point lies: 0 at the principal point, 1 on the image's
/// border, more outside it (infinite behind the camera). 0 for unknown (all-zero) intrinsics.
pub fn image_edge(k: &protocol::Intrinsics, cam: &Point3<f64>) -> f64 {
    let (w, h) = (f64::from(k.width), f64::from(k.height));
    let (fx, fy, cx, cy) = (
        f64::from(k.fx),
        f64::from(k.fy),
        f64::from(k.cx),
        f64::from(k.cy),
    );
    if !(fx > 0.0 && fy > 0.0 && w > 0.0 && h > 0.0 && cx > 0.0 && cx < w && cy > 0.0 && cy < h) {
        return 0.0;
    }
    if cam.z <= 0.05 {
        return f64::INFINITY;
    }
    let (u, v) = (fx * cam.x / cam.z + cx, fy * cam.y / cam.z + cy);
    let along = |p: f64, c: f64, size: f64| {
        if p >= c {
            (p - c) / (size - c)
        } else {
            (c - p) / c
        }
    };
    along(u, cx, w).max(along(v, cy, h))
}

/// How much to inflate a view's measurement variances: the square of its mean squared
/// residual against the track's prediction (per axis, in units of the innovation variance)
/// over `robust_chi2`, when above it (1 otherwise).
fn robust_scale(cfg: &FusionConfig, tr: &Track, o: &Observation, dt: f64, behind: f64) -> f64 {
    let (sum, n) = residual(cfg, tr, o, dt, behind);
    if n == 0 {
        return 1.0;
    }
    (sum / (3.0 * f64::from(n)) / cfg.robust_chi2)
        .max(1.0)
        .powi(2)
}

/// Learns bone lengths from the fused joints of bones this view saw, then pulls every bone
/// towards its learnt length, moving each end by its share of the uncertainty.
fn enforce_bones(cfg: &FusionConfig, tr: &mut Track, o: &Observation) {
    for (b, (pa, ch)) in BONES.iter().enumerate() {
        let (a, c) = (pa.index(), ch.index());
        let seen = o.visible.bits() & (1 << a) != 0 && o.visible.bits() & (1 << c) != 0;
        if seen && o.var[a].is_some() && o.var[c].is_some() {
            let l = dist(&tr.joints[a].pos, &tr.joints[c].pos);
            let st = &mut tr.bones[b];
            // A running mean that keeps adapting slowly (a person bending changes nothing,
            // but a wrong first guess must not stick).
            st.n = (st.n + 1).min(200);
            st.mean += (l - st.mean) / f64::from(st.n);
        }
    }
    for (b, (pa, ch)) in BONES.iter().enumerate() {
        let st = tr.bones[b];
        if st.n < cfg.bone_min_samples {
            continue;
        }
        let (a, c) = (pa.index(), ch.index());
        let (fa, fc) = (tr.joints[a], tr.joints[c]);
        let d = [
            fc.pos[0] - fa.pos[0],
            fc.pos[1] - fa.pos[1],
            fc.pos[2] - fa.pos[2],
        ];
        let l = (d[0] * d[0] + d[1] * d[1] + d[2] * d[2]).sqrt();
        if l < 1e-6 {
            continue;
        }
        let (va, vc) = (fa.pos_var(), fc.pos_var());
        let share = if va + vc > 0.0 { vc / (va + vc) } else { 0.5 };
        let err = l - st.mean;
        for (ax, dx) in d.iter().enumerate() {
            let u = dx / l;
            tr.joints[a].pos[ax] += err * u * (1.0 - share);
            tr.joints[c].pos[ax] -= err * u * share;
        }
    }
}

fn dist(a: &[f64; 3], b: &[f64; 3]) -> f64 {
    ((a[0] - b[0]).powi(2) + (a[1] - b[1]).powi(2) + (a[2] - b[2]).powi(2)).sqrt()
}
