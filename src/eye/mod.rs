//! The eye tracker: pupil and glints in near-eye IR images. It sees images
//! (and, later, calibrations) only, never the simulator.

pub mod ellipse;
pub mod gaze;
pub mod image;
pub mod pupil;
pub mod tracker;
