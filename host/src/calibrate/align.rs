//! Rigid alignment of corresponding 3-D points: the least-squares rotation and translation
//! (Kabsch / Umeyama without scale) and a robust fit around it (RANSAC on minimal samples of
//! three correspondences, then iterated least-squares refits on the inliers).
//!
//! Depth units measure in metres, so there is no scale to estimate; leaving it out also keeps
//! a biased depth scale on one unit from being absorbed silently into the pose.

use nalgebra::{Isometry3, Matrix3, Point3, Rotation3, Translation3, UnitQuaternion, Vector3};
use rand::{Rng, SeedableRng};

/// The rigid transform `T` minimising `sum |dst_i - T * src_i|^2`, or `None` when the points
/// do not fix one (fewer than three, or all on a line).
///
/// Umeyama's construction: centre both sets, take the SVD of the cross-covariance
/// `H = sum (dst_i - dst_mean)(src_i - src_mean)^T = U S V^T`, and `R = U diag(1, 1, d) V^T`
/// with `d = det(U V^T)`, which keeps `R` a rotation (no reflection) when the best orthogonal
/// matrix would be one.
pub fn rigid_fit(src: &[Point3<f64>], dst: &[Point3<f64>]) -> Option<Isometry3<f64>> {
    if src.len() != dst.len() || src.len() < 3 {
        return None;
    }
    let n = src.len() as f64;
    let cs = src.iter().fold(Vector3::zeros(), |a, p| a + p.coords) / n;
    let cd = dst.iter().fold(Vector3::zeros(), |a, p| a + p.coords) / n;
    let mut h = Matrix3::zeros();
    for (s, d) in src.iter().zip(dst) {
        h += (d.coords - cd) * (s.coords - cs).transpose();
    }
    if !h.iter().all(|x| x.is_finite()) {
        return None;
    }
    let svd = h.svd(true, true);
    let (u, v_t) = (svd.u?, svd.v_t?);
    let mut sv: Vec<f64> = svd.singular_values.iter().copied().collect();
    sv.sort_by(|a, b| b.total_cmp(a));
    // Collinear points leave the rotation about their line free: two singular values ~0.
    if sv[1] <= 1e-9 * sv[0].max(1e-300) || sv[0] <= 0.0 {
        return None;
    }
    let d = (u * v_t).determinant().signum();
    let r = u * Matrix3::from_diagonal(&Vector3::new(1.0, 1.0, d)) * v_t;
    let rot = UnitQuaternion::from_rotation_matrix(&Rotation3::from_matrix_unchecked(r));
    let t = cd - rot * cs;
    Some(Isometry3::from_parts(Translation3::from(t), rot))
}

/// Tuning of [`robust_fit`].
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct RobustConfig {
    /// A correspondence is an inlier when `|dst - T * src|` is below this, metres.
    pub inlier_threshold_m: f64,
    /// Most RANSAC hypotheses (fewer when the inlier share found so far makes more pointless).
    pub max_iterations: usize,
    /// RANSAC stops once it is this sure to have drawn one all-inlier sample.
    pub confidence: f64,
    /// Least-squares refits on the inliers after RANSAC (stops early once the set is stable).
    pub refits: usize,
    /// Seed of the sampler: the same input gives the same answer.
    pub seed: u64,
}

impl Default for RobustConfig {
    fn default() -> Self {
        RobustConfig {
            inlier_threshold_m: 0.15,
            max_iterations: 2000,
            confidence: 0.9999,
            refits: 10,
            seed: 0x0ca1_1b7a_7e00_0001,
        }
    }
}

/// What [`robust_fit`] found.
#[derive(Debug, Clone, PartialEq)]
pub struct RobustFit {
    /// `dst ≈ transform * src`.
    pub transform: Isometry3<f64>,
    /// Which correspondences are inliers of the final transform.
    pub inliers: Vec<bool>,
    /// How many.
    pub inlier_count: usize,
    /// Root mean square of the inliers' residual distances, metres.
    pub rms_m: f64,
}

/// Residual distance of one correspondence.
fn residual(t: &Isometry3<f64>, s: &Point3<f64>, d: &Point3<f64>) -> f64 {
    (d - t * s).norm()
}

