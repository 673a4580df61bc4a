//! Splitting a region that holds several people standing close together, for the ceiling view.
//!
//! Seen from above, every upright person has one head: a cap of surface nearest the sensor, a
//! head's width across, standing out above the shoulders around it. Seeds are local depth
//! minima of the region whose cap is large enough to be a head (a raised hand is nearer still
//! but much smaller), that stand out from the ring around them (flat shoulders do not), and
//! that lie further apart horizontally than two heads can, and that stand high enough above the
//! empty scene's surface beneath them to be the head of someone upright (standing or sitting): a
//! person lying on a bed or on the floor has several such minima (head, chest, knees) but none
//! stands high, and must stay one person. Every pixel then goes to the nearest seed in the
//! horizontal plane. A region with fewer than two seeds is left whole.
//!
//! Before that, [`merge_fragments`] undoes what depth-continuous components do to one person
//! seen from above: the thighs of someone seated lie a depth step below their shoulders, and a
//! fallen person's bent legs or an arm may be cut off the body the same way. A small region
//! with no upright head next to a larger region joins it (a whole person lying down is
//! larger than any such fragment, so a patient in bed stays apart from the nurse beside her).
//! Thighs on a high bed stand as high above the floor as a low head; there, with the floor
//! known, the region joined must stand well above the fragment (a person sitting on the floor
//! stands higher than any thigh, a patient sitting up in bed higher still).

use super::floor::Floor;
use crate::image::Camera;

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
    /// Least height of a head above the background surface beneath it, metres (a seated
    /// adult's head is about 1.2 m above the floor and 0.8 m above the seat; a lying person's
    /// highest point is under 0.5 m above the mattress).
    pub min_head_height: f32,
    /// Largest headless fragment that joins the region it touches, square metres (thighs or
    /// an arm: 0.05-0.15; the smallest adult lying down, 1.45 m x 0.25 m, is over 0.35).
    pub max_fragment_area: f32,
    /// How far apart in the image a fragment and its body may be, metres at the fragment's
    /// depth.
    pub fragment_reach: f32,
    /// A small region standing up to this high above the floor and above the background
    /// beneath it (past `min_head_height`) is still a fragment if the region it would join, of
    /// any size, stands `fragment_drop` higher above the floor: the thighs of someone seated on
    /// a bed's edge (a 0.55-0.65 m mattress) stand 0.7-0.8 m above the floor; a person sitting
    /// on the floor, 0.85 m or more; a patient sitting up in bed, over 1.2 m. Needs the floor
    /// ([`super::floor::Floor`]): above the background alone, a patient sitting up stands as
    /// low over the mattress as thighs over the floor. Metres.
    pub max_fragment_top: f32,
    /// See `max_fragment_top`, metres (a seated person's head stands 0.5 m or more above
    /// their thighs; a view the image's border cuts may hold only their shoulders, 0.3 m or
    /// more above them).
    pub fragment_drop: f32,
}

impl Default for SplitConfig {
    fn default() -> Self {
        SplitConfig {
            head_separation: 0.35,
            cap_radius: 0.12,
            cap_depth: 0.20,
            min_cap_area: 0.012,
            min_head_height: 0.7,
            max_fragment_area: 0.2,
            fragment_reach: 0.1,
            max_fragment_top: 0.82,
            fragment_drop: 0.3,
        }
    }
}

/// What [`merge_fragments`] measures regions against.
#[derive(Debug, Clone, Copy)]
pub struct View<'a> {
    /// The frame's depth, metres, row-major.
    pub depth: &'a [f32],
    /// The empty scene's depth, metres, 0 = unknown.
    pub background: &'a [f32],
    /// Image width, pixels.
    pub width: usize,
    /// The sensor.
    pub camera: &'a Camera,
    /// The floor, where the background holds one.
    pub floor: Option<&'a Floor>,
}

