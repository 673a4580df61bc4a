//! `tools report`: the paper's comparison tables on the synthetic benchmark, in one command.
//!
//! It reads a manifest (`docs/report.toml`, [`manifest`]) that gives per method (RTW, RF,
//! direct, IEF, REF, ...) and view (front, top) either weights or a training recipe; trains what
//! is missing into a resumable work directory; scores every model with the ITOP protocol of
//! `tools eval` / `tools baseline eval` (the same functions); times each model's inference at one
//! thread; and writes `docs/results.md` with Table 1 per view, the transfer table, the feedback
//! ablation, error against iteration, training and inference times, the PCKh and iteration PNGs,
//! and the hand-written notes the manifest names, included verbatim.
//!
//! - [`manifest`]: the manifest's format and checks.
//! - [`paper`]: the paper's published figures (real ITOP), with the tables they come from.
//! - [`run`]: training, evaluation, timing, figures (the work directory's layout is there).
//! - [`render`]: the Markdown.
//!
//! Nothing measured is written by hand: every figure of the tables comes from the run; the
//! paper's from [`paper`].

pub mod manifest;
pub mod paper;
pub mod render;
pub mod run;

#[cfg(test)]
mod tests;

use std::path::PathBuf;

/// `tools report`.
#[derive(Debug, Clone, clap::Args)]
pub struct ReportArgs {
    /// The manifest: methods, and per view weights or a training recipe.
    #[arg(long, default_value = "docs/report.toml")]
    pub manifest: PathBuf,
    /// Directory of the benchmark test sets `ITOP_{side,top}_test_*.h5` [default: the
    /// manifest's `[benchmark] data`].
    #[arg(long)]
    pub data: Option<PathBuf>,
    /// Work directory: models trained here and per-model evaluations; finished ones are reused.
    #[arg(long, default_value = "report-work")]
    pub work: PathBuf,
    /// The Markdown file to write.
    #[arg(long, default_value = "docs/results.md")]
    pub out: PathBuf,
    /// Directory of the PNG figures (linked from --out relative to its directory).
    #[arg(long, default_value = "docs/report")]
    pub figures: PathBuf,
    /// Score only the first N valid frames of each test set (quick runs; the report says so).
    #[arg(long)]
    pub limit: Option<usize>,
    /// Frames timed per model for the speed figures (the first is a warm-up, not counted).
    #[arg(long, default_value_t = 21)]
    pub speed_frames: usize,
    /// Re-evaluate every model even where the work directory holds a matching evaluation.
    #[arg(long)]
    pub fresh: bool,
}
