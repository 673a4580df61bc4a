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
}

fn main() -> Result<()> {
    match Cli::parse().command {
        Command::Demo {
            frames,
            clock_offset_ms,
        } => tools::wire_demo::print(frames, clock_offset_ms.saturating_mul(1000)),
    }
}
