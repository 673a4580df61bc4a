//! The MQTT output against a real Mosquitto broker, started here on a free loopback port:
//! status, tracks, events and retained unit health arrive on the documented topics; the
//! broker is restarted mid-scene, the host reconnects by itself and the fall raised while
//! the broker was down still arrives; the host's last will says offline when it dies, and a
//! clean stop says so itself.

use super::common;

use std::collections::BTreeMap;
use std::path::{Path, PathBuf};
use std::process::{Child, Command, Stdio};
use std::time::{Duration, Instant};

use common::live::{
    free_port, health, play, program, recorded_fall_scene, scratch, step_time_s, FALL_AT_S,
};
use common::site_text;
use host::events::Event as HostEvent;
use host::output::mqtt::{self, Received, Topics};
use host::service::{HostClock, Outputs};
use host::site::Site;
use rumqttc::{AsyncClient, Event, MqttOptions, Packet, QoS};
use tokio::sync::mpsc;

/// A Mosquitto process with a persistent store in `dir` (so a restart keeps the test
/// subscriber's session, as a production broker would).
struct Broker {
    exe: PathBuf,
    conf: PathBuf,
    log: PathBuf,
    port: u16,
    child: Option<Child>,
}

impl Broker {
    fn new(exe: &Path, dir: &Path, port: u16) -> Broker {
        Self::with(exe, dir, port, "")
    }

    /// A broker on `port` (plain, loopback) with `extra` configuration after it (another
    /// listener, for example).
    fn with(exe: &Path, dir: &Path, port: u16, extra: &str) -> Broker {
        let store = dir.join("store");
        std::fs::create_dir_all(&store).unwrap();
        // Started as root, mosquitto drops to its own user, which must be able to write here.
        use std::os::unix::fs::PermissionsExt;
        std::fs::set_permissions(&store, std::fs::Permissions::from_mode(0o777)).unwrap();
        let conf = dir.join("mosquitto.conf");
        std::fs::write(
            &conf,
            format!(
                "allow_anonymous true\npersistence true\npersistence_location {}/\n\
                 listener {port} 127.0.0.1\n{extra}",
                store.display()
            ),
        )
        .unwrap();
        Broker {
            exe: exe.to_path_buf(),
            conf,
            log: dir.join("mosquitto.log"),
            port,
            child: None,
        }
    }

    /// Starts it and waits (a failure guard) until it accepts connections.
    fn start(&mut self) {
        let log = std::fs::OpenOptions::new()
            .create(true)
            .append(true)
            .open(&self.log)
            .unwrap();
        let child = Command::new(&self.exe)
            .arg("-c")
            .arg(&self.conf)
            .stdout(Stdio::null())
            .stderr(log)
            .spawn()
            .expect("mosquitto starts");
        self.child = Some(child);
        let deadline = Instant::now() + Duration::from_secs(10);
        while std::net::TcpStream::connect(("127.0.0.1", self.port)).is_err() {
            assert!(
                Instant::now() < deadline,
                "mosquitto did not listen: {}",
                self.log_text()
            );
            std::thread::sleep(Duration::from_millis(50));
        }
    }

    /// Stops it as an operator would (SIGTERM: it saves its store) and waits for it.
    fn stop(&mut self) {
        if let Some(mut c) = self.child.take() {
            let _ = Command::new("kill")
                .arg("-TERM")
                .arg(c.id().to_string())
                .status();
            let deadline = Instant::now() + Duration::from_secs(10);
            while c.try_wait().unwrap().is_none() {
                if Instant::now() > deadline {
                    let _ = c.kill();
                }
                std::thread::sleep(Duration::from_millis(20));
            }
        }
    }

    fn log_text(&self) -> String {
        std::fs::read_to_string(&self.log).unwrap_or_default()
    }
}

impl Drop for Broker {
    fn drop(&mut self) {
        if let Some(mut c) = self.child.take() {
            let _ = c.kill();
            let _ = c.wait();
        }
    }
}

