//! `stride.v1.RolloutFragment`, written by hand instead of generated, to decode its packed
//! floats in bulk.
//!
//! A fragment is almost all `repeated float` (observations, actions, log-probs, rewards,
//! bootstrap observations). prost's generated decoder reads a packed float run one element
//! at a time, growing the vector as it goes; at the learner's ingest rates that loop was
//! the largest single cost of decoding. Here a packed run that lies in one contiguous chunk
//! (always, behind [`crate::codec::SliceProstCodec`]) is reserved once and converted with
//! `f32::from_le_bytes` over the whole run, which compiles to little more than a copy.
//! Everything else (the other fields, unpacked floats, a run split over chunks or
//! malformed) goes through prost's own encoding functions, so the message reads and writes
//! exactly the wire format `learner.proto` describes; the tests hold it to the descriptor.
//!
//! `build.rs` maps the proto type here with `extern_path`, and [`crate::pb`] re-exports it,
//! so the generated client and server and every caller see it as `pb::RolloutFragment`.

use prost::bytes::{Buf, BufMut};
use prost::encoding::{self, DecodeContext, WireType};
use prost::{DecodeError, Message};

use crate::pb::{EpisodeSummary, FinalObservation};

/// A fragment of rollout from one actor; the field documentation is in `learner.proto`.
#[derive(Clone, PartialEq, Default, Debug)]
pub struct RolloutFragment {
    /// The sending actor's id.
    pub actor_id: u64,
    /// The fragment's number in this actor's stream: 0, 1, 2, ... without gaps or repeats.
    pub sequence: u64,
    /// The policy version whose actions these are.
    pub policy_version: u64,
    /// Env copies in the fragment.
    pub num_envs: u32,
    /// Steps per env copy.
    pub num_steps: u32,
    /// Raw observations the actions were taken on, `[num_steps, num_envs, obs_dim]`.
    pub observations: Vec<f32>,
    /// Raw Gaussian samples, before the env clips them, `[num_steps, num_envs, act_dim]`.
    pub actions: Vec<f32>,
    /// Log-probabilities of the raw samples under the acting policy, `[num_steps, num_envs]`.
    pub log_probs: Vec<f32>,
    /// Raw (unscaled) rewards, `[num_steps, num_envs]`.
    pub rewards: Vec<f32>,
    /// The episode ended by itself at this step, `[num_steps, num_envs]`.
    pub terminated: Vec<bool>,
    /// The episode hit the time limit at this step, `[num_steps, num_envs]`.
    pub truncated: Vec<bool>,
    /// The true last observation of every episode truncated in this fragment.
    pub final_observations: Vec<FinalObservation>,
    /// The observation after the fragment's last step, `[num_envs, obs_dim]`.
    pub bootstrap_observations: Vec<f32>,
    /// Episodes that finished in this fragment.
    pub episodes: Vec<EpisodeSummary>,
    /// Reproducible mode: the env slot of each env column, `[num_envs]`.
    pub slots: Vec<u32>,
    /// Env frames the fragment's steps took, summed over its copies; 0 reads as one per step.
    pub env_frames: u64,
}

const NAME: &str = "RolloutFragment";

/// Appends a `repeated float` field's values: a packed run that is whole in `buf`'s current
/// chunk in one pass, anything else through prost.
fn merge_floats(
    wire_type: WireType,
    values: &mut Vec<f32>,
    buf: &mut impl Buf,
    ctx: DecodeContext,
) -> Result<(), DecodeError> {
    if wire_type == WireType::LengthDelimited {
        let chunk = buf.chunk();
        let mut rest = chunk;
        if let Ok(len) = encoding::decode_varint(&mut rest) {
            let header = chunk.len() - rest.len();
            if let Ok(len) = usize::try_from(len)
                && len % 4 == 0
                && len <= rest.len()
            {
                values.reserve(len / 4);
                values.extend(
                    rest[..len]
                        .chunks_exact(4)
                        .map(|b| f32::from_le_bytes([b[0], b[1], b[2], b[3]])),
                );
                buf.advance(header + len);
                return Ok(());
            }
        }
    }
    encoding::float::merge_repeated(wire_type, values, buf, ctx)
}

