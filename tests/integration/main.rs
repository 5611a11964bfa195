//! graspd's integration tests, in one test binary: each module was once its
//! own `tests/*.rs` binary. One binary links once and instantiates the shared
//! client and server generics (tonic, hyper, axum) once, which took most of the
//! test build's time when every file linked its own (see `.ci/run`).
//!
//! Run one area with a filter, e.g. `cargo test --test integration server_oip::`.

mod common;
mod tiny_dataset;

mod bench_cli;
mod bn_stats_cli;
mod cli;
mod cli_camera;
mod config;
mod crash_safety;
mod datasets;
mod device_cli;
mod distill;
mod eval_cli;
mod eval_reference;
mod fleet;
mod geometry;
mod kernels;
mod load_client;
mod loadtest_k6;
mod mcfg_net;
mod otel_traces;
mod pipeline_reference;
mod postprocess_reference;
mod preprocess_reference;
mod prometheus;
mod proto_roundtrip;
mod reference_networks;
mod refit_heads_cli;
mod server_bad_input;
mod server_camera_import;
mod server_camera_watch;
mod server_cameras;
mod server_detect;
mod server_faults;
mod server_front_door;
mod server_oip;
mod server_overload;
mod server_security;
mod service_core;
mod service_engine;
mod synth;
mod train;
mod train_parity;
mod web_viewer;
