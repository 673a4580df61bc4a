//! The floor under a ceiling unit, fitted to the empty scene.
//!
//! Heights above the background say how far something stands out of what lies beneath it,
//! which over a bed is the mattress. Some rules need the height above the floor instead: a
//! patient sitting up in bed stands as little above the mattress as a seated person's thighs
//! stand above the floor. The unit does not know how it is mounted, so the floor is found in
//! the background: the plane with the most support among those facing the sensor, with few
//! readings beyond it (a mattress or a table top has the floor beyond it; the floor has nothing
//! beyond it but a doorway or a window).

use crate::image::Camera;

/// A plane `n . p = d` in the camera frame (`n` unit length, pointing away from the sensor,
/// `d` the sensor's distance from it).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Floor {
    /// Unit normal, pointing away from the sensor.
    pub normal: [f32; 3],
    /// Distance of the sensor from the plane, metres.
    pub distance: f32,
}

/// Readings within this distance of a plane support it, metres (the PS1080's depth noise at
/// 3 m is about 1 cm; a floor is flat to a centimetre or two).
const INLIER_M: f32 = 0.04;
/// Readings further than this beyond a plane count against it, metres.
const BEYOND_M: f32 = 0.1;
/// A reading beyond a plane weighs this many supporting ones: nothing but a doorway or a
/// stairwell lies beyond a floor, so a plane with much beyond it is a table or a mattress,
/// however much of the view it holds.
const BEYOND_WEIGHT: f32 = 10.0;
/// Least angle cosine between the plane's normal and the optical axis (a ceiling unit looks
/// down, tilted at most about 45 degrees; walls are near parallel to the axis).
const MIN_FACING: f32 = 0.7;
/// Least share of the background's readings the floor must hold.
const MIN_SUPPORT: f32 = 0.1;
/// Sampling step across the image, pixels.
const STEP: usize = 4;
/// How far apart on the sampling grid the three readings of a candidate plane may be.
const NEAR_CELLS: usize = 12;
/// Candidate planes tried.
const TRIES: usize = 300;

impl Floor {
    /// Height of camera-frame point `p` above the floor, metres (negative beyond it).
    pub fn height(&self, p: [f32; 3]) -> f32 {
        self.distance - (self.normal[0] * p[0] + self.normal[1] * p[1] + self.normal[2] * p[2])
    }

    /// The floor in `background` (`w`-wide depth, metres, 0 = unknown) seen through `camera`,
    /// or `None` when no plane facing the sensor holds enough of the scene (a unit looking at
    /// a wall, or a background of too few readings).
    pub fn fit(background: &[f32], w: usize, camera: &Camera) -> Option<Floor> {
        if w == 0 {
            return None;
        }
        let h = background.len() / w;
        let (gw, gh) = (w.div_ceil(STEP), h.div_ceil(STEP));
        // The sampled readings, and where each sits on the sampling grid.
        let mut pts: Vec<[f32; 3]> = Vec::new();
        let mut cell: Vec<Option<usize>> = vec![None; gw * gh];
        for gv in 0..gh {
            for gu in 0..gw {
                let (u, v) = (gu * STEP, gv * STEP);
                let z = background[v * w + u];
                if z > 0.0 && z.is_finite() {
                    cell[gv * gw + gu] = Some(pts.len());
                    pts.push(camera.unproject(u as f32, v as f32, z));
                }
            }
        }
        if pts.len() < 30 {
            return None;
        }
        // A fixed-seed generator: the same background always gives the same floor.
        let mut state: u64 = 0x9e37_79b9_7f4a_7c15;
        let mut next = |n: usize| {
            state ^= state << 13;
            state ^= state >> 7;
            state ^= state << 17;
            (state % n as u64) as usize
        };
        // Three readings near each other in the image: likely on one surface even where the
        // floor holds a small share of the view.
        let mut sample = || -> Option<[[f32; 3]; 3]> {
            let first = loop {
                let c = next(cell.len());
                if let Some(i) = cell[c] {
                    break (c % gw, c / gw, i);
                }
            };
            let mut out = [pts[first.2]; 3];
            for o in out.iter_mut().skip(1) {
                let mut found = None;
                for _ in 0..8 {
                    let du = next(2 * NEAR_CELLS + 1) as i64 - NEAR_CELLS as i64;
                    let dv = next(2 * NEAR_CELLS + 1) as i64 - NEAR_CELLS as i64;
                    let (u, v) = (first.0 as i64 + du, first.1 as i64 + dv);
                    if (du, dv) != (0, 0)
                        && u >= 0
                        && v >= 0
                        && (u as usize) < gw
                        && (v as usize) < gh
                    {
                        if let Some(i) = cell[v as usize * gw + u as usize] {
                            found = Some(pts[i]);
                            break;
                        }
                    }
                }
                *o = found?;
            }
            Some(out)
        };
        let score = |f: &Floor| -> (f32, usize) {
            let (mut s, mut support) = (0f32, 0usize);
            for &p in &pts {
                let e = f.height(p);
                if e.abs() < INLIER_M {
                    s += 1.0;
                    support += 1;
                } else if e < -BEYOND_M {
                    s -= BEYOND_WEIGHT;
                }
            }
            (s, support)
        };
        let mut best: Option<(f32, Floor)> = None;
        for _ in 0..TRIES {
            let Some([a, b, c]) = sample() else { continue };
            let Some(f) = through(a, b, c) else { continue };
            if f.normal[2] < MIN_FACING {
                continue;
            }
            let (s, _) = score(&f);
            if best.is_none_or(|(bs, _)| s > bs) {
                best = Some((s, f));
            }
        }
        // Refit to the plane's supporters, twice: three near readings give a rough normal.
        let (_, mut fine) = best?;
        for _ in 0..2 {
            let inliers: Vec<[f32; 3]> = pts
                .iter()
                .copied()
                .filter(|&p| fine.height(p).abs() < INLIER_M)
                .collect();
            fine = least_squares(&inliers).filter(|f| f.normal[2] >= MIN_FACING)?;
        }
        let (_, support) = score(&fine);
        (support as f32 >= MIN_SUPPORT * pts.len() as f32).then_some(fine)
    }
}

