//! PrimeSense's own PS1080 driver (Debian's `libPS1080.so`, through OpenNI2) against the
//! project's loopback Xtion, through the libusb/libudev shim, and the project's driver against
//! the same simulator: the vendor driver is the independent reading of the protocol that the
//! project's driver and simulator (written from the same notes) cannot give each other.
//!
//! Each test runs `client/oni_client.cpp` (compiled here with `c++`) with the shim in
//! `LD_PRELOAD`, and compares what OpenNI2 reports and streams with the simulator's claims and
//! with [`edge::ps1080::Xtion`] fed by an identical simulator in this process through
//! [`edge::ps1080::UsbTransport`]. The shim's log of every call and control request is kept
//! next to the frames (`target/vendor-shim/<test>/`) for the findings in `docs/vendor-driver.md`.
//!
//! Needs `libopenni2-0`, `libopenni2-dev` and `g++` (`.ci/apt-packages`).

mod common;

#[path = "../src/shared.rs"]
#[allow(dead_code)]
mod shared;

// The descriptors are checked here because the shim library has no unit-test harness.
#[path = "../src/device.rs"]
#[allow(dead_code)]
mod device;

use std::collections::{BTreeMap, BTreeSet, HashMap};
use std::path::{Path, PathBuf};
use std::process::Command;
use std::sync::OnceLock;
use std::time::{Duration, Instant};

use edge::ps1080::{DepthConstants, Resolution, ShiftTable, Xtion, XtionConfig};
use edge::source::DepthSource;
use tools::xtion_sim::{SimConfig, XtionSim};

use common::{profile_dir, shim_path, PS1080_DRIVER};

/// Compiles the OpenNI2 client once per test binary.
fn client() -> PathBuf {
    static CLIENT: OnceLock<PathBuf> = OnceLock::new();
    CLIENT
        .get_or_init(|| {
            assert!(
                Path::new(PS1080_DRIVER).exists(),
                "{PS1080_DRIVER} is missing: install libopenni2-0 (.ci/apt-packages)"
            );
            let dir = profile_dir().join("vendor-shim");
            std::fs::create_dir_all(&dir).expect("client dir");
            let out = dir.join("oni_client");
            let src = Path::new(env!("CARGO_MANIFEST_DIR")).join("client/oni_client.cpp");
            let status = Command::new("c++")
                .args(["-O1", "-Wall", "-I/usr/include/openni2"])
                .arg(&src)
                .args(["-lOpenNI2", "-o"])
                .arg(&out)
                .status()
                .expect("c++ runs (install g++ and libopenni2-dev)");
            assert!(status.success(), "compiling {} failed", src.display());
            out
        })
        .clone()
}

/// One frame as OpenNI2 delivered it.
#[derive(Debug, Clone)]
struct OniFrame {
    width: usize,
    height: usize,
    timestamp_us: u64,
    depth_mm: Vec<u16>,
}

/// What one client run produced.
struct VendorRun {
    facts: BTreeMap<String, String>,
    frames: Vec<OniFrame>,
    log: String,
    stderr: String,
}

impl VendorRun {
    fn fact(&self, key: &str) -> &str {
        self.facts
            .get(key)
            .map(String::as_str)
            .unwrap_or_else(|| panic!("the client printed no {key}: {:?}", self.facts))
    }

    fn number(&self, key: &str) -> f64 {
        self.fact(key)
            .parse()
            .unwrap_or_else(|_| panic!("{key} = {} is not a number", self.fact(key)))
    }

    /// Control requests (opcode, payload hex) the shim saw and the error word of each reply.
    fn nacked_requests(&self) -> Vec<String> {
        let mut pending: Option<String> = None;
        let mut out = Vec::new();
        for line in self.log.lines() {
            if line.starts_with("ctrl-out") {
                pending = line
                    .split_whitespace()
                    .find(|w| w.starts_with("op="))
                    .map(|op| format!("{op} {}", field(line, "payload=")));
            } else if line.starts_with("ctrl-in") {
                let err = field(line, "error=");
                if !err.is_empty() && err != "0" {
                    out.push(format!(
                        "{} -> NACK {err}",
                        pending.clone().unwrap_or_default()
                    ));
                }
            }
        }
        out
    }
}

fn field<'a>(line: &'a str, key: &str) -> &'a str {
    line.split_whitespace()
        .find_map(|w| w.strip_prefix(key))
        .unwrap_or("")
}

