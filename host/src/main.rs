//! `host`: run the site host, enrol units, replay a recording, calibrate the units' poses.
//!
//! ```sh
//! host run --site site.toml --keys keys/ --listen 0.0.0.0:7700 --record rec/ --json-udp 127.0.0.1:21234
//! host run --site site.toml --keys keys/ --dashboard            # http://127.0.0.1:8080/
//! host run --site site.toml --keys keys/ --dashboard 0.0.0.0:8080 --dashboard-token-file dash.token
//! host replay rec/ward-3-east-1700000000-0000.mcap     # or a directory of them
//! host calibrate rec/ --site site.toml --out site-calibrated.toml
//! ```

use std::net::SocketAddr;
use std::path::PathBuf;

use anyhow::Context;
use clap::{Parser, Subcommand};
use tracing_subscriber::EnvFilter;

use host::fusion::FusionConfig;
use host::ingest::{Ingest, IngestConfig};
use host::keys::KeyStore;
use host::output::json::{EventMessage, Message, UpdateMessage};
use host::pipeline::Pipeline;
use host::record::{RecordConfig, Recorder};
use host::service::Reload;
use host::service::{self, HostClock, Outputs, ServiceConfig};
use host::site::Site;
use host::state::{HostJournal, HostState};

#[derive(Parser)]
#[command(name = "host", about = "The ceiling-pose site host")]
struct Args {
    #[command(subcommand)]
    cmd: Cmd,
    /// Log lines as plain text (no colour codes unless standard output is a terminal) or as
    /// one JSON object a line (for journald forwarders and log collectors).
    #[arg(long, global = true, value_enum, default_value_t = LogFormat::Text)]
    log_format: LogFormat,
}

#[derive(Debug, Clone, Copy, PartialEq, Eq, clap::ValueEnum)]
enum LogFormat {
    Text,
    Json,
}

fn init_logs(format: LogFormat) {
    use std::io::IsTerminal;
    let logs = tracing_subscriber::fmt().with_env_filter(
        EnvFilter::try_from_default_env().unwrap_or_else(|_| EnvFilter::new("info")),
    );
    match format {
        LogFormat::Json => logs.json().init(),
        LogFormat::Text => logs.with_ansi(std::io::stdout().is_terminal()).init(),
    }
}

