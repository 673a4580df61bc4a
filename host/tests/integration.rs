//! The integration tests of `host`, one test binary: each module is one
//! file of this directory (one binary builds and links once, not once per file).

#[path = "calibrate.rs"]
mod calibrate;
mod common;
#[path = "dashboard.rs"]
mod dashboard;
#[path = "e2e.rs"]
mod e2e;
#[path = "enroll.rs"]
mod enroll;
#[path = "events.rs"]
mod events;
#[path = "key_reload.rs"]
mod key_reload;
#[path = "liveness.rs"]
mod liveness;
#[path = "logs.rs"]
mod logs;
#[path = "mqtt.rs"]
mod mqtt;
#[path = "record.rs"]
mod record;
#[path = "restart.rs"]
mod restart;
#[path = "scenes.rs"]
mod scenes;
#[path = "sighup.rs"]
mod sighup;
#[path = "site_reload.rs"]
mod site_reload;
