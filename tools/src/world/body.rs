//! People's bodies: shape parameters, the kinematic skeleton and the ITOP joints.
//!
//! This module owns body *dimensions* (derived from a [`BodyShape`]: stature, proportions,
//! girth, clothing), forward kinematics of a [`Pose`] into segment frames ([`Skeleton`]) and
//! the derivation of the 15 ITOP joints from the skeleton the way the real ITOP ground truth
//! defines them (see `shared/notes/itop.md`): the neck is the midpoint of the shoulders, the
//! torso the midpoint of the neck and the hip centre, the head joint sits above the head's
//! centre, the hand joint in the middle of the hand, the hip joints higher and wider than the
//! anatomical hip centres and the foot joint below the ankle.
//!
//! Body frames use the world's handedness: X towards the person's right, Y up, Z forward
//! (the direction the person faces). The root is the pelvis: the midpoint of the two
//! anatomical hip-joint centres.

use nalgebra::{Isometry3, Point3, Translation3, UnitQuaternion, Vector3};
use rand::Rng;

use super::look::Look;
use super::pose::Pose;
use super::WorldError;

/// Number of ITOP joints.
pub const NUM_JOINTS: usize = 15;

/// ITOP joint indices (order of the ITOP label files).
pub mod joint {
    /// Head.
    pub const HEAD: usize = 0;
    /// Neck (midpoint of the shoulders).
    pub const NECK: usize = 1;
    /// Right shoulder.
    pub const R_SHOULDER: usize = 2;
    /// Left shoulder.
    pub const L_SHOULDER: usize = 3;
    /// Right elbow.
    pub const R_ELBOW: usize = 4;
    /// Left elbow.
    pub const L_ELBOW: usize = 5;
    /// Right hand.
    pub const R_HAND: usize = 6;
    /// Left hand.
    pub const L_HAND: usize = 7;
    /// Torso (midpoint of the neck and the hip centre).
    pub const TORSO: usize = 8;
    /// Right hip.
    pub const R_HIP: usize = 9;
    /// Left hip.
    pub const L_HIP: usize = 10;
    /// Right knee.
    pub const R_KNEE: usize = 11;
    /// Left knee.
    pub const L_KNEE: usize = 12;
    /// Right foot.
    pub const R_FOOT: usize = 13;
    /// Left foot.
    pub const L_FOOT: usize = 14;
}

/// ITOP joint names in label order.
pub const JOINT_NAMES: [&str; NUM_JOINTS] = [
    "Head",
    "Neck",
    "R Shoulder",
    "L Shoulder",
    "R Elbow",
    "L Elbow",
    "R Hand",
    "L Hand",
    "Torso",
    "R Hip",
    "L Hip",
    "R Knee",
    "L Knee",
    "R Foot",
    "L Foot",
];

/// Stature of the reference body that the reference lengths below describe, metres.
///
/// The reference lengths reproduce real ITOP's median label bone lengths exactly.
pub const REFERENCE_STATURE: f32 = 1.77;

/// Which body parameter set a body is built with.
///
/// Synthetic-v2 was generated with [`BodyVersion::V2`] and stays reproducible with it; new data
/// uses [`BodyVersion::V3`], whose labels have real ITOP's median bone lengths (see
/// [`ShapeRanges::stature_of`] and [`Dimensions::hip_label_follow`]).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, Default)]
pub enum BodyVersion {
    /// Synthetic-v2's bodies: statures uniform over the range, hip labels fixed on the pelvis.
    #[default]
    V2,
    /// Statures with ITOP's median inside the same range; hip labels turn with the thigh's
    /// flexion.
    V3,
}

/// Free shape parameters of one person.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct BodyShape {
    /// Standing height (floor to top of head), metres; 1.45-2.0.
    pub stature: f32,
    /// Leg length relative to the stature's norm (the trunk compensates); about 0.94-1.06.
    pub leg_ratio: f32,
    /// Arm length relative to the norm; about 0.94-1.06.
    pub arm_ratio: f32,
    /// Shoulder breadth relative to the norm; about 0.88-1.12.
    pub shoulder_breadth: f32,
    /// Hip breadth relative to the norm; about 0.9-1.1.
    pub hip_breadth: f32,
    /// Girth: 0.8 slim, 1.0 average, 1.5 heavy. Scales limb and trunk radii.
    pub girth: f32,
    /// Extra radius of loose clothing over the trunk and limbs, metres (0-0.05).
    pub clothing: f32,
    /// Head size relative to the norm; about 0.94-1.06.
    pub head_size: f32,
    /// Body parameter set.
    pub version: BodyVersion,
}