#[derive(Subcommand)]
enum Cmd {
    /// Receive the units' frames, fuse them into tracks and log the tracks.
    Run {
        /// The site file.
        #[arg(long)]
        site: PathBuf,
        /// Directory of unit-<id>.key files.
        #[arg(long)]
        keys: PathBuf,
        /// The host's state directory (its boot epoch and the units' highest accepted epochs,
        /// `host-state.toml`; created by `host init-state`).
        #[arg(long, default_value = "/var/lib/ceiling-pose-host")]
        state_dir: PathBuf,
        /// UDP address to receive on.
        #[arg(long, default_value = "0.0.0.0:7700")]
        listen: SocketAddr,
        /// Record every frame, track and event to MCAP files in this directory.
        #[arg(long)]
        record: Option<PathBuf>,
        /// Start a new recording file once one is this big, MiB.
        #[arg(long, default_value_t = 512)]
        record_max_mb: u64,
        /// ... or this old, minutes.
        #[arg(long, default_value_t = 60)]
        record_max_minutes: u64,
        /// Delete the oldest recordings once all together exceed this, GiB (0: keep all).
        #[arg(long, default_value_t = 0)]
        record_keep_gb: u64,
        /// Send the JSON stream of tracks and events to this UDP address (unicast, broadcast
        /// or multicast).
        #[arg(long)]
        json_udp: Option<SocketAddr>,
        /// Tracks messages per second on the JSON stream.
        #[arg(long, default_value_t = 10.0)]
        json_rate_hz: f64,
        /// Serve the live dashboard on this address (127.0.0.1:8080 if none is given). Any
        /// address but loopback needs a token.
        #[arg(long, num_args = 0..=1, default_missing_value = "127.0.0.1:8080")]
        dashboard: Option<SocketAddr>,
        /// The token dashboard clients must give (?token=... or Authorization: Bearer).
        /// Prefer --dashboard-token-file: a command line is visible to every local user.
        #[arg(long, conflicts_with = "dashboard_token_file")]
        dashboard_token: Option<String>,
        /// A file whose first line is the dashboard token.
        #[arg(long)]
        dashboard_token_file: Option<PathBuf>,
        /// Tracks messages per second to dashboard clients.
        #[arg(long, default_value_t = 10.0)]
        dashboard_rate_hz: f64,
        /// Do not publish to the site file's [mqtt] broker.
        #[arg(long)]
        no_mqtt: bool,
        /// Serve `GET /metrics` (Prometheus) and `GET /healthz` on this address, without a
        /// token (the dashboard serves them too, behind its own access rules).
        #[arg(long)]
        metrics: Option<SocketAddr>,
    },
    /// Enrol a unit: a new key in the key directory (0600) and a bundle for the unit (its key,
    /// its unit.toml with this host's address and its id, its boot epoch file). The key is
    /// never printed. Run it as the host's service user.
    Enroll {
        /// The unit's id, 1..=65535.
        #[arg(long)]
        unit: u16,
        /// A name for people (room, bed, ceiling tile).
        #[arg(long)]
        name: String,
        /// The host's address as the unit reaches it (ip:port).
        #[arg(long)]
        host_addr: SocketAddr,
        /// The host's key directory.
        #[arg(long, default_value = "/etc/ceiling-pose-host/keys")]
        keys: PathBuf,
        /// The host's state directory (the bundle's epoch starts where the host left it).
        #[arg(long, default_value = "/var/lib/ceiling-pose-host")]
        state_dir: PathBuf,
        /// The bundle directory to create.
        #[arg(long)]
        out: PathBuf,
    },
    /// Start a rotation of a unit's key: its next key beside the current one in the key
    /// directory (0600) and a bundle with the unit's new unit.key. Reload the host
    /// (SIGHUP), then install the new key on the unit and restart it: the host accepts both
    /// keys until the unit's first frame under the new one, then retires the old key.
    RotateKey {
        /// The unit's id.
        #[arg(long)]
        unit: u16,
        /// The host's key directory.
        #[arg(long, default_value = "/etc/ceiling-pose-host/keys")]
        keys: PathBuf,
        /// The bundle directory to create.
        #[arg(long)]
        out: PathBuf,
    },
    /// Create the host's state file for keys no host has used yet (an existing one is kept).
    InitState {
        /// The host's state directory (created if missing).
        #[arg(long, default_value = "/var/lib/ceiling-pose-host")]
        state_dir: PathBuf,
    },
    /// Rerun fusion and events on a recording and compare with what was recorded.
    Replay {
        /// Recording files in order, or directories of them (all their .mcap files, in name
        /// order).
        #[arg(required = true)]
        files: Vec<PathBuf>,
        /// Use this site file instead of the one recorded (new calibration or zones).
        #[arg(long)]
        site: Option<PathBuf>,
        /// Write the replayed updates and events here, one JSON message a line.
        #[arg(long)]
        out: Option<PathBuf>,
        /// Exit with status 1 if the replay differs from the recording.
        #[arg(long)]
        expect_same: bool,
    },
    /// Estimate every unit's camera-to-world pose from recordings of one person walking
    /// through the overlapping views, and write the site file with them.
    Calibrate {
        /// Recording files in order, or directories of them (all their .mcap files, in name
        /// order).
        #[arg(required = true)]
        files: Vec<PathBuf>,
        /// The site file whose units to calibrate (poses optional: used as the initial guess
        /// and, for the reference unit, as the horizontal frame). Default: the recorded one.
        #[arg(long)]
        site: Option<PathBuf>,
        /// Write the calibrated site file here (default: standard output, the report then
        /// goes to standard error).
        #[arg(long)]
        out: Option<PathBuf>,
        /// The unit that fixes the horizontal frame (default: the site file's first).
        #[arg(long)]
        reference: Option<u16>,
        /// Height of the foot joints above the floor, averaged over a walk, metres.
        #[arg(long, default_value_t = 0.08)]
        foot_height_m: f64,
        /// Joints below this confidence (0-255) are not used.
        #[arg(long, default_value_t = 128)]
        min_confidence: u8,
        /// Joint pairs further apart than this after alignment are outliers, metres.
        #[arg(long, default_value_t = 0.15)]
        inlier_threshold_m: f64,
        /// A pair of units needs at least this many frames seeing the person together.
        #[arg(long, default_value_t = 30)]
        min_overlap_frames: usize,
    },
}

