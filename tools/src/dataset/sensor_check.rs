//! The PS1080 sensor model held against real PrimeSense frames.
//!
//! This module owns the comparison behind `tools sensor-check`: the same statistics computed
//! on three real, consecutive 640 x 480 frames of a static scene (16-bit TIFF, millimetres,
//! `shared/data/real-primesense/`) and on three frames of the sensor model applied to a
//! similar static synthetic scene (a receding surface from 0.55 m to 2.2 m with a box in
//! front of it, through the PS1080 VGA intrinsics, three noise seeds):
//!
//! - per depth band, the pixels valid in all three frames, the median and 90th percentile of
//!   their temporal standard deviation (sample sd over the three frames), and the
//!   quantisation step (median difference between neighbouring distinct depth values);
//! - the share of pixels without a reading, and of pixels valid in some frames but not all.
//!
//! The missing share depends on the scene (shadows behind the box, range limits, the real
//! scene's black objects), so it is printed for both but only the band statistics are
//! comparable like for like. The synthetic surface has the reflectance of a mid-grey carpet
//! (0.4) and the box of pale cardboard (0.8); rev 1 ignores them.
//!
//! It also measures the share of pixels without a reading in generated ITOP-layout frames of
//! people ([`people_missing`]): whole frames, the subject's pixels and the subject's head, top
//! and side views, for both sensor model revisions.

use std::path::Path;

use rayon::prelude::*;

use super::generate::{Generator, SetSpec};
use super::{DatasetError, Split};
use crate::world::body::joint;
use crate::world::camera::{Intrinsics, View};
use crate::world::sensor::{Sensor, SensorParams};

/// Depth bands of the comparison, metres (those of the real data's README).
pub const BANDS: [(f32, f32); 4] = [(0.5, 0.8), (0.8, 1.2), (1.2, 1.6), (1.6, 2.2)];

/// Statistics of one depth band.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct BandStats {
    /// Band, metres.
    pub band: (f32, f32),
    /// Pixels valid in every frame whose mean depth is in the band.
    pub pixels: usize,
    /// Median temporal sd, mm.
    pub sd_median_mm: f32,
    /// 90th percentile temporal sd, mm.
    pub sd_p90_mm: f32,
    /// Median step between neighbouring distinct depth values, mm.
    pub step_mm: f32,
}

/// Statistics of a short static sequence.
#[derive(Debug, Clone, PartialEq)]
pub struct SequenceStats {
    /// Per band.
    pub bands: Vec<BandStats>,
    /// Mean share of pixels without a reading.
    pub missing_share: f32,
    /// Share of pixels valid in some frames but not in all.
    pub flicker_share: f32,
}

fn percentile(v: &mut [f32], q: f32) -> f32 {
    if v.is_empty() {
        return f32::NAN;
    }
    v.sort_by(f32::total_cmp);
    v[((v.len() - 1) as f32 * q).round() as usize]
}

/// Statistics of frames of depth in millimetres (0 = no reading), all of one size.
pub fn sequence_stats(frames: &[Vec<u16>]) -> Result<SequenceStats, DatasetError> {
    let n = frames.first().map_or(0, Vec::len);
    if frames.len() < 2 || n == 0 || frames.iter().any(|f| f.len() != n) {
        return Err(DatasetError::Invalid(
            "sensor statistics need at least two non-empty frames of one size".into(),
        ));
    }
    let k = frames.len() as f32;
    let mut sds: Vec<Vec<f32>> = vec![Vec::new(); BANDS.len()];
    let mut values: Vec<Vec<u16>> = vec![Vec::new(); BANDS.len()];
    let (mut missing, mut flicker) = (0usize, 0usize);
    for i in 0..n {
        let valid = frames.iter().filter(|f| f[i] > 0).count();
        missing += frames.len() - valid;
        if valid > 0 && valid < frames.len() {
            flicker += 1;
        }
        if valid < frames.len() {
            continue;
        }
        let mean = frames.iter().map(|f| f32::from(f[i])).sum::<f32>() / k;
        let var = frames
            .iter()
            .map(|f| (f32::from(f[i]) - mean).powi(2))
            .sum::<f32>()
            / (k - 1.0);
        let z = mean / 1000.0;
        if let Some(b) = BANDS.iter().position(|&(lo, hi)| z >= lo && z < hi) {
            sds[b].push(var.sqrt());
            values[b].extend(frames.iter().map(|f| f[i]));
        }
    }
    let bands = BANDS
        .iter()
        .zip(sds.iter_mut().zip(values.iter_mut()))
        .map(|(&band, (sd, vals))| {
            vals.sort_unstable();
            vals.dedup();
            let mut steps: Vec<f32> = vals.windows(2).map(|w| f32::from(w[1] - w[0])).collect();
            BandStats {
                band,
                pixels: sd.len(),
                sd_median_mm: percentile(sd, 0.5),
                sd_p90_mm: percentile(sd, 0.9),
                step_mm: percentile(&mut steps, 0.5),
            }
        })
        .collect();
    Ok(SequenceStats {
        bands,
        missing_share: missing as f32 / (n as f32 * k),
        flicker_share: flicker as f32 / n as f32,
    })
}

