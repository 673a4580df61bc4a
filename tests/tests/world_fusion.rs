//! Fusion against the synthetic world's ground truth: two of the world's articulated people
//! (their ITOP joints, gait and bodies) walk past each other under the ward's three
//! overlapping ceiling units; each unit reports them with its own noise, occlusions, losses
//! and a clock up to 200 ms off (`tools::sim`: simulated units over the simulated network),
//! through the real ingest and fusion.
//!
//! Checked: the fused joints are more accurate than the best single unit's, no track is ever
//! on both people, each person keeps one id through the overlaps and the crossing.

use std::collections::{BTreeMap, BTreeSet};
use std::net::SocketAddr;

use host::fusion::{Fusion, FusionConfig, TrackState};
use host::ingest::{Ingest, IngestConfig, Outcome, Outgoing};
use host::site::Site;
use nalgebra::Point3;
use tools::sim::score::mpjpe;
use tools::sim::{site_for, Pose, SimHost, SimUnit, SimUnitConfig, World};
use tools::world::pose::Action;
use tools::world::ward::{Doing, ScriptedActor, Stretch, Ward};

/// A walk from `from` to `to` (world floor x, z), then back, then standing.
fn there_and_back(from: [f32; 2], to: [f32; 2]) -> Vec<Stretch> {
    let (a, b) = (
        Point3::new(from[0], 0.0, from[1]),
        Point3::new(to[0], 0.0, to[1]),
    );
    // The world's gait covers about 1.18 m/s.
    let leg = (b - a).norm() / 1.18;
    vec![
        Stretch {
            start: 0.0,
            end: leg,
            doing: Doing::Walk { from: a, to: b },
        },
        Stretch {
            start: leg,
            end: 2.0 * leg,
            doing: Doing::Walk { from: b, to: a },
        },
        Stretch {
            start: 2.0 * leg,
            end: Ward::PERIOD_S,
            doing: Doing::Hold {
                action: Action::Standing,
                anchor: a,
                heading: 0.0,
            },
        },
    ]
}

/// The host under test: the real ingest and fusion, scoring every view and every fused
/// update against the truth the network hands along with each frame.
struct Scorer {
    ingest: Ingest,
    fusion: Fusion,
    site: Site,
    scored_from: i64,
    /// Per unit: sum of single-view errors, views.
    raw: BTreeMap<u16, (f64, u64)>,
    fused_sum: f64,
    fused_n: u64,
    ids_of: BTreeMap<usize, BTreeSet<u64>>,
    people_of: BTreeMap<u64, BTreeSet<usize>>,
    max_units: usize,
}

impl SimHost for Scorer {
    fn datagram(
        &mut self,
        bytes: &[u8],
        from: SocketAddr,
        now_us: u64,
        out: &mut Vec<Outgoing>,
        truth: Option<(i64, &[Pose])>,
    ) {
        let Outcome::View(v) = self.ingest.handle(bytes, from, now_us, out) else {
            return;
        };
        // Every person's true joints when the frame was captured.
        let Some((_, truth)) = truth else {
            return;
        };
        let scored = v.capture_us > self.scored_from;
        if scored {
            let pose = self.site.unit(v.unit).unwrap().camera_to_world;
            for p in &v.skeletons.people {
                let world = p.joints.to_metres().map(|c| {
                    let w = pose * Point3::new(f64::from(c[0]), f64::from(c[1]), f64::from(c[2]));
                    [w.x, w.y, w.z]
                });
                let e = self.raw.entry(v.unit.0).or_insert((0.0, 0));
                e.0 += mpjpe(&world, &truth[usize::from(p.index)]);
                e.1 += 1;
            }
        }
        let update = self.fusion.update(&v);
        if !scored {
            return;
        }
        for tr in update
            .tracks
            .iter()
            .filter(|t| t.state == TrackState::Confirmed)
        {
            self.max_units = self.max_units.max(tr.units.len());
            let (who, err) = truth
                .iter()
                .enumerate()
                .map(|(k, tj)| (k, mpjpe(&tr.joints, tj)))
                .min_by(|a, b| a.1.total_cmp(&b.1))
                .unwrap();
            self.fused_sum += err;
            self.fused_n += 1;
            self.ids_of.entry(who).or_default().insert(tr.id);
            self.people_of.entry(tr.id).or_default().insert(who);
        }
    }

