//! Fusion and tracking against ground truth: simulated people walking under three
//! overlapping ceiling units whose clocks are off by up to ±200 ms, with noise, occlusions and
//! dropouts, run through the real ingest (sealed frames, clock exchange) and fusion.

use std::collections::{BTreeMap, BTreeSet};
use std::net::SocketAddr;

use host::fusion::{Fusion, FusionConfig, Lifecycle, TrackState};
use host::ingest::{Ingest, IngestConfig, Outcome, Outgoing, ViewFrame};
use host::site::{Site, Zone, ZoneKind, ZoneRules};
use nalgebra::{Point2, Point3};
use protocol::{Intrinsics, Joint, Joints, Person, Skeletons, UnitId, VisibilityMask, JOINT_COUNT};
use tools::sim::score::mpjpe;
use tools::sim::{site_for, SimHost, SimUnit, SimUnitConfig, Walker, World};

// The world starts at host time 1 s (a unit clock 200 ms behind the host must not be
// negative), so this is 1.5 s into the run.
const WARMUP_US: i64 = 2_500_000;

fn site_of(units: &[SimUnitConfig]) -> Site {
    site_for("test", 9.0, 4.0, 2.8, units)
}

#[derive(Default)]
struct Mean {
    sum: f64,
    n: u64,
}

impl Mean {
    fn add(&mut self, x: f64) {
        self.sum += x;
        self.n += 1;
    }
    fn get(&self) -> f64 {
        self.sum / self.n.max(1) as f64
    }
}

struct Harness {
    ingest: Ingest,
    fusion: Fusion,
    site: Site,
    /// Raw single-view error per unit.
    raw: BTreeMap<UnitId, Mean>,
    fused: Mean,
    /// Track ids seen on each walker (confirmed, after warm-up).
    ids_of_walker: BTreeMap<usize, BTreeSet<u64>>,
    /// Walkers each track id was seen on.
    walkers_of_id: BTreeMap<u64, BTreeSet<usize>>,
    /// Most units updating one track at once.
    max_units_on_a_track: usize,
    changes: Vec<Lifecycle>,
    forearm: Vec<f64>,
    raw_forearm: Vec<f64>,
}

impl Harness {
    fn new(units: &[SimUnitConfig]) -> Self {
        let keys = units.iter().map(|u| (u.id, u.key.clone())).collect();
        let site = site_of(units);
        Harness {
            ingest: Ingest::new(&keys, 7, IngestConfig::default()),
            fusion: Fusion::new(&site, FusionConfig::default()),
            site,
            raw: BTreeMap::new(),
            fused: Mean::default(),
            ids_of_walker: BTreeMap::new(),
            walkers_of_id: BTreeMap::new(),
            max_units_on_a_track: 0,
            changes: Vec::new(),
            forearm: Vec::new(),
            raw_forearm: Vec::new(),
        }
    }
}

fn bone(j: &[[f64; 3]; JOINT_COUNT], a: Joint, b: Joint) -> f64 {
    let (p, q) = (j[a.index()], j[b.index()]);
    ((p[0] - q[0]).powi(2) + (p[1] - q[1]).powi(2) + (p[2] - q[2]).powi(2)).sqrt()
}

impl SimHost for Harness {
    fn datagram(
        &mut self,
        bytes: &[u8],
        from: SocketAddr,
        now_us: u64,
        out: &mut Vec<Outgoing>,
        truth: Option<(i64, &[[[f64; 3]; JOINT_COUNT]])>,
    ) {
        let Outcome::View(v) = self.ingest.handle(bytes, from, now_us, out) else {
            return;
        };
        let Some((t_true, truth)) = truth else {
            return;
        };
        let after_warmup = t_true > WARMUP_US;
        // The clock model's job, checked on every frame: capture times land on the host clock.
        assert!(
            (v.capture_us - t_true).abs() < 2_000,
            "unit {} frame off by {} us",
            v.unit.0,
            v.capture_us - t_true
        );
        let pose = self.site.unit(v.unit).unwrap().camera_to_world;
        if after_warmup {
            for p in &v.skeletons.people {
                let world = p.joints.to_metres().map(|c| {
                    let w = pose * Point3::new(f64::from(c[0]), f64::from(c[1]), f64::from(c[2]));
                    [w.x, w.y, w.z]
                });
                self.raw
                    .entry(v.unit)
                    .or_default()
                    .add(mpjpe(&world, &truth[usize::from(p.index)]));
                if p.index == 0 {
                    self.raw_forearm
                        .push(bone(&world, Joint::RElbow, Joint::RHand));
                }
            }
        }
        let u = self.fusion.update(&v);
        self.changes.extend(u.changes.iter().copied());
        for t in &u.tracks {
            if t.state != TrackState::Confirmed || !after_warmup {
                continue;
            }
            self.max_units_on_a_track = self.max_units_on_a_track.max(t.units.len());
            let (w, err) = truth
                .iter()
                .enumerate()
                .map(|(i, tj)| (i, mpjpe(&t.joints, tj)))
                .min_by(|a, b| a.1.total_cmp(&b.1))
                .unwrap();
            self.fused.add(err);
            self.ids_of_walker.entry(w).or_default().insert(t.id);
            self.walkers_of_id.entry(t.id).or_default().insert(w);
            if w == 0 {
                self.forearm
                    .push(bone(&t.joints, Joint::RElbow, Joint::RHand));
            }
        }
    }

