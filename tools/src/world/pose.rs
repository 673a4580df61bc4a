//! Poses from joint angles: the pose library, anatomical limits, perturbations and smooth
//! motion sequences.
//!
//! This module owns the [`Pose`] type (root heading and position plus joint angles in
//! radians, with anatomical sign conventions: positive flexion moves a limb forward,
//! positive abduction away from the midline, positive twist rotates a limb internally and
//! turns the spine to the person's right), the limits every pose is clamped to, the library
//! of hospital/ward/shop actions ([`Action`]) and [`Motion`], which turns an action into a
//! pose that changes smoothly with time.
//!
//! Arm poses that put a hand somewhere (hands on hips, phone at ear, pushing a cart) are
//! authored by two-bone inverse kinematics on the reference body and converted back to joint
//! angles, so they stay joint-angle poses that other bodies can wear.

use std::f32::consts::{PI, TAU};

use nalgebra::{UnitQuaternion, Vector3};
use rand::Rng;

/// Number of scalar parameters of a [`Pose`].
pub const POSE_DOF: usize = 37;

/// A body pose: root placement and joint angles (radians).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Pose {
    /// Root displacement on the floor (world x, z) from the person's anchor, metres.
    pub offset: [f32; 2],
    /// Heading about world Y relative to the person's anchor heading.
    pub yaw: f32,
    /// Whole-body pitch: leaning forward positive; -pi/2 lies on the back, +pi/2 on the front.
    pub pitch: f32,
    /// Whole-body roll towards the person's right.
    pub roll: f32,
    /// Lumbar joint `[flex, bend right, twist right]`.
    pub lumbar: [f32; 3],
    /// Thoracic joint, as lumbar.
    pub thorax: [f32; 3],
    /// Neck base, as lumbar.
    pub neck: [f32; 3],
    /// Head on the neck, as lumbar.
    pub head: [f32; 3],
    /// Shoulders `[flex, abduct, internal rotation]`, [right, left].
    pub shoulder: [[f32; 3]; 2],
    /// Elbow flexion.
    pub elbow: [f32; 2],
    /// Wrist flexion.
    pub wrist: [f32; 2],
    /// Hips `[flex, abduct, internal rotation]`.
    pub hip: [[f32; 3]; 2],
    /// Knee flexion.
    pub knee: [f32; 2],
    /// Ankle dorsiflexion (toes up positive).
    pub ankle: [f32; 2],
}

fn deg(d: f32) -> f32 {
    d.to_radians()
}

/// Anatomical limits `(min, max)` of each parameter, in [`Pose::to_array`] order.
/// The offset and yaw are unlimited.
pub fn limits() -> [(f32, f32); POSE_DOF] {
    let inf = (f32::NEG_INFINITY, f32::INFINITY);
    let mut l = [inf; POSE_DOF];
    let set = |l: &mut [(f32, f32); POSE_DOF], i: usize, a: f32, b: f32| l[i] = (deg(a), deg(b));
    set(&mut l, 3, -100.0, 100.0); // pitch
    set(&mut l, 4, -100.0, 100.0); // roll
    let spine = [
        [(-20.0, 55.0), (-25.0, 25.0), (-30.0, 30.0)],
        [(-15.0, 35.0), (-20.0, 20.0), (-30.0, 30.0)],
        [(-35.0, 45.0), (-35.0, 35.0), (-70.0, 70.0)],
        [(-25.0, 30.0), (-20.0, 20.0), (-20.0, 20.0)],
    ];
    for (k, joint) in spine.iter().enumerate() {
        for (a, &(lo, hi)) in joint.iter().enumerate() {
            set(&mut l, 5 + 3 * k + a, lo, hi);
        }
    }
    for side in 0..2 {
        let s = 17 + 3 * side;
        set(&mut l, s, -60.0, 180.0); // shoulder flex
        set(&mut l, s + 1, -40.0, 180.0); // abduct
        set(&mut l, s + 2, -90.0, 95.0); // internal rotation
        set(&mut l, 23 + side, 0.0, 150.0); // elbow
        set(&mut l, 25 + side, -70.0, 70.0); // wrist
        let h = 27 + 3 * side;
        set(&mut l, h, -30.0, 135.0); // hip flex
        set(&mut l, h + 1, -30.0, 50.0); // abduct
        set(&mut l, h + 2, -40.0, 40.0); // internal rotation
        set(&mut l, 33 + side, 0.0, 150.0); // knee
        set(&mut l, 35 + side, -50.0, 35.0); // ankle
    }
    l
}

impl Pose {
    /// Upright, arms relaxed at the sides.
    pub fn standing() -> Self {
        Self {
            offset: [0.0, 0.0],
            yaw: 0.0,
            pitch: 0.0,
            roll: 0.0,
            lumbar: [0.0; 3],
            thorax: [0.0; 3],
            neck: [0.0; 3],
            head: [0.0; 3],
            shoulder: [[deg(2.0), deg(8.0), 0.0]; 2],
            elbow: [deg(12.0); 2],
            wrist: [0.0; 2],
            hip: [[0.0, deg(3.0), 0.0]; 2],
            knee: [deg(3.0); 2],
            ankle: [0.0; 2],
        }
    }

