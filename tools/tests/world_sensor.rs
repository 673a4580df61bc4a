//! The PS1080 sensor model against known answers: quantisation steps and projector shadows.

use nalgebra::{Isometry3, Point3, Vector3};
use tools::world::camera::{look_at, Camera, Intrinsics};
use tools::world::render::render;
use tools::world::scene::{Room, Scene};
use tools::world::sensor::{Sensor, SensorParams};
use tools::world::surface::{Primitive, Solid};

/// A camera at the room's centre line looking at the far wall `z` metres away, turned by
/// `yaw` so the wall's depth varies across the image.
fn wall_scene(z: f32, yaw: f32) -> (Scene, Camera) {
    let scene = Scene {
        room: Room {
            min: Point3::new(-20.0, 0.0, -1.0),
            max: Point3::new(20.0, 6.0, z),
            floor_reflectance: 1.0,
            wall_reflectance: 1.0,
        },
        furniture: vec![],
        people: vec![],
    };
    let eye = Point3::new(0.0, 3.0, 0.0);
    let cam = Camera {
        intrinsics: Intrinsics::itop(),
        camera_to_world: look_at(
            eye,
            eye + Vector3::new(yaw.sin(), 0.0, yaw.cos()),
            Vector3::y(),
        )
        .expect("rig"),
    };
    (scene, cam)
}

#[test]
fn quantisation_step_at_1_2_and_4_m_matches_the_ps1080_formula() {
    // Realistic noise stays on: the steps between neighbouring distinct values are still the
    // quantisation steps, as measured on real frames.
    let sensor = Sensor::new(SensorParams {
        dropout: 0.0,
        holes: 0.0,
        ..SensorParams::default()
    });
    for z in [1.0f32, 2.0, 4.0] {
        let (scene, cam) = wall_scene(z, 0.35);
        let r = render(&scene, &cam).expect("render");
        let d = sensor.apply(&cam.intrinsics, &r.depth, 1).expect("sensor");
        let mut vals: Vec<f32> = d
            .iter()
            .copied()
            .filter(|&v| v > 0.0 && (v - z).abs() < 0.06 * z)
            .collect();
        vals.sort_by(f32::total_cmp);
        vals.dedup();
        let mut steps: Vec<f32> = vals.windows(2).map(|w| w[1] - w[0]).collect();
        steps.sort_by(f32::total_cmp);
        let step = steps[steps.len() / 2];
        // PS1080: dZ = Z^2 ZPPS / (4 ZPD LDDIS); the table truncates to whole millimetres.
        let want = sensor.table.formula_step(z);
        println!(
            "Z = {z} m: measured step {:.1} mm, formula {:.1} mm",
            step * 1e3,
            want * 1e3
        );
        assert!(
            (step - want).abs() <= 0.08 * want + 0.0011,
            "{z}: {step} vs {want}"
        );
        // Every reading is one of the table's values.
        for v in &vals {
            let mm = (v * 1000.0).round() as u16;
            assert!(sensor.table.depth_mm.contains(&mm));
        }
    }
}

#[test]
fn noise_grows_with_the_square_of_depth() {
    let sensor = Sensor::new(SensorParams {
        dropout: 0.0,
        holes: 0.0,
        ..SensorParams::default()
    });
    let mut sds = Vec::new();
    for z in [1.0f32, 2.0, 4.0] {
        let (scene, cam) = wall_scene(z, 0.0);
        let r = render(&scene, &cam).expect("render");
        // Temporal sd at the centre pixels over 30 frames.
        let k = cam.intrinsics;
        let idx: Vec<usize> = (100..140).map(|row| row * k.width + 160).collect();
        let frames: Vec<Vec<f32>> = (0..30)
            .map(|s| sensor.apply(&k, &r.depth, s).expect("sensor"))
            .collect();
        let mut sd = Vec::new();
        for &i in &idx {
            let v: Vec<f32> = frames.iter().map(|f| f[i]).filter(|&x| x > 0.0).collect();
            let m = v.iter().sum::<f32>() / v.len() as f32;
            sd.push((v.iter().map(|x| (x - m).powi(2)).sum::<f32>() / v.len() as f32).sqrt());
        }
        sd.sort_by(f32::total_cmp);
        let med = sd[sd.len() / 2];
        let steps = med / sensor.table.formula_step(z);
        println!(
            "Z = {z} m: temporal sd {:.1} mm = {steps:.2} steps",
            med * 1e3
        );
        // Real PrimeSense frames show about two quantisation steps of temporal noise.
        assert!((1.3..3.0).contains(&steps), "{z}: {steps} steps");
        sds.push(med);
    }
    // Doubling the depth about quadruples the noise.
    for w in sds.windows(2) {
        let ratio = w[1] / w[0];
        assert!((2.8..5.5).contains(&ratio), "ratio {ratio}");
    }
}

/// Width of the no-reading run that touches column `from` on the given side along `row`.
fn run_width(d: &[f32], w: usize, row: usize, from: usize, dir: i64) -> usize {
    let mut n = 0;
    let mut c = from as i64;
    while c >= 0 && (c as usize) < w && d[row * w + c as usize] == 0.0 {
        n += 1;
        c += dir;
    }
    n
}

#[test]
fn projector_shadow_band_lies_beside_the_edge_away_from_the_projector() {
    // A board 1.5 m in front of the camera, a wall 3 m away behind it.
    let mut scene = Scene {
        room: Room {
            min: Point3::new(-5.0, 0.0, -1.0),
            max: Point3::new(5.0, 4.0, 3.0),
            floor_reflectance: 1.0,
            wall_reflectance: 1.0,
        },
        furniture: vec![],
        people: vec![],
    };
    scene.furniture.push(Primitive {
        solid: Solid::Cuboid {
            pose: Isometry3::translation(0.0, 1.5, 1.5),
            half: Vector3::new(0.2, 0.3, 0.01),
        },
        parts: 0,
        instance: 0,
        reflectance: 1.0,
    });
    let cam = Camera {
        intrinsics: Intrinsics::itop(),
        camera_to_world: Isometry3::translation(0.0, 1.5, 0.0),
    };
    let r = render(&scene, &cam).expect("render");
    let k = cam.intrinsics;
    let row = 120;
    // Board edges in the clean render.
    let cols: Vec<usize> = (0..k.width)
        .filter(|&c| r.depth[row * k.width + c] < 2.0)
        .collect();
    let (left, right) = (cols[0], cols[cols.len() - 1]);
    let want = k.pinhole.fx * 0.075 * (1.0 / 1.49 - 1.0 / 3.0);
    for baseline in [0.075f32, -0.075] {
        let sensor = Sensor::new(SensorParams {
            baseline,
            ..SensorParams::quantise_only()
        });
        let d = sensor.apply(&k, &r.depth, 3).expect("sensor");
        let l = run_width(&d, k.width, row, left - 1, -1);
        let rr = run_width(&d, k.width, row, right + 1, 1);
        println!("baseline {baseline:+}: band left {l} px, right {rr} px, formula {want:.1} px");
        // Projector at +X (image right): the band is left of the board, and vice versa.
        let (band, other) = if baseline > 0.0 { (l, rr) } else { (rr, l) };
        assert_eq!(other, 0, "no shadow towards the projector");
        assert!((band as f32 - want).abs() <= 1.5, "band {band} vs {want}");
        // The board and the lit wall still read.
        assert!(d[row * k.width + (left + right) / 2] > 0.0);
        assert!(d[row * k.width + 5] > 0.0 && d[row * k.width + k.width - 5] > 0.0);
    }
}
