//! `tools report`'s work: resolve the manifest's models, train what is missing into the work
//! directory, evaluate every model, time its inference, draw the figures and write the
//! document.
//!
//! Work directory layout (`--work`):
//! - `{id}-{side|top}/`: a trained model. Baselines: `model.rtw` / `model.rf` and
//!   `train.json` (the recipe's flags, wall time, frames, nodes; written when training ends, so
//!   its presence marks a finished model). REF family: a `tools train` run directory (finished
//!   when `state.json`'s step reaches the recipe's `--steps`; an unfinished one resumes) and
//!   `report-train.json` with the wall time of this command's training calls.
//! - `eval/{id}-{train view}-on-{test view}/`: the full outputs of `tools eval` / `tools
//!   baseline eval` for the model, `report-eval.json` (its figures, exactly) and
//!   `report-key.json`, which identifies the model file (size, modification time), test set,
//!   limit and threshold. An evaluation whose key matches is reused unless `--fresh`.

use std::path::{Path, PathBuf};
use std::time::{Instant, SystemTime, UNIX_EPOCH};

use anyhow::{bail, Context, Result};
use candle_core::Device;
use clap::Parser;
use edge::image::Camera;
use edge::image::IntegralImage;
use edge::model::input::Pose;
use edge::model::refine::{place_mean_pose, refine};
use edge::model::weights::{self, ModelMeta};
use serde::{Deserialize, Serialize};

use super::manifest::{Kind, Manifest, MethodSpec, Recipe, ViewKey, ViewSpec};
use super::render::{self, Figures, MethodOut, ModelOut, RefInfo, ReportOut, Speed, Training};
use super::ReportArgs;
use crate::baseline::cli::{self as bcli, Loaded, Method};
use crate::baseline::load_frames;
use crate::dataset::itop::ItopReader;
use crate::dataset::Split;
use crate::eval::plot::{line_chart_indexed, Series};
use crate::eval::run::{self as eval_run, EvalReport};
use crate::train::sample::foreground_centroid;
use crate::world::camera::View;

/// Distance threshold of every table (the paper's 10 cm).
const THRESHOLD: f32 = 0.10;

#[derive(Parser)]
#[command(name = "train")]
struct BaselineTrainCli {
    #[command(flatten)]
    a: bcli::TrainArgs,
}

#[derive(Parser)]
#[command(name = "train")]
struct RefTrainCli {
    #[command(flatten)]
    a: crate::train::cli::TrainArgs,
}

/// Where a view's model comes from, resolved.
enum Plan {
    Given(PathBuf),
    TrainBaseline(Box<bcli::TrainArgs>),
    TrainRef(Box<crate::train::cli::TrainArgs>),
}

/// The sidecar of a trained baseline (`train.json`).
#[derive(Debug, Clone, Serialize, Deserialize)]
struct BaselineSidecar {
    method: String,
    view: String,
    args: Vec<String>,
    seconds: f64,
    frames: usize,
    nodes: usize,
    bytes: u64,
    threads: usize,
    trained_by: String,
}

/// The record of this command's REF training calls (`report-train.json`).
#[derive(Debug, Clone, Default, Serialize, Deserialize)]
struct RefSidecar {
    seconds: f64,
    steps: u64,
}

fn method_of(kind: Kind) -> Option<Method> {
    match kind {
        Kind::Rtw => Some(Method::Rtw),
        Kind::Rf => Some(Method::Rf),
        Kind::Ref => None,
    }
}

fn view_of(v: ViewKey) -> View {
    match v {
        ViewKey::Front => View::Side,
        ViewKey::Top => View::Top,
    }
}

fn clap_error(path: &str, e: &clap::Error) -> anyhow::Error {
    let text = e.to_string();
    let first = text
        .lines()
        .next()
        .unwrap_or("")
        .trim_start_matches("error: ");
    anyhow::anyhow!("[{path}.train]: {first}")
}

fn ref_weights_exist(p: &Path) -> bool {
    if p.is_dir() {
        return p.join("model.json").exists() && p.join("model.safetensors").exists();
    }
    if p.extension().is_some_and(|e| e == "gguf") {
        return p.exists();
    }
    p.with_extension("json").exists() && p.with_extension("safetensors").exists()
}

/// The prefix `tools eval` loads for a REF-family weights path (a run dir holds `model.*`).
fn ref_base(p: &Path) -> PathBuf {
    if p.is_dir() {
        p.join("model")
    } else {
        p.to_path_buf()
    }
}

fn work_dir(work: &Path, m: &MethodSpec, v: ViewKey) -> PathBuf {
    work.join(format!("{}-{}", m.id, v.tools_name()))
}

