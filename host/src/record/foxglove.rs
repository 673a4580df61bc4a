//! The recording's channels in Foxglove's well-known schemas, so Foxglove's 3D panel draws
//! the ward: `foxglove.SceneUpdate` (the people as skeletons, the room, the zones and beds,
//! each unit's field of view), `foxglove.FrameTransforms` (the world and every unit's pose)
//! and `foxglove.Log` (the events). JSON encoding; the schemas are Foxglove's own JSON
//! Schemas (`host/schemas/foxglove/`, from the npm package `@foxglove/schemas` 2.1.0, MIT).
//!
//! The people are drawn at most [`SCENE_EVERY_US`] apart in host time (the latest state of
//! every track changed since), each entity living [`TRACK_LIFETIME_S`] unless renewed, and
//! deleted when fusion deletes or merges the track; the site is drawn at the start of every
//! file and again when the site file is reloaded, for ever.

use std::collections::BTreeMap;

use serde::Serialize;

use crate::dashboard::floor::site_message;
use crate::events::Event;
use crate::fusion::{FusedUpdate, Lifecycle, TrackSnapshot, TrackState};
use crate::site::{Site, ZoneKind};
use protocol::{BONES, JOINT_COUNT};

/// The schemas, as published by Foxglove.
pub mod schema {
    /// `foxglove.SceneUpdate`.
    pub const SCENE_UPDATE: &str = include_str!("../../schemas/foxglove/SceneUpdate.json");
    /// `foxglove.FrameTransforms`.
    pub const FRAME_TRANSFORMS: &str = include_str!("../../schemas/foxglove/FrameTransforms.json");
    /// `foxglove.Log`.
    pub const LOG: &str = include_str!("../../schemas/foxglove/Log.json");
}

/// The people, the room, zones, beds and fields of view.
pub const SCENE: &str = "/foxglove/scene";
/// The world frame and the units' poses.
pub const TRANSFORMS: &str = "/foxglove/tf";
/// The events, as log lines.
pub const LOG: &str = "/foxglove/log";

/// The world frame's name; each unit's is `unit-<id>`.
pub const WORLD: &str = "world";

/// Least host time between two drawings of the people, us (10 Hz).
pub const SCENE_EVERY_US: i64 = 100_000;

/// How long a person's drawing stays without a newer one, s.
pub const TRACK_LIFETIME_S: u32 = 2;

#[derive(Debug, Clone, Copy, Serialize)]
struct Time {
    sec: u64,
    nsec: u32,
}

fn time(ns: u64) -> Time {
    Time {
        sec: ns / 1_000_000_000,
        nsec: (ns % 1_000_000_000) as u32,
    }
}

#[derive(Debug, Clone, Copy, Serialize)]
struct Vec3 {
    x: f64,
    y: f64,
    z: f64,
}

fn v3([x, y, z]: [f64; 3]) -> Vec3 {
    Vec3 { x, y, z }
}

#[derive(Debug, Clone, Copy, Serialize)]
struct Quat {
    x: f64,
    y: f64,
    z: f64,
    w: f64,
}

#[derive(Debug, Clone, Copy, Serialize)]
struct Pose {
    position: Vec3,
    orientation: Quat,
}

const IDENTITY: Pose = Pose {
    position: Vec3 {
        x: 0.0,
        y: 0.0,
        z: 0.0,
    },
    orientation: Quat {
        x: 0.0,
        y: 0.0,
        z: 0.0,
        w: 1.0,
    },
};

fn at(p: [f64; 3]) -> Pose {
    Pose {
        position: v3(p),
        ..IDENTITY
    }
}

#[derive(Debug, Clone, Copy, Serialize)]
struct Color {
    r: f64,
    g: f64,
    b: f64,
    a: f64,
}

const fn rgba(r: f64, g: f64, b: f64, a: f64) -> Color {
    Color { r, g, b, a }
}

#[derive(Debug, Clone, Serialize)]
struct Sphere {
    pose: Pose,
    size: Vec3,
    color: Color,
}

