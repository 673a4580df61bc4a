//! Scripted people for the event tests and demos: postures (standing, sitting, lying) and
//! timed moves between them (walking, sitting down, falling, getting out of bed), giving the
//! 15 ITOP joints in world metres at any time.
//!
//! This module owns only the ground-truth motion; [`super::SimUnit::capture`] turns it
//! into what a ceiling unit would send. Postures use the body proportions of
//! [`super::Walker`] (a 1.7 m adult); moves interpolate every joint between postures, so
//! bone lengths are only approximately kept mid-move, as fusion's soft bone constraint
//! tolerates.

use protocol::JOINT_COUNT;

use super::walker::Walker;

/// The 15 joints, world metres, ITOP order.
pub type Pose = [[f64; 3]; JOINT_COUNT];

/// Maps a body-frame point (forward, left, up) at floor point `at` facing `heading` (radians
/// from world +x) to the world.
fn place(at: [f64; 2], heading: f64, local: [[f64; 3]; JOINT_COUNT]) -> Pose {
    let (fx, fy) = (heading.cos(), heading.sin());
    let (lx, ly) = (-fy, fx);
    local.map(|[f, l, u]| [at[0] + f * fx + l * lx, at[1] + f * fy + l * ly, u])
}

/// Standing still at `at`, facing `heading`.
pub fn standing(at: [f64; 2], heading: f64) -> Pose {
    Walker {
        start: at,
        velocity: [0.0, 0.0],
        scale: 1.0,
        phase: heading,
    }
    .joints_at(0.0)
}

/// Sitting upright on a seat `seat_m` high, hips above `at`, thighs along `heading`, feet
/// towards the floor.
pub fn sitting(at: [f64; 2], heading: f64, seat_m: f64) -> Pose {
    let h = seat_m + 0.08;
    let sho = h + 0.48;
    let feet = (h - 0.45).max(0.05);
    place(
        at,
        heading,
        [
            [0.02, 0.0, h + 0.67],
            [0.0, 0.0, h + 0.52],
            [0.0, -0.19, sho],
            [0.0, 0.19, sho],
            [0.05, -0.2, sho - 0.28],
            [0.05, 0.2, sho - 0.28],
            [0.3, -0.17, h + 0.05],
            [0.3, 0.17, h + 0.05],
            [0.0, 0.0, h + 0.22],
            [0.0, -0.1, h],
            [0.0, 0.1, h],
            [0.45, -0.1, h],
            [0.45, 0.1, h],
            [0.47, -0.1, feet],
            [0.47, 0.1, feet],
        ],
    )
}

/// Lying on the back on a surface `surface_m` high (0 for the floor), torso above `at`, head
/// towards `heading`.
pub fn lying(at: [f64; 2], heading: f64, surface_m: f64) -> Pose {
    let z = surface_m + 0.1;
    place(
        at,
        heading,
        [
            [0.45, 0.0, z + 0.02],
            [0.30, 0.0, z],
            [0.26, -0.19, z],
            [0.26, 0.19, z],
            [0.0, -0.24, z],
            [0.0, 0.24, z],
            [-0.26, -0.25, z],
            [-0.26, 0.25, z],
            [0.0, 0.0, z],
            [-0.22, -0.1, z],
            [-0.22, 0.1, z],
            [-0.67, -0.1, z],
            [-0.67, 0.1, z],
            [-1.12, -0.1, z - 0.03],
            [-1.12, 0.1, z - 0.03],
        ],
    )
}

/// How a move goes from one posture to the next.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Ease {
    /// Constant speed.
    Linear,
    /// Starting and ending gently (sitting down, lying down, getting up).
    Smooth,
    /// Accelerating all the way, as under gravity (a fall).
    Fall,
}

impl Ease {
    fn at(self, u: f64) -> f64 {
        let u = u.clamp(0.0, 1.0);
        match self {
            Ease::Linear => u,
            Ease::Smooth => u * u * (3.0 - 2.0 * u),
            Ease::Fall => u * u,
        }
    }
}

#[derive(Debug, Clone, Copy, PartialEq)]
// A script holds a handful of segments; boxing the pose would only cost a pointer chase.
#[allow(clippy::large_enum_variant)]
enum Motion {
    Hold,
    Walk(Walker),
    Move { to: Pose, ease: Ease },
}

#[derive(Debug, Clone, Copy, PartialEq)]
struct Segment {
    start_s: f64,
    duration_s: f64,
    from: Pose,
    motion: Motion,
}

/// A person's timed sequence of postures and moves, from t = 0.
#[derive(Debug, Clone, PartialEq)]
pub struct Script {
    start: Pose,
    segments: Vec<Segment>,
}

fn floor_of(p: &Pose) -> [f64; 2] {
    let t = p[protocol::Joint::Torso.index()];
    [t[0], t[1]]
}

