//! The unit's OpenNI2 source (`edge::source::openni2`, feature `openni2`) against the loopback
//! Xtion: libOpenNI2 loads PrimeSense's `libPS1080.so`, which talks to the simulator through
//! this crate's libusb/libudev shim (`docs/vendor-driver.md`), and the frames that come out of
//! the unit's `DepthSource` are checked against the depth the simulator rendered. Then the
//! same source records an OpenNI2 `.oni` file while streaming, and plays it back: the
//! playback gives the recorded frames, pixel for pixel, and then `Ended`.
//!
//! The shim has to be in `LD_PRELOAD` when the process starts, so each test runs this test
//! binary again as a child (`openni2_child`, which does nothing unless `EDGE_OPENNI2_CHILD`
//! names a scenario) with the shim preloaded. The child writes what the source delivered as
//! the unit's own recordings (`edge::source::recording`), which this process reads back.
//!
//! Needs `libopenni2-0`, `libopenni2-dev` (`.ci/apt-packages`).

mod common;

#[path = "../src/shared.rs"]
#[allow(dead_code)]
mod shared;

use std::path::{Path, PathBuf};
use std::process::Command;
use std::time::Duration;

use edge::image::Camera;
use edge::ps1080::{DepthConstants, ShiftTable};
use edge::source::openni2::{OpenNi2Config, OpenNi2Source};
use edge::source::recording::{RecordingHeader, RecordingReader, RecordingWriter, StoredFrame};
use edge::source::{DepthFrame, DepthSource, SourceError};
use tools::xtion_sim::SimConfig;

use common::{profile_dir, shim_path, PS1080_DRIVER};

const ENV_CHILD: &str = "EDGE_OPENNI2_CHILD";
const ENV_DIR: &str = "EDGE_OPENNI2_DIR";
const FPS: u16 = 30;
const LIVE_FRAMES: usize = 20;
const ONI_FRAMES: usize = 12;

fn config(uri: Option<String>) -> OpenNi2Config {
    OpenNi2Config {
        uri,
        width: 320,
        height: 240,
        fps: FPS.into(),
        frame_timeout: Duration::from_secs(3),
    }
}

/// Runs scenario `name` in a child with the shim preloaded; its files go to the returned
/// folder (`target/<profile>/vendor-shim/openni2-<name>/`, kept for inspection).
fn run_child(name: &str, env: &[(&str, &str)]) -> PathBuf {
    assert!(
        Path::new(PS1080_DRIVER).exists(),
        "{PS1080_DRIVER} is missing: install libopenni2-0 (.ci/apt-packages)"
    );
    let dir = profile_dir()
        .join("vendor-shim")
        .join(format!("openni2-{name}"));
    let _ = std::fs::remove_dir_all(&dir);
    std::fs::create_dir_all(&dir).expect("run dir");
    let mut cmd = Command::new(std::env::current_exe().expect("test binary"));
    cmd.args([
        "openni2_child",
        "--exact",
        "--nocapture",
        "--test-threads=1",
    ])
    .env("LD_PRELOAD", shim_path())
    .env(ENV_CHILD, name)
    .env(ENV_DIR, &dir)
    .env(shared::ENV_LOG, dir.join("shim.log"))
    .env_remove(shared::ENV_FAULTS)
    .env_remove(shared::ENV_REALTIME)
    .env_remove(shared::ENV_PACKET);
    for (k, v) in env {
        cmd.env(k, v);
    }
    let out = cmd.output().expect("the child runs");
    let stdout = String::from_utf8_lossy(&out.stdout);
    let stderr = String::from_utf8_lossy(&out.stderr);
    std::fs::write(dir.join("child.txt"), format!("{stdout}\n{stderr}")).expect("keep output");
    assert!(
        out.status.success(),
        "the child ({name}) failed: {:?}\nstdout:\n{stdout}\nstderr:\n{stderr}",
        out.status
    );
    dir
}

/// The child's side: what the scenario does inside the process that has the shim.
#[test]
fn openni2_child() {
    let Ok(name) = std::env::var(ENV_CHILD) else {
        return; // Run as a normal test: nothing to do; the tests below start the children.
    };
    let dir = PathBuf::from(std::env::var(ENV_DIR).expect("child dir"));
    match name.as_str() {
        "stream" => child_stream(&dir),
        "disconnect" => child_disconnect(&dir),
        other => panic!("unknown scenario {other}"),
    }
}

