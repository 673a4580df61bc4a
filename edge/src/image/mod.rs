//! The unit's image vocabulary: the one pinhole [`Camera`] every stage shares (sources, people
//! finding, glimpses, skeletons, and the synthetic world in `tools`), the [`DepthImage`] in
//! metres that people finding and the pose model read, and its [`IntegralImage`] (box sums in
//! O(1), what glimpses and the finder's boxes are cut from).
//!
//! Camera frame: X right, Y up, Z forward, metres; u is the image column, v the row (down).

mod integral;

pub use integral::IntegralImage;

/// Pinhole intrinsics of a depth image, pixels (u = column right, v = row down; Y is up). The
/// image size travels with the image ([`DepthImage`], `source::DepthFrame`), not the camera.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Camera {
    /// Focal length along columns.
    pub fx: f32,
    /// Focal length along rows.
    pub fy: f32,
    /// Principal point column.
    pub cx: f32,
    /// Principal point row.
    pub cy: f32,
}

impl Camera {
    /// The ITOP convention at 320 x 240: f = 1 / 0.0035, principal point (160, 120).
    pub const ITOP: Camera = Camera {
        fx: 1.0 / 0.0035,
        fy: 1.0 / 0.0035,
        cx: 160.0,
        cy: 120.0,
    };

    /// Image coordinates (u, v) of a camera-frame point (X right, Y up, Z forward, metres).
    pub fn project(&self, p: [f32; 3]) -> (f32, f32) {
        (
            self.cx + self.fx * p[0] / p[2],
            self.cy - self.fy * p[1] / p[2],
        )
    }

    /// The camera-frame point at pixel (u, v) and depth z.
    pub fn unproject(&self, u: f32, v: f32, z: f32) -> [f32; 3] {
        [(u - self.cx) * z / self.fx, (self.cy - v) * z / self.fy, z]
    }

    /// The camera as the wire's [`protocol::Intrinsics`] of a `width` x `height` image.
    pub fn to_wire(&self, width: usize, height: usize) -> protocol::Intrinsics {
        protocol::Intrinsics {
            fx: self.fx,
            fy: self.fy,
            cx: self.cx,
            cy: self.cy,
            width: u16::try_from(width).unwrap_or(u16::MAX),
            height: u16::try_from(height).unwrap_or(u16::MAX),
        }
    }
}

/// A depth image in metres along the optical axis, row-major; 0 (or not finite) = no reading.
#[derive(Debug, Clone, PartialEq)]
pub struct DepthImage {
    width: usize,
    height: usize,
    metres: Vec<f32>,
    camera: Camera,
}

/// An image whose pixel count is not its width times its height.
#[derive(Debug, Clone, PartialEq, Eq, thiserror::Error)]
#[error("depth image has {pixels} pixels, expected {width} x {height} = {}", width.saturating_mul(*height))]
pub struct ShapeError {
    /// Pixels given.
    pub pixels: usize,
    /// Columns claimed.
    pub width: usize,
    /// Rows claimed.
    pub height: usize,
}

impl DepthImage {
    /// Wraps `metres` (row-major, `width * height` pixels).
    ///
    /// # Errors
    /// [`ShapeError`] if the pixel count does not match.
    pub fn new(
        metres: Vec<f32>,
        width: usize,
        height: usize,
        camera: Camera,
    ) -> Result<Self, ShapeError> {
        check_shape(metres.len(), width, height)?;
        Ok(Self {
            width,
            height,
            metres,
            camera,
        })
    }

    /// Columns.
    pub fn width(&self) -> usize {
        self.width
    }

    /// Rows.
    pub fn height(&self) -> usize {
        self.height
    }

    /// The camera.
    pub fn camera(&self) -> Camera {
        self.camera
    }

    /// The pixels, row-major, metres.
    pub fn metres(&self) -> &[f32] {
        &self.metres
    }
}

/// Checks that `pixels == width * height`.
fn check_shape(pixels: usize, width: usize, height: usize) -> Result<(), ShapeError> {
    if width.checked_mul(height) == Some(pixels) {
        Ok(())
    } else {
        Err(ShapeError {
            pixels,
            width,
            height,
        })
    }
}
