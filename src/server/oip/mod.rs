//! The Open Inference Protocol (KServe v2, as Triton's clients speak it): one
//! more front end on the one request path. `infer.rs` turns a protocol request
//! into frames for [`crate::service::DetectService::detect`] and the outcomes
//! into tensors; `grpc.rs` and `rest.rs` are the two bindings.

mod grpc;
mod infer;
mod model;
mod rest;
mod rest_info;
mod rows;
mod tensor;

pub(crate) use grpc::OipGrpc;
pub(crate) use rest::routes;
