//! The integration tests of `tools`, one test binary: each module is one
//! file of this directory (one binary builds and links once, not once per file).
//!
//! `dataset_coverage.rs` is a binary of its own: it runs `tools` as a child process, and a child
//! forked while another test has an HDF5 file open inherits that file's descriptor and its lock
//! (libhdf5 opens files without close-on-exec), so the other test's next open of the file fails.

#[path = "benchmark_frozen.rs"]
mod benchmark_frozen;
#[path = "dataset_generate.rs"]
mod dataset_generate;
#[path = "dataset_itop.rs"]
mod dataset_itop;
#[path = "dataset_sensor.rs"]
mod dataset_sensor;
#[path = "edge_pipeline.rs"]
mod edge_pipeline;
#[path = "model_overfit.rs"]
mod model_overfit;
#[path = "people_world.rs"]
mod people_world;
#[path = "train_eval_files.rs"]
mod train_eval_files;
#[path = "ward_eval_mot.rs"]
mod ward_eval_mot;
#[path = "world_bones.rs"]
mod world_bones;
#[path = "world_labels.rs"]
mod world_labels;
#[path = "world_sensor.rs"]
mod world_sensor;
#[path = "xtion_sim.rs"]
mod xtion_sim;
