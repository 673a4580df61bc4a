//! The site host: receives the sealed skeleton frames of every ceiling unit and turns them into
//! tracked people, events and a live view.
//!
//! ```text
//! UDP / COBS-TCP ingest (open, check, count) -> clock mapping -> world frame (site calibration)
//!     -> association + per-joint filters -> tracks -> events (falls, bed exits, zones)
//!                                                  -> recording (MCAP) and dashboard
//! ```
//!
//! The host depends only on `protocol` for the wire format. Implemented so far: the crate
//! boundary only; the modules arrive with the host issue.