    fn poll(&mut self, now_us: u64, out: &mut Vec<Outgoing>) {
        self.ingest.poll(now_us, out);
        self.fusion.tick(now_us as i64);
    }
}

#[test]
fn world_people_crossing_under_three_units_fuse_better_than_any_single_view() {
    let mut ward = Ward::standard().unwrap();
    let bodies = [ward.actors[0].body, ward.actors[2].body];
    // Along the room under units 1 and 2, 0.6 m apart, in opposite directions: they meet
    // between the units, in the overlap.
    ward.actors = vec![
        ScriptedActor {
            name: "a",
            body: bodies[0],
            bed_height: 0.55,
            stretches: there_and_back([0.9, 1.8], [5.8, 1.8]),
        },
        ScriptedActor {
            name: "b",
            body: bodies[1],
            bed_height: 0.55,
            stretches: there_and_back([5.8, 2.4], [0.9, 2.4]),
        },
    ];
    let to_host = Ward::host_from_world();
    let offsets = [200_000i64, -200_000, 150_000];
    let cfgs: Vec<SimUnitConfig> = ward
        .units
        .iter()
        .enumerate()
        .map(|(i, pose)| {
            let p = to_host * Point3::from(pose.translation.vector);
            let mut c = SimUnitConfig::new(i as u16 + 1, [p.x.into(), p.y.into(), p.z.into()]);
            c.clock_offset_us = 10_000_000 + offsets[i];
            c.drift_ppm = [20.0, -15.0, 5.0][i];
            c.view_radius_m = 2.4;
            c
        })
        .collect();
    let site = site_for("world-fusion", 5.8, 6.8, 3.0, &cfgs);
    let keys = cfgs.iter().map(|c| (c.id, c.key.clone())).collect();
    let units: Vec<SimUnit> = cfgs.into_iter().map(|c| SimUnit::new(c, 5)).collect();
    // Host time 0 is scene time 0; the people appear after the ward's empty seconds.
    let people = move |host_us: u64| -> Vec<Pose> {
        ward.truth_at(host_us as f32 * 1e-6)
            .iter()
            .map(|g| {
                g.joints.map(|j| {
                    let q = to_host * j;
                    [f64::from(q.x), f64::from(q.y), f64::from(q.z)]
                })
            })
            .collect()
    };
    let mut world = World::with_people(units, people, 5);
    let mut host = Scorer {
        ingest: Ingest::new(&keys, 3, IngestConfig::default()),
        fusion: Fusion::new(&site, FusionConfig::default()),
        site,
        scored_from: ((Ward::EMPTY_S + 1.5) * 1e6) as i64,
        raw: BTreeMap::new(),
        fused_sum: 0.0,
        fused_n: 0,
        ids_of: BTreeMap::new(),
        people_of: BTreeMap::new(),
        max_units: 0,
    };
    world.run(&mut host, 1_000, ((Ward::EMPTY_S + 17.0) * 1e6) as u64);
    let Scorer {
        raw,
        fused_sum,
        fused_n,
        ids_of,
        people_of,
        max_units,
        ..
    } = host;

    let single: BTreeMap<u16, f64> = raw
        .iter()
        .map(|(u, (s, n))| (*u, s / (*n).max(1) as f64))
        .collect();
    let best = single.values().copied().fold(f64::INFINITY, f64::min);
    let fused = fused_sum / fused_n.max(1) as f64;
    let info = format!(
        "fused {fused:.4} m over {fused_n}; single views {single:?}; ids {ids_of:?}; \
         most units on a track {max_units}"
    );
    eprintln!("{info}");
    assert!(fused_n > 500 && single.len() >= 2, "{info}");
    assert!(fused < best, "{info}");
    // The overlap was used: some updates carried two units' views.
    assert!(max_units >= 2, "{info}");
    for (id, who) in &people_of {
        assert_eq!(who.len(), 1, "track {id} on both people: {info}");
    }
    assert_eq!(ids_of.len(), 2, "{info}");
    for (who, ids) in &ids_of {
        assert_eq!(ids.len(), 1, "person {who} had ids {ids:?}: {info}");
    }
}
