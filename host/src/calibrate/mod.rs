//! `host calibrate`: every unit's camera-to-world pose from recordings of one person walking
//! through the overlapping views. No checkerboard: the person's joints are the targets.
//!
//! ```text
//! recordings -> per-unit joint tracks (host time)          [tracks]
//!   -> pairs of units: joints at common times (interpolated), visible and confident
//!   -> robust rigid fit per pair: RANSAC + least squares    [align]
//!   -> spanning tree from the reference unit over the pairs with most inliers
//!   -> every unit in the reference camera's frame
//!   -> floor plane from the feet, up from the body          [floor]
//!   -> world frame: floor z = 0, z up, reference unit's horizontal pose
//!   -> site file with the poses                             [site_file]
//! ```
//!
//! # Conventions
//! - The reference unit is `--reference` or the site file's first unit.
//! - The floor is `z = 0` and `z` points up; it lies `foot_height_m` below the mean of the
//!   foot joints seen during the walk (ITOP's foot joint is above the sole).
//! - Horizontally, if the site file gives the reference unit a pose, its `x`, `y` and heading
//!   (the direction of its image x axis projected onto the floor) are kept; its height and
//!   tilt come from the floor. Without one, the world origin is on the floor below the
//!   reference unit and world `+x` is its image x axis projected onto the floor.
//!
//! `docs/calibration.md` describes the method, its thresholds and the accuracy the tests
//! measure.

pub mod align;
pub mod floor;
pub mod site_file;
pub mod tracks;

use std::fmt::Write as _;
use std::path::{Path, PathBuf};

use nalgebra::{Isometry3, Point3, Vector3};
use protocol::{Joint, UnitId};

use align::{RobustConfig, RobustFit};
use floor::{Horizontal, Plane};
use site_file::SiteUnit;
use tracks::{Correspondences, JointFilter, PairConfig, Tracks};

