//! `host calibrate` end to end: three simulated ceiling units with known, different poses
//! (tilted, yawed, at different heights, with offset and drifting clocks) watch one person
//! walk a zigzag through their overlapping views; the host's real ingest and recorder write
//! the MCAP recording; calibration from deliberately wrong or missing poses must recover
//! every pose within 2 cm and 1 degree and the floor within 2 cm. Then bad inputs.
//!
//! `cargo test -p tests --test integration host_sim::calibrate:: -- --nocapture` prints the measured errors.

use std::collections::BTreeMap;
use std::path::{Path, PathBuf};
use std::sync::{Arc, OnceLock};

use host::calibrate::{self, CalibrateConfig, CalibrateError};
use host::ingest::{Ingest, IngestConfig, Outcome, Outgoing};
use host::pipeline::Input;
use host::record::{Item, RecordConfig, Recorder};
use host::site::Site;
use nalgebra::{Isometry3, Point3, Translation3, UnitQuaternion, Vector3};
use protocol::{UnitId, JOINT_COUNT};
use tools::sim::network::walking;
use tools::sim::{key_for, SimHost, SimUnit, SimUnitConfig, Walker, World};

/// The true poses: roughly downward (roll about 180 degrees), each tilted and turned
/// differently, at different heights. Units 1 and 3 do not overlap: unit 3 is placed
/// through unit 2.
fn truth() -> Vec<(u16, Isometry3<f64>)> {
    let pose = |p: [f64; 3], rpy: [f64; 3]| {
        Isometry3::from_parts(
            Translation3::new(p[0], p[1], p[2]),
            UnitQuaternion::from_euler_angles(
                rpy[0].to_radians(),
                rpy[1].to_radians(),
                rpy[2].to_radians(),
            ),
        )
    };
    vec![
        (1, pose([1.5, 2.0, 2.80], [182.0, -1.5, 10.0])),
        (2, pose([4.2, 2.3, 2.90], [179.0, 3.0, 95.0])),
        (3, pose([6.8, 1.8, 2.70], [183.0, 1.0, -40.0])),
    ]
}

fn site_head() -> String {
    "name = \"calibration-test\"\n[room]\noutline = [[-1.0, -1.0], [9.5, -1.0], [9.5, 5.0], [-1.0, 5.0]]\nceiling_m = 3.0\n".into()
}

/// The site file with deliberately wrong poses: every unit at the room's centre looking
/// straight down without yaw, except that the reference (unit 1) has its true x, y and
/// heading (its height and tilt are wrong too).
fn wrong_site() -> String {
    let t = truth();
    let mut s = site_head();
    let yaw1 = {
        let x = t[0].1.rotation * Vector3::x();
        x.y.atan2(x.x).to_degrees()
    };
    s += &format!(
        "\n[[unit]]\nid = 1\nname = \"west\"\nposition_m = [{}, {}, 2.5]\nrpy_deg = [175.0, 4.0, {yaw1}]\n",
        t[0].1.translation.x, t[0].1.translation.y
    );
    s += "\n[[unit]]\nid = 2\nname = \"centre\"\nposition_m = [4.0, 2.0, 2.8]\nrpy_deg = [180.0, 0.0, 0.0]\n";
    s += "\n[[unit]]\nid = 3\nname = \"east\"\nposition_m = [4.0, 2.0, 2.8]\nquaternion = [0.0, 1.0, 0.0, 0.0]\n";
    s
}

/// The site file with no poses at all.
fn bare_site(ids: &[u16]) -> String {
    let mut s = site_head();
    for id in ids {
        s += &format!("\n[[unit]]\nid = {id}\n");
    }
    s
}

/// The live host's ingest, and its recorder writing every accepted frame.
struct RecordingHost {
    ingest: Ingest,
    rec: Recorder,
    polls: u64,
}

impl SimHost for RecordingHost {
    fn datagram(
        &mut self,
        bytes: &[u8],
        from: std::net::SocketAddr,
        now_us: u64,
        out: &mut Vec<Outgoing>,
        _truth: Option<(i64, &[[[f64; 3]; JOINT_COUNT]])>,
    ) {
        if let Outcome::View(v) = self.ingest.handle(bytes, from, now_us, out) {
            self.rec.write(&Item::Input(Arc::new(Input::Frame(v))));
        }
    }

