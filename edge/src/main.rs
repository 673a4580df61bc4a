//! `edge`: the ceiling unit's program. Reads its TOML configuration (values on the command
//! line win), opens the configured depth source (the Xtion over USB, a replay, OpenNI2; see
//! `docs/edge-sources.md`), and then:
//!
//! * `edge run` (also with no subcommand): loads the pose model and streams sealed skeleton
//!   frames to the host until it is stopped or a replay ends;
//! * `edge record --out FILE (--frames N | --seconds S)`: writes the source's depth frames to
//!   a recording (`edge::source::recording`) on the unit's own disk, for `kind = "replay"`
//!   later. The recording stays on the unit: nothing is sent anywhere, no image ever leaves it.
//! * `edge init-state`: creates the boot epoch file in the state directory for a newly
//!   enrolled key (`edge::epoch`); an existing one is kept.

use std::path::PathBuf;
use std::process::ExitCode;
use std::sync::atomic::AtomicBool;
use std::sync::Arc;
use std::time::Duration;

use clap::{Parser, Subcommand};
use edge::config::UnitConfig;
use edge::epoch::EpochFile;
use edge::people::background::Background;
use edge::people::FinderConfig;
use edge::pipeline::{run, PipelineConfig};
use edge::source::recording::{record, RecordLimit};
use protocol::UnitId;

#[derive(Debug, Parser)]
#[command(
    version,
    about = "ceiling-pose unit: depth source -> people -> pose model -> sealed UDP"
)]
struct Cli {
    #[command(subcommand)]
    command: Option<Command>,
    #[command(flatten)]
    common: Common,
}

#[derive(Debug, Subcommand)]
enum Command {
    /// Stream skeletons to the host (the default).
    Run,
    /// Record depth frames from the configured source to a file on this unit's disk (it stays
    /// there: no image ever leaves the unit).
    Record {
        /// The recording to write (replaced if it exists).
        #[arg(long)]
        out: PathBuf,
        /// Stop after this many frames.
        #[arg(long, conflicts_with = "seconds", required_unless_present = "seconds")]
        frames: Option<u64>,
        /// Stop after this many seconds.
        #[arg(long)]
        seconds: Option<f64>,
    },
    /// Create the boot epoch file (`STATE_DIR/epoch`) for a newly enrolled key. Never for a
    /// key that has been used: a lost file means a new key.
    InitState,
    /// Forget the saved background (`people.background`), so the next start learns the room
    /// again (after furniture moved); restart the service afterwards, with the room empty.
    RelearnBackground,
}

