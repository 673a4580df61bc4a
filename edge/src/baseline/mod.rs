//! The paper's non-neural baselines as the unit runs them.
//!
//! This module owns what both tree baselines share at inference time, so that the unit can run
//! them without `tools`:
//!
//! - [`PersonDepth`]: one person's depth, cropped to the person's bounding box, where every
//!   pixel outside the person (or without a reading) reads as [`BACKGROUND`] (100 m, as in the
//!   ITOP authors' code), so features that reach off the body see a large constant.
//! - [`DepthFeature`]: Shotton's depth-difference feature with offsets normalised by depth.
//! - [`Tree`] / [`Node`]: a binary decision tree over those features with a generic leaf.
//! - the model file container ([`write_model_file`], [`read_model_file`]): magic, format
//!   version, payload length, postcard payload and a CRC-32, so a truncated, corrupt or
//!   foreign file is an error naming what is wrong.
//!
//! [`rtw`] is the Random Tree Walk model (Jung et al. 2015): its trees, walk and file. Its
//! training, and the whole Shotton forest, live in `tools::baseline`.

pub mod rtw;

use std::path::Path;

use serde::{de::DeserializeOwned, Deserialize, Serialize};

use crate::image::Camera;

/// What background and missing depth read as, metres.
pub const BACKGROUND: f32 = 100.0;

/// Errors of the baselines: bad input, bad model files.
#[derive(Debug, thiserror::Error)]
pub enum BaselineError {
    /// Input that cannot be processed (wrong shape, no person pixels, non-finite values).
    #[error("invalid input: {0}")]
    Input(String),
    /// A model file that cannot be read or is not a valid model.
    #[error("{path}: {problem}")]
    File {
        /// The file.
        path: String,
        /// What is wrong.
        problem: String,
    },
    /// A model whose contents are inconsistent (checked on load and before use).
    #[error("invalid model: {0}")]
    Model(String),
}

impl BaselineError {
    fn file(path: &Path, problem: impl Into<String>) -> Self {
        Self::File {
            path: path.display().to_string(),
            problem: problem.into(),
        }
    }
}

/// One person's depth: a crop of the frame around the person, metres; pixels off the person
/// hold 0 and read as [`BACKGROUND`].
#[derive(Debug, Clone, PartialEq)]
pub struct PersonDepth {
    /// Column of the crop's first pixel in the full frame.
    pub x0: usize,
    /// Row of the crop's first pixel in the full frame.
    pub y0: usize,
    /// Crop width.
    pub w: usize,
    /// Crop height.
    pub h: usize,
    /// Row-major crop depth, 0 = background.
    pub depth: Vec<f32>,
    /// Width of the full frame (features may look anywhere in it).
    pub frame_w: usize,
    /// Height of the full frame.
    pub frame_h: usize,
}

impl PersonDepth {
    /// The pixels of a `width` x `height` frame where `mask(i)` holds and the depth is a
    /// finite positive reading.
    ///
    /// # Errors
    /// A depth slice of the wrong length, or no such pixel.
    pub fn new(
        depth: &[f32],
        width: usize,
        height: usize,
        mask: impl Fn(usize) -> bool,
    ) -> Result<Self, BaselineError> {
        if width == 0 || height == 0 || depth.len() != width * height {
            return Err(BaselineError::Input(format!(
                "{} depth values for a {width} x {height} frame",
                depth.len()
            )));
        }
        let ok = |i: usize| {
            let z = depth[i];
            z.is_finite() && z > 0.0 && z < BACKGROUND && mask(i)
        };
        let (mut c0, mut r0, mut c1, mut r1) = (usize::MAX, usize::MAX, 0, 0);
        for i in 0..depth.len() {
            if ok(i) {
                let (c, r) = (i % width, i / width);
                c0 = c0.min(c);
                r0 = r0.min(r);
                c1 = c1.max(c);
                r1 = r1.max(r);
            }
        }
        if c0 == usize::MAX {
            return Err(BaselineError::Input(
                "no person pixel with a depth reading".into(),
            ));
        }
        let (w, h) = (c1 - c0 + 1, r1 - r0 + 1);
        let mut crop = vec![0f32; w * h];
        for r in 0..h {
            for c in 0..w {
                let i = (r0 + r) * width + c0 + c;
                if ok(i) {
                    crop[r * w + c] = depth[i];
                }
            }
        }
        Ok(Self {
            x0: c0,
            y0: r0,
            w,
            h,
            depth: crop,
            frame_w: width,
            frame_h: height,
        })
    }

