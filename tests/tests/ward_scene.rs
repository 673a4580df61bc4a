//! The scripted ward scene, end to end in simulated time: three ceiling units (loopback Xtion
//! at the USB level, the PS1080 driver, people finding, the shipped quantised model, sealed
//! frames), the host's ingest, fusion, events and recorder, with the patient and the nurse.
//!
//! The bounds are set from what one view achieves in the same run (the single-view score of
//! every frame the host accepted), not from hopes: fusion cannot be more accurate than its
//! views where only one unit sees a person, and must not be much worse.

use std::path::PathBuf;

use host::events::EventKind;
use host::ingest::DropReason;
use nalgebra::Point3;
use tools::sim::ward::{run, Fault, WardConfig, WardReport};
use tools::sim::NetFaults;
use tools::world::body::joint;
use tools::world::ward::Ward;

fn model() -> PathBuf {
    PathBuf::from(env!("CARGO_MANIFEST_DIR")).join("../models/edge-top-q8_0.gguf")
}

fn record_dir(name: &str) -> PathBuf {
    let d = PathBuf::from(env!("CARGO_TARGET_TMPDIR")).join(name);
    let _ = std::fs::remove_dir_all(&d);
    d
}

fn summary(r: &WardReport) -> String {
    format!(
        "fused {:?} (mean {:?}, within 10 cm {:?}); single view {:?} (mean {:?}); \
         events {:?}; ids of actor {:?}; accepted {} recorded {}; drops {:?}; units {:?}",
        r.fused,
        r.fused.mean_error_m(),
        r.fused.within_10cm_share(),
        r.single_view,
        r.single_view.mean_error_m(),
        r.events
            .iter()
            .map(|e| (&e.kind, e.time_us))
            .collect::<Vec<_>>(),
        r.ids_of_actor,
        r.accepted_frames,
        r.recorded_frames,
        r.drops,
        r.units
    )
}

/// The nurse's torso on the host's floor at simulated second `s` of `cfg`'s run.
fn nurse_floor_at(cfg: &WardConfig, s: f64) -> Option<[f64; 2]> {
    let ward = Ward::standard().ok()?;
    let nurse = ward
        .truth_at(cfg.scene_time(s))
        .into_iter()
        .find(|g| g.actor == 2)?;
    let p: Point3<f32> = Ward::host_from_world() * nurse.joints[joint::TORSO];
    Some([f64::from(p.x), f64::from(p.y)])
}

