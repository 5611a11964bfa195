//! graspd: grasp detection for robot cells.
//!
//! Data flows one way: bytes -> [`image_io`] decoded frame -> [`preprocess`]
//! network tensor -> [`model`] forward -> maps -> [`postprocess`] pixel grasps
//! -> [`geometry`] robot-frame poses -> response. [`pipeline`] wires the stages.

pub mod alloc;
pub mod bench;
pub mod calibration;
pub mod cli;
pub mod config;
pub mod data;
pub mod device;
pub mod error;
pub mod eval;
pub mod geometry;
pub mod image_io;
pub mod kernels;
pub mod load;
pub mod map;
pub mod model;
pub mod output;
pub mod pipeline;
pub mod postprocess;
pub mod preprocess;
pub mod proto;
pub mod render;
pub mod rng;
pub mod security;
pub mod server;
pub mod service;
pub mod shared;
pub mod synth;
pub mod telemetry;
pub mod train;

pub use error::{Error, Result};