/// Regions of a labelled foreground (`labels` from [`super::components::label`], `n` of them),
/// with each headless fragment joined to a larger region near it: a fragment is a region whose
/// highest point stands less than `cfg.min_head_height` above the background (or, with the
/// `floor` known, less than `cfg.max_fragment_top` above it and the background and
/// `cfg.fragment_drop` below the region it joins) and whose surface
/// area is under `cfg.max_fragment_area`; it joins the largest region that comes within
/// `cfg.fragment_reach` of it in the image (a shin flat on the floor is no foreground, so a
/// fallen person's raised knee can sit a few centimetres apart from the body). Returns the
/// pixel lists of the regions left.
pub fn merge_fragments(
    labels: &[u32],
    n: usize,
    view: &View,
    cfg: &SplitConfig,
) -> Vec<Vec<usize>> {
    let View {
        depth,
        background,
        width: w,
        camera,
        floor,
    } = *view;
    let mut regions: Vec<Vec<usize>> = vec![Vec::new(); n];
    let mut area = vec![0f32; n];
    let mut top = vec![f32::NEG_INFINITY; n];
    // Height above the floor; without a floor every region stands infinitely high, so only
    // the low-fragment rule applies.
    let mut above_floor = vec![
        if floor.is_some() {
            f32::NEG_INFINITY
        } else {
            f32::INFINITY
        };
        n
    ];
    for (p, &l) in labels.iter().enumerate() {
        if l == u32::MAX || l as usize >= n {
            continue;
        }
        let r = l as usize;
        regions[r].push(p);
        let z = depth[p];
        area[r] += (z / camera.fx) * (z / camera.fy);
        if let Some(&b) = background.get(p) {
            if b > 0.0 {
                top[r] = top[r].max(b - z);
            }
        }
        if let Some(f) = floor {
            let q = camera.unproject((p % w) as f32, (p / w) as f32, z);
            above_floor[r] = above_floor[r].max(f.height(q));
        }
    }
    let h = labels.len() / w.max(1);
    let mut parent: Vec<usize> = (0..n).collect();
    fn root(parent: &mut [usize], mut i: usize) -> usize {
        while parent[i] != i {
            parent[i] = parent[parent[i]];
            i = parent[i];
        }
        i
    }
    // Smallest fragments first, each into the largest region near it (after earlier joins).
    let mut order: Vec<usize> = (0..n)
        .filter(|&a| {
            let low = top[a] < cfg.min_head_height;
            let high = top[a] < cfg.max_fragment_top && above_floor[a] < cfg.max_fragment_top;
            (low || high) && area[a] <= cfg.max_fragment_area
        })
        .collect();
    order.sort_by(|&a, &b| area[a].total_cmp(&area[b]));
    for a in order {
        let mut near: Vec<usize> = Vec::new();
        // Every second pixel of the fragment is enough to find its neighbours.
        for &p in regions[a].iter().step_by(2) {
            let (x, y) = ((p % w) as i64, (p / w) as i64);
            let reach = (cfg.fragment_reach * camera.fx / depth[p].max(0.1)).ceil() as i64;
            for yy in (y - reach).max(0)..=(y + reach).min(h as i64 - 1) {
                for xx in (x - reach).max(0)..=(x + reach).min(w as i64 - 1) {
                    let m = labels[yy as usize * w + xx as usize];
                    if m != u32::MAX
                        && m as usize != a
                        && (m as usize) < n
                        && !near.contains(&(m as usize))
                    {
                        near.push(m as usize);
                    }
                }
            }
        }
        let mut best: Option<usize> = None;
        for other in near {
            let o = root(&mut parent, other);
            if o != a && best.is_none_or(|b| area[o] > area[b]) {
                best = Some(o);
            }
        }
        if let Some(b) = best {
            // A low fragment joins a larger body; a high one (thighs on a bed) a body whose
            // head stands well above it, however much of that body the view holds.
            let joins = if top[a] < cfg.min_head_height {
                area[a] < area[b]
            } else {
                above_floor[b] >= above_floor[a] + cfg.fragment_drop
            };
            if root(&mut parent, a) == a && joins {
                parent[a] = b;
                area[b] += area[a];
                top[b] = top[b].max(top[a]);
                above_floor[b] = above_floor[b].max(above_floor[a]);
            }
        }
    }
    let mut out: Vec<Vec<usize>> = vec![Vec::new(); n];
    for (i, px) in regions.into_iter().enumerate() {
        out[root(&mut parent, i)].extend(px);
    }
    out.retain(|r| !r.is_empty());
    out
}