    /// The parameters as a flat array (offset x, z, yaw, pitch, roll, lumbar, thorax, neck,
    /// head, shoulders R then L, elbows, wrists, hips, knees, ankles).
    pub fn to_array(&self) -> [f32; POSE_DOF] {
        let mut a = [0.0; POSE_DOF];
        a[0] = self.offset[0];
        a[1] = self.offset[1];
        a[2] = self.yaw;
        a[3] = self.pitch;
        a[4] = self.roll;
        a[5..8].copy_from_slice(&self.lumbar);
        a[8..11].copy_from_slice(&self.thorax);
        a[11..14].copy_from_slice(&self.neck);
        a[14..17].copy_from_slice(&self.head);
        a[17..20].copy_from_slice(&self.shoulder[0]);
        a[20..23].copy_from_slice(&self.shoulder[1]);
        a[23..25].copy_from_slice(&self.elbow);
        a[25..27].copy_from_slice(&self.wrist);
        a[27..30].copy_from_slice(&self.hip[0]);
        a[30..33].copy_from_slice(&self.hip[1]);
        a[33..35].copy_from_slice(&self.knee);
        a[35..37].copy_from_slice(&self.ankle);
        a
    }

    /// Inverse of [`Pose::to_array`].
    pub fn from_array(a: &[f32; POSE_DOF]) -> Self {
        let t3 = |i: usize| [a[i], a[i + 1], a[i + 2]];
        Self {
            offset: [a[0], a[1]],
            yaw: a[2],
            pitch: a[3],
            roll: a[4],
            lumbar: t3(5),
            thorax: t3(8),
            neck: t3(11),
            head: t3(14),
            shoulder: [t3(17), t3(20)],
            elbow: [a[23], a[24]],
            wrist: [a[25], a[26]],
            hip: [t3(27), t3(30)],
            knee: [a[33], a[34]],
            ankle: [a[35], a[36]],
        }
    }

    /// The pose with every angle clamped into its anatomical limits (NaN becomes 0).
    pub fn clamped(&self) -> Self {
        let mut a = self.to_array();
        for (v, (lo, hi)) in a.iter_mut().zip(limits()) {
            if !v.is_finite() {
                *v = 0.0;
            }
            *v = v.clamp(lo, hi);
        }
        Self::from_array(&a)
    }

    /// Whether every angle is within its limits.
    pub fn within_limits(&self) -> bool {
        self.to_array()
            .iter()
            .zip(limits())
            .all(|(v, (lo, hi))| (lo - 1e-5..=hi + 1e-5).contains(v))
    }

    /// Linear blend `a (1 - w) + b w` of all parameters.
    pub fn lerp(a: &Self, b: &Self, w: f32) -> Self {
        let (x, y) = (a.to_array(), b.to_array());
        let mut o = [0.0; POSE_DOF];
        for i in 0..POSE_DOF {
            o[i] = x[i] + (y[i] - x[i]) * w;
        }
        Self::from_array(&o)
    }

    /// A random variation within the limits; `amount` 1 is a natural person-to-person spread.
    pub fn perturbed<R: Rng>(&self, rng: &mut R, amount: f32) -> Self {
        // Per-parameter spread (radians), larger for the free-moving arms.
        let mut sd = [0.0f32; POSE_DOF];
        sd[2] = 0.05;
        sd[3] = 0.03;
        sd[4] = 0.03;
        for v in &mut sd[5..17] {
            *v = 0.06;
        }
        for v in &mut sd[17..23] {
            *v = 0.18;
        }
        sd[23] = 0.2;
        sd[24] = 0.2;
        sd[25] = 0.2;
        sd[26] = 0.2;
        for v in &mut sd[27..33] {
            *v = 0.06;
        }
        sd[33] = 0.08;
        sd[34] = 0.08;
        sd[35] = 0.06;
        sd[36] = 0.06;
        let mut a = self.to_array();
        for (v, s) in a.iter_mut().zip(sd) {
            // Sum of two uniforms: a cheap bell shape with bounded support.
            let n: f32 = rng.random_range(-1.0..1.0f32) + rng.random_range(-1.0..1.0f32);
            *v += n * s * amount;
        }
        Self::from_array(&a).clamped()
    }

    /// Sets an arm from its upper-arm and forearm directions in the thorax frame, with x
    /// measured *outward* from the midline (so one description serves both sides).
    pub fn set_arm(&mut self, side: usize, upper: Vector3<f32>, fore: Vector3<f32>) {
        let s = super::body::side_sign(side);
        let out = |v: Vector3<f32>| Vector3::new(v.x * s, v.y, v.z);
        let (sh, el) = arm_from_directions(side, out(upper), out(fore));
        self.shoulder[side] = sh;
        self.elbow[side] = el;
        self.wrist[side] = 0.0;
    }

