//! Enrolment of a unit (`host enroll`): a new random key in the host's key directory, and the
//! bundle the installer copies onto the unit (its key, its configuration with the host's
//! address and its id, and its boot epoch file).
//!
//! Key files are created mode 0600 in a 0700 directory, by whoever runs the command (run it
//! as the host's service user so the files are that user's). The key is never printed. A
//! unit that already has a key is refused: its old key and epochs would otherwise be lost
//! without anyone deciding so.
//!
//! The bundle's epoch file starts at the highest epoch the host has recorded for this unit id
//! (`host::state`), so a unit id enrolled again is accepted at once by a host that remembers
//! the old unit's epochs.
//!
//! A key rotation (`host rotate-key`, [`rotate`]) writes the unit's next key beside its
//! current one (`unit-<id>.next.key`) and a bundle holding only the new `unit.key`: the host,
//! reloaded, accepts both keys, the unit restarts with the new one (its epoch file stays), and
//! the host retires the old key at the unit's first frame under the new one
//! (`host::keys`).

use std::io::Write;
use std::net::SocketAddr;
use std::path::{Path, PathBuf};

use protocol::{UnitId, UnitKey};
use rand::RngCore;

use crate::keys::{file_name_for, next_file_name_for, unit_of_file_name};
use crate::state::HostState;

/// What to enrol.
#[derive(Debug, Clone)]
pub struct Enrolment {
    /// The unit's id (1..=65535).
    pub unit: u16,
    /// A name for people (the room, the ceiling tile), written into the unit's configuration.
    pub name: String,
    /// The address units send to (`ip:port` of `host run --listen`, as the unit reaches it).
    pub host_addr: SocketAddr,
    /// The host's key directory.
    pub keys_dir: PathBuf,
    /// The host's state directory, for the epoch the unit's bundle starts from (optional).
    pub state_dir: Option<PathBuf>,
    /// The bundle directory to create (must not exist, or be empty).
    pub out: PathBuf,
}

/// What was written.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct Enrolled {
    /// The host's copy of the key.
    pub host_key: PathBuf,
    /// The bundle's files: `unit.toml`, `unit.key`, `epoch`.
    pub bundle: Vec<PathBuf>,
    /// The epoch the bundle's epoch file holds (the unit's first start seals in the next).
    pub epoch: u32,
}

/// Why a unit could not be enrolled; every message names the file or value at fault.
#[derive(Debug, thiserror::Error)]
pub enum EnrollError {
    /// Unit id 0 is reserved.
    #[error("--unit 0: unit ids are 1..=65535")]
    BadUnit,
    /// The name cannot go into a configuration file as it is.
    #[error("--name {0:?}: use printable characters without quotes or backslashes, at most 64")]
    BadName(String),
    /// The unit has a key already.
    #[error(
        "{0}: unit is enrolled already; its key stays. To enrol it again, move that file away \
         first (the unit's old bundle then stops working)"
    )]
    Exists(PathBuf),
    /// The unit has no key to rotate from.
    #[error("{0}: no key for this unit; enrol it instead")]
    NotEnrolled(PathBuf),
    /// A rotation of this unit's key is under way already.
    #[error(
        "{0}: a rotation of this unit's key is under way already; finish it (restart the unit \
         with that bundle's key) or remove this file to withdraw it"
    )]
    Rotating(PathBuf),
    /// The bundle directory holds files.
    #[error("{0}: the bundle directory is not empty; give a new one")]
    BundleNotEmpty(PathBuf),
    /// The host's state file could not be read.
    #[error(transparent)]
    State(#[from] crate::state::StateError),
    /// A file could not be written.
    #[error("{path}: {source}")]
    Io {
        /// The file.
        path: PathBuf,
        /// Cause.
        source: std::io::Error,
    },
}

fn io(path: &Path) -> impl FnOnce(std::io::Error) -> EnrollError + '_ {
    move |source| EnrollError::Io {
        path: path.into(),
        source,
    }
}

