//! The synthetic world as the simulator's scene: one seeded scene (room, people, rig) per
//! resolution, animated at the stream's frame rate, ray cast and passed through the PS1080
//! sensor model with the simulated device's own constants (and the scene's materials, drawn
//! from the same seed after the scene).

use rand::SeedableRng;
use rand_chacha::ChaCha8Rng;

use edge::ps1080::device::camera_of;
use edge::ps1080::{DepthConstants, FixedParams};

use crate::world::camera::{Intrinsics, View};
use crate::world::render::render;
use crate::world::scene::{SceneConfig, SceneSpec};
use crate::world::sensor::{Ps1080Constants, Sensor, SensorParams};

use super::DepthScene;

/// The image geometry of a simulated device at `width` x `height`: its own focal length and
/// centre, as the driver derives them from the device's constants.
pub fn device_intrinsics(c: &DepthConstants, width: usize, height: usize) -> Intrinsics {
    Intrinsics::new(width, height, camera_of(c, width))
}

/// The sensor model `params` with a device's constants, so that it quantises depth as that
/// device does.
pub fn device_sensor(c: &DepthConstants, mut params: SensorParams) -> Sensor {
    params.constants = Ps1080Constants {
        zpd: c.zero_plane_distance,
        zpps: c.zero_plane_pixel_size,
        lddis: c.emitter_dcmos_distance,
        const_shift: i32::from(c.const_shift),
        ..params.constants
    };
    Sensor::new(params)
}

/// Renders the synthetic world for the simulator.
pub struct WorldScene {
    view: View,
    params: SensorParams,
    seed: u64,
    fps: f32,
    constants: DepthConstants,
    /// The scene drawn for the current resolution, with its sensor model.
    current: Option<((usize, usize), SceneSpec, Sensor)>,
    /// Frames that could not be drawn or rendered (sent as no-reading frames).
    pub failures: u64,
}

impl WorldScene {
    /// A scene for a ceiling (`View::Top`) or side rig drawn from `seed`, animated at `fps`,
    /// seen through `params` with the geometry of a device whose fixed parameters and constant
    /// shift are given (use the simulator's, so the sensor model quantises as the device does).
    pub fn new(
        view: View,
        params: SensorParams,
        seed: u64,
        fps: f32,
        fixed: &FixedParams,
        const_shift: u16,
    ) -> Self {
        Self {
            view,
            params,
            seed,
            fps: fps.max(1.0),
            constants: DepthConstants::from_device(fixed, const_shift),
            current: None,
            failures: 0,
        }
    }

    fn draw(&self, width: usize, height: usize) -> Option<(SceneSpec, Sensor)> {
        let mut cfg = SceneConfig::new(self.view);
        cfg.intrinsics = device_intrinsics(&self.constants, width, height);
        let mut rng = ChaCha8Rng::seed_from_u64(self.seed);
        let mut spec = SceneSpec::random(&mut rng, &cfg).ok()?;
        spec.dress(&mut rng);
        Some((spec, device_sensor(&self.constants, self.params)))
    }
}

impl DepthScene for WorldScene {
    fn depth(&mut self, index: u64, width: usize, height: usize) -> Vec<f32> {
        if self.current.as_ref().map(|c| c.0) != Some((width, height)) {
            self.current = self
                .draw(width, height)
                .map(|(spec, sensor)| ((width, height), spec, sensor));
        }
        let Some((_, spec, sensor)) = &self.current else {
            self.failures += 1;
            return vec![0.0; width * height];
        };
        let scene = spec.scene_at(index as f32 / self.fps);
        let noise_seed = self.seed ^ index.wrapping_mul(0x9e37_79b9_7f4a_7c15);
        let depth = render(&scene, &spec.camera).and_then(|r| {
            sensor.apply_with_reflectance(
                &spec.camera.intrinsics,
                &r.depth,
                Some(&r.reflectance),
                noise_seed,
            )
        });
        match depth {
            Ok(d) => d,
            Err(_) => {
                self.failures += 1;
                vec![0.0; width * height]
            }
        }
    }
}
