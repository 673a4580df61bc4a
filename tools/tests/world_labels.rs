//! Label conventions of the synthetic world: silhouettes, visibility, the camera model,
//! ITOP's derived joints and bone lengths, determinism.

use nalgebra::{Point3, Vector3};
use tools::world::body::{
    itop_bone_lengths, joint, Body, BodyShape, ShapeRanges, ITOP_MEDIAN_BONES, NUM_JOINTS,
};
use tools::world::camera::{side_rig, Camera, Intrinsics, View};
use tools::world::generate_frame;
use tools::world::labels::{person_labels, ValidityRule};
use tools::world::pose::{Action, Pose, Support};
use tools::world::render::render;
use tools::world::scene::{Person, Room, Scene, SceneConfig};
use tools::world::sensor::{Sensor, SensorParams};

fn upright_floor_actions() -> Vec<Action> {
    Action::ALL
        .iter()
        .copied()
        .filter(|a| a.support() == Support::Floor && *a != Action::PushingCart)
        .collect()
}

#[test]
fn joints_project_inside_the_persons_silhouette() {
    let sensor = Sensor::new(SensorParams::default());
    let rule = ValidityRule::default();
    let mut checked = 0;
    for view in [View::Side, View::Top] {
        let cfg = SceneConfig {
            actions: upright_floor_actions(),
            max_bystanders: 0,
            clutter: false,
            ..SceneConfig::new(view)
        };
        for i in 0..60 {
            let s = generate_frame(&cfg, &sensor, &rule, 11, i).expect("frame");
            let k = s.camera.intrinsics;
            let l = &s.labels;
            if !l.in_image {
                continue;
            }
            for j in 0..NUM_JOINTS {
                let [u, v] = l.image_px[j];
                // The joint's pixel or one of its neighbours shows this person.
                let mut inside = false;
                for dv in -1..=1 {
                    for du in -1..=1 {
                        let (c, r) = (u + du, v + dv);
                        if c >= 0 && r >= 0 && (c as usize) < k.width && (r as usize) < k.height {
                            inside |= s.render.instance[r as usize * k.width + c as usize] == 1;
                        }
                    }
                }
                assert!(
                    inside,
                    "{view:?} frame {i} joint {j} at ({u}, {v}) is off the body"
                );
                checked += 1;
            }
        }
    }
    assert!(checked > 1000, "only {checked} joints checked");
}

/// A person at the origin facing +Z, seen from 3 m in front at chest height.
fn front_view(pose: Pose) -> (Scene, Camera) {
    let person = Person {
        body: Body::new(BodyShape::default()).expect("body"),
        pose,
        anchor: Point3::origin(),
        heading: 0.0,
        support: Support::Floor,
        bed_height: 0.6,
    };
    let scene = Scene {
        room: Room {
            min: Point3::new(-3.0, 0.0, -3.0),
            max: Point3::new(3.0, 3.0, 4.0),
            floor_reflectance: 1.0,
            wall_reflectance: 1.0,
        },
        furniture: vec![],
        people: vec![person.posed(1)],
    };
    let cam = Camera {
        intrinsics: Intrinsics::itop(),
        camera_to_world: side_rig(Point3::origin(), 1.2, 3.0, std::f32::consts::PI, 1.2)
            .expect("rig"),
    };
    (scene, cam)
}

#[test]
fn hand_behind_the_torso_is_hidden_and_visible_when_raised() {
    let mut behind = Pose::standing();
    // Right hand behind the lower back (x measured outward, so -0.2 is towards the spine).
    behind.reach(
        0,
        Vector3::new(-0.2, -0.42, -0.2),
        Vector3::new(1.0, -0.5, -0.5),
    );
    let (scene, cam) = front_view(behind);
    let hand = scene.people[0].joints[joint::R_HAND];
    assert!(hand.z < -0.1, "hand not behind the back: {hand:?}");
    let r = render(&scene, &cam).expect("render");
    let l = person_labels(&scene.people[0], &cam, &r, &ValidityRule::default());
    assert!(l.in_image);
    assert!(
        !l.visible[joint::R_HAND],
        "a hand behind the back must be hidden"
    );
    assert!(l.visible[joint::L_HAND] && l.visible[joint::HEAD] && l.visible[joint::TORSO]);

    let mut raised = Pose::standing();
    raised.reach(
        0,
        Vector3::new(0.05, 0.62, 0.1),
        Vector3::new(1.0, 0.0, 0.3),
    );
    let (scene, cam) = front_view(raised);
    let r = render(&scene, &cam).expect("render");
    let l = person_labels(&scene.people[0], &cam, &r, &ValidityRule::default());
    assert!(l.visible[joint::R_HAND], "a raised hand must be visible");
    // Facing the camera, the right shoulder is on the image's left (negative X).
    assert!(l.real_world[joint::R_SHOULDER].x < 0.0);
    assert!(l.image[joint::R_SHOULDER][0] < 160.0);
    assert!(l.is_valid);
}

