//! Evaluation: code that may read the simulator's ground truth to score the
//! system or to script it (scripted picks, benchmarks). Nothing in the
//! perception or control path may depend on this module.

pub mod bench;
pub mod eye_eval;
pub mod grasp_dataset;
pub mod render_files;
pub mod rrd;
pub mod scripted;
pub mod simrig;
pub mod study;
pub mod user;
