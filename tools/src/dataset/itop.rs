//! The ITOP HDF5 layout: reader and writer.
//!
//! This module owns the two files of one ITOP set and nothing else:
//!
//! | file | dataset | shape | written as | read from |
//! |---|---|---|---|---|
//! | `*_depth_map.h5` | `data` | (N, 240, 320) | float16, metres | any float |
//! | | `id` | (N,) | fixed 8-byte ASCII `PP_FFFFF` | fixed or variable-length ASCII/UTF-8 |
//! | `*_labels.h5` | `id` | (N,) | as above | as above |
//! | | `is_valid` | (N,) | uint8 0/1 | any integer or boolean |
//! | | `visible_joints` | (N, 15) | uint8 0/1 | any integer or boolean |
//! | | `image_coordinates` | (N, 15, 2) | int64 (u, v) | any integer, or float (rounded) |
//! | | `real_world_coordinates` | (N, 15, 3) | float32, metres | any float |
//! | | `segmentation` | (N, 240, 320) | int8, -1 = background | any integer in -1..=127 |
//!
//! The reader accepts every dtype real ITOP files use (float16 `data`, byte-string ids) and
//! the common variants other tools write; whatever it cannot interpret, and a file that is
//! missing, truncated or not HDF5, a missing dataset, a wrong rank or shape, frame counts that
//! differ between datasets or between the two files, and ids that differ between the two
//! files, is a [`DatasetError`] naming the file, the dataset and what was expected. Nothing
//! here panics on bad input.
//!
//! The depth-map file's part of the reader (opening, `data` and `id`, the dtype checks and
//! their errors) is `edge::source::itop` (edge's `itop` feature): the unit replays ITOP files
//! with it, and this module builds the labelled set on it, converting its errors into
//! [`DatasetError`]s with the same file, dataset and words.
//!
//! Non-zero `is_valid` and `visible_joints` values read as `true`. The writer chunks the large
//! datasets one frame per chunk (fast random access for training) and compresses them with
//! HDF5's shuffle and deflate filters (see [`WriteOptions`]).

use std::ops::Range;
use std::path::{Path, PathBuf};

use edge::source::itop::{
    check, open_file, read_err, read_floats, read_ints, read_strings, Checked, Class, DepthMapFile,
    Expect, ItopError, DATA, ID,
};
use half::f16;
use hdf5::types::FixedAscii;
use ndarray::{s, Array1, Array2, Array3};

use super::{set_paths, DatasetError, Split, HEIGHT, PIXELS, WIDTH};
use crate::world::body::NUM_JOINTS;
use crate::world::camera::View;

/// Longest `id` string the reader accepts, bytes.
pub use edge::source::itop::MAX_ID_LEN;
/// Length of the ids the writer writes (`PP_FFFFF`).
pub const ID_LEN: usize = 8;

/// One labelled frame in ITOP's layout.
#[derive(Debug, Clone, PartialEq)]
pub struct ItopFrame {
    /// `PP_FFFFF`: person id and frame number.
    pub id: String,
    /// Depth Z in metres, row-major 240 x 320, 0 = no reading.
    pub depth: Vec<f32>,
    /// Whether the frame is scored.
    pub is_valid: bool,
    /// Per-joint visibility.
    pub visible_joints: [bool; NUM_JOINTS],
    /// Integer pixel coordinates (u = column, v = row).
    pub image_coordinates: [[i32; 2]; NUM_JOINTS],
    /// Joints in the camera frame, metres.
    pub real_world_coordinates: [[f32; 3]; NUM_JOINTS],
    /// Row-major 240 x 320 body-part labels, -1 = background.
    pub segmentation: Vec<i8>,
}

impl ItopFrame {
    /// The frame as the writer stores it: depth rounded to float16 (and back to f32).
    pub fn f16_rounded(&self) -> Self {
        Self {
            depth: self
                .depth
                .iter()
                .map(|&z| f16::from_f32(z).to_f32())
                .collect(),
            ..self.clone()
        }
    }
}

/// Formats an ITOP id: two-digit person id, underscore, five-digit frame number.
pub fn format_id(person: u8, frame: u32) -> String {
    format!("{person:02}_{:05}", frame % 100_000)
}

