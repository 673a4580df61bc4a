//! Smooth analytic solids and the body surface built from them.
//!
//! This module owns the geometry that the renderer ray casts: spheres, round cones (two
//! spheres joined by their tangent cone: capsules and tapered limbs), ellipsoids and boxes,
//! their rigid transforms, exact axis-aligned bounds, and ray intersection from the camera
//! centre. It also builds a person's surface (head, neck, chest, shoulders, abdomen, pelvis,
//! upper and lower arms, hands, thighs, shins, feet) from a posed [`Skeleton`], with girth and
//! clothing bulk from the body's [`Dimensions`], and the per-primitive candidate ITOP part
//! labels.

use nalgebra::{Isometry3, Matrix3, Point3, UnitQuaternion, Vector3};

use super::body::{joint, side_sign, Body, Dimensions, Skeleton, NUM_JOINTS};

/// A convex solid.
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum Solid {
    /// A sphere.
    Sphere {
        /// Centre.
        c: Point3<f32>,
        /// Radius.
        r: f32,
    },
    /// The convex hull of two spheres (a capsule when the radii are equal).
    RoundCone {
        /// First centre.
        a: Point3<f32>,
        /// Second centre.
        b: Point3<f32>,
        /// Radius at `a`.
        ra: f32,
        /// Radius at `b`.
        rb: f32,
    },
    /// An ellipsoid.
    Ellipsoid {
        /// Centre.
        c: Point3<f32>,
        /// Orientation of the semi-axes.
        rot: UnitQuaternion<f32>,
        /// Semi-axes along the rotated x, y, z.
        semi: Vector3<f32>,
    },
    /// A box.
    Cuboid {
        /// Centre and orientation.
        pose: Isometry3<f32>,
        /// Half extents.
        half: Vector3<f32>,
    },
}

/// A solid with its labels.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Primitive {
    /// Geometry.
    pub solid: Solid,
    /// Bit mask of the ITOP joints whose part label a pixel on this solid may take
    /// (bit j = joint j); 0 for non-body objects.
    pub parts: u16,
    /// Person instance id (1-based), 0 for furniture.
    pub instance: u8,
    /// Effective IR reflectance, 0-1 (see [`super::look`]); a head's is its face's, the
    /// renderer puts the person's hair on the scalp.
    pub reflectance: f32,
}

impl Solid {
    /// The solid moved by `iso`.
    pub fn transformed(&self, iso: &Isometry3<f32>) -> Self {
        match *self {
            Solid::Sphere { c, r } => Solid::Sphere { c: iso * c, r },
            Solid::RoundCone { a, b, ra, rb } => Solid::RoundCone {
                a: iso * a,
                b: iso * b,
                ra,
                rb,
            },
            Solid::Ellipsoid { c, rot, semi } => Solid::Ellipsoid {
                c: iso * c,
                rot: iso.rotation * rot,
                semi,
            },
            Solid::Cuboid { pose, half } => Solid::Cuboid {
                pose: iso * pose,
                half,
            },
        }
    }

    /// Exact axis-aligned bounds `(min, max)`.
    pub fn aabb(&self) -> (Point3<f32>, Point3<f32>) {
        let ext = |rot: &UnitQuaternion<f32>, semi: &Vector3<f32>, ellipsoid: bool| {
            let m = rot.to_rotation_matrix();
            let m = m.matrix();
            Vector3::from_fn(|i, _| {
                if ellipsoid {
                    (0..3)
                        .map(|j| (m[(i, j)] * semi[j]).powi(2))
                        .sum::<f32>()
                        .sqrt()
                } else {
                    (0..3).map(|j| (m[(i, j)] * semi[j]).abs()).sum::<f32>()
                }
            })
        };
        match self {
            Solid::Sphere { c, r } => {
                let e = Vector3::repeat(*r);
                (c - e, c + e)
            }
            Solid::RoundCone { a, b, ra, rb } => {
                let (ea, eb) = (Vector3::repeat(*ra), Vector3::repeat(*rb));
                let lo = (a - ea).inf(&(b - eb));
                let hi = (a + ea).sup(&(b + eb));
                (lo, hi)
            }
            Solid::Ellipsoid { c, rot, semi } => {
                let e = ext(rot, semi, true);
                (c - e, c + e)
            }
            Solid::Cuboid { pose, half } => {
                let e = ext(&pose.rotation, half, false);
                let c = Point3::from(pose.translation.vector);
                (c - e, c + e)
            }
        }
    }
}

