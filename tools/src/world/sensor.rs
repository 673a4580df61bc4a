//! A structured-light sensor model of the PrimeSense PS1080 (ASUS Xtion).
//!
//! This module owns what turns a clean render into an Xtion-like depth frame
//! (`shared/notes/xtion-ps1080.md`):
//! - **Quantisation through the 11-bit shift code.** True depth is converted to the
//!   continuous shift (disparity) value, noise is added there, the shift is rounded to an
//!   integer and converted back through the same 2048-entry shift-to-depth table OpenNI
//!   builds (`depth = ShiftScale (m ZPD / (LDDIS - m) + ZPD)`, `m = ((shift - cs)/4 - 0.375)
//!   ZPPS`, entries truncated to whole millimetres, 0 at codes 0 and 2047 and outside
//!   (0, 10000) mm). The step therefore grows as `Z^2 ZPPS / (4 ZPD LDDIS)` (2.9 mm at 1 m,
//!   47 mm at 4 m) and constant noise in shift units is noise growing with `Z^2`.
//! - **Noise**: per-pixel plus spatially correlated (speckle-window sized blobs) noise in
//!   shift units, new every frame; about two quantisation steps of temporal sd, as measured on
//!   the real PrimeSense frames in `shared/data/real-primesense/`.
//! - **Projector shadow**: the projector sits `baseline` metres along the camera's X axis.
//!   Background that the projector cannot light because a nearer surface blocks it gets no
//!   reading: a band beside each depth edge, `f b (1/Z_near - 1/Z_far)` pixels wide, on the
//!   side of the foreground object that faces *away* from the projector (image left of
//!   objects for a projector at +X, the Xtion/Kinect layout).
//! - **Edges**: flying (mixed) pixels between foreground and background, and dropped pixels.
//! - **Holes**: random dropped pixels, small blob holes and surfaces seen at grazing angles.
//! - **Range**: no reading nearer than `min_range` or beyond `max_range`.
//!
//! Sensor model **rev 2** ([`SensorParams::rev2`]) adds, on top of rev 1
//! ([`SensorParams::synthetic_v2`], the default, frozen because the benchmark `synthetic-v2` was
//! made with it):
//! - **Projector pattern**: the quality of the match varies from place to place with how many
//!   bright dots the correlation window holds. A fixed lognormal field over *projector*
//!   coordinates (so it slides over a surface as its depth changes, and stays put on a static
//!   scene) scales the noise and the returned signal of each pixel: this gives the per-pixel
//!   noise its heavy tail.
//! - **Slant along the baseline**: matching runs along the baseline, so a surface slanted along it
//!   stretches the pattern inside the window and the disparity spreads: noise grows with the tangent
//!   of that slant.
//! - **Depth edges**: a correlation window that straddles a depth edge sees two disparities, so
//!   pixels within `edge_window` of an edge are noisier.
//! - **IR-dark surfaces**: the returned signal is `reflectance cos(incidence) / Z^2` (times the
//!   pattern field). A reading is lost where the signal falls below `dark_signal` times a
//!   per-frame lognormal field (spread `dark_spread`, correlated over `blob_cell`, since a
//!   correlation window fails as a whole): half are lost at `dark_signal`, holes come in patches
//!   that are stable where the signal is far below the threshold and flicker at their rims. The
//!   noise grows as `sqrt(1 + dark_noise dark_signal / signal)` on weak returns. This is black
//!   hair seen from the ceiling, dark clothes at a distance, far or grazing floors. The
//!   reflectance is per pixel ([`Sensor::apply_with_reflectance`]); [`Sensor::apply`] treats
//!   every surface as white (1.0).
//!
//! Everything random comes from one seeded ChaCha stream, so a seed gives the same bytes; the
//! pattern field comes from a fixed seed (it is the device's, not the frame's).

use rand::{Rng, RngCore, SeedableRng};
use rand_chacha::ChaCha8Rng;
use rayon::prelude::*;

use super::camera::Intrinsics;
use super::WorldError;

/// PS1080 depth-conversion constants (typical values, `xtion-ps1080.md` section 4).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Ps1080Constants {
    /// Zero-plane distance ZPD, cm.
    pub zpd: f32,
    /// Zero-plane pixel size ZPPS, cm.
    pub zpps: f32,
    /// Emitter-to-depth-CMOS distance LDDIS (the baseline), cm.
    pub lddis: f32,
    /// Constant shift from the device.
    pub const_shift: i32,
    /// Parameter coefficient.
    pub param_coeff: i32,
    /// Shift scale (cm to mm).
    pub shift_scale: f32,
    /// Pixel-size factor (1 normally).
    pub psf: i32,
}

