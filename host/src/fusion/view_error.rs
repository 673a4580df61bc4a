//! What one unit's joints are worth: the error model of a view, by joint, by what the model
//! judged visible and by how far off the unit's optical axis the person is.
//!
//! A ceiling unit's pose model is far better under the unit than at the side of its view: it
//! learnt people seen from above, and a person 25 degrees off the axis is seen half from the
//! side (in the ward suite the root-mean-square joint error of a person 25 degrees or more off
//! the axis is about twice that of one within 10 degrees). Fusion weighs each view's joints by
//! this model, so the unit that sees a person from straight above counts for most.
//!
//! The defaults are measured, not assumed: `tools ward-eval --seed 1001 --per-family 4
//! --fit-view-errors FILE` runs scenarios the suite's figures do not use (seeds 1001 on) and
//! fits this model to every unit's joints against the truth (`tools::ward_eval::views::fit`).

use serde::{Deserialize, Serialize};

use protocol::JOINT_COUNT;

/// Off-axis angles at which the model's factor is given, degrees.
pub const OFF_AXIS_KNOTS_DEG: [f64; 8] = [0.0, 5.0, 10.0, 15.0, 20.0, 25.0, 30.0, 35.0];

/// The error model of a view.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct ViewErrorModel {
    /// Per joint (ITOP order), the standard deviation of a visible joint of a person near the
    /// optical axis, per axis, m.
    pub sigma_m: [f64; JOINT_COUNT],
    /// A joint the model judged occluded has this many times the deviation.
    pub occluded_factor: f64,
    /// The deviation grows by this factor with the person's angle off the unit's optical axis,
    /// at [`OFF_AXIS_KNOTS_DEG`] (linear between them, the last one beyond).
    pub off_axis_factor: [f64; OFF_AXIS_KNOTS_DEG.len()],
}

impl ViewErrorModel {
    /// The standard deviation of joint `j` (per axis, m) of a person `off_axis_deg` degrees
    /// off the unit's optical axis.
    pub fn sigma(&self, j: usize, visible: bool, off_axis_deg: f64) -> f64 {
        let base = self.sigma_m.get(j).copied().unwrap_or(0.2);
        let occ = if visible { 1.0 } else { self.occluded_factor };
        base * occ * self.off_axis(off_axis_deg)
    }

    /// The factor at `deg` degrees off the axis.
    pub fn off_axis(&self, deg: f64) -> f64 {
        let k = &OFF_AXIS_KNOTS_DEG;
        let f = &self.off_axis_factor;
        if !deg.is_finite() || deg >= k[k.len() - 1] {
            return f[f.len() - 1];
        }
        if deg <= k[0] {
            return f[0];
        }
        let i = k.iter().rposition(|&x| x <= deg).unwrap_or(0);
        let w = (deg - k[i]) / (k[i + 1] - k[i]);
        f[i] * (1.0 - w) + f[i + 1] * w
    }
}

impl Default for ViewErrorModel {
    /// As measured by the command in the module's documentation (36 scenarios, 118,215 unit
    /// joints; to the millimetre and the hundredth).
    fn default() -> Self {
        ViewErrorModel {
            sigma_m: [
                0.091, 0.087, 0.089, 0.093, 0.132, 0.123, 0.199, 0.176, 0.060, 0.060, 0.056, 0.100,
                0.094, 0.176, 0.168,
            ],
            occluded_factor: 1.00,
            off_axis_factor: [1.00, 1.00, 1.29, 1.29, 1.56, 2.03, 2.03, 2.03],
        }
    }
}

/// The angle of camera-frame point `(x, y, z)` off the optical axis (+z), degrees.
pub fn off_axis_deg(x: f64, y: f64, z: f64) -> f64 {
    x.hypot(y).atan2(z).to_degrees()
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_factor_runs_through_its_knots_and_holds_beyond_them() {
        let m = ViewErrorModel {
            sigma_m: [0.1; JOINT_COUNT],
            occluded_factor: 2.0,
            off_axis_factor: [1.0, 1.0, 1.0, 2.0, 3.0, 4.0, 5.0, 6.0],
        };
        assert_eq!(m.off_axis(-3.0), 1.0);
        assert_eq!(m.off_axis(15.0), 2.0);
        assert!((m.off_axis(17.5) - 2.5).abs() < 1e-12);
        assert_eq!(m.off_axis(80.0), 6.0);
        assert_eq!(m.off_axis(f64::NAN), 6.0);
        assert!((m.sigma(3, false, 20.0) - 0.6).abs() < 1e-12);
        assert!((off_axis_deg(1.0, 0.0, 1.0) - 45.0).abs() < 1e-9);
    }
}
