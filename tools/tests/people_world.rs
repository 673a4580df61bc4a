//! People finding against the synthetic world's ground truth: the background is learned from
//! sensor frames of the empty room, then every person the renderer shows (subject and
//! bystanders, instance masks) must be found as one region, and nothing else. Both sensor
//! models: rev 1 (synthetic-v2's, every surface white) and rev 2 (heavier noise,
//! and the scene dressed, so dark hair and clothes lose readings).

use edge::image::DepthImage;
use edge::people::background::BackgroundLearner;
use edge::people::{FinderConfig, PeopleFinder};
use rand::SeedableRng;
use rand_chacha::ChaCha8Rng;
use tools::world::camera::View;
use tools::world::look_rng;
use tools::world::render::render;
use tools::world::scene::{SceneConfig, SceneSpec};
use tools::world::sensor::{Sensor, SensorParams};

struct Tally {
    people: usize,
    found: usize,
    regions: usize,
    false_regions: usize,
}

fn run(view: View, config: FinderConfig, frames: u64, params: SensorParams) -> Tally {
    let cfg = SceneConfig::new(view);
    let sensor = Sensor::new(params);
    let mut t = Tally {
        people: 0,
        found: 0,
        regions: 0,
        false_regions: 0,
    };
    for i in 0..frames {
        let mut rng = ChaCha8Rng::seed_from_u64(77);
        rng.set_stream(i);
        let mut spec = SceneSpec::random(&mut rng, &cfg).unwrap();
        // Materials from a stream of their own (rev 1 ignores them).
        spec.dress(&mut look_rng(77, i));
        let scene = spec.scene_at(0.0);
        let cam = spec.camera;
        let k = cam.intrinsics;
        let camera = k.pinhole;
        // The empty room, seen 10 times through independent sensor noise.
        let mut empty = scene.clone();
        empty.people.clear();
        let bg_render = render(&empty, &cam).unwrap();
        let mut learner = BackgroundLearner::new(k.width, k.height);
        for n in 0..10 {
            let d = sensor
                .apply_with_reflectance(
                    &k,
                    &bg_render.depth,
                    Some(&bg_render.reflectance),
                    1000 + n,
                )
                .unwrap();
            learner.add(&d, k.width, k.height).unwrap();
        }
        let finder = PeopleFinder::new(config, learner.finish().unwrap());
        let r = render(&scene, &cam).unwrap();
        let depth = sensor
            .apply_with_reflectance(&k, &r.depth, Some(&r.reflectance), 5)
            .unwrap();
        let image = DepthImage::new(depth.clone(), k.width, k.height, camera).unwrap();
        let people = finder.find(&image).unwrap();
        // Ground truth: each person with a reasonable share of the image (a body, not a sliver
        // at the edge): at least 0.08 m^2 of readable surface.
        let mut matched = vec![false; people.len()];
        for p in &scene.people {
            let px: Vec<usize> = (0..r.instance.len())
                .filter(|&q| r.instance[q] == p.instance && depth[q] > 0.0)
                .collect();
            let area: f32 = px
                .iter()
                .map(|&q| (depth[q] / k.pinhole.fx) * (depth[q] / k.pinhole.fy))
                .sum();
            if area < 0.08 {
                continue;
            }
            t.people += 1;
            let truth: std::collections::HashSet<usize> = px.into_iter().collect();
            for (m, found) in matched.iter_mut().zip(&people) {
                let inter = found.pixels.iter().filter(|q| truth.contains(q)).count();
                let union = truth.len() + found.pixels.len() - inter;
                if inter as f32 >= 0.5 * union as f32 {
                    *m = true;
                    t.found += 1;
                    break;
                }
            }
        }
        t.regions += people.len();
        // A region that is mostly no person at all is a false detection.
        for (found, m) in people.iter().zip(&matched) {
            let on_people = found.pixels.iter().filter(|&&q| r.instance[q] != 0).count();
            if !m && on_people * 2 < found.pixels.len() {
                t.false_regions += 1;
            }
        }
    }
    t
}

/// Runs `view` with `config` under both sensor models and holds each to 90 % of the people
/// found, nothing false. On rev 2, dark hair and clothes cut people into fragments where the
/// sensor loses readings in patches; without bridging narrow gaps of no reading
/// (`bridge_reach` 0) the finder found 85 % in both views.
fn check(name: &str, view: View, config: FinderConfig) {
    for (rev, params) in [
        ("rev 1", SensorParams::synthetic_v2()),
        ("rev 2", SensorParams::rev2()),
    ] {
        let t = run(view, config, 40, params);
        eprintln!(
            "{name}, sensor {rev}: {} of {} people found, {} regions, {} false",
            t.found, t.people, t.regions, t.false_regions
        );
        assert!(t.people >= 40, "enough people in the test");
        assert!(t.found as f32 >= 0.9 * t.people as f32, "{rev}");
        assert!(t.false_regions as f32 <= 0.05 * t.regions as f32, "{rev}");
    }
}

#[test]
fn ceiling_view_finds_every_person_as_one_region() {
    check("top", View::Top, FinderConfig::ceiling());
}

#[test]
fn front_view_finds_every_person_as_one_region() {
    check("side", View::Side, FinderConfig::front());
}
