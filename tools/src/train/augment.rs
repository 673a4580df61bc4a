//! Training-time augmentation of a labelled depth frame: left/right mirror, a small rotation
//! about the optical axis, and a scale along the viewing rays.
//!
//! Each is a rigid (or similarity) transform of the scene in the camera frame, applied to the
//! image by inverse mapping with nearest-neighbour lookup, so depth values are never blended
//! across an edge and "no reading" stays "no reading":
//!
//! - mirror: `X -> -X` about the principal point's column, with the person's right and left
//!   joints swapped (a mirrored right hand is a left hand);
//! - rotation by `a` about the optical axis: `(X, Y) -> R(a) (X, Y)`;
//! - scale by `k` along the rays: `(X, Y, Z) -> k (X, Y, Z)`: every pixel keeps its place and its
//!   depth is multiplied by `k`, a person `k` times the size at `k` times the distance (the world
//!   already varies the distance itself).
//!
//! The joints, the centroid and the visibility follow exactly; the labels never need
//! re-deriving.

use edge::model::config::JOINTS;
use protocol::Joint;
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;
use serde::{Deserialize, Serialize};

use super::sample::TrainSample;

/// How strong the augmentation is; `Augment::none()` leaves samples untouched.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct Augment {
    /// Probability of the left/right mirror.
    pub flip: f64,
    /// Largest rotation about the optical axis, degrees (uniform in +-).
    pub rotate_deg: f64,
    /// Largest relative scale change along the rays (uniform in 1 +- this).
    pub scale: f64,
}

impl Default for Augment {
    /// The training preset: mirror half the time, +-10 degrees, +-8 % scale.
    fn default() -> Self {
        Augment {
            flip: 0.5,
            rotate_deg: 10.0,
            scale: 0.08,
        }
    }
}

/// One drawn transform.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Transform {
    /// Mirror X.
    pub flip: bool,
    /// Rotation about the optical axis, radians.
    pub angle: f32,
    /// Scale along the rays.
    pub scale: f32,
}

impl Augment {
    /// No augmentation.
    pub fn none() -> Self {
        Augment {
            flip: 0.0,
            rotate_deg: 0.0,
            scale: 0.0,
        }
    }

    /// Whether this does anything.
    pub fn is_none(&self) -> bool {
        self.flip <= 0.0 && self.rotate_deg <= 0.0 && self.scale <= 0.0
    }

    /// The transform of sample number `index` of a run with `seed` (deterministic, so resumed
    /// runs see the same data).
    pub fn draw(&self, seed: u64, index: u64) -> Transform {
        let mut rng = ChaCha8Rng::seed_from_u64(seed ^ 0xA06_0000_0000_0000);
        rng.set_stream(index);
        let flip = rng.random::<f64>() < self.flip;
        let angle = if self.rotate_deg > 0.0 {
            rng.random_range(-self.rotate_deg..=self.rotate_deg)
                .to_radians() as f32
        } else {
            0.0
        };
        let scale = if self.scale > 0.0 {
            1.0 + rng.random_range(-self.scale..=self.scale) as f32
        } else {
            1.0
        };
        Transform { flip, angle, scale }
    }
}

impl Transform {
    /// The identity.
    pub const IDENTITY: Transform = Transform {
        flip: false,
        angle: 0.0,
        scale: 1.0,
    };

    /// A camera-frame point under the transform: mirror, then rotate, then scale.
    pub fn point(&self, p: [f32; 3]) -> [f32; 3] {
        let x = if self.flip { -p[0] } else { p[0] };
        let (s, c) = self.angle.sin_cos();
        let (xr, yr) = (c * x - s * p[1], s * x + c * p[1]);
        [xr * self.scale, yr * self.scale, p[2] * self.scale]
    }

