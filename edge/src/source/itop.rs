//! ITOP's depth-map files (`*_depth_map.h5`), read with HDF5 (feature `itop`): opening a file,
//! checking a dataset's dtype and shape against what the layout expects, reading the `data`
//! (N, 240, 320) depth maps (float16 metres in ITOP; any float is accepted) and the `id` (N,)
//! strings (fixed or variable-length ASCII/UTF-8), and the errors of all that.
//!
//! The dataset checks and readers are public because `tools::dataset::itop` builds its
//! labelled-set reader (the `*_labels.h5` file too) on this module, so real ITOP files, the project's synthetic sets and the unit's replay of either go
//! through the same code. Whatever cannot be interpreted, and a file that is missing,
//! truncated or not HDF5, a missing dataset, a wrong rank or shape, or a frame count of `id`
//! that differs from `data`'s, is an [`ItopError`] naming the file, the dataset and what was
//! expected. Nothing here panics on bad input.
//!
//! Camera: ITOP's depth maps are 320 x 240 with the principal point (160, 120) and a focal
//! length of 1 / 0.0035 = 285.71 px ([`Camera::ITOP`]); the files hold no timing, so a replay
//! spaces frames at 30 fps ([`FRAME_INTERVAL_US`]).

use std::ops::Range;
use std::path::{Path, PathBuf};

use half::f16;
use hdf5::types::{
    FixedAscii, FixedUnicode, FloatSize, TypeDescriptor, VarLenAscii, VarLenUnicode,
};
use ndarray::{s, Array3};

/// Depth-map width.
pub const WIDTH: usize = 320;
/// Depth-map height.
pub const HEIGHT: usize = 240;
/// Pixels per depth map.
pub const PIXELS: usize = WIDTH * HEIGHT;
/// Longest `id` string accepted, bytes.
pub const MAX_ID_LEN: usize = 64;
/// ITOP was captured at 30 fps; a replay stamps frame `i` with `i * 1e6 / 30` µs.
pub const FRAME_INTERVAL_US: f64 = 1e6 / 30.0;

/// Errors of reading ITOP HDF5 files.
#[derive(Debug, thiserror::Error)]
pub enum ItopError {
    /// A file that cannot be opened or read as HDF5 (missing, truncated, not HDF5).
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
    /// A request that cannot be carried out (a frame range beyond the file).
    #[error("invalid request: {0}")]
    Invalid(String),
}

impl ItopError {
    /// A problem with `dataset` in `file`.
    pub fn dataset(file: &Path, dataset: &str, problem: impl Into<String>) -> Self {
        Self::Dataset {
            file: file.to_path_buf(),
            dataset: dataset.to_string(),
            problem: problem.into(),
        }
    }

    /// A problem with `file` as a whole.
    pub fn file(file: &Path, problem: impl Into<String>) -> Self {
        Self::File {
            file: file.to_path_buf(),
            problem: problem.into(),
        }
    }
}

/// What class of values a dataset must hold.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Class {
    /// float16, 32 or 64.
    Float,
    /// Any integer or boolean.
    Int,
    /// Integer or float (floats are rounded).
    Number,
    /// Fixed or variable-length ASCII or UTF-8.
    Str,
}

impl Class {
    fn describe(self) -> &'static str {
        match self {
            Class::Float => "float (16, 32 or 64-bit)",
            Class::Int => "integer or boolean",
            Class::Number => "integer or float",
            Class::Str => "string (fixed or variable length)",
        }
    }

    fn accepts(self, d: &TypeDescriptor) -> bool {
        use TypeDescriptor as T;
        let float = matches!(d, T::Float(_));
        let int = matches!(d, T::Integer(_) | T::Unsigned(_) | T::Boolean);
        match self {
            Class::Float => float,
            Class::Int => int,
            Class::Number => float || int,
            Class::Str => matches!(
                d,
                T::FixedAscii(_) | T::FixedUnicode(_) | T::VarLenAscii | T::VarLenUnicode
            ),
        }
    }
}

