//! Ray casting a scene into depth, part labels and instance ids.
//!
//! This module owns the renderer: every solid is moved into the camera frame once, bounded in
//! image space, and only the pixels inside its bounds are intersected (a tiled z-buffer over
//! analytic solids). Bands of rows are rendered in parallel with rayon. Output depth is the
//! Z coordinate in metres along each pixel's centre ray (the ray is scaled so its parameter
//! is Z); the room always closes the view, so every pixel has a depth before the sensor model.
//!
//! Part labels follow ITOP's `segmentation` convention: -1 for background (room, furniture),
//! otherwise the index (0-14) of the ITOP joint whose body part the pixel shows. A pixel on a
//! solid takes, among the joints that solid may carry (e.g. the forearm: elbow or hand), the
//! one nearest in 3D to the surface point.
//!
//! Reflectance (what sensor model rev 2's dark-surface dropout reads) is the winning solid's,
//! the room's floor or walls for background, and on a head the person's hair where the point
//! lies on the scalp (above the brow in front, above the nape at the sides and back, in the
//! head's own frame).

use nalgebra::{Point3, Vector3};
use rayon::prelude::*;

use super::body::{joint, NUM_JOINTS};
use super::camera::{Camera, Intrinsics};
use super::scene::Scene;
use super::surface::{parts, Primitive, RayTarget, Solid};
use super::WorldError;

/// Rendered ground truth of one view.
#[derive(Debug, Clone, PartialEq)]
pub struct Render {
    /// Image geometry.
    pub intrinsics: Intrinsics,
    /// Depth Z in metres, row-major (index `width * row + col`); 0 where no surface was hit.
    pub depth: Vec<f32>,
    /// ITOP part label per pixel: -1 background, else a joint index 0-14.
    pub part: Vec<i8>,
    /// Person instance per pixel: 0 none, else `scene.people[i].instance`.
    pub instance: Vec<u8>,
    /// Effective IR reflectance per pixel, 0-1 (see [`super::look`]).
    pub reflectance: Vec<f32>,
}

impl Render {
    /// Number of pixels showing person `instance`.
    pub fn pixels_of(&self, instance: u8) -> usize {
        self.instance.iter().filter(|&&i| i == instance).count()
    }
}

/// Nearest depth treated as in front of the camera when bounding solids.
const NEAR: f32 = 0.02;
/// Rows per parallel band.
const BAND: usize = 8;
/// Marker for "no solid" in the per-pixel hit buffer.
const NO_HIT: u32 = u32::MAX;

struct Prepared<'a> {
    target: RayTarget,
    c0: usize,
    c1: usize,
    r0: usize,
    r1: usize,
    prim: &'a Primitive,
}

/// Image-space bounds `[c0, c1) x [r0, r1)` of a camera-space box, or `None` if it is behind
/// the camera or outside the image.
fn image_bounds(
    k: &Intrinsics,
    lo: &Point3<f32>,
    hi: &Point3<f32>,
) -> Option<(usize, usize, usize, usize)> {
    if hi.z <= NEAR {
        return None;
    }
    let (w, h) = (k.width as f32, k.height as f32);
    if lo.z <= NEAR {
        // Straddles the camera plane: the projection is unbounded, use the whole image.
        return Some((0, k.width, 0, k.height));
    }
    let (mut umin, mut umax, mut vmin, mut vmax) = (f32::MAX, f32::MIN, f32::MAX, f32::MIN);
    for i in 0..8 {
        let p = Point3::new(
            if i & 1 == 0 { lo.x } else { hi.x },
            if i & 2 == 0 { lo.y } else { hi.y },
            if i & 4 == 0 { lo.z } else { hi.z },
        );
        let u = k.pinhole.cx + k.pinhole.fx * p.x / p.z;
        let v = k.pinhole.cy - k.pinhole.fy * p.y / p.z;
        umin = umin.min(u);
        umax = umax.max(u);
        vmin = vmin.min(v);
        vmax = vmax.max(v);
    }
    // Pixel centres are at integers; one pixel of margin absorbs rounding.
    let c0 = (umin - 1.0).max(0.0);
    let c1 = (umax + 2.0).min(w);
    let r0 = (vmin - 1.0).max(0.0);
    let r1 = (vmax + 2.0).min(h);
    if c0 >= c1 || r0 >= r1 || !(c0.is_finite() && r0.is_finite()) {
        return None;
    }
    Some((c0 as usize, c1 as usize, r0 as usize, r1 as usize))
}