fn baseline_file(work: &Path, m: &MethodSpec, v: ViewKey) -> PathBuf {
    let ext = if m.kind == Kind::Rtw { "rtw" } else { "rf" };
    work_dir(work, m, v).join(format!("model.{ext}"))
}

fn plan(m: &MethodSpec, v: ViewKey, spec: &ViewSpec, work: &Path) -> Result<Plan> {
    if let Some(w) = &spec.weights {
        let exists = match m.kind {
            Kind::Ref => ref_weights_exist(w),
            _ => w.is_file(),
        };
        if exists {
            return Ok(Plan::Given(w.clone()));
        }
        if spec.train.is_none() {
            bail!(
                "[{}]: weights {} not found, and there is no [{}.train] recipe to train them",
                spec.path,
                w.display(),
                spec.path
            );
        }
    }
    let recipe: &Recipe = spec
        .train
        .as_ref()
        .with_context(|| format!("[{}]: neither weights nor a recipe", spec.path))?;
    let dir = work_dir(work, m, v);
    Ok(match method_of(m.kind) {
        Some(method) => {
            let out = baseline_file(work, m, v);
            let mut argv: Vec<String> = vec![
                "train".into(),
                "--method".into(),
                if method == Method::Rtw { "rtw" } else { "rf" }.into(),
                "--view".into(),
                v.tools_name().into(),
                "--out".into(),
                out.display().to_string(),
            ];
            argv.extend(recipe.args.iter().cloned());
            let a = BaselineTrainCli::try_parse_from(argv)
                .map_err(|e| clap_error(&spec.path, &e))?
                .a;
            Plan::TrainBaseline(Box::new(a))
        }
        None => {
            let mut argv: Vec<String> = vec![
                "train".into(),
                "--view".into(),
                v.tools_name().into(),
                "--out".into(),
                dir.display().to_string(),
            ];
            argv.extend(recipe.args.iter().cloned());
            let a = RefTrainCli::try_parse_from(argv)
                .map_err(|e| clap_error(&spec.path, &e))?
                .a;
            Plan::TrainRef(Box::new(a))
        }
    })
}

fn read_json<T: for<'de> Deserialize<'de>>(path: &Path) -> Result<T> {
    let text =
        std::fs::read_to_string(path).with_context(|| format!("reading {}", path.display()))?;
    serde_json::from_str(&text).with_context(|| format!("parsing {}", path.display()))
}

fn train_baseline(
    a: &bcli::TrainArgs,
    recipe: &Recipe,
    spec: &ViewSpec,
) -> Result<(PathBuf, Training, f64)> {
    let dir = a
        .out
        .parent()
        .context("a baseline's model path has a directory")?
        .to_path_buf();
    let side = dir.join("train.json");
    let (method, view) = (
        if a.method == Method::Rtw { "rtw" } else { "rf" },
        match a.view {
            bcli::ViewArg::Top => "top",
            bcli::ViewArg::Side => "side",
        },
    );
    if a.out.is_file() && side.is_file() {
        let s: BaselineSidecar = read_json(&side)?;
        if !same_args(&s.args, &recipe.args) || s.method != method || s.view != view {
            bail!(
                "[{}]: {} holds a {} {} model trained with {:?}, not the recipe's {:?}; remove it \
                 or use another --work",
                spec.path,
                dir.display(),
                s.method,
                s.view,
                s.args,
                recipe.args
            );
        }
        let detail = format!(
            "{} frames, {} nodes, {} thread(s); flags {}",
            s.frames,
            s.nodes,
            s.threads,
            recipe.args.join(" ")
        );
        return Ok((
            a.out.clone(),
            Training::Reused {
                seconds: Some(s.seconds),
                detail,
                by: s.trained_by,
            },
            0.0,
        ));
    }
    std::fs::create_dir_all(&dir).with_context(|| format!("creating {}", dir.display()))?;
    println!("training {method} {view} into {}", a.out.display());
    let started = Instant::now();
    let r = bcli::train(a).with_context(|| format!("[{}.train]", spec.path))?;
    let wall = started.elapsed().as_secs_f64();
    let s = BaselineSidecar {
        method: method.into(),
        view: view.into(),
        args: recipe.args.clone(),
        seconds: r.seconds,
        frames: r.frames,
        nodes: r.nodes,
        bytes: r.bytes,
        threads: rayon::current_num_threads(),
        trained_by: "tools report".into(),
    };
    std::fs::write(&side, serde_json::to_string_pretty(&s)?)
        .with_context(|| format!("writing {}", side.display()))?;
    let detail = format!(
        "{} frames, {} nodes, {} thread(s); flags {}",
        s.frames,
        s.nodes,
        s.threads,
        recipe.args.join(" ")
    );
    Ok((
        a.out.clone(),
        Training::TrainedNow {
            seconds: r.seconds,
            detail,
        },
        wall,
    ))
}