/// A private directory (0700), created if missing.
fn private_dir(dir: &Path) -> Result<(), EnrollError> {
    let mut b = std::fs::DirBuilder::new();
    b.recursive(true);
    #[cfg(unix)]
    std::os::unix::fs::DirBuilderExt::mode(&mut b, 0o700);
    b.create(dir).map_err(io(dir))
}

/// Writes `text` to a new file `path` (never replacing one), mode 0600.
fn private_file(path: &Path, text: &str) -> Result<(), EnrollError> {
    let mut o = std::fs::OpenOptions::new();
    o.write(true).create_new(true);
    #[cfg(unix)]
    std::os::unix::fs::OpenOptionsExt::mode(&mut o, 0o600);
    let mut f = o.open(path).map_err(io(path))?;
    f.write_all(text.as_bytes()).map_err(io(path))?;
    f.sync_all().map_err(io(path))
}

/// Enrols one unit: see the module docs.
///
/// # Errors
/// See [`EnrollError`]; nothing is written unless every check passed first.
pub fn enroll(e: &Enrolment) -> Result<Enrolled, EnrollError> {
    if e.unit == 0 {
        return Err(EnrollError::BadUnit);
    }
    let name_ok = !e.name.is_empty()
        && e.name.chars().count() <= 64
        && e.name
            .chars()
            .all(|c| !c.is_control() && c != '"' && c != '\\');
    if !name_ok {
        return Err(EnrollError::BadName(e.name.clone()));
    }
    let unit = UnitId(e.unit);
    let host_key = e.keys_dir.join(file_name_for(unit));
    if let Ok(entries) = std::fs::read_dir(&e.keys_dir) {
        for entry in entries.flatten() {
            let name = entry.file_name();
            if unit_of_file_name(&name.to_string_lossy()) == Some(unit) {
                return Err(EnrollError::Exists(entry.path()));
            }
        }
    }
    if std::fs::read_dir(&e.out).is_ok_and(|mut d| d.next().is_some()) {
        return Err(EnrollError::BundleNotEmpty(e.out.clone()));
    }
    let epoch = match &e.state_dir {
        Some(dir) => HostState::recorded_epoch(dir, unit)?.unwrap_or(0),
        None => 0,
    };

    let config_text = unit_config(e)?;
    let hex = new_key_hex();
    private_dir(&e.keys_dir)?;
    private_dir(&e.out)?;
    private_file(&host_key, &format!("{hex}\n"))?;
    let key_file = e.out.join("unit.key");
    private_file(&key_file, &format!("{hex}\n"))?;
    let config = e.out.join("unit.toml");
    private_file(&config, &config_text)?;
    let epoch_file = e.out.join("epoch");
    private_file(
        &epoch_file,
        &format!(
            "# The unit's boot epoch, bumped before each start seals its first frame.\n\
             # Never edit, copy or restore an older version of this file: a repeated epoch\n\
             # repeats nonces under the unit's key.\n\
             epoch = {epoch}\n"
        ),
    )?;
    Ok(Enrolled {
        host_key,
        bundle: vec![config, key_file, epoch_file],
        epoch,
    })
}

/// What a rotation wrote.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct Rotated {
    /// The host's copy of the next key (`unit-<id>.next.key`).
    pub host_key: PathBuf,
    /// The bundle's `unit.key`.
    pub unit_key: PathBuf,
}

