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
/// keeping blobs' shapes.
pub fn open3(m: &[bool], w: usize, h: usize) -> Vec<bool> {
    let pass = |src: &[bool], keep_if_all: bool| -> Vec<bool> {
        let mut out = vec![false; src.len()];
        for y in 0..h {
            for x in 0..w {
                let mut all = true;
                let mut any = false;
                for dy in [-1i64, 0, 1] {
                    for dx in [-1i64, 0, 1] {
                        let (yy, xx) = (y as i64 + dy, x as i64 + dx);
                        let v = yy >= 0
                            && xx >= 0
                            && (yy as usize) < h
                            && (xx as usize) < w
                            && src[yy as usize * w + xx as usize];
                        all &= v;
                        any |= v;
                    }
                }
                out[y * w + x] = if keep_if_all { all } else { any };
            }
        }
        out
    };
    let eroded = pass(m, true);
    let dilated = pass(&eroded, false);
    // Dilation may grow into pixels that were not foreground: keep the original support.
    dilated.iter().zip(m).map(|(&d, &o)| d && o).collect()
}

#[cfg(test)]
mod tests {
    use super::*;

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
