//! Keys changed while the host runs: a rotation accepts a unit's old and new key until the
//! unit's first frame under the new one, then only the new one (and the journal retires the
//! old key file); units added and removed by a reload keep or lose their frames; no unit
//! loses its state; the downlink's nonces never repeat across a change of key.

use std::collections::BTreeMap;
use std::net::SocketAddr;
use std::sync::{Arc, Mutex};

use host::ingest::{DropReason, EpochJournal, Ingest, IngestConfig, Outcome, Outgoing};
use protocol::{open, Downlink, UnitId, UnitKey};
use tools::sim::{SimUnit, SimUnitConfig};

#[derive(Clone, Default)]
struct Journal(Arc<Mutex<Vec<String>>>);

impl EpochJournal for Journal {
    fn record(&mut self, unit: UnitId, epoch: u32) -> Result<(), String> {
        self.0
            .lock()
            .unwrap()
            .push(format!("epoch {} {epoch}", unit.0));
        Ok(())
    }
    fn rotated(&mut self, unit: UnitId) -> Result<(), String> {
        self.0.lock().unwrap().push(format!("rotated {}", unit.0));
        Ok(())
    }
}

fn unit(id: u16, key: &UnitKey, epoch: u32) -> SimUnit {
    let mut c = SimUnitConfig::new(id, [1.5, 2.0, 2.8]);
    c.key = key.clone();
    c.epoch = epoch;
    SimUnit::new(c, 3)
}

const FROM: &str = "127.0.0.1:9000";

fn hello(ingest: &mut Ingest, u: &mut SimUnit, now: u64, out: &mut Vec<Outgoing>) -> Outcome {
    let bytes = u.start(now).remove(0);
    ingest.handle(&bytes, FROM.parse::<SocketAddr>().unwrap(), now, out)
}

