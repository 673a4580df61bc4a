//! The project's workbench: everything that is not shipped on a unit or the host.
//!
//! - the synthetic depth world: bodies, poses, rooms, cameras, the PS1080 sensor model
//!   (`world`), and ITOP-format datasets made from it;
//! - the loopback simulator of the Xtion at the USB level;
//! - training, evaluation, quantisation and benchmarks of the pose models in `edge`;
//! - the paper's tree baselines, RTW and the Shotton forest (`baseline`);
//! - the paper's comparison tables on the synthetic benchmark (`report`, `tools report`);
//! - simulated people, units and networks at the skeleton level for the host's checks and
//!   benchmarks (`sim`);
//! - the demo that runs a simulated site (`tools demo`);
//! - the ward scenario suite that measures tracking and alarms (`tools ward-eval`).
//!
//! The `tools` binary (`src/main.rs`) is the command-line front end to all of it.
pub mod baseline;
pub mod bench;
pub mod dataset;
pub mod demo;
pub mod eval;
pub mod report;
pub mod sim;
pub mod train;
pub mod ward_eval;
pub mod wire_demo;
pub mod world;
pub mod xtion_sim;