impl Default for Ps1080Constants {
    fn default() -> Self {
        Self {
            zpd: 120.0,
            zpps: 0.1052,
            lddis: 7.5,
            const_shift: 200,
            param_coeff: 4,
            shift_scale: 10.0,
            psf: 1,
        }
    }
}

/// Number of shift codes.
pub const SHIFT_CODES: usize = 2048;

/// The shift-to-depth table and its continuous inverse.
#[derive(Debug, Clone, PartialEq)]
pub struct ShiftTable {
    /// Constants the table was built from.
    pub k: Ps1080Constants,
    /// Depth in millimetres per shift code (0 = no reading).
    pub depth_mm: Vec<u16>,
}

impl ShiftTable {
    /// Builds the table as OpenNI does at 1 mm output.
    pub fn new(k: Ps1080Constants) -> Self {
        let mut t = vec![0u16; SHIFT_CODES];
        for (s, e) in t.iter_mut().enumerate().take(SHIFT_CODES - 1).skip(1) {
            let d = Self::depth_mm_f64(&k, s as f64);
            if d > 0.0 && d < 10000.0 {
                *e = d as u16;
            }
        }
        Self { k, depth_mm: t }
    }

    fn cs(k: &Ps1080Constants) -> f64 {
        // Integer division, as in OpenNI.
        f64::from(k.param_coeff * k.const_shift / k.psf.max(1))
    }

    /// Continuous depth (mm) of a shift value.
    fn depth_mm_f64(k: &Ps1080Constants, shift: f64) -> f64 {
        let x = (shift - Self::cs(k)) / f64::from(k.param_coeff) - 0.375;
        let m = x * f64::from(k.zpps) * f64::from(k.psf);
        let (zpd, l) = (f64::from(k.zpd), f64::from(k.lddis));
        f64::from(k.shift_scale) * (m * zpd / (l - m) + zpd)
    }

    /// Continuous shift value of a depth in metres (inverse of the formula).
    pub fn shift_of(&self, z_m: f32) -> f32 {
        let k = &self.k;
        let d_cm = z_m * 100.0;
        let m = k.lddis * (1.0 - k.zpd / d_cm);
        let x = m / (k.zpps * k.psf as f32);
        (x + 0.375) * k.param_coeff as f32 + Self::cs(k) as f32
    }

    /// Depth in metres of an integer shift code (0 = no reading).
    pub fn depth_of(&self, code: i32) -> f32 {
        if code <= 0 || code as usize >= SHIFT_CODES {
            return 0.0;
        }
        f32::from(self.depth_mm[code as usize]) * 0.001
    }

    /// Quantisation step of the formula at depth `z` (metres): the depth change per shift code,
    /// `Z^2 ZPPS PSF / (ParamCoeff ZPD LDDIS)`.
    pub fn formula_step(&self, z: f32) -> f32 {
        let k = &self.k;
        let d_cm = z * 100.0;
        d_cm * d_cm * k.zpps * k.psf as f32 / (k.param_coeff as f32 * k.zpd * k.lddis) * 0.01
    }
}

/// Tunable parameters of the sensor model.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct SensorParams {
    /// Depth-conversion constants.
    pub constants: Ps1080Constants,
    /// Projector offset along the camera's X axis, metres (+ = image right).
    pub baseline: f32,
    /// Per-pixel noise, shift units (sd).
    pub pixel_noise: f32,
    /// Spatially correlated noise, shift units (sd).
    pub blob_noise: f32,
    /// Size of the correlated noise cells, pixels at 640x480 (scaled with the image).
    pub blob_cell: f32,
    /// Depth jump that makes an edge, metres.
    pub edge_jump: f32,
    /// Probability that an edge pixel becomes a flying (mixed) pixel.
    pub flying: f32,
    /// Probability that an edge pixel is dropped.
    pub edge_dropout: f32,
    /// Probability that any pixel is dropped.
    pub dropout: f32,
    /// Mean number of small blob holes per frame.
    pub holes: f32,
    /// Surfaces steeper than this (radians between ray and normal) tend to lose readings.
    pub grazing: f32,
    /// No reading nearer than this, metres.
    pub min_range: f32,
    /// No reading beyond this, metres.
    pub max_range: f32,
    /// Spread (sd of the natural log) of the projector-pattern quality field; 0 = off (rev 1).
    pub pattern_spread: f32,
    /// Size of the pattern field's cells, pixels at 640x480.
    pub pattern_cell: f32,
    /// Noise growth with the tangent of the slant along the baseline; 0 = off (rev 1).
    pub slant_noise: f32,
    /// Extra noise (as a fraction) near depth edges; 0 = off (rev 1).
    pub edge_noise: f32,
    /// Half-width of the correlation window, pixels at 640x480: the reach of `edge_noise`.
    pub edge_window: f32,
    /// Signal `reflectance cos(incidence) / Z^2` (1/m^2) at which half of the readings are lost;
    /// 0 = no dark-surface dropout (rev 1).
    pub dark_signal: f32,
    /// Spread (sd of the natural log) of the frame's dark-surface threshold field: how gradually
    /// readings fade out around `dark_signal`.
    pub dark_spread: f32,
    /// Noise growth on weak returns (see the module docs).
    pub dark_noise: f32,
}

