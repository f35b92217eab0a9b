//! Hostile bytes on the wire. Whatever a client sends as the body of a gRPC message, the
//! learner's decoding path (prost decode into the request type, [`fragment_from_pb`], then
//! [`Fragment::validate`]) returns an error or a value; it never panics, and nothing it
//! accepts is unfaithful to the bytes.
//!
//! [`Fragment::validate`]: stride_common::rollout::Fragment::validate

use proptest::prelude::*;
use prost::Message;
use stride_common::env::Outcome;
use stride_common::rollout::{EpisodeSummary, FinalObservation, Fragment};
use stride_proto::convert::{fragment_from_pb, fragment_to_pb};
use stride_proto::pb;

const OBS_DIM: usize = 24;
const ACT_DIM: usize = 4;
/// The learner's per-fragment limit with its defaults: 256 steps x 4096 envs.
const MAX_STEPS: usize = 256 * 4096;

/// What the learner does with an uploaded message body; `Some` if it would be admitted to the
/// books (the shape and values are valid).
fn learner_path(bytes: &[u8]) -> Option<pb::RolloutFragment> {
    let m = pb::RolloutFragment::decode(bytes).ok()?;
    let f = fragment_from_pb(m.clone()).ok()?;
    f.validate(OBS_DIM, ACT_DIM, MAX_STEPS).ok()?;
    // What passes converts back to the same message: nothing was invented or lost.
    assert_eq!(fragment_to_pb(&f), m, "conversion is faithful");
    Some(m)
}

/// Every other message a client sends to the learner, decoded the same way.
fn other_requests(bytes: &[u8]) {
    let _ = pb::InfoRequest::decode(bytes);
    let _ = pb::RegisterRequest::decode(bytes);
    let _ = pb::DeregisterRequest::decode(bytes);
    let _ = pb::SubscribeWeightsRequest::decode(bytes);
    let _ = pb::StatusRequest::decode(bytes);
    let _ = pb::WatchStatusRequest::decode(bytes);
}

/// A valid fragment's encoding: 2 envs x 3 steps, env 1 truncated at step 2 (with its final
/// observation), env 0 ending at step 1 (an episode summary).
fn valid_encoding() -> Vec<u8> {
    let (envs, steps) = (2usize, 3usize);
    let n = envs * steps;
    let mut terminated = vec![false; n];
    let mut truncated = vec![false; n];
    terminated[envs] = true;
    truncated[2 * envs + 1] = true;
    let m = pb::RolloutFragment {
        actor_id: 7,
        sequence: 3,
        policy_version: 2,
        num_envs: envs as u32,
        num_steps: steps as u32,
        observations: (0..n * OBS_DIM).map(|i| i as f32 * 0.01).collect(),
        actions: vec![0.25; n * ACT_DIM],
        log_probs: vec![-3.5; n],
        rewards: vec![0.1; n],
        terminated,
        truncated,
        final_observations: vec![pb::FinalObservation {
            step: 2,
            env: 1,
            observation: vec![0.5; OBS_DIM],
        }],
        bootstrap_observations: vec![0.0; envs * OBS_DIM],
        episodes: vec![pb::EpisodeSummary {
            env: 0,
            seed: 11,
            episode_return: -100.0,
            length: 2,
            outcome: pb::Outcome::Fell as i32,
            final_x: 3.0,
        }],
        slots: vec![],
        env_frames: 0,
    };
    let bytes = m.encode_to_vec();
    assert_eq!(learner_path(&bytes), Some(m), "the base message is valid");
    bytes
}

/// Finite floats, the extremes of the type included.
fn finite() -> impl Strategy<Value = f32> {
    prop_oneof![
        8 => -10.0f32..10.0,
        1 => Just(-0.0f32),
        1 => Just(f32::MAX),
        1 => Just(f32::MIN_POSITIVE),
    ]
}

fn finite_floats(len: usize) -> impl Strategy<Value = Vec<f32>> {
    prop::collection::vec(finite(), len)
}

