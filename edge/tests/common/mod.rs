//! What several of edge's integration tests share.

use std::time::Instant;

use edge::image::Camera;
use edge::source::{DepthFrame, DepthSource, SourceError};

/// An empty floor 2.9 m below the camera for `empty` frames, then a 1.5 m tall box (a person
/// seen from above: its top 1.4 m from the camera, 0.34 x 0.34 m) around the image centre.
pub struct Ward {
    /// The next frame's number.
    pub next: u64,
    /// Frames of the empty floor first.
    pub empty: u64,
    /// Frames in all; then the source ends.
    pub count: u64,
}

/// The intrinsics of its 320 x 240 frames.
pub const WARD_K: Camera = Camera {
    fx: 285.71,
    fy: 285.71,
    cx: 160.0,
    cy: 120.0,
};

impl DepthSource for Ward {
    fn next_frame(&mut self) -> Result<DepthFrame, SourceError> {
        if self.next == self.count {
            return Err(SourceError::Ended);
        }
        let n = self.next;
        self.next += 1;
        let depth_mm = (0..320 * 240)
            .map(|i| {
                let (u, v) = (i % 320, i / 320);
                let person = n >= self.empty && (125..195).contains(&u) && (85..155).contains(&v);
                if person {
                    1400
                } else {
                    2900
                }
            })
            .collect();
        Ok(DepthFrame {
            width: 320,
            height: 240,
            depth_mm,
            camera: WARD_K,
            device_time_us: n * 33_333,
            received: Instant::now(),
            frame_number: n,
        })
    }
    fn reopen(&mut self) -> Result<(), SourceError> {
        Ok(())
    }
}
