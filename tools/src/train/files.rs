//! Training samples from ITOP-format files (real ITOP or a synthetic set): the valid frames in
//! a seeded shuffle per epoch, read from disk on demand.
//!
//! The person's foreground is the frame's `segmentation >= 0`; the centroid of its depth
//! readings places the mean pose, exactly as in evaluation. The stream position is one counter
//! (epoch = counter / valid frames), so a resumed run continues with the very next frame.

use std::path::Path;

use anyhow::{bail, Context, Result};
use edge::image::Camera;
use rand::seq::SliceRandom;
use rand::SeedableRng;
use rand_chacha::ChaCha8Rng;

use super::sample::{foreground_centroid, TrainSample};
use crate::dataset::itop::ItopReader;
use crate::dataset::Split;
use crate::world::camera::View;

/// ITOP image size.
const W: usize = 320;
const H: usize = 240;

/// A shuffled, endless stream over a set's valid frames.
pub struct ItopStream {
    reader: ItopReader,
    valid: Vec<usize>,
    seed: u64,
    order_epoch: u64,
    order: Vec<usize>,
    /// Samples drawn so far (the resume position).
    pub next_index: u64,
}

impl ItopStream {
    /// Opens `ITOP_{view}_train_*` in `dir`, positioned at sample `start`.
    ///
    /// # Errors
    /// Unreadable or malformed files, or a set without valid frames.
    pub fn open(dir: &Path, view: View, seed: u64, start: u64) -> Result<Self> {
        let reader = ItopReader::open_dir(dir, view, Split::Train)
            .with_context(|| format!("opening the training set in {}", dir.display()))?;
        let valid: Vec<usize> = (0..reader.len())
            .filter(|&i| reader.labels()[i].is_valid)
            .collect();
        if valid.is_empty() {
            bail!("{}: the training set has no valid frames", dir.display());
        }
        let mut s = ItopStream {
            reader,
            valid,
            seed,
            order_epoch: u64::MAX,
            order: Vec::new(),
            next_index: start,
        };
        s.shuffle_for(start);
        Ok(s)
    }

    /// Valid frames in the set.
    pub fn len(&self) -> usize {
        self.valid.len()
    }

    /// Whether the set has no valid frames (never true for an opened stream).
    pub fn is_empty(&self) -> bool {
        self.valid.is_empty()
    }

    fn shuffle_for(&mut self, index: u64) {
        let epoch = index / self.valid.len() as u64;
        if epoch != self.order_epoch {
            let mut rng = ChaCha8Rng::seed_from_u64(self.seed);
            rng.set_stream(epoch);
            self.order.clone_from(&self.valid);
            self.order.shuffle(&mut rng);
            self.order_epoch = epoch;
        }
    }

    /// The next `n` samples.
    ///
    /// # Errors
    /// A read error naming the frame.
    pub fn next_batch(&mut self, n: usize) -> Result<Vec<TrainSample>> {
        let mut out = Vec::with_capacity(n);
        let mut skipped = 0usize;
        while out.len() < n {
            if skipped > self.valid.len() {
                bail!("no valid training frame has segmented depth to place the mean pose on");
            }
            self.shuffle_for(self.next_index);
            let pos = (self.next_index % self.valid.len() as u64) as usize;
            let frame = self.order[pos];
            self.next_index += 1;
            let f = self
                .reader
                .read_frames(frame..frame + 1)
                .with_context(|| format!("reading training frame {frame}"))?
                .pop()
                .context("reader returned no frame")?;
            let camera = Camera::ITOP;
            let Some(centroid) =
                foreground_centroid(&f.depth, W, &camera, |k| f.segmentation[k] >= 0)
            else {
                // A valid frame with no segmented depth cannot place the mean pose: skip it.
                skipped += 1;
                continue;
            };
            out.push(TrainSample {
                depth: f.depth,
                width: W,
                height: H,
                camera,
                joints: f.real_world_coordinates,
                visible: f.visible_joints,
                centroid,
            });
        }
        Ok(out)
    }
}
