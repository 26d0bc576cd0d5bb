//! bevplace-edge: LiDAR place recognition and localisation with BEVPlace, for robot companion
//! computers.
//!
//! Data flows one way: sensor -> scan -> BEV image -> descriptor -> match -> position -> outputs.

pub mod bev;
pub mod config;
pub mod dataset;
pub mod eval;
pub mod fix;
#[cfg(feature = "onnx")]
pub mod live;
#[cfg(feature = "onnx")]
pub mod localizer;
pub mod locate;
pub mod map;
pub mod memory;
pub mod model;
pub mod npy;
pub mod output;
pub mod register;
pub mod rng;
pub mod scan;
pub mod sensor;
#[cfg(feature = "lab")]
pub mod sim;
pub mod track;
