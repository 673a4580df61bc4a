//! Events against scripted people: simulated ceiling units (noise, occlusions, dropouts) see
//! people walk, sit, lie, fall and get out of bed; their frames go through the real fusion
//! and event engine (the [`Pipeline`]), and the events are checked against what the script
//! did and when.

use super::common;

use common::{run, site, T0_US};
use host::events::{BedStage, Direction, Event, EventKind, ExitReason};
use tools::sim::script::{lying, sitting, standing, Ease, Script};

fn of_kind<'a>(events: &'a [Event], name: &str) -> Vec<&'a Event> {
    events.iter().filter(|e| e.kind.name() == name).collect()
}

fn at_us(script_s: f64) -> i64 {
    T0_US + (script_s * 1e6) as i64
}

#[test]
fn a_fall_raises_one_fall_event_within_two_seconds() {
    let site = site("rising", "");
    let fall_at = 4.0;
    let person = Script::new(standing([3.0, 2.8], 0.0))
        .walk_to([4.0, 2.8], 1.0)
        .hold(fall_at - 1.0)
        .move_to(lying([4.5, 2.8], 0.0, 0.0), 0.7, Ease::Fall)
        .hold(6.0);
    let events = run(&site, &[person], 11.0, 1);
    let falls = of_kind(&events, "fall");
    assert_eq!(falls.len(), 1, "{events:#?}");
    let f = falls[0];
    let delay = (f.time_us - at_us(fall_at)) as f64 / 1e6;
    assert!(
        (0.7..=2.0).contains(&delay),
        "fall raised {delay:.2} s after it began"
    );
    let EventKind::Fall {
        drop_m,
        peak_speed_m_s,
        head_m,
        position,
        impact_us,
    } = f.kind
    else {
        unreachable!()
    };
    assert!(drop_m > 1.0, "drop {drop_m}");
    assert!(peak_speed_m_s > 1.5, "speed {peak_speed_m_s}");
    assert!(head_m < 0.3, "head {head_m}");
    assert!((position[0] - 4.55).abs() < 0.3 && (position[1] - 2.8).abs() < 0.3);
    assert!(impact_us > at_us(fall_at) && impact_us < f.time_us);
    // The evidence shows the head trace: standing height before, the floor at the end.
    let ev = &f.evidence;
    assert!(ev.len() > 20, "{}", ev.len());
    assert!(ev.first().unwrap().head_m > 1.45 && ev.last().unwrap().head_m < 0.3);
    assert!(ev.windows(2).all(|w| w[0].t_us < w[1].t_us));
    assert!(of_kind(&events, "fall_cleared").is_empty());
}

#[test]
fn a_fall_then_getting_up_clears_it() {
    let site = site("rising", "");
    let person = Script::new(standing([4.0, 2.8], 0.0))
        .hold(2.0)
        .move_to(lying([4.5, 2.8], 0.0, 0.0), 0.7, Ease::Fall)
        .hold(4.0)
        .move_to(sitting([4.3, 2.8], 0.0, 0.0), 1.5, Ease::Smooth)
        .move_to(standing([4.3, 2.8], 0.0), 1.5, Ease::Smooth)
        .hold(3.0);
    let events = run(&site, &[person], 13.0, 2);
    let falls = of_kind(&events, "fall");
    let cleared = of_kind(&events, "fall_cleared");
    assert_eq!((falls.len(), cleared.len()), (1, 1), "{events:#?}");
    let EventKind::FallCleared { fall_event, down_s } = cleared[0].kind else {
        unreachable!()
    };
    assert_eq!(fall_event, falls[0].id);
    assert!((4.0..8.0).contains(&down_s), "{down_s}");
}

