//! The site host: receives the sealed skeleton frames of every ceiling unit and turns them into
//! tracked people, events and a live view.
//!
//! ```text
//! UDP ingest (open, check, count) -> clock mapping -> world frame (site calibration)
//!     -> association + per-joint filters -> tracks -> broadcast of fused updates
//!                                                  -> (later) events, recording, dashboard, MQTT
//! ```
//!
//! Data flows one way through one module per concept:
//! - [`keys`]: the key directory, one file per unit;
//! - [`site`]: the site file (room, unit poses, zones, rules);
//! - [`ingest`]: datagrams to [`ingest::ViewFrame`]s on the host clock, counted drops, unit
//!   health, the host's clock and hello requests;
//! - [`clock`]: per-unit clock offset and drift from the time exchange;
//! - [`fusion`]: views to tracks (Hungarian association, per-joint Kalman filters, bone
//!   lengths, lifecycle);
//! - [`service`]: the tokio tasks and channels that run it all;
//! - [`sim`]: synthetic units and people for the tests and the benchmark;
//! - [`bench`]: the throughput and latency measurement behind `host bench`.
//!
//! The host depends only on `protocol` for the wire format.

pub mod bench;
pub mod clock;
pub mod fusion;
pub mod ingest;
pub mod keys;
pub mod service;
pub mod sim;
pub mod site;