/// A dataset the layout requires: name, class and shape after the frame axis.
#[derive(Debug, Clone, Copy)]
pub struct Expect {
    /// Dataset name.
    pub name: &'static str,
    /// Values it must hold.
    pub class: Class,
    /// Shape after the leading frame axis.
    pub tail: &'static [usize],
}

/// `data` of a depth-map file.
pub const DATA: Expect = Expect {
    name: "data",
    class: Class::Float,
    tail: &[HEIGHT, WIDTH],
};
/// `id` of either file.
pub const ID: Expect = Expect {
    name: "id",
    class: Class::Str,
    tail: &[],
};

fn shape_text(tail: &[usize]) -> String {
    let mut s = String::from("(N");
    for d in tail {
        s.push_str(&format!(", {d}"));
    }
    s.push(')');
    s
}

/// Opens an HDF5 file, with a hint when only its `.gz` (as ITOP is distributed) is there.
///
/// # Errors
/// [`ItopError::File`]: missing, or not readable as HDF5.
pub fn open_file(path: &Path) -> Result<hdf5::File, ItopError> {
    if !path.exists() {
        let mut gz = path.as_os_str().to_owned();
        gz.push(".gz");
        let hint = if Path::new(&gz).exists() {
            " (a .gz of it is there: ITOP is distributed gzipped, gunzip it first)"
        } else {
            ""
        };
        return Err(ItopError::file(
            path,
            format!("file not found{hint}; expected an ITOP HDF5 file"),
        ));
    }
    hdf5::File::open(path).map_err(|e| {
        ItopError::file(
            path,
            format!("cannot open as HDF5 (truncated, still gzipped or not an HDF5 file?): {e}"),
        )
    })
}

/// An opened dataset whose dtype and shape match an [`Expect`].
#[derive(Debug)]
pub struct Checked {
    /// The dataset.
    pub ds: hdf5::Dataset,
    /// Its dtype.
    pub dtype: TypeDescriptor,
    /// Its length along the frame axis.
    pub frames: usize,
}

/// Opens dataset `e.name` of `file` and checks it against `e`.
///
/// # Errors
/// [`ItopError::Dataset`]: missing, wrong dtype, wrong rank or shape.
pub fn check(file: &hdf5::File, path: &Path, e: &Expect) -> Result<Checked, ItopError> {
    let want = format!(
        "expected a {} array of shape {}",
        e.class.describe(),
        shape_text(e.tail)
    );
    let ds = file
        .dataset(e.name)
        .map_err(|_| ItopError::dataset(path, e.name, format!("missing; {want}")))?;
    let dtype = ds.dtype().and_then(|t| t.to_descriptor()).map_err(|err| {
        ItopError::dataset(path, e.name, format!("unreadable dtype ({err}); {want}"))
    })?;
    if !e.class.accepts(&dtype) {
        return Err(ItopError::dataset(
            path,
            e.name,
            format!("wrong dtype {dtype}; {want}"),
        ));
    }
    if let TypeDescriptor::FixedAscii(n) | TypeDescriptor::FixedUnicode(n) = dtype {
        if n > MAX_ID_LEN {
            return Err(ItopError::dataset(
                path,
                e.name,
                format!("strings of {n} bytes; expected at most {MAX_ID_LEN}"),
            ));
        }
    }
    let shape = ds
        .space()
        .map(|s| s.shape())
        .map_err(|err| ItopError::dataset(path, e.name, format!("unreadable shape ({err})")))?;
    if shape.len() != e.tail.len() + 1 || shape[1..] != *e.tail {
        return Err(ItopError::dataset(
            path,
            e.name,
            format!("wrong shape {shape:?}; {want}"),
        ));
    }
    Ok(Checked {
        ds,
        dtype,
        frames: shape[0],
    })
}

/// A read that failed after the checks passed.
pub fn read_err(path: &Path, name: &str, e: hdf5::Error) -> ItopError {
    ItopError::dataset(
        path,
        name,
        format!("read failed (truncated or corrupt file?): {e}"),
    )
}

