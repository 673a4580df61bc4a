//! Golden vectors: the exact bytes of known frames, checked in at `tests/golden/frames.txt`
//! with their decoded meaning, so that any change of the wire format is deliberate.
//!
//! Regenerate (only when changing the format on purpose, with a version bump):
//! `UPDATE_GOLDEN=1 cargo test -p protocol --test integration golden::`

use crate::common;

use common::*;
use protocol::*;

const PATH: &str = concat!(env!("CARGO_MANIFEST_DIR"), "/tests/golden/frames.txt");

#[allow(clippy::large_enum_variant)]
enum Msg {
    Up(Uplink),
    Down(Downlink),
}

fn cases() -> Vec<(&'static str, Header, Msg)> {
    let mut down_header = header(0);
    down_header.epoch = 1_765_600_000;
    vec![
        ("hello", header(0), Msg::Up(Uplink::Hello(hello()))),
        (
            "skeletons-one-person",
            header(1),
            Msg::Up(Uplink::Skeletons(skeletons(&[standing_person(0)]))),
        ),
        (
            "skeletons-two-people-partly-visible",
            header(2),
            Msg::Up(Uplink::Skeletons({
                let mut b = standing_person(1);
                b.visible = VisibilityMask::from_bits(0b000_0000_1011_1111).unwrap();
                skeletons(&[standing_person(0), b])
            })),
        ),
        (
            "skeletons-empty",
            header(3),
            Msg::Up(Uplink::Skeletons(skeletons(&[]))),
        ),
        (
            "status",
            header(4),
            Msg::Up(Uplink::Status(Status {
                fps_centi_hz: 2997,
                frames_captured: 18_144_000,
                frames_dropped: 12,
                sensor: SensorState::STREAMING,
                uptime_s: 604_800,
                temperature_decidegc: Some(473),
            })),
        ),
        (
            "time-response",
            header(5),
            Msg::Up(Uplink::TimeResponse(TimeResponse {
                origin_us: 1_765_600_000_000_000,
                receive_us: 604_800_000_123,
                transmit_us: 604_800_000_161,
            })),
        ),
        (
            "time-request",
            down_header,
            Msg::Down(Downlink::TimeRequest(TimeRequest {
                origin_us: 1_765_600_000_000_000,
            })),
        ),
        (
            "hello-request",
            down_header,
            Msg::Down(Downlink::HelloRequest),
        ),
        ("start-epoch", down_header, Msg::Down(Downlink::StartEpoch)),
    ]
}

fn seal_case(h: &Header, m: &Msg) -> (Vec<u8>, String) {
    let mut buf = [0u8; MAX_UDP_PAYLOAD];
    match m {
        Msg::Up(u) => {
            let n = seal_with_header(&key(), h, u, &mut buf).unwrap();
            let f = open::<Uplink>(&key(), &buf[..n]).unwrap();
            (buf[..n].to_vec(), format!("{f:?}"))
        }
        Msg::Down(d) => {
            let n = seal_with_header(&key(), h, d, &mut buf).unwrap();
            let f = open::<Downlink>(&key(), &buf[..n]).unwrap();
            (buf[..n].to_vec(), format!("{f:?}"))
        }
    }
}

fn render(cases: &[(&str, Header, Msg)]) -> String {
    let mut out = format!(
        "# Golden frames of the ceiling-pose wire protocol {}.{} (see protocol/src/lib.rs).\n\
         # Each record: name, direction, the unit key, the sealed frame in hex, its decoded meaning.\n\
         # Regenerate only for a deliberate format change: UPDATE_GOLDEN=1 cargo test -p protocol --test integration golden::\n",
        VERSION.major, VERSION.minor
    );
    for (name, h, m) in cases {
        let (frame, meaning) = seal_case(h, m);
        let dir = match m {
            Msg::Up(_) => "uplink",
            Msg::Down(_) => "downlink",
        };
        out.push_str(&format!(
            "\n[{name}]\ndirection = {dir}\nkey = {}\nlength = {}\nframe = {}\nmeaning = {meaning}\n",
            hex::encode(KEY),
            frame.len(),
            hex::encode(&frame)
        ));
    }
    out
}

#[test]
fn golden_frames_are_unchanged() {
    let cases = cases();
    let fresh = render(&cases);
    if std::env::var_os("UPDATE_GOLDEN").is_some() {
        std::fs::write(PATH, &fresh).unwrap();
    }
    let stored =
        std::fs::read_to_string(PATH).expect("golden file missing: run with UPDATE_GOLDEN=1");
    assert_eq!(
        stored, fresh,
        "the wire format changed; if deliberate, bump the version and regenerate"
    );
}

/// The stored hex (not our encoder) must decode to the stored meaning.
#[test]
fn stored_frames_decode_to_their_meaning() {
    let stored = std::fs::read_to_string(PATH).unwrap();
    let mut n = 0;
    for rec in stored.split("\n[").skip(1) {
        let field = |k: &str| {
            rec.lines()
                .find_map(|l| l.strip_prefix(&format!("{k} = ")))
                .unwrap()
                .to_string()
        };
        let key = UnitKey::from_hex(&field("key")).unwrap();
        let frame = hex::decode(field("frame")).unwrap();
        assert_eq!(frame.len().to_string(), field("length"));
        let meaning = match field("direction").as_str() {
            "uplink" => format!("{:?}", open::<Uplink>(&key, &frame).unwrap()),
            "downlink" => format!("{:?}", open::<Downlink>(&key, &frame).unwrap()),
            d => panic!("bad direction {d}"),
        };
        assert_eq!(meaning, field("meaning"));
        n += 1;
    }
    assert_eq!(n, cases().len());
}