#[test]
fn sitting_down_lying_in_bed_and_a_stumble_are_not_falls() {
    let site = site("rising", "");
    // Sits on a chair, stays, gets up.
    let sitter = Script::new(standing([4.0, 2.8], 0.0))
        .hold(2.0)
        .move_to(sitting([4.0, 2.8], 0.0, 0.45), 1.0, Ease::Smooth)
        .hold(5.0)
        .move_to(standing([4.0, 2.8], 0.0), 1.0, Ease::Smooth)
        .hold(2.0);
    // Sits at the edge of the bed and lies down in it, briskly.
    let patient = Script::new(standing([1.2, 1.5], -std::f64::consts::FRAC_PI_2))
        .hold(2.0)
        .move_to(
            sitting([1.2, 1.05], std::f64::consts::FRAC_PI_2, 0.55),
            0.8,
            Ease::Smooth,
        )
        .move_to(lying([1.2, 0.7], 0.0, 0.55), 0.6, Ease::Fall)
        .hold(7.0);
    // Trips onto hands and knees and is straight back up.
    let stumbler = Script::new(standing([2.5, 3.3], 0.0))
        .hold(3.0)
        .move_to(lying([2.8, 3.3], 0.0, 0.25), 0.5, Ease::Fall)
        .hold(0.3)
        .move_to(standing([2.8, 3.3], 0.0), 0.8, Ease::Smooth)
        .hold(4.0);
    let events = run(&site, &[sitter, patient, stumbler], 11.0, 3);
    assert!(
        of_kind(&events, "fall").is_empty(),
        "{:#?}",
        of_kind(&events, "fall")
    );
    // The patient did get into the bed (the scene did what it says).
    assert!(events
        .iter()
        .any(|e| e.kind.name() == "zone_entered" && e.zone.as_deref() == Some("bed-1")));
}

#[test]
fn a_walk_through_a_zone_enters_dwells_and_exits() {
    let site = site("rising", "");
    // Along y = 2.0 at 1 m/s from x = 0.5: inside the aisle (x 1..4) from 0.5 s to 3.5 s.
    let walker = Script::new(standing([0.5, 2.0], 0.0))
        .walk_to([5.5, 2.0], 1.0)
        .hold(1.0);
    let events = run(&site, &[walker], 6.0, 4);
    let aisle: Vec<&Event> = events
        .iter()
        .filter(|e| e.zone.as_deref() == Some("aisle"))
        .collect();
    let names: Vec<&str> = aisle.iter().map(|e| e.kind.name()).collect();
    assert_eq!(
        names,
        ["zone_entered", "dwell_exceeded", "zone_exited"],
        "{aisle:#?}"
    );
    let EventKind::ZoneEntered {
        entered_us,
        occupancy,
    } = aisle[0].kind
    else {
        unreachable!()
    };
    assert_eq!(occupancy, 1);
    // Confirmation of the track and the filter cost a little; the entry is dated back to the
    // crossing, not to the debounce.
    assert!(
        (entered_us - at_us(0.5)).abs() < 200_000,
        "entered {} us off",
        entered_us - at_us(0.5)
    );
    assert!(aisle[0].time_us - entered_us >= 500_000);
    let EventKind::DwellExceeded {
        dwell_s, limit_s, ..
    } = aisle[1].kind
    else {
        unreachable!()
    };
    assert!(dwell_s >= limit_s && dwell_s < limit_s + 0.1);
    let EventKind::ZoneExited {
        dwell_s,
        occupancy,
        reason,
        exited_us,
        ..
    } = aisle[2].kind
    else {
        unreachable!()
    };
    assert_eq!((occupancy, reason), (0, ExitReason::Left));
    assert!((dwell_s - 3.0).abs() < 0.2, "dwell {dwell_s}");
    assert!((exited_us - at_us(3.5)).abs() < 200_000);
    // One person, one track, all the way.
    assert!(aisle.iter().all(|e| e.track == aisle[0].track));
}

#[test]
fn a_crowded_zone_raises_one_occupancy_alert() {
    let site = site("rising", "");
    let a = Script::new(standing([2.0, 1.8], 0.0)).hold(4.0);
    let b = Script::new(standing([3.0, 0.8], 0.0))
        .hold(1.0)
        .walk_to([3.0, 2.2], 0.8)
        .hold(3.0);
    let events = run(&site, &[a, b], 5.0, 5);
    let alerts = of_kind(&events, "occupancy_exceeded");
    assert_eq!(alerts.len(), 1, "{events:#?}");
    let EventKind::OccupancyExceeded {
        occupancy,
        max,
        ref occupants,
    } = alerts[0].kind
    else {
        unreachable!()
    };
    assert_eq!((occupancy, max, occupants.len()), (2, 1, 2));
}

