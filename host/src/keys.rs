//! The key directory: one file per unit, `unit-<id>.key`, holding the unit's 256-bit key as
//! 64 hexadecimal digits, and during a key rotation a second one, `unit-<id>.next.key`, with
//! the key the unit is about to change to.
//!
//! This module owns reading that directory into the current and next keys of every unit, and
//! ending a rotation on disk ([`promote`]: the next key replaces the current one). The ingest
//! builds its keyring from a [`KeyStore`] and accepts both keys of a rotating unit until the
//! unit's first frame under the new one. Every error names the file (or the directory) it is
//! about, because an installer fixing a site needs to know which file to look at.

use std::collections::BTreeMap;
use std::path::{Path, PathBuf};

use protocol::{UnitId, UnitKey};

/// Why the key directory could not be loaded.
#[derive(Debug, thiserror::Error)]
#[non_exhaustive]
pub enum KeyError {
    /// The directory (or a file in it) could not be read.
    #[error("cannot read {}: {source}", path.display())]
    Io {
        /// The path that failed.
        path: PathBuf,
        /// The operating system's reason.
        source: std::io::Error,
    },
    /// A `.key` file whose name is not `unit-<id>.key` with a decimal id of 0..=65535.
    #[error("{}: key files must be named unit-<id>.key with a decimal unit id 0..=65535", path.display())]
    BadName {
        /// The offending file.
        path: PathBuf,
    },
    /// The file does not hold exactly 64 hexadecimal digits.
    #[error("{}: expected 64 hexadecimal digits (a 256-bit key), found {found}", path.display())]
    BadKey {
        /// The offending file.
        path: PathBuf,
        /// What was found instead, without echoing secret material.
        found: String,
    },
    /// Two files name the same unit (e.g. `unit-7.key` and `unit-0007.key`).
    #[error("{} and {} both hold a key for unit {unit}", first.display(), second.display())]
    Duplicate {
        /// The unit named twice.
        unit: u16,
        /// The first file seen.
        first: PathBuf,
        /// The second file seen.
        second: PathBuf,
    },
    /// The directory holds no key files at all: the host could not accept any unit.
    #[error("{}: no unit-<id>.key files found", dir.display())]
    Empty {
        /// The directory searched.
        dir: PathBuf,
    },
    /// A next key for a unit that has no current key: nothing to rotate from.
    #[error(
        "{}: a next key for unit {unit}, which has no current key (unit-<id>.key); enrol the \
         unit instead",
        path.display()
    )]
    NextWithoutCurrent {
        /// The unit.
        unit: u16,
        /// The next key's file.
        path: PathBuf,
    },
}

/// Which of a unit's keys a file holds.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Slot {
    /// `unit-<id>.key`: the key the unit uses.
    Current,
    /// `unit-<id>.next.key`: the key a rotation moves the unit to.
    Next,
}

/// The keys of every unit: what [`load_dir`] read.
#[derive(Debug, Clone, Default, PartialEq, Eq)]
pub struct KeyStore {
    /// Each enrolled unit's key.
    pub current: BTreeMap<UnitId, UnitKey>,
    /// The next key of each unit whose key is being rotated.
    pub next: BTreeMap<UnitId, UnitKey>,
}

/// The unit id and key slot a key file name stands for: `unit-0007.key` -> (7, current),
/// `unit-0007.next.key` -> (7, next). `None` for other names.
pub fn slot_of_file_name(name: &str) -> Option<(UnitId, Slot)> {
    let stem = name.strip_prefix("unit-")?.strip_suffix(".key")?;
    let (digits, slot) = match stem.strip_suffix(".next") {
        Some(d) => (d, Slot::Next),
        None => (stem, Slot::Current),
    };
    if digits.is_empty() || !digits.bytes().all(|b| b.is_ascii_digit()) {
        return None;
    }
    digits.parse::<u16>().ok().map(|u| (UnitId(u), slot))
}

/// The unit id a key file name stands for, in either slot; `None` for other names.
pub fn unit_of_file_name(name: &str) -> Option<UnitId> {
    slot_of_file_name(name).map(|(u, _)| u)
}

/// The canonical file name for a unit's key: `unit-0007.key`.
pub fn file_name_for(unit: UnitId) -> String {
    format!("unit-{:04}.key", unit.0)
}

/// The canonical file name for a unit's next key: `unit-0007.next.key`.
pub fn next_file_name_for(unit: UnitId) -> String {
    format!("unit-{:04}.next.key", unit.0)
}

