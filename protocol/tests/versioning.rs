//! Versioning: what an older receiver does with frames of a newer version.
//!
//! Policy (protocol/src/lib.rs): a newer minor version that only appended fields at the end of a
//! top-level message decodes, the appended bytes ignored; an unknown message kind and another
//! major version are refused with errors naming what was seen.

use crate::common;

use common::*;
use protocol::*;
use serde::Serialize;

/// What a `Skeletons` of a later minor version could look like: this version's fields plus appended ones.
#[derive(Serialize)]
#[allow(clippy::large_enum_variant)]
enum UplinkV1_1 {
    #[allow(dead_code)]
    Hello(Hello),
    Skeletons(SkeletonsV1_1),
}

#[derive(Serialize)]
struct SkeletonsV1_1 {
    capture_us: u64,
    latency_us: u32,
    people: heapless::Vec<Person, MAX_PEOPLE>,
    // Appended in 1.1:
    floor_height_mm: i16,
    exposure_us: u32,
}

fn sealed_v1_1(minor: u8) -> Vec<u8> {
    let s = skeletons(&[standing_person(0)]);
    let newer = UplinkV1_1::Skeletons(SkeletonsV1_1 {
        capture_us: s.capture_us,
        latency_us: s.latency_us,
        people: s.people.clone(),
        floor_height_mm: -2900,
        exposure_us: 1234,
    });
    let payload = postcard::to_allocvec(&newer).unwrap();
    let mut h = header(0);
    h.version = Version { major: 1, minor };
    let mut buf = [0u8; MAX_UDP_PAYLOAD];
    let n = seal_payload(&key(), Direction::Uplink, &h, &payload, &mut buf).unwrap();
    buf[..n].to_vec()
}

#[test]
fn a_newer_minor_with_appended_fields_decodes_on_an_older_receiver() {
    let frame = sealed_v1_1(VERSION.minor + 1);
    let opened = open_frame::<Uplink, _>(&mut keyring(), &frame).unwrap();
    assert_eq!(
        opened.header.version,
        Version {
            major: 1,
            minor: VERSION.minor + 1
        }
    );
    assert_eq!(
        opened.message,
        Uplink::Skeletons(skeletons(&[standing_person(0)]))
    );
}

#[test]
fn extra_bytes_in_this_receivers_own_minor_are_malformed() {
    let frame = sealed_v1_1(VERSION.minor);
    assert_eq!(
        open::<Uplink>(&key(), &frame),
        Err(Error::Malformed(Malformed::TrailingBytes { extra: 4 }))
    );
}

#[test]
fn an_unknown_message_kind_is_named() {
    // Kind 4 would be a message appended in a later minor version.
    let mut h = header(0);
    h.version = Version {
        major: 1,
        minor: VERSION.minor + 2,
    };
    let mut buf = [0u8; MAX_UDP_PAYLOAD];
    let n = seal_payload(&key(), Direction::Uplink, &h, &[4, 1, 2, 3], &mut buf).unwrap();
    assert_eq!(
        open::<Uplink>(&key(), &buf[..n]),
        Err(Error::Malformed(Malformed::UnknownMessage { kind: 4 }))
    );
}

#[test]
fn another_major_version_is_refused_with_the_version_seen() {
    let mut frame = seal_uplink(&Uplink::Hello(hello()), 0);
    frame[1] = 2;
    frame[2] = 5;
    let e = open::<Uplink>(&key(), &frame).unwrap_err();
    assert_eq!(e, Error::UnsupportedVersion { major: 2, minor: 5 });
    assert_eq!(
        e.to_string(),
        "unsupported protocol version 2.5 (this build speaks 1.1)"
    );
}

#[test]
fn open_codes_from_newer_peers_are_kept() {
    let mut s = Status {
        fps_centi_hz: 3000,
        frames_captured: 1,
        frames_dropped: 0,
        sensor: SensorState(42),
        uptime_s: 1,
        temperature_decidegc: None,
    };
    let f = seal_uplink(&Uplink::Status(s), 0);
    let got = open::<Uplink>(&key(), &f).unwrap().message;
    s.sensor = SensorState(42);
    assert_eq!(got, Uplink::Status(s));
    assert_eq!(SensorState(42).name(), "unknown");
}