/// The command line as a reader would type it: the program by its file name (`tools`), not
/// the build directory it happened to run from.
fn invocation(args: impl Iterator<Item = String>) -> String {
    args.enumerate()
        .map(|(i, a)| {
            if i == 0 {
                Path::new(&a)
                    .file_name()
                    .map_or(a.clone(), |n| n.to_string_lossy().into_owned())
            } else {
                a
            }
        })
        .collect::<Vec<_>>()
        .join(" ")
}

/// Whether two recipes' flags are the same, where a value naming an existing file or directory
/// matches any other spelling of it (relative or absolute, through links): the manifest's paths
/// are relative to where the report runs, a stored recipe may have spelled them otherwise.
fn same_args(stored: &[String], recipe: &[String]) -> bool {
    let same_path = |a: &str, b: &str| match (std::fs::canonicalize(a), std::fs::canonicalize(b)) {
        (Ok(a), Ok(b)) => a == b,
        _ => false,
    };
    stored.len() == recipe.len()
        && stored
            .iter()
            .zip(recipe)
            .all(|(a, b)| a == b || same_path(a, b))
}

fn run_step(dir: &Path) -> Option<(u64, u64)> {
    let v: serde_json::Value = read_json(&dir.join("state.json")).ok()?;
    Some((v["step"].as_u64()?, v["settings"]["steps"].as_u64()?))
}

fn train_ref(
    a: crate::train::cli::TrainArgs,
    recipe: &Recipe,
    spec: &ViewSpec,
) -> Result<(PathBuf, Training, f64)> {
    let dir = a.out.clone();
    let side_path = dir.join("report-train.json");
    let mut side: RefSidecar = if side_path.is_file() {
        read_json(&side_path)?
    } else {
        RefSidecar::default()
    };
    let detail = |steps: u64| format!("{steps} steps; flags {}", recipe.args.join(" "));
    if let Some((step, steps)) = run_step(&dir) {
        if step >= steps && steps == a.steps {
            return Ok((
                dir,
                Training::Reused {
                    seconds: side_path.is_file().then_some(side.seconds),
                    detail: detail(step),
                    by: "an earlier run of tools report".into(),
                },
                0.0,
            ));
        }
    }
    println!("training {} into {}", spec.path, dir.display());
    let started = Instant::now();
    crate::train::cli::run(a).with_context(|| format!("[{}.train]", spec.path))?;
    let wall = started.elapsed().as_secs_f64();
    let (step, _) = run_step(&dir).with_context(|| format!("{}: no state.json", dir.display()))?;
    side.seconds += wall;
    side.steps = step;
    std::fs::write(&side_path, serde_json::to_string_pretty(&side)?)
        .with_context(|| format!("writing {}", side_path.display()))?;
    Ok((
        dir,
        Training::TrainedNow {
            seconds: side.seconds,
            detail: detail(step),
        },
        wall,
    ))
}

/// Identifies an evaluation's inputs, so a finished one can be reused.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
struct EvalKey {
    model: String,
    bytes: u64,
    modified_ns: u128,
    data: String,
    view: String,
    limit: Option<usize>,
    threshold: f32,
}

fn file_key(path: &Path) -> Result<(u64, u128)> {
    let md = std::fs::metadata(path).with_context(|| format!("reading {}", path.display()))?;
    let t = md
        .modified()
        .ok()
        .and_then(|t| t.duration_since(UNIX_EPOCH).ok())
        .map_or(0, |d| d.as_nanos());
    Ok((md.len(), t))
}

/// An [`EvalReport`] with every float as its bit pattern: serde_json's parser may be one unit in
/// the last place off (its exact mode is a feature this crate does not enable), which flips the
/// rounding of a figure like 10.85 in the tables; a reused evaluation must print what the
/// evaluation printed.
#[derive(Debug, Clone, Serialize, Deserialize)]
struct ExactEval {
    frames: usize,
    threshold: u32,
    joints: Vec<u64>,
    rows: Vec<u64>,
    error_per_iteration: Vec<u64>,
    map_per_iteration: Vec<u64>,
    pckh: Vec<(u32, u64)>,
    precision_curve: Vec<(u32, u64)>,
    seconds: u64,
}

impl ExactEval {
    fn of(r: &EvalReport) -> Self {
        let v = |x: &[f64]| x.iter().map(|f| f.to_bits()).collect();
        let c = |x: &[(f32, f64)]| x.iter().map(|(a, b)| (a.to_bits(), b.to_bits())).collect();
        ExactEval {
            frames: r.frames,
            threshold: r.threshold.to_bits(),
            joints: v(&r.joints),
            rows: v(&r.rows),
            error_per_iteration: v(&r.error_per_iteration),
            map_per_iteration: v(&r.map_per_iteration),
            pckh: c(&r.pckh),
            precision_curve: c(&r.precision_curve),
            seconds: r.seconds.to_bits(),
        }
    }

