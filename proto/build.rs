//! Compiles the .proto files with the pure-Rust `protox` compiler (no system `protoc`) and
//! generates prost messages plus tonic clients and servers from the descriptor set.

use prost::Message;

fn main() -> Result<(), Box<dyn std::error::Error>> {
    let out = std::path::PathBuf::from(std::env::var("OUT_DIR")?);
    let files = ["proto/stride/v1/learner.proto"];
    let descriptors = protox::compile(files, ["proto"])?;
    // Kept for gRPC server reflection.
    std::fs::write(
        out.join("stride_descriptor.bin"),
        descriptors.encode_to_vec(),
    )?;
    tonic_prost_build::configure()
        .build_server(true)
        .build_client(true)
        .compile_fds(descriptors)?;
    println!("cargo:rerun-if-changed=proto");
    Ok(())
}