    /// Depth at full-frame pixel (u, v), rounded to the nearest pixel; [`BACKGROUND`] off the
    /// person or outside the frame.
    #[inline]
    pub fn at(&self, u: f32, v: f32) -> f32 {
        // NaN compares false, so it falls through to the background.
        let (cu, cv) = (u - self.x0 as f32 + 0.5, v - self.y0 as f32 + 0.5);
        if cu >= 0.0 && cv >= 0.0 && cu < self.w as f32 && cv < self.h as f32 {
            // `get`: the fields are public, so a hand-made crop may be shorter than w * h.
            let z = self
                .depth
                .get(cv as usize * self.w + cu as usize)
                .copied()
                .unwrap_or(0.0);
            if z > 0.0 {
                return z;
            }
        }
        BACKGROUND
    }

    /// The person's pixels as (u, v, z), full-frame coordinates.
    pub fn pixels(&self) -> impl Iterator<Item = (usize, usize, f32)> + '_ {
        self.depth
            .iter()
            .enumerate()
            .filter(|(_, &z)| z > 0.0)
            .map(|(i, &z)| (self.x0 + i % self.w, self.y0 + i / self.w, z))
    }

    /// Centroid of the person's points in the camera frame, metres.
    pub fn centroid(&self, camera: &Camera) -> [f32; 3] {
        let mut s = [0f64; 3];
        let mut n = 0usize;
        for (u, v, z) in self.pixels() {
            let p = camera.unproject(u as f32, v as f32, z);
            for (a, b) in s.iter_mut().zip(p) {
                *a += f64::from(b);
            }
            n += 1;
        }
        // `new` guarantees at least one pixel.
        s.map(|a| (a / n.max(1) as f64) as f32)
    }
}

/// Shotton's depth-difference feature: `f = I(x + t1 / z) - I(x + t2 / z)`, offsets in
/// pixel-metres (so they span the same body extent at any distance). With `own_depth`, the
/// second term is the query point's own depth `z` instead of a second probe: the tree walk
/// moves in 3D, and only this term tells a point in front of the surface from one behind it.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct DepthFeature {
    /// First probe offset (du, dv), pixel-metres.
    pub t1: [f32; 2],
    /// Second probe offset, pixel-metres (unused with `own_depth`).
    pub t2: [f32; 2],
    /// Compare with the query depth instead of a second probe.
    pub own_depth: bool,
}

impl DepthFeature {
    /// The feature at pixel (u, v) of a query at depth `z` (> 0).
    #[inline]
    pub fn eval(&self, img: &PersonDepth, u: f32, v: f32, z: f32) -> f32 {
        let inv = 1.0 / z;
        let a = img.at(u + self.t1[0] * inv, v + self.t1[1] * inv);
        let b = if self.own_depth {
            z
        } else {
            img.at(u + self.t2[0] * inv, v + self.t2[1] * inv)
        };
        a - b
    }

    fn is_finite(&self) -> bool {
        self.t1.iter().chain(&self.t2).all(|x| x.is_finite())
    }
}

/// A node of a [`Tree`]: a split (`feature < threshold` goes left) or a leaf.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub enum Node<L> {
    /// An internal node; children indices are always greater than the node's own.
    Split {
        /// The feature tested.
        feature: DepthFeature,
        /// Samples with `feature < threshold` go left.
        threshold: f32,
        /// Index of the left child.
        left: u32,
        /// Index of the right child.
        right: u32,
    },
    /// A leaf.
    Leaf(L),
}

/// A binary decision tree; node 0 is the root.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct Tree<L> {
    /// Nodes in depth-first order.
    pub nodes: Vec<Node<L>>,
}

impl<L> Tree<L> {
    /// The leaf a query reaches, `eval` giving each tested feature's value. A tree that
    /// passed [`Tree::validate`] always reaches a leaf; any other returns `None`.
    #[inline]
    pub fn leaf(&self, eval: impl Fn(&DepthFeature) -> f32) -> Option<&L> {
        let mut i = 0usize;
        // Children have larger indices, so a walk takes at most `nodes.len()` steps.
        for _ in 0..self.nodes.len() {
            match self.nodes.get(i)? {
                Node::Leaf(l) => return Some(l),
                Node::Split {
                    feature,
                    threshold,
                    left,
                    right,
                } => {
                    i = if eval(feature) < *threshold {
                        *left as usize
                    } else {
                        *right as usize
                    };
                }
            }
        }
        None
    }