impl Message for RolloutFragment {
    fn encode_raw(&self, buf: &mut impl BufMut) {
        if self.actor_id != 0 {
            encoding::uint64::encode(1, &self.actor_id, buf);
        }
        if self.sequence != 0 {
            encoding::uint64::encode(2, &self.sequence, buf);
        }
        if self.policy_version != 0 {
            encoding::uint64::encode(3, &self.policy_version, buf);
        }
        if self.num_envs != 0 {
            encoding::uint32::encode(4, &self.num_envs, buf);
        }
        if self.num_steps != 0 {
            encoding::uint32::encode(5, &self.num_steps, buf);
        }
        encoding::float::encode_packed(6, &self.observations, buf);
        encoding::float::encode_packed(7, &self.actions, buf);
        encoding::float::encode_packed(8, &self.log_probs, buf);
        encoding::float::encode_packed(9, &self.rewards, buf);
        encoding::bool::encode_packed(10, &self.terminated, buf);
        encoding::bool::encode_packed(11, &self.truncated, buf);
        encoding::message::encode_repeated(12, &self.final_observations, buf);
        encoding::float::encode_packed(13, &self.bootstrap_observations, buf);
        encoding::message::encode_repeated(14, &self.episodes, buf);
        encoding::uint32::encode_packed(15, &self.slots, buf);
        if self.env_frames != 0 {
            encoding::uint64::encode(16, &self.env_frames, buf);
        }
    }

    fn merge_field(
        &mut self,
        tag: u32,
        wire_type: WireType,
        buf: &mut impl Buf,
        ctx: DecodeContext,
    ) -> Result<(), DecodeError> {
        let (field, result) = match tag {
            1 => (
                "actor_id",
                encoding::uint64::merge(wire_type, &mut self.actor_id, buf, ctx),
            ),
            2 => (
                "sequence",
                encoding::uint64::merge(wire_type, &mut self.sequence, buf, ctx),
            ),
            3 => (
                "policy_version",
                encoding::uint64::merge(wire_type, &mut self.policy_version, buf, ctx),
            ),
            4 => (
                "num_envs",
                encoding::uint32::merge(wire_type, &mut self.num_envs, buf, ctx),
            ),
            5 => (
                "num_steps",
                encoding::uint32::merge(wire_type, &mut self.num_steps, buf, ctx),
            ),
            6 => (
                "observations",
                merge_floats(wire_type, &mut self.observations, buf, ctx),
            ),
            7 => (
                "actions",
                merge_floats(wire_type, &mut self.actions, buf, ctx),
            ),
            8 => (
                "log_probs",
                merge_floats(wire_type, &mut self.log_probs, buf, ctx),
            ),
            9 => (
                "rewards",
                merge_floats(wire_type, &mut self.rewards, buf, ctx),
            ),
            10 => (
                "terminated",
                encoding::bool::merge_repeated(wire_type, &mut self.terminated, buf, ctx),
            ),
            11 => (
                "truncated",
                encoding::bool::merge_repeated(wire_type, &mut self.truncated, buf, ctx),
            ),
            12 => (
                "final_observations",
                encoding::message::merge_repeated(
                    wire_type,
                    &mut self.final_observations,
                    buf,
                    ctx,
                ),
            ),
            13 => (
                "bootstrap_observations",
                merge_floats(wire_type, &mut self.bootstrap_observations, buf, ctx),
            ),
            14 => (
                "episodes",
                encoding::message::merge_repeated(wire_type, &mut self.episodes, buf, ctx),
            ),
            15 => (
                "slots",
                encoding::uint32::merge_repeated(wire_type, &mut self.slots, buf, ctx),
            ),
            16 => (
                "env_frames",
                encoding::uint64::merge(wire_type, &mut self.env_frames, buf, ctx),
            ),
            _ => return encoding::skip_field(wire_type, tag, buf, ctx),
        };
        result.map_err(|mut e| {
            e.push(NAME, field);
            e
        })
    }

