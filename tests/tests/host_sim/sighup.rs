//! `host run` reloads on SIGHUP as systemd's `ExecReload` sends it: a broken site file is
//! refused with its error while the old one stays in force; a good one (a new zone, a new
//! unit) and a key rotation take effect without a restart; the track of a person standing
//! there all along keeps its id; the rotation retires the old key file once the unit speaks
//! under the new key; the recording replays to the same result.

use super::common;

use std::collections::BTreeSet;
use std::path::Path;
use std::sync::Arc;
use std::time::Duration;

use host::pipeline::Input;
use host::record::read::{read, Record};
use host::service::HostClock;
use host::site::Site;
use tools::sim::Walker;

const OLD: &str = "1111111111111111111111111111111111111111111111111111111111111111";
const NEW: &str = "2222222222222222222222222222222222222222222222222222222222222222";
const TWO: &str = "3333333333333333333333333333333333333333333333333333333333333333";

const SITE: &str = r#"
name = "sighup-test"
[room]
outline = [[0.0, 0.0], [6.0, 0.0], [6.0, 4.0], [0.0, 4.0]]
ceiling_m = 2.8

[[unit]]
id = 1
position_m = [2.0, 2.0, 2.8]
rpy_deg = [180.0, 0.0, 0.0]
"#;

const ADDED: &str = r#"
[[unit]]
id = 2
position_m = [3.0, 2.0, 2.8]
rpy_deg = [180.0, 0.0, 0.0]

[[zone]]
name = "nurse-station"
kind = "area"
polygon = [[2.0, 1.5], [3.0, 1.5], [3.0, 2.5], [2.0, 2.5]]
"#;

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn sighup_refuses_a_bad_site_file_then_reloads_keys_and_site_keeping_the_track() {
    let dir = tempfile::tempdir().unwrap();
    let d = dir.path();
    let keys = d.join("keys");
    std::fs::create_dir(&keys).unwrap();
    std::fs::write(keys.join("unit-0001.key"), OLD).unwrap();
    let site_path = d.join("site.toml");
    std::fs::write(&site_path, SITE).unwrap();
    let rec = d.join("rec");
    let host = common::HostProcess::start(
        d,
        &site_path,
        &keys,
        &["--record".as_ref(), rec.as_os_str()],
    );
    let addr = host.addr;
    let clock = HostClock::start();
    let person = Walker {
        start: [2.5, 2.0],
        velocity: [0.0, 0.0],
        scale: 1.0,
        phase: 0.0,
    }
    .joints_at(0.0);
    let site1 = Site::parse(SITE, Path::new("site.toml")).unwrap();
    let site2 = Site::parse(&format!("{SITE}{ADDED}"), Path::new("site.toml")).unwrap();
    tokio::time::sleep(Duration::from_millis(300)).await;

    // Unit 1 under its enrolled key: a confirmed track.
    let stop_old = Arc::new(tokio::sync::Notify::new());
    let old_unit = tokio::spawn(common::unit_task(
        common::placed_unit(1, OLD, 5, &site1, 1),
        addr,
        clock,
        vec![person],
        stop_old.clone(),
    ));
    tokio::time::sleep(Duration::from_millis(1500)).await;

    // A broken site file: refused, the old one stays in force.
    std::fs::write(
        &site_path,
        "name = \"sighup-test\"\n[room]\nceiling_m = \"high\"\n",
    )
    .unwrap();
    host.signal("-HUP");
    tokio::time::sleep(Duration::from_millis(500)).await;

    // The good file, unit 2 enrolled and unit 1's key rotating: one reload.
    std::fs::write(&site_path, format!("{SITE}{ADDED}")).unwrap();
    std::fs::write(keys.join("unit-0001.next.key"), NEW).unwrap();
    std::fs::write(keys.join("unit-0002.key"), TWO).unwrap();
    host.signal("-HUP");
    tokio::time::sleep(Duration::from_millis(500)).await;
    // Unit 1 restarts under its new key (its next epoch); unit 2 starts.
    stop_old.notify_waiters();
    old_unit.await.unwrap();
    let stop = Arc::new(tokio::sync::Notify::new());
    let units = [
        tokio::spawn(common::unit_task(
            common::placed_unit(1, NEW, 6, &site2, 1),
            addr,
            clock,
            vec![person],
            stop.clone(),
        )),
        tokio::spawn(common::unit_task(
            common::placed_unit(2, TWO, 1, &site2, 2),
            addr,
            clock,
            vec![person],
            stop.clone(),
        )),
    ];
    tokio::time::sleep(Duration::from_millis(2000)).await;
    stop.notify_waiters();
    for u in units {
        u.await.unwrap();
    }
    let log = host.stop().await;

    // The rotation completed on disk: only the new key is left.
    assert!(!keys.join("unit-0001.next.key").exists(), "{log}");
    assert_eq!(
        std::fs::read_to_string(keys.join("unit-0001.key"))
            .unwrap()
            .trim(),
        NEW
    );
    assert!(
        log.contains("site file not reloaded") && log.contains("site.toml"),
        "the refusal names the file: {log}"
    );

    // What the host did, from its recording.
    let files = common::recording(&rec);
    let mut reload_us = None;
    let mut units_seen_after = BTreeSet::new();
    let (mut before, mut after) = (BTreeSet::new(), BTreeSet::new());
    let mut entered = Vec::new();
    for r in read(&files) {
        match r.unwrap() {
            Record::Input(Input::Site(s)) => {
                assert!(
                    reload_us.is_none(),
                    "one reload recorded, the refused one not"
                );
                assert_eq!(*s.site, site2);
                reload_us = Some(s.time_us);
            }
            Record::Input(Input::Frame(f)) if reload_us.is_some() => {
                units_seen_after.insert(f.unit.0);
            }
            Record::Update(u) => {
                let ids = u.tracks.iter().map(|t| t.id);
                match reload_us {
                    None => before.extend(ids),
                    Some(_) => after.extend(ids),
                }
            }
            Record::Event(e) if e.kind.name() == "zone_entered" => {
                entered.push((e.zone.clone(), e.time_us));
            }
            _ => {}
        }
    }
    let reload_us = reload_us.expect("the good site file was reloaded");
    assert_eq!(
        units_seen_after,
        BTreeSet::from([1, 2]),
        "both units accepted: {log}"
    );
    assert_eq!(before.len(), 1, "{before:?}");
    let id = *before.first().unwrap();
    assert!(after.contains(&id), "track {id} kept its id: {after:?}");
    assert!(
        entered
            .iter()
            .any(|(z, t)| z.as_deref() == Some("nurse-station") && *t >= reload_us),
        "the new zone works: {entered:?}"
    );
    let report = host::replay::replay(&files, None, |_, _| {}).unwrap();
    assert_eq!(report.site_reloads, 1);
    assert!(report.same(), "{:?}", report.first_difference);
}
