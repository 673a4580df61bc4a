//! A scripted hospital ward: the scene behind the demo and the end-to-end tests.
//!
//! Unlike [`super::scene::SceneSpec`] (one seeded subject doing one action, for datasets), the
//! ward is a fixed room with a bed and a chair, three ceiling cameras with overlapping views
//! and people following a timeline: a patient lies in bed, sits up at its edge and gets out
//! (a bed exit), a visitor walks in and sits on the chair, a nurse walks about and falls.
//!
//! Time: the room is empty for the first [`Ward::EMPTY_S`] seconds (the units learn their
//! background from it, as a real unit does when it is installed), then the timeline of
//! [`Ward::PERIOD_S`] seconds plays and repeats. Coordinates are the world's (metres, y up,
//! floor at y = 0); [`Ward::host_from_world`] maps them to the host's site frame (z up).

use std::f32::consts::PI;

use nalgebra::{Isometry3, Matrix3, Point3, Rotation3, Translation3, UnitQuaternion, Vector3};

use super::body::{Body, BodyShape, NUM_JOINTS};
use super::camera::{top_rig, Camera, Intrinsics};
use super::look::Look;
use super::pose::{Action, Motion, MotionParams, Pose, Support};
use super::scene::{
    bed, bed_edge_pose, lying_bed_pose, seat_height, support_furniture, Person, Room, Scene,
    BED_WIDTH,
};
use super::surface::Primitive;
use super::WorldError;

/// What an actor does during one stretch of the timeline.
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum Doing {
    /// Not in the room.
    Absent,
    /// Walking in a straight line (the stretch lasts as long as the walk takes).
    Walk {
        /// Start floor point.
        from: Point3<f32>,
        /// End floor point.
        to: Point3<f32>,
    },
    /// An action held in place.
    Hold {
        /// The action (its motion plays from the stretch's start).
        action: Action,
        /// Floor anchor.
        anchor: Point3<f32>,
        /// Heading (0 faces world +z).
        heading: f32,
    },
    /// An action with chosen parameters (which way a person lands, which side leads), held in
    /// place like [`Doing::Hold`].
    Perform {
        /// The motion (it plays from the stretch's start).
        motion: Motion,
        /// Floor anchor.
        anchor: Point3<f32>,
        /// Heading (0 faces world +z).
        heading: f32,
    },
}

/// One stretch of an actor's timeline, `[start, end)` seconds of timeline time.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Stretch {
    /// Start, seconds.
    pub start: f32,
    /// End, seconds.
    pub end: f32,
    /// What happens.
    pub doing: Doing,
}

/// A person with a timeline.
#[derive(Debug, Clone, PartialEq)]
pub struct ScriptedActor {
    /// Who (for logs).
    pub name: &'static str,
    /// Body.
    pub body: Body,
    /// Mattress height when lying in bed.
    pub bed_height: f32,
    /// The timeline, in order, covering `[0, PERIOD_S)`.
    pub stretches: Vec<Stretch>,
}

/// Seconds over which a stretch blends in from the previous one.
pub const BLEND_S: f32 = 1.0;

/// The person with the pose's floor offset moved into the anchor (so two people can be
/// blended by their places).
fn flatten_offset(mut p: Person) -> Person {
    let (s, c) = (p.heading.sin(), p.heading.cos());
    let [ox, oz] = p.pose.offset;
    p.anchor += Vector3::new(ox * c + oz * s, 0.0, -ox * s + oz * c);
    p.pose.offset = [0.0, 0.0];
    p
}

/// Walking speed of the world's gait at default motion parameters: two steps of 0.65 m per
/// 1.1 s cycle.
pub const WALK_SPEED: f32 = 1.3 / 1.1;

fn walking() -> Motion {
    Motion {
        action: Action::Walking,
        params: MotionParams::default(),
    }
}

