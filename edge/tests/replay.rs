//! The unit's own recordings and the replay source, against known answers: frames recorded from
//! a source whose every pixel, time and number is known come back identical; sensor pacing
//! keeps the recorded spacing (loosely: no replayed interval shorter than 0.8x the recorded
//! one); looping continues times and numbers; truncated and corrupted files give the frames
//! before the damage and then an error naming the file, the frame and what was expected; odd
//! device times do not upset pacing; the unit's pipeline runs unchanged on a replay, and so
//! does the `edge run` binary (with the shipped model, stopping at the replay's end); `edge
//! record` writes what the replay reads.
//!
//! ITOP replay (feature `itop`) is tested in `tools` (`tools/tests/itop_replay.rs`), whose
//! writer makes the files.

use std::collections::HashMap;
use std::net::UdpSocket;
use std::path::Path;
use std::sync::atomic::AtomicBool;
use std::sync::Arc;
use std::time::{Duration, Instant};

use crate::common;

use common::Ward;
use edge::epoch::EpochFile;
use edge::image::Camera;
use edge::image::DepthImage;
use edge::model::config::JOINTS;
use edge::model::estimator::Estimate;
use edge::people::Region;
use edge::pipeline::{run, PipelineConfig};
use edge::pose_model::{ModelError, PoseModel};
use edge::source::recording::{
    record, record_len, RecordLimit, RecordingHeader, RecordingWriter, HEADER_LEN,
};
use edge::source::replay::{Pace, ReplayConfig, ReplaySource};
use edge::source::{DepthFrame, DepthSource, SourceError};
use protocol::{open_frame, Direction, ModelFamily, Peer, UnitId, UnitKey, Uplink};

const W: usize = 32;
const H: usize = 24;
const K: Camera = Camera {
    fx: 28.5,
    fy: 28.25,
    cx: 15.5,
    cy: 11.75,
};

/// Pixel `i` of frame `n` of the known source.
fn pixel(n: u64, i: usize) -> u16 {
    ((n as usize * 7919 + i * 31) % 6000) as u16
}

/// A finite source with known frames: frame numbers 100, 101, 103, ... (one dropped), device
/// times 5 s + 33 ms steps with jitter, then `Ended`.
struct Known {
    next: u64,
    count: u64,
}

impl Known {
    fn number(k: u64) -> u64 {
        100 + k + u64::from(k >= 2)
    }
    fn time(k: u64) -> u64 {
        5_000_000 + k * 33_333 + (k % 3) * 17
    }
}

impl DepthSource for Known {
    fn next_frame(&mut self) -> Result<DepthFrame, SourceError> {
        if self.next == self.count {
            return Err(SourceError::Ended);
        }
        let k = self.next;
        self.next += 1;
        Ok(DepthFrame {
            width: W,
            height: H,
            depth_mm: (0..W * H).map(|i| pixel(k, i)).collect(),
            camera: K,
            device_time_us: Known::time(k),
            received: Instant::now(),
            frame_number: Known::number(k),
        })
    }
    fn reopen(&mut self) -> Result<(), SourceError> {
        Ok(())
    }
}

fn replay(path: &Path, pace: Pace, looping: bool) -> ReplaySource {
    ReplaySource::open(ReplayConfig {
        path: path.to_path_buf(),
        pace,
        looping,
    })
    .unwrap()
}

fn recorded(dir: &Path, frames: u64) -> std::path::PathBuf {
    let p = dir.join("known.cpdepth");
    let s = record(
        &mut Known {
            next: 0,
            count: frames,
        },
        &p,
        RecordLimit::Frames(frames),
    )
    .unwrap();
    assert_eq!(s.frames, frames);
    assert_eq!(
        s.bytes,
        u64::from(HEADER_LEN) + frames * record_len(W, H) as u64
    );
    p
}

