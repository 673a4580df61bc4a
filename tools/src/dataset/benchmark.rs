//! The fixed synthetic benchmark `synthetic-v2`: seeds and sizes of its four sets.
//!
//! This module owns the definition; `docs/synthetic-v2.md` explains it. Every set is a
//! [`SetSpec::new`] default set (the world's default scenes, rigs, shapes and validity rule)
//! with the sizes and seeds below, the frozen sensor model rev 1
//! ([`SensorParams::synthetic_v2`]) and the frozen bodies ([`ShapeRanges::synthetic_v2`]), so
//! `tools gen-benchmark` and
//! `tools gen-dataset --view V --split S --frames N --seed SEED --body v2` (whose default
//! `--sensor` is rev1) write the same
//! bytes (the test `tools/tests/benchmark_frozen.rs` holds them to the bytes published).
//!
//! Disjointness of train and test:
//! - **people and shapes**: train subjects have ids [`TRAIN_SUBJECTS`] (00-79), test subjects
//!   [`TEST_SUBJECTS`] (80-99); each subject's shape and pose style come from its own ChaCha8
//!   stream (the id) of [`SHAPE_SEED`], so no test subject's body or style is a train one;
//! - **poses and scenes**: every frame's action, motion parameters and phase, camera, room,
//!   furniture, bystanders and sensor noise come from stream `index` of its set's frame seed,
//!   and the four frame seeds differ, so no test scene reuses a train draw.
//!
//! Frame seeds are the same across changes of the world only in name: a world change that
//! alters what a seed draws makes a new benchmark version, never a silent change: v1 -> v2
//! when fallen people, who had lain propped 0.3-0.5 m above the floor on an arm or their toes,
//! were laid on it (`docs/synthetic-v2.md`). Sensor model rev 2 (`--sensor rev2`) is for a
//! later version; v2 keeps rev 1.

use std::ops::Range;

use super::generate::{SetSpec, DEFAULT_SHAPE_SEED};
use super::Split;
use crate::world::body::ShapeRanges;
use crate::world::camera::View;
use crate::world::sensor::SensorParams;

/// The benchmark's name.
pub const NAME: &str = "synthetic-v2";
/// Seed of the subject shapes (shared by both views: subject 07 is the same person in both).
pub const SHAPE_SEED: u64 = DEFAULT_SHAPE_SEED;
/// Subject ids of the train sets.
pub const TRAIN_SUBJECTS: Range<u8> = super::generate::TRAIN_SUBJECTS;
/// Subject ids of the test sets.
pub const TEST_SUBJECTS: Range<u8> = super::generate::TEST_SUBJECTS;
/// Frames per view of the train sets (400 per train subject).
pub const TRAIN_FRAMES: usize = 32_000;
/// Frames per view of the test sets (300 per test subject; about 45 % are valid).
pub const TEST_FRAMES: usize = 6_000;

/// One set of the benchmark.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct BenchmarkSet {
    /// View.
    pub view: View,
    /// Split.
    pub split: Split,
    /// Frames.
    pub frames: usize,
    /// Frame seed.
    pub frame_seed: u64,
}

impl BenchmarkSet {
    /// The full specification of the set.
    pub fn spec(&self) -> SetSpec {
        SetSpec {
            // Frozen sensor model rev 1.
            sensor: SensorParams::synthetic_v2(),
            ..SetSpec::new(self.view, self.split, self.frames, self.frame_seed)
        }
        .with_shapes(ShapeRanges::synthetic_v2())
    }
}

/// The four sets of `synthetic-v2`.
pub const SETS: [BenchmarkSet; 4] = [
    BenchmarkSet {
        view: View::Side,
        split: Split::Train,
        frames: TRAIN_FRAMES,
        frame_seed: 0x5171_0001,
    },
    BenchmarkSet {
        view: View::Side,
        split: Split::Test,
        frames: TEST_FRAMES,
        frame_seed: 0x5171_0002,
    },
    BenchmarkSet {
        view: View::Top,
        split: Split::Train,
        frames: TRAIN_FRAMES,
        frame_seed: 0x5171_0003,
    },
    BenchmarkSet {
        view: View::Top,
        split: Split::Test,
        frames: TEST_FRAMES,
        frame_seed: 0x5171_0004,
    },
];

/// The benchmark set of a view and split.
pub fn set(view: View, split: Split) -> BenchmarkSet {
    let i = match (view, split) {
        (View::Side, Split::Train) => 0,
        (View::Side, Split::Test) => 1,
        (View::Top, Split::Train) => 2,
        (View::Top, Split::Test) => 3,
    };
    SETS[i]
}