    /// Leaves in node order.
    pub fn leaves(&self) -> impl Iterator<Item = &L> {
        self.nodes.iter().filter_map(|n| match n {
            Node::Leaf(l) => Some(l),
            Node::Split { .. } => None,
        })
    }

    /// Checks the structure: not empty, children after their parent and in range, finite
    /// features; `leaf_ok` checks each leaf.
    ///
    /// # Errors
    /// What is wrong, with the node index.
    pub fn validate(&self, leaf_ok: impl Fn(&L) -> Result<(), String>) -> Result<(), String> {
        if self.nodes.is_empty() {
            return Err("a tree without nodes".into());
        }
        let n = self.nodes.len();
        for (i, node) in self.nodes.iter().enumerate() {
            match node {
                Node::Leaf(l) => leaf_ok(l).map_err(|e| format!("leaf node {i}: {e}"))?,
                Node::Split {
                    feature,
                    threshold,
                    left,
                    right,
                } => {
                    let (l, r) = (*left as usize, *right as usize);
                    if l <= i || r <= i || l >= n || r >= n {
                        return Err(format!(
                            "node {i}: children {l} and {r} must lie after it and below {n}"
                        ));
                    }
                    if !feature.is_finite() || threshold.is_nan() {
                        return Err(format!("node {i}: non-finite feature or threshold"));
                    }
                }
            }
        }
        Ok(())
    }

    /// Depth of the deepest leaf (root = 0).
    pub fn depth(&self) -> usize {
        let mut depth = vec![0usize; self.nodes.len()];
        let mut max = 0;
        for i in 0..self.nodes.len() {
            if let Node::Split { left, right, .. } = &self.nodes[i] {
                let here = depth[i];
                for c in [*left as usize, *right as usize] {
                    if let Some(d) = depth.get_mut(c) {
                        *d = here + 1;
                        max = max.max(*d);
                    }
                }
            }
        }
        max
    }
}

/// Length of the file header: magic (8), version (u32), payload length (u64), all
/// little-endian.
pub const HEADER_LEN: usize = 20;

/// Writes a model file: `magic`, `version`, the payload's length, the postcard payload and
/// the CRC-32 (IEEE) of the payload, little-endian.
///
/// # Errors
/// The model cannot be encoded or the file cannot be written.
pub fn write_model_file<T: Serialize>(
    path: &Path,
    magic: &[u8; 8],
    version: u32,
    model: &T,
) -> Result<(), BaselineError> {
    let bytes = encode_model(magic, version, model)?;
    std::fs::write(path, bytes).map_err(|e| BaselineError::file(path, format!("cannot write: {e}")))
}

/// The bytes [`write_model_file`] writes.
///
/// # Errors
/// The model cannot be encoded.
pub fn encode_model<T: Serialize>(
    magic: &[u8; 8],
    version: u32,
    model: &T,
) -> Result<Vec<u8>, BaselineError> {
    let payload = postcard::to_allocvec(model)
        .map_err(|e| BaselineError::Model(format!("cannot encode: {e}")))?;
    let mut out = Vec::with_capacity(HEADER_LEN + payload.len() + 4);
    out.extend_from_slice(magic);
    out.extend_from_slice(&version.to_le_bytes());
    out.extend_from_slice(&(payload.len() as u64).to_le_bytes());
    out.extend_from_slice(&payload);
    out.extend_from_slice(&crc32fast::hash(&payload).to_le_bytes());
    Ok(out)
}

/// Reads a file written by [`write_model_file`] with the same `magic` and `version`.
///
/// # Errors
/// A missing file, a foreign or truncated file, another format version, a checksum mismatch
/// or an undecodable payload: each named in the error.
pub fn read_model_file<T: DeserializeOwned>(
    path: &Path,
    magic: &[u8; 8],
    version: u32,
    what: &str,
) -> Result<T, BaselineError> {
    let bytes =
        std::fs::read(path).map_err(|e| BaselineError::file(path, format!("cannot read: {e}")))?;
    decode_model(&bytes, magic, version, what).map_err(|p| BaselineError::file(path, p))
}

