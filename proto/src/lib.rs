//! stride's versioned gRPC wire contract.
//!
//! Layout:
//! - `proto/stride/v1/*.proto`: the contract itself, every message and field documented.
//! - [`pb`]: the code generated from it by `build.rs` (prost messages, tonic client and server),
//!   plus `RolloutFragment`, whose message code is written by hand (`fragment_message`).
//! - [`codec`]: the gRPC codec the generated services use.
//! - [`convert`]: conversions to and from stride-common's domain types, weight chunking.
//!
//! Only this crate includes generated code; other crates convert at its boundary.

/// Generated messages and services of package `stride.v1`.
#[allow(missing_docs, unused_qualifications, clippy::all)]
pub mod pb {
    tonic::include_proto!("stride.v1");

    pub use crate::fragment_message::RolloutFragment;

    /// The encoded file descriptor set of the contract, for gRPC server reflection.
    pub const FILE_DESCRIPTOR_SET: &[u8] =
        include_bytes!(concat!(env!("OUT_DIR"), "/stride_descriptor.bin"));
}

pub mod codec;
pub mod convert;
mod fragment_message;

/// The contract version this crate speaks (package `stride.v1`). Version 2 dropped
/// `EnvSpec.hardcore` (the env id names the env); learners and actors of different versions
/// refuse each other at registration.
pub const PROTOCOL_VERSION: u32 = 2;

#[cfg(test)]
mod tests {
    use super::pb;
    use prost::Message;

    #[test]
    fn generated_messages_round_trip() {
        let reply = pb::InfoReply {
            protocol_version: super::PROTOCOL_VERSION,
            env_id: "BipedalWalker-v3".into(),
        };
        let bytes = reply.encode_to_vec();
        let decoded = pb::InfoReply::decode(bytes.as_slice()).expect("valid encoding");
        assert_eq!(decoded, reply);
        assert!(!pb::FILE_DESCRIPTOR_SET.is_empty());
    }
}