impl ScriptedActor {
    /// The person at timeline time `t`, or `None` when absent. The first [`BLEND_S`] of a
    /// stretch blends from where the previous one ended (pose, place, heading and the height
    /// the body is raised to), so people turn, sit down, sit up in bed and stand up instead
    /// of jumping.
    pub fn person_at(&self, t: f32) -> Option<Person> {
        let k = self
            .stretches
            .iter()
            .position(|s| t >= s.start && t < s.end)
            .unwrap_or(self.stretches.len().checked_sub(1)?);
        let s = &self.stretches[k];
        let here = self.in_stretch(s, t - s.start)?;
        let local = t - s.start;
        if local >= BLEND_S || k == 0 {
            return Some(here);
        }
        let prev = &self.stretches[k - 1];
        let Some(before) = self.in_stretch(prev, prev.end - prev.start) else {
            return Some(here);
        };
        let w = 0.5 - 0.5 * (PI * local / BLEND_S).cos();
        let (a, b) = (flatten_offset(before), flatten_offset(here));
        let mut turn = (b.heading - a.heading).rem_euclid(2.0 * PI);
        if turn > PI {
            turn -= 2.0 * PI;
        }
        let mut blend = Person {
            pose: Pose::lerp(&a.pose, &b.pose, w),
            anchor: a.anchor + (b.anchor - a.anchor) * w,
            heading: a.heading + turn * w,
            ..b
        };
        if a.support == Support::Bed || b.support == Support::Bed {
            // Lying rests on the mattress, sitting on the bed's edge or standing on the
            // floor: the body rises or sinks between the two heights, as the mattress
            // would carry it, instead of grounding its lowest point on either.
            let from = a.lift();
            let target = from + (b.lift() - from) * w;
            // Resting on a "mattress" at height 0 the blend is raised by `-lowest point`;
            // the mattress height that raises it to `target` is the difference.
            blend.support = Support::Bed;
            blend.bed_height = 0.0;
            blend.bed_height = target - blend.lift();
        }
        Some(blend)
    }

    /// The person `local` seconds into stretch `s`, without blending.
    fn in_stretch(&self, s: &Stretch, local: f32) -> Option<Person> {
        let local = local.max(0.0);
        let (motion, anchor, heading) = match s.doing {
            Doing::Absent => return None,
            Doing::Walk { from, to } => {
                let d = to - from;
                // Walking's pose carries its own forward offset from the anchor.
                let dist = Vector3::new(d.x, 0.0, d.z).norm();
                let local = local.min(dist / WALK_SPEED);
                let heading = d.x.atan2(d.z);
                return Some(self.place(walking().pose_at(local), from, heading, Action::Walking));
            }
            Doing::Hold {
                action,
                anchor,
                heading,
            } => (
                Motion {
                    action,
                    params: MotionParams::default(),
                },
                anchor,
                heading,
            ),
            Doing::Perform {
                motion,
                anchor,
                heading,
            } => (motion, anchor, heading),
        };
        Some(self.place(motion.pose_at(local), anchor, heading, motion.action))
    }

    fn place(&self, pose: Pose, anchor: Point3<f32>, heading: f32, action: Action) -> Person {
        Person {
            body: self.body,
            pose: pose.clamped(),
            anchor,
            heading,
            support: action.support(),
            bed_height: self.bed_height,
        }
    }

    /// The action under way at timeline time `t`.
    pub fn action_at(&self, t: f32) -> Option<Action> {
        let s = self.stretches.iter().find(|s| t >= s.start && t < s.end)?;
        match s.doing {
            Doing::Absent => None,
            Doing::Walk { .. } => Some(Action::Walking),
            Doing::Hold { action, .. } => Some(action),
            Doing::Perform { motion, .. } => Some(motion.action),
        }
    }
}

/// One person's ground truth at a moment.
#[derive(Debug, Clone, PartialEq)]
pub struct GroundTruth {
    /// Index of the actor.
    pub actor: usize,
    /// The 15 ITOP joints, world frame.
    pub joints: [Point3<f32>; NUM_JOINTS],
    /// What they are doing.
    pub action: Action,
}

/// The ward.
#[derive(Debug, Clone, PartialEq)]
pub struct Ward {
    /// The room.
    pub room: Room,
    /// Bed, chair and the rest of the fixed furniture.
    pub furniture: Vec<Primitive>,
    /// Floor outlines of the beds (world x, z), corners in order; the first is the ward's
    /// own bed, the one its patient lies in.
    pub beds: Vec<[[f32; 2]; 4]>,
    /// Floor outlines of the exercise mats the site marks (world x, z, corners in order):
    /// lying down on one on purpose is no fall.
    pub mats: Vec<[[f32; 2]; 4]>,
    /// Floor outlines in front of doors into rooms no unit watches (world x, z, corners in
    /// order): the site marks them `bathroom`, and whoever comes out is taken to be who went
    /// in.
    pub bathroom_doors: Vec<[[f32; 2]; 4]>,
    /// Camera-to-world poses of the ceiling units.
    pub units: Vec<Isometry3<f32>>,
    /// The people.
    pub actors: Vec<ScriptedActor>,
    /// Length of the timeline, seconds: it plays from [`Ward::EMPTY_S`] and then repeats
    /// ([`Ward::PERIOD_S`] for the demo's ward, longer for the suite's quiet hours).
    pub period_s: f32,
}

