//! The floor from a person's feet, and the world frame it fixes.
//!
//! The feet of a walking person stay close to the floor, so the visible foot joints of every
//! unit, mapped into the reference unit's camera frame, lie in a slab parallel to the floor
//! about as thick as a step is high. A plane fitted through them (RANSAC on three points, then
//! the least-squares plane of the inliers: the eigenvector of their covariance with the
//! smallest eigenvalue) gives the up axis; the plane sits at the feet's mean height, so the
//! floor is `foot_height_m` below it. Which way is up comes from the body: heads are above
//! feet.

use nalgebra::{Isometry3, Matrix3, Point3, Rotation3, Translation3, UnitQuaternion, Vector3};
use rand::{Rng, SeedableRng};

/// A plane `normal . x = offset` with a unit normal.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Plane {
    /// Unit normal.
    pub normal: Vector3<f64>,
    /// `normal . x` of the plane's points.
    pub offset: f64,
}

impl Plane {
    /// Signed distance of `p` along the normal.
    pub fn distance(&self, p: &Point3<f64>) -> f64 {
        self.normal.dot(&p.coords) - self.offset
    }
}

/// What [`fit_plane`] found.
#[derive(Debug, Clone, PartialEq)]
pub struct PlaneFit {
    /// The least-squares plane of the inliers.
    pub plane: Plane,
    /// Points within the threshold of it.
    pub inlier_count: usize,
    /// RMS distance of the inliers from the plane, metres.
    pub rms_m: f64,
    /// Standard deviation of the inliers along their second principal axis, metres: how far
    /// the points spread across the floor in the direction they spread least. A walk along
    /// one line leaves the tilt about that line unknown, and this near zero.
    pub narrow_spread_m: f64,
}

/// Least-squares plane through points: centroid and the eigenvector of the scatter matrix with
/// the smallest eigenvalue; also returns the eigenvalues, largest first.
fn ls_plane(pts: &[&Point3<f64>]) -> Option<(Plane, [f64; 3])> {
    if pts.len() < 3 {
        return None;
    }
    let n = pts.len() as f64;
    let c = pts.iter().fold(Vector3::zeros(), |a, p| a + p.coords) / n;
    let mut m = Matrix3::zeros();
    for p in pts {
        let d = p.coords - c;
        m += d * d.transpose();
    }
    m /= n;
    if !m.iter().all(|x| x.is_finite()) {
        return None;
    }
    let e = m.symmetric_eigen();
    let mut order = [0usize, 1, 2];
    order.sort_by(|&a, &b| e.eigenvalues[b].total_cmp(&e.eigenvalues[a]));
    let normal = e.eigenvectors.column(order[2]).into_owned();
    let norm = normal.norm();
    if norm.is_nan() || norm <= 0.5 {
        return None;
    }
    let normal = normal / norm;
    Some((
        Plane {
            normal,
            offset: normal.dot(&c),
        },
        order.map(|i| e.eigenvalues[i].max(0.0)),
    ))
}

