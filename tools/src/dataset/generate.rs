//! Synthetic ITOP sets: subjects, set specifications, the streaming generator and writing to
//! disk.
//!
//! This module owns how the world's frames become a *dataset*:
//!
//! - **Subjects.** Like ITOP's 20 people, a set is recorded from a fixed pool of subjects, each
//!   with an id (ITOP's two-digit person id), a body shape, a personal pose style and a look
//!   (hair, skin, clothes: `world::look`). Subject `id`'s shape, style and then look come from
//!   the ChaCha8 stream `id` of the pool's shape seed, so the
//!   same id is the same person in every view and every run, and pools with disjoint id
//!   ranges share no person. Statures are stratified over the range (one stratum per subject,
//!   in a seeded order), so even a small pool covers the whole range evenly.
//! - **Frames.** Frame `i` of a set shows subject `pool[i % n]` (frame number `i / n`, id
//!   `PP_FFFFF`) in a scene drawn from the ChaCha8 stream `i` of the set's frame seed, exactly
//!   as [`crate::world::generate_frame`] draws it, with the subject's body (look included) and style put in
//!   (the scene's own body draw is made at the subject's stature, so the camera and room fit).
//!   Frames are independent: any range can be made in any order, in parallel, bit for bit
//!   the same.
//! - **Segmentation** keeps the subject's part labels only; bystanders and furniture are
//!   background (-1), as in ITOP where the labels describe one person.
//! - [`Generator::stream`] yields batches for training without disk (rayon inside a batch);
//!   [`write_set_files`] writes a set with the generator and the HDF5 writer overlapped.

use std::ops::Range;
use std::path::{Path, PathBuf};
use std::sync::mpsc;
use std::time::Instant;

use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;
use rayon::prelude::*;

use super::itop::{format_id, ItopFrame, ItopWriter, WriteOptions};
use super::{set_paths, DatasetError, Split, HEIGHT, PIXELS, WIDTH};
use crate::world::body::{Body, BodyShape, ShapeRanges, NUM_JOINTS};
use crate::world::camera::View;
use crate::world::labels::ValidityRule;
use crate::world::look::Look;
use crate::world::pose::{Pose, POSE_DOF};
use crate::world::scene::{SceneConfig, SceneSpec};
use crate::world::sensor::{Sensor, SensorParams};
use crate::world::Sample;

/// Shape seed of the default subject pools (also synthetic-v2's).
pub const DEFAULT_SHAPE_SEED: u64 = 0x5EED_5A9E_0000_0001;
/// Subject ids of training sets.
pub const TRAIN_SUBJECTS: Range<u8> = 0..80;
/// Subject ids of test sets: disjoint from [`TRAIN_SUBJECTS`].
pub const TEST_SUBJECTS: Range<u8> = 80..100;

/// One person of a pool.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Subject {
    /// ITOP person id (0..=99).
    pub id: u8,
    /// Body shape.
    pub body: Body,
    /// Personal style: an offset added to every pose (see `scene::Actor::style`).
    pub style: [f32; POSE_DOF],
}

/// A pool of subjects.
#[derive(Debug, Clone, PartialEq)]
pub struct SubjectPool {
    /// Ids (at most 100, since ITOP ids have two digits).
    pub ids: Range<u8>,
    /// Seed of the shape streams.
    pub shape_seed: u64,
    /// Shape ranges.
    pub shapes: ShapeRanges,
    /// Style spread (1 = natural person-to-person spread).
    pub style: f32,
}

impl SubjectPool {
    /// The default pool of a split: ids [`TRAIN_SUBJECTS`] or [`TEST_SUBJECTS`], adult shapes.
    pub fn for_split(split: Split, shape_seed: u64) -> Self {
        Self {
            ids: match split {
                Split::Train => TRAIN_SUBJECTS,
                Split::Test => TEST_SUBJECTS,
            },
            shape_seed,
            shapes: ShapeRanges::adults(),
            style: 1.0,
        }
    }

