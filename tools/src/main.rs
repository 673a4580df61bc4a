//! `tools`: the command-line front end of the ceiling-pose workbench.

use std::path::{Path, PathBuf};

use anyhow::{Context, Result};
use clap::{Parser, Subcommand, ValueEnum};
use indicatif::{ProgressBar, ProgressStyle};
use tools::dataset::generate::{write_set_files, SetSpec, WriteReport};
use tools::dataset::itop::WriteOptions;
use tools::dataset::{benchmark, Split};
use tools::world::camera::View;

#[derive(Parser)]
#[command(
    name = "tools",
    version,
    about = "ceiling-pose workbench: synthetic world, datasets, training, benchmarks, demo"
)]
struct Cli {
    #[command(subcommand)]
    command: Command,
}

#[derive(Subcommand)]
enum Command {
    /// The simulated ward: three ceiling units (loopback Xtion, driver, people, model, UDP)
    /// and the host with its dashboard, with live accuracy against the ground truth.
    Demo(tools::demo::DemoArgs),
    /// The ward scenario suite: tracking, fused accuracy and alarms, measured end to end.
    WardEval(tools::ward_eval::cli::WardEvalArgs),
    /// The wire-protocol demo: one simulated unit's sealed frames, an attacker's replays and
    /// forgeries, and the host's receiver on UDP loopback.
    WireDemo {
        /// Skeleton frames the unit sends.
        #[arg(long, default_value_t = 90)]
        frames: u32,
        /// How far the unit's clock runs ahead of the host's, milliseconds.
        #[arg(long, default_value_t = 200)]
        clock_offset_ms: u64,
    },
    /// Train the REF pose model on the synthetic world (resumes from --out if present).
    Train(tools::train::cli::TrainArgs),
    /// Quantise a model's dense and LSTM weights into a GGUF file the unit loads.
    Quantize {
        /// Model base path (`X` for `X.safetensors` + `X.json`).
        #[arg(long)]
        weights: PathBuf,
        /// Output `.gguf` file.
        #[arg(long)]
        out: PathBuf,
        /// `q8_0` or `q4k` (layers narrower than 256 inputs fall back to q8_0).
        #[arg(long, default_value = "q8_0")]
        quant: String,
    },
    /// Score a model on an ITOP-format test set with the ITOP protocol (table, curves, .npy).
    Eval(tools::eval::run::EvalArgs),
    /// The paper's comparison tables on the synthetic benchmark: trains what the manifest
    /// lacks, scores and times every method, writes docs/results.md and its figures.
    Report(tools::report::ReportArgs),
    /// Train or score the paper's tree baselines (RTW, Shotton forest).
    #[command(subcommand)]
    Baseline(tools::baseline::cli::BaselineCommand),
    /// Benchmarks (figures, not tests).
    Bench {
        /// What to measure: `model` (the pose model), `edge` (the unit's path per stage),
        /// `baselines` (RTW and forest training and inference) or `host` (fused frames per
        /// second on one core and the latency the host adds, on simulated units).
        what: String,
        /// Inference repetitions.
        #[arg(long, default_value_t = 10)]
        reps: usize,
        /// Training steps to time (batch 8).
        #[arg(long, default_value_t = 3)]
        train_steps: usize,
        /// Also time the paper preset (slow).
        #[arg(long)]
        paper: bool,
        /// `baselines`: training frames.
        #[arg(long, default_value_t = 100)]
        train_frames: usize,
        /// `edge`: an earlier build's `tools` binary; its `bench edge` runs first in the same
        /// command and each stage is printed as a ratio to it.
        #[arg(long)]
        against: Option<PathBuf>,
        /// `edge`: write the bench's frames as a unit recording here (the input of
        /// `edge/examples/unit_cost.rs`, tools/arm-cost) and stop.
        #[arg(long)]
        write_recording: Option<PathBuf>,
        /// `host`: units in the simulated site (a square grid, 3 m apart).
        #[arg(long, default_value_t = 64)]
        units: usize,
        /// `host`: people walking through it.
        #[arg(long, default_value_t = 64)]
        people: usize,
        /// `host`: frame rate of each unit.
        #[arg(long, default_value_t = 30.0)]
        fps: f64,
        /// `host`: simulated seconds (with --loopback: seconds of streaming).
        #[arg(long, default_value_t = 10.0)]
        seconds: f64,
        /// `host`: run the units as tasks sending over loopback UDP to the real service, in
        /// real time, and report socket drops and the latency from arrival to fused update.
        #[arg(long)]
        loopback: bool,
    },
    /// Generate a synthetic ITOP set: ITOP_{view}_{split}_{depth_map,labels}.h5 in --out.
    GenDataset {
        /// Camera view.
        #[arg(long, value_enum)]
        view: ViewArg,
        /// Split (decides the subject pool: train ids 00-79, test ids 80-99).
        #[arg(long, value_enum)]
        split: SplitArg,
        /// Number of frames.
        #[arg(long)]
        frames: usize,
        /// Frame seed.
        #[arg(long)]
        seed: u64,
        /// Output directory.
        #[arg(long)]
        out: PathBuf,
        /// Deflate level 0-9 of depth and segmentation (shuffle filter on); -1 stores raw.
        #[arg(long, default_value_t = 1, allow_hyphen_values = true)]
        deflate: i8,
        /// Sensor model revision: rev1 (the default, frozen: synthetic-v2's) or rev2 (nearer
        /// the real frames: docs/sensor-model.md).
        #[arg(long, value_enum, default_value_t = SensorArg::Rev1)]
        sensor: SensorArg,
        /// Body parameter set: v3 (the default: labels with real ITOP's median bone lengths)
        /// or v2 (frozen: synthetic-v2's bodies).
        #[arg(long, value_enum, default_value_t = BodyArg::V3)]
        body: BodyArg,
    },
    /// Share of the valid frames of one ITOP labels file that have a pose in another within
    /// 5 / 10 / 15 cm (mean per-joint distance of torso-centred poses, camera frame).
    Coverage {
        /// Labels file whose poses are to be covered (e.g. a test set's ITOP_*_labels.h5).
        #[arg(long)]
        a: PathBuf,
        /// Labels file whose poses cover them (e.g. a train set's).
        #[arg(long)]
        b: PathBuf,
    },
    /// Generate the fixed benchmark synthetic-v2 (all four sets) in --out.
    GenBenchmark {
        /// Output directory.
        #[arg(long)]
        out: PathBuf,
    },
    /// Write PNG previews (depth, part labels, skeleton) of generated frames.
    Preview {
        /// Camera view.
        #[arg(long, value_enum)]
        view: ViewArg,
        /// Frame seed.
        #[arg(long, default_value_t = 1)]
        seed: u64,
        /// Number of frames.
        #[arg(long, default_value_t = 4)]
        count: usize,
        /// Split whose subject pool to draw from.
        #[arg(long, value_enum, default_value_t = SplitArg::Test)]
        split: SplitArg,
        /// Sensor model revision (as for gen-dataset).
        #[arg(long, value_enum, default_value_t = SensorArg::Rev1)]
        sensor: SensorArg,
        /// Output directory.
        #[arg(long)]
        out: PathBuf,
    },
    /// Compare the PS1080 sensor model with real PrimeSense frames (quantisation, noise, holes).
    SensorCheck {
        /// Directory of the real 16-bit depth TIFFs.
        #[arg(long, default_value = "../shared/data/real-primesense")]
        real: PathBuf,
    },
}