/// Robust plane through `pts`: RANSAC (three points, `threshold_m`), then least-squares refits
/// on the inliers until they stop changing. `None` with fewer than three points or when every
/// sample is degenerate.
pub fn fit_plane(pts: &[Point3<f64>], threshold_m: f64, seed: u64) -> Option<PlaneFit> {
    let n = pts.len();
    if n < 3 {
        return None;
    }
    let mut rng = rand::rngs::StdRng::seed_from_u64(seed);
    let mut best: Option<(usize, Plane)> = None;
    for _ in 0..500 {
        let (a, b, c) = (
            pts[rng.random_range(0..n)],
            pts[rng.random_range(0..n)],
            pts[rng.random_range(0..n)],
        );
        let normal = (b - a).cross(&(c - a));
        // Points closer than 30 cm pin the plane's tilt poorly.
        if (b - a).norm() < 0.3 || (c - a).norm() < 0.3 || (c - b).norm() < 0.3 {
            continue;
        }
        let len = normal.norm();
        if len.is_nan() || len <= 1e-6 {
            continue;
        }
        let normal = normal / len;
        let plane = Plane {
            normal,
            offset: normal.dot(&a.coords),
        };
        let k = pts
            .iter()
            .filter(|p| plane.distance(p).abs() < threshold_m)
            .count();
        if best.as_ref().is_none_or(|(bk, _)| k > *bk) {
            best = Some((k, plane));
        }
    }
    let (_, mut plane) = best?;
    let mut inliers: Vec<bool> = pts
        .iter()
        .map(|p| plane.distance(p).abs() < threshold_m)
        .collect();
    let mut eig = [0.0; 3];
    for _ in 0..10 {
        let sel: Vec<&Point3<f64>> = pts
            .iter()
            .zip(&inliers)
            .filter(|(_, ok)| **ok)
            .map(|(p, _)| p)
            .collect();
        let Some((p, e)) = ls_plane(&sel) else {
            break;
        };
        plane = p;
        eig = e;
        let next: Vec<bool> = pts
            .iter()
            .map(|p| plane.distance(p).abs() < threshold_m)
            .collect();
        if next == inliers {
            break;
        }
        inliers = next;
    }
    let inl: Vec<f64> = pts
        .iter()
        .zip(&inliers)
        .filter(|(_, ok)| **ok)
        .map(|(p, _)| plane.distance(p))
        .collect();
    if inl.len() < 3 {
        return None;
    }
    let rms = (inl.iter().map(|d| d * d).sum::<f64>() / inl.len() as f64).sqrt();
    Some(PlaneFit {
        plane,
        inlier_count: inl.len(),
        rms_m: rms,
        narrow_spread_m: eig[1].sqrt(),
    })
}

/// The horizontal part of the world frame: where the reference unit stands over the floor
/// and which way its image x axis points.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Horizontal {
    /// World x and y of the reference camera's centre, metres.
    pub position: [f64; 2],
    /// Heading of the reference camera's image x axis projected onto the floor, radians from
    /// world +x towards +y.
    pub heading_rad: f64,
}

impl Horizontal {
    /// The convention without an initial pose: the origin below the reference unit and world
    /// +x along its image x axis.
    pub const ORIGIN: Horizontal = Horizontal {
        position: [0.0, 0.0],
        heading_rad: 0.0,
    };

    /// The horizontal part of a given camera-to-world pose.
    pub fn of(pose: &Isometry3<f64>) -> Horizontal {
        let axis = heading_axis(&pose.rotation);
        Horizontal {
            position: [pose.translation.x, pose.translation.y],
            heading_rad: axis.y.atan2(axis.x),
        }
    }
}

/// The camera axis whose floor projection defines the heading, in world coordinates: image x,
/// or image y turned by -90 degrees when image x points nearly straight up or down (a camera
/// rolled on its side), so the heading is always well defined.
fn heading_axis(to_world: &UnitQuaternion<f64>) -> Vector3<f64> {
    let x = to_world * Vector3::x();
    let flat = Vector3::new(x.x, x.y, 0.0);
    if flat.norm() > 0.3 {
        return flat;
    }
    let y = to_world * Vector3::y();
    // Image y is image x turned +90 degrees about the optical axis; undo that on the floor.
    Vector3::new(y.y, -y.x, 0.0)
}

/// The camera-to-world pose of the reference unit given the floor in its own camera frame
/// (`floor.normal` pointing up, `floor.offset` the floor's level) and the horizontal
/// convention: the floor becomes `z = 0` with `z` up, the camera sits above `position` and
/// its image x axis projects onto the floor along `heading_rad`.
pub fn reference_pose(floor: &Plane, h: Horizontal) -> Option<Isometry3<f64>> {
    let up = floor.normal.try_normalize(1e-9)?;
    // The tilt: the rotation taking the floor normal to world z.
    let tilt = UnitQuaternion::rotation_between(&up, &Vector3::z()).unwrap_or_else(|| {
        UnitQuaternion::from_axis_angle(&Vector3::x_axis(), std::f64::consts::PI)
    });
    let axis = heading_axis(&tilt);
    let yaw_now = axis.y.atan2(axis.x);
    let yaw = UnitQuaternion::from_axis_angle(&Vector3::z_axis(), h.heading_rad - yaw_now);
    let rotation = yaw * tilt;
    // The camera is at its own origin; its height is its distance above the floor plane.
    let height = -floor.offset;
    let r = Rotation3::from(rotation);
    if !r.matrix().iter().all(|x| x.is_finite()) || !height.is_finite() {
        return None;
    }
    Some(Isometry3::from_parts(
        Translation3::new(h.position[0], h.position[1], height),
        rotation,
    ))
}

