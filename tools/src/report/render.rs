//! The report's Markdown: the measured results of a run ([`ReportOut`]) as the paper's tables,
//! each measured figure next to the paper's on real ITOP (a different data set).
//!
//! Everything here is formatting: the figures come from the run (`super::run`), the paper's from
//! `super::paper`. Cells of a method without a model for a view read "not trained".

use std::fmt::Write as _;

use edge::model::config::{Feedback, InputKind};

use super::manifest::{Kind, MethodSpec, PaperMethod, ViewKey};
use super::paper;
use crate::eval::metric::PartScores;
use crate::eval::run::EvalReport;

/// How a model came to be.
#[derive(Debug, Clone, PartialEq)]
pub enum Training {
    /// Weights the manifest gave; `command` is their recorded training command, if any.
    Given {
        /// The command recorded with the weights.
        command: Option<String>,
    },
    /// Trained from the manifest's recipe by this run of the command.
    TrainedNow {
        /// Wall time, seconds.
        seconds: f64,
        /// What was trained (frames, steps, nodes).
        detail: String,
    },
    /// A finished model of the same recipe found in the work directory.
    Reused {
        /// Its recorded training wall time, seconds (all sessions), if recorded.
        seconds: Option<f64>,
        /// What was trained.
        detail: String,
        /// Who trained it, as recorded.
        by: String,
    },
}

/// What the REF family's model description says about it.
#[derive(Debug, Clone, PartialEq)]
pub struct RefInfo {
    /// Feedback mechanism.
    pub feedback: Feedback,
    /// Whether the spatial transformer is on.
    pub stn: bool,
    /// What the network sees: glimpses or the heatmap (indicator-mask) ablation.
    pub input: InputKind,
    /// Iterations run at inference.
    pub iterations: usize,
    /// Optimiser steps done, if known.
    pub step: Option<u64>,
    /// Samples per step, if known.
    pub batch: Option<u64>,
    /// Training data, if recorded (`--data`; none = the streaming synthetic world).
    pub data: Option<String>,
    /// Warm start (`--init`), if any.
    pub init: Option<String>,
}

/// Inference time of a model.
#[derive(Debug, Clone, PartialEq)]
pub struct Speed {
    /// Mean milliseconds per frame (batch 1, inference only).
    pub ms_per_frame: f64,
    /// Frames timed.
    pub frames: usize,
}

/// One method's model for one view and its measurements.
#[derive(Debug, Clone)]
pub struct ModelOut {
    /// The model file or prefix.
    pub model: String,
    /// Provenance.
    pub training: Training,
    /// The manifest's note.
    pub note: Option<String>,
    /// Evaluation on the test set of its own view.
    pub own: EvalReport,
    /// A front model's evaluation on the top test set.
    pub transfer: Option<EvalReport>,
    /// Inference time.
    pub speed: Option<Speed>,
    /// REF family only.
    pub ref_info: Option<RefInfo>,
}

/// One method with its models per view ([`ViewKey::ALL`] order).
#[derive(Debug, Clone)]
pub struct MethodOut {
    /// The manifest's entry.
    pub spec: MethodSpec,
    /// Per view; `None` = not trained.
    pub views: [Option<ModelOut>; 2],
}

/// Figure files, relative to the Markdown file.
#[derive(Debug, Clone, Default)]
pub struct Figures {
    /// PCKh per view ([`ViewKey::ALL`] order).
    pub pckh: [Option<String>; 2],
    /// PCKh of the transfer experiment.
    pub pckh_transfer: Option<String>,
    /// Error against iteration per view.
    pub error_vs_iteration: [Option<String>; 2],
}

