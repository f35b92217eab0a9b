//! Why the learner refuses a request ([`Rejection`]), the one place where that becomes a
//! `tonic::Status`, and the per-reason counters ([`RejectionCounts`]) shown in status.

use stride_common::rollout::FragmentError;
use tonic::{Code, Status};

/// A refused request. Every variant's message says what was wrong and what to do about it.
#[derive(Clone, Debug, PartialEq, Eq, thiserror::Error)]
pub enum Rejection {
    /// Arrays whose lengths do not fit the declared shape, or a fragment that does not fit
    /// its actor's registration.
    #[error("fragment has a bad shape: {0}")]
    BadShape(String),
    /// NaN or infinite values.
    #[error("fragment has a non-finite value: {0}; fix the actor's environment or policy")]
    NonFinite(String),
    /// An actor id the learner never assigned (or that deregistered).
    #[error(
        "actor id {0} is not registered with this learner (it may have restarted); call Register again"
    )]
    UnknownActor(u64),
    /// A policy version newer than the learner's.
    #[error(
        "fragment of actor {actor} claims policy version {version}, but the learner is at version {current}; tag fragments with the version of the weights received"
    )]
    FutureVersion {
        /// Sending actor.
        actor: u64,
        /// Version in the fragment.
        version: u64,
        /// The learner's version.
        current: u64,
    },
    /// A fragment sequence number that repeats or skips one.
    #[error(
        "fragment of actor {actor} has sequence {got}, expected {expected} (sequences run 0, 1, 2, ... without gaps or repeats); re-register to start a new sequence"
    )]
    BadSequence {
        /// Sending actor.
        actor: u64,
        /// Sequence in the fragment.
        got: u64,
        /// The sequence the learner expects next.
        expected: u64,
    },
    /// A message over the size limit.
    #[error("message too large: {0}; send shorter fragments (fewer steps or envs per fragment)")]
    Oversized(String),
    /// An actor uploading env steps faster than the per-actor limit (a token bucket, see
    /// [`super::admission::RateLimit`]) allows.
    #[error(
        "actor {actor} is over the learner's per-actor rate limit of {steps_per_second} env steps per second (bursts of up to {burst_steps} steps); send fragments more slowly"
    )]
    RateLimited {
        /// Sending actor.
        actor: u64,
        /// The sustained rate allowed.
        steps_per_second: u64,
        /// The most env steps allowed at once after a pause.
        burst_steps: u64,
    },
    /// A call without the right token.
    #[error("{0}")]
    Unauthenticated(&'static str),
    /// An actor speaking another contract version.
    #[error(
        "protocol version {got} is not supported; this learner speaks stride.v1 (protocol version {supported})"
    )]
    WrongProtocol {
        /// The version the client speaks.
        got: u32,
        /// The version the learner speaks.
        supported: u32,
    },
    /// Any other invalid request field (env count, undecodable message, ...).
    #[error("invalid request: {0}")]
    Invalid(String),
    /// The run reached its step budget; no more rollouts are needed.
    #[error("training finished: the run reached its budget of {0} env steps; stop this actor")]
    Finished(u64),
    /// The learner is shutting down.
    #[error("the learner is shutting down; reconnect later")]
    ShuttingDown,
    /// Reproducible mode: every env slot is already held by an actor.
    #[error(
        "all {0} env slots of this reproducible run are held by other actors; no more actors can join"
    )]
    NoSlots(u32),
}

impl From<FragmentError> for Rejection {
    fn from(e: FragmentError) -> Self {
        match e {
            FragmentError::BadShape(m) => Rejection::BadShape(m),
            FragmentError::NonFinite(m) => Rejection::NonFinite(m),
        }
    }
}

impl Rejection {
    /// Recognises the transport's own refusals of a streamed message: tonic reports a message
    /// over `max_decoding_message_size` as OUT_OF_RANGE ("too large") before decompression
    /// and RESOURCE_EXHAUSTED after it, and an undecodable one as INTERNAL. Anything else (a
    /// client that went away, a reset stream) is not a rejection.
    pub fn from_transport(status: &Status) -> Option<Self> {
        let msg = status.message();
        match status.code() {
            Code::OutOfRange if msg.contains("too large") => Some(Rejection::Oversized(msg.into())),
            Code::ResourceExhausted => Some(Rejection::Oversized(msg.into())),
            Code::Internal if msg.contains("decode") || msg.contains("decompress") => {
                Some(Rejection::Invalid(format!("undecodable message: {msg}")))
            }
            _ => None,
        }
    }

    /// The gRPC code of this rejection.
    pub fn code(&self) -> Code {
        match self {
            Rejection::BadShape(_) | Rejection::NonFinite(_) | Rejection::Invalid(_) => {
                Code::InvalidArgument
            }
            Rejection::UnknownActor(_)
            | Rejection::FutureVersion { .. }
            | Rejection::BadSequence { .. }
            | Rejection::WrongProtocol { .. }
            | Rejection::NoSlots(_) => Code::FailedPrecondition,
            Rejection::Oversized(_) | Rejection::RateLimited { .. } => Code::ResourceExhausted,
            Rejection::Unauthenticated(_) => Code::Unauthenticated,
            Rejection::Finished(_) => Code::OutOfRange,
            Rejection::ShuttingDown => Code::Unavailable,
        }
    }
}