/// Floor point (y = 0).
fn fp(x: f32, z: f32) -> Point3<f32> {
    Point3::new(x, 0.0, z)
}

fn stretch(start: f32, end: f32, doing: Doing) -> Stretch {
    Stretch { start, end, doing }
}

/// Appends a walk from `from` to `to` starting at `start`; returns its end time.
fn walk(v: &mut Vec<Stretch>, start: f32, from: Point3<f32>, to: Point3<f32>) -> f32 {
    let end = start + (to - from).norm() / WALK_SPEED;
    v.push(stretch(start, end, Doing::Walk { from, to }));
    end
}

fn hold(action: Action, anchor: Point3<f32>, heading: f32) -> Doing {
    Doing::Hold {
        action,
        anchor,
        heading,
    }
}

impl Ward {
    /// Seconds of empty room before the timeline starts.
    pub const EMPTY_S: f32 = 4.0;
    /// Length of the demo's timeline, seconds (it then repeats).
    pub const PERIOD_S: f32 = 60.0;
    /// Height of the ceiling units above the floor, metres.
    pub const UNIT_HEIGHT: f32 = 2.9;

    /// The floor point just inside the bathroom's door, on the ward's right-hand wall (world
    /// +x) in its far corner.
    pub const BATHROOM_DOOR: [f32; 2] = [6.55, 5.05];

    /// The floor in front of the bathroom's door that the site marks: the threshold and a
    /// step into the room.
    fn bathroom_door_zone() -> [[f32; 2]; 4] {
        let [x, z] = Self::BATHROOM_DOOR;
        [
            [x - 0.45, z - 0.45],
            [x + 0.25, z - 0.45],
            [x + 0.25, z + 0.45],
            [x - 0.45, z + 0.45],
        ]
    }

