//! The site file reloaded while the host runs: tracks keep their ids, who is inside a zone
//! that stays is not reported entering it again, a new zone and new thresholds work from the
//! reload on, and a recording with the reload replays to the same tracks and events.

use super::common;

use std::path::Path;
use std::sync::Arc;

use common::{inputs, site_text, T0_US};
use host::pipeline::{Input, Pipeline, SiteReload};
use host::record::{Item, RecordConfig, Recorder};
use host::site::Site;
use tools::sim::script::{standing, Script};

#[test]
fn a_site_reload_keeps_tracks_and_zone_members_and_replays_the_same() {
    let text = site_text("rising", "");
    let site = Site::parse(&text, Path::new("before.toml")).unwrap();
    // The reloaded file: one more zone, around where the person stands, and the aisle's
    // limits changed (it keeps its name and its polygon).
    let text2 = format!(
        "{}\n[[zone]]\nname = \"nurse-station\"\nkind = \"area\"\npolygon = [[2.0, 1.6], [3.0, 1.6], [3.0, 2.4], [2.0, 2.4]]\n",
        text.replace("dwell_alert_s = 2.0", "dwell_alert_s = 30.0")
    );
    let site2 = Site::parse(&text2, Path::new("after.toml")).unwrap();
    let people = [Script::new(standing([2.5, 2.0], 0.0)).hold(6.0)];
    let all = inputs(&site, &people, 6.0, 11);
    let reload_us = T0_US + 3_000_000;
    let split = all
        .iter()
        .position(|i| matches!(i, Input::Tick(t) if *t >= reload_us))
        .unwrap();
    let mut stream: Vec<Input> = all[..split].to_vec();
    stream.push(Input::Site(SiteReload {
        time_us: reload_us,
        site: Arc::new(site2),
        text: text2.clone().into(),
    }));
    stream.extend_from_slice(&all[split..]);

    let dir = tempfile::tempdir().unwrap();
    let mut rec = Recorder::create(
        RecordConfig::new(dir.path(), "reload"),
        &site.name,
        &text,
        1,
    )
    .unwrap();
    let mut live = Pipeline::new(&site, Default::default());
    let mut events = Vec::new();
    let mut ids_before = std::collections::BTreeSet::new();
    let mut ids_after = std::collections::BTreeSet::new();
    for input in stream {
        let input = Arc::new(input);
        rec.write(&Item::Input(input.clone()));
        let step = live.step(&input);
        let after = step.update.time_us >= reload_us;
        for t in &step.update.tracks {
            if after {
                &mut ids_after
            } else {
                &mut ids_before
            }
            .insert(t.id);
        }
        if step.has_update() {
            rec.write(&Item::Update(Arc::new(step.update.clone())));
        }
        for e in &step.events {
            rec.write(&Item::Event(Arc::new(e.clone())));
        }
        events.extend(step.events);
    }
    assert_eq!(ids_before.len(), 1, "one person, one track: {ids_before:?}");
    assert_eq!(
        ids_after, ids_before,
        "the reload keeps the track and its id"
    );
    let entered = |zone: &str| {
        events
            .iter()
            .filter(|e| e.kind.name() == "zone_entered" && e.zone.as_deref() == Some(zone))
            .map(|e| e.time_us)
            .collect::<Vec<_>>()
    };
    let aisle = entered("aisle");
    assert_eq!(
        aisle.len(),
        1,
        "entered the aisle once, before the reload: {events:#?}"
    );
    assert!(aisle[0] < reload_us);
    let station = entered("nurse-station");
    assert_eq!(station.len(), 1, "{events:#?}");
    assert!(
        station[0] >= reload_us,
        "the new zone works from the reload on"
    );
    // The dwell alert was due at 2 s in the aisle (before the reload, raised once); the new
    // 30 s limit raises nothing more.
    let dwell: Vec<_> = events
        .iter()
        .filter(|e| e.kind.name() == "dwell_exceeded")
        .collect();
    assert_eq!(dwell.len(), 1, "{dwell:#?}");
    assert!(dwell[0].time_us < reload_us, "{dwell:#?}");

    let files = rec.finish().files;
    let report = host::replay::replay(&files, None, |_, _| {}).unwrap();
    assert_eq!(report.site_reloads, 1);
    assert!(report.same(), "{:?}", report.first_difference);
    assert_eq!(report.events.1 as usize, events.len());
}