/// Reads a whole string dataset.
///
/// # Errors
/// [`ItopError::Dataset`] when the read fails.
pub fn read_strings(c: &Checked, path: &Path, name: &str) -> Result<Vec<String>, ItopError> {
    let r = |e| read_err(path, name, e);
    Ok(match c.dtype {
        TypeDescriptor::FixedAscii(_) => {
            c.ds.read_raw::<FixedAscii<MAX_ID_LEN>>()
                .map_err(r)?
                .iter()
                .map(|s| s.as_str().to_string())
                .collect()
        }
        TypeDescriptor::FixedUnicode(_) => {
            c.ds.read_raw::<FixedUnicode<MAX_ID_LEN>>()
                .map_err(r)?
                .iter()
                .map(|s| s.as_str().to_string())
                .collect()
        }
        TypeDescriptor::VarLenAscii => {
            c.ds.read_raw::<VarLenAscii>()
                .map_err(r)?
                .iter()
                .map(|s| s.as_str().to_string())
                .collect()
        }
        _ => {
            c.ds.read_raw::<VarLenUnicode>()
                .map_err(r)?
                .iter()
                .map(|s| s.as_str().to_string())
                .collect()
        }
    })
}

/// Reads a whole integer (or boolean, or, for [`Class::Number`], float: rounded) dataset as
/// i64.
///
/// # Errors
/// [`ItopError::Dataset`] when the read fails or a float is not finite or beyond 1e9.
pub fn read_ints(c: &Checked, path: &Path, name: &str) -> Result<Vec<i64>, ItopError> {
    let r = |e| read_err(path, name, e);
    Ok(match c.dtype {
        TypeDescriptor::Boolean => {
            c.ds.read_raw::<bool>()
                .map_err(r)?
                .into_iter()
                .map(i64::from)
                .collect()
        }
        TypeDescriptor::Float(_) => {
            let v = c.ds.read_raw::<f64>().map_err(r)?;
            let mut out = Vec::with_capacity(v.len());
            for x in v {
                if !x.is_finite() || x.abs() > 1e9 {
                    return Err(ItopError::dataset(
                        path,
                        name,
                        format!("value {x} is not a pixel coordinate"),
                    ));
                }
                out.push(x.round() as i64);
            }
            out
        }
        _ => c.ds.read_raw::<i64>().map_err(r)?,
    })
}

/// Reads a whole float dataset as f32 (float16 converted exactly).
///
/// # Errors
/// [`ItopError::Dataset`] when the read fails.
pub fn read_floats(c: &Checked, path: &Path, name: &str) -> Result<Vec<f32>, ItopError> {
    let r = |e| read_err(path, name, e);
    Ok(match c.dtype {
        TypeDescriptor::Float(FloatSize::U2) => {
            c.ds.read_raw::<f16>()
                .map_err(r)?
                .into_iter()
                .map(f16::to_f32)
                .collect()
        }
        _ => c.ds.read_raw::<f32>().map_err(r)?,
    })
}

/// An opened, checked `*_depth_map.h5`: `data` and `id` are checked and the ids read at
/// opening; depth maps are read on demand by frame range, so a 40,000-frame set does not have
/// to fit in memory.
#[derive(Debug)]
pub struct DepthMapFile {
    path: PathBuf,
    file: hdf5::File,
    data: hdf5::Dataset,
    data_f16: bool,
    ids: Vec<String>,
}

impl DepthMapFile {
    /// Opens and checks a depth-map file.
    ///
    /// # Errors
    /// [`ItopError`] naming the file and dataset.
    pub fn open(path: &Path) -> Result<Self, ItopError> {
        let file = open_file(path)?;
        let data = check(&file, path, &DATA)?;
        let id = check(&file, path, &ID)?;
        if id.frames != data.frames {
            return Err(ItopError::dataset(
                path,
                ID.name,
                format!(
                    "{} frames; expected {}, the frame count of `data` in {}",
                    id.frames,
                    data.frames,
                    path.display()
                ),
            ));
        }
        let ids = read_strings(&id, path, ID.name)?;
        if ids.len() != data.frames {
            return Err(ItopError::dataset(
                path,
                ID.name,
                format!("{} ids read; expected {}", ids.len(), data.frames),
            ));
        }
        Ok(Self {
            path: path.to_path_buf(),
            data_f16: data.dtype == TypeDescriptor::Float(FloatSize::U2),
            data: data.ds,
            file,
            ids,
        })
    }

