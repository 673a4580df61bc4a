//! A host restart (an upgrade, `systemctl restart`) while people stand under a unit: the
//! restarted host continues their tracks with the same ids and the second run's recording
//! replays the same; a save that is too old or damaged is logged and the host starts
//! without it. And the event engine's part: a patient in bed when the host restarts is still
//! the bed's occupant after it, so getting up raises the bed exit.

use super::common;

use std::collections::BTreeSet;
use std::path::Path;
use std::sync::Arc;
use std::time::Duration;

use host::output::json::ChangeJson;
use host::pipeline::Input;
use host::record::read::{read, Record};
use host::service::HostClock;
use host::site::Site;
use tools::sim::Walker;

const KEY: &str = "4444444444444444444444444444444444444444444444444444444444444444";

const SITE: &str = r#"
name = "restart-test"
[room]
outline = [[0.0, 0.0], [6.0, 0.0], [6.0, 4.0], [0.0, 4.0]]
ceiling_m = 2.8

[[unit]]
id = 1
position_m = [2.5, 2.0, 2.8]
rpy_deg = [180.0, 0.0, 0.0]
"#;

/// What the recording `dir` shows: the ids of every track updated, of every track created,
/// and those of the saved state it continued from, if it did.
struct Recorded {
    ids: BTreeSet<u64>,
    created: BTreeSet<u64>,
    restored: Option<Vec<u64>>,
}