impl Default for BodyShape {
    fn default() -> Self {
        Self {
            stature: REFERENCE_STATURE,
            leg_ratio: 1.0,
            arm_ratio: 1.0,
            shoulder_breadth: 1.0,
            hip_breadth: 1.0,
            girth: 1.0,
            clothing: 0.01,
            head_size: 1.0,
            version: BodyVersion::V2,
        }
    }
}

/// Ranges that random shapes are drawn from.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct ShapeRanges {
    /// Stature range, metres.
    pub stature: (f32, f32),
    /// Girth range.
    pub girth: (f32, f32),
    /// Clothing bulk range, metres.
    pub clothing: (f32, f32),
    /// Half-width of the proportion factors around 1 (legs, arms, head).
    pub proportion: f32,
    /// Half-width of the breadth factors around 1 (shoulders, hips).
    pub breadth: f32,
    /// Body parameter set of the shapes drawn (it also decides the stature distribution).
    pub version: BodyVersion,
}

impl ShapeRanges {
    /// The full adult range of the issue: 1.45-2.0 m, slim to heavy, light to loose clothes;
    /// [`BodyVersion::V3`] bodies, statures with median [`REFERENCE_STATURE`].
    pub fn adults() -> Self {
        Self {
            version: BodyVersion::V3,
            ..Self::synthetic_v2()
        }
    }

    /// Synthetic-v2's shapes (frozen): the adult range with [`BodyVersion::V2`] bodies, statures
    /// uniform over 1.45-2.0 m.
    pub fn synthetic_v2() -> Self {
        Self {
            stature: (1.45, 2.0),
            girth: (0.8, 1.5),
            clothing: (0.0, 0.05),
            proportion: 0.05,
            breadth: 0.1,
            version: BodyVersion::V2,
        }
    }

    /// The stature of `x`, a value drawn uniformly from [`Self::stature`]. V2 takes `x` as it
    /// is (median 1.725 m over 1.45-2.0 m, while ITOP's people and the reference lengths have
    /// 1.77 m: every bone came out 2.5 % short). V3 maps the lower half of the range onto
    /// `lo..REFERENCE_STATURE` and the upper half onto `REFERENCE_STATURE..hi`, linearly, so
    /// the range and its variety stay and the median is the reference stature.
    pub fn stature_of(&self, x: f32) -> f32 {
        let (lo, hi) = self.stature;
        let m = REFERENCE_STATURE;
        if self.version == BodyVersion::V2 || !(lo < m && m < hi) {
            return x;
        }
        let mid = 0.5 * (lo + hi);
        if x <= mid {
            lo + (x - lo) * (m - lo) / (mid - lo)
        } else {
            m + (x - mid) * (hi - m) / (hi - mid)
        }
    }

    /// Statures like ITOP's subjects (head-to-foot joint extent about 1.62-1.77 m).
    pub fn itop_like() -> Self {
        Self {
            stature: (1.68, 1.86),
            ..Self::adults()
        }
    }
}

impl BodyShape {
    /// Draws a random shape.
    pub fn random<R: Rng>(rng: &mut R, r: &ShapeRanges) -> Self {
        let p = r.proportion.max(0.0);
        let b = r.breadth.max(0.0);
        let mut f = |h: f32| 1.0 + rng.random_range(-1.0..=1.0f32) * h;
        let leg_ratio = f(p);
        let arm_ratio = f(p);
        let head_size = f(p);
        let shoulder_breadth = f(b);
        let hip_breadth = f(b);
        Self {
            stature: r.stature_of(rng.random_range(r.stature.0..=r.stature.1)),
            leg_ratio,
            arm_ratio,
            shoulder_breadth,
            hip_breadth,
            girth: rng.random_range(r.girth.0..=r.girth.1),
            clothing: rng.random_range(r.clothing.0..=r.clothing.1),
            head_size,
            version: r.version,
        }
    }