    fn poll(&mut self, now_us: u64, out: &mut Vec<Outgoing>) {
        self.ingest.poll(now_us, out);
        self.changes.extend(self.fusion.tick(now_us as i64));
    }
}

fn std_dev(v: &[f64]) -> f64 {
    let m = v.iter().sum::<f64>() / v.len() as f64;
    (v.iter().map(|x| (x - m).powi(2)).sum::<f64>() / v.len() as f64).sqrt()
}

/// Three units in a row, 3 m apart, views overlapping by about 1.4 m; their clocks are
/// +200 ms, -200 ms and +150 ms off, drifting; their noise differs.
fn three_units() -> Vec<SimUnitConfig> {
    let mut u = vec![
        SimUnitConfig::new(1, [1.5, 2.0, 2.8]),
        SimUnitConfig::new(2, [4.5, 2.0, 2.8]),
        SimUnitConfig::new(3, [7.5, 2.0, 2.8]),
    ];
    let offsets = [200_000, -200_000, 150_000];
    let drifts = [30.0, -20.0, 5.0];
    let noise = [0.03, 0.035, 0.04];
    for (i, c) in u.iter_mut().enumerate() {
        c.clock_offset_us = offsets[i];
        c.drift_ppm = drifts[i];

        c.noise_m = noise[i];
        c.drop_frame = 0.05;
        c.miss_person = 0.03;
        c.occlude_joint = 0.1;
    }
    u
}

/// Two people walking towards each other along the row of units, passing 0.6 m apart under
/// the middle unit at t = 5 s: each walks through all three fields of view and both overlaps.
fn crossing() -> Vec<Walker> {
    vec![
        Walker {
            start: [-0.75, 1.7],
            velocity: [1.05, 0.0],
            scale: 1.0,
            phase: 0.0,
        },
        Walker {
            start: [9.75, 2.3],
            velocity: [-1.05, 0.0],
            scale: 0.95,
            phase: 1.3,
        },
    ]
}

fn run_crossing(seed: u64) -> Harness {
    let cfgs = three_units();
    let mut h = Harness::new(&cfgs);
    let units = cfgs.into_iter().map(|c| SimUnit::new(c, seed)).collect();
    let mut world = World::new(units, crossing(), seed);
    world.link.jitter_us = 3_000;
    world.run(&mut h, 1_000_000, 9_000_000);
    h
}

#[test]
fn clock_offsets_of_200_ms_are_estimated_and_corrected() {
    let h = run_crossing(11);
    for c in three_units() {
        let health = h.ingest.unit_health(c.id).unwrap();
        let at = health.last_seen_us.unwrap() as f64;
        let truth = c.clock_offset_us as f64 + c.drift_ppm * 1e-6 * at;
        let est = health.clock_offset_us.unwrap();
        // Network jitter is 3 ms one way; the fastest exchanges pin the offset far better.
        assert!(
            (est - truth).abs() < 1_000.0,
            "unit {}: {est} vs {truth}",
            c.id.0
        );
        assert!(
            health.frame_rate_hz > 25.0 && health.frame_rate_hz < 31.0,
            "{health:?}"
        );
        assert!(health.loss_network == 0.0, "{health:?}");
        // 5 % of frames are lost on the unit, as its Status counters say.
        assert!(
            health.loss_unit > 0.0 && health.loss_unit < 0.12,
            "{health:?}"
        );
        assert!(health.hello.is_some());
        let lat = health.latency_us.unwrap();
        assert!((15_000.0..22_000.0).contains(&lat), "latency {lat}");
    }
    let d = h.ingest.drops();
    // Only frames captured before the first clock exchange completed are refused.
    assert_eq!(
        d.total(),
        d.get(host::ingest::DropReason::Unsynced),
        "{:?}",
        d.nonzero()
    );
    assert!(d.total() < 10, "{:?}", d.nonzero());
}

#[test]
fn fused_error_is_lower_than_the_best_single_view() {
    let h = run_crossing(12);
    let best_raw = h.raw.values().map(Mean::get).fold(f64::INFINITY, f64::min);
    let fused = h.fused.get();
    eprintln!(
        "raw MPJPE per unit (m): {:?}; fused: {fused:.4}",
        h.raw
            .iter()
            .map(|(u, m)| (u.0, (m.get() * 1e4).round() / 1e4))
            .collect::<Vec<_>>()
    );
    assert!(h.fused.n > 400, "{} fused samples", h.fused.n);
    assert!(
        fused < 0.8 * best_raw,
        "fused {fused} vs best single view {best_raw}"
    );
    // Bone lengths are held: the fused forearm varies far less than a single view's.
    let (f, r) = (std_dev(&h.forearm), std_dev(&h.raw_forearm));
    eprintln!("forearm length std: fused {f:.4} m, raw {r:.4} m");
    assert!(f < 0.5 * r, "fused forearm std {f} vs raw {r}");
}

#[test]
fn no_id_swap_and_one_id_per_person_through_overlaps_and_handoffs() {
    for seed in [21, 22, 23] {
        let h = run_crossing(seed);
        assert_eq!(
            h.ids_of_walker.len(),
            2,
            "seed {seed}: {:?}",
            h.ids_of_walker
        );
        for (w, ids) in &h.ids_of_walker {
            assert_eq!(ids.len(), 1, "seed {seed}: walker {w} had ids {ids:?}");
        }
        for (id, ws) in &h.walkers_of_id {
            assert_eq!(ws.len(), 1, "seed {seed}: track {id} was on walkers {ws:?}");
        }
        // In the overlaps one track was updated by two units: one person, one id.
        assert!(h.max_units_on_a_track >= 2, "seed {seed}");
        let confirmed = h
            .changes
            .iter()
            .filter(|c| matches!(c, Lifecycle::Confirmed(_)))
            .count();
        assert_eq!(confirmed, 2, "seed {seed}: {:?}", h.changes);
    }
}

