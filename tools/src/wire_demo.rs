//! The wire-protocol demo: one simulated unit and a receiving host on UDP loopback.
//!
//! The unit (the shipped `edge::session::UnitSession`) seals `Hello`, a stream of `Skeletons`
//! and a `Status`, answers the host's clock requests, and an attacker on the same network replays and forges frames. The host opens
//! every datagram with its keyring, counts what it refuses and why, and estimates the unit's
//! clock offset from the NTP-style exchange. This stands in as the main command until the
//! simulated site (`tools demo`) exists.

use std::collections::{BTreeMap, HashMap};
use std::net::UdpSocket;
use std::time::{Duration, Instant};

use anyhow::{Context, Result};
use edge::session::{SessionConfig, UnitCounters, UnitSession};
use protocol::{
    open_frame, Direction, Downlink, Hello, Intrinsics, Joints, ModelFamily, ModelVersion, Peer,
    Person, Sealer, SemVer, SensorState, TimeRequest, TimeSample, UnitId, UnitKey, Uplink,
    VisibilityMask, JOINT_COUNT, MAX_UDP_PAYLOAD,
};
use rand::RngCore;

/// What the demo measured.
#[derive(Debug, Default)]
pub struct WireDemoReport {
    /// Frames opened and accepted, by message kind.
    pub accepted: BTreeMap<&'static str, u32>,
    /// Datagrams refused, by reason.
    pub refused: BTreeMap<String, u32>,
    /// Sizes of the sealed one-person `Skeletons` frames, bytes.
    pub skeleton_frame_bytes: Vec<usize>,
    /// Clock offset estimates of the unit (unit minus host) and the round-trip delay of each
    /// exchange, microseconds.
    pub offsets_us: Vec<(i64, i64)>,
}

/// A standing person 3 m in front of the unit, walking along X at `x_mm`.
fn walking_person(x_mm: i16) -> Person {
    const STANDING: [[i16; 3]; JOINT_COUNT] = [
        [0, 620, 3000],
        [0, 420, 3000],
        [-180, 410, 3000],
        [180, 410, 3000],
        [-230, 140, 3000],
        [230, 140, 3000],
        [-250, -120, 2980],
        [250, -120, 2980],
        [0, 120, 3000],
        [-100, -180, 3000],
        [100, -180, 3000],
        [-110, -590, 3000],
        [110, -590, 3000],
        [-120, -990, 3020],
        [120, -990, 3020],
    ];
    let mut j = STANDING;
    for p in &mut j {
        p[0] = p[0].saturating_add(x_mm);
    }
    Person {
        index: 0,
        joints: Joints(j),
        visible: VisibilityMask::ALL,
        confidence: [200; JOINT_COUNT],
        score: 230,
    }
}

fn micros_since(t0: Instant) -> u64 {
    u64::try_from(t0.elapsed().as_micros()).unwrap_or(u64::MAX)
}