/// Why calibration failed.
#[derive(Debug, thiserror::Error)]
#[non_exhaustive]
pub enum CalibrateError {
    /// No recording files were given.
    #[error("no recording files given")]
    NoRecordings,
    /// A recording could not be read.
    #[error(transparent)]
    Read(#[from] crate::record::read::ReadError),
    /// The recordings hold no host session (so no frames).
    #[error("the recordings hold no frames (no host session in them)")]
    NoSession,
    /// No site file given and none recorded.
    #[error("no site file: give one with --site (the recordings hold none)")]
    NoSite,
    /// The site file could not be read.
    #[error("cannot read site file {}: {source}", path.display())]
    SiteRead {
        /// The file.
        path: PathBuf,
        /// The operating system's reason.
        source: std::io::Error,
    },
    /// The site file is not usable.
    #[error("{}: {key}: {message}", path.display())]
    SiteFile {
        /// The file.
        path: PathBuf,
        /// The key concerned.
        key: String,
        /// What is wrong.
        message: String,
    },
    /// The reference unit is not in the site file.
    #[error("reference unit {0} is not in the site file")]
    UnknownReference(u16),
    /// A unit of the site file has no usable frames.
    #[error("unit {unit} ({name}): no usable frames in the recordings ({why})")]
    NotRecorded {
        /// The unit.
        unit: u16,
        /// Its name.
        name: String,
        /// What was looked for.
        why: String,
    },
    /// A unit shares too little with the others to be placed.
    #[error("unit {unit} ({name}) cannot be calibrated: too little overlap with the units already placed ({detail})")]
    TooLittleOverlap {
        /// The unit.
        unit: u16,
        /// Its name.
        name: String,
        /// Its best pair, and what is needed.
        detail: String,
    },
    /// The floor could not be found.
    #[error("cannot find the floor: {0}")]
    Floor(String),
    /// The calibrated site file does not load.
    #[error("the calibrated site file does not load: {message}")]
    Output {
        /// The site loader's error.
        message: String,
    },
}

/// Tuning of [`calibrate`]; the defaults are what `host calibrate` uses.
#[derive(Debug, Clone, PartialEq)]
pub struct CalibrateConfig {
    /// The unit whose camera fixes the horizontal frame (`None`: the site file's first).
    pub reference: Option<UnitId>,
    /// Which joints count.
    pub joints: JointFilter,
    /// Pairing in time.
    pub pairing: PairConfig,
    /// The robust rigid fit of each pair.
    pub robust: RobustConfig,
    /// A pair is used only with at least this many overlapping frames ...
    pub min_overlap_frames: usize,
    /// ... and this many inlier joint pairs.
    pub min_inliers: usize,
    /// Height of the foot joints above the floor, averaged over the walk, metres.
    pub foot_height_m: f64,
    /// Foot joints further than this from the floor plane are outliers of its fit, metres.
    pub floor_threshold_m: f64,
    /// The feet must spread at least this far across the floor in every direction
    /// (standard deviation along the narrower axis), metres: a walk along one line leaves
    /// the floor's tilt about that line unknown.
    pub min_floor_spread_m: f64,
}

impl Default for CalibrateConfig {
    fn default() -> Self {
        CalibrateConfig {
            reference: None,
            joints: JointFilter {
                min_confidence: 128,
                min_score: 0,
                min_joints: 4,
            },
            pairing: PairConfig {
                max_interp_gap_us: 100_000,
                pair_tolerance_us: 5_000,
                min_joints: 4,
            },
            robust: RobustConfig::default(),
            min_overlap_frames: 30,
            min_inliers: 200,
            foot_height_m: 0.08,
            floor_threshold_m: 0.15,
            min_floor_spread_m: 0.3,
        }
    }
}

/// The fit of one pair of units.
#[derive(Debug, Clone, PartialEq)]
pub struct PairReport {
    /// Unit A.
    pub a: UnitId,
    /// Unit B.
    pub b: UnitId,
    /// Frames of A paired with B.
    pub frames: usize,
    /// Joint pairs.
    pub points: usize,
    /// Inliers of the robust fit.
    pub inliers: usize,
    /// Their residual RMS under the pair's own fit, metres.
    pub rms_m: f64,
    /// The same inliers' RMS under the final poses, metres (larger when the poses of a chain
    /// do not agree with this pair).
    pub final_rms_m: f64,
    /// Standard errors of the pair's fit (rotation, degrees; B's position in A's frame,
    /// metres), one sigma, from the residuals and the spread of the joints.
    pub sigma: Option<(f64, f64)>,
    /// Whether the pair was good enough to use.
    pub usable: bool,
    /// Whether the spanning tree used it.
    pub in_tree: bool,
}

/// One unit's result.
#[derive(Debug, Clone, PartialEq)]
pub struct UnitReport {
    /// The unit.
    pub unit: UnitId,
    /// Its name.
    pub name: String,
    /// Camera to world, estimated.
    pub pose: Isometry3<f64>,
    /// Its usable frames in the recordings.
    pub frames: usize,
    /// The unit it was placed from (`None` for the reference).
    pub via: Option<UnitId>,
    /// Overlapping frames, inliers and RMS of the pair that placed it (the reference: all
    /// its usable pairs together).
    pub overlap_frames: usize,
    /// See `overlap_frames`.
    pub inliers: usize,
    /// See `overlap_frames`, metres.
    pub rms_m: f64,
    /// How far the pose moved from the site file's, (degrees, metres), if it gave one.
    pub change: Option<(f64, f64)>,
    /// Standard error of the pose relative to the reference camera (degrees, metres), one
    /// sigma, accumulated along the chain of pairs; the floor's share (tilt and height,
    /// common to all units) is not in it.
    pub sigma: Option<(f64, f64)>,
}

/// The floor found.
#[derive(Debug, Clone, PartialEq)]
pub struct FloorReport {
    /// Foot joints used.
    pub points: usize,
    /// Inliers of the plane.
    pub inliers: usize,
    /// Their RMS distance from it, metres.
    pub rms_m: f64,
    /// Spread of the feet across the floor along the narrower axis, metres.
    pub spread_m: f64,
    /// The reference camera's height above the floor, metres.
    pub reference_height_m: f64,
}

/// What [`calibrate`] produced.
#[derive(Debug, Clone, PartialEq)]
pub struct Calibration {
    /// The reference unit.
    pub reference: UnitId,
    /// Whether the horizontal frame came from the site file's pose of the reference.
    pub kept_reference_horizontal: bool,
    /// Every unit of the site file, in its order.
    pub units: Vec<UnitReport>,
    /// Every pair that overlapped at all.
    pub pairs: Vec<PairReport>,
    /// The floor.
    pub floor: FloorReport,
    /// Frames read, without a person, left out with several people, left out with too
    /// few confident joints.
    pub frames: [u64; 4],
    /// Remarks (files cut short, units recorded but not in the site file).
    pub notes: Vec<String>,
}

impl Calibration {
    /// The poses, for [`site_file::write_poses`].
    pub fn poses(&self) -> Vec<(UnitId, Isometry3<f64>)> {
        self.units.iter().map(|u| (u.unit, u.pose)).collect()
    }