#[test]
fn scripted_ward_three_units_two_people() {
    let cfg = WardConfig::scripted(model(), record_dir("ward-scripted"));
    let r = run(&cfg).unwrap();
    let info = summary(&r);
    eprintln!("{info}");

    // Every unit streamed the whole run and the host took every frame (a clean network).
    for u in &r.units {
        assert_eq!(u.frames, u.ticks, "{info}");
        assert!(u.people_sent > 0, "{info}");
    }
    assert!(r.drops.is_empty(), "{info}");
    // The clock exchange pins every capture time to the host clock within 2 ms, though the
    // units' clocks are tens of seconds off.
    assert!(r.capture_checked > 500, "{info}");
    assert!(r.max_capture_error_us < 2_000, "{info}");
    // The recording holds every accepted frame.
    assert_eq!(r.recorded_frames, r.accepted_frames, "{info}");

    // Accuracy: both people are tracked, and fused tracks are as accurate as the views they
    // come from, within 15 % (in this scene each person is seen mostly by one unit).
    let fused = r.fused.mean_error_m().unwrap();
    let single = r.single_view.mean_error_m().unwrap();
    assert!(r.fused.pairs > 300, "{info}");
    assert!(
        fused <= single * 1.15,
        "fused {fused} single {single}: {info}"
    );
    // No id swaps: no track is ever paired with both people.
    for (id, actors) in &r.actors_of_id {
        assert_eq!(actors.len(), 1, "track {id}: {info}");
    }
    assert_eq!(r.ids_of_actor.len(), 2, "{info}");

    // The nurse's fall raises one fall event, on her track and where she lies (within 1 m:
    // a lying person's floor position carries the single views' errors, and the patient is
    // more than 1.5 m away); lying in bed raises none.
    let patient = &r.ids_of_actor[&0];
    let nurse = &r.ids_of_actor[&1];
    let falls: Vec<_> = r
        .events
        .iter()
        .filter(|e| matches!(e.kind, EventKind::Fall { .. }))
        .collect();
    assert_eq!(falls.len(), 1, "{info}");
    let EventKind::Fall { position, .. } = falls[0].kind else {
        unreachable!()
    };
    assert!(falls[0].track.is_some_and(|t| nurse.contains(&t)), "{info}");
    let truth = nurse_floor_at(&cfg, falls[0].time_us as f64 * 1e-6).unwrap();
    let d = ((position[0] - truth[0]).powi(2) + (position[1] - truth[1]).powi(2)).sqrt();
    assert!(
        d < 1.0,
        "fall at {position:?}, the nurse at {truth:?}: {info}"
    );
    // The patient getting up raises one bed exit, on the patient's track, once they stand
    // (timeline 26 s).
    let exits: Vec<_> = r
        .events
        .iter()
        .filter(|e| matches!(e.kind, EventKind::BedExit { .. }))
        .collect();
    assert_eq!(exits.len(), 1, "{info}");
    assert!(
        exits[0].track.is_some_and(|t| patient.contains(&t)),
        "{info}"
    );
    let timeline_s = cfg.timeline_from_s + exits[0].time_us as f64 * 1e-6 - cfg.empty_s;
    assert!(
        (18.0..31.0).contains(&timeline_s),
        "bed exit at {timeline_s} s: {info}"
    );
}

