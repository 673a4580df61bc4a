//! The unit's whole pipeline on the loopback Xtion, with a local UDP socket as the host:
//! simulator -> PS1080 driver -> background + people -> pose model -> sealed frames.
//!
//! The scene is a fixed synthetic ceiling view: the empty room for the first frames (the unit
//! learns its background from them), then the same room with its people standing still, so
//! every skeleton frame has the same ground truth. Checked: every frame authenticates and
//! decodes, (epoch, sequence) only grows, `Hello` / `Status` / `Skeletons` / the clock exchange
//! arrive, every person the world shows is reported with the torso within 0.45 m of the truth
//! (the tolerance of the model shipped with this test: a seeded, untrained network, so it is
//! the people finding and mean-pose placement that are checked; it tightens with trained
//! weights), injected packet loss shows up in the status counters, a disconnect followed
//! by a re-plug recovers, and a host's `StartEpoch` (as after a host restart) makes the unit
//! persist epoch 2 and carry on in it.

use std::collections::HashMap;
use std::net::UdpSocket;
use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::{Arc, Mutex};
use std::time::{Duration, Instant};

use candle_core::Device;
use candle_nn::VarMap;
use edge::epoch::EpochFile;
use edge::model::config::Config;
use edge::model::estimator::Estimator;
use edge::model::ref_net::RefNet;
use edge::model::weights::ModelMeta;
use edge::pipeline::{run, PipelineConfig};
use edge::ps1080::device::camera_of;
use edge::ps1080::{DepthConstants, Xtion, XtionConfig};
use protocol::{
    open_frame, Direction, Downlink, Peer, Sealer, TimeRequest, UnitId, UnitKey, Uplink,
};
use rand::SeedableRng;
use rand_chacha::ChaCha8Rng;
use tools::train::init::seeded_var_builder;
use tools::train::sample::{mean_pose, WorldStream};
use tools::world::camera::{Intrinsics, View};
use tools::world::labels::{person_labels, ValidityRule};
use tools::world::render::render;
use tools::world::scene::{SceneConfig, SceneSpec};
use tools::world::sensor::{Sensor, SensorParams};
use tools::xtion_sim::{FaultConfig, SimConfig, XtionSim};

const EMPTY_FRAMES: u64 = 14;

fn model(dir: &std::path::Path) -> Estimator {
    let cfg = Config::edge();
    let vars = VarMap::new();
    let _net = RefNet::new(&cfg, seeded_var_builder(&vars, 9, &Device::Cpu)).unwrap();
    let base = dir.join("model");
    let mut s = WorldStream::new(
        SceneConfig::new(View::Top),
        Sensor::new(SensorParams::default()),
        3,
        0,
    );
    let meta = ModelMeta {
        config: cfg,
        mean_pose: mean_pose(&s.next_batch(64).unwrap()),
        view: "top".into(),
        command: "tests/edge_pipeline.rs".into(),
    };
    edge::model::weights::save(&base, &vars, &meta).unwrap();
    Estimator::load(&base).unwrap()
}

/// A still ceiling scene with at least one person, drawn for the simulator's intrinsics;
/// returns the spec, the sensor and the people's true torsos (camera frame).
fn scene(sim: &SimConfig) -> (SceneSpec, Sensor, Vec<[f32; 3]>) {
    let k = camera_of(
        &DepthConstants::from_device(&sim.fixed, sim.const_shift),
        320,
    );
    let mut cfg = SceneConfig::new(View::Top);
    cfg.intrinsics = Intrinsics::new(320, 240, k);
    let sensor = Sensor::new(SensorParams::default());
    for seed in 0.. {
        let mut rng = ChaCha8Rng::seed_from_u64(seed);
        let spec = SceneSpec::random(&mut rng, &cfg).unwrap();
        let s = spec.scene_at(0.0);
        let r = render(&s, &spec.camera).unwrap();
        let labels: Vec<_> = s
            .people
            .iter()
            .map(|p| person_labels(p, &spec.camera, &r, &ValidityRule::default()))
            .collect();
        // A clear frame: everyone fully in view and upright enough to have a valid label.
        if labels.iter().all(|l| l.is_valid) {
            let torsos = labels
                .iter()
                .map(|l| {
                    let t = l.real_world[8];
                    [t.x, t.y, t.z]
                })
                .collect();
            return (spec, sensor, torsos);
        }
    }
    unreachable!()
}

