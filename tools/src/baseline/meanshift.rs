//! Weighted mean shift with a Gaussian kernel: the forest's joint proposals.
//!
//! This module owns finding the densest mode of one body part's weighted 3D points (Shotton et
//! al. 2011, Section 4): density `f(x) = sum_i w_i exp(-|x - x_i|^2 / b^2)`, mean-shift
//! iterations from a few seeds spread over the points, and the mode of highest density wins.
//! Large point sets are thinned to `max_points` by a fixed stride first, which bounds the cost
//! per frame and keeps the result deterministic.

/// Settings of the mean shift and of the proposals made from it.
#[derive(Debug, Clone, Copy, PartialEq, serde::Serialize, serde::Deserialize)]
pub struct MeanShiftParams {
    /// Kernel bandwidth b, metres (Shotton / ITOP authors: 0.065).
    pub bandwidth: f32,
    /// Part probability a pixel needs to take part (0.14).
    pub prob_threshold: f32,
    /// How far a mode is pushed back into the body along its view ray, metres (0.039).
    pub push_back: f32,
    /// Most points used per part (a fixed stride thins the rest).
    pub max_points: usize,
    /// Seeds (starting points) per part.
    pub seeds: usize,
    /// Most iterations per seed.
    pub max_iters: usize,
}

impl Default for MeanShiftParams {
    fn default() -> Self {
        Self {
            bandwidth: 0.065,
            prob_threshold: 0.14,
            push_back: 0.039,
            max_points: 300,
            seeds: 8,
            max_iters: 30,
        }
    }
}

/// A mode: its position and density.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Mode {
    /// Position, metres.
    pub at: [f32; 3],
    /// Kernel density at the mode (sum of weighted kernels).
    pub density: f64,
}

fn dist2(a: &[f32; 3], b: &[f32; 3]) -> f32 {
    (0..3).map(|k| (a[k] - b[k]).powi(2)).sum()
}

/// The densest mode of `points` weighted by `weights` (non-negative); `None` without points
/// of positive weight.
pub fn densest_mode(points: &[[f32; 3]], weights: &[f32], p: &MeanShiftParams) -> Option<Mode> {
    let n = points.len().min(weights.len());
    let keep: Vec<usize> = (0..n)
        .filter(|&i| weights[i] > 0.0 && weights[i].is_finite())
        .filter(|&i| points[i].iter().all(|x| x.is_finite()))
        .collect();
    if keep.is_empty() || p.bandwidth.is_nan() || p.bandwidth <= 0.0 {
        return None;
    }
    let stride = keep.len().div_ceil(p.max_points.max(1));
    let pts: Vec<([f32; 3], f32)> = keep
        .iter()
        .step_by(stride)
        .map(|&i| (points[i], weights[i]))
        .collect();
    let inv_b2 = 1.0 / (p.bandwidth * p.bandwidth);
    // The kernel is cut at 3 bandwidths (exp(-9) ~ 1e-4): far points cost no exp.
    let kernel = |d2: f32| {
        if d2 * inv_b2 < 9.0 {
            (-d2 * inv_b2).exp()
        } else {
            0.0
        }
    };
    let density = |x: &[f32; 3]| -> f64 {
        pts.iter()
            .map(|(q, w)| f64::from(*w) * f64::from(kernel(dist2(x, q))))
            .sum()
    };
    let seed_stride = pts.len().div_ceil(p.seeds.max(1));
    let mut best: Option<Mode> = None;
    for (seed, _) in pts.iter().step_by(seed_stride) {
        let mut x = *seed;
        for _ in 0..p.max_iters {
            let mut s = [0f64; 3];
            let mut ws = 0f64;
            for (q, w) in &pts {
                let k = f64::from(*w) * f64::from(kernel(dist2(&x, q)));
                ws += k;
                for a in 0..3 {
                    s[a] += k * f64::from(q[a]);
                }
            }
            if ws <= 0.0 {
                break;
            }
            let next = s.map(|v| (v / ws) as f32);
            let moved = dist2(&next, &x);
            x = next;
            if moved < 1e-8 {
                break;
            }
        }
        let d = density(&x);
        if best.is_none_or(|b| d > b.density) {
            best = Some(Mode { at: x, density: d });
        }
    }
    best
}

/// `p` moved `by` metres further along its view ray from the camera.
pub fn push_back(p: [f32; 3], by: f32) -> [f32; 3] {
    let n = dist2(&p, &[0.0; 3]).sqrt();
    if n <= 0.0 {
        return p;
    }
    p.map(|x| x + by * x / n)
}

#[cfg(test)]
mod tests {
    use super::*;
    use rand::{Rng, SeedableRng};
    use rand_chacha::ChaCha8Rng;

    #[test]
    fn mean_shift_finds_the_mode_of_the_heavier_cluster() {
        let mut rng = ChaCha8Rng::seed_from_u64(7);
        let a = [0.3f32, -0.2, 2.5];
        let b = [-0.4f32, 0.1, 2.2];
        let mut pts = Vec::new();
        let mut w = Vec::new();
        let mut jitter = |c: [f32; 3], s: f32| c.map(|x| x + rng.random_range(-s..s));
        // A: 300 points within 2 cm; B: 200 points, lighter, within 2 cm; 100 points of noise.
        for _ in 0..300 {
            pts.push(jitter(a, 0.02));
            w.push(1.0);
        }
        for _ in 0..200 {
            pts.push(jitter(b, 0.02));
            w.push(0.8);
        }
        for _ in 0..100 {
            pts.push(jitter([0.0, 0.0, 2.4], 0.5));
            w.push(1.0);
        }
        let m = densest_mode(&pts, &w, &MeanShiftParams::default()).unwrap();
        assert!(dist2(&m.at, &a).sqrt() < 0.01, "{:?}", m.at);
        // Weighting B up makes it the densest.
        for wi in &mut w[300..500] {
            *wi = 3.0;
        }
        let m = densest_mode(&pts, &w, &MeanShiftParams::default()).unwrap();
        assert!(dist2(&m.at, &b).sqrt() < 0.01, "{:?}", m.at);
        assert!(densest_mode(&pts, &vec![0.0; pts.len()], &MeanShiftParams::default()).is_none());
        assert!(densest_mode(&[], &[], &MeanShiftParams::default()).is_none());
    }

    #[test]
    fn push_back_moves_along_the_ray() {
        let p = push_back([0.0, 3.0, 4.0], 0.5);
        assert!((p[1] - 3.3).abs() < 1e-6 && (p[2] - 4.4).abs() < 1e-6);
    }
}
