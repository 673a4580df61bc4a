//! Pinhole depth cameras and the rigs that place them in a room.
//!
//! This module owns the camera model shared by the renderer, the labels and the host tests:
//! intrinsics (the ITOP 320x240 convention and the PS1080's native 640x480), the projection
//! `u = cx + fx X/Z`, `v = cy - fy Y/Z` (camera frame X right, Y up, Z forward, metres; u is the
//! column, v the row) and camera-to-world poses as [`Isometry3<f32>`].
//!
//! All frames in the world share the handedness of the ITOP camera frame (X right, Y up,
//! Z forward), so every pose is a proper rotation and nalgebra isometries compose without
//! mirror matrices. The world has Y up and the floor at `y = 0`.

use nalgebra::{Isometry3, Matrix3, Point3, Rotation3, Translation3, UnitQuaternion, Vector3};
use rand::Rng;

pub use edge::image::Camera as Pinhole;

use super::WorldError;

/// A depth image's size and its pinhole: the unit's own [`Pinhole`] (`edge::image::Camera`),
/// so the world renders through the very projection the unit unprojects with.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Intrinsics {
    /// Image width in pixels (columns).
    pub width: usize,
    /// Image height in pixels (rows).
    pub height: usize,
    /// Focal lengths and principal point, pixels.
    pub pinhole: Pinhole,
}

/// ITOP focal length at 320x240: `1 / 0.0035` pixels.
pub const ITOP_FOCAL: f32 = 1.0 / 0.0035;
/// PS1080 focal length at 640x480 (`ZPD / (2 ZPPS)` with ZPD 120, ZPPS 0.1052).
pub const PS1080_FOCAL_VGA: f32 = 570.342_2;

impl Intrinsics {
    /// A `width` x `height` image through `pinhole`.
    pub fn new(width: usize, height: usize, pinhole: Pinhole) -> Self {
        Self {
            width,
            height,
            pinhole,
        }
    }

    /// The ITOP convention: 320x240, f = 285.714, principal point (160, 120).
    pub fn itop() -> Self {
        Self::new(320, 240, Pinhole::ITOP)
    }

    /// The PS1080 native depth mode: 640x480, f = 570.34, principal point (320, 240).
    pub fn ps1080_vga() -> Self {
        Self::new(
            640,
            480,
            Pinhole {
                fx: PS1080_FOCAL_VGA,
                fy: PS1080_FOCAL_VGA,
                cx: 320.0,
                cy: 240.0,
            },
        )
    }

    /// Checks that the intrinsics describe a usable image.
    pub fn validate(&self) -> Result<(), WorldError> {
        let Pinhole { fx, fy, cx, cy } = self.pinhole;
        let finite = [fx, fy, cx, cy].iter().all(|v| v.is_finite());
        if self.width == 0
            || self.height == 0
            || self.width > 8192
            || self.height > 8192
            || !finite
            || fx <= 0.0
            || fy <= 0.0
        {
            return Err(WorldError::BadCamera(format!("{self:?}")));
        }
        Ok(())
    }

    /// Number of pixels.
    pub fn pixels(&self) -> usize {
        self.width * self.height
    }

    /// Projects a camera-frame point to continuous image coordinates `(u, v)`.
    /// Returns `None` for points at or behind the camera plane.
    pub fn project(&self, p: &Point3<f32>) -> Option<(f32, f32)> {
        if p.z <= 1e-6 || !p.z.is_finite() {
            return None;
        }
        Some(self.pinhole.project([p.x, p.y, p.z]))
    }

    /// Back-projects pixel coordinates at depth `z` into the camera frame.
    pub fn unproject(&self, u: f32, v: f32, z: f32) -> Point3<f32> {
        let [x, y, z] = self.pinhole.unproject(u, v, z);
        Point3::new(x, y, z)
    }

    /// Ray direction through the centre of pixel (col, row), scaled so that its Z is 1
    /// (the ray parameter is then the depth Z).
    ///
    /// Pixel centres sit at integer coordinates, as in ITOP's point clouds
    /// (`X = (u - 160) Z 0.0035` with u the column index).
    pub fn pixel_ray(&self, col: usize, row: usize) -> Vector3<f32> {
        let [x, y, z] = self.pinhole.unproject(col as f32, row as f32, 1.0);
        Vector3::new(x, y, z)
    }

    /// The pixel (col, row) whose centre is nearest to (u, v), if inside the image.
    pub fn pixel_of(&self, u: f32, v: f32) -> Option<(usize, usize)> {
        let (c, r) = (u.round(), v.round());
        if !(c.is_finite() && r.is_finite()) || c < 0.0 || r < 0.0 {
            return None;
        }
        let (c, r) = (c as usize, r as usize);
        (c < self.width && r < self.height).then_some((c, r))
    }
}