fn main() -> anyhow::Result<()> {
    let args = Args::parse();
    init_logs(args.log_format);
    match args.cmd {
        Cmd::Enroll {
            unit,
            name,
            host_addr,
            keys,
            state_dir,
            out,
        } => {
            let done = host::enroll::enroll(&host::enroll::Enrolment {
                unit,
                name,
                host_addr,
                keys_dir: keys,
                state_dir: Some(state_dir),
                out: out.clone(),
            })?;
            println!(
                "enrolled unit {unit}: host key {}; bundle {} (copy unit.toml and unit.key to \
                 /etc/ceiling-pose/ and epoch to /var/lib/ceiling-pose/ on the unit, then \
                 delete the bundle); a running host takes the new key when reloaded (SIGHUP)",
                done.host_key.display(),
                out.display()
            );
            Ok(())
        }
        Cmd::RotateKey { unit, keys, out } => {
            let done = host::enroll::rotate(&keys, unit, &out)?;
            println!(
                "rotating unit {unit}'s key: next key {}; bundle {}. Now: 1. reload the host \
                 (SIGHUP) so it accepts both keys; 2. copy {} to /etc/ceiling-pose/unit.key on \
                 the unit (keep its epoch file) and restart it; 3. delete the bundle. The host \
                 retires the old key at the unit's first frame under the new one.",
                done.host_key.display(),
                out.display(),
                done.unit_key.display()
            );
            Ok(())
        }
        Cmd::InitState { state_dir } => {
            std::fs::create_dir_all(&state_dir)
                .with_context(|| format!("creating {}", state_dir.display()))?;
            let path = host::state::HostState::create(&state_dir)?;
            println!("created {}", path.display());
            Ok(())
        }
        Cmd::Run {
            site,
            keys,
            state_dir,
            listen,
            record,
            record_max_mb,
            record_max_minutes,
            record_keep_gb,
            json_udp,
            json_rate_hz,
            dashboard,
            dashboard_token,
            dashboard_token_file,
            dashboard_rate_hz,
            no_mqtt,
            metrics,
        } => run(RunArgs {
            site,
            keys,
            state_dir,
            listen,
            record,
            record_max_mb,
            record_max_minutes,
            record_keep_gb,
            json_udp,
            json_rate_hz,
            dashboard: dashboard
                .map(|addr| dashboard_access(addr, dashboard_token, dashboard_token_file))
                .transpose()?,
            dashboard_rate_hz,
            no_mqtt,
            metrics,
        }),
        Cmd::Replay {
            files,
            site,
            out,
            expect_same,
        } => replay(files, site, out, expect_same),
        Cmd::Calibrate {
            files,
            site,
            out,
            reference,
            foot_height_m,
            min_confidence,
            inlier_threshold_m,
            min_overlap_frames,
        } => {
            let mut cfg = host::calibrate::CalibrateConfig {
                reference: reference.map(protocol::UnitId),
                foot_height_m,
                min_overlap_frames,
                ..Default::default()
            };
            cfg.joints.min_confidence = min_confidence;
            cfg.robust.inlier_threshold_m = inlier_threshold_m;
            anyhow::ensure!(
                foot_height_m.is_finite() && (0.0..0.5).contains(&foot_height_m),
                "--foot-height-m must be between 0 and 0.5 m, got {foot_height_m}"
            );
            anyhow::ensure!(
                inlier_threshold_m.is_finite() && inlier_threshold_m > 0.0,
                "--inlier-threshold-m must be > 0, got {inlier_threshold_m}"
            );
            calibrate(expand(files)?, site, out, &cfg)
        }
    }
}

struct RunArgs {
    site: PathBuf,
    keys: PathBuf,
    state_dir: PathBuf,
    listen: SocketAddr,
    record: Option<PathBuf>,
    record_max_mb: u64,
    record_max_minutes: u64,
    record_keep_gb: u64,
    json_udp: Option<SocketAddr>,
    json_rate_hz: f64,
    /// Where to serve the dashboard and the token it needs, checked.
    dashboard: Option<(SocketAddr, Option<String>)>,
    dashboard_rate_hz: f64,
    no_mqtt: bool,
    metrics: Option<SocketAddr>,
}

/// The dashboard's address and token, refused before anything starts if the address is
/// reachable from other machines and there is no token.
fn dashboard_access(
    addr: SocketAddr,
    token: Option<String>,
    token_file: Option<PathBuf>,
) -> anyhow::Result<(SocketAddr, Option<String>)> {
    let token = match token_file {
        Some(p) => Some(
            std::fs::read_to_string(&p)
                .with_context(|| format!("reading the dashboard token file {}", p.display()))?
                .lines()
                .next()
                .unwrap_or("")
                .trim()
                .to_string(),
        ),
        None => token,
    };
    host::dashboard::check_bind(addr, token.as_deref())?;
    Ok((addr, token))
}