#[test]
fn fused_error_is_far_below_what_an_uncorrected_clock_would_cost() {
    // At 1.05 m/s a 200 ms clock error is 21 cm of misplacement; the fused error of the
    // corrected scene is a few centimetres.
    let h = run_crossing(13);
    assert!(h.fused.get() < 0.05, "fused error {}", h.fused.get());
}

fn person(index: u8, joints_m: &[[f32; 3]; JOINT_COUNT], hidden: &[Joint]) -> Person {
    let mut visible = [true; JOINT_COUNT];
    let mut confidence = [230u8; JOINT_COUNT];
    for j in hidden {
        visible[j.index()] = false;
        confidence[j.index()] = 0;
    }
    Person {
        index,
        joints: Joints::from_metres(joints_m),
        visible: VisibilityMask::from_flags(&visible),
        confidence,
        // A whole person in view (the unit lowers it for a small region or one its image's
        // border cuts).
        score: 255,
    }
}

/// A frame of `unit` captured at `t` (arriving 5 ms later) without intrinsics.
fn view_frame(
    unit: UnitId,
    seq: u32,
    t: i64,
    people: heapless::Vec<Person, { protocol::MAX_PEOPLE }>,
) -> ViewFrame {
    ViewFrame {
        unit,
        epoch: 1,
        seq,
        capture_us: t,
        arrival_us: t + 5_000,
        skeletons: Skeletons {
            capture_us: 0,
            latency_us: 0,
            people,
        },
        intrinsics: None,
    }
}

/// A frame of `unit` holding one person standing at floor point `at`, or nobody (`None`).
fn standing_frame(unit: &SimUnitConfig, seq: u32, t: i64, at: Option<[f64; 2]>) -> ViewFrame {
    let mut people = heapless::Vec::new();
    if let Some(at) = at {
        people
            .push(person(0, &standing_camera_joints(unit, at, 0.0), &[]))
            .unwrap();
    }
    view_frame(unit.id, seq, t, people)
}

/// Someone standing still at floor point `at`, world frame.
fn standing_joints(at: [f64; 2]) -> [[f64; 3]; JOINT_COUNT] {
    Walker {
        start: at,
        velocity: [0.0, 0.0],
        scale: 1.0,
        phase: 0.0,
    }
    .joints_at(0.0)
}

fn standing_camera_joints(unit: &SimUnitConfig, at: [f64; 2], t: f64) -> [[f32; 3]; JOINT_COUNT] {
    let w = Walker {
        start: at,
        velocity: [0.0, 0.0],
        scale: 1.0,
        phase: 0.0,
    };
    let inv = unit.pose.inverse();
    w.joints_at(t).map(|p| {
        let c = inv * Point3::from(p);
        [c.x as f32, c.y as f32, c.z as f32]
    })
}

/// A person lying on the floor along +x with the hips near `at`, the body 0.1-0.25 m up, in
/// `unit`'s camera frame.
fn lying_camera_joints(unit: &SimUnitConfig, at: [f64; 2]) -> [[f32; 3]; JOINT_COUNT] {
    let w = Walker {
        start: at,
        velocity: [0.0, 0.0],
        scale: 1.0,
        phase: 0.0,
    };
    let inv = unit.pose.inverse();
    w.joints_at(0.0).map(|p| {
        // Height becomes length along x.
        let lying = [at[0] + p[2] - 0.9, p[1], 0.1 + 0.1 * (p[0] - at[0]).abs()];
        let c = inv * Point3::from(lying);
        [c.x as f32, c.y as f32, c.z as f32]
    })
}

#[test]
fn unseen_joints_are_predicted_and_flagged_and_lifecycle_runs() {
    let unit = SimUnitConfig::new(1, [2.0, 2.0, 2.8]);
    let site = site_of(std::slice::from_ref(&unit));
    let mut f = Fusion::new(&site, FusionConfig::default());
    let mut created = Vec::new();
    for k in 0..20i64 {
        let t = 1_000_000 + k * 33_333;
        let mut people = heapless::Vec::new();
        let j = standing_camera_joints(&unit, [2.0, 2.5], 0.0);
        people.push(person(0, &j, &[Joint::LHand])).unwrap();
        let u = f.update(&view_frame(unit.id, k as u32, t, people));
        created.extend(u.changes);
        let s = &u.tracks[0];
        assert!(s.is_predicted(Joint::LHand));
        assert!(!s.is_predicted(Joint::RHand));
    }
    assert_eq!(
        created,
        vec![Lifecycle::Created(1), Lifecycle::Confirmed(1)]
    );
    let tracks = f.tracks();
    assert_eq!(tracks.len(), 1);
    let [x, y] = tracks[0].floor_position();
    assert!((x - 2.0).abs() < 0.02 && (y - 2.5).abs() < 0.02, "{x} {y}");
    // Not seen any more: lost after 0.6 s, deleted after 8 s.
    let last = 1_000_000 + 19 * 33_333;
    assert_eq!(f.tick(last + 500_000), vec![]);
    assert_eq!(f.tick(last + 700_000), vec![Lifecycle::Lost(1)]);
    assert_eq!(f.tick(last + 8_100_000), vec![Lifecycle::Deleted(1)]);
    assert!(f.tracks().is_empty());
    // A frame from a unit the site does not place is counted, not fused.
    let u = f.update(&ViewFrame {
        unit: UnitId(99),
        epoch: 1,
        seq: 0,
        capture_us: last + 8_200_000,
        arrival_us: last + 8_200_000,
        skeletons: Skeletons {
            capture_us: 0,
            latency_us: 0,
            people: heapless::Vec::new(),
        },
        intrinsics: None,
    });
    assert!(u.tracks.is_empty());
    assert_eq!(f.stats().unplaced, 1);
}