/// Runs the client: `frames` depth frames at `res` and `fps`, the simulator configured by
/// `env` (on top of the shim's defaults), everything kept under `target/.../vendor-shim/name`.
fn run_vendor(
    name: &str,
    res: Resolution,
    fps: u16,
    frames: usize,
    env: &[(&str, &str)],
) -> VendorRun {
    let dir = profile_dir().join("vendor-shim").join(name);
    std::fs::create_dir_all(&dir).expect("run dir");
    let (bin, log) = (dir.join("frames.bin"), dir.join("shim.log"));
    // The log is appended to by the shim; start each run afresh.
    let _ = std::fs::remove_file(&log);
    let (w, h) = res.size();
    let mut cmd = Command::new(client());
    cmd.args([
        w.to_string(),
        h.to_string(),
        fps.to_string(),
        frames.to_string(),
    ])
    .arg(&bin)
    .env("LD_PRELOAD", shim_path())
    .env(shared::ENV_LOG, &log)
    .env_remove(shared::ENV_FAULTS)
    .env_remove(shared::ENV_REALTIME)
    .env_remove(shared::ENV_PACKET);
    for (k, v) in env {
        cmd.env(k, v);
    }
    let started = Instant::now();
    let out = cmd.output().expect("the client runs");
    let stdout = String::from_utf8_lossy(&out.stdout).into_owned();
    let stderr = String::from_utf8_lossy(&out.stderr).into_owned();
    let log = std::fs::read_to_string(&log).unwrap_or_default();
    std::fs::write(dir.join("stdout.txt"), &stdout).expect("keep stdout");
    assert!(
        out.status.success(),
        "the OpenNI2 client failed ({:?}, {:.1} s)\nstdout:\n{stdout}\nstderr:\n{stderr}\nshim log tail:\n{}",
        out.status,
        started.elapsed().as_secs_f64(),
        tail(&log, 40)
    );
    let facts = stdout
        .lines()
        .filter_map(|l| l.split_once('='))
        .map(|(k, v)| (k.to_string(), v.to_string()))
        .collect();
    VendorRun {
        facts,
        frames: read_frames(&std::fs::read(&bin).expect("frames file")),
        log,
        stderr,
    }
}

fn tail(s: &str, n: usize) -> String {
    let lines: Vec<&str> = s.lines().collect();
    lines[lines.len().saturating_sub(n)..].join("\n")
}

fn read_frames(mut b: &[u8]) -> Vec<OniFrame> {
    let mut out = Vec::new();
    while b.len() >= 24 {
        let u32_at = |b: &[u8], i: usize| u32::from_le_bytes(b[i..i + 4].try_into().expect("4"));
        let (w, h) = (u32_at(b, 0) as usize, u32_at(b, 4) as usize);
        let ts = u64::from_le_bytes(b[8..16].try_into().expect("8"));
        let bytes = u32_at(b, 20) as usize;
        let data = &b[24..24 + bytes];
        out.push(OniFrame {
            width: w,
            height: h,
            timestamp_us: ts,
            depth_mm: data
                .chunks_exact(2)
                .map(|c| u16::from_le_bytes([c[0], c[1]]))
                .collect(),
        });
        b = &b[24 + bytes..];
    }
    out
}

/// The simulator the shim builds from `env`, built here the same way.
fn sim_config(env: &[(&str, &str)]) -> SimConfig {
    let map: HashMap<&str, &str> = env.iter().copied().collect();
    shared::sim_config(|k| map.get(k).map(|v| v.to_string()))
}

/// The device's own shift table at `fps` (pixel-size factor 2 at 60 fps).
fn table(cfg: &SimConfig, fps: u16) -> ShiftTable {
    let psf = if fps == 60 { 2 } else { 1 };
    ShiftTable::new(
        DepthConstants::from_device(&cfg.fixed, cfg.const_shift).with_pixel_size_factor(psf),
    )
}

/// The frame index the simulator rendered, from the project driver's device time (the device
/// clock, which reads `first_tick` at the end of frame 0).
fn index_of(cfg: &SimConfig, device_time_us: u64, fps: u16) -> u64 {
    let t0 = f64::from(cfg.first_tick) / f64::from(cfg.ticks_per_us);
    ((device_time_us as f64 - t0) * f64::from(fps) / 1e6).round() as u64
}

