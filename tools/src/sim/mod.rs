//! Simulation at the skeleton level: the one home of simulated people, units and networks for
//! everything that checks or measures the host without rendering depth.
//!
//! - [`walker`]: people crossing the floor, and a unit's downward pose;
//! - [`script`]: scripted people (standing, sitting, lying, falling, getting out of bed);
//! - [`unit`]: a ceiling unit that sees those joints with noise, misses and lost frames on its
//!   own clock, and talks through the unit's shipped session (`edge::session`);
//! - [`network`]: units, people and a network with delay and jitter in simulated time, driving
//!   any host under test ([`network::SimHost`]);
//! - [`live`]: a simulated unit on a real socket in real time;
//! - [`site`]: site files for simulated units;
//! - [`bench`]: the host's throughput and latency on one core (`tools bench host`);
//! - [`load`]: many units over loopback UDP into the real service (`tools bench host
//!   --loopback`).
//!
//! The depth-level world (bodies, rooms, the sensor, the loopback Xtion) is [`crate::world`]
//! and [`crate::xtion_sim`]; the demo and the ward scenes run the pose model on it.

pub mod bench;
pub mod live;
pub mod load;
pub mod network;
pub mod script;
pub mod site;
pub mod unit;
pub mod walker;

pub use network::{SimHost, World};
pub use script::{Pose, Script};
pub use site::{grid_site, grid_walkers, site_for};
pub use unit::{addr_for, key_for, SimUnit, SimUnitConfig};
pub use walker::{ceiling_pose, Walker};