    /// Sets an arm so that the reference body's hand joint reaches `target`, given relative
    /// to its shoulder in the thorax frame with x outward; `pole` says where the elbow points.
    pub fn reach(&mut self, side: usize, target: Vector3<f32>, pole: Vector3<f32>) {
        let (u, f) = two_bone_ik(target, pole, REF_UPPER_ARM, REF_FOREARM_TO_HAND);
        self.set_arm(side, u, f);
    }
}

/// Reference upper-arm length used for authoring, metres.
const REF_UPPER_ARM: f32 = 0.323;
/// Reference elbow-to-hand-joint length used for authoring, metres.
const REF_FOREARM_TO_HAND: f32 = 0.329;

/// Two-bone inverse kinematics: directions of the first and second bone so that a chain of
/// lengths `l1`, `l2` from the origin reaches `target` (clamped to reach), bending towards
/// `pole`.
pub fn two_bone_ik(
    target: Vector3<f32>,
    pole: Vector3<f32>,
    l1: f32,
    l2: f32,
) -> (Vector3<f32>, Vector3<f32>) {
    let d = target
        .norm()
        .clamp((l1 - l2).abs() + 1e-3, l1 + l2 - 1e-4)
        .max(1e-3);
    let t = target.try_normalize(1e-9).unwrap_or(-Vector3::y());
    let a = (l1 * l1 - l2 * l2 + d * d) / (2.0 * d);
    let h = (l1 * l1 - a * a).max(0.0).sqrt();
    let p = (pole - t * pole.dot(&t))
        .try_normalize(1e-9)
        .unwrap_or_else(|| t.cross(&Vector3::x()).normalize());
    let elbow = t * a + p * h;
    let upper = elbow / l1;
    let fore = (t * d - elbow) / l2;
    (upper, fore)
}

/// Converts arm bone directions (thorax frame, person's right +X) into shoulder angles and
/// elbow flexion for `side`, inverting [`super::body::limb_rotation`].
pub fn arm_from_directions(
    side: usize,
    upper: Vector3<f32>,
    fore: Vector3<f32>,
) -> ([f32; 3], f32) {
    let s = super::body::side_sign(side);
    // Work in right-side coordinates: the left side is the mirror image.
    let u = Vector3::new(upper.x * s, upper.y, upper.z)
        .try_normalize(1e-9)
        .unwrap_or(-Vector3::y());
    let c = Vector3::new(fore.x * s, fore.y, fore.z)
        .try_normalize(1e-9)
        .unwrap_or(-Vector3::y());
    let abd = u.x.clamp(-1.0, 1.0).asin();
    let flex = u.z.atan2(-u.y);
    let r0 = UnitQuaternion::from_axis_angle(&Vector3::x_axis(), -flex)
        * UnitQuaternion::from_axis_angle(&Vector3::z_axis(), abd);
    let cl = r0.inverse() * c;
    let elbow = (-cl.y).clamp(-1.0, 1.0).acos();
    // With the elbow straight the twist is undetermined: keep it neutral.
    let twist = if elbow > 1e-3 { -cl.x.atan2(cl.z) } else { 0.0 };
    ([flex, abd, twist], elbow)
}

/// What a person is doing.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash)]
pub enum Action {
    /// Standing still, with a slight sway.
    Standing,
    /// A walking cycle, moving forward.
    Walking,
    /// Turning on the spot.
    Turning,
    /// Sitting on a chair.
    SitChair,
    /// Sitting on the edge of a bed.
    SitBedEdge,
    /// Lying on a bed.
    LieBed,
    /// Lying on the floor after a fall.
    LieFloor,
    /// Falling from standing to the floor.
    Falling,
    /// Bending down to pick something up.
    Bending,
    /// Crouching.
    Crouching,
    /// Reaching forward.
    ReachForward,
    /// Reaching up.
    ReachUp,
    /// Reaching sideways.
    ReachSide,
    /// Waving one hand.
    Waving,
    /// Arms crossed over the chest.
    ArmsCrossed,
    /// Hands on the hips.
    HandsOnHips,
    /// Holding a phone at the ear.
    PhoneAtEar,
    /// Walking while pushing a cart or walker.
    PushingCart,
    /// Falling backwards from standing: sitting back, then onto the back.
    FallingBackward,
    /// Falling sideways from standing: the knees give, the body tips onto its side.
    FallingSideways,
    /// Kneeling upright on both knees.
    Kneeling,
    /// Sitting on the floor, legs out in front, hands behind on the floor.
    SitFloor,
}

/// How the scene must support the body.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Support {
    /// The lowest point of the body rests on the floor.
    Floor,
    /// Feet on the floor, seated on something placed under the thighs (chair, bed edge).
    Seat,
    /// Lying on a bed: the lowest point rests on the mattress.
    Bed,
}

