//! `edge`: the ceiling unit's program. Reads its TOML configuration (values on the command
//! line win), opens the Xtion over USB, loads the pose model and streams sealed skeleton
//! frames to the host until it is stopped.

use std::path::PathBuf;
use std::process::ExitCode;
use std::sync::atomic::AtomicBool;
use std::sync::Arc;

use clap::Parser;
use edge::config::UnitConfig;
use edge::people::background::Background;
use edge::people::FinderConfig;
use edge::pipeline::{run, PipelineConfig};
use edge::ps1080::params::Resolution;
use edge::ps1080::{RusbConnector, Xtion, XtionConfig};
use protocol::UnitId;

#[derive(Debug, Parser)]
#[command(
    version,
    about = "ceiling-pose unit: Xtion -> people -> pose model -> sealed UDP"
)]
struct Cli {
    /// Configuration file.
    #[arg(long, default_value = "/etc/ceiling-pose/unit.toml")]
    config: PathBuf,
    /// Overrides `unit_id`.
    #[arg(long)]
    unit_id: Option<u16>,
    /// Overrides `host`.
    #[arg(long)]
    host: Option<String>,
    /// Overrides `model.path`.
    #[arg(long)]
    model: Option<PathBuf>,
    /// Overrides `model.threads`.
    #[arg(long)]
    threads: Option<usize>,
    /// Overrides `sensor.serial`.
    #[arg(long)]
    serial: Option<String>,
    /// Overrides `people.background`.
    #[arg(long)]
    background: Option<PathBuf>,
    /// Check the configuration, key and model, then exit.
    #[arg(long)]
    check: bool,
}

fn main() -> ExitCode {
    tracing_subscriber::fmt()
        .with_env_filter(
            tracing_subscriber::EnvFilter::try_from_default_env()
                .unwrap_or_else(|_| tracing_subscriber::EnvFilter::new("info")),
        )
        .init();
    match real_main() {
        Ok(()) => ExitCode::SUCCESS,
        Err(e) => {
            eprintln!("edge: {e:#}");
            ExitCode::FAILURE
        }
    }
}

fn real_main() -> anyhow::Result<()> {
    let cli = Cli::parse();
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
    if let Some(v) = cli.background {
        cfg.people.background = Some(v);
    }
    let (host, bind) = cfg.check()?;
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
    let background = cfg
        .people
        .background
        .as_deref()
        .filter(|p| p.exists())
        .map(Background::load)
        .transpose()?;
    if cli.check {
        println!(
            "unit {} -> {host}: model {} ({:?}), sensor {} {} @ {} fps, background {}",
            cfg.unit_id,
            cfg.model.path.display(),
            estimator.family(),
            cfg.sensor.kind,
            cfg.sensor.resolution,
            cfg.sensor.fps,
            if background.is_some() {
                "loaded"
            } else {
                "learned at start"
            }
        );
        return Ok(());
    }
    let connector = match &cfg.sensor.serial {
        Some(s) => RusbConnector::with_serial(s.clone())?,
        None => RusbConnector::new()?,
    };
    let xtion = Xtion::open(
        connector,
        XtionConfig {
            resolution: if cfg.sensor.resolution == "vga" {
                Resolution::Vga
            } else {
                Resolution::Qvga
            },
            fps: u16::from(cfg.sensor.fps),
            ..XtionConfig::default()
        },
    )?;
    let mut pc = PipelineConfig::new(UnitId(cfg.unit_id), key, host);
    pc.bind = bind;
    pc.nominal_fps = cfg.sensor.fps;
    pc.background = background;
    if cfg.sensor.view == "side" {
        pc.finder = FinderConfig::front();
    }
    if let Some(n) = cfg.people.learn_frames {
        pc.learn_frames = n;
    }
    let report = run(
        xtion,
        estimator.as_ref(),
        pc,
        Arc::new(AtomicBool::new(false)),
    )?;
    tracing::info!("stopped: {report:?}");
    Ok(())
}