impl Default for SensorParams {
    /// Sensor model rev 1 ([`Self::synthetic_v2`]): still the default of the live simulator,
    /// the demo, training's stream and `gen-dataset`, because the people finder and the shipped
    /// models are validated on it; rev 2 ([`Self::rev2`]) is nearer the real frames but the
    /// people finder still loses people on its IR-dark dropout (`docs/sensor-model.md`).
    fn default() -> Self {
        Self::synthetic_v2()
    }
}

impl SensorParams {
    /// Sensor model rev 2 (`docs/sensor-model.md` holds it against real frames): rev 1 plus the
    /// projector pattern, slant and edge noise and dark-surface dropout, with 1.3x rev 1's
    /// pixel and blob noise (the real frames' median temporal sd).
    pub fn rev2() -> Self {
        Self {
            pixel_noise: 1.7,
            blob_noise: 1.7,
            pattern_spread: 0.45,
            pattern_cell: 3.0,
            slant_noise: 0.3,
            edge_noise: 1.0,
            edge_window: 4.0,
            dark_signal: 0.006,
            dark_spread: 0.3,
            dark_noise: 1.0,
            ..Self::synthetic_v2()
        }
    }

    /// Sensor model rev 1, frozen, the default: the exact parameters (and, since every rev 2 term is off, the
    /// exact code path and random draws) that made the published benchmark `synthetic-v2`.
    /// Never change it; a later benchmark version adopts a later revision instead.
    pub fn synthetic_v2() -> Self {
        Self {
            constants: Ps1080Constants::default(),
            baseline: 0.075,
            pixel_noise: 1.3,
            blob_noise: 1.3,
            blob_cell: 12.0,
            edge_jump: 0.08,
            flying: 0.35,
            edge_dropout: 0.25,
            dropout: 0.003,
            holes: 3.0,
            grazing: 78f32.to_radians(),
            min_range: 0.5,
            max_range: 6.0,
            pattern_spread: 0.0,
            pattern_cell: 3.0,
            slant_noise: 0.0,
            edge_noise: 0.0,
            edge_window: 4.0,
            dark_signal: 0.0,
            dark_spread: 0.6,
            dark_noise: 0.0,
        }
    }

    /// Only quantisation (no noise, shadows, edges, holes or dark-surface dropout), for exact
    /// tests.
    pub fn quantise_only() -> Self {
        Self {
            pixel_noise: 0.0,
            blob_noise: 0.0,
            flying: 0.0,
            edge_dropout: 0.0,
            dropout: 0.0,
            holes: 0.0,
            grazing: std::f32::consts::FRAC_PI_2 + 1.0,
            baseline: 0.0,
            pattern_spread: 0.0,
            slant_noise: 0.0,
            edge_noise: 0.0,
            dark_signal: 0.0,
            ..Self::default()
        }
    }
}

/// Seed of the projector-pattern field: fixed, as the pattern is the device's.
const PATTERN_SEED: u64 = 0x5053_3130_3830_5054;
/// Projector columns left of the image the pattern field covers, pixels at 640 (the shift
/// `f b / Z` at the nearest range).
const PATTERN_MARGIN: f32 = 200.0;

/// The projector-pattern quality field: lognormal values on cells of a grid over projector
/// coordinates at 640 x 480 (plus a margin), constant over a cell (about one correlation
/// window's spacing, so no interpolation is needed).
#[derive(Debug, Clone, PartialEq)]
struct PatternField {
    inv_cell: f32,
    cols: usize,
    rows: usize,
    /// Per cell: the signal factor `q` and the noise factor `1 / q`.
    q: Vec<[f32; 2]>,
}

impl PatternField {
    fn new(spread: f32, cell: f32) -> Option<Self> {
        if !(spread > 0.0 && cell.is_finite()) {
            return None;
        }
        let cell = cell.max(1.0);
        let cols = ((640.0 + PATTERN_MARGIN) / cell).ceil() as usize + 2;
        let rows = (480.0 / cell).ceil() as usize + 2;
        let mut rng = ChaCha8Rng::seed_from_u64(PATTERN_SEED);
        let q = (0..cols * rows)
            .map(|_| {
                let q = (spread * bell(&mut rng)).exp();
                [q, 1.0 / q]
            })
            .collect();
        Some(Self {
            inv_cell: 1.0 / cell,
            cols,
            rows,
            q,
        })
    }