/// For each of the region's `pixels`: whether no pixel of the region within `r` pixels (a
/// (2r+1)-square window) is nearer. A separable minimum over the region's bounding box
/// (outside the region counts as infinitely far), so 2(2r+1) reads a pixel instead of
/// (2r+1)^2; the same answer, a NaN depth never being nearer and a NaN pixel always passing.
fn nearest_in_window(pixels: &[usize], depth: &[f32], w: usize, r: usize) -> Vec<bool> {
    let (mut x0, mut y0, mut x1, mut y1) = (usize::MAX, usize::MAX, 0, 0);
    for &p in pixels {
        let (x, y) = (p % w, p / w);
        (x0, y0, x1, y1) = (x0.min(x), y0.min(y), x1.max(x), y1.max(y));
    }
    if pixels.is_empty() {
        return Vec::new();
    }
    let (bw, bh) = (x1 - x0 + 1, y1 - y0 + 1);
    let at = |p: usize| (p / w - y0) * bw + (p % w - x0);
    let mut m = vec![f32::INFINITY; bw * bh];
    for &p in pixels {
        if let Some(&z) = depth.get(p) {
            m[at(p)] = z;
        }
    }
    // f32::min ignores NaN, as the comparison `depth[q] < z` does.
    let mut rows = vec![f32::INFINITY; bw * bh];
    for (src, dst) in m.chunks(bw).zip(rows.chunks_mut(bw)) {
        for (x, d) in dst.iter_mut().enumerate() {
            *d = src[x.saturating_sub(r)..(x + r + 1).min(bw)]
                .iter()
                .fold(f32::INFINITY, |a, &b| a.min(b));
        }
    }
    let mut window = vec![f32::INFINITY; bw * bh];
    for y in 0..bh {
        for y2 in y.saturating_sub(r)..(y + r + 1).min(bh) {
            for (d, &v) in window[y * bw..(y + 1) * bw]
                .iter_mut()
                .zip(&rows[y2 * bw..(y2 + 1) * bw])
            {
                *d = d.min(v);
            }
        }
    }
    pixels
        .iter()
        .map(|&p| {
            let z = depth.get(p).copied().unwrap_or(f32::NAN);
            window[at(p)].partial_cmp(&z) != Some(std::cmp::Ordering::Less)
        })
        .collect()
}