#[test]
fn two_tracks_of_one_person_are_merged_into_the_older_id() {
    // One person under two units. For its first five frames unit 2 reports them 0.25 m off
    // (e.g. a model glitch), beyond a deliberately tight gate, so a second track starts; once
    // both views agree, the duplicate sits on the first track without any view ever seeing the
    // two apart, and the merge rule folds it into the older id.
    let a = SimUnitConfig::new(1, [2.0, 2.0, 2.8]);
    let b = SimUnitConfig::new(2, [3.0, 2.0, 2.8]);
    let site = site_of(&[a.clone(), b.clone()]);
    let cfg = FusionConfig {
        gate_m: 0.2,
        ..FusionConfig::default()
    };
    let mut f = Fusion::new(&site, cfg);
    let mut changes = Vec::new();
    for k in 0..30i64 {
        let t = 1_000_000 + k * 33_333;
        let glitch = if k < 5 { 0.25 } else { 0.0 };
        for (unit, shift) in [(&a, 0.0), (&b, glitch)] {
            let mut people = heapless::Vec::new();
            let j = standing_camera_joints(unit, [2.5 + shift, 2.2], 0.0);
            people.push(person(0, &j, &[])).unwrap();
            let u = f.update(&ViewFrame {
                unit: unit.id,
                epoch: 1,
                seq: k as u32,
                capture_us: t + i64::from(unit.id.0) * 5_000,
                arrival_us: t,
                skeletons: Skeletons {
                    capture_us: 0,
                    latency_us: 0,
                    people,
                },
                intrinsics: None,
            });
            changes.extend(u.changes);
        }
    }
    assert!(
        changes.contains(&Lifecycle::Merged { from: 2, into: 1 }),
        "{changes:?}"
    );
    let live = f.tracks();
    assert_eq!(live.len(), 1, "{live:?}");
    assert_eq!(live[0].id, 1);
    assert_eq!(f.stats().merged, 1);
}

#[test]
fn two_views_of_one_person_lying_on_the_floor_far_apart_become_one_track() {
    // A person lying on the floor under two units; unit 2 places the body 0.45 m from where
    // unit 1 does, frame after frame (views of a lying body disagree most). With a gate
    // tighter than that each unit starts a track; lying, the two are one person and merge
    // (and the merged track, between the two views, takes both). Standing the same 0.45 m
    // apart they are two people and stay two tracks.
    let a = SimUnitConfig::new(1, [2.0, 2.0, 2.8]);
    let b = SimUnitConfig::new(2, [3.0, 2.0, 2.8]);
    let site = site_of(&[a.clone(), b.clone()]);
    let run = |lying: bool| {
        let cfg = FusionConfig {
            gate_m: 0.35,
            ..FusionConfig::default()
        };
        let mut f = Fusion::new(&site, cfg);
        let mut changes = Vec::new();
        for k in 0..40i64 {
            let t = 1_000_000 + k * 33_333;
            for (unit, shift) in [(&a, 0.0), (&b, 0.45)] {
                let at = [2.5 + shift, 2.2];
                let j = if lying {
                    lying_camera_joints(unit, at)
                } else {
                    standing_camera_joints(unit, at, 0.0)
                };
                let mut people = heapless::Vec::new();
                people.push(person(0, &j, &[])).unwrap();
                changes.extend(f.update(&view_frame(unit.id, k as u32, t, people)).changes);
            }
        }
        (f.tracks().len(), changes)
    };
    let (n, changes) = run(true);
    assert_eq!(n, 1, "lying: {changes:?}");
    assert!(changes
        .iter()
        .any(|c| matches!(c, Lifecycle::Merged { .. })));
    let (n, changes) = run(false);
    assert_eq!(n, 2, "standing: {changes:?}");
}

#[test]
fn a_track_split_off_a_fallen_person_merges_back_but_two_people_lying_side_by_side_stay_two() {
    // One unit sees a person lying on the floor; for 0.3 s it cuts the region in two, one part
    // 0.12 m from the other (a falling body's region cut at a depth step), so a second track
    // begins and the two are known apart; then only the second part's skeleton comes. The
    // track left behind sits where the live one is: one person, merged into the older id.
    // Two people lying 0.4 m apart are two, though within the 0.7 m that lying tracks merge
    // at when no view saw them apart.
    let unit = SimUnitConfig::new(1, [2.0, 2.0, 2.8]);
    let site = site_of(std::slice::from_ref(&unit));
    let run = |offset: f64| {
        let mut f = Fusion::new(&site, FusionConfig::default());
        let mut changes = Vec::new();
        let (a, b) = ([2.5, 2.2], [2.5 + offset, 2.2]);
        for k in 0..90i64 {
            let t = 1_000_000 + k * 33_333;
            let mut people = heapless::Vec::new();
            if k < 40 {
                people
                    .push(person(0, &lying_camera_joints(&unit, a), &[]))
                    .unwrap();
            }
            if k >= 30 {
                people
                    .push(person(1, &lying_camera_joints(&unit, b), &[]))
                    .unwrap();
            }
            changes.extend(f.update(&view_frame(unit.id, k as u32, t, people)).changes);
        }
        changes
    };
    let changes = run(0.12);
    assert!(changes.contains(&Lifecycle::Created(2)), "{changes:?}");
    assert!(
        changes.contains(&Lifecycle::Merged { from: 2, into: 1 }),
        "{changes:?}"
    );
    assert!(!changes.contains(&Lifecycle::Lost(1)), "{changes:?}");
    let changes = run(0.4);
    assert!(
        !changes
            .iter()
            .any(|c| matches!(c, Lifecycle::Merged { .. })),
        "{changes:?}"
    );
}

