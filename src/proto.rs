//! Generated gRPC/protobuf types for `proto/` (see build.rs).

#[allow(clippy::all, clippy::pedantic, missing_docs)]
pub mod v1 {
    tonic::include_proto!("graspd.v1");
}

/// The Open Inference Protocol (KServe v2) as Triton's clients speak it
/// (`proto/inference/grpc_service.proto`).
#[allow(clippy::all, clippy::pedantic, missing_docs)]
pub mod inference {
    tonic::include_proto!("inference");
}

/// Encoded `FileDescriptorSet` of the graspd protos, for gRPC server reflection.
pub const FILE_DESCRIPTOR_SET: &[u8] =
    include_bytes!(concat!(env!("OUT_DIR"), "/graspd_descriptor.bin"));
