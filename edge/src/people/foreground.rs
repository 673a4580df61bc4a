//! Foreground: the pixels nearer than the background by more than the sensor's noise, cleaned
//! of speckle by a 3x3 opening.

use super::background::Background;

/// How far in front of the background a reading must be to count, metres: a floor of
/// `min_margin`, growing with the square of the depth like the PS1080's disparity step.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Margin {
    /// Smallest margin, metres.
    pub min_margin: f32,
    /// Growth per square metre of depth.
    pub per_m2: f32,
}

impl Default for Margin {
    fn default() -> Self {
        Margin {
            min_margin: 0.08,
            per_m2: 0.012,
        }
    }
}

impl Margin {
    /// The margin at background depth `z`.
    pub fn at(&self, z: f32) -> f32 {
        self.min_margin + self.per_m2 * z * z
    }
}

/// The raw foreground mask of `depth` against `bg` (same size, checked by the caller).
/// Readings outside `[near, far]` metres are ignored.
pub fn mask(depth: &[f32], bg: &Background, margin: &Margin, near: f32, far: f32) -> Vec<bool> {
    depth
        .iter()
        .zip(&bg.depth)
        .map(|(&z, &b)| {
            let reading = z.is_finite() && z >= near && z <= far;
            reading && (b <= 0.0 || z < b - margin.at(b))
        })
        .collect()
}

/// 3x3 erosion followed by 3x3 dilation: removes isolated pixels and thin noise lines while
/// keeping blobs' shapes. Outside the image counts as background.
pub fn open3(m: &[bool], w: usize, h: usize) -> Vec<bool> {
    let eroded = box3(m, w, h, |a, b| a && b);
    let dilated = box3(&eroded, w, h, |a, b| a || b);
    // Dilation may grow into pixels that were not foreground: keep the original support.
    dilated.iter().zip(m).map(|(&d, &o)| d && o).collect()
}

/// `op` over each pixel's 3x3 neighbourhood (outside the image is `false`), as a row pass
/// then a column pass: the square is separable, so 4 operations a pixel instead of 8.
fn box3(src: &[bool], w: usize, h: usize, op: impl Fn(bool, bool) -> bool) -> Vec<bool> {
    let mut rows = vec![false; src.len()];
    for (o, s) in rows.chunks_mut(w).zip(src.chunks(w)) {
        for x in 0..w {
            let left = x > 0 && s[x - 1];
            let right = x + 1 < w && s[x + 1];
            o[x] = op(op(left, s[x]), right);
        }
    }
    let mut out = vec![false; src.len()];
    for y in 0..h {
        for x in 0..w {
            let up = y > 0 && rows[(y - 1) * w + x];
            let down = y + 1 < h && rows[(y + 1) * w + x];
            out[y * w + x] = op(op(up, rows[y * w + x]), down);
        }
    }
    out
}

/// Bridges narrow gaps of no reading inside the foreground: a pixel without a reading with
/// foreground within `reach` pixels on both sides of it in its row, or above and below it in
/// its column, joins the foreground with the median depth of those nearest foreground pixels
/// (a closing by a horizontal and a vertical line, over no-reading pixels only). A real PS1080
/// loses readings in patches on IR-dark hair and clothes, which would cut one person into
/// fragments; gaps wider than `2 reach - 1` pixels (a whole dark head seen from above) stay
/// open, and nothing grows outward from a region's rim. Returns the bridged mask and depth
/// (only bridged pixels differ); the caller drops them again once the components are labelled.
pub fn bridge_holes(
    mask: &[bool],
    depth: &[f32],
    w: usize,
    h: usize,
    reach: usize,
) -> (Vec<bool>, Vec<f32>) {
    let mut out_mask = mask.to_vec();
    let mut out_depth = depth.to_vec();
    if reach == 0 {
        return (out_mask, out_depth);
    }
    // The nearest foreground pixel from `p` stepping `step` (within the image), if any.
    let nearest = |x: usize, y: usize, dx: i64, dy: i64| -> Option<f32> {
        (1..=reach as i64).find_map(|k| {
            let (xx, yy) = (x as i64 + k * dx, y as i64 + k * dy);
            if xx < 0 || yy < 0 || xx >= w as i64 || yy >= h as i64 {
                return None;
            }
            let q = yy as usize * w + xx as usize;
            mask[q].then_some(depth[q])
        })
    };
    for y in 0..h {
        for x in 0..w {
            let p = y * w + x;
            let z = depth[p];
            if mask[p] || (z.is_finite() && z > 0.0) {
                continue;
            }
            // Left, right, above, below: each searched once.
            let [l, r, u, d] =
                [(-1, 0), (1, 0), (0, -1), (0, 1)].map(|(dx, dy)| nearest(x, y, dx, dy));
            if (l.is_some() && r.is_some()) || (u.is_some() && d.is_some()) {
                let mut sides: [f32; 4] = [f32::NAN; 4];
                let mut n = 0;
                for z in [l, r, u, d].into_iter().flatten() {
                    sides[n] = z;
                    n += 1;
                }
                let v = &mut sides[..n];
                v.sort_unstable_by(f32::total_cmp);
                out_mask[p] = true;
                out_depth[p] = v[(n - 1) / 2];
            }
        }
    }
    (out_mask, out_depth)
}