#[test]
fn six_people_under_one_unit_sent_as_two_frames_of_one_capture_are_six_tracks() {
    // A unit sees more people than one message holds: it sends 4 and then 2 with the same
    // capture time. Standing 0.45 m apart (inside the association gate), the second part's
    // people must not be taken for the first part's.
    let unit = SimUnitConfig::new(1, [2.0, 2.0, 2.8]);
    let site = site_of(std::slice::from_ref(&unit));
    let mut fusion = Fusion::new(&site, FusionConfig::default());
    let to_cam = unit.pose.inverse();
    let spots: Vec<[f64; 2]> = (0..6)
        .map(|i| [1.55 + 0.45 * (i % 3) as f64, 1.75 + 0.5 * (i / 3) as f64])
        .collect();
    let people: Vec<Person> = spots
        .iter()
        .enumerate()
        .map(|(i, &at)| {
            let world = tools::sim::script::standing(at, 0.0);
            let cam = world.map(|p| {
                let c = to_cam * Point3::from(p);
                [c.x as f32, c.y as f32, c.z as f32]
            });
            Person {
                index: i as u8,
                joints: Joints::from_metres(&cam),
                visible: VisibilityMask::ALL,
                confidence: [230; JOINT_COUNT],
                score: 230,
            }
        })
        .collect();
    let mut seq = 0;
    let mut ids_of: BTreeMap<usize, BTreeSet<u64>> = BTreeMap::new();
    for f in 0..90i64 {
        let t = 1_000_000 + f * 33_333;
        let mut updated = Vec::new();
        for part in people.chunks(protocol::MAX_PEOPLE) {
            seq += 1;
            let frame = ViewFrame {
                unit: unit.id,
                epoch: 1,
                seq,
                capture_us: t,
                arrival_us: t + 20_000,
                skeletons: Skeletons {
                    capture_us: t as u64,
                    latency_us: 20_000,
                    people: part.iter().copied().collect(),
                },
                intrinsics: None,
            };
            updated.extend(fusion.update(&frame).tracks);
        }
        if f < 30 {
            continue;
        }
        // Every person has a track of their own, updated once per capture.
        assert_eq!(updated.len(), 6, "capture {f}: {} updates", updated.len());
        for tr in &updated {
            let c = tr.floor_position();
            let (who, d) = spots
                .iter()
                .enumerate()
                .map(|(i, s)| (i, (s[0] - c[0]).hypot(s[1] - c[1])))
                .min_by(|a, b| a.1.total_cmp(&b.1))
                .unwrap();
            assert!(d < 0.1, "track {} {d} m from everyone", tr.id);
            ids_of.entry(who).or_default().insert(tr.id);
        }
    }
    let confirmed = fusion
        .tracks()
        .into_iter()
        .filter(|t| t.state == TrackState::Confirmed)
        .count();
    assert_eq!(confirmed, 6);
    assert_eq!(ids_of.len(), 6, "{ids_of:?}");
    assert!(ids_of.values().all(|ids| ids.len() == 1), "{ids_of:?}");
}

/// Three units see one person standing still; `bad` is what the third reports instead.
fn fused_with_a_third_view(
    bad: impl Fn(&SimUnitConfig) -> ([[f32; 3]; JOINT_COUNT], Option<Intrinsics>),
) -> f64 {
    let units = [
        SimUnitConfig::new(1, [2.0, 2.0, 2.8]),
        SimUnitConfig::new(2, [2.6, 2.0, 2.8]),
        SimUnitConfig::new(3, [2.3, 2.6, 2.8]),
    ];
    let site = site_of(&units);
    let mut f = Fusion::new(&site, FusionConfig::default());
    let xtion = Intrinsics {
        fx: 285.0,
        fy: 285.0,
        cx: 160.0,
        cy: 120.0,
        width: 320,
        height: 240,
    };
    let at = [2.3, 2.2];
    for k in 0..60i64 {
        let t = 1_000_000 + k * 33_333;
        let u = &units[(k % 3) as usize];
        let (joints, intrinsics) = if u.id.0 == 3 {
            bad(u)
        } else {
            (standing_camera_joints(u, at, 0.0), Some(xtion))
        };
        let mut people = heapless::Vec::new();
        people.push(person(0, &joints, &[])).unwrap();
        f.update(&ViewFrame {
            intrinsics,
            ..view_frame(u.id, k as u32, t, people)
        });
    }
    let tracks = f.tracks();
    assert_eq!(tracks.len(), 1, "{tracks:?}");
    let truth = standing_joints(at);
    mpjpe(&tracks[0].joints, &truth)
}