    fn report(&self) -> EvalReport {
        let v = |x: &[u64]| x.iter().map(|&b| f64::from_bits(b)).collect();
        let c = |x: &[(u32, u64)]| {
            x.iter()
                .map(|&(a, b)| (f32::from_bits(a), f64::from_bits(b)))
                .collect()
        };
        EvalReport {
            frames: self.frames,
            threshold: f32::from_bits(self.threshold),
            joints: v(&self.joints),
            rows: v(&self.rows),
            error_per_iteration: v(&self.error_per_iteration),
            map_per_iteration: v(&self.map_per_iteration),
            pckh: c(&self.pckh),
            precision_curve: c(&self.precision_curve),
            seconds: f64::from_bits(self.seconds),
        }
    }
}

/// The evaluation of `dir` as the report cached it (`report-eval.json`), exactly.
///
/// # Errors
/// A missing or unreadable file.
pub fn cached_eval(dir: &Path) -> Result<EvalReport> {
    Ok(read_json::<ExactEval>(&dir.join("report-eval.json"))?.report())
}

/// The file whose identity stands for a model's weights.
fn weights_file(kind: Kind, model: &Path) -> PathBuf {
    if kind == Kind::Ref {
        let base = ref_base(model);
        if base.extension().is_some_and(|e| e == "gguf") {
            base
        } else {
            base.with_extension("safetensors")
        }
    } else {
        model.to_path_buf()
    }
}

struct EvalJob<'a> {
    kind: Kind,
    model: &'a Path,
    data: &'a Path,
    test: ViewKey,
    out: PathBuf,
    limit: Option<usize>,
    fresh: bool,
}

/// Evaluates (or reuses a matching evaluation: the flag is true then).
fn evaluate(j: &EvalJob) -> Result<(EvalReport, bool)> {
    let (bytes, modified_ns) = file_key(&weights_file(j.kind, j.model))?;
    let key = EvalKey {
        model: j.model.display().to_string(),
        bytes,
        modified_ns,
        data: j.data.display().to_string(),
        view: j.test.tools_name().into(),
        limit: j.limit,
        threshold: THRESHOLD,
    };
    let key_path = j.out.join("report-key.json");
    if !j.fresh && key_path.is_file() {
        if let Ok(old) = read_json::<EvalKey>(&key_path) {
            if old == key {
                if let Ok(r) = cached_eval(&j.out) {
                    println!("reusing the evaluation in {}", j.out.display());
                    return Ok((r, true));
                }
            }
        }
    }
    println!(
        "evaluating {} on the {} test set",
        j.model.display(),
        j.test.key()
    );
    // A stale key must not survive a failed evaluation.
    let _ = std::fs::remove_file(&key_path);
    let r = match method_of(j.kind) {
        None => eval_run::evaluate(&eval_run::EvalArgs {
            weights: ref_base(j.model),
            data: j.data.to_path_buf(),
            view: j.test.tools_name().into(),
            split: "test".into(),
            out: j.out.clone(),
            batch: 16,
            limit: j.limit,
            threshold: THRESHOLD,
        })?,
        Some(method) => bcli::evaluate(&bcli::EvalArgs {
            method,
            model: j.model.to_path_buf(),
            data: j.data.to_path_buf(),
            view: match j.test {
                ViewKey::Front => bcli::ViewArg::Side,
                ViewKey::Top => bcli::ViewArg::Top,
            },
            split: "test".into(),
            out: j.out.clone(),
            limit: j.limit,
            threshold: THRESHOLD,
            steps: None,
            step: None,
            derive_midpoints: false,
        })?,
    };
    let exact = j.out.join("report-eval.json");
    std::fs::write(&exact, serde_json::to_string(&ExactEval::of(&r))?)
        .with_context(|| format!("writing {}", exact.display()))?;
    std::fs::write(&key_path, serde_json::to_string_pretty(&key)?)
        .with_context(|| format!("writing {}", key_path.display()))?;
    Ok((r, false))
}