/// Starts a rotation of `unit`'s key: see the module docs.
///
/// # Errors
/// [`EnrollError::NotEnrolled`], [`EnrollError::Rotating`], a non-empty bundle directory, or
/// the file that could not be written; nothing is written unless every check passed first.
pub fn rotate(keys_dir: &Path, unit: u16, out: &Path) -> Result<Rotated, EnrollError> {
    if unit == 0 {
        return Err(EnrollError::BadUnit);
    }
    let unit = UnitId(unit);
    let current = keys_dir.join(file_name_for(unit));
    let next = keys_dir.join(next_file_name_for(unit));
    if !current.is_file() {
        return Err(EnrollError::NotEnrolled(current));
    }
    if next.exists() {
        return Err(EnrollError::Rotating(next));
    }
    if std::fs::read_dir(out).is_ok_and(|mut d| d.next().is_some()) {
        return Err(EnrollError::BundleNotEmpty(out.to_path_buf()));
    }
    let hex = new_key_hex();
    private_dir(out)?;
    private_file(&next, &format!("{hex}\n"))?;
    let unit_key = out.join("unit.key");
    private_file(&unit_key, &format!("{hex}\n"))?;
    Ok(Rotated {
        host_key: next,
        unit_key,
    })
}

/// A new random key, as the 64 hexadecimal digits of a key file.
fn new_key_hex() -> String {
    let mut bytes = [0u8; 32];
    rand::rng().fill_bytes(&mut bytes);
    hex::encode(UnitKey::from_bytes(bytes).as_bytes())
}

/// The shipped example of a unit's configuration, which the bundle's is made from.
const UNIT_EXAMPLE: &str = include_str!("../../deploy/unit.toml.example");

/// The unit's configuration: the shipped example (comments kept) with its id and the host's
/// address.
fn unit_config(e: &Enrolment) -> Result<String, EnrollError> {
    let mut doc: toml_edit::DocumentMut =
        UNIT_EXAMPLE
            .parse()
            .map_err(|err: toml_edit::TomlError| EnrollError::Io {
                path: "deploy/unit.toml.example".into(),
                source: std::io::Error::new(std::io::ErrorKind::InvalidData, err.to_string()),
            })?;
    doc["unit_id"] = toml_edit::value(i64::from(e.unit));
    doc["host"] = toml_edit::value(e.host_addr.to_string());
    Ok(format!(
        "# Unit {} ({}), written by `host enroll`.\n{doc}",
        e.unit, e.name
    ))
}

#[cfg(test)]
mod tests {
    use super::*;

    fn enrolment(dir: &Path, unit: u16) -> Enrolment {
        Enrolment {
            unit,
            name: "bed 4, room 12".into(),
            host_addr: "192.168.10.2:7700".parse().unwrap(),
            keys_dir: dir.join("keys"),
            state_dir: None,
            out: dir.join(format!("bundle-{unit}")),
        }
    }

    #[test]
    fn enrolment_writes_one_private_key_for_host_and_unit_and_refuses_a_second() {
        let dir = tempfile::tempdir().unwrap();
        let done = enroll(&enrolment(dir.path(), 7)).unwrap();
        assert_eq!(done.host_key, dir.path().join("keys/unit-0007.key"));
        let keys = crate::keys::load_dir(&dir.path().join("keys")).unwrap();
        let bundle_key = std::fs::read_to_string(dir.path().join("bundle-7/unit.key")).unwrap();
        assert_eq!(
            hex::encode(keys.current[&UnitId(7)].as_bytes()),
            bundle_key.trim(),
            "host and unit share the key"
        );
        #[cfg(unix)]
        {
            use std::os::unix::fs::PermissionsExt;
            for f in done.bundle.iter().chain([&done.host_key]) {
                let mode = std::fs::metadata(f).unwrap().permissions().mode() & 0o777;
                assert_eq!(mode, 0o600, "{}", f.display());
            }
            let mode = std::fs::metadata(dir.path().join("keys"))
                .unwrap()
                .permissions()
                .mode();
            assert_eq!(mode & 0o777, 0o700);
        }
        // Enrolled again: refused, and nothing changes.
        let mut again = enrolment(dir.path(), 7);
        again.out = dir.path().join("bundle-7b");
        assert!(matches!(enroll(&again), Err(EnrollError::Exists(_))));
        assert!(!again.out.exists());
        assert_eq!(
            crate::keys::load_dir(&dir.path().join("keys")).unwrap(),
            keys
        );
        // Another unit gets another key.
        enroll(&enrolment(dir.path(), 8)).unwrap();
        let keys = crate::keys::load_dir(&dir.path().join("keys")).unwrap();
        assert_ne!(
            keys.current[&UnitId(7)].as_bytes(),
            keys.current[&UnitId(8)].as_bytes()
        );
    }

