//! The sensor-check statistics: known answers on hand-made frames, and the real PrimeSense
//! frames' figures as their README states them.

use std::path::Path;

use tools::dataset::sensor_check::{
    people_missing, read_real_frames, sequence_stats, synthetic_frames, BANDS,
};
use tools::world::camera::View;
use tools::world::sensor::SensorParams;

#[test]
fn statistics_of_hand_made_frames_are_exact() {
    // Four pixels: 1000/1002/1004 mm (sd 2), 1500 constant (sd 0), one missing in frame 2,
    // one always missing.
    let frames = vec![
        vec![1000u16, 1500, 700, 0],
        vec![1002, 1500, 0, 0],
        vec![1004, 1500, 700, 0],
    ];
    let s = sequence_stats(&frames).expect("stats");
    assert_eq!(s.bands.len(), BANDS.len());
    let b1 = &s.bands[1];
    assert_eq!(b1.pixels, 1);
    assert!((b1.sd_median_mm - 2.0).abs() < 1e-6);
    assert!((b1.step_mm - 2.0).abs() < 1e-6);
    assert_eq!(s.bands[2].pixels, 1);
    assert_eq!(s.bands[2].sd_median_mm, 0.0);
    assert_eq!(s.bands[0].pixels, 0);
    assert!((s.missing_share - 4.0 / 12.0).abs() < 1e-6);
    assert!((s.flicker_share - 0.25).abs() < 1e-6);
    assert!(sequence_stats(&frames[..1]).is_err());
    assert!(sequence_stats(&[vec![1], vec![1, 2]]).is_err());
}

#[test]
fn real_frames_give_the_readmes_figures() {
    let dir = Path::new(env!("CARGO_MANIFEST_DIR")).join("../../shared/data/real-primesense");
    if !dir.exists() {
        println!("skipped: {} is not here", dir.display());
        return;
    }
    let s = sequence_stats(&read_real_frames(&dir).expect("read")).expect("stats");
    let want_sd = [2.5f32, 6.1, 12.6, 19.1];
    let want_step = [2.0f32, 3.0, 5.5, 8.0];
    for ((b, sd), step) in s.bands.iter().zip(want_sd).zip(want_step) {
        assert!((b.sd_median_mm - sd).abs() < 0.3, "{b:?}");
        assert!((b.step_mm - step).abs() <= 0.5, "{b:?}");
    }
    assert!((s.missing_share - 0.116).abs() < 0.005);
}

/// The real frames' median and 90th percentile temporal sd per band; without the frames, the
/// README's figures.
fn real_sd() -> Vec<(f32, f32)> {
    let dir = Path::new(env!("CARGO_MANIFEST_DIR")).join("../../shared/data/real-primesense");
    if dir.exists() {
        let s = sequence_stats(&read_real_frames(&dir).expect("read")).expect("stats");
        s.bands
            .iter()
            .map(|b| (b.sd_median_mm, b.sd_p90_mm))
            .collect()
    } else {
        vec![(2.5, 4.4), (6.1, 15.7), (12.6, 30.1), (19.1, 68.2)]
    }
}

#[test]
fn the_model_is_within_1_3x_of_the_real_noise_per_band() {
    // Sensor model rev 2; rev 1 (the default, synthetic-v2's, frozen) stays within 2x.
    for (params, limit) in [
        (SensorParams::rev2(), 1.3f32),
        (SensorParams::synthetic_v2(), 2.0),
    ] {
        let synth = sequence_stats(&synthetic_frames(params).expect("synth")).expect("stats");
        for (b, (r, _)) in synth.bands.iter().zip(real_sd()) {
            let ratio = b.sd_median_mm / r;
            assert!(
                (1.0 / limit..=limit).contains(&ratio),
                "{b:?} vs real {r}, limit {limit}"
            );
            assert!(b.pixels > 1000);
        }
    }
}

#[test]
fn rev_2_has_a_heavier_noise_tail_than_rev_1() {
    // Real p90 / median is 1.7-3.6 per band; rev 1's uniform noise gives about 1.9-2.0. Rev 2
    // is nearer the real ratio in the three bands from 0.8 m (below, the real frames' 2 mm
    // steps squash their tail; the model quantises at 1 mm there).
    let tail = |p: SensorParams| -> Vec<f32> {
        sequence_stats(&synthetic_frames(p).expect("synth"))
            .expect("stats")
            .bands
            .iter()
            .map(|b| b.sd_p90_mm / b.sd_median_mm)
            .collect()
    };
    let (t2, t1) = (
        tail(SensorParams::rev2()),
        tail(SensorParams::synthetic_v2()),
    );
    for (i, (r_med, r_p90)) in real_sd().into_iter().enumerate().skip(1) {
        let real = r_p90 / r_med;
        assert!(
            (t2[i] - real).abs() < (t1[i] - real).abs(),
            "band {i}: rev 2 {} rev 1 {} real {real}",
            t2[i],
            t1[i]
        );
        assert!(t2[i] > 2.2, "band {i}: {}", t2[i]);
    }
}

#[test]
fn rev_2_loses_readings_on_people_and_rev_1_as_before() {
    for view in [View::Top, View::Side] {
        let r2 = people_missing(view, SensorParams::rev2(), 12).expect("rev 2");
        let r1 = people_missing(view, SensorParams::synthetic_v2(), 12).expect("rev 1");
        assert_eq!(r2.frames, 12);
        // Dark hair and clothes: more holes on the subject, most of all on the head.
        assert!(r2.person_share > r1.person_share, "{view:?} {r2:?} {r1:?}");
        assert!(
            r2.head_share > 2.0 * r1.head_share,
            "{view:?} {r2:?} {r1:?}"
        );
        assert!(
            r2.frame_share > r1.frame_share && r2.frame_share < 0.4,
            "{r2:?}"
        );
    }
}
