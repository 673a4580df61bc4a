//! Rooms, furniture and people, and the random scenes drawn from them.
//!
//! This module owns scene *composition*: a box-shaped room (floor, walls, ceiling), furniture
//! built from boxes and round cones (bed, chair, shelf, cart), people grounded on what
//! supports them (the floor, a seat placed under their thighs, a mattress under their back),
//! and [`SceneSpec`], a seeded description of a subject, bystanders and a camera that yields a
//! [`Scene`] at any time `t` (so motion sequences are smooth and share one room and rig).

use std::f32::consts::PI;
use std::ops::Range;

use nalgebra::{Isometry3, Point3, Translation3, UnitQuaternion, Vector3};
use rand::Rng;

use super::body::{joint, Body, BodyShape, ShapeRanges, Skeleton, NUM_JOINTS};
use super::camera::{random_side_rig, random_top_rig, Camera, Intrinsics, RigRanges, View};
use super::look::{self, Look};
use super::pose::{Action, Motion, Pose, Support, POSE_DOF};
use super::surface::{
    body_primitives, min_y, thigh_prim, visibility_tolerance, Primitive, Solid, PELVIS_PRIM,
};
use super::WorldError;

/// The room: an axis-aligned box whose inside faces are the floor (y = 0), walls and ceiling.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Room {
    /// Minimum corner (y = 0 is the floor).
    pub min: Point3<f32>,
    /// Maximum corner (y = ceiling height).
    pub max: Point3<f32>,
    /// Effective IR reflectance of the floor (see [`super::look`]).
    pub floor_reflectance: f32,
    /// Effective IR reflectance of the walls and ceiling.
    pub wall_reflectance: f32,
}

impl Room {
    /// The room as a box solid.
    pub fn solid(&self) -> Solid {
        let c = nalgebra::center(&self.min, &self.max);
        Solid::Cuboid {
            pose: Isometry3::translation(c.x, c.y, c.z),
            half: (self.max - self.min) * 0.5,
        }
    }

    /// Whether a point is inside with `margin` to spare.
    pub fn contains(&self, p: &Point3<f32>, margin: f32) -> bool {
        (0..3).all(|i| p[i] > self.min[i] + margin && p[i] < self.max[i] - margin)
    }
}

/// A person placed in the world.
#[derive(Debug, Clone, PartialEq)]
pub struct Person {
    /// Shape and dimensions.
    pub body: Body,
    /// Pose (its offset and yaw are relative to the anchor and heading).
    pub pose: Pose,
    /// Floor point the person is anchored at.
    pub anchor: Point3<f32>,
    /// Heading (yaw about world Y; 0 faces world +Z).
    pub heading: f32,
    /// What holds the body up.
    pub support: Support,
    /// Mattress height for [`Support::Bed`], metres.
    pub bed_height: f32,
}

/// A person with world-space skeleton, joints and surface.
#[derive(Debug, Clone, PartialEq)]
pub struct PosedPerson {
    /// World-space skeleton.
    pub skeleton: Skeleton,
    /// The 15 ITOP joints in the world.
    pub joints: [Point3<f32>; NUM_JOINTS],
    /// Surface solids in the world.
    pub primitives: Vec<Primitive>,
    /// Per-joint visibility tolerance (see [`visibility_tolerance`]).
    pub tolerance: [f32; NUM_JOINTS],
    /// Instance id (1-based) carried by the primitives.
    pub instance: u8,
    /// The person's heading including the pose's yaw.
    pub heading: f32,
    /// What holds the body up.
    pub support: Support,
    /// Materials (the renderer puts `look.hair` on the scalp).
    pub look: Look,
}

impl Person {
    /// Height the lowest point of the body rests at: the floor, or the mattress.
    fn base(&self) -> f32 {
        match self.support {
            Support::Floor | Support::Seat => 0.0,
            Support::Bed => self.bed_height,
        }
    }

    /// How far the posed body is raised so that its lowest point rests on its support,
    /// metres.
    pub fn lift(&self) -> f32 {
        let mut pose = self.pose;
        pose.yaw += self.heading;
        let local = Skeleton::pose(&self.body, &pose);
        self.base() - min_y(&body_primitives(&self.body, &local, 1))
    }

