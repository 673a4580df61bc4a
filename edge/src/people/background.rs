//! The background model: the depth of the empty scene, per pixel.
//!
//! Learned from the first frames after start-up (people walking through are tolerated: each
//! pixel keeps a high percentile of its readings, and a person is nearer than the room behind
//! them), or loaded from a file saved on an earlier run. A pixel that almost never reads
//! (black or shiny surfaces, out of range) has an unknown background: any reading there later is
//! something new.
//!
//! Furniture moves, so the model adapts slowly ([`BackgroundAdapter`]): a pixel whose reading
//! has differed from its background, steadily, for [`AdaptConfig::after_us`] takes that reading
//! as its background. Pixels in or near anything the finder reports as a person never adapt,
//! however long it stays still: a patient asleep in bed or lying on the floor after a fall must
//! never fade into the room. So a removed chair or a bag put down (too small to be a person)
//! is learned within minutes, while an armchair moved into view stays a person-sized region
//! until the background is relearned (`edge relearn-background`).

use std::io::{Read, Write};
use std::path::Path;

/// File magic and version of a saved background.
const MAGIC: &[u8; 4] = b"CPBG";
const VERSION: u8 = 1;

/// Errors of loading or learning a background.
#[derive(Debug, thiserror::Error)]
pub enum BackgroundError {
    /// The file could not be read or written.
    #[error("background file {path}: {source}")]
    Io {
        /// The file.
        path: String,
        /// The cause.
        source: std::io::Error,
    },
    /// The file is not a background of this format or is cut short.
    #[error("background file {path}: {reason}")]
    Format {
        /// The file.
        path: String,
        /// What is wrong.
        reason: String,
    },
    /// A frame of another size than the model.
    #[error("frame is {got_w}x{got_h} but the background is {w}x{h}")]
    Size {
        /// Background width.
        w: usize,
        /// Background height.
        h: usize,
        /// Frame width.
        got_w: usize,
        /// Frame height.
        got_h: usize,
    },
    /// No frames to learn from.
    #[error("no frames to learn the background from")]
    Empty,
}

/// Per-pixel depth of the empty scene, metres; 0 = unknown.
#[derive(Debug, Clone, PartialEq)]
pub struct Background {
    /// Width.
    pub width: usize,
    /// Height.
    pub height: usize,
    /// Row-major depth, metres, 0 = unknown.
    pub depth: Vec<f32>,
}

/// Accumulates frames and turns them into a [`Background`].
#[derive(Debug, Clone)]
pub struct BackgroundLearner {
    width: usize,
    height: usize,
    /// Readings per pixel (pixel-major), at most `capacity` each.
    samples: Vec<Vec<f32>>,
    frames: usize,
}

/// Share of frames a pixel must read in for its background to be known.
const MIN_VALID_SHARE: f32 = 0.3;
/// Percentile of a pixel's readings taken as its background (the far side: people are nearer).
const PERCENTILE: f32 = 0.8;

impl BackgroundLearner {
    /// A learner for `width` x `height` frames.
    pub fn new(width: usize, height: usize) -> Self {
        BackgroundLearner {
            width,
            height,
            samples: vec![Vec::new(); width * height],
            frames: 0,
        }
    }

    /// Frames added so far.
    pub fn frames(&self) -> usize {
        self.frames
    }

    /// Adds a frame (metres, 0 = no reading).
    ///
    /// # Errors
    /// [`BackgroundError::Size`] for a frame of another size.
    pub fn add(
        &mut self,
        depth: &[f32],
        width: usize,
        height: usize,
    ) -> Result<(), BackgroundError> {
        if width != self.width || height != self.height || depth.len() != width * height {
            return Err(BackgroundError::Size {
                w: self.width,
                h: self.height,
                got_w: width,
                got_h: depth.len() / width.max(1),
            });
        }
        for (s, &z) in self.samples.iter_mut().zip(depth) {
            if z > 0.0 && z.is_finite() {
                s.push(z);
            }
        }
        self.frames += 1;
        Ok(())
    }

