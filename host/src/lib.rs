//! The site host: receives the sealed skeleton frames of every ceiling unit and turns them into
//! tracked people, events and a live view.
//!
//! ```text
//! UDP ingest (open, check, count) -> clock mapping -> world frame (site calibration)
//!     -> association + per-joint filters -> tracks -> events
//!     -> broadcasts of inputs, updates and events -> MCAP recorder, JSON stream,
//!        dashboard, MQTT
//! ```
//!
//! Data flows one way through one module per concept:
//! - [`keys`]: the key directory, one file per unit;
//! - [`enroll`]: `host enroll`, a new unit's key and the bundle for the unit;
//! - [`site`]: the site file (room, unit poses, zones, rules);
//! - [`state`]: the host's durable state (its downlink epoch, each unit's highest accepted
//!   epoch), so nonces never repeat and replays are refused across restarts;
//! - [`ingest`]: datagrams to [`ingest::ViewFrame`]s on the host clock, counted drops, unit
//!   health, the host's clock and hello requests;
//! - [`clock`]: per-unit clock offset and drift from the time exchange;
//! - [`liveness`]: units gone silent, sensor faults and reboots, from the ingest's health, as
//!   pipeline inputs that raise events;
//! - [`fusion`]: views to tracks (Hungarian association, per-joint Kalman filters, bone
//!   lengths, lifecycle);
//! - [`events`]: zones, count lines, falls and bed exits from the tracks;
//! - [`pipeline`]: fusion then events, one input at a time (live and in replay);
//! - [`record`]: MCAP recording of inputs, tracks and events, and reading it back;
//! - [`replay`]: `host replay`, rerunning a recording through the pipeline;
//! - [`output`]: the JSON message types, the UDP JSON stream and the MQTT publisher;
//! - [`dashboard`]: the live page (HTTP + WebSocket) and the floor plan it draws;
//! - [`metrics`]: `GET /metrics` (Prometheus) and `GET /healthz`;
//! - [`service`]: the tokio tasks and channels that run it all;
//! - [`calibrate`]: `host calibrate`, unit poses from recordings of a person walking through
//!   the views (rigid alignment of joint tracks, floor from the feet).
//!
//! The host depends only on `protocol` for the wire format. Simulated units and people, and
//! the host's benchmarks (`tools bench host`), live in the `tools` crate (`tools::sim`): the
//! host library ships only the product.

pub mod calibrate;
pub mod clock;
pub mod dashboard;
pub mod enroll;
pub mod events;
pub mod fusion;
pub mod ingest;
pub mod keys;
pub mod liveness;
pub mod metrics;
pub mod output;
pub mod pipeline;
pub mod record;
pub mod replay;
pub mod service;
pub mod site;
pub mod snapshot;
pub mod state;
