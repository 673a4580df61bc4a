//! The suite's figures from its scenarios' results: one table for people, one JSON document
//! for machines, and the check of figures against floors recorded earlier.

use std::fmt::Write as _;

use serde::{Deserialize, Serialize};

use super::scenario::TruthKind;
use super::score::ScenarioResult;

/// Alarm figures of one kind of event.
#[derive(Debug, Clone, Copy, Default, PartialEq, Serialize)]
pub struct AlarmFigures {
    /// True events.
    pub truths: u64,
    /// True events alarmed in time.
    pub hits: u64,
    /// Alarms of this kind that met no true event.
    pub false_alarms: u64,
    /// hits / truths.
    pub recall: Option<f64>,
    /// hits / (hits + false alarms).
    pub precision: Option<f64>,
    /// Seconds from the measured moment to the alarm: median, 95th percentile, worst.
    pub latency_median_s: Option<f64>,
    /// ...
    pub latency_p95_s: Option<f64>,
    /// ...
    pub latency_max_s: Option<f64>,
}

/// The suite's figures.
#[derive(Debug, Clone, Default, PartialEq, Serialize)]
pub struct SuiteFigures {
    /// Scenarios run.
    pub scenarios: usize,
    /// Frames each unit processed per second (the lowest of the scenarios).
    pub unit_hz: f64,
    /// Unit-hours simulated (units × seconds with people).
    pub unit_hours: f64,
    /// Person-hours in view.
    pub person_hours: f64,
    /// Multiple-object tracking accuracy over all samples.
    pub mota: Option<f64>,
    /// Mean floor distance of paired tracks, m.
    pub motp_m: Option<f64>,
    /// Identity F1 over all scenarios (each scenario paired on its own).
    pub idf1: Option<f64>,
    /// Identity switches per person-hour.
    pub id_switches_per_person_hour: Option<f64>,
    /// False tracks per unit-hour.
    pub false_tracks_per_unit_hour: Option<f64>,
    /// Fused mean joint error where 2+ units see the person, m.
    pub fused_error_m: Option<f64>,
    /// The best single view's, for the same people and moments, m.
    pub best_single_error_m: Option<f64>,
    /// fused / best single.
    pub fused_over_best_single: Option<f64>,
    /// Falls.
    pub falls: AlarmFigures,
    /// Bed exits (latency negative = before standing; the lead time is its negation).
    pub bed_exits: AlarmFigures,
    /// Fall and bed-exit alarms that met no true event, per 24 unit-hours.
    pub false_alarms_per_24_unit_hours: Option<f64>,
}

fn quantile(sorted: &[f64], q: f64) -> Option<f64> {
    if sorted.is_empty() {
        return None;
    }
    // Nearest rank.
    let k = ((q * sorted.len() as f64).ceil() as usize).clamp(1, sorted.len());
    Some(sorted[k - 1])
}

fn alarms(results: &[ScenarioResult], kind: TruthKind, name: &str) -> AlarmFigures {
    let mut lat: Vec<f64> = Vec::new();
    let mut f = AlarmFigures::default();
    for r in results {
        for e in r.events.iter().filter(|e| e.kind == kind) {
            f.truths += 1;
            if let Some(a) = e.alarm_after_s {
                f.hits += 1;
                lat.push(a);
            }
        }
        f.false_alarms += r.false_alarms.iter().filter(|a| a.kind == name).count() as u64;
    }
    lat.sort_by(f64::total_cmp);
    let ratio = |n: u64, d: u64| (d > 0).then(|| n as f64 / d as f64);
    f.recall = ratio(f.hits, f.truths);
    f.precision = ratio(f.hits, f.hits + f.false_alarms);
    f.latency_median_s = quantile(&lat, 0.5);
    f.latency_p95_s = quantile(&lat, 0.95);
    f.latency_max_s = lat.last().copied();
    f
}