/// Parses an ITOP id `PP_FFFFF` into (person, frame); `None` if it is not of that form.
pub fn parse_id(id: &str) -> Option<(u8, u32)> {
    let (p, f) = id.split_once('_')?;
    if p.len() != 2 || f.len() != 5 {
        return None;
    }
    if !p.bytes().chain(f.bytes()).all(|b| b.is_ascii_digit()) {
        return None;
    }
    Some((p.parse().ok()?, f.parse().ok()?))
}

impl From<ItopError> for DatasetError {
    fn from(e: ItopError) -> Self {
        match e {
            ItopError::File { file, problem } => DatasetError::File { file, problem },
            ItopError::Dataset {
                file,
                dataset,
                problem,
            } => DatasetError::Dataset {
                file,
                dataset,
                problem,
            },
            ItopError::Invalid(m) => DatasetError::Invalid(m),
        }
    }
}

const IS_VALID: Expect = Expect {
    name: "is_valid",
    class: Class::Int,
    tail: &[],
};
const VISIBLE: Expect = Expect {
    name: "visible_joints",
    class: Class::Int,
    tail: &[NUM_JOINTS],
};
const IMAGE: Expect = Expect {
    name: "image_coordinates",
    class: Class::Number,
    tail: &[NUM_JOINTS, 2],
};
const WORLD: Expect = Expect {
    name: "real_world_coordinates",
    class: Class::Float,
    tail: &[NUM_JOINTS, 3],
};
const SEGMENTATION: Expect = Expect {
    name: "segmentation",
    class: Class::Int,
    tail: &[HEIGHT, WIDTH],
};

/// Labels of one frame, without the segmentation (see [`ItopReader::labels`]).
#[derive(Debug, Clone, PartialEq)]
pub struct FrameLabels {
    /// The id.
    pub id: String,
    /// Whether the frame is scored.
    pub is_valid: bool,
    /// Per-joint visibility.
    pub visible_joints: [bool; NUM_JOINTS],
    /// Integer pixel coordinates (u, v).
    pub image_coordinates: [[i32; 2]; NUM_JOINTS],
    /// Joints in the camera frame, metres.
    pub real_world_coordinates: [[f32; 3]; NUM_JOINTS],
}

/// An opened, checked ITOP set (a depth-map file and its labels file).
///
/// Opening reads and checks every dataset's dtype and shape and reads the small label
/// arrays; depth maps and segmentations are read on demand by frame range, so a full
/// 40,000-frame real ITOP set does not have to fit in memory.
#[derive(Debug)]
pub struct ItopReader {
    depth_path: PathBuf,
    labels_path: PathBuf,
    /// The depth-map file, opened and checked by the unit's own reader (edge's `itop`
    /// feature), so training, evaluation and the unit's replay read depth the same way.
    depth: DepthMapFile,
    segmentation: hdf5::Dataset,
    labels: Vec<FrameLabels>,
}

impl ItopReader {
    /// Opens `ITOP_{view}_{split}_{depth_map,labels}.h5` in `dir`.
    pub fn open_dir(dir: &Path, view: View, split: Split) -> Result<Self, DatasetError> {
        let (d, l) = set_paths(dir, view, split);
        Self::open(&d, &l)
    }

    /// Opens a depth-map file and its labels file.
    pub fn open(depth_path: &Path, labels_path: &Path) -> Result<Self, DatasetError> {
        let depth = DepthMapFile::open(depth_path)?;
        let ids = depth.ids().to_vec();
        let (labels, segmentation) = read_labels_checked(labels_path, Some((&ids, depth_path)))?;
        Ok(Self {
            depth_path: depth_path.to_path_buf(),
            labels_path: labels_path.to_path_buf(),
            depth,
            segmentation,
            labels,
        })
    }

    /// Number of frames.
    pub fn len(&self) -> usize {
        self.labels.len()
    }

    /// Whether the set has no frames.
    pub fn is_empty(&self) -> bool {
        self.labels.is_empty()
    }

    /// The labels of every frame (without segmentations), in file order.
    pub fn labels(&self) -> &[FrameLabels] {
        &self.labels
    }

