//! Connected components of the foreground: 8-connected pixels whose depths are continuous, so
//! a person in front of another (front view) or beside a table edge comes out as their own
//! region.

/// Largest depth step between neighbouring pixels of one region, metres, at depth `z`.
fn max_step(z: f32) -> f32 {
    0.10 + 0.03 * z
}

/// Labels every foreground pixel with its component (`u32::MAX` = background) and returns the
/// labels and the number of components. Flood fill with an explicit stack (no recursion).
pub fn label(mask: &[bool], depth: &[f32], w: usize, h: usize) -> (Vec<u32>, usize) {
    let mut labels = vec![u32::MAX; mask.len()];
    let mut next = 0u32;
    let mut stack = Vec::new();
    for start in 0..mask.len() {
        if !mask[start] || labels[start] != u32::MAX {
            continue;
        }
        labels[start] = next;
        stack.push(start);
        while let Some(p) = stack.pop() {
            let (x, y) = ((p % w) as i64, (p / w) as i64);
            let z = depth[p];
            for dy in [-1i64, 0, 1] {
                for dx in [-1i64, 0, 1] {
                    let (xx, yy) = (x + dx, y + dy);
                    if (dx == 0 && dy == 0) || xx < 0 || yy < 0 || xx >= w as i64 || yy >= h as i64
                    {
                        continue;
                    }
                    let q = yy as usize * w + xx as usize;
                    if mask[q] && labels[q] == u32::MAX && (depth[q] - z).abs() < max_step(z) {
                        labels[q] = next;
                        stack.push(q);
                    }
                }
            }
        }
        next += 1;
    }
    (labels, next as usize)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn two_blobs_and_a_depth_step_make_three_regions() {
        let (w, h) = (10, 4);
        let mut m = vec![false; w * h];
        let mut d = vec![0f32; w * h];
        for y in 0..4 {
            for x in 0..3 {
                m[y * w + x] = true;
                d[y * w + x] = 2.0;
            }
            // Touching in the image but 1 m apart in depth.
            for x in 3..6 {
                m[y * w + x] = true;
                d[y * w + x] = 3.0;
            }
            m[y * w + 9] = true;
            d[y * w + 9] = 2.0;
        }
        let (l, n) = label(&m, &d, w, h);
        assert_eq!(n, 3);
        assert_eq!(l[0], l[3 * w + 2]);
        assert_ne!(l[0], l[3]);
        assert_ne!(l[3], l[9]);
        assert_eq!(l[6], u32::MAX);
    }
}
