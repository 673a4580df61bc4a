//! The host under simulated units (`tools::sim`): the real ingest, fusion, events, recorder,
//! outputs and service, in process and as the `host` program, fed by units that speak
//! through the unit's shipped session.

pub mod common;

mod calibrate;
mod dashboard;
mod e2e;
mod events;
mod key_reload;
mod liveness;
mod metrics;
mod mqtt;
mod record;
mod restart;
mod scenes;
mod sighup;
mod site_reload;
mod webhook;