#[test]
fn faults_usb_unplug_host_restart_loss_duplicates_corruption_forgery_clock() {
    let mut cfg = WardConfig::scripted(model(), record_dir("ward-faults"));
    // From the nurse walking to the bed to after the patient sits up: both in view.
    cfg.timeline_from_s = 8.0;
    cfg.duration_s = 14.0;
    // Unit 3's clock is 200 ms ahead of the host's.
    cfg.clock_offsets_us = vec![41_000_000, 17_500_000, 200_000];
    let t0 = cfg.empty_s;
    // Unit 1: 10 % loss, 20 % duplicates, up to 60 ms of jitter each way (reordering).
    // Unit 2: 5 % of datagrams corrupted, its USB cable pulled for 2 s. Unit 3: clean.
    cfg.script = vec![
        (
            t0 + 1.0,
            Fault::Link(
                0,
                NetFaults {
                    loss: 0.10,
                    duplicate: 0.2,
                    jitter_us: 60_000,
                    ..NetFaults::CLEAN
                },
            ),
        ),
        (
            t0 + 1.5,
            Fault::Link(
                1,
                NetFaults {
                    corrupt: 0.05,
                    ..NetFaults::CLEAN
                },
            ),
        ),
        (t0 + 2.0, Fault::Attack),
        (t0 + 3.0, Fault::Unplug(1)),
        (t0 + 5.0, Fault::Replug(1)),
        (t0 + 7.0, Fault::RestartHost),
        // The attacker again, now replaying a frame it captured before the restart.
        (t0 + 9.0, Fault::Attack),
    ];
    let r = run(&cfg).unwrap();
    let info = summary(&r);
    eprintln!("{info}");

    // Counters report each fault: every corrupted datagram and the attacker's garbage, forged
    // frame and stranger's frame are refused as such; the duplicates and the attacker's
    // replay as replays (a duplicate whose first copy died with the restarted host is not).
    let n = r.net;
    let refused: u64 = [
        DropReason::BadTag,
        DropReason::UnknownUnit,
        DropReason::BadMagic,
        DropReason::Truncated,
        DropReason::UnsupportedVersion,
        DropReason::TooLong,
        DropReason::Malformed,
    ]
    .into_iter()
    .map(|d| r.drops_of(d))
    .sum();
    assert!(
        n.corrupted >= 5 && n.duplicated >= 20 && n.lost >= 10,
        "{n:?}: {info}"
    );
    assert_eq!(refused, n.corrupted + 6, "{n:?}: {info}");
    assert!(r.drops_of(DropReason::UnknownUnit) >= 1, "{info}");
    let replays = r.drops_of(DropReason::Replay);
    assert!(
        replays <= n.duplicated + 1 && replays + 1 >= n.duplicated,
        "{n:?}: {info}"
    );
    // The unplugged unit noticed, re-opened its sensor once after the re-plug and streamed on.
    let u = &r.units[1];
    assert!(u.disconnected_ticks >= 10, "{info}");
    assert_eq!(u.reopens, 1, "{info}");
    assert_eq!(
        u.frames + u.disconnected_ticks + u.timeouts,
        u.ticks,
        "{info}"
    );
    assert!(
        u.skeletons_sent > 0 && r.units.iter().all(|u| u.frames > 100),
        "{info}"
    );
    // The host was restarted; the new one closed the units' epochs (so the attacker's frame
    // captured before the restart is refused after it, with the units' frames still in
    // flight), every unit started a new epoch at its request, and it re-synchronised every
    // unit and tracks again.
    assert_eq!(r.hosts, 2, "{info}");
    assert!(r.drops_of(DropReason::ClosedEpoch) >= 1, "{info}");
    assert_eq!(r.drops_of(DropReason::StateWrite), 0, "{info}");
    assert_eq!(r.health.len(), 3, "{info}");
    for h in &r.health {
        assert_eq!(h.epoch, Some(2), "{h:?}");
        assert!(h.clock_offset_us.is_some(), "{h:?}");
        assert!(h.hello.is_some(), "{h:?}");
    }
    assert!(
        r.fused_by_host.len() == 2 && r.fused_by_host[1].pairs > 50,
        "{info}"
    );
    // The unit 200 ms off on a clean link: its capture times land within 2 ms of the truth.
    // Over the jittery link the clock exchange is only as good as its fastest round trip:
    // within half the jitter.
    let by = &r.max_capture_error_us_by_unit;
    assert!(by[2] < 2_000, "{by:?}: {info}");
    assert!(by[0] < 30_000, "{by:?}: {info}");
    // The recordings of both hosts hold every frame either accepted.
    assert!(r.record_files.len() >= 2, "{info}");
    assert_eq!(r.recorded_frames, r.accepted_frames, "{info}");
}

/// Six people under one unit, through the whole chain (the sensor at the USB level, the
/// unit's people finding and model, more than one `Skeletons` message per frame, the host):
/// nobody is dropped, each becomes one confirmed track.
#[test]
fn six_people_under_one_unit_all_reach_the_host_as_six_tracks() {
    let mut cfg = WardConfig::scripted(model(), record_dir("ward-crowd"));
    cfg.crowd = Some(6);
    cfg.units = 1;
    cfg.actors = (0..6).collect();
    cfg.timeline_from_s = 0.0;
    cfg.duration_s = 5.0;
    cfg.clock_offsets_us = vec![41_000_000];
    let r = run(&cfg).unwrap();
    let u = &r.units[0];
    assert!(
        u.skeleton_datagrams > u.skeletons_sent,
        "frames of more than 4 people go out as several messages: {u:?}"
    );
    assert_eq!(
        r.ids_of_actor.keys().copied().collect::<Vec<_>>(),
        (0..6).collect::<Vec<_>>(),
        "{}",
        summary(&r)
    );
    for (actor, ids) in &r.ids_of_actor {
        assert_eq!(ids.len(), 1, "actor {actor}: {}", summary(&r));
    }
    for (id, actors) in &r.actors_of_id {
        assert_eq!(actors.len(), 1, "track {id}: {}", summary(&r));
    }
    assert_eq!(r.max_confirmed_tracks, 6, "{}", summary(&r));
}