/// Everything the document shows.
#[derive(Debug, Clone)]
pub struct ReportOut {
    /// Benchmark name.
    pub benchmark: String,
    /// A sentence about it.
    pub benchmark_note: Option<String>,
    /// Test-set directory.
    pub data: String,
    /// `--limit`.
    pub limit: Option<usize>,
    /// Methods in manifest order.
    pub methods: Vec<MethodOut>,
    /// Figures.
    pub figures: Figures,
    /// The command line.
    pub command: String,
    /// When it started (UTC).
    pub started: String,
    /// Wall time of the whole command, seconds.
    pub seconds: f64,
    /// Wall time spent training, seconds.
    pub train_seconds: f64,
    /// Evaluations reused from the work directory, and all evaluations.
    pub evals_reused: (usize, usize),
    /// The machine, as measured (CPU, cores, load) plus the manifest's description.
    pub machine: String,
    /// Threads of the timing: rayon's and candle's.
    pub threads: (usize, usize),
    /// Hand-written notes: source path and text.
    pub notes: Option<(String, String)>,
}

const NOT_TRAINED: &str = "not trained";
const DASH: &str = "–";

fn f1(x: f64) -> String {
    if x.is_finite() {
        format!("{x:.1}")
    } else {
        DASH.into()
    }
}

fn rows_of(r: &EvalReport) -> [f64; 12] {
    r.rows.clone().try_into().unwrap_or([f64::NAN; 12])
}

fn mean_error_cm(r: &EvalReport) -> f64 {
    r.error_per_iteration.last().copied().unwrap_or(f64::NAN) * 100.0
}

fn row_name(i: usize) -> String {
    let n = PartScores::names()[i];
    if i >= 9 {
        format!("**{n}**")
    } else {
        n.to_string()
    }
}

fn paper_header(p: PaperMethod) -> String {
    format!("{}, paper (real ITOP)", paper::name(p))
}

/// A Markdown table; the first `text` columns are left-aligned, the others (figures) right.
fn table(header: &[String], text: usize, rows: &[Vec<String>]) -> String {
    let mut s = String::new();
    let _ = writeln!(s, "| {} |", header.join(" | "));
    let _ = writeln!(
        s,
        "|{}",
        (0..header.len())
            .map(|i| if i < text { "---|" } else { "---:|" })
            .collect::<String>()
    );
    for r in rows {
        let _ = writeln!(s, "| {} |", r.join(" | "));
    }
    s
}

/// Table 1 for one view: the part rows, mean error, speed and frames; per Table 1 method its
/// measured column and, where it names one, the paper's.
pub fn table1(methods: &[MethodOut], view: ViewKey) -> String {
    let cols: Vec<&MethodOut> = methods.iter().filter(|m| m.spec.table1).collect();
    let mut header = vec!["Body Part".to_string()];
    for m in &cols {
        header.push(m.spec.label.clone());
        if let Some(p) = m.spec.paper {
            header.push(paper_header(p));
        }
    }
    let mut rows: Vec<Vec<String>> = Vec::new();
    let cell = |m: &MethodOut, f: &dyn Fn(&ModelOut) -> String| -> String {
        m.views[view.index()]
            .as_ref()
            .map_or(NOT_TRAINED.to_string(), f)
    };
    for i in 0..12 {
        let mut r = vec![row_name(i)];
        for m in &cols {
            r.push(cell(m, &|o| f1(rows_of(&o.own)[i])));
            if let Some(p) = m.spec.paper {
                r.push(f1(paper::table1(p, view)[i]));
            }
        }
        rows.push(r);
    }
    let mut err = vec!["mean joint error (cm)".to_string()];
    let mut speed = vec!["ms per frame, 1 thread".to_string()];
    let mut frames = vec!["frames scored".to_string()];
    for m in &cols {
        err.push(cell(m, &|o| f1(mean_error_cm(&o.own))));
        speed.push(cell(m, &|o| {
            o.speed.as_ref().map_or(DASH.into(), |s| f1(s.ms_per_frame))
        }));
        frames.push(cell(m, &|o| o.own.frames.to_string()));
        if let Some(p) = m.spec.paper {
            err.push(DASH.into());
            speed.push(paper::ms_per_frame(p).map_or(DASH.into(), f1));
            frames.push(DASH.into());
        }
    }
    rows.extend([err, speed, frames]);
    table(&header, 1, &rows)
}

