//! CLEAR-MOT and IDF1 (`tools::ward_eval::mot`) against py-motmetrics on a stored fixture
//! (tools/tests/fixtures/mot/: the sequence, the values py-motmetrics 1.4.0 computed, and the
//! script that made them).

use serde_json::Value;
use tools::ward_eval::mot::{MotAccumulator, MotFrame};

fn positions(v: &Value) -> Vec<(u64, [f64; 2])> {
    v.as_array()
        .unwrap()
        .iter()
        .map(|e| {
            let e = e.as_array().unwrap();
            (
                e[0].as_u64().unwrap(),
                [e[1].as_f64().unwrap(), e[2].as_f64().unwrap()],
            )
        })
        .collect()
}

#[test]
fn clear_mot_and_idf1_match_py_motmetrics_on_the_fixture() {
    let fixture: Value = serde_json::from_str(include_str!("fixtures/mot/clear_mot.json")).unwrap();
    let threshold = fixture["threshold"].as_f64().unwrap();
    let mut acc = MotAccumulator::new();
    for f in fixture["frames"].as_array().unwrap() {
        acc.update(&MotFrame::from_positions(
            &positions(&f["objects"]),
            &positions(&f["hypotheses"]),
            threshold,
        ));
    }
    let s = acc.summary();
    let e = &fixture["expected"];
    let n = |k: &str| e[k].as_f64().unwrap();
    let counts = [
        ("num_frames", s.frames),
        ("num_objects", s.objects),
        ("num_predictions", s.hypotheses),
        // py-motmetrics counts switches apart from its matches.
        ("num_matches", s.matches - s.switches),
        ("num_switches", s.switches),
        ("num_misses", s.misses),
        ("num_false_positives", s.false_positives),
        ("idtp", s.idtp),
        ("idfp", s.idfp),
        ("idfn", s.idfn),
        ("num_unique_objects", s.unique_objects),
    ];
    for (k, v) in counts {
        assert_eq!(v as f64, n(k), "{k}: {s:?}");
    }
    for (k, v) in [
        ("mota", s.mota),
        ("motp", s.motp),
        ("idf1", s.idf1),
        ("idp", s.idp),
        ("idr", s.idr),
    ] {
        assert!((v - n(k)).abs() < 1e-12, "{k}: {v} against {}: {s:?}", n(k));
    }
    // The fixture exercises every kind of error.
    assert!(
        s.switches >= 3 && s.misses > 0 && s.false_positives > 0,
        "{s:?}"
    );
}
