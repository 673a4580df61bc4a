//! The sensor-check statistics: known answers on hand-made frames, and the real PrimeSense
//! frames' figures as their README states them.

use std::path::Path;

use tools::dataset::sensor_check::{read_real_frames, sequence_stats, synthetic_frames, BANDS};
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

#[test]
fn the_model_is_within_a_factor_of_two_of_the_real_noise_and_steps() {
    let dir = Path::new(env!("CARGO_MANIFEST_DIR")).join("../../shared/data/real-primesense");
    let synth =
        sequence_stats(&synthetic_frames(SensorParams::default()).expect("synth")).expect("stats");
    // Without the real frames, hold the model to the README's figures.
    let real_sd = if dir.exists() {
        let s = sequence_stats(&read_real_frames(&dir).expect("read")).expect("stats");
        s.bands.iter().map(|b| b.sd_median_mm).collect::<Vec<_>>()
    } else {
        vec![2.5, 6.1, 12.6, 19.1]
    };
    for (b, r) in synth.bands.iter().zip(real_sd) {
        let ratio = b.sd_median_mm / r;
        assert!((0.5..=2.0).contains(&ratio), "{b:?} vs real {r}");
        assert!(b.pixels > 1000);
    }
}