    /// Checks the parameters are finite and physically sensible.
    pub fn validate(&self) -> Result<(), WorldError> {
        let ok = |v: f32, lo: f32, hi: f32| (lo..=hi).contains(&v);
        if ok(self.stature, 0.8, 2.3)
            && ok(self.leg_ratio, 0.7, 1.3)
            && ok(self.arm_ratio, 0.7, 1.3)
            && ok(self.shoulder_breadth, 0.6, 1.4)
            && ok(self.hip_breadth, 0.6, 1.4)
            && ok(self.girth, 0.5, 2.5)
            && ok(self.clothing, 0.0, 0.2)
            && ok(self.head_size, 0.7, 1.3)
        {
            Ok(())
        } else {
            Err(WorldError::BadShape(format!("{self:?}")))
        }
    }
}

/// Lengths, offsets and radii of one body, metres, derived from a [`BodyShape`].
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Dimensions {
    /// Half the distance between the anatomical hip-joint centres.
    pub hip_half_width: f32,
    /// ITOP hip joint offset from the pelvis origin (right side; left mirrors X).
    pub hip_label: Vector3<f32>,
    /// Pelvis origin to lumbar joint.
    pub pelvis_to_lumbar: Vector3<f32>,
    /// Lumbar joint to thorax joint.
    pub lumbar_to_thorax: Vector3<f32>,
    /// Thorax joint to the right shoulder joint (left mirrors X).
    pub thorax_to_shoulder: Vector3<f32>,
    /// Thorax joint to the neck base (C7).
    pub thorax_to_neck: Vector3<f32>,
    /// Neck base to the head pivot (C1).
    pub neck_to_head: Vector3<f32>,
    /// Head pivot to the head's centre.
    pub head_centre: Vector3<f32>,
    /// Head pivot to the ITOP head joint.
    pub head_label: Vector3<f32>,
    /// Head semi-axes (x, y, z).
    pub head_semi: Vector3<f32>,
    /// Shoulder to elbow.
    pub upper_arm: f32,
    /// Elbow to wrist.
    pub forearm: f32,
    /// Wrist to the ITOP hand joint.
    pub hand_label: f32,
    /// Wrist to fingertips.
    pub hand_length: f32,
    /// Hip centre to knee.
    pub thigh: f32,
    /// Knee to ankle.
    pub shin: f32,
    /// Ankle to the ITOP foot joint, in the foot frame.
    pub foot_label: Vector3<f32>,
    /// Ankle to the heel, in the foot frame.
    pub heel: Vector3<f32>,
    /// Ankle to the toes, in the foot frame.
    pub toe: Vector3<f32>,
    /// Radius scale of limbs and trunk (girth).
    pub girth: f32,
    /// Extra clothing radius.
    pub clothing: f32,
    /// Breadth factor of the shoulders (for the trunk surface).
    pub shoulder_breadth: f32,
    /// Breadth factor of the hips (for the trunk surface).
    pub hip_breadth: f32,
    /// Overall length scale (stature / reference).
    pub scale: f32,
    /// Share of its thigh's flexion that a hip label turns through about the hip-joint centre
    /// (0: fixed on the pelvis). A label fixed on the pelvis 6.8 cm from the pivot shortens
    /// hip-knee by 6 cm on a seated person, while real ITOP's hip-knee spread (5-95 %
    /// 0.487-0.533 m) is no wider than its statures': its labels keep the thigh rigid. Turning
    /// with the thigh (1) keeps hip-knee; neck-hip centre lengthens on a seated person instead
    /// (about 6 cm at 90 degrees) and hip width a little when the thighs flex unequally.
    pub hip_label_follow: f32,
}