/// The frame indices of the vendor's frames. OpenNI2 counts time from the first frame it
/// delivers (its "global reference" timestamp), so the first frame's index is found by its
/// content (the scene moves with the index) and the others follow from the time since it.
fn vendor_indices(run: &VendorRun, cfg: &SimConfig, fps: u16) -> Vec<u64> {
    let first = run.frames.first().expect("frames");
    let t = table(cfg, fps);
    let base = (0..64u64)
        .max_by_key(|&i| compare_with_scene(&first.depth_mm, i, first.width, first.height, &t).1)
        .expect("candidates");
    run.frames
        .iter()
        .map(|f| {
            let dt = f.timestamp_us.saturating_sub(first.timestamp_us) as f64;
            base + (dt * f64::from(fps) / 1e6).round() as u64
        })
        .collect()
}

/// Frames of the project's driver, keyed by index, up to `last` (inclusive), from a simulator
/// configured as the shim's: (device time in µs, depth in mm).
fn project_frames(
    env: &[(&str, &str)],
    res: Resolution,
    fps: u16,
    last: u64,
) -> BTreeMap<u64, (u64, Vec<u16>)> {
    // Not paced by the wall clock: a real-time simulator skips the frames it cannot render in
    // time, so on a loaded machine the project's side lacked frames the vendor's had. Frame
    // times come from the frame index either way, so every frame matches its vendor twin.
    let cfg = SimConfig {
        realtime: false,
        ..sim_config(env)
    };
    let sim = XtionSim::new(cfg.clone(), shared::ramp);
    let xcfg = XtionConfig {
        resolution: res,
        fps,
        queue_len: 64,
        frame_timeout: Duration::from_secs(3),
        ..XtionConfig::fast()
    };
    let mut x =
        Xtion::open(sim.connector(), xcfg).expect("the project's driver opens the simulator");
    let mut out = BTreeMap::new();
    let deadline = Instant::now() + Duration::from_secs(60);
    while Instant::now() < deadline {
        let f = x.next_frame().expect("a frame from the project's driver");
        let i = index_of(&cfg, f.device_time_us, fps);
        out.insert(i, (f.device_time_us, f.depth_mm));
        if i >= last {
            break;
        }
    }
    x.close();
    out
}

/// Per-frame agreement of a decoded frame with the scene: (pixels the scene has a reading for
/// within the sensor's range, of those within one quantisation step, no-reading mismatches).
fn compare_with_scene(
    depth_mm: &[u16],
    index: u64,
    w: usize,
    h: usize,
    t: &ShiftTable,
) -> (usize, usize, usize) {
    let want = shared::ramp(index, w, h);
    let (lo, hi) = t.valid_codes().expect("a valid table");
    // The table runs from far (low shift) to near (high shift).
    let (near, far) = (f64::from(t.mm(hi)), f64::from(t.mm(lo)));
    let (mut valid, mut close, mut hole_mismatch) = (0, 0, 0);
    for (&z, &mm) in want.iter().zip(depth_mm) {
        let z_mm = f64::from(z) * 1000.0;
        if z <= 0.0 || z_mm < near.min(far) || z_mm > near.max(far) {
            hole_mismatch += usize::from(mm != 0);
            continue;
        }
        valid += 1;
        if mm == 0 {
            hole_mismatch += 1;
        } else if (f64::from(mm) - z_mm).abs() <= t.step_at_mm(z_mm) + 1.0 {
            close += 1;
        }
    }
    (valid, close, hole_mismatch)
}