/// The plane through three points, normal facing away from the sensor.
fn through(a: [f32; 3], b: [f32; 3], c: [f32; 3]) -> Option<Floor> {
    let u = [b[0] - a[0], b[1] - a[1], b[2] - a[2]];
    let v = [c[0] - a[0], c[1] - a[1], c[2] - a[2]];
    let n = [
        u[1] * v[2] - u[2] * v[1],
        u[2] * v[0] - u[0] * v[2],
        u[0] * v[1] - u[1] * v[0],
    ];
    oriented(n, a)
}

/// The plane of normal `n` (any length or sign) through `p`, normalised and facing away.
fn oriented(n: [f32; 3], p: [f32; 3]) -> Option<Floor> {
    let len = (n[0] * n[0] + n[1] * n[1] + n[2] * n[2]).sqrt();
    if len.is_nan() || len <= 1e-9 {
        return None;
    }
    let s = if n[2] < 0.0 { -1.0 } else { 1.0 } / len;
    let normal = n.map(|c| c * s);
    let distance = normal[0] * p[0] + normal[1] * p[1] + normal[2] * p[2];
    (distance > 0.0).then_some(Floor { normal, distance })
}

/// The plane `z = a x + b y + c` closest to `pts` in depth (the floor faces the sensor, so
/// depth is a function of position across the image).
fn least_squares(pts: &[[f32; 3]]) -> Option<Floor> {
    if pts.len() < 3 {
        return None;
    }
    // Normal equations about the centroid, in f64: 2 x 2 for the slopes.
    let n = pts.len() as f64;
    let mean = |i: usize| pts.iter().map(|p| f64::from(p[i])).sum::<f64>() / n;
    let (mx, my, mz) = (mean(0), mean(1), mean(2));
    let (mut sxx, mut sxy, mut syy, mut sxz, mut syz) = (0f64, 0f64, 0f64, 0f64, 0f64);
    for p in pts {
        let (x, y, z) = (
            f64::from(p[0]) - mx,
            f64::from(p[1]) - my,
            f64::from(p[2]) - mz,
        );
        sxx += x * x;
        sxy += x * y;
        syy += y * y;
        sxz += x * z;
        syz += y * z;
    }
    let det = sxx * syy - sxy * sxy;
    if det.is_nan() || det.abs() <= 1e-12 {
        return None;
    }
    let a = (sxz * syy - syz * sxy) / det;
    let b = (syz * sxx - sxz * sxy) / det;
    // a x + b y - z + c = 0.
    oriented(
        [-a as f32, -b as f32, 1.0],
        [mx as f32, my as f32, mz as f32],
    )
}

