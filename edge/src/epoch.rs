//! The unit's boot epoch, persisted in its state directory (`STATE_DIR/epoch`).
//!
//! The epoch is the middle part of every nonce the unit seals (unit id, epoch, sequence), so
//! it must never repeat under one key. It is a counter on disk: each start reads it, adds one
//! and writes it back durably (temporary file, fsync, rename, fsync of the directory) before
//! the first frame is sealed; a host that restarted asks for a new one the same way
//! (`Downlink::StartEpoch`). The wall clock plays no part. The file is created once, when the
//! unit is enrolled with a new key ([`EpochFile::create`]); a missing, unreadable, corrupted
//! or unwritable file is an error naming the file, never a guess.

use std::io::Write;
use std::path::{Path, PathBuf};

use atomic_write_file::AtomicWriteFile;
use serde::{Deserialize, Serialize};

/// Name of the epoch file in the unit's state directory.
pub const FILE_NAME: &str = "epoch";

/// What can go wrong with the epoch file. Every message names the file and what to do.
#[derive(Debug, thiserror::Error)]
pub enum EpochError {
    /// There is no file: the unit cannot know which epochs its key has used.
    #[error(
        "{path}: no boot epoch state file. The unit will not guess an epoch: a repeated one \
         would repeat nonces under its key. For a newly enrolled key create it with \
         `edge init-state` (or install the enrolment bundle); if the file was lost, enrol the \
         unit again with a new key"
    )]
    Missing {
        /// The file.
        path: PathBuf,
    },
    /// The file exists but cannot be read.
    #[error("{path}: cannot read the boot epoch state file: {source}")]
    Read {
        /// The file.
        path: PathBuf,
        /// Cause.
        source: std::io::Error,
    },
    /// The file does not hold an epoch.
    #[error(
        "{path}: not a boot epoch state file ({reason}). Restore it from a backup of this unit \
         or enrol the unit again with a new key; the unit will not guess an epoch"
    )]
    Corrupt {
        /// The file.
        path: PathBuf,
        /// What is wrong.
        reason: String,
    },
    /// The new epoch could not be written durably; nothing was sealed in it.
    #[error(
        "{path}: cannot write the boot epoch state file: {source} (the state directory must \
         exist and be writable by the unit's service user)"
    )]
    Write {
        /// The file.
        path: PathBuf,
        /// Cause.
        source: std::io::Error,
    },
    /// `create` found a file already there.
    #[error("{path}: a boot epoch state file exists already (epoch {epoch}); it is kept")]
    Exists {
        /// The file.
        path: PathBuf,
        /// The epoch it holds.
        epoch: u32,
    },
    /// Every epoch of this key has been used.
    #[error("{path}: the boot epochs of this key are used up; enrol the unit with a new key")]
    Exhausted {
        /// The file.
        path: PathBuf,
    },
}

#[derive(Debug, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
struct Stored {
    epoch: u32,
}

/// The epoch file and the epoch this run seals in.
#[derive(Debug)]
pub struct EpochFile {
    path: PathBuf,
    current: u32,
}

impl EpochFile {
    /// The epoch file of the state directory `dir`.
    pub fn path_in(dir: &Path) -> PathBuf {
        dir.join(FILE_NAME)
    }

    /// Creates the file for a newly enrolled key, holding epoch 0 (the first start seals in
    /// epoch 1). An existing file is left as it is.
    ///
    /// # Errors
    /// [`EpochError::Exists`] if there is one, or a read or write error.
    pub fn create(path: &Path) -> Result<(), EpochError> {
        match read(path) {
            Ok(epoch) => Err(EpochError::Exists {
                path: path.into(),
                epoch,
            }),
            Err(EpochError::Missing { .. }) => write(path, 0),
            Err(e) => Err(e),
        }
    }

    /// Starts a run: reads the file, adds one, and writes it back durably. Only after this
    /// returns may anything be sealed in [`EpochFile::current`].
    ///
    /// # Errors
    /// The file is missing, unreadable, corrupted or unwritable, or its epochs are used up.
    pub fn begin(path: &Path) -> Result<Self, EpochError> {
        let stored = read(path)?;
        let mut f = EpochFile {
            path: path.into(),
            current: stored,
        };
        f.advance()?;
        Ok(f)
    }

    /// The epoch this run seals in.
    pub fn current(&self) -> u32 {
        self.current
    }

    /// The file.
    pub fn path(&self) -> &Path {
        &self.path
    }

    /// Moves to the next epoch (the host asked for one, or a sequence counter ran out),
    /// persisted durably before it is returned.
    ///
    /// # Errors
    /// The file cannot be written (the current epoch stays in force) or the epochs are used up.
    pub fn advance(&mut self) -> Result<u32, EpochError> {
        let next = self
            .current
            .checked_add(1)
            .ok_or_else(|| EpochError::Exhausted {
                path: self.path.clone(),
            })?;
        write(&self.path, next)?;
        self.current = next;
        Ok(next)
    }
}