/// The one conversion of the service's refusals into gRPC statuses.
impl From<Rejection> for Status {
    fn from(r: Rejection) -> Self {
        Status::new(r.code(), r.to_string())
    }
}

/// Rejected requests by reason; mirrors `stride.v1.RejectionCounts`.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq)]
pub struct RejectionCounts {
    /// Arrays whose lengths do not match the declared shape.
    pub bad_shape: u64,
    /// NaN or infinite values.
    pub non_finite: u64,
    /// Actor ids the learner did not assign.
    pub unknown_actor: u64,
    /// Policy versions newer than the learner's.
    pub future_version: u64,
    /// Sequence numbers out of order or repeated.
    pub bad_sequence: u64,
    /// Messages over the size limit.
    pub oversized: u64,
    /// Calls without the right token.
    pub unauthenticated: u64,
    /// Other invalid requests (protocol version, field values, undecodable messages).
    pub other: u64,
    /// Fragments over their actor's rate limit.
    pub rate_limited: u64,
}

impl RejectionCounts {
    /// Counts one rejection under its reason. Refusals that are not the client's fault
    /// (training finished, shutting down) are not counted.
    pub fn count(&mut self, r: &Rejection) {
        let slot = match r {
            Rejection::BadShape(_) => &mut self.bad_shape,
            Rejection::NonFinite(_) => &mut self.non_finite,
            Rejection::UnknownActor(_) => &mut self.unknown_actor,
            Rejection::FutureVersion { .. } => &mut self.future_version,
            Rejection::BadSequence { .. } => &mut self.bad_sequence,
            Rejection::Oversized(_) => &mut self.oversized,
            Rejection::RateLimited { .. } => &mut self.rate_limited,
            Rejection::Unauthenticated(_) => &mut self.unauthenticated,
            Rejection::WrongProtocol { .. } | Rejection::Invalid(_) | Rejection::NoSlots(_) => {
                &mut self.other
            }
            Rejection::Finished(_) | Rejection::ShuttingDown => return,
        };
        *slot += 1;
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn each_rejection_has_its_code_and_counter() {
        let cases = [
            (Rejection::BadShape("x".into()), Code::InvalidArgument),
            (Rejection::NonFinite("x".into()), Code::InvalidArgument),
            (Rejection::UnknownActor(9), Code::FailedPrecondition),
            (
                Rejection::FutureVersion {
                    actor: 1,
                    version: 5,
                    current: 2,
                },
                Code::FailedPrecondition,
            ),
            (
                Rejection::BadSequence {
                    actor: 1,
                    got: 3,
                    expected: 2,
                },
                Code::FailedPrecondition,
            ),
            (Rejection::Oversized("x".into()), Code::ResourceExhausted),
            (
                Rejection::RateLimited {
                    actor: 1,
                    steps_per_second: 100,
                    burst_steps: 10,
                },
                Code::ResourceExhausted,
            ),
            (Rejection::Unauthenticated("no"), Code::Unauthenticated),
            (
                Rejection::WrongProtocol {
                    got: 2,
                    supported: 1,
                },
                Code::FailedPrecondition,
            ),
            (Rejection::Invalid("x".into()), Code::InvalidArgument),
        ];
        let mut counts = RejectionCounts::default();
        for (r, code) in cases {
            assert_eq!(Status::from(r.clone()).code(), code, "{r}");
            counts.count(&r);
        }
        let want = RejectionCounts {
            bad_shape: 1,
            non_finite: 1,
            unknown_actor: 1,
            future_version: 1,
            bad_sequence: 1,
            oversized: 1,
            unauthenticated: 1,
            other: 2,
            rate_limited: 1,
        };
        assert_eq!(counts, want);
        counts.count(&Rejection::Finished(10));
        counts.count(&Rejection::ShuttingDown);
        assert_eq!(
            counts, want,
            "refusals that are not the client's fault are not counted"
        );
    }

    #[test]
    fn messages_say_what_to_do() {
        let s = Status::from(Rejection::BadSequence {
            actor: 4,
            got: 7,
            expected: 5,
        });
        assert!(
            s.message().contains("sequence 7, expected 5"),
            "{}",
            s.message()
        );
        let s = Status::from(Rejection::UnknownActor(12));
        assert!(s.message().contains("call Register again"));
    }

    #[test]
    fn transport_refusals_are_recognised() {
        let big = Status::out_of_range(
            "Error, decoded message length too large: found 99 bytes, the limit is: 10 bytes",
        );
        assert!(matches!(
            Rejection::from_transport(&big),
            Some(Rejection::Oversized(_))
        ));
        let inflated = Status::resource_exhausted(
            "Error decompressing: size limit, of 10 bytes, exceeded while decompressing message",
        );
        assert!(matches!(
            Rejection::from_transport(&inflated),
            Some(Rejection::Oversized(_))
        ));
        assert_eq!(
            Rejection::from_transport(&Status::cancelled("client went away")),
            None
        );
    }
}
