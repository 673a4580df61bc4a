//! The host's durable state (`STATE_DIR/host-state.toml`): its downlink boot epoch and, per
//! unit, the highest uplink epoch it has accepted.
//!
//! Both exist for the nonces and replay windows of the wire protocol (protocol crate docs,
//! "Boot epochs"). The downlink epoch is read, bumped and written durably (temporary file,
//! fsync, rename, fsync of the directory) before the host seals anything, so two starts never
//! share one, whatever the clock says. Each unit's highest accepted epoch is written before
//! the first frame of a new epoch is accepted ([`crate::ingest::EpochJournal`]); after a
//! restart the ingest refuses that epoch and earlier ones, so a frame captured before the
//! restart cannot be replayed after it, and asks the unit for a new epoch instead.
//!
//! The file is created once ([`HostState::create`], `host init-state`); a missing, unreadable,
//! corrupted or unwritable file is an error naming it, never a guess.

use std::collections::BTreeMap;
use std::io::Write;
use std::path::{Path, PathBuf};

use atomic_write_file::AtomicWriteFile;
use protocol::UnitId;
use serde::{Deserialize, Serialize};

use crate::ingest::EpochJournal;

/// Name of the state file in the host's state directory.
pub const FILE_NAME: &str = "host-state.toml";

/// What can go wrong with the state file. Every message names the file and what to do.
#[derive(Debug, thiserror::Error)]
pub enum StateError {
    /// No file: the host cannot know which downlink epochs its keys have used.
    #[error(
        "{path}: no host state file. The host will not guess its boot epoch: a repeated one \
         would repeat nonces under the units' keys. For keys no host has used yet create it \
         with `host init-state --state-dir {dir}`; if the file was lost, enrol the units again \
         with new keys"
    )]
    Missing {
        /// The file.
        path: PathBuf,
        /// Its directory, for the command.
        dir: String,
    },
    /// The file exists but cannot be read.
    #[error("{path}: cannot read the host state file: {source}")]
    Read {
        /// The file.
        path: PathBuf,
        /// Cause.
        source: std::io::Error,
    },
    /// The file does not hold the host's state.
    #[error(
        "{path}: not a host state file ({reason}). Restore it from a backup of this host or \
         enrol the units again with new keys; the host will not guess"
    )]
    Corrupt {
        /// The file.
        path: PathBuf,
        /// What is wrong.
        reason: String,
    },
    /// It could not be written durably.
    #[error(
        "{path}: cannot write the host state file: {source} (the state directory must exist \
         and be writable by the host's service user)"
    )]
    Write {
        /// The file.
        path: PathBuf,
        /// Cause.
        source: std::io::Error,
    },
    /// `create` found a file already there.
    #[error("{path}: a host state file exists already; it is kept")]
    Exists {
        /// The file.
        path: PathBuf,
    },
    /// The downlink epochs are used up.
    #[error("{path}: the host's boot epochs are used up; enrol the units with new keys")]
    Exhausted {
        /// The file.
        path: PathBuf,
    },
}

#[derive(Debug, Clone, Default, PartialEq, Eq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
struct Stored {
    downlink_epoch: u32,
    /// Unit id (decimal, TOML keys are strings) -> highest uplink epoch accepted.
    #[serde(default)]
    units: BTreeMap<String, u32>,
}

/// The state file, loaded, with this start's downlink epoch taken.
#[derive(Debug)]
pub struct HostState {
    path: PathBuf,
    stored: Stored,
    /// Each unit's highest accepted epoch as the file held it at start.
    closed: BTreeMap<UnitId, u32>,
}

impl HostState {
    /// The state file of the directory `dir`.
    pub fn path_in(dir: &Path) -> PathBuf {
        dir.join(FILE_NAME)
    }

    /// Creates the file in `dir` (downlink epoch 0, no units); an existing one is kept.
    ///
    /// # Errors
    /// [`StateError::Exists`], or a read or write error.
    pub fn create(dir: &Path) -> Result<PathBuf, StateError> {
        let path = Self::path_in(dir);
        match read(&path) {
            Ok(_) => Err(StateError::Exists { path }),
            Err(StateError::Missing { .. }) => {
                write(&path, &Stored::default())?;
                Ok(path)
            }
            Err(e) => Err(e),
        }
    }

    /// Starts a host run: reads the file in `dir`, bumps the downlink epoch and writes it back
    /// durably. Only then may the host seal anything.
    ///
    /// # Errors
    /// The file is missing, unreadable, corrupted or unwritable.
    pub fn begin(dir: &Path) -> Result<Self, StateError> {
        let path = Self::path_in(dir);
        let mut stored = read(&path)?;
        let mut closed = BTreeMap::new();
        for (k, v) in &stored.units {
            let unit: u16 = k.parse().map_err(|_| StateError::Corrupt {
                path: path.clone(),
                reason: format!("units.{k:?} is not a unit id 0..=65535"),
            })?;
            closed.insert(UnitId(unit), *v);
        }
        stored.downlink_epoch = stored
            .downlink_epoch
            .checked_add(1)
            .ok_or_else(|| StateError::Exhausted { path: path.clone() })?;
        write(&path, &stored)?;
        Ok(HostState {
            path,
            stored,
            closed,
        })
    }

    /// The highest epoch the state file in `dir` records for `unit`, without starting a run
    /// (`None`: no file yet, or nothing recorded for the unit).
    ///
    /// # Errors
    /// The file exists but cannot be read or is corrupted.
    pub fn recorded_epoch(dir: &Path, unit: UnitId) -> Result<Option<u32>, StateError> {
        match read(&Self::path_in(dir)) {
            Ok(stored) => Ok(stored.units.get(&unit.0.to_string()).copied()),
            Err(StateError::Missing { .. }) => Ok(None),
            Err(e) => Err(e),
        }
    }