/// Recording arguments: files as given, directories as their .mcap files in name order.
fn expand(inputs: Vec<PathBuf>) -> anyhow::Result<Vec<PathBuf>> {
    let mut files = Vec::new();
    for p in inputs {
        if p.is_dir() {
            let found = host::record::files_in(&p)
                .with_context(|| format!("listing recordings in {}", p.display()))?;
            anyhow::ensure!(!found.is_empty(), "no .mcap files in {}", p.display());
            files.extend(found);
        } else {
            files.push(p);
        }
    }
    Ok(files)
}

fn calibrate(
    files: Vec<PathBuf>,
    site: Option<PathBuf>,
    out: Option<PathBuf>,
    cfg: &host::calibrate::CalibrateConfig,
) -> anyhow::Result<()> {
    let (cal, text) = host::calibrate::run(&files, site.as_deref(), cfg)?;
    match out {
        Some(p) => {
            std::fs::write(&p, &text).with_context(|| format!("writing {}", p.display()))?;
            print!("{}", cal.report());
            println!("calibrated site file written to {}", p.display());
        }
        None => {
            eprint!("{}", cal.report());
            print!("{text}");
        }
    }
    Ok(())
}

fn replay(
    inputs: Vec<PathBuf>,
    site: Option<PathBuf>,
    out: Option<PathBuf>,
    expect_same: bool,
) -> anyhow::Result<()> {
    let files = expand(inputs)?;
    let site = site.map(|p| Site::load(&p)).transpose()?;
    let mut writer = match &out {
        Some(p) => Some(std::io::BufWriter::new(
            std::fs::File::create(p).with_context(|| format!("creating {}", p.display()))?,
        )),
        None => None,
    };
    let mut write_err: Option<std::io::Error> = None;
    let report = host::replay::replay(&files, site.as_ref(), |clock, step| {
        use std::io::Write;
        let Some(w) = writer.as_mut() else { return };
        let mut line = |m: Message| {
            let r = w.write_all(&m.to_json()).and_then(|()| w.write_all(b"\n"));
            if let Err(e) = r {
                write_err.get_or_insert(e);
            }
        };
        if step.has_update() {
            line(Message::Update(UpdateMessage::from(&step.update)));
        }
        for e in &step.events {
            line(Message::Event(EventMessage::new(e.clone(), clock)));
        }
    })?;
    if let Some(mut w) = writer {
        use std::io::Write;
        if let Some(e) = write_err.take() {
            anyhow::bail!("writing {}: {e}", out.unwrap_or_default().display());
        }
        w.flush().context("writing the replay output")?;
    }
    println!(
        "replayed {} file(s), {} host session(s): {} frames, {} ticks",
        files.len(),
        report.sessions,
        report.frames,
        report.ticks
    );
    println!(
        "  updates: {} recorded, {} replayed, {} compared, {} differ",
        report.updates.0, report.updates.1, report.updates_compared, report.updates_differing
    );
    println!(
        "  events:  {} recorded, {} replayed, {} compared, {} differ",
        report.events.0, report.events.1, report.events_compared, report.events_differing
    );
    println!(
        "  tracks:  {} ids, {} alive at the end",
        report.track_ids.len(),
        report.final_tracks.len()
    );
    for e in &report.replayed_events {
        println!(
            "  event {:>4} at {:>12} us: {:<18} {:<10} {}",
            e.id,
            e.time_us,
            e.kind.name(),
            match (e.track, e.unit) {
                (Some(t), _) => format!("track {t}"),
                (None, Some(u)) => format!("unit {u}"),
                (None, None) => String::new(),
            },
            e.zone.as_deref().unwrap_or("")
        );
    }
    for n in &report.notes {
        println!("  note: {n}");
    }
    match &report.first_difference {
        Some(d) => println!("  first difference: {d}"),
        None => println!("  the replay gives the same tracks and events as the recording"),
    }
    if expect_same && !report.same() {
        anyhow::bail!("the replay differs from the recording");
    }
    Ok(())
}