    /// Poses, grounds and places the person.
    pub fn posed(&self, instance: u8) -> PosedPerson {
        let mut pose = self.pose;
        let heading = self.heading + pose.yaw;
        pose.yaw = heading;
        let local = Skeleton::pose(&self.body, &pose);
        let local_prims = body_primitives(&self.body, &local, instance);
        let lift = self.base() - min_y(&local_prims);
        let (s, c) = (self.heading.sin(), self.heading.cos());
        // The pose offset is in the person's heading frame: x to the right, z forward.
        let dx = pose.offset[0] * c + pose.offset[1] * s;
        let dz = -pose.offset[0] * s + pose.offset[1] * c;
        let place = Isometry3::from_parts(
            Translation3::new(self.anchor.x + dx, lift, self.anchor.z + dz),
            UnitQuaternion::identity(),
        );
        let skeleton = local.placed(&place);
        let joints = skeleton.itop_joints(&self.body.dims);
        let primitives = local_prims
            .iter()
            .map(|p| Primitive {
                solid: p.solid.transformed(&place),
                ..*p
            })
            .collect();
        PosedPerson {
            skeleton,
            joints,
            primitives,
            tolerance: visibility_tolerance(&self.body),
            instance,
            heading,
            support: self.support,
            look: self.body.look,
        }
    }
}

/// A complete scene at one moment.
#[derive(Debug, Clone, PartialEq)]
pub struct Scene {
    /// The room.
    pub room: Room,
    /// Furniture solids (instance 0, no part labels).
    pub furniture: Vec<Primitive>,
    /// People; `people[i].instance == i + 1`. Person 0 is the labelled subject.
    pub people: Vec<PosedPerson>,
}

impl Scene {
    /// Every solid of the scene except the room.
    pub fn primitives(&self) -> impl Iterator<Item = &Primitive> {
        self.furniture
            .iter()
            .chain(self.people.iter().flat_map(|p| p.primitives.iter()))
    }
}

fn cuboid(c: Point3<f32>, yaw: f32, half: Vector3<f32>) -> Primitive {
    Primitive {
        solid: Solid::Cuboid {
            pose: Isometry3::from_parts(
                Translation3::from(c.coords),
                UnitQuaternion::from_axis_angle(&Vector3::y_axis(), yaw),
            ),
            half,
        },
        parts: 0,
        instance: 0,
        reflectance: 1.0,
    }
}

/// Point at `(right, up, forward)` from `c` in a frame turned by `yaw`.
fn local(c: Point3<f32>, yaw: f32, x: f32, y: f32, z: f32) -> Point3<f32> {
    let (s, co) = (yaw.sin(), yaw.cos());
    Point3::new(c.x + x * co + z * s, c.y + y, c.z - x * s + z * co)
}

/// A chair whose seat top is at `seat` height, centred at floor point `c`, facing `yaw`.
pub fn chair(c: Point3<f32>, yaw: f32, seat: f32) -> Vec<Primitive> {
    let mut v = Vec::new();
    let half = 0.22;
    v.push(cuboid(
        local(c, yaw, 0.0, seat - 0.025, 0.0),
        yaw,
        Vector3::new(half, 0.025, half),
    ));
    for (x, z) in [(-1.0, -1.0), (1.0, -1.0), (-1.0, 1.0), (1.0, 1.0)] {
        let h = (seat - 0.05).max(0.05) * 0.5;
        v.push(cuboid(
            local(c, yaw, x * (half - 0.02), h, z * (half - 0.02)),
            yaw,
            Vector3::new(0.018, h, 0.018),
        ));
    }
    v.push(cuboid(
        local(c, yaw, 0.0, seat + 0.28, -half + 0.015),
        yaw,
        Vector3::new(half, 0.22, 0.015),
    ));
    v
}