    /// Whether the depth file stores `data` as float16 (as ITOP does).
    pub fn depth_is_f16(&self) -> bool {
        self.depth.depth_is_f16()
    }

    fn check_range(&self, r: &Range<usize>) -> Result<(), DatasetError> {
        if r.start > r.end || r.end > self.len() {
            return Err(DatasetError::Invalid(format!(
                "frames {}..{} of {} ({} frames)",
                r.start,
                r.end,
                self.depth_path.display(),
                self.len()
            )));
        }
        Ok(())
    }

    /// Depth maps of frames `range` as f32 metres, row-major, `PIXELS` per frame.
    pub fn read_depth(&self, range: Range<usize>) -> Result<Vec<f32>, DatasetError> {
        self.check_range(&range)?;
        Ok(self.depth.read_depth(range)?)
    }

    /// Segmentations of frames `range`, row-major, `PIXELS` per frame.
    pub fn read_segmentation(&self, range: Range<usize>) -> Result<Vec<i8>, DatasetError> {
        self.check_range(&range)?;
        if range.is_empty() {
            return Ok(Vec::new());
        }
        let a: Array3<i16> = self
            .segmentation
            .read_slice(s![range.start..range.end, .., ..])
            .map_err(|e| read_err(&self.labels_path, SEGMENTATION.name, e))?;
        a.iter()
            .map(|&x| {
                i8::try_from(x).ok().filter(|&v| v >= -1).ok_or_else(|| {
                    DatasetError::dataset(
                        &self.labels_path,
                        SEGMENTATION.name,
                        format!("label {x}; expected -1 (background) or a part index 0..=127"),
                    )
                })
            })
            .collect()
    }

    /// Frames `range` with depth and segmentation.
    pub fn read_frames(&self, range: Range<usize>) -> Result<Vec<ItopFrame>, DatasetError> {
        let depth = self.read_depth(range.clone())?;
        let seg = self.read_segmentation(range.clone())?;
        Ok(self.labels[range]
            .iter()
            .zip(depth.chunks_exact(PIXELS).zip(seg.chunks_exact(PIXELS)))
            .map(|(l, (d, s))| ItopFrame {
                id: l.id.clone(),
                depth: d.to_vec(),
                is_valid: l.is_valid,
                visible_joints: l.visible_joints,
                image_coordinates: l.image_coordinates,
                real_world_coordinates: l.real_world_coordinates,
                segmentation: s.to_vec(),
            })
            .collect())
    }

    /// Every frame (small sets only: a frame takes about 400 KB in memory).
    pub fn read_all(&self) -> Result<Vec<ItopFrame>, DatasetError> {
        self.read_frames(0..self.len())
    }
}

/// Reads and checks a labels file on its own (every dataset's dtype and shape, one frame
/// count), for tools that compare labels without the depth maps.
pub fn read_labels(labels_path: &Path) -> Result<Vec<FrameLabels>, DatasetError> {
    Ok(read_labels_checked(labels_path, None)?.0)
}