    /// The ward of the demo.
    ///
    /// # Errors
    /// Only if the world's geometry refuses a placement (a bug, not an input).
    pub fn standard() -> Result<Ward, WorldError> {
        let room = Room {
            min: Point3::new(0.0, 0.0, 0.0),
            max: Point3::new(6.8, 3.0, 5.8),
            // Hospital vinyl and painted walls.
            floor_reflectance: 0.35,
            wall_reflectance: 0.75,
        };
        let units = [(1.9, 2.0), (4.6, 2.0), (3.3, 4.1)]
            .into_iter()
            .map(|(x, z)| top_rig(fp(x, z), Self::UNIT_HEIGHT, 0.0, 0.0, 0.0))
            .collect::<Result<Vec<_>, _>>()?;

        // Materials (`super::look`): a dark-haired patient in a pale gown, a visitor in a black
        // jacket and jeans, a nurse in dark scrubs; the sensor loses readings on the dark ones.
        let patient_body = Body {
            look: Look {
                hair: 0.02,
                skin: 0.5,
                top: 0.6,
                bottom: 0.6,
                shoes: 0.4,
                short_sleeves: true,
            },
            ..Body::new(BodyShape {
                stature: 1.66,
                ..BodyShape::default()
            })?
        };
        let visitor_body = Body {
            look: Look {
                hair: 0.12,
                skin: 0.45,
                top: 0.05,
                bottom: 0.2,
                shoes: 0.05,
                short_sleeves: false,
            },
            ..Body::new(BodyShape {
                stature: 1.82,
                girth: 1.1,
                ..BodyShape::default()
            })?
        };
        let nurse_body = Body {
            look: Look {
                hair: 0.04,
                skin: 0.55,
                top: 0.15,
                bottom: 0.15,
                shoes: 0.7,
                short_sleeves: true,
            },
            ..Body::new(BodyShape {
                stature: 1.72,
                ..BodyShape::default()
            })?
        };

        // The patient sits up at the bed's edge here, facing -z (into the room); the bed is
        // where the world's bed-edge sitting puts it, and lying is fitted onto that bed.
        let edge_anchor = fp(3.3, 3.75);
        let edge_heading = PI;
        let sit_edge = Person {
            body: patient_body,
            pose: Motion {
                action: Action::SitBedEdge,
                params: MotionParams::default(),
            }
            .pose_at(0.0),
            anchor: edge_anchor,
            heading: edge_heading,
            support: Action::SitBedEdge.support(),
            bed_height: 0.55,
        };
        let sit_posed = sit_edge.posed(1);
        let mattress = seat_height(&sit_posed);
        let bed = support_furniture(Action::SitBedEdge, &sit_edge, &sit_posed);
        let (bed_centre, bed_yaw) = bed_edge_pose(&sit_posed);
        let (lie_anchor, lie_heading) =
            fit_lying(patient_body, mattress, bed_centre, bed_yaw, edge_anchor);
        let bed_outline = {
            let along = Vector3::new(bed_yaw.sin(), 0.0, bed_yaw.cos()) * 1.0;
            let across = Vector3::new(along.z, 0.0, -along.x) * (BED_WIDTH / 2.0);
            let c = bed_centre;
            [
                c + along + across,
                c + along - across,
                c - along - across,
                c - along + across,
            ]
            .map(|p| [p.x, p.z])
        };

        // The visitor sits on a chair in the first unit's view, facing +x.
        let chair_anchor = fp(1.2, 1.5);
        let chair_heading = PI * 0.5;
        let sit_chair = Person {
            body: visitor_body,
            pose: Motion {
                action: Action::SitChair,
                params: MotionParams::default(),
            }
            .pose_at(0.0),
            anchor: chair_anchor,
            heading: chair_heading,
            support: Action::SitChair.support(),
            bed_height: 0.55,
        };
        let chair = support_furniture(Action::SitChair, &sit_chair, &sit_chair.posed(2));

        // White linen on the bed, a dark plastic chair.
        let with = |v: Vec<Primitive>, reflectance: f32| {
            v.into_iter().map(move |p| Primitive { reflectance, ..p })
        };
        let mut furniture: Vec<Primitive> = with(bed, 0.75).collect();
        furniture.extend(with(chair, 0.12));

        let end = Self::PERIOD_S;
        // The patient: in bed, sits up at the edge, stands, walks out of the bed zone and
        // back to stand at the bedside.
        let mut p = vec![
            stretch(0.0, 18.0, hold(Action::LieBed, lie_anchor, lie_heading)),
            stretch(
                18.0,
                26.0,
                hold(Action::SitBedEdge, edge_anchor, edge_heading),
            ),
            stretch(
                26.0,
                29.0,
                hold(Action::Standing, edge_anchor, edge_heading),
            ),
        ];
        let beside = fp(3.0, 2.6);
        let t = walk(&mut p, 29.0, edge_anchor, beside);
        p.push(stretch(t, 44.0, hold(Action::Standing, beside, PI)));
        let t = walk(&mut p, 44.0, beside, edge_anchor);
        p.push(stretch(
            t,
            end,
            hold(Action::Standing, edge_anchor, edge_heading),
        ));

        // The visitor: comes in through the door, stands, sits on the chair, leaves.
        let door = fp(0.5, 0.6);
        let by_chair = fp(1.6, 1.5);
        let mut v = vec![stretch(0.0, 3.0, Doing::Absent)];
        let t = walk(&mut v, 3.0, door, fp(2.4, 1.1));
        v.push(stretch(
            t,
            t + 5.0,
            hold(Action::ArmsCrossed, fp(2.4, 1.1), 0.3),
        ));
        let t = walk(&mut v, t + 5.0, fp(2.4, 1.1), by_chair);
        v.push(stretch(
            t,
            t + 16.0,
            hold(Action::SitChair, chair_anchor, chair_heading),
        ));
        let t = walk(&mut v, t + 16.0, by_chair, door);
        v.push(stretch(t, end, Doing::Absent));

        // The nurse: walks from the far side to the bed and back, then falls and lies still.
        let station = fp(5.9, 1.0);
        let bedside = fp(4.7, 3.3);
        let mut n = vec![stretch(
            0.0,
            5.0,
            hold(Action::Standing, station, -PI * 0.5),
        )];
        let t = walk(&mut n, 5.0, station, bedside);
        n.push(stretch(
            t,
            t + 6.0,
            hold(Action::ReachForward, bedside, -PI * 0.5),
        ));
        let spot = fp(4.6, 1.8);
        let t = walk(&mut n, t + 6.0, bedside, spot);
        n.push(stretch(t, t + 4.0, hold(Action::Standing, spot, PI * 0.5)));
        n.push(stretch(t + 4.0, end, hold(Action::Falling, spot, PI * 0.5)));

        let actors = vec![
            ScriptedActor {
                name: "patient",
                body: patient_body,
                bed_height: mattress,
                stretches: p,
            },
            ScriptedActor {
                name: "visitor",
                body: visitor_body,
                bed_height: 0.55,
                stretches: v,
            },
            ScriptedActor {
                name: "nurse",
                body: nurse_body,
                bed_height: 0.55,
                stretches: n,
            },
        ];
        Ok(Ward {
            room,
            furniture,
            beds: vec![bed_outline],
            mats: Vec::new(),
            bathroom_doors: vec![Self::bathroom_door_zone()],
            units,
            actors,
            period_s: Self::PERIOD_S,
        })
    }

