//! Running scenarios: each one through the whole system in simulated time
//! ([`crate::sim::ward`]: the loopback Xtion per unit, the unit's driver, people finding and
//! pose model, the sealed uplink over a lossy network, the host's ingest, fusion, tracking and
//! events), scored as it runs ([`super::score::Scorer`]).

use std::path::{Path, PathBuf};
use std::sync::Arc;

use anyhow::{Context, Result};
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;

use super::scenario::Scenario;
use super::score::{ScenarioResult, Scorer};
use crate::sim::ward::{run_observed, WardConfig};
use crate::sim::NetFaults;

/// How scenarios are run.
#[derive(Debug, Clone)]
pub struct RunConfig {
    /// The pose model every unit runs.
    pub model: PathBuf,
    /// Frames each unit processes per second.
    pub unit_hz: f64,
    /// Refinement iterations (`None`: as trained).
    pub iterations: Option<usize>,
    /// Where the hosts record (one directory per scenario, removed after it).
    pub work_dir: PathBuf,
    /// Keep every unit's joints against the truth ([`ScenarioResult::view_joints`]).
    pub view_joints: bool,
}

/// Seconds of empty room before the people appear: the units learn their background.
const EMPTY_S: f64 = 3.5;

/// Runs one scenario.
///
/// # Errors
/// Set-up problems of the simulation (the model, the simulated devices, the recorder).
pub fn run_scenario(s: &Scenario, cfg: &RunConfig) -> Result<ScenarioResult> {
    let mut rng = ChaCha8Rng::seed_from_u64(s.seed ^ 0x5741_5244);
    let dir = cfg.work_dir.join(&s.name);
    let _ = std::fs::remove_dir_all(&dir);
    std::fs::create_dir_all(&dir).with_context(|| format!("creating {}", dir.display()))?;
    let units = s.world.units.len();
    let ward = WardConfig {
        units,
        actors: (0..s.world.actors.len()).collect(),
        empty_s: EMPTY_S,
        timeline_from_s: 0.0,
        duration_s: s.duration_s,
        unit_hz: cfg.unit_hz,
        // Units booted at different times: clocks tens of seconds apart.
        clock_offsets_us: (0..units)
            .map(|_| rng.random_range(1_000_000..90_000_000))
            .collect(),
        seed: s.seed,
        model: cfg.model.clone(),
        iterations: cfg.iterations,
        record_dir: dir.clone(),
        script: Vec::new(),
        // A ward's Wi-Fi: some loss and jitter on every link.
        net: NetFaults {
            loss: 0.01,
            jitter_us: 8_000,
            ..NetFaults::CLEAN
        },
        processing_us: 40_000,
        warmup_s: 2.0,
        crowd: None,
        world: Some(Arc::new(s.world.clone())),
        bed_exit: s.bed_exit_level.to_string(),
    };
    let mut scorer = if cfg.view_joints {
        Scorer::keeping_view_joints()
    } else {
        Scorer::new()
    };
    let report =
        run_observed(&ward, &mut scorer).with_context(|| format!("running scenario {}", s.name))?;
    drop(report);
    let _ = std::fs::remove_dir_all(&dir);
    Ok(scorer.finish(s, (EMPTY_S * 1e6) as i64, units, cfg.unit_hz))
}

/// Runs every scenario, one after the other, calling `progress` after each.
///
/// # Errors
/// The first scenario that cannot be set up.
pub fn run_all(
    scenarios: &[Scenario],
    cfg: &RunConfig,
    mut progress: impl FnMut(&ScenarioResult),
) -> Result<Vec<ScenarioResult>> {
    let mut out = Vec::with_capacity(scenarios.len());
    for s in scenarios {
        let r = run_scenario(s, cfg)?;
        progress(&r);
        out.push(r);
    }
    Ok(out)
}

/// The default work directory: `runs/ward-eval-work` under `root`.
pub fn default_work_dir(root: &Path) -> PathBuf {
    root.join("runs").join("ward-eval-work")
}
