//! Retina-like glimpses: a G x G patch of the depth image around one joint, sharp at the centre
//! and coarser towards the edge.
//!
//! A glimpse has `rings` concentric square rings of equal width (G / 2 / rings pixels each side).
//! Ring k (k = 1 for the innermost) samples the scene with a pitch of `k^2 * inner_pitch`
//! metres per glimpse pixel (the paper's "quadratically downsampled according to the patch
//! number"). The pitch is metric, measured at the joint's depth, so a glimpse covers the same
//! piece of body whether the person is 1.5 m or 5 m from the sensor. Along each image axis the
//! glimpse pixel's footprint is mapped through this piecewise-linear profile, and its value is
//! the mean of the valid depth pixels inside the footprint (an integral image makes every box
//! O(1)), so coarse rings are low-passed rather than aliased.
//!
//! No-reading pixels (depth 0) are explicit: every glimpse pixel carries the fraction of valid
//! pixels in its footprint, and its depth is the mean over valid pixels only (0 where none).
//! Depth is expressed relative to the joint's depth and clipped to +-`depth_range` metres.

use crate::image::IntegralImage;

/// Size and resolution profile of a glimpse.
#[derive(Debug, Clone, Copy, PartialEq, serde::Serialize, serde::Deserialize)]
pub struct GlimpseSpec {
    /// G: width and height in pixels; a multiple of `2 * rings`.
    pub size: usize,
    /// Number of concentric rings (the paper: 4).
    pub rings: usize,
    /// Pitch of the innermost ring, metres per glimpse pixel at the joint's depth.
    pub inner_pitch: f32,
    /// Relative depths are clipped to +-this many metres.
    pub depth_range: f32,
}

impl GlimpseSpec {
    /// Checks the spec's invariants.
    ///
    /// # Errors
    /// A message naming the bad field.
    pub fn validate(&self) -> Result<(), String> {
        if self.rings == 0 || self.size == 0 || self.size % (2 * self.rings) != 0 {
            return Err(format!(
                "glimpse size {} must be a positive multiple of 2 x rings ({})",
                self.size, self.rings
            ));
        }
        if !(self.inner_pitch > 0.0 && self.inner_pitch.is_finite()) {
            return Err(format!(
                "glimpse inner_pitch must be positive, got {}",
                self.inner_pitch
            ));
        }
        if !(self.depth_range > 0.0 && self.depth_range.is_finite()) {
            return Err(format!(
                "glimpse depth_range must be positive, got {}",
                self.depth_range
            ));
        }
        Ok(())
    }

    /// Width of one ring in glimpse pixels.
    pub fn ring_width(&self) -> usize {
        self.size / (2 * self.rings)
    }

    /// Pitch of ring `k` (1-based), metres per glimpse pixel.
    pub fn ring_pitch(&self, k: usize) -> f32 {
        (k * k) as f32 * self.inner_pitch
    }

    /// Metric offset from the centre at glimpse coordinate `c` (pixels from the centre, >= 0
    /// outwards, continuous).
    fn profile(&self, c: f32) -> f32 {
        let rw = self.ring_width() as f32;
        let mut left = c.abs();
        let mut off = 0.0;
        for k in 1..=self.rings {
            let step = left.min(rw);
            off += step * self.ring_pitch(k);
            left -= step;
            if left <= 0.0 {
                break;
            }
        }
        off.copysign(c)
    }

    /// Half the side of the square a glimpse covers, metres.
    pub fn half_extent(&self) -> f32 {
        self.profile(self.size as f32 / 2.0)
    }

    /// Metric edges of glimpse pixel `i` along one axis, from the top / left.
    fn pixel_edges(&self, i: usize) -> (f32, f32) {
        let c0 = i as f32 - self.size as f32 / 2.0;
        (self.profile(c0), self.profile(c0 + 1.0))
    }
}

/// Glimpse sampling from an image's integral image.
impl IntegralImage {
    /// The whole image box-averaged to `g x g`, depth relative to `ref_z` clipped to
    /// +-`range` (0 where no pixel is valid), row-major.
    pub fn downsample(&self, g: usize, ref_z: f32, range: f32) -> Vec<f32> {
        let (width, height) = self.size();
        let mut out = vec![0f32; g * g];
        for (i, row) in out.chunks_mut(g).enumerate() {
            let (v0, v1) = ((i * height / g) as i64, ((i + 1) * height / g) as i64);
            for (j, o) in row.iter_mut().enumerate() {
                let (u0, u1) = ((j * width / g) as i64, ((j + 1) * width / g) as i64);
                let (s, n) = self.box_stats(u0, u1, v0, v1);
                if n > 0 {
                    *o = ((s / f64::from(n)) as f32 - ref_z).clamp(-range, range);
                }
            }
        }
        out
    }