    /// The human-readable report.
    pub fn report(&self) -> String {
        let mut s = String::new();
        let [n, empty, multi, few] = self.frames;
        let _ = writeln!(
            s,
            "calibration: {} units, reference unit {}; {n} frames read, {empty} without a person; left out: {multi} with several people, {few} with too few confident joints",
            self.units.len(),
            self.reference.0
        );
        let f = &self.floor;
        let _ = writeln!(
            s,
            "  floor: {} of {} foot joints within the plane (RMS {:.1} cm, spread {:.2} m); reference camera {:.3} m above it",
            f.inliers,
            f.points,
            f.rms_m * 100.0,
            f.spread_m,
            f.reference_height_m
        );
        let _ = writeln!(
            s,
            "  horizontal frame: {}",
            if self.kept_reference_horizontal {
                "the site file's x, y and heading of the reference unit"
            } else {
                "origin below the reference unit, x along its image x"
            }
        );
        let _ = writeln!(
            s,
            "  {:<6} {:<16} {:>7} {:>9} {:>8} {:>8} {:>7} {:>17}  {:<24} {:<26}",
            "unit",
            "name",
            "frames",
            "via",
            "overlap",
            "inliers",
            "rms cm",
            "1 sigma vs ref",
            "position m",
            "change vs site file"
        );
        for u in &self.units {
            let p = u.pose.translation.vector;
            let via = match u.via {
                Some(v) => format!("unit {}", v.0),
                None => "reference".into(),
            };
            let change = match u.change {
                Some((deg, m)) => format!("{:.2} deg, {:.3} m", deg, m),
                None => "-".into(),
            };
            let sigma = match u.sigma {
                Some((deg, m)) => format!("{deg:.2} deg {:.1} mm", m * 1e3),
                None => "-".into(),
            };
            let _ = writeln!(
                s,
                "  {:<6} {:<16} {:>7} {:>9} {:>8} {:>8} {:>7.2} {:>17}  [{:.3}, {:.3}, {:.3}]  {}",
                u.unit.0,
                u.name,
                u.frames,
                via,
                u.overlap_frames,
                u.inliers,
                u.rms_m * 100.0,
                sigma,
                p.x,
                p.y,
                p.z,
                change
            );
        }
        let _ = writeln!(s, "  pairs:");
        for p in &self.pairs {
            let _ = writeln!(
                s,
                "    {:>5} - {:<5} {:>6} frames {:>7} points {:>7} inliers  rms {:.2} cm (final poses {:.2} cm){}{}{}",
                p.a.0,
                p.b.0,
                p.frames,
                p.points,
                p.inliers,
                p.rms_m * 100.0,
                p.final_rms_m * 100.0,
                p.sigma.map_or(String::new(), |(d, m)| format!(
                    "  1 sigma {d:.2} deg {:.1} mm",
                    m * 1e3
                )),
                if p.in_tree { "  tree" } else { "" },
                if p.usable { "" } else { "  (too little overlap: not used)" },
            );
        }
        for n in &self.notes {
            let _ = writeln!(s, "  note: {n}");
        }
        s
    }
}

/// Reads the site file text: `site` if given, else the one recorded in the first session.
fn site_text(
    site: Option<&Path>,
    recorded: Option<&str>,
) -> Result<(String, PathBuf), CalibrateError> {
    match site {
        Some(p) => std::fs::read_to_string(p)
            .map(|t| (t, p.to_path_buf()))
            .map_err(|source| CalibrateError::SiteRead {
                path: p.to_path_buf(),
                source,
            }),
        None => recorded
            .map(|t| {
                (
                    t.to_string(),
                    PathBuf::from("(site file recorded in the recording)"),
                )
            })
            .ok_or(CalibrateError::NoSite),
    }
}

/// Everything `host calibrate` does before writing: reads `files`, the site file (`site`, or
/// the recorded one), and estimates the poses. Returns the calibration and the calibrated
/// site file text.
///
/// # Errors
/// [`CalibrateError`], naming the file, key or unit.
pub fn run(
    files: &[PathBuf],
    site: Option<&Path>,
    cfg: &CalibrateConfig,
) -> Result<(Calibration, String), CalibrateError> {
    if files.is_empty() {
        return Err(CalibrateError::NoRecordings);
    }
    let tracks = tracks::load(files, &cfg.joints)?;
    if tracks.sessions.is_empty() {
        return Err(CalibrateError::NoSession);
    }
    let (text, path) = site_text(site, tracks.site_toml.as_deref())?;
    let units = site_file::read_units(&text, &path)?;
    let cal = calibrate(&tracks, &units, cfg)?;
    let header = vec![
        format!(
            "Unit poses estimated by `host calibrate` (host {}) from {} recording file(s), reference unit {}.",
            env!("CARGO_PKG_VERSION"),
            files.len(),
            cal.reference.0
        ),
        "The report printed with it gives the overlap, inliers and residuals of each unit.".into(),
    ];
    let out = site_file::write_poses(&text, &path, &cal.poses(), &header)?;
    Ok((cal, out))
}

struct Edge {
    report: PairReport,
    /// Standard errors of the inverse (A's position in B's frame).
    sigma_inverse: Option<(f64, f64)>,
    /// B's camera frame to A's.
    b_to_a: Isometry3<f64>,
    corr: Correspondences,
    fit: Option<RobustFit>,
}

/// Estimates every unit's pose from the tracks.
///
/// # Errors
/// [`CalibrateError`] naming the unit that has no frames or too little overlap, or why the
/// floor was not found.
pub fn calibrate(
    tracks: &Tracks,
    units: &[SiteUnit],
    cfg: &CalibrateConfig,
) -> Result<Calibration, CalibrateError> {
    let reference = match cfg.reference {
        Some(r) => r,
        None => units
            .first()
            .map(|u| u.id)
            .ok_or(CalibrateError::UnknownReference(0))?,
    };
    let ref_index = units
        .iter()
        .position(|u| u.id == reference)
        .ok_or(CalibrateError::UnknownReference(reference.0))?;
    let mut notes = tracks.notes.clone();
    let recorded: std::collections::BTreeSet<UnitId> = tracks
        .sessions
        .iter()
        .flat_map(|s| s.keys().copied())
        .collect();
    for r in &recorded {
        if !units.iter().any(|u| u.id == *r) {
            notes.push(format!(
                "unit {} is in the recordings but not in the site file: left out",
                r.0
            ));
        }
    }
    let frames_of = |id: UnitId| -> usize {
        tracks
            .sessions
            .iter()
            .filter_map(|s| s.get(&id))
            .map(Vec::len)
            .sum()
    };
    for u in units {
        if frames_of(u.id) == 0 {
            return Err(CalibrateError::NotRecorded {
                unit: u.id.0,
                name: u.name.clone(),
                why: format!(
                    "frames with exactly one person and at least {} joints of confidence >= {}",
                    cfg.joints.min_joints, cfg.joints.min_confidence
                ),
            });
        }
    }

    // Every pair: correspondences over all sessions, then the robust fit.
    let n = units.len();
    let mut edges: Vec<Edge> = Vec::new();
    for i in 0..n {
        for j in i + 1..n {
            let mut corr = Correspondences::default();
            for s in &tracks.sessions {
                if let (Some(a), Some(b)) = (s.get(&units[i].id), s.get(&units[j].id)) {
                    let c = tracks::correspond(a, b, &cfg.pairing);
                    corr.frames += c.frames;
                    corr.a.extend(c.a);
                    corr.b.extend(c.b);
                }
            }
            if corr.frames == 0 {
                continue;
            }
            let fit = align::robust_fit(&corr.b, &corr.a, &cfg.robust);
            let sigma = fit
                .as_ref()
                .and_then(|f| align::fit_uncertainty(&corr.b, &corr.a, f));
            let sigma_inverse = fit.as_ref().and_then(|f| {
                let inv = RobustFit {
                    transform: f.transform.inverse(),
                    ..f.clone()
                };
                align::fit_uncertainty(&corr.a, &corr.b, &inv)
            });
            let (inliers, rms, t) = fit.as_ref().map_or((0, 0.0, Isometry3::identity()), |f| {
                (f.inlier_count, f.rms_m, f.transform)
            });
            edges.push(Edge {
                report: PairReport {
                    a: units[i].id,
                    b: units[j].id,
                    frames: corr.frames,
                    points: corr.a.len(),
                    inliers,
                    rms_m: rms,
                    final_rms_m: 0.0,
                    sigma,
                    usable: corr.frames >= cfg.min_overlap_frames && inliers >= cfg.min_inliers,
                    in_tree: false,
                },
                sigma_inverse,
                b_to_a: t,
                corr,
                fit,
            });
        }
    }

    // Maximum spanning tree from the reference (Prim): each unit joins through the usable
    // pair with most inliers to a unit already placed, so every chain takes the strongest
    // links available.
    let idx = |id: UnitId| units.iter().position(|u| u.id == id).unwrap_or(0);
    let mut to_ref: Vec<Option<Isometry3<f64>>> = vec![None; n];
    let mut via: Vec<Option<usize>> = vec![None; n];
    let mut sigma: Vec<Option<(f64, f64)>> = vec![None; n];
    to_ref[ref_index] = Some(Isometry3::identity());
    sigma[ref_index] = Some((0.0, 0.0));
    loop {
        let mut best: Option<(usize, usize, usize)> = None; // (edge, new unit, inliers)
        for (k, e) in edges.iter().enumerate() {
            if !e.report.usable {
                continue;
            }
            let (a, b) = (idx(e.report.a), idx(e.report.b));
            let new = match (to_ref[a].is_some(), to_ref[b].is_some()) {
                (true, false) => b,
                (false, true) => a,
                _ => continue,
            };
            if best.is_none_or(|(_, _, w)| e.report.inliers > w) {
                best = Some((k, new, e.report.inliers));
            }
        }
        let Some((k, new, _)) = best else { break };
        let e = &mut edges[k];
        e.report.in_tree = true;
        let (a, b) = (idx(e.report.a), idx(e.report.b));
        // a-frame <- b-frame is b_to_a; compose towards the reference.
        let (parent, step, step_sigma) = if new == b {
            (a, e.b_to_a, e.report.sigma)
        } else {
            (b, e.b_to_a.inverse(), e.sigma_inverse)
        };
        to_ref[new] = to_ref[parent].map(|tp| tp * step);
        via[new] = Some(parent);
        // Errors add in quadrature along the chain; the parent's rotation error moves the
        // new unit by its distance from the parent.
        sigma[new] = match (sigma[parent], step_sigma) {
            (Some((pr, pt)), Some((sr, st))) => {
                let lever = step.translation.vector.norm() * pr.to_radians();
                Some((pr.hypot(sr), (pt * pt + lever * lever + st * st).sqrt()))
            }
            _ => None,
        };
    }
    if let Some(u) = (0..n).find(|&u| to_ref[u].is_none()) {
        let best = edges
            .iter()
            .filter(|e| e.report.a == units[u].id || e.report.b == units[u].id)
            .max_by_key(|e| (e.report.frames, e.report.inliers));
        let detail = match best {
            Some(e) => {
                let other = if e.report.a == units[u].id {
                    e.report.b
                } else {
                    e.report.a
                };
                format!(
                    "best is unit {}: {} overlapping frames, {} inlier joints; needs {} frames and {} inliers",
                    other.0, e.report.frames, e.report.inliers, cfg.min_overlap_frames, cfg.min_inliers
                )
            }
            None => "it never sees the person at the same time as any other unit".into(),
        };
        return Err(CalibrateError::TooLittleOverlap {
            unit: units[u].id.0,
            name: units[u].name.clone(),
            detail,
        });
    }
    let to_ref: Vec<Isometry3<f64>> = to_ref.into_iter().map(Option::unwrap_or_default).collect();

    // The floor, in the reference camera's frame.
    let (floor_plane, floor_report) = find_floor(tracks, units, &to_ref, cfg)?;
    let initial_ref = units[ref_index].initial;
    let horizontal = initial_ref
        .as_ref()
        .map_or(Horizontal::ORIGIN, Horizontal::of);
    let world_from_ref = floor::reference_pose(&floor_plane, horizontal)
        .ok_or_else(|| CalibrateError::Floor("the floor plane is degenerate".into()))?;

    let poses: Vec<Isometry3<f64>> = to_ref.iter().map(|t| world_from_ref * t).collect();
    // Each pair's inliers under the final poses: a chain that disagrees with a pair shows.
    for e in &mut edges {
        let (a, b) = (idx(e.report.a), idx(e.report.b));
        let rel = poses[a].inverse() * poses[b];
        if let Some(f) = &e.fit {
            let (mut s2, mut k) = (0.0, 0usize);
            for ((pa, pb), ok) in e.corr.a.iter().zip(&e.corr.b).zip(&f.inliers) {
                if *ok {
                    s2 += (pa - rel * pb).norm_squared();
                    k += 1;
                }
            }
            e.report.final_rms_m = if k > 0 { (s2 / k as f64).sqrt() } else { 0.0 };
        }
    }
    let reports = units
        .iter()
        .enumerate()
        .map(|(u, su)| {
            let (overlap, inliers, rms) = match via[u] {
                Some(p) => edges
                    .iter()
                    .find(|e| {
                        e.report.in_tree
                            && ((idx(e.report.a), idx(e.report.b)) == (u, p)
                                || (idx(e.report.a), idx(e.report.b)) == (p, u))
                    })
                    .map_or((0, 0, 0.0), |e| {
                        (e.report.frames, e.report.inliers, e.report.rms_m)
                    }),
                None => {
                    let mine: Vec<&PairReport> = edges
                        .iter()
                        .map(|e| &e.report)
                        .filter(|r| r.usable && (r.a == su.id || r.b == su.id))
                        .collect();
                    let inl: usize = mine.iter().map(|r| r.inliers).sum();
                    let s2: f64 = mine
                        .iter()
                        .map(|r| r.rms_m.powi(2) * r.inliers as f64)
                        .sum();
                    (
                        mine.iter().map(|r| r.frames).sum(),
                        inl,
                        if inl > 0 {
                            (s2 / inl as f64).sqrt()
                        } else {
                            0.0
                        },
                    )
                }
            };
            UnitReport {
                unit: su.id,
                name: su.name.clone(),
                pose: poses[u],
                frames: frames_of(su.id),
                via: via[u].map(|p| units[p].id),
                overlap_frames: overlap,
                inliers,
                rms_m: rms,
                change: su
                    .initial
                    .as_ref()
                    .map(|i| align::pose_difference(&poses[u], i)),
                sigma: if u == ref_index { None } else { sigma[u] },
            }
        })
        .collect();
    Ok(Calibration {
        reference,
        kept_reference_horizontal: initial_ref.is_some(),
        units: reports,
        pairs: edges.into_iter().map(|e| e.report).collect(),
        floor: FloorReport {
            reference_height_m: -floor_plane.offset,
            ..floor_report
        },
        frames: [
            tracks.frames,
            tracks.frames_empty,
            tracks.frames_several_people,
            tracks.frames_too_few_joints,
        ],
        notes,
    })
}

/// The floor plane in the reference camera's frame (normal up, offset at the floor), from
/// every unit's foot joints mapped there.
fn find_floor(
    tracks: &Tracks,
    units: &[SiteUnit],
    to_ref: &[Isometry3<f64>],
    cfg: &CalibrateConfig,
) -> Result<(Plane, FloorReport), CalibrateError> {
    let feet = [Joint::RFoot.index(), Joint::LFoot.index()];
    let mut pts: Vec<Point3<f64>> = Vec::new();
    let mut body_up = Vector3::zeros();
    for s in &tracks.sessions {
        for (u, su) in units.iter().enumerate() {
            let Some(obs) = s.get(&su.id) else { continue };
            for o in obs {
                let f: Vec<Point3<f64>> = feet
                    .iter()
                    .filter_map(|&j| o.joints[j])
                    .map(|p| to_ref[u] * p)
                    .collect();
                if let (Some(head), false) = (o.joints[Joint::Head.index()], f.is_empty()) {
                    let mean =
                        f.iter().fold(Vector3::zeros(), |a, p| a + p.coords) / f.len() as f64;
                    body_up += (to_ref[u] * head).coords - mean;
                }
                pts.extend(f);
            }
        }
    }
    if pts.len() < 50 {
        return Err(CalibrateError::Floor(format!(
            "only {} confident foot joints in the recordings, need at least 50",
            pts.len()
        )));
    }
    let fit = floor::fit_plane(&pts, cfg.floor_threshold_m, cfg.robust.seed)
        .ok_or_else(|| CalibrateError::Floor("no plane fits the foot joints".into()))?;
    if fit.narrow_spread_m < cfg.min_floor_spread_m {
        return Err(CalibrateError::Floor(format!(
            "the feet spread only {:.2} m across the floor (need {:.2} m): walk a loop or zigzag through the views, not one straight line",
            fit.narrow_spread_m, cfg.min_floor_spread_m
        )));
    }
    let mut plane = fit.plane;
    if plane.normal.dot(&body_up) < 0.0 {
        plane = Plane {
            normal: -plane.normal,
            offset: -plane.offset,
        };
    }
    // How upright the person was: a plane that is not the floor (a wall) shows here.
    let upright = body_up
        .try_normalize(1e-9)
        .map_or(0.0, |u| u.dot(&plane.normal));
    if upright < 0.8 {
        return Err(CalibrateError::Floor(format!(
            "the plane through the feet is not below the heads (cos {upright:.2}): was the person walking upright?"
        )));
    }
    plane.offset -= cfg.foot_height_m;
    Ok((
        plane,
        FloorReport {
            points: pts.len(),
            inliers: fit.inlier_count,
            rms_m: fit.rms_m,
            spread_m: fit.narrow_spread_m,
            reference_height_m: -plane.offset,
        },
    ))
}

#[cfg(test)]
mod tests {
    use super::*;
    use std::collections::BTreeMap;

    #[test]
    fn unknown_reference_and_unrecorded_units_are_errors() {
        let units = vec![SiteUnit {
            id: UnitId(1),
            name: "a".into(),
            initial: None,
            rotation_key: site_file::RotationKey::RpyDeg,
            rpy_deg: None,
        }];
        let tracks = Tracks {
            sessions: vec![BTreeMap::new()],
            ..Tracks::default()
        };
        let cfg = CalibrateConfig {
            reference: Some(UnitId(9)),
            ..CalibrateConfig::default()
        };
        let e = calibrate(&tracks, &units, &cfg).unwrap_err().to_string();
        assert!(e.contains("reference unit 9"), "{e}");
        let e = calibrate(&tracks, &units, &CalibrateConfig::default())
            .unwrap_err()
            .to_string();
        assert!(
            e.contains("unit 1 (a)") && e.contains("no usable frames"),
            "{e}"
        );
        assert!(run(&[], None, &CalibrateConfig::default()).is_err());
    }
}
