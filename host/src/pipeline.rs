//! The host's deterministic core after ingest: fusion, then events, one input at a time.
//!
//! ```text
//! Input::Frame(ViewFrame) | Input::Tick(now) -> Fusion -> FusedUpdate -> Events -> [Event]
//! Input::Unit(UnitSignal)                                          -> Events -> [Event]
//! ```
//!
//! The live service and `host replay` both drive this same type, and the recorder stores its
//! inputs in order, so replaying a recording gives the same tracks and events. Nothing here
//! reads a clock: ticks carry their time.

use std::sync::Arc;

use crate::events::{Event, Events, EventsState};
use crate::fusion::{FusedUpdate, Fusion, FusionConfig, FusionState, TrackSnapshot};
use crate::ingest::ViewFrame;
use crate::liveness::UnitSignal;
use crate::site::Site;

/// One input of the pipeline.
#[derive(Debug, Clone, PartialEq)]
#[allow(clippy::large_enum_variant)] // moved once per frame, never stored in bulk
pub enum Input {
    /// A view frame from ingest.
    Frame(ViewFrame),
    /// The periodic lifecycle tick at host time `now_us`.
    Tick(i64),
    /// A change in a unit's liveness (offline, sensor fault, reboot, and their clearing).
    Unit(UnitSignal),
    /// The site file, reloaded while the host runs.
    Site(SiteReload),
    /// The state a restarted host continues from (its first input, when it has one).
    Restore(Arc<PipelineState>),
}

/// Everything the pipeline knows about the people in the site: tracks with their ids and
/// filters, and what the event engine holds for them. A host saves it (`host::snapshot`)
/// and a restart continues from it.
#[derive(Debug, Clone, PartialEq, serde::Serialize, serde::Deserialize)]
pub struct PipelineState {
    /// The tracker's part.
    pub fusion: FusionState,
    /// The event engine's part.
    pub events: EventsState,
}

/// A site file reloaded while the host runs (SIGHUP): unit placements, zones, beds and
/// thresholds change from this input on; tracks and what is under way for them stay.
#[derive(Debug, Clone, PartialEq)]
pub struct SiteReload {
    /// Host time of the reload, us.
    pub time_us: i64,
    /// The checked site.
    pub site: Arc<Site>,
    /// The file's text, for the recording.
    pub text: Arc<str>,
}

/// What one input produced.
#[derive(Debug, Clone, PartialEq, Default)]
pub struct Step {
    /// Fusion's update. For a tick, `time_us` is the tick's time and only `changes` is set.
    pub update: FusedUpdate,
    /// Events raised, in order.
    pub events: Vec<Event>,
}

impl Step {
    /// Whether the update is worth publishing (it changed a track).
    pub fn has_update(&self) -> bool {
        !self.update.tracks.is_empty() || !self.update.changes.is_empty()
    }
}

/// Fusion and events of one site.
#[derive(Debug)]
pub struct Pipeline {
    fusion: Fusion,
    events: Events,
}

impl Pipeline {
    /// A pipeline for `site`.
    pub fn new(site: &Site, cfg: FusionConfig) -> Self {
        Pipeline {
            fusion: Fusion::new(site, cfg),
            events: Events::new(site),
        }
    }

    /// A pipeline from an existing tracker and event engine.
    pub fn from_parts(fusion: Fusion, events: Events) -> Self {
        Pipeline { fusion, events }
    }

    /// Runs one input.
    pub fn step(&mut self, input: &Input) -> Step {
        let quiet = |time_us| FusedUpdate {
            time_us,
            ..FusedUpdate::default()
        };
        match input {
            Input::Unit(s) => {
                return Step {
                    update: quiet(s.time_us),
                    events: vec![self.events.unit(s)],
                }
            }
            Input::Site(r) => {
                self.fusion.reload(&r.site);
                self.events.reload(&r.site);
                return Step {
                    update: quiet(r.time_us),
                    events: Vec::new(),
                };
            }
            Input::Restore(s) => {
                self.restore((**s).clone());
                return Step {
                    update: quiet(s.fusion.time_us()),
                    events: Vec::new(),
                };
            }
            Input::Frame(_) | Input::Tick(_) => {}
        }
        let update = match input {
            Input::Frame(v) => self.fusion.update(v),
            Input::Tick(now) => FusedUpdate {
                time_us: *now,
                changes: self.fusion.tick(*now),
                ..FusedUpdate::default()
            },
            Input::Unit(_) | Input::Site(_) | Input::Restore(_) => FusedUpdate::default(),
        };
        let events = self.events.update(&update);
        Step { update, events }
    }

    /// What to save for a restart.
    pub fn state(&self) -> PipelineState {
        PipelineState {
            fusion: self.fusion.state(),
            events: self.events.state(),
        }
    }

    /// Continues from `state` (saved by a host with this site).
    pub fn restore(&mut self, state: PipelineState) {
        self.fusion.restore(state.fusion);
        self.events.restore(state.events);
    }

    /// The tracker.
    pub fn fusion(&self) -> &Fusion {
        &self.fusion
    }

    /// The event engine.
    pub fn events(&self) -> &Events {
        &self.events
    }

    /// Every live track.
    pub fn tracks(&self) -> Vec<TrackSnapshot> {
        self.fusion.tracks()
    }
}

impl From<Fusion> for Pipeline {
    /// Fusion with an event engine that knows no zones and uses the default thresholds
    /// (falls are still detected everywhere).
    fn from(fusion: Fusion) -> Self {
        let site = Site {
            name: String::new(),
            room: crate::site::Room {
                outline: Vec::new(),
                ceiling_m: 2.8,
            },
            units: Vec::new(),
            zones: Vec::new(),
            events: Default::default(),
            mqtt: None,
            webhooks: Vec::new(),
        };
        Pipeline {
            fusion,
            events: Events::new(&site),
        }
    }
}