/// Decodes the bytes of a model file; the error says what is wrong.
///
/// # Errors
/// As [`read_model_file`].
pub fn decode_model<T: DeserializeOwned>(
    bytes: &[u8],
    magic: &[u8; 8],
    version: u32,
    what: &str,
) -> Result<T, String> {
    if bytes.len() < HEADER_LEN {
        return Err(format!(
            "{} bytes, shorter than the {HEADER_LEN}-byte header of a {what} file (truncated?)",
            bytes.len()
        ));
    }
    if &bytes[..8] != magic {
        return Err(format!(
            "not a {what} file: magic {:?}, expected {:?}",
            String::from_utf8_lossy(&bytes[..8]),
            String::from_utf8_lossy(magic)
        ));
    }
    let word = |r: std::ops::Range<usize>| {
        let mut b = [0u8; 8];
        b[..r.len()].copy_from_slice(&bytes[r]);
        u64::from_le_bytes(b)
    };
    let v = word(8..12) as u32;
    if v != version {
        return Err(format!(
            "{what} file format version {v}; this build reads version {version}"
        ));
    }
    let len = word(12..20);
    let have = (bytes.len() - HEADER_LEN) as u64;
    if have < len.saturating_add(4) {
        return Err(format!(
            "truncated: the header announces a {len}-byte payload and a 4-byte checksum, \
             {have} bytes follow"
        ));
    }
    if have > len + 4 {
        return Err(format!(
            "{} trailing bytes after the payload and checksum",
            have - len - 4
        ));
    }
    let payload = &bytes[HEADER_LEN..HEADER_LEN + len as usize];
    let crc = word(HEADER_LEN + len as usize..bytes.len()) as u32;
    if crc32fast::hash(payload) != crc {
        return Err("checksum mismatch: the payload is corrupt".into());
    }
    postcard::from_bytes(payload).map_err(|e| format!("undecodable {what} payload: {e}"))
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn person_depth_crops_and_reads_background_elsewhere() {
        let (w, h) = (8, 6);
        let mut d = vec![3.0f32; w * h];
        d[2 * w + 3] = 1.5;
        d[3 * w + 4] = 1.6;
        d[3 * w + 3] = f32::NAN;
        let p = PersonDepth::new(&d, w, h, |i| d[i] < 2.0).unwrap();
        assert_eq!((p.x0, p.y0, p.w, p.h), (3, 2, 2, 2));
        assert_eq!(p.at(3.0, 2.0), 1.5);
        assert_eq!(p.at(4.2, 3.3), 1.6);
        assert_eq!(p.at(3.0, 3.0), BACKGROUND);
        assert_eq!(p.at(0.0, 0.0), BACKGROUND);
        assert_eq!(p.at(f32::NAN, 2.0), BACKGROUND);
        assert_eq!(p.pixels().count(), 2);
        assert!(PersonDepth::new(&d, w, h, |_| false).is_err());
        assert!(PersonDepth::new(&d, w + 1, h, |_| true).is_err());
        assert!(PersonDepth::new(&[f32::NAN; 4], 2, 2, |_| true).is_err());
    }

    #[test]
    fn model_files_refuse_truncation_corruption_and_other_versions() {
        let magic = b"TESTMDL\0";
        let model = vec![1.0f32, 2.0, 3.0];
        let bytes = encode_model(magic, 3, &model).unwrap();
        let back: Vec<f32> = decode_model(&bytes, magic, 3, "test").unwrap();
        assert_eq!(back, model);
        for cut in [0, 5, HEADER_LEN, bytes.len() - 1] {
            let e = decode_model::<Vec<f32>>(&bytes[..cut], magic, 3, "test").unwrap_err();
            assert!(e.contains("truncated"), "{cut}: {e}");
        }
        let e = decode_model::<Vec<f32>>(&bytes, magic, 4, "test").unwrap_err();
        assert!(e.contains("version 3"), "{e}");
        let e = decode_model::<Vec<f32>>(&bytes, b"OTHERMDL", 3, "test").unwrap_err();
        assert!(e.contains("not a test file"), "{e}");
        let mut bad = bytes.clone();
        bad[HEADER_LEN + 2] ^= 0x40;
        let e = decode_model::<Vec<f32>>(&bad, magic, 3, "test").unwrap_err();
        assert!(e.contains("checksum"), "{e}");
    }
}
