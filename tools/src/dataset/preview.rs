//! PNG previews of generated frames, for people to look at.
//!
//! This module owns the preview picture of one frame: three 320 x 240 panels side by side,
//!
//! 1. the sensor depth colour-mapped from near (yellow) to far (dark blue) over the frame's
//!    2-98 % depth range, black where the sensor has no reading;
//! 2. the clean render's body-part labels of the subject (one colour per ITOP part),
//!    bystanders in grey, furniture and room in dark blue-grey;
//! 3. the sensor depth in grey (near = bright) with the subject's skeleton: centre bones
//!    green, the person's right side red, left side blue; visible joints as filled dots with
//!    a white rim, joints the visibility rule marks hidden as hollow yellow rings.

use std::path::{Path, PathBuf};

use image::codecs::png::{CompressionType, FilterType, PngEncoder};
use image::{Rgb, RgbImage};

use super::generate::{Generator, SetSpec};
use super::{view_name, DatasetError, Split, HEIGHT, WIDTH};
use crate::world::body::NUM_JOINTS;
use crate::world::camera::View;
use crate::world::sensor::SensorParams;
use crate::world::Sample;

/// Colours of the 15 part labels.
const PART_COLOURS: [[u8; 3]; 15] = [
    [230, 25, 75],
    [60, 180, 75],
    [255, 225, 25],
    [0, 130, 200],
    [245, 130, 48],
    [145, 30, 180],
    [70, 240, 240],
    [240, 50, 230],
    [210, 245, 60],
    [250, 190, 212],
    [0, 128, 128],
    [220, 190, 255],
    [170, 110, 40],
    [255, 250, 200],
    [128, 0, 0],
];

/// Near-to-far colour stops of the depth panel.
const DEPTH_STOPS: [[f32; 3]; 5] = [
    [255.0, 245.0, 120.0],
    [250.0, 150.0, 40.0],
    [210.0, 50.0, 70.0],
    [110.0, 30.0, 140.0],
    [25.0, 25.0, 90.0],
];

fn depth_colour(t: f32) -> [u8; 3] {
    let t = t.clamp(0.0, 1.0) * (DEPTH_STOPS.len() - 1) as f32;
    let i = (t.floor() as usize).min(DEPTH_STOPS.len() - 2);
    let w = t - i as f32;
    let (a, b) = (DEPTH_STOPS[i], DEPTH_STOPS[i + 1]);
    [0, 1, 2].map(|c| (a[c] + (b[c] - a[c]) * w).round() as u8)
}

/// The 2nd and 98th percentile of the non-zero depths (metres), or (0.5, 6) if none.
fn depth_range(depth: &[f32]) -> (f32, f32) {
    let mut v: Vec<f32> = depth
        .iter()
        .copied()
        .filter(|z| *z > 0.0 && z.is_finite())
        .collect();
    if v.is_empty() {
        return (0.5, 6.0);
    }
    v.sort_by(f32::total_cmp);
    let at = |q: f32| v[((v.len() - 1) as f32 * q) as usize];
    let (lo, hi) = (at(0.02), at(0.98));
    (lo, hi.max(lo + 0.1))
}

fn put(img: &mut RgbImage, x: i64, y: i64, c: [u8; 3]) {
    if x >= 0 && y >= 0 && (x as u32) < img.width() && (y as u32) < img.height() {
        img.put_pixel(x as u32, y as u32, Rgb(c));
    }
}

fn line(img: &mut RgbImage, a: [f32; 2], b: [f32; 2], x0: i64, c: [u8; 3]) {
    if !(a.iter().chain(&b).all(|v| v.is_finite() && v.abs() < 1e5)) {
        return;
    }
    let steps = ((b[0] - a[0]).abs().max((b[1] - a[1]).abs()).ceil() as i64).max(1);
    for s in 0..=steps {
        let w = s as f32 / steps as f32;
        let x = (a[0] + (b[0] - a[0]) * w).round() as i64;
        let y = (a[1] + (b[1] - a[1]) * w).round() as i64;
        for (dx, dy) in [(0, 0), (1, 0), (0, 1)] {
            if x + dx >= 0 && x + dx < WIDTH as i64 {
                put(img, x0 + x + dx, y + dy, c);
            }
        }
    }
}

fn disc(img: &mut RgbImage, p: [f32; 2], x0: i64, r: f32, ring: bool, c: [u8; 3], rim: [u8; 3]) {
    if !(p[0].is_finite() && p[1].is_finite()) {
        return;
    }
    let (cx, cy) = (p[0].round() as i64, p[1].round() as i64);
    let ri = r.ceil() as i64 + 1;
    for dy in -ri..=ri {
        for dx in -ri..=ri {
            let d = ((dx * dx + dy * dy) as f32).sqrt();
            let x = cx + dx;
            if x < 0 || x >= WIDTH as i64 {
                continue;
            }
            if ring {
                if (d - r).abs() <= 0.7 {
                    put(img, x0 + x, cy + dy, c);
                }
            } else if d <= r - 1.0 {
                put(img, x0 + x, cy + dy, c);
            } else if d <= r {
                put(img, x0 + x, cy + dy, rim);
            }
        }
    }
}