/// A solid prepared for fast rays from the origin (the camera centre) in camera space.
#[derive(Debug, Clone, Copy)]
pub enum RayTarget {
    /// Sphere: centre and `|c|^2 - r^2`.
    Sphere {
        /// Centre.
        c: Vector3<f32>,
        /// `c.c - r^2`.
        cc: f32,
    },
    /// Round cone: two spheres and the tangent cone's lateral surface.
    RoundCone {
        /// First sphere centre.
        a: Vector3<f32>,
        /// `a.a - ra^2`.
        aa: f32,
        /// Second sphere centre.
        b: Vector3<f32>,
        /// `b.b - rb^2`.
        bb: f32,
        /// Unit axis from a to b.
        ax: Vector3<f32>,
        /// `-a` (origin relative to a).
        w: Vector3<f32>,
        /// `w.ax`.
        h0: f32,
        /// `w.w`.
        ww: f32,
        /// Cone radius at h = 0 (perpendicular to the axis).
        r0: f32,
        /// Radius slope along the axis.
        k: f32,
        /// Axial range of the lateral surface.
        hmin: f32,
        /// Axial range of the lateral surface.
        hmax: f32,
        /// False when one sphere swallows the other (no lateral surface).
        has_cone: bool,
    },
    /// Ellipsoid mapped to the unit sphere: `d' = M d`, origin `o`.
    Ellipsoid {
        /// Ray direction map.
        m: Matrix3<f32>,
        /// Ray origin in unit-sphere space.
        o: Vector3<f32>,
        /// `o.o - 1`.
        oo: f32,
    },
    /// Box in its local frame: `d' = M d`, origin `o`.
    Cuboid {
        /// Ray direction map (inverse rotation).
        m: Matrix3<f32>,
        /// Ray origin in box space.
        o: Vector3<f32>,
        /// Half extents.
        half: Vector3<f32>,
    },
}

/// Entry of a ray `t d` (t > 0) into a sphere given `b = d.c`, `a = d.d`, `cc = c.c - r^2`.
#[inline(always)]
fn sphere_entry(a: f32, b: f32, cc: f32) -> Option<f32> {
    let disc = b * b - a * cc;
    if disc < 0.0 {
        return None;
    }
    let t = (b - disc.sqrt()) / a;
    (t > 0.0).then_some(t)
}

impl RayTarget {
    /// Prepares a solid given in camera space.
    pub fn new(s: &Solid) -> Self {
        match *s {
            Solid::Sphere { c, r } => RayTarget::Sphere {
                c: c.coords,
                cc: c.coords.norm_squared() - r * r,
            },
            Solid::RoundCone { a, b, ra, rb } => {
                let ab = b - a;
                let l = ab.norm();
                let (a, b) = (a.coords, b.coords);
                let swallowed = l <= (ra - rb).abs() + 1e-6;
                let ax = if l > 1e-9 { ab / l } else { Vector3::y() };
                let sin = if swallowed { 0.0 } else { (ra - rb) / l };
                let cos = (1.0 - sin * sin).max(1e-6).sqrt();
                let w = -a;
                // A swallowed small sphere is dropped by giving it a negative radius test.
                let (aa, bb) = if swallowed && rb > ra {
                    (f32::INFINITY, b.norm_squared() - rb * rb)
                } else if swallowed {
                    (a.norm_squared() - ra * ra, f32::INFINITY)
                } else {
                    (a.norm_squared() - ra * ra, b.norm_squared() - rb * rb)
                };
                RayTarget::RoundCone {
                    a,
                    aa,
                    b,
                    bb,
                    ax,
                    w,
                    h0: w.dot(&ax),
                    ww: w.norm_squared(),
                    r0: ra / cos,
                    k: -sin / cos,
                    hmin: ra * sin,
                    hmax: l + rb * sin,
                    has_cone: !swallowed,
                }
            }
            Solid::Ellipsoid { c, rot, semi } => {
                let inv_s = Matrix3::from_diagonal(&semi.map(|v| 1.0 / v.max(1e-6)));
                let m = inv_s * rot.inverse().to_rotation_matrix().into_inner();
                let o = -(m * c.coords);
                RayTarget::Ellipsoid {
                    m,
                    o,
                    oo: o.norm_squared() - 1.0,
                }
            }
            Solid::Cuboid { pose, half } => {
                let m = pose.rotation.inverse().to_rotation_matrix().into_inner();
                let o = -(m * pose.translation.vector);
                RayTarget::Cuboid { m, o, half }
            }
        }
    }

