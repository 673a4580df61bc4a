//! Security properties: tags, replays, keys, directions.

use crate::common;

use common::*;
use protocol::*;

fn one_person() -> Uplink {
    Uplink::Skeletons(skeletons(&[standing_person(0)]))
}

#[test]
fn a_flipped_bit_anywhere_after_the_magic_is_refused_and_named() {
    let frame = seal_uplink(&one_person(), 0);
    for pos in 0..frame.len() {
        for bit in 0..8 {
            let mut f = frame.clone();
            f[pos] ^= 1 << bit;
            let e = open_frame::<Uplink, _>(&mut keyring(), &f).unwrap_err();
            match pos {
                0 => assert!(matches!(e, Error::BadMagic { .. })),
                1 => assert!(matches!(e, Error::UnsupportedVersion { .. })),
                3 | 4 => assert!(matches!(e, Error::UnknownUnit { .. })),
                _ => assert_eq!(e, Error::BadTag, "byte {pos} bit {bit}"),
            }
        }
    }
}

#[test]
fn replays_and_old_sequences_are_refused() {
    let mut ring = keyring();
    let frames: Vec<_> = (0..300).map(|s| seal_uplink(&one_person(), s)).collect();
    open_frame::<Uplink, _>(&mut ring, &frames[10]).unwrap();
    assert_eq!(
        open_frame::<Uplink, _>(&mut ring, &frames[10]),
        Err(Error::Replay {
            kind: ReplayKind::Duplicate,
            epoch: 3,
            seq: 10
        })
    );
    // Reordered within the window: accepted once.
    open_frame::<Uplink, _>(&mut ring, &frames[5]).unwrap();
    open_frame::<Uplink, _>(&mut ring, &frames[299]).unwrap();
    assert_eq!(
        open_frame::<Uplink, _>(&mut ring, &frames[11]),
        Err(Error::Replay {
            kind: ReplayKind::TooOld,
            epoch: 3,
            seq: 11
        })
    );
    open_frame::<Uplink, _>(&mut ring, &frames[200]).unwrap();
}

#[test]
fn an_earlier_epoch_is_refused_after_a_reboot() {
    let mut ring = keyring();
    let mut old = Sealer::<Uplink>::new(key(), UnitId(7), 3);
    let mut new = Sealer::<Uplink>::new(key(), UnitId(7), 4);
    let stale = old.seal_to_vec(&one_person()).unwrap();
    open_frame::<Uplink, _>(&mut ring, &new.seal_to_vec(&one_person()).unwrap()).unwrap();
    assert!(matches!(
        open_frame::<Uplink, _>(&mut ring, &stale),
        Err(Error::Replay {
            kind: ReplayKind::StaleEpoch,
            ..
        })
    ));
}

#[test]
fn another_units_key_gives_bad_tag_and_unknown_units_are_named() {
    let mut buf = [0u8; MAX_UDP_PAYLOAD];
    let n = seal_with_header(&other_key(), &header(0), &one_person(), &mut buf).unwrap();
    assert_eq!(
        open_frame::<Uplink, _>(&mut keyring(), &buf[..n]),
        Err(Error::BadTag)
    );
    let mut h = header(0);
    h.unit = UnitId(8);
    let n = seal_with_header(&key(), &h, &one_person(), &mut buf).unwrap();
    assert_eq!(
        open_frame::<Uplink, _>(&mut keyring(), &buf[..n]),
        Err(Error::UnknownUnit { unit: UnitId(8) })
    );
}

#[test]
fn a_forged_frame_does_not_move_the_replay_window() {
    let mut ring = keyring();
    let mut buf = [0u8; MAX_UDP_PAYLOAD];
    // A forger claims sequence 1000 under the wrong key.
    let n = seal_with_header(&other_key(), &header(1000), &one_person(), &mut buf).unwrap();
    assert_eq!(
        open_frame::<Uplink, _>(&mut ring, &buf[..n]),
        Err(Error::BadTag)
    );
    // The genuine sequence 0 is still accepted (the window did not jump to 1000).
    open_frame::<Uplink, _>(&mut ring, &seal_uplink(&one_person(), 0)).unwrap();
}

#[test]
fn frames_cannot_be_reflected_across_directions() {
    // A downlink frame sealed by the host for unit 7 must not open as an uplink from unit 7.
    let mut host = Sealer::<Downlink>::new(key(), UnitId(7), 3);
    let down = host.seal_to_vec(&Downlink::HelloRequest).unwrap();
    assert_eq!(
        open_frame::<Uplink, _>(&mut keyring(), &down),
        Err(Error::BadTag)
    );
    let up = seal_uplink(&one_person(), 0);
    let mut unit = SinglePeer {
        unit: UnitId(7),
        peer: Peer::new(&key(), Direction::Downlink),
    };
    assert_eq!(
        open_frame::<Downlink, _>(&mut unit, &up),
        Err(Error::BadTag)
    );
}

