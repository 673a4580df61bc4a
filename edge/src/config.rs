//! The unit's configuration file (TOML), e.g. `/etc/ceiling-pose/unit.toml`:
//!
//! ```toml
//! unit_id = 7
//! key_file = "/etc/ceiling-pose/unit.key"   # 64 hex digits, the unit's 32-byte key
//! host = "192.168.10.2:7700"
//! bind = "0.0.0.0:0"                        # optional
//! state_dir = "/var/lib/ceiling-pose"       # optional: the boot epoch (`epoch`), background
//!
//! [sensor]
//! kind = "xtion"          # xtion (the project's driver, rusb) | replay | openni2
//! resolution = "qvga"     # xtion, openni2: qvga | vga (halved to QVGA for the model)
//! fps = 30                # xtion, openni2: 25 | 30 | 60
//! serial = "1234"         # xtion, optional: pick one Xtion of several
//! view = "top"            # top (ceiling) | side (wall)
//!
//! [model]
//! path = "/usr/share/ceiling-pose/edge-top"   # X.safetensors + X.json
//! threads = 1
//! iterations = 3          # optional: refinement iterations (default: as trained)
//!
//! [people]
//! background = "/var/lib/ceiling-pose/background.bin"   # optional; learned if absent
//! learn_frames = 30
//! adapt_after_s = 120     # optional: lasting room changes become background (0: never)
//! ```
//!
//! The other sources (`docs/edge-sources.md`):
//!
//! ```toml
//! [sensor]
//! kind = "replay"
//! path = "/var/lib/ceiling-pose/ward.cpdepth"  # an `edge record` file, or an ITOP
//!                                              # *_depth_map.h5 (needs the `itop` feature)
//! pace = "sensor"         # sensor (recorded rate; 30 fps for ITOP) | fast (as fast as used)
//! loop = false            # start again at the end (default: stop, the unit exits)
//!
//! [sensor]
//! kind = "openni2"        # needs the `openni2` feature and libOpenNI2
//! uri = "1d27/0601@1/5"   # optional: a device URI or a .oni recording; absent = first device
//! ```
//!
//! A replay takes its frame size, intrinsics and rate from the file (`resolution` and `fps`
//! are not used). Every error names the key at fault (`sensor.fps: ...`), a key that belongs
//! to another kind of sensor is an error too, and a value given on the command line replaces
//! the file's.

use std::net::SocketAddr;
use std::path::{Path, PathBuf};

use protocol::UnitKey;
use serde::Deserialize;

/// Errors of reading or checking a configuration.
#[derive(Debug, thiserror::Error)]
pub enum ConfigError {
    /// The file could not be read.
    #[error("{path}: {source}")]
    Io {
        /// The file.
        path: String,
        /// Cause.
        source: std::io::Error,
    },
    /// TOML syntax, an unknown key, or a value of the wrong type (the message names the key).
    #[error("{path}: {message}")]
    Parse {
        /// The file.
        path: String,
        /// toml's message, with the key and line.
        message: String,
    },
    /// A value that parses but cannot work.
    #[error("{key}: {reason}")]
    Invalid {
        /// Dotted key.
        key: &'static str,
        /// What is wrong.
        reason: String,
    },
}

fn invalid(key: &'static str, reason: impl Into<String>) -> ConfigError {
    ConfigError::Invalid {
        key,
        reason: reason.into(),
    }
}