impl Action {
    /// The actions the datasets draw from (synthetic-v2's: its bytes depend on this list).
    pub const ALL: [Action; 18] = [
        Action::Standing,
        Action::Walking,
        Action::Turning,
        Action::SitChair,
        Action::SitBedEdge,
        Action::LieBed,
        Action::LieFloor,
        Action::Falling,
        Action::Bending,
        Action::Crouching,
        Action::ReachForward,
        Action::ReachUp,
        Action::ReachSide,
        Action::Waving,
        Action::ArmsCrossed,
        Action::HandsOnHips,
        Action::PhoneAtEar,
        Action::PushingCart,
    ];

    /// The ward's motions beyond [`Action::ALL`] (the suite's falls backward and sideways, and
    /// getting down onto the floor on purpose).
    pub const WARD: [Action; 4] = [
        Action::FallingBackward,
        Action::FallingSideways,
        Action::Kneeling,
        Action::SitFloor,
    ];

    /// How the scene supports this action.
    pub fn support(self) -> Support {
        match self {
            Action::SitChair | Action::SitBedEdge => Support::Seat,
            Action::LieBed => Support::Bed,
            _ => Support::Floor,
        }
    }

    /// Whether the action is "standing or moving on the spot", like ITOP's recordings.
    pub fn is_upright(self) -> bool {
        !matches!(
            self,
            Action::SitChair
                | Action::SitBedEdge
                | Action::LieBed
                | Action::LieFloor
                | Action::Falling
                | Action::FallingBackward
                | Action::FallingSideways
                | Action::Kneeling
                | Action::SitFloor
                | Action::Crouching
                | Action::Bending
        )
    }
}

/// Random parameters of one motion (drawn once, so a sequence is consistent over time).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct MotionParams {
    /// Which side leads (0 right, 1 left) for one-handed actions.
    pub side: usize,
    /// Speed factor (cadence, wave rate, turn rate), about 0.8-1.2.
    pub speed: f32,
    /// Amplitude factor, about 0.8-1.2.
    pub amplitude: f32,
    /// Phase offset in cycles.
    pub phase: f32,
    /// Turning direction (+1 or -1).
    pub turn: f32,
    /// Variant selector in [0, 1) (e.g. which way one falls, or both hands).
    pub variant: f32,
}

impl MotionParams {
    /// Draws parameters.
    pub fn random<R: Rng>(rng: &mut R) -> Self {
        Self {
            side: rng.random_range(0..2),
            speed: rng.random_range(0.8..1.2),
            amplitude: rng.random_range(0.8..1.2),
            phase: rng.random_range(0.0..1.0),
            turn: if rng.random_bool(0.5) { 1.0 } else { -1.0 },
            variant: rng.random_range(0.0..1.0),
        }
    }
}

impl Default for MotionParams {
    fn default() -> Self {
        Self {
            side: 0,
            speed: 1.0,
            amplitude: 1.0,
            phase: 0.0,
            turn: 1.0,
            variant: 0.0,
        }
    }
}

/// An action unfolding over time: [`Motion::pose_at`] is continuous in `t`.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Motion {
    /// The action.
    pub action: Action,
    /// Its random parameters.
    pub params: MotionParams,
}

/// Smooth 0 -> 1 -> 0 blend with plateaus: rises over [0, 0.3], holds, falls over [0.7, 1].
fn there_and_back(phase: f32) -> f32 {
    let p = phase.rem_euclid(1.0);
    let ease = |x: f32| 0.5 - 0.5 * (PI * x.clamp(0.0, 1.0)).cos();
    if p < 0.3 {
        ease(p / 0.3)
    } else if p < 0.7 {
        1.0
    } else {
        ease((1.0 - p) / 0.3)
    }
}