/// The streaming check at one resolution: vendor frames equal the scene, the project's driver
/// decodes the same frames within 1 mm, and both stamp them alike.
fn streams_like_the_simulator(name: &str, res: Resolution, fps: u16) {
    let env: &[(&str, &str)] = &[];
    let n = 32;
    let run = run_vendor(name, res, fps, n, env);
    let (w, h) = res.size();
    assert!(run.frames.len() >= 30, "{} frames", run.frames.len());
    let cfg = sim_config(env);
    let t = table(&cfg, fps);
    let indices = vendor_indices(&run, &cfg, fps);
    for (f, &i) in run.frames.iter().zip(&indices) {
        assert_eq!((f.width, f.height, f.depth_mm.len()), (w, h, w * h));
        let (valid, close, holes) = compare_with_scene(&f.depth_mm, i, w, h, &t);
        assert_eq!(
            holes, 0,
            "frame {i}: no-reading pixels differ from the scene"
        );
        assert!(
            close as f64 >= 0.99 * valid as f64,
            "frame {i}: only {close} of {valid} pixels within one step of the scene"
        );
    }
    let last = *indices.iter().max().expect("frames");
    let ours = project_frames(env, res, fps, last);
    // The vendor's simulator runs in real time and skips a frame it cannot render in time (as
    // a real sensor loses what is not read); the project's side has every frame up to the
    // vendor's last, so each vendor frame has its twin.
    let common: Vec<(&OniFrame, u64)> = run
        .frames
        .iter()
        .zip(&indices)
        .filter(|(_, i)| ours.contains_key(i))
        .map(|(f, &i)| (f, i))
        .collect();
    assert_eq!(
        common.len(),
        run.frames.len(),
        "the project's driver has only {} of the vendor's {} frames (indices {indices:?}, ours {:?})",
        common.len(),
        run.frames.len(),
        ours.keys().collect::<Vec<_>>()
    );
    let (first, base) = common[0];
    let t_base = ours[&base].0;
    for &(f, i) in &common {
        let (ts, depth) = &ours[&i];
        let worst = f
            .depth_mm
            .iter()
            .zip(depth)
            .map(|(&a, &b)| (i32::from(a) - i32::from(b)).unsigned_abs())
            .max()
            .unwrap_or(0);
        assert!(
            worst <= 1,
            "frame {i}: the drivers differ by up to {worst} mm"
        );
        // Both count device ticks converted with the device's clock rate; the vendor's count
        // starts at its first frame, so compare times since the first frame both have.
        let (vendor_dt, project_dt) = (f.timestamp_us - first.timestamp_us, ts - t_base);
        assert!(
            vendor_dt.abs_diff(project_dt) <= 1,
            "frame {i}: {vendor_dt} µs (vendor) and {project_dt} µs (project) after frame {base}"
        );
    }
}

#[test]
fn vendor_driver_lists_opens_and_reports_the_simulated_device() {
    let run = run_vendor("info", Resolution::Qvga, 30, 2, &[]);
    let cfg = SimConfig::default();
    assert_eq!(run.fact("devices"), "1");
    let dev = run.fact("device.0");
    assert!(dev.starts_with("1d27/0601@1/5|"), "{dev}");
    assert!(dev.ends_with("|1d27:0601"), "{dev}");
    let v = cfg.firmware;
    assert_eq!(
        run.fact("firmware"),
        format!("{}.{}.{}", v.major, v.minor, v.build)
    );
    assert_eq!(run.fact("serial"), cfg.serial);
    // The depth constants the simulator claims, as the vendor driver read them.
    let fixed = &cfg.fixed;
    assert_eq!(
        run.number("zpd"),
        f64::from(fixed.reference_distance()).trunc()
    );
    assert!((run.number("zpps") - f64::from(fixed.reference_pixel_size())).abs() < 1e-6);
    assert!((run.number("lddis") - f64::from(fixed.dcmos_emitter_distance())).abs() < 1e-6);
    assert_eq!(run.number("const_shift"), f64::from(cfg.const_shift));
    // The field of view follows from the same constants (SXGA reference pixels), and agrees
    // with the project's focal length at QVGA.
    let zpd = f64::from(fixed.reference_distance()).trunc();
    let zpps = f64::from(fixed.reference_pixel_size());
    let hfov = 2.0 * (zpps * 1280.0 / 2.0 / zpd).atan();
    let vfov = 2.0 * (zpps * 1024.0 / 2.0 / zpd).atan();
    assert!(
        (run.number("hfov") - hfov).abs() < 1e-4,
        "hfov {}",
        run.number("hfov")
    );
    assert!(
        (run.number("vfov") - vfov).abs() < 1e-4
            || (run.number("vfov") - 2.0 * (zpps * 480.0 / zpd).atan()).abs() < 1e-4,
        "vfov {}",
        run.number("vfov")
    );
    let k = DepthConstants::from_device(fixed, cfg.const_shift);
    let fx = k.focal_length_px(320);
    assert!((2.0 * (160.0 / fx).atan() - run.number("hfov")).abs() < 1e-4);
    // Everything the driver asked at start-up was answered.
    assert!(
        run.nacked_requests().is_empty(),
        "NACKed: {:?}",
        run.nacked_requests()
    );
    let _ = &run.stderr;
}

#[test]
fn vendor_driver_streams_qvga_like_the_simulator_and_the_project_driver() {
    streams_like_the_simulator("qvga", Resolution::Qvga, 30);
}

#[test]
fn vendor_driver_streams_vga_like_the_simulator_and_the_project_driver() {
    streams_like_the_simulator("vga", Resolution::Vga, 30);
}

