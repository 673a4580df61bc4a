//! Site files for simulated units: a rectangular room with the units where their
//! configurations put them, and the square grid of units the host benchmarks use.

use host::site::{Room, Site, UnitPlacement};
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;

use super::unit::SimUnitConfig;
use super::walker::Walker;

/// A site for simulated units: a `width` x `depth` m room (corner at the origin) under a
/// `ceiling_m` ceiling, each unit placed at its configured pose (6 m range, normal noise), no
/// zones or events.
pub fn site_for(
    name: &str,
    width: f64,
    depth: f64,
    ceiling_m: f64,
    units: &[SimUnitConfig],
) -> Site {
    let placements = units
        .iter()
        .map(|u| placement(u, format!("u{}", u.id.0)))
        .collect();
    room_site(name, width, depth, ceiling_m, placements)
}

/// The units of a `units`-unit grid site (3 m apart, 2.8 m up) and the site file they stand
/// for.
pub fn grid_site(units: usize) -> (Site, Vec<SimUnitConfig>) {
    let side = grid_side(units);
    let size = side as f64 * 3.0;
    let mut cfgs = Vec::with_capacity(units);
    let mut placements = Vec::with_capacity(units);
    for i in 0..units {
        let (r, c) = (i / side, i % side);
        let pos = [1.5 + 3.0 * c as f64, 1.5 + 3.0 * r as f64, 2.8];
        let cfg = SimUnitConfig::new((i + 1) as u16, pos);
        placements.push(placement(&cfg, format!("grid-{r}-{c}")));
        cfgs.push(cfg);
    }
    (room_site("bench-grid", size, size, 2.8, placements), cfgs)
}

/// `people` walkers crossing the middle of a `units`-unit grid site in random directions.
pub fn grid_walkers(units: usize, people: usize, seed: u64) -> Vec<Walker> {
    let size = grid_side(units) as f64 * 3.0;
    let mut rng = ChaCha8Rng::seed_from_u64(seed);
    (0..people)
        .map(|_| {
            let heading = rng.random::<f64>() * std::f64::consts::TAU;
            let speed = 0.6 + 0.8 * rng.random::<f64>();
            Walker {
                start: [
                    size * (0.2 + 0.6 * rng.random::<f64>()),
                    size * (0.2 + 0.6 * rng.random::<f64>()),
                ],
                velocity: [speed * heading.cos(), speed * heading.sin()],
                scale: 0.9 + 0.2 * rng.random::<f64>(),
                phase: rng.random::<f64>() * std::f64::consts::TAU,
            }
        })
        .collect()
}

fn grid_side(units: usize) -> usize {
    (units as f64).sqrt().ceil().max(1.0) as usize
}

fn placement(u: &SimUnitConfig, name: String) -> UnitPlacement {
    UnitPlacement {
        id: u.id,
        name,
        camera_to_world: u.pose,
        max_range_m: 6.0,
        noise_scale: 1.0,
    }
}

fn room_site(
    name: &str,
    width: f64,
    depth: f64,
    ceiling_m: f64,
    units: Vec<UnitPlacement>,
) -> Site {
    Site {
        name: name.into(),
        room: Room {
            outline: vec![
                nalgebra::Point2::new(0.0, 0.0),
                nalgebra::Point2::new(width, 0.0),
                nalgebra::Point2::new(width, depth),
                nalgebra::Point2::new(0.0, depth),
            ],
            ceiling_m,
        },
        units,
        zones: Vec::new(),
        events: Default::default(),
        mqtt: None,
        webhooks: Vec::new(),
    }
}
