//! Splitting a region that holds several people standing close together, for the ceiling view.
//!
//! Seen from above, every upright person has one head: a cap of surface nearest the sensor, a
//! head's width across, standing out above the shoulders around it. Seeds are local depth
//! minima of the region whose cap is large enough to be a head (a raised hand is nearer still
//! but much smaller), that stand out from the ring around them (flat shoulders do not), and
//! that lie further apart horizontally than two heads can; every pixel then goes to the nearest seed in the horizontal
//! plane. A region with fewer than two seeds is left whole.

use crate::model::glimpse::Camera;

/// Splitting parameters.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct SplitConfig {
    /// Smallest horizontal distance between two people's heads, metres.
    pub head_separation: f32,
    /// Radius of the head cap, metres.
    pub cap_radius: f32,
    /// Depth of the head cap below its top, metres.
    pub cap_depth: f32,
    /// Smallest cap area to count as a head, square metres.
    pub min_cap_area: f32,
}

impl Default for SplitConfig {
    fn default() -> Self {
        SplitConfig {
            head_separation: 0.35,
            cap_radius: 0.12,
            cap_depth: 0.20,
            min_cap_area: 0.012,
        }
    }
}

/// Splits the region `pixels` (indices into the `w`-wide `depth`); returns one pixel list per
/// person (the input unchanged when it is one person).
pub fn split(
    pixels: &[usize],
    depth: &[f32],
    w: usize,
    camera: &Camera,
    cfg: &SplitConfig,
) -> Vec<Vec<usize>> {
    if pixels.len() < 16 {
        return vec![pixels.to_vec()];
    }
    let pts: Vec<[f32; 3]> = pixels
        .iter()
        .map(|&p| camera.unproject((p % w) as f32, (p / w) as f32, depth[p]))
        .collect();
    let area = |z: f32| (z / camera.fx) * (z / camera.fy);
    // Candidates: pixels that are nearest within their 7x7 neighbourhood inside the region.
    let inside: std::collections::HashSet<usize> = pixels.iter().copied().collect();
    let mut candidates: Vec<usize> = (0..pixels.len())
        .filter(|&i| {
            let p = pixels[i];
            let (x, y) = ((p % w) as i64, (p / w) as i64);
            let z = depth[p];
            for dy in -3i64..=3 {
                for dx in -3i64..=3 {
                    let (xx, yy) = (x + dx, y + dy);
                    if xx < 0 || yy < 0 || xx >= w as i64 {
                        continue;
                    }
                    let q = yy as usize * w + xx as usize;
                    if inside.contains(&q) && depth[q] < z {
                        return false;
                    }
                }
            }
            true
        })
        .collect();
    candidates.sort_by(|&a, &b| pts[a][2].total_cmp(&pts[b][2]));
    let horiz = |a: &[f32; 3], b: &[f32; 3]| ((a[0] - b[0]).powi(2) + (a[1] - b[1]).powi(2)).sqrt();
    let mut seeds: Vec<[f32; 3]> = Vec::new();
    for &c in &candidates {
        let s = pts[c];
        if seeds.iter().any(|q| horiz(q, &s) < cfg.head_separation) {
            continue;
        }
        let (mut cap, mut cx, mut cy, mut cn) = (0f32, 0f32, 0f32, 0f32);
        for p in pts
            .iter()
            .filter(|p| horiz(p, &s) < cfg.cap_radius && p[2] < s[2] + cfg.cap_depth)
        {
            cap += area(p[2]);
            cx += p[0];
            cy += p[1];
            cn += 1.0;
        }
        // A head stands out: little of the ring around the cap is as near as the cap.
        let (mut ring, mut ring_near) = (0usize, 0usize);
        for p in &pts {
            let r = horiz(p, &s);
            if r >= cfg.cap_radius && r < 2.2 * cfg.cap_radius {
                ring += 1;
                ring_near += usize::from(p[2] < s[2] + 0.5 * cfg.cap_depth);
            }
        }
        let prominent = ring == 0 || (ring_near as f32) < 0.3 * ring as f32;
        if prominent && cap >= cfg.min_cap_area {
            // The head's centre, not the first of its equally near pixels: a few mean-shift
            // steps over the top of the cap.
            let mut c = [cx / cn, cy / cn, s[2]];
            for _ in 0..3 {
                let (mut sx, mut sy, mut n) = (0f32, 0f32, 0f32);
                for p in pts
                    .iter()
                    .filter(|p| horiz(p, &c) < cfg.cap_radius && p[2] < s[2] + 0.5 * cfg.cap_depth)
                {
                    sx += p[0];
                    sy += p[1];
                    n += 1.0;
                }
                if n > 0.0 {
                    c = [sx / n, sy / n, s[2]];
                }
            }
            seeds.push(c);
        }
    }
    if seeds.len() < 2 {
        return vec![pixels.to_vec()];
    }
    let mut parts = vec![Vec::new(); seeds.len()];
    for (i, p) in pts.iter().enumerate() {
        let (best, _) = seeds
            .iter()
            .enumerate()
            .map(|(k, s)| (k, horiz(s, p)))
            .fold((0, f32::MAX), |a, b| if b.1 < a.1 { b } else { a });
        parts[best].push(pixels[i]);
    }
    parts.retain(|p| !p.is_empty());
    parts
}

