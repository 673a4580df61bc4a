//! Boot epochs and replays across restarts, with the shipped pieces on both sides: the unit's
//! `EpochFile` and `UnitSession`, the host's `HostState` and `Ingest`, each with its real
//! state file. No network: datagrams are handed across in the test.
//!
//! Checked: a frame captured before a host restart is refused after it (and before it, as a
//! duplicate); the restarted host asks the unit for a new epoch and accepts it at once; a unit
//! that restarts while the host runs is accepted at once with its new epoch; no (unit, epoch,
//! sequence) nonce is ever sealed twice.

use std::collections::{BTreeMap, BTreeSet};
use std::net::SocketAddr;

use edge::epoch::EpochFile;
use edge::session::{SessionConfig, UnitSession};
use host::ingest::{DropReason, Ingest, IngestConfig, Outcome, Outgoing};
use host::state::HostState;
use protocol::{
    Header, Hello, Intrinsics, ModelFamily, ModelVersion, SemVer, UnitId, UnitKey, MAX_PEOPLE,
};

const UNIT: UnitId = UnitId(12);
const FROM: &str = "10.0.0.12:7001";

fn key() -> UnitKey {
    UnitKey::from_bytes([0x2c; 32])
}

fn keys() -> BTreeMap<UnitId, UnitKey> {
    BTreeMap::from([(UNIT, key())])
}