#[test]
fn a_key_rotation_takes_both_keys_then_retires_the_old_and_a_reload_adds_and_removes_units() {
    let old = UnitKey::from_bytes([1; 32]);
    let new = UnitKey::from_bytes([2; 32]);
    let two = UnitKey::from_bytes([3; 32]);
    let mut current = BTreeMap::from([(UnitId(1), old.clone())]);
    let journal = Journal::default();
    let mut ingest = Ingest::resume(
        &current,
        40,
        &BTreeMap::from([(UnitId(2), 7)]),
        Box::new(journal.clone()),
        IngestConfig::default(),
    );
    let mut out = Vec::new();
    let mut on_old = unit(1, &old, 5);
    let mut on_new = unit(1, &new, 6);
    assert!(matches!(
        hello(&mut ingest, &mut on_old, 1_000, &mut out),
        Outcome::Control(_)
    ));
    // Before the host knows the new key, a unit already using it is refused.
    assert_eq!(
        hello(&mut ingest, &mut on_new, 2_000, &mut out),
        Outcome::Dropped(DropReason::BadTag)
    );
    let downlink_seqs = |out: &[Outgoing], key: &UnitKey| -> Vec<u32> {
        out.iter()
            .map(|o| {
                open::<Downlink>(key, &o.bytes)
                    .expect("sealed under this key")
                    .header
                    .seq
            })
            .collect()
    };
    let before = downlink_seqs(&out, &old);
    assert!(!before.is_empty(), "the host asked the unit something");
    out.clear();

    // The reload: unit 1 rotates, unit 2 is enrolled (the host had closed its epoch 7).
    let next = BTreeMap::from([(UnitId(1), new.clone())]);
    current.insert(UnitId(2), two.clone());
    let c = ingest.set_keys(&current, &next);
    assert_eq!(c.added, [UnitId(2)]);
    assert_eq!(c.rotation, [UnitId(1)]);
    assert!(c.removed.is_empty() && c.replaced.is_empty());
    assert_eq!(ingest.rotating(), [UnitId(1)]);
    // The old key still works, and the unit keeps its state (the epoch it is in).
    assert!(matches!(
        hello(&mut ingest, &mut on_old, 3_000, &mut out),
        Outcome::Control(_)
    ));
    assert_eq!(ingest.unit_health(UnitId(1)).unwrap().epoch, Some(5));
    // Unit 2: its closed epoch is refused, its next one accepted.
    assert!(matches!(
        hello(&mut ingest, &mut unit(2, &two, 7), 3_500, &mut out),
        Outcome::Dropped(DropReason::ClosedEpoch)
    ));
    assert!(matches!(
        hello(&mut ingest, &mut unit(2, &two, 8), 3_600, &mut out),
        Outcome::Control(_)
    ));
    out.clear();
    // The unit restarts under the new key: accepted, and the rotation completes.
    assert!(matches!(
        hello(&mut ingest, &mut on_new, 4_000, &mut out),
        Outcome::Control(_)
    ));
    assert!(ingest.rotating().is_empty());
    assert!(journal.0.lock().unwrap().contains(&"rotated 1".to_string()));
    // The host answers under the new key, its sequence counting on from before the change.
    let after = downlink_seqs(&out, &new);
    assert!(!after.is_empty());
    assert!(
        after.iter().all(|s| before.iter().all(|b| s > b)),
        "{before:?} then {after:?}"
    );
    assert!(out
        .iter()
        .all(|o| open::<Downlink>(&old, &o.bytes).is_err()));
    // The retired key opens nothing more, even in a newer epoch.
    assert_eq!(
        hello(&mut ingest, &mut unit(1, &old, 9), 5_000, &mut out),
        Outcome::Dropped(DropReason::BadTag)
    );
    // The next reload has the promoted key as the current one: nothing changes.
    current.insert(UnitId(1), new.clone());
    assert!(ingest.set_keys(&current, &BTreeMap::new()).is_empty());

    // Unit 2's key is removed: its frames are refused from now on, others unaffected.
    current.remove(&UnitId(2));
    let c = ingest.set_keys(&current, &BTreeMap::new());
    assert_eq!(c.removed, [UnitId(2)]);
    assert_eq!(
        hello(&mut ingest, &mut unit(2, &two, 9), 6_000, &mut out),
        Outcome::Dropped(DropReason::UnknownUnit)
    );
    assert!(matches!(
        hello(&mut ingest, &mut on_new, 6_100, &mut out),
        Outcome::Control(_)
    ));
    // Put back, it resumes from the epoch the host had accepted (8): a replay stays refused.
    current.insert(UnitId(2), two.clone());
    ingest.set_keys(&current, &BTreeMap::new());
    assert!(matches!(
        hello(&mut ingest, &mut unit(2, &two, 8), 7_000, &mut out),
        Outcome::Dropped(DropReason::ClosedEpoch)
    ));
    // Enrolled again under a fresh key (the key file replaced): only that key works.
    let fresh = UnitKey::from_bytes([4; 32]);
    current.insert(UnitId(2), fresh.clone());
    assert_eq!(
        ingest.set_keys(&current, &BTreeMap::new()).replaced,
        [UnitId(2)]
    );
    assert!(matches!(
        hello(&mut ingest, &mut unit(2, &fresh, 10), 8_000, &mut out),
        Outcome::Control(_)
    ));
    assert_eq!(
        hello(&mut ingest, &mut unit(2, &two, 11), 8_100, &mut out),
        Outcome::Dropped(DropReason::BadTag)
    );
    // A withdrawn rotation: the next key stops working before the unit ever used it.
    let spare = UnitKey::from_bytes([5; 32]);
    let c = ingest.set_keys(&current, &BTreeMap::from([(UnitId(1), spare.clone())]));
    assert_eq!(c.rotation, [UnitId(1)]);
    ingest.set_keys(&current, &BTreeMap::new());
    assert_eq!(
        hello(&mut ingest, &mut unit(1, &spare, 20), 9_000, &mut out),
        Outcome::Dropped(DropReason::BadTag)
    );
}