/// A camera: intrinsics plus its pose in the world.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Camera {
    /// Image geometry.
    pub intrinsics: Intrinsics,
    /// Camera-to-world transform: `p_world = camera_to_world * p_camera`.
    pub camera_to_world: Isometry3<f32>,
}

impl Camera {
    /// World-to-camera transform.
    pub fn world_to_camera(&self) -> Isometry3<f32> {
        self.camera_to_world.inverse()
    }

    /// Camera centre in the world.
    pub fn position(&self) -> Point3<f32> {
        Point3::from(self.camera_to_world.translation.vector)
    }

    /// Viewing direction (camera +Z) in the world.
    pub fn forward(&self) -> Vector3<f32> {
        self.camera_to_world.rotation * Vector3::z()
    }
}

/// Builds a camera-to-world pose at `eye` looking at `target`; `up_hint` picks the image's
/// up direction (camera +Y) and must not be parallel to the viewing direction.
pub fn look_at(
    eye: Point3<f32>,
    target: Point3<f32>,
    up_hint: Vector3<f32>,
) -> Result<Isometry3<f32>, WorldError> {
    let z = target - eye;
    let zn = z.norm();
    if !zn.is_finite() || zn < 1e-6 {
        return Err(WorldError::BadCamera("eye and target coincide".into()));
    }
    let z = z / zn;
    // In these frames X x Y = Z, so X = Y x Z with Y approximately up.
    let x = up_hint.cross(&z);
    let xn = x.norm();
    if !xn.is_finite() || xn < 1e-6 {
        return Err(WorldError::BadCamera("up hint parallel to view".into()));
    }
    let x = x / xn;
    let y = z.cross(&x);
    let m = Matrix3::from_columns(&[x, y, z]);
    let rot = UnitQuaternion::from_rotation_matrix(&Rotation3::from_matrix_unchecked(m));
    Ok(Isometry3::from_parts(Translation3::from(eye.coords), rot))
}

/// Which kind of rig a camera belongs to.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash)]
pub enum View {
    /// Front/side view: camera at about chest height, a few metres away (ITOP "side").
    Side,
    /// Ceiling view looking down (ITOP "top").
    Top,
}

/// Ranges a rig is drawn from.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct RigRanges {
    /// Camera height above the floor, metres.
    pub height: (f32, f32),
    /// Horizontal distance from the camera to the subject (side view), metres.
    pub distance: (f32, f32),
    /// Maximum tilt away from straight down (top view), radians.
    pub max_tilt: f32,
    /// Horizontal offset of the subject from the point under the camera (top view), metres.
    pub max_offset: f32,
}

impl RigRanges {
    /// The side rig: 1.0-1.6 m high, 2-4 m away.
    pub fn side() -> Self {
        Self {
            height: (1.0, 1.6),
            distance: (2.0, 4.0),
            max_tilt: 0.0,
            max_offset: 0.0,
        }
    }

    /// The ceiling rig: 2.6-3.4 m high, up to 15 degrees tilt.
    pub fn top() -> Self {
        Self {
            height: (2.6, 3.4),
            distance: (0.0, 0.0),
            max_tilt: 15f32.to_radians(),
            max_offset: 0.4,
        }
    }
}

/// A side camera at `height` that looks horizontally at `subject` (world point on the floor
/// plane or above) from `distance` metres along world direction angle `azimuth` (radians,
/// 0 = camera on the subject's -Z side looking towards +Z).
pub fn side_rig(
    subject: Point3<f32>,
    height: f32,
    distance: f32,
    azimuth: f32,
    aim_height: f32,
) -> Result<Isometry3<f32>, WorldError> {
    let dir = Vector3::new(azimuth.sin(), 0.0, azimuth.cos());
    let eye = Point3::new(
        subject.x - dir.x * distance,
        height,
        subject.z - dir.z * distance,
    );
    let target = Point3::new(subject.x, aim_height, subject.z);
    look_at(eye, target, Vector3::y())
}

/// A ceiling camera at `height` above `below` (a floor point), looking down, tilted by `tilt`
/// radians towards world azimuth `tilt_dir`; `image_up` sets the world direction the image's
/// top edge faces (azimuth, radians).
pub fn top_rig(
    below: Point3<f32>,
    height: f32,
    tilt: f32,
    tilt_dir: f32,
    image_up: f32,
) -> Result<Isometry3<f32>, WorldError> {
    let eye = Point3::new(below.x, height, below.z);
    let horiz = Vector3::new(tilt_dir.sin(), 0.0, tilt_dir.cos());
    let down = Vector3::new(0.0, -1.0, 0.0);
    let fwd = down * tilt.cos() + horiz * tilt.sin();
    let up_hint = Vector3::new(image_up.sin(), 0.0, image_up.cos());
    look_at(eye, eye + fwd, up_hint)
}