#[test]
fn vendor_and_project_drivers_drop_the_same_frames_under_faults() {
    let env: &[(&str, &str)] = &[(shared::ENV_FAULTS, "seed=11,lost=0.004,corrupt=0.004")];
    let fps = 30;
    let run = run_vendor("faults", Resolution::Qvga, fps, 40, env);
    let got: BTreeSet<u64> = vendor_indices(&run, &sim_config(env), fps)
        .into_iter()
        .collect();
    let (first, last) = (*got.first().expect("frames"), *got.last().expect("frames"));
    let ours: BTreeSet<u64> = project_frames(env, Resolution::Qvga, fps, last)
        .into_keys()
        .filter(|i| (first..=last).contains(i))
        .collect();
    let missing: Vec<u64> = (first..=last).filter(|i| !got.contains(i)).collect();
    assert!(
        !missing.is_empty(),
        "the faults dropped no frame; raise the rates"
    );
    assert_eq!(got, ours, "vendor dropped {missing:?}");
}

#[test]
fn vendor_shim_descriptors_are_those_of_an_xtion_pro() {
    use device::{config_descriptor_bytes, device_descriptor_bytes, string_descriptor_bytes};
    let d = device_descriptor_bytes();
    assert_eq!(u16::from_le_bytes([d[8], d[9]]), 0x1d27);
    assert_eq!(u16::from_le_bytes([d[10], d[11]]), 0x0601);
    let c = config_descriptor_bytes();
    assert_eq!(usize::from(u16::from_le_bytes([c[2], c[3]])), c.len());
    // Walk the descriptors: lengths chain to the end, and alt 0 has the three bulk IN
    // endpoints with 512-byte packets.
    let (mut at, mut alt, mut bulk0) = (0, 0, Vec::new());
    while at < c.len() {
        let (len, kind) = (usize::from(c[at]), c[at + 1]);
        assert!(len >= 2 && at + len <= c.len(), "descriptor at {at}");
        if kind == 4 {
            alt = c[at + 3];
        }
        if kind == 5 && alt == 0 {
            assert_eq!(
                (c[at + 3], u16::from_le_bytes([c[at + 4], c[at + 5]])),
                (2, 512)
            );
            bulk0.push(c[at + 2]);
        }
        at += len;
    }
    assert_eq!(bulk0, [0x81, 0x82, 0x83]);
    let s = string_descriptor_bytes(3, "1409130018").expect("serial");
    assert_eq!((usize::from(s[0]), s.len()), (22, 22));
}

#[test]
fn vendor_driver_binds_its_versioned_udev_references_to_the_shim() {
    // glibc's own account of every symbol binding (LD_DEBUG=bindings), written to files
    // `bindings.<pid>` next to the run's other output.
    let dir = profile_dir().join("vendor-shim").join("bindings");
    std::fs::create_dir_all(&dir).expect("run dir");
    for e in std::fs::read_dir(&dir).expect("run dir").flatten() {
        let _ = std::fs::remove_file(e.path());
    }
    let prefix = dir.join("bindings");
    let prefix = prefix.to_str().expect("utf-8 path");
    run_vendor(
        "bindings",
        Resolution::Qvga,
        30,
        1,
        &[("LD_DEBUG", "bindings"), ("LD_DEBUG_OUTPUT", prefix)],
    );
    let text: String = std::fs::read_dir(&dir)
        .expect("run dir")
        .flatten()
        .filter(|e| e.file_name().to_string_lossy().starts_with("bindings."))
        .map(|e| std::fs::read_to_string(e.path()).unwrap_or_default())
        .collect();
    let bound = |sym: &str| {
        text.lines().any(|l| {
            l.contains("libPS1080.so")
                && l.contains("libvendor_shim.so")
                && l.contains(&format!("`{sym}'"))
        })
    };
    for sym in [
        "udev_new",
        "udev_enumerate_scan_devices",
        "udev_monitor_get_fd",
    ] {
        assert!(bound(sym), "{sym} is not bound to the shim");
        assert!(
            text.lines()
                .any(|l| l.contains(&format!("`{sym}' [LIBUDEV_183]")) && l.contains("vendor_shim")),
            "{sym}@LIBUDEV_183 did not bind to the shim's unversioned definition"
        );
    }
    for sym in [
        "libusb_init",
        "libusb_submit_transfer",
        "libusb_handle_events_timeout",
    ] {
        assert!(bound(sym), "{sym} is not bound to the shim");
    }
    assert!(
        !text.lines().any(|l| l.contains("libPS1080.so")
            && (l.contains("libudev.so") || l.contains("libusb-1.0.so"))),
        "a call of the driver went to the real libudev or libusb"
    );
}
