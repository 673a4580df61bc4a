//! Shift (disparity) codes to millimetres: the 2048-entry table built from a device's own
//! fixed parameters and constant shift, its inverse for the simulator, and the depth camera's
//! intrinsics derived from the same constants.
//!
//! For a shift code `s` (all lengths in cm, the unit the firmware's floats use):
//!
//! ```text
//! cs    = ParamCoeff * ConstShift / PSF          (integer division)
//! x     = (s - cs) / ParamCoeff - 0.375
//! m     = x * ZPPS * PSF
//! depth = ShiftScale * (m * ZPD / (LDDIS - m) + ZPD)      (mm, ShiftScale 10)
//! ```
//!
//! with ParamCoeff 4, ZPD the reference distance truncated to an integer, ZPPS the reference
//! pixel size, LDDIS the emitter-to-depth-CMOS distance and PSF the pixel-size factor (2 when
//! depth runs at 60 fps, else 1). Codes 0 and 2047 and every value outside (0, 10000) mm map to
//! 0 (no reading); values are truncated to whole millimetres.

use super::params::FixedParams;
use super::unpack::NO_SHIFT;

/// Entries in the table (shift codes 0..=2047).
pub const SHIFT_CODES: usize = 2048;
/// The largest depth the 1 mm table holds; anything from here on reads 0.
pub const MAX_DEPTH_MM: u16 = 10_000;
/// `ParamCoeff` of the formula.
pub const PARAM_COEFF: i32 = 4;
/// `ShiftScale` of the formula (cm to mm).
pub const SHIFT_SCALE: f64 = 10.0;

/// The device constants the table is built from.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct DepthConstants {
    /// ZPD, reference-plane distance, cm (used truncated to an integer).
    pub zero_plane_distance: f32,
    /// ZPPS, size of an SXGA pixel at the reference plane, cm.
    pub zero_plane_pixel_size: f32,
    /// LDDIS, emitter-to-depth-CMOS distance, cm.
    pub emitter_dcmos_distance: f32,
    /// Constant shift (ALGORITHM_PARAMS DEPTH_INFO).
    pub const_shift: u16,
    /// Pixel-size factor: 1, or 2 at 60 fps depth.
    pub pixel_size_factor: u8,
}

impl DepthConstants {
    /// The constants of a device from its fixed parameters and constant shift, at PSF 1.
    pub fn from_device(fixed: &FixedParams, const_shift: u16) -> Self {
        Self {
            zero_plane_distance: fixed.reference_distance(),
            zero_plane_pixel_size: fixed.reference_pixel_size(),
            emitter_dcmos_distance: fixed.dcmos_emitter_distance(),
            const_shift,
            pixel_size_factor: 1,
        }
    }

    /// The same constants with another pixel-size factor.
    pub fn with_pixel_size_factor(self, psf: u8) -> Self {
        Self {
            pixel_size_factor: psf.max(1),
            ..self
        }
    }

    /// Whether the constants can form a table: positive, finite geometry, and a reference
    /// distance that fits the firmware's u16.
    pub fn is_plausible(&self) -> bool {
        let f = [
            self.zero_plane_distance,
            self.zero_plane_pixel_size,
            self.emitter_dcmos_distance,
        ];
        f.iter().all(|v| v.is_finite() && *v > 0.0) && self.zero_plane_distance < 65_536.0
    }

    /// ZPD as the firmware's host uses it: truncated to a u16.
    pub fn zpd(&self) -> f64 {
        f64::from(self.zero_plane_distance as u16)
    }

    /// Focal length in pixels of a depth image `width` pixels wide:
    /// `ZPD / (2 ZPPS)` at 640 columns, scaled with the width.
    pub fn focal_length_px(&self, width: usize) -> f64 {
        let f_vga = self.zpd() / (2.0 * f64::from(self.zero_plane_pixel_size));
        f_vga * width as f64 / 640.0
    }

