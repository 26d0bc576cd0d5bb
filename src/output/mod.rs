//! Outputs: turn localisation fixes into the messages autopilots and tools read.
//!
//! Every encoder takes the same plain [`fix::OutputFix`] and tells the truth about it: a no-fix record
//! becomes the protocol's "no fix" form (or no message at all), never a stale or invented position.
//! Encoders write into fixed buffers owned by themselves or by the caller; nothing is allocated per fix.
//! See docs/outputs.md for frames, fields and the autopilot settings they need.

pub mod dronecan;
pub mod fix;
pub mod geodetic;
pub mod mavlink;
pub mod nmea;
pub mod rate;
pub mod udp_json;

pub use fix::{Geodetic, Motion, OutputFix, OutputQuality};