/// A bedside cabinet `width` x `depth`, `height` tall, centred at floor point `c`, its front
/// facing `yaw`: solid to the floor, so it hides the legs of whoever stands beyond it.
pub fn cabinet(c: Point3<f32>, yaw: f32, width: f32, depth: f32, height: f32) -> Vec<Primitive> {
    let (hw, hd) = (width * 0.5, depth * 0.5);
    vec![
        // Body.
        cuboid(
            local(c, yaw, 0.0, (height - 0.03) * 0.5, 0.0),
            yaw,
            Vector3::new(hw - 0.01, (height - 0.03) * 0.5, hd - 0.01),
        ),
        // Top, a little proud of the body.
        cuboid(
            local(c, yaw, 0.0, height - 0.015, 0.0),
            yaw,
            Vector3::new(hw, 0.015, hd),
        ),
    ]
}

/// A bed of `width` x `length` with the mattress top at `height`, centred at floor point `c`,
/// its length along heading `yaw`.
pub fn bed(c: Point3<f32>, yaw: f32, height: f32, width: f32, length: f32) -> Vec<Primitive> {
    let (hw, hl) = (width * 0.5, length * 0.5);
    let frame_top = (height - 0.16).max(0.1);
    vec![
        // Frame and base.
        cuboid(
            local(c, yaw, 0.0, frame_top * 0.5 + 0.05, 0.0),
            yaw,
            Vector3::new(hw, frame_top * 0.5 - 0.05, hl),
        ),
        // Mattress.
        cuboid(
            local(c, yaw, 0.0, height - 0.08, 0.0),
            yaw,
            Vector3::new(hw - 0.02, 0.08, hl - 0.02),
        ),
        // Headboard at the -forward end.
        cuboid(
            local(c, yaw, 0.0, (height + 0.35) * 0.5, -hl - 0.025),
            yaw,
            Vector3::new(hw, (height + 0.35) * 0.5, 0.025),
        ),
    ]
}

/// A shelf of `width` against a wall, its back at floor point `c`, facing `yaw`.
pub fn shelf(c: Point3<f32>, yaw: f32, width: f32, height: f32) -> Vec<Primitive> {
    let depth = 0.35;
    let mut v = vec![cuboid(
        local(c, yaw, 0.0, height * 0.5, 0.01),
        yaw,
        Vector3::new(width * 0.5, height * 0.5, 0.01),
    )];
    for side in [-1.0, 1.0] {
        v.push(cuboid(
            local(
                c,
                yaw,
                side * (width * 0.5 - 0.01),
                height * 0.5,
                depth * 0.5,
            ),
            yaw,
            Vector3::new(0.01, height * 0.5, depth * 0.5),
        ));
    }
    let boards = 5;
    for b in 0..boards {
        let y = 0.05 + (height - 0.07) * b as f32 / (boards - 1) as f32;
        v.push(cuboid(
            local(c, yaw, 0.0, y, depth * 0.5),
            yaw,
            Vector3::new(width * 0.5 - 0.02, 0.012, depth * 0.5),
        ));
    }
    v
}

/// A cart pushed by its handle, the handle's centre at `handle` (world), the cart extending
/// forward along `yaw`.
pub fn cart(handle: Point3<f32>, yaw: f32) -> Vec<Primitive> {
    let base = Point3::new(handle.x, 0.0, handle.z);
    let h = handle.y.max(0.5);
    let top = h - 0.12;
    let (hw, len) = (0.26, 0.75);
    let mut v = vec![
        cuboid(
            local(base, yaw, 0.0, top, 0.1 + len * 0.5),
            yaw,
            Vector3::new(hw, 0.02, len * 0.5),
        ),
        cuboid(
            local(base, yaw, 0.0, 0.25, 0.1 + len * 0.5),
            yaw,
            Vector3::new(hw, 0.015, len * 0.5),
        ),
    ];
    for (x, z) in [
        (-1.0, 0.12),
        (1.0, 0.12),
        (-1.0, 0.08 + len),
        (1.0, 0.08 + len),
    ] {
        v.push(cuboid(
            local(base, yaw, x * (hw - 0.02), top * 0.5, z),
            yaw,
            Vector3::new(0.015, top * 0.5, 0.015),
        ));
    }
    let bar = |a: Point3<f32>, b: Point3<f32>| Primitive {
        solid: Solid::RoundCone {
            a,
            b,
            ra: 0.016,
            rb: 0.016,
        },
        parts: 0,
        instance: 0,
        reflectance: 1.0,
    };
    v.push(bar(
        local(base, yaw, -hw, h, 0.0),
        local(base, yaw, hw, h, 0.0),
    ));
    for x in [-hw, hw] {
        v.push(bar(
            local(base, yaw, x, h, 0.0),
            local(base, yaw, x, top, 0.12),
        ));
    }
    v
}