impl Dimensions {
    /// Derives the dimensions of a shape. The reference body (all factors 1, stature
    /// [`REFERENCE_STATURE`]) has ITOP's median label bone lengths.
    pub fn from_shape(s: &BodyShape) -> Result<Self, WorldError> {
        s.validate()?;
        let k = s.stature / REFERENCE_STATURE;
        // The legs are about 53 % of the stature; longer legs shorten the trunk so that the
        // stature holds.
        let kl = k * s.leg_ratio;
        let kt = k * (1.0 - 0.53 * s.leg_ratio) / 0.47;
        let ka = k * s.arm_ratio;
        let kh = k * s.head_size;
        let sb = s.shoulder_breadth;
        let hb = s.hip_breadth;
        Ok(Self {
            hip_half_width: 0.09 * k * hb,
            hip_label: Vector3::new(0.1155 * k * hb, 0.0634 * kt, 0.0),
            pelvis_to_lumbar: Vector3::new(0.0, 0.10 * kt, 0.0),
            lumbar_to_thorax: Vector3::new(0.0, 0.20 * kt, 0.0),
            thorax_to_shoulder: Vector3::new(0.1825 * k * sb, 0.2634 * kt, 0.0),
            thorax_to_neck: Vector3::new(0.0, 0.24 * kt, -0.01 * kt),
            neck_to_head: Vector3::new(0.0, 0.10 * kt, 0.015 * kt),
            head_centre: Vector3::new(0.0, 0.08 * kh, 0.02 * kh),
            head_label: Vector3::new(0.0, 0.169 * kh, -0.005 * kh),
            head_semi: Vector3::new(0.078, 0.108, 0.098) * kh,
            upper_arm: 0.323 * ka,
            forearm: 0.265 * ka,
            hand_label: 0.064 * ka,
            hand_length: 0.185 * ka,
            thigh: 0.44 * kl,
            shin: 0.433 * kl,
            foot_label: Vector3::new(0.0, -0.05 * kl, 0.03 * k),
            heel: Vector3::new(0.0, -0.045 * kl, -0.05 * k),
            toe: Vector3::new(0.0, -0.05 * kl, 0.175 * k),
            girth: s.girth,
            clothing: s.clothing,
            shoulder_breadth: sb,
            hip_breadth: hb,
            scale: k,
            hip_label_follow: match s.version {
                BodyVersion::V2 => 0.0,
                BodyVersion::V3 => 1.0,
            },
        })
    }

    /// Height of the ankle centre above the sole, metres.
    pub fn ankle_height(&self) -> f32 {
        -self.foot_label.y + 0.02 * self.scale
    }
}

/// A person's body: shape and the dimensions derived from it.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Body {
    /// Free parameters.
    pub shape: BodyShape,
    /// Derived lengths and radii.
    pub dims: Dimensions,
    /// Materials (hair, skin, clothes); [`Look::WHITE`] until dressed.
    pub look: Look,
}

impl Body {
    /// Builds a body from a shape.
    pub fn new(shape: BodyShape) -> Result<Self, WorldError> {
        Ok(Self {
            shape,
            dims: Dimensions::from_shape(&shape)?,
            look: Look::WHITE,
        })
    }
}

/// Body segments with their own frames.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash)]
pub enum Segment {
    /// Pelvis (root).
    Pelvis,
    /// Lower trunk above the lumbar joint.
    Lumbar,
    /// Upper trunk above the thoracic joint.
    Thorax,
    /// Neck above its base.
    Neck,
    /// Head above its pivot.
    Head,
    /// Upper arm (side 0 right, 1 left).
    UpperArm(usize),
    /// Forearm.
    Forearm(usize),
    /// Hand.
    Hand(usize),
    /// Thigh.
    Thigh(usize),
    /// Shin.
    Shin(usize),
    /// Foot.
    Foot(usize),
}

/// Posed segment frames of one body, in the body's root space (pelvis origin at 0 unless
/// the skeleton was placed with [`Skeleton::placed`]).
#[derive(Debug, Clone, PartialEq)]
pub struct Skeleton {
    /// Pelvis frame.
    pub pelvis: Isometry3<f32>,
    /// Lumbar frame.
    pub lumbar: Isometry3<f32>,
    /// Thorax frame.
    pub thorax: Isometry3<f32>,
    /// Neck frame (origin at the neck base).
    pub neck: Isometry3<f32>,
    /// Head frame (origin at the head pivot).
    pub head: Isometry3<f32>,
    /// Upper-arm frames (origin at the shoulder joint), [right, left].
    pub upper_arm: [Isometry3<f32>; 2],
    /// Forearm frames (origin at the elbow).
    pub forearm: [Isometry3<f32>; 2],
    /// Hand frames (origin at the wrist).
    pub hand: [Isometry3<f32>; 2],
    /// Thigh frames (origin at the hip-joint centre).
    pub thigh: [Isometry3<f32>; 2],
    /// Shin frames (origin at the knee).
    pub shin: [Isometry3<f32>; 2],
    /// Foot frames (origin at the ankle).
    pub foot: [Isometry3<f32>; 2],
}

/// +1 for the right side (index 0), -1 for the left (index 1).
pub fn side_sign(side: usize) -> f32 {
    if side == 0 {
        1.0
    } else {
        -1.0
    }
}