#[test]
fn a_recording_replays_identical_pixels_times_numbers_and_intrinsics() {
    let dir = tempfile::tempdir().unwrap();
    let p = recorded(dir.path(), 6);
    let mut r = replay(&p, Pace::Fast, false);
    assert_eq!(r.format(), (W, H, K));
    for k in 0..6 {
        let f = r.next_frame().unwrap();
        assert_eq!((f.width, f.height, f.camera), (W, H, K));
        assert_eq!(f.device_time_us, Known::time(k));
        assert_eq!(f.frame_number, Known::number(k));
        let want: Vec<u16> = (0..W * H).map(|i| pixel(k, i)).collect();
        assert_eq!(f.depth_mm, want, "frame {k}");
    }
    assert!(matches!(r.next_frame(), Err(SourceError::Ended)));
    assert!(matches!(r.next_frame(), Err(SourceError::Ended)));
    // Re-opening a healthy replay starts it again.
    r.reopen().unwrap();
    assert_eq!(r.next_frame().unwrap().frame_number, Known::number(0));
}

#[test]
fn recording_stops_at_its_limit_or_at_the_end_of_the_source() {
    let dir = tempfile::tempdir().unwrap();
    let p = dir.path().join("short.cpdepth");
    let mut src = Known { next: 0, count: 3 };
    let s = record(&mut src, &p, RecordLimit::Frames(10)).unwrap();
    assert_eq!((s.frames, s.source_ended), (3, true));
    let mut src = Known { next: 0, count: 9 };
    let s = record(&mut src, &p, RecordLimit::Frames(4)).unwrap();
    assert_eq!((s.frames, s.source_ended), (4, false));
    // A source without frames has nothing to record.
    let mut src = Known { next: 0, count: 0 };
    let e = record(&mut src, &p, RecordLimit::Frames(4)).unwrap_err();
    assert!(e.to_string().contains("no frame"), "{e}");
}

#[test]
fn the_writer_refuses_a_frame_of_another_stream() {
    let dir = tempfile::tempdir().unwrap();
    let p = dir.path().join("w.cpdepth");
    let mut w = RecordingWriter::create(
        &p,
        RecordingHeader {
            width: W,
            height: H,
            camera: K,
        },
    )
    .unwrap();
    let mut f = Known { next: 0, count: 1 }.next_frame().unwrap();
    f.width = W + 1;
    let e = w.write_frame(&f).unwrap_err().to_string();
    assert!(e.contains("frame 0") && e.contains("expected 32x24"), "{e}");
    f.width = W;
    f.camera.fx = 1.0;
    let e = w.write_frame(&f).unwrap_err().to_string();
    assert!(e.contains("camera"), "{e}");
}

#[test]
fn sensor_pacing_keeps_the_recorded_spacing() {
    let dir = tempfile::tempdir().unwrap();
    let p = recorded(dir.path(), 8);
    let mut r = replay(&p, Pace::Sensor, false);
    let mut arrivals = Vec::new();
    for _ in 0..8 {
        let f = r.next_frame().unwrap();
        arrivals.push((f.received, f.device_time_us));
    }
    for pair in arrivals.windows(2) {
        let wall = pair[1].0.duration_since(pair[0].0);
        let recorded = Duration::from_micros(pair[1].1 - pair[0].1);
        assert!(
            wall.as_secs_f64() >= 0.8 * recorded.as_secs_f64(),
            "{wall:?} between frames recorded {recorded:?} apart"
        );
    }
    // Fast pacing does not wait for the recorded times (7 intervals of 33 ms = 233 ms).
    let mut r = replay(&p, Pace::Fast, false);
    let t = Instant::now();
    while r.next_frame().is_ok() {}
    let fast = t.elapsed();
    let paced = arrivals[7].0.duration_since(arrivals[0].0);
    assert!(fast < paced, "fast {fast:?}, paced {paced:?}");
}