fn run(args: RunArgs) -> anyhow::Result<()> {
    let RunArgs {
        site: site_path,
        keys,
        state_dir,
        listen,
        record,
        record_max_mb,
        record_max_minutes,
        record_keep_gb,
        json_udp,
        json_rate_hz,
        dashboard,
        dashboard_rate_hz,
        no_mqtt,
        metrics: metrics_addr,
    } = args;
    let site = Site::load(&site_path)?;
    if let (Some(m), false) = (&site.mqtt, no_mqtt) {
        // Fails now on an unreadable password file, not when the broker is first reached.
        host::output::mqtt::options(m, &site.name)?;
    }
    let keys_dir = keys;
    let keys = host::keys::load_dir(&keys_dir)?;
    warn_unkeyed(&site, &keys);
    // Before anything is sealed: this run's downlink epoch, persisted, and the units' epochs
    // the last run accepted (closed now: their frames could be replays).
    let state = HostState::begin(&state_dir)?;
    tracing::info!(
        state = %state.path().display(),
        epoch = state.downlink_epoch(),
        "host state"
    );
    // The tracks of the last run, if it stopped moments ago: same people, same ids.
    let (clock, restore) = continue_tracks(&state_dir);
    let started_unix_ns = clock.zero_unix_ns();
    let recorder = match &record {
        Some(dir) => {
            // Recorded as loaded, so a recording replays with the site it was made with.
            let text = std::fs::read_to_string(&site_path)
                .with_context(|| format!("reading {}", site_path.display()))?;
            let mut cfg = RecordConfig::new(dir, &site.name);
            cfg.max_file_bytes = record_max_mb.max(1).saturating_mul(1 << 20);
            cfg.max_file_age =
                std::time::Duration::from_secs(record_max_minutes.max(1).saturating_mul(60));
            cfg.max_total_bytes =
                (record_keep_gb > 0).then_some(record_keep_gb.saturating_mul(1 << 30));
            cfg.run_id = Some(clock.run_id());
            let rec = Recorder::create(cfg, &site.name, &text, started_unix_ns)?;
            Some(host::record::spawn(rec))
        }
        None => None,
    };
    let rt = tokio::runtime::Builder::new_multi_thread()
        .enable_all()
        .build()
        .context("starting the async runtime")?;
    rt.block_on(async move {
        let socket = tokio::net::UdpSocket::bind(listen)
            .await
            .with_context(|| format!("binding UDP {listen}"))?;
        tracing::info!(%listen, site = %site.name, units = keys.current.len(), "host listening");
        let outputs = Outputs::new(1024);
        let metrics = host::metrics::Metrics::new(&site.name, clock);
        let metrics_feed = tokio::spawn(host::metrics::feed(
            metrics.clone(),
            site.clone(),
            outputs.site.subscribe(),
            outputs.health.subscribe(),
            outputs.fusion.subscribe(),
            outputs.updates.subscribe(),
            outputs.events.subscribe(),
            {
                // Weak: the feed must not keep the channels open past the pipeline's end.
                let (i, u, e) = (
                    outputs.inputs.downgrade(),
                    outputs.updates.downgrade(),
                    outputs.events.downgrade(),
                );
                move || {
                    let len = |n: Option<usize>| n.unwrap_or(0);
                    (
                        len(i.upgrade().map(|s| s.len())),
                        len(u.upgrade().map(|s| s.len())),
                        len(e.upgrade().map(|s| s.len())),
                    )
                }
            },
        ));
        let (metrics_stop, metrics_stopped) = tokio::sync::oneshot::channel::<()>();
        let metrics_server = match metrics_addr {
            Some(addr) => {
                let listener = tokio::net::TcpListener::bind(addr)
                    .await
                    .with_context(|| format!("binding the metrics listener to {addr}"))?;
                tracing::info!(url = %format_args!("http://{}/metrics", listener.local_addr()?), "metrics");
                Some(tokio::spawn(host::metrics::serve(listener, metrics.clone(), async {
                    let _ = metrics_stopped.await;
                })))
            }
            None => None,
        };
        let logger = tokio::spawn(service::log_tracks(outputs.updates.subscribe()));
        let event_log = tokio::spawn(service::log_events(outputs.events.subscribe()));
        let recorder_metrics = metrics.output("recorder");
        let feeder = recorder.map(|handle| {
            let (i, u, e) = (
                outputs.inputs.subscribe(),
                outputs.updates.subscribe(),
                outputs.events.subscribe(),
            );
            tokio::spawn(async move {
                host::record::feed(&handle, i, u, e, recorder_metrics).await;
                // The writer's file I/O and final close run off the runtime.
                tokio::task::spawn_blocking(move || handle.finish())
                    .await
                    .unwrap_or_default()
            })
        });
        let json = match json_udp {
            Some(target) => {
                let sock = tokio::net::UdpSocket::bind(if target.is_ipv4() {
                    "0.0.0.0:0"
                } else {
                    "[::]:0"
                })
                .await
                .context("binding the JSON output socket")?;
                let mut cfg = host::output::udp::UdpConfig::new(target, &site.name);
                cfg.rate_hz = json_rate_hz;
                tracing::info!(%target, "JSON output");
                Some(tokio::spawn(host::output::udp::run(
                    cfg,
                    sock,
                    outputs.updates.subscribe(),
                    outputs.events.subscribe(),
                    clock,
                    metrics.output("json_udp"),
                )))
            }
            None => None,
        };
        let dashboard = match dashboard {
            Some((addr, token)) => {
                let listener = tokio::net::TcpListener::bind(addr)
                    .await
                    .with_context(|| format!("binding the dashboard to {addr}"))?;
                let url = match &token {
                    Some(_) => format!("http://{}/?token=...", listener.local_addr()?),
                    None => format!("http://{}/", listener.local_addr()?),
                };
                tracing::info!(%url, "dashboard");
                let hub = host::dashboard::Hub::new(256, 100);
                let feed = tokio::spawn(host::dashboard::feed(
                    hub.clone(),
                    site.clone(),
                    outputs.site.subscribe(),
                    outputs.updates.subscribe(),
                    outputs.events.subscribe(),
                    outputs.health.subscribe(),
                    clock,
                    dashboard_rate_hz,
                ));
                let cfg = host::dashboard::ServeConfig {
                    token,
                    metrics: Some(metrics.clone()),
                    ..Default::default()
                };
                let server = tokio::spawn(host::dashboard::serve(listener, hub, cfg));
                Some((feed, server))
            }
            None => None,
        };
        // Every event POSTed to the site file's webhooks, through outboxes in the state
        // directory (what an earlier run left undelivered goes first).
        let hooks = host::output::webhook::receivers(
            &site.webhooks,
            &state_dir.join("webhook-outbox"),
            Some(&metrics),
        )?;
        let webhooks = (!hooks.is_empty()).then(|| {
            for h in &site.webhooks {
                tracing::info!(webhook = %h.name, url = %h.url, kinds = ?h.kinds, "webhook output");
            }
            tokio::spawn(host::output::webhook::run(
                hooks,
                outputs.events.subscribe(),
                clock,
                std::time::Duration::from_secs(3),
            ))
        });
        let mqtt = match (&site.mqtt, no_mqtt) {
            (Some(settings), false) => Some(tokio::spawn(host::output::mqtt::run(
                site.clone(),
                settings.clone(),
                outputs.updates.subscribe(),
                outputs.events.subscribe(),
                outputs.health.subscribe(),
                clock,
                metrics.output("mqtt"),
            ))),
            _ => None,
        };
        let mut health = outputs.health.subscribe();
        let health_log = tokio::spawn(async move {
            let mut last = std::time::Instant::now();
            while health.changed().await.is_ok() {
                if last.elapsed().as_secs() < 10 {
                    continue;
                }
                last = std::time::Instant::now();
                let r = health.borrow().clone();
                let drops: Vec<String> = r
                    .drops
                    .nonzero()
                    .iter()
                    .map(|(k, n)| format!("{}={n}", k.name()))
                    .collect();
                tracing::info!(accepted = r.accepted, drops = %drops.join(" "), "ingest");
                for u in r.units.iter().filter(|u| u.last_seen_us.is_some()) {
                    tracing::info!(
                        unit = u.unit.0,
                        fps = format_args!("{:.1}", u.frame_rate_hz),
                        loss = format_args!("{:.3}", u.loss_network),
                        latency_ms = format_args!("{:.1}", u.latency_us.unwrap_or(0.0) / 1e3),
                        offset_ms = format_args!("{:.1}", u.clock_offset_us.unwrap_or(0.0) / 1e3),
                        "unit"
                    );
                }
            }
        });
        let (epoch, closed) = (state.downlink_epoch(), state.closed_epochs().clone());
        let mut ingest = Ingest::resume(
            &keys.current,
            epoch,
            &closed,
            Box::new(HostJournal {
                state,
                keys_dir: keys_dir.clone(),
            }),
            IngestConfig::default(),
        );
        ingest.set_keys(&keys.current, &keys.next);
        if !keys.next.is_empty() {
            let rotating: Vec<u16> = keys.next.keys().map(|u| u.0).collect();
            tracing::info!(units = ?rotating, "key rotations under way: both keys accepted");
        }
        // SIGHUP (systemctl reload): the key directory and the site file again; a file that
        // does not load is refused with its error and the old one stays in force.
        let (reload_tx, reloads) = tokio::sync::mpsc::channel(4);
        let reloader = tokio::spawn(reload_on_hangup(
            reload_tx,
            keys_dir,
            keys,
            site_path,
            site.clone(),
        ));
        let pipeline = Pipeline::new(&site, FusionConfig::default());
        // Ctrl-C, or SIGTERM from systemd: stop cleanly, closing the recording.
        let shutdown = async {
            #[cfg(unix)]
            {
                use tokio::signal::unix::{signal, SignalKind};
                match signal(SignalKind::terminate()) {
                    Ok(mut term) => {
                        tokio::select! {
                            _ = tokio::signal::ctrl_c() => {}
                            _ = term.recv() => {}
                        }
                    }
                    Err(_) => {
                        let _ = tokio::signal::ctrl_c().await;
                    }
                }
            }
            #[cfg(not(unix))]
            let _ = tokio::signal::ctrl_c().await;
            tracing::info!("shutting down");
        };
        let saver = tokio::spawn(save_tracks(outputs.saved.subscribe(), state_dir.clone()));
        let summary = service::run_controlled(
            socket,
            ingest,
            pipeline,
            outputs.clone(),
            ServiceConfig::default(),
            clock,
            service::Control { reloads, restore },
            shutdown,
        )
        .await?;
        reloader.abort();
        saver.abort();
        let last = host::snapshot::Snapshot {
            saved_unix_ms: unix_ms(),
            host_time_us: clock.now_us(),
            state: summary.state.clone(),
        };
        match host::snapshot::save(&state_dir, &last) {
            Ok(()) => tracing::info!(
                tracks = last.state.fusion.track_ids().len(),
                "tracks saved for a restart"
            ),
            Err(e) => tracing::warn!("tracks not saved: {e}"),
        }
        drop(outputs);
        let _ = logger.await;
        let _ = event_log.await;
        let _ = metrics_feed.await;
        let _ = metrics_stop.send(());
        if let Some(m) = metrics_server {
            if let Ok(Err(e)) = m.await {
                tracing::warn!(cause = %e, "metrics server failed");
            }
        }
        if let Some(j) = json {
            let _ = j.await;
        }
        if let Some((feed, server)) = dashboard {
            let _ = feed.await;
            if let Ok(Err(e)) = server.await {
                tracing::warn!(cause = %e, "dashboard server failed");
            }
        }
        if let Some(w) = webhooks {
            for s in w.await.unwrap_or_default() {
                tracing::info!(webhook = %s.name, pending = s.pending, "webhook output closed");
            }
        }
        if let Some(m) = mqtt {
            match m.await {
                Ok(Ok(stats)) => tracing::info!(
                    connections = stats.connections,
                    published = stats.published,
                    dropped = stats.dropped,
                    "MQTT output closed"
                ),
                Ok(Err(e)) => tracing::warn!(cause = %e, "MQTT output failed"),
                Err(e) => tracing::warn!(cause = %e, "MQTT output task failed"),
            }
        }
        if let Some(f) = feeder {
            if let Ok(stats) = f.await {
                tracing::info!(
                    messages = stats.messages,
                    failed = stats.failed,
                    files = stats.files.len(),
                    "recording closed"
                );
            }
        }
        health_log.abort();
        tracing::info!(
            accepted = summary.ingest.accepted,
            dropped = summary.ingest.drops.total(),
            frames = summary.fusion.frames,
            events = summary.events,
            tracks = summary.tracks.len(),
            "host stopped"
        );
        Ok(())
    })
}