/// Robust rigid fit of `dst ≈ T * src` when some correspondences are wrong (joints swapped
/// left for right, a person mistaken for another, a bad depth reading).
///
/// RANSAC: `T` from three random correspondences whose points span a triangle of at least
/// 10 cm sides, scored by the number of correspondences within `inlier_threshold_m`; then the
/// least-squares fit on those inliers, recomputing the inliers and refitting until they stop
/// changing. `None` when no hypothesis has at least three inliers.
pub fn robust_fit(
    src: &[Point3<f64>],
    dst: &[Point3<f64>],
    cfg: &RobustConfig,
) -> Option<RobustFit> {
    let n = src.len();
    if n != dst.len() || n < 3 {
        return None;
    }
    let thr = cfg.inlier_threshold_m;
    let count = |t: &Isometry3<f64>| {
        src.iter()
            .zip(dst)
            .filter(|(s, d)| residual(t, s, d) < thr)
            .count()
    };
    let mut rng = rand::rngs::StdRng::seed_from_u64(cfg.seed);
    let mut best: Option<(usize, Isometry3<f64>)> = None;
    let mut needed = cfg.max_iterations;
    let mut it = 0;
    while it < needed.min(cfg.max_iterations) {
        it += 1;
        let idx = [
            rng.random_range(0..n),
            rng.random_range(0..n),
            rng.random_range(0..n),
        ];
        let (s3, d3) = (idx.map(|i| src[i]), idx.map(|i| dst[i]));
        // Near-degenerate samples give wild rotations; a good pair of units has plenty of
        // well-spread ones.
        let spread = |p: &[Point3<f64>; 3]| {
            (p[0] - p[1])
                .norm()
                .min((p[1] - p[2]).norm())
                .min((p[0] - p[2]).norm())
        };
        if spread(&s3) < 0.1 || spread(&d3) < 0.1 {
            continue;
        }
        let Some(t) = rigid_fit(&s3, &d3) else {
            continue;
        };
        let c = count(&t);
        if best.as_ref().is_none_or(|(b, _)| c > *b) {
            best = Some((c, t));
            // Iterations for `confidence` of one all-inlier sample at this inlier share.
            let w = c as f64 / n as f64;
            let p_good = w * w * w;
            if p_good >= 1.0 {
                needed = 0;
            } else if p_good > 0.0 {
                let k = (1.0 - cfg.confidence).ln() / (1.0 - p_good).ln();
                needed = if k.is_finite() {
                    (k.ceil() as usize).max(20)
                } else {
                    cfg.max_iterations
                };
            }
        }
    }
    let (c, mut t) = best?;
    if c < 3 {
        return None;
    }
    let mut inliers: Vec<bool> = src
        .iter()
        .zip(dst)
        .map(|(s, d)| residual(&t, s, d) < thr)
        .collect();
    for _ in 0..cfg.refits {
        let (s, d): (Vec<Point3<f64>>, Vec<Point3<f64>>) = src
            .iter()
            .zip(dst)
            .zip(&inliers)
            .filter(|(_, &ok)| ok)
            .map(|((s, d), _)| (*s, *d))
            .unzip();
        let Some(refit) = rigid_fit(&s, &d) else {
            break;
        };
        let next: Vec<bool> = src
            .iter()
            .zip(dst)
            .map(|(s, d)| residual(&refit, s, d) < thr)
            .collect();
        t = refit;
        if next == inliers || next.iter().filter(|x| **x).count() < 3 {
            break;
        }
        inliers = next;
    }
    let (mut sum2, mut k) = (0.0, 0usize);
    for ((s, d), ok) in src.iter().zip(dst).zip(&inliers) {
        if *ok {
            sum2 += residual(&t, s, d).powi(2);
            k += 1;
        }
    }
    Some(RobustFit {
        transform: t,
        inlier_count: k,
        rms_m: if k > 0 { (sum2 / k as f64).sqrt() } else { 0.0 },
        inliers,
    })
}