    /// The subjects, in id order.
    pub fn subjects(&self) -> Result<Vec<Subject>, DatasetError> {
        if self.ids.is_empty() || self.ids.end > 100 {
            return Err(DatasetError::Invalid(format!(
                "subject ids {:?}; expected a non-empty range within 0..100",
                self.ids
            )));
        }
        let n = self.ids.len();
        // Seeded order of the stature strata.
        let mut order: Vec<usize> = (0..n).collect();
        let mut perm_rng = ChaCha8Rng::seed_from_u64(self.shape_seed);
        perm_rng.set_stream(u64::MAX);
        for i in (1..n).rev() {
            order.swap(i, perm_rng.random_range(0..=i));
        }
        let (lo, hi) = self.shapes.stature;
        self.ids
            .clone()
            .zip(order)
            .map(|(id, stratum)| {
                let mut rng = ChaCha8Rng::seed_from_u64(self.shape_seed);
                rng.set_stream(u64::from(id));
                let mut shape = BodyShape::random(&mut rng, &self.shapes);
                let u: f32 = rng.random_range(0.0..1.0);
                shape.stature = self
                    .shapes
                    .stature_of(lo + (hi - lo) * (stratum as f32 + u) / n as f32);
                let body = Body::new(shape)?;
                let neutral = Pose::standing();
                let (a, b) = (
                    neutral.perturbed(&mut rng, self.style).to_array(),
                    neutral.to_array(),
                );
                let mut style = [0.0; POSE_DOF];
                for i in 0..POSE_DOF {
                    style[i] = a[i] - b[i];
                }
                // Drawn last, so shapes and styles are what they were before people had looks.
                let body = Body {
                    look: Look::random(&mut rng),
                    ..body
                };
                Ok(Subject { id, body, style })
            })
            .collect()
    }
}

/// Everything that defines a synthetic set.
#[derive(Debug, Clone, PartialEq)]
pub struct SetSpec {
    /// View (file names and rig).
    pub view: View,
    /// Split (file names).
    pub split: Split,
    /// Number of frames.
    pub frames: usize,
    /// Seed of the per-frame scene streams.
    pub frame_seed: u64,
    /// What scenes are drawn from (its `view` should equal [`Self::view`]).
    pub scene: SceneConfig,
    /// Sensor model.
    pub sensor: SensorParams,
    /// `is_valid` rule.
    pub rule: ValidityRule,
    /// Subjects.
    pub subjects: SubjectPool,
}

impl SetSpec {
    /// The default set of a view and split: the world's default scenes, sensor (model rev 1,
    /// [`SensorParams::default`]) and validity rule, the split's default subject pool with
    /// [`DEFAULT_SHAPE_SEED`].
    pub fn new(view: View, split: Split, frames: usize, frame_seed: u64) -> Self {
        Self {
            view,
            split,
            frames,
            frame_seed,
            scene: SceneConfig::new(view),
            sensor: SensorParams::default(),
            rule: ValidityRule::default(),
            subjects: SubjectPool::for_split(split, DEFAULT_SHAPE_SEED),
        }
    }

    /// The set with the subjects' and the scenes' bodies drawn from `shapes` (e.g.
    /// [`ShapeRanges::synthetic_v2`] for synthetic-v2's bodies).
    pub fn with_shapes(mut self, shapes: ShapeRanges) -> Self {
        self.scene.shapes = shapes;
        self.subjects.shapes = shapes;
        self
    }
}

/// Generates frame `index` under `seed` like [`crate::world::generate_frame`], with
/// `subject`'s body and style for person 0 (`None`: exactly `generate_frame`).
pub fn subject_frame(
    cfg: &SceneConfig,
    sensor: &Sensor,
    rule: &ValidityRule,
    seed: u64,
    index: u64,
    subject: Option<&Subject>,
) -> Result<Sample, DatasetError> {
    let (spec, mut rng) = subject_scene(cfg, seed, index, subject)?;
    Ok(crate::world::sample_of(&spec, sensor, rule, &mut rng)?)
}