fn rx(a: f32) -> UnitQuaternion<f32> {
    UnitQuaternion::from_axis_angle(&Vector3::x_axis(), a)
}
fn ry(a: f32) -> UnitQuaternion<f32> {
    UnitQuaternion::from_axis_angle(&Vector3::y_axis(), a)
}
fn rz(a: f32) -> UnitQuaternion<f32> {
    UnitQuaternion::from_axis_angle(&Vector3::z_axis(), a)
}

/// Rotation of a spine-like joint (bone pointing up): `[flex forward, bend right, twist right]`.
pub fn spine_rotation(a: [f32; 3]) -> UnitQuaternion<f32> {
    ry(a[2]) * rx(a[0]) * rz(-a[1])
}

/// Rotation of a ball joint whose bone hangs down (shoulder, hip):
/// `[flex forward, abduct outward, rotate internally]` for side `s` (+1 right, -1 left).
///
/// The bone direction is `(s sin abd, -cos abd cos flex, cos abd sin flex)`.
pub fn limb_rotation(a: [f32; 3], s: f32) -> UnitQuaternion<f32> {
    rx(-a[0]) * rz(s * a[1]) * ry(-s * a[2])
}

/// Root orientation: yaw about world Y, then pitch (lean forward positive), then roll
/// (towards the person's right positive).
pub fn root_rotation(yaw: f32, pitch: f32, roll: f32) -> UnitQuaternion<f32> {
    ry(yaw) * rx(pitch) * rz(-roll)
}

fn child(
    parent: &Isometry3<f32>,
    offset: Vector3<f32>,
    rot: UnitQuaternion<f32>,
) -> Isometry3<f32> {
    parent * Isometry3::from_parts(Translation3::from(offset), rot)
}

fn mirror(v: Vector3<f32>, s: f32) -> Vector3<f32> {
    Vector3::new(v.x * s, v.y, v.z)
}

impl Skeleton {
    /// Forward kinematics of `pose` for `body`, with the pelvis origin at the root space's
    /// origin.
    pub fn pose(body: &Body, pose: &Pose) -> Self {
        let d = &body.dims;
        let pelvis = Isometry3::from_parts(
            Translation3::identity(),
            root_rotation(pose.yaw, pose.pitch, pose.roll),
        );
        let lumbar = child(&pelvis, d.pelvis_to_lumbar, spine_rotation(pose.lumbar));
        let thorax = child(&lumbar, d.lumbar_to_thorax, spine_rotation(pose.thorax));
        let neck = child(&thorax, d.thorax_to_neck, spine_rotation(pose.neck));
        let head = child(&neck, d.neck_to_head, spine_rotation(pose.head));
        let arm = |side: usize| {
            let s = side_sign(side);
            let ua = child(
                &thorax,
                mirror(d.thorax_to_shoulder, s),
                limb_rotation(pose.shoulder[side], s),
            );
            let fa = child(
                &ua,
                Vector3::new(0.0, -d.upper_arm, 0.0),
                rx(-pose.elbow[side]),
            );
            let ha = child(
                &fa,
                Vector3::new(0.0, -d.forearm, 0.0),
                rx(-pose.wrist[side]),
            );
            (ua, fa, ha)
        };
        let leg = |side: usize| {
            let s = side_sign(side);
            let th = child(
                &pelvis,
                Vector3::new(s * d.hip_half_width, 0.0, 0.0),
                limb_rotation(pose.hip[side], s),
            );
            let sh = child(&th, Vector3::new(0.0, -d.thigh, 0.0), rx(pose.knee[side]));
            let ft = child(&sh, Vector3::new(0.0, -d.shin, 0.0), rx(-pose.ankle[side]));
            (th, sh, ft)
        };
        let (ua0, fa0, ha0) = arm(0);
        let (ua1, fa1, ha1) = arm(1);
        let (th0, sh0, ft0) = leg(0);
        let (th1, sh1, ft1) = leg(1);
        Self {
            pelvis,
            lumbar,
            thorax,
            neck,
            head,
            upper_arm: [ua0, ua1],
            forearm: [fa0, fa1],
            hand: [ha0, ha1],
            thigh: [th0, th1],
            shin: [sh0, sh1],
            foot: [ft0, ft1],
        }
    }

