//! The people a host is tracking, saved in its state directory (`tracks.json`) so a restart
//! (an upgrade, `systemctl restart`, a crash) continues the same tracks with the same ids, and
//! the event engine's view of them: who is in which bed and zone, falls under way.
//!
//! The running host saves the pipeline's state every few seconds and once more when it stops;
//! a host starting within [`MAX_AGE_MS`] of the save continues from it, its clock resumed on
//! the saved time axis plus the wall-clock time in between. Older, unreadable or damaged files
//! are logged and ignored: this is a convenience, never a reason not to start. What the
//! restarted host continued from is its recording's first input (`/restore`), so the
//! recording replays the same.

use std::io::Write;
use std::path::{Path, PathBuf};

use atomic_write_file::AtomicWriteFile;
use serde::{Deserialize, Serialize};

use crate::pipeline::PipelineState;

/// The file in the state directory.
pub const FILE: &str = "tracks.json";

/// A save older than this is not continued from, ms: people will have moved on, and tracks
/// unseen for that long are gone anyway.
pub const MAX_AGE_MS: u64 = 30_000;

/// One save.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct Snapshot {
    /// Wall-clock time of the save, Unix ms.
    pub saved_unix_ms: u64,
    /// Host time of the save, us.
    pub host_time_us: u64,
    /// The pipeline's state then.
    pub state: PipelineState,
}

/// Why a save could not be written or read.
#[derive(Debug, thiserror::Error)]
pub enum SnapshotError {
    /// Reading or writing failed.
    #[error("{}: {source}", path.display())]
    Io {
        /// The file.
        path: PathBuf,
        /// Cause.
        source: std::io::Error,
    },
    /// The file does not hold a save.
    #[error("{}: not a saved tracker state ({reason})", path.display())]
    Damaged {
        /// The file.
        path: PathBuf,
        /// What is wrong.
        reason: String,
    },
}

/// Writes `snapshot` to `dir` atomically (temporary file, fsync, rename, fsync of the
/// directory): a crash leaves the previous save or this one, never half of one.
///
/// # Errors
/// [`SnapshotError::Io`] naming the file.
pub fn save(dir: &Path, snapshot: &Snapshot) -> Result<(), SnapshotError> {
    let path = dir.join(FILE);
    let err = |source| SnapshotError::Io {
        path: path.clone(),
        source,
    };
    let body = serde_json::to_vec(snapshot).map_err(|e| SnapshotError::Damaged {
        path: path.clone(),
        reason: e.to_string(),
    })?;
    let mut f = AtomicWriteFile::open(&path).map_err(err)?;
    f.write_all(&body).map_err(err)?;
    f.commit().map_err(err)
}

/// What [`load`] found.
#[derive(Debug, Clone, PartialEq)]
pub enum Loaded {
    /// No save.
    None,
    /// A save too old to continue from, by this many ms.
    TooOld(u64),
    /// A save to continue from; the host clock resumes at `resume_us`.
    Continue {
        /// The save.
        snapshot: Box<Snapshot>,
        /// Host time now on the save's time axis, us.
        resume_us: u64,
    },
}

/// Reads the save in `dir` at wall-clock time `now_unix_ms`.
///
/// # Errors
/// [`SnapshotError`] for an unreadable or damaged file (the caller logs it and starts
/// without tracks).
pub fn load(dir: &Path, now_unix_ms: u64) -> Result<Loaded, SnapshotError> {
    let path = dir.join(FILE);
    let bytes = match std::fs::read(&path) {
        Ok(b) => b,
        Err(e) if e.kind() == std::io::ErrorKind::NotFound => return Ok(Loaded::None),
        Err(source) => return Err(SnapshotError::Io { path, source }),
    };
    let snapshot: Snapshot =
        serde_json::from_slice(&bytes).map_err(|e| SnapshotError::Damaged {
            path: path.clone(),
            reason: e.to_string(),
        })?;
    // A clock set back since the save reads as no time passed.
    let age_ms = now_unix_ms.saturating_sub(snapshot.saved_unix_ms);
    if age_ms > MAX_AGE_MS {
        return Ok(Loaded::TooOld(age_ms));
    }
    let resume_us = snapshot
        .host_time_us
        .saturating_add(age_ms.saturating_mul(1000));
    Ok(Loaded::Continue {
        snapshot: Box::new(snapshot),
        resume_us,
    })
}