#[test]
fn looping_continues_times_and_numbers_across_the_seam() {
    let dir = tempfile::tempdir().unwrap();
    let p = recorded(dir.path(), 3);
    let mut r = replay(&p, Pace::Fast, true);
    let frames: Vec<DepthFrame> = (0..8).map(|_| r.next_frame().unwrap()).collect();
    for (j, f) in frames.iter().enumerate() {
        let k = (j % 3) as u64;
        let want: Vec<u16> = (0..W * H).map(|i| pixel(k, i)).collect();
        assert_eq!(f.depth_mm, want, "frame {j}");
    }
    // First pass as recorded; the seam adds one frame (one interval); then the pass repeats.
    let numbers: Vec<u64> = frames.iter().map(|f| f.frame_number).collect();
    assert_eq!(numbers, [100, 101, 103, 104, 105, 107, 108, 109]);
    let times: Vec<u64> = frames.iter().map(|f| f.device_time_us).collect();
    let last_interval = Known::time(2) - Known::time(1);
    assert_eq!(times[3], times[2] + last_interval);
    assert_eq!(times[4] - times[3], Known::time(1) - Known::time(0));
    assert!(times.windows(2).all(|w| w[1] > w[0]), "{times:?}");
}

#[test]
fn a_truncated_recording_gives_its_whole_frames_then_an_error() {
    let dir = tempfile::tempdir().unwrap();
    let p = recorded(dir.path(), 5);
    let bytes = std::fs::read(&p).unwrap();
    let cut = HEADER_LEN as usize + 3 * record_len(W, H) + 100;
    std::fs::write(&p, &bytes[..cut]).unwrap();
    let mut r = replay(&p, Pace::Fast, true);
    for k in 0..3 {
        assert_eq!(r.next_frame().unwrap().frame_number, Known::number(k));
    }
    let e = r.next_frame().unwrap_err();
    assert!(matches!(e, SourceError::Device(_)), "{e:?}");
    let msg = format!("{}", std::error::Error::source(&e).unwrap());
    assert!(
        msg.contains("known.cpdepth")
            && msg.contains("frame 3")
            && msg.contains("truncated")
            && msg.contains(&format!("expected a {}-byte record", record_len(W, H))),
        "{msg}"
    );
    // The replay is over, also for the pipeline's re-open (it would only meet the same cut).
    assert!(matches!(r.next_frame(), Err(SourceError::Ended)));
    r.reopen().unwrap();
    assert!(matches!(r.next_frame(), Err(SourceError::Ended)));
}

#[test]
fn a_corrupted_frame_is_named_by_its_crc() {
    let dir = tempfile::tempdir().unwrap();
    let p = recorded(dir.path(), 4);
    let mut bytes = std::fs::read(&p).unwrap();
    // A pixel of frame 2.
    bytes[HEADER_LEN as usize + 2 * record_len(W, H) + 20 + 77] ^= 0x40;
    std::fs::write(&p, &bytes).unwrap();
    let mut r = replay(&p, Pace::Fast, false);
    r.next_frame().unwrap();
    r.next_frame().unwrap();
    let e = r.next_frame().unwrap_err().to_string();
    assert!(
        e.contains("known.cpdepth") && e.contains("frame 2") && e.contains("CRC"),
        "{e}"
    );
    // A record boundary that is off (a frame's magic overwritten).
    let mut bytes = std::fs::read(&p).unwrap();
    bytes[HEADER_LEN as usize + record_len(W, H)] = b'X';
    std::fs::write(&p, &bytes).unwrap();
    let mut r = replay(&p, Pace::Fast, false);
    r.next_frame().unwrap();
    let e = r.next_frame().unwrap_err().to_string();
    assert!(e.contains("frame 1") && e.contains("record magic"), "{e}");
}

#[test]
fn missing_and_foreign_files_are_named() {
    let dir = tempfile::tempdir().unwrap();
    let open = |p: &Path| {
        ReplaySource::open(ReplayConfig {
            path: p.to_path_buf(),
            pace: Pace::Fast,
            looping: false,
        })
        .unwrap_err()
        .to_string()
    };
    let e = open(&dir.path().join("absent.cpdepth"));
    assert!(
        e.contains("absent.cpdepth") && e.contains("cannot open"),
        "{e}"
    );
    let p = dir.path().join("notes.txt");
    std::fs::write(&p, "not depth").unwrap();
    let e = open(&p);
    assert!(e.contains("notes.txt") && e.contains("magic"), "{e}");
    let p = dir.path().join("empty.cpdepth");
    std::fs::write(&p, "").unwrap();
    assert!(open(&p).contains("magic"));
    // Without the feature an HDF5 file is refused by name; with it, the ITOP reader speaks.
    let p = dir.path().join("x_depth_map.h5");
    std::fs::write(&p, b"\x89HDF\r\n\x1a\n and then nothing").unwrap();
    let e = open(&p);
    assert!(e.contains("x_depth_map.h5"), "{e}");
    if cfg!(not(feature = "itop")) {
        assert!(e.contains("`itop` feature"), "{e}");
    }
}