/// What the test's subscribers see.
#[derive(Debug)]
enum Seen {
    Subscribed,
    Publish {
        topic: String,
        payload: Vec<u8>,
        retain: bool,
    },
}

/// A subscriber to `ceiling-pose/#` at QoS 1 that reconnects by itself; with
/// `persistent`, its session (and so what it missed) survives a broker restart.
fn subscriber(
    port: u16,
    id: &str,
    persistent: bool,
) -> (mpsc::UnboundedReceiver<Seen>, tokio::task::JoinHandle<()>) {
    let mut o = MqttOptions::new(id, "127.0.0.1", port);
    o.set_clean_session(!persistent);
    o.set_keep_alive(Duration::from_secs(5));
    o.set_max_packet_size(1 << 20, 1 << 20);
    let (client, mut el) = AsyncClient::new(o, 64);
    let (tx, rx) = mpsc::unbounded_channel();
    let task = tokio::spawn(async move {
        loop {
            match el.poll().await {
                Ok(Event::Incoming(Packet::ConnAck(_))) => {
                    let _ = client.try_subscribe("ceiling-pose/#", QoS::AtLeastOnce);
                    let _ = client.try_subscribe("homeassistant/#", QoS::AtLeastOnce);
                }
                Ok(Event::Incoming(Packet::SubAck(_))) => {
                    let _ = tx.send(Seen::Subscribed);
                }
                Ok(Event::Incoming(Packet::Publish(p))) => {
                    let seen = Seen::Publish {
                        topic: p.topic.clone(),
                        payload: p.payload.to_vec(),
                        retain: p.retain,
                    };
                    if tx.send(seen).is_err() {
                        return;
                    }
                }
                Ok(_) => {}
                Err(_) => tokio::time::sleep(Duration::from_millis(100)).await,
            }
        }
    });
    (rx, task)
}

/// Waits (a failure guard, 30 s) for a message on `topics` that `want` accepts; `want` sees
/// the parsed message and its retain flag.
async fn until(
    rx: &mut mpsc::UnboundedReceiver<Seen>,
    topics: &Topics,
    what: &str,
    mut want: impl FnMut(&Received, bool) -> bool,
) -> Received {
    let deadline = tokio::time::Instant::now() + Duration::from_secs(30);
    loop {
        let seen = tokio::time::timeout_at(deadline, rx.recv())
            .await
            .unwrap_or_else(|_| panic!("no {what} within 30 s"))
            .expect("the subscriber runs");
        if let Seen::Publish {
            topic,
            payload,
            retain,
        } = seen
        {
            if let Some(r) = topics.parse(&topic, &payload) {
                if want(&r, retain) {
                    return r;
                }
            }
        }
    }
}

async fn subscribed(rx: &mut mpsc::UnboundedReceiver<Seen>) {
    let deadline = tokio::time::Instant::now() + Duration::from_secs(30);
    loop {
        match tokio::time::timeout_at(deadline, rx.recv()).await {
            Ok(Some(Seen::Subscribed)) => return,
            Ok(Some(_)) => {}
            _ => panic!("not subscribed within 30 s"),
        }
    }
}

fn mqtt_site(port: u16, room: &str) -> Site {
    let text = format!(
        "{}\n[mqtt]\nhost = \"127.0.0.1\"\nport = {port}\nroom = \"{room}\"\n\
         tracks_rate_hz = 10.0\nhealth_every_s = 0.5\nreconnect_max_s = 1.0\nkeep_alive_s = 5\n",
        site_text("rising", "")
    );
    Site::parse(&text, Path::new("mqtt-test.toml")).unwrap()
}

/// Which piece of the retained state `r` is: the online status, the site's health or one
/// unit's; none for anything else.
fn retained_name(r: &Received) -> Option<String> {
    match r {
        r if is_status(r, "online", None) => Some("status".to_string()),
        Received::Health(_) => Some("health".to_string()),
        Received::UnitHealth(u, _) => Some(format!("unit {u}")),
        _ => None,
    }
}