#[derive(Clone, Copy, ValueEnum)]
enum SensorArg {
    Rev1,
    Rev2,
}

impl From<SensorArg> for tools::world::sensor::SensorParams {
    fn from(s: SensorArg) -> Self {
        match s {
            SensorArg::Rev1 => Self::synthetic_v2(),
            SensorArg::Rev2 => Self::rev2(),
        }
    }
}

#[derive(Clone, Copy, ValueEnum)]
enum BodyArg {
    V2,
    V3,
}

impl From<BodyArg> for tools::world::body::ShapeRanges {
    fn from(b: BodyArg) -> Self {
        match b {
            BodyArg::V2 => Self::synthetic_v2(),
            BodyArg::V3 => Self::adults(),
        }
    }
}

#[derive(Clone, Copy, ValueEnum)]
enum ViewArg {
    Top,
    Side,
}

impl From<ViewArg> for View {
    fn from(v: ViewArg) -> Self {
        match v {
            ViewArg::Top => View::Top,
            ViewArg::Side => View::Side,
        }
    }
}

#[derive(Clone, Copy, PartialEq, Eq, ValueEnum)]
enum SplitArg {
    Train,
    Test,
}

impl From<SplitArg> for Split {
    fn from(s: SplitArg) -> Self {
        match s {
            SplitArg::Train => Split::Train,
            SplitArg::Test => Split::Test,
        }
    }
}

fn write_options(deflate: i8) -> Result<WriteOptions> {
    let deflate = match deflate {
        -1 => None,
        0..=9 => Some(deflate as u8),
        _ => anyhow::bail!("--deflate {deflate}: expected -1 (raw) or 0-9"),
    };
    Ok(WriteOptions {
        deflate,
        shuffle: deflate.is_some(),
    })
}

/// Generates one set with a progress bar and prints what was written.
fn generate(spec: &SetSpec, out: &Path, opts: WriteOptions) -> Result<WriteReport> {
    let bar = ProgressBar::new(spec.frames as u64);
    bar.set_style(
        ProgressStyle::with_template("{msg} [{bar:40}] {pos}/{len} frames, {per_sec}, eta {eta}")
            .context("progress bar template")?
            .progress_chars("=> "),
    );
    bar.set_message(format!(
        "{} {}",
        tools::dataset::view_name(spec.view),
        spec.split
    ));
    let report = write_set_files(spec, out, opts, &mut |n| bar.set_position(n as u64));
    bar.finish_and_clear();
    let r = report?;
    let mb = |b: u64| b as f64 / 1e6;
    println!(
        "{} + {}: {} frames ({} valid) in {:.1} s = {:.0} frames/s; {:.1} + {:.1} MB = {:.1} MB per 1000 frames",
        r.depth_path.display(),
        r.labels_path.display(),
        r.frames,
        r.valid,
        r.seconds,
        r.frames as f64 / r.seconds.max(1e-9),
        mb(r.depth_bytes),
        mb(r.labels_bytes),
        mb(r.depth_bytes + r.labels_bytes) * 1000.0 / r.frames as f64,
    );
    Ok(r)
}