    /// The file.
    pub fn path(&self) -> &Path {
        &self.path
    }

    /// The open HDF5 file (for the datasets of other layouts that share it).
    pub fn hdf5(&self) -> &hdf5::File {
        &self.file
    }

    /// Number of frames.
    pub fn len(&self) -> usize {
        self.ids.len()
    }

    /// Whether the file has no frames.
    pub fn is_empty(&self) -> bool {
        self.ids.is_empty()
    }

    /// The ids, in file order.
    pub fn ids(&self) -> &[String] {
        &self.ids
    }

    /// Whether `data` is stored as float16 (as ITOP does).
    pub fn depth_is_f16(&self) -> bool {
        self.data_f16
    }

    /// Depth maps of frames `range` as f32 metres, row-major, [`PIXELS`] per frame.
    ///
    /// # Errors
    /// [`ItopError::Invalid`] for a range beyond the file, [`ItopError::Dataset`] when the
    /// read fails (e.g. a truncated file).
    pub fn read_depth(&self, range: Range<usize>) -> Result<Vec<f32>, ItopError> {
        if range.start > range.end || range.end > self.len() {
            return Err(ItopError::Invalid(format!(
                "frames {}..{} of {} ({} frames)",
                range.start,
                range.end,
                self.path.display(),
                self.len()
            )));
        }
        if range.is_empty() {
            return Ok(Vec::new());
        }
        let sel = s![range.start..range.end, .., ..];
        let r = |e| read_err(&self.path, DATA.name, e);
        let v: Vec<f32> = if self.data_f16 {
            let a: Array3<f16> = self.data.read_slice(sel).map_err(r)?;
            a.iter().map(|x| x.to_f32()).collect()
        } else {
            let a: Array3<f32> = self.data.read_slice(sel).map_err(r)?;
            a.iter().copied().collect()
        };
        Ok(v)
    }
}

/// Metres to the unit's millimetres: rounded to the nearest millimetre; 0, negative, NaN and
/// infinite readings (no reading) give 0, and anything beyond 65.535 m gives 65535.
///
/// ITOP stores float16 metres, spaced 0.98 mm apart from 1 to 2 m, 1.95 mm from 2 to 4 m and
/// 3.9 mm from 4 to 8 m: rounding to the millimetre adds at most 0.5 mm to the quantisation the
/// file already has, and a float16 value maps to one millimetre value, always the same.
pub fn metres_to_mm(z: f32) -> u16 {
    if z.is_nan() || z <= 0.0 {
        0
    } else {
        (f64::from(z) * 1000.0).round().min(65535.0) as u16
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn metres_round_to_the_nearest_millimetre() {
        assert_eq!(metres_to_mm(0.0), 0);
        assert_eq!(metres_to_mm(-1.0), 0);
        assert_eq!(metres_to_mm(f32::NAN), 0);
        assert_eq!(metres_to_mm(f32::INFINITY), 65535);
        assert_eq!(metres_to_mm(70.0), 65535);
        assert_eq!(metres_to_mm(2.5), 2500);
        // float16 2.1 m is 2.099609375 m -> 2100 mm; 3.443 m -> 3.443359375 -> 3443 mm.
        assert_eq!(metres_to_mm(f16::from_f32(2.1).to_f32()), 2100);
        assert_eq!(metres_to_mm(f16::from_f32(3.443).to_f32()), 3443);
        assert_eq!(metres_to_mm(0.0014), 1);
    }

    #[test]
    fn a_missing_or_foreign_file_is_named() {
        let dir = tempfile::tempdir().unwrap();
        let e = DepthMapFile::open(&dir.path().join("x_depth_map.h5")).unwrap_err();
        assert!(
            e.to_string().contains("x_depth_map.h5: file not found"),
            "{e}"
        );
        let p = dir.path().join("y_depth_map.h5");
        std::fs::write(&p, b"definitely not HDF5").unwrap();
        let e = DepthMapFile::open(&p).unwrap_err().to_string();
        assert!(e.contains("y_depth_map.h5") && e.contains("HDF5"), "{e}");
    }
}