/// The transfer table: front-trained models scored on the top test set.
pub fn transfer_table(methods: &[MethodOut]) -> String {
    let cols: Vec<&MethodOut> = methods.iter().filter(|m| m.spec.transfer).collect();
    let mut header = vec!["Body Part".to_string()];
    for m in &cols {
        header.push(format!("{} (front → top)", m.spec.label));
        if let Some(p) = m.spec.paper {
            header.push(paper_header(p));
        }
    }
    fn transfer(m: &MethodOut) -> Option<&EvalReport> {
        m.views[ViewKey::Front.index()]
            .as_ref()
            .and_then(|o| o.transfer.as_ref())
    }
    let mut rows: Vec<Vec<String>> = Vec::new();
    for i in 0..12 {
        let mut r = vec![row_name(i)];
        for m in &cols {
            r.push(transfer(m).map_or(NOT_TRAINED.into(), |t| f1(rows_of(t)[i])));
            if let Some(p) = m.spec.paper {
                let k = paper::TRANSFER_ROWS.iter().position(|&x| x == i);
                r.push(k.map_or(DASH.into(), |k| f1(paper::transfer(p)[k])));
            }
        }
        rows.push(r);
    }
    let mut err = vec!["mean joint error (cm)".to_string()];
    let mut frames = vec!["frames scored".to_string()];
    for m in &cols {
        err.push(transfer(m).map_or(NOT_TRAINED.into(), |t| f1(mean_error_cm(t))));
        frames.push(transfer(m).map_or(NOT_TRAINED.into(), |t| t.frames.to_string()));
        if m.spec.paper.is_some() {
            err.push(DASH.into());
            frames.push(DASH.into());
        }
    }
    rows.extend([err, frames]);
    table(&header, 1, &rows)
}

fn input_name(i: InputKind) -> &'static str {
    match i {
        InputKind::Glimpse => "glimpse",
        InputKind::Heatmap => "heatmap",
    }
}

fn feedback_name(f: Feedback) -> &'static str {
    match f {
        Feedback::Direct => "direct",
        Feedback::Iterative => "iterative (IEF)",
        Feedback::Recurrent => "recurrent (REF)",
    }
}

/// Samples seen in training (steps x batch), if known.
fn samples_seen(i: &RefInfo) -> Option<u64> {
    Some(i.step? * i.batch?)
}

fn budget(i: &RefInfo) -> String {
    let mut s = match (i.step, i.batch) {
        (Some(st), Some(b)) => format!("{st} steps x batch {b} = {} samples", st * b),
        (Some(st), None) => format!("{st} steps"),
        _ => "steps not recorded".into(),
    };
    s.push_str(&format!(
        "; data {}",
        i.data.as_deref().unwrap_or("streaming synthetic world")
    ));
    if let Some(init) = &i.init {
        s.push_str(&format!("; init {init}"));
    }
    s
}

