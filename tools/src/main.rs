//! `tools`: the command-line front end of the ceiling-pose workbench.

use anyhow::Result;
use clap::{Parser, Subcommand};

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
    /// Run the demo (for now: one simulated unit and the host's receiver on UDP loopback).
    Demo {
        /// Skeleton frames the unit sends.
        #[arg(long, default_value_t = 90)]
        frames: u32,
        /// How far the unit's clock runs ahead of the host's, milliseconds.
        #[arg(long, default_value_t = 200)]
        clock_offset_ms: u64,
    },
    /// Train the REF pose model on the synthetic world (resumes from --out if present).
    Train(tools::train::cli::TrainArgs),
    /// Benchmarks (figures, not tests).
    Bench {
        /// What to measure: `model`.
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
    },
}

fn main() -> Result<()> {
    match Cli::parse().command {
        Command::Demo {
            frames,
            clock_offset_ms,
        } => tools::wire_demo::print(frames, clock_offset_ms.saturating_mul(1000)),
        Command::Train(args) => tools::train::cli::run(args),
        Command::Bench {
            what,
            reps,
            train_steps,
            paper,
        } => match what.as_str() {
            "model" => tools::bench::model::run(reps, train_steps, paper),
            other => anyhow::bail!("unknown benchmark {other:?} (expected: model)"),
        },
    }
}