/// A stand-in pose model: every joint of a person at their centroid, so what the host gets is
/// known from the scene.
struct AtCentroid;

impl PoseModel for AtCentroid {
    fn family(&self) -> ModelFamily {
        ModelFamily::REF
    }
    fn weights_digest(&self) -> u32 {
        0x1234
    }
    fn estimate_people(
        &self,
        _image: &DepthImage,
        people: &[Region],
    ) -> Result<Vec<Estimate>, ModelError> {
        Ok(people
            .iter()
            .map(|p| Estimate {
                joints: [p.centroid; JOINTS],
                visibility: [1.0; JOINTS],
            })
            .collect())
    }
}

#[test]
fn the_pipeline_runs_unchanged_on_a_replay() {
    let dir = tempfile::tempdir().unwrap();
    let p = dir.path().join("ward.cpdepth");
    let mut ward = Ward {
        next: 0,
        empty: 12,
        count: 40,
    };
    record(&mut ward, &p, RecordLimit::Frames(1000)).unwrap();
    let source = replay(&p, Pace::Sensor, false);

    let host = UdpSocket::bind("127.0.0.1:0").unwrap();
    host.set_read_timeout(Some(Duration::from_millis(100)))
        .unwrap();
    let key = UnitKey::from_hex(&"6b".repeat(32)).unwrap();
    let unit = UnitId(9);
    let epoch_file = EpochFile::path_in(dir.path());
    EpochFile::create(&epoch_file).unwrap();
    let mut pc = PipelineConfig::new(unit, key.clone(), host.local_addr().unwrap(), epoch_file);
    pc.learn_frames = 10;
    let worker = std::thread::spawn(move || {
        run(source, &AtCentroid, pc, Arc::new(AtomicBool::new(false))).unwrap()
    });
    let mut keyring: HashMap<UnitId, Peer> = HashMap::new();
    keyring.insert(unit, Peer::new(&key, Direction::Uplink));
    let (mut with_people, mut torsos) = (0, Vec::new());
    let mut buf = [0u8; 2048];
    let started = Instant::now();
    // Until the run is over, then what is still queued on the socket.
    while started.elapsed() < Duration::from_secs(60) {
        let finished = worker.is_finished();
        let Ok((n, _)) = host.recv_from(&mut buf) else {
            if finished {
                break;
            }
            continue;
        };
        let f = open_frame::<Uplink, _>(&mut keyring, &buf[..n]).expect("authentic frame");
        if let Uplink::Skeletons(s) = f.message {
            if !s.people.is_empty() {
                with_people += 1;
                torsos.push(s.people[0].joints.0[8]);
            }
        }
    }
    let report = worker.join().unwrap();
    // The replay ended the run: every recorded frame was captured.
    assert_eq!(report.captured, 40, "{report:?}");
    assert_eq!(report.dropped_by_source, 0, "{report:?}");
    // How many frames the model sees depends on the machine (the queue drops the oldest when
    // inference is behind); every one it saw after learning had the person in it.
    assert!(
        with_people >= 1,
        "no skeleton frame with people; {report:?}"
    );
    assert_eq!(with_people, report.people_sent, "{report:?}");
    assert_eq!(
        report.processed + report.learning + report.dropped_by_queue,
        40,
        "{report:?}"
    );
    // The box's top surface: centroid straight below the camera, 1.4 m away.
    for t in torsos {
        assert!(
            t[0].abs() <= 30 && t[1].abs() <= 30 && (t[2] - 1400).abs() <= 30,
            "torso at {t:?} mm"
        );
    }
}