    /// The field (signal factor, noise factor) at projector column `u` and row `v`, pixels at
    /// 640 x 480.
    #[inline]
    fn at(&self, u: f32, v: f32) -> [f32; 2] {
        // `as` saturates: negative or NaN coordinates read cell 0.
        let x = (((u + PATTERN_MARGIN) * self.inv_cell) as usize).min(self.cols - 1);
        let y = ((v * self.inv_cell) as usize).min(self.rows - 1);
        self.q[y * self.cols + x]
    }
}

/// Natural logarithm of a positive, normal `x` to about 1e-4: the exponent bits times ln 2 plus
/// a degree-4 polynomial for `ln m` of the mantissa `m` in [1, 2) (largest error 6.1e-5). The
/// dark-surface test needs one per pixel.
#[inline]
fn fast_ln(x: f32) -> f32 {
    let bits = x.to_bits();
    let e = ((bits >> 23) & 0xff) as i32 - 127;
    let m = f32::from_bits((bits & 0x007f_ffff) | 0x3f80_0000);
    let ln_m = -1.741_793_9
        + (2.821_202_6 + (-1.469_956_8 + (0.447_179_55 - 0.056_570_85 * m) * m) * m) * m;
    e as f32 * std::f32::consts::LN_2 + ln_m
}

/// Pixels within `reach` (Chebyshev distance) of a depth edge: a 4-neighbour pair whose depths
/// differ by more than `jump`, both sides marked.
fn near_edges(depth: &[f32], w: usize, h: usize, jump: f32, reach: usize) -> Vec<bool> {
    let mut edge = vec![false; w * h];
    for r in 0..h {
        for c in 0..w {
            let z = depth[r * w + c];
            if z <= 0.0 {
                continue;
            }
            let mut mark = |j: usize| {
                let zj = depth[j];
                if zj > 0.0 && (zj - z).abs() > jump {
                    edge[r * w + c] = true;
                    edge[j] = true;
                }
            };
            if c + 1 < w {
                mark(r * w + c + 1);
            }
            if r + 1 < h {
                mark((r + 1) * w + c);
            }
        }
    }
    // Dilation by a (2 reach + 1) square, separably: OR of horizontally shifted copies, then
    // of vertically shifted ones (whole slices at a time, which vectorises).
    let mut horiz = vec![false; w * h];
    for (src, dst) in edge.chunks(w).zip(horiz.chunks_mut(w)) {
        for d in 0..=reach.min(w - 1) {
            for (o, &e) in dst[d..].iter_mut().zip(src) {
                *o |= e;
            }
            for (o, &e) in dst.iter_mut().zip(&src[d..]) {
                *o |= e;
            }
        }
    }
    let mut out = vec![false; w * h];
    for r in 0..h {
        let (lo, hi) = (r.saturating_sub(reach), (r + reach).min(h - 1));
        let dst = &mut out[r * w..(r + 1) * w];
        for rr in lo..=hi {
            for (o, &e) in dst.iter_mut().zip(&horiz[rr * w..(rr + 1) * w]) {
                *o |= e;
            }
        }
    }
    out
}

/// The sensor model with its table.
#[derive(Debug, Clone, PartialEq)]
pub struct Sensor {
    /// Parameters.
    pub params: SensorParams,
    /// Shift-to-depth table.
    pub table: ShiftTable,
    /// Projector-pattern field (rev 2; `None` when `pattern_spread` is 0).
    pattern: Option<PatternField>,
}

/// A cheap bell-shaped sample with unit sd: the sum of four uniform 16-bit values.
#[inline]
fn bell(rng: &mut ChaCha8Rng) -> f32 {
    let x = rng.next_u64();
    let s: u32 = (0..4).map(|i| ((x >> (16 * i)) & 0xffff) as u32).sum();
    // Sum of 4 U(0,1) has mean 2 and sd sqrt(1/3).
    (s as f32 / 65535.0 - 2.0) * 1.732_050_8
}

impl Sensor {
    /// Builds the model.
    pub fn new(params: SensorParams) -> Self {
        Self {
            params,
            table: ShiftTable::new(params.constants),
            pattern: PatternField::new(params.pattern_spread, params.pattern_cell),
        }
    }