/// The key pose of an action (its held or most characteristic moment).
pub fn key_pose(action: Action, p: &MotionParams) -> Pose {
    let mut q = Pose::standing();
    let a = p.amplitude;
    let side = p.side.min(1);
    let other = 1 - side;
    let sgn = super::body::side_sign(side);
    match action {
        Action::Standing | Action::Turning | Action::Walking => {}
        Action::SitChair | Action::SitBedEdge => {
            let bed = action == Action::SitBedEdge;
            let hip = if bed { 80.0 } else { 90.0 };
            let knee = if bed { 75.0 } else { 90.0 };
            q.hip = [[deg(hip), deg(6.0), 0.0], [deg(hip), deg(6.0), 0.0]];
            q.knee = [deg(knee); 2];
            q.lumbar = [deg(5.0 * a), 0.0, 0.0];
            q.thorax = [deg(5.0), 0.0, 0.0];
            if bed {
                // Hands resting on the mattress beside the thighs.
                q.shoulder = [[deg(-5.0), deg(18.0), 0.0]; 2];
                q.elbow = [deg(8.0); 2];
            } else {
                // Hands resting on the thighs.
                q.shoulder = [[deg(25.0), deg(10.0), deg(10.0)]; 2];
                q.elbow = [deg(60.0); 2];
            }
        }
        Action::LieBed => {
            q.pitch = deg(-90.0);
            q.hip = [[deg(5.0), deg(5.0), 0.0]; 2];
            q.hip[side][0] = deg(20.0 * p.variant);
            q.knee = [deg(5.0), deg(5.0)];
            q.knee[side] = deg(40.0 * p.variant);
            q.shoulder = [[0.0, deg(12.0), 0.0]; 2];
            q.neck = [deg(15.0), 0.0, deg(20.0 * (p.variant - 0.5))];
        }
        Action::LieFloor => {
            // After a fall: face down, on the side (propped on the lower arm) or on the back.
            // Face down, the limbs lie along the floor: an arm or the toes pointing into it
            // would hold the body up off the floor.
            let v = p.variant;
            if v < 0.4 {
                q.pitch = deg(90.0);
                q.roll = deg(6.0 * sgn);
                q.neck = [deg(-15.0), 0.0, deg(60.0 * sgn)];
                q.shoulder[side] = [deg(165.0), deg(15.0 * a), 0.0];
                q.elbow[side] = deg(25.0);
                q.shoulder[other] = [deg(5.0), deg(15.0), 0.0];
                q.elbow[other] = deg(10.0);
                q.hip[side] = [deg(5.0), deg(25.0 * a), 0.0];
                q.knee[side] = deg(45.0 * a);
                q.hip[other] = [deg(2.0), deg(8.0), 0.0];
                q.knee[other] = deg(5.0);
                // Toes pointing back along the floor.
                q.ankle = [deg(-45.0); 2];
            } else if v < 0.7 {
                q.pitch = deg(5.0);
                q.roll = deg(88.0 * sgn);
                q.neck = [deg(-5.0), deg(-15.0 * sgn), 0.0];
                q.shoulder[side] = [deg(80.0), deg(10.0), 0.0];
                q.elbow[side] = deg(40.0);
                q.shoulder[other] = [deg(30.0), deg(5.0), 0.0];
                q.elbow[other] = deg(30.0);
                q.hip[side] = [deg(40.0 * a), deg(0.0), 0.0];
                q.knee[side] = deg(60.0 * a);
                q.hip[other] = [deg(15.0), 0.0, 0.0];
                q.knee[other] = deg(25.0);
            } else {
                q.pitch = deg(-88.0);
                q.neck = [deg(20.0), 0.0, deg(30.0 * sgn)];
                q.shoulder[side] = [deg(120.0 * a), deg(60.0), 0.0];
                q.elbow[side] = deg(30.0);
                q.shoulder[other] = [deg(20.0), deg(40.0), 0.0];
                q.elbow[other] = deg(60.0);
                q.hip[side] = [deg(50.0 * a), deg(15.0), 0.0];
                q.knee[side] = deg(80.0 * a);
                q.hip[other] = [deg(5.0), deg(10.0), 0.0];
                q.knee[other] = deg(10.0);
            }
        }
        Action::Falling => {
            // The mid-fall moment: knees buckling, trunk pitching, arms out to break it.
            q.pitch = deg(40.0);
            q.hip = [[deg(45.0), deg(8.0), 0.0]; 2];
            q.knee = [deg(70.0); 2];
            q.shoulder = [[deg(100.0), deg(30.0), 0.0]; 2];
            q.elbow = [deg(20.0); 2];
            q.neck = [deg(-20.0), 0.0, 0.0];
        }
        Action::FallingBackward => {
            // The mid-fall moment backwards: seat dropping, trunk tipping back, arms forward
            // and the chin tucked.
            q.pitch = deg(-35.0);
            q.hip = [[deg(55.0), deg(8.0), 0.0]; 2];
            q.knee = [deg(75.0); 2];
            q.shoulder = [[deg(70.0), deg(25.0), 0.0]; 2];
            q.elbow = [deg(30.0); 2];
            q.neck = [deg(30.0), 0.0, 0.0];
        }
        Action::FallingSideways => {
            // The mid-fall moment sideways: knees giving, the body tipping to the side it
            // lands on, that arm out to catch it.
            q.pitch = deg(10.0);
            q.roll = deg(35.0 * sgn);
            q.hip = [[deg(35.0), deg(5.0), 0.0]; 2];
            q.knee = [deg(55.0); 2];
            q.shoulder[side] = [deg(20.0), deg(75.0), 0.0];
            q.elbow[side] = deg(15.0);
            q.shoulder[other] = [deg(40.0), deg(30.0), 0.0];
            q.elbow[other] = deg(40.0);
            q.neck = [0.0, deg(-20.0 * sgn), 0.0];
        }
        Action::Kneeling => {
            // Upright on both knees, shins along the floor, toes pointing back.
            q.hip = [[deg(8.0), deg(6.0), 0.0]; 2];
            q.knee = [deg(100.0); 2];
            q.ankle = [deg(-40.0); 2];
            q.shoulder = [[deg(15.0), deg(12.0), 0.0]; 2];
            q.elbow = [deg(30.0); 2];
        }
        Action::SitFloor => {
            // Sitting on the floor, knees up and feet flat, leaning back a little on the arms.
            q.pitch = deg(-12.0);
            q.hip = [[deg(105.0), deg(10.0), 0.0]; 2];
            q.knee = [deg(95.0 * a); 2];
            q.shoulder = [[deg(-35.0), deg(15.0), 0.0]; 2];
            q.elbow = [deg(5.0); 2];
            q.neck = [deg(-10.0), 0.0, 0.0];
        }
        Action::Bending => {
            q.pitch = deg(45.0 * a);
            q.hip = [[deg(50.0 * a), deg(5.0), 0.0]; 2];
            q.knee = [deg(20.0); 2];
            q.lumbar = [deg(35.0 * a), 0.0, 0.0];
            q.thorax = [deg(20.0 * a), 0.0, 0.0];
            q.neck = [deg(-20.0), 0.0, 0.0];
            // The arms hang towards the floor.
            let trunk = q.pitch + q.lumbar[0] + q.thorax[0];
            q.shoulder = [[trunk * 0.9, deg(10.0), 0.0]; 2];
            q.elbow = [deg(15.0); 2];
        }
        Action::Crouching => {
            q.pitch = deg(35.0);
            q.hip = [[deg(115.0), deg(20.0), deg(-10.0)]; 2];
            q.knee = [deg(130.0); 2];
            q.ankle = [deg(30.0); 2];
            q.lumbar = [deg(10.0), 0.0, 0.0];
            q.thorax = [deg(10.0), 0.0, 0.0];
            q.neck = [deg(-25.0), 0.0, 0.0];
            q.shoulder = [[deg(60.0), deg(15.0), 0.0]; 2];
            q.elbow = [deg(50.0); 2];
        }
        Action::ReachForward => {
            q.lumbar = [deg(8.0 * a), 0.0, deg(-8.0 * sgn)];
            q.reach(
                side,
                Vector3::new(0.02, -0.02, 0.64),
                Vector3::new(0.3, -1.0, 0.0),
            );
            if p.variant > 0.6 {
                q.reach(
                    other,
                    Vector3::new(0.02, -0.02, 0.64),
                    Vector3::new(0.3, -1.0, 0.0),
                );
            }
        }
        Action::ReachUp => {
            q.neck = [deg(-20.0), 0.0, 0.0];
            q.reach(
                side,
                Vector3::new(0.02, 0.63, 0.12),
                Vector3::new(1.0, 0.0, 0.3),
            );
            if p.variant > 0.5 {
                q.reach(
                    other,
                    Vector3::new(0.02, 0.63, 0.12),
                    Vector3::new(1.0, 0.0, 0.3),
                );
            }
        }
        Action::ReachSide => {
            q.lumbar = [0.0, deg(10.0 * a * sgn), 0.0];
            q.reach(
                side,
                Vector3::new(0.63, 0.02, 0.08),
                Vector3::new(0.0, -1.0, -0.2),
            );
            q.hip[other][1] = deg(8.0);
        }
        Action::Waving => {
            q.set_arm(
                side,
                Vector3::new(0.85, -0.1, 0.35),
                Vector3::new(0.0, 1.0, 0.15),
            );
        }
        Action::ArmsCrossed => {
            q.reach(
                0,
                Vector3::new(-0.36, -0.26, 0.17),
                Vector3::new(0.4, -1.0, 0.3),
            );
            q.reach(
                1,
                Vector3::new(-0.36, -0.22, 0.19),
                Vector3::new(0.4, -1.0, 0.3),
            );
        }
        Action::HandsOnHips => {
            for s in 0..2 {
                q.reach(
                    s,
                    Vector3::new(-0.01, -0.5, -0.02),
                    Vector3::new(1.0, 0.0, -0.3),
                );
            }
        }
        Action::PhoneAtEar => {
            q.reach(
                side,
                Vector3::new(-0.065, 0.235, 0.03),
                Vector3::new(0.5, -0.6, 0.6),
            );
            q.neck = [deg(5.0), deg(8.0 * sgn), 0.0];
        }
        Action::PushingCart => {
            q.lumbar = [deg(10.0), 0.0, 0.0];
            for s in 0..2 {
                q.reach(
                    s,
                    Vector3::new(0.04, -0.42, 0.45),
                    Vector3::new(0.3, -1.0, 0.0),
                );
            }
        }
    }
    q.clamped()
}

