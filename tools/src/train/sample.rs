//! One training example as the model sees it: the sensor depth image, the person's foreground
//! centroid (where the mean pose is placed), and the ground truth.

use edge::image::IntegralImage;
use edge::image::{Camera, ShapeError};
use edge::model::config::JOINTS;
use edge::model::input::Pose;

use crate::world::labels::ValidityRule;
use crate::world::scene::SceneConfig;
use crate::world::sensor::Sensor;
use crate::world::{generate_frame, Sample, WorldError};

/// A labelled depth frame ready for training or evaluation.
#[derive(Debug, Clone)]
pub struct TrainSample {
    /// Sensor depth, metres, row-major, 0 = no reading.
    pub depth: Vec<f32>,
    /// Image width.
    pub width: usize,
    /// Image height.
    pub height: usize,
    /// Intrinsics.
    pub camera: Camera,
    /// Ground-truth joints, camera frame, metres.
    pub joints: Pose,
    /// Ground-truth visibility.
    pub visible: [bool; JOINTS],
    /// Centroid of the person's valid depth points, camera frame, metres.
    pub centroid: [f32; 3],
}

impl TrainSample {
    /// The frame prepared for glimpses.
    ///
    /// # Errors
    /// A size mismatch (cannot happen for samples built here).
    pub fn frame(&self) -> Result<IntegralImage, ShapeError> {
        IntegralImage::new(&self.depth, self.width, self.height, self.camera)
    }
}

/// The 3D centroid of the pixels in `mask` that have a depth reading; `None` if there are none.
pub fn foreground_centroid(
    depth: &[f32],
    width: usize,
    camera: &Camera,
    mask: impl Fn(usize) -> bool,
) -> Option<[f32; 3]> {
    let mut sum = [0f64; 3];
    let mut n = 0usize;
    for (i, &z) in depth.iter().enumerate() {
        if z > 0.0 && mask(i) {
            let p = camera.unproject((i % width) as f32, (i / width) as f32, z);
            for (s, c) in sum.iter_mut().zip(p) {
                *s += f64::from(c);
            }
            n += 1;
        }
    }
    (n > 0).then(|| sum.map(|s| (s / n as f64) as f32))
}

/// Converts a world sample of the subject; `None` if the frame is not valid for training
/// (ITOP `is_valid` false, or no foreground depth).
pub fn from_world(s: &Sample) -> Option<TrainSample> {
    if !s.labels.is_valid {
        return None;
    }
    let k = s.camera.intrinsics;
    let camera = k.pinhole;
    let subject = s.scene.people.first()?.instance;
    let centroid = foreground_centroid(&s.depth, k.width, &camera, |i| {
        s.render.instance.get(i) == Some(&subject)
    })?;
    let mut joints = [[0f32; 3]; JOINTS];
    for (j, p) in joints.iter_mut().zip(&s.labels.real_world) {
        *j = [p.x, p.y, p.z];
    }
    Some(TrainSample {
        depth: s.depth.clone(),
        width: k.width,
        height: k.height,
        camera,
        joints,
        visible: s.labels.visible,
        centroid,
    })
}

/// An endless, deterministic stream of valid samples from the synthetic world.
pub struct WorldStream {
    cfg: SceneConfig,
    sensor: Sensor,
    rule: ValidityRule,
    seed: u64,
    /// Index of the next world frame to try.
    pub next_index: u64,
}

impl WorldStream {
    /// A stream over frames `start..` of the set (`cfg`, `seed`).
    pub fn new(cfg: SceneConfig, sensor: Sensor, seed: u64, start: u64) -> Self {
        WorldStream {
            cfg,
            sensor,
            rule: ValidityRule::default(),
            seed,
            next_index: start,
        }
    }

    /// The next `n` valid samples, generated in parallel; invalid frames are skipped, so the
    /// stream position advances by at least `n`.
    ///
    /// # Errors
    /// A world error from a frame.
    pub fn next_batch(&mut self, n: usize) -> Result<Vec<TrainSample>, WorldError> {
        use rayon::prelude::*;
        let mut out = Vec::with_capacity(n);
        while out.len() < n {
            let want = (n - out.len()) as u64 + 2;
            let start = self.next_index;
            let got: Result<Vec<Option<TrainSample>>, WorldError> = (start..start + want)
                .into_par_iter()
                .map(|i| {
                    generate_frame(&self.cfg, &self.sensor, &self.rule, self.seed, i)
                        .map(|s| from_world(&s))
                })
                .collect();
            let mut consumed = 0;
            for s in got? {
                consumed += 1;
                if let Some(s) = s {
                    out.push(s);
                    if out.len() == n {
                        break;
                    }
                }
            }
            self.next_index = start + consumed;
        }
        Ok(out)
    }
}

/// Mean of (joints - foreground centroid) over `samples`: the pose placed at a person's
/// centroid to start the refinement.
pub fn mean_pose(samples: &[TrainSample]) -> Pose {
    let mut m = [[0f64; 3]; JOINTS];
    for s in samples {
        for (mj, j) in m.iter_mut().zip(&s.joints) {
            for a in 0..3 {
                mj[a] += f64::from(j[a] - s.centroid[a]);
            }
        }
    }
    let n = samples.len().max(1) as f64;
    m.map(|j| j.map(|v| (v / n) as f32))
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::world::camera::View;
    use crate::world::sensor::SensorParams;

    #[test]
    fn world_samples_have_centroids_on_the_person() {
        let mut s = WorldStream::new(
            SceneConfig::new(View::Top),
            Sensor::new(SensorParams::default()),
            7,
            0,
        );
        let batch = s.next_batch(6).unwrap();
        assert_eq!(batch.len(), 6);
        assert!(s.next_index >= 6);
        for t in &batch {
            // The foreground centroid lies within a body's reach of the torso.
            let torso = t.joints[8];
            let d: f32 = (0..3)
                .map(|a| (torso[a] - t.centroid[a]).powi(2))
                .sum::<f32>()
                .sqrt();
            assert!(d < 0.6, "centroid {:?} torso {:?}", t.centroid, torso);
        }
        // Deterministic: the same stream position gives the same samples.
        let mut again = WorldStream::new(
            SceneConfig::new(View::Top),
            Sensor::new(SensorParams::default()),
            7,
            0,
        );
        let b2 = again.next_batch(6).unwrap();
        assert_eq!(b2[5].depth, batch[5].depth);
        assert_eq!(again.next_index, s.next_index);
    }

    #[test]
    fn centroid_of_a_known_mask() {
        let cam = Camera::ITOP;
        let mut depth = vec![0f32; 320 * 240];
        depth[120 * 320 + 160] = 2.0;
        depth[120 * 320 + 161] = 2.0;
        let c = foreground_centroid(&depth, 320, &cam, |_| true).unwrap();
        assert!((c[0] - 0.5 * 2.0 / cam.fx).abs() < 1e-6 && (c[2] - 2.0).abs() < 1e-6);
        assert!(foreground_centroid(&depth, 320, &cam, |_| false).is_none());
    }
}