    /// A shop floor under one high ceiling unit (4 m) with `n` people (at most 9) standing
    /// on a 0.9 m by 1.0 m grid below it, all in view at once: more people than one
    /// `Skeletons` message holds. No bed; the room is empty for [`Ward::EMPTY_S`] first.
    ///
    /// # Errors
    /// Only if the world's geometry refuses a placement (a bug, not an input).
    pub fn crowd(n: usize) -> Result<Ward, WorldError> {
        let room = Room {
            min: Point3::new(0.0, 0.0, 0.0),
            max: Point3::new(8.0, 4.2, 6.0),
            floor_reflectance: 0.4,
            wall_reflectance: 0.75,
        };
        let below = fp(4.0, 3.0);
        let units = vec![top_rig(below, 4.0, 0.0, 0.0, 0.0)?];
        let spots = [
            (-0.9, -0.5),
            (0.0, -0.5),
            (0.9, -0.5),
            (-0.9, 0.5),
            (0.0, 0.5),
            (0.9, 0.5),
            (-0.45, 0.0),
            (0.45, 0.0),
            (0.0, 1.3),
        ];
        let mut actors = Vec::new();
        for (i, &(dx, dz)) in spots.iter().enumerate().take(n) {
            let f = i as f32;
            let body = Body {
                look: Look {
                    hair: 0.1 + 0.05 * f,
                    skin: 0.5,
                    top: 0.35 + 0.06 * f,
                    bottom: 0.3 + 0.04 * f,
                    shoes: 0.3,
                    short_sleeves: i % 2 == 0,
                },
                ..Body::new(BodyShape {
                    stature: 1.58 + 0.04 * f,
                    ..BodyShape::default()
                })?
            };
            let action = if i % 3 == 1 {
                Action::ArmsCrossed
            } else {
                Action::Standing
            };
            let at = fp(below.x + dx, below.z + dz);
            actors.push(ScriptedActor {
                name: "shopper",
                body,
                bed_height: 0.55,
                stretches: vec![stretch(0.0, Self::PERIOD_S, hold(action, at, 0.7 * f))],
            });
        }
        Ok(Ward {
            room,
            furniture: Vec::new(),
            beds: Vec::new(),
            mats: Vec::new(),
            bathroom_doors: Vec::new(),
            units,
            actors,
            period_s: Self::PERIOD_S,
        })
    }

    /// This ward with a second bed like its own (same make and mattress height) `shift`
    /// along the floor from it, as in a two-bed ward; its outline is appended to
    /// [`Ward::beds`]. A person lying or sitting on the first bed at `shift` from where they
    /// were lies or sits on the second.
    ///
    /// # Errors
    /// If the ward has no bed or no patient (the demo's ward has both).
    pub fn with_second_bed(mut self, shift: Vector3<f32>) -> Result<Ward, WorldError> {
        let (Some(own), Some(patient)) = (self.beds.first().copied(), self.actors.first()) else {
            return Err(WorldError::BadScene(
                "a second bed copies the ward's own bed and its patient's mattress".into(),
            ));
        };
        let centre = own.iter().fold(Vector3::zeros(), |c, p| {
            c + Vector3::new(p[0], 0.0, p[1]) / 4.0
        });
        let head_end = Vector3::new(
            (own[0][0] + own[1][0]) / 2.0,
            0.0,
            (own[0][1] + own[1][1]) / 2.0,
        ) - centre;
        let yaw = head_end.x.atan2(head_end.z);
        let at = Point3::from(centre + shift);
        self.furniture.extend(
            bed(
                at,
                yaw,
                patient.bed_height,
                BED_WIDTH,
                2.0 * head_end.norm(),
            )
            .into_iter()
            .map(|p| Primitive {
                reflectance: 0.75,
                ..p
            }),
        );
        self.beds.push(own.map(|[x, z]| [x + shift.x, z + shift.z]));
        Ok(self)
    }

    /// Timeline time at scene time `t` (seconds since the start), or `None` while the room is
    /// still empty.
    pub fn timeline(&self, t: f32) -> Option<f32> {
        (t >= Self::EMPTY_S).then(|| (t - Self::EMPTY_S).rem_euclid(self.period_s))
    }