/// The first `n` valid test frames of a view as the REF model sees them: the frame and the
/// placed-mean-pose offsets' anchor (the person's centroid).
fn ref_inputs(data: &Path, view: ViewKey, n: usize) -> Result<Vec<(Vec<f32>, [f32; 3])>> {
    let reader = ItopReader::open_dir(data, view_of(view), Split::Test)
        .with_context(|| format!("opening the ITOP set in {}", data.display()))?;
    let valid: Vec<usize> = (0..reader.len())
        .filter(|&i| reader.labels()[i].is_valid)
        .take(n)
        .collect();
    let camera = Camera::ITOP;
    let mut out = Vec::with_capacity(valid.len());
    for i in valid {
        let f = reader
            .read_frames(i..i + 1)
            .with_context(|| format!("reading frame {i}"))?
            .pop()
            .context("reader returned no frame")?;
        let c = foreground_centroid(&f.depth, 320, &camera, |k| f.segmentation[k] >= 0)
            .or_else(|| foreground_centroid(&f.depth, 320, &camera, |_| true))
            .with_context(|| format!("frame {i} has no depth readings"))?;
        out.push((f.depth, c));
    }
    Ok(out)
}

/// Mean ms per frame of REF inference (batch 1) on `inputs`, after one warm-up frame.
fn time_ref(model: &Path, inputs: &[(Vec<f32>, [f32; 3])]) -> Result<Speed> {
    let dev = Device::Cpu;
    let (meta, net) = weights::load_any(&ref_base(model), &dev)
        .with_context(|| format!("loading model {}", model.display()))?;
    let frames: Vec<IntegralImage> = inputs
        .iter()
        .map(|(d, _)| IntegralImage::new(d, 320, 240, Camera::ITOP).map_err(anyhow::Error::msg))
        .collect::<Result<_>>()?;
    let inits: Vec<Pose> = inputs
        .iter()
        .map(|(_, c)| place_mean_pose(&meta.mean_pose, *c))
        .collect();
    timed_frames(frames.len(), |i| {
        let r = refine(&net, &[&frames[i]], std::slice::from_ref(&inits[i]), &dev)?;
        let last = r.poses.last().context("no iteration output")?;
        let _: Vec<Vec<Vec<f32>>> = last.to_vec3()?;
        Ok(())
    })
}

/// Mean ms per call of `run(i)` for `i` in `0..n`, the first call a warm-up left out.
fn timed_frames(n: usize, mut run: impl FnMut(usize) -> Result<()>) -> Result<Speed> {
    if n < 2 {
        bail!("timing needs at least 2 frames");
    }
    let mut total = 0.0;
    for i in 0..n {
        let t0 = Instant::now();
        run(i)?;
        if i > 0 {
            total += t0.elapsed().as_secs_f64();
        }
    }
    Ok(Speed {
        ms_per_frame: 1000.0 * total / (n - 1) as f64,
        frames: n - 1,
    })
}

/// Mean ms per frame of a baseline's estimate on the first `n` valid test frames.
fn time_baseline(
    method: Method,
    model: &Path,
    data: &Path,
    view: ViewKey,
    n: usize,
) -> Result<Speed> {
    let m = Loaded::load(method, model)
        .with_context(|| format!("loading model {}", model.display()))?;
    let frames = load_frames(data, view_of(view), Split::Test, Some(n))?;
    timed_frames(frames.len(), |i| {
        std::hint::black_box(m.estimate(&frames[i], i as u64)?);
        Ok(())
    })
}

/// Reads `--key value` from a recorded command line.
fn flag(command: &str, name: &str) -> Option<String> {
    let mut it = command.split_whitespace();
    while let Some(w) = it.next() {
        if w == name {
            return it.next().map(str::to_string);
        }
    }
    None
}

fn ref_info(model: &Path) -> Result<(RefInfo, String)> {
    let base = ref_base(model);
    let meta: ModelMeta = if base.extension().is_some_and(|e| e == "gguf") {
        weights::load_any(&base, &Device::Cpu)?.0
    } else {
        read_json(&base.with_extension("json"))?
    };
    let c = &meta.command;
    // A run directory's state.json records the settings; a bare model only its command, to
    // which the checkpoint writer appended "(step N)".
    let state: Option<serde_json::Value> = model
        .is_dir()
        .then(|| read_json(&model.join("state.json")).ok())
        .flatten();
    let info = match state {
        Some(st) => {
            let s = &st["settings"];
            RefInfo {
                feedback: meta.config.feedback,
                stn: meta.config.spatial_transformer,
                input: meta.config.input,
                iterations: meta.config.effective_iterations(),
                step: st["step"].as_u64(),
                batch: s["batch"].as_u64(),
                data: s["data"].as_str().map(str::to_string),
                init: s["init"].as_str().map(str::to_string),
            }
        }
        None => RefInfo {
            feedback: meta.config.feedback,
            stn: meta.config.spatial_transformer,
            input: meta.config.input,
            iterations: meta.config.effective_iterations(),
            step: c
                .rsplit_once("(step ")
                .and_then(|(_, s)| s.trim_end_matches(')').trim().parse().ok()),
            // `tools train`'s default batch is 8.
            batch: Some(flag(c, "--batch").and_then(|b| b.parse().ok()).unwrap_or(8)),
            data: flag(c, "--data"),
            init: flag(c, "--init"),
        },
    };
    Ok((info, meta.command.clone()))
}

