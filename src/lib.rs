//! bevplace-edge: LiDAR place recognition and localisation with BEVPlace, for robot companion
//! computers.
//!
//! Data flows one way: sensor -> scan -> BEV image -> descriptor -> match -> position -> outputs.
//!
//! The public API is what the command line ([`cli::run`]), the integration tests, the examples, the
//! benchmarks and the fuzz targets use; everything else is `pub(crate)`. The full build (default
//! features) is checked for dead code; a build without the `onnx` or `lab` feature leaves out the
//! modules that use some of the crate's items, so it does not warn about them.
#![cfg_attr(not(all(feature = "onnx", feature = "lab")), allow(dead_code, unused_imports))]

pub mod bev;
#[cfg(feature = "onnx")]
pub mod cli;
pub mod config;
pub mod dataset;
pub mod eval;
pub mod fix;
pub(crate) mod graph;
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