/// What [`label_band`] reads.
struct LabelContext<'a> {
    prepared: &'a [Prepared<'a>],
    joints: &'a [[Point3<f32>; NUM_JOINTS]],
    xs: &'a [f32],
    ys: &'a [f32],
    scene: &'a Scene,
    to_world: nalgebra::Isometry3<f32>,
    up_row: Vector3<f32>,
    up_t: f32,
    floor_y: f32,
    floor_r: f32,
    wall_r: f32,
    head_only: u16,
    width: usize,
}

/// Part labels, instances and reflectance of one band from its winning solids. Kept out of
/// line so the ray-casting loop stays as the compiler inlines it best.
#[inline(never)]
fn label_band(
    ctx: &LabelContext<'_>,
    row0: usize,
    hit: &[u32],
    dep: &[f32],
    par: &mut [i8],
    ins: &mut [u8],
    refl: &mut [f32],
) {
    let LabelContext {
        prepared,
        joints,
        xs,
        ys,
        scene,
        to_world,
        up_row,
        up_t,
        floor_y,
        floor_r,
        wall_r,
        head_only,
        width,
    } = *ctx;
    // Labels and reflectance from the winning solid, or the room's.
    // Rows and columns by iteration, not a division per pixel.
    // The room: floor where the point's world height `up_t + Z (up_row . ray)` is the floor's.
    let lim = floor_y + 1e-3 - up_t;
    for (rr, hits) in hit.chunks(width).enumerate() {
        let r = row0 + rr;
        let ry = up_row.y * ys[r] + up_row.z;
        for (c, &h) in hits.iter().enumerate() {
            let i = rr * width + c;
            if h == NO_HIT {
                refl[i] = if dep[i] * (up_row.x * xs[c] + ry) < lim {
                    floor_r
                } else {
                    wall_r
                };
                continue;
            }
            let prim = prepared[h as usize].prim;
            refl[i] = prim.reflectance;
            if prim.instance == 0 {
                continue;
            }
            ins[i] = prim.instance;
            let Some(js) = joints.get(prim.instance as usize - 1) else {
                continue;
            };
            let z = dep[i];
            let pt = Point3::new(xs[c] * z, ys[r] * z, z);
            if prim.parts == head_only {
                if let (Solid::Ellipsoid { c: hc, rot, semi }, Some(person)) =
                    (prim.solid, scene.people.get(prim.instance as usize - 1))
                {
                    // Head frame: x right, y up, z forward (the face).
                    let l = rot.inverse_transform_vector(&(to_world * pt - hc));
                    let (uy, uz) = (l.y / semi.y, l.z / semi.z);
                    if uy > 0.35 || (uy > -0.25 && uz < 0.3) {
                        refl[i] = person.look.hair;
                    }
                }
            }
            let mut best = (f32::INFINITY, -1i8);
            let mut m = prim.parts;
            while m != 0 {
                let j = m.trailing_zeros() as usize;
                m &= m - 1;
                let d2 = (js[j] - pt).norm_squared();
                if d2 < best.0 {
                    best = (d2, j as i8);
                }
            }
            par[i] = best.1;
        }
    }
}