fn relative(path: &Path, base: &Path) -> String {
    path.strip_prefix(base)
        .unwrap_or(path)
        .display()
        .to_string()
}

/// Days since 1970-01-01 to a civil date (Howard Hinnant's algorithm).
fn civil(days: i64) -> (i64, u32, u32) {
    let z = days + 719_468;
    let era = z.div_euclid(146_097);
    let doe = z.rem_euclid(146_097);
    let yoe = (doe - doe / 1460 + doe / 36_524 - doe / 146_096) / 365;
    let doy = doe - (365 * yoe + yoe / 4 - yoe / 100);
    let mp = (5 * doy + 2) / 153;
    let d = (doy - (153 * mp + 2) / 5 + 1) as u32;
    let m = if mp < 10 { mp + 3 } else { mp - 9 } as u32;
    (yoe + era * 400 + i64::from(m <= 2), m, d)
}

fn utc_now() -> String {
    let secs = SystemTime::now()
        .duration_since(UNIX_EPOCH)
        .map_or(0, |d| d.as_secs()) as i64;
    let (y, m, d) = civil(secs.div_euclid(86_400));
    let t = secs.rem_euclid(86_400);
    format!(
        "{y:04}-{m:02}-{d:02} {:02}:{:02}",
        t / 3600,
        (t % 3600) / 60
    )
}

fn load_average() -> String {
    std::fs::read_to_string("/proc/loadavg")
        .ok()
        .and_then(|s| s.split_whitespace().next().map(str::to_string))
        .unwrap_or_else(|| "unknown".into())
}

fn cpu_name() -> String {
    std::fs::read_to_string("/proc/cpuinfo")
        .ok()
        .and_then(|s| {
            s.lines()
                .find(|l| l.starts_with("model name"))
                .and_then(|l| l.split_once(':'))
                .map(|(_, v)| v.trim().to_string())
        })
        .unwrap_or_else(|| std::env::consts::ARCH.to_string())
}

fn series_max(series: &[(usize, Series)]) -> f64 {
    series
        .iter()
        .flat_map(|(_, s)| s.points.iter().map(|p| p.1))
        .fold(1.0, f64::max)
}

fn pckh_points(r: &EvalReport) -> Vec<(f64, f64)> {
    r.pckh.iter().map(|&(f, v)| (f64::from(f), v)).collect()
}

/// Draws one chart; each series keeps its method's manifest index as its colour.
fn chart(
    path: &Path,
    title: &str,
    labels: (&str, &str),
    x_range: (f64, f64),
    y_range: (f64, f64),
    series: &[(usize, Series)],
) -> Result<()> {
    let refs: Vec<(usize, &Series)> = series.iter().map(|(i, s)| (*i, s)).collect();
    line_chart_indexed(path, title, labels.0, labels.1, x_range, y_range, &refs)
}

const PCKH_LABELS: (&str, &str) = ("fraction of the head segment", "joints within (%)");

fn draw_figures(methods: &[MethodOut], dir: &Path, md_dir: &Path) -> Result<Figures> {
    std::fs::create_dir_all(dir).with_context(|| format!("creating {}", dir.display()))?;
    let mut figs = Figures::default();
    for view in ViewKey::ALL {
        let series: Vec<(usize, Series)> = methods
            .iter()
            .enumerate()
            .filter_map(|(i, m)| {
                m.views[view.index()].as_ref().map(|o| {
                    (
                        i,
                        Series {
                            label: &m.spec.label,
                            points: pckh_points(&o.own),
                        },
                    )
                })
            })
            .collect();
        if !series.is_empty() {
            let p = dir.join(format!("pckh-{}.png", view.key()));
            chart(
                &p,
                &format!("PCKh, {} view (synthetic benchmark)", view.key()),
                PCKH_LABELS,
                (0.0, 1.0),
                (0.0, 100.0),
                &series,
            )?;
            figs.pckh[view.index()] = Some(relative(&p, md_dir));
        }
        let series: Vec<(usize, Series)> = methods
            .iter()
            .enumerate()
            .filter(|(_, m)| m.spec.kind == Kind::Ref)
            .filter_map(|(i, m)| {
                m.views[view.index()].as_ref().map(|o| {
                    (
                        i,
                        Series {
                            label: &m.spec.label,
                            points: o
                                .own
                                .error_per_iteration
                                .iter()
                                .enumerate()
                                .map(|(t, e)| (t as f64, e * 100.0))
                                .collect(),
                        },
                    )
                })
            })
            .collect();
        if !series.is_empty() {
            let p = dir.join(format!("error-vs-iteration-{}.png", view.key()));
            let t_max = series
                .iter()
                .map(|(_, s)| s.points.len())
                .max()
                .unwrap_or(2)
                .max(2)
                - 1;
            chart(
                &p,
                &format!("Mean joint error against iteration, {} view", view.key()),
                ("iteration (0 = placed mean pose)", "mean error (cm)"),
                (0.0, t_max as f64),
                (0.0, series_max(&series) * 1.1),
                &series,
            )?;
            figs.error_vs_iteration[view.index()] = Some(relative(&p, md_dir));
        }
    }
    let series: Vec<(usize, Series)> = methods
        .iter()
        .enumerate()
        .filter(|(_, m)| m.spec.transfer)
        .filter_map(|(i, m)| {
            let t = m.views[ViewKey::Front.index()]
                .as_ref()?
                .transfer
                .as_ref()?;
            Some((
                i,
                Series {
                    label: &m.spec.label,
                    points: pckh_points(t),
                },
            ))
        })
        .collect();
    if !series.is_empty() {
        let p = dir.join("pckh-transfer.png");
        chart(
            &p,
            "PCKh, trained on front, tested on top",
            PCKH_LABELS,
            (0.0, 1.0),
            (0.0, 100.0),
            &series,
        )?;
        figs.pckh_transfer = Some(relative(&p, md_dir));
    }
    Ok(figs)
}