    fn poll(&mut self, now_us: u64, out: &mut Vec<Outgoing>) {
        self.ingest.poll(now_us, out);
        // The live writer thread flushes (and rotates files) once a second.
        self.polls += 1;
        if self.polls % 50 == 0 {
            self.rec.flush();
        }
    }
}

/// A zigzag through the room at walking speed, twice: along x on six lines, so the feet cover an
/// area (the floor's tilt needs one) and every overlap is crossed in several directions.
fn waypoints() -> Vec<[f64; 2]> {
    vec![
        [-0.3, 1.3],
        [8.6, 1.3],
        [8.6, 2.1],
        [-0.3, 2.1],
        [-0.3, 2.9],
        [8.6, 2.9],
        [7.0, 1.6],
        [3.0, 3.2],
        [0.5, 1.0],
        // A second pass between the first one's lines: about a minute of walking in all.
        [-0.3, 1.7],
        [8.6, 1.7],
        [8.6, 2.5],
        [-0.3, 2.5],
        [-0.3, 3.3],
        [8.6, 3.3],
        [4.0, 0.9],
    ]
}

/// Records the walk with the real ingest and recorder into `dir`; returns the files.
fn record(dir: &Path, site_text: &str) -> Vec<PathBuf> {
    let units: Vec<SimUnit> = truth()
        .into_iter()
        .zip([(250_000i64, 30.0), (-400_000, -45.0), (1_300_000, 12.0)])
        .map(|((id, pose), (offset, drift))| {
            let mut c = SimUnitConfig::new(id, [0.0, 0.0, 0.0]);
            c.pose = pose;
            c.clock_offset_us = offset;
            c.drift_ppm = drift;
            SimUnit::new(c, 17)
        })
        .collect();
    let keys: BTreeMap<UnitId, protocol::UnitKey> = truth()
        .iter()
        .map(|(id, _)| (UnitId(*id), key_for(*id)))
        .collect();
    let mut cfg = RecordConfig::new(dir, "calibration-test");
    // Several files, so calibration must read a series.
    cfg.max_file_bytes = 60_000;
    let rec = Recorder::create(
        cfg,
        "calibration-test",
        site_text,
        1_700_000_000_000_000_000,
    )
    .unwrap();
    let mut host = RecordingHost {
        ingest: Ingest::new(&keys, 1, IngestConfig::default()),
        rec,
        polls: 0,
    };
    let mut world = World::new(units, Vec::new(), 5);
    // The host and units run a while before the walk: clocks get synchronised.
    let mut t_us = 1_000_000u64;
    world.run(&mut host, t_us, t_us + 2_000_000);
    t_us += 2_000_000;
    let speed = 1.2;
    let wp = waypoints();
    for leg in wp.windows(2) {
        let (a, b) = (leg[0], leg[1]);
        let len = (b[0] - a[0]).hypot(b[1] - a[1]);
        let dur = len / speed;
        let t0 = t_us as f64 / 1e6;
        let v = [(b[0] - a[0]) / dur, (b[1] - a[1]) / dur];
        world.people = walking(vec![Walker {
            start: [a[0] - v[0] * t0, a[1] - v[1] * t0],
            velocity: v,
            scale: 1.0,
            phase: 0.0,
        }]);
        let end = t_us + (dur * 1e6) as u64;
        world.run(&mut host, t_us, end);
        t_us = end;
    }
    host.rec.finish().files
}

/// The recording of [`wrong_site`], made once for all tests: a scratch directory for the
/// tests' files, and the recording's files (in a directory of their own under it).
fn recording() -> &'static (PathBuf, Vec<PathBuf>) {
    static REC: OnceLock<(PathBuf, Vec<PathBuf>)> = OnceLock::new();
    REC.get_or_init(|| {
        let dir = scratch("rec");
        let files = record(&dir.join("mcap"), &wrong_site());
        (dir, files)
    })
}

