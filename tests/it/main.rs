//! The integration tests, one module per area, in one binary (one link of tract instead of one per
//! file). Its tests run in parallel threads of one process, so none may change process-wide state
//! other tests can see: the working directory is only ever set to the repository root (where cargo
//! starts the binary), and tests that install a global allocator or measure the process's memory have
//! binaries of their own (`tests/memory`, `tests/allocator.rs`).

mod common;

mod autopilot_intake;
mod bev_projection;
mod capture_input;
mod config_examples;
mod deploy;
mod descriptor_check;
mod error_messages;
mod health_live;
mod live_localizer;
mod live_serial_peers;
mod map_file;
mod map_graph;
mod map_write;
mod onnx_roundtrip;
mod output_peers;
mod project_kernels;
mod reopen_live;
mod replay_pacing;
mod sensor_decode;
mod sim_roundtrip;
mod split_model;
mod stream_model;
mod track_live;
mod udp_source;
mod vls128_packets;