#[cfg(test)]
mod tests {
    use super::*;
    use rand::rngs::StdRng;

    #[test]
    fn fits_a_tilted_floor_with_outliers() {
        let mut rng = StdRng::seed_from_u64(3);
        let normal = Vector3::new(0.05, -0.1, 1.0).normalize();
        let offset = -2.7;
        let basis_a = normal.cross(&Vector3::x()).normalize();
        let basis_b = normal.cross(&basis_a);
        let mut pts = Vec::new();
        for i in 0..2000 {
            let (u, v) = (rng.random_range(-3.0..3.0), rng.random_range(-2.0..2.0));
            let mut h = rng.random_range(-0.03..0.03);
            if i % 5 == 0 {
                // A knee mistaken for a foot: well above.
                h += rng.random_range(0.3..0.6);
            }
            pts.push(Point3::from(
                normal * (offset + h) + basis_a * u + basis_b * v,
            ));
        }
        let f = fit_plane(&pts, 0.1, 1).unwrap();
        let n = if f.plane.normal.dot(&normal) < 0.0 {
            -f.plane.normal
        } else {
            f.plane.normal
        };
        assert!(n.angle(&normal).to_degrees() < 0.2);
        let off = f.plane.offset * f.plane.normal.dot(&n).signum();
        assert!((off - offset).abs() < 0.005, "{off}");
        assert!(f.inlier_count >= 1550 && f.inlier_count <= 1650);
        assert!(f.narrow_spread_m > 1.0);
        // All on one line across the floor: the spread says so.
        let line: Vec<_> = (0..100)
            .map(|i| Point3::from(normal * offset + basis_a * (f64::from(i) * 0.05)))
            .collect();
        assert!(fit_plane(&line, 0.1, 1).is_none_or(|f| f.narrow_spread_m < 0.01));
        assert!(fit_plane(&pts[..2], 0.1, 1).is_none());
    }

    #[test]
    fn the_reference_pose_puts_the_floor_at_zero() {
        // A downward camera (roll 180) at 2.8 m, yawed 30 degrees and tilted 4 degrees.
        let truth = Isometry3::from_parts(
            Translation3::new(1.0, 2.0, 2.8),
            UnitQuaternion::from_euler_angles(std::f64::consts::PI + 0.07, 0.0, 30f64.to_radians()),
        );
        let inv = truth.inverse();
        let normal = inv.rotation * Vector3::z();
        let on_floor = inv * Point3::new(3.0, -1.0, 0.0);
        let floor = Plane {
            normal,
            offset: normal.dot(&on_floor.coords),
        };
        let h = Horizontal::of(&truth);
        let got = reference_pose(&floor, h).unwrap();
        assert!((got.translation.vector - truth.translation.vector).norm() < 1e-9);
        assert!(got.rotation.angle_to(&truth.rotation) < 1e-9);
        // Without a given horizontal pose: below the origin, image x along world x.
        let o = reference_pose(&floor, Horizontal::ORIGIN).unwrap();
        assert!((o.translation.vector - Vector3::new(0.0, 0.0, 2.8)).norm() < 1e-9);
        let x = o.rotation * Vector3::x();
        assert!(x.y.abs() < 1e-9 && x.x > 0.0);
        assert!((o.rotation * normal - Vector3::z()).norm() < 1e-9);
    }
}