    #[test]
    fn bad_enrolments_are_named_and_write_nothing() {
        let dir = tempfile::tempdir().unwrap();
        assert!(matches!(
            enroll(&enrolment(dir.path(), 0)),
            Err(EnrollError::BadUnit)
        ));
        for name in ["", "a\"b", "line\nbreak", "back\\slash"] {
            let mut e = enrolment(dir.path(), 3);
            e.name = name.into();
            assert!(
                matches!(enroll(&e), Err(EnrollError::BadName(_))),
                "{name:?}"
            );
        }
        let e = enrolment(dir.path(), 3);
        std::fs::create_dir_all(&e.out).unwrap();
        std::fs::write(e.out.join("something"), "x").unwrap();
        assert!(matches!(enroll(&e), Err(EnrollError::BundleNotEmpty(_))));
        assert!(!dir.path().join("keys").exists());
    }

    #[test]
    fn the_bundle_epoch_starts_at_the_epoch_the_host_recorded_for_the_unit_id() {
        use crate::ingest::EpochJournal;
        let dir = tempfile::tempdir().unwrap();
        let state = dir.path().join("state");
        std::fs::create_dir_all(&state).unwrap();
        HostState::create(&state).unwrap();
        let mut s = HostState::begin(&state).unwrap();
        s.record(UnitId(9), 41).unwrap();
        let mut e = enrolment(dir.path(), 9);
        e.state_dir = Some(state);
        let done = enroll(&e).unwrap();
        assert_eq!(done.epoch, 41);
        let text = std::fs::read_to_string(&done.bundle[2]).unwrap();
        assert!(text.ends_with("epoch = 41\n"), "{text}");
    }

    #[test]
    fn a_rotation_writes_the_next_key_for_host_and_unit_and_refuses_a_second() {
        let dir = tempfile::tempdir().unwrap();
        let keys_dir = dir.path().join("keys");
        let e = rotate(&keys_dir, 7, &dir.path().join("rot")).unwrap_err();
        assert!(matches!(e, EnrollError::NotEnrolled(_)), "{e}");
        enroll(&enrolment(dir.path(), 7)).unwrap();
        let before = crate::keys::load_dir(&keys_dir).unwrap();
        let done = rotate(&keys_dir, 7, &dir.path().join("rot")).unwrap();
        assert_eq!(done.host_key, keys_dir.join("unit-0007.next.key"));
        let after = crate::keys::load_dir(&keys_dir).unwrap();
        assert_eq!(after.current, before.current, "the current key stays");
        let next = &after.next[&UnitId(7)];
        assert_ne!(next.as_bytes(), before.current[&UnitId(7)].as_bytes());
        let bundle_key = std::fs::read_to_string(&done.unit_key).unwrap();
        assert_eq!(hex::encode(next.as_bytes()), bundle_key.trim());
        #[cfg(unix)]
        {
            use std::os::unix::fs::PermissionsExt;
            for f in [&done.host_key, &done.unit_key] {
                let mode = std::fs::metadata(f).unwrap().permissions().mode() & 0o777;
                assert_eq!(mode, 0o600, "{}", f.display());
            }
        }
        // A second rotation before the first completes is refused and writes nothing.
        let e = rotate(&keys_dir, 7, &dir.path().join("rot2")).unwrap_err();
        assert!(
            matches!(e, EnrollError::Rotating(ref p) if p.ends_with("unit-0007.next.key")),
            "{e}"
        );
        assert!(!dir.path().join("rot2").exists());
        assert_eq!(crate::keys::load_dir(&keys_dir).unwrap(), after);
    }
}
