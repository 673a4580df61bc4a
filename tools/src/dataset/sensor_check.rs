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
//! comparable like for like.

use std::path::Path;

use super::DatasetError;
use crate::world::camera::Intrinsics;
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

/// Three frames of the sensor model on [`synthetic_clean`], in millimetres.
pub fn synthetic_frames(params: SensorParams) -> Result<Vec<Vec<u16>>, DatasetError> {
    let k = Intrinsics::ps1080_vga();
    let sensor = Sensor::new(params);
    let clean = synthetic_clean(&k);
    (0..3u64)
        .map(|seed| {
            let d = sensor.apply(&k, &clean, 0xC0FFEE + seed)?;
            Ok(d.iter()
                .map(|&z| (z * 1000.0).round().clamp(0.0, 65535.0) as u16)
                .collect())
        })
        .collect()
}

/// The comparison table, as printed by `tools sensor-check`.
pub fn report(real_dir: &Path) -> Result<String, DatasetError> {
    let real = sequence_stats(&read_real_frames(real_dir)?)?;
    let params = SensorParams::default();
    let synth = sequence_stats(&synthetic_frames(params)?)?;
    let table = Sensor::new(params).table;
    let mut s = String::new();
    s.push_str(&format!(
        "real: {} | synthetic: PS1080 model, default parameters, static receding surface + box\n",
        real_dir.display()
    ));
    s.push_str(
        "| depth | real px | real sd median (p90) | real step | synth px | synth sd median (p90) | synth step | formula step |\n",
    );
    s.push_str("|---|---|---|---|---|---|---|---|\n");
    for (r, y) in real.bands.iter().zip(&synth.bands) {
        let mid = 0.5 * (r.band.0 + r.band.1);
        s.push_str(&format!(
            "| {:.1}-{:.1} m | {} | {:.1} mm ({:.1}) | {:.1} mm | {} | {:.1} mm ({:.1}) | {:.1} mm | {:.1} mm |\n",
            r.band.0,
            r.band.1,
            r.pixels,
            r.sd_median_mm,
            r.sd_p90_mm,
            r.step_mm,
            y.pixels,
            y.sd_median_mm,
            y.sd_p90_mm,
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