    /// Ray parameter of the first entry of the ray `t d`, t > 0, into the solid. With `d.z = 1`
    /// the parameter is the depth Z.
    #[inline]
    pub fn hit(&self, d: &Vector3<f32>) -> Option<f32> {
        match self {
            RayTarget::Sphere { c, cc } => sphere_entry(d.norm_squared(), d.dot(c), *cc),
            RayTarget::RoundCone {
                a,
                aa,
                b,
                bb,
                ax,
                w,
                h0,
                ww,
                r0,
                k,
                hmin,
                hmax,
                has_cone,
            } => {
                let dd = d.norm_squared();
                let mut best = f32::INFINITY;
                if aa.is_finite() {
                    if let Some(t) = sphere_entry(dd, d.dot(a), *aa) {
                        best = t;
                    }
                }
                if bb.is_finite() {
                    if let Some(t) = sphere_entry(dd, d.dot(b), *bb) {
                        best = best.min(t);
                    }
                }
                if *has_cone {
                    // |w + t d|^2 - h^2 = (r0 + k h)^2 with h = h0 + t hd.
                    let hd = d.dot(ax);
                    let rh0 = r0 + k * h0;
                    let qa = dd - hd * hd * (1.0 + k * k);
                    let qb = w.dot(d) - h0 * hd - k * hd * rh0;
                    let qc = ww - h0 * h0 - rh0 * rh0;
                    let disc = qb * qb - qa * qc;
                    if disc >= 0.0 && qa.abs() > 1e-12 {
                        let sq = disc.sqrt();
                        let (t1, t2) = ((-qb - sq) / qa, (-qb + sq) / qa);
                        for t in [t1.min(t2), t1.max(t2)] {
                            if t > 0.0 && t < best {
                                let h = h0 + t * hd;
                                if (*hmin..=*hmax).contains(&h) && r0 + k * h > 0.0 {
                                    best = t;
                                    break;
                                }
                            }
                        }
                    }
                }
                best.is_finite().then_some(best)
            }
            RayTarget::Ellipsoid { m, o, oo } => {
                let dp = m * d;
                sphere_entry(dp.norm_squared(), -dp.dot(o), *oo)
            }
            RayTarget::Cuboid { m, o, half } => {
                let dp = m * d;
                let (mut tn, mut tf) = (f32::NEG_INFINITY, f32::INFINITY);
                for i in 0..3 {
                    let inv = 1.0 / dp[i];
                    let t1 = (-half[i] - o[i]) * inv;
                    let t2 = (half[i] - o[i]) * inv;
                    tn = tn.max(t1.min(t2));
                    tf = tf.min(t1.max(t2));
                }
                (tn <= tf && tn > 0.0).then_some(tn)
            }
        }
    }
}

/// Bit mask of ITOP joints.
pub const fn parts(js: &[usize]) -> u16 {
    let mut m = 0u16;
    let mut i = 0;
    while i < js.len() {
        m |= 1 << js[i];
        i += 1;
    }
    m
}

/// Index of the pelvis solid in [`body_primitives`]' output.
pub const PELVIS_PRIM: usize = 5;

/// Index of a thigh solid (side 0 right, 1 left) in [`body_primitives`]' output.
pub fn thigh_prim(side: usize) -> usize {
    9 + 6 * side.min(1)
}

fn at(f: &Isometry3<f32>, x: f32, y: f32, z: f32) -> Point3<f32> {
    f * Point3::new(x, y, z)
}