/// Side of joint `j`: 0 centre, 1 the person's right, 2 left.
fn joint_side(j: usize) -> usize {
    match j {
        0 | 1 | 8 => 0,
        2 | 4 | 6 | 9 | 11 | 13 => 1,
        _ => 2,
    }
}

/// The preview of one 320 x 240 sample (960 x 240 pixels).
pub fn preview_image(sample: &Sample) -> Result<RgbImage, DatasetError> {
    let k = sample.camera.intrinsics;
    if k.width != WIDTH || k.height != HEIGHT || sample.depth.len() != WIDTH * HEIGHT {
        return Err(DatasetError::Invalid(format!(
            "preview of a {}x{} frame; expected {WIDTH}x{HEIGHT}",
            k.width, k.height
        )));
    }
    let mut img = RgbImage::new(3 * WIDTH as u32, HEIGHT as u32);
    let (lo, hi) = depth_range(&sample.depth);
    let subject = sample.scene.people.first().map_or(1, |p| p.instance);
    for row in 0..HEIGHT {
        for col in 0..WIDTH {
            let i = row * WIDTH + col;
            let z = sample.depth[i];
            let t = (z - lo) / (hi - lo);
            let (x, y) = (col as i64, row as i64);
            let c = if z > 0.0 { depth_colour(t) } else { [0, 0, 0] };
            put(&mut img, x, y, c);
            let inst = sample.render.instance[i];
            let part = sample.render.part[i];
            let c = if inst == subject && part >= 0 {
                PART_COLOURS[part as usize % PART_COLOURS.len()]
            } else if inst > 0 {
                [150, 150, 150]
            } else {
                [35, 40, 55]
            };
            put(&mut img, WIDTH as i64 + x, y, c);
            let g = if z > 0.0 {
                (40.0 + 200.0 * (1.0 - t.clamp(0.0, 1.0))) as u8
            } else {
                0
            };
            put(&mut img, 2 * WIDTH as i64 + x, y, [g, g, g]);
        }
    }
    let l = &sample.labels;
    let x0 = 2 * WIDTH as i64;
    let side_colour = [[60, 220, 60], [235, 50, 50], [60, 120, 255]];
    for (a, b) in protocol::BONES.map(|(a, b)| (a.index(), b.index())) {
        let side = joint_side(a).max(joint_side(b));
        line(&mut img, l.image[a], l.image[b], x0, side_colour[side]);
    }
    for j in 0..NUM_JOINTS {
        let c = side_colour[joint_side(j)];
        if l.visible[j] {
            disc(&mut img, l.image[j], x0, 3.0, false, c, [255, 255, 255]);
        } else {
            disc(
                &mut img,
                l.image[j],
                x0,
                4.0,
                true,
                [255, 230, 0],
                [255, 230, 0],
            );
        }
    }
    Ok(img)
}

/// Writes previews of frames `0..count` of the default `view`/`split` set under `seed`, made
/// with the sensor model `sensor`, to `dir` as `{view}_{seed}_{index}.png`; returns the paths.
pub fn write_previews(
    view: View,
    split: Split,
    seed: u64,
    count: usize,
    sensor: SensorParams,
    dir: &Path,
) -> Result<Vec<PathBuf>, DatasetError> {
    std::fs::create_dir_all(dir)
        .map_err(|e| DatasetError::file(dir, format!("cannot create directory: {e}")))?;
    let gen = Generator::new(SetSpec {
        sensor,
        ..SetSpec::new(view, split, count, seed)
    })?;
    let mut paths = Vec::with_capacity(count);
    for i in 0..count {
        let img = preview_image(&gen.sample(i as u64)?)?;
        let path = dir.join(format!("{}_{seed}_{i:03}.png", view_name(view)));
        let fail = |e: String| DatasetError::Image {
            file: path.clone(),
            problem: format!("cannot write PNG: {e}"),
        };
        let file = std::fs::File::create(&path).map_err(|e| fail(e.to_string()))?;
        let enc = PngEncoder::new_with_quality(
            std::io::BufWriter::new(file),
            CompressionType::Best,
            FilterType::Adaptive,
        );
        img.write_with_encoder(enc)
            .map_err(|e| fail(e.to_string()))?;
        paths.push(path);
    }
    Ok(paths)
}