/// Runs the demo with `frames` skeleton frames and a unit clock `unit_clock_ahead_us` ahead.
///
/// # Errors
/// Socket errors on loopback.
pub fn run(frames: u32, unit_clock_ahead_us: u64) -> Result<WireDemoReport> {
    // A fresh key per run: the demo's unit keeps no epoch file, and a fixed key with a fixed
    // epoch would repeat nonces from run to run.
    let mut key_bytes = [0u8; 32];
    rand::rng().fill_bytes(&mut key_bytes);
    let key = UnitKey::from_bytes(key_bytes);
    let unit_id = UnitId(1);
    let host = UdpSocket::bind("127.0.0.1:0").context("binding the host socket")?;
    let unit = UdpSocket::bind("127.0.0.1:0").context("binding the unit socket")?;
    host.set_read_timeout(Some(Duration::from_millis(500)))?;
    unit.set_read_timeout(Some(Duration::from_millis(500)))?;
    let host_addr = host.local_addr()?;
    let unit_addr = unit.local_addr()?;

    // Both clocks start now; the unit's reads `unit_clock_ahead_us` more.
    let t0 = Instant::now();
    let unit_clock = || micros_since(t0) + unit_clock_ahead_us;
    let host_clock = || micros_since(t0);

    let mut report = WireDemoReport::default();
    let mut host_sealer = Sealer::<Downlink>::new(key.clone(), unit_id, 1);
    let mut keyring: HashMap<UnitId, Peer> = HashMap::new();
    keyring.insert(unit_id, Peer::new(&key, Direction::Uplink));

    // The unit: the shipped session logic, as the edge pipeline drives it.
    let hello = Hello {
        firmware: SemVer {
            major: 0,
            minor: 1,
            patch: 0,
        },
        model: ModelVersion {
            family: ModelFamily::NONE,
            weights_digest: 0,
        },
        intrinsics: Intrinsics {
            fx: 285.71,
            fy: 285.71,
            cx: 160.0,
            cy: 120.0,
            width: 320,
            height: 240,
        },
        nominal_fps: 30,
    };
    let mut outgoing = Vec::new();
    let mut session = UnitSession::start(
        SessionConfig {
            unit: unit_id,
            key: key.clone(),
            hello,
            hello_every_us: u64::MAX,
            status_every_us: u64::MAX,
        },
        1,
        unit_clock(),
        &mut outgoing,
    );
    for i in 0..frames {
        let x = i16::try_from(i * 20).unwrap_or(i16::MAX);
        let before = outgoing.len();
        session.skeletons(unit_clock(), 25_000, &[walking_person(x)], &mut outgoing);
        report
            .skeleton_frame_bytes
            .extend(outgoing[before..].iter().map(Vec::len));
    }
    let counters = UnitCounters {
        frames_captured: u64::from(frames),
        frames_dropped: 0,
        frames_done: u64::from(frames),
        sensor: SensorState::STREAMING,
        temperature_decidegc: None,
    };
    session.status(unit_clock(), &counters, &mut outgoing);
    // The attacker: a replay of frame 1 and a frame forged under a guessed key.
    let replay = outgoing.get(1).cloned();
    let mut forger = Sealer::<Uplink>::new(UnitKey::from_bytes([0x55; 32]), unit_id, 43);
    let forged = forger.seal_to_vec(&Uplink::Hello(hello))?;
    outgoing.extend(replay);
    outgoing.push(forged);
    outgoing.push(b"not a frame at all".to_vec());

    let mut buf = [0u8; 2048];
    for f in &outgoing {
        unit.send_to(f, host_addr)?;
        let (n, _) = host.recv_from(&mut buf)?;
        tally(
            &mut report,
            open_frame::<Uplink, _>(&mut keyring, &buf[..n]),
        );
    }

    // Clock exchanges: the host asks, the unit answers, the host stamps arrival.
    for _ in 0..5 {
        let t1 = host_clock();
        let req = host_sealer.seal_to_vec(&Downlink::TimeRequest(TimeRequest { origin_us: t1 }))?;
        host.send_to(&req, unit_addr)?;
        let (n, from) = unit.recv_from(&mut buf)?;
        let t2 = unit_clock();
        let mut answers = Vec::new();
        session.downlink(&buf[..n], t2, unit_clock(), &mut answers);
        for a in answers {
            unit.send_to(&a, from)?;
        }
        let (n, _) = host.recv_from(&mut buf)?;
        let t4 = host_clock();
        if let Ok(f) = open_frame::<Uplink, _>(&mut keyring, &buf[..n]) {
            *report.accepted.entry("TimeResponse").or_default() += 1;
            if let Uplink::TimeResponse(tr) = f.message {
                let s = TimeSample {
                    t1: tr.origin_us,
                    t2: tr.receive_us,
                    t3: tr.transmit_us,
                    t4,
                };
                report.offsets_us.push((s.offset_us(), s.delay_us()));
            }
        }
    }
    Ok(report)
}

fn tally(report: &mut WireDemoReport, r: Result<protocol::Frame<Uplink>, protocol::Error>) {
    match r {
        Ok(f) => {
            let kind = match f.message {
                Uplink::Hello(_) => "Hello",
                Uplink::Skeletons(_) => "Skeletons",
                Uplink::Status(_) => "Status",
                Uplink::TimeResponse(_) => "TimeResponse",
            };
            *report.accepted.entry(kind).or_default() += 1;
        }
        Err(e) => *report.refused.entry(e.to_string()).or_default() += 1,
    }
}

/// Runs the demo and prints what happened.
///
/// # Errors
/// As [`run`].
pub fn print(frames: u32, unit_clock_ahead_us: u64) -> Result<()> {
    let r = run(frames, unit_clock_ahead_us)?;
    println!("ceiling-pose wire demo: one unit -> host over UDP loopback");
    println!("frames accepted by the host:");
    for (k, n) in &r.accepted {
        println!("  {k:<13} {n}");
    }
    println!("datagrams refused:");
    for (k, n) in &r.refused {
        println!("  {n} x {k}");
    }
    if let (Some(min), Some(max)) = (
        r.skeleton_frame_bytes.iter().min(),
        r.skeleton_frame_bytes.iter().max(),
    ) {
        println!(
            "sealed one-person Skeletons frames: {min}..{max} bytes (limit per datagram: {MAX_UDP_PAYLOAD})"
        );
    }
    println!(
        "unit clock offset estimates, us (true: +{unit_clock_ahead_us}): {:?}",
        r.offsets_us.iter().map(|o| o.0).collect::<Vec<_>>()
    );
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_demo_accepts_genuine_frames_and_refuses_the_attacks() {
        let r = run(30, 200_000).unwrap();
        assert_eq!(r.accepted.get("Hello"), Some(&1));
        assert_eq!(r.accepted.get("Skeletons"), Some(&30));
        assert_eq!(r.accepted.get("Status"), Some(&1));
        assert_eq!(r.accepted.get("TimeResponse"), Some(&5));
        let refused: u32 = r.refused.values().sum();
        assert_eq!(refused, 3, "{:?}", r.refused);
        assert!(r.refused.keys().any(|k| k.contains("replayed")));
        assert!(r.refused.keys().any(|k| k.contains("authentication tag")));
        assert!(r.refused.keys().any(|k| k.contains("bad magic")));
        assert!(r.skeleton_frame_bytes.iter().all(|&n| n <= 128));
        // The true offset lies within half the measured round trip of the estimate.
        for &(offset, delay) in &r.offsets_us {
            assert!(delay >= 0);
            assert!(
                (offset - 200_000).abs() <= delay / 2 + 1,
                "{offset} {delay}"
            );
        }
    }
}