/// The labels of `labels_path` and its segmentation dataset; with `depth`, the frame count
/// and ids must be the depth-map file's.
fn read_labels_checked(
    labels_path: &Path,
    depth: Option<(&[String], &Path)>,
) -> Result<(Vec<FrameLabels>, hdf5::Dataset), DatasetError> {
    let lf = open_file(labels_path)?;
    let id_set = check(&lf, labels_path, &ID)?;
    let n = depth.map_or(id_set.frames, |(ids, _)| ids.len());
    let same_count = |c: &Checked, name: &str| {
        if c.frames == n {
            return Ok(());
        }
        let whose = match depth {
            Some((_, d)) => format!("the frame count of `data` in {}", d.display()),
            None => format!("the frame count of `{}`", ID.name),
        };
        Err(DatasetError::dataset(
            labels_path,
            name,
            format!("{} frames; expected {n}, {whose}", c.frames),
        ))
    };
    same_count(&id_set, ID.name)?;
    let mut label_sets = vec![id_set];
    for e in [&IS_VALID, &VISIBLE, &IMAGE, &WORLD, &SEGMENTATION] {
        let c = check(&lf, labels_path, e)?;
        same_count(&c, e.name)?;
        label_sets.push(c);
    }
    let [lid, valid, vis, img, world, seg]: [Checked; 6] = label_sets
        .try_into()
        .map_err(|_| DatasetError::Invalid("internal: label dataset count".into()))?;
    let label_ids = read_strings(&lid, labels_path, ID.name)?;
    if let Some((ids, depth_path)) = depth {
        if let Some(i) = (0..n).find(|&i| ids[i] != label_ids[i]) {
            return Err(DatasetError::dataset(
                labels_path,
                ID.name,
                format!(
                    "frame {i} has id {:?}; expected {:?}, the same id as in {} (same frames, same order)",
                    label_ids[i],
                    ids[i],
                    depth_path.display()
                ),
            ));
        }
    }
    let valid = read_ints(&valid, labels_path, IS_VALID.name)?;
    let vis = read_ints(&vis, labels_path, VISIBLE.name)?;
    let img = read_ints(&img, labels_path, IMAGE.name)?;
    let world = read_floats(&world, labels_path, WORLD.name)?;
    let sizes_ok = label_ids.len() == n
        && valid.len() == n
        && vis.len() == n * NUM_JOINTS
        && img.len() == n * NUM_JOINTS * 2
        && world.len() == n * NUM_JOINTS * 3;
    if !sizes_ok {
        return Err(DatasetError::file(
            labels_path,
            "label datasets returned fewer values than their shapes say",
        ));
    }
    let mut labels = Vec::with_capacity(n);
    for (i, id) in label_ids.into_iter().enumerate() {
        let mut l = FrameLabels {
            id,
            is_valid: valid[i] != 0,
            visible_joints: [false; NUM_JOINTS],
            image_coordinates: [[0; 2]; NUM_JOINTS],
            real_world_coordinates: [[0.0; 3]; NUM_JOINTS],
        };
        for j in 0..NUM_JOINTS {
            l.visible_joints[j] = vis[i * NUM_JOINTS + j] != 0;
            for a in 0..2 {
                let v = img[(i * NUM_JOINTS + j) * 2 + a];
                l.image_coordinates[j][a] = i32::try_from(v).map_err(|_| {
                    DatasetError::dataset(
                        labels_path,
                        IMAGE.name,
                        format!("frame {i} joint {j}: {v} does not fit a 32-bit pixel index"),
                    )
                })?;
            }
            for a in 0..3 {
                l.real_world_coordinates[j][a] = world[(i * NUM_JOINTS + j) * 3 + a];
            }
        }
        labels.push(l);
    }
    Ok((labels, seg.ds))
}

/// HDF5 filters of the writer.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct WriteOptions {
    /// Deflate (gzip) level 0-9 for `data` and `segmentation`; `None` stores them raw.
    pub deflate: Option<u8>,
    /// Whether to apply the byte-shuffle filter before deflate.
    pub shuffle: bool,
}

impl Default for WriteOptions {
    /// Shuffle + deflate level 1: see docs/synthetic-v2.md for the measured speed and size.
    fn default() -> Self {
        Self {
            deflate: Some(1),
            shuffle: true,
        }
    }
}

/// Writes one ITOP set: create it with the frame count, [`append`](Self::append) frames in
/// order, then [`finish`](Self::finish) (which writes the ids and small label arrays and
/// checks that every frame was written). Files of a writer that is dropped unfinished are
/// incomplete.
#[derive(Debug)]
pub struct ItopWriter {
    depth_path: PathBuf,
    labels_path: PathBuf,
    depth_file: hdf5::File,
    labels_file: hdf5::File,
    data: hdf5::Dataset,
    segmentation: hdf5::Dataset,
    frames: usize,
    ids: Vec<FixedAscii<ID_LEN>>,
    is_valid: Vec<u8>,
    visible: Vec<u8>,
    image: Vec<i64>,
    world: Vec<f32>,
}

fn create_err(path: &Path, name: &str, e: hdf5::Error) -> DatasetError {
    DatasetError::dataset(path, name, format!("cannot create or write: {e}"))
}

