//! One simulated ceiling unit of the demo: the ward rendered from the unit's camera behind the
//! loopback Xtion (USB level), and the real edge pipeline on it (driver, background, people,
//! pose model, sealed UDP), in a thread of its own.

use std::net::SocketAddr;
use std::path::PathBuf;
use std::sync::atomic::AtomicBool;
use std::sync::{Arc, Mutex};
use std::thread::JoinHandle;
use std::time::{Duration, Instant};

use anyhow::{Context, Result};
use edge::pipeline::{run, PipelineConfig, PipelineReport};
use edge::pose_model::PoseModel;
use edge::ps1080::{DepthConstants, Xtion, XtionConfig};
use protocol::{UnitId, UnitKey};

use crate::world::camera::Camera;
use crate::world::render::render;
use crate::world::sensor::{Sensor, SensorParams};
use crate::world::ward::Ward;
use crate::xtion_sim::{device_intrinsics, device_sensor, DepthScene, SimConfig, XtionSim};

/// The scene clock shared by every unit and the scorer: seconds since the demo started,
/// times the speed-up.
#[derive(Debug, Clone, Copy)]
pub struct SceneClock {
    /// When the demo started.
    pub started: Instant,
    /// Scene seconds per wall-clock second.
    pub speed: f32,
}

impl SceneClock {
    /// Scene time now.
    pub fn now(&self) -> f32 {
        self.started.elapsed().as_secs_f32() * self.speed
    }

    /// Scene time at `t`.
    pub fn at(&self, t: Instant) -> f32 {
        t.saturating_duration_since(self.started).as_secs_f32() * self.speed
    }
}

/// The ward as one unit's simulated sensor sees it.
struct WardView {
    ward: Arc<Ward>,
    unit: usize,
    constants: DepthConstants,
    fps: f32,
    clock: SceneClock,
    seed: u64,
    /// Scene time of device frame 0 (fixed at the first frame, so that the device clock and
    /// the shared scene clock agree however late this unit's stream started).
    origin_s: Option<f32>,
    /// Camera and sensor model for the current resolution.
    view: Option<(usize, usize, Camera, Sensor)>,
}

impl WardView {
    fn prepare(&mut self, width: usize, height: usize) {
        if matches!(self.view, Some((w, h, _, _)) if (w, h) == (width, height)) {
            return;
        }
        let intrinsics = device_intrinsics(&self.constants, width, height);
        let sensor = device_sensor(&self.constants, SensorParams::default());
        self.view = self
            .ward
            .camera(self.unit, intrinsics)
            .map(|cam| (width, height, cam, sensor));
    }
}

impl DepthScene for WardView {
    fn depth(&mut self, index: u64, width: usize, height: usize) -> Vec<f32> {
        let clock = self.clock;
        let fps = self.fps;
        let origin = *self
            .origin_s
            .get_or_insert_with(|| clock.now() - index as f32 / fps * clock.speed);
        let t = origin + index as f32 / fps * clock.speed;
        self.prepare(width, height);
        let Some((_, _, camera, sensor)) = &self.view else {
            return vec![0.0; width * height];
        };
        let (scene, _) = self.ward.scene_at(t);
        let noise_seed = self.seed ^ index.wrapping_mul(0x9e37_79b9_7f4a_7c15);
        render(&scene, camera)
            .and_then(|r| {
                sensor.apply_with_reflectance(
                    &camera.intrinsics,
                    &r.depth,
                    Some(&r.reflectance),
                    noise_seed,
                )
            })
            .unwrap_or_else(|_| vec![0.0; width * height])
    }
}

/// A running unit.
pub struct Unit {
    /// Its id.
    pub id: UnitId,
    /// The simulated device (for faults: unplug, re-plug, packet loss).
    pub sim: XtionSim,
    worker: Option<JoinHandle<()>>,
    report: Arc<Mutex<Option<Result<PipelineReport, String>>>>,
}

/// What a unit needs to start.
pub struct UnitSetup {
    /// Index of the ward's camera.
    pub camera: usize,
    /// Unit id.
    pub id: UnitId,
    /// Its key.
    pub key: UnitKey,
    /// Its boot epoch file.
    pub epoch_file: PathBuf,
    /// The host's address.
    pub host: SocketAddr,
    /// Seed of the sensor noise.
    pub seed: u64,
}

impl Unit {
    /// Starts the simulated device and the edge pipeline on it.
    ///
    /// # Errors
    /// The driver failing to open the simulated device.
    pub fn start(
        setup: UnitSetup,
        ward: Arc<Ward>,
        clock: SceneClock,
        estimator: Arc<dyn PoseModel>,
        stop: Arc<AtomicBool>,
    ) -> Result<Unit> {
        let cfg = SimConfig::default();
        let view = WardView {
            ward,
            unit: setup.camera,
            constants: DepthConstants::from_device(&cfg.fixed, cfg.const_shift),
            fps: 30.0,
            clock,
            seed: setup.seed,
            origin_s: None,
            view: None,
        };
        let sim = XtionSim::new(cfg, view);
        let xtion = Xtion::open(sim.connector(), XtionConfig::fast())
            .with_context(|| format!("unit {}: opening the simulated Xtion", setup.id.0))?;
        let mut pc = PipelineConfig::new(setup.id, setup.key, setup.host, setup.epoch_file);
        pc.bind = SocketAddr::from(([127, 0, 0, 1], 0));
        pc.learn_frames = 30;
        pc.reopen_backoff = Duration::from_millis(200);
        let report = Arc::new(Mutex::new(None));
        let worker = {
            let report = report.clone();
            std::thread::Builder::new()
                .name(format!("unit-{}", setup.id.0))
                .spawn(move || {
                    let r = run(xtion, estimator.as_ref(), pc, stop).map_err(|e| e.to_string());
                    if let Ok(mut slot) = report.lock() {
                        *slot = Some(r);
                    }
                })
                .context("spawning a unit thread")?
        };
        Ok(Unit {
            id: setup.id,
            sim,
            worker: Some(worker),
            report,
        })
    }

    /// Waits for the pipeline to stop (after the shared stop flag is set) and returns its
    /// report.
    pub fn join(mut self) -> Option<Result<PipelineReport, String>> {
        if let Some(w) = self.worker.take() {
            let _ = w.join();
        }
        self.report.lock().ok()?.take()
    }
}