    /// Writes the glimpse around `joint` (camera frame, metres): relative depth into `depth`
    /// and valid fractions into `valid`, each `size * size`, row-major, top row first.
    ///
    /// A joint estimate closer than 0.3 m (or behind the camera) is treated as 0.3 m away, so
    /// that a wild early estimate still gives a finite glimpse.
    ///
    /// # Errors
    /// A message if the output slices have the wrong length or the spec is invalid.
    pub fn glimpse(
        &self,
        spec: &GlimpseSpec,
        joint: [f32; 3],
        depth: &mut [f32],
        valid: &mut [f32],
    ) -> Result<(), String> {
        spec.validate()?;
        let g = spec.size;
        if depth.len() != g * g || valid.len() != g * g {
            return Err(format!(
                "glimpse buffers hold {} and {} values, expected {}",
                depth.len(),
                valid.len(),
                g * g
            ));
        }
        let z = if joint[2].is_finite() {
            joint[2].max(0.3)
        } else {
            0.3
        };
        let x = if joint[0].is_finite() { joint[0] } else { 0.0 };
        let y = if joint[1].is_finite() { joint[1] } else { 0.0 };
        let camera = self.camera();
        let (uc, vc) = camera.project([x, y, z]);
        let (kx, ky) = (camera.fx / z, camera.fy / z);
        // Footprint edges in image pixels, shared by every row / column.
        let cols: Vec<(i64, i64)> = (0..g)
            .map(|j| {
                let (a, b) = spec.pixel_edges(j);
                pixel_span(uc + a * kx, uc + b * kx)
            })
            .collect();
        let rows: Vec<(i64, i64)> = (0..g)
            .map(|i| {
                let (a, b) = spec.pixel_edges(i);
                pixel_span(vc + a * ky, vc + b * ky)
            })
            .collect();
        let zf = f64::from(z);
        let r = spec.depth_range;
        for (i, &(v0, v1)) in rows.iter().enumerate() {
            for (j, &(u0, u1)) in cols.iter().enumerate() {
                let (s, n) = self.box_stats(u0, u1, v0, v1);
                let area = ((u1 - u0) * (v1 - v0)).max(1) as f32;
                let at = i * g + j;
                valid[at] = n as f32 / area;
                depth[at] = if n == 0 {
                    0.0
                } else {
                    ((s / f64::from(n) - zf) as f32).clamp(-r, r)
                };
            }
        }
        Ok(())
    }
}