/// Sensor section.
#[derive(Debug, Clone, PartialEq, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct SensorConfig {
    /// `xtion`.
    #[serde(default = "default_kind")]
    pub kind: String,
    /// `qvga` or `vga`.
    #[serde(default = "default_resolution")]
    pub resolution: String,
    /// Frames per second (25, 30 or 60).
    #[serde(default = "default_fps")]
    pub fps: u8,
    /// USB serial of the Xtion to open.
    #[serde(default)]
    pub serial: Option<String>,
    /// `top` or `side`.
    #[serde(default = "default_view")]
    pub view: String,
    /// Replay: the file to play.
    #[serde(default)]
    pub path: Option<PathBuf>,
    /// Replay: `sensor` (default) or `fast`.
    #[serde(default)]
    pub pace: Option<String>,
    /// Replay: start again at the end of the file.
    #[serde(default, rename = "loop")]
    pub looping: Option<bool>,
    /// OpenNI2: device URI or `.oni` file; `None` = the first device.
    #[serde(default)]
    pub uri: Option<String>,
}

/// The source a checked `[sensor]` section describes.
#[derive(Debug, Clone, PartialEq)]
pub enum SensorKind {
    /// The project's PS1080 driver.
    Xtion,
    /// A file.
    Replay(crate::source::replay::ReplayConfig),
    /// OpenNI2 (only built with the `openni2` feature): device URI or `.oni` file.
    OpenNi2 {
        /// `None` = the first device.
        uri: Option<String>,
    },
}

impl SensorConfig {
    /// Checks the kind and the keys that belong to it.
    ///
    /// # Errors
    /// [`ConfigError::Invalid`] naming the key.
    pub fn kind(&self) -> Result<SensorKind, ConfigError> {
        use crate::source::replay::{Pace, ReplayConfig};
        let only = |key: &'static str, set: bool, kind: &str| {
            if set {
                Err(invalid(
                    key,
                    format!("only used with kind = {kind:?} (kind is {:?})", self.kind),
                ))
            } else {
                Ok(())
            }
        };
        let replay_keys = |s: &Self| -> Result<(), ConfigError> {
            only("sensor.path", s.path.is_some(), "replay")?;
            only("sensor.pace", s.pace.is_some(), "replay")?;
            only("sensor.loop", s.looping.is_some(), "replay")
        };
        match self.kind.as_str() {
            "xtion" => {
                replay_keys(self)?;
                only("sensor.uri", self.uri.is_some(), "openni2")?;
                Ok(SensorKind::Xtion)
            }
            "replay" => {
                only("sensor.serial", self.serial.is_some(), "xtion")?;
                only("sensor.uri", self.uri.is_some(), "openni2")?;
                let path = self.path.clone().ok_or_else(|| {
                    invalid(
                        "sensor.path",
                        "missing: kind = \"replay\" needs the file to play",
                    )
                })?;
                let pace = match self.pace.as_deref() {
                    None => Pace::Sensor,
                    Some(p) => Pace::parse(p).ok_or_else(|| {
                        invalid(
                            "sensor.pace",
                            format!("{p:?}: expected \"sensor\" or \"fast\""),
                        )
                    })?,
                };
                Ok(SensorKind::Replay(ReplayConfig {
                    path,
                    pace,
                    looping: self.looping.unwrap_or(false),
                }))
            }
            "openni2" => {
                replay_keys(self)?;
                only("sensor.serial", self.serial.is_some(), "xtion")?;
                if !cfg!(feature = "openni2") {
                    return Err(invalid(
                        "sensor.kind",
                        "\"openni2\": this edge was built without the `openni2` feature \
                         (cargo build -p edge --features openni2, needs libopenni2-dev)",
                    ));
                }
                Ok(SensorKind::OpenNi2 {
                    uri: self.uri.clone(),
                })
            }
            other => Err(invalid(
                "sensor.kind",
                format!("{other:?}: expected \"xtion\", \"replay\" or \"openni2\""),
            )),
        }
    }
}

/// Model section.
#[derive(Debug, Clone, PartialEq, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct ModelConfig {
    /// Base path of the weights.
    pub path: PathBuf,
    /// Inference threads.
    #[serde(default = "default_threads")]
    pub threads: usize,
    /// Refinement iterations per frame, 1 to the number trained (default: as trained).
    /// Fewer is faster; with the shipped weights fewer is also more accurate (their error is
    /// lowest after 2-3 iterations, `docs/eval/edge-top/results.md`).
    #[serde(default)]
    pub iterations: Option<usize>,
}