/// One person of a [`SceneSpec`]: body, motion, start time and placement.
#[derive(Debug, Clone, PartialEq)]
pub struct Actor {
    /// Body.
    pub body: Body,
    /// What they do.
    pub motion: Motion,
    /// Motion time at scene time 0, seconds.
    pub t0: f32,
    /// Personal style: an offset added to every pose before clamping.
    pub style: [f32; POSE_DOF],
    /// Floor anchor.
    pub anchor: Point3<f32>,
    /// Heading.
    pub heading: f32,
    /// Mattress height if lying on a bed.
    pub bed_height: f32,
}

impl Actor {
    /// The person at scene time `t`.
    pub fn person_at(&self, t: f32) -> Person {
        let base = self.motion.pose_at(self.t0 + t).to_array();
        let mut a = [0.0; POSE_DOF];
        for i in 0..POSE_DOF {
            a[i] = base[i] + self.style[i];
        }
        Person {
            body: self.body,
            pose: Pose::from_array(&a).clamped(),
            anchor: self.anchor,
            heading: self.heading,
            support: self.motion.action.support(),
            bed_height: self.bed_height,
        }
    }
}

/// What random scenes are drawn from.
#[derive(Debug, Clone, PartialEq)]
pub struct SceneConfig {
    /// Which rig.
    pub view: View,
    /// Image geometry.
    pub intrinsics: Intrinsics,
    /// Camera placement ranges.
    pub rig: RigRanges,
    /// Body shapes.
    pub shapes: ShapeRanges,
    /// Actions of the subject (drawn uniformly).
    pub actions: Vec<Action>,
    /// Largest number of bystanders besides the subject.
    pub max_bystanders: usize,
    /// Whether to add shelves and other furniture along the walls.
    pub clutter: bool,
    /// Scale of personal style variation of poses (0 = library poses exactly).
    pub style: f32,
}

impl SceneConfig {
    /// A default configuration for a view.
    pub fn new(view: View) -> Self {
        Self {
            view,
            intrinsics: Intrinsics::itop(),
            rig: match view {
                View::Side => RigRanges::side(),
                View::Top => RigRanges::top(),
            },
            shapes: ShapeRanges::adults(),
            actions: Action::ALL.to_vec(),
            max_bystanders: 2,
            clutter: true,
            style: 1.0,
        }
    }
}

/// A seeded scene description: evaluate it at any time with [`SceneSpec::scene_at`].
#[derive(Debug, Clone, PartialEq)]
pub struct SceneSpec {
    /// The room.
    pub room: Room,
    /// Static furniture.
    pub furniture: Vec<Primitive>,
    /// Index ranges of `furniture`, one per item (a shelf), so an item has one material.
    pub furniture_items: Vec<Range<usize>>,
    /// Reflectance of the furniture the actors' actions bring (bed, chair, cart).
    pub support_reflectance: f32,
    /// Actors; actor 0 is the subject.
    pub actors: Vec<Actor>,
    /// The camera.
    pub camera: Camera,
}

fn random_style<R: Rng>(rng: &mut R, amount: f32) -> [f32; POSE_DOF] {
    let neutral = Pose::standing();
    let p = neutral.perturbed(rng, amount);
    let (a, b) = (p.to_array(), neutral.to_array());
    let mut s = [0.0; POSE_DOF];
    for i in 0..POSE_DOF {
        s[i] = a[i] - b[i];
    }
    s
}

