//! Simulation at the skeleton level: the one home of simulated people, units and networks for
//! everything that checks or measures the host without rendering depth.
//!
//! - [`walker`]: people crossing the floor, and a unit's downward pose;
//! - [`script`]: scripted people (standing, sitting, lying, falling, getting out of bed);
//! - [`unit`]: a ceiling unit that sees those joints with noise, misses and lost frames on its
//!   own clock, and talks through the unit's shipped session (`edge::session`);
//! - [`link`]: what a network link does to a datagram (delay, jitter, loss, duplication,
//!   corruption);
//! - [`network`]: units, people and their links in simulated time, driving any host under test
//!   ([`network::SimHost`]);
//! - [`live`]: a simulated unit on a real socket in real time;
//! - [`site`]: site files for simulated units;
//! - [`bench`]: the host's throughput and latency on one core (`tools bench host`);
//! - [`load`]: many units over loopback UDP into the real service (`tools bench host
//!   --loopback`).
//!
//! At the depth level, on the synthetic world ([`crate::world`]) and the loopback Xtion
//! ([`crate::xtion_sim`]), with the unit's real driver, people finding and pose model:
//! - [`ward`]: the scripted ward in simulated time, the whole system end to end with faults;
//! - [`ward_site`]: the ward's site file and unit keys;
//! - [`score`]: fused tracks against the ward's ground truth (the ward runs and the demo).

pub mod bench;
pub mod link;
pub mod live;
pub mod load;
pub mod network;
pub mod score;
pub mod script;
pub mod site;
pub mod unit;
pub mod walker;
pub mod ward;
pub mod ward_site;

pub use link::{NetFaults, NetStats};
pub use network::{SimHost, World};
pub use script::{Pose, Script};
pub use site::{grid_site, grid_walkers, site_for};
pub use unit::{addr_for, key_for, SimUnit, SimUnitConfig};
pub use walker::{ceiling_pose, Walker};