fn main() -> Result<()> {
    match Cli::parse().command {
        Command::Demo(args) => {
            let stop = std::sync::Arc::new(std::sync::atomic::AtomicBool::new(false));
            let on_signal = stop.clone();
            ctrlc::set_handler(move || {
                on_signal.store(true, std::sync::atomic::Ordering::Relaxed);
            })?;
            let report = tools::demo::run(&args, stop)?;
            tools::demo::print_summary(&report);
            Ok(())
        }
        Command::WireDemo {
            frames,
            clock_offset_ms,
        } => tools::wire_demo::print(frames, clock_offset_ms.saturating_mul(1000)),
        Command::Train(args) => tools::train::cli::run(args),
        Command::Baseline(cmd) => tools::baseline::cli::run(cmd),
        Command::Report(args) => {
            tools::report::run::report(&args)?;
            println!(
                "wrote {} (figures in {})",
                args.out.display(),
                args.figures.display()
            );
            Ok(())
        }
        Command::Quantize {
            weights,
            out,
            quant,
        } => {
            let q = edge::model::gguf::Quant::parse(&quant)
                .ok_or_else(|| anyhow::anyhow!("--quant {quant:?}: expected q8_0 or q4k"))?;
            let r = edge::model::gguf::quantize(&weights, &out, q)?;
            for (name, dtype) in &r.tensors {
                println!("{name}: {dtype}");
            }
            println!(
                "{}: {} bytes (f32 safetensors: {} bytes, {:.2}x smaller)",
                out.display(),
                r.gguf_bytes,
                r.f32_bytes,
                r.f32_bytes as f64 / r.gguf_bytes.max(1) as f64
            );
            Ok(())
        }
        Command::WardEval(args) => tools::ward_eval::cli::run(&args),
        Command::Eval(args) => {
            let r = tools::eval::run::evaluate(&args)?;
            println!(
                "{} frames: Full Body {:.1} mAP at {:.0} cm, mean error {:.1} cm; outputs in {}",
                r.frames,
                r.rows[11],
                r.threshold * 100.0,
                r.error_per_iteration.last().copied().unwrap_or(f64::NAN) * 100.0,
                args.out.display()
            );
            Ok(())
        }
        Command::Bench {
            what,
            reps,
            train_steps,
            paper,
            train_frames,
            against,
            write_recording,
            units,
            people,
            fps,
            seconds,
            loopback,
        } => match what.as_str() {
            "model" => tools::bench::model::run(reps, train_steps, paper),
            "edge" => tools::bench::edge::run(reps, against.as_deref(), write_recording.as_deref()),
            "baselines" => tools::bench::baselines::run(train_frames, reps),
            "host" => tools::bench::host::run(tools::bench::host::HostBench {
                units,
                people,
                fps,
                seconds,
                loopback,
            }),
            other => {
                anyhow::bail!(
                    "unknown benchmark {other:?} (expected: model, edge, baselines or host)"
                )
            }
        },
        Command::GenDataset {
            view,
            split,
            frames,
            seed,
            out,
            deflate,
            sensor,
            body,
        } => {
            let mut spec =
                SetSpec::new(view.into(), split.into(), frames, seed).with_shapes(body.into());
            spec.sensor = sensor.into();
            generate(&spec, &out, write_options(deflate)?)?;
            Ok(())
        }
        Command::Coverage { a, b } => {
            use tools::dataset::coverage;
            let c = coverage::coverage(&a, &b, &coverage::THRESHOLDS)?;
            print!("{}", coverage::report(&a, &b, &c));
            Ok(())
        }
        Command::GenBenchmark { out } => {
            println!(
                "{}: {} sets into {}",
                benchmark::NAME,
                benchmark::SETS.len(),
                out.display()
            );
            for set in benchmark::SETS {
                generate(&set.spec(), &out, WriteOptions::default())?;
            }
            Ok(())
        }
        Command::Preview {
            view,
            seed,
            count,
            split,
            sensor,
            out,
        } => {
            let paths = tools::dataset::preview::write_previews(
                view.into(),
                split.into(),
                seed,
                count,
                sensor.into(),
                &out,
            )?;
            for p in paths {
                println!("{}", p.display());
            }
            Ok(())
        }
        Command::SensorCheck { real } => {
            print!("{}", tools::dataset::sensor_check::report(&real)?);
            Ok(())
        }
    }
}