#[cfg(test)]
mod tests {
    use super::*;

    fn cam() -> Camera {
        Camera {
            fx: 142.857,
            fy: 142.857,
            cx: 80.0,
            cy: 60.0,
        }
    }

    /// A background of a floor `height` m below a sensor tilted by `tilt` radians about its
    /// x axis, with a box (a bed: x0..x1, y0..y1 in the floor plane, `top` m high) on it.
    fn room(height: f32, tilt: f32, bed: Option<(f32, f32, f32, f32, f32)>) -> Vec<f32> {
        let (w, h) = (160, 120);
        let cam = cam();
        let (s, c) = tilt.sin_cos();
        let mut d = vec![0f32; w * h];
        for v in 0..h {
            for u in 0..w {
                // The ray's direction in the camera frame, then in a frame whose z points
                // straight down.
                let r = cam.unproject(u as f32, v as f32, 1.0);
                let down = [r[0], c * r[1] - s * r[2], s * r[1] + c * r[2]];
                if down[2] <= 0.0 {
                    continue;
                }
                let mut t = height / down[2];
                if let Some((x0, x1, y0, y1, top)) = bed {
                    let tb = (height - top) / down[2];
                    let (x, y) = (down[0] * tb, down[1] * tb);
                    if x >= x0 && x <= x1 && y >= y0 && y <= y1 {
                        t = tb;
                    }
                }
                d[v * w + u] = t * r[2];
            }
        }
        d
    }

    #[test]
    fn the_floor_of_a_tilted_unit_is_found_under_a_bed_and_heights_are_measured_from_it() {
        let tilt = 15f32.to_radians();
        let bed = (-0.45, 0.45, -1.0, 0.4, 0.6);
        let bg = room(2.8, tilt, Some(bed));
        let f = Floor::fit(&bg, 160, &cam()).expect("a floor");
        assert!((f.distance - 2.8).abs() < 0.02, "distance {}", f.distance);
        assert!(
            (f.normal[2] - tilt.cos()).abs() < 0.01,
            "normal {:?}",
            f.normal
        );
        // The mattress stands 0.6 m above the floor wherever the view holds it.
        let cam = cam();
        let mut on_bed = 0;
        let flat = room(2.8, tilt, None);
        for p in (0..bg.len()).step_by(7) {
            if bg[p] > 0.0 && (bg[p] - flat[p]).abs() > 0.05 {
                let q = cam.unproject((p % 160) as f32, (p / 160) as f32, bg[p]);
                assert!((f.height(q) - 0.6).abs() < 0.03, "{}", f.height(q));
                on_bed += 1;
            }
        }
        assert!(on_bed > 100, "the view holds the bed");
    }

    #[test]
    fn a_mattress_filling_most_of_the_view_is_not_taken_for_the_floor() {
        // The unit right above a wide bed: the mattress holds more of the view than the
        // floor, but the floor lies beyond it.
        let bed = (-1.0, 1.0, -0.8, 0.8, 0.6);
        let bg = room(2.6, 0.0, Some(bed));
        let flat = room(2.6, 0.0, None);
        let share = bg
            .iter()
            .zip(&flat)
            .filter(|(a, b)| (*a - *b).abs() > 0.05)
            .count() as f32
            / bg.len() as f32;
        assert!(share > 0.5, "the bed fills {share} of the view");
        let f = Floor::fit(&bg, 160, &cam()).expect("a floor");
        assert!((f.distance - 2.6).abs() < 0.02, "distance {}", f.distance);
    }

    #[test]
    fn no_floor_in_a_view_of_a_wall_or_of_nothing() {
        assert_eq!(Floor::fit(&vec![0.0; 160 * 120], 160, &cam()), None);
        assert_eq!(Floor::fit(&[], 0, &cam()), None);
        // A unit looking along the floor at a wall: the view holds a plane, but it faces
        // sideways.
        let wall = room(2.8, 80f32.to_radians(), None);
        let wall: Vec<f32> = wall
            .iter()
            .map(|&z| if z > 8.0 { 0.0 } else { z })
            .collect();
        assert_eq!(Floor::fit(&wall, 160, &cam()), None);
    }
}