/// The feedback ablation: one row per ablation method and view, the feedback read from the
/// model's description, its training budget, the paper's Table 3 figures for that feedback.
pub fn ablation_table(methods: &[MethodOut]) -> String {
    let header: Vec<String> = [
        "view",
        "model",
        "feedback",
        "input",
        "spatial transformer",
        "training",
        "Head",
        "Hands",
        "Upper Body",
        "Full Body",
        "mean error (cm)",
        "paper (real ITOP): Head",
        "Hands",
        "Upper Body",
        "Full Body",
    ]
    .map(String::from)
    .to_vec();
    let mut rows = Vec::new();
    let mut budgets: Vec<(Option<u64>, bool)> = Vec::new();
    for view in ViewKey::ALL {
        // A view the manifest leaves out of an ablation row is no row: the matched runs exist
        // for one view only.
        for m in methods
            .iter()
            .filter(|m| m.spec.ablation && m.spec.views[view.index()].is_some())
        {
            let mut r = vec![view.key().to_string(), m.spec.label.clone()];
            match &m.views[view.index()] {
                Some(o) => {
                    let info = o.ref_info.as_ref();
                    r.push(info.map_or(DASH.into(), |i| feedback_name(i.feedback).into()));
                    r.push(info.map_or(DASH.into(), |i| input_name(i.input).into()));
                    // The heatmap input has no glimpses, so no spatial transformer.
                    r.push(info.map_or(DASH.into(), |i| match (i.input, i.stn) {
                        (InputKind::Heatmap, _) => DASH.into(),
                        (_, true) => "yes".into(),
                        (_, false) => "no".into(),
                    }));
                    r.push(info.map_or(DASH.into(), budget));
                    let rows_m = rows_of(&o.own);
                    for k in paper::FEEDBACK_ROWS {
                        r.push(f1(rows_m[k]));
                    }
                    r.push(f1(mean_error_cm(&o.own)));
                    match info {
                        // The paper compares glimpses with heatmaps only in a figure (error
                        // against iteration), so heatmap rows have no figures.
                        Some(i) if i.input == InputKind::Heatmap => {
                            r.extend((0..4).map(|_| DASH.to_string()));
                            budgets.push((samples_seen(i), false));
                        }
                        Some(i) => {
                            for v in paper::feedback(i.feedback, view) {
                                r.push(f1(v));
                            }
                            budgets.push((samples_seen(i), i.stn));
                        }
                        None => r.extend((0..4).map(|_| DASH.to_string())),
                    }
                }
                None => {
                    r.extend((0..4).map(|_| DASH.to_string()));
                    r.extend((0..5).map(|_| NOT_TRAINED.to_string()));
                    r.extend((0..4).map(|_| DASH.to_string()));
                }
            }
            rows.push(r);
        }
    }
    let mut s = table(&header, 6, &rows);
    let matched = budgets.windows(2).all(|w| w[0] == w[1]) && budgets.iter().all(|b| b.0.is_some());
    s.push('\n');
    if matched && !budgets.is_empty() {
        s.push_str("All rows had the same training budget and spatial-transformer setting.\n");
    } else {
        s.push_str(
            "**Not a matched comparison:** the rows differ in training budget (samples seen), \
             data, warm start or spatial transformer, as the training column says. The paper \
             trained all three alike.\n",
        );
    }
    s
}

/// Mean joint error and Full Body mAP after each iteration, REF-family models of one view.
pub fn iteration_table(methods: &[MethodOut], view: ViewKey) -> Option<String> {
    let models: Vec<(&MethodOut, &ModelOut)> = methods
        .iter()
        .filter(|m| m.spec.kind == Kind::Ref)
        .filter_map(|m| m.views[view.index()].as_ref().map(|o| (m, o)))
        .collect();
    let n = models
        .iter()
        .map(|(_, o)| o.own.error_per_iteration.len())
        .max()?;
    let mut header = vec!["model".to_string(), "figure".to_string()];
    header.extend((0..n).map(|t| {
        if t == 0 {
            "0 (mean pose)".to_string()
        } else {
            t.to_string()
        }
    }));
    let mut rows = Vec::new();
    for (m, o) in models {
        let pad = |v: Vec<String>| {
            let mut v = v;
            v.resize(n, String::new());
            v
        };
        let mut r = vec![m.spec.label.clone(), "mean error (cm)".into()];
        r.extend(pad(o
            .own
            .error_per_iteration
            .iter()
            .map(|e| f1(e * 100.0))
            .collect()));
        rows.push(r);
        let mut r = vec![m.spec.label.clone(), "Full Body mAP".into()];
        r.extend(pad(o
            .own
            .map_per_iteration
            .iter()
            .map(|&x| f1(x))
            .collect()));
        rows.push(r);
    }
    Some(table(&header, 2, &rows))
}