/// Next frame, waiting out a few timeouts (the vendor driver's start-up takes ~5 s).
fn next(src: &mut OpenNi2Source) -> Result<DepthFrame, SourceError> {
    for _ in 0..5 {
        match src.next_frame() {
            Err(SourceError::Timeout { .. }) => continue,
            r => return r,
        }
    }
    src.next_frame()
}

fn write_all(path: &Path, frames: &[DepthFrame]) {
    let f = frames.first().expect("frames to write");
    let mut w = RecordingWriter::create(
        path,
        RecordingHeader {
            width: f.width,
            height: f.height,
            camera: f.camera,
        },
    )
    .expect("create");
    for f in frames {
        w.write_frame(f).expect("write");
    }
    w.finish().expect("finish");
}

fn child_stream(dir: &Path) {
    let mut src = OpenNi2Source::open(config(None)).expect("the OpenNI2 source opens");
    let live: Vec<DepthFrame> = (0..LIVE_FRAMES)
        .map(|_| next(&mut src).expect("a live frame"))
        .collect();
    write_all(&dir.join("live.cpdepth"), &live);
    let oni = dir.join("capture.oni");
    let recorded = src.record_oni(&oni, ONI_FRAMES).expect("record .oni");
    write_all(&dir.join("oni-live.cpdepth"), &recorded);
    drop(src);
    let mut play =
        OpenNi2Source::open(config(Some(oni.display().to_string()))).expect("the .oni file opens");
    let mut played = Vec::new();
    loop {
        match next(&mut play) {
            Ok(f) => played.push(f),
            Err(SourceError::Ended) => break,
            Err(e) => panic!("playback after {} frames: {e}", played.len()),
        }
        assert!(played.len() <= 10 * ONI_FRAMES, "playback does not end");
    }
    write_all(&dir.join("oni-replay.cpdepth"), &played);
    let numbers = |f: &[DepthFrame]| f.iter().map(|f| f.frame_number).collect::<Vec<_>>();
    println!(
        "ended after {} frames: played {:?}, recorded {:?}",
        played.len(),
        numbers(&played),
        numbers(&recorded)
    );
}

fn child_disconnect(dir: &Path) {
    let mut src = OpenNi2Source::open(config(None)).expect("the OpenNI2 source opens");
    let mut frames = 0;
    let mut timeouts = 0;
    let outcome = loop {
        match src.next_frame() {
            Ok(_) => frames += 1,
            // Start-up (the vendor driver waits ~5 s), and possibly the gap before OpenNI2
            // hears of the unplug.
            Err(SourceError::Timeout { .. }) if timeouts < 5 => timeouts += 1,
            Err(e) => break format!("{e:?}"),
        }
        if frames > 300 {
            break "no disconnect".to_string();
        }
    };
    // The device stays unplugged: re-opening says so instead of hanging.
    let reopened = match src.reopen() {
        Ok(()) => "reopened".to_string(),
        Err(e) => format!("{e:?}"),
    };
    std::fs::write(
        dir.join("outcome.txt"),
        format!("{frames}\n{outcome}\n{reopened}\n"),
    )
    .expect("outcome");
}

fn read_all(path: &Path) -> (RecordingHeader, Vec<StoredFrame>) {
    let mut r = RecordingReader::open(path).expect("the child's recording");
    let mut out = Vec::new();
    while let Some(f) = r.read_frame().expect("a whole frame") {
        out.push(f);
    }
    (r.header(), out)
}

/// (pixels with a reading in the sensor's range, of those within one quantisation step of the
/// scene, no-reading pixels that differ from the scene's).
fn compare_with_scene(depth_mm: &[u16], index: u64, t: &ShiftTable) -> (usize, usize, usize) {
    let want = shared::ramp(index, 320, 240);
    let (lo, hi) = t.valid_codes().expect("a valid table");
    let (a, b) = (f64::from(t.mm(hi)), f64::from(t.mm(lo)));
    let (near, far) = (a.min(b), a.max(b));
    let (mut valid, mut close, mut holes) = (0, 0, 0);
    for (&z, &mm) in want.iter().zip(depth_mm) {
        let z_mm = f64::from(z) * 1000.0;
        if z <= 0.0 || z_mm < near || z_mm > far {
            holes += usize::from(mm != 0);
            continue;
        }
        valid += 1;
        if mm == 0 {
            holes += 1;
        } else if (f64::from(mm) - z_mm).abs() <= t.step_at_mm(z_mm) + 1.0 {
            close += 1;
        }
    }
    (valid, close, holes)
}