    fn encoded_len(&self) -> usize {
        let scalar64 = |tag, v: &u64| {
            if *v != 0 {
                encoding::uint64::encoded_len(tag, v)
            } else {
                0
            }
        };
        let scalar32 = |tag, v: &u32| {
            if *v != 0 {
                encoding::uint32::encoded_len(tag, v)
            } else {
                0
            }
        };
        scalar64(1, &self.actor_id)
            + scalar64(2, &self.sequence)
            + scalar64(3, &self.policy_version)
            + scalar32(4, &self.num_envs)
            + scalar32(5, &self.num_steps)
            + encoding::float::encoded_len_packed(6, &self.observations)
            + encoding::float::encoded_len_packed(7, &self.actions)
            + encoding::float::encoded_len_packed(8, &self.log_probs)
            + encoding::float::encoded_len_packed(9, &self.rewards)
            + encoding::bool::encoded_len_packed(10, &self.terminated)
            + encoding::bool::encoded_len_packed(11, &self.truncated)
            + encoding::message::encoded_len_repeated(12, &self.final_observations)
            + encoding::float::encoded_len_packed(13, &self.bootstrap_observations)
            + encoding::message::encoded_len_repeated(14, &self.episodes)
            + encoding::uint32::encoded_len_packed(15, &self.slots)
            + scalar64(16, &self.env_frames)
    }