fn scratch(name: &str) -> PathBuf {
    let d = std::env::temp_dir().join(format!(
        "ceiling-pose-calibrate-{name}-{}",
        std::process::id()
    ));
    let _ = std::fs::remove_dir_all(&d);
    std::fs::create_dir_all(&d).unwrap();
    d
}

fn write(dir: &Path, name: &str, text: &str) -> PathBuf {
    let p = dir.join(name);
    std::fs::write(&p, text).unwrap();
    p
}

/// Rotation (degrees) and translation (metres) between two poses.
fn diff(a: &Isometry3<f64>, b: &Isometry3<f64>) -> (f64, f64) {
    (
        a.rotation.angle_to(&b.rotation).to_degrees(),
        (a.translation.vector - b.translation.vector).norm(),
    )
}

/// Height error of the estimated world at the floor each unit sees: true floor points in
/// a unit's view mapped through its estimated pose should land at z = 0.
fn floor_error(est: &Isometry3<f64>, truth: &Isometry3<f64>) -> f64 {
    let below = truth.translation.vector;
    [[0.0, 0.0], [1.5, 0.0], [0.0, 1.5], [-1.5, -1.0]]
        .iter()
        .map(|d| {
            let p = Point3::new(below.x + d[0], below.y + d[1], 0.0);
            (est * (truth.inverse() * p)).z.abs()
        })
        .fold(0.0, f64::max)
}

#[test]
fn recovers_every_pose_from_wrong_initial_poses() {
    let (dir, files) = recording();
    assert!(files.len() >= 2, "{files:?}");
    let site = write(dir, "wrong.toml", &wrong_site());
    let out_path = dir.join("calibrated.toml");
    let (cal, text) = calibrate::run(files, Some(&site), &CalibrateConfig::default()).unwrap();
    println!("{}", cal.report());
    std::fs::write(&out_path, &text).unwrap();
    // The output loads as the host loads a site file.
    let loaded = Site::load(&out_path).unwrap();
    assert!(cal.kept_reference_horizontal);
    for (id, truth) in truth() {
        let est = loaded.unit(UnitId(id)).unwrap().camera_to_world;
        let (deg, m) = diff(&est, &truth);
        let fe = floor_error(&est, &truth);
        println!(
            "unit {id}: rotation error {deg:.3} deg, translation error {:.1} mm, floor error {:.1} mm",
            m * 1e3,
            fe * 1e3
        );
        assert!(deg < 1.0 && m < 0.02, "unit {id}: {deg} deg, {m} m");
        assert!(fe < 0.02, "unit {id}: floor off by {fe} m");
    }
    let h = cal.floor.reference_height_m;
    println!("reference height {h:.4} m (truth 2.80 m)");
    assert!((h - 2.8).abs() < 0.02, "{h}");
    // Unit 3 never overlaps unit 1: it was placed through unit 2.
    let u3 = cal.units.iter().find(|u| u.unit == UnitId(3)).unwrap();
    assert_eq!(u3.via, Some(UnitId(2)));
    for u in &cal.units {
        assert!(u.frames > 100, "{u:?}");
        if u.via.is_some() {
            assert!(u.overlap_frames >= 30 && u.inliers >= 200, "{u:?}");
            // 3 cm noise per axis on both sides: the residual distance is about 7 cm.
            assert!(u.rms_m > 0.03 && u.rms_m < 0.12, "{u:?}");
        }
    }
}

