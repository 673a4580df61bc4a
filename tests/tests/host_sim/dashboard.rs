//! The dashboard over real sockets: its access rules on HTTP and WebSocket, a browser that
//! stops reading (it skips to the latest state, the host never waits), and the page in a
//! real headless Chromium against a host fed a recorded scene with a fall, checked through
//! the DOM the page built.

use super::common;

use std::collections::BTreeSet;
use std::net::SocketAddr;
use std::process::{Command, Stdio};
use std::time::{Duration, Instant};

use common::live::{health, play, program, recorded_fall_scene, scratch};
use futures_util::StreamExt;
use host::dashboard::{feed, serve, Hub, ServeConfig};
use host::output::json::{Message, TrackJson, TracksMessage};
use host::service::{HostClock, Outputs};
use tokio::io::{AsyncReadExt, AsyncWriteExt};
use tokio_tungstenite::tungstenite::{self, client::IntoClientRequest};

const TOKEN: &str = "test-token-0123456789abcdef";

async fn server(cfg: ServeConfig, capacity: usize) -> (SocketAddr, Hub) {
    let listener = tokio::net::TcpListener::bind("127.0.0.1:0").await.unwrap();
    let addr = listener.local_addr().unwrap();
    let hub = Hub::new(capacity, 100);
    tokio::spawn(serve(listener, hub.clone(), cfg));
    (addr, hub)
}

/// One HTTP/1.1 GET; returns the status code and the body.
async fn get(addr: SocketAddr, path: &str, host: &str, headers: &[(&str, &str)]) -> (u16, String) {
    let mut s = tokio::net::TcpStream::connect(addr).await.unwrap();
    let mut req = format!("GET {path} HTTP/1.1\r\nHost: {host}\r\nConnection: close\r\n");
    for (k, v) in headers {
        req.push_str(&format!("{k}: {v}\r\n"));
    }
    req.push_str("\r\n");
    s.write_all(req.as_bytes()).await.unwrap();
    let mut resp = Vec::new();
    tokio::time::timeout(Duration::from_secs(10), s.read_to_end(&mut resp))
        .await
        .expect("the server answers")
        .unwrap();
    let text = String::from_utf8_lossy(&resp).to_string();
    let code = text
        .split(' ')
        .nth(1)
        .and_then(|c| c.parse().ok())
        .unwrap_or(0);
    let body = text
        .split_once("\r\n\r\n")
        .map(|(_, b)| b.to_string())
        .unwrap_or_default();
    (code, body)
}

/// Opens the WebSocket at `path`, with an `Origin` header if given; the HTTP status of a
/// refusal as the error.
async fn ws(
    addr: SocketAddr,
    path: &str,
    origin: Option<&str>,
) -> Result<
    tokio_tungstenite::WebSocketStream<tokio_tungstenite::MaybeTlsStream<tokio::net::TcpStream>>,
    u16,
> {
    let mut req = format!("ws://{addr}{path}").into_client_request().unwrap();
    if let Some(o) = origin {
        req.headers_mut().insert("Origin", o.parse().unwrap());
    }
    match tokio_tungstenite::connect_async(req).await {
        Ok((s, _)) => Ok(s),
        Err(tungstenite::Error::Http(r)) => Err(r.status().as_u16()),
        Err(e) => panic!("WebSocket failed: {e}"),
    }
}

async fn next_json(
    s: &mut tokio_tungstenite::WebSocketStream<
        tokio_tungstenite::MaybeTlsStream<tokio::net::TcpStream>,
    >,
) -> serde_json::Value {
    loop {
        let m = tokio::time::timeout(Duration::from_secs(20), s.next())
            .await
            .expect("a message in time")
            .expect("the stream is open")
            .unwrap();
        if let tungstenite::Message::Text(t) = m {
            return serde_json::from_str(t.as_str()).unwrap();
        }
    }
}