#[test]
fn image_coordinates_follow_the_camera_model_exactly() {
    let sensor = Sensor::new(SensorParams::quantise_only());
    let rule = ValidityRule::default();
    for view in [View::Side, View::Top] {
        let cfg = SceneConfig::new(view);
        for i in 0..40 {
            let s = generate_frame(&cfg, &sensor, &rule, 5, i).expect("frame");
            for j in 0..NUM_JOINTS {
                let p = s.labels.real_world[j];
                // The ITOP formula: u = 160 + X / (0.0035 Z), v = 120 - Y / (0.0035 Z).
                let u = 160.0 + p.x / (0.0035 * p.z);
                let v = 120.0 - p.y / (0.0035 * p.z);
                let [gu, gv] = s.labels.image[j];
                assert!((gu - u).abs() < 1e-3 * u.abs().max(1.0), "{gu} vs {u}");
                assert!((gv - v).abs() < 1e-3 * v.abs().max(1.0), "{gv} vs {v}");
                assert_eq!(s.labels.image_px[j], [gu.round() as i32, gv.round() as i32]);
                // And the camera-frame joint is the world joint moved by the inverse pose.
                let w = s.scene.people[0].joints[j];
                let back = s.camera.camera_to_world * p;
                assert!((back - w).norm() < 1e-4);
            }
        }
    }
}

#[test]
fn neck_and_torso_are_itop_midpoints_in_every_frame() {
    let sensor = Sensor::new(SensorParams::quantise_only());
    let rule = ValidityRule::default();
    let mut n = 0;
    for view in [View::Side, View::Top] {
        let cfg = SceneConfig::new(view);
        for i in 0..150 {
            let s = generate_frame(&cfg, &sensor, &rule, 21, i).expect("frame");
            let j = &s.labels.real_world;
            let neck = nalgebra::center(&j[joint::R_SHOULDER], &j[joint::L_SHOULDER]);
            let hips = nalgebra::center(&j[joint::R_HIP], &j[joint::L_HIP]);
            let torso = nalgebra::center(&j[joint::NECK], &hips);
            assert!((j[joint::NECK] - neck).norm() < 1e-5);
            assert!((j[joint::TORSO] - torso).norm() < 1e-5);
            n += 1;
        }
    }
    assert_eq!(n, 300);
}

fn median(v: &mut [f32]) -> f32 {
    v.sort_by(f32::total_cmp);
    v[v.len() / 2]
}

#[test]
fn bone_length_medians_match_real_itop() {
    let sensor = Sensor::new(SensorParams::quantise_only());
    let rule = ValidityRule::default();
    let cfg = SceneConfig {
        shapes: ShapeRanges::itop_like(),
        actions: upright_floor_actions(),
        max_bystanders: 0,
        ..SceneConfig::new(View::Side)
    };
    let mut lens: Vec<Vec<f32>> = vec![Vec::new(); ITOP_MEDIAN_BONES.len()];
    let mut extent = Vec::new();
    for i in 0..400 {
        let s = generate_frame(&cfg, &sensor, &rule, 99, i).expect("frame");
        let j = &s.scene.people[0].joints;
        for (k, v) in itop_bone_lengths(j).iter().enumerate() {
            lens[k].extend_from_slice(v);
        }
        let foot = j[joint::R_FOOT].y.min(j[joint::L_FOOT].y);
        extent.push(j[joint::HEAD].y - foot);
    }
    println!("bone               synthetic median   real ITOP median");
    for (k, (name, want)) in ITOP_MEDIAN_BONES.iter().enumerate() {
        let got = median(&mut lens[k]);
        println!("{name:<18} {got:>8.3} m          {want:>6.3} m");
        assert!((got - want).abs() < 0.03, "{name}: {got} vs {want}");
    }
    let e = median(&mut extent);
    println!("head-to-foot vertical extent median {e:.3} m (real ITOP 1.70)");
    assert!((e - 1.70).abs() < 0.06, "extent {e}");
}

#[test]
fn same_seed_same_bytes_different_seeds_different_frames() {
    let sensor = Sensor::new(SensorParams::default());
    let rule = ValidityRule::default();
    let cfg = SceneConfig::new(View::Top);
    let bytes = |seed: u64, i: u64| {
        let s = generate_frame(&cfg, &sensor, &rule, seed, i).expect("frame");
        let mut b: Vec<u8> = s.depth.iter().flat_map(|v| v.to_le_bytes()).collect();
        b.extend(s.render.part.iter().map(|&p| p as u8));
        for p in s.labels.real_world {
            b.extend(p.coords.iter().flat_map(|v| v.to_le_bytes()));
        }
        b
    };
    let a = bytes(42, 7);
    assert_eq!(a, bytes(42, 7));
    assert_ne!(a, bytes(43, 7));
    assert_ne!(a, bytes(42, 8));
}

#[test]
fn part_labels_cover_the_body_and_follow_the_joints() {
    let (scene, cam) = front_view(Pose::standing());
    let r = render(&scene, &cam).expect("render");
    let mut seen = [0usize; NUM_JOINTS];
    for (&p, &i) in r.part.iter().zip(&r.instance) {
        assert_eq!(p >= 0, i == 1, "a part label exactly where the person is");
        if p >= 0 {
            seen[p as usize] += 1;
        }
    }
    for (j, n) in seen.iter().enumerate() {
        assert!(*n > 10, "part {j} has only {n} pixels");
    }
    // The head label sits at the top of the silhouette, the feet at the bottom.
    let k = cam.intrinsics;
    let rows = |lab: i8| {
        let v: Vec<usize> = (0..k.pixels())
            .filter(|&i| r.part[i] == lab)
            .map(|i| i / k.width)
            .collect();
        v.iter().sum::<usize>() as f32 / v.len() as f32
    };
    assert!(rows(joint::HEAD as i8) < rows(joint::TORSO as i8));
    assert!(rows(joint::TORSO as i8) < rows(joint::R_FOOT as i8));
}
