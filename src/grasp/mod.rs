//! The grasp detector: GraspFormer in candle, its decoding into grasp rectangles, the
//! rectangle metric, the datasets it learns from and the training loop.

pub mod config;
pub mod crop;
pub mod data;
pub mod decode;
pub mod evaluate;
pub mod graspformer;
pub mod nn;
pub mod rect;
pub mod shapes;
pub mod swin;
pub mod train;

pub use config::{GraspFormerConfig, InputKind};
pub use graspformer::{GraspFormer, GraspMaps, ModelError};