/// Splits the region `pixels` (indices into the `w`-wide `depth`, and into `background`, the
/// empty scene's depth, 0 = unknown); returns one pixel list per person (the input unchanged
/// when it is one person).
pub fn split(
    pixels: &[usize],
    depth: &[f32],
    background: &[f32],
    w: usize,
    camera: &Camera,
    cfg: &SplitConfig,
) -> Vec<Vec<usize>> {
    if pixels.len() < 16 {
        return vec![pixels.to_vec()];
    }
    // Region membership as an image-sized mask: 49 lookups a pixel, so no hashing.
    let mut inside = vec![false; depth.len()];
    for &p in pixels {
        if let Some(m) = inside.get_mut(p) {
            *m = true;
        }
    }
    // Seeds are read from a 3x3 median of the region's depth: a real sensor's noise has a heavy
    // tail (a poorly matched correlation window, a flying pixel at an edge), and one pixel
    // 10 cm nearer than the shoulder around it would otherwise pass for a prominent head.
    let depth = &median3(pixels, &inside, depth, w);
    let pts: Vec<[f32; 3]> = pixels
        .iter()
        .map(|&p| camera.unproject((p % w) as f32, (p / w) as f32, depth[p]))
        .collect();
    let area = |z: f32| (z / camera.fx) * (z / camera.fy);
    // Candidates: pixels that are nearest within their 7x7 neighbourhood inside the region.
    let nearest = nearest_in_window(pixels, depth, w, 3);
    let mut candidates: Vec<usize> = (0..pixels.len()).filter(|&i| nearest[i]).collect();
    candidates.sort_by(|&a, &b| pts[a][2].total_cmp(&pts[b][2]));
    let horiz = |a: &[f32; 3], b: &[f32; 3]| ((a[0] - b[0]).powi(2) + (a[1] - b[1]).powi(2)).sqrt();
    // Whether `a` may lie within `r` of `b` horizontally: a box a little larger than the
    // circle, tested before the distance itself (the same points pass, in the same order).
    let near = |a: &[f32; 3], b: &[f32; 3], r: f32| {
        (a[0] - b[0]).abs() < 1.01 * r && (a[1] - b[1]).abs() < 1.01 * r
    };
    let mut seeds: Vec<[f32; 3]> = Vec::new();
    for &c in &candidates {
        let s = pts[c];
        if seeds.iter().any(|q| horiz(q, &s) < cfg.head_separation) {
            continue;
        }
        // Seen from the ceiling, the depth difference to the surface behind is the height.
        let under = background.get(pixels[c]).copied().unwrap_or(0.0);
        if under > 0.0 && under - depth[pixels[c]] < cfg.min_head_height {
            continue;
        }
        let (mut cap, mut cx, mut cy, mut cn) = (0f32, 0f32, 0f32, 0f32);
        for p in pts.iter().filter(|p| {
            near(p, &s, cfg.cap_radius)
                && horiz(p, &s) < cfg.cap_radius
                && p[2] < s[2] + cfg.cap_depth
        }) {
            cap += area(p[2]);
            cx += p[0];
            cy += p[1];
            cn += 1.0;
        }
        // A head stands out: little of the ring around the cap is as near as the cap.
        let (mut ring, mut ring_near) = (0usize, 0usize);
        for p in pts.iter().filter(|p| near(p, &s, 2.2 * cfg.cap_radius)) {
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
                for p in pts.iter().filter(|p| {
                    near(p, &c, cfg.cap_radius)
                        && horiz(p, &c) < cfg.cap_radius
                        && p[2] < s[2] + 0.5 * cfg.cap_depth
                }) {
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

/// `depth` with each pixel of the region replaced by the median of the region's pixels in its
/// 3x3 neighbourhood (the lower middle of an even count); pixels outside the region are kept.
fn median3(pixels: &[usize], inside: &[bool], depth: &[f32], w: usize) -> Vec<f32> {
    let mut out = depth.to_vec();
    let h = depth.len() / w.max(1);
    let mut window = [0f32; 9];
    for &p in pixels {
        let (x, y) = (p % w, p / w);
        let mut n = 0;
        for yy in y.saturating_sub(1)..=(y + 1).min(h.saturating_sub(1)) {
            for xx in x.saturating_sub(1)..=(x + 1).min(w - 1) {
                let q = yy * w + xx;
                if inside.get(q).copied().unwrap_or(false) {
                    window[n] = depth[q];
                    n += 1;
                }
            }
        }
        if n == 9 && window.iter().all(|v| v.is_finite()) {
            out[p] = median9(window);
        } else if n > 0 {
            let v = &mut window[..n];
            v.sort_unstable_by(f32::total_cmp);
            out[p] = v[(n - 1) / 2];
        }
    }
    out
}

/// The median of nine finite values by a 19-exchange network (Paeth's, as in Devillard,
/// "Fast median search", 1998): branch-free, where sorting nine values was a seventh of
/// people finding.
fn median9(mut p: [f32; 9]) -> f32 {
    let mut x = |a: usize, b: usize| {
        let (lo, hi) = (p[a].min(p[b]), p[a].max(p[b]));
        p[a] = lo;
        p[b] = hi;
    };
    for (a, b) in [
        (1, 2),
        (4, 5),
        (7, 8),
        (0, 1),
        (3, 4),
        (6, 7),
        (1, 2),
        (4, 5),
        (7, 8),
        (0, 3),
        (5, 8),
        (4, 7),
        (3, 6),
        (1, 4),
        (2, 5),
        (4, 7),
        (4, 2),
        (6, 4),
        (4, 2),
    ] {
        x(a, b);
    }
    p[4]
}

#[cfg(test)]
mod tests {
    use super::*;

    /// The exchange network's median is the sorted middle, for values with ties.
    #[test]
    fn median9_is_the_middle_of_the_sorted_nine() {
        let mut state = 99u32;
        for _ in 0..20_000 {
            let v: [f32; 9] = std::array::from_fn(|_| {
                state = state.wrapping_mul(1_664_525).wrapping_add(1_013_904_223);
                ((state >> 8) % 12) as f32 * 0.25 - 1.0
            });
            let mut s = v;
            s.sort_unstable_by(f32::total_cmp);
            assert_eq!(median9(v).to_bits(), s[4].to_bits(), "{v:?}");
        }
    }

    /// The separable window minimum answers as the 7x7 definition does, on ragged regions
    /// with NaN depths, at the image's edges.
    #[test]
    fn the_separable_nearest_test_is_the_7x7_one() {
        let (w, h) = (23, 17);
        let mut state = 12345u32;
        let mut next = || {
            state = state.wrapping_mul(1_664_525).wrapping_add(1_013_904_223);
            state >> 8
        };
        for _ in 0..50 {
            let depth: Vec<f32> = (0..w * h)
                .map(|_| match next() % 40 {
                    0 => f32::NAN,
                    v => 1.0 + (v % 7) as f32 * 0.1,
                })
                .collect();
            let pixels: Vec<usize> = (0..w * h).filter(|_| next() % 3 != 0).collect();
            let mut inside = vec![false; w * h];
            for &p in &pixels {
                inside[p] = true;
            }
            let got = nearest_in_window(&pixels, &depth, w, 3);
            for (i, &p) in pixels.iter().enumerate() {
                let (x, y) = ((p % w) as i64, (p / w) as i64);
                let mut want = true;
                for dy in -3i64..=3 {
                    for dx in -3i64..=3 {
                        let (xx, yy) = (x + dx, y + dy);
                        if xx < 0 || yy < 0 || xx >= w as i64 {
                            continue;
                        }
                        let q = yy as usize * w + xx as usize;
                        if inside.get(q).copied().unwrap_or(false) && depth[q] < depth[p] {
                            want = false;
                        }
                    }
                }
                assert_eq!(got[i], want, "pixel ({x}, {y})");
            }
        }
    }

    /// A QQVGA-sized camera (160 x 120, f = 142.86 px).
    fn cam() -> Camera {
        Camera {
            fx: 142.86,
            fy: 142.86,
            cx: 80.0,
            cy: 60.0,
        }
    }

    /// Two "people" seen from above at 1.6 m to their heads: each a disc of shoulders 1.8 m away
    /// with a head disc on top, touching each other.
    fn two_people() -> (Vec<f32>, Vec<usize>, usize) {
        let (w, h) = (160, 120);
        let cam = cam();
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

    /// The empty scene under `d`: a floor 3 m from the sensor.
    fn floor(d: &[f32]) -> Vec<f32> {
        vec![3.0; d.len()]
    }

    /// A person lying on the floor seen from above: a 1.7 m long, 0.4 m wide body surface 0.2 m
    /// above the floor with head, chest and knee bumps 0.3 m high, each further apart than two
    /// heads, each a local minimum with a head-sized cap.
    fn lying_person() -> (Vec<f32>, Vec<usize>, usize, Camera) {
        let (w, h) = (160, 120);
        let cam = cam();
        let mut d = vec![0f32; w * h];
        for v in 0..h {
            for u in 0..w {
                let p = cam.unproject(u as f32, v as f32, 2.8);
                if p[0].abs() < 0.85 && p[1].abs() < 0.2 {
                    let bump = [-0.7f32, 0.0, 0.6]
                        .iter()
                        .any(|bx| ((p[0] - bx).powi(2) + p[1].powi(2)).sqrt() < 0.11);
                    d[v * w + u] = if bump { 2.7 } else { 2.8 };
                }
            }
        }
        let px = (0..d.len()).filter(|&i| d[i] > 0.0).collect();
        (d, px, w, cam)
    }

    /// A depth image 2.9 m above the floor drawn from discs and boxes of given heights (each
    /// `(x0, x1, y0, y1, radius, height)`: a box when radius is 0, else a disc at (x0, y0)),
    /// the nearest surface winning; with the empty room behind it.
    fn draw(
        shapes: &[(f32, f32, f32, f32, f32, f32)],
    ) -> (Vec<f32>, Vec<f32>, usize, usize, Camera) {
        draw_in(&[], shapes)
    }

    /// As [`draw`], in a room whose empty scene holds the `furniture` shapes.
    fn draw_in(
        furniture: &[(f32, f32, f32, f32, f32, f32)],
        shapes: &[(f32, f32, f32, f32, f32, f32)],
    ) -> (Vec<f32>, Vec<f32>, usize, usize, Camera) {
        let (w, h) = (160, 120);
        let cam = cam();
        let paint = |d: &mut [f32], shapes: &[(f32, f32, f32, f32, f32, f32)]| {
            for v in 0..h {
                for u in 0..w {
                    for &(x0, x1, y0, y1, r, height) in shapes {
                        let z = FLOOR_M - height;
                        let p = cam.unproject(u as f32, v as f32, z);
                        let inside = if r > 0.0 {
                            ((p[0] - x0).powi(2) + (p[1] - y0).powi(2)).sqrt() < r
                        } else {
                            p[0] >= x0 && p[0] <= x1 && p[1] >= y0 && p[1] <= y1
                        };
                        if inside && z < d[v * w + u] {
                            d[v * w + u] = z;
                        }
                    }
                }
            }
        };
        let mut bg = vec![FLOOR_M; w * h];
        paint(&mut bg, furniture);
        let mut d = bg.clone();
        paint(&mut d, shapes);
        (d, bg, w, h, cam)
    }

    /// The floor of [`draw`]'s room.
    const FLOOR_M: f32 = 2.9;

    fn view<'a>(
        depth: &'a [f32],
        background: &'a [f32],
        width: usize,
        camera: &'a Camera,
        floor: Option<&'a Floor>,
    ) -> View<'a> {
        View {
            depth,
            background,
            width,
            camera,
            floor,
        }
    }

    const ROOM_FLOOR: Floor = Floor {
        normal: [0.0, 0.0, 1.0],
        distance: FLOOR_M,
    };

    fn regions_of(
        d: &[f32],
        bg: &[f32],
        w: usize,
        h: usize,
        cam: &Camera,
    ) -> (usize, Vec<Vec<usize>>) {
        let mask: Vec<bool> = d.iter().zip(bg).map(|(z, b)| *z < b - 0.1).collect();
        let (labels, n) = super::super::components::label(&mask, d, w, h);
        (
            n,
            merge_fragments(
                &labels,
                n,
                &view(d, bg, w, cam, Some(&ROOM_FLOOR)),
                &SplitConfig::default(),
            ),
        )
    }

    #[test]
    fn a_seated_persons_thighs_join_their_body_but_two_people_stay_two() {
        // Seated, from above: head 1.25 m and shoulders 1.1 m high, thighs 0.55 m high in front.
        let seated = [
            (0.0, 0.0, 0.0, 0.0, 0.1, 1.25),
            (0.0, 0.0, 0.0, 0.0, 0.22, 1.1),
            (0.15, 0.6, -0.15, 0.15, 0.0, 0.55),
        ];
        let (d, bg, w, h, cam) = draw(&seated);
        let (n, regions) = regions_of(&d, &bg, w, h, &cam);
        assert_eq!(n, 2, "the depth step cuts the thighs off");
        assert_eq!(regions.len(), 1);
        // On a high bed's edge the thighs stand 0.75 m high, as high as a low head, and the
        // view holds more of the legs than of the body.
        let on_the_bed = [
            (0.0, 0.0, 0.0, 0.0, 0.1, 1.25),
            (0.0, 0.0, 0.0, 0.0, 0.16, 1.1),
            (0.12, 0.6, -0.2, 0.2, 0.0, 0.75),
        ];
        let (d, bg, w, h, cam) = draw(&on_the_bed);
        let (n, regions) = regions_of(&d, &bg, w, h, &cam);
        assert_eq!(n, 2, "the depth step cuts the thighs off");
        assert_eq!(regions.len(), 1);
        // Someone sitting on the floor (head 0.88 m high) at a nurse's feet: two people.
        let at_her_feet = [
            (0.0, 0.0, 0.0, 0.0, 0.1, 1.6),
            (0.0, 0.0, 0.0, 0.0, 0.24, 1.5),
            (0.26, 0.0, 0.0, 0.0, 0.2, 0.88),
        ];
        let (d, bg, w, h, cam) = draw(&at_her_feet);
        let (n, regions) = regions_of(&d, &bg, w, h, &cam);
        assert_eq!(n, 2);
        assert_eq!(regions.len(), 2);
        // A patient lying on a bed (0.75 m high, much larger than the nurse) beside a standing
        // nurse touching her: two people, neither joins the other.
        let ward = [
            (-0.2, 1.5, -0.25, 0.25, 0.0, 0.75),
            (-0.45, 0.0, 0.0, 0.0, 0.1, 1.6),
            (-0.45, 0.0, 0.0, 0.0, 0.24, 1.5),
        ];
        let (d, bg, w, h, cam) = draw(&ward);
        let (n, regions) = regions_of(&d, &bg, w, h, &cam);
        assert_eq!(n, 2);
        assert_eq!(regions.len(), 2);
        // A patient sitting up in a 0.6 m bed (head 0.75 m above the mattress), a nurse
        // standing beside her and touching her: two people. Above the mattress the patient
        // stands as low as thighs above the floor; above the floor, well higher.
        let bed = [(-0.3, 1.5, -0.45, 0.45, 0.0, 0.6)];
        let sitting_up = [
            (0.0, 0.0, 0.0, 0.0, 0.1, 1.35),
            (0.0, 0.0, 0.0, 0.0, 0.16, 1.25),
            (-0.4, 0.0, 0.0, 0.0, 0.1, 1.6),
            (-0.4, 0.0, 0.0, 0.0, 0.24, 1.5),
        ];
        let (d, bg, w, h, cam) = draw_in(&bed, &sitting_up);
        let (n, regions) = regions_of(&d, &bg, w, h, &cam);
        assert_eq!(n, 2);
        assert_eq!(
            regions.len(),
            2,
            "the patient sitting up is no fragment of the nurse"
        );
        // The same thighs-on-a-bed's-edge as above, but with no floor known: they stay apart
        // (only the low-fragment rule applies).
        let (d, bg, w, h, cam) = draw(&on_the_bed);
        let mask: Vec<bool> = d.iter().zip(&bg).map(|(z, b)| *z < b - 0.1).collect();
        let (labels, n) = super::super::components::label(&mask, &d, w, h);
        let regions = merge_fragments(
            &labels,
            n,
            &view(&d, &bg, w, &cam, None),
            &SplitConfig::default(),
        );
        assert_eq!(regions.len(), 2);
        // Fallen on the floor: the body 0.25 m high and a raised knee 5 cm beyond its end (the
        // shin between is too low to be foreground): one person.
        let fallen = [
            (-0.6, 0.4, -0.2, 0.2, 0.0, 0.25),
            (0.45, 0.7, -0.1, 0.1, 0.0, 0.35),
        ];
        let (d, bg, w, h, cam) = draw(&fallen);
        let (n, regions) = regions_of(&d, &bg, w, h, &cam);
        assert_eq!(n, 2);
        assert_eq!(regions.len(), 1);
    }

    #[test]
    fn a_person_lying_down_stays_one_region() {
        let (d, px, w, cam) = lying_person();
        let parts = split(&px, &d, &floor(&d), w, &cam, &SplitConfig::default());
        assert_eq!(parts.len(), 1);
        // Without the height rule the bumps would be taken for three heads.
        let no_height = SplitConfig {
            min_head_height: 0.0,
            ..SplitConfig::default()
        };
        assert_eq!(split(&px, &d, &floor(&d), w, &cam, &no_height).len(), 3);
    }

    #[test]
    fn two_touching_people_from_above_become_two_regions() {
        let (d, px, w) = two_people();
        let cam = cam();
        let parts = split(&px, &d, &floor(&d), w, &cam, &SplitConfig::default());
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
        let cam = cam();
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
        let parts = split(&keep, &d, &floor(&d), w, &cam, &SplitConfig::default());
        assert_eq!(parts.len(), 1);
    }
}