#[cfg(test)]
mod tests {
    use super::*;

    /// The separable opening equals the 3x3 definition on random masks.
    #[test]
    fn the_separable_opening_is_the_3x3_one() {
        let (w, h) = (13, 9);
        let brute = |src: &[bool], all: bool| -> Vec<bool> {
            let mut out = vec![false; src.len()];
            for y in 0..h as i64 {
                for x in 0..w as i64 {
                    let mut vals = Vec::new();
                    for dy in -1..=1 {
                        for dx in -1..=1 {
                            let (yy, xx) = (y + dy, x + dx);
                            let inside = yy >= 0 && xx >= 0 && yy < h as i64 && xx < w as i64;
                            vals.push(inside && src[(yy * w as i64 + xx) as usize]);
                        }
                    }
                    out[(y * w as i64 + x) as usize] = if all {
                        vals.iter().all(|&v| v)
                    } else {
                        vals.iter().any(|&v| v)
                    };
                }
            }
            out
        };
        let mut state = 12345u64;
        for density in [30u64, 60, 85] {
            let m: Vec<bool> = (0..w * h)
                .map(|_| {
                    state = state
                        .wrapping_mul(6364136223846793005)
                        .wrapping_add(1442695040888963407);
                    (state >> 33) % 100 < density
                })
                .collect();
            let expect: Vec<bool> = brute(&brute(&m, true), false)
                .iter()
                .zip(&m)
                .map(|(&d, &o)| d && o)
                .collect();
            assert_eq!(open3(&m, w, h), expect, "density {density} %");
        }
    }

    #[test]
    fn narrow_gaps_of_no_reading_are_bridged_and_wide_ones_and_rims_are_not() {
        let (w, h) = (20, 5);
        // Foreground at 2 m in columns 0-5, a 2-px gap without readings (6-7), foreground in
        // 8-11, a 5-px gap (12-16), foreground in 17-19.
        let fg = |x: usize| x <= 5 || (8..=11).contains(&x) || x >= 17;
        let mask: Vec<bool> = (0..w * h).map(|p| fg(p % w)).collect();
        let depth: Vec<f32> = (0..w * h)
            .map(|p| if fg(p % w) { 2.0 } else { 0.0 })
            .collect();
        let (m, d) = bridge_holes(&mask, &depth, w, h, 2);
        for p in 0..w * h {
            let x = p % w;
            let want = fg(x) || (6..=7).contains(&x);
            assert_eq!(m[p], want, "pixel {x}, {}", p / w);
            if want {
                assert_eq!(d[p], 2.0);
            } else {
                assert_eq!(d[p], 0.0);
            }
        }
        // A pixel with a reading (background behind the gap) is never bridged.
        let mut depth2 = depth.clone();
        depth2[w + 6] = 3.0;
        let (m2, _) = bridge_holes(&mask, &depth2, w, h, 2);
        assert!(!m2[w + 6] && m2[w + 7]);
    }

    #[test]
    fn nearer_than_the_margin_is_foreground_and_speckle_goes() {
        let (w, h) = (8, 6);
        let bg = Background {
            width: w,
            height: h,
            depth: vec![3.0; w * h],
        };
        let mut d = vec![3.0f32; w * h];
        for y in 1..5 {
            for x in 1..5 {
                d[y * w + x] = 2.0;
            }
        }
        d[7] = 2.0; // a lone speckle
        d[w * 5 + 7] = 2.95; // within the noise margin
        let m = mask(&d, &bg, &Margin::default(), 0.3, 6.0);
        assert!(m[7] && !m[w * 5 + 7] && m[w + 1]);
        let o = open3(&m, w, h);
        assert!(!o[7], "speckle removed");
        assert_eq!(
            o.iter().filter(|&&v| v).count(),
            16,
            "the 4x4 block survives whole"
        );
    }
}