/// People section.
#[derive(Debug, Clone, PartialEq, Deserialize, Default)]
#[serde(deny_unknown_fields)]
pub struct PeopleConfig {
    /// Saved background file.
    #[serde(default)]
    pub background: Option<PathBuf>,
    /// Frames to learn the background from.
    #[serde(default)]
    pub learn_frames: Option<usize>,
    /// A lasting change of the room (furniture moved) becomes background after this long,
    /// seconds; 0: never adapt. People never become background (`edge::people::background`).
    #[serde(default)]
    pub adapt_after_s: Option<f64>,
}

/// The whole file.
#[derive(Debug, Clone, PartialEq, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct UnitConfig {
    /// This unit's id (1..=65535).
    pub unit_id: u16,
    /// File holding the key as 64 hex digits.
    pub key_file: PathBuf,
    /// Host address, `ip:port`.
    pub host: String,
    /// Local address to bind.
    #[serde(default = "default_bind")]
    pub bind: String,
    /// The unit's state directory: its boot epoch file (`edge::epoch`) lives here.
    #[serde(default = "default_state_dir")]
    pub state_dir: PathBuf,
    /// Sensor.
    pub sensor: SensorConfig,
    /// Model.
    pub model: ModelConfig,
    /// People finding.
    #[serde(default)]
    pub people: PeopleConfig,
}

fn default_kind() -> String {
    "xtion".into()
}
fn default_resolution() -> String {
    "qvga".into()
}
fn default_fps() -> u8 {
    30
}
fn default_view() -> String {
    "top".into()
}
fn default_threads() -> usize {
    1
}
fn default_bind() -> String {
    "0.0.0.0:0".into()
}
fn default_state_dir() -> PathBuf {
    PathBuf::from("/var/lib/ceiling-pose")
}

impl UnitConfig {
    /// Parses TOML text (`path` is only used in messages).
    ///
    /// # Errors
    /// [`ConfigError::Parse`] naming the key and line.
    pub fn parse(text: &str, path: &str) -> Result<Self, ConfigError> {
        toml::from_str(text).map_err(|e| ConfigError::Parse {
            path: path.into(),
            message: e.to_string(),
        })
    }

    /// Reads and parses a file.
    ///
    /// # Errors
    /// [`ConfigError::Io`] or [`ConfigError::Parse`].
    pub fn load(path: &Path) -> Result<Self, ConfigError> {
        let text = std::fs::read_to_string(path).map_err(|source| ConfigError::Io {
            path: path.display().to_string(),
            source,
        })?;
        Self::parse(&text, &path.display().to_string())
    }

    /// Checks every value; returns the host address.
    ///
    /// # Errors
    /// [`ConfigError::Invalid`] naming the key.
    pub fn check(&self) -> Result<(SocketAddr, SocketAddr), ConfigError> {
        if self.unit_id == 0 {
            return Err(invalid("unit_id", "must be 1..=65535 (0 is reserved)"));
        }
        let host: SocketAddr = self
            .host
            .parse()
            .map_err(|e| invalid("host", format!("{:?} is not ip:port ({e})", self.host)))?;
        let bind: SocketAddr = self
            .bind
            .parse()
            .map_err(|e| invalid("bind", format!("{:?} is not ip:port ({e})", self.bind)))?;
        self.sensor.kind()?;
        if !matches!(self.sensor.resolution.as_str(), "qvga" | "vga") {
            return Err(invalid(
                "sensor.resolution",
                format!("{:?}: expected \"qvga\" or \"vga\"", self.sensor.resolution),
            ));
        }
        if !matches!(self.sensor.fps, 25 | 30 | 60) {
            return Err(invalid(
                "sensor.fps",
                format!("{}: expected 25, 30 or 60", self.sensor.fps),
            ));
        }
        if !matches!(self.sensor.view.as_str(), "top" | "side") {
            return Err(invalid(
                "sensor.view",
                format!("{:?}: expected \"top\" or \"side\"", self.sensor.view),
            ));
        }
        if self.model.threads == 0 || self.model.threads > 64 {
            return Err(invalid("model.threads", "must be 1..=64"));
        }
        if self.model.iterations.is_some_and(|n| n == 0 || n > 64) {
            return Err(invalid("model.iterations", "must be 1..=64"));
        }
        if let Some(s) = self.people.adapt_after_s {
            if !(s.is_finite() && (s == 0.0 || (1.0..=86_400.0).contains(&s))) {
                return Err(invalid(
                    "people.adapt_after_s",
                    format!("{s}: seconds, 1..=86400 (0: never adapt)"),
                ));
            }
        }
        Ok((host, bind))
    }