/// The figures of `results`.
pub fn figures(results: &[ScenarioResult]) -> SuiteFigures {
    let sum = |f: &dyn Fn(&ScenarioResult) -> f64| results.iter().map(f).sum::<f64>();
    let objects = sum(&|r| r.mot.objects as f64);
    let hypotheses = sum(&|r| r.mot.hypotheses as f64);
    let errors = sum(&|r| (r.mot.misses + r.mot.false_positives + r.mot.switches) as f64);
    let matches = sum(&|r| r.mot.matches as f64);
    let distance = sum(&|r| {
        if r.mot.matches > 0 {
            r.mot.motp * r.mot.matches as f64
        } else {
            0.0
        }
    });
    let idtp = sum(&|r| r.mot.idtp as f64);
    let unit_hours = sum(&|r| r.units as f64 * r.seconds) / 3600.0;
    let person_hours = sum(&|r| r.person_seconds) / 3600.0;
    let fused = sum(&|r| r.fused.sum_m);
    let fused_n = sum(&|r| r.fused.n as f64);
    let single = sum(&|r| r.best_single.sum_m);
    let single_n = sum(&|r| r.best_single.n as f64);
    let false_alarms = sum(&|r| r.false_alarms.len() as f64);
    let per = |n: f64, d: f64| (d > 0.0).then(|| n / d);
    let fused_error_m = per(fused, fused_n);
    let best_single_error_m = per(single, single_n);
    SuiteFigures {
        scenarios: results.len(),
        unit_hz: results
            .iter()
            .map(|r| r.unit_hz)
            .fold(f64::INFINITY, f64::min),
        unit_hours,
        person_hours,
        mota: per(objects - errors, objects),
        motp_m: per(distance, matches),
        idf1: per(2.0 * idtp, objects + hypotheses),
        id_switches_per_person_hour: per(sum(&|r| r.mot.switches as f64), person_hours),
        false_tracks_per_unit_hour: per(sum(&|r| r.false_tracks as f64), unit_hours),
        fused_error_m,
        best_single_error_m,
        fused_over_best_single: fused_error_m
            .zip(best_single_error_m)
            .and_then(|(f, s)| per(f, s)),
        falls: alarms(results, TruthKind::Fall, "fall"),
        bed_exits: alarms(results, TruthKind::BedExit, "bed_exit"),
        false_alarms_per_24_unit_hours: per(24.0 * false_alarms, unit_hours),
    }
}

fn opt(v: Option<f64>, scale: f64, digits: usize) -> String {
    v.map_or_else(|| "-".to_string(), |x| format!("{:.*}", digits, x * scale))
}

/// The figures as a table (Markdown).
pub fn table(f: &SuiteFigures) -> String {
    let mut s = String::new();
    let _ = writeln!(
        s,
        "{} scenarios, {:.2} unit-hours at {} frames per unit-second, {:.2} person-hours in view\n",
        f.scenarios, f.unit_hours, f.unit_hz, f.person_hours
    );
    let _ = writeln!(s, "| figure | value |\n|---|---:|");
    let rows = [
        ("MOTA (%)", opt(f.mota, 100.0, 1)),
        ("MOTP (floor distance, cm)", opt(f.motp_m, 100.0, 1)),
        ("IDF1 (%)", opt(f.idf1, 100.0, 1)),
        (
            "id switches per person-hour",
            opt(f.id_switches_per_person_hour, 1.0, 2),
        ),
        (
            "false tracks per unit-hour",
            opt(f.false_tracks_per_unit_hour, 1.0, 2),
        ),
        (
            "fused joint error, 2+ views (cm)",
            opt(f.fused_error_m, 100.0, 1),
        ),
        (
            "best single view, same people and moments (cm)",
            opt(f.best_single_error_m, 100.0, 1),
        ),
        (
            "fused / best single view",
            opt(f.fused_over_best_single, 1.0, 3),
        ),
        ("falls: recall (%)", opt(f.falls.recall, 100.0, 1)),
        ("falls: precision (%)", opt(f.falls.precision, 100.0, 1)),
        (
            "falls: latency after landing, median / p95 (s)",
            format!(
                "{} / {}",
                opt(f.falls.latency_median_s, 1.0, 2),
                opt(f.falls.latency_p95_s, 1.0, 2)
            ),
        ),
        ("bed exits: recall (%)", opt(f.bed_exits.recall, 100.0, 1)),
        (
            "bed exits: precision (%)",
            opt(f.bed_exits.precision, 100.0, 1),
        ),
        (
            "bed exits: lead before standing, median / p95-worst (s)",
            format!(
                "{} / {}",
                opt(f.bed_exits.latency_median_s, -1.0, 2),
                opt(f.bed_exits.latency_p95_s, -1.0, 2)
            ),
        ),
        (
            "false alarms per 24 unit-hours",
            opt(f.false_alarms_per_24_unit_hours, 1.0, 1),
        ),
    ];
    for (k, v) in rows {
        let _ = writeln!(s, "| {k} | {v} |");
    }
    let _ = writeln!(
        s,
        "\n(falls: {} true, {} alarmed, {} false alarms; bed exits: {} true, {} alarmed, {} false alarms)",
        f.falls.truths, f.falls.hits, f.falls.false_alarms, f.bed_exits.truths, f.bed_exits.hits, f.bed_exits.false_alarms
    );
    s
}