    /// Applies the transform to a sample.
    pub fn apply(&self, s: &TrainSample) -> TrainSample {
        if *self == Transform::IDENTITY {
            return s.clone();
        }
        let cam = s.camera;
        let (w, h) = (s.width, s.height);
        let (sin, cos) = self.angle.sin_cos();
        let mut depth = vec![0f32; w * h];
        // Inverse map: an output pixel's ray (x, y) = ((u - cx) / fx, (cy - v) / fy) is
        // invariant to the scale; undo the rotation, then the mirror, and look the source up.
        for v in 0..h {
            let y = (cam.cy - v as f32) / cam.fy;
            for u in 0..w {
                let x = (u as f32 - cam.cx) / cam.fx;
                let (mut xs, ys) = (cos * x + sin * y, -sin * x + cos * y);
                if self.flip {
                    xs = -xs;
                }
                let us = (cam.cx + xs * cam.fx).round();
                let vs = (cam.cy - ys * cam.fy).round();
                if us >= 0.0 && vs >= 0.0 && (us as usize) < w && (vs as usize) < h {
                    let z = s.depth[vs as usize * w + us as usize];
                    depth[v * w + u] = z * self.scale;
                }
            }
        }
        let mut joints = [[0f32; 3]; JOINTS];
        let mut visible = [false; JOINTS];
        for (j, joint) in Joint::ALL.iter().enumerate() {
            let src = if self.flip { joint.mirror().index() } else { j };
            joints[j] = self.point(s.joints[src]);
            visible[j] = s.visible[src];
        }
        TrainSample {
            depth,
            width: w,
            height: h,
            camera: cam,
            joints,
            visible,
            centroid: self.point(s.centroid),
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use edge::image::Camera;

    /// A frame with a marked 3x3 block at each ground-truth joint.
    fn marked() -> TrainSample {
        let cam = Camera::ITOP;
        let (w, h) = (320, 240);
        let mut depth = vec![0f32; w * h];
        let mut joints = [[0f32; 3]; JOINTS];
        for (j, p) in joints.iter_mut().enumerate() {
            let (u, v) = (120 + 5 * j, 60 + 8 * j);
            let z = 2.0 + 0.01 * j as f32;
            for dv in 0..3 {
                for du in 0..3 {
                    depth[(v + dv - 1) * w + u + du - 1] = z;
                }
            }
            let q = cam.unproject(u as f32, v as f32, z);
            *p = q;
        }
        let mut visible = [true; JOINTS];
        visible[6] = false; // right hand
        TrainSample {
            depth,
            width: w,
            height: h,
            camera: cam,
            joints,
            visible,
            centroid: [0.1, 0.2, 2.5],
        }
    }

    fn pixel_of(s: &TrainSample, p: [f32; 3]) -> (usize, usize) {
        let u = s.camera.cx + p[0] / p[2] * s.camera.fx;
        let v = s.camera.cy - p[1] / p[2] * s.camera.fy;
        (u.round() as usize, v.round() as usize)
    }

    #[test]
    fn joints_land_on_their_transformed_pixels_with_scaled_depth() {
        let s = marked();
        for t in [
            Transform {
                flip: true,
                angle: 0.0,
                scale: 1.0,
            },
            Transform {
                flip: false,
                angle: 0.15,
                scale: 1.07,
            },
            Transform {
                flip: true,
                angle: -0.1,
                scale: 0.93,
            },
        ] {
            let a = t.apply(&s);
            for j in 0..JOINTS {
                let (u, v) = pixel_of(&a, a.joints[j]);
                let z = a.depth[v * a.width + u];
                // Nearest-neighbour lookup may land one pixel off; search the 3x3 around it.
                let mut best = f32::MAX;
                for dv in -1i32..=1 {
                    for du in -1i32..=1 {
                        let (uu, vv) = ((u as i32 + du) as usize, (v as i32 + dv) as usize);
                        let d = a.depth[vv * a.width + uu];
                        best = best.min((d - a.joints[j][2]).abs());
                    }
                }
                assert!(
                    best < 1e-5,
                    "{t:?} joint {j}: depth {z} vs {}",
                    a.joints[j][2]
                );
            }
        }
    }

    #[test]
    fn the_mirror_swaps_sides_and_keeps_the_midline() {
        let s = marked();
        let t = Transform {
            flip: true,
            angle: 0.0,
            scale: 1.0,
        };
        let a = t.apply(&s);
        // The mirrored left hand is the original right hand at -X, invisible as it was.
        let (r, l) = (Joint::RHand.index(), Joint::LHand.index());
        assert_eq!(
            a.joints[l],
            [-s.joints[r][0], s.joints[r][1], s.joints[r][2]]
        );
        assert!(!a.visible[l] && a.visible[r]);
        let head = Joint::Head.index();
        assert_eq!(a.joints[head][0], -s.joints[head][0]);
        // Mirroring twice is the identity on labels.
        let b = t.apply(&a);
        assert_eq!(b.joints, s.joints);
        assert_eq!(b.visible, s.visible);
    }

    #[test]
    fn draws_are_deterministic_and_bounded() {
        let aug = Augment::default();
        let t1 = aug.draw(5, 17);
        assert_eq!(t1, aug.draw(5, 17));
        let mut flips = 0;
        for i in 0..400 {
            let t = aug.draw(5, i);
            assert!(t.angle.abs() <= 10f32.to_radians() + 1e-6);
            assert!((t.scale - 1.0).abs() <= 0.08 + 1e-6);
            flips += usize::from(t.flip);
        }
        assert!((150..250).contains(&flips), "{flips} flips of 400");
        assert_eq!(Augment::none().draw(5, 3), Transform::IDENTITY);
    }
}
