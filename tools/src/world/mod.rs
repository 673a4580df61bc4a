//! The synthetic depth world: people, poses, rooms, cameras, the renderer and the PS1080
//! sensor model.
//!
//! The build machines have neither the real ITOP data nor an Xtion, so this world is the
//! project's source of training and test frames and the scene behind the loopback simulator.
//!
//! - [`body`]: shape parameters, kinematic skeleton, ITOP joint derivation.
//! - [`pose`]: joint-angle poses with anatomical limits, the action library, motion over time.
//! - [`surface`]: analytic solids (spheres, round cones, ellipsoids, boxes) and body surfaces.
//! - [`scene`]: rooms, furniture, grounded people, seeded scene descriptions.
//! - [`camera`]: intrinsics (ITOP 320x240, PS1080 640x480), projection, side and ceiling rigs.
//! - [`render`]: the parallel ray caster (depth, ITOP part labels, instance ids).
//! - [`labels`]: per-person ITOP labels, the visibility and validity rules.
//! - [`look`]: IR reflectance of people (hair, skin, clothes), furniture and rooms.
//! - [`sensor`]: PS1080 quantisation, noise, projector shadows, edges, holes, range, and (model
//!   rev 2) the projector pattern, slant and edge noise and dark-surface dropout.
//!
//! [`generate_frame`] ties them together: one seed and frame index give one labelled frame,
//! bit for bit the same on every run (materials from [`look_rng`], a stream of their own).

pub mod body;
pub mod camera;
pub mod labels;
pub mod look;
pub mod pose;
pub mod render;
pub mod scene;
pub mod sensor;
pub mod surface;
pub mod ward;

use rand::SeedableRng;
use rand_chacha::ChaCha8Rng;

use camera::Camera;
use labels::{person_labels, PersonLabels, ValidityRule};
use render::{render, Render};
use scene::{Scene, SceneConfig, SceneSpec};
use sensor::Sensor;

/// Errors of the synthetic world.
#[derive(Debug, thiserror::Error)]
pub enum WorldError {
    /// Intrinsics or a rig that cannot form an image.
    #[error("bad camera: {0}")]
    BadCamera(String),
    /// Body shape parameters out of range.
    #[error("bad body shape: {0}")]
    BadShape(String),
    /// A scene the renderer cannot handle.
    #[error("bad scene: {0}")]
    BadScene(String),
    /// A configuration that cannot produce frames.
    #[error("bad configuration: {0}")]
    BadConfig(String),
    /// An image buffer of the wrong size.
    #[error("bad image: {0}")]
    BadImage(String),
}

/// One generated, labelled frame.
#[derive(Debug, Clone, PartialEq)]
pub struct Sample {
    /// The scene as rendered.
    pub scene: Scene,
    /// The camera.
    pub camera: Camera,
    /// Clean ground-truth render (depth, part labels, instances).
    pub render: Render,
    /// Sensor depth (metres, 0 = no reading), what ITOP's `data` holds.
    pub depth: Vec<f32>,
    /// Labels of the subject (person 0).
    pub labels: PersonLabels,
}

/// Random-stream index of frame `index` under `seed`: frames are independent, so any subset
/// can be generated in any order or in parallel.
fn frame_rng(seed: u64, index: u64) -> ChaCha8Rng {
    let mut rng = ChaCha8Rng::seed_from_u64(seed);
    rng.set_stream(index);
    rng
}

/// Random stream of frame `index`'s materials (looks of the people, room and furniture
/// reflectances) under `seed`: a stream of its own, so that dressing a scene changes none of
/// the geometry and noise draws of [`frame_rng`] (and the frames of sensor model rev 1,
/// which ignores reflectance, stay byte for byte the same).
pub fn look_rng(seed: u64, index: u64) -> ChaCha8Rng {
    let mut rng = ChaCha8Rng::seed_from_u64(seed ^ 0x4C4F_4F4B_5345_4544);
    rng.set_stream(index);
    rng
}

/// Generates frame `index` of the set defined by `cfg` and `seed`.
pub fn generate_frame(
    cfg: &SceneConfig,
    sensor: &Sensor,
    rule: &ValidityRule,
    seed: u64,
    index: u64,
) -> Result<Sample, WorldError> {
    let mut rng = frame_rng(seed, index);
    let mut spec = SceneSpec::random(&mut rng, cfg)?;
    spec.dress(&mut look_rng(seed, index));
    sample_of(&spec, sensor, rule, &mut rng)
}

/// Renders a drawn scene at t = 0 through the sensor and labels its subject (person 0). The
/// sensor noise seed is the next draw of `rng`, so the caller's stream fixes every byte.
pub fn sample_of(
    spec: &SceneSpec,
    sensor: &Sensor,
    rule: &ValidityRule,
    rng: &mut ChaCha8Rng,
) -> Result<Sample, WorldError> {
    let scene = spec.scene_at(0.0);
    let camera = spec.camera;
    let render = render(&scene, &camera)?;
    let noise_seed = rand::Rng::random::<u64>(rng);
    let depth = sensor.apply_with_reflectance(
        &camera.intrinsics,
        &render.depth,
        Some(&render.reflectance),
        noise_seed,
    )?;
    let subject = scene
        .people
        .first()
        .ok_or_else(|| WorldError::BadScene("scene without a subject".into()))?;
    let labels = person_labels(subject, &camera, &render, rule);
    Ok(Sample {
        scene,
        camera,
        render,
        depth,
        labels,
    })
}