#[test]
fn a_view_that_disagrees_as_a_whole_or_places_joints_outside_its_image_counts_for_little() {
    let at = [2.3, 2.2];
    let shifted = |u: &SimUnitConfig, intrinsics: Option<Intrinsics>| {
        // The whole skeleton 0.45 m off along the floor.
        (
            standing_camera_joints(u, [at[0] + 0.45, at[1]], 0.0),
            intrinsics,
        )
    };
    // Averaged with two right views, a view 0.45 m off would pull every joint 0.15 m.
    let robust = fused_with_a_third_view(|u| shifted(u, None));
    assert!(
        robust < 0.08,
        "a view off as a whole moved the track {robust} m"
    );
    // The same view, its joints placed beyond the edge of a narrow image: barely counted.
    let narrow = Intrinsics {
        fx: 600.0,
        fy: 600.0,
        cx: 160.0,
        cy: 120.0,
        width: 320,
        height: 240,
    };
    let outside = fused_with_a_third_view(|u| shifted(u, Some(narrow)));
    assert!(outside < robust, "{outside} against {robust}");
    // A right third view changes nothing.
    let right = fused_with_a_third_view(|u| (standing_camera_joints(u, at, 0.0), None));
    assert!(right < 0.02, "{right}");
}

#[test]
fn a_view_the_image_border_cuts_counts_for_less_than_a_whole_one() {
    // Four units see one person standing still. Units 3 and 4 see only part of them (their
    // regions touch their images' borders) and report a whole skeleton 0.5 m too low, as the
    // model reads a sitting patient's knees at an image's corner. Their scores say so: the
    // track should follow the units that see the whole person.
    let units = [
        SimUnitConfig::new(1, [2.0, 2.0, 2.8]),
        SimUnitConfig::new(2, [2.6, 2.0, 2.8]),
        SimUnitConfig::new(3, [3.4, 2.2, 2.8]),
        SimUnitConfig::new(4, [1.2, 2.4, 2.8]),
    ];
    let site = site_of(&units);
    let at = [2.3, 2.2];
    let truth = standing_joints(at);
    let run = |cut_score: u8| {
        let mut f = Fusion::new(&site, FusionConfig::default());
        for k in 0..80i64 {
            let t = 1_000_000 + k * 25_000;
            let u = &units[(k % 4) as usize];
            let inv = u.pose.inverse();
            let (world, score) = if u.id.0 >= 3 {
                (truth.map(|p| [p[0], p[1], p[2] - 0.5]), cut_score)
            } else {
                (truth, 255)
            };
            let cam = world.map(|p| {
                let c = inv * Point3::from(p);
                [c.x as f32, c.y as f32, c.z as f32]
            });
            let mut people = heapless::Vec::new();
            people
                .push(Person {
                    score,
                    ..person(0, &cam, &[])
                })
                .unwrap();
            f.update(&view_frame(u.id, k as u32, t, people));
        }
        let tracks = f.tracks();
        assert_eq!(tracks.len(), 1, "{tracks:?}");
        let head = Joint::Head.index();
        (tracks[0].joints[head][2] - truth[head][2]).abs()
    };
    let whole = run(255);
    let cut = run(102);
    // Taken as whole, two low views of four drag the head down, robust fusion or not.
    assert!(whole > 0.07, "{whole}");
    assert!(
        cut < 0.3 * whole && cut < 0.03,
        "cut {cut} m against whole {whole} m"
    );
}

#[test]
fn a_person_back_in_view_after_a_few_seconds_near_where_they_left_keeps_their_track() {
    // Someone walks at 1 m/s under a unit, vanishes from its view for 3 s (beyond its image,
    // behind a screen) and comes back 0.3 m from where they vanished: the lost track, which
    // would have walked on 3 m by its speed, takes them back. Someone appearing 3 m away from
    // it is someone else.
    let unit = SimUnitConfig::new(1, [2.0, 2.0, 2.8]);
    let site = site_of(std::slice::from_ref(&unit));
    let run = |back_at: [f64; 2]| {
        let mut f = Fusion::new(&site, FusionConfig::default());
        let mut changes = Vec::new();
        let mut seq = 0u32;
        // `None`: the unit's frame holds nobody (the person is beyond its image).
        let mut frame = |t: i64, at: Option<[f64; 2]>| {
            seq += 1;
            changes.extend(f.update(&standing_frame(&unit, seq, t, at)).changes);
        };
        // Walking +x for 1.5 s, then gone from the view for 3 s.
        for k in 0..45i64 {
            frame(1_000_000 + k * 33_333, Some([1.5 + k as f64 * 0.0333, 2.0]));
        }
        let gone_us = 1_000_000 + 45 * 33_333;
        for k in 0..90i64 {
            frame(gone_us + k * 33_333, None);
        }
        for k in 0..15i64 {
            frame(gone_us + 3_000_000 + k * 33_333, Some(back_at));
        }
        changes
    };
    let changes = run([3.3, 2.0]);
    assert!(
        changes.contains(&Lifecycle::Lost(1)) && changes.contains(&Lifecycle::Recovered(1)),
        "{changes:?}"
    );
    assert!(!changes.contains(&Lifecycle::Created(2)), "{changes:?}");
    let changes = run([0.3, 2.0]);
    assert!(changes.contains(&Lifecycle::Created(2)), "{changes:?}");
    assert!(!changes.contains(&Lifecycle::Recovered(1)), "{changes:?}");
}