    fn clear(&mut self) {
        *self = Self::default();
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::pb;
    use proptest::prelude::*;
    use prost_reflect::{DescriptorPool, DynamicMessage, MessageDescriptor, Value};

    /// What prost's derive generates for the `.proto` definition: the reference this
    /// hand-written message must agree with, byte for byte and error for error.
    #[derive(Clone, PartialEq, prost::Message)]
    struct Derived {
        #[prost(uint64, tag = "1")]
        actor_id: u64,
        #[prost(uint64, tag = "2")]
        sequence: u64,
        #[prost(uint64, tag = "3")]
        policy_version: u64,
        #[prost(uint32, tag = "4")]
        num_envs: u32,
        #[prost(uint32, tag = "5")]
        num_steps: u32,
        #[prost(float, repeated, tag = "6")]
        observations: Vec<f32>,
        #[prost(float, repeated, tag = "7")]
        actions: Vec<f32>,
        #[prost(float, repeated, tag = "8")]
        log_probs: Vec<f32>,
        #[prost(float, repeated, tag = "9")]
        rewards: Vec<f32>,
        #[prost(bool, repeated, tag = "10")]
        terminated: Vec<bool>,
        #[prost(bool, repeated, tag = "11")]
        truncated: Vec<bool>,
        #[prost(message, repeated, tag = "12")]
        final_observations: Vec<FinalObservation>,
        #[prost(float, repeated, tag = "13")]
        bootstrap_observations: Vec<f32>,
        #[prost(message, repeated, tag = "14")]
        episodes: Vec<EpisodeSummary>,
        #[prost(uint32, repeated, tag = "15")]
        slots: Vec<u32>,
        #[prost(uint64, tag = "16")]
        env_frames: u64,
    }

    fn floats(len: usize, scale: f32) -> Vec<f32> {
        (0..len).map(|i| (i as f32 - 3.5) * scale).collect()
    }

    /// Every field set to something other than its default.
    fn full() -> RolloutFragment {
        RolloutFragment {
            actor_id: 1 << 40,
            sequence: 300,
            policy_version: 9,
            num_envs: 2,
            num_steps: 3,
            observations: floats(6 * 24, 0.1),
            actions: floats(6 * 4, -0.5),
            log_probs: floats(6, 2.0),
            rewards: vec![0.1, -100.0, 0.0, 3.0, f32::MIN_POSITIVE, -0.0],
            terminated: vec![false, false, true, false, false, false],
            truncated: vec![false, false, false, false, false, true],
            final_observations: vec![FinalObservation {
                step: 2,
                env: 1,
                observation: floats(24, 0.3),
            }],
            bootstrap_observations: floats(2 * 24, -0.2),
            episodes: vec![EpisodeSummary {
                env: 0,
                seed: 77,
                episode_return: -101.5,
                length: 40,
                outcome: pb::Outcome::Fell as i32,
                final_x: 12.5,
            }],
            slots: vec![4, 5],
            env_frames: 11,
        }
    }

    fn to_derived(m: &RolloutFragment) -> Derived {
        Derived {
            actor_id: m.actor_id,
            sequence: m.sequence,
            policy_version: m.policy_version,
            num_envs: m.num_envs,
            num_steps: m.num_steps,
            observations: m.observations.clone(),
            actions: m.actions.clone(),
            log_probs: m.log_probs.clone(),
            rewards: m.rewards.clone(),
            terminated: m.terminated.clone(),
            truncated: m.truncated.clone(),
            final_observations: m.final_observations.clone(),
            bootstrap_observations: m.bootstrap_observations.clone(),
            episodes: m.episodes.clone(),
            slots: m.slots.clone(),
            env_frames: m.env_frames,
        }
    }

    fn descriptor() -> MessageDescriptor {
        DescriptorPool::decode(pb::FILE_DESCRIPTOR_SET)
            .expect("the compiled descriptor set")
            .get_message_by_name("stride.v1.RolloutFragment")
            .expect("RolloutFragment is in the contract")
    }

    /// The `.proto` definition reads what this type writes, field by field, and this type
    /// reads what the definition writes: the field numbers, types and packing are the
    /// contract's, not a copy that drifted.
    #[test]
    fn agrees_with_the_contract_descriptor() {
        let desc = descriptor();
        let ours = full();
        let dynamic = DynamicMessage::decode(desc.clone(), ours.encode_to_vec().as_slice())
            .expect("the contract reads our encoding");
        assert_eq!(desc.fields().count(), 16, "a field was added to the .proto");
        let floats_of = |name: &str| -> Vec<f32> {
            match &*dynamic.get_field_by_name(name).expect(name) {
                Value::List(items) => items.iter().map(|v| v.as_f32().expect(name)).collect(),
                other => panic!("{name} is {other:?}"),
            }
        };
        assert_eq!(floats_of("observations"), ours.observations);
        assert_eq!(floats_of("actions"), ours.actions);
        assert_eq!(floats_of("log_probs"), ours.log_probs);
        assert_eq!(floats_of("rewards"), ours.rewards);
        assert_eq!(
            floats_of("bootstrap_observations"),
            ours.bootstrap_observations
        );
        let u64_of = |name: &str| dynamic.get_field_by_name(name).expect(name).as_u64();
        assert_eq!(u64_of("actor_id"), Some(ours.actor_id));
        assert_eq!(u64_of("sequence"), Some(ours.sequence));
        assert_eq!(u64_of("policy_version"), Some(ours.policy_version));
        assert_eq!(u64_of("env_frames"), Some(ours.env_frames));
        for field in desc.fields() {
            assert!(
                dynamic.has_field(&field),
                "{} did not survive the round trip",
                field.name()
            );
        }
        let back = RolloutFragment::decode(dynamic.encode_to_vec().as_slice())
            .expect("we read the contract's encoding");
        assert_eq!(back, ours);
    }

    #[test]
    fn writes_what_the_derived_code_writes() {
        let ours = full();
        assert_eq!(ours.encode_to_vec(), to_derived(&ours).encode_to_vec());
        assert_eq!(ours.encoded_len(), to_derived(&ours).encoded_len());
        let empty = RolloutFragment::default();
        assert!(empty.encode_to_vec().is_empty());
    }

    /// Floats sent unpacked (one key per value) or as several packed runs are all kept, in
    /// order, as any protobuf parser must.
    #[test]
    fn reads_unpacked_and_split_float_runs() {
        let mut bytes = Vec::new();
        for v in [1.5f32, -2.0] {
            encoding::encode_key(6, WireType::ThirtyTwoBit, &mut bytes);
            bytes.put_f32_le(v);
        }
        encoding::float::encode_packed(6, &[3.0, 4.0], &mut bytes);
        encoding::float::encode_packed(6, &[5.0], &mut bytes);
        let m = RolloutFragment::decode(bytes.as_slice()).expect("valid encoding");
        assert_eq!(m.observations, vec![1.5, -2.0, 3.0, 4.0, 5.0]);
    }

    /// A packed run whose bytes are not all in the first chunk is read through prost.
    #[test]
    fn reads_a_run_split_across_chunks() {
        let ours = full();
        let bytes = ours.encode_to_vec();
        for cut in [1, 30, 57, bytes.len() / 2, bytes.len() - 1] {
            let (a, b) = bytes.split_at(cut);
            let m = RolloutFragment::decode(a.chain(b)).expect("valid encoding");
            assert_eq!(m, ours, "cut at {cut}");
        }
    }

    #[test]
    fn refuses_runs_that_are_not_whole_floats_or_overrun() {
        for len in [1u8, 5, 7] {
            let mut bytes = vec![(6 << 3) | 2, len];
            bytes.extend(std::iter::repeat_n(0u8, usize::from(len)));
            let err = RolloutFragment::decode(bytes.as_slice()).expect_err("partial float");
            assert!(err.to_string().contains("observations"), "{err}");
        }
        let overrun = [(6 << 3) | 2, 8, 0, 0, 0, 0];
        assert!(RolloutFragment::decode(&overrun[..]).is_err());
    }

    fn message() -> impl Strategy<Value = RolloutFragment> {
        let fl = || prop::collection::vec(any::<f32>(), 0..40);
        let fl_bool = || prop::collection::vec(any::<bool>(), 0..10);
        (
            (
                any::<u64>(),
                any::<u64>(),
                any::<u64>(),
                any::<u32>(),
                any::<u32>(),
            ),
            (fl(), fl(), fl(), fl(), fl()),
            (
                fl_bool(),
                fl_bool(),
                prop::collection::vec(any::<u32>(), 0..5),
            ),
        )
            .prop_map(|(ids, fs, rest)| {
                let mut m = full();
                (
                    m.actor_id,
                    m.sequence,
                    m.policy_version,
                    m.num_envs,
                    m.num_steps,
                ) = ids;
                (
                    m.observations,
                    m.actions,
                    m.log_probs,
                    m.rewards,
                    m.bootstrap_observations,
                ) = fs;
                (m.terminated, m.truncated, m.slots) = rest;
                m
            })
    }

    /// Compares two results bit for bit (NaN payloads included) via their encodings.
    fn same(ours: Result<RolloutFragment, DecodeError>, derived: Result<Derived, DecodeError>) {
        match (ours, derived) {
            (Ok(a), Ok(b)) => assert_eq!(a.encode_to_vec(), b.encode_to_vec()),
            (Err(_), Err(_)) => {}
            (a, b) => panic!("hand-written {a:?} but derived {b:?}"),
        }
    }

    proptest! {
        #[test]
        fn encodes_like_the_derived_code(m in message()) {
            prop_assert_eq!(m.encode_to_vec(), to_derived(&m).encode_to_vec());
            prop_assert_eq!(m.encoded_len(), to_derived(&m).encoded_len());
        }

        /// Arbitrary bytes, and valid encodings with bytes overwritten or cut short, decode
        /// to the same message as the derived code, or fail for both.
        #[test]
        fn decodes_like_the_derived_code(
            m in message(),
            junk in prop::collection::vec(any::<u8>(), 0..64),
            at in any::<prop::sample::Index>(),
            cut in any::<prop::sample::Index>(),
        ) {
            same(RolloutFragment::decode(junk.as_slice()), Derived::decode(junk.as_slice()));
            let mut bytes = m.encode_to_vec();
            let valid = bytes.clone();
            same(RolloutFragment::decode(valid.as_slice()), Derived::decode(valid.as_slice()));
            let short = &valid[..cut.index(valid.len() + 1)];
            same(RolloutFragment::decode(short), Derived::decode(short));
            if !bytes.is_empty() {
                let i = at.index(bytes.len());
                let end = (i + junk.len()).min(bytes.len());
                bytes[i..end].copy_from_slice(&junk[..end - i]);
                same(RolloutFragment::decode(bytes.as_slice()), Derived::decode(bytes.as_slice()));
            }
        }
    }
}