impl SceneSpec {
    /// Draws a scene: subject, support furniture, camera, room, clutter and bystanders.
    pub fn random<R: Rng>(rng: &mut R, cfg: &SceneConfig) -> Result<Self, WorldError> {
        cfg.intrinsics.validate()?;
        if cfg.actions.is_empty() {
            return Err(WorldError::BadConfig("no actions to draw from".into()));
        }
        let action = cfg.actions[rng.random_range(0..cfg.actions.len())];
        let body = Body::new(BodyShape::random(rng, &cfg.shapes))?;
        let motion = Motion::random(action, rng);
        let t0 = rng.random_range(0.0..2.0 * motion.duration());
        let heading = rng.random_range(-PI..PI);
        let subject = Actor {
            body,
            motion,
            t0,
            style: random_style(rng, cfg.style),
            anchor: Point3::origin(),
            heading,
            bed_height: rng.random_range(0.5..0.68),
        };
        // Aim the camera at where the subject is at t = 0.
        let p0 = subject.person_at(0.0).posed(1);
        let torso = p0.joints[joint::TORSO];
        let floor_pt = Point3::new(torso.x, 0.0, torso.z);
        let camera = match cfg.view {
            View::Side => random_side_rig(rng, cfg.intrinsics, &cfg.rig, floor_pt)?,
            View::Top => random_top_rig(rng, cfg.intrinsics, &cfg.rig, floor_pt)?,
        };
        // Room around the camera and everywhere the subject's body goes in the next 4 s.
        let cp = camera.position();
        let mut lo = Point3::new(cp.x, 0.0, cp.z);
        let mut hi = lo;
        for step in 0..=8 {
            let p = subject.person_at(0.5 * step as f32).posed(1);
            for q in &p.primitives {
                let (a, b) = q.solid.aabb();
                lo = lo.inf(&Point3::new(a.x, 0.0, a.z));
                hi = hi.sup(&Point3::new(b.x, 0.0, b.z));
            }
        }
        for i in [0usize, 2] {
            lo[i] -= rng.random_range(0.4..2.5);
            hi[i] += rng.random_range(0.4..2.5);
        }
        hi.y = (cp.y + rng.random_range(0.05..0.6)).max(2.5);
        let room = Room {
            min: lo,
            max: hi,
            floor_reflectance: 1.0,
            wall_reflectance: 1.0,
        };
        let mut furniture = Vec::new();
        let mut furniture_items = Vec::new();
        if cfg.clutter {
            let n = rng.random_range(0..3);
            for _ in 0..n {
                // A shelf against a random wall, away from the camera.
                let wall = rng.random_range(0..4);
                // A wall shorter than a shelf's margins has no room for one (and an empty
                // range must not be sampled).
                let (a, b) = if wall < 2 { (lo.x, hi.x) } else { (lo.z, hi.z) };
                if b - a <= 1.2 {
                    continue;
                }
                let along = rng.random_range(a + 0.6..b - 0.6);
                let (c, yaw) = match wall {
                    0 => (Point3::new(along, 0.0, lo.z), 0.0),
                    1 => (Point3::new(along, 0.0, hi.z), PI),
                    2 => (Point3::new(lo.x, 0.0, along), PI * 0.5),
                    _ => (Point3::new(hi.x, 0.0, along), -PI * 0.5),
                };
                if (Point3::new(cp.x, 0.0, cp.z) - c).norm() > 1.0 {
                    let w = rng.random_range(0.6..1.4);
                    let h = rng.random_range(0.8..2.0);
                    let start = furniture.len();
                    furniture.extend(shelf(c, yaw, w, h));
                    furniture_items.push(start..furniture.len());
                }
            }
        }
        let mut actors = vec![subject];
        let n_by = rng.random_range(0..=cfg.max_bystanders);
        for _ in 0..n_by {
            let a = [
                Action::Standing,
                Action::Walking,
                Action::ArmsCrossed,
                Action::PhoneAtEar,
                Action::Turning,
                Action::HandsOnHips,
            ][rng.random_range(0..6)];
            let motion = Motion::random(a, rng);
            let anchor = Point3::new(
                rng.random_range(lo.x + 0.4..hi.x - 0.4),
                0.0,
                rng.random_range(lo.z + 0.4..hi.z - 0.4),
            );
            let far_from =
                |p: Point3<f32>, d: f32| (Point3::new(p.x, 0.0, p.z) - anchor).norm() > d;
            if !far_from(floor_pt, 0.9) || !far_from(cp, 0.9) {
                continue;
            }
            actors.push(Actor {
                body: Body::new(BodyShape::random(rng, &cfg.shapes))?,
                motion,
                t0: rng.random_range(0.0..2.0 * motion.duration()),
                style: random_style(rng, cfg.style),
                anchor,
                heading: rng.random_range(-PI..PI),
                bed_height: 0.55,
            });
        }
        Ok(Self {
            room,
            furniture,
            furniture_items,
            support_reflectance: 1.0,
            actors,
            camera,
        })
    }

