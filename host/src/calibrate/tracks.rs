//! The joint tracks of each unit, read from recordings, and their alignment in time.
//!
//! A recording holds every frame the host accepted with its capture time already mapped to
//! the host clock by the unit's clock model ([`crate::record::FrameMessage::capture_us`]), so
//! the tracks of all units of one host session share one time axis. Host time restarts with
//! every host session, so sessions are kept apart and frames are only paired within one.
//!
//! Units capture at their own rates and phases: to pair unit B's frames with unit A's, B's
//! joints are interpolated linearly to A's capture time between B's two frames around it, as
//! long as those are at most `max_interp_gap_us` apart (a dropped frame or two, not a gap in
//! which the person could have turned). Where B has no frame on one side, B's nearest frame
//! is used only if it is within `pair_tolerance_us` of A's (at 1.5 m/s, 5 ms is 7.5 mm).

use std::collections::BTreeMap;
use std::path::PathBuf;

use nalgebra::Point3;
use protocol::{UnitId, JOINT_COUNT};

use crate::pipeline::Input;
use crate::record::read::{read, ReadError, Record};

/// One frame of one unit: the single person's good joints in the unit's camera frame.
#[derive(Debug, Clone, PartialEq)]
pub struct Observation {
    /// Capture time on the host clock, us.
    pub time_us: i64,
    /// Joints that were visible and confident enough, camera frame, metres.
    pub joints: [Option<Point3<f64>>; JOINT_COUNT],
}

/// What is read from the recordings.
#[derive(Debug, Clone, Default)]
pub struct Tracks {
    /// Per host session (in order), per unit: observations sorted by time.
    pub sessions: Vec<BTreeMap<UnitId, Vec<Observation>>>,
    /// The site file of the first session, if any.
    pub site_toml: Option<String>,
    /// View frames read.
    pub frames: u64,
    /// Frames without a person (nobody in the unit's view).
    pub frames_empty: u64,
    /// Frames left out because they held more than one person (which of them a joint seen
    /// by another unit belongs to is not known).
    pub frames_several_people: u64,
    /// Frames left out because too few joints were good.
    pub frames_too_few_joints: u64,
    /// Remarks from the reader (files cut short).
    pub notes: Vec<String>,
}

/// Which joints count.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct JointFilter {
    /// Least per-joint confidence (0..=255).
    pub min_confidence: u8,
    /// Least person score (0..=255).
    pub min_score: u8,
    /// Frames with fewer good joints than this are left out.
    pub min_joints: usize,
}

/// Reads the view frames of `files` (in order) into per-unit tracks.
///
/// # Errors
/// [`ReadError`] when a file cannot be read or holds something that does not decode. A file
/// cut short is read up to the cut and noted.
pub fn load(files: &[PathBuf], filter: &JointFilter) -> Result<Tracks, ReadError> {
    let mut t = Tracks::default();
    let mut reader = read(files);
    let mut session_key: Option<u64> = None;
    for rec in reader.by_ref() {
        match rec? {
            Record::Session(s) => {
                if t.site_toml.is_none() {
                    t.site_toml = Some(s.site_toml.clone());
                }
                // The next file of the same host run continues its session and time axis.
                if s.file_index == 0 || session_key != Some(s.started_unix_ns) {
                    t.sessions.push(BTreeMap::new());
                    session_key = Some(s.started_unix_ns);
                }
            }
            Record::Input(Input::Frame(v)) => {
                t.frames += 1;
                let p = match v.skeletons.people.as_slice() {
                    [] => {
                        t.frames_empty += 1;
                        continue;
                    }
                    [p] => p,
                    _ => {
                        t.frames_several_people += 1;
                        continue;
                    }
                };
                if p.score < filter.min_score {
                    t.frames_too_few_joints += 1;
                    continue;
                }
                let mut joints = [None; JOINT_COUNT];
                let mut good = 0;
                for (j, slot) in joints.iter_mut().enumerate() {
                    let visible = p.visible.bits() & (1 << j) != 0;
                    if visible && p.confidence[j] >= filter.min_confidence {
                        let [x, y, z] = p.joints.0[j];
                        *slot = Some(Point3::new(
                            f64::from(x) / 1000.0,
                            f64::from(y) / 1000.0,
                            f64::from(z) / 1000.0,
                        ));
                        good += 1;
                    }
                }
                if good < filter.min_joints.max(1) {
                    t.frames_too_few_joints += 1;
                    continue;
                }
                // The reader refuses inputs before a session message, so there is one.
                if let Some(s) = t.sessions.last_mut() {
                    s.entry(v.unit).or_default().push(Observation {
                        time_us: v.capture_us,
                        joints,
                    });
                }
            }
            Record::Input(Input::Tick(_) | Input::Unit(_) | Input::Site(_) | Input::Restore(_))
            | Record::Update(_)
            | Record::Event(_) => {}
        }
    }
    t.notes = reader.notes().to_vec();
    for s in &mut t.sessions {
        for obs in s.values_mut() {
            obs.sort_by_key(|o| o.time_us);
        }
    }
    Ok(t)
}