#[derive(Debug, Clone, Serialize)]
struct Cube {
    pose: Pose,
    size: Vec3,
    color: Color,
}

#[derive(Debug, Clone, Serialize)]
struct Line {
    /// 0 strip, 1 loop, 2 list.
    #[serde(rename = "type")]
    kind: u8,
    pose: Pose,
    thickness: f64,
    scale_invariant: bool,
    points: Vec<Vec3>,
    color: Color,
    colors: Vec<Color>,
    indices: Vec<u32>,
}

fn line(kind: u8, points: Vec<Vec3>, thickness: f64, color: Color) -> Line {
    Line {
        kind,
        pose: IDENTITY,
        thickness,
        scale_invariant: false,
        points,
        color,
        colors: Vec::new(),
        indices: Vec::new(),
    }
}

#[derive(Debug, Clone, Serialize)]
struct Text {
    pose: Pose,
    billboard: bool,
    font_size: f64,
    scale_invariant: bool,
    color: Color,
    text: String,
}

fn text(p: [f64; 3], s: String, color: Color) -> Text {
    Text {
        pose: at(p),
        billboard: true,
        font_size: 0.18,
        scale_invariant: false,
        color,
        text: s,
    }
}

#[derive(Debug, Clone, Serialize)]
struct KeyValue {
    key: String,
    value: String,
}

/// Primitives this host never draws, as empty lists (the schema requires every list).
type None_ = [(); 0];

#[derive(Debug, Clone, Serialize)]
struct Entity {
    timestamp: Time,
    frame_id: &'static str,
    id: String,
    lifetime: Time,
    frame_locked: bool,
    metadata: Vec<KeyValue>,
    arrows: None_,
    cubes: Vec<Cube>,
    spheres: Vec<Sphere>,
    cylinders: None_,
    lines: Vec<Line>,
    triangles: None_,
    texts: Vec<Text>,
    models: None_,
}

fn entity(ns: u64, id: String, lifetime_s: u32) -> Entity {
    Entity {
        timestamp: time(ns),
        frame_id: WORLD,
        id,
        lifetime: Time {
            sec: u64::from(lifetime_s),
            nsec: 0,
        },
        frame_locked: false,
        metadata: Vec::new(),
        arrows: [],
        cubes: Vec::new(),
        spheres: Vec::new(),
        cylinders: [],
        lines: Vec::new(),
        triangles: [],
        texts: Vec::new(),
        models: [],
    }
}

#[derive(Debug, Clone, Serialize)]
struct Deletion {
    timestamp: Time,
    /// 0: the entity with `id`.
    #[serde(rename = "type")]
    kind: u8,
    id: String,
}

/// `foxglove.SceneUpdate`.
#[derive(Debug, Clone, Serialize)]
pub struct SceneUpdate {
    deletions: Vec<Deletion>,
    entities: Vec<Entity>,
}

impl SceneUpdate {
    /// Entities drawn.
    pub fn entities(&self) -> usize {
        self.entities.len()
    }
}

#[derive(Debug, Clone, Serialize)]
struct Transform {
    timestamp: Time,
    parent_frame_id: &'static str,
    child_frame_id: String,
    translation: Vec3,
    rotation: Quat,
}

/// `foxglove.FrameTransforms`.
#[derive(Debug, Clone, Serialize)]
pub struct FrameTransforms {
    transforms: Vec<Transform>,
}

/// `foxglove.Log`.
#[derive(Debug, Clone, Serialize)]
pub struct Log {
    timestamp: Time,
    /// 2 info, 3 warning.
    level: u8,
    message: String,
    name: &'static str,
    file: &'static str,
    line: u32,
}

fn track_color(state: TrackState) -> Color {
    match state {
        TrackState::Confirmed => rgba(0.2, 0.8, 0.3, 1.0),
        TrackState::Tentative => rgba(0.6, 0.6, 0.6, 0.8),
        TrackState::Lost => rgba(1.0, 0.6, 0.1, 0.9),
        TrackState::Deleted => rgba(0.4, 0.4, 0.4, 0.4),
    }
}