impl ItopWriter {
    /// Creates `ITOP_{view}_{split}_{depth_map,labels}.h5` in `dir` (replacing them).
    pub fn create_dir(
        dir: &Path,
        view: View,
        split: Split,
        frames: usize,
        opts: WriteOptions,
    ) -> Result<Self, DatasetError> {
        std::fs::create_dir_all(dir)
            .map_err(|e| DatasetError::file(dir, format!("cannot create directory: {e}")))?;
        let (d, l) = set_paths(dir, view, split);
        Self::create(&d, &l, frames, opts)
    }

    /// Creates the two files of a set of `frames` frames (at least one).
    pub fn create(
        depth_path: &Path,
        labels_path: &Path,
        frames: usize,
        opts: WriteOptions,
    ) -> Result<Self, DatasetError> {
        if frames == 0 {
            return Err(DatasetError::Invalid(
                "an ITOP set needs at least one frame".into(),
            ));
        }
        if let Some(l) = opts.deflate {
            if l > 9 {
                return Err(DatasetError::Invalid(format!(
                    "deflate level {l}; expected 0-9"
                )));
            }
        }
        let create = |p: &Path| {
            hdf5::File::create(p)
                .map_err(|e| DatasetError::file(p, format!("cannot create HDF5 file: {e}")))
        };
        let depth_file = create(depth_path)?;
        let labels_file = create(labels_path)?;
        let image_shape = (frames, HEIGHT, WIDTH);
        let chunk = (1, HEIGHT, WIDTH);
        let mut b = depth_file.new_dataset::<f16>().chunk(chunk);
        if opts.shuffle {
            b = b.shuffle();
        }
        if let Some(l) = opts.deflate {
            b = b.deflate(l);
        }
        let data = b
            .shape(image_shape)
            .create(DATA.name)
            .map_err(|e| create_err(depth_path, DATA.name, e))?;
        let mut b = labels_file.new_dataset::<i8>().chunk(chunk);
        if opts.shuffle {
            b = b.shuffle();
        }
        if let Some(l) = opts.deflate {
            b = b.deflate(l);
        }
        let segmentation = b
            .shape(image_shape)
            .create(SEGMENTATION.name)
            .map_err(|e| create_err(labels_path, SEGMENTATION.name, e))?;
        Ok(Self {
            depth_path: depth_path.to_path_buf(),
            labels_path: labels_path.to_path_buf(),
            depth_file,
            labels_file,
            data,
            segmentation,
            frames,
            ids: Vec::with_capacity(frames),
            is_valid: Vec::with_capacity(frames),
            visible: Vec::with_capacity(frames * NUM_JOINTS),
            image: Vec::with_capacity(frames * NUM_JOINTS * 2),
            world: Vec::with_capacity(frames * NUM_JOINTS * 3),
        })
    }

    /// Frames written so far.
    pub fn written(&self) -> usize {
        self.ids.len()
    }

    /// Appends frames after those already written.
    pub fn append(&mut self, frames: &[ItopFrame]) -> Result<(), DatasetError> {
        let start = self.written();
        if start + frames.len() > self.frames {
            return Err(DatasetError::Invalid(format!(
                "{} frames appended to a set of {} that already has {start}",
                frames.len(),
                self.frames
            )));
        }
        if frames.is_empty() {
            return Ok(());
        }
        let mut ids = Vec::with_capacity(frames.len());
        for (k, f) in frames.iter().enumerate() {
            let i = start + k;
            if f.depth.len() != PIXELS || f.segmentation.len() != PIXELS {
                return Err(DatasetError::Invalid(format!(
                    "frame {i} ({}): {} depth and {} segmentation pixels; expected {PIXELS} each",
                    f.id,
                    f.depth.len(),
                    f.segmentation.len()
                )));
            }
            if let Some(x) = f.segmentation.iter().find(|&&x| x < -1) {
                return Err(DatasetError::Invalid(format!(
                    "frame {i} ({}): segmentation label {x}; expected -1 or a part index",
                    f.id
                )));
            }
            let id = FixedAscii::<ID_LEN>::from_ascii(f.id.as_bytes()).map_err(|_| {
                DatasetError::Invalid(format!(
                    "frame {i}: id {:?} is not ASCII of at most {ID_LEN} bytes",
                    f.id
                ))
            })?;
            ids.push(id);
        }
        let n = frames.len();
        let mut depth = Vec::with_capacity(n * PIXELS);
        let mut seg = Vec::with_capacity(n * PIXELS);
        for f in frames {
            depth.extend(f.depth.iter().map(|&z| f16::from_f32(z)));
            seg.extend_from_slice(&f.segmentation);
        }
        let shape = (n, HEIGHT, WIDTH);
        let sel = s![start..start + n, .., ..];
        let depth = Array3::from_shape_vec(shape, depth)
            .map_err(|e| DatasetError::Invalid(format!("depth batch: {e}")))?;
        self.data
            .write_slice(&depth, sel)
            .map_err(|e| create_err(&self.depth_path, DATA.name, e))?;
        let seg = Array3::from_shape_vec(shape, seg)
            .map_err(|e| DatasetError::Invalid(format!("segmentation batch: {e}")))?;
        self.segmentation
            .write_slice(&seg, sel)
            .map_err(|e| create_err(&self.labels_path, SEGMENTATION.name, e))?;
        self.ids.extend(ids);
        for f in frames {
            self.is_valid.push(u8::from(f.is_valid));
            for j in 0..NUM_JOINTS {
                self.visible.push(u8::from(f.visible_joints[j]));
                self.image
                    .extend(f.image_coordinates[j].iter().map(|&c| i64::from(c)));
                self.world.extend_from_slice(&f.real_world_coordinates[j]);
            }
        }
        Ok(())
    }