fn recorded(dir: &Path) -> Recorded {
    let files = common::recording(dir);
    let mut ids = BTreeSet::new();
    let mut created = BTreeSet::new();
    let mut restored = None;
    for (n, r) in read(&files).enumerate() {
        match r.unwrap() {
            Record::Input(Input::Restore(s)) => {
                assert!(n <= 1, "the restore is the session's first input");
                restored = Some(s.fusion.track_ids());
            }
            Record::Update(u) => {
                ids.extend(u.tracks.iter().map(|t| t.id));
                created.extend(u.changes.iter().filter_map(|c| match c {
                    ChangeJson::Created { track } => Some(*track),
                    _ => None,
                }));
            }
            _ => {}
        }
    }
    let report = host::replay::replay(&files, None, |_, _| {}).unwrap();
    assert!(report.same(), "{:?}", report.first_difference);
    Recorded {
        ids,
        created,
        restored,
    }
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn a_restarted_host_continues_the_tracks_with_their_ids_and_ignores_a_stale_save() {
    let dir = tempfile::tempdir().unwrap();
    let d = dir.path();
    let keys = d.join("keys");
    std::fs::create_dir(&keys).unwrap();
    std::fs::write(keys.join("unit-0001.key"), KEY).unwrap();
    let site_path = d.join("site.toml");
    std::fs::write(&site_path, SITE).unwrap();
    let site = Site::parse(SITE, &site_path).unwrap();
    let people = [
        Walker {
            start: [2.0, 2.0],
            velocity: [0.0, 0.0],
            scale: 1.0,
            phase: 0.0,
        }
        .joints_at(0.0),
        Walker {
            start: [3.2, 2.0],
            velocity: [0.0, 0.0],
            scale: 0.9,
            phase: 0.0,
        }
        .joints_at(0.0),
    ];
    // The unit streams throughout; the hosts come and go under it.
    let stop = Arc::new(tokio::sync::Notify::new());
    let clock = HostClock::start();
    let run = |n: &str| {
        let rec = d.join(n);
        let host = common::HostProcess::start(
            d,
            &site_path,
            &keys,
            &["--record".as_ref(), rec.as_os_str()],
        );
        (host, rec)
    };
    let (first, rec1) = run("rec1");
    let addr = first.addr;
    let unit = tokio::spawn(common::unit_task(
        common::placed_unit(1, KEY, 1001, &site, 5),
        addr,
        clock,
        people.to_vec(),
        stop.clone(),
    ));
    tokio::time::sleep(Duration::from_millis(2000)).await;
    let _ = first.stop().await;
    let one = recorded(&rec1);
    assert_eq!(one.ids.len(), 2, "two people, two tracks: {:?}", one.ids);
    assert_eq!(one.created, one.ids);
    assert_eq!(one.restored, None);

    // The restart, on the same address: the unit is asked for a new epoch and goes on.
    let second = common::HostProcess::start_on(
        d,
        &site_path,
        &keys,
        addr,
        &["--record".as_ref(), d.join("rec2").as_os_str()],
    );
    tokio::time::sleep(Duration::from_millis(2000)).await;
    let log = second.stop().await;
    let two = recorded(&d.join("rec2"));
    let before: Vec<u64> = one.ids.iter().copied().collect();
    assert_eq!(two.restored, Some(before), "{log}");
    assert_eq!(two.ids, one.ids, "the same people keep their ids: {log}");
    assert!(
        two.created.is_empty(),
        "no track was started anew: {:?}",
        two.created
    );

    // A save too old to continue from: logged, fresh tracks.
    let save = d.join("state").join(host::snapshot::FILE);
    let mut s: host::snapshot::Snapshot =
        serde_json::from_slice(&std::fs::read(&save).unwrap()).unwrap();
    s.saved_unix_ms -= 120_000;
    std::fs::write(&save, serde_json::to_vec(&s).unwrap()).unwrap();
    let third = common::HostProcess::start_on(
        d,
        &site_path,
        &keys,
        addr,
        &["--record".as_ref(), d.join("rec3").as_os_str()],
    );
    tokio::time::sleep(Duration::from_millis(1500)).await;
    let log = third.stop().await;
    assert!(log.contains("too old to continue"), "{log}");
    let three = recorded(&d.join("rec3"));
    assert_eq!(three.restored, None);
    assert_eq!(three.ids.len(), 2, "{:?}", three.ids);
    assert_eq!(three.created, three.ids, "fresh tracks");

    // A damaged save: logged, the host starts anyway.
    std::fs::write(&save, b"{\"saved_unix_ms\": 1, \"host").unwrap();
    let fourth = common::HostProcess::start_on(d, &site_path, &keys, addr, &[]);
    tokio::time::sleep(Duration::from_millis(800)).await;
    let log = fourth.stop().await;
    assert!(
        log.contains("starting without the last run's tracks") && log.contains("tracks.json"),
        "{log}"
    );
    stop.notify_waiters();
    unit.await.unwrap();
}

#[test]
fn a_pipeline_continued_from_its_saved_state_raises_the_same_events_as_one_never_stopped() {
    use host::pipeline::{Pipeline, PipelineState};
    let site = common::site("rising", "");
    let inputs = common::inputs(&site, &[common::bed_exit_script()], 12.0, 7);
    // The host stops while the patient lies in bed (3.5 s), and starts again.
    let stop_us = common::T0_US + 3_500_000;
    let split = inputs
        .iter()
        .position(|i| matches!(i, Input::Tick(t) if *t >= stop_us))
        .unwrap();
    let mut never_stopped = Pipeline::new(&site, Default::default());
    let mut first_run = Pipeline::new(&site, Default::default());
    for i in &inputs[..split] {
        never_stopped.step(i);
        first_run.step(i);
    }
    // Saved as the host saves it (JSON), read back by the next run.
    let saved = serde_json::to_vec(&first_run.state()).unwrap();
    let state: PipelineState = serde_json::from_slice(&saved).unwrap();
    assert_eq!(state, first_run.state(), "the save is exact");
    let patient = state.fusion.track_ids();
    assert_eq!(patient.len(), 1, "{patient:?}");
    let mut second_run = Pipeline::new(&site, Default::default());
    second_run.step(&Input::Restore(Arc::new(state)));
    let (mut expected, mut got) = (Vec::new(), Vec::new());
    for i in &inputs[split..] {
        expected.extend(never_stopped.step(i).events);
        got.extend(second_run.step(i).events);
    }
    assert_eq!(got, expected, "the restart changes nothing");
    let exits: Vec<_> = got.iter().filter(|e| e.kind.name() == "bed_exit").collect();
    assert_eq!(exits.len(), 1, "{got:#?}");
    assert_eq!(exits[0].track, Some(patient[0]), "the patient's own track");
    assert_eq!(second_run.tracks(), never_stopped.tracks());
}
