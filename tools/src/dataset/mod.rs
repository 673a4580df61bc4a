//! ITOP-format datasets: the HDF5 files, the synthetic sets made from the world, previews and
//! the fixed benchmark.
//!
//! This module owns everything between the synthetic world ([`crate::world`]) and a training
//! or evaluation loop:
//!
//! - [`itop`]: the reader and writer of the exact ITOP HDF5 layout
//!   (`ITOP_{side,top}_{train,test}_{depth_map,labels}.h5`). The reader also loads a user's real
//!   ITOP files, and every malformed input is an error that names the file, the dataset and what
//!   was expected.
//! - [`generate`]: subjects (fixed body shapes with ids), set specifications, the streaming
//!   in-memory generator (rayon, deterministic for a seed) and writing a set to disk.
//! - [`benchmark`]: the fixed synthetic benchmark `synthetic-v2` (seeds and sizes).
//! - [`coverage`]: how well one set's poses cover another's (nearest torso-centred pose).
//! - [`preview`]: PNG previews of generated frames (depth, part labels, skeleton).
//! - [`sensor_check`]: the sensor model held against real PrimeSense frames.

pub mod benchmark;
pub mod coverage;
pub mod generate;
pub mod itop;
pub mod preview;
pub mod sensor_check;

use std::fmt;
use std::path::{Path, PathBuf};

use crate::world::camera::View;
use crate::world::WorldError;

/// Image width of the ITOP layout, pixels.
pub const WIDTH: usize = 320;
/// Image height of the ITOP layout, pixels.
pub const HEIGHT: usize = 240;
/// Pixels per ITOP frame.
pub const PIXELS: usize = WIDTH * HEIGHT;

/// Errors of reading, writing and generating datasets.
#[derive(Debug, thiserror::Error)]
pub enum DatasetError {
    /// A file that cannot be opened, created or read as HDF5 (missing, truncated, not HDF5).
    #[error("{}: {problem}", file.display())]
    File {
        /// The file.
        file: PathBuf,
        /// What went wrong, and what was expected.
        problem: String,
    },
    /// A dataset inside a file that is missing or is not what the ITOP layout expects.
    #[error("{}: dataset `{dataset}`: {problem}", file.display())]
    Dataset {
        /// The file.
        file: PathBuf,
        /// The dataset's name.
        dataset: String,
        /// What was expected and what was found.
        problem: String,
    },
    /// The synthetic world failed to make a frame.
    #[error("synthetic world: {0}")]
    World(#[from] WorldError),
    /// A request that cannot be carried out (bad range, bad frame, bad specification).
    #[error("invalid request: {0}")]
    Invalid(String),
    /// An image that cannot be written or read (previews, sensor check).
    #[error("{}: {problem}", file.display())]
    Image {
        /// The file.
        file: PathBuf,
        /// What went wrong.
        problem: String,
    },
}

impl DatasetError {
    pub(crate) fn dataset(file: &Path, dataset: &str, problem: impl Into<String>) -> Self {
        Self::Dataset {
            file: file.to_path_buf(),
            dataset: dataset.to_string(),
            problem: problem.into(),
        }
    }

    pub(crate) fn file(file: &Path, problem: impl Into<String>) -> Self {
        Self::File {
            file: file.to_path_buf(),
            problem: problem.into(),
        }
    }
}

/// Train or test split.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash)]
pub enum Split {
    /// Training frames.
    Train,
    /// Test frames.
    Test,
}

impl Split {
    /// The name in ITOP file names.
    pub fn name(self) -> &'static str {
        match self {
            Split::Train => "train",
            Split::Test => "test",
        }
    }
}

impl fmt::Display for Split {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        f.write_str(self.name())
    }
}

/// The name of a view in ITOP file names (`side` or `top`).
pub fn view_name(view: View) -> &'static str {
    match view {
        View::Side => "side",
        View::Top => "top",
    }
}

/// The two files of one ITOP set.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum FileKind {
    /// `*_depth_map.h5`: `data` and `id`.
    DepthMap,
    /// `*_labels.h5`: `id`, `is_valid`, `visible_joints`, `image_coordinates`,
    /// `real_world_coordinates`, `segmentation`.
    Labels,
}

/// The ITOP file name of a view, split and kind, e.g. `ITOP_top_test_labels.h5`.
pub fn file_name(view: View, split: Split, kind: FileKind) -> String {
    let k = match kind {
        FileKind::DepthMap => "depth_map",
        FileKind::Labels => "labels",
    };
    format!("ITOP_{}_{}_{k}.h5", view_name(view), split.name())
}

/// The paths of the depth-map and labels files of a set in `dir`.
pub fn set_paths(dir: &Path, view: View, split: Split) -> (PathBuf, PathBuf) {
    (
        dir.join(file_name(view, split, FileKind::DepthMap)),
        dir.join(file_name(view, split, FileKind::Labels)),
    )
}