/// Runs `tools report`; returns the document's text (also written to `--out`).
///
/// # Errors
/// A bad manifest (naming the key), missing weights without a recipe, training, evaluation or
/// output failures (naming the file).
pub fn report(args: &ReportArgs) -> Result<String> {
    let t_start = Instant::now();
    let started = utc_now();
    let manifest = Manifest::load(&args.manifest)?;
    let data = args
        .data
        .clone()
        .or_else(|| manifest.data.clone())
        .context("no test-set directory: pass --data or set [benchmark] data in the manifest")?;
    if args.speed_frames < 2 {
        bail!("--speed-frames must be at least 2 (one warm-up frame is not timed)");
    }
    let notes = match &manifest.notes {
        Some(p) => Some((
            p.display().to_string(),
            std::fs::read_to_string(p)
                .with_context(|| format!("[report] notes: reading {}", p.display()))?,
        )),
        None => None,
    };
    // Resolve every view first, so a bad recipe fails before any training.
    let mut plans: Vec<[Option<Plan>; 2]> = Vec::new();
    for m in &manifest.methods {
        let mut p: [Option<Plan>; 2] = [None, None];
        for v in ViewKey::ALL {
            if let Some(spec) = &m.views[v.index()] {
                p[v.index()] = Some(plan(m, v, spec, &args.work)?);
            }
        }
        plans.push(p);
    }
    // Train what is missing.
    let mut train_seconds = 0.0;
    let mut models: Vec<[Option<(PathBuf, Training)>; 2]> = Vec::new();
    for (m, p) in manifest.methods.iter().zip(plans) {
        let mut out: [Option<(PathBuf, Training)>; 2] = [None, None];
        for (v, plan) in ViewKey::ALL.into_iter().zip(p) {
            let Some(plan) = plan else { continue };
            let spec = m.views[v.index()]
                .as_ref()
                .context("a planned view has a spec")?;
            let recipe = spec.train.clone().unwrap_or(Recipe { args: Vec::new() });
            let (path, training) = match plan {
                Plan::Given(path) => {
                    let command = match m.kind {
                        Kind::Ref => ref_info(&path).ok().map(|(_, c)| c),
                        _ => None,
                    };
                    (path, Training::Given { command })
                }
                Plan::TrainBaseline(a) => {
                    let (path, t, wall) = train_baseline(&a, &recipe, spec)?;
                    train_seconds += wall;
                    (path, t)
                }
                Plan::TrainRef(a) => {
                    let (path, t, wall) = train_ref(*a, &recipe, spec)?;
                    train_seconds += wall;
                    (path, t)
                }
            };
            out[v.index()] = Some((path, training));
        }
        models.push(out);
    }
    // Evaluate, time and describe.
    let eval_dir = args.work.join("eval");
    let pool = rayon::ThreadPoolBuilder::new()
        .num_threads(1)
        .build()
        .context("building the one-thread timing pool")?;
    let load_before = load_average();
    let mut methods = Vec::new();
    // (reused, all) evaluations.
    let mut evals = (0usize, 0usize);
    for (m, ms) in manifest.methods.iter().zip(models) {
        let mut views: [Option<ModelOut>; 2] = [None, None];
        for (v, entry) in ViewKey::ALL.into_iter().zip(ms) {
            let Some((path, training)) = entry else {
                continue;
            };
            let job = |test: ViewKey| EvalJob {
                kind: m.kind,
                model: &path,
                data: &data,
                test,
                out: eval_dir.join(format!(
                    "{}-{}-on-{}",
                    m.id,
                    v.tools_name(),
                    test.tools_name()
                )),
                limit: args.limit,
                fresh: args.fresh,
            };
            let (own, reused) = evaluate(&job(v))?;
            evals.0 += usize::from(reused);
            evals.1 += 1;
            let transfer = if m.transfer && v == ViewKey::Front {
                let (t, reused) = evaluate(&job(ViewKey::Top))?;
                evals.0 += usize::from(reused);
                evals.1 += 1;
                Some(t)
            } else {
                None
            };
            let speed = pool.install(|| match method_of(m.kind) {
                Some(method) => time_baseline(method, &path, &data, v, args.speed_frames),
                None => ref_inputs(&data, v, args.speed_frames).and_then(|i| time_ref(&path, &i)),
            })?;
            let ref_info = match m.kind {
                Kind::Ref => Some(ref_info(&path)?.0),
                _ => None,
            };
            views[v.index()] = Some(ModelOut {
                model: path.display().to_string(),
                training,
                note: m.views[v.index()].as_ref().and_then(|s| s.note.clone()),
                own,
                transfer,
                speed: Some(speed),
                ref_info,
            });
        }
        methods.push(MethodOut {
            spec: m.clone(),
            views,
        });
    }
    let load_after = load_average();
    let md_dir = args.out.parent().map(Path::to_path_buf).unwrap_or_default();
    let figures = draw_figures(&methods, &args.figures, &md_dir)?;
    let cores = std::thread::available_parallelism().map_or(0, |n| n.get());
    let machine = format!(
        "{} ({cores} cores{}; load average {load_before} when the evaluations began, \
         {load_after} when they ended)",
        cpu_name(),
        manifest
            .machine
            .as_ref()
            .map(|m| format!(", {m}"))
            .unwrap_or_default(),
    );
    let out = ReportOut {
        benchmark: manifest.benchmark.clone(),
        benchmark_note: manifest.benchmark_note.clone(),
        data: data.display().to_string(),
        limit: args.limit,
        methods,
        figures,
        command: invocation(std::env::args()),
        started,
        seconds: t_start.elapsed().as_secs_f64(),
        train_seconds,
        evals_reused: evals,
        machine,
        threads: (
            pool.current_num_threads(),
            candle_core::utils::get_num_threads(),
        ),
        notes,
    };
    let text = render::document(&out);
    if let Some(dir) = args.out.parent().filter(|d| !d.as_os_str().is_empty()) {
        std::fs::create_dir_all(dir).with_context(|| format!("creating {}", dir.display()))?;
    }
    std::fs::write(&args.out, &text).with_context(|| format!("writing {}", args.out.display()))?;
    Ok(text)
}