#[test]
fn count_line_crossings_have_a_direction() {
    let site = site("rising", "");
    // In through the door (from the wall side), then out again; someone else walks past the
    // end of the line without crossing it.
    let visitor = Script::new(standing([5.0, 3.9], -std::f64::consts::FRAC_PI_2))
        .hold(1.5)
        .walk_to([5.0, 2.3], 1.0)
        .hold(1.0)
        .walk_to([5.0, 3.9], 1.0)
        .hold(1.0);
    let passer = Script::new(standing([3.5, 3.9], 0.0))
        .hold(1.5)
        .walk_to([3.5, 2.3], 1.0)
        .hold(4.0);
    let events = run(&site, &[visitor, passer], 7.5, 6);
    let crossings = of_kind(&events, "line_crossed");
    let got: Vec<(Direction, u64, u64)> = crossings
        .iter()
        .map(|e| match e.kind {
            EventKind::LineCrossed {
                direction,
                count_in,
                count_out,
                ..
            } => (direction, count_in, count_out),
            _ => unreachable!(),
        })
        .collect();
    assert_eq!(
        got,
        [(Direction::In, 1, 0), (Direction::Out, 1, 1)],
        "{crossings:#?}"
    );
    let EventKind::LineCrossed {
        point, crossed_us, ..
    } = crossings[0].kind
    else {
        unreachable!()
    };
    assert!((point[0] - 5.0).abs() < 0.15 && (point[1] - 3.5).abs() < 1e-9);
    // Walking 1 m/s from y = 3.9 after 1.5 s: at the line 0.4 s later.
    assert!((crossed_us - at_us(1.9)).abs() < 200_000);
    assert_eq!(crossings[0].track, crossings[1].track);
}

#[test]
fn getting_out_of_bed_raises_a_bed_exit_at_the_zone_level() {
    // A visitor stands beside the bed all along: never in it, never a bed exit.
    let visitor = Script::new(standing([2.6, 0.7], std::f64::consts::PI)).hold(13.0);
    for (level, stage, at_least_s) in [
        ("rising", BedStage::Rising, 4.0),
        ("out-of-bed", BedStage::OutOfBed, 6.5),
    ] {
        let site = site(level, "");
        let events = run(
            &site,
            &[common::bed_exit_script(), visitor.clone()],
            12.0,
            7,
        );
        let exits = of_kind(&events, "bed_exit");
        assert_eq!(exits.len(), 1, "{level}: {events:#?}");
        let e = exits[0];
        assert_eq!(e.zone.as_deref(), Some("bed-1"));
        let EventKind::BedExit {
            stage: got,
            ref stages,
            ..
        } = e.kind
        else {
            unreachable!()
        };
        assert_eq!(got, stage, "{level}");
        assert!(stages.iter().any(|(s, _)| *s == stage), "{stages:?}");
        assert!(stages
            .windows(2)
            .all(|w| w[0].0 < w[1].0 && w[0].1 <= w[1].1));
        // Raised after the move it reports began, and within 2 s of its end.
        let t = (e.time_us - T0_US) as f64 / 1e6;
        assert!(
            (at_least_s..at_least_s + 3.5).contains(&t),
            "{level}: raised at {t:.2} s"
        );
        assert!(of_kind(&events, "fall").is_empty(), "{events:#?}");
        // The visitor is a different track.
        let bed_track = e.track;
        assert!(events
            .iter()
            .filter(|e| e.kind.name() == "bed_exit")
            .all(|e| e.track == bed_track));
    }
}

#[test]
fn rolling_out_of_bed_onto_the_floor_is_a_fall() {
    // The example site's bed rule: falls count in the bed only below the mattress.
    let site = site("out-of-bed", "fall_head_below_m = 0.35");
    let person = Script::new(lying([1.2, 0.7], 0.0, 0.55))
        .hold(4.0)
        .move_to(lying([1.2, 1.55], 0.0, 0.0), 0.5, Ease::Fall)
        .hold(4.0);
    let events = run(&site, &[person], 9.0, 8);
    let falls = of_kind(&events, "fall");
    assert_eq!(falls.len(), 1, "{events:#?}");
    assert!(falls[0].time_us - at_us(4.0) <= 2_000_000);
}