#[test]
fn edge_record_writes_what_the_replay_reads() {
    let dir = tempfile::tempdir().unwrap();
    let src = recorded(dir.path(), 5);
    let out = dir.path().join("copy.cpdepth");
    let cfg = dir.path().join("unit.toml");
    std::fs::write(
        &cfg,
        format!(
            "unit_id = 3\nkey_file = \"/nonexistent.key\"\nhost = \"127.0.0.1:9\"\n\n\
             [sensor]\nkind = \"replay\"\npath = {:?}\npace = \"fast\"\n\n\
             [model]\npath = \"/nonexistent-model\"\n",
            src.display().to_string()
        ),
    )
    .unwrap();
    let run = |args: &[&str]| {
        std::process::Command::new(env!("CARGO_BIN_EXE_edge"))
            .arg("--config")
            .arg(&cfg)
            .args(args)
            .output()
            .unwrap()
    };
    let o = run(&["record", "--out", out.to_str().unwrap(), "--frames", "3"]);
    assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
    assert!(String::from_utf8_lossy(&o.stdout).contains("recorded 3 frames"));
    let mut a = replay(&src, Pace::Fast, false);
    let mut b = replay(&out, Pace::Fast, false);
    for _ in 0..3 {
        let (x, y) = (a.next_frame().unwrap(), b.next_frame().unwrap());
        assert_eq!(
            (x.depth_mm, x.device_time_us, x.frame_number, x.camera),
            (y.depth_mm, y.device_time_us, y.frame_number, y.camera)
        );
    }
    assert!(matches!(b.next_frame(), Err(SourceError::Ended)));
    // A bad value is named by its key.
    std::fs::write(
        &cfg,
        std::fs::read_to_string(&cfg)
            .unwrap()
            .replace("\"fast\"", "\"slow\""),
    )
    .unwrap();
    let o = run(&["record", "--out", out.to_str().unwrap(), "--frames", "3"]);
    assert!(!o.status.success());
    let e = String::from_utf8_lossy(&o.stderr);
    assert!(e.contains("sensor.pace"), "{e}");
}

#[test]
fn edge_run_streams_skeletons_from_a_replay_and_stops_at_its_end() {
    let dir = tempfile::tempdir().unwrap();
    let rec = dir.path().join("ward.cpdepth");
    let mut ward = Ward {
        next: 0,
        empty: 12,
        count: 40,
    };
    record(&mut ward, &rec, RecordLimit::Frames(1000)).unwrap();
    let host = UdpSocket::bind("127.0.0.1:0").unwrap();
    host.set_read_timeout(Some(Duration::from_millis(100)))
        .unwrap();
    let key_hex = "7c".repeat(32);
    std::fs::write(dir.path().join("unit.key"), &key_hex).unwrap();
    let model = Path::new(env!("CARGO_MANIFEST_DIR")).join("../models/edge-top-q8_0.gguf");
    let cfg = dir.path().join("unit.toml");
    std::fs::write(
        &cfg,
        format!(
            "unit_id = 5\nkey_file = {:?}\nhost = \"{}\"\nstate_dir = {:?}\n\n\
             [sensor]\nkind = \"replay\"\npath = {:?}\n\n\
             [model]\npath = {:?}\n\n[people]\nlearn_frames = 10\n",
            dir.path().join("unit.key").display().to_string(),
            host.local_addr().unwrap(),
            dir.path().display().to_string(),
            rec.display().to_string(),
            model.display().to_string()
        ),
    )
    .unwrap();
    EpochFile::create(&EpochFile::path_in(dir.path())).unwrap();
    let mut child = std::process::Command::new(env!("CARGO_BIN_EXE_edge"))
        .args(["--config", cfg.to_str().unwrap(), "run"])
        // A file, not a pipe: a pipe nobody reads until the end could fill and stall the unit.
        .stderr(std::fs::File::create(dir.path().join("edge.log")).unwrap())
        .spawn()
        .unwrap();
    let key = UnitKey::from_hex(&key_hex).unwrap();
    let mut keyring: HashMap<UnitId, Peer> = HashMap::new();
    keyring.insert(UnitId(5), Peer::new(&key, Direction::Uplink));
    let (mut hellos, mut with_people) = (0, 0);
    let mut buf = [0u8; 2048];
    let started = Instant::now();
    let status = loop {
        let exited = child.try_wait().unwrap();
        match host.recv_from(&mut buf) {
            Ok((n, _)) => {
                match open_frame::<Uplink, _>(&mut keyring, &buf[..n])
                    .expect("authentic frame")
                    .message
                {
                    Uplink::Hello(_) => hellos += 1,
                    Uplink::Skeletons(s) if !s.people.is_empty() => with_people += 1,
                    _ => {}
                }
            }
            Err(_) => {
                if let Some(s) = exited {
                    break s;
                }
            }
        }
        if started.elapsed() > Duration::from_secs(120) {
            let _ = child.kill();
            panic!("edge run did not stop at the end of the replay");
        }
    };
    let err = std::fs::read_to_string(dir.path().join("edge.log")).unwrap_or_default();
    assert!(status.success(), "edge run failed: {err}");
    assert!(hellos >= 1, "no Hello; {err}");
    assert!(with_people >= 1, "no skeletons with people; {err}");
}