/// The surface of a posed body as solids in the skeleton's space, labelled with `instance`.
pub fn body_primitives(body: &Body, sk: &Skeleton, instance: u8) -> Vec<Primitive> {
    let d: &Dimensions = &body.dims;
    let g = d.girth;
    let k = d.scale;
    let cl = d.clothing;
    // Limbs thicken less with girth than the trunk does; loose clothes add to both.
    let gl = g.powf(0.6);
    let limb = |r: f32| r * k * gl + 0.5 * cl;
    let mut out = Vec::with_capacity(24);
    let mut push = |solid: Solid, js: &[usize]| {
        let m = parts(js);
        out.push(Primitive {
            solid,
            parts: m,
            instance,
            reflectance: 1.0,
        })
    };
    let o = Point3::origin();
    // Head (with a little hair) and neck.
    push(
        Solid::Ellipsoid {
            c: sk.head * Point3::from(d.head_centre),
            rot: sk.head.rotation,
            semi: d.head_semi + Vector3::repeat(0.006),
        },
        &[joint::HEAD],
    );
    push(
        Solid::RoundCone {
            a: sk.neck * o,
            b: at(&sk.head, 0.0, 0.02 * k, 0.0),
            ra: 0.058 * k * g.powf(0.5) + 0.3 * cl,
            rb: 0.05 * k * g.powf(0.5),
        },
        &[joint::NECK, joint::HEAD],
    );
    let sb = d.shoulder_breadth;
    let hb = d.hip_breadth;
    let trunk = |v: f32| v * k * g + cl;
    // Chest and the shoulder girdle.
    push(
        Solid::Ellipsoid {
            c: at(&sk.thorax, 0.0, 0.13 * k, 0.0),
            rot: sk.thorax.rotation,
            semi: Vector3::new(trunk(0.15 * sb), 0.17 * k, trunk(0.105)),
        },
        &[
            joint::NECK,
            joint::R_SHOULDER,
            joint::L_SHOULDER,
            joint::TORSO,
        ],
    );
    push(
        Solid::RoundCone {
            a: at(&sk.thorax, -0.135 * k * sb, 0.235 * k, -0.005 * k),
            b: at(&sk.thorax, 0.135 * k * sb, 0.235 * k, -0.005 * k),
            ra: trunk(0.062),
            rb: trunk(0.062),
        },
        &[joint::NECK, joint::R_SHOULDER, joint::L_SHOULDER],
    );
    // Abdomen: heavy bodies carry most of their extra girth in front.
    push(
        Solid::Ellipsoid {
            c: at(&sk.lumbar, 0.0, 0.09 * k, 0.012 * k * g * g),
            rot: sk.lumbar.rotation,
            semi: Vector3::new(trunk(0.135), 0.15 * k, 0.1 * k * g.powf(1.4) + cl),
        },
        &[joint::TORSO, joint::R_HIP, joint::L_HIP],
    );
    push(
        Solid::Ellipsoid {
            c: at(&sk.pelvis, 0.0, 0.035 * k, -0.01 * k),
            rot: sk.pelvis.rotation,
            semi: Vector3::new(trunk(0.16 * hb), 0.125 * k, trunk(0.105)),
        },
        &[joint::R_HIP, joint::L_HIP, joint::TORSO],
    );
    for side in 0..2 {
        let sh = joint::R_SHOULDER + side;
        let el = joint::R_ELBOW + side;
        let ha = joint::R_HAND + side;
        let hi = joint::R_HIP + side;
        let kn = joint::R_KNEE + side;
        let fo = joint::R_FOOT + side;
        push(
            Solid::RoundCone {
                a: sk.upper_arm[side] * o,
                b: sk.forearm[side] * o,
                ra: limb(0.052),
                rb: limb(0.04),
            },
            &[sh, el],
        );
        push(
            Solid::RoundCone {
                a: sk.forearm[side] * o,
                b: sk.hand[side] * o,
                ra: limb(0.04),
                rb: limb(0.028),
            },
            &[el, ha],
        );
        push(
            Solid::Ellipsoid {
                c: at(&sk.hand[side], 0.0, -0.075 * k, 0.004 * k),
                rot: sk.hand[side].rotation,
                semi: Vector3::new(0.019 * k, 0.085 * k, 0.044 * k),
            },
            &[ha],
        );
        let s = side_sign(side);
        push(
            Solid::RoundCone {
                a: at(&sk.thigh[side], -0.005 * s, 0.01, 0.0),
                b: sk.shin[side] * o,
                ra: limb(0.083) + 0.1 * cl,
                rb: limb(0.055),
            },
            &[hi, kn],
        );
        push(
            Solid::RoundCone {
                a: sk.shin[side] * o,
                b: sk.foot[side] * o,
                ra: limb(0.052),
                rb: limb(0.036),
            },
            &[kn, fo],
        );
        push(
            Solid::RoundCone {
                a: at(&sk.foot[side], 0.0, -0.032 * k, -0.03 * k),
                b: at(&sk.foot[side], 0.0, -0.045 * k, 0.15 * k),
                ra: 0.042 * k,
                rb: 0.03 * k,
            },
            &[fo],
        );
    }
    // Materials by solid (the order above): face and neck skin; chest, shoulders and abdomen the
    // top; pelvis the bottom; per side upper arm and forearm the top (bare forearms with short
    // sleeves), hand skin, thigh and shin the bottom, foot the shoes.
    let l = body.look;
    let forearm = if l.short_sleeves { l.skin } else { l.top };
    let trunk = [l.skin, l.skin, l.top, l.top, l.top, l.bottom];
    let side = [l.top, forearm, l.skin, l.bottom, l.bottom, l.shoes];
    for (i, p) in out.iter_mut().enumerate() {
        p.reflectance = if i < trunk.len() {
            trunk[i]
        } else {
            side[(i - trunk.len()) % side.len()]
        };
    }
    out
}