/// Walking legs (and swinging arms unless `arms` is false) at cycle phase `ph` (cycles).
fn walk_pose(base: &Pose, ph: f32, amp: f32, arms: bool) -> Pose {
    let mut q = *base;
    for side in 0..2 {
        let phi = TAU * (ph + 0.5 * side as f32);
        let hip = deg(22.0 * amp) * phi.sin();
        // The knee flexes in swing (hip moving forward) and a little at heel strike.
        let swing = (phi.cos()).max(0.0);
        q.hip[side][0] = deg(5.0) + hip;
        q.knee[side] = deg(6.0) + deg(55.0 * amp) * swing * swing;
        q.ankle[side] = deg(10.0) * (phi + 0.8).sin();
        if arms {
            q.shoulder[side][0] = -0.7 * hip;
            q.elbow[side] = deg(18.0) + deg(10.0) * (-phi.sin()).max(0.0);
        }
    }
    q.lumbar[2] = deg(4.0 * amp) * (TAU * ph).sin();
    q.thorax[2] = -deg(6.0 * amp) * (TAU * ph).sin();
    q
}

impl Motion {
    /// A motion with random parameters.
    pub fn random<R: Rng>(action: Action, rng: &mut R) -> Self {
        Self {
            action,
            params: MotionParams::random(rng),
        }
    }