/// Valid fragments of the learner's env dimensions: 1 to 3 envs by 1 to 4 steps, every array
/// of its declared length, truncations (each truncated-only step with its final observation,
/// in any order) and terminations, episode summaries and optional slots.
fn valid_fragment() -> impl Strategy<Value = Fragment> {
    (1usize..4, 1usize..5)
        .prop_flat_map(|(envs, steps)| {
            let n = envs * steps;
            let arrays = (
                finite_floats(n * OBS_DIM),
                finite_floats(n * ACT_DIM),
                finite_floats(n),
                finite_floats(n),
                finite_floats(envs * OBS_DIM),
            );
            let ends =
                prop::collection::vec((prop::bool::weighted(0.2), prop::bool::weighted(0.3)), n);
            let finals = prop::collection::vec(finite_floats(OBS_DIM), n);
            let episode = (
                0..envs,
                any::<u64>(),
                -1e6f64..1e6,
                any::<u32>(),
                0usize..3,
                finite(),
            )
                .prop_map(
                    |(env, seed, episode_return, length, outcome, final_x)| EpisodeSummary {
                        env,
                        seed,
                        episode_return,
                        length,
                        outcome: [Outcome::Fell, Outcome::Finished, Outcome::TimeLimit][outcome],
                        final_x,
                    },
                );
            let extras = (
                prop::collection::vec(episode, 0..3),
                prop_oneof![Just(Vec::new()), prop::collection::vec(any::<u32>(), envs)],
                any::<(u64, u64, u64)>(),
            );
            (Just((envs, steps)), arrays, ends, finals, extras)
        })
        .prop_flat_map(|((envs, steps), a, ends, candidates, extras)| {
            let (episodes, slots, (actor_id, sequence, policy_version)) = extras;
            let (terminated, truncated): (Vec<bool>, Vec<bool>) = ends.into_iter().unzip();
            let finals: Vec<FinalObservation> = candidates
                .into_iter()
                .enumerate()
                .filter(|&(k, _)| truncated[k] && !terminated[k])
                .map(|(k, observation)| FinalObservation {
                    step: k / envs,
                    env: k % envs,
                    observation,
                })
                .collect();
            let f = Fragment {
                actor_id,
                sequence,
                policy_version,
                num_envs: envs,
                num_steps: steps,
                observations: a.0,
                actions: a.1,
                log_probs: a.2,
                rewards: a.3,
                terminated,
                truncated,
                final_observations: Vec::new(),
                bootstrap_observations: a.4,
                episodes,
                slots,
                env_frames: 0,
            };
            (Just(f), Just(finals).prop_shuffle()).prop_map(|(mut f, finals)| {
                f.final_observations = finals;
                f
            })
        })
}

/// One way of damaging an encoding.
#[derive(Clone, Debug)]
enum Damage {
    /// Overwrite the byte at this position (modulo the length).
    Set(usize, u8),
    /// Flip one bit.
    Flip(usize, u8),
    /// Insert bytes.
    Insert(usize, Vec<u8>),
    /// Remove a range.
    Remove(usize, usize),
    /// Cut the message short.
    Truncate(usize),
}

fn damage() -> impl Strategy<Value = Damage> {
    prop_oneof![
        (any::<usize>(), any::<u8>()).prop_map(|(i, b)| Damage::Set(i, b)),
        (any::<usize>(), 0u8..8).prop_map(|(i, b)| Damage::Flip(i, b)),
        (any::<usize>(), prop::collection::vec(any::<u8>(), 1..12))
            .prop_map(|(i, b)| Damage::Insert(i, b)),
        (any::<usize>(), 1usize..40).prop_map(|(i, n)| Damage::Remove(i, n)),
        any::<usize>().prop_map(Damage::Truncate),
    ]
}

fn apply(bytes: &mut Vec<u8>, d: &Damage) {
    let len = bytes.len().max(1);
    match d {
        Damage::Set(i, b) => {
            if let Some(x) = bytes.get_mut(i % len) {
                *x = *b;
            }
        }
        Damage::Flip(i, bit) => {
            if let Some(x) = bytes.get_mut(i % len) {
                *x ^= 1 << bit;
            }
        }
        Damage::Insert(i, b) => {
            let at = i % (bytes.len() + 1);
            bytes.splice(at..at, b.iter().copied());
        }
        Damage::Remove(i, n) => {
            let at = i % len;
            let end = (at + n).min(bytes.len());
            bytes.drain(at.min(end)..end);
        }
        Damage::Truncate(i) => bytes.truncate(i % len),
    }
}

/// Field tags of RolloutFragment, so generated bytes hit real fields with every wire type.
fn tag() -> impl Strategy<Value = Vec<u8>> {
    (1u8..16, 0u8..6).prop_map(|(field, wire)| vec![(field << 3) | wire])
}