    /// Continuous depth (mm) of a continuous shift value, before truncation and cut-offs.
    pub fn depth_mm_of(&self, shift: f64) -> f64 {
        let psf = i32::from(self.pixel_size_factor.max(1));
        let cs = f64::from(PARAM_COEFF * i32::from(self.const_shift) / psf);
        let x = (shift - cs) / f64::from(PARAM_COEFF) - 0.375;
        let m = x * f64::from(self.zero_plane_pixel_size) * f64::from(psf);
        let zpd = self.zpd();
        SHIFT_SCALE * (m * zpd / (f64::from(self.emitter_dcmos_distance) - m) + zpd)
    }
}

/// The shift-to-depth table of one device and mode.
#[derive(Debug, Clone, PartialEq)]
pub struct ShiftTable {
    constants: DepthConstants,
    mm: Vec<u16>,
    /// First and last codes with a reading (the valid codes form one increasing run).
    valid: Option<(u16, u16)>,
}

impl ShiftTable {
    /// Builds the table for `constants`. Implausible constants give a table of zeros (every
    /// pixel reads "no depth"), never a panic.
    pub fn new(constants: DepthConstants) -> Self {
        let mut mm = vec![0u16; SHIFT_CODES];
        if constants.is_plausible() {
            for (s, e) in mm.iter_mut().enumerate().take(SHIFT_CODES - 1).skip(1) {
                let d = constants.depth_mm_of(s as f64);
                if d > 0.0 && d < f64::from(MAX_DEPTH_MM) {
                    *e = d as u16;
                }
            }
        }
        let first = mm.iter().position(|&d| d > 0);
        let last = mm.iter().rposition(|&d| d > 0);
        let valid = first.zip(last).map(|(a, b)| (a as u16, b as u16));
        Self {
            constants,
            mm,
            valid,
        }
    }

    /// The constants.
    pub fn constants(&self) -> DepthConstants {
        self.constants
    }

    /// The whole table, indexed by shift code.
    pub fn as_slice(&self) -> &[u16] {
        &self.mm
    }

    /// Depth in mm of a shift code; 0 for no reading and for codes past the table.
    pub fn mm(&self, shift: u16) -> u16 {
        self.mm.get(usize::from(shift)).copied().unwrap_or(0)
    }

    /// The first and last shift codes with a reading.
    pub fn valid_codes(&self) -> Option<(u16, u16)> {
        self.valid
    }

    /// Converts a frame of shift codes to millimetres.
    pub fn convert(&self, shifts: &[u16], out: &mut Vec<u16>) {
        out.clear();
        out.extend(shifts.iter().map(|&s| self.mm(s)));
    }

    /// The shift code whose table depth is nearest to `mm` (the inverse the device's depth
    /// passes through); [`NO_SHIFT`] for 0 and for depths outside the table's range by more
    /// than half a step.
    pub fn shift_for_mm(&self, mm: f64) -> u16 {
        let Some((lo, hi)) = self.valid else {
            return NO_SHIFT;
        };
        if !(mm.is_finite() && mm > 0.0) {
            return NO_SHIFT;
        }
        let table = &self.mm[usize::from(lo)..=usize::from(hi)];
        // Valid depths increase with the code: binary search for the first one >= mm.
        let i = table.partition_point(|&d| f64::from(d) < mm);
        let best = if i == 0 {
            0
        } else if i == table.len() {
            table.len() - 1
        } else if f64::from(table[i]) - mm < mm - f64::from(table[i - 1]) {
            i
        } else {
            i - 1
        };
        // Outside the range by more than half the neighbouring step: no reading.
        let d = f64::from(table[best]);
        let step = if best + 1 < table.len() {
            f64::from(table[best + 1]) - d
        } else if best > 0 {
            d - f64::from(table[best - 1])
        } else {
            1.0
        };
        if (d - mm).abs() > step.max(1.0) {
            return NO_SHIFT;
        }
        lo + best as u16
    }

