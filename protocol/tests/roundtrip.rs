//! Property tests: whatever is sealed opens to the same message, in both directions and through
//! COBS stream framing.

use crate::common;

use common::*;
use proptest::prelude::*;
use protocol::*;

proptest! {
    #![proptest_config(ProptestConfig::with_cases(2000))]

    #[test]
    fn uplink_seal_then_open_is_identity(msg in uplink(), epoch in any::<u32>(), unit in any::<u16>()) {
        let mut sealer = Sealer::<Uplink>::new(key(), UnitId(unit), epoch);
        let frame = sealer.seal_to_vec(&msg).unwrap();
        prop_assert!(frame.len() <= MAX_UPLINK_FRAME);
        let mut ring = std::collections::HashMap::new();
        ring.insert(UnitId(unit), Peer::new(&key(), Direction::Uplink));
        let opened = open_frame::<Uplink, _>(&mut ring, &frame).unwrap();
        prop_assert_eq!(opened.header, Header { version: VERSION, unit: UnitId(unit), epoch, seq: 0 });
        prop_assert_eq!(&opened.message, &msg);
        // Stateless open agrees.
        prop_assert_eq!(open::<Uplink>(&key(), &frame).unwrap().message, msg);
    }

    #[test]
    fn downlink_seal_then_open_is_identity(msg in downlink(), seq in 0u32..1000) {
        let mut sealer = Sealer::<Downlink>::new(key(), UnitId(9), 1);
        let mut single = SinglePeer { unit: UnitId(9), peer: Peer::new(&key(), Direction::Downlink) };
        for _ in 0..seq % 5 {
            let f = sealer.seal_to_vec(&msg).unwrap();
            open_frame::<Downlink, _>(&mut single, &f).unwrap();
        }
        let frame = sealer.seal_to_vec(&msg).unwrap();
        prop_assert!(frame.len() <= MAX_DOWNLINK_FRAME);
        prop_assert_eq!(open_frame::<Downlink, _>(&mut single, &frame).unwrap().message, msg);
    }

    #[test]
    fn joints_pack_losslessly(p in person()) {
        let bytes = postcard::to_allocvec(&p.joints).unwrap();
        prop_assert!(bytes.len() <= 93);
        let back: Joints = postcard::from_bytes(&bytes).unwrap();
        prop_assert_eq!(back, p.joints);
    }

    #[test]
    fn cobs_stream_round_trip(msgs in prop::collection::vec(uplink(), 1..6), split in any::<prop::sample::Index>()) {
        let mut sealer = Sealer::<Uplink>::new(key(), UnitId(7), 3);
        let mut stream = Vec::new();
        for m in &msgs {
            let f = sealer.seal_to_vec(m).unwrap();
            let mut rec = [0u8; MAX_COBS_RECORD];
            let n = cobs_encode(&f, &mut rec).unwrap();
            prop_assert!(!rec[..n - 1].contains(&0));
            stream.extend_from_slice(&rec[..n]);
        }
        let cut = split.index(stream.len());
        let mut dec = CobsDecoder::new();
        let mut ring = keyring();
        let mut got = Vec::new();
        for part in [&stream[..cut], &stream[cut..]] {
            let mut input = part;
            while let Some(r) = dec.feed(&mut input) {
                let frame = r.unwrap().to_vec();
                got.push(open_frame::<Uplink, _>(&mut ring, &frame).unwrap().message);
            }
        }
        prop_assert_eq!(got, msgs);
    }
}
