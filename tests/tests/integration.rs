//! The integration tests of `tests`, one test binary: each module is one
//! file of this directory (one binary builds and links once, not once per file).

#[path = "epochs.rs"]
mod epochs;
mod host_sim;
#[path = "load.rs"]
mod load;
#[path = "ward_scene.rs"]
mod ward_scene;
#[path = "world_fusion.rs"]
mod world_fusion;