#[test]
fn sensor_pacing_survives_device_times_that_jump_or_go_back() {
    let dir = tempfile::tempdir().unwrap();
    let p = dir.path().join("odd.cpdepth");
    let mut w = RecordingWriter::create(
        &p,
        RecordingHeader {
            width: W,
            height: H,
            camera: K,
        },
    )
    .unwrap();
    let times = [10, u64::MAX - 5, 3, 40_000];
    for (k, &t) in times.iter().enumerate() {
        let mut f = Known { next: 0, count: 1 }.next_frame().unwrap();
        f.device_time_us = t;
        f.frame_number = k as u64;
        w.write_frame(&f).unwrap();
    }
    w.finish().unwrap();
    // The jump is waited for at most MAX_GAP (2 s), the step back not at all.
    let mut r = replay(&p, Pace::Sensor, false);
    let got: Vec<u64> = (0..4)
        .map(|_| r.next_frame().unwrap().device_time_us)
        .collect();
    assert_eq!(got, times);
    assert!(matches!(r.next_frame(), Err(SourceError::Ended)));
}

#[test]
fn a_person_already_there_when_the_unit_boots_is_found_at_once_with_the_saved_background() {
    use edge::people::background::{Background, BackgroundLearner};
    use edge::people::FinderConfig;
    use edge::skeletons::{FrameConfig, FrameProcessor, Processed};
    // The empty room, learned at an earlier start and saved.
    let dir = tempfile::tempdir().unwrap();
    let saved = dir.path().join("background.bin");
    let mut empty = Ward {
        next: 0,
        empty: 100,
        count: 100,
    };
    let mut learner = BackgroundLearner::new(320, 240);
    for _ in 0..10 {
        let f = empty.next_frame().unwrap();
        let m: Vec<f32> = f.depth_mm.iter().map(|&d| f32::from(d) / 1000.0).collect();
        learner.add(&m, 320, 240).unwrap();
    }
    learner.finish().unwrap().save(&saved).unwrap();
    // This start: someone lies under the unit from the first frame on.
    let mut occupied = Ward {
        next: 0,
        empty: 0,
        count: 5,
    };
    let start = |background: Option<Background>| {
        FrameProcessor::new(FrameConfig {
            finder: FinderConfig::ceiling(),
            background,
            learn_frames: 3,
            max_people: 16,
            adapt: None,
        })
    };
    let mut with_saved = start(Some(Background::load(&saved).unwrap()));
    let first = occupied.next_frame().unwrap();
    match with_saved.process(&AtCentroid, &first, 0) {
        Processed::People { people, .. } => assert_eq!(people.len(), 1, "{people:?}"),
        other => panic!("not found at once: {other:?}"),
    }
    // Without it, the person is learned into the background and stays unseen while still:
    // why the unit saves its background (README, "Installing a unit").
    let mut without = start(None);
    let mut occupied = Ward {
        next: 0,
        empty: 0,
        count: 8,
    };
    let mut found = 0;
    for n in 0..8 {
        let f = occupied.next_frame().unwrap();
        if let Processed::People { people, .. } = without.process(&AtCentroid, &f, n) {
            found += people.len();
        }
    }
    assert_eq!(found, 0);
}

