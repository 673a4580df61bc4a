//! Depth sources: the [`DepthSource`] trait every producer of depth frames implements, the
//! [`DepthFrame`] they produce, their typed errors, and the sources the unit can be configured
//! with (`[sensor] kind`, `docs/edge-sources.md`):
//!
//! | kind | module | what |
//! |---|---|---|
//! | `xtion` | [`crate::ps1080`] | the project's PS1080 driver over USB (rusb) |
//! | `replay` | [`replay`] | the unit's own recordings ([`recording`]) and, with the `itop` feature, ITOP depth maps ([`itop`]) |
//! | `openni2` | `openni2` (feature `openni2`) | any OpenNI2 device or `.oni` recording, through libOpenNI2 |
//!
//! (The fourth source, the loopback simulator in `tools`, is an `xtion` on a simulated USB bus.)
//! [`open`] turns a checked `[sensor]` section into a source. The unit's pipeline only ever sees
//! the trait, so it runs the same on a live sensor, on the loopback simulator and on
//! recordings.

use std::time::{Duration, Instant};

use crate::image::Camera;

#[cfg(feature = "itop")]
pub mod itop;
#[cfg(feature = "openni2")]
pub mod openni2;
pub mod recording;
pub mod replay;

mod open;
pub use open::open;

/// One depth frame.
#[derive(Debug, Clone, PartialEq)]
pub struct DepthFrame {
    /// Pixels per row.
    pub width: usize,
    /// Rows.
    pub height: usize,
    /// Row-major depth along the optical axis, millimetres; 0 = no reading.
    pub depth_mm: Vec<u16>,
    /// The camera at this resolution.
    pub camera: Camera,
    /// Device clock at the end of the frame, microseconds since the stream started counting
    /// (unwrapped to 64 bits).
    pub device_time_us: u64,
    /// When the host finished receiving the frame.
    pub received: Instant,
    /// Sequence number from the source: consecutive frames differ by one, so a jump counts the
    /// frames dropped in between.
    pub frame_number: u64,
}

impl DepthFrame {
    /// Depth of pixel (u, v) in metres; 0 for no reading or outside the image.
    pub fn metres_at(&self, u: usize, v: usize) -> f32 {
        if u >= self.width || v >= self.height {
            return 0.0;
        }
        f32::from(self.depth_mm[v * self.width + u]) * 1e-3
    }

    /// The whole frame in metres (0 = no reading).
    pub fn to_metres(&self) -> Vec<f32> {
        self.depth_mm.iter().map(|&d| f32::from(d) * 1e-3).collect()
    }
}

/// Why a source produced no frame.
#[derive(Debug, thiserror::Error)]
#[non_exhaustive]
pub enum SourceError {
    /// The device is gone; [`DepthSource::reopen`] may bring it back.
    #[error("depth source disconnected")]
    Disconnected,
    /// No frame arrived in time; the source is still open.
    #[error("no depth frame within {waited:?}")]
    Timeout {
        /// How long the caller waited.
        waited: Duration,
    },
    /// A finite source (a recording) has no more frames.
    #[error("depth source has no more frames")]
    Ended,
    /// The source failed in a way of its own; the message names it.
    #[error("depth source failed: {0}")]
    Device(#[source] Box<dyn std::error::Error + Send + Sync>),
}

/// A producer of depth frames.
pub trait DepthSource {
    /// Waits for the next frame.
    ///
    /// # Errors
    /// [`SourceError::Timeout`] when none arrived in the source's timeout,
    /// [`SourceError::Disconnected`] once the device is gone (every call until a successful
    /// [`DepthSource::reopen`]), others as the source defines them.
    fn next_frame(&mut self) -> Result<DepthFrame, SourceError>;

    /// Closes whatever is left of the device and opens it again with the same configuration.
    ///
    /// # Errors
    /// [`SourceError::Disconnected`] while the device is still absent, others as
    /// [`DepthSource::next_frame`].
    fn reopen(&mut self) -> Result<(), SourceError>;
}

/// A boxed source is a source, so [`open`] can hand the pipeline whichever kind the
/// configuration names.
impl<S: DepthSource + ?Sized> DepthSource for Box<S> {
    fn next_frame(&mut self) -> Result<DepthFrame, SourceError> {
        (**self).next_frame()
    }

    fn reopen(&mut self) -> Result<(), SourceError> {
        (**self).reopen()
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn metres_and_bounds() {
        let f = DepthFrame {
            width: 3,
            height: 2,
            depth_mm: vec![0, 1000, 2500, 3, 4, 65535],
            camera: Camera {
                fx: 1.0,
                fy: 1.0,
                cx: 1.0,
                cy: 1.0,
            },
            device_time_us: 0,
            received: Instant::now(),
            frame_number: 0,
        };
        assert_eq!(f.metres_at(1, 0), 1.0);
        assert_eq!(f.metres_at(2, 0), 2.5);
        assert_eq!(f.metres_at(0, 0), 0.0);
        assert_eq!(f.metres_at(3, 0), 0.0);
        assert_eq!(f.metres_at(0, 2), 0.0);
        assert_eq!(f.to_metres()[5], 65.535);
        let e = SourceError::Timeout {
            waited: Duration::from_millis(5),
        };
        assert_eq!(e.to_string(), "no depth frame within 5ms");
    }
}