fn is_status(r: &Received, state: &str, reason: Option<&str>) -> bool {
    matches!(r, Received::Status(s) if s.state == state && s.reason.as_deref() == reason)
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn a_real_broker_gets_tracks_events_and_health_across_a_restart() {
    let Some(exe) = program("mosquitto", "mosquitto") else {
        return;
    };
    let dir = scratch("mqtt");
    let port = free_port();
    let mut broker = Broker::new(&exe, &dir, port);
    broker.start();
    let (_, _, steps) = recorded_fall_scene(&dir.join("rec"), 7.0);
    let fall = steps
        .iter()
        .flat_map(|s| &s.events)
        .find(|e| e.kind.name() == "fall")
        .expect("the scene has a fall")
        .clone();
    let (mut rx, sub) = subscriber(port, "test-watcher", true);
    subscribed(&mut rx).await;

    let site = mqtt_site(port, "bay-1");
    let settings = site.mqtt.clone().unwrap();
    let topics = Topics::new(&settings, &site.name);
    assert_eq!(topics.base(), "ceiling-pose/events-test/bay-1");
    let outputs = Outputs::new(1 << 16);
    outputs.health.send_replace(health(1_000_000));
    let clock = HostClock::start();
    let metrics = host::metrics::Metrics::new(&site.name, clock);
    let host = tokio::spawn(mqtt::run(
        site.clone(),
        settings.clone(),
        outputs.updates.subscribe(),
        outputs.events.subscribe(),
        outputs.health.subscribe(),
        clock,
        metrics.output("mqtt"),
    ));

    // Connected: online, every unit's health on its own topic, tracks (nobody yet).
    until(&mut rx, &topics, "online status", |r, _| {
        is_status(r, "online", None)
    })
    .await;
    for unit in [1u16, 2, 3] {
        let r = until(
            &mut rx,
            &topics,
            "unit health",
            |r, _| matches!(r, Received::UnitHealth(u, _) if *u == unit),
        )
        .await;
        let Received::UnitHealth(_, p) = r else {
            unreachable!()
        };
        assert_eq!((p.site.as_str(), p.room.as_str()), ("events-test", "bay-1"));
        assert_eq!(p.health.online, unit != 3, "{p:?}");
    }
    until(
        &mut rx,
        &topics,
        "health",
        |r, _| matches!(r, Received::Health(h) if h.units.len() == 3 && h.accepted == 540),
    )
    .await;

    // The first part of the scene: someone walks into the aisle.
    let split = steps
        .iter()
        .position(|s| step_time_s(s) > FALL_AT_S - 0.3)
        .unwrap();
    play(&outputs, &steps[..split]).await;
    until(&mut rx, &topics, "the aisle entry", |r, _| {
        matches!(r, Received::Event(e) if e.event.kind.name() == "zone_entered" && e.event.zone.as_deref() == Some("aisle"))
    })
    .await;
    let before = until(
        &mut rx,
        &topics,
        "a tracked person",
        |r, _| matches!(r, Received::Tracks(t) if !t.tracks.is_empty()),
    )
    .await;
    let Received::Tracks(before) = before else {
        unreachable!()
    };

    // The broker goes away; meanwhile the second person falls.
    broker.stop();
    play(&outputs, &steps[split..]).await;
    broker.start();

    // Back by itself: the fall arrives (at least once), and so do fresh tracks with both people.
    let mut falls = Vec::new();
    let mut fresh = None;
    let deadline = Instant::now() + Duration::from_secs(30);
    while falls.is_empty() || fresh.is_none() {
        assert!(
            Instant::now() < deadline,
            "no fall or no tracks after the restart: {}",
            broker.log_text()
        );
        let r = until(&mut rx, &topics, "messages after the restart", |r, _| {
            matches!(r, Received::Event(_) | Received::Tracks(_))
        })
        .await;
        match r {
            Received::Event(e) if e.event.kind.name() == "fall" => falls.push(e),
            Received::Tracks(t)
                if t.seq > before.seq && t.tracks.iter().any(|p| Some(p.id) == fall.track) =>
            {
                fresh = Some(t)
            }
            _ => {}
        }
    }
    // Sent again after the reconnection, the fall is the same message: the same uid, the
    // same wall-clock time, which receivers drop duplicates by.
    assert!(falls.iter().all(|e| **e == *falls[0]), "{falls:?}");
    assert_eq!(falls[0].event, fall);
    assert_eq!(falls[0].uid, clock.event_uid(fall.id));
    assert_eq!(falls[0].time, clock.rfc3339(fall.time_us));
    let fresh = fresh.unwrap();
    assert_eq!(fresh.tracks.len(), 2, "{fresh:?}");

    // A late subscriber gets the retained state: online, health, every unit. The broker sends
    // retained messages in an order of its own, and only once (what follows is live, without
    // the retain flag), so every one is counted whichever comes first.
    let (mut late, late_task) = subscriber(port, "test-late", false);
    let mut missing = vec![
        "status".to_string(),
        "health".to_string(),
        "unit 1".to_string(),
        "unit 2".to_string(),
        "unit 3".to_string(),
    ];
    while !missing.is_empty() {
        let what = format!("retained {}", missing.join(", "));
        let r = until(&mut late, &topics, &what, |r, retain| {
            retain && retained_name(r).is_some_and(|n| missing.contains(&n))
        })
        .await;
        let name = retained_name(&r).expect("accepted above");
        missing.retain(|m| *m != name);
    }
    late_task.abort();

    // A second host (another room) that dies: the broker says so with its last will.
    let site_b = mqtt_site(port, "bay-2");
    let topics_b = Topics::new(site_b.mqtt.as_ref().unwrap(), &site_b.name);
    let outputs_b = Outputs::new(16);
    let host_b = tokio::spawn(mqtt::run(
        site_b.clone(),
        site_b.mqtt.clone().unwrap(),
        outputs_b.updates.subscribe(),
        outputs_b.events.subscribe(),
        outputs_b.health.subscribe(),
        HostClock::start(),
        host::metrics::OutputMetrics::detached(),
    ));
    until(&mut rx, &topics_b, "bay-2 online", |r, _| {
        is_status(r, "online", None)
    })
    .await;
    host_b.abort();
    until(&mut rx, &topics_b, "bay-2's last will", |r, _| {
        is_status(r, "offline", Some("connection_lost"))
    })
    .await;

    // The first host stops cleanly: it says offline itself, having connected twice.
    drop(outputs);
    let stats = tokio::time::timeout(Duration::from_secs(30), host)
        .await
        .expect("the MQTT output ends")
        .unwrap()
        .unwrap();
    until(&mut rx, &topics, "offline status", |r, _| {
        is_status(r, "offline", Some("stopped"))
    })
    .await;
    assert_eq!(stats.connections, 2, "{stats:?}");
    assert!(stats.published > 20, "{stats:?}");
    // The output's metrics say the same.
    let o = metrics.output("mqtt");
    assert_eq!(
        (o.delivered.get(), o.dropped.get(), o.backlog.get()),
        (stats.published, stats.dropped, 0)
    );
    sub.abort();
    drop(broker);
    drop(outputs_b);
    let _ = std::fs::remove_dir_all(&dir);
}

/// A CA, and certificates it signs for `names` (IP addresses or DNS names), for servers or
/// clients; PEM.
struct Pki {
    ca_pem: String,
    issuer: rcgen::Issuer<'static, rcgen::KeyPair>,
}

impl Pki {
    fn new(name: &str) -> Pki {
        let mut p = rcgen::CertificateParams::new(Vec::<String>::new()).unwrap();
        p.is_ca = rcgen::IsCa::Ca(rcgen::BasicConstraints::Unconstrained);
        p.distinguished_name.push(rcgen::DnType::CommonName, name);
        p.key_usages = vec![
            rcgen::KeyUsagePurpose::KeyCertSign,
            rcgen::KeyUsagePurpose::DigitalSignature,
        ];
        let key = rcgen::KeyPair::generate().unwrap();
        let ca = p.self_signed(&key).unwrap();
        Pki {
            ca_pem: ca.pem(),
            issuer: rcgen::Issuer::new(p, key),
        }
    }

    /// (certificate, key) for `names`, a server's or a client's.
    fn leaf(&self, names: &[&str], server: bool) -> (String, String) {
        let names: Vec<String> = names.iter().map(|n| n.to_string()).collect();
        let mut p = rcgen::CertificateParams::new(names).unwrap();
        p.distinguished_name.push(
            rcgen::DnType::CommonName,
            if server { "broker" } else { "host" },
        );
        p.extended_key_usages = vec![if server {
            rcgen::ExtendedKeyUsagePurpose::ServerAuth
        } else {
            rcgen::ExtendedKeyUsagePurpose::ClientAuth
        }];
        p.use_authority_key_identifier_extension = true;
        let key = rcgen::KeyPair::generate().unwrap();
        let cert = p.signed_by(&key, &self.issuer).unwrap();
        (cert.pem(), key.serialize_pem())
    }
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn tls_to_mosquitto_with_a_client_certificate_and_hosts_that_must_not_connect() {
    let Some(exe) = program("mosquitto", "mosquitto") else {
        return;
    };
    let dir = scratch("mqtt-tls");
    let write = |name: &str, text: &str| std::fs::write(dir.join(name), text).unwrap();
    // The ward's CA, made here: the broker's certificate for 127.0.0.1, the host's client
    // certificate; and a CA nobody should trust.
    let ward = Pki::new("ward CA");
    let (server, server_key) = ward.leaf(&["127.0.0.1", "localhost"], true);
    let (client, client_key) = ward.leaf(&["ceiling-pose-host"], false);
    let stranger = Pki::new("stranger CA");
    write("ca.pem", &ward.ca_pem);
    write("server.pem", &server);
    write("server.key", &server_key);
    write("client.pem", &client);
    write("client.key", &client_key);
    write("stranger-ca.pem", &stranger.ca_pem);
    // The broker: a plain loopback listener (the test's subscriber) and a TLS one that
    // wants a client certificate signed by the ward's CA.
    let (plain, tls) = (free_port(), free_port());
    let d = dir.display();
    let mut broker = Broker::with(
        &exe,
        &dir,
        plain,
        &format!(
            "listener {tls} 127.0.0.1\ncafile {d}/ca.pem\ncertfile {d}/server.pem\n\
             keyfile {d}/server.key\nrequire_certificate true\n"
        ),
    );
    broker.start();
    let (mut rx, sub) = subscriber(plain, "tls-watcher", false);
    subscribed(&mut rx).await;

    let site = |room: &str, files: &str| {
        let text = format!(
            "{}\n[mqtt]\nhost = \"127.0.0.1\"\nport = {tls}\nroom = \"{room}\"\n\
             reconnect_max_s = 1.0\nkeep_alive_s = 5\ntls = true\n{files}",
            site_text("rising", "")
        );
        Site::parse(&text, &dir.join("site.toml")).unwrap()
    };
    let certs = "client_cert_file = \"client.pem\"\nclient_key_file = \"client.key\"\n";
    let start = |site: &Site, outputs: &Outputs, clock: HostClock| {
        tokio::spawn(mqtt::run(
            site.clone(),
            site.mqtt.clone().unwrap(),
            outputs.updates.subscribe(),
            outputs.events.subscribe(),
            outputs.health.subscribe(),
            clock,
            host::metrics::OutputMetrics::detached(),
        ))
    };
    // One host does not trust the broker's CA, one has no client certificate; the third
    // has both.
    let untrusting = site(
        "untrusting",
        &format!("ca_file = \"stranger-ca.pem\"\n{certs}"),
    );
    let anonymous = site("anonymous", "ca_file = \"ca.pem\"\n");
    let good = site("good", &format!("ca_file = \"ca.pem\"\n{certs}"));
    assert_eq!(
        good.mqtt.as_ref().unwrap().ca_file,
        Some(dir.join("ca.pem"))
    );
    let outputs = [Outputs::new(64), Outputs::new(64), Outputs::new(64)];
    let clock = HostClock::start();
    let hosts = [
        start(&untrusting, &outputs[0], clock),
        start(&anonymous, &outputs[1], clock),
        start(&good, &outputs[2], clock),
    ];
    let topics = Topics::new(good.mqtt.as_ref().unwrap(), &good.name);
    until(&mut rx, &topics, "the good host online over TLS", |r, _| {
        is_status(r, "online", None)
    })
    .await;
    let fall = HostEvent {
        id: 1,
        time_us: 1_000_000,
        track: Some(3),
        unit: None,
        zone: None,
        kind: host::events::EventKind::Fall {
            impact_us: 900_000,
            drop_m: 1.2,
            peak_speed_m_s: 3.0,
            head_m: 0.2,
            position: [1.0, 1.0],
        },
        evidence: Vec::new(),
    };
    outputs[2]
        .events
        .send(std::sync::Arc::new(fall.clone()))
        .unwrap();
    let got = until(&mut rx, &topics, "the fall over TLS", |r, _| {
        matches!(r, Received::Event(_))
    })
    .await;
    let Received::Event(e) = got else {
        unreachable!()
    };
    assert_eq!((e.event.clone(), e.uid.clone()), (fall, clock.event_uid(1)));
    // The other two never got through (they have tried for as long, and go on trying).
    tokio::time::sleep(Duration::from_secs(2)).await;
    let mut others = Vec::new();
    while let Ok(seen) = rx.try_recv() {
        if let Seen::Publish { topic, .. } = seen {
            if !topic.contains("/good/") {
                others.push(topic);
            }
        }
    }
    assert!(others.is_empty(), "{others:?}");
    assert!(!hosts[0].is_finished() && !hosts[1].is_finished());
    for h in hosts {
        h.abort();
    }
    sub.abort();
    drop(broker);
    let _ = std::fs::remove_dir_all(&dir);
}

#[test]
fn tls_settings_that_cannot_work_are_refused_naming_the_file() {
    let base = site_text("rising", "");
    let parse = |extra: &str| {
        Site::parse(
            &format!("{base}\n[mqtt]\nhost = \"b\"\n{extra}"),
            Path::new("/etc/cp/site.toml"),
        )
    };
    let e = parse("ca_file = \"ca.pem\"\n").unwrap_err();
    assert_eq!(e.key(), Some("mqtt.ca_file"), "{e}");
    assert!(e.to_string().contains("tls = true"), "{e}");
    let e = parse("tls = true\nclient_cert_file = \"c.pem\"\n").unwrap_err();
    assert_eq!(e.key(), Some("mqtt.client_key_file"), "{e}");
    let s = parse("tls = true\nca_file = \"missing-ca.pem\"\n").unwrap();
    let e = mqtt::options(s.mqtt.as_ref().unwrap(), &s.name).unwrap_err();
    assert!(
        e.to_string()
            .contains("mqtt.ca_file /etc/cp/missing-ca.pem"),
        "{e}"
    );
}

/// Reads until a JSON message has come on each of `want`: the last of each, and whether it
/// was retained.
async fn all_of(
    rx: &mut mpsc::UnboundedReceiver<Seen>,
    want: &[String],
) -> BTreeMap<String, (serde_json::Value, bool)> {
    let mut got = BTreeMap::new();
    let deadline = tokio::time::Instant::now() + Duration::from_secs(30);
    while !want.iter().all(|t| got.contains_key(t)) {
        let seen = tokio::time::timeout_at(deadline, rx.recv())
            .await
            .unwrap_or_else(|_| panic!("within 30 s, only {:?}", got.keys()));
        if let Some(Seen::Publish {
            topic,
            payload,
            retain,
        }) = seen
        {
            if let Ok(v) = serde_json::from_slice(&payload) {
                got.insert(topic, (v, retain));
            }
        }
    }
    got
}

/// Waits for a message on `topic` whose JSON payload satisfies `ok`; the payload and whether
/// it was retained.
async fn json_on(
    rx: &mut mpsc::UnboundedReceiver<Seen>,
    topic: &str,
    ok: impl Fn(&serde_json::Value) -> bool,
) -> (serde_json::Value, bool) {
    let deadline = tokio::time::Instant::now() + Duration::from_secs(30);
    loop {
        let seen = tokio::time::timeout_at(deadline, rx.recv())
            .await
            .unwrap_or_else(|_| panic!("nothing fitting on {topic} within 30 s"));
        if let Some(Seen::Publish {
            topic: t,
            payload,
            retain,
        }) = seen
        {
            if t == topic {
                let v: serde_json::Value = serde_json::from_slice(&payload).unwrap();
                if ok(&v) {
                    return (v, retain);
                }
            }
        }
    }
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn home_assistant_discovers_zones_beds_units_and_the_fall_alarm_and_sees_their_states() {
    let Some(exe) = program("mosquitto", "mosquitto") else {
        return;
    };
    let dir = scratch("mqtt-ha");
    let port = free_port();
    let mut broker = Broker::new(&exe, &dir, port);
    broker.start();
    let (mut rx, sub) = subscriber(port, "ha-watcher", false);
    subscribed(&mut rx).await;
    let site = mqtt_site(port, "bay-3");
    let outputs = Outputs::new(64);
    let clock = HostClock::start();
    let host = tokio::spawn(mqtt::run(
        site.clone(),
        site.mqtt.clone().unwrap(),
        outputs.updates.subscribe(),
        outputs.events.subscribe(),
        outputs.health.subscribe(),
        clock,
        host::metrics::OutputMetrics::detached(),
    ));
    // Configs arrive for every zone, the bed, both units and the fall alarm, retained, each
    // naming state and availability topics the host publishes.
    let node = "homeassistant/binary_sensor/ceiling_pose_events-test_bay-3";
    let base = "ceiling-pose/events-test/bay-3";
    let objects = [
        "zone_bed-1_occupancy",
        "zone_aisle_occupancy",
        "bed_bed-1_exit",
        "fall_alarm",
        "unit_1_online",
        "unit_2_online",
    ];
    let fps = "homeassistant/sensor/ceiling_pose_events-test_bay-3/unit_1_fps/config".to_string();
    let mut want: Vec<String> = objects
        .iter()
        .map(|o| format!("{node}/{o}/config"))
        .collect();
    want.push(fps.clone());
    let got = all_of(&mut rx, &want).await;
    let mut configs = BTreeMap::new();
    for object in objects {
        let v = got[&format!("{node}/{object}/config")].0.clone();
        assert_eq!(v["availability_topic"], format!("{base}/status"));
        assert_eq!(
            v["device"]["identifiers"][0],
            "ceiling_pose_events-test_bay-3"
        );
        configs.insert(object, v);
    }
    let v = &got[&fps].0;
    assert_eq!(v["state_topic"], format!("{base}/units/1/health"));
    assert_eq!(v["unit_of_measurement"], "Hz");
    assert_eq!(configs["unit_1_online"]["device_class"], "connectivity");
    let (c, b, f) = (
        &configs["zone_bed-1_occupancy"],
        &configs["bed_bed-1_exit"],
        &configs["fall_alarm"],
    );
    assert_eq!(
        (c["device_class"].as_str(), b["device_class"].as_str()),
        (Some("occupancy"), Some("safety"))
    );
    let topic = |v: &serde_json::Value| v["state_topic"].as_str().unwrap().to_string();
    let (zone_t, bed_t, fall_t) = (topic(c), topic(b), topic(f));
    assert_eq!(zone_t, format!("{base}/zones/bed-1/state"));
    // Their states from the start: nobody in bed, no exit, no fall.
    let (v, _) = json_on(&mut rx, &zone_t, |_| true).await;
    assert_eq!(
        (v["occupied"].as_bool(), v["occupancy"].as_u64()),
        (Some(false), Some(0))
    );
    assert_eq!(
        json_on(&mut rx, &bed_t, |_| true).await.0["bed_exit"],
        false
    );
    assert_eq!(json_on(&mut rx, &fall_t, |_| true).await.0["active"], false);

    // The patient gets into bed, leaves it, comes back; someone falls and gets up.
    let ev = |id: u64, zone: Option<&str>, kind: host::events::EventKind| {
        std::sync::Arc::new(HostEvent {
            id,
            time_us: 1_000_000 * i64::try_from(id).unwrap(),
            track: Some(1),
            unit: None,
            zone: zone.map(str::to_string),
            kind,
            evidence: Vec::new(),
        })
    };
    use host::events::{BedStage, EventKind};
    let send = |e| outputs.events.send(e).unwrap();
    send(ev(
        1,
        Some("bed-1"),
        EventKind::ZoneEntered {
            entered_us: 0,
            occupancy: 1,
        },
    ));
    let (v, _) = json_on(&mut rx, &zone_t, |v| v["occupied"] == true).await;
    assert_eq!(v["occupancy"], 1);
    send(ev(
        2,
        Some("bed-1"),
        EventKind::BedExit {
            level: host::site::BedExitLevel::OutOfBed,
            stage: BedStage::OutOfBed,
            stages: Vec::new(),
        },
    ));
    let (v, _) = json_on(&mut rx, &bed_t, |v| v["bed_exit"] == true).await;
    assert_eq!(v["level"], "out-of-bed");
    send(ev(
        3,
        Some("bed-1"),
        EventKind::ZoneEntered {
            entered_us: 0,
            occupancy: 1,
        },
    ));
    json_on(&mut rx, &bed_t, |v| v["bed_exit"] == false).await;
    send(ev(
        4,
        None,
        EventKind::Fall {
            impact_us: 0,
            drop_m: 1.2,
            peak_speed_m_s: 3.0,
            head_m: 0.2,
            position: [3.0, 2.0],
        },
    ));
    let (v, _) = json_on(&mut rx, &fall_t, |v| v["active"] == true).await;
    assert_eq!(v["falls"][0], clock.event_uid(4));
    send(ev(
        5,
        None,
        EventKind::FallCleared {
            fall_event: 4,
            down_s: 6.0,
        },
    ));
    json_on(&mut rx, &fall_t, |v| v["active"] == false).await;
    // Home Assistant starting later finds it all retained: the configs and the latest
    // states (the patient in bed, no exit, no fall).
    let (mut late, late_sub) = subscriber(port, "ha-late", false);
    let mut want: Vec<String> = configs
        .keys()
        .map(|o| format!("{node}/{o}/config"))
        .collect();
    want.extend([zone_t.clone(), bed_t.clone(), fall_t.clone()]);
    let got = all_of(&mut late, &want).await;
    for t in &want {
        assert!(got[t].1, "{t} retained");
    }
    assert_eq!(got[&zone_t].0["occupied"], true);
    assert_eq!(got[&bed_t].0["bed_exit"], false);
    assert_eq!(got[&fall_t].0["active"], false);
    late_sub.abort();
    drop(outputs);
    let _ = tokio::time::timeout(Duration::from_secs(10), host).await;
    sub.abort();
    drop(broker);
    let _ = std::fs::remove_dir_all(&dir);
}
