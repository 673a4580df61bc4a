//! The integral image of a depth image: prefix sums of valid depth and of the count of valid
//! pixels, so the mean valid depth of any box costs four lookups (glimpses, downsampling).

use super::{check_shape, Camera, DepthImage, ShapeError};

/// A depth image prepared for many box means.
#[derive(Debug, Clone)]
pub struct IntegralImage {
    width: usize,
    height: usize,
    camera: Camera,
    /// (height + 1) x (width + 1) prefix sums of valid depth, metres.
    sum: Vec<f64>,
    /// (height + 1) x (width + 1) prefix counts of valid pixels.
    count: Vec<u32>,
}

impl IntegralImage {
    /// The integral image of `image`.
    pub fn of(image: &DepthImage) -> Self {
        Self::build(
            image.metres(),
            image.width(),
            image.height(),
            image.camera(),
        )
    }

    /// The integral image of `depth` (row-major, metres, 0 or non-finite = no reading).
    ///
    /// # Errors
    /// [`ShapeError`] if `depth.len() != width * height`.
    pub fn new(
        depth: &[f32],
        width: usize,
        height: usize,
        camera: Camera,
    ) -> Result<Self, ShapeError> {
        check_shape(depth.len(), width, height)?;
        Ok(Self::build(depth, width, height, camera))
    }

    fn build(depth: &[f32], width: usize, height: usize, camera: Camera) -> Self {
        let stride = width + 1;
        let mut sum = vec![0f64; stride * (height + 1)];
        let mut count = vec![0u32; stride * (height + 1)];
        for v in 0..height {
            let (mut row_sum, mut row_count) = (0f64, 0u32);
            for u in 0..width {
                let z = depth[v * width + u];
                if z > 0.0 && z.is_finite() {
                    row_sum += f64::from(z);
                    row_count += 1;
                }
                let at = (v + 1) * stride + u + 1;
                sum[at] = sum[at - stride] + row_sum;
                count[at] = count[at - stride] + row_count;
            }
        }
        Self {
            width,
            height,
            camera,
            sum,
            count,
        }
    }

    /// The camera of the image.
    pub fn camera(&self) -> Camera {
        self.camera
    }

    /// Image width and height.
    pub fn size(&self) -> (usize, usize) {
        (self.width, self.height)
    }

    /// Sum of valid depth and count of valid pixels in columns [u0, u1) x rows [v0, v1),
    /// clipped to the image.
    pub fn box_stats(&self, u0: i64, u1: i64, v0: i64, v1: i64) -> (f64, u32) {
        let clip = |x: i64, n: usize| x.clamp(0, n as i64) as usize;
        let (u0, u1) = (clip(u0, self.width), clip(u1, self.width));
        let (v0, v1) = (clip(v0, self.height), clip(v1, self.height));
        if u0 >= u1 || v0 >= v1 {
            return (0.0, 0);
        }
        let s = self.width + 1;
        let at = |u: usize, v: usize| v * s + u;
        let sum = self.sum[at(u1, v1)] - self.sum[at(u0, v1)] - self.sum[at(u1, v0)]
            + self.sum[at(u0, v0)];
        let cnt = self.count[at(u1, v1)] + self.count[at(u0, v0)]
            - self.count[at(u0, v1)]
            - self.count[at(u1, v0)];
        (sum, cnt)
    }
}
