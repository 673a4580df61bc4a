//! The `tools ward-eval` command.

use std::path::PathBuf;

use anyhow::{Context, Result};

use super::report::{check, figures, line, table, Floors};
use super::run::{default_work_dir, run_all, RunConfig};
use super::scenario::suite;

/// Run the ward scenario suite through the whole system in simulated time and report
/// tracking (MOTA, MOTP, IDF1, id switches, false tracks), fused accuracy against the best
/// single view and the alarms (recall, precision, latency, false alarms).
#[derive(Debug, clap::Args)]
pub struct WardEvalArgs {
    /// The small subset (one scenario of every family) that CI runs.
    #[arg(long)]
    pub quick: bool,
    /// Scenarios of every family (the full suite: 12, 108 scenarios).
    #[arg(long, default_value_t = 12)]
    pub per_family: usize,
    /// First seed.
    #[arg(long, default_value_t = 1)]
    pub seed: u64,
    /// The pose model every unit runs (the shipped one by default).
    #[arg(long, default_value = "models/edge-top-q8_0.gguf")]
    pub model: PathBuf,
    /// Frames each unit processes per second.
    #[arg(long, default_value_t = 10.0)]
    pub unit_hz: f64,
    /// Write the figures and every scenario's result here as JSON.
    #[arg(long)]
    pub json: Option<PathBuf>,
    /// Fail unless the figures meet the floors in this JSON file (`report::Floors`).
    #[arg(long)]
    pub check: Option<PathBuf>,
    /// Run only the scenarios whose name contains this (`fall`, `bed-exit-3`).
    #[arg(long)]
    pub only: Option<String>,
}

/// Runs the command.
///
/// # Errors
/// A bad argument, a floors file that cannot be read, a scenario that cannot be set up,
/// figures below the floors.
pub fn run(args: &WardEvalArgs) -> Result<()> {
    anyhow::ensure!(
        args.unit_hz.is_finite() && args.unit_hz > 0.0 && args.unit_hz <= 30.0,
        "--unit-hz must be above 0 and at most 30 (the sensor's rate), got {}",
        args.unit_hz
    );
    anyhow::ensure!(args.per_family > 0, "--per-family must be at least 1");
    let floors: Option<Floors> = match &args.check {
        Some(p) => {
            let text =
                std::fs::read_to_string(p).with_context(|| format!("reading {}", p.display()))?;
            Some(serde_json::from_str(&text).with_context(|| format!("parsing {}", p.display()))?)
        }
        None => None,
    };
    let per_family = if args.quick { 1 } else { args.per_family };
    let mut scenarios = suite(per_family, args.seed)?;
    if let Some(only) = &args.only {
        scenarios.retain(|s| s.name.contains(only.as_str()));
        anyhow::ensure!(
            !scenarios.is_empty(),
            "no scenario's name contains {only:?}"
        );
    }
    let cfg = RunConfig {
        model: args.model.clone(),
        unit_hz: args.unit_hz,
        iterations: Some(3),
        work_dir: default_work_dir(std::path::Path::new(".")),
    };
    let started = std::time::Instant::now();
    let n = scenarios.len();
    let mut k = 0;
    let results = run_all(&scenarios, &cfg, |r| {
        k += 1;
        eprintln!("[{k}/{n}] {}", line(r));
    })?;
    let f = figures(&results);
    println!(
        "tools ward-eval{}: {} ({:.0} s)\n",
        if args.quick { " --quick" } else { "" },
        args.model.display(),
        started.elapsed().as_secs_f64()
    );
    print!("{}", table(&f));
    if let Some(p) = &args.json {
        let doc = serde_json::json!({ "figures": f, "scenarios": results });
        std::fs::write(p, serde_json::to_string_pretty(&doc)?)
            .with_context(|| format!("writing {}", p.display()))?;
    }
    if let Some(floors) = floors {
        let bad = check(&f, &floors);
        anyhow::ensure!(
            bad.is_empty(),
            "below the recorded figures:\n  {}",
            bad.join("\n  ")
        );
        println!("\nfigures meet the recorded floors");
    }
    Ok(())
}
