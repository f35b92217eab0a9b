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
        // Decodes from one contiguous slice; see src/codec.rs.
        .codec_path("crate::codec::SliceProstCodec")
        // Hand-written to decode its packed floats in bulk; see src/fragment_message.rs.
        .extern_path(
            ".stride.v1.RolloutFragment",
            "crate::fragment_message::RolloutFragment",
        )
        // Status messages are printed as JSON by `stride status --json`.
        .message_attribute(".stride.v1.TrainingStatus", "#[derive(serde::Serialize)]")
        .message_attribute(".stride.v1.EpisodeWindow", "#[derive(serde::Serialize)]")
        .message_attribute(".stride.v1.UpdateMetrics", "#[derive(serde::Serialize)]")
        .message_attribute(".stride.v1.ActorStatus", "#[derive(serde::Serialize)]")
        .message_attribute(".stride.v1.RejectionCounts", "#[derive(serde::Serialize)]")
        .message_attribute(".stride.v1.LagHistogram", "#[derive(serde::Serialize)]")
        .compile_fds(descriptors)?;
    println!("cargo:rerun-if-changed=proto");
    Ok(())
}