#[test]
fn the_unit_streams_the_simulated_xtion_through_openni2_and_replays_an_oni_recording() {
    let dir = run_child("stream", &[]);
    let cfg = SimConfig::default();
    let k = DepthConstants::from_device(&cfg.fixed, cfg.const_shift);
    let table = ShiftTable::new(k);

    // Live frames: the simulator's rendered depth, at the project's focal length.
    let (h, live) = read_all(&dir.join("live.cpdepth"));
    assert_eq!(live.len(), LIVE_FRAMES);
    assert_eq!((h.width, h.height), (320, 240));
    let fx = k.focal_length_px(320);
    let Camera {
        fx: gx,
        fy: gy,
        cx,
        cy,
    } = h.camera;
    let (gx, gy) = (f64::from(gx), f64::from(gy));
    assert!(
        (gx - fx).abs() < 0.05 && (gy - fx).abs() < 0.05,
        "fx {gx}, fy {gy}; the project's {fx}"
    );
    assert_eq!((cx, cy), (160.0, 120.0));
    // OpenNI2 counts time from its first frame, so the first frame's scene index is found by
    // content; the others follow from the device time since it (30 fps).
    let base = (0..64u64)
        .max_by_key(|&i| compare_with_scene(&live[0].depth_mm, i, &table).1)
        .expect("candidates");
    let period = 1e6 / f64::from(FPS);
    for f in &live {
        let frames = (f.device_time_us - live[0].device_time_us) as f64 / period;
        assert!(
            (frames - frames.round()).abs() < 0.01,
            "device time {} is not on the 30 fps grid",
            f.device_time_us
        );
        let index = base + frames.round() as u64;
        let (valid, close, holes) = compare_with_scene(&f.depth_mm, index, &table);
        assert_eq!(
            holes, 0,
            "frame {index}: no-reading pixels differ from the scene"
        );
        assert!(
            close as f64 >= 0.99 * valid as f64,
            "frame {index}: only {close} of {valid} pixels within one step of the scene"
        );
    }
    assert!(
        live.windows(2)
            .all(|w| w[1].frame_number > w[0].frame_number
                && w[1].device_time_us > w[0].device_time_us),
        "frame numbers and times grow"
    );

    // The .oni recording plays back the frames read while it was recorded, then ends.
    let (_, recorded) = read_all(&dir.join("oni-live.cpdepth"));
    let (hp, played) = read_all(&dir.join("oni-replay.cpdepth"));
    assert_eq!(recorded.len(), ONI_FRAMES);
    assert_eq!(hp.camera, h.camera, "the .oni keeps the fields of view");
    assert!(
        !played.is_empty() && played.len() <= recorded.len(),
        "{} frames played of {} recorded",
        played.len(),
        recorded.len()
    );
    // Playback may start one frame in (the recorder attaches while the stream runs): match
    // the played frames to the recorded ones by content, in order.
    let first = recorded
        .iter()
        .position(|r| r.depth_mm == played[0].depth_mm)
        .expect("the first played frame is one of the recorded ones");
    for (p, r) in played.iter().zip(&recorded[first..]) {
        assert_eq!(
            p.depth_mm, r.depth_mm,
            "played frame differs from the recorded one"
        );
    }
    assert!(
        first + played.len() >= recorded.len() - 1,
        "played {} frames from {first} of {}",
        played.len(),
        recorded.len()
    );
}

#[test]
fn an_unplugged_xtion_surfaces_as_disconnected_through_openni2() {
    let after = 40;
    let dir = run_child(
        "disconnect",
        &[(shared::ENV_FAULTS, &format!("disconnect={after}"))],
    );
    let text = std::fs::read_to_string(dir.join("outcome.txt")).expect("outcome");
    let lines: Vec<&str> = text.lines().collect();
    let frames: u64 = lines[0].parse().expect("a frame count");
    // OpenNI2 drops none of the simulator's frames here, but may hold back the last few.
    assert!(
        frames > 0 && frames <= after,
        "{frames} frames before the unplug after {after}"
    );
    assert_eq!(lines[1], "Disconnected", "{text}");
    assert_eq!(
        lines[2], "Disconnected",
        "re-open of an absent device: {text}"
    );
}