#[test]
fn the_floor_is_exact_with_the_walkers_own_foot_height() {
    // The default foot height (8 cm) is a typical body's; the simulated walker's foot joints
    // average a little higher. With its own value, what is left is the method's error.
    let w = Walker {
        start: [0.0, 0.0],
        velocity: [1.2, 0.0],
        scale: 1.0,
        phase: 0.0,
    };
    let n = 2000;
    let mean: f64 = (0..n)
        .map(|i| {
            let j = w.joints_at(f64::from(i) * 0.005);
            (j[13][2] + j[14][2]) / 2.0
        })
        .sum::<f64>()
        / f64::from(n);
    let (dir, files) = recording();
    let site = write(dir, "wrong-foot.toml", &wrong_site());
    let cfg = CalibrateConfig {
        foot_height_m: mean,
        ..CalibrateConfig::default()
    };
    let (cal, text) = calibrate::run(files, Some(&site), &cfg).unwrap();
    let loaded = Site::parse(&text, Path::new("out.toml")).unwrap();
    let h = cal.floor.reference_height_m;
    println!("walker's foot height {mean:.4} m: reference height {h:.4} m (truth 2.80 m)");
    assert!((h - 2.8).abs() < 0.005, "{h}");
    for (id, truth) in truth() {
        let est = loaded.unit(UnitId(id)).unwrap().camera_to_world;
        let fe = floor_error(&est, &truth);
        println!("  unit {id}: floor error {:.1} mm", fe * 1e3);
        assert!(fe < 0.01, "unit {id}: {fe}");
    }
}

#[test]
fn recovers_the_geometry_without_any_initial_pose() {
    let (dir, files) = recording();
    let site = write(dir, "bare.toml", &bare_site(&[1, 2, 3]));
    let (cal, text) = calibrate::run(files, Some(&site), &CalibrateConfig::default()).unwrap();
    assert!(!cal.kept_reference_horizontal);
    let loaded = Site::parse(&text, Path::new("out.toml")).unwrap();
    let t = truth();
    let est_ref = loaded.units[0].camera_to_world;
    // The estimated world is the true one turned about z and shifted on the floor: the
    // origin lies below the reference unit, x along its image x.
    let world = est_ref * t[0].1.inverse();
    let tilt = (world.rotation * Vector3::z())
        .angle(&Vector3::z())
        .to_degrees();
    println!(
        "bare site: world tilt {tilt:.3} deg, height offset {:.1} mm",
        world.translation.z * 1e3
    );
    assert!(tilt < 1.0 && world.translation.z.abs() < 0.02);
    assert!(est_ref.translation.x.abs() < 1e-6 && est_ref.translation.y.abs() < 1e-6);
    for (k, (id, truth)) in t.iter().enumerate() {
        let est = loaded.units[k].camera_to_world;
        let (deg, m) = diff(&(est_ref.inverse() * est), &(t[0].1.inverse() * truth));
        let sigma = cal.units[k].sigma.unwrap_or((0.0, 0.0));
        println!(
            "bare site, unit {id} relative to unit 1: {deg:.3} deg, {:.1} mm (stated 1 sigma {:.3} deg, {:.1} mm)",
            m * 1e3,
            sigma.0,
            sigma.1 * 1e3
        );
        // The stated uncertainty is honest: the errors are within a few sigma of it.
        if k > 0 {
            assert!(
                deg < 4.0 * sigma.0 && m < 4.0 * sigma.1,
                "unit {id}: {sigma:?}"
            );
        }
        assert!(deg < 1.0 && m < 0.02, "unit {id}: {deg} deg, {m} m");
        assert!(floor_error(&(world.inverse() * est), truth) < 0.02);
    }
}

#[test]
fn the_command_writes_a_loadable_site_file() {
    let (dir, _) = recording();
    let site = write(dir, "cli.toml", &wrong_site());
    let out = dir.join("cli-out.toml");
    let run = std::process::Command::new(tests::programs::host())
        .args(["calibrate", "--reference", "2", "--site"])
        .arg(&site)
        .arg("--out")
        .arg(&out)
        .arg(dir.join("mcap"))
        .output()
        .unwrap();
    let stdout = String::from_utf8_lossy(&run.stdout);
    assert!(
        run.status.success(),
        "{stdout}{}",
        String::from_utf8_lossy(&run.stderr)
    );
    assert!(
        stdout.contains("reference unit 2") && stdout.contains("inliers"),
        "{stdout}"
    );
    let s = Site::load(&out).unwrap();
    // Unit 2 as reference keeps the (wrong) horizontal pose the file gives it, so only the
    // geometry relative to it is checked.
    let t = truth();
    let rel = |a: &Isometry3<f64>, b: &Isometry3<f64>| a.inverse() * b;
    let (deg, m) = diff(
        &rel(&s.units[1].camera_to_world, &s.units[2].camera_to_world),
        &rel(&t[1].1, &t[2].1),
    );
    assert!(deg < 1.0 && m < 0.02, "{deg} deg, {m} m");
    let bad = std::process::Command::new(tests::programs::host())
        .args(["calibrate", "/nonexistent/rec.mcap"])
        .output()
        .unwrap();
    assert!(!bad.status.success());
    assert!(String::from_utf8_lossy(&bad.stderr).contains("/nonexistent/rec.mcap"));
}