#[test]
fn a_patient_back_from_the_bathroom_keeps_their_track_and_no_one_else_takes_it() {
    // Someone walks to a door into a room no unit sees, stands at it a second and is gone
    // for 30 s (far past the 8 s a lost track is kept). Where the site marks the floor before
    // that door as a `bathroom`, whoever shows there next is them coming out; someone first
    // seen elsewhere is someone else, and without the zone the one coming out is new.
    let unit = SimUnitConfig::new(1, [2.0, 2.0, 2.8]);
    let door = Zone {
        name: "bathroom-door".to_string(),
        kind: ZoneKind::Bathroom,
        polygon: [[2.7, 1.5], [3.4, 1.5], [3.4, 2.5], [2.7, 2.5]]
            .iter()
            .map(|p| Point2::new(p[0], p[1]))
            .collect(),
        rules: ZoneRules::default(),
    };
    let run = |marked: bool, back_at: [f64; 2]| {
        let mut site = site_of(std::slice::from_ref(&unit));
        if marked {
            site.zones.push(door.clone());
        }
        let mut f = Fusion::new(&site, FusionConfig::default());
        let mut changes = Vec::new();
        let mut seq = 0u32;
        let mut frame = |t: i64, at: Option<[f64; 2]>| {
            seq += 1;
            changes.extend(f.update(&standing_frame(&unit, seq, t, at)).changes);
        };
        // Walking +x to the door for 1.5 s, standing at it 1 s, then 30 s gone.
        for k in 0..45i64 {
            frame(1_000_000 + k * 33_333, Some([1.5 + k as f64 * 0.0333, 2.0]));
        }
        for k in 45..75i64 {
            frame(1_000_000 + k * 33_333, Some([3.0, 2.0]));
        }
        let gone_us = 1_000_000 + 75 * 33_333;
        for k in 0..900i64 {
            frame(gone_us + k * 33_333, None);
        }
        for k in 0..30i64 {
            frame(gone_us + 30_000_000 + k * 33_333, Some(back_at));
        }
        changes
    };
    let changes = run(true, [3.1, 2.3]);
    assert!(
        changes.contains(&Lifecycle::Lost(1)) && changes.contains(&Lifecycle::Recovered(1)),
        "{changes:?}"
    );
    assert!(!changes.contains(&Lifecycle::Deleted(1)), "{changes:?}");
    assert!(!changes.contains(&Lifecycle::Created(2)), "{changes:?}");
    let changes = run(true, [0.8, 2.0]);
    assert!(changes.contains(&Lifecycle::Created(2)), "{changes:?}");
    assert!(!changes.contains(&Lifecycle::Recovered(1)), "{changes:?}");
    let changes = run(false, [3.1, 2.3]);
    assert!(changes.contains(&Lifecycle::Deleted(1)), "{changes:?}");
    assert!(changes.contains(&Lifecycle::Created(2)), "{changes:?}");
}

#[test]
fn someone_walking_across_the_gap_between_two_views_keeps_their_track() {
    // Two units whose views leave a 2.4 m gap between them: someone walking +x at 0.8 m/s
    // hurries across it at 1.6 m/s and shows in the second view 1.2 m past where their lost
    // track's speed carries it. They keep their track; someone first seen beside their way,
    // or behind it, is someone else.
    let units = [
        SimUnitConfig::new(1, [1.5, 2.0, 2.8]),
        SimUnitConfig::new(2, [6.0, 2.0, 2.8]),
    ];
    let site = site_of(&units);
    let run = |appears_at: Option<[f64; 2]>| {
        let mut f = Fusion::new(&site, FusionConfig::default());
        let mut changes = Vec::new();
        let mut seq = [0u32; 2];
        for k in 0..150i64 {
            let t = 1_000_000 + k * 33_333;
            let s = k as f64 / 30.0;
            let x = if s <= 2.625 {
                0.5 + 0.8 * s
            } else {
                2.6 + 1.6 * (s - 2.625)
            };
            let at = match appears_at {
                Some(p) if x >= 5.0 => p,
                _ => [x, 2.0],
            };
            for (u, unit) in units.iter().enumerate() {
                let seen = if u == 0 { x <= 2.6 } else { x >= 5.0 };
                let mut people = heapless::Vec::new();
                if seen {
                    people
                        .push(person(0, &standing_camera_joints(unit, at, 0.0), &[]))
                        .unwrap();
                }
                seq[u] += 1;
                let frame = view_frame(unit.id, seq[u], t + u as i64 * 10_000, people);
                changes.extend(f.update(&frame).changes);
            }
        }
        changes
    };
    let changes = run(None);
    assert!(changes.contains(&Lifecycle::Lost(1)), "{changes:?}");
    assert!(!changes.contains(&Lifecycle::Created(2)), "{changes:?}");
    for elsewhere in [[3.8, 3.2], [1.8, 2.0]] {
        let changes = run(Some(elsewhere));
        assert!(
            changes.contains(&Lifecycle::Created(2)),
            "{elsewhere:?}: {changes:?}"
        );
    }
}

/// The same skeleton with left and right exchanged (the model's mistake seen from above).
fn mirrored(j: [[f32; 3]; JOINT_COUNT]) -> [[f32; 3]; JOINT_COUNT] {
    std::array::from_fn(|k| j[Joint::ALL[k].mirror().index()])
}

#[test]
fn a_view_that_takes_left_for_right_is_exchanged_back() {
    let at = [2.3, 2.2];
    // Averaged in, a third view with its sides exchanged would pull every shoulder, elbow,
    // hand, hip, knee and foot a third of the way to the other side (12 cm for the
    // shoulders).
    let e = fused_with_a_third_view(|u| (mirrored(standing_camera_joints(u, at, 0.0)), None));
    assert!(e < 0.02, "{e}");
}