/// Standard errors of a rigid fit `dst ≈ T * src` from its inliers: (rotation, degrees;
/// translation, metres), one sigma, assuming independent isotropic noise whose variance is
/// estimated from the residuals.
///
/// The fit is linearised about the inliers' centroid `c` in `dst`, where rotation and
/// translation errors are uncorrelated: rotation information `sum |q|^2 I - q q^T` over the
/// centred points `q`, translation information `N I`. The translation of `T` (where `src`'s
/// origin, the camera centre, lands) is `c` plus a lever arm `t - c` that turns rotation
/// error into position error: with the person 2-3 m below a ceiling camera, a tenth of a
/// degree is 4-5 mm at the camera.
pub fn fit_uncertainty(
    src: &[Point3<f64>],
    dst: &[Point3<f64>],
    fit: &RobustFit,
) -> Option<(f64, f64)> {
    let q: Vec<Vector3<f64>> = src
        .iter()
        .zip(dst)
        .zip(&fit.inliers)
        .filter(|(_, ok)| **ok)
        .map(|((s, _), _)| (fit.transform * s).coords)
        .collect();
    let n = q.len();
    if n < 4 {
        return None;
    }
    let c = q.iter().fold(Vector3::zeros(), |a, v| a + v) / n as f64;
    let mut info = Matrix3::zeros();
    for v in &q {
        let d = v - c;
        info += Matrix3::identity() * d.norm_squared() - d * d.transpose();
    }
    // Per-axis variance: the squared residual distances spread over 3 axes, less the 6
    // parameters fitted.
    let var = fit.rms_m.powi(2) * n as f64 / (3 * n - 6) as f64;
    let cov_rot = info.try_inverse()? * var;
    let lever = fit.transform.translation.vector - c;
    let skew = lever.cross_matrix();
    let cov_t = Matrix3::identity() * (var / n as f64) + skew * cov_rot * skew.transpose();
    let rot = cov_rot.trace().max(0.0).sqrt().to_degrees();
    let t = cov_t.trace().max(0.0).sqrt();
    (rot.is_finite() && t.is_finite()).then_some((rot, t))
}

/// Rotation angle between two transforms, degrees, and the distance between their
/// translations, metres (for reports and tests).
pub fn pose_difference(a: &Isometry3<f64>, b: &Isometry3<f64>) -> (f64, f64) {
    let angle = a.rotation.angle_to(&b.rotation).to_degrees();
    let dist = (a.translation.vector - b.translation.vector).norm();
    (angle, dist)
}

#[cfg(test)]
mod tests {
    use super::*;
    use rand::rngs::StdRng;

    fn random_transform(rng: &mut StdRng) -> Isometry3<f64> {
        let axis = Vector3::new(
            rng.random_range(-1.0..1.0),
            rng.random_range(-1.0..1.0),
            rng.random_range(-1.0..1.0),
        );
        let angle = rng.random_range(-3.0..3.0);
        let rot = UnitQuaternion::from_scaled_axis(axis.normalize() * angle);
        let t = Vector3::new(
            rng.random_range(-5.0..5.0),
            rng.random_range(-5.0..5.0),
            rng.random_range(-5.0..5.0),
        );
        Isometry3::from_parts(Translation3::from(t), rot)
    }

    /// A person-sized cloud: 2 m x 2 m x 1.7 m.
    fn cloud(rng: &mut StdRng, n: usize) -> Vec<Point3<f64>> {
        (0..n)
            .map(|_| {
                Point3::new(
                    rng.random_range(-1.0..1.0),
                    rng.random_range(-1.0..1.0),
                    rng.random_range(0.0..1.7),
                )
            })
            .collect()
    }

    fn gauss(rng: &mut StdRng) -> f64 {
        // Box-Muller; the tests need no more than this.
        let u1: f64 = rng.random_range(1e-12..1.0);
        let u2: f64 = rng.random_range(0.0..1.0);
        (-2.0 * u1.ln()).sqrt() * (std::f64::consts::TAU * u2).cos()
    }

    #[test]
    fn recovers_a_random_transform_exactly_without_noise() {
        let mut rng = StdRng::seed_from_u64(7);
        for _ in 0..50 {
            let truth = random_transform(&mut rng);
            let src = cloud(&mut rng, 20);
            let dst: Vec<_> = src.iter().map(|p| truth * p).collect();
            let t = rigid_fit(&src, &dst).unwrap();
            let (deg, m) = pose_difference(&t, &truth);
            assert!(deg < 1e-7 && m < 1e-9, "{deg} deg, {m} m");
        }
    }

    #[test]
    fn recovers_it_within_tolerance_with_noise() {
        let mut rng = StdRng::seed_from_u64(8);
        for _ in 0..20 {
            let truth = random_transform(&mut rng);
            let src = cloud(&mut rng, 2000);
            // 3 cm per axis, the simulator's joint noise.
            let dst: Vec<_> = src
                .iter()
                .map(|p| {
                    truth * p
                        + Vector3::new(gauss(&mut rng), gauss(&mut rng), gauss(&mut rng)) * 0.03
                })
                .collect();
            let t = rigid_fit(&src, &dst).unwrap();
            let (deg, m) = pose_difference(&t, &truth);
            assert!(deg < 0.2 && m < 0.01, "{deg} deg, {m} m");
        }
    }