/// One line per scenario (for the log as the suite runs).
pub fn line(r: &ScenarioResult) -> String {
    let events: Vec<String> = r
        .events
        .iter()
        .map(|e| match e.alarm_after_s {
            Some(a) => format!("{:?} {a:+.2} s", e.kind),
            None => format!("{:?} MISSED", e.kind),
        })
        .collect();
    format!(
        "{:<24} {} units {} people {:>5.1} s: MOTA {:>6.1} % IDF1 {:>5.1} % switches {} false tracks {} fused {} / best single {} cm; events [{}]; false alarms {}",
        r.name,
        r.units,
        r.people,
        r.seconds,
        r.mot.mota * 100.0,
        r.mot.idf1 * 100.0,
        r.mot.switches,
        r.false_tracks,
        opt(r.fused.mean(), 100.0, 1),
        opt(r.best_single.mean(), 100.0, 1),
        events.join(", "),
        r.false_alarms.len(),
    )
}

/// Floors the suite's figures must not fall below (or ceilings they must not rise above),
/// as recorded with a result; absent entries are not checked.
#[derive(Debug, Clone, Default, PartialEq, Deserialize, Serialize)]
#[serde(deny_unknown_fields)]
pub struct Floors {
    /// Lowest MOTA.
    pub mota: Option<f64>,
    /// Lowest IDF1.
    pub idf1: Option<f64>,
    /// Lowest fall recall.
    pub fall_recall: Option<f64>,
    /// Lowest bed-exit recall.
    pub bed_exit_recall: Option<f64>,
    /// Highest fused / best single view.
    pub fused_over_best_single: Option<f64>,
    /// Highest number of false alarms in the run.
    pub false_alarms: Option<u64>,
}