/// Reads the real frames (`*_depth.tiff`, sorted by name) of a directory.
pub fn read_real_frames(dir: &Path) -> Result<Vec<Vec<u16>>, DatasetError> {
    let rd = std::fs::read_dir(dir)
        .map_err(|e| DatasetError::file(dir, format!("cannot list directory: {e}")))?;
    let mut paths: Vec<_> = rd
        .filter_map(Result::ok)
        .map(|e| e.path())
        .filter(|p| p.to_string_lossy().ends_with("_depth.tiff"))
        .collect();
    paths.sort();
    if paths.len() < 2 {
        return Err(DatasetError::file(
            dir,
            "expected at least two *_depth.tiff frames",
        ));
    }
    paths
        .iter()
        .map(|p| {
            let bad = |e: String| DatasetError::Image {
                file: p.clone(),
                problem: format!("expected a 16-bit depth TIFF: {e}"),
            };
            let f = std::fs::File::open(p).map_err(|e| bad(e.to_string()))?;
            let mut dec = tiff::decoder::Decoder::new(std::io::BufReader::new(f))
                .map_err(|e| bad(e.to_string()))?;
            match dec.read_image().map_err(|e| bad(e.to_string()))? {
                tiff::decoder::DecodingResult::U16(v) => Ok(v),
                _ => Err(bad("not 16-bit samples".into())),
            }
        })
        .collect()
}

/// The clean synthetic scene: a surface receding from 0.55 m (bottom row) to 2.2 m (top
/// row), with a box at 0.9 m in the lower middle.
pub fn synthetic_clean(k: &Intrinsics) -> Vec<f32> {
    let (w, h) = (k.width, k.height);
    let mut d = vec![0.0f32; w * h];
    for r in 0..h {
        let t = 1.0 - r as f32 / (h - 1).max(1) as f32;
        // Inverse depth linear in the row: a plane seen at an angle.
        let z = 1.0 / (1.0 / 0.55 + t * (1.0 / 2.2 - 1.0 / 0.55));
        for c in 0..w {
            let in_box = c > w * 2 / 5 && c < w * 3 / 5 && r > h * 3 / 5 && r < h * 9 / 10;
            d[r * w + c] = if in_box { z.min(0.9) } else { z };
        }
    }
    d
}

/// Reflectance of [`synthetic_clean`]: 0.4 on the surface (a mid-grey carpet), 0.8 on the box.
pub fn synthetic_reflectance(k: &Intrinsics) -> Vec<f32> {
    let (w, h) = (k.width, k.height);
    let mut v = vec![0.4f32; w * h];
    for r in 0..h {
        for c in 0..w {
            if c > w * 2 / 5 && c < w * 3 / 5 && r > h * 3 / 5 && r < h * 9 / 10 {
                v[r * w + c] = 0.8;
            }
        }
    }
    v
}

/// Three frames of the sensor model on [`synthetic_clean`], in millimetres.
pub fn synthetic_frames(params: SensorParams) -> Result<Vec<Vec<u16>>, DatasetError> {
    let k = Intrinsics::ps1080_vga();
    let sensor = Sensor::new(params);
    let clean = synthetic_clean(&k);
    let refl = synthetic_reflectance(&k);
    (0..3u64)
        .map(|seed| {
            let d = sensor.apply_with_reflectance(&k, &clean, Some(&refl), 0xC0FFEE + seed)?;
            Ok(d.iter()
                .map(|&z| (z * 1000.0).round().clamp(0.0, 65535.0) as u16)
                .collect())
        })
        .collect()
}

/// Shares of pixels without a reading in generated frames of people.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct PeopleMissing {
    /// Frames measured.
    pub frames: usize,
    /// Share of all pixels.
    pub frame_share: f32,
    /// Share of the subject's pixels (where the clean render shows the subject).
    pub person_share: f32,
    /// Share of the subject's head pixels (part label head).
    pub head_share: f32,
}

/// Seed of the frames [`people_missing`] measures (a test-split set of its own).
pub const PEOPLE_SEED: u64 = 0x5E45_0001;