    /// Marks pixels the projector cannot light (see the module docs).
    pub fn shadow_mask(&self, k: &Intrinsics, depth: &[f32]) -> Vec<bool> {
        let (w, h) = (k.width, k.height);
        let mut mask = vec![false; depth.len()];
        let b = self.params.baseline;
        if b == 0.0 {
            return mask;
        }
        let shift = k.pinhole.fx * b;
        for r in 0..h {
            let row = &depth[r * w..(r + 1) * w];
            let m = &mut mask[r * w..(r + 1) * w];
            // Projector column of each pixel: u_p = u - f b / Z. Scanning from the
            // projector's side, a pixel whose projector column lies behind one already seen
            // is hidden from the projector.
            let up = |c: usize| c as f32 - shift / row[c];
            if b > 0.0 {
                let mut lim = f32::INFINITY;
                for c in (0..w).rev() {
                    if row[c] <= 0.0 {
                        continue;
                    }
                    let u = up(c);
                    if u > lim + 0.3 {
                        m[c] = true;
                    }
                    lim = lim.min(u);
                }
            } else {
                let mut lim = f32::NEG_INFINITY;
                for c in 0..w {
                    if row[c] <= 0.0 {
                        continue;
                    }
                    let u = up(c);
                    if u < lim - 0.3 {
                        m[c] = true;
                    }
                    lim = lim.max(u);
                }
            }
        }
        mask
    }

    /// Turns a clean depth image into a sensor frame, deterministically for `seed`, every
    /// surface white (reflectance 1): exactly [`Self::apply_with_reflectance`] with all ones.
    pub fn apply(&self, k: &Intrinsics, clean: &[f32], seed: u64) -> Result<Vec<f32>, WorldError> {
        self.apply_with_reflectance(k, clean, None, seed)
    }