fn read(path: &Path) -> Result<u32, EpochError> {
    let text = match std::fs::read(path) {
        Ok(t) => t,
        Err(e) if e.kind() == std::io::ErrorKind::NotFound => {
            return Err(EpochError::Missing { path: path.into() })
        }
        Err(source) => {
            return Err(EpochError::Read {
                path: path.into(),
                source,
            })
        }
    };
    let corrupt = |reason: String| EpochError::Corrupt {
        path: path.into(),
        reason,
    };
    let text = String::from_utf8(text).map_err(|_| corrupt("not text".into()))?;
    let stored: Stored = toml::from_str(&text).map_err(|e| corrupt(e.message().to_string()))?;
    Ok(stored.epoch)
}

fn write(path: &Path, epoch: u32) -> Result<(), EpochError> {
    let err = |source| EpochError::Write {
        path: path.into(),
        source,
    };
    let mut f = AtomicWriteFile::open(path).map_err(err)?;
    write!(
        f,
        "# The unit's boot epoch, bumped before each start seals its first frame.\n\
         # Never edit, copy or restore an older version of this file: a repeated epoch\n\
         # repeats nonces under the unit's key.\n\
         epoch = {epoch}\n"
    )
    .map_err(err)?;
    // commit(): fsync the temporary file, rename it over the old one, fsync the directory.
    f.commit().map_err(err)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn each_begin_takes_the_next_epoch_and_persists_it_before_returning() {
        let dir = tempfile::tempdir().unwrap();
        let path = EpochFile::path_in(dir.path());
        EpochFile::create(&path).unwrap();
        let a = EpochFile::begin(&path).unwrap();
        let b = EpochFile::begin(&path).unwrap();
        assert_eq!((a.current(), b.current()), (1, 2));
        assert_eq!(read(&path).unwrap(), 2);
        let mut c = EpochFile::begin(&path).unwrap();
        assert_eq!(c.advance().unwrap(), 4);
        assert_eq!(read(&path).unwrap(), 4);
        // No temporary file is left beside it.
        let names: Vec<_> = std::fs::read_dir(dir.path())
            .unwrap()
            .map(|e| e.unwrap().file_name())
            .collect();
        assert_eq!(names, [FILE_NAME]);
    }

    #[test]
    fn create_keeps_an_existing_epoch_file() {
        let dir = tempfile::tempdir().unwrap();
        let path = EpochFile::path_in(dir.path());
        EpochFile::create(&path).unwrap();
        EpochFile::begin(&path).unwrap();
        assert!(matches!(
            EpochFile::create(&path),
            Err(EpochError::Exists { epoch: 1, .. })
        ));
        assert_eq!(read(&path).unwrap(), 1);
    }

    #[test]
    fn a_missing_epoch_file_is_an_error_that_says_what_to_do() {
        let dir = tempfile::tempdir().unwrap();
        let path = EpochFile::path_in(dir.path());
        let e = EpochFile::begin(&path).unwrap_err();
        assert!(matches!(e, EpochError::Missing { .. }));
        let msg = e.to_string();
        assert!(msg.contains(&path.display().to_string()), "{msg}");
        assert!(msg.contains("edge init-state"), "{msg}");
        assert!(!path.exists(), "nothing is guessed or written");
    }

    #[test]
    fn a_corrupted_epoch_file_is_named_and_left_alone() {
        let dir = tempfile::tempdir().unwrap();
        let path = EpochFile::path_in(dir.path());
        for bad in [
            &b"epoch = -1\n"[..],
            b"epoch = 4294967296\n",
            b"epoch = \"7\"\n",
            b"",
            b"\xff\xfe\x00",
            b"epoch = 3\nextra = 1\n",
        ] {
            std::fs::write(&path, bad).unwrap();
            let e = EpochFile::begin(&path).unwrap_err();
            assert!(matches!(e, EpochError::Corrupt { .. }), "{bad:?}: {e}");
            assert!(e.to_string().contains(&path.display().to_string()));
            assert_eq!(
                std::fs::read(&path).unwrap(),
                bad,
                "the file is kept as found"
            );
        }
    }

    #[test]
    fn an_unwritable_epoch_file_is_an_error_and_keeps_the_current_epoch() {
        let dir = tempfile::tempdir().unwrap();
        let path = EpochFile::path_in(dir.path());
        EpochFile::create(&path).unwrap();
        let mut run = EpochFile::begin(&path).unwrap();
        // The state directory vanishes under the running unit (a directory cannot be replaced
        // by a file even as root, so this holds for every user).
        let moved = dir.path().with_extension("gone");
        std::fs::rename(dir.path(), &moved).unwrap();
        std::fs::write(dir.path(), b"not a directory").unwrap();
        let e = run.advance().unwrap_err();
        assert!(matches!(e, EpochError::Write { .. }), "{e}");
        assert!(e.to_string().contains(&path.display().to_string()));
        assert_eq!(run.current(), 1);
        std::fs::remove_file(dir.path()).unwrap();
        std::fs::rename(&moved, dir.path()).unwrap();
    }
}
