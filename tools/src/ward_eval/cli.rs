//! The `tools ward-eval` command.

use std::path::PathBuf;

use anyhow::{Context, Result};

use super::report::{check, figures, line, table, Floors};
use super::run::{default_work_dir, run_all, RunConfig};
use super::scenario::{suite, Scenario};
use super::score::ScenarioResult;
use super::views;
use std::io::Write as _;

/// Run the ward scenario suite through the whole system in simulated time and report
/// tracking (MOTA, MOTP, IDF1, id switches, false tracks), fused accuracy against the best
/// single view and the alarms (recall, precision, latency, false alarms).
#[derive(Debug, clap::Args)]
pub struct WardEvalArgs {
    /// The small subset (one scenario of every family) that CI runs.
    #[arg(long)]
    pub quick: bool,
    /// Scenarios of every family (the full suite: 12, 204 scenarios).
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
    /// Scenarios run at once, each on its own thread (the figures do not depend on it; the
    /// progress lines come in the order scenarios finish).
    #[arg(long, default_value_t = 1)]
    pub jobs: usize,
    /// Write the figures and every scenario's result here as JSON.
    #[arg(long)]
    pub json: Option<PathBuf>,
    /// Fail unless the figures meet the floors in this JSON file (`report::Floors`).
    #[arg(long)]
    pub check: Option<PathBuf>,
    /// Run only the scenarios whose name contains this (`fall`, `bed-exit-3`, `quiet`).
    #[arg(long)]
    pub only: Option<String>,
    /// Unit-hours of quiet ward life (no true event) for the false-alarm rate; 10 by default
    /// for the full suite, 0 with `--quick`.
    #[arg(long)]
    pub quiet_unit_hours: Option<f64>,
    /// Frames each unit processes per second in the quiet hours.
    #[arg(long, default_value_t = 5.0)]
    pub quiet_hz: f64,
    /// Minutes of one quiet scenario.
    #[arg(long, default_value_t = 10.0)]
    pub quiet_minutes: f64,
    /// Write every unit's joints against the truth here as CSV (joint, visibility,
    /// confidence, place in the image, range, error): what the host's model of a view's
    /// error is measured from.
    #[arg(long)]
    pub view_errors: Option<PathBuf>,
    /// Fit the host's error model of a view to every unit's joints against the truth and
    /// write it here as JSON (`host::fusion::view_error`); run it on seeds the figures do not
    /// use (`--seed 1001`).
    #[arg(long)]
    pub fit_view_errors: Option<PathBuf>,
}

/// Quiet scenarios from `seed` on until their units have run `unit_hours`.
fn quiet_scenarios(unit_hours: f64, minutes: f64, seed: u64) -> Result<Vec<Scenario>> {
    let mut v = Vec::new();
    let mut hours = 0.0;
    let mut k = 0;
    while hours < unit_hours {
        let s = Scenario::quiet(seed + k, (minutes * 60.0) as f32)?;
        hours += s.world.units.len() as f64 * s.duration_s / 3600.0;
        v.push(s);
        k += 1;
    }
    Ok(v)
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
    anyhow::ensure!(args.jobs > 0, "--jobs must be at least 1");
    anyhow::ensure!(
        args.quiet_hz.is_finite() && args.quiet_hz > 0.0 && args.quiet_hz <= 30.0,
        "--quiet-hz must be above 0 and at most 30, got {}",
        args.quiet_hz
    );
    anyhow::ensure!(
        args.quiet_minutes.is_finite() && (1.0..=240.0).contains(&args.quiet_minutes),
        "--quiet-minutes must be 1 to 240, got {}",
        args.quiet_minutes
    );
    let quiet_hours = args
        .quiet_unit_hours
        .unwrap_or(if args.quick { 0.0 } else { 10.0 });
    anyhow::ensure!(
        quiet_hours.is_finite() && quiet_hours >= 0.0,
        "--quiet-unit-hours must be 0 or more, got {quiet_hours}"
    );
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
    let mut quiet = quiet_scenarios(quiet_hours, args.quiet_minutes, args.seed)?;
    if let Some(only) = &args.only {
        scenarios.retain(|s| s.name.contains(only.as_str()));
        quiet.retain(|s| s.name.contains(only.as_str()));
        anyhow::ensure!(
            !scenarios.is_empty() || !quiet.is_empty(),
            "no scenario's name contains {only:?}"
        );
    }
    let cfg = RunConfig {
        model: args.model.clone(),
        unit_hz: args.unit_hz,
        iterations: Some(3),
        work_dir: default_work_dir(std::path::Path::new(".")),
        view_joints: args.view_errors.is_some() || args.fit_view_errors.is_some(),
    };
    let quiet_cfg = RunConfig {
        unit_hz: args.quiet_hz,
        ..cfg.clone()
    };
    let started = std::time::Instant::now();
    let n = scenarios.len() + quiet.len();
    let mut k = 0;
    let mut csv = match &args.view_errors {
        Some(p) => Some(std::io::BufWriter::new(
            std::fs::File::create(p).with_context(|| format!("creating {}", p.display()))?,
        )),
        None => None,
    };
    let mut written: Result<()> = Ok(());
    let mut kept: Vec<views::ViewJoint> = Vec::new();
    let fitting = args.fit_view_errors.is_some();
    let mut progress = |r: &ScenarioResult| {
        k += 1;
        eprintln!("[{k}/{n}] {}", line(r));
        if fitting {
            kept.extend_from_slice(&r.view_joints);
        }
        if let (Some(out), Ok(())) = (&mut csv, &written) {
            written = views::write_csv(out, &r.name, &r.view_joints, k == 1)
                .context("writing the view errors");
        }
    };
    let results = run_all(&scenarios, &cfg, args.jobs, &mut progress)?;
    let quiet_results = run_all(&quiet, &quiet_cfg, args.jobs, &mut progress)?;
    written?;
    if let Some(mut out) = csv {
        out.flush().context("writing the view errors")?;
    }
    if let Some(p) = &args.fit_view_errors {
        let model =
            views::fit(&kept).context("too few unit joints near the optical axis to fit")?;
        std::fs::write(p, serde_json::to_string_pretty(&model)?)
            .with_context(|| format!("writing {}", p.display()))?;
        println!(
            "view error model from {} unit joints, written to {}:\n{}",
            kept.len(),
            p.display(),
            serde_json::to_string(&model)?
        );
    }
    let f = figures(&results);
    let q = figures(&quiet_results);
    println!(
        "tools ward-eval{}: {} ({:.0} s)\n",
        if args.quick { " --quick" } else { "" },
        args.model.display(),
        started.elapsed().as_secs_f64()
    );
    if !results.is_empty() {
        print!("{}", table(&f));
    }
    if !quiet_results.is_empty() {
        println!("\nQuiet hours (ordinary ward life, no true event):\n");
        print!("{}", table(&q));
    }
    let both = [results.as_slice(), quiet_results.as_slice()].concat();
    let all = figures(&both);
    println!(
        "\nfalse alarms, events and quiet hours together: {} in {:.2} unit-hours, {} per 24 unit-hours",
        all.falls.false_alarms + all.bed_exits.false_alarms,
        all.unit_hours,
        all.false_alarms_per_24_unit_hours
            .map_or_else(|| "-".into(), |v| format!("{v:.2}"))
    );
    if let Some(p) = &args.json {
        let doc = serde_json::json!({
            "figures": f,
            "quiet": q,
            "all": all,
            "scenarios": results,
            "quiet_scenarios": quiet_results,
        });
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
