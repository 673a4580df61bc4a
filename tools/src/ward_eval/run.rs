//! Running scenarios: each one through the whole system in simulated time
//! ([`crate::sim::ward`]: the loopback Xtion per unit, the unit's driver, people finding and
//! pose model, the sealed uplink over a lossy network, the host's ingest, fusion, tracking and
//! events), scored as it runs ([`super::score::Scorer`]).

use std::path::{Path, PathBuf};
use std::sync::atomic::{AtomicBool, AtomicUsize, Ordering};
use std::sync::{mpsc, Arc};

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

/// Runs every scenario, `jobs` at a time on threads of their own, calling `progress` after
/// each as it finishes; the results come back in the order of `scenarios` (each scenario is
/// deterministic for its seed, so they do not depend on `jobs`).
///
/// # Errors
/// The first scenario that cannot be set up (the others under way finish first; none starts
/// after it).
pub fn run_all(
    scenarios: &[Scenario],
    cfg: &RunConfig,
    jobs: usize,
    mut progress: impl FnMut(&ScenarioResult),
) -> Result<Vec<ScenarioResult>> {
    let next = AtomicUsize::new(0);
    let failed = AtomicBool::new(false);
    let (tx, rx) = mpsc::channel::<(usize, Result<ScenarioResult>)>();
    let mut slots: Vec<Option<ScenarioResult>> = scenarios.iter().map(|_| None).collect();
    let mut first_error = None;
    std::thread::scope(|scope| {
        for _ in 0..jobs.clamp(1, scenarios.len().max(1)) {
            let (tx, next, failed) = (tx.clone(), &next, &failed);
            scope.spawn(move || loop {
                let i = next.fetch_add(1, Ordering::SeqCst);
                if i >= scenarios.len() || failed.load(Ordering::SeqCst) {
                    break;
                }
                let r = run_scenario(&scenarios[i], cfg);
                failed.fetch_or(r.is_err(), Ordering::SeqCst);
                if tx.send((i, r)).is_err() {
                    break;
                }
            });
        }
        drop(tx);
        for (i, r) in rx {
            match r {
                Ok(r) => {
                    progress(&r);
                    slots[i] = Some(r);
                }
                Err(e) => {
                    first_error.get_or_insert(e);
                }
            }
        }
    });
    if let Some(e) = first_error {
        return Err(e);
    }
    Ok(slots.into_iter().flatten().collect())
}

/// The default work directory: `runs/ward-eval-work` under `root`.
pub fn default_work_dir(root: &Path) -> PathBuf {
    root.join("runs").join("ward-eval-work")
}