/// The scene of [`subject_frame`] before it is rendered, and the frame's random stream as
/// the scene draw leaves it (the sensor noise seed is its next draw). The subject's labels
/// are a rigid move of `spec.scene_at(0.0).people[0].joints`, so label statistics need no
/// render.
pub fn subject_scene(
    cfg: &SceneConfig,
    seed: u64,
    index: u64,
    subject: Option<&Subject>,
) -> Result<(SceneSpec, ChaCha8Rng), DatasetError> {
    let mut rng = ChaCha8Rng::seed_from_u64(seed);
    rng.set_stream(index);
    let looks = &mut crate::world::look_rng(seed, index);
    let spec = match subject {
        None => {
            let mut spec = SceneSpec::random(&mut rng, cfg)?;
            spec.dress(looks);
            spec
        }
        Some(s) => {
            // Draw the scene for a body of the subject's stature, so the camera aim and the
            // room fit the subject, then put the subject in.
            let st = s.body.shape.stature;
            let mut c = cfg.clone();
            c.shapes.stature = (st, st);
            let mut spec = SceneSpec::random(&mut rng, &c)?;
            spec.dress(looks);
            let a = spec
                .actors
                .first_mut()
                .ok_or_else(|| DatasetError::Invalid("scene without a subject".into()))?;
            // The subject's own body, look included.
            a.body = s.body;
            a.style = s.style;
            spec
        }
    };
    Ok((spec, rng))
}

/// Converts a 320 x 240 sample to an ITOP frame with `id`.
pub fn itop_frame(sample: &Sample, id: String) -> Result<ItopFrame, DatasetError> {
    let k = sample.camera.intrinsics;
    if k.width != WIDTH || k.height != HEIGHT || sample.depth.len() != PIXELS {
        return Err(DatasetError::Invalid(format!(
            "a {}x{} frame; the ITOP layout is {WIDTH}x{HEIGHT}",
            k.width, k.height
        )));
    }
    let subject = sample.scene.people.first().map_or(1, |p| p.instance);
    let l = &sample.labels;
    let mut world = [[0.0f32; 3]; NUM_JOINTS];
    for (w, p) in world.iter_mut().zip(&l.real_world) {
        *w = [p.x, p.y, p.z];
    }
    Ok(ItopFrame {
        id,
        depth: sample.depth.clone(),
        is_valid: l.is_valid,
        visible_joints: l.visible,
        image_coordinates: l.image_px,
        real_world_coordinates: world,
        segmentation: sample
            .render
            .part
            .iter()
            .zip(&sample.render.instance)
            .map(|(&p, &i)| if i == subject { p } else { -1 })
            .collect(),
    })
}

/// Makes the frames of a [`SetSpec`] (or any index beyond it, for endless streams).
#[derive(Debug, Clone)]
pub struct Generator {
    spec: SetSpec,
    sensor: Sensor,
    subjects: Vec<Subject>,
}

impl Generator {
    /// Builds the subjects and sensor of a set.
    pub fn new(spec: SetSpec) -> Result<Self, DatasetError> {
        let subjects = spec.subjects.subjects()?;
        spec.scene.intrinsics.validate()?;
        Ok(Self {
            sensor: Sensor::new(spec.sensor),
            spec,
            subjects,
        })
    }

    /// The specification.
    pub fn spec(&self) -> &SetSpec {
        &self.spec
    }

    /// The subject pool.
    pub fn subjects(&self) -> &[Subject] {
        &self.subjects
    }

    /// The subject and ITOP id of frame `index`.
    pub fn subject_of(&self, index: u64) -> (&Subject, String) {
        let n = self.subjects.len() as u64;
        let s = &self.subjects[(index % n) as usize];
        (s, format_id(s.id, ((index / n) % 100_000) as u32))
    }

    /// The world sample of frame `index` (render, scene and labels included).
    pub fn sample(&self, index: u64) -> Result<Sample, DatasetError> {
        let (s, _) = self.subject_of(index);
        subject_frame(
            &self.spec.scene,
            &self.sensor,
            &self.spec.rule,
            self.spec.frame_seed,
            index,
            Some(s),
        )
    }

    /// The scene of frame `index` before rendering (see [`subject_scene`]).
    pub fn scene(&self, index: u64) -> Result<SceneSpec, DatasetError> {
        let (s, _) = self.subject_of(index);
        let (spec, _) = subject_scene(&self.spec.scene, self.spec.frame_seed, index, Some(s))?;
        Ok(spec)
    }

    /// Frame `index` in ITOP form.
    pub fn frame(&self, index: u64) -> Result<ItopFrame, DatasetError> {
        let (_, id) = self.subject_of(index);
        itop_frame(&self.sample(index)?, id)
    }