#[test]
fn bad_inputs_are_clear_errors() {
    let (dir, files) = recording();
    let cfg = CalibrateConfig::default();
    let err = |files: &[PathBuf], site: &str, cfg: &CalibrateConfig| -> String {
        let p = write(dir, &format!("bad-{}.toml", site.len()), site);
        match calibrate::run(files, Some(&p), cfg) {
            Ok(_) => panic!("calibration should fail for\n{site}"),
            Err(e) => e.to_string(),
        }
    };
    // A unit the recordings never saw.
    let e = err(files, &bare_site(&[1, 2, 3, 7]), &cfg);
    assert!(
        e.contains("unit 7") && e.contains("no usable frames"),
        "{e}"
    );
    // Units 1 and 3 never see the person at the same time.
    let e = err(files, &bare_site(&[1, 3]), &cfg);
    assert!(
        e.contains("unit 3") && e.contains("too little overlap"),
        "{e}"
    );
    // Too few overlapping frames demanded.
    let strict = CalibrateConfig {
        min_overlap_frames: 100_000,
        ..CalibrateConfig::default()
    };
    let e = err(files, &bare_site(&[1, 2]), &strict);
    assert!(e.contains("unit 2") && e.contains("100000 frames"), "{e}");
    // A reference that is not in the site file.
    let other = CalibrateConfig {
        reference: Some(UnitId(9)),
        ..CalibrateConfig::default()
    };
    assert!(err(files, &bare_site(&[1, 2]), &other).contains("reference unit 9"));
    // A site file with half a pose, and one that is not TOML.
    let half = format!(
        "{}[[unit]]\nid = 1\nposition_m = [1.0, 2.0, 3.0]\n",
        site_head()
    );
    assert!(err(files, &half, &cfg).contains("unit[0]"));
    assert!(err(files, "name = ", &cfg).contains("bad-7.toml"));
    // A recording truncated to its first bytes, and one that is not a recording at all.
    let whole = std::fs::read(&files[0]).unwrap();
    let cut = dir.join("cut.mcap");
    std::fs::write(&cut, &whole[..40.min(whole.len())]).unwrap();
    let e = err(std::slice::from_ref(&cut), &bare_site(&[1, 2]), &cfg);
    assert!(e.contains("cut.mcap"), "{e}");
    let junk = write(dir, "junk.mcap", "not a recording");
    let e = err(std::slice::from_ref(&junk), &bare_site(&[1, 2]), &cfg);
    assert!(e.contains("junk.mcap"), "{e}");
    // A series whose last file was cut in the middle (a crash) still calibrates from what
    // it holds, and says so.
    // (A full file of the series, not its short tail, whose back half is the summary.)
    assert!(files.len() >= 3, "{files:?}");
    let last = &files[files.len() - 2];
    let bytes = std::fs::read(last).unwrap();
    let mid = dir.join("mid.mcap");
    std::fs::write(&mid, &bytes[..bytes.len() / 2]).unwrap();
    let mut series = files[..files.len() - 2].to_vec();
    series.push(mid);
    let (cal, _) = calibrate::run(&series, None, &cfg).unwrap();
    assert!(
        cal.notes
            .iter()
            .any(|n| n.contains("mid.mcap") && n.contains("ends early")),
        "{:?}",
        cal.notes
    );
    assert!(matches!(
        calibrate::run(&[], None, &cfg),
        Err(CalibrateError::NoRecordings)
    ));
}
