//! `host replay`: reruns fusion and events on a recording's inputs and compares what comes
//! out with what the live host recorded.
//!
//! The recorded inputs (view frames and ticks, in fusion's order) go through a fresh
//! [`Pipeline`] built from the site file stored in the recording (or another one, to try a
//! new calibration or new zones on old data). The n-th replayed update is compared with the
//! n-th recorded one, and the same for events; with the same site and the same host version
//! they are identical. A new host session inside the series (the host was restarted)
//! restarts the pipeline, as the live host did.

use std::collections::{BTreeSet, VecDeque};
use std::path::{Path, PathBuf};

use crate::events::Event;
use crate::fusion::{FusionConfig, TrackSnapshot};
use crate::output::json::UpdateMessage;
use crate::pipeline::{Pipeline, Step};
use crate::record::read::{read, ReadError, Record};
use crate::service::HostClock;
use crate::site::{Site, SiteError};

/// Why a replay failed.
#[derive(Debug, thiserror::Error)]
#[non_exhaustive]
pub enum ReplayError {
    /// The recording could not be read.
    #[error(transparent)]
    Read(#[from] ReadError),
    /// The recorded site file does not load.
    #[error("the site file recorded in {}: {source}", path.display())]
    Site {
        /// The recording.
        path: PathBuf,
        /// Why.
        source: SiteError,
    },
    /// Inputs came before any session message.
    #[error("{}: no session message before the first input", path.display())]
    NoSession {
        /// The recording.
        path: PathBuf,
    },
}

/// What a replay found.
#[derive(Debug, Clone, Default)]
pub struct ReplayReport {
    /// Host sessions in the series.
    pub sessions: u32,
    /// View frames replayed.
    pub frames: u64,
    /// Ticks replayed.
    pub ticks: u64,
    /// Unit liveness changes replayed.
    pub unit_changes: u64,
    /// Site files reloaded while the host ran.
    pub site_reloads: u64,
    /// Saved states a restarted host continued from.
    pub restores: u64,
    /// Updates recorded, and produced by the replay.
    pub updates: (u64, u64),
    /// Updates compared (the shorter of the two series) and how many differed.
    pub updates_compared: u64,
    /// ... that differed.
    pub updates_differing: u64,
    /// The first difference, described.
    pub first_difference: Option<String>,
    /// Events recorded, and produced by the replay.
    pub events: (u64, u64),
    /// Events compared and how many differed.
    pub events_compared: u64,
    /// ... that differed.
    pub events_differing: u64,
    /// Every track id the replay produced.
    pub track_ids: BTreeSet<u64>,
    /// The tracks alive at the end of the replay.
    pub final_tracks: Vec<TrackSnapshot>,
    /// The events the replay raised.
    pub replayed_events: Vec<Event>,
    /// Files cut short and other remarks.
    pub notes: Vec<String>,
}

impl ReplayReport {
    /// Whether everything compared was identical.
    pub fn same(&self) -> bool {
        self.updates_differing == 0 && self.events_differing == 0
    }
}

/// Describes how two updates differ.
fn difference(n: u64, rec: &UpdateMessage, rep: &UpdateMessage) -> String {
    if rec.time_us != rep.time_us || rec.unit != rep.unit {
        return format!(
            "update {n}: recorded time {} us unit {:?}, replayed time {} us unit {:?}",
            rec.time_us, rec.unit, rep.time_us, rep.unit
        );
    }
    let ids = |u: &UpdateMessage| u.tracks.iter().map(|t| t.id).collect::<Vec<_>>();
    if ids(rec) != ids(rep) {
        return format!(
            "update {n} ({} us): recorded tracks {:?}, replayed {:?}",
            rec.time_us,
            ids(rec),
            ids(rep)
        );
    }
    for (a, b) in rec.tracks.iter().zip(&rep.tracks) {
        if a != b {
            let dj = a
                .joints
                .iter()
                .flatten()
                .zip(b.joints.iter().flatten())
                .map(|(x, y)| (x - y).abs())
                .fold(0.0, f64::max);
            return format!(
                "update {n} ({} us): track {} differs (joints by up to {dj:.3e} m)",
                rec.time_us, a.id
            );
        }
    }
    format!(
        "update {n} ({} us): lifecycle changes differ: recorded {:?}, replayed {:?}",
        rec.time_us, rec.changes, rep.changes
    )
}

/// Replays `files` (one host's recording, in order). `site` replaces the recorded site file;
/// `on_step` sees every replayed step (for writing the replayed output).
///
/// # Errors
/// [`ReplayError`] for an unreadable recording or site.
pub fn replay(
    files: &[PathBuf],
    site: Option<&Site>,
    mut on_step: impl FnMut(&HostClock, &Step),
) -> Result<ReplayReport, ReplayError> {
    let mut r = ReplayReport::default();
    let mut pipeline: Option<Pipeline> = None;
    let mut session_start: Option<u64> = None;
    let mut clock = HostClock::recorded(0, uuid::Uuid::nil());
    let mut rec_updates: VecDeque<UpdateMessage> = VecDeque::new();
    let mut rep_updates: VecDeque<UpdateMessage> = VecDeque::new();
    let mut rec_events: VecDeque<Event> = VecDeque::new();
    let mut rep_events: VecDeque<Event> = VecDeque::new();
    let mut reader = read(files);
    let here = |files: &[PathBuf]| files.first().cloned().unwrap_or_default();
    for rec in &mut reader {
        match rec? {
            Record::Session(s) => {
                if session_start == Some(s.started_unix_ns) {
                    continue;
                }
                // A new host session: the live host started from nothing, so does the replay;
                // what is still unpaired from the last one stays unpaired.
                session_start = Some(s.started_unix_ns);
                clock = s.clock();
                r.sessions += 1;
                rec_updates.clear();
                rep_updates.clear();
                rec_events.clear();
                rep_events.clear();
                let site = match site {
                    Some(s) => s.clone(),
                    None => Site::parse(&s.site_toml, Path::new("(recorded site file)")).map_err(
                        |source| ReplayError::Site {
                            path: here(files),
                            source,
                        },
                    )?,
                };
                pipeline = Some(Pipeline::new(&site, FusionConfig::default()));
            }
            Record::Input(input) => {
                let Some(p) = pipeline.as_mut() else {
                    return Err(ReplayError::NoSession { path: here(files) });
                };
                match input {
                    crate::pipeline::Input::Frame(_) => r.frames += 1,
                    crate::pipeline::Input::Tick(_) => r.ticks += 1,
                    crate::pipeline::Input::Unit(_) => r.unit_changes += 1,
                    crate::pipeline::Input::Site(_) => r.site_reloads += 1,
                    crate::pipeline::Input::Restore(_) => r.restores += 1,
                }
                let step = p.step(&input);
                on_step(&clock, &step);
                // The live service publishes (and so records) only updates that changed
                // something.
                if step.has_update() {
                    r.updates.1 += 1;
                    r.track_ids.extend(step.update.tracks.iter().map(|t| t.id));
                    rep_updates.push_back(UpdateMessage::from(&step.update));
                }
                r.events.1 += step.events.len() as u64;
                r.replayed_events.extend(step.events.iter().cloned());
                rep_events.extend(step.events);
            }
            Record::Update(u) => {
                r.updates.0 += 1;
                rec_updates.push_back(u);
            }
            Record::Event(e) => {
                r.events.0 += 1;
                rec_events.push_back(e);
            }
        }
        while let (Some(a), Some(b)) = (rec_updates.front(), rep_updates.front()) {
            r.updates_compared += 1;
            if a != b {
                r.updates_differing += 1;
                if r.first_difference.is_none() {
                    r.first_difference = Some(difference(r.updates_compared, a, b));
                }
            }
            rec_updates.pop_front();
            rep_updates.pop_front();
        }
        while let (Some(a), Some(b)) = (rec_events.front(), rep_events.front()) {
            r.events_compared += 1;
            if a != b {
                r.events_differing += 1;
                if r.first_difference.is_none() {
                    r.first_difference = Some(format!(
                        "event {}: recorded {} of track {:?} at {} us, replayed {} of track {:?} at {} us",
                        r.events_compared,
                        a.kind.name(),
                        a.track,
                        a.time_us,
                        b.kind.name(),
                        b.track,
                        b.time_us
                    ));
                }
            }
            rec_events.pop_front();
            rep_events.pop_front();
        }
    }
    r.notes = reader.notes().to_vec();
    r.final_tracks = pipeline.map(|p| p.tracks()).unwrap_or_default();
    Ok(r)
}