/// How frames are paired in time.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct PairConfig {
    /// Interpolate only between frames at most this far apart, us.
    pub max_interp_gap_us: i64,
    /// Without frames on both sides, pair only with a frame this close in time, us.
    pub pair_tolerance_us: i64,
    /// A paired frame counts as overlapping with at least this many joints in both views.
    pub min_joints: usize,
}

/// Corresponding points of two units: `a[i]` (in A's camera frame) and `b[i]` (in B's) are
/// the same joint at the same moment.
#[derive(Debug, Clone, Default, PartialEq)]
pub struct Correspondences {
    /// Points in A's camera frame.
    pub a: Vec<Point3<f64>>,
    /// The same joints in B's camera frame.
    pub b: Vec<Point3<f64>>,
    /// Frames of A that were paired with B.
    pub frames: usize,
}

/// B's good joints at time `t`, interpolated, or `None` when B has no frames close enough.
fn b_at(b: &[Observation], t: i64, cfg: &PairConfig) -> Option<[Option<Point3<f64>>; JOINT_COUNT]> {
    let i = b.partition_point(|o| o.time_us <= t);
    let prev = i.checked_sub(1).map(|k| &b[k]);
    let next = b.get(i);
    match (prev, next) {
        (Some(p), _) if p.time_us == t => Some(p.joints),
        // Saturating: a damaged recording may hold any times, and must not overflow.
        (Some(p), Some(n)) if n.time_us.saturating_sub(p.time_us) <= cfg.max_interp_gap_us => {
            let w = t.saturating_sub(p.time_us) as f64 / n.time_us.saturating_sub(p.time_us) as f64;
            let mut out = [None; JOINT_COUNT];
            for (j, o) in out.iter_mut().enumerate() {
                if let (Some(x), Some(y)) = (p.joints[j], n.joints[j]) {
                    *o = Some(x + (y - x) * w);
                }
            }
            Some(out)
        }
        (p, n) => {
            let near = [p, n]
                .into_iter()
                .flatten()
                .min_by_key(|o| o.time_us.abs_diff(t))?;
            (near.time_us.abs_diff(t) <= cfg.pair_tolerance_us.unsigned_abs())
                .then_some(near.joints)
        }
    }
}

/// Pairs every frame of A with B's joints at the same time.
pub fn correspond(a: &[Observation], b: &[Observation], cfg: &PairConfig) -> Correspondences {
    let mut c = Correspondences::default();
    if a.is_empty() || b.is_empty() {
        return c;
    }
    let (first, last) = (b[0].time_us, b[b.len() - 1].time_us);
    for fa in a {
        let tol = cfg.pair_tolerance_us;
        if fa.time_us < first.saturating_sub(tol) || fa.time_us > last.saturating_add(tol) {
            continue;
        }
        let Some(jb) = b_at(b, fa.time_us, cfg) else {
            continue;
        };
        let pairs: Vec<(Point3<f64>, Point3<f64>)> = fa
            .joints
            .iter()
            .zip(&jb)
            .filter_map(|(x, y)| Some(((*x)?, (*y)?)))
            .collect();
        if pairs.len() < cfg.min_joints.max(1) {
            continue;
        }
        c.frames += 1;
        for (x, y) in pairs {
            c.a.push(x);
            c.b.push(y);
        }
    }
    c
}

#[cfg(test)]
mod tests {
    use super::*;

    fn obs(t: i64, x: f64) -> Observation {
        let mut joints = [None; JOINT_COUNT];
        joints[0] = Some(Point3::new(x, 0.0, 2.0));
        joints[1] = Some(Point3::new(x, 0.5, 2.0));
        Observation { time_us: t, joints }
    }

    #[test]
    fn interpolates_between_close_frames_only() {
        let cfg = PairConfig {
            max_interp_gap_us: 100_000,
            pair_tolerance_us: 5_000,
            min_joints: 2,
        };
        // B moves at 1 m/s; A's frames fall between B's.
        let b: Vec<_> = (0..10).map(|i| obs(i * 33_000, i as f64 * 0.033)).collect();
        let a = vec![obs(50_000, 0.0), obs(400_000, 0.0), obs(299_000, 0.0)];
        let c = correspond(&a, &b, &cfg);
        // 50 ms: interpolated; 299 ms: 2 ms after B's last frame, within tolerance;
        // 400 ms: past B's last frame by far.
        assert_eq!(c.frames, 2);
        assert!((c.b[0].x - 0.05).abs() < 1e-9, "{}", c.b[0]);
        assert!((c.b[2].x - 0.297).abs() < 1e-9, "{}", c.b[2]);
        // A gap of 200 ms is not bridged.
        let gappy = vec![obs(0, 0.0), obs(200_000, 0.2)];
        assert_eq!(correspond(&[obs(100_000, 0.0)], &gappy, &cfg).frames, 0);
        assert_eq!(correspond(&[], &gappy, &cfg).frames, 0);
    }
}