    /// The same skeleton moved rigidly by `placement` (root space to world).
    pub fn placed(&self, placement: &Isometry3<f32>) -> Self {
        let m = |f: &Isometry3<f32>| placement * f;
        let m2 = |f: &[Isometry3<f32>; 2]| [placement * f[0], placement * f[1]];
        Self {
            pelvis: m(&self.pelvis),
            lumbar: m(&self.lumbar),
            thorax: m(&self.thorax),
            neck: m(&self.neck),
            head: m(&self.head),
            upper_arm: m2(&self.upper_arm),
            forearm: m2(&self.forearm),
            hand: m2(&self.hand),
            thigh: m2(&self.thigh),
            shin: m2(&self.shin),
            foot: m2(&self.foot),
        }
    }

    /// Frame of a segment.
    pub fn frame(&self, seg: Segment) -> &Isometry3<f32> {
        match seg {
            Segment::Pelvis => &self.pelvis,
            Segment::Lumbar => &self.lumbar,
            Segment::Thorax => &self.thorax,
            Segment::Neck => &self.neck,
            Segment::Head => &self.head,
            Segment::UpperArm(s) => &self.upper_arm[s.min(1)],
            Segment::Forearm(s) => &self.forearm[s.min(1)],
            Segment::Hand(s) => &self.hand[s.min(1)],
            Segment::Thigh(s) => &self.thigh[s.min(1)],
            Segment::Shin(s) => &self.shin[s.min(1)],
            Segment::Foot(s) => &self.foot[s.min(1)],
        }
    }

    /// The ITOP hip joint of `side`: a point of the pelvis, turned about the hip-joint centre by
    /// [`Dimensions::hip_label_follow`] of the thigh's flexion.
    fn hip_label(&self, d: &Dimensions, side: usize) -> Point3<f32> {
        let s = side_sign(side);
        let label = mirror(d.hip_label, s);
        if d.hip_label_follow == 0.0 {
            return self.pelvis * Point3::from(label);
        }
        let centre = Vector3::new(s * d.hip_half_width, 0.0, 0.0);
        // Flexion of the thigh in the pelvis frame (see `limb_rotation`'s bone direction).
        let bone = (self.pelvis.rotation.inverse() * self.thigh[side].rotation)
            * Vector3::new(0.0, -1.0, 0.0);
        let flex = bone.z.atan2(-bone.y);
        let turned = centre + rx(-d.hip_label_follow * flex) * (label - centre);
        self.pelvis * Point3::from(turned)
    }

    /// The 15 ITOP joints, following ITOP's label conventions.
    pub fn itop_joints(&self, d: &Dimensions) -> [Point3<f32>; NUM_JOINTS] {
        let o = Point3::origin();
        let at = |f: &Isometry3<f32>, v: Vector3<f32>| f * Point3::from(v);
        let mut j = [o; NUM_JOINTS];
        for side in 0..2 {
            j[joint::R_SHOULDER + side] = self.upper_arm[side] * o;
            j[joint::R_ELBOW + side] = self.forearm[side] * o;
            j[joint::R_HAND + side] = at(&self.hand[side], Vector3::new(0.0, -d.hand_label, 0.0));
            j[joint::R_HIP + side] = self.hip_label(d, side);
            j[joint::R_KNEE + side] = self.shin[side] * o;
            j[joint::R_FOOT + side] = at(&self.foot[side], d.foot_label);
        }
        j[joint::HEAD] = at(&self.head, d.head_label);
        // The two derived joints, exactly as real ITOP defines them.
        j[joint::NECK] = nalgebra::center(&j[joint::R_SHOULDER], &j[joint::L_SHOULDER]);
        let hip_centre = nalgebra::center(&j[joint::R_HIP], &j[joint::L_HIP]);
        j[joint::TORSO] = nalgebra::center(&j[joint::NECK], &hip_centre);
        j
    }
}