/// How far in front of each ITOP joint its own body surface may lie for the joint still to
/// count as visible: the body's radius around the joint plus a 4 cm margin (metres).
pub fn visibility_tolerance(body: &Body) -> [f32; NUM_JOINTS] {
    let d = &body.dims;
    let (k, g, cl) = (d.scale, d.girth, d.clothing);
    let gl = g.powf(0.6);
    let limb = |r: f32| r * k * gl + 0.5 * cl;
    let margin = 0.04;
    let mut t = [0.0; NUM_JOINTS];
    t[joint::HEAD] = d.head_semi.z.max(d.head_semi.y - 0.05 * k) + 0.006;
    t[joint::NECK] = 0.11 * k * g + cl;
    t[joint::TORSO] = 0.1 * k * g.powf(1.4) + 0.012 * k * g * g + cl;
    for side in 0..2 {
        t[joint::R_SHOULDER + side] = limb(0.052) + 0.02;
        t[joint::R_ELBOW + side] = limb(0.045);
        t[joint::R_HAND + side] = 0.045 * k;
        t[joint::R_HIP + side] = 0.105 * k * g + cl;
        t[joint::R_KNEE + side] = limb(0.055);
        t[joint::R_FOOT + side] = 0.045 * k;
    }
    t.map(|v| v + margin)
}

/// Lowest point (minimum y) over a set of solids.
pub fn min_y(prims: &[Primitive]) -> f32 {
    prims
        .iter()
        .map(|p| p.solid.aabb().0.y)
        .fold(f32::INFINITY, f32::min)
}

#[cfg(test)]
mod tests {
    use super::*;

    fn ray(x: f32, y: f32) -> Vector3<f32> {
        Vector3::new(x, y, 1.0)
    }

    #[test]
    fn sphere_and_ellipsoid_hits_are_exact() {
        let s = RayTarget::new(&Solid::Sphere {
            c: Point3::new(0.0, 0.0, 3.0),
            r: 0.5,
        });
        assert!((s.hit(&ray(0.0, 0.0)).expect("hit") - 2.5).abs() < 1e-5);
        assert!(s.hit(&ray(0.2, 0.0)).is_none());
        let e = RayTarget::new(&Solid::Ellipsoid {
            c: Point3::new(0.0, 0.0, 3.0),
            rot: UnitQuaternion::from_axis_angle(&Vector3::y_axis(), 0.5),
            semi: Vector3::new(0.2, 0.2, 0.2),
        });
        assert!((e.hit(&ray(0.0, 0.0)).expect("hit") - 2.8).abs() < 1e-5);
    }

    #[test]
    fn round_cone_matches_its_spheres_and_cone() {
        // Horizontal tapered capsule at depth 3, from x=-0.5 (r 0.2) to x=0.5 (r 0.1).
        let rc = Solid::RoundCone {
            a: Point3::new(-0.5, 0.0, 3.0),
            b: Point3::new(0.5, 0.0, 3.0),
            ra: 0.2,
            rb: 0.1,
        };
        let t = RayTarget::new(&rc);
        // Through the middle: the cone radius at x=0 is about 0.15.
        let z = t.hit(&ray(0.0, 0.0)).expect("hit");
        let sin = 0.1f32 / 1.0;
        let r_mid = (0.2 - 0.5 * 0.1) / (1.0 - sin * sin).sqrt();
        assert!((z - (3.0 - r_mid)).abs() < 2e-3, "{z}");
        // Through the big end's centre: the sphere.
        let z = t.hit(&Vector3::new(-0.5 / 3.0, 0.0, 1.0)).expect("hit");
        assert!((z - 2.8).abs() < 0.01, "{z}");
        // Beyond the ends: nothing.
        assert!(t.hit(&Vector3::new(0.75 / 3.0, 0.0, 1.0)).is_none());
        assert!(t.hit(&ray(0.0, 0.3 / 3.0)).is_none());
    }

    #[test]
    fn cuboid_hit_and_bounds() {
        let b = Solid::Cuboid {
            pose: Isometry3::translation(0.0, 0.0, 4.0),
            half: Vector3::new(0.5, 0.5, 0.5),
        };
        let t = RayTarget::new(&b);
        assert!((t.hit(&ray(0.0, 0.0)).expect("hit") - 3.5).abs() < 1e-5);
        assert!(t.hit(&ray(0.2, 0.0)).is_none());
        let (lo, hi) = b.aabb();
        assert!((lo.z - 3.5).abs() < 1e-5 && (hi.x - 0.5).abs() < 1e-5);
    }
}