#[test]
fn the_sequence_counter_never_wraps() {
    // Sealing never reuses a nonce: the sealer stops at the end of the counter.
    let mut s = Sealer::<Downlink>::new(key(), UnitId(1), 0);
    let mut buf = [0u8; MAX_UDP_PAYLOAD];
    assert_eq!(s.next_seq(), Some(0));
    s.seal(&Downlink::HelloRequest, &mut buf).unwrap();
    assert_eq!(s.next_seq(), Some(1));
    let mut tiny = [0u8; 4];
    assert!(matches!(
        s.seal(&Downlink::HelloRequest, &mut tiny),
        Err(Error::BufferTooSmall { .. })
    ));
    assert_eq!(
        s.next_seq(),
        Some(1),
        "a failed seal consumed a sequence number"
    );
}

#[test]
fn unit_keys_parse_from_hex_and_do_not_print() {
    let hex_key = hex::encode(KEY);
    assert_eq!(UnitKey::from_hex(&format!(" {hex_key}\n")), Some(key()));
    assert_eq!(UnitKey::from_hex(&hex_key[1..]), None);
    assert_eq!(UnitKey::from_hex(&hex_key.replace('6', "g")), None);
    assert_eq!(format!("{:?}", key()), "UnitKey(<redacted>)");
}

#[test]
fn an_exhausted_counter_refuses_to_seal() {
    let mut s = Sealer::<Uplink>::resume(key(), UnitId(7), 3, u32::MAX);
    let last = s.seal_to_vec(&one_person()).unwrap();
    assert_eq!(open::<Uplink>(&key(), &last).unwrap().header.seq, u32::MAX);
    assert_eq!(s.next_seq(), None);
    assert_eq!(s.seal_to_vec(&one_person()), Err(Error::SequenceExhausted));
}

#[test]
fn a_frame_captured_before_the_receivers_restart_is_a_replay_after_it() {
    let mut sealer = Sealer::<Uplink>::new(key(), UnitId(7), 3);
    let captured = sealer.seal_to_vec(&one_person()).unwrap();
    let later = sealer.seal_to_vec(&one_person()).unwrap();
    open_frame::<Uplink, _>(&mut keyring(), &captured).unwrap();
    // The receiver restarts knowing only that epoch 3 was the highest it accepted.
    let mut ring = std::collections::HashMap::new();
    ring.insert(UnitId(7), Peer::resuming(&key(), Direction::Uplink, 3));
    for f in [&captured, &later] {
        assert!(matches!(
            open_frame::<Uplink, _>(&mut ring, f),
            Err(Error::Replay {
                kind: ReplayKind::ClosedEpoch,
                epoch: 3,
                ..
            })
        ));
    }
    // The sender's next epoch is accepted at once, from sequence 0.
    let mut next = Sealer::<Uplink>::new(key(), UnitId(7), 4);
    open_frame::<Uplink, _>(&mut ring, &next.seal_to_vec(&one_person()).unwrap()).unwrap();
    assert!(open_frame::<Uplink, _>(&mut ring, &captured).is_err());
}

#[test]
fn a_key_rotation_accepts_both_keys_until_the_new_one_is_used_then_only_it() {
    let mut ring = keyring();
    fn unit7(r: &mut std::collections::HashMap<UnitId, Peer>) -> &mut Peer {
        r.get_mut(&UnitId(7)).unwrap()
    }
    let mut old = Sealer::<Uplink>::new(key(), UnitId(7), 3);
    let mut new = Sealer::<Uplink>::new(other_key(), UnitId(7), 4);
    // Before the rotation the new key opens nothing (and moves nothing).
    let early = new.seal_to_vec(&one_person()).unwrap();
    assert_eq!(
        open_frame::<Uplink, _>(&mut ring, &early),
        Err(Error::BadTag)
    );
    unit7(&mut ring).rotate_to(Some(&other_key()));
    assert!(unit7(&mut ring).rotating());
    // During it the old key still works, and does not end the rotation.
    open_frame::<Uplink, _>(&mut ring, &old.seal_to_vec(&one_person()).unwrap()).unwrap();
    assert!(!unit7(&mut ring).take_rotation());
    // A forger's key opens nothing during a rotation and ends nothing.
    let n = {
        let mut buf = [0u8; MAX_UDP_PAYLOAD];
        let forged = UnitKey::from_bytes([0xab; 32]);
        let n = seal_with_header(&forged, &header(50), &one_person(), &mut buf).unwrap();
        assert_eq!(
            open_frame::<Uplink, _>(&mut ring, &buf[..n]),
            Err(Error::BadTag)
        );
        n
    };
    assert!(n > 0 && unit7(&mut ring).rotating());
    // The unit restarts under the new key (its next epoch): accepted, the rotation completes.
    open_frame::<Uplink, _>(&mut ring, &early).unwrap();
    let p = unit7(&mut ring);
    assert!(p.take_rotation());
    assert!(!p.take_rotation(), "told once");
    assert!(!p.rotating());
    open_frame::<Uplink, _>(&mut ring, &new.seal_to_vec(&one_person()).unwrap()).unwrap();
    // The retired key opens nothing more, even in a newer epoch.
    let mut retired = Sealer::<Uplink>::new(key(), UnitId(7), 9);
    assert_eq!(
        open_frame::<Uplink, _>(&mut ring, &retired.seal_to_vec(&one_person()).unwrap()),
        Err(Error::BadTag)
    );
    // One replay window spans both keys: the new key's first frame is not accepted twice.
    assert!(matches!(
        open_frame::<Uplink, _>(&mut ring, &early),
        Err(Error::Replay { .. })
    ));
}