#[test]
fn the_pipeline_streams_sealed_skeletons_recovers_and_starts_a_new_epoch_when_asked() {
    let dir = tempfile::tempdir().unwrap();
    let estimator = model(dir.path());
    let sim_cfg = SimConfig::default(); // real-time pacing at 30 fps
    let (spec, sensor, torsos) = scene(&sim_cfg);
    let render_frame = {
        let (spec, sensor) = (spec.clone(), sensor.clone());
        move |index: u64, w: usize, h: usize| -> Vec<f32> {
            let mut s = spec.scene_at(0.0);
            if index < EMPTY_FRAMES {
                s.people.clear();
            }
            let r = render(&s, &spec.camera).unwrap();
            let d = sensor
                .apply(&spec.camera.intrinsics, &r.depth, 1 + index)
                .unwrap();
            assert_eq!(d.len(), w * h);
            d
        }
    };
    let sim = XtionSim::new(sim_cfg, render_frame);
    let xtion = Xtion::open(sim.connector(), XtionConfig::fast()).unwrap();

    let host = UdpSocket::bind("127.0.0.1:0").unwrap();
    host.set_read_timeout(Some(Duration::from_millis(200)))
        .unwrap();
    let key = UnitKey::from_hex(&"5a".repeat(32)).unwrap();
    let unit = UnitId(3);
    let epoch_file = EpochFile::path_in(dir.path());
    EpochFile::create(&epoch_file).unwrap();
    let mut pc = PipelineConfig::new(unit, key.clone(), host.local_addr().unwrap(), epoch_file);
    pc.learn_frames = 10;
    pc.status_every = Duration::from_millis(300);
    pc.hello_every = Duration::from_secs(2);
    pc.reopen_backoff = Duration::from_millis(50);
    let stop = Arc::new(AtomicBool::new(false));
    let report = Arc::new(Mutex::new(None));
    let worker = {
        let (stop, report) = (stop.clone(), report.clone());
        std::thread::spawn(move || {
            let r = run(xtion, &estimator, pc, stop).unwrap();
            *report.lock().unwrap() = Some(r);
        })
    };

    let mut keyring: HashMap<UnitId, Peer> = HashMap::new();
    keyring.insert(unit, Peer::new(&key, Direction::Uplink));
    let mut downlink = Sealer::<Downlink>::new(key.clone(), unit, 1);
    let (mut hellos, mut statuses, mut skeletons, mut with_people) = (0, 0, 0, 0);
    let mut last_nonce: Option<(u32, u32)> = None;
    let (mut asked_new_epoch, mut in_new_epoch) = (false, 0);
    let mut time_response = false;
    let mut max_status_dropped = 0u32;
    let mut worst_torso = 0f32;
    let mut phase = 0; // 0: clean, 1: packet loss, 2: unplugged, 3: re-plugged
    let mut phase_started = Instant::now();
    let mut skeletons_after_replug = 0;
    let started = Instant::now();
    let mut buf = [0u8; 2048];
    while started.elapsed() < Duration::from_secs(90) {
        let Ok((n, from)) = host.recv_from(&mut buf) else {
            continue;
        };
        let f = open_frame::<Uplink, _>(&mut keyring, &buf[..n]).expect("authentic frame");
        let nonce = (f.header.epoch, f.header.seq);
        assert!(
            last_nonce.is_none_or(|l| nonce > l),
            "(epoch, sequence) grows: {nonce:?} after {last_nonce:?}"
        );
        last_nonce = Some(nonce);
        if f.header.epoch == 2 {
            in_new_epoch += 1;
        }
        match f.message {
            Uplink::Hello(_) => {
                hellos += 1;
                // Ask for the unit's clock once we know where it is.
                let req = downlink
                    .seal_to_vec(&Downlink::TimeRequest(TimeRequest { origin_us: 4242 }))
                    .unwrap();
                host.send_to(&req, from).unwrap();
            }
            Uplink::Status(s) => {
                statuses += 1;
                max_status_dropped = max_status_dropped.max(s.frames_dropped);
            }
            Uplink::TimeResponse(t) => {
                assert_eq!(t.origin_us, 4242);
                assert!(t.transmit_us >= t.receive_us);
                time_response = true;
            }
            Uplink::Skeletons(s) => {
                skeletons += 1;
                if phase == 3 {
                    skeletons_after_replug += 1;
                }
                if !s.people.is_empty() {
                    with_people += 1;
                    assert!(s.people.len() >= torsos.len(), "everyone is found");
                    for t in &torsos {
                        let best = s
                            .people
                            .iter()
                            .map(|p| {
                                let m = p.joints.to_metres()[8];
                                ((m[0] - t[0]).powi(2)
                                    + (m[1] - t[1]).powi(2)
                                    + (m[2] - t[2]).powi(2))
                                .sqrt()
                            })
                            .fold(f32::MAX, f32::min);
                        worst_torso = worst_torso.max(best);
                    }
                }
            }
        }
        // Drive the faults from the host's side of the story.
        let since = phase_started.elapsed();
        if phase == 0 && with_people >= 15 {
            sim.set_faults(FaultConfig {
                seed: 1,
                lost_packets: 0.02,
                ..FaultConfig::default()
            });
            phase = 1;
            phase_started = Instant::now();
        } else if phase == 1 && since > Duration::from_secs(2) {
            sim.set_faults(FaultConfig::default());
            sim.unplug();
            phase = 2;
            phase_started = Instant::now();
        } else if phase == 2 && since > Duration::from_millis(800) {
            sim.replug();
            phase = 3;
            phase_started = Instant::now();
        } else if phase == 3 && skeletons_after_replug >= 10 && time_response {
            // Last, the host restarted and asks for a new epoch: the unit persists it and
            // carries on in it.
            if !asked_new_epoch {
                let req = downlink.seal_to_vec(&Downlink::StartEpoch).unwrap();
                host.send_to(&req, from).unwrap();
                asked_new_epoch = true;
            } else if in_new_epoch >= 5 {
                break;
            }
        }
    }
    stop.store(true, Ordering::Relaxed);
    worker.join().unwrap();
    let r = report.lock().unwrap().clone().unwrap();
    eprintln!(
        "{hellos} hello, {statuses} status, {skeletons} skeletons ({with_people} with people), \
         worst torso {worst_torso:.3} m, {max_status_dropped} dropped in status; report {r:?}"
    );
    assert!(hellos >= 1 && statuses >= 3 && time_response);
    assert!(
        with_people >= 15,
        "skeleton frames with people: {with_people}"
    );
    assert!(worst_torso < 0.45, "torso off by {worst_torso} m");
    assert!(max_status_dropped > 0, "packet loss is counted in Status");
    assert!(r.reopens >= 1, "the sensor was re-opened after the re-plug");
    assert!(
        skeletons_after_replug >= 10,
        "frames flow again after the re-plug"
    );
    assert_eq!(r.link.rejected, 0);
    assert!(r.learning >= 10);
    assert_eq!((r.epoch, r.epochs_started), (2, 1), "{r:?}");
    assert!(in_new_epoch >= 5);
    let stored = std::fs::read_to_string(EpochFile::path_in(dir.path())).unwrap();
    assert!(stored.contains("epoch = 2"), "{stored}");
}