fn fmt_seconds(s: f64) -> String {
    format!("{s:.1} s")
}

/// Training time of every model, and how it came to be.
pub fn training_table(methods: &[MethodOut]) -> String {
    let header: Vec<String> = [
        "method",
        "view",
        "model",
        "how",
        "training wall time",
        "details",
    ]
    .map(String::from)
    .to_vec();
    let mut rows = Vec::new();
    for m in methods {
        for view in ViewKey::ALL {
            let Some(o) = &m.views[view.index()] else {
                rows.push(vec![
                    m.spec.label.clone(),
                    view.key().into(),
                    DASH.into(),
                    NOT_TRAINED.into(),
                    DASH.into(),
                    DASH.into(),
                ]);
                continue;
            };
            let (how, time, detail) = match &o.training {
                Training::Given { command } => (
                    "given (trained elsewhere)".to_string(),
                    DASH.to_string(),
                    command
                        .as_deref()
                        .map_or(DASH.to_string(), |c| format!("`{c}`")),
                ),
                Training::TrainedNow { seconds, detail } => (
                    "trained by this command".into(),
                    fmt_seconds(*seconds),
                    detail.clone(),
                ),
                Training::Reused {
                    seconds,
                    detail,
                    by,
                } => (
                    format!("reused from the work directory ({by})"),
                    seconds.map_or("not recorded".into(), fmt_seconds),
                    detail.clone(),
                ),
            };
            let detail = match &o.note {
                Some(n) => format!("{n}. {detail}"),
                None => detail,
            };
            rows.push(vec![
                m.spec.label.clone(),
                view.key().into(),
                format!("`{}`", o.model),
                how,
                time,
                detail,
            ]);
        }
    }
    table(&header, 6, &rows)
}

/// Inference time per frame of every model, next to the paper's.
pub fn speed_table(methods: &[MethodOut]) -> String {
    let header: Vec<String> = [
        "method",
        "front: ms/frame",
        "top: ms/frame",
        "frames timed (front, top)",
        "paper (their hardware), ms/frame",
    ]
    .map(String::from)
    .to_vec();
    let mut rows = Vec::new();
    for m in methods {
        let mut r = vec![m.spec.label.clone()];
        let mut counts = Vec::new();
        for view in ViewKey::ALL {
            match &m.views[view.index()] {
                None => {
                    r.push(NOT_TRAINED.into());
                    counts.push(DASH.to_string());
                }
                Some(o) => {
                    r.push(o.speed.as_ref().map_or(DASH.into(), |s| f1(s.ms_per_frame)));
                    counts.push(
                        o.speed
                            .as_ref()
                            .map_or(DASH.into(), |s| s.frames.to_string()),
                    );
                }
            }
        }
        r.push(counts.join(", "));
        r.push(
            m.spec
                .paper
                .and_then(paper::ms_per_frame)
                .map_or(DASH.into(), f1),
        );
        rows.push(r);
    }
    table(&header, 1, &rows)
}

fn figure(s: &mut String, alt: &str, path: &Option<String>) {
    if let Some(p) = path {
        let _ = writeln!(s, "\n![{alt}]({p})");
    }
}