    /// The learned background.
    ///
    /// # Errors
    /// [`BackgroundError::Empty`] if no frame was added.
    pub fn finish(&self) -> Result<Background, BackgroundError> {
        if self.frames == 0 {
            return Err(BackgroundError::Empty);
        }
        let need = ((self.frames as f32 * MIN_VALID_SHARE).ceil() as usize).max(1);
        let depth = self
            .samples
            .iter()
            .map(|s| {
                if s.len() < need {
                    return 0.0;
                }
                let mut v = s.clone();
                v.sort_by(f32::total_cmp);
                let k = ((v.len() - 1) as f32 * PERCENTILE).round() as usize;
                v[k.min(v.len() - 1)]
            })
            .collect();
        Ok(Background {
            width: self.width,
            height: self.height,
            depth,
        })
    }
}

impl Background {
    /// Saves to `path` (a small binary file: magic, version, size, f32 little-endian).
    ///
    /// # Errors
    /// [`BackgroundError::Io`].
    /// The file is replaced atomically (temporary file, fsync, rename, fsync of the
    /// directory): a unit that loses power while saving keeps the old background.
    pub fn save(&self, path: &Path) -> Result<(), BackgroundError> {
        let io = |source| BackgroundError::Io {
            path: path.display().to_string(),
            source,
        };
        let mut f = atomic_write_file::AtomicWriteFile::open(path).map_err(io)?;
        let mut bytes = Vec::with_capacity(13 + 4 * self.depth.len());
        bytes.extend_from_slice(MAGIC);
        bytes.push(VERSION);
        bytes.extend_from_slice(&(self.width as u32).to_le_bytes());
        bytes.extend_from_slice(&(self.height as u32).to_le_bytes());
        for z in &self.depth {
            bytes.extend_from_slice(&z.to_le_bytes());
        }
        f.write_all(&bytes).map_err(io)?;
        f.commit().map_err(io)
    }

    /// Loads a file written by [`Background::save`].
    ///
    /// # Errors
    /// [`BackgroundError::Io`], or [`BackgroundError::Format`] naming what is wrong.
    pub fn load(path: &Path) -> Result<Background, BackgroundError> {
        let p = path.display().to_string();
        let mut bytes = Vec::new();
        std::fs::File::open(path)
            .and_then(|mut f| f.read_to_end(&mut bytes))
            .map_err(|source| BackgroundError::Io {
                path: p.clone(),
                source,
            })?;
        let bad = |reason: String| BackgroundError::Format {
            path: p.clone(),
            reason,
        };
        if bytes.len() < 13 || &bytes[..4] != MAGIC {
            return Err(bad("not a ceiling-pose background (bad magic)".into()));
        }
        if bytes[4] != VERSION {
            return Err(bad(format!("unsupported version {}", bytes[4])));
        }
        let u32_at =
            |i: usize| u32::from_le_bytes([bytes[i], bytes[i + 1], bytes[i + 2], bytes[i + 3]]);
        let (w, h) = (u32_at(5) as usize, u32_at(9) as usize);
        if w == 0 || h == 0 || w > 4096 || h > 4096 {
            return Err(bad(format!("implausible size {w}x{h}")));
        }
        let want = 13 + 4 * w * h;
        if bytes.len() != want {
            return Err(bad(format!(
                "{} bytes, expected {want} for {w}x{h} (truncated?)",
                bytes.len()
            )));
        }
        let depth: Vec<f32> = bytes[13..]
            .chunks_exact(4)
            .map(|c| f32::from_le_bytes([c[0], c[1], c[2], c[3]]))
            .collect();
        if depth.iter().any(|z| !z.is_finite() || *z < 0.0) {
            return Err(bad("negative or non-finite depth".into()));
        }
        Ok(Background {
            width: w,
            height: h,
            depth,
        })
    }
}