/// Parses the contents of one key file.
///
/// # Errors
/// [`KeyError::BadKey`] naming `path` when the text is not 64 hex digits.
pub fn parse_key(path: &Path, text: &str) -> Result<UnitKey, KeyError> {
    UnitKey::from_hex(text).ok_or_else(|| {
        let t = text.trim();
        let found = if t.len() != 64 {
            format!("{} characters", t.len())
        } else {
            "a character that is not a hex digit".to_string()
        };
        KeyError::BadKey {
            path: path.to_path_buf(),
            found,
        }
    })
}

/// Loads every `*.key` file of `dir`. Files with other extensions (a README, editor backups)
/// are ignored; a `.key` file with a bad name or content is an error, not silently skipped,
/// since a unit whose key is ignored would be refused for no visible reason.
///
/// # Errors
/// See [`KeyError`]; each names the file concerned.
pub fn load_dir(dir: &Path) -> Result<KeyStore, KeyError> {
    let io = |path: &Path| {
        let path = path.to_path_buf();
        move |source| KeyError::Io { path, source }
    };
    let mut found: BTreeMap<(UnitId, bool), (PathBuf, UnitKey)> = BTreeMap::new();
    for entry in std::fs::read_dir(dir).map_err(io(dir))? {
        let entry = entry.map_err(io(dir))?;
        let path = entry.path();
        if path.extension().and_then(|e| e.to_str()) != Some("key") {
            continue;
        }
        let name = path.file_name().and_then(|n| n.to_str()).unwrap_or("");
        let (unit, slot) =
            slot_of_file_name(name).ok_or_else(|| KeyError::BadName { path: path.clone() })?;
        let text = std::fs::read_to_string(&path).map_err(io(&path))?;
        let key = parse_key(&path, &text)?;
        let at = (unit, slot == Slot::Next);
        if let Some((first, _)) = found.get(&at) {
            // read_dir order is arbitrary: report the pair in name order so the message is stable.
            let (first, second) = if *first < path {
                (first.clone(), path)
            } else {
                (path, first.clone())
            };
            return Err(KeyError::Duplicate {
                unit: unit.0,
                first,
                second,
            });
        }
        found.insert(at, (path, key));
    }
    let mut store = KeyStore::default();
    for ((unit, next), (path, key)) in found {
        if !next {
            store.current.insert(unit, key);
        } else if store.current.contains_key(&unit) {
            store.next.insert(unit, key);
        } else {
            return Err(KeyError::NextWithoutCurrent { unit: unit.0, path });
        }
    }
    if store.current.is_empty() {
        return Err(KeyError::Empty {
            dir: dir.to_path_buf(),
        });
    }
    Ok(store)
}

/// Ends a rotation on disk: `unit-<id>.next.key` replaces `unit-<id>.key` (one rename, then
/// the directory is synced), so a restarted host knows only the key the unit now uses.
///
/// # Errors
/// [`KeyError::Io`] naming the file.
pub fn promote(dir: &Path, unit: UnitId) -> Result<(), KeyError> {
    let next = dir.join(next_file_name_for(unit));
    let current = dir.join(file_name_for(unit));
    std::fs::rename(&next, &current).map_err(|source| KeyError::Io {
        path: next.clone(),
        source,
    })?;
    std::fs::File::open(dir)
        .and_then(|d| d.sync_all())
        .map_err(|source| KeyError::Io {
            path: dir.to_path_buf(),
            source,
        })
}

#[cfg(test)]
mod tests {
    use super::*;

    const HEX: &str = "000102030405060708090a0b0c0d0e0f101112131415161718191a1b1c1d1e1f";

    fn temp_dir(tag: &str) -> PathBuf {
        let d = std::env::temp_dir().join(format!("host-keys-{tag}-{}", std::process::id()));
        let _ = std::fs::remove_dir_all(&d);
        std::fs::create_dir_all(&d).unwrap();
        d
    }