/// What falls short of `floors`, one line each (empty: all met).
pub fn check(f: &SuiteFigures, floors: &Floors) -> Vec<String> {
    let mut bad = Vec::new();
    let mut low = |name: &str, v: Option<f64>, floor: Option<f64>| {
        if let Some(floor) = floor {
            if v.is_none_or(|v| v < floor) {
                bad.push(format!("{name} {v:?} is below the recorded floor {floor}"));
            }
        }
    };
    low("MOTA", f.mota, floors.mota);
    low("IDF1", f.idf1, floors.idf1);
    low("fall recall", f.falls.recall, floors.fall_recall);
    low(
        "bed-exit recall",
        f.bed_exits.recall,
        floors.bed_exit_recall,
    );
    if let Some(c) = floors.fused_over_best_single {
        if f.fused_over_best_single.is_none_or(|v| v > c) {
            bad.push(format!(
                "fused / best single {:?} is above the recorded ceiling {c}",
                f.fused_over_best_single
            ));
        }
    }
    if let Some(c) = floors.false_alarms {
        let n = f.falls.false_alarms + f.bed_exits.false_alarms;
        if n > c {
            bad.push(format!("{n} false alarms, more than the recorded {c}"));
        }
    }
    bad
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::ward_eval::mot::MotSummary;
    use crate::ward_eval::score::{ErrorSum, EventOutcome, FalseAlarm};

    fn result(units: usize, seconds: f64) -> ScenarioResult {
        ScenarioResult {
            name: "x-1".into(),
            family: "x",
            units,
            people: 1,
            seconds,
            unit_hz: 10.0,
            mot: MotSummary::default(),
            person_seconds: 0.0,
            false_tracks: 0,
            fused: ErrorSum::default(),
            best_single: ErrorSum::default(),
            events: Vec::new(),
            false_alarms: Vec::new(),
            view_joints: Vec::new(),
        }
    }

    #[test]
    fn figures_pool_the_scenarios_and_the_check_names_what_falls_short() {
        let mut a = result(2, 1800.0);
        a.mot = MotSummary {
            objects: 100,
            hypotheses: 90,
            matches: 88,
            switches: 2,
            misses: 12,
            false_positives: 2,
            motp: 0.1,
            idtp: 80,
            ..MotSummary::default()
        };
        a.person_seconds = 1800.0;
        a.fused = ErrorSum {
            sum_m: 10.0,
            n: 100,
        };
        a.best_single = ErrorSum {
            sum_m: 20.0,
            n: 100,
        };
        a.events = vec![
            EventOutcome {
                kind: TruthKind::Fall,
                alarm_after_s: Some(1.0),
            },
            EventOutcome {
                kind: TruthKind::Fall,
                alarm_after_s: None,
            },
            EventOutcome {
                kind: TruthKind::BedExit,
                alarm_after_s: Some(-2.0),
            },
        ];
        let mut b = result(1, 3600.0);
        b.mot = MotSummary {
            objects: 100,
            hypotheses: 100,
            matches: 100,
            motp: 0.2,
            idtp: 100,
            ..MotSummary::default()
        };
        b.person_seconds = 1800.0;
        b.false_tracks = 3;
        b.false_alarms = vec![FalseAlarm {
            kind: "fall",
            at_s: 3.0,
            detail: String::new(),
        }];
        let f = figures(&[a, b]);
        assert!((f.unit_hours - 2.0).abs() < 1e-12);
        assert!((f.person_hours - 1.0).abs() < 1e-12);
        assert!((f.mota.unwrap() - (1.0 - 16.0 / 200.0)).abs() < 1e-12);
        assert!((f.motp_m.unwrap() - (8.8 + 20.0) / 188.0).abs() < 1e-12);
        assert!((f.idf1.unwrap() - 360.0 / 390.0).abs() < 1e-12);
        assert!((f.id_switches_per_person_hour.unwrap() - 2.0).abs() < 1e-12);
        assert!((f.false_tracks_per_unit_hour.unwrap() - 1.5).abs() < 1e-12);
        assert!((f.fused_over_best_single.unwrap() - 0.5).abs() < 1e-12);
        assert_eq!(
            (f.falls.truths, f.falls.hits, f.falls.false_alarms),
            (2, 1, 1)
        );
        assert_eq!(f.falls.recall, Some(0.5));
        assert_eq!(f.falls.precision, Some(0.5));
        assert_eq!(f.bed_exits.latency_median_s, Some(-2.0));
        assert!((f.false_alarms_per_24_unit_hours.unwrap() - 12.0).abs() < 1e-12);

        assert!(check(&f, &Floors::default()).is_empty());
        let floors = Floors {
            mota: Some(0.95),
            fall_recall: Some(0.5),
            false_alarms: Some(0),
            ..Floors::default()
        };
        let bad = check(&f, &floors);
        assert_eq!(bad.len(), 2, "{bad:?}");
        assert!(
            bad[0].starts_with("MOTA") && bad[1].contains("false alarms"),
            "{bad:?}"
        );
    }
}