/// Renders `scene` through `camera`.
pub fn render(scene: &Scene, camera: &Camera) -> Result<Render, WorldError> {
    let k = camera.intrinsics;
    k.validate()?;
    if !scene.room.contains(&camera.position(), 0.0) {
        return Err(WorldError::BadScene("camera outside the room".into()));
    }
    let to_cam = camera.world_to_camera();
    let prims: Vec<&Primitive> = scene.primitives().collect();
    let mut prepared = Vec::with_capacity(prims.len());
    for p in &prims {
        let solid = p.solid.transformed(&to_cam);
        let (lo, hi) = solid.aabb();
        if let Some((c0, c1, r0, r1)) = image_bounds(&k, &lo, &hi) {
            prepared.push(Prepared {
                target: RayTarget::new(&solid),
                c0,
                c1,
                r0,
                r1,
                prim: p,
            });
        }
    }
    // The room box in camera space: rays start inside it and leave through one face.
    let room_cam = scene.room.solid().transformed(&to_cam);
    let (room_m, room_o, room_half) = match RayTarget::new(&room_cam) {
        RayTarget::Cuboid { m, o, half } => (m, o, half),
        _ => return Err(WorldError::BadScene("room is not a box".into())),
    };
    // Joints in the camera frame, for part labels.
    let joints: Vec<[Point3<f32>; NUM_JOINTS]> = scene
        .people
        .iter()
        .map(|p| p.joints.map(|j| to_cam * j))
        .collect();
    let xs: Vec<f32> = (0..k.width)
        .map(|c| (c as f32 - k.pinhole.cx) / k.pinhole.fx)
        .collect();
    let ys: Vec<f32> = (0..k.height)
        .map(|r| (k.pinhole.cy - r as f32) / k.pinhole.fy)
        .collect();

    let to_world = camera.camera_to_world;
    let head_only = parts(&[joint::HEAD]);
    let (floor_r, wall_r) = (scene.room.floor_reflectance, scene.room.wall_reflectance);
    // World height of a camera-frame point: the rotation's second row and the translation's y.
    let rot = to_world.rotation.to_rotation_matrix();
    let up_row = Vector3::new(rot[(1, 0)], rot[(1, 1)], rot[(1, 2)]);
    let (up_t, floor_y) = (to_world.translation.vector.y, scene.room.min.y);
    let ctx = LabelContext {
        prepared: &prepared,
        joints: &joints,
        xs: &xs,
        ys: &ys,
        scene,
        to_world,
        up_row,
        up_t,
        floor_y,
        floor_r,
        wall_r,
        head_only,
        width: k.width,
    };
    let n = k.pixels();
    let mut depth = vec![0.0f32; n];
    let mut part = vec![-1i8; n];
    let mut instance = vec![0u8; n];
    let mut reflectance = vec![0.0f32; n];
    let band_len = k.width * BAND;
    let bands: Vec<_> = depth
        .chunks_mut(band_len)
        .zip(part.chunks_mut(band_len))
        .zip(instance.chunks_mut(band_len))
        .zip(reflectance.chunks_mut(band_len))
        .enumerate()
        .collect();
    bands
        .into_par_iter()
        .for_each(|(b, (((dep, par), ins), refl))| {
            let row0 = b * BAND;
            let rows = dep.len() / k.width;
            let mut hit = vec![NO_HIT; dep.len()];
            // Background: exit distance from the room box.
            for (r, &y) in ys[row0..row0 + rows].iter().enumerate() {
                for (c, &x) in xs.iter().enumerate() {
                    let d = Vector3::new(x, y, 1.0);
                    let dp = room_m * d;
                    let mut t = f32::INFINITY;
                    for i in 0..3 {
                        let face = if dp[i] > 0.0 {
                            room_half[i]
                        } else {
                            -room_half[i]
                        };
                        let ti = (face - room_o[i]) / dp[i];
                        if ti > 0.0 {
                            t = t.min(ti);
                        }
                    }
                    dep[r * k.width + c] = if t.is_finite() { t } else { 0.0 };
                }
            }
            for (pi, p) in prepared.iter().enumerate() {
                let ra = p.r0.max(row0);
                let rb = p.r1.min(row0 + rows);
                if ra >= rb {
                    continue;
                }
                for (r, &y) in ys.iter().enumerate().take(rb).skip(ra) {
                    let base = (r - row0) * k.width;
                    for (c, &x) in xs.iter().enumerate().take(p.c1).skip(p.c0) {
                        let d = Vector3::new(x, y, 1.0);
                        if let Some(t) = p.target.hit(&d) {
                            let i = base + c;
                            if t < dep[i] || dep[i] == 0.0 {
                                dep[i] = t;
                                hit[i] = pi as u32;
                            }
                        }
                    }
                }
            }
            label_band(&ctx, row0, &hit, dep, par, ins, refl);
        });
    Ok(Render {
        intrinsics: k,
        depth,
        part,
        instance,
        reflectance,
    })
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::world::camera::look_at;
    use crate::world::scene::Room;
    use crate::world::surface::Solid;
    use nalgebra::Isometry3;

    fn empty_room() -> Scene {
        Scene {
            room: Room {
                min: Point3::new(-3.0, 0.0, -3.0),
                max: Point3::new(3.0, 3.0, 3.0),
                floor_reflectance: 0.3,
                wall_reflectance: 0.7,
            },
            furniture: vec![],
            people: vec![],
        }
    }

    #[test]
    fn wall_depth_is_exact() {
        let cam = Camera {
            intrinsics: Intrinsics::itop(),
            camera_to_world: look_at(
                Point3::new(0.0, 1.5, -2.0),
                Point3::new(0.0, 1.5, 0.0),
                Vector3::y(),
            )
            .expect("valid"),
        };
        let r = render(&empty_room(), &cam).expect("render");
        // The far wall is at z = 3, 5 m in front of the camera; the centre ray hits it.
        let centre = r.depth[120 * 320 + 160];
        assert!((centre - 5.0).abs() < 1e-4, "{centre}");
        // Bottom rows see the floor, closer than the wall: depth = 1.5 / tan(angle below).
        let row = 239usize;
        let y = (120.0 - row as f32) / cam.intrinsics.pinhole.fy;
        let want = 1.5 / -y;
        let got = r.depth[row * 320 + 160];
        assert!((got - want).abs() < 1e-3, "{got} vs {want}");
        assert!(r.part.iter().all(|&p| p == -1));
        // Floor and wall reflectances.
        assert_eq!(r.reflectance[row * 320 + 160], 0.3);
        assert_eq!(r.reflectance[120 * 320 + 160], 0.7);
    }

    #[test]
    fn nearer_solid_wins_and_is_labelled_background() {
        let mut s = empty_room();
        for z in [1.0f32, 0.5] {
            s.furniture.push(Primitive {
                solid: Solid::Cuboid {
                    pose: Isometry3::translation(0.0, 1.5, z),
                    half: Vector3::new(0.2, 0.2, 0.05),
                },
                parts: 0,
                instance: 0,
                reflectance: 0.2,
            });
        }
        let cam = Camera {
            intrinsics: Intrinsics::itop(),
            camera_to_world: look_at(
                Point3::new(0.0, 1.5, -2.0),
                Point3::new(0.0, 1.5, 0.0),
                Vector3::y(),
            )
            .expect("valid"),
        };
        let r = render(&s, &cam).expect("render");
        let centre = r.depth[120 * 320 + 160];
        assert!((centre - 2.45).abs() < 1e-4, "{centre}");
        assert_eq!(r.instance[120 * 320 + 160], 0);
        assert_eq!(r.reflectance[120 * 320 + 160], 0.2);
        // A camera outside the room is an error, not a panic.
        let out = Camera {
            intrinsics: Intrinsics::itop(),
            camera_to_world: Isometry3::translation(0.0, 1.0, -10.0),
        };
        assert!(render(&s, &out).is_err());
    }
}
