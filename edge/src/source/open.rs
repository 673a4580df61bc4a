//! From a `[sensor]` section to a running source: the one place that knows every kind.

#[cfg(feature = "openni2")]
use std::time::Duration;

use super::replay::ReplaySource;
use super::DepthSource;
use crate::config::{SensorConfig, SensorKind};
use crate::ps1080::params::Resolution;
use crate::ps1080::{RusbConnector, Xtion, XtionConfig};

/// Why a configured source could not be opened: the key whose value it came from, and the
/// source's own error (which names the device or file).
#[derive(Debug, thiserror::Error)]
#[error("{key}: {source}")]
pub struct OpenError {
    /// Dotted configuration key.
    pub key: &'static str,
    /// What failed.
    pub source: Box<dyn std::error::Error + Send + Sync>,
}

fn at(key: &'static str) -> impl FnOnce(Box<dyn std::error::Error + Send + Sync>) -> OpenError {
    move |source| OpenError { key, source }
}

/// Opens the source a `[sensor]` section describes.
///
/// # Errors
/// [`OpenError`] naming the key at fault: the section itself ([`SensorConfig::kind`]), a
/// device that cannot be opened (`sensor.kind` / `sensor.serial` / `sensor.uri`) or a file
/// that cannot be replayed (`sensor.path`).
pub fn open(cfg: &SensorConfig) -> Result<Box<dyn DepthSource + Send>, OpenError> {
    let resolution = if cfg.resolution == "vga" {
        Resolution::Vga
    } else {
        Resolution::Qvga
    };
    match cfg.kind().map_err(|e| OpenError {
        key: "sensor",
        source: Box::new(e),
    })? {
        SensorKind::Xtion => {
            let key = if cfg.serial.is_some() {
                "sensor.serial"
            } else {
                "sensor.kind"
            };
            let connector = match &cfg.serial {
                Some(s) => RusbConnector::with_serial(s.clone()),
                None => RusbConnector::new(),
            }
            .map_err(|e| at(key)(Box::new(e)))?;
            let xtion = Xtion::open(
                connector,
                XtionConfig {
                    resolution,
                    fps: u16::from(cfg.fps),
                    ..XtionConfig::default()
                },
            )
            .map_err(|e| at(key)(Box::new(e)))?;
            Ok(Box::new(xtion))
        }
        SensorKind::Replay(r) => Ok(Box::new(
            ReplaySource::open(r).map_err(|e| at("sensor.path")(Box::new(e)))?,
        )),
        #[cfg(feature = "openni2")]
        SensorKind::OpenNi2 { uri } => {
            let (w, h) = resolution.size();
            let src = super::openni2::OpenNi2Source::open(super::openni2::OpenNi2Config {
                uri,
                width: w,
                height: h,
                fps: cfg.fps.into(),
                frame_timeout: Duration::from_secs(2),
            })
            .map_err(|e| at("sensor.uri")(Box::new(e)))?;
            Ok(Box::new(src))
        }
        #[cfg(not(feature = "openni2"))]
        SensorKind::OpenNi2 { .. } => Err(at("sensor.kind")(
            "openni2: this edge was built without the `openni2` feature".into(),
        )),
    }
}