/// How the background adapts to the room changing.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct AdaptConfig {
    /// A pixel's new reading must hold this long to become its background, us.
    pub after_us: u64,
    /// Readings within this of the background are the background, m.
    pub min_change_m: f32,
    /// Readings within this of each other are the same new surface, m.
    pub steady_m: f32,
    /// Pixels this close to a person's bounding box do not adapt, pixels.
    pub person_margin: usize,
}

impl Default for AdaptConfig {
    fn default() -> Self {
        AdaptConfig {
            after_us: 120_000_000,
            min_change_m: 0.06,
            steady_m: 0.03,
            person_margin: 4,
        }
    }
}

/// Adapts a [`Background`] to lasting changes of the room, frame by frame (module docs).
#[derive(Debug, Clone)]
pub struct BackgroundAdapter {
    cfg: AdaptConfig,
    /// Per pixel: the new surface's running depth (0: none), and since when it holds.
    candidate: Vec<(f32, u64)>,
    blocked: Vec<bool>,
}

impl BackgroundAdapter {
    /// An adapter with `cfg`.
    pub fn new(cfg: AdaptConfig) -> Self {
        BackgroundAdapter {
            cfg,
            candidate: Vec::new(),
            blocked: Vec::new(),
        }
    }

    /// Takes one frame at unit time `now_us` (the frame's size is the background's) with the
    /// bounding boxes of the people found in it; returns how many pixels took a new
    /// background.
    pub fn observe(
        &mut self,
        bg: &mut Background,
        depth: &[f32],
        people: &[(usize, usize, usize, usize)],
        now_us: u64,
    ) -> usize {
        let (w, h) = (bg.width, bg.height);
        if depth.len() != w * h || bg.depth.len() != w * h {
            return 0;
        }
        if self.candidate.len() != w * h {
            self.candidate = vec![(0.0, 0); w * h];
            self.blocked = vec![false; w * h];
        }
        self.blocked.fill(false);
        let m = self.cfg.person_margin;
        for &(u0, v0, u1, v1) in people {
            let (u0, v0) = (u0.saturating_sub(m), v0.saturating_sub(m));
            let (u1, v1) = ((u1 + m).min(w - 1), (v1 + m).min(h - 1));
            for v in v0..=v1 {
                self.blocked[v * w + u0..=v * w + u1].fill(true);
            }
        }
        let mut changed = 0;
        for (i, (&z, b)) in depth.iter().zip(bg.depth.iter_mut()).enumerate() {
            let c = &mut self.candidate[i];
            let reading = z > 0.0 && z.is_finite();
            if self.blocked[i] || !reading || (*b > 0.0 && (z - *b).abs() < self.cfg.min_change_m) {
                *c = (0.0, 0);
                continue;
            }
            if c.0 > 0.0 && (z - c.0).abs() < self.cfg.steady_m {
                c.0 += 0.05 * (z - c.0);
                if now_us.saturating_sub(c.1) >= self.cfg.after_us {
                    *b = c.0;
                    *c = (0.0, 0);
                    changed += 1;
                }
            } else {
                *c = (z, now_us);
            }
        }
        changed
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_passer_by_does_not_enter_the_background() {
        let (w, h) = (4, 2);
        let mut l = BackgroundLearner::new(w, h);
        for i in 0..20 {
            let mut d = vec![3.0f32; w * h];
            d[7] = 0.0; // never reads
            if i < 5 {
                d[0] = 1.2; // someone stands there for a quarter of the time
            }
            if i % 2 == 0 {
                d[1] = 0.0; // reads half the time
            }
            l.add(&d, w, h).unwrap();
        }
        let bg = l.finish().unwrap();
        assert_eq!(bg.depth[0], 3.0);
        assert_eq!(bg.depth[1], 3.0);
        assert_eq!(bg.depth[7], 0.0);
        assert!(l.add(&[0.0; 3], 3, 1).is_err());
    }

    #[test]
    fn save_load_round_trip_and_bad_files_are_named() {
        let dir = tempfile::tempdir().unwrap();
        let bg = Background {
            width: 3,
            height: 2,
            depth: vec![1.0, 2.0, 0.0, 3.5, 2.25, 4.0],
        };
        let p = dir.path().join("bg.bin");
        bg.save(&p).unwrap();
        assert_eq!(Background::load(&p).unwrap(), bg);
        let bytes = std::fs::read(&p).unwrap();
        std::fs::write(&p, &bytes[..bytes.len() - 3]).unwrap();
        let e = Background::load(&p).unwrap_err().to_string();
        assert!(e.contains("truncated"), "{e}");
        std::fs::write(&p, b"nonsense-bytes-here").unwrap();
        let e = Background::load(&p).unwrap_err().to_string();
        assert!(e.contains("bad magic"), "{e}");
        let e = Background::load(&dir.path().join("missing"))
            .unwrap_err()
            .to_string();
        assert!(e.contains("missing"), "{e}");
    }

    fn room(w: usize, h: usize) -> Background {
        Background {
            width: w,
            height: h,
            depth: vec![2.8; w * h],
        }
    }

    #[test]
    fn a_lasting_change_is_learned_after_its_time_and_a_passing_one_never() {
        let (w, h) = (40, 30);
        let mut bg = room(w, h);
        let mut a = BackgroundAdapter::new(AdaptConfig {
            after_us: 10_000_000,
            ..AdaptConfig::default()
        });
        // A chair taken away: the floor under it (2.8 m) now reads where the seat (2.35 m)
        // was, at pixels 0..4 of row 0; a bag (2.6 m) put down at pixel 10.
        for z in &mut bg.depth[..4] {
            *z = 2.35;
        }
        let mut frame = vec![2.8; w * h];
        frame[10] = 2.6;
        let mut t = 0;
        let mut changed = 0;
        while t < 9_900_000 {
            changed += a.observe(&mut bg, &frame, &[], t);
            t += 100_000;
        }
        assert_eq!(changed, 0, "not before its time");
        for t in [10_000_000, 10_100_000] {
            changed += a.observe(&mut bg, &frame, &[], t);
        }
        assert_eq!(changed, 5);
        assert!(
            bg.depth[..4].iter().all(|z| (z - 2.8).abs() < 0.01),
            "{:?}",
            &bg.depth[..4]
        );
        assert!((bg.depth[10] - 2.6).abs() < 0.01);
        // Someone walking through (a reading that keeps changing) changes nothing.
        let before = bg.clone();
        for k in 0..300u64 {
            let mut f = vec![2.8; w * h];
            f[100 + (k as usize % 50)] = 1.2;
            f[10] = 2.6;
            a.observe(&mut bg, &f, &[], 11_000_000 + k * 100_000);
        }
        assert_eq!(bg, before);
    }

    #[test]
    fn a_person_lying_still_never_becomes_background() {
        let (w, h) = (40, 30);
        let mut bg = room(w, h);
        let a_cfg = AdaptConfig {
            after_us: 1_000_000,
            ..AdaptConfig::default()
        };
        let mut a = BackgroundAdapter::new(a_cfg);
        // A patient on a bed, pixels (10..20, 10..15), perfectly still for an hour, found as a
        // person every frame; a reading next to the box's edge (within the margin) too.
        let mut frame = vec![2.8; w * h];
        for v in 10..=15 {
            for u in 10..=20 {
                frame[v * w + u] = 2.1;
            }
        }
        frame[9 * w + 8] = 2.2;
        for k in 0..3600u64 {
            assert_eq!(
                a.observe(&mut bg, &frame, &[(10, 10, 20, 15)], k * 1_000_000),
                0
            );
        }
        assert_eq!(bg, room(w, h));
    }
}