    #[test]
    fn names() {
        assert_eq!(unit_of_file_name("unit-0007.key"), Some(UnitId(7)));
        assert_eq!(unit_of_file_name("unit-65535.key"), Some(UnitId(65535)));
        assert_eq!(unit_of_file_name("unit-65536.key"), None);
        assert_eq!(unit_of_file_name("unit-+7.key"), None);
        assert_eq!(unit_of_file_name("unit-.key"), None);
        assert_eq!(file_name_for(UnitId(7)), "unit-0007.key");
        assert_eq!(
            slot_of_file_name("unit-0007.next.key"),
            Some((UnitId(7), Slot::Next))
        );
        assert_eq!(next_file_name_for(UnitId(7)), "unit-0007.next.key");
        assert_eq!(slot_of_file_name("unit-0007.old.key"), None);
        assert_eq!(slot_of_file_name("unit-.next.key"), None);
    }

    #[test]
    fn loads_a_directory_and_ignores_other_files() {
        let d = temp_dir("ok");
        std::fs::write(d.join("unit-0007.key"), format!("{HEX}\n")).unwrap();
        std::fs::write(d.join("unit-12.key"), HEX.to_uppercase()).unwrap();
        std::fs::write(d.join("README.md"), "not a key").unwrap();
        let keys = load_dir(&d).unwrap();
        assert_eq!(
            keys.current.keys().copied().collect::<Vec<_>>(),
            [UnitId(7), UnitId(12)]
        );
        assert_eq!(keys.current[&UnitId(7)].as_bytes()[31], 0x1f);
        assert!(keys.next.is_empty());
        std::fs::remove_dir_all(&d).unwrap();
    }

    #[test]
    fn a_rotation_loads_both_keys_and_promote_ends_it() {
        let d = temp_dir("rotate");
        let next_hex = HEX.replace('0', "e");
        std::fs::write(d.join("unit-0007.key"), HEX).unwrap();
        std::fs::write(d.join("unit-0007.next.key"), &next_hex).unwrap();
        let keys = load_dir(&d).unwrap();
        assert_eq!(hex::encode(keys.current[&UnitId(7)].as_bytes()), HEX);
        assert_eq!(hex::encode(keys.next[&UnitId(7)].as_bytes()), next_hex);
        promote(&d, UnitId(7)).unwrap();
        let keys = load_dir(&d).unwrap();
        assert_eq!(hex::encode(keys.current[&UnitId(7)].as_bytes()), next_hex);
        assert!(keys.next.is_empty());
        assert!(!d.join("unit-0007.next.key").exists());
        // Nothing to promote: the error names the file.
        let e = promote(&d, UnitId(7)).unwrap_err().to_string();
        assert!(e.contains("unit-0007.next.key"), "{e}");
        // A next key with no current key is refused, naming it.
        std::fs::write(d.join("unit-0009.next.key"), HEX).unwrap();
        let e = load_dir(&d).unwrap_err().to_string();
        assert!(
            e.contains("unit-0009.next.key") && e.contains("unit 9"),
            "{e}"
        );
        std::fs::remove_dir_all(&d).unwrap();
    }

    #[test]
    fn errors_name_the_file() {
        let d = temp_dir("bad");
        std::fs::write(d.join("unit-0003.key"), "abc").unwrap();
        let e = load_dir(&d).unwrap_err().to_string();
        assert!(
            e.contains("unit-0003.key") && e.contains("3 characters"),
            "{e}"
        );

        std::fs::write(d.join("unit-0003.key"), HEX.replace('a', "g")).unwrap();
        let e = load_dir(&d).unwrap_err().to_string();
        assert!(
            e.contains("unit-0003.key") && e.contains("not a hex digit"),
            "{e}"
        );

        std::fs::write(d.join("unit-0003.key"), HEX).unwrap();
        std::fs::write(d.join("unit-3.key"), HEX).unwrap();
        let e = load_dir(&d).unwrap_err().to_string();
        assert!(
            e.contains("unit-0003.key") && e.contains("unit-3.key"),
            "{e}"
        );
        assert!(e.contains("unit 3"), "{e}");

        std::fs::remove_file(d.join("unit-3.key")).unwrap();
        std::fs::write(d.join("camera7.key"), HEX).unwrap();
        let e = load_dir(&d).unwrap_err().to_string();
        assert!(e.contains("camera7.key"), "{e}");

        let empty = temp_dir("empty");
        let e = load_dir(&empty).unwrap_err().to_string();
        assert!(e.contains("no unit-<id>.key"), "{e}");
        let e = load_dir(&empty.join("missing")).unwrap_err().to_string();
        assert!(e.contains("missing"), "{e}");
        std::fs::remove_dir_all(&d).unwrap();
        std::fs::remove_dir_all(&empty).unwrap();
    }
}