    /// This run's downlink epoch.
    pub fn downlink_epoch(&self) -> u32 {
        self.stored.downlink_epoch
    }

    /// The highest epoch accepted from each unit before this run: those epochs are closed.
    pub fn closed_epochs(&self) -> &BTreeMap<UnitId, u32> {
        &self.closed
    }

    /// The file.
    pub fn path(&self) -> &Path {
        &self.path
    }
}

impl EpochJournal for HostState {
    fn record(&mut self, unit: UnitId, epoch: u32) -> Result<(), String> {
        let key = unit.0.to_string();
        if self.stored.units.get(&key).is_some_and(|e| *e >= epoch) {
            return Ok(());
        }
        let mut next = self.stored.clone();
        next.units.insert(key, epoch);
        write(&self.path, &next).map_err(|e| e.to_string())?;
        self.stored = next;
        Ok(())
    }
}

/// What the running host records durably for its ingest: units' epochs in the state file,
/// completed key rotations in the key directory ([`crate::keys::promote`]).
#[derive(Debug)]
pub struct HostJournal {
    /// The state file.
    pub state: HostState,
    /// The key directory.
    pub keys_dir: PathBuf,
}

impl EpochJournal for HostJournal {
    fn record(&mut self, unit: UnitId, epoch: u32) -> Result<(), String> {
        self.state.record(unit, epoch)
    }

    fn rotated(&mut self, unit: UnitId) -> Result<(), String> {
        crate::keys::promote(&self.keys_dir, unit).map_err(|e| e.to_string())
    }
}

fn read(path: &Path) -> Result<Stored, StateError> {
    let bytes = match std::fs::read(path) {
        Ok(b) => b,
        Err(e) if e.kind() == std::io::ErrorKind::NotFound => {
            return Err(StateError::Missing {
                path: path.into(),
                dir: path
                    .parent()
                    .map_or_else(|| ".".into(), |d| d.display().to_string()),
            })
        }
        Err(source) => {
            return Err(StateError::Read {
                path: path.into(),
                source,
            })
        }
    };
    let corrupt = |reason: String| StateError::Corrupt {
        path: path.into(),
        reason,
    };
    let text = String::from_utf8(bytes).map_err(|_| corrupt("not text".into()))?;
    toml::from_str(&text).map_err(|e| corrupt(e.message().to_string()))
}

fn write(path: &Path, stored: &Stored) -> Result<(), StateError> {
    let err = |source| StateError::Write {
        path: path.into(),
        source,
    };
    let body = toml::to_string(stored).map_err(|e| StateError::Corrupt {
        path: path.into(),
        reason: e.to_string(),
    })?;
    let mut f = AtomicWriteFile::open(path).map_err(err)?;
    write!(
        f,
        "# The host's boot epoch and each unit's highest accepted epoch (written by the host).\n\
         # Never edit, copy or restore an older version: a repeated epoch repeats nonces.\n\
         {body}"
    )
    .map_err(err)?;
    // commit(): fsync the temporary file, rename it over the old one, fsync the directory.
    f.commit().map_err(err)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn each_host_start_takes_a_new_downlink_epoch_whatever_the_clock() {
        let dir = tempfile::tempdir().unwrap();
        HostState::create(dir.path()).unwrap();
        let epochs: Vec<_> = (0..3)
            .map(|_| HostState::begin(dir.path()).unwrap().downlink_epoch())
            .collect();
        assert_eq!(epochs, [1, 2, 3]);
    }

    #[test]
    fn unit_epochs_recorded_in_one_run_are_closed_in_the_next() {
        let dir = tempfile::tempdir().unwrap();
        HostState::create(dir.path()).unwrap();
        let mut run = HostState::begin(dir.path()).unwrap();
        assert!(run.closed_epochs().is_empty());
        run.record(UnitId(7), 12).unwrap();
        run.record(UnitId(7), 11).unwrap(); // never moves back
        run.record(UnitId(300), 2).unwrap();
        let next = HostState::begin(dir.path()).unwrap();
        assert_eq!(
            next.closed_epochs()
                .iter()
                .map(|(u, e)| (u.0, *e))
                .collect::<Vec<_>>(),
            [(7, 12), (300, 2)]
        );
        assert_eq!(next.downlink_epoch(), 2);
    }

    #[test]
    fn a_missing_corrupted_or_unwritable_host_state_file_is_a_clear_error() {
        let dir = tempfile::tempdir().unwrap();
        let e = HostState::begin(dir.path()).unwrap_err();
        assert!(matches!(e, StateError::Missing { .. }));
        assert!(e.to_string().contains("host init-state"), "{e}");
        let path = HostState::path_in(dir.path());
        for bad in [
            &b"downlink_epoch = -3\n"[..],
            b"downlink_epoch = 1\n[units]\nseven = 3\n",
            b"downlink_epoch = 1\nsurprise = true\n",
            b"\xff",
        ] {
            std::fs::write(&path, bad).unwrap();
            let e = HostState::begin(dir.path()).unwrap_err();
            assert!(matches!(e, StateError::Corrupt { .. }), "{bad:?}: {e}");
            assert!(e.to_string().contains(&path.display().to_string()));
            assert_eq!(std::fs::read(&path).unwrap(), bad, "kept as found");
        }
        // The file is a directory: it can be neither read nor replaced, even as root.
        std::fs::remove_file(&path).unwrap();
        std::fs::create_dir(&path).unwrap();
        assert!(matches!(
            HostState::begin(dir.path()),
            Err(StateError::Read { .. })
        ));
        assert!(matches!(
            HostState::create(dir.path()),
            Err(StateError::Read { .. })
        ));
    }
}