    #[test]
    fn the_stated_uncertainty_matches_the_scatter_of_repeated_fits() {
        let mut rng = StdRng::seed_from_u64(10);
        let truth = random_transform(&mut rng);
        let (mut rot2, mut t2, mut stated) = (0.0, 0.0, (0.0, 0.0));
        let runs = 200;
        for _ in 0..runs {
            let src = cloud(&mut rng, 300);
            let dst: Vec<_> = src
                .iter()
                .map(|p| {
                    truth * p
                        + Vector3::new(gauss(&mut rng), gauss(&mut rng), gauss(&mut rng)) * 0.04
                })
                .collect();
            let fit = robust_fit(&src, &dst, &RobustConfig::default()).unwrap();
            let (deg, m) = pose_difference(&fit.transform, &truth);
            rot2 += deg * deg;
            t2 += m * m;
            let (sr, st) = fit_uncertainty(&src, &dst, &fit).unwrap();
            stated.0 += sr / f64::from(runs);
            stated.1 += st / f64::from(runs);
        }
        let (rot, t) = (
            (rot2 / f64::from(runs)).sqrt(),
            (t2 / f64::from(runs)).sqrt(),
        );
        assert!((rot / stated.0 - 1.0).abs() < 0.2, "{rot} vs {}", stated.0);
        assert!((t / stated.1 - 1.0).abs() < 0.2, "{t} vs {}", stated.1);
    }

    #[test]
    fn the_robust_fit_ignores_30_percent_gross_outliers() {
        let mut rng = StdRng::seed_from_u64(9);
        for _ in 0..10 {
            let truth = random_transform(&mut rng);
            let src = cloud(&mut rng, 1000);
            let mut outliers = 0;
            let dst: Vec<_> = src
                .iter()
                .map(|p| {
                    if rng.random_range(0.0..1.0) < 0.3 {
                        outliers += 1;
                        // Anywhere within a few metres: not a noisy point, a wrong one.
                        truth * p
                            + Vector3::new(
                                rng.random_range(-2.0..2.0),
                                rng.random_range(-2.0..2.0),
                                rng.random_range(-2.0..2.0),
                            )
                    } else {
                        truth * p
                            + Vector3::new(gauss(&mut rng), gauss(&mut rng), gauss(&mut rng)) * 0.03
                    }
                })
                .collect();
            assert!(outliers > 200);
            // The plain least-squares fit is pulled off by them ...
            let plain = rigid_fit(&src, &dst).unwrap();
            let (deg0, m0) = pose_difference(&plain, &truth);
            // ... the robust one is not.
            let r = robust_fit(&src, &dst, &RobustConfig::default()).unwrap();
            let (deg, m) = pose_difference(&r.transform, &truth);
            assert!(deg < 0.5 && m < 0.01, "{deg} deg, {m} m");
            assert!(deg < deg0 || m < m0, "robust {deg}/{m}, plain {deg0}/{m0}");
            // Inliers: nearly all of the good 70 % (a 3-sigma gate of 3-D noise keeps ~97 %),
            // and few of the outliers fall inside the 15 cm gate by chance.
            let good = src.len() - outliers;
            assert!(
                r.inlier_count as f64 > 0.9 * good as f64,
                "{}",
                r.inlier_count
            );
            assert!(r.inlier_count < good + 20, "{}", r.inlier_count);
            assert!(r.rms_m < 0.07, "{}", r.rms_m);
        }
    }

    #[test]
    fn degenerate_input_gives_none() {
        let p = [
            Point3::new(0.0, 0.0, 0.0),
            Point3::new(1.0, 0.0, 0.0),
            Point3::new(2.0, 0.0, 0.0),
        ];
        assert!(rigid_fit(&p, &p).is_none());
        assert!(rigid_fit(&p[..2], &p[..2]).is_none());
        assert!(rigid_fit(&p, &p[..2]).is_none());
        assert!(robust_fit(&p, &p, &RobustConfig::default()).is_none());
        let nan = [Point3::new(f64::NAN, 0.0, 0.0); 3];
        assert!(rigid_fit(&nan, &nan).is_none());
    }
}
