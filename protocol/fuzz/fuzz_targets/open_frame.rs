//! Fuzzes everything a receiver does with untrusted bytes: header parsing, opening, payload
//! decoding (reached directly, since random bytes rarely pass the tag) and COBS reassembly.
//!
//! Run: `cd protocol/fuzz && cargo +nightly fuzz run open_frame`
#![no_main]

use libfuzzer_sys::fuzz_target;
use protocol::*;

fuzz_target!(|data: &[u8]| {
    let key = UnitKey::from_bytes([7; 32]);
    let _ = open::<Uplink>(&key, data);
    let _ = open::<Downlink>(&key, data);
    let mut ring = std::collections::HashMap::new();
    ring.insert(UnitId(1), Peer::new(&key, Direction::Uplink));
    let _ = open_frame::<Uplink, _>(&mut ring, data);
    for minor in [0, 1] {
        if let Ok(m) = decode_payload::<Uplink>(Version { major: 1, minor }, data) {
            // Whatever decodes must re-seal and re-open to the same message.
            let mut s = Sealer::<Uplink>::new(key.clone(), UnitId(1), 1);
            let f = s.seal_to_vec(&m).expect("a decoded message must seal");
            assert_eq!(open::<Uplink>(&key, &f).expect("must open").message, m);
        }
    }
    let mut dec = CobsDecoder::new();
    let mut input = data;
    while let Some(r) = dec.feed(&mut input) {
        if let Ok(f) = r {
            assert!(f.len() <= MAX_UDP_PAYLOAD);
        }
    }
});