    /// The scene at time `t` seconds since the start, with the indices of the actors shown
    /// (instance `i + 1` of the scene's people is `actors[shown[i]]`).
    pub fn scene_at(&self, t: f32) -> (Scene, Vec<usize>) {
        let mut people = Vec::new();
        let mut shown = Vec::new();
        if let Some(tl) = self.timeline(t) {
            for (i, a) in self.actors.iter().enumerate() {
                if let Some(p) = a.person_at(tl) {
                    let id = u8::try_from(people.len() + 1).unwrap_or(u8::MAX);
                    people.push(p.posed(id));
                    shown.push(i);
                }
            }
        }
        (
            Scene {
                room: self.room,
                furniture: self.furniture.clone(),
                people,
            },
            shown,
        )
    }

    /// Ground truth of everyone in the room at time `t`.
    pub fn truth_at(&self, t: f32) -> Vec<GroundTruth> {
        let Some(tl) = self.timeline(t) else {
            return Vec::new();
        };
        self.actors
            .iter()
            .enumerate()
            .filter_map(|(i, a)| {
                let p = a.person_at(tl)?.posed(1);
                Some(GroundTruth {
                    actor: i,
                    joints: p.joints,
                    action: a.action_at(tl)?,
                })
            })
            .collect()
    }

    /// Camera `i` with image geometry `k`.
    pub fn camera(&self, i: usize, k: Intrinsics) -> Option<Camera> {
        Some(Camera {
            intrinsics: k,
            camera_to_world: *self.units.get(i)?,
        })
    }

    /// Whether world point `p` is in the image of any of the first `units` cameras (geometry
    /// `k`): people outside every view cannot be tracked, so the demo does not score them.
    pub fn in_view(&self, p: &Point3<f32>, units: usize, k: Intrinsics) -> bool {
        (0..units.min(self.units.len())).any(|i| self.in_unit_view(p, i, k))
    }

    /// Whether world point `p` is in the image of camera `i` (geometry `k`).
    pub fn in_unit_view(&self, p: &Point3<f32>, i: usize, k: Intrinsics) -> bool {
        self.camera(i, k).is_some_and(|cam| {
            k.project(&(cam.world_to_camera() * p))
                .is_some_and(|(u, v)| {
                    u >= 0.0 && v >= 0.0 && u < k.width as f32 && v < k.height as f32
                })
        })
    }

    /// The host's site frame from the world frame: host (x, y, z) = world (z, x, y), so the
    /// floor is the host's x-y plane and z is up (a rotation, not a mirror).
    pub fn host_from_world() -> Isometry3<f32> {
        let m = Matrix3::new(0.0, 0.0, 1.0, 1.0, 0.0, 0.0, 0.0, 1.0, 0.0);
        Isometry3::from_parts(
            Translation3::identity(),
            UnitQuaternion::from_rotation_matrix(&Rotation3::from_matrix_unchecked(m)),
        )
    }
}