    /// The boot epoch file in the state directory.
    pub fn epoch_file(&self) -> PathBuf {
        crate::epoch::EpochFile::path_in(&self.state_dir)
    }

    /// Reads the key file.
    ///
    /// # Errors
    /// [`ConfigError::Invalid`] for `key_file` (unreadable, or not 64 hex digits).
    pub fn key(&self) -> Result<UnitKey, ConfigError> {
        let text = std::fs::read_to_string(&self.key_file)
            .map_err(|e| invalid("key_file", format!("{}: {e}", self.key_file.display())))?;
        UnitKey::from_hex(text.trim()).ok_or_else(|| {
            invalid(
                "key_file",
                format!("{}: expected 64 hex digits", self.key_file.display()),
            )
        })
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    const GOOD: &str = r#"
unit_id = 7
key_file = "/nonexistent/unit.key"
host = "127.0.0.1:7700"

[sensor]
fps = 30

[model]
path = "weights/edge-top"
"#;

    #[test]
    fn a_minimal_file_gets_the_defaults() {
        let c = UnitConfig::parse(GOOD, "unit.toml").unwrap();
        let (host, bind) = c.check().unwrap();
        assert_eq!(host.port(), 7700);
        assert_eq!(bind.port(), 0);
        assert_eq!(c.sensor.resolution, "qvga");
        assert_eq!(c.sensor.view, "top");
        assert_eq!(c.model.threads, 1);
    }

    #[test]
    fn bad_values_name_their_key() {
        let cases = [
            (GOOD.replace("fps = 30", "fps = 31"), "sensor.fps"),
            (GOOD.replace("127.0.0.1:7700", "localhost"), "host"),
            (GOOD.replace("unit_id = 7", "unit_id = 0"), "unit_id"),
        ];
        for (text, key) in cases {
            let e = UnitConfig::parse(&text, "unit.toml")
                .unwrap()
                .check()
                .unwrap_err();
            assert!(e.to_string().starts_with(key), "{e}");
        }
        // Type errors and unknown keys come from the parser, with the key named.
        let e = UnitConfig::parse(&GOOD.replace("fps = 30", "fps = \"fast\""), "unit.toml")
            .unwrap_err()
            .to_string();
        assert!(e.contains("fps"), "{e}");
        let e = UnitConfig::parse(
            &format!("{GOOD}\n[people]\nbackgroud = \"x\"\n"),
            "unit.toml",
        )
        .unwrap_err()
        .to_string();
        assert!(e.contains("backgroud"), "{e}");
        let e = UnitConfig::parse(&GOOD.replace("unit_id = 7\n", ""), "unit.toml")
            .unwrap_err()
            .to_string();
        assert!(e.contains("unit_id"), "{e}");
    }

    #[test]
    fn replay_and_openni2_sections_are_checked() {
        use crate::source::replay::Pace;
        let replay = GOOD.replace(
            "fps = 30",
            "kind = \"replay\"\npath = \"/data/r.cpdepth\"\npace = \"fast\"\nloop = true",
        );
        let c = UnitConfig::parse(&replay, "unit.toml").unwrap();
        c.check().unwrap();
        match c.sensor.kind().unwrap() {
            SensorKind::Replay(r) => {
                assert_eq!(r.path, PathBuf::from("/data/r.cpdepth"));
                assert_eq!((r.pace, r.looping), (Pace::Fast, true));
            }
            k => panic!("{k:?}"),
        }
        let defaults = GOOD.replace("fps = 30", "kind = \"replay\"\npath = \"x.h5\"");
        let c = UnitConfig::parse(&defaults, "unit.toml").unwrap();
        match c.sensor.kind().unwrap() {
            SensorKind::Replay(r) => assert_eq!((r.pace, r.looping), (Pace::Sensor, false)),
            k => panic!("{k:?}"),
        }
        let cases = [
            (GOOD.replace("fps = 30", "kind = \"replay\""), "sensor.path"),
            (
                replay.replace("pace = \"fast\"", "pace = \"slow\""),
                "sensor.pace",
            ),
            (GOOD.replace("fps = 30", "path = \"x\""), "sensor.path"),
            (GOOD.replace("fps = 30", "loop = true"), "sensor.loop"),
            (GOOD.replace("fps = 30", "uri = \"x\""), "sensor.uri"),
            (
                replay.replace("loop = true", "serial = \"1\""),
                "sensor.serial",
            ),
            (GOOD.replace("fps = 30", "kind = \"kinect\""), "sensor.kind"),
        ];
        for (text, key) in cases {
            let e = UnitConfig::parse(&text, "unit.toml")
                .unwrap()
                .check()
                .unwrap_err();
            assert!(e.to_string().starts_with(key), "{e}");
        }
        let oni = GOOD.replace("fps = 30", "kind = \"openni2\"\nuri = \"a.oni\"");
        let c = UnitConfig::parse(&oni, "unit.toml").unwrap();
        if cfg!(feature = "openni2") {
            assert_eq!(
                c.sensor.kind().unwrap(),
                SensorKind::OpenNi2 {
                    uri: Some("a.oni".into())
                }
            );
        } else {
            let e = c.check().unwrap_err().to_string();
            assert!(e.starts_with("sensor.kind") && e.contains("openni2"), "{e}");
        }
    }

    #[test]
    fn the_shipped_example_is_valid() {
        let c = UnitConfig::parse(
            include_str!("../../deploy/unit.toml.example"),
            "deploy/unit.toml.example",
        )
        .unwrap();
        c.check().unwrap();
        assert_eq!(c.sensor.view, "top");
        assert_eq!(c.people.adapt_after_s, Some(120.0));
    }

    #[test]
    fn the_background_adaptation_time_is_checked() {
        let with = |v: &str| {
            let text = format!("{GOOD}\n[people]\nadapt_after_s = {v}\n");
            UnitConfig::parse(&text, "unit.toml").unwrap().check()
        };
        with("0").unwrap();
        with("600").unwrap();
        for bad in ["-1", "0.5", "1e9", "nan"] {
            let e = with(bad).unwrap_err().to_string();
            assert!(e.starts_with("people.adapt_after_s"), "{bad}: {e}");
        }
    }

    #[test]
    fn a_bad_key_file_is_named() {
        let dir = tempfile::tempdir().unwrap();
        let p = dir.path().join("unit.key");
        std::fs::write(&p, "abc").unwrap();
        let mut c = UnitConfig::parse(GOOD, "unit.toml").unwrap();
        c.key_file = p;
        let e = c.key().unwrap_err().to_string();
        assert!(e.starts_with("key_file") && e.contains("64 hex"), "{e}");
        c.key_file = dir.path().join("missing.key");
        assert!(c.key().unwrap_err().to_string().contains("missing.key"));
    }
}