fn session_config() -> SessionConfig {
    SessionConfig {
        unit: UNIT,
        key: key(),
        hello: Hello {
            firmware: SemVer {
                major: 0,
                minor: 1,
                patch: 0,
            },
            model: ModelVersion {
                family: ModelFamily::REF,
                weights_digest: 7,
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
        },
        hello_every_us: 10_000_000,
        status_every_us: 1_000_000,
    }
}

/// A unit: its epoch file and the session sealing in the epoch it holds.
struct Unit {
    epoch: EpochFile,
    session: UnitSession,
    /// Every (unit, epoch, seq) sealed, to prove none repeats.
    nonces: BTreeSet<(u16, u32, u32)>,
}

impl Unit {
    /// Starts (boots) the unit: a new epoch from the file, then its `Hello`.
    fn boot(dir: &std::path::Path, now_us: u64) -> (Unit, Vec<Vec<u8>>) {
        let epoch = EpochFile::begin(&EpochFile::path_in(dir)).unwrap();
        let mut out = Vec::new();
        let session = UnitSession::start(session_config(), epoch.current(), now_us, &mut out);
        let mut u = Unit {
            epoch,
            session,
            nonces: BTreeSet::new(),
        };
        u.note(&out);
        (u, out)
    }

    fn note(&mut self, datagrams: &[Vec<u8>]) {
        for d in datagrams {
            let h = Header::parse(d).unwrap();
            assert!(
                self.nonces.insert((h.unit.0, h.epoch, h.seq)),
                "nonce {h:?} sealed twice"
            );
        }
    }

    fn frame(&mut self, now_us: u64) -> Vec<u8> {
        let mut out = Vec::new();
        self.session.skeletons(now_us, 20_000, &[], &mut out);
        self.note(&out);
        out.pop().unwrap()
    }

    /// Takes the host's datagrams; starts a new epoch if asked, as the pipeline does.
    fn hear_host(&mut self, host_out: &mut Vec<Outgoing>, now_us: u64) -> Vec<Vec<u8>> {
        let mut out = Vec::new();
        for o in host_out.drain(..) {
            self.session
                .downlink(&o.bytes, now_us, now_us + 50, &mut out);
        }
        if self.session.wants_new_epoch() {
            let e = self.epoch.advance().unwrap();
            self.session.start_epoch(e, now_us + 60, &mut out).unwrap();
        }
        self.note(&out);
        out
    }
}

/// A host start: a new downlink epoch from the state file, the units' last epochs closed.
fn host_start(dir: &std::path::Path) -> (Ingest, u32) {
    let state = HostState::begin(dir).unwrap();
    let (epoch, closed) = (state.downlink_epoch(), state.closed_epochs().clone());
    let ingest = Ingest::resume(
        &keys(),
        epoch,
        &closed,
        Box::new(state),
        IngestConfig::default(),
    );
    (ingest, epoch)
}

fn from() -> SocketAddr {
    FROM.parse().unwrap()
}

fn accepted(o: &Outcome) -> bool {
    !matches!(o, Outcome::Dropped(_))
}

fn dirs() -> (tempfile::TempDir, tempfile::TempDir) {
    let (u, h) = (tempfile::tempdir().unwrap(), tempfile::tempdir().unwrap());
    EpochFile::create(&EpochFile::path_in(u.path())).unwrap();
    HostState::create(h.path()).unwrap();
    (u, h)
}

#[test]
fn a_frame_captured_before_a_host_restart_is_refused_as_a_replay_after_it() {
    let (unit_dir, host_dir) = dirs();
    let (mut host, host_epoch_1) = host_start(host_dir.path());
    let mut out = Vec::new();
    let (mut unit, hello) = Unit::boot(unit_dir.path(), 0);
    assert!(accepted(&host.handle(&hello[0], from(), 1_000, &mut out)));
    let mut t = 2_000;
    let captured = unit.frame(t);
    let first = host.handle(&captured, from(), t, &mut out);
    assert!(
        accepted(&first) || first == Outcome::Dropped(DropReason::Unsynced),
        "{first:?}"
    );
    // Replayed into the same host run: a duplicate.
    assert_eq!(
        host.handle(&captured, from(), t + 10, &mut out),
        Outcome::Dropped(DropReason::Replay)
    );
    unit.hear_host(&mut out, t);

    // The host restarts: a new downlink epoch, and the unit's epoch is closed.
    drop(host);
    let (mut host, host_epoch_2) = host_start(host_dir.path());
    assert!(host_epoch_2 > host_epoch_1);
    t += 1_000_000;
    assert_eq!(
        host.handle(&captured, from(), t, &mut out),
        Outcome::Dropped(DropReason::ClosedEpoch)
    );
    // An authentic frame of a closed epoch gets a request for a new epoch...
    assert_eq!(out.len(), 1, "{out:?}");
    assert_eq!(out[0].to, from());
    // ... and the unit's next frames of that epoch are refused too, without a second request.
    let late = unit.frame(t + 10);
    let mut more = Vec::new();
    assert_eq!(
        host.handle(&late, from(), t + 20, &mut more),
        Outcome::Dropped(DropReason::ClosedEpoch)
    );
    assert!(more.is_empty(), "one request per retry interval");
    // The unit persists its next epoch and says hello in it: accepted at once.
    let old_epoch = unit.session.epoch();
    let answer = unit.hear_host(&mut out, t + 100);
    assert_eq!(unit.session.epoch(), old_epoch + 1);
    assert_eq!(
        std::fs::read_to_string(EpochFile::path_in(unit_dir.path()))
            .unwrap()
            .lines()
            .last(),
        Some(format!("epoch = {}", old_epoch + 1).as_str())
    );
    for d in &answer {
        assert!(accepted(&host.handle(d, from(), t + 200, &mut out)));
    }
    let next = unit.frame(t + 300);
    let o = host.handle(&next, from(), t + 400, &mut out);
    assert!(
        accepted(&o) || o == Outcome::Dropped(DropReason::Unsynced),
        "{o:?}"
    );
    // The captured frame stays refused, in this run and in the next; now that the unit is in
    // a new epoch, a replay no longer makes the host ask it for another.
    let mut quiet = Vec::new();
    assert_eq!(
        host.handle(&captured, from(), t + 3_000_000, &mut quiet),
        Outcome::Dropped(DropReason::ClosedEpoch)
    );
    assert!(quiet.is_empty(), "{quiet:?}");
    drop(host);
    let (mut host, _) = host_start(host_dir.path());
    for f in [&captured, &next] {
        assert_eq!(
            host.handle(f, from(), t + 3_000_100, &mut out),
            Outcome::Dropped(DropReason::ClosedEpoch)
        );
    }
    assert_eq!(host.drops().get(DropReason::ClosedEpoch), 2);
}

#[test]
fn a_unit_restarting_while_the_host_runs_is_accepted_at_once_with_its_new_epoch() {
    let (unit_dir, host_dir) = dirs();
    let (mut host, _) = host_start(host_dir.path());
    let mut out = Vec::new();
    let (mut unit, hello) = Unit::boot(unit_dir.path(), 0);
    assert!(accepted(&host.handle(&hello[0], from(), 1_000, &mut out)));
    let old = unit.frame(5_000);
    host.handle(&old, from(), 6_000, &mut out);
    let first_nonces = unit.nonces.clone();
    // The unit restarts (a crash, `Restart=` in systemd) within the same second.
    drop(unit);
    let (mut unit, hello) = Unit::boot(unit_dir.path(), 0);
    assert_eq!(unit.session.epoch(), 2);
    assert!(
        first_nonces.is_disjoint(&unit.nonces),
        "the restarted unit repeated a nonce"
    );
    assert!(accepted(&host.handle(&hello[0], from(), 7_000, &mut out)));
    assert_eq!(
        host.unit_health(UNIT).and_then(|h| h.epoch),
        Some(2),
        "the host follows the new epoch"
    );
    let f = unit.frame(8_000);
    let o = host.handle(&f, from(), 9_000, &mut out);
    assert!(
        accepted(&o) || o == Outcome::Dropped(DropReason::Unsynced),
        "{o:?}"
    );
    // A frame of the unit's previous epoch is now stale.
    assert_eq!(
        host.handle(&old, from(), 10_000, &mut out),
        Outcome::Dropped(DropReason::Replay)
    );
    assert_eq!(host.drops().get(DropReason::ClosedEpoch), 0);
    assert_eq!(host.drops().get(DropReason::StateWrite), 0);
}

#[test]
fn more_people_than_one_frame_holds_all_reach_the_host_with_one_capture_time_and_no_epoch_reuse() {
    let (unit_dir, host_dir) = dirs();
    let (mut host, _) = host_start(host_dir.path());
    let mut out = Vec::new();
    let (mut unit, hello) = Unit::boot(unit_dir.path(), 0);
    host.handle(&hello[0], from(), 1_000, &mut out);
    let people: Vec<protocol::Person> = (0..6)
        .map(|i| protocol::Person {
            index: i,
            joints: protocol::Joints::from_metres(
                &[[0.1 * f32::from(i), 0.0, 2.0]; protocol::JOINT_COUNT],
            ),
            visible: protocol::VisibilityMask::ALL,
            confidence: [200; protocol::JOINT_COUNT],
            score: 200,
        })
        .collect();
    let mut datagrams = Vec::new();
    let n = unit
        .session
        .skeletons(123_456, 20_000, &people, &mut datagrams);
    unit.note(&datagrams);
    assert_eq!(n, people.len().div_ceil(MAX_PEOPLE));
    let mut seen = Vec::new();
    for d in &datagrams {
        let f = protocol::open::<protocol::Uplink>(&key(), d).unwrap();
        let protocol::Uplink::Skeletons(s) = f.message else {
            panic!("{:?}", f.message)
        };
        assert_eq!(s.capture_us, 123_456);
        seen.extend(s.people.iter().map(|p| p.index));
        host.handle(d, from(), 2_000, &mut out);
    }
    assert_eq!(seen, [0, 1, 2, 3, 4, 5]);
    assert_eq!(host.unit_health(UNIT).map(|h| h.received), Some(3));
}

#[test]
fn an_enrolled_unit_starts_from_its_bundle_and_its_first_epoch_is_accepted() {
    let dir = tempfile::tempdir().unwrap();
    let (keys_dir, state_dir) = (dir.path().join("keys"), dir.path().join("state"));
    std::fs::create_dir_all(&state_dir).unwrap();
    HostState::create(&state_dir).unwrap();
    let done = host::enroll::enroll(&host::enroll::Enrolment {
        unit: UNIT.0,
        name: "ward 3, bed 1".into(),
        host_addr: "10.0.0.2:7700".parse().unwrap(),
        keys_dir: keys_dir.clone(),
        state_dir: Some(state_dir.clone()),
        out: dir.path().join("bundle"),
    })
    .unwrap();
    // The unit's side reads the bundle as the unit does: its configuration and key...
    let text = std::fs::read_to_string(&done.bundle[0]).unwrap();
    let mut cfg = edge::config::UnitConfig::parse(&text, "unit.toml").unwrap();
    cfg.check().unwrap();
    assert_eq!(cfg.unit_id, UNIT.0);
    assert_eq!(cfg.host, "10.0.0.2:7700");
    cfg.key_file = done.bundle[1].clone();
    let key = cfg.key().unwrap();
    // ... and its epoch file, installed in its state directory.
    let unit_state = dir.path().join("unit-state");
    std::fs::create_dir_all(&unit_state).unwrap();
    std::fs::copy(&done.bundle[2], EpochFile::path_in(&unit_state)).unwrap();
    let epoch = EpochFile::begin(&EpochFile::path_in(&unit_state)).unwrap();
    assert_eq!(epoch.current(), 1);
    let mut sc = session_config();
    sc.key = key;
    let mut hello = Vec::new();
    UnitSession::start(sc, epoch.current(), 0, &mut hello);
    // The host with the keys it loads from its directory accepts the unit's first frame.
    let keys = host::keys::load_dir(&keys_dir).unwrap();
    let state = HostState::begin(&state_dir).unwrap();
    let (e, closed) = (state.downlink_epoch(), state.closed_epochs().clone());
    let mut ingest = Ingest::resume(
        &keys.current,
        e,
        &closed,
        Box::new(state),
        IngestConfig::default(),
    );
    let mut out = Vec::new();
    assert!(accepted(&ingest.handle(&hello[0], from(), 1_000, &mut out)));
}
