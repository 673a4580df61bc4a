//! Bad input: arbitrary bytes, every single-byte mutation and every truncation of valid frames
//! give an error, never a panic and never a wrong message.

use crate::common;

use common::*;
use proptest::prelude::*;
use protocol::*;

fn valid_frames() -> Vec<Vec<u8>> {
    vec![
        seal_uplink(&Uplink::Hello(hello()), 0),
        seal_uplink(&Uplink::Skeletons(skeletons(&[standing_person(0)])), 1),
        seal_uplink(
            &Uplink::Skeletons(skeletons(&[
                standing_person(0),
                arms_up_person(),
                standing_person(2),
                standing_person(3),
            ])),
            2,
        ),
        seal_uplink(
            &Uplink::TimeResponse(TimeResponse {
                origin_us: 1,
                receive_us: 2,
                transmit_us: 3,
            }),
            3,
        ),
    ]
}

#[test]
fn every_single_byte_mutation_is_refused() {
    let mut checked = 0u64;
    for frame in valid_frames() {
        for pos in 0..frame.len() {
            for delta in 1..=255u8 {
                let mut f = frame.clone();
                f[pos] = f[pos].wrapping_add(delta);
                let stateless = open::<Uplink>(&key(), &f);
                let live = open_frame::<Uplink, _>(&mut keyring(), &f);
                assert!(
                    stateless.is_err(),
                    "mutation at {pos} by {delta} was accepted"
                );
                assert!(live.is_err(), "mutation at {pos} by {delta} was accepted");
                checked += 1;
            }
        }
    }
    println!("{checked} single-byte mutations refused");
}

#[test]
fn every_truncation_and_extension_is_refused() {
    for frame in valid_frames() {
        for len in 0..frame.len() {
            let e = open::<Uplink>(&key(), &frame[..len]).unwrap_err();
            if len < MIN_FRAME_LEN {
                assert!(matches!(e, Error::Truncated { .. }), "{len}: {e}");
            } else {
                assert_eq!(e, Error::BadTag, "{len}");
            }
        }
        let mut longer = frame.clone();
        longer.push(0);
        assert_eq!(open::<Uplink>(&key(), &longer), Err(Error::BadTag));
    }
}

proptest! {
    #![proptest_config(ProptestConfig::with_cases(20_000))]

    #[test]
    fn arbitrary_bytes_never_panic(bytes in prop::collection::vec(any::<u8>(), 0..600)) {
        prop_assert!(open::<Uplink>(&key(), &bytes).is_err());
        prop_assert!(open_frame::<Uplink, _>(&mut keyring(), &bytes).is_err());
        prop_assert!(open::<Downlink>(&key(), &bytes).is_err());
    }

    #[test]
    fn arbitrary_bytes_with_a_valid_header_never_panic(body in prop::collection::vec(any::<u8>(), 0..520)) {
        let mut f = header(5).to_bytes().to_vec();
        f.extend_from_slice(&body);
        prop_assert!(open::<Uplink>(&key(), &f).is_err());
    }

    /// Payload decoding is reached only after authentication, so fuzz it directly too.
    #[test]
    fn arbitrary_payloads_decode_or_error(payload in prop::collection::vec(any::<u8>(), 0..500)) {
        let _ = decode_payload::<Uplink>(VERSION, &payload);
        let _ = decode_payload::<Downlink>(VERSION, &payload);
        let newer = Version { major: 1, minor: 9 };
        let _ = decode_payload::<Uplink>(newer, &payload);
    }

    #[test]
    fn authenticated_garbage_is_malformed_not_a_panic(payload in prop::collection::vec(any::<u8>(), 1..480)) {
        let mut buf = [0u8; MAX_UDP_PAYLOAD];
        let n = seal_payload(&key(), Direction::Uplink, &header(9), &payload, &mut buf).unwrap();
        match open::<Uplink>(&key(), &buf[..n]) {
            Ok(f) => {
                // If it decodes, it must re-encode to exactly the same bytes (canonical form).
                prop_assert_eq!(postcard::to_allocvec(&f.message).unwrap(), payload);
            }
            Err(Error::Malformed(_)) => {}
            Err(e) => prop_assert!(false, "unexpected error {e}"),
        }
    }

    #[test]
    fn cobs_decoder_never_panics(bytes in prop::collection::vec(any::<u8>(), 0..2000)) {
        let mut dec = CobsDecoder::new();
        let mut input = &bytes[..];
        while let Some(r) = dec.feed(&mut input) {
            if let Ok(f) = r {
                prop_assert!(f.len() <= MAX_UDP_PAYLOAD);
            }
        }
    }
}