    /// The natural length of one cycle or event, seconds.
    pub fn duration(&self) -> f32 {
        match self.action {
            Action::Walking | Action::PushingCart => 1.1 / self.params.speed,
            Action::Waving => 0.8 / self.params.speed,
            Action::Falling | Action::FallingBackward | Action::FallingSideways => 1.2,
            Action::Turning => 2.0 * PI / (1.0 * self.params.speed),
            Action::Bending
            | Action::Crouching
            | Action::ReachForward
            | Action::ReachUp
            | Action::ReachSide
            | Action::SitChair
            | Action::SitBedEdge => 5.0 / self.params.speed,
            _ => 4.0,
        }
    }

    /// The pose at time `t` seconds (continuous in `t`).
    pub fn pose_at(&self, t: f32) -> Pose {
        let t = if t.is_finite() { t } else { 0.0 };
        let p = &self.params;
        let key = key_pose(self.action, p);
        let stand = Pose::standing();
        // A slow sway and breathing on every pose so static frames are never identical.
        let sway = (TAU * (0.23 * t + p.phase)).sin();
        let q = match self.action {
            Action::Walking => {
                let cyc = t / self.duration() + p.phase;
                let mut q = walk_pose(&key, cyc, p.amplitude, true);
                // Two steps of about 0.65 m per cycle.
                let dist = 1.3 * p.amplitude * (t / self.duration());
                q.offset = [0.0, dist];
                q
            }
            Action::PushingCart => {
                let cyc = t / self.duration() + p.phase;
                let mut q = walk_pose(&key, cyc, 0.7 * p.amplitude, false);
                q.offset = [0.0, 0.9 * p.amplitude * (t / self.duration())];
                q
            }
            Action::Turning => {
                let cyc = t / 1.2 * p.speed + p.phase;
                let mut q = walk_pose(&key, cyc, 0.25, true);
                q.yaw = p.turn * p.speed * t;
                q
            }
            Action::Waving => {
                let mut q = key;
                let w = (TAU * (t / self.duration() + p.phase)).sin() * 0.45 * p.amplitude;
                q.set_arm(
                    p.side.min(1),
                    Vector3::new(0.85, -0.1, 0.35),
                    Vector3::new(w, 1.0, 0.15),
                );
                q
            }
            Action::Falling | Action::FallingBackward | Action::FallingSideways => {
                // Standing -> buckling (key) -> lying, one way through over `duration`. A
                // fall forward lies as `p.variant` says; backwards lands on the back,
                // sideways on the side.
                let u = (t / self.duration()).clamp(0.0, 1.0);
                let landing = match self.action {
                    Action::FallingBackward => MotionParams {
                        variant: 0.85,
                        ..*p
                    },
                    Action::FallingSideways => MotionParams {
                        variant: 0.55,
                        ..*p
                    },
                    _ => *p,
                };
                let lying = key_pose(Action::LieFloor, &landing);
                let ease = |x: f32| 0.5 - 0.5 * (PI * x).cos();
                if u < 0.5 {
                    Pose::lerp(&stand, &key, ease(u / 0.5))
                } else {
                    Pose::lerp(&key, &lying, ease((u - 0.5) / 0.5))
                }
            }
            Action::Bending
            | Action::Crouching
            | Action::ReachForward
            | Action::ReachUp
            | Action::ReachSide
            | Action::SitChair
            | Action::SitBedEdge => {
                let w = there_and_back(t / self.duration() + p.phase);
                // Sitting motions hold the seated pose; the others go there and back.
                if matches!(self.action, Action::SitChair | Action::SitBedEdge) {
                    key
                } else {
                    Pose::lerp(&stand, &key, w)
                }
            }
            _ => key,
        };
        let mut q = q;
        q.thorax[0] += deg(1.5) * sway;
        q.neck[2] += deg(6.0) * (TAU * (0.11 * t + p.phase)).sin();
        if self.action.support() == Support::Floor && self.action.is_upright() {
            q.lumbar[1] += deg(1.5) * sway;
        }
        q.clamped()
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::world::body::{joint, Body, BodyShape, Skeleton};
    use rand::SeedableRng;
    use rand_chacha::ChaCha8Rng;

    fn joints_of(p: &Pose) -> [nalgebra::Point3<f32>; 15] {
        let b = Body::new(BodyShape::default()).expect("valid");
        Skeleton::pose(&b, p).itop_joints(&b.dims)
    }

    #[test]
    fn array_round_trip_and_limits() {
        let p = key_pose(Action::Crouching, &MotionParams::default());
        assert_eq!(Pose::from_array(&p.to_array()), p);
        let mut bad = Pose::standing();
        bad.knee[0] = -1.0;
        bad.elbow[1] = f32::NAN;
        assert!(!bad.within_limits());
        let c = bad.clamped();
        assert!(c.within_limits());
        assert_eq!(c.knee[0], 0.0);
    }

    #[test]
    fn arm_directions_round_trip() {
        for side in 0..2 {
            let s = crate::world::body::side_sign(side);
            let up = Vector3::new(0.3 * s, -0.7, 0.5).normalize();
            let fo = Vector3::new(-0.6 * s, 0.2, 0.6).normalize();
            let (sh, el) = arm_from_directions(side, up, fo);
            let r = crate::world::body::limb_rotation(sh, s);
            let u2 = r * Vector3::new(0.0, -1.0, 0.0);
            let f2 = r
                * UnitQuaternion::from_axis_angle(&Vector3::x_axis(), -el)
                * Vector3::new(0.0, -1.0, 0.0);
            assert!((u2 - up).norm() < 1e-4, "{u2:?} {up:?}");
            assert!((f2 - fo).norm() < 1e-4, "{f2:?} {fo:?}");
        }
    }

    #[test]
    fn library_poses_put_the_hands_where_they_belong() {
        let p = MotionParams::default();
        let j = joints_of(&key_pose(Action::HandsOnHips, &p));
        for (h, hip) in [(joint::R_HAND, joint::R_HIP), (joint::L_HAND, joint::L_HIP)] {
            let d = (j[h] - j[hip]).norm();
            assert!(d < 0.12, "hand to hip {d}");
        }
        let j = joints_of(&key_pose(Action::PhoneAtEar, &p));
        let d = (j[joint::R_HAND] - j[joint::HEAD]).norm();
        assert!(d < 0.2, "hand to head {d}");
        let j = joints_of(&key_pose(Action::ReachUp, &p));
        assert!(j[joint::R_HAND].y > j[joint::HEAD].y + 0.2);
        let j = joints_of(&key_pose(Action::ArmsCrossed, &p));
        // Each hand ends on the other side of the body, near the other elbow.
        assert!(j[joint::R_HAND].x < 0.0 && j[joint::L_HAND].x > 0.0);
        assert!((j[joint::R_HAND] - j[joint::L_ELBOW]).norm() < 0.15);
    }

    #[test]
    fn every_motion_is_within_limits_and_smooth() {
        let mut rng = ChaCha8Rng::seed_from_u64(3);
        for a in Action::ALL.into_iter().chain(Action::WARD) {
            let m = Motion::random(a, &mut rng);
            let mut prev = m.pose_at(0.0);
            for k in 1..200 {
                let t = k as f32 / 60.0;
                let q = m.pose_at(t);
                assert!(q.within_limits(), "{a:?} at {t}");
                let (x, y) = (prev.to_array(), q.to_array());
                for i in 0..POSE_DOF {
                    // At 60 Hz nothing may jump by more than 0.12 rad (or 12 cm).
                    assert!((x[i] - y[i]).abs() < 0.12, "{a:?} dof {i} jumps at {t}");
                }
                prev = q;
            }
        }
    }

    #[test]
    fn walking_moves_forward_and_alternates_legs() {
        let m = Motion {
            action: Action::Walking,
            params: MotionParams::default(),
        };
        let d = m.duration();
        assert!(m.pose_at(2.0 * d).offset[1] > 2.0);
        let a = m.pose_at(0.25 * d);
        assert!(a.hip[0][0] > a.hip[1][0] + 0.3);
        let b = m.pose_at(0.75 * d);
        assert!(b.hip[1][0] > b.hip[0][0] + 0.3);
    }

    #[test]
    fn perturbation_stays_in_limits_and_changes_the_pose() {
        let mut rng = ChaCha8Rng::seed_from_u64(9);
        let base = key_pose(Action::Crouching, &MotionParams::default());
        let p = base.perturbed(&mut rng, 1.5);
        assert!(p.within_limits());
        assert_ne!(p, base);
    }
}