#[test]
fn a_track_begun_with_left_and_right_exchanged_turns_them_while_walking() {
    let unit = SimUnitConfig::new(1, [2.0, 2.0, 2.8]);
    let site = site_of(std::slice::from_ref(&unit));
    let mut f = Fusion::new(&site, FusionConfig::default());
    let walker = Walker {
        start: [0.9, 2.0],
        velocity: [1.0, 0.0],
        scale: 1.0,
        phase: 0.3,
    };
    let inv = unit.pose.inverse();
    let mut last = 0.0;
    for k in 0..66i64 {
        let t = 1_000_000 + k * 33_333;
        let s = k as f64 * 0.033_333;
        let joints = walker.joints_at(s).map(|p| {
            let c = inv * Point3::from(p);
            [c.x as f32, c.y as f32, c.z as f32]
        });
        // Every frame of this unit has the person's sides the wrong way round.
        let mut people = heapless::Vec::new();
        people.push(person(0, &mirrored(joints), &[])).unwrap();
        f.update(&view_frame(unit.id, k as u32, t, people));
        last = s;
    }
    let tracks = f.tracks();
    assert_eq!(tracks.len(), 1, "{tracks:?}");
    assert_eq!(f.stats().tracks_turned, 1, "{:?}", f.stats());
    // The track's right shoulder is now on the person's right, and the views after the turn
    // were exchanged to fit it.
    let truth = walker.joints_at(last);
    let e = mpjpe(&tracks[0].joints, &truth);
    assert!(e < 0.06, "{e}");
    assert!(f.stats().sides_exchanged > 10, "{:?}", f.stats());
}

#[test]
fn a_track_that_has_lost_its_place_does_not_take_a_patient_sitting_up_from_their_own() {
    // One unit. A patient lies still, hips at (1.6, 2.0), the body along +x. Someone standing
    // beside the bed at (2.0, 3.35) is seen only from the shoulders up (their arms reach into
    // the image): their track's torso is never measured and its place grows ever less certain.
    // Then the other steps out of the image and the patient sits up on the bed's edge, their
    // place moving 0.4 m toward the other's in one frame. The patient keeps their own track;
    // with no cap on how uncertain a track's place may count, the other's track takes them.
    let unit = SimUnitConfig::new(1, [2.0, 2.5, 2.8]);
    let site = site_of(std::slice::from_ref(&unit));
    let hidden = [
        Joint::Torso,
        Joint::RHip,
        Joint::LHip,
        Joint::RKnee,
        Joint::LKnee,
        Joint::RFoot,
        Joint::LFoot,
    ];
    let (lying_at, beside, sitting_at) = ([1.6, 2.0], [2.0, 3.35], [2.05, 2.4]);
    let run = |cfg: FusionConfig| {
        let mut f = Fusion::new(&site, cfg);
        let mut changes = Vec::new();
        let mut lying_place = [0.0; 2];
        for k in 0..60i64 {
            let sat_up = k >= 40;
            if k == 40 {
                let tracks = f.tracks();
                let patient = tracks
                    .iter()
                    .find(|t| t.id == 1)
                    .expect("the patient's track");
                let other = tracks
                    .iter()
                    .find(|t| t.id == 2)
                    .expect("the other's track");
                lying_place = patient.floor_position();
                assert!(
                    other.sigma_m[Joint::Torso.index()] > 0.5,
                    "the other's place is uncertain: {:?}",
                    other.sigma_m
                );
            }
            let patient = if sat_up {
                standing_camera_joints(&unit, sitting_at, 0.0)
            } else {
                lying_camera_joints(&unit, lying_at)
            };
            let mut people = heapless::Vec::new();
            people.push(person(0, &patient, &[])).unwrap();
            if !sat_up {
                let other = standing_camera_joints(&unit, beside, 0.0);
                people.push(person(1, &other, &hidden)).unwrap();
            }
            let frame = view_frame(unit.id, k as u32 + 1, 1_000_000 + k * 100_000, people);
            changes.extend(f.update(&frame).changes);
        }
        let tracks = f.tracks();
        let patient = tracks.iter().find(|t| t.id == 1).cloned();
        (changes, patient, lying_place)
    };
    let (changes, patient, lying_place) = run(FusionConfig::default());
    let patient = patient.expect("the patient's track");
    let p = patient.floor_position();
    let moved = ((p[0] - lying_place[0]).powi(2) + (p[1] - lying_place[1]).powi(2)).sqrt();
    let off = ((p[0] - sitting_at[0]).powi(2) + (p[1] - sitting_at[1]).powi(2)).sqrt();
    assert!(
        moved > 0.3 && off < 0.15,
        "patient's track at {p:?}, moved {moved}"
    );
    assert_eq!(patient.state, TrackState::Confirmed);
    assert!(!changes.contains(&Lifecycle::Lost(1)), "{changes:?}");
    let uncapped = FusionConfig {
        assoc_track_sigma_cap_m: f64::INFINITY,
        ..FusionConfig::default()
    };
    let (_, patient, _) = run(uncapped);
    let stayed = patient.is_none_or(|t| {
        let p = t.floor_position();
        ((p[0] - sitting_at[0]).powi(2) + (p[1] - sitting_at[1]).powi(2)).sqrt() < 0.15
    });
    assert!(!stayed, "uncapped, the other track takes the patient");
}
