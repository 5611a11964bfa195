//! The long-running service: the batching engine that owns the network, and
//! (built on it) the gRPC and HTTP front ends.

pub mod backend;
mod camera_import;
pub mod cameras;
pub mod engine;
pub mod errors;
pub mod inference_stats;
mod input;
pub mod metrics;
mod outcome;
mod queue;
pub mod rate_limit;
pub mod request;
pub mod stats;
mod types;
mod worker;

pub use backend::DetectorBackend;
pub use camera_import::{CameraImport, ImportOutcome};
pub use cameras::CameraRegistry;
pub use engine::{
    BatchBackend, Done, DrainReport, EngineConfig, EngineError, EngineHandle, EngineState,
    SubmitOptions,
};
pub use errors::ServiceError;
pub use inference_stats::{BatchSizeStats, CountNs, InferenceStats};
pub use input::{decode_images, DetectInput, ImageEncoding, ImageInput, RequestView, Roi};
pub use metrics::Metrics;
pub use outcome::{DetectOutcome, Timings};
pub use rate_limit::ClientRateLimit;
pub use request::{AdmissionPermit, DetectService, ServiceLimits};
pub use stats::{EngineStats, StatsSnapshot};