    /// Turns a clean depth image into a sensor frame, deterministically for `seed`, with the
    /// per-pixel IR reflectance (0-1, row-major like `clean`; `None` = all 1) of what each
    /// pixel shows. Rev 1 parameters ignore the reflectance.
    ///
    /// Rows are processed in parallel, each with its own random stream derived from `seed`,
    /// so the result does not depend on the number of threads.
    pub fn apply_with_reflectance(
        &self,
        k: &Intrinsics,
        clean: &[f32],
        reflectance: Option<&[f32]>,
        seed: u64,
    ) -> Result<Vec<f32>, WorldError> {
        k.validate()?;
        if clean.len() != k.pixels() {
            return Err(WorldError::BadImage(format!(
                "depth has {} pixels, the camera {}x{} needs {}",
                clean.len(),
                k.width,
                k.height,
                k.pixels()
            )));
        }
        if let Some(r) = reflectance {
            if r.len() != clean.len() {
                return Err(WorldError::BadImage(format!(
                    "reflectance has {} pixels, the depth {}",
                    r.len(),
                    clean.len()
                )));
            }
        }
        let p = &self.params;
        let (w, h) = (k.width, k.height);
        let mut rng = ChaCha8Rng::seed_from_u64(seed);
        let clean: Vec<f32> = clean
            .iter()
            .map(|&z| if z.is_finite() && z > 0.0 { z } else { 0.0 })
            .collect();
        let shadow = self.shadow_mask(k, &clean);
        // Correlated noise on a coarse grid, bilinearly interpolated per pixel.
        let cell = (p.blob_cell * w as f32 / 640.0).max(1.0);
        let gw = (w as f32 / cell).ceil() as usize + 2;
        let gh = (h as f32 / cell).ceil() as usize + 2;
        let grid: Vec<f32> = (0..gw * gh)
            .map(|_| {
                if p.blob_noise > 0.0 {
                    // Bilinear blending shrinks the sd; 1.5 restores about unit sd.
                    1.5 * p.blob_noise * bell(&mut rng)
                } else {
                    0.0
                }
            })
            .collect();
        // Rev 2: the frame's dark-surface threshold field, the log threshold N(0, dark_spread)
        // on the same grid (drawn only when on, so rev 1's draws are unchanged). A correlation
        // window fails as a whole, so holes are patches rather than single pixels.
        let dark = p.dark_signal > 0.0;
        let dark_grid: Vec<f32> = if dark {
            (0..gw * gh)
                .map(|_| 1.5 * p.dark_spread * bell(&mut rng))
                .collect()
        } else {
            Vec::new()
        };
        let row_seed = rng.next_u64();
        let max_shift = (SHIFT_CODES - 1) as i32;
        let tan_lim = p.grazing.tan();
        let check_grazing = p.grazing < std::f32::consts::FRAC_PI_2;
        let u32_prob = |q: f32| (q.clamp(0.0, 1.0) as f64 * f64::from(u32::MAX)) as u32;
        let (p_fly, p_edge, p_drop) = (
            u32_prob(p.flying),
            u32_prob(p.flying + p.edge_dropout),
            u32_prob(p.dropout),
        );
        // Rev 2 terms (all off in rev 1, which then draws exactly what it always drew).
        let scale640 = 640.0 / w as f32;
        let near_edge = (p.edge_noise > 0.0).then(|| {
            let reach = (p.edge_window / scale640).round().max(1.0) as usize;
            near_edges(&clean, w, h, p.edge_jump, reach)
        });
        let need_geometry = dark || p.slant_noise > 0.0;
        let proj_shift = k.pinhole.fx * p.baseline;
        let mut out = vec![0.0f32; w * h];
        out.par_chunks_mut(w).enumerate().for_each(|(r, row_out)| {
            let mut rng = ChaCha8Rng::seed_from_u64(row_seed);
            rng.set_stream(r as u64);
            let gy = r as f32 / cell;
            let gy0 = (gy.floor() as usize).min(gh - 2);
            let fy = gy - gy0 as f32;
            let at = |i: usize, j: usize| clean[i * w + j];
            for (c, o) in row_out.iter_mut().enumerate() {
                let i = r * w + c;
                let mut zi = clean[i];
                if zi <= 0.0 || shadow[i] {
                    continue;
                }
                // Edges: a nearer 4-neighbour makes this a mixed or dropped pixel.
                if p_edge > 0 {
                    let mut near = f32::INFINITY;
                    let mut consider = |zj: f32| {
                        if zj > 0.0 && zi - zj > p.edge_jump {
                            near = near.min(zj);
                        }
                    };
                    if r > 0 {
                        consider(at(r - 1, c));
                    }
                    if r + 1 < h {
                        consider(at(r + 1, c));
                    }
                    if c > 0 {
                        consider(at(r, c - 1));
                    }
                    if c + 1 < w {
                        consider(at(r, c + 1));
                    }
                    if near.is_finite() {
                        let u = rng.next_u32();
                        if u < p_fly {
                            let a = 0.15 + 0.7 * (rng.next_u32() as f32 / u32::MAX as f32);
                            zi = near + (zi - near) * a;
                        } else if u < p_edge {
                            continue;
                        }
                    }
                }
                if p_drop > 0 && rng.next_u32() < p_drop {
                    continue;
                }
                // Grazing surfaces: the speckle pattern smears and matching fails.
                if check_grazing && c > 0 && c + 1 < w && r > 0 && r + 1 < h {
                    let (a, b, up, dn) = (at(r, c - 1), at(r, c + 1), at(r - 1, c), at(r + 1, c));
                    if a > 0.0 && b > 0.0 && up > 0.0 && dn > 0.0 {
                        let z0 = clean[i];
                        let gx = (b - a).abs() * 0.5 * k.pinhole.fx / z0;
                        let gyv = (dn - up).abs() * 0.5 * k.pinhole.fy / z0;
                        let slope = gx.hypot(gyv);
                        // Only smooth slopes: depth edges are handled above.
                        if slope > tan_lim
                            && slope < 4.0 * tan_lim
                            && rng.next_u32() < u32::MAX / 10 * 7
                        {
                            continue;
                        }
                    }
                }
                // Noise gain of this pixel (exactly 1 in rev 1).
                let mut gain = 1.0f32;
                if need_geometry || self.pattern.is_some() {
                    let z0 = clean[i];
                    let [q, inv_q] = self.pattern.as_ref().map_or([1.0, 1.0], |f| {
                        f.at((c as f32 - proj_shift / z0) * scale640, r as f32 * scale640)
                    });
                    if need_geometry {
                        // Depth gradient per pixel: the smaller one-sided difference, so a
                        // neighbour across an edge does not tilt the surface.
                        let d1 = |a: f32, b: f32| {
                            let (da, db) = (z0 - a, b - z0);
                            match (a > 0.0, b > 0.0) {
                                (true, true) if da.abs() < db.abs() => da,
                                (true, true) => db,
                                (true, false) => da,
                                (false, true) => db,
                                _ => 0.0,
                            }
                        };
                        let zu = d1(
                            if c > 0 { at(r, c - 1) } else { 0.0 },
                            if c + 1 < w { at(r, c + 1) } else { 0.0 },
                        );
                        let zv = d1(
                            if r > 0 { at(r - 1, c) } else { 0.0 },
                            if r + 1 < h { at(r + 1, c) } else { 0.0 },
                        );
                        // Surface normal from the depth gradient (derived from the camera
                        // model: n . ray = -Z after scaling), and the incidence angle's cosine.
                        let (a, b) = (
                            (c as f32 - k.pinhole.cx) / k.pinhole.fx,
                            (k.pinhole.cy - r as f32) / k.pinhole.fy,
                        );
                        let n = [
                            k.pinhole.fx * zu,
                            -k.pinhole.fy * zv,
                            -k.pinhole.fx * a * zu + k.pinhole.fy * b * zv - z0,
                        ];
                        let nn = (n[0] * n[0] + n[1] * n[1] + n[2] * n[2]) * (a * a + b * b + 1.0);
                        let cos = (z0 / nn.sqrt()).min(1.0);
                        if dark {
                            let rho = reflectance.map_or(1.0, |v| {
                                let x = v[i];
                                if x.is_finite() {
                                    x.clamp(0.0, 1.0)
                                } else {
                                    1.0
                                }
                            });
                            let sig = rho * cos * q / (z0 * z0 * p.dark_signal);
                            let gx = c as f32 / cell;
                            let gx0 = (gx.floor() as usize).min(gw - 2);
                            let fx = gx - gx0 as f32;
                            let g = |a: usize, b: usize| dark_grid[b * gw + a];
                            let top = g(gx0, gy0) + (g(gx0 + 1, gy0) - g(gx0, gy0)) * fx;
                            let bot =
                                g(gx0, gy0 + 1) + (g(gx0 + 1, gy0 + 1) - g(gx0, gy0 + 1)) * fx;
                            if sig <= 0.0 || fast_ln(sig) < top + (bot - top) * fy {
                                continue;
                            }
                            gain *= (1.0 + p.dark_noise / sig.max(1e-3)).sqrt();
                        }
                        if p.slant_noise > 0.0 {
                            gain *= 1.0 + p.slant_noise * (k.pinhole.fx * zu / z0).abs().min(3.0);
                        }
                    }
                    // A poorly matched window is a noisier one.
                    gain *= inv_q;
                }
                if near_edge.as_ref().is_some_and(|m| m[i]) {
                    gain *= 1.0 + p.edge_noise;
                }
                let mut s = self.table.shift_of(zi);
                if p.pixel_noise > 0.0 {
                    s += p.pixel_noise * gain * bell(&mut rng);
                }
                if p.blob_noise > 0.0 {
                    let gx = c as f32 / cell;
                    let gx0 = (gx.floor() as usize).min(gw - 2);
                    let fx = gx - gx0 as f32;
                    let g = |a: usize, b: usize| grid[b * gw + a];
                    let top = g(gx0, gy0) + (g(gx0 + 1, gy0) - g(gx0, gy0)) * fx;
                    let bot = g(gx0, gy0 + 1) + (g(gx0 + 1, gy0 + 1) - g(gx0, gy0 + 1)) * fx;
                    s += gain * (top + (bot - top) * fy);
                }
                let code = s.round() as i32;
                if code <= 0 || code >= max_shift {
                    continue;
                }
                let d = self.table.depth_of(code);
                if (p.min_range..=p.max_range).contains(&d) {
                    *o = d;
                }
            }
        });
        // Small blob holes.
        if p.holes > 0.0 {
            let n = (p.holes * 2.0 * rng.random::<f32>()).round() as usize;
            let scale = w as f32 / 320.0;
            for _ in 0..n {
                let cx = rng.random_range(0..w) as f32;
                let cy = rng.random_range(0..h) as f32;
                let rad = rng.random_range(1.0..3.5) * scale;
                let (r0, r1) = (
                    (cy - rad).max(0.0) as usize,
                    ((cy + rad) as usize).min(h - 1),
                );
                let (c0, c1) = (
                    (cx - rad).max(0.0) as usize,
                    ((cx + rad) as usize).min(w - 1),
                );
                for r in r0..=r1 {
                    for c in c0..=c1 {
                        let (dx, dy) = (c as f32 - cx, r as f32 - cy);
                        if dx * dx + dy * dy <= rad * rad {
                            out[r * w + c] = 0.0;
                        }
                    }
                }
            }
        }
        Ok(out)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn table_matches_the_notes() {
        let t = ShiftTable::new(Ps1080Constants::default());
        assert_eq!(t.depth_mm[0], 0);
        assert_eq!(t.depth_mm[2047], 0);
        // About 744 at 1 m and 1018 at 5 m.
        assert!((t.shift_of(1.0) - 744.5).abs() < 1.0, "{}", t.shift_of(1.0));
        assert!(
            (t.shift_of(5.0) - 1018.0).abs() < 1.5,
            "{}",
            t.shift_of(5.0)
        );
        // The inverse is consistent with the table.
        let code = t.shift_of(2.0).round() as i32;
        assert!((t.depth_of(code) - 2.0).abs() < t.formula_step(2.0));
        // Steps from the notes' table: 2.9 mm at 1 m, 12 mm at 2 m, 47 mm at 4 m.
        for (z, want) in [(1.0f32, 0.0029f32), (2.0, 0.012), (4.0, 0.047)] {
            assert!((t.formula_step(z) - want).abs() < 0.06 * want, "{z}");
        }
        // Codes above about 1052 would be >= 10 m and read 0.
        assert_eq!(t.depth_mm[1053], 0);
        assert!(t.depth_mm[1052] > 9800);
    }

    #[test]
    fn wrong_sizes_are_errors() {
        let s = Sensor::new(SensorParams::default());
        assert!(s.apply(&Intrinsics::itop(), &[1.0; 10], 1).is_err());
    }

    #[test]
    fn same_seed_same_frame_and_range_limits() {
        let k = Intrinsics::itop();
        let mut clean = vec![2.0f32; k.pixels()];
        clean[0] = 0.3;
        clean[1] = 7.0;
        for params in [SensorParams::synthetic_v2(), SensorParams::rev2()] {
            let s = Sensor::new(params);
            let a = s.apply(&k, &clean, 5).expect("ok");
            let b = s.apply(&k, &clean, 5).expect("ok");
            let c = s.apply(&k, &clean, 6).expect("ok");
            assert_eq!(a, b);
            assert_ne!(a, c);
            assert_eq!(a[0], 0.0);
            assert_eq!(a[1], 0.0);
        }
    }

    fn missing(d: &[f32]) -> f32 {
        d.iter().filter(|&&z| z == 0.0).count() as f32 / d.len() as f32
    }

    #[test]
    fn white_is_apply_and_rev_1_ignores_reflectance() {
        let k = Intrinsics::itop();
        let clean = vec![2.5f32; k.pixels()];
        let white = vec![1.0f32; k.pixels()];
        let dark = vec![0.02f32; k.pixels()];
        let rev2 = Sensor::new(SensorParams::rev2());
        assert_eq!(
            rev2.apply(&k, &clean, 9).expect("ok"),
            rev2.apply_with_reflectance(&k, &clean, Some(&white), 9)
                .expect("ok")
        );
        let rev1 = Sensor::new(SensorParams::synthetic_v2());
        assert_eq!(
            rev1.apply(&k, &clean, 9).expect("ok"),
            rev1.apply_with_reflectance(&k, &clean, Some(&dark), 9)
                .expect("ok")
        );
        // A reflectance image of the wrong size is an error, not a panic.
        assert!(rev2
            .apply_with_reflectance(&k, &clean, Some(&white[1..]), 9)
            .is_err());
    }

    #[test]
    fn darker_and_farther_surfaces_lose_more_readings() {
        let k = Intrinsics::itop();
        let s = Sensor::new(SensorParams::rev2());
        let share = |z: f32, rho: f32| {
            let clean = vec![z; k.pixels()];
            let refl = vec![rho; k.pixels()];
            missing(
                &s.apply_with_reflectance(&k, &clean, Some(&refl), 3)
                    .expect("ok"),
            )
        };
        for z in [1.5f32, 3.0] {
            let (light, mid, dark) = (share(z, 0.6), share(z, 0.08), share(z, 0.02));
            assert!(light < mid && mid < dark, "{z} m: {light} {mid} {dark}");
        }
        assert!(share(1.5, 0.08) < share(3.0, 0.08));
        // A pale surface at 1.5 m keeps nearly all readings; black hair-like at 3 m loses most.
        assert!(share(1.5, 0.6) < 0.02, "{}", share(1.5, 0.6));
        assert!(share(3.0, 0.02) > 0.8, "{}", share(3.0, 0.02));
    }

    #[test]
    fn fast_ln_is_close() {
        for x in [1e-6f32, 0.003, 0.5, 1.0, 1.7, 2.0, 40.0, 1e6] {
            assert!((fast_ln(x) - x.ln()).abs() < 2e-4, "{x}");
        }
    }

    #[test]
    fn edges_reach_both_sides_by_the_window() {
        let (w, h) = (20usize, 5usize);
        let d: Vec<f32> = (0..w * h)
            .map(|i| if i % w < 10 { 1.0 } else { 2.0 })
            .collect();
        let m = near_edges(&d, w, h, 0.08, 2);
        for r in 0..h {
            for c in 0..w {
                assert_eq!(m[r * w + c], (7..=12).contains(&c), "{r} {c}");
            }
        }
        assert!(near_edges(&vec![1.0; w * h], w, h, 0.08, 2)
            .iter()
            .all(|&e| !e));
    }
}
