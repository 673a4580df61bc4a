//! Ground-truth walkers: a person crossing the floor in a straight line at constant speed,
//! swinging arms and legs with rigid bones, and the pose of a unit looking straight down.

use nalgebra::{Isometry3, Translation3, UnitQuaternion};
use protocol::JOINT_COUNT;

/// A person walking in a straight line at constant speed, swinging arms and legs.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Walker {
    /// Floor position at t = 0, m.
    pub start: [f64; 2],
    /// Floor velocity, m/s.
    pub velocity: [f64; 2],
    /// Body scale (1.0 is a 1.7 m adult).
    pub scale: f64,
    /// Gait phase at t = 0, rad.
    pub phase: f64,
}

impl Walker {
    /// Floor position at time `t` seconds.
    pub fn floor_at(&self, t: f64) -> [f64; 2] {
        [
            self.start[0] + self.velocity[0] * t,
            self.start[1] + self.velocity[1] * t,
        ]
    }

    /// The 15 ITOP joints at time `t` seconds, world metres. Limbs are rigid segments, so the
    /// true bone lengths are constant.
    pub fn joints_at(&self, t: f64) -> [[f64; 3]; JOINT_COUNT] {
        let p = self.floor_at(t);
        let speed = self.velocity[0].hypot(self.velocity[1]);
        let walking = (speed / 1.2).min(1.0);
        let heading = if speed > 1e-6 {
            self.velocity[1].atan2(self.velocity[0])
        } else {
            self.phase
        };
        let (fx, fy) = (heading.cos(), heading.sin());
        // The person's left: the units' frames follow ITOP's camera axes (X right, Y up,
        // Z forward), so in the site frame right x up is forward and left is forward x up.
        let (lx, ly) = (fy, -fx);
        let phi = std::f64::consts::TAU * 0.9 * t + self.phase;
        let bob = 0.015 * (2.0 * phi).sin() * walking;
        let s = self.scale;
        let arm = 0.4 * phi.sin() * walking;
        let leg = 0.35 * phi.sin() * walking;
        // (forward, left, up) in the body frame.
        let seg = |from: [f64; 3], len: f64, angle: f64| {
            [
                from[0] + len * angle.sin(),
                from[1],
                from[2] - len * angle.cos(),
            ]
        };
        let rsho = [0.0, -0.19, 1.43];
        let lsho = [0.0, 0.19, 1.43];
        let rhip = [0.0, -0.1, 0.95];
        let lhip = [0.0, 0.1, 0.95];
        let relb = seg(rsho, 0.28, arm);
        let lelb = seg(lsho, 0.28, -arm);
        let rkne = seg(rhip, 0.45, -leg);
        let lkne = seg(lhip, 0.45, leg);
        let local = [
            [0.02, 0.0, 1.62],
            [0.0, 0.0, 1.47],
            rsho,
            lsho,
            relb,
            lelb,
            seg(relb, 0.27, arm + 0.25),
            seg(lelb, 0.27, -arm + 0.25),
            [0.0, 0.0, 1.17],
            rhip,
            lhip,
            rkne,
            lkne,
            seg(rkne, 0.45, -leg - 0.2),
            seg(lkne, 0.45, leg - 0.2),
        ];
        local.map(|[f, l, u]| {
            let (f, l, u) = (f * s, l * s, (u + bob) * s);
            [p[0] + f * fx + l * lx, p[1] + f * fy + l * ly, u]
        })
    }
}

/// A unit looking straight down from `pos` (the top of its image towards world −y), as in
/// the example site file's `rpy_deg = [180, 0, 0]`.
pub fn ceiling_pose(pos: [f64; 3]) -> Isometry3<f64> {
    Isometry3::from_parts(
        Translation3::new(pos[0], pos[1], pos[2]),
        UnitQuaternion::from_euler_angles(std::f64::consts::PI, 0.0, 0.0),
    )
}

#[cfg(test)]
mod tests {
    use super::*;
    use nalgebra::Point3;

    #[test]
    fn a_walker_faces_where_it_goes_with_right_cross_up() {
        let w = Walker {
            start: [1.0, 1.0],
            velocity: [0.6, 0.8],
            scale: 1.0,
            phase: 0.0,
        };
        let j = w.joints_at(0.4);
        let v = |k: usize| nalgebra::Vector3::new(j[k][0], j[k][1], j[k][2]);
        let right = v(2) - v(3) + v(9) - v(10);
        let up = v(1) - (v(9) + v(10)) / 2.0;
        let forward = right.cross(&up);
        let cos = (forward.x * 0.6 + forward.y * 0.8) / forward.xy().norm();
        assert!(cos > 0.99, "{cos}");
    }

    #[test]
    fn walker_bones_are_rigid() {
        let w = Walker {
            start: [0.0, 0.0],
            velocity: [1.2, 0.3],
            scale: 1.0,
            phase: 0.4,
        };
        let len = |j: &[[f64; 3]; JOINT_COUNT], a: protocol::Joint, b: protocol::Joint| {
            let (p, q) = (j[a.index()], j[b.index()]);
            ((p[0] - q[0]).powi(2) + (p[1] - q[1]).powi(2) + (p[2] - q[2]).powi(2)).sqrt()
        };
        let j0 = w.joints_at(0.0);
        for k in 1..50 {
            let j = w.joints_at(f64::from(k) * 0.037);
            for (a, b) in protocol::BONES {
                assert!((len(&j, a, b) - len(&j0, a, b)).abs() < 1e-9);
            }
        }
        // Standing height and feet on the floor.
        assert!((j0[0][2] - 1.62).abs() < 0.03 && j0[13][2] < 0.12);
    }

    #[test]
    fn a_downward_unit_sees_the_floor_below_it_at_its_height() {
        let pose = ceiling_pose([2.0, 3.0, 2.8]);
        let p = pose.inverse() * Point3::new(2.0, 3.0, 0.0);
        assert!((p.coords - nalgebra::Vector3::new(0.0, 0.0, 2.8)).norm() < 1e-9);
    }
}
