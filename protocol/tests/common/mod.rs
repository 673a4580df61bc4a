//! Shared messages and proptest strategies for the protocol tests.
#![allow(dead_code, missing_docs)]

use proptest::prelude::*;
use protocol::*;

pub const KEY: [u8; 32] = [
    0x60, 0x3d, 0xeb, 0x10, 0x15, 0xca, 0x71, 0xbe, 0x2b, 0x73, 0xae, 0xf0, 0x85, 0x7d, 0x77, 0x81,
    0x1f, 0x35, 0x2c, 0x07, 0x3b, 0x61, 0x08, 0xd7, 0x2d, 0x98, 0x10, 0xa3, 0x09, 0x14, 0xdf, 0xf4,
];

pub fn key() -> UnitKey {
    UnitKey::from_bytes(KEY)
}

pub fn other_key() -> UnitKey {
    let mut k = KEY;
    k[0] ^= 1;
    UnitKey::from_bytes(k)
}

/// A standing adult seen from the front, 3 m away: realistic joint positions in millimetres.
pub fn standing_person(index: u8) -> Person {
    let j = [
        [10, 620, 3010],    // head
        [5, 420, 3000],     // neck
        [-180, 410, 3010],  // r shoulder
        [190, 415, 2995],   // l shoulder
        [-230, 140, 3020],  // r elbow
        [240, 150, 3000],   // l elbow
        [-250, -120, 2950], // r hand
        [260, -110, 2960],  // l hand
        [0, 120, 3000],     // torso
        [-100, -180, 3005], // r hip
        [105, -175, 3000],  // l hip
        [-110, -590, 3020], // r knee
        [115, -585, 3010],  // l knee
        [-120, -990, 3040], // r foot
        [125, -985, 3035],  // l foot
    ];
    Person {
        index,
        joints: Joints(j),
        visible: VisibilityMask::ALL,
        confidence: [
            200, 210, 190, 195, 170, 175, 150, 155, 230, 220, 221, 180, 181, 160, 161,
        ],
        score: 240,
    }
}

/// A tall person with both arms raised, seen from the ceiling (the widest realistic packing).
pub fn arms_up_person() -> Person {
    let mut p = standing_person(1);
    for (i, pt) in p.joints.0.iter_mut().enumerate() {
        // Rotate the front view into a top view: body axis along the camera's Z.
        let [x, y, _] = *pt;
        *pt = [x, 300 - (i as i16) * 7, 3000 - y];
    }
    p.joints.0[Joint::RHand.index()] = [-300, 250, 1800];
    p.joints.0[Joint::LHand.index()] = [320, 260, 1810];
    p
}

pub fn hello() -> Hello {
    Hello {
        firmware: SemVer {
            major: 0,
            minor: 1,
            patch: 0,
        },
        model: ModelVersion {
            family: ModelFamily::REF,
            weights_digest: 0xdead_beef,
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
    }
}

pub fn skeletons(people: &[Person]) -> Skeletons {
    Skeletons {
        capture_us: 3_600_000_000 * 24 * 7, // a week of uptime
        latency_us: 28_500,
        people: people.iter().copied().collect(),
    }
}

pub fn header(seq: u32) -> Header {
    Header {
        version: VERSION,
        unit: UnitId(7),
        epoch: 3,
        seq,
    }
}

pub fn seal_uplink(msg: &Uplink, seq: u32) -> Vec<u8> {
    let mut buf = [0u8; MAX_UDP_PAYLOAD];
    let n = seal_with_header(&key(), &header(seq), msg, &mut buf).unwrap();
    buf[..n].to_vec()
}

pub fn keyring() -> std::collections::HashMap<UnitId, Peer> {
    let mut m = std::collections::HashMap::new();
    m.insert(UnitId(7), Peer::new(&key(), Direction::Uplink));
    m
}

// ---- proptest strategies ----

pub fn person() -> impl Strategy<Value = Person> {
    (
        any::<u8>(),
        any::<[[i16; 3]; JOINT_COUNT]>(),
        0u16..0x8000,
        any::<[u8; JOINT_COUNT]>(),
        any::<u8>(),
    )
        .prop_map(|(index, j, vis, confidence, score)| Person {
            index,
            joints: Joints(j),
            visible: VisibilityMask::from_bits(vis).unwrap(),
            confidence,
            score,
        })
}

fn finite() -> impl Strategy<Value = f32> {
    -1.0e6f32..1.0e6f32
}

pub fn uplink() -> impl Strategy<Value = Uplink> {
    let hello = (
        any::<(u16, u16, u16)>(),
        any::<(u8, u32)>(),
        (finite(), finite(), finite(), finite()),
        any::<(u16, u16, u8)>(),
    )
        .prop_map(|(fw, (fam, dig), (fx, fy, cx, cy), (w, h, fps))| {
            Uplink::Hello(Hello {
                firmware: SemVer {
                    major: fw.0,
                    minor: fw.1,
                    patch: fw.2,
                },
                model: ModelVersion {
                    family: ModelFamily(fam),
                    weights_digest: dig,
                },
                intrinsics: Intrinsics {
                    fx,
                    fy,
                    cx,
                    cy,
                    width: w,
                    height: h,
                },
                nominal_fps: fps,
            })
        });
    let skel = (
        any::<u64>(),
        any::<u32>(),
        prop::collection::vec(person(), 0..=MAX_PEOPLE),
    )
        .prop_map(|(capture_us, latency_us, people)| {
            Uplink::Skeletons(Skeletons {
                capture_us,
                latency_us,
                people: people.into_iter().collect(),
            })
        });
    let status = (
        any::<(u16, u32, u32, u8, u32)>(),
        proptest::option::of(any::<i16>()),
    )
        .prop_map(|((fps, cap, drop, s, up), t)| {
            Uplink::Status(Status {
                fps_centi_hz: fps,
                frames_captured: cap,
                frames_dropped: drop,
                sensor: SensorState(s),
                uptime_s: up,
                temperature_decidegc: t,
            })
        });
    let time = any::<(u64, u64, u64)>().prop_map(|(a, b, c)| {
        Uplink::TimeResponse(TimeResponse {
            origin_us: a,
            receive_us: b,
            transmit_us: c,
        })
    });
    prop_oneof![hello, skel, status, time]
}

pub fn downlink() -> impl Strategy<Value = Downlink> {
    prop_oneof![
        any::<u64>().prop_map(|t| Downlink::TimeRequest(TimeRequest { origin_us: t })),
        Just(Downlink::HelloRequest),
    ]
}