    /// Distance from the table depth of the code nearest `mm` to its neighbours: the
    /// quantisation step at that depth, mm.
    pub fn step_at_mm(&self, mm: f64) -> f64 {
        let s = self.shift_for_mm(mm);
        if s == NO_SHIFT {
            return f64::INFINITY;
        }
        let d = f64::from(self.mm(s));
        let up = f64::from(self.mm(s + 1));
        let down = f64::from(self.mm(s.saturating_sub(1)));
        let mut step: f64 = 0.0;
        if up > d {
            step = step.max(up - d);
        }
        if down > 0.0 && down < d {
            step = step.max(d - down);
        }
        step
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn typical() -> DepthConstants {
        DepthConstants::from_device(&FixedParams::typical(1), 200)
    }

    #[test]
    fn table_against_the_notes() {
        let t = ShiftTable::new(typical());
        assert_eq!(t.mm(0), 0);
        assert_eq!(t.mm(2047), 0);
        assert_eq!(t.mm(5000), 0);
        // Shift 1 is about 0.3 m, about 744 is 1 m, 1052 the last code under 10 m.
        assert!((300..330).contains(&t.mm(1)), "{}", t.mm(1));
        assert_eq!(t.valid_codes(), Some((1, 1052)));
        assert!(
            t.mm(744) <= 1000 && t.mm(745) >= 1000,
            "{} {}",
            t.mm(744),
            t.mm(745)
        );
        // Hand-evaluated: s = 744: x = (744 - 800)/4 - 0.375 = -14.375, m = -1.51225,
        // depth = 10 (m 120 / (7.5 - m) + 120) = 998.63..., truncated to 998.
        assert_eq!(t.mm(744), 998);
        // The step grows as Z^2: about 2.9 mm at 1 m, 47 mm at 4 m.
        assert!((2.0..=4.0).contains(&t.step_at_mm(1000.0)));
        assert!((40.0..=55.0).contains(&t.step_at_mm(4000.0)));
        // f = ZPD / (2 ZPPS) = 570.342 at VGA.
        assert!((typical().focal_length_px(640) - 570.342).abs() < 1e-3);
        assert!((typical().focal_length_px(320) - 285.171).abs() < 1e-3);
    }

    #[test]
    fn inverse_is_nearest_code() {
        let t = ShiftTable::new(typical());
        // Near range steps are below a millimetre, so several codes share a depth there; the
        // inverse then gives one of them.
        for s in 1..=1052u16 {
            let back = t.shift_for_mm(f64::from(t.mm(s)));
            assert_eq!(t.mm(back), t.mm(s), "code {s}");
            if t.mm(s - 1) != t.mm(s) && t.mm(s + 1) != t.mm(s) {
                assert_eq!(back, s);
            }
        }
        assert_eq!(t.shift_for_mm(0.0), NO_SHIFT);
        assert_eq!(t.shift_for_mm(f64::NAN), NO_SHIFT);
        assert_eq!(t.shift_for_mm(12_000.0), NO_SHIFT);
        assert_eq!(t.shift_for_mm(100.0), NO_SHIFT);
        let s = t.shift_for_mm(2345.0);
        assert!((f64::from(t.mm(s)) - 2345.0).abs() <= t.step_at_mm(2345.0) / 2.0 + 1.0);
    }

    #[test]
    fn pixel_size_factor_and_bad_constants() {
        let t2 = ShiftTable::new(typical().with_pixel_size_factor(2));
        // cs = 4 * 200 / 2 = 400; x = (s - 400)/4 - 0.375; m = 2 x ZPPS. At s = 400 + 1.5:
        // m = 0 and depth = ZPD = 1200 mm.
        let d = typical().with_pixel_size_factor(2).depth_mm_of(401.5);
        assert!((d - 1200.0).abs() < 1e-9);
        assert!(t2.mm(401) < 1200 && t2.mm(402) > 1200);
        let bad = DepthConstants {
            zero_plane_pixel_size: f32::NAN,
            ..typical()
        };
        let t = ShiftTable::new(bad);
        assert!(t.as_slice().iter().all(|&d| d == 0));
        assert_eq!(t.shift_for_mm(1000.0), NO_SHIFT);
    }
}