/// Anchor and heading of a person lying in bed such that the world's bed for that pose is at
/// `centre` with `yaw` (two passes: turn, then move; lying is rigid under both).
fn fit_lying(
    body: Body,
    mattress: f32,
    centre: Point3<f32>,
    yaw: f32,
    start: Point3<f32>,
) -> (Point3<f32>, f32) {
    let lying = |anchor: Point3<f32>, heading: f32| Person {
        body,
        pose: Motion {
            action: Action::LieBed,
            params: MotionParams::default(),
        }
        .pose_at(0.0),
        anchor,
        heading,
        support: Action::LieBed.support(),
        bed_height: mattress,
    };
    let (mut anchor, mut heading) = (start, 0.0f32);
    for _ in 0..3 {
        let (_, y) = lying_bed_pose(&lying(anchor, heading).posed(1));
        heading += yaw - y;
        let (c, _) = lying_bed_pose(&lying(anchor, heading).posed(1));
        anchor += centre - Point3::new(c.x, 0.0, c.z);
    }
    (anchor, heading)
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::world::body::joint;
    use crate::world::render::render;

    fn ward() -> Ward {
        Ward::standard().expect("the ward builds")
    }

    #[test]
    fn the_room_is_empty_until_the_timeline_starts() {
        let w = ward();
        assert!(w.truth_at(0.0).is_empty());
        assert!(w.scene_at(Ward::EMPTY_S - 0.1).0.people.is_empty());
        assert_eq!(
            w.truth_at(Ward::EMPTY_S + 1.0).len(),
            2,
            "patient and nurse"
        );
    }

    #[test]
    fn a_second_bed_is_the_first_moved_and_holds_a_patient_moved_with_it() {
        let w = ward();
        let shift = Vector3::new(2.3, 0.0, 0.0);
        let two = w.clone().with_second_bed(shift).expect("a second bed");
        assert_eq!(two.beds.len(), 2);
        for (a, b) in w.beds[0].iter().zip(&two.beds[1]) {
            assert!((b[0] - a[0] - 2.3).abs() < 1e-5 && (b[1] - a[1]).abs() < 1e-5);
        }
        // The patient's lying, moved by the shift, rests on the new bed's mattress: nothing of
        // the body sinks into it and the body rests on it, not in the air.
        let lying = w.actors[0].stretches[0].doing;
        let Doing::Hold {
            action,
            anchor,
            heading,
        } = lying
        else {
            panic!("{lying:?}")
        };
        assert_eq!(action, Action::LieBed);
        let mut moved = two.clone();
        moved.actors.truncate(1);
        moved.actors[0].stretches = vec![stretch(
            0.0,
            Ward::PERIOD_S,
            hold(action, anchor + shift, heading),
        )];
        let (scene, _) = moved.scene_at(Ward::EMPTY_S + 1.0);
        let lowest = crate::world::surface::min_y(&scene.people[0].primitives);
        assert!(
            (lowest - w.actors[0].bed_height).abs() < 1e-3,
            "lowest {lowest}"
        );
        // The new bed is the first one's solids moved by the shift.
        let new_bed = &two.furniture[w.furniture.len()..];
        assert!(!new_bed.is_empty());
        for (old, new) in w.furniture.iter().zip(new_bed) {
            let (a, b) = (old.solid.aabb(), new.solid.aabb());
            assert!((b.0 - a.0 - shift).norm() < 1e-4 && (b.1 - a.1 - shift).norm() < 1e-4);
        }
        // A ward without a bed has nothing to copy.
        assert!(Ward::crowd(2).unwrap().with_second_bed(shift).is_err());
    }

    #[test]
    fn the_patient_sits_up_and_lies_down_in_bed_without_jumping() {
        let w = ward();
        let step = 0.05;
        let mut before: Vec<GroundTruth> = Vec::new();
        let mut sat_up = false;
        for i in 0..(Ward::PERIOD_S / step) as usize {
            let t = Ward::EMPTY_S + i as f32 * step;
            let now = w.truth_at(t);
            for p in &now {
                let Some(q) = before.iter().find(|q| q.actor == p.actor) else {
                    continue;
                };
                sat_up |= q.action == Action::LieBed && p.action == Action::SitBedEdge;
                if ![q.action, p.action].contains(&Action::LieBed) {
                    continue;
                }
                // A one-second blend of 0.5 m moves at most 4 cm a step.
                for j in [joint::HEAD, joint::TORSO] {
                    let d = (p.joints[j] - q.joints[j]).norm();
                    assert!(
                        d < 0.12,
                        "actor {} joint {j} moved {d} m at {t} s ({:?} -> {:?})",
                        p.actor,
                        q.action,
                        p.action
                    );
                }
            }
            let (scene, _) = w.scene_at(t);
            for p in &scene.people {
                let lowest = crate::world::surface::min_y(&p.primitives);
                assert!(lowest > -0.01, "a body {lowest} m under the floor at {t} s");
            }
            before = now;
        }
        assert!(sat_up, "the ward's patient sits up from lying in bed");
    }

    #[test]
    fn the_patient_lies_on_the_bed_and_sits_on_its_edge() {
        let w = ward();
        let t = Ward::EMPTY_S + 5.0;
        let (scene, shown) = w.scene_at(t);
        let patient = &scene.people[shown.iter().position(|&a| a == 0).expect("shown")];
        let lowest = crate::world::surface::min_y(&patient.primitives);
        assert!(
            (lowest - w.actors[0].bed_height).abs() < 1e-3,
            "lowest {lowest}"
        );
        let inside = |x: f32, z: f32| {
            let o = &w.beds[0];
            // Convex quad: the point is on the same side of every edge.
            let side =
                |a: [f32; 2], b: [f32; 2]| (b[0] - a[0]) * (z - a[1]) - (b[1] - a[1]) * (x - a[0]);
            let s: Vec<f32> = (0..4).map(|i| side(o[i], o[(i + 1) % 4])).collect();
            s.iter().all(|v| *v > 0.0) || s.iter().all(|v| *v < 0.0)
        };
        for j in [joint::HEAD, joint::TORSO, joint::R_FOOT, joint::L_FOOT] {
            let p = patient.joints[j];
            assert!(inside(p.x, p.z), "joint {j} at {p:?} is off the bed");
        }
        let sitting = w.truth_at(Ward::EMPTY_S + 20.0);
        assert_eq!(sitting[0].action, Action::SitBedEdge);
        let pelvis_height = sitting[0].joints[joint::TORSO].y;
        assert!(
            pelvis_height > 0.6 && pelvis_height < 1.2,
            "{pelvis_height}"
        );
    }

    #[test]
    fn the_nurse_falls_to_the_floor_and_stays_down() {
        let w = ward();
        let nurse = |tl: f32| {
            w.truth_at(Ward::EMPTY_S + tl)
                .into_iter()
                .find(|g| g.actor == 2)
                .expect("the nurse is in the room")
        };
        let fall_start = w.actors[2]
            .stretches
            .iter()
            .find(|s| {
                matches!(
                    s.doing,
                    Doing::Hold {
                        action: Action::Falling,
                        ..
                    }
                )
            })
            .expect("a fall")
            .start;
        let before = nurse(fall_start - 0.5).joints[joint::HEAD].y;
        let after = nurse(fall_start + 3.0).joints[joint::HEAD].y;
        let later = nurse(fall_start + 8.0).joints[joint::HEAD].y;
        assert!(before > 1.4, "standing head {before}");
        assert!(after < 0.4, "fallen head {after}");
        assert!(
            (after - later).abs() < 0.05,
            "lies still: {after} then {later}"
        );
    }

    #[test]
    fn walks_are_continuous_and_every_actor_is_seen_by_a_unit() {
        let w = ward();
        let k = Intrinsics::itop();
        let mut seen = [false; 3];
        let mut prev: Vec<Option<Point3<f32>>> = vec![None; 3];
        let mut t = Ward::EMPTY_S;
        while t < Ward::EMPTY_S + Ward::PERIOD_S - 0.1 {
            let truth = w.truth_at(t);
            for g in &truth {
                let torso = g.joints[joint::TORSO];
                let getting_up = g.actor == 0 && (w.timeline(t).unwrap_or(0.0) - 18.0).abs() < 0.15;
                if let (Some(p), false) = (prev[g.actor], getting_up) {
                    // 0.1 s apart: no one moves faster than a brisk walk (or a fall).
                    assert!((torso - p).norm() < 0.3, "{} jumps at {t}", g.actor);
                }
                prev[g.actor] = Some(torso);
                for i in 0..w.units.len() {
                    let cam = w.camera(i, k).expect("unit");
                    let c = cam.world_to_camera() * torso;
                    if let Some((u, v)) = k.project(&c) {
                        if u > 0.0 && v > 0.0 && u < k.width as f32 && v < k.height as f32 {
                            seen[g.actor] = true;
                        }
                    }
                }
            }
            for (a, p) in prev.iter_mut().enumerate() {
                if !truth.iter().any(|g| g.actor == a) {
                    *p = None;
                }
            }
            t += 0.1;
        }
        assert_eq!(seen, [true; 3]);
        // Every unit renders the ward.
        let (scene, _) = w.scene_at(Ward::EMPTY_S + 10.0);
        for i in 0..w.units.len() {
            let r = render(&scene, &w.camera(i, k).expect("unit")).expect("renders");
            assert!(
                r.depth.iter().all(|d| *d > 0.0),
                "unit {i} sees walls everywhere"
            );
        }
    }

    #[test]
    fn a_point_below_a_unit_is_in_view_and_a_far_corner_is_not() {
        let w = ward();
        let k = Intrinsics::itop();
        let below = w.units[0].translation.vector;
        let torso = Point3::new(below.x, 1.1, below.z);
        assert!(w.in_view(&torso, 1, k));
        let corner = Point3::new(w.room.max.x - 0.1, 1.1, w.room.max.z - 0.1);
        assert!(!w.in_view(&corner, 3, k));
        assert!(!w.in_view(&torso, 0, k), "no units, nothing in view");
    }

    #[test]
    fn the_host_frame_is_a_rotation_with_z_up() {
        let h = Ward::host_from_world();
        let up = h * Vector3::y();
        assert!((up - Vector3::z()).norm() < 1e-6);
        let p = h * Point3::new(1.0, 2.0, 3.0);
        assert!((p - Point3::new(3.0, 1.0, 2.0)).norm() < 1e-6);
        assert!((h.rotation.to_rotation_matrix().matrix().determinant() - 1.0).abs() < 1e-6);
    }
}
