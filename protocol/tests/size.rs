//! Frame sizes: the figures the format promises.

use crate::common;

use common::*;
use postcard::experimental::max_size::MaxSize;
use protocol::*;

/// A 2.0 m person lying on the floor diagonally under a ceiling unit, arms stretched overhead:
/// joints spread over 2.3 m in the image plane (the widest human packing in practice).
fn lying_diagonal_person() -> Person {
    let mut p = standing_person(2);
    for pt in p.joints.0.iter_mut() {
        let [x, y, _] = *pt;
        // Stretch to 2 m stature, rotate 45 degrees in the floor plane, floor 2.9 m away.
        let (x, y) = (f32::from(x) * 1.15, f32::from(y) * 1.15);
        let c = std::f32::consts::FRAC_1_SQRT_2;
        *pt = [((x - y) * c) as i16, ((x + y) * c) as i16, 2850];
    }
    p.joints.0[Joint::RHand.index()] = [-1020, 980, 2830];
    p.joints.0[Joint::LHand.index()] = [-700, 1150, 2840];
    p
}

#[test]
fn one_person_frame_fits_128_bytes() {
    let year_us = 365 * 24 * 3_600_000_000u64;
    let cases = [
        ("standing, front view, 3 m", standing_person(0)),
        ("arms raised, top view", arms_up_person()),
        (
            "2 m tall, lying diagonally, arms overhead, top view",
            lying_diagonal_person(),
        ),
    ];
    for (name, person) in cases {
        for (uptime, capture_us) in [("1 week", 7 * 24 * 3_600_000_000u64), ("1 year", year_us)] {
            let mut s = skeletons(&[person]);
            s.capture_us = capture_us;
            let frame = seal_uplink(&Uplink::Skeletons(s), 1);
            println!(
                "sealed one-person Skeletons frame, all joints visible, {name}, uptime {uptime}: {} bytes",
                frame.len()
            );
            assert!(frame.len() <= 128, "{name}: {} bytes", frame.len());
        }
    }
}

#[test]
fn largest_frames_fit_one_datagram() {
    // Also a compile-time assertion in lib.rs; printed here for the record.
    println!(
        "largest uplink frame {MAX_UPLINK_FRAME} bytes, largest downlink frame \
         {MAX_DOWNLINK_FRAME} bytes, limit {MAX_UDP_PAYLOAD}; Uplink payload <= {} bytes",
        Uplink::POSTCARD_MAX_SIZE
    );
    let mut p = standing_person(0);
    // Offsets from the torso of -32768 and +32767 need the full 16 bits on every axis.
    for (j, pt) in p.joints.0.iter_mut().enumerate() {
        *pt = if j % 2 == 0 {
            [i16::MIN; 3]
        } else {
            [i16::MAX; 3]
        };
    }
    p.joints.0[Joint::Torso.index()] = [0; 3];
    let mut s = skeletons(&[p; MAX_PEOPLE]);
    s.capture_us = u64::MAX;
    s.latency_us = u32::MAX;
    let f = seal_uplink(&Uplink::Skeletons(s), u32::MAX);
    println!("measured worst-case frame: {} bytes", f.len());
    // The compile-time bound is tight: the worst frame is exactly that long.
    assert_eq!(f.len(), MAX_UPLINK_FRAME);
}