fn tracks(seq: u64, n: usize) -> Message {
    let joints = [[1.234, 2.345, 1.5]; protocol::JOINT_COUNT];
    Message::Tracks(TracksMessage {
        site: "lag".into(),
        seq,
        time_us: 0,
        unix_ms: 0,
        time: "1970-01-01T00:00:00.000Z".into(),
        part: 0,
        parts: 1,
        tracks: (0..n as u64)
            .map(|id| TrackJson {
                id,
                state: host::output::json::State::Confirmed,
                time_us: 0,
                position: [1.0, 2.0],
                velocity: [0.0; 3],
                joints,
                sigma_m: [0.02; protocol::JOINT_COUNT],
                observed: 0x7fff,
                units: vec![1, 2],
                hits: 100,
            })
            .collect(),
    })
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn with_a_token_http_and_websocket_need_it() {
    let cfg = ServeConfig {
        token: Some(TOKEN.into()),
        ..Default::default()
    };
    let (addr, hub) = server(cfg, 16).await;
    hub.publish(&tracks(7, 1));
    let host = addr.to_string();
    // A token server answers any Host (it may sit behind a name), but only with the token.
    for path in ["/", "/state.json", "/?token=wrong-token-0123456789"] {
        let (code, body) = get(addr, path, "dashboard.ward.example", &[]).await;
        assert_eq!(code, 401, "{path}: {body}");
        assert!(!body.contains("\"tracks\""), "{body}");
    }
    let (code, page) = get(addr, &format!("/?token={TOKEN}"), &host, &[]).await;
    assert_eq!(code, 200);
    assert!(page.contains("<canvas id=\"plan\"") && page.contains("assets/app.js"));
    let bearer = format!("Bearer {TOKEN}");
    let (code, state) = get(addr, "/state.json", &host, &[("Authorization", &bearer)]).await;
    assert_eq!(code, 200);
    let v: serde_json::Value = serde_json::from_str(&state).unwrap();
    assert_eq!(v[0]["type"], "tracks");
    assert_eq!(v[0]["seq"], 7);
    // The assets hold no data and load without the token.
    let (code, js) = get(addr, "/assets/app.js", &host, &[]).await;
    assert_eq!(code, 200);
    assert!(js.contains("window.__state"));
    assert_eq!(get(addr, "/nothing-here", &host, &[]).await.0, 404);

    assert_eq!(ws(addr, "/ws", None).await.err(), Some(401));
    assert_eq!(
        ws(addr, "/ws?token=wrong-token-0123456789", None)
            .await
            .err(),
        Some(401)
    );
    let mut s = ws(addr, &format!("/ws?token={TOKEN}"), None).await.unwrap();
    let first = next_json(&mut s).await;
    assert_eq!(
        (first["type"].as_str(), first["seq"].as_u64()),
        (Some("tracks"), Some(7))
    );
    hub.publish(&tracks(8, 1));
    assert_eq!(next_json(&mut s).await["seq"], 8);
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn without_a_token_only_loopback_names_and_the_pages_own_origin() {
    let (addr, hub) = server(ServeConfig::default(), 16).await;
    hub.publish(&tracks(1, 1));
    let port = addr.port();
    for host in [format!("127.0.0.1:{port}"), format!("localhost:{port}")] {
        assert_eq!(get(addr, "/", &host, &[]).await.0, 200, "{host}");
    }
    // A name that resolves here only through DNS rebinding.
    let (code, body) = get(addr, "/state.json", &format!("evil.example:{port}"), &[]).await;
    assert_eq!(code, 403, "{body}");
    // Another site's script opening the feed from the same browser.
    assert_eq!(
        ws(addr, "/ws", Some("http://evil.example")).await.err(),
        Some(403)
    );
    let own = format!("http://127.0.0.1:{port}");
    let mut s = ws(addr, "/ws", Some(&own)).await.unwrap();
    assert_eq!(next_json(&mut s).await["type"], "tracks");
    // No Origin (not a browser): allowed on loopback.
    assert!(ws(addr, "/ws", None).await.is_ok());
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn a_browser_that_stops_reading_skips_to_the_latest_and_the_host_never_waits() {
    let cfg = ServeConfig {
        send_timeout: Duration::from_secs(120),
        ..Default::default()
    };
    let (addr, hub) = server(cfg, 8).await;
    // Connected, then not read from until the end.
    let mut stalled = ws(addr, "/ws", None).await.unwrap();
    // About 60 MB in all, far more than the socket buffers hold.
    const N: u64 = 2000;
    let big: Vec<Message> = (0..N).map(|seq| tracks(seq, 8)).collect();
    let publisher = {
        let hub = hub.clone();
        tokio::spawn(async move {
            for m in &big {
                hub.publish(m);
                tokio::task::yield_now().await;
            }
        })
    };
    // Every publish returns without waiting for the stalled client: the loop ends.
    tokio::time::timeout(Duration::from_secs(60), publisher)
        .await
        .expect("publishing never waits for a client")
        .unwrap();
    // Now the stalled client reads: it missed most messages and ends on the latest.
    let mut seen = Vec::new();
    loop {
        let v = next_json(&mut stalled).await;
        if let Some(seq) = v["seq"].as_u64() {
            seen.push(seq);
            if seq == N - 1 {
                break;
            }
        }
    }
    assert!(
        (seen.len() as u64) < N / 2,
        "received {} of {N} messages",
        seen.len()
    );
    assert!(seen.windows(2).any(|w| w[1] > w[0] + 1), "no skip");
    // A fresh client gets the latest state first.
    let mut fresh = ws(addr, "/ws", None).await.unwrap();
    assert_eq!(next_json(&mut fresh).await["seq"], N - 1);
}

/// The values of attribute `name` in an HTML text.
fn attr_values(dom: &str, name: &str) -> Vec<String> {
    let key = format!("{name}=\"");
    dom.match_indices(&key)
        .filter_map(|(i, _)| {
            let rest = &dom[i + key.len()..];
            rest.find('"').map(|end| rest[..end].to_string())
        })
        .collect()
}

/// The opening tags of every element with attribute `name="value"`.
fn tags_with<'a>(dom: &'a str, name: &str, value: &str) -> Vec<&'a str> {
    let key = format!("{name}=\"{value}\"");
    dom.match_indices(&key)
        .filter_map(|(i, _)| {
            let start = dom[..i].rfind('<')?;
            let end = i + dom[i..].find('>')?;
            Some(&dom[start..=end])
        })
        .collect()
}

/// Runs Chromium headless with `args` then `url`; its stdout. Killed (by its id) if it
/// takes more than a minute.
fn chromium(exe: &std::path::Path, profile: &std::path::Path, args: &[&str], url: &str) -> String {
    let mut child = Command::new(exe)
        .args([
            "--headless",
            "--no-sandbox",
            "--disable-gpu",
            "--disable-dev-shm-usage",
            "--no-first-run",
            "--no-default-browser-check",
        ])
        .arg(format!("--user-data-dir={}", profile.display()))
        .args(args)
        .arg(url)
        .stdout(Stdio::piped())
        .stderr(Stdio::null())
        .spawn()
        .expect("chromium starts");
    let mut stdout = child.stdout.take().unwrap();
    let reader = std::thread::spawn(move || {
        let mut s = String::new();
        let _ = std::io::Read::read_to_string(&mut stdout, &mut s);
        s
    });
    let deadline = Instant::now() + Duration::from_secs(60);
    loop {
        if child.try_wait().unwrap().is_some() {
            break;
        }
        if Instant::now() > deadline {
            let _ = child.kill();
            let _ = child.wait();
            panic!("chromium did not finish within a minute");
        }
        std::thread::sleep(Duration::from_millis(100));
    }
    reader.join().unwrap()
}

/// The dashboard's feed of `site` from the service's channels, at 10 Hz.
fn spawn_feed(
    hub: &Hub,
    site: &host::site::Site,
    outputs: &Outputs,
) -> tokio::task::JoinHandle<()> {
    tokio::spawn(feed(
        hub.clone(),
        site.clone(),
        outputs.site.subscribe(),
        outputs.updates.subscribe(),
        outputs.events.subscribe(),
        outputs.health.subscribe(),
        HostClock::start(),
        10.0,
    ))
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn a_reloaded_site_file_redraws_the_floor_plan() {
    let dir = scratch("dashboard-site-reload");
    let (site, text, _) = recorded_fall_scene(&dir.join("rec"), 1.0);
    let outputs = Outputs::new(64);
    let hub = Hub::new(16, 10);
    let feeder = spawn_feed(&hub, &site, &outputs);
    let zones = |hub: &Hub| -> Option<Vec<String>> {
        let first = hub.snapshot().into_iter().next()?;
        let v: serde_json::Value = serde_json::from_str(&first).ok()?;
        Some(
            v["zones"]
                .as_array()?
                .iter()
                .filter_map(|z| Some(z["name"].as_str()?.to_string()))
                .collect(),
        )
    };
    let deadline = Instant::now() + Duration::from_secs(10);
    while zones(&hub).is_none_or(|z| z.is_empty()) && Instant::now() < deadline {
        tokio::time::sleep(Duration::from_millis(10)).await;
    }
    let before = zones(&hub).unwrap();
    assert!(before.contains(&"aisle".to_string()), "{before:?}");
    let text2 = text.replace("name = \"aisle\"", "name = \"corridor\"");
    let site2 = host::site::Site::parse(&text2, std::path::Path::new("reloaded.toml")).unwrap();
    outputs.site.send_replace(Some(std::sync::Arc::new(site2)));
    while zones(&hub).is_none_or(|z| !z.contains(&"corridor".to_string()))
        && Instant::now() < deadline
    {
        tokio::time::sleep(Duration::from_millis(10)).await;
    }
    let after = zones(&hub).unwrap();
    assert!(
        after.contains(&"corridor".to_string()) && !after.contains(&"aisle".to_string()),
        "{after:?}"
    );
    drop(outputs);
    feeder.await.unwrap();
    let _ = std::fs::remove_dir_all(&dir);
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn a_real_browser_shows_the_people_the_fall_and_the_units() {
    let Some(exe) = program("chromium", "chromium") else {
        return;
    };
    let dir = scratch("dashboard-browser");
    let (site, _, steps) = recorded_fall_scene(&dir.join("rec"), 7.0);
    let outputs = Outputs::new(1 << 16);
    let hub = Hub::new(256, 100);
    let feeder = spawn_feed(&hub, &site, &outputs);
    outputs.health.send_replace(health(8_000_000));
    play(&outputs, &steps).await;
    let fall = steps
        .iter()
        .flat_map(|s| &s.events)
        .find(|e| e.kind.name() == "fall")
        .expect("the scene has a fall")
        .clone();
    let fallen = fall.track.expect("a fall is a person's");
    // Wait (a failure guard, not a measurement) until the hub holds the final state: both
    // people and the fall.
    let deadline = Instant::now() + Duration::from_secs(20);
    let final_tracks: Vec<u64> = loop {
        let snap = hub.snapshot();
        let msgs: Vec<Message> = snap
            .iter()
            .map(|m| Message::from_json(m.as_bytes()).unwrap())
            .collect();
        let has_fall = msgs
            .iter()
            .any(|m| matches!(m, Message::Event(e) if e.event.id == fall.id));
        let ids: Vec<u64> = msgs
            .iter()
            .find_map(|m| match m {
                Message::Tracks(t) => Some(t.tracks.iter().map(|t| t.id).collect()),
                _ => None,
            })
            .unwrap_or_default();
        if has_fall && ids.len() == 2 && ids.contains(&fallen) {
            break ids;
        }
        assert!(
            Instant::now() < deadline,
            "the hub never held the scene's end: {snap:?}"
        );
        tokio::time::sleep(Duration::from_millis(50)).await;
    };

    let listener = tokio::net::TcpListener::bind("127.0.0.1:0").await.unwrap();
    let url = format!("http://{}/", listener.local_addr().unwrap());
    tokio::spawn(serve(listener, hub.clone(), ServeConfig::default()));
    let profile = dir.join("profile");
    // Chromium dumps the DOM once the page has been idle for the virtual-time budget; on a
    // loaded machine the WebSocket's first messages may come later than that, so a dump
    // without the data is retried with a longer budget before it counts as a failure.
    let mut dom = String::new();
    for budget_ms in [5_000, 15_000, 30_000] {
        let (exe, profile, url) = (exe.clone(), profile.clone(), url.clone());
        let budget = format!("--virtual-time-budget={budget_ms}");
        dom = tokio::task::spawn_blocking(move || {
            chromium(&exe, &profile, &[&budget, "--dump-dom"], &url)
        })
        .await
        .unwrap();
        if dom.contains("data-event-kind=\"fall\"") && dom.contains("data-unit-id=") {
            break;
        }
    }
    if let Ok(shot) = std::env::var("DASHBOARD_SCREENSHOT") {
        // For a person to look at: DASHBOARD_SCREENSHOT=/tmp/dash.png cargo test ...
        let arg = format!("--screenshot={shot}");
        tokio::task::spawn_blocking(move || {
            chromium(
                &exe,
                &profile,
                &[
                    "--virtual-time-budget=5000",
                    "--window-size=1500,1100",
                    &arg,
                ],
                &url,
            )
        })
        .await
        .unwrap();
    }

    assert!(
        dom.contains("data-connected=\"true\""),
        "not connected:\n{dom}"
    );
    assert_eq!(attr_values(&dom, "data-site"), ["events-test"]);
    // Both people, by id, and the one who fell is shown as fallen.
    let shown: BTreeSet<u64> = attr_values(&dom, "data-track-id")
        .iter()
        .map(|v| v.parse().unwrap())
        .collect();
    assert_eq!(shown, final_tracks.iter().copied().collect(), "{dom}");
    let row = tags_with(&dom, "data-track-id", &fallen.to_string());
    assert_eq!(row.len(), 1);
    assert!(row[0].contains("data-fallen=\"true\""), "{}", row[0]);
    // The fall in the event list, as an alert, with the other events of the scene.
    let falls = tags_with(&dom, "data-event-kind", "fall");
    assert_eq!(falls.len(), 1, "{dom}");
    assert!(falls[0].contains(&format!("data-event-id=\"{}\"", fall.id)));
    assert!(falls[0].contains("data-severity=\"alert\""));
    let kinds = attr_values(&dom, "data-event-kind");
    assert!(kinds.iter().any(|k| k == "zone_entered"), "{kinds:?}");
    // The unit table: two units online, one never seen.
    let units = attr_values(&dom, "data-unit-id");
    assert_eq!(units, ["1", "2", "3"]);
    assert_eq!(attr_values(&dom, "data-online"), ["true", "true", "false"]);
    assert!(dom.contains("never seen"));
    drop(outputs);
    let _ = feeder.await;
    let _ = std::fs::remove_dir_all(&dir);
}

/// `GET path` on loopback with plain std I/O: the status code and the body, or none while
/// nothing listens.
fn get_blocking(port: u16, path: &str) -> Option<(u16, String)> {
    use std::io::{Read, Write};
    let mut s = std::net::TcpStream::connect(("127.0.0.1", port)).ok()?;
    s.set_read_timeout(Some(Duration::from_secs(10))).ok()?;
    write!(
        s,
        "GET {path} HTTP/1.1\r\nHost: 127.0.0.1:{port}\r\nConnection: close\r\n\r\n"
    )
    .ok()?;
    let mut text = String::new();
    s.read_to_string(&mut text).ok()?;
    let code = text.split(' ').nth(1)?.parse().ok()?;
    Some((code, text.split_once("\r\n\r\n")?.1.to_string()))
}

#[test]
fn host_run_refuses_an_open_dashboard_without_a_token_and_serves_on_loopback() {
    let exe = tests::programs::host();
    let site = concat!(env!("CARGO_MANIFEST_DIR"), "/../host/examples/site.toml");
    let dir = scratch("dashboard-run");
    let keys = dir.join("keys");
    std::fs::create_dir_all(&keys).unwrap();
    std::fs::write(keys.join("unit-0001.key"), "11".repeat(32)).unwrap();
    let state = dir.join("state");
    let run = |extra: &[&str]| {
        let mut c = Command::new(exe);
        c.args(["run", "--site", site, "--listen", "127.0.0.1:0", "--keys"])
            .arg(&keys)
            .arg("--state-dir")
            .arg(&state)
            .args(extra)
            .stdin(Stdio::null());
        c
    };
    // No state file yet: refused, naming the file and the command that creates it.
    let out = run(&[]).output().unwrap();
    let err = String::from_utf8_lossy(&out.stderr);
    assert!(!out.status.success());
    assert!(
        err.contains("host-state.toml") && err.contains("host init-state"),
        "{err}"
    );
    let init = Command::new(exe)
        .arg("init-state")
        .arg("--state-dir")
        .arg(&state)
        .output()
        .unwrap();
    assert!(init.status.success(), "{init:?}");
    // Reachable from other machines and no token: refused before anything starts.
    let out = run(&["--dashboard", "0.0.0.0:0"]).output().unwrap();
    let err = String::from_utf8_lossy(&out.stderr);
    assert!(!out.status.success());
    assert!(err.contains("--dashboard-token"), "{err}");
    let out = run(&["--dashboard", "0.0.0.0:0", "--dashboard-token", "short"])
        .output()
        .unwrap();
    assert!(!out.status.success());
    assert!(String::from_utf8_lossy(&out.stderr).contains("at least 16"));
    let token_file = dir.join("dash.token");
    std::fs::write(&token_file, "\n").unwrap();
    let out = run(&["--dashboard", "0.0.0.0:0", "--dashboard-token-file"])
        .arg(&token_file)
        .output()
        .unwrap();
    assert!(String::from_utf8_lossy(&out.stderr).contains("at least 16"));
    assert!(!out.status.success(), "an empty token file is no token");

    // On loopback it serves the floor plan of the site file, its metrics and health (also
    // on their own listener), and stops cleanly on SIGTERM.
    let port = common::live::free_port();
    let metrics_port = common::live::free_port();
    let mut child = run(&[
        "--dashboard",
        &format!("127.0.0.1:{port}"),
        "--metrics",
        &format!("127.0.0.1:{metrics_port}"),
    ])
    .stdout(Stdio::null())
    .stderr(Stdio::null())
    .spawn()
    .unwrap();
    let deadline = Instant::now() + Duration::from_secs(30);
    let state = loop {
        if let Some((200, body)) = get_blocking(port, "/state.json") {
            break body;
        }
        assert!(Instant::now() < deadline, "the dashboard never answered");
        std::thread::sleep(Duration::from_millis(100));
    };
    let v: serde_json::Value = serde_json::from_str(&state).unwrap();
    assert_eq!(v[0]["type"], "site");
    assert_eq!(v[0]["site"], "ward-3-east");
    assert_eq!(v[0]["units"].as_array().unwrap().len(), 3);
    for p in [port, metrics_port] {
        assert_eq!(get_blocking(p, "/healthz"), Some((200, "ok\n".into())));
        let (code, text) = get_blocking(p, "/metrics").unwrap();
        assert_eq!(code, 200);
        assert!(
            text.contains("ceiling_pose_host_info{") && text.contains("site=\"ward-3-east\""),
            "{text}"
        );
    }
    let _ = Command::new("kill")
        .arg("-TERM")
        .arg(child.id().to_string())
        .status();
    let deadline = Instant::now() + Duration::from_secs(30);
    let status = loop {
        if let Some(s) = child.try_wait().unwrap() {
            break s;
        }
        if Instant::now() > deadline {
            let _ = child.kill();
            panic!("host run did not stop on SIGTERM");
        }
        std::thread::sleep(Duration::from_millis(50));
    };
    assert!(status.success(), "{status}");
    let _ = std::fs::remove_dir_all(&dir);
}