/// The whole document.
pub fn document(r: &ReportOut) -> String {
    let mut s = String::new();
    let _ = writeln!(s, "# Results\n");
    let _ = writeln!(
        s,
        "<!-- Generated by `tools report` (tools/src/report/); edit docs/report.toml or the \
         hand-written notes, not this file. -->\n"
    );
    let frames = match r.limit {
        Some(n) => format!("the first {n} valid frames of each test set (`--limit {n}`)"),
        None => "all valid frames of each test set".into(),
    };
    let _ = writeln!(
        s,
        "Generated by `{}` (started {} UTC, {} in all, {} of it training). Accuracy: the ITOP \
         protocol (`tools/src/eval/metric.rs`: all 15 joints of valid frames, a joint is correct \
         within 10 cm in 3D, left and right averaged into the part rows) on the **{}** test sets \
         in `{}`, {}.{}",
        r.command,
        r.started,
        fmt_seconds(r.seconds),
        fmt_seconds(r.train_seconds),
        r.benchmark,
        r.data,
        frames,
        r.benchmark_note
            .as_ref()
            .map(|n| format!(" {n}"))
            .unwrap_or_default()
    );
    if r.evals_reused.0 > 0 {
        let _ = writeln!(
            s,
            "\n{} of the {} evaluations were reused from the work directory: an earlier run of \
             this command scored the same model file (size and modification time), test set, \
             limit and threshold. The speed figures are measured anew by every run.",
            r.evals_reused.0, r.evals_reused.1
        );
    }
    let _ = writeln!(
        s,
        "\n**The paper's columns are Haque et al.'s published figures on real ITOP, a different \
         data set** (and different training budgets): they are there for orientation, not as a \
         like-for-like comparison.\n"
    );
    let _ = writeln!(
        s,
        "Speed: mean milliseconds per frame of the inference alone (batch 1, after one warm-up \
         frame; loading and preprocessing excluded), {} rayon thread(s), {} candle thread(s), on \
         {}.\n",
        r.threads.0, r.threads.1, r.machine
    );
    for (view, title) in [
        (ViewKey::Front, "front view (`side`)"),
        (ViewKey::Top, "top view"),
    ] {
        let _ = writeln!(s, "## Table 1: {title}\n");
        s.push_str(&table1(&r.methods, view));
        figure(
            &mut s,
            &format!("PCKh, {}", view.key()),
            &r.figures.pckh[view.index()],
        );
        s.push('\n');
    }
    let _ = writeln!(
        s,
        "## Viewpoint transfer: trained on the front view, tested on the top view\n"
    );
    s.push_str(&transfer_table(&r.methods));
    figure(&mut s, "PCKh, front to top", &r.figures.pckh_transfer);
    let _ = writeln!(
        s,
        "\nThe paper's transfer table has the Head, Neck, Torso, Upper and Full Body rows only.\n"
    );
    let _ = writeln!(
        s,
        "## Feedback ablation: direct, iterative, recurrent (and glimpse or heatmap input)\n"
    );
    s.push_str(&ablation_table(&r.methods));
    let _ = writeln!(
        s,
        "\nThe feedback and spatial-transformer columns are read from each model's description \
         (`.json`), the training column from its recorded command and checkpoint.\n"
    );
    let _ = writeln!(s, "## Error against iteration\n");
    for view in ViewKey::ALL {
        if let Some(t) = iteration_table(&r.methods, view) {
            let _ = writeln!(s, "{} view:\n", view.key());
            s.push_str(&t);
            figure(
                &mut s,
                &format!("error against iteration, {}", view.key()),
                &r.figures.error_vs_iteration[view.index()],
            );
            s.push('\n');
        }
    }
    let _ = writeln!(s, "## Benchmarks: training and inference time\n");
    s.push_str(&training_table(&r.methods));
    s.push('\n');
    s.push_str(&speed_table(&r.methods));
    let _ = writeln!(
        s,
        "\nTraining times are wall time on the machine above while it ran other jobs; a reused \
         model's time is the one recorded when it was trained. The paper's runtimes (REF 1.7 s, \
         RTW 0.1 s per frame) are from its Section 5, on other hardware and code.\n"
    );
    if let Some((path, text)) = &r.notes {
        let _ = writeln!(
            s,
            "<!-- Hand-written notes, included verbatim from {path}: edit them there. -->\n"
        );
        s.push_str(text.trim_end());
        s.push('\n');
    }
    s
}