/// Draws a side camera around a subject standing at `subject` (floor point).
pub fn random_side_rig<R: Rng>(
    rng: &mut R,
    intrinsics: Intrinsics,
    ranges: &RigRanges,
    subject: Point3<f32>,
) -> Result<Camera, WorldError> {
    let h = rng.random_range(ranges.height.0..=ranges.height.1);
    let d = rng.random_range(ranges.distance.0..=ranges.distance.1);
    let az = rng.random_range(-std::f32::consts::PI..std::f32::consts::PI);
    // Aim at about chest height with a small random offset, like a hand-placed tripod.
    let aim = h + rng.random_range(-0.15..0.05f32);
    Ok(Camera {
        intrinsics,
        camera_to_world: side_rig(subject, h, d, az, aim)?,
    })
}

/// Draws a ceiling camera above a subject at `subject` (floor point).
pub fn random_top_rig<R: Rng>(
    rng: &mut R,
    intrinsics: Intrinsics,
    ranges: &RigRanges,
    subject: Point3<f32>,
) -> Result<Camera, WorldError> {
    let h = rng.random_range(ranges.height.0..=ranges.height.1);
    let tilt = rng.random_range(0.0..=ranges.max_tilt);
    let tilt_dir = rng.random_range(-std::f32::consts::PI..std::f32::consts::PI);
    let up = rng.random_range(-std::f32::consts::PI..std::f32::consts::PI);
    let off_r = rng.random_range(0.0..=ranges.max_offset);
    let off_a = rng.random_range(-std::f32::consts::PI..std::f32::consts::PI);
    // The camera sits back from the subject against its tilt so the subject stays in view.
    let back = (h - 1.0) * tilt.tan();
    let below = Point3::new(
        subject.x + off_r * off_a.sin() - back * tilt_dir.sin(),
        0.0,
        subject.z + off_r * off_a.cos() - back * tilt_dir.cos(),
    );
    Ok(Camera {
        intrinsics,
        camera_to_world: top_rig(below, h, tilt, tilt_dir, up)?,
    })
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn itop_projection_matches_the_itop_formula() {
        let k = Intrinsics::itop();
        let p = Point3::new(0.3f32, -0.2, 2.5);
        let (u, v) = k.project(&p).expect("in front");
        assert!((u - (160.0 + 0.3 / (0.0035 * 2.5))).abs() < 1e-3);
        assert!((v - (120.0 + 0.2 / (0.0035 * 2.5))).abs() < 1e-3);
        let q = k.unproject(u, v, 2.5);
        assert!((q - p).norm() < 1e-5);
        assert!(k.project(&Point3::new(0.0, 0.0, -1.0)).is_none());
    }

    #[test]
    fn look_at_points_z_at_target_and_keeps_y_up() {
        let iso = look_at(
            Point3::new(0.0, 1.2, -3.0),
            Point3::new(0.0, 1.2, 0.0),
            Vector3::y(),
        )
        .expect("valid");
        let f = iso.rotation * Vector3::z();
        assert!((f - Vector3::z()).norm() < 1e-6);
        let up = iso.rotation * Vector3::y();
        assert!((up - Vector3::y()).norm() < 1e-6);
        // A point 1 m to the world's +X is on the image's right.
        let cam = Camera {
            intrinsics: Intrinsics::itop(),
            camera_to_world: iso,
        };
        let p = cam.world_to_camera() * Point3::new(1.0, 1.2, 0.0);
        assert!(p.x > 0.9 && (p.z - 3.0).abs() < 1e-5);
    }

    #[test]
    fn top_rig_looks_down() {
        let iso = top_rig(Point3::origin(), 3.0, 0.0, 0.0, 0.0).expect("valid");
        let f = iso.rotation * Vector3::z();
        assert!((f + Vector3::y()).norm() < 1e-6);
        assert!(look_at(Point3::origin(), Point3::origin(), Vector3::y()).is_err());
    }

    #[test]
    fn bad_intrinsics_are_rejected() {
        let mut k = Intrinsics::itop();
        k.pinhole.fx = f32::NAN;
        assert!(k.validate().is_err());
        k = Intrinsics::itop();
        k.width = 0;
        assert!(k.validate().is_err());
        assert!(Intrinsics::ps1080_vga().validate().is_ok());
    }
}