/// The integer pixel span [a, b) covered by the continuous interval [lo, hi): at least the one
/// pixel containing the interval's centre, so the sharp inner rings never sample nothing.
fn pixel_span(lo: f32, hi: f32) -> (i64, i64) {
    let (lo, hi) = if lo <= hi { (lo, hi) } else { (hi, lo) };
    let a = lo.round();
    let b = hi.round();
    if b > a {
        (a as i64, b as i64)
    } else {
        let c = ((lo + hi) / 2.0).floor();
        (c as i64, c as i64 + 1)
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::image::Camera;

    const SPEC: GlimpseSpec = GlimpseSpec {
        size: 32,
        rings: 4,
        inner_pitch: 0.01,
        depth_range: 0.5,
    };

    #[test]
    fn rings_have_the_documented_resolutions() {
        assert_eq!(SPEC.ring_width(), 4);
        for k in 1..=4 {
            assert!((SPEC.ring_pitch(k) - 0.01 * (k * k) as f32).abs() < 1e-7);
            // The metric width of each glimpse pixel inside ring k is k^2 times the inner one.
            let i = 16 + (k - 1) * 4 + 1; // a pixel inside ring k, right of the centre
            let (a, b) = SPEC.pixel_edges(i);
            assert!(((b - a) - SPEC.ring_pitch(k)).abs() < 1e-6, "ring {k}");
            let (a, b) = SPEC.pixel_edges(31 - i); // mirrored, left of the centre
            assert!(
                ((b - a) - SPEC.ring_pitch(k)).abs() < 1e-6,
                "ring {k} mirrored"
            );
        }
        // 4 pixels x (1 + 4 + 9 + 16) cm = 1.2 m each side of the joint.
        assert!((SPEC.half_extent() - 1.2).abs() < 1e-5);
    }

    /// A flat wall at 3 m with a 4 x 4 blob 0.2 m in front of it at pixel (200, 80).
    fn blob_frame() -> (Vec<f32>, IntegralImage) {
        let (w, h) = (320, 240);
        let mut d = vec![3.0f32; w * h];
        for v in 78..82 {
            for u in 198..202 {
                d[v * w + u] = 2.8;
            }
        }
        let f = IntegralImage::new(&d, w, h, Camera::ITOP).unwrap();
        (d, f)
    }

    #[test]
    fn a_blob_at_a_known_pixel_lands_at_the_glimpse_centre() {
        let (_, f) = blob_frame();
        // The joint estimate sits on the blob: unproject pixel (200, 80) at 2.8 m.
        let joint = Camera::ITOP.unproject(200.0, 80.0, 2.8);
        let mut depth = vec![0.0; 32 * 32];
        let mut valid = vec![0.0; 32 * 32];
        f.glimpse(&SPEC, joint, &mut depth, &mut valid).unwrap();
        // At 2.8 m, 1 cm is 1.02 px: the blob spans the central 4 x 4 glimpse pixels exactly.
        for i in 0..32 {
            for j in 0..32 {
                let rel = depth[i * 32 + j];
                if (14..18).contains(&i) && (14..18).contains(&j) {
                    assert!(rel.abs() < 1e-5, "centre ({i},{j}) = {rel}");
                } else if (!(13..19).contains(&i) || !(13..19).contains(&j))
                    && valid[i * 32 + j] > 0.0
                {
                    // The wall, 0.2 m behind the joint (outer rings mix nothing else in).
                    assert!((rel - 0.2).abs() < 1e-4, "({i},{j}) = {rel}");
                }
                // Rings 1-3 (+-56 cm) lie inside the image; ring 4 partly leaves it.
                if (4..28).contains(&i) && (4..28).contains(&j) {
                    assert_eq!(valid[i * 32 + j], 1.0, "({i},{j})");
                }
            }
        }
    }

    #[test]
    fn no_reading_pixels_are_explicit() {
        let (w, h) = (320, 240);
        let mut d = vec![2.0f32; w * h];
        // The left half of the image has no reading.
        for v in 0..h {
            for u in 0..160 {
                d[v * w + u] = 0.0;
            }
        }
        let f = IntegralImage::new(&d, w, h, Camera::ITOP).unwrap();
        let mut depth = vec![9.0; 32 * 32];
        let mut valid = vec![9.0; 32 * 32];
        f.glimpse(&SPEC, [0.0, 0.0, 2.0], &mut depth, &mut valid)
            .unwrap();
        for i in 4..28 {
            // Left of the centre: nothing valid, depth 0. Right: valid, at the joint's depth.
            assert_eq!(valid[i * 32 + 2], 0.0);
            assert_eq!(depth[i * 32 + 2], 0.0);
            assert_eq!(valid[i * 32 + 29], 1.0);
            assert!(depth[i * 32 + 29].abs() < 1e-6);
        }
        // Depth is clipped to the range.
        let far = IntegralImage::new(&vec![6.0f32; w * h], w, h, Camera::ITOP).unwrap();
        far.glimpse(&SPEC, [0.0, 0.0, 2.0], &mut depth, &mut valid)
            .unwrap();
        let seen = depth.iter().zip(&valid).filter(|(_, &v)| v > 0.0);
        assert!(seen.clone().count() > 500);
        assert!(seen.into_iter().all(|(&r, _)| r == 0.5));
    }

    #[test]
    fn wild_estimates_and_bad_buffers_do_not_panic() {
        let (_, f) = blob_frame();
        let mut depth = vec![0.0; 32 * 32];
        let mut valid = vec![0.0; 32 * 32];
        for joint in [
            [0.0, 0.0, -1.0],
            [1e9, -1e9, 0.0],
            [f32::NAN, 0.0, f32::INFINITY],
        ] {
            f.glimpse(&SPEC, joint, &mut depth, &mut valid).unwrap();
            assert!(depth.iter().chain(&valid).all(|x| x.is_finite()));
        }
        assert!(f
            .glimpse(&SPEC, [0.0, 0.0, 2.0], &mut depth[..10], &mut valid)
            .is_err());
        assert!(IntegralImage::new(&[1.0; 10], 4, 4, Camera::ITOP).is_err());
        let bad = GlimpseSpec { size: 30, ..SPEC };
        assert!(bad.validate().unwrap_err().contains("multiple"));
    }
}
