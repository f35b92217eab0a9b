//! The gRPC codec of every stride service: prost messages, decoded from one contiguous slice.
//!
//! tonic's stock `ProstCodec` decodes straight from its `DecodeBuf`, so every packed float of
//! a rollout fragment goes through a bounds-checked, non-inlined `BytesMut::advance`; that
//! was a fifth of the learner's ingest time. tonic has already buffered (and decompressed)
//! the whole message when it calls the decoder, so this codec hands prost the message as a
//! plain `&[u8]`, whose reads inline into a few instructions. Encoding is tonic-prost's.
//! The wire format is unchanged: this is standard `application/grpc+proto`.

use std::marker::PhantomData;

use prost::Message;
use prost::bytes::Buf;
use tonic::Status;
use tonic::codec::{Codec, DecodeBuf, Decoder};
use tonic_prost::ProstEncoder;

/// A [`Codec`] for prost messages that decodes from a contiguous slice (see the module docs).
#[derive(Debug, Clone)]
pub struct SliceProstCodec<T, U> {
    _pd: PhantomData<(T, U)>,
}

impl<T, U> Default for SliceProstCodec<T, U> {
    fn default() -> Self {
        Self { _pd: PhantomData }
    }
}

impl<T, U> Codec for SliceProstCodec<T, U>
where
    T: Message + Send + 'static,
    U: Message + Default + Send + 'static,
{
    type Encode = T;
    type Decode = U;
    type Encoder = ProstEncoder<T>;
    type Decoder = SliceProstDecoder<U>;

    fn encoder(&mut self) -> Self::Encoder {
        ProstEncoder::default()
    }

    fn decoder(&mut self) -> Self::Decoder {
        SliceProstDecoder { _pd: PhantomData }
    }
}

/// The decoding half of [`SliceProstCodec`].
#[derive(Debug, Clone)]
pub struct SliceProstDecoder<U> {
    _pd: PhantomData<U>,
}

impl<U: Message + Default> Decoder for SliceProstDecoder<U> {
    type Item = U;
    type Error = Status;

    fn decode(&mut self, buf: &mut DecodeBuf<'_>) -> Result<Option<U>, Status> {
        decode_whole(buf).map(Some)
    }
}

/// Decodes all of `buf` as one `U`: from its first chunk when that holds the whole message
/// (always, for tonic's buffer), else from a gathered copy. A message that does not parse is
/// INTERNAL, as tonic-prost and the gRPC status-code guide have it.
fn decode_whole<U: Message + Default>(buf: &mut impl Buf) -> Result<U, Status> {
    let len = buf.remaining();
    let decoded = if buf.chunk().len() == len {
        let decoded = U::decode(buf.chunk());
        buf.advance(len);
        decoded
    } else {
        U::decode(buf.copy_to_bytes(len))
    };
    decoded.map_err(|e| Status::internal(e.to_string()))
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::pb;

    fn reply() -> pb::InfoReply {
        pb::InfoReply {
            protocol_version: 7,
            env_id: "BipedalWalker-v3".into(),
        }
    }

    #[test]
    fn decodes_a_contiguous_message_and_consumes_it() {
        let bytes = reply().encode_to_vec();
        let mut buf = &bytes[..];
        assert_eq!(
            decode_whole::<pb::InfoReply>(&mut buf).expect("valid encoding"),
            reply()
        );
        assert!(buf.is_empty());
    }

    #[test]
    fn decodes_a_message_split_across_chunks() {
        let bytes = reply().encode_to_vec();
        let (a, b) = bytes.split_at(5);
        let mut buf = a.chain(b);
        assert_eq!(
            decode_whole::<pb::InfoReply>(&mut buf).expect("valid encoding"),
            reply()
        );
        assert_eq!(buf.remaining(), 0);
    }

    #[test]
    fn garbage_is_internal() {
        let mut buf = &[0xff_u8, 0xff, 0xff][..];
        let err = decode_whole::<pb::InfoReply>(&mut buf).expect_err("not a message");
        assert_eq!(err.code(), tonic::Code::Internal);
    }
}