fn warn_unkeyed(site: &Site, keys: &KeyStore) {
    for u in &site.units {
        if !keys.current.contains_key(&u.id) {
            tracing::warn!(
                unit = u.id.0,
                "the site places this unit but there is no key for it"
            );
        }
    }
}

/// On every SIGHUP, loads the key directory and the site file again and hands what changed
/// to the service. Either file failing to load is logged with its error and skipped: the
/// host goes on with what it has.
async fn reload_on_hangup(
    tx: tokio::sync::mpsc::Sender<Reload>,
    keys_dir: PathBuf,
    mut keys: KeyStore,
    site_path: PathBuf,
    mut site: Site,
) {
    #[cfg(unix)]
    {
        use tokio::signal::unix::{signal, SignalKind};
        let mut hup = match signal(SignalKind::hangup()) {
            Ok(s) => s,
            Err(e) => {
                tracing::warn!(cause = %e, "no SIGHUP handler: reloading needs a restart");
                return;
            }
        };
        while hup.recv().await.is_some() {
            tracing::info!("SIGHUP: reloading the key directory and the site file");
            match host::keys::load_dir(&keys_dir) {
                Ok(k) if k == keys => tracing::info!("keys unchanged"),
                Ok(k) => {
                    keys = k.clone();
                    if tx.send(Reload::Keys(k)).await.is_err() {
                        return;
                    }
                }
                Err(e) => tracing::error!("keys not reloaded, the old ones stay in force: {e}"),
            }
            let loaded = std::fs::read_to_string(&site_path)
                .map_err(|e| format!("{}: {e}", site_path.display()))
                .and_then(|text| {
                    Site::parse(&text, &site_path)
                        .map(|s| (s, text))
                        .map_err(|e| e.to_string())
                });
            match loaded {
                Ok((s, _)) if s == site => tracing::info!("site file unchanged"),
                Ok((s, text)) => {
                    if s.mqtt != site.mqtt || s.name != site.name {
                        tracing::warn!(
                            "the site's name and [mqtt] settings take effect at the next start"
                        );
                    }
                    warn_unkeyed(&s, &keys);
                    tracing::info!(
                        units = s.units.len(),
                        zones = s.zones.len(),
                        "site file reloaded"
                    );
                    site = s.clone();
                    let reload = Reload::Site {
                        site: std::sync::Arc::new(s),
                        text: text.into(),
                    };
                    if tx.send(reload).await.is_err() {
                        return;
                    }
                }
                Err(e) => {
                    tracing::error!("site file not reloaded, the old one stays in force: {e}")
                }
            }
        }
    }
    #[cfg(not(unix))]
    let _ = (tx, keys_dir, keys, site_path, site);
}