fn track_entity(ns: u64, t: &TrackSnapshot) -> Entity {
    let mut e = entity(ns, format!("track-{}", t.id), TRACK_LIFETIME_S);
    let c = track_color(t.state);
    // A joint seen recently is drawn solid, a predicted one faint.
    for (j, p) in t.joints.iter().enumerate() {
        let seen = t.observed.bits() & (1 << j) != 0;
        let a = if seen { c.a } else { 0.3 };
        e.spheres.push(Sphere {
            pose: at(*p),
            size: v3([0.07; 3]),
            color: rgba(c.r, c.g, c.b, a),
        });
    }
    let mut bones = Vec::with_capacity(BONES.len() * 2);
    for (a, b) in BONES {
        let (a, b) = (a.index(), b.index());
        if a < JOINT_COUNT && b < JOINT_COUNT {
            bones.push(v3(t.joints[a]));
            bones.push(v3(t.joints[b]));
        }
    }
    e.lines.push(line(2, bones, 0.03, c));
    let head = t.joints[0];
    let state = match t.state {
        TrackState::Confirmed => "",
        TrackState::Tentative => " (tentative)",
        TrackState::Lost => " (lost)",
        TrackState::Deleted => " (deleted)",
    };
    e.texts.push(text(
        [head[0], head[1], head[2] + 0.3],
        format!("#{}{state}", t.id),
        rgba(1.0, 1.0, 1.0, 1.0),
    ));
    e.metadata.push(KeyValue {
        key: "units".into(),
        value: format!("{:?}", t.units.iter().map(|u| u.0).collect::<Vec<_>>()),
    });
    e
}

/// What the people look like, drawn at most every [`SCENE_EVERY_US`].
#[derive(Debug, Default, Clone)]
pub struct People {
    changed: BTreeMap<u64, TrackSnapshot>,
    deleted: Vec<u64>,
    last_us: Option<i64>,
}

impl People {
    /// Takes in one fused update; a scene update when one is due (`ns`: its wall time).
    pub fn update(&mut self, u: &FusedUpdate, ns: u64) -> Option<SceneUpdate> {
        for t in &u.tracks {
            self.changed.insert(t.id, t.clone());
        }
        for c in &u.changes {
            if let Lifecycle::Deleted(id) | Lifecycle::Merged { from: id, .. } = *c {
                self.changed.remove(&id);
                self.deleted.push(id);
            }
        }
        let due = self
            .last_us
            .is_none_or(|t| u.time_us.saturating_sub(t) >= SCENE_EVERY_US);
        if !due || (self.changed.is_empty() && self.deleted.is_empty()) {
            return None;
        }
        self.last_us = Some(u.time_us);
        let deletions = self
            .deleted
            .drain(..)
            .map(|id| Deletion {
                timestamp: time(ns),
                kind: 0,
                id: format!("track-{id}"),
            })
            .collect();
        let entities = std::mem::take(&mut self.changed)
            .values()
            .map(|t| track_entity(ns, t))
            .collect();
        Some(SceneUpdate {
            deletions,
            entities,
        })
    }
}

