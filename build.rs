//! Compiles proto/ with protox (pure Rust), so neither developers nor CI need protoc.
//! Besides the tonic/prost code it writes the encoded file descriptor set that
//! gRPC server reflection serves (`graspd_descriptor.bin` in OUT_DIR).

use std::path::PathBuf;

use prost::Message;

const PROTOS: [&str; 2] = [
    "proto/graspd/v1/graspd.proto",
    "proto/inference/grpc_service.proto",
];

fn main() -> Result<(), Box<dyn std::error::Error>> {
    for p in PROTOS {
        println!("cargo:rerun-if-changed={p}");
    }
    let fds = protox::compile(PROTOS, ["proto"])?;
    let out = PathBuf::from(std::env::var("OUT_DIR")?);
    std::fs::write(out.join("graspd_descriptor.bin"), fds.encode_to_vec())?;
    tonic_prost_build::configure()
        .build_server(true)
        .build_client(true)
        // Frames are megabytes: `Bytes` lets the server read them out of the
        // received buffer and a client clone a request without copying them.
        .bytes(".graspd.v1.Image.data")
        .compile_fds(fds)?;
    Ok(())
}