fn unix_ms() -> u64 {
    std::time::SystemTime::now()
        .duration_since(std::time::UNIX_EPOCH)
        .map_or(0, |d| d.as_millis() as u64)
}

/// The clock and the state to continue from: the last run's save in `state_dir` if it is
/// recent (`host::snapshot`), else a fresh start. A damaged save is logged, never fatal.
fn continue_tracks(
    state_dir: &std::path::Path,
) -> (
    HostClock,
    Option<std::sync::Arc<host::pipeline::PipelineState>>,
) {
    use host::snapshot::{load, Loaded};
    match load(state_dir, unix_ms()) {
        Ok(Loaded::Continue {
            snapshot,
            resume_us,
        }) => {
            let ids = snapshot.state.fusion.track_ids();
            tracing::info!(
                tracks = ?ids,
                saved_ms_ago = unix_ms().saturating_sub(snapshot.saved_unix_ms),
                "continuing the tracks of the last run"
            );
            (
                HostClock::resume(resume_us),
                Some(std::sync::Arc::new(snapshot.state)),
            )
        }
        Ok(Loaded::TooOld(age_ms)) => {
            tracing::info!(age_ms, "the last run's tracks are too old to continue");
            (HostClock::start(), None)
        }
        Ok(Loaded::None) => (HostClock::start(), None),
        Err(e) => {
            tracing::warn!("starting without the last run's tracks: {e}");
            (HostClock::start(), None)
        }
    }
}

/// Saves each state the service publishes (every few seconds), off the runtime.
async fn save_tracks(
    mut saved: tokio::sync::watch::Receiver<
        Option<(u64, std::sync::Arc<host::pipeline::PipelineState>)>,
    >,
    state_dir: PathBuf,
) {
    let mut failing = false;
    while saved.changed().await.is_ok() {
        let Some((host_time_us, state)) = saved.borrow_and_update().clone() else {
            continue;
        };
        let dir = state_dir.clone();
        let snapshot = host::snapshot::Snapshot {
            saved_unix_ms: unix_ms(),
            host_time_us,
            state: (*state).clone(),
        };
        let r = tokio::task::spawn_blocking(move || host::snapshot::save(&dir, &snapshot)).await;
        match r {
            Ok(Ok(())) => failing = false,
            Ok(Err(e)) if !failing => {
                failing = true;
                tracing::warn!("tracks not saved (a restart will start without them): {e}");
            }
            _ => {}
        }
    }
}