#[derive(Debug, clap::Args)]
struct Common {
    /// Configuration file.
    #[arg(long, global = true, default_value = "/etc/ceiling-pose/unit.toml")]
    config: PathBuf,
    /// Overrides `unit_id`.
    #[arg(long, global = true)]
    unit_id: Option<u16>,
    /// Overrides `host`.
    #[arg(long, global = true)]
    host: Option<String>,
    /// Overrides `model.path`.
    #[arg(long, global = true)]
    model: Option<PathBuf>,
    /// Overrides `model.threads`.
    #[arg(long, global = true)]
    threads: Option<usize>,
    /// Overrides `sensor.serial`.
    #[arg(long, global = true)]
    serial: Option<String>,
    /// Overrides `state_dir`.
    #[arg(long, global = true)]
    state_dir: Option<PathBuf>,
    /// Overrides `people.background`.
    #[arg(long, global = true)]
    background: Option<PathBuf>,
    /// Replays this file instead of the configured sensor (sets `sensor.kind = "replay"` and
    /// `sensor.path`).
    #[arg(long, global = true)]
    replay: Option<PathBuf>,
    /// Overrides `sensor.pace` (replay): sensor or fast.
    #[arg(long, global = true)]
    pace: Option<String>,
    /// Overrides `sensor.uri` (openni2).
    #[arg(long, global = true)]
    uri: Option<String>,
    /// Check the configuration, key, epoch file and model, then exit.
    #[arg(long, global = true)]
    check: bool,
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

fn main() -> ExitCode {
    let cli = Cli::parse();
    init_logs(cli.common.log_format);
    match real_main(cli) {
        Ok(()) => ExitCode::SUCCESS,
        Err(e) => {
            eprintln!("edge: {e:#}");
            ExitCode::FAILURE
        }
    }
}

fn init_logs(format: LogFormat) {
    use std::io::IsTerminal;
    let logs = tracing_subscriber::fmt().with_env_filter(
        tracing_subscriber::EnvFilter::try_from_default_env()
            .unwrap_or_else(|_| tracing_subscriber::EnvFilter::new("info")),
    );
    match format {
        LogFormat::Json => logs.json().init(),
        LogFormat::Text => logs.with_ansi(std::io::stdout().is_terminal()).init(),
    }
}

fn real_main(cli: Cli) -> anyhow::Result<()> {
    let Cli { command, common } = cli;
    let cli = common;
    let mut cfg = UnitConfig::load(&cli.config)?;
    if let Some(v) = cli.unit_id {
        cfg.unit_id = v;
    }
    if let Some(v) = cli.host {
        cfg.host = v;
    }
    if let Some(v) = cli.model {
        cfg.model.path = v;
    }
    if let Some(v) = cli.threads {
        cfg.model.threads = v;
    }
    if let Some(v) = cli.serial {
        cfg.sensor.serial = Some(v);
    }
    if let Some(v) = cli.state_dir {
        cfg.state_dir = v;
    }
    if let Some(v) = cli.background {
        cfg.people.background = Some(v);
    }
    if let Some(v) = cli.replay {
        cfg.sensor.kind = "replay".into();
        cfg.sensor.path = Some(v);
        cfg.sensor.serial = None;
        cfg.sensor.uri = None;
    }
    if let Some(v) = cli.pace {
        cfg.sensor.pace = Some(v);
    }
    if let Some(v) = cli.uri {
        cfg.sensor.uri = Some(v);
    }
    let (host, bind) = cfg.check()?;
    if let Some(Command::RelearnBackground) = command {
        match cfg.people.background.as_deref() {
            Some(p) if p.exists() => {
                std::fs::remove_file(p)
                    .map_err(|e| anyhow::anyhow!("people.background: {}: {e}", p.display()))?;
                println!(
                    "removed {}: the next start learns the background (keep the room empty)",
                    p.display()
                );
            }
            Some(p) => println!("no saved background at {}", p.display()),
            None => println!("people.background is not set: every start learns the background"),
        }
        return Ok(());
    }
    if let Some(Command::InitState) = command {
        let path = cfg.epoch_file();
        EpochFile::create(&path)?;
        println!(
            "created {} (the first start seals in epoch 1)",
            path.display()
        );
        return Ok(());
    }
    if let Some(Command::Record {
        out,
        frames,
        seconds,
    }) = command
    {
        return record_to(&cfg, &out, frames, seconds, cli.check);
    }
    let key = cfg.key()?;
    // candle's f32 matmuls and convolutions run on rayon; its quantised matmuls on a pool of its
    // own sized by CANDLE_NUM_THREADS (default: every core, which on a loaded board made Q8_0
    // 4x slower than f32 instead of faster). Both get the configured count. Set before any
    // other thread exists.
    if std::env::var_os("CANDLE_NUM_THREADS").is_none() {
        std::env::set_var("CANDLE_NUM_THREADS", cfg.model.threads.to_string());
    }
    rayon::ThreadPoolBuilder::new()
        .num_threads(cfg.model.threads)
        .build_global()
        .ok();
    // `.rtw`: the random tree walk; otherwise REF weights.
    let estimator = edge::pose_model::load(&cfg.model.path, cfg.model.iterations)
        .map_err(|e| anyhow::anyhow!("model.path: {e}"))?;
    // A saved background is used; a damaged one is relearned (and overwritten once learned),
    // since the room is there to learn it from again.
    let background = match cfg.people.background.as_deref().filter(|p| p.exists()) {
        None => None,
        Some(p) => match Background::load(p) {
            Ok(bg) => Some(bg),
            Err(e) if cli.check => return Err(e.into()),
            Err(e) => {
                tracing::warn!("{e}: learning the background again");
                None
            }
        },
    };
    if cli.check {
        // Read-only: a check must not use up an epoch, but a run without the file would fail.
        let epoch_file = cfg.epoch_file();
        if !epoch_file.exists() {
            anyhow::bail!("{}", edge::epoch::EpochError::Missing { path: epoch_file });
        }
        println!(
            "unit {} -> {host}: model {} ({:?}), sensor {}, background {}, epoch file {}",
            cfg.unit_id,
            cfg.model.path.display(),
            estimator.family(),
            describe_sensor(&cfg),
            if background.is_some() {
                "loaded"
            } else {
                "learned at start"
            },
            epoch_file.display()
        );
        return Ok(());
    }
    let source = edge::source::open(&cfg.sensor)?;
    let mut pc = PipelineConfig::new(UnitId(cfg.unit_id), key, host, cfg.epoch_file());
    pc.bind = bind;
    pc.nominal_fps = cfg.sensor.fps;
    pc.background = background;
    pc.background_file = cfg.people.background.clone();
    if cfg.sensor.view == "side" {
        pc.finder = FinderConfig::front();
    }
    if let Some(n) = cfg.people.learn_frames {
        pc.learn_frames = n;
    }
    match cfg.people.adapt_after_s {
        Some(0.0) => pc.adapt = None,
        Some(s) => {
            pc.adapt = Some(edge::people::background::AdaptConfig {
                after_us: (s * 1e6) as u64,
                ..Default::default()
            })
        }
        None => {}
    }
    let report = run(
        source,
        estimator.as_ref(),
        pc,
        Arc::new(AtomicBool::new(false)),
    )?;
    tracing::info!("stopped: {report:?}");
    Ok(())
}

fn describe_sensor(cfg: &UnitConfig) -> String {
    let s = &cfg.sensor;
    match s.kind.as_str() {
        "replay" => format!(
            "replay {} (pace {}{})",
            s.path
                .as_deref()
                .unwrap_or(std::path::Path::new("?"))
                .display(),
            s.pace.as_deref().unwrap_or("sensor"),
            if s.looping == Some(true) {
                ", looping"
            } else {
                ""
            }
        ),
        "openni2" => format!(
            "openni2 {} {} @ {} fps",
            s.uri.as_deref().unwrap_or("(first device)"),
            s.resolution,
            s.fps
        ),
        _ => format!("{} {} @ {} fps", s.kind, s.resolution, s.fps),
    }
}

/// `edge record`: the configured source to a recording on this unit's disk.
fn record_to(
    cfg: &UnitConfig,
    out: &std::path::Path,
    frames: Option<u64>,
    seconds: Option<f64>,
    check_only: bool,
) -> anyhow::Result<()> {
    let limit = match (frames, seconds) {
        (Some(n), _) => RecordLimit::Frames(n),
        (None, Some(s)) if s.is_finite() && s > 0.0 => {
            RecordLimit::Duration(Duration::from_secs_f64(s))
        }
        (None, s) => anyhow::bail!("--seconds {s:?}: expected a positive number of seconds"),
    };
    if check_only {
        println!(
            "record {limit:?} from {} to {}",
            describe_sensor(cfg),
            out.display()
        );
        return Ok(());
    }
    let mut source = edge::source::open(&cfg.sensor)?;
    let summary = record(source.as_mut(), out, limit).map_err(|e| anyhow::anyhow!(e))?;
    println!(
        "recorded {} frames ({} bytes) to {}{}",
        summary.frames,
        summary.bytes,
        out.display(),
        if summary.source_ended {
            " (the source ended)"
        } else {
            ""
        }
    );
    Ok(())
}