/// Varints at the edges: 0, small, a length near the limits, a 10-byte u64::MAX, and an
/// unterminated one.
fn varint() -> impl Strategy<Value = Vec<u8>> {
    prop_oneof![
        Just(vec![0]),
        (1u8..0x7f).prop_map(|b| vec![b]),
        Just(vec![0xff, 0xff, 0xff, 0xff, 0x0f]),
        Just(vec![
            0xff, 0xff, 0xff, 0xff, 0xff, 0xff, 0xff, 0xff, 0xff, 0x01
        ]),
        Just(vec![0x80, 0x80, 0x80]),
    ]
}

/// Byte strings made of plausible protobuf pieces: tags, edge-case varints, raw bytes.
fn protobuf_like() -> impl Strategy<Value = Vec<u8>> {
    let piece = prop_oneof![tag(), varint(), prop::collection::vec(any::<u8>(), 0..16),];
    prop::collection::vec(piece, 0..24).prop_map(|pieces| pieces.concat())
}

proptest! {
    #![proptest_config(ProptestConfig::with_cases(256))]

    /// Every valid fragment, encoded as an actor sends it, passes the whole learner path
    /// (decode, conversion, validation) and comes out as the fragment that was sent.
    #[test]
    fn valid_fragments_are_accepted_unchanged(f in valid_fragment()) {
        let m = fragment_to_pb(&f);
        let bytes = m.encode_to_vec();
        prop_assert_eq!(learner_path(&bytes), Some(m.clone()), "refused {:?}", f);
        let decoded = pb::RolloutFragment::decode(bytes.as_slice()).expect("decodes");
        prop_assert_eq!(fragment_from_pb(decoded).expect("converts"), f);
    }

    /// Arbitrary bytes decoded as any message a client sends never panic.
    #[test]
    fn arbitrary_bytes_never_panic(bytes in prop::collection::vec(any::<u8>(), 0..2048)) {
        learner_path(&bytes);
        other_requests(&bytes);
    }

    /// Bytes assembled from protobuf tags and edge-case varints (huge lengths, unterminated
    /// varints, every wire type on every field number) never panic either.
    #[test]
    fn protobuf_shaped_bytes_never_panic(bytes in protobuf_like()) {
        learner_path(&bytes);
        other_requests(&bytes);
    }

    /// A valid fragment's encoding with up to four damages (bytes overwritten, bits flipped,
    /// bytes inserted or removed, the message cut short) never panics, and whatever still
    /// passes validation converts back to exactly the message that was decoded.
    #[test]
    fn damaged_valid_encodings_never_panic(damages in prop::collection::vec(damage(), 1..5)) {
        let mut bytes = valid_encoding();
        for d in &damages {
            apply(&mut bytes, d);
        }
        learner_path(&bytes);
        other_requests(&bytes);
    }
}

/// The hand-built valid fragment (a truncation with its final observation, a termination
/// with its episode summary) passes the learner path unchanged.
#[test]
fn the_valid_encoding_is_accepted() {
    let bytes = valid_encoding();
    let m = pb::RolloutFragment::decode(bytes.as_slice()).expect("decodes");
    assert_eq!(learner_path(&bytes), Some(m), "accepted as sent");
}

/// A length prefix far beyond the bytes that follow is a decode error, not an allocation of
/// that size: packed floats (field 6) announcing 2^40 bytes, and a nested final observation
/// (field 12) announcing u32::MAX bytes.
#[test]
fn lengths_beyond_the_message_are_decode_errors() {
    let mut packed = vec![0x32];
    packed.extend([0x80, 0x80, 0x80, 0x80, 0x80, 0x20]);
    packed.extend([0u8; 16]);
    assert!(pb::RolloutFragment::decode(packed.as_slice()).is_err());
    let mut nested = vec![0x62, 0xff, 0xff, 0xff, 0xff, 0x0f];
    nested.extend([0u8; 16]);
    assert!(pb::RolloutFragment::decode(nested.as_slice()).is_err());
}

/// Declared shapes at the wire's limits (u32::MAX envs and steps, whose product is close to
/// 2^64) with no data behind them are refused as bad shapes by the size limit.
#[test]
fn the_largest_declared_shapes_are_bad_shapes() {
    let m = pb::RolloutFragment {
        num_envs: u32::MAX,
        num_steps: u32::MAX,
        ..Default::default()
    };
    let f = fragment_from_pb(m).expect("representable");
    let err = f
        .validate(OBS_DIM, ACT_DIM, MAX_STEPS)
        .expect_err("too large");
    assert!(err.to_string().contains("exceed the limit"), "{err}");
}
