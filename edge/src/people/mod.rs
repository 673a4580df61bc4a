//! Finding the people in a depth frame: background model, depth-difference foreground,
//! depth-continuous connected components, and for the ceiling view the split of people standing
//! close together. Each person found gets its own run of the pose model, with the mean pose
//! placed at the centroid of their points.
//!
//! - [`background`]: the empty scene, learned at start-up or loaded from a file.
//! - [`foreground`]: the nearer-than-background mask and its cleaning.
//! - [`components`]: depth-aware connected components.
//! - [`floor`]: the floor plane in the empty scene, for heights that a mattress must not fool.
//! - [`split`]: one region per head, seen from above.

pub mod background;
pub mod components;
pub mod floor;
pub mod foreground;
pub mod split;

use std::sync::OnceLock;

use background::{Background, BackgroundError};
use floor::Floor;
use foreground::Margin;
use split::SplitConfig;

use crate::image::{Camera, DepthImage};

/// What the finder looks for.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct FinderConfig {
    /// Foreground margin against the background.
    pub margin: Margin,
    /// Nearest usable reading, metres.
    pub near: f32,
    /// Furthest usable reading, metres.
    pub far: f32,
    /// Smallest person, as surface area seen by the sensor, square metres (a head and
    /// shoulders from above is about 0.1).
    pub min_area: f32,
    /// Split regions holding several heads (ceiling view); `None` for the front view.
    pub split: Option<SplitConfig>,
    /// Gaps of no reading up to about `2 bridge_reach - 1` pixels wide inside the foreground
    /// do not cut a region ([`foreground::bridge_holes`]); 0 = off.
    pub bridge_reach: usize,
}

impl FinderConfig {
    /// Defaults for a ceiling unit.
    pub fn ceiling() -> Self {
        FinderConfig {
            margin: Margin::default(),
            near: 0.4,
            far: 6.0,
            min_area: 0.05,
            split: Some(SplitConfig::default()),
            bridge_reach: 2,
        }
    }

    /// Defaults for a front (wall-mounted) unit.
    pub fn front() -> Self {
        FinderConfig {
            split: None,
            min_area: 0.08,
            ..FinderConfig::ceiling()
        }
    }
}

/// The region of one person found in a frame: where the pose model places its start.
#[derive(Debug, Clone, PartialEq)]
pub struct Region {
    /// Row-major pixel indices of the person's points.
    pub pixels: Vec<usize>,
    /// Centroid of their points, camera frame, metres.
    pub centroid: [f32; 3],
    /// Surface area seen by the sensor, square metres.
    pub area: f32,
    /// Bounding box in pixels: (u_min, v_min, u_max, v_max), inclusive.
    pub bbox: (usize, usize, usize, usize),
}

/// The finder: a background plus settings.
#[derive(Debug, Clone)]
pub struct PeopleFinder {
    /// Settings.
    pub config: FinderConfig,
    /// The empty scene.
    pub background: Background,
    /// The floor in `background`, fitted at the first frame (it needs the camera) and kept:
    /// the background's slow adaptation moves furniture, not the floor.
    floor: OnceLock<(Camera, Option<Floor>)>,
}

impl PeopleFinder {
    /// A finder against `background`.
    pub fn new(config: FinderConfig, background: Background) -> Self {
        PeopleFinder {
            config,
            background,
            floor: OnceLock::new(),
        }
    }

    /// The floor of the background seen through `camera`, if it holds one.
    pub fn floor(&self, camera: &Camera) -> Option<Floor> {
        let bg = &self.background;
        let fit = || Floor::fit(&bg.depth, bg.width, camera);
        match self.floor.get_or_init(|| (*camera, fit())) {
            (c, f) if c == camera => *f,
            // Another camera than the first frame's: fitted afresh, not kept.
            _ => fit(),
        }
    }

    /// The region of each person in `image`, largest first.
    ///
    /// # Errors
    /// [`BackgroundError::Size`] if the image's size differs from the background's.
    pub fn find(&self, image: &DepthImage) -> Result<Vec<Region>, BackgroundError> {
        let (depth, width, height) = (image.metres(), image.width(), image.height());
        let camera = &image.camera();
        let bg = &self.background;
        if width != bg.width || height != bg.height {
            return Err(BackgroundError::Size {
                w: bg.width,
                h: bg.height,
                got_w: width,
                got_h: height,
            });
        }
        let c = &self.config;
        let raw = foreground::mask(depth, bg, &c.margin, c.near, c.far);
        let mask = foreground::open3(&raw, width, height);
        // Components across narrow gaps of no reading (IR-dark clothes and hair), then the
        // bridged pixels are dropped: a region holds only pixels the sensor measured.
        let (bridged, bridged_depth) =
            foreground::bridge_holes(&mask, depth, width, height, c.bridge_reach);
        let (mut labels, n) = components::label(&bridged, &bridged_depth, width, height);
        for (l, &m) in labels.iter_mut().zip(&mask) {
            if !m {
                *l = u32::MAX;
            }
        }
        let regions = match &c.split {
            Some(s) => {
                let floor = self.floor(camera);
                let view = split::View {
                    depth,
                    background: &bg.depth,
                    width,
                    camera,
                    floor: floor.as_ref(),
                };
                split::merge_fragments(&labels, n, &view, s)
            }
            None => {
                let mut regions: Vec<Vec<usize>> = vec![Vec::new(); n];
                for (p, &l) in labels.iter().enumerate() {
                    if l != u32::MAX {
                        regions[l as usize].push(p);
                    }
                }
                regions
            }
        };
        let area_of = |px: &[usize]| -> f32 {
            px.iter()
                .map(|&p| (depth[p] / camera.fx) * (depth[p] / camera.fy))
                .sum()
        };
        let mut people = Vec::new();
        for region in regions {
            if area_of(&region) < c.min_area {
                continue;
            }
            let parts = match &c.split {
                Some(s) => split::split(&region, depth, &bg.depth, width, camera, s),
                None => vec![region],
            };
            for px in parts {
                let area = area_of(&px);
                if area < c.min_area {
                    continue;
                }
                people.push(to_region(px, area, depth, width, camera));
            }
        }
        people.sort_by(|a, b| b.area.total_cmp(&a.area));
        Ok(people)
    }
}

fn to_region(pixels: Vec<usize>, area: f32, depth: &[f32], w: usize, camera: &Camera) -> Region {
    let mut sum = [0f64; 3];
    let mut bbox = (usize::MAX, usize::MAX, 0, 0);
    for &p in &pixels {
        let (u, v) = (p % w, p / w);
        let q = camera.unproject(u as f32, v as f32, depth[p]);
        for (s, c) in sum.iter_mut().zip(q) {
            *s += f64::from(c);
        }
        bbox = (bbox.0.min(u), bbox.1.min(v), bbox.2.max(u), bbox.3.max(v));
    }
    let n = pixels.len().max(1) as f64;
    Region {
        centroid: sum.map(|s| (s / n) as f32),
        area,
        bbox,
        pixels,
    }
}