/// No-reading shares over frames `0..frames` of the default ITOP-layout test set of `view`
/// (seed [`PEOPLE_SEED`]) made with the sensor model `params`.
pub fn people_missing(
    view: View,
    params: SensorParams,
    frames: usize,
) -> Result<PeopleMissing, DatasetError> {
    let spec = SetSpec {
        sensor: params,
        ..SetSpec::new(view, Split::Test, frames, PEOPLE_SEED)
    };
    let gen = Generator::new(spec)?;
    let counts = (0..frames as u64)
        .into_par_iter()
        .map(|i| {
            let s = gen.sample(i)?;
            let subject = s.scene.people.first().map_or(1, |p| p.instance);
            let mut c = [0usize; 6];
            for (i, &z) in s.depth.iter().enumerate() {
                let none = usize::from(z <= 0.0);
                c[0] += none;
                c[1] += 1;
                if s.render.instance[i] == subject {
                    c[2] += none;
                    c[3] += 1;
                    if s.render.part[i] == joint::HEAD as i8 {
                        c[4] += none;
                        c[5] += 1;
                    }
                }
            }
            Ok(c)
        })
        .collect::<Result<Vec<_>, DatasetError>>()?;
    let mut t = [0usize; 6];
    for c in counts {
        for (a, b) in t.iter_mut().zip(c) {
            *a += b;
        }
    }
    let share = |a: usize, b: usize| a as f32 / b.max(1) as f32;
    Ok(PeopleMissing {
        frames,
        frame_share: share(t[0], t[1]),
        person_share: share(t[2], t[3]),
        head_share: share(t[4], t[5]),
    })
}

/// Frames per view of the people section of [`report`].
pub const PEOPLE_FRAMES: usize = 200;

/// The comparison, as printed by `tools sensor-check`: the band table for sensor model rev 2
/// (the default) and rev 1 (synthetic-v2's), then the no-reading shares of people frames.
pub fn report(real_dir: &Path) -> Result<String, DatasetError> {
    let real = sequence_stats(&read_real_frames(real_dir)?)?;
    let mut s = String::new();
    for (name, params) in [
        ("rev 2", SensorParams::rev2()),
        (
            "rev 1 (the default, synthetic-v2's)",
            SensorParams::synthetic_v2(),
        ),
    ] {
        s.push_str(&band_table(real_dir, &real, name, params)?);
        s.push('\n');
    }
    s.push_str(&format!(
        "no reading in generated ITOP frames of people (320 x 240, test split, seed {PEOPLE_SEED:#x}, {PEOPLE_FRAMES} frames per view):\n"
    ));
    s.push_str(
        "| sensor model | view | whole frame | subject | subject's head |\n|---|---|---|---|---|\n",
    );
    for (name, params) in [
        ("rev 2", SensorParams::rev2()),
        ("rev 1", SensorParams::synthetic_v2()),
    ] {
        for (vname, view) in [("top", View::Top), ("side", View::Side)] {
            let m = people_missing(view, params, PEOPLE_FRAMES)?;
            s.push_str(&format!(
                "| {name} | {vname} | {:.1} % | {:.1} % | {:.1} % |\n",
                100.0 * m.frame_share,
                100.0 * m.person_share,
                100.0 * m.head_share
            ));
        }
    }
    Ok(s)
}

/// Ratio of the 90th percentile to the median of the temporal sd.
fn tail(b: &BandStats) -> f32 {
    b.sd_p90_mm / b.sd_median_mm
}

fn band_table(
    real_dir: &Path,
    real: &SequenceStats,
    name: &str,
    params: SensorParams,
) -> Result<String, DatasetError> {
    let synth = sequence_stats(&synthetic_frames(params)?)?;
    let table = Sensor::new(params).table;
    let mut s = String::new();
    s.push_str(&format!(
        "real: {} | synthetic: PS1080 model {name}, static receding surface + box\n",
        real_dir.display()
    ));
    s.push_str(
        "| depth | real px | real sd median (p90) | real p90/med | real step | synth px | synth sd median (p90) | synth p90/med | synth/real median | synth step | formula step |\n",
    );
    s.push_str("|---|---|---|---|---|---|---|---|---|---|---|\n");
    for (r, y) in real.bands.iter().zip(&synth.bands) {
        let mid = 0.5 * (r.band.0 + r.band.1);
        s.push_str(&format!(
            "| {:.1}-{:.1} m | {} | {:.1} mm ({:.1}) | {:.2} | {:.1} mm | {} | {:.1} mm ({:.1}) | {:.2} | {:.2} | {:.1} mm | {:.1} mm |\n",
            r.band.0,
            r.band.1,
            r.pixels,
            r.sd_median_mm,
            r.sd_p90_mm,
            tail(r),
            r.step_mm,
            y.pixels,
            y.sd_median_mm,
            y.sd_p90_mm,
            tail(y),
            y.sd_median_mm / r.sd_median_mm,
            y.step_mm,
            table.formula_step(mid) * 1000.0,
        ));
    }
    s.push_str(&format!(
        "no reading: real {:.1} %, synthetic {:.1} % (scene-dependent); valid in some frames only: real {:.2} %, synthetic {:.2} %\n",
        100.0 * real.missing_share,
        100.0 * synth.missing_share,
        100.0 * real.flicker_share,
        100.0 * synth.flicker_share,
    ));
    Ok(s)
}