impl Script {
    /// A script starting in posture `start`.
    pub fn new(start: Pose) -> Self {
        Script {
            start,
            segments: Vec::new(),
        }
    }

    /// The posture at the end of the script so far.
    pub fn end_pose(&self) -> Pose {
        self.segments
            .last()
            .map_or(self.start, |s| s.pose_at(s.duration_s))
    }

    /// The script's length, seconds.
    pub fn duration(&self) -> f64 {
        self.segments
            .last()
            .map_or(0.0, |s| s.start_s + s.duration_s)
    }

    fn push(mut self, duration_s: f64, motion: Motion) -> Self {
        let seg = Segment {
            start_s: self.duration(),
            duration_s: duration_s.max(1e-6),
            from: self.end_pose(),
            motion,
        };
        self.segments.push(seg);
        self
    }

    /// Stays in the current posture for `secs`.
    pub fn hold(self, secs: f64) -> Self {
        self.push(secs, Motion::Hold)
    }

    /// Walks in a straight line from the current floor position to `to` at `speed` m/s
    /// (from a standing posture), then stands there.
    pub fn walk_to(self, to: [f64; 2], speed: f64) -> Self {
        let from = floor_of(&self.end_pose());
        let (dx, dy) = (to[0] - from[0], to[1] - from[1]);
        let d = dx.hypot(dy);
        let speed = speed.max(0.1);
        let secs = d / speed;
        let v = if d > 0.0 {
            [dx / secs, dy / secs]
        } else {
            [0.0, 0.0]
        };
        self.push(
            secs,
            Motion::Walk(Walker {
                start: from,
                velocity: v,
                scale: 1.0,
                phase: dy.atan2(dx),
            }),
        )
    }

    /// Moves every joint to posture `to` over `secs`.
    pub fn move_to(self, to: Pose, secs: f64, ease: Ease) -> Self {
        self.push(secs, Motion::Move { to, ease })
    }

    /// The joints at time `t` seconds (the first posture before 0, the last after the end).
    pub fn joints_at(&self, t: f64) -> Pose {
        let i = self.segments.partition_point(|s| s.start_s <= t);
        match i.checked_sub(1).and_then(|k| self.segments.get(k)) {
            None => self.start,
            Some(s) => s.pose_at(t - s.start_s),
        }
    }
}

impl Segment {
    fn pose_at(&self, dt: f64) -> Pose {
        let dt = dt.clamp(0.0, self.duration_s);
        match self.motion {
            Motion::Hold => self.from,
            Motion::Walk(w) => {
                if dt >= self.duration_s {
                    // Arrived: standing, facing the way they walked.
                    standing(w.floor_at(self.duration_s), w.phase)
                } else {
                    w.joints_at(dt)
                }
            }
            Motion::Move { to, ease } => {
                let u = ease.at(dt / self.duration_s);
                let mut p = self.from;
                for (a, b) in p.iter_mut().zip(&to) {
                    for k in 0..3 {
                        a[k] += (b[k] - a[k]) * u;
                    }
                }
                p
            }
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use protocol::Joint;

    #[test]
    fn postures_have_the_heights_the_detectors_expect() {
        let head = |p: &Pose| p[Joint::Head.index()][2];
        assert!((head(&standing([1.0, 1.0], 0.0)) - 1.62).abs() < 0.03);
        let chair = sitting([1.0, 1.0], 0.0, 0.45);
        assert!((1.1..1.3).contains(&head(&chair)), "{}", head(&chair));
        let bed_edge = sitting([1.0, 1.0], 0.0, 0.55);
        assert!((1.2..1.4).contains(&head(&bed_edge)));
        let floor = lying([1.0, 1.0], 0.0, 0.0);
        assert!(floor.iter().all(|j| j[2] < 0.2));
        let bed = lying([1.0, 1.0], 0.0, 0.55);
        assert!((0.6..0.8).contains(&head(&bed)));
    }

    #[test]
    fn a_script_moves_through_its_segments() {
        let s = Script::new(standing([0.0, 0.0], 0.0))
            .walk_to([2.0, 0.0], 1.0)
            .hold(1.0)
            .move_to(lying([2.0, 0.0], 0.0, 0.0), 0.5, Ease::Fall);
        assert!((s.duration() - 3.5).abs() < 1e-9);
        let torso = |t: f64| s.joints_at(t)[Joint::Torso.index()];
        assert!(torso(-1.0)[0].abs() < 1e-9);
        assert!((torso(1.0)[0] - 1.0).abs() < 1e-9);
        assert!((torso(2.5)[0] - 2.0).abs() < 1e-9);
        // A fall starts slowly and ends fast.
        let head = |t: f64| s.joints_at(t)[Joint::Head.index()][2];
        assert!(head(3.25) - head(3.5) > head(3.0) - head(3.25));
        assert!(head(10.0) < 0.2);
    }
}