    /// Gives every actor a random [`Look`], the room a floor and walls, each furniture item and
    /// the action furniture a reflectance, all drawn from `rng` (pass a stream of its own, such
    /// as [`super::look_rng`], so the scene's other draws stay as they are).
    pub fn dress<R: Rng>(&mut self, rng: &mut R) {
        self.room.floor_reflectance = look::random_floor(rng);
        self.room.wall_reflectance = look::random_wall(rng);
        for item in &self.furniture_items {
            let r = look::random_furniture(rng);
            for p in self.furniture.get_mut(item.clone()).into_iter().flatten() {
                p.reflectance = r;
            }
        }
        let beds = matches!(
            self.actors.first().map(|a| a.motion.action),
            Some(Action::LieBed | Action::SitBedEdge)
        );
        self.support_reflectance = if beds {
            look::random_bed(rng)
        } else {
            look::random_furniture(rng)
        };
        for a in &mut self.actors {
            a.body.look = Look::random(rng);
        }
    }

    /// The scene at time `t` seconds.
    pub fn scene_at(&self, t: f32) -> Scene {
        let mut furniture = self.furniture.clone();
        let mut people = Vec::with_capacity(self.actors.len());
        for (i, a) in self.actors.iter().enumerate() {
            let id = u8::try_from(i + 1).unwrap_or(u8::MAX);
            let person = a.person_at(t);
            let posed = person.posed(id);
            furniture.extend(
                support_furniture(a.motion.action, &person, &posed)
                    .into_iter()
                    .map(|p| Primitive {
                        reflectance: self.support_reflectance,
                        ..p
                    }),
            );
            people.push(posed);
        }
        Scene {
            room: self.room,
            furniture,
            people,
        }
    }
}

/// Height of the seat a seated person rests on: the lowest point of the pelvis and thighs
/// (at least 0.2 m).
pub fn seat_height(p: &PosedPerson) -> f32 {
    let seat_parts: Vec<Primitive> = [PELVIS_PRIM, thigh_prim(0), thigh_prim(1)]
        .iter()
        .filter_map(|&i| p.primitives.get(i).copied())
        .collect();
    min_y(&seat_parts).max(0.2)
}

/// Width of the beds people lie in or sit on the edge of, metres.
pub const BED_WIDTH: f32 = 0.95;

/// Centre and yaw of the bed under a person lying on it: centred between head and feet (a
/// little towards the head), its length along the body.
pub fn lying_bed_pose(p: &PosedPerson) -> (Point3<f32>, f32) {
    let head = p.joints[joint::HEAD];
    let feet = nalgebra::center(&p.joints[joint::R_FOOT], &p.joints[joint::L_FOOT]);
    let mid = nalgebra::center(&head, &feet);
    let along = feet - head;
    let c = Point3::new(mid.x, 0.0, mid.z);
    (c + (head - feet).normalize() * 0.05, along.x.atan2(along.z))
}

/// Floor centre and yaw of the bed a person sits on the edge of: behind the pelvis, its length
/// across the person's heading.
pub fn bed_edge_pose(p: &PosedPerson) -> (Point3<f32>, f32) {
    let h = p.heading;
    let fwd = Vector3::new(h.sin(), 0.0, h.cos());
    let pelvis = Point3::from(p.skeleton.pelvis.translation.vector);
    let floor_pelvis = Point3::new(pelvis.x, 0.0, pelvis.z);
    (floor_pelvis - fwd * (BED_WIDTH * 0.5 - 0.18), h + PI * 0.5)
}