/// A 320 x 240 frame of a floor 2.9 m below the camera with boxes on it: `(u0..u1, v0..v1,
/// depth from the camera in mm)`.
fn scene(n: u64, boxes: &[(std::ops::Range<usize>, std::ops::Range<usize>, u16)]) -> DepthFrame {
    let depth_mm = (0..320 * 240)
        .map(|i| {
            let (u, v) = (i % 320, i / 320);
            boxes
                .iter()
                .find(|(us, vs, _)| us.contains(&u) && vs.contains(&v))
                .map_or(2900, |b| b.2)
        })
        .collect();
    DepthFrame {
        width: 320,
        height: 240,
        depth_mm,
        camera: common::WARD_K,
        device_time_us: n * 100_000,
        received: Instant::now(),
        frame_number: n,
    }
}

#[test]
fn the_background_adapts_to_moved_furniture_but_never_to_a_person_lying_still() {
    use edge::people::background::AdaptConfig;
    use edge::people::FinderConfig;
    use edge::skeletons::{FrameConfig, FrameProcessor, Processed};
    // A cabinet (0.9 m tall) stands where a patient will later lie on the floor; another
    // patient lies still in bed (0.55 m above the floor) from just after the unit learned the
    // room, for the whole test.
    let cabinet = (60..110, 40..200, 2000);
    let patient = (200..250, 60..180, 2350);
    let fallen = (60..110, 40..200, 2650);
    let start = |adapt| {
        FrameProcessor::new(FrameConfig {
            finder: FinderConfig::ceiling(),
            background: None,
            learn_frames: 3,
            max_people: 16,
            adapt,
        })
    };
    let adapt = AdaptConfig {
        after_us: 10_000_000,
        ..AdaptConfig::default()
    };
    for adapting in [true, false] {
        let mut p = start(adapting.then_some(adapt));
        let mut t = 0u64;
        let mut step = |p: &mut FrameProcessor, boxes: &[_]| {
            let r = p.process(&AtCentroid, &scene(t, boxes), t * 100_000);
            t += 1;
            match r {
                Processed::People { people, .. } => people.len(),
                Processed::Learning => usize::MAX,
                Processed::Skipped => panic!("skipped"),
            }
        };
        for _ in 0..3 {
            assert_eq!(step(&mut p, std::slice::from_ref(&cabinet)), usize::MAX);
        }
        // The cabinet is carried out; the floor shows where it stood, for 20 s.
        for k in 0..200 {
            let n = step(&mut p, std::slice::from_ref(&patient));
            assert_eq!(
                n, 1,
                "frame {k}: the patient in bed is found, never absorbed"
            );
        }
        // Someone falls there and lies still: found only if the room was relearned there.
        let mut found = 0;
        for _ in 0..50 {
            found += step(&mut p, &[patient.clone(), fallen.clone()]);
        }
        if adapting {
            assert_eq!(found, 100, "both people in every frame");
        } else {
            assert_eq!(
                found, 50,
                "without adaptation the fallen person is hidden by the cabinet's old depth"
            );
        }
        // An hour more of both lying still (a frame every 10 s): neither fades.
        for k in 0..360 {
            let n = p.process(
                &AtCentroid,
                &scene(t, &[patient.clone(), fallen.clone()]),
                t * 100_000 + k * 10_000_000,
            );
            match n {
                Processed::People { people, .. } => {
                    assert_eq!(people.len(), if adapting { 2 } else { 1 }, "{k}")
                }
                other => panic!("{other:?}"),
            }
        }
    }
}