#[cfg(test)]
mod tests {
    use super::*;

    /// Two "people" seen from above at 1.6 m to their heads: each a disc of shoulders 1.8 m away
    /// with a head disc on top, touching each other.
    fn two_people() -> (Vec<f32>, Vec<usize>, usize) {
        let (w, h) = (160, 120);
        let cam = Camera {
            fx: 142.86,
            fy: 142.86,
            cx: 80.0,
            cy: 60.0,
        };
        let mut d = vec![0f32; w * h];
        let mut px = Vec::new();
        for (cx, cy) in [(-0.25f32, 0.0f32), (0.25, 0.0)] {
            for v in 0..h {
                for u in 0..w {
                    let p = cam.unproject(u as f32, v as f32, 1.8);
                    let r = ((p[0] - cx).powi(2) + (p[1] - cy).powi(2)).sqrt();
                    let i = v * w + u;
                    if r < 0.1 {
                        d[i] = 1.6;
                    } else if r < 0.26 && d[i] == 0.0 {
                        d[i] = 1.8;
                    }
                }
            }
        }
        for (i, &z) in d.iter().enumerate() {
            if z > 0.0 {
                px.push(i);
            }
        }
        (d, px, w)
    }

    #[test]
    fn two_touching_people_from_above_become_two_regions() {
        let (d, px, w) = two_people();
        let cam = Camera {
            fx: 142.86,
            fy: 142.86,
            cx: 80.0,
            cy: 60.0,
        };
        let parts = split(&px, &d, w, &cam, &SplitConfig::default());
        assert_eq!(parts.len(), 2);
        let total: usize = parts.iter().map(Vec::len).sum();
        assert_eq!(total, px.len());
        // Each part is one person's side of the image.
        // (Column 80 is the principal point, equally far from both heads.)
        for part in &parts {
            let left = part.iter().filter(|&&p| p % w < 80).count();
            let right = part.iter().filter(|&&p| p % w > 80).count();
            assert!(left == 0 || right == 0, "{left} left and {right} right");
        }
    }

    #[test]
    fn a_raised_hand_does_not_split_a_person() {
        let (mut d, _, w) = two_people();
        let cam = Camera {
            fx: 142.86,
            fy: 142.86,
            cx: 80.0,
            cy: 60.0,
        };
        // Keep only the left person and give them a small raised hand 0.45 m from the head,
        // further than two heads' separation.
        let mut keep: Vec<usize> = (0..d.len()).filter(|&i| d[i] > 0.0 && i % w < 80).collect();
        let hand_u = (80.0 + (-0.25 + 0.45) / 1.3 * 142.86) as usize;
        for v in 58..61 {
            for u in hand_u..hand_u + 3 {
                d[v * w + u] = 1.3;
                keep.push(v * w + u);
            }
        }
        let parts = split(&keep, &d, w, &cam, &SplitConfig::default());
        assert_eq!(parts.len(), 1);
    }
}
