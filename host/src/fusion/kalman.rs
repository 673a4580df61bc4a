//! The per-joint filter: a constant-velocity Kalman filter on one 3-D point, with white-noise
//! acceleration. Measurement noise is isotropic, so the three axes share one 2×2 covariance,
//! which is what makes a 15-joint update cost a few hundred flops.

/// One joint: position and velocity in world metres and metres per second.
#[derive(Debug, Clone, Copy, PartialEq, serde::Serialize, serde::Deserialize)]
pub struct JointFilter {
    /// Position, world metres.
    pub pos: [f64; 3],
    /// Velocity, metres per second.
    pub vel: [f64; 3],
    /// Covariance of (position, velocity) per axis: `[p_pp, p_pv, p_vv]`.
    p: [f64; 3],
}

impl JointFilter {
    /// A filter at `pos` with position variance `var` (m²), at rest with velocity standard
    /// deviation `sigma_v` (m/s).
    pub fn new(pos: [f64; 3], var: f64, sigma_v: f64) -> Self {
        JointFilter {
            pos,
            vel: [0.0; 3],
            p: [var, 0.0, sigma_v * sigma_v],
        }
    }

    /// Position variance per axis, m².
    pub fn pos_var(&self) -> f64 {
        self.p[0]
    }

    /// What the position variance would be after predicting `dt` seconds with acceleration
    /// spectral density `q` (m²/s³), without changing the filter.
    pub fn predicted_var(&self, dt: f64, q: f64) -> f64 {
        let [pp, pv, vv] = self.p;
        pp + 2.0 * dt * pv + dt * dt * vv + q * dt * dt * dt / 3.0
    }

    /// Advances the state by `dt` seconds (`dt <= 0` does nothing).
    pub fn predict(&mut self, dt: f64, q: f64) {
        if dt <= 0.0 || !dt.is_finite() {
            return;
        }
        for a in 0..3 {
            self.pos[a] += self.vel[a] * dt;
        }
        let [pp, pv, vv] = self.p;
        self.p = [
            pp + 2.0 * dt * pv + dt * dt * vv + q * dt * dt * dt / 3.0,
            pv + dt * vv + q * dt * dt / 2.0,
            vv + q * dt,
        ];
    }

    /// Fuses a position measurement `z` with variance `r` (m² per axis).
    pub fn update(&mut self, z: [f64; 3], r: f64) {
        let [pp, pv, vv] = self.p;
        let s = pp + r;
        if !(s > 0.0 && s.is_finite()) || z.iter().any(|x| !x.is_finite()) {
            return;
        }
        let (k0, k1) = (pp / s, pv / s);
        for ((p, v), za) in self.pos.iter_mut().zip(&mut self.vel).zip(z) {
            let y = za - *p;
            *p += k0 * y;
            *v += k1 * y;
        }
        self.p = [(1.0 - k0) * pp, (1.0 - k0) * pv, vv - k1 * pv];
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn converges_on_a_constant_velocity_target() {
        let mut f = JointFilter::new([0.0; 3], 0.01, 1.0);
        let mut s = 7u64;
        for i in 1..=300 {
            let t = f64::from(i) / 30.0;
            f.predict(1.0 / 30.0, 0.02);
            s = s
                .wrapping_mul(6364136223846793005)
                .wrapping_add(1442695040888963407);
            let noise = ((s >> 33) as f64 / (1u64 << 31) as f64 - 0.5) * 0.04;
            f.update([1.2 * t + noise, 0.0, 1.0], 0.0004);
        }
        assert!((f.vel[0] - 1.2).abs() < 0.1, "{:?}", f.vel);
        assert!((f.pos[0] - 12.0).abs() < 0.02, "{:?}", f.pos);
        assert!((f.pos[2] - 1.0).abs() < 0.01);
        assert!(f.pos_var() < 0.0004);
    }

    #[test]
    fn bad_input_leaves_the_state() {
        let mut f = JointFilter::new([1.0; 3], 0.01, 1.0);
        let before = f;
        f.update([f64::NAN, 0.0, 0.0], 0.01);
        f.update([0.0; 3], f64::INFINITY);
        f.predict(-1.0, 1.0);
        assert_eq!(f, before);
        assert!(f.predicted_var(0.1, 1.0) > f.pos_var());
    }
}