/// Furniture that an action needs, fitted to the posed person.
pub fn support_furniture(action: Action, person: &Person, p: &PosedPerson) -> Vec<Primitive> {
    let h = p.heading;
    let fwd = Vector3::new(h.sin(), 0.0, h.cos());
    let pelvis = Point3::from(p.skeleton.pelvis.translation.vector);
    match action {
        Action::SitChair | Action::SitBedEdge => {
            let seat = seat_height(p);
            let floor_pelvis = Point3::new(pelvis.x, 0.0, pelvis.z);
            if action == Action::SitChair {
                chair(floor_pelvis + fwd * 0.12, h, seat)
            } else {
                let (c, yaw) = bed_edge_pose(p);
                bed(c, yaw, seat, BED_WIDTH, 2.0)
            }
        }
        Action::LieBed => {
            let (c, yaw) = lying_bed_pose(p);
            bed(c, yaw, person.bed_height, BED_WIDTH, 2.05)
        }
        Action::PushingCart => {
            let hands = nalgebra::center(&p.joints[joint::R_HAND], &p.joints[joint::L_HAND]);
            cart(hands + fwd * 0.03, h)
        }
        _ => Vec::new(),
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use rand::SeedableRng;
    use rand_chacha::ChaCha8Rng;

    #[test]
    fn standing_person_stands_on_the_floor() {
        let person = Person {
            body: Body::new(BodyShape::default()).expect("valid"),
            pose: Pose::standing(),
            anchor: Point3::new(1.0, 0.0, 2.0),
            heading: 0.3,
            support: Support::Floor,
            bed_height: 0.6,
        };
        let p = person.posed(1);
        assert!(min_y(&p.primitives).abs() < 1e-4);
        let top = p
            .primitives
            .iter()
            .map(|q| q.solid.aabb().1.y)
            .fold(f32::MIN, f32::max);
        assert!((top - 1.77).abs() < 0.03, "stature {top}");
        // The foot joint is a couple of centimetres above the floor, as in ITOP.
        assert!(p.joints[joint::R_FOOT].y > 0.0 && p.joints[joint::R_FOOT].y < 0.06);
    }

    #[test]
    fn a_fallen_person_lies_on_the_floor() {
        use crate::world::pose::MotionParams;
        for variant in [0.1, 0.5, 0.9] {
            for side in [0, 1] {
                let motion = Motion {
                    action: Action::Falling,
                    params: MotionParams {
                        variant,
                        side,
                        ..MotionParams::default()
                    },
                };
                let p = Person {
                    body: Body::new(BodyShape::default()).expect("valid"),
                    pose: motion.pose_at(5.0).clamped(),
                    anchor: Point3::origin(),
                    heading: 0.0,
                    support: Support::Floor,
                    bed_height: 0.6,
                }
                .posed(1);
                let (head, torso) = (p.joints[joint::HEAD].y, p.joints[joint::TORSO].y);
                assert!(min_y(&p.primitives).abs() < 1e-4);
                assert!(
                    head < 0.5 && torso < 0.4,
                    "variant {variant}: head {head}, torso {torso}"
                );
                if variant < 0.4 {
                    // Face down: flat on the floor.
                    assert!(torso < 0.25, "face down, torso at {torso}");
                }
            }
        }
    }

    #[test]
    fn lying_on_a_bed_rests_on_the_mattress() {
        let mut rng = ChaCha8Rng::seed_from_u64(1);
        let cfg = SceneConfig {
            actions: vec![Action::LieBed],
            max_bystanders: 0,
            ..SceneConfig::new(View::Top)
        };
        let spec = SceneSpec::random(&mut rng, &cfg).expect("scene");
        let s = spec.scene_at(0.0);
        let bh = spec.actors[0].bed_height;
        assert!((min_y(&s.people[0].primitives) - bh).abs() < 1e-3);
        assert!(!s.furniture.is_empty());
        assert!(s.room.contains(&spec.camera.position(), 0.0));
    }
}