    /// Writes the ids and label arrays and closes the files; an error if frames are missing.
    pub fn finish(self) -> Result<(), DatasetError> {
        let n = self.frames;
        if self.written() != n {
            return Err(DatasetError::Invalid(format!(
                "{} of {n} frames written to {}",
                self.written(),
                self.depth_path.display()
            )));
        }
        let ids = Array1::from_vec(self.ids);
        for (file, path) in [
            (&self.depth_file, &self.depth_path),
            (&self.labels_file, &self.labels_path),
        ] {
            file.new_dataset_builder()
                .with_data(&ids)
                .create(ID.name)
                .map_err(|e| create_err(path, ID.name, e))?;
        }
        let lp = &self.labels_path;
        let lf = &self.labels_file;
        let bad = |e: ndarray::ShapeError| DatasetError::Invalid(format!("label arrays: {e}"));
        lf.new_dataset_builder()
            .with_data(&Array1::from_vec(self.is_valid))
            .create(IS_VALID.name)
            .map_err(|e| create_err(lp, IS_VALID.name, e))?;
        lf.new_dataset_builder()
            .with_data(&Array2::from_shape_vec((n, NUM_JOINTS), self.visible).map_err(bad)?)
            .create(VISIBLE.name)
            .map_err(|e| create_err(lp, VISIBLE.name, e))?;
        lf.new_dataset_builder()
            .with_data(&Array3::from_shape_vec((n, NUM_JOINTS, 2), self.image).map_err(bad)?)
            .create(IMAGE.name)
            .map_err(|e| create_err(lp, IMAGE.name, e))?;
        lf.new_dataset_builder()
            .with_data(&Array3::from_shape_vec((n, NUM_JOINTS, 3), self.world).map_err(bad)?)
            .create(WORLD.name)
            .map_err(|e| create_err(lp, WORLD.name, e))?;
        for (file, path) in [(self.depth_file, &self.depth_path), (self.labels_file, lp)] {
            file.flush()
                .map_err(|e| DatasetError::file(path, format!("cannot flush: {e}")))?;
        }
        Ok(())
    }
}

/// Writes `frames` as one ITOP set in `dir` (small sets; for large ones use [`ItopWriter`]).
pub fn write_set(
    dir: &Path,
    view: View,
    split: Split,
    frames: &[ItopFrame],
    opts: WriteOptions,
) -> Result<(PathBuf, PathBuf), DatasetError> {
    let mut w = ItopWriter::create_dir(dir, view, split, frames.len(), opts)?;
    w.append(frames)?;
    w.finish()?;
    Ok(set_paths(dir, view, split))
}

#[cfg(test)]
mod tests {
    use super::*;
    use edge::image::Camera;
    use edge::source::itop::metres_to_mm;
    use edge::source::replay::{Pace, ReplayConfig, ReplaySource};
    use edge::source::{DepthSource, SourceError};