#[cfg(test)]
mod recipe_tests {
    use super::{invocation, same_args};

    #[test]
    fn the_command_names_the_program_not_its_build_directory() {
        let args = ["/work/target/release/tools", "report", "--work", "/tmp/w"];
        assert_eq!(
            invocation(args.iter().map(|s| s.to_string())),
            "tools report --work /tmp/w"
        );
    }

    #[test]
    fn a_path_matches_its_other_spellings_and_nothing_else() {
        let dir = tempfile::tempdir().unwrap();
        let data = dir.path().join("data");
        std::fs::create_dir(&data).unwrap();
        std::fs::create_dir(dir.path().join("other")).unwrap();
        let link = dir.path().join("link");
        std::os::unix::fs::symlink(&data, &link).unwrap();
        let s = |v: &[&str]| v.iter().map(|x| x.to_string()).collect::<Vec<_>>();
        let abs = data.to_str().unwrap();
        let dotted = format!("{}/../data", data.to_str().unwrap());
        let via_link = link.to_str().unwrap();
        let other = dir.path().join("other");
        assert!(same_args(&s(&["--data", abs]), &s(&["--data", &dotted])));
        assert!(same_args(&s(&["--data", abs]), &s(&["--data", via_link])));
        assert!(!same_args(
            &s(&["--data", abs]),
            &s(&["--data", other.to_str().unwrap()])
        ));
        // Values that are not paths must be equal; a missing path matches only itself.
        assert!(!same_args(
            &s(&["--frames", "500"]),
            &s(&["--frames", "501"])
        ));
        assert!(same_args(
            &s(&["--data", "/no/such"]),
            &s(&["--data", "/no/such"])
        ));
        assert!(!same_args(
            &s(&["--data", "/no/such"]),
            &s(&["--data", "/no/such2"])
        ));
        assert!(!same_args(
            &s(&["--seed", "1"]),
            &s(&["--seed", "1", "--x"])
        ));
    }
}