/// Bone pairs of the ITOP skeleton used for the bone-length table, with names.
pub const ITOP_BONES: [(&str, usize, usize); 15] = [
    ("head-neck", joint::HEAD, joint::NECK),
    ("shoulder width", joint::R_SHOULDER, joint::L_SHOULDER),
    ("R shoulder-elbow", joint::R_SHOULDER, joint::R_ELBOW),
    ("L shoulder-elbow", joint::L_SHOULDER, joint::L_ELBOW),
    ("R elbow-hand", joint::R_ELBOW, joint::R_HAND),
    ("L elbow-hand", joint::L_ELBOW, joint::L_HAND),
    ("neck-torso", joint::NECK, joint::TORSO),
    ("hip width", joint::R_HIP, joint::L_HIP),
    ("R hip-knee", joint::R_HIP, joint::R_KNEE),
    ("L hip-knee", joint::L_HIP, joint::L_KNEE),
    ("R knee-foot", joint::R_KNEE, joint::R_FOOT),
    ("L knee-foot", joint::L_KNEE, joint::L_FOOT),
    ("torso-R hip", joint::TORSO, joint::R_HIP),
    ("torso-L hip", joint::TORSO, joint::L_HIP),
    ("R-L foot", joint::R_FOOT, joint::L_FOOT),
];

/// Real ITOP's median label bone lengths (metres), from `shared/notes/itop.md`.
/// "neck-hip centre" is measured from the neck to the mean of the two hips.
pub const ITOP_MEDIAN_BONES: [(&str, f32); 8] = [
    ("head-neck", 0.246),
    ("shoulder width", 0.365),
    ("shoulder-elbow", 0.323),
    ("elbow-hand", 0.329),
    ("neck-hip centre", 0.500),
    ("hip width", 0.231),
    ("hip-knee", 0.504),
    ("knee-foot", 0.484),
];

/// The eight ITOP bone lengths of one frame, in [`ITOP_MEDIAN_BONES`] order; left and right
/// bones each contribute (so shoulder-elbow etc. return both sides).
pub fn itop_bone_lengths(j: &[Point3<f32>; NUM_JOINTS]) -> [Vec<f32>; 8] {
    use joint::*;
    let d = |a: usize, b: usize| (j[a] - j[b]).norm();
    let hip_c = nalgebra::center(&j[R_HIP], &j[L_HIP]);
    [
        vec![d(HEAD, NECK)],
        vec![d(R_SHOULDER, L_SHOULDER)],
        vec![d(R_SHOULDER, R_ELBOW), d(L_SHOULDER, L_ELBOW)],
        vec![d(R_ELBOW, R_HAND), d(L_ELBOW, L_HAND)],
        vec![(j[NECK] - hip_c).norm()],
        vec![d(R_HIP, L_HIP)],
        vec![d(R_HIP, R_KNEE), d(L_HIP, L_KNEE)],
        vec![d(R_KNEE, R_FOOT), d(L_KNEE, L_FOOT)],
    ]
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn reference_body_has_itop_median_bones() {
        let body = Body::new(BodyShape::default()).expect("valid");
        let sk = Skeleton::pose(&body, &Pose::standing());
        let j = sk.itop_joints(&body.dims);
        let lens = itop_bone_lengths(&j);
        for (k, (name, want)) in ITOP_MEDIAN_BONES.iter().enumerate() {
            for got in &lens[k] {
                assert!((got - want).abs() < 0.01, "{name}: {got} vs {want}");
            }
        }
    }

    #[test]
    fn right_side_is_positive_x_in_the_body_frame() {
        let body = Body::new(BodyShape::default()).expect("valid");
        let j = Skeleton::pose(&body, &Pose::standing()).itop_joints(&body.dims);
        assert!(j[joint::R_SHOULDER].x > 0.1 && j[joint::L_SHOULDER].x < -0.1);
        assert!(j[joint::HEAD].y > j[joint::NECK].y + 0.2);
        assert!(j[joint::R_FOOT].y < j[joint::R_KNEE].y - 0.4);
    }

    #[test]
    fn limb_rotation_bone_direction_formula() {
        let (f, a) = (0.4f32, 0.3f32);
        for side in 0..2 {
            let s = side_sign(side);
            let b = limb_rotation([f, a, 0.7], s) * Vector3::new(0.0, -1.0, 0.0);
            let want = Vector3::new(s * a.sin(), -a.cos() * f.cos(), a.cos() * f.sin());
            assert!((b - want).norm() < 1e-5);
        }
    }

    #[test]
    fn bad_shapes_are_rejected() {
        let s = BodyShape {
            stature: f32::NAN,
            ..BodyShape::default()
        };
        assert!(Body::new(s).is_err());
        let s = BodyShape {
            girth: -1.0,
            ..BodyShape::default()
        };
        assert!(Body::new(s).is_err());
    }
}