    /// Frames `range`, made in parallel, in index order.
    pub fn batch(&self, range: Range<u64>) -> Result<Vec<ItopFrame>, DatasetError> {
        range
            .into_par_iter()
            .map(|i| self.frame(i))
            .collect::<Result<Vec<_>, _>>()
    }

    /// Frames `range` in batches of `batch` frames (the last may be shorter).
    pub fn stream(&self, range: Range<u64>, batch: usize) -> FrameStream {
        FrameStream {
            gen: self.clone(),
            next: range.start,
            end: range.end,
            batch: batch.max(1) as u64,
        }
    }
}

/// Batches of generated frames for training without disk: an iterator over
/// `Result<Vec<ItopFrame>>`, each batch made in parallel, the same for the same seed.
#[derive(Debug, Clone)]
pub struct FrameStream {
    gen: Generator,
    next: u64,
    end: u64,
    batch: u64,
}

impl Iterator for FrameStream {
    type Item = Result<Vec<ItopFrame>, DatasetError>;

    fn next(&mut self) -> Option<Self::Item> {
        if self.next >= self.end {
            return None;
        }
        let stop = self.end.min(self.next.saturating_add(self.batch));
        let r = self.gen.batch(self.next..stop);
        self.next = stop;
        if r.is_err() {
            // Stop after an error rather than yielding more batches past it.
            self.next = self.end;
        }
        Some(r)
    }
}

/// What [`write_set_files`] did.
#[derive(Debug, Clone, PartialEq)]
pub struct WriteReport {
    /// Frames written.
    pub frames: usize,
    /// Frames with `is_valid`.
    pub valid: usize,
    /// Wall time, seconds.
    pub seconds: f64,
    /// The depth-map file.
    pub depth_path: PathBuf,
    /// The labels file.
    pub labels_path: PathBuf,
    /// Size of the depth-map file, bytes.
    pub depth_bytes: u64,
    /// Size of the labels file, bytes.
    pub labels_bytes: u64,
}

/// Frames per batch of [`write_set_files`].
pub const WRITE_BATCH: usize = 64;

/// Generates and writes the set `spec` to `dir` as `ITOP_{view}_{split}_*.h5`, calling
/// `progress` with the number of frames written after each batch. Generation (rayon) and
/// the HDF5 writer run overlapped.
pub fn write_set_files(
    spec: &SetSpec,
    dir: &Path,
    opts: WriteOptions,
    progress: &mut dyn FnMut(usize),
) -> Result<WriteReport, DatasetError> {
    let gen = Generator::new(spec.clone())?;
    let n = spec.frames;
    if n > gen.subjects().len() * 100_000 {
        return Err(DatasetError::Invalid(format!(
            "{n} frames of {} subjects: ITOP ids (PP_FFFFF) allow 100000 frames per subject",
            gen.subjects().len()
        )));
    }
    let start = Instant::now();
    let mut writer = ItopWriter::create_dir(dir, spec.view, spec.split, n, opts)?;
    let mut valid = 0;
    std::thread::scope(|scope| -> Result<(), DatasetError> {
        let (tx, rx) = mpsc::sync_channel::<Result<Vec<ItopFrame>, DatasetError>>(2);
        let gen = &gen;
        scope.spawn(move || {
            for batch in gen.stream(0..n as u64, WRITE_BATCH) {
                let failed = batch.is_err();
                if tx.send(batch).is_err() || failed {
                    break;
                }
            }
        });
        for batch in rx {
            let batch = batch?;
            valid += batch.iter().filter(|f| f.is_valid).count();
            writer.append(&batch)?;
            progress(writer.written());
        }
        Ok(())
    })?;
    writer.finish()?;
    let (depth_path, labels_path) = set_paths(dir, spec.view, spec.split);
    let size = |p: &Path| std::fs::metadata(p).map(|m| m.len()).unwrap_or(0);
    Ok(WriteReport {
        frames: n,
        valid,
        seconds: start.elapsed().as_secs_f64(),
        depth_bytes: size(&depth_path),
        labels_bytes: size(&labels_path),
        depth_path,
        labels_path,
    })
}