/// The site drawn (room, zones, beds, fields of view), and the units' frames.
pub fn site(site: &Site, ns: u64) -> (SceneUpdate, FrameTransforms) {
    let plan = site_message(site, &BTreeMap::new());
    let floor = |p: &[f64; 2], z: f64| v3([p[0], p[1], z]);
    let mut entities = Vec::new();
    let mut room = entity(ns, "room".into(), 0);
    room.lines.push(line(
        1,
        plan.outline.iter().map(|p| floor(p, 0.0)).collect(),
        0.03,
        rgba(0.8, 0.8, 0.8, 1.0),
    ));
    entities.push(room);
    for z in &site.zones {
        let bed = z.kind == ZoneKind::Bed;
        let c = if bed {
            rgba(0.3, 0.5, 1.0, 0.9)
        } else {
            rgba(0.9, 0.8, 0.2, 0.8)
        };
        let mut e = entity(ns, format!("zone-{}", z.name), 0);
        let pts: Vec<[f64; 2]> = z.polygon.iter().map(|p| [p.x, p.y]).collect();
        e.lines.push(line(
            1,
            pts.iter().map(|p| floor(p, 0.01)).collect(),
            0.02,
            c,
        ));
        let n = pts.len().max(1) as f64;
        let cx = pts.iter().map(|p| p[0]).sum::<f64>() / n;
        let cy = pts.iter().map(|p| p[1]).sum::<f64>() / n;
        if bed {
            // The mattress as a low translucent box over the zone's bounding box.
            let (x0, x1) = pts
                .iter()
                .fold((f64::MAX, f64::MIN), |(a, b), p| (a.min(p[0]), b.max(p[0])));
            let (y0, y1) = pts
                .iter()
                .fold((f64::MAX, f64::MIN), |(a, b), p| (a.min(p[1]), b.max(p[1])));
            e.cubes.push(Cube {
                pose: at([(x0 + x1) / 2.0, (y0 + y1) / 2.0, 0.25]),
                size: v3([x1 - x0, y1 - y0, 0.5]),
                color: rgba(0.3, 0.5, 1.0, 0.2),
            });
        }
        e.texts.push(text(
            [cx, cy, 0.1],
            format!("{} ({:?})", z.name, z.kind).to_lowercase(),
            c,
        ));
        entities.push(e);
    }
    let mut transforms = Vec::new();
    for (u, placed) in plan.units.iter().zip(&site.units) {
        let mut e = entity(ns, format!("unit-{}-fov", u.id), 0);
        let c = rgba(0.5, 0.9, 1.0, 0.6);
        let cam = v3(u.position);
        let foot: Vec<Vec3> = u.fov.iter().map(|p| floor(p, 0.0)).collect();
        e.lines.push(line(1, foot.clone(), 0.015, c));
        let mut rays = Vec::new();
        for p in foot.iter().step_by((foot.len() / 4).max(1)) {
            rays.push(cam);
            rays.push(*p);
        }
        e.lines.push(line(2, rays, 0.01, c));
        let label = if u.name.is_empty() {
            format!("unit {}", u.id)
        } else {
            format!("unit {} {}", u.id, u.name)
        };
        e.texts.push(text(
            [u.position[0], u.position[1], u.position[2] + 0.1],
            label,
            c,
        ));
        entities.push(e);
        let iso = placed.camera_to_world;
        let t = iso.translation.vector;
        let q = iso.rotation.quaternion();
        transforms.push(Transform {
            timestamp: time(ns),
            parent_frame_id: WORLD,
            child_frame_id: format!("unit-{}", u.id),
            translation: v3([t.x, t.y, t.z]),
            rotation: Quat {
                x: q.i,
                y: q.j,
                z: q.k,
                w: q.w,
            },
        });
    }
    (
        SceneUpdate {
            deletions: Vec::new(),
            entities,
        },
        FrameTransforms { transforms },
    )
}

/// One event as a log line: a warning for an alarm (falls, bed exits, a unit or sensor
/// gone), information otherwise; `uid` is its id across restarts.
pub fn log(e: &Event, uid: &str, ns: u64) -> Log {
    let kind = e.kind.name();
    let alarm = matches!(kind, "fall" | "bed_exit" | "unit_offline" | "sensor_fault");
    let mut message = kind.to_string();
    if let Some(t) = e.track {
        message += &format!(" track {t}");
    }
    if let Some(u) = e.unit {
        message += &format!(" unit {u}");
    }
    if let Some(z) = &e.zone {
        message += &format!(" in {z}");
    }
    message += &format!(" ({uid})");
    Log {
        timestamp: time(ns),
        level: if alarm { 3 } else { 2 },
        message,
        name: "ceiling-pose.events",
        file: "",
        line: 0,
    }
}