    fn frame(k: usize) -> ItopFrame {
        ItopFrame {
            id: format_id(4, k as u32),
            // 0 (no reading) every 13th pixel, otherwise 0.5..4.5 m, a different ramp per frame.
            depth: (0..PIXELS)
                .map(|i| {
                    if i % 13 == 0 {
                        0.0
                    } else {
                        0.5 + 4.0 * (((i * 7 + k * 1009) % 4001) as f32 / 4000.0)
                    }
                })
                .collect(),
            is_valid: true,
            visible_joints: [true; NUM_JOINTS],
            image_coordinates: [[160, 120]; NUM_JOINTS],
            real_world_coordinates: [[0.0, 0.0, 2.0]; NUM_JOINTS],
            segmentation: vec![-1; PIXELS],
        }
    }

    #[test]
    fn an_itop_file_from_the_writer_replays_through_the_unit_in_millimetres() {
        let dir = tempfile::tempdir().unwrap();
        let frames: Vec<ItopFrame> = (0..5).map(frame).collect();
        let (depth_path, _) = write_set(
            dir.path(),
            View::Top,
            Split::Test,
            &frames,
            WriteOptions::default(),
        )
        .unwrap();
        let mut r = ReplaySource::open(ReplayConfig {
            path: depth_path.clone(),
            pace: Pace::Fast,
            looping: false,
        })
        .unwrap();
        assert_eq!(r.format(), (WIDTH, HEIGHT, Camera::ITOP));
        for (k, f) in frames.iter().enumerate() {
            let got = r.next_frame().unwrap();
            assert_eq!((got.width, got.height), (WIDTH, HEIGHT));
            assert_eq!(got.frame_number, k as u64);
            assert_eq!(got.device_time_us, (k as f64 * 1e6 / 30.0).round() as u64);
            // The file holds float16 metres; the unit gets them rounded to the millimetre.
            for (i, (&z, &mm)) in f.depth.iter().zip(&got.depth_mm).enumerate() {
                let stored = f16::from_f32(z).to_f32();
                assert_eq!(mm, metres_to_mm(stored), "frame {k} pixel {i}");
                assert_eq!(mm, (f64::from(stored) * 1000.0).round() as u16);
                // float16 spacing is at most 3.9 mm below 8 m: within 2.5 mm of the original.
                assert!(
                    (f64::from(mm) - f64::from(z) * 1000.0).abs() <= 2.5,
                    "{z} -> {mm}"
                );
                if z == 0.0 {
                    assert_eq!(mm, 0);
                }
            }
        }
        assert!(matches!(r.next_frame(), Err(SourceError::Ended)));
        // The tools reader gets the same metres the replay converted.
        let reader = ItopReader::open_dir(dir.path(), View::Top, Split::Test).unwrap();
        assert!(reader.depth_is_f16());
        let metres = reader.read_depth(0..1).unwrap();
        assert_eq!(metres[1], f16::from_f32(frames[0].depth[1]).to_f32());
    }

    #[test]
    fn a_truncated_itop_file_fails_the_replay_with_its_name() {
        let dir = tempfile::tempdir().unwrap();
        let frames: Vec<ItopFrame> = (0..12).map(frame).collect();
        let (depth_path, _) = write_set(
            dir.path(),
            View::Top,
            Split::Test,
            &frames,
            WriteOptions::default(),
        )
        .unwrap();
        let bytes = std::fs::read(&depth_path).unwrap();
        std::fs::write(&depth_path, &bytes[..bytes.len() / 2]).unwrap();
        let opened = ReplaySource::open(ReplayConfig {
            path: depth_path.clone(),
            pace: Pace::Fast,
            looping: false,
        });
        // HDF5 keeps its index at the end: a cut file usually fails at opening, otherwise at
        // the first frame it cannot read. Either way the error names the file.
        let msg = match opened {
            Err(e) => e.to_string(),
            Ok(mut r) => loop {
                match r.next_frame() {
                    Ok(_) => continue,
                    Err(SourceError::Ended) => panic!("a truncated file replayed to its end"),
                    Err(e) => break e.to_string(),
                }
            },
        };
        assert!(msg.contains("ITOP_top_test_depth_map.h5"), "{msg}");
    }
}
