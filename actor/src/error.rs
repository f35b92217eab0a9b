//! [`ActorError`], the crate's one error type, and which errors end the actor for good.

use std::time::Duration;

use stride_common::env::EnvError;
use stride_common::rollout::FragmentError;
use tonic::Code;

/// Everything that can go wrong in an actor. [`ActorError::is_fatal`] tells the reconnect loop
/// whether trying again could help.
#[derive(Debug, thiserror::Error)]
pub enum ActorError {
    /// A configuration value is unusable; the message names the field.
    #[error("invalid actor config: {0}")]
    InvalidConfig(String),
    /// A file named in the configuration (the CA certificate) cannot be read.
    #[error("cannot read {path}: {source}")]
    Io {
        /// The file.
        path: std::path::PathBuf,
        /// Why it could not be read.
        source: std::io::Error,
    },
    /// The channel to the learner could not be set up or connected.
    #[error("cannot connect to the learner at {url}: {reason}")]
    Connect {
        /// The learner's URL.
        url: String,
        /// The transport's reason with its causes (tonic's own message is only "transport
        /// error"; the cause says refused, unreachable, or which certificate check failed).
        reason: String,
    },
    /// A call to the learner returned an error status (boxed: `Status` is large).
    #[error("{call} failed: {status}")]
    Rpc {
        /// The RPC, e.g. `Register`.
        call: &'static str,
        /// The status the learner (or the transport) returned.
        status: Box<tonic::Status>,
    },
    /// A call to the learner did not finish within its deadline.
    #[error("{call} did not answer within {after:?}")]
    Deadline {
        /// The RPC, or `connect`.
        call: &'static str,
        /// The deadline.
        after: Duration,
    },
    /// The learner speaks another version of the contract.
    #[error("the learner speaks protocol version {theirs}, this actor speaks {ours}")]
    ProtocolMismatch {
        /// This crate's `stride_proto::PROTOCOL_VERSION`.
        ours: u32,
        /// What the learner reported.
        theirs: u32,
    },
    /// The learner's registration reply describes an environment or settings this actor cannot
    /// run (unknown env id, other observation or action sizes, zero fragment steps, ...).
    #[error("unsupported registration: {0}")]
    UnsupportedRegistration(String),
    /// The learner ended a stream that should stay open (the weight stream, or the rollout
    /// upload before the actor finished it).
    #[error("the learner closed the {0} stream")]
    StreamEnded(&'static str),
    /// Weight chunks arrived out of order or a bundle does not decode.
    #[error("bad weights from the learner: {0}")]
    BadWeights(String),
    /// A decoded policy does not fit the environment (observation or action width).
    #[error("the learner's policy does not fit the environment: {0}")]
    IncompatiblePolicy(String),
    /// The policy maths refused its input (a shape mismatch).
    #[error("policy: {0}")]
    Policy(stride_common::Error),
    /// The environment refused a step (e.g. the policy produced a non-finite action).
    #[error("environment: {0}")]
    Env(#[from] EnvError),
    /// A fragment the actor built is malformed; it is never sent.
    #[error("fragment: {0}")]
    Fragment(#[from] FragmentError),
    /// Every seed the learner assigned has been used; the actor registers again for new ones.
    #[error("the assigned seed range [{start}, {end}) is used up")]
    SeedsExhausted {
        /// First seed of the range.
        start: u64,
        /// One past the last seed.
        end: u128,
    },
    /// The stepping thread could not be started or ended abnormally.
    #[error("stepping thread: {0}")]
    Stepper(String),
    /// No session made progress for longer than the configured limit.
    #[error("gave up after {after:?} without reaching the learner; last error: {last}")]
    GaveUp {
        /// The configured limit.
        after: Duration,
        /// The last error seen.
        last: String,
    },
}

impl From<stride_common::Error> for ActorError {
    /// The sampler's errors keep their meaning: a policy that does not fit, a used-up seed
    /// range, settings the registration should not have held, a refused step, a malformed
    /// fragment; anything else is the policy maths refusing its input.
    fn from(e: stride_common::Error) -> Self {
        use stride_common::Error as E;
        match e {
            E::IncompatiblePolicy(m) => ActorError::IncompatiblePolicy(m),
            E::SeedsExhausted { start, end } => ActorError::SeedsExhausted { start, end },
            E::BadSettings(m) => ActorError::UnsupportedRegistration(m),
            E::Env(e) => ActorError::Env(e),
            E::Fragment(e) => ActorError::Fragment(e),
            other => ActorError::Policy(other),
        }
    }
}

impl ActorError {
    /// Wraps a transport error, keeping its chain of causes in the message.
    pub fn connect(url: &str, error: &tonic::transport::Error) -> Self {
        let mut reason = error.to_string();
        let mut cause = std::error::Error::source(error);
        while let Some(c) = cause {
            reason.push_str(": ");
            reason.push_str(&c.to_string());
            cause = c.source();
        }
        ActorError::Connect {
            url: url.to_owned(),
            reason,
        }
    }

    /// Wraps a status returned by `call`.
    pub fn rpc(call: &'static str, status: tonic::Status) -> Self {
        ActorError::Rpc {
            call,
            status: Box::new(status),
        }
    }

    /// Whether the learner refused a fragment because its run reached the step budget
    /// (OUT_OF_RANGE on PushRollouts): the actor's work is done.
    pub fn is_training_finished(&self) -> bool {
        matches!(self, ActorError::Rpc { call: "PushRollouts", status } if status.code() == Code::OutOfRange)
    }

    /// Whether retrying cannot help: bad configuration, a refused token, a contract or
    /// environment mismatch. Everything else (unreachable learner, broken streams, deadlines,
    /// rejected fragments) is answered by reconnecting and registering again.
    pub fn is_fatal(&self) -> bool {
        match self {
            ActorError::InvalidConfig(_)
            | ActorError::Io { .. }
            | ActorError::ProtocolMismatch { .. }
            | ActorError::UnsupportedRegistration(_)
            | ActorError::IncompatiblePolicy(_)
            | ActorError::GaveUp { .. } => true,
            ActorError::Rpc { call, status } => match status.code() {
                Code::Unauthenticated | Code::PermissionDenied | Code::Unimplemented => true,
                // The learner refuses this actor's request itself (protocol version, env
                // count): asking again gets the same answer.
                Code::FailedPrecondition | Code::InvalidArgument => {
                    matches!(*call, "GetInfo" | "Register")
                }
                _ => false,
            },
            _ => false,
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn only_permanent_problems_are_fatal() {
        let rpc = |call, code| ActorError::rpc(call, tonic::Status::new(code, "x"));
        assert!(rpc("PushRollouts", Code::Unauthenticated).is_fatal());
        assert!(rpc("Register", Code::FailedPrecondition).is_fatal());
        assert!(!rpc("PushRollouts", Code::FailedPrecondition).is_fatal());
        assert!(!rpc("PushRollouts", Code::InvalidArgument).is_fatal());
        assert!(!rpc("Register", Code::Unavailable).is_fatal());
        assert!(!rpc("SubscribeWeights", Code::Internal).is_fatal());
        assert!(ActorError::ProtocolMismatch { ours: 1, theirs: 2 }.is_fatal());
        assert!(rpc("PushRollouts", Code::OutOfRange).is_training_finished());
        assert!(!rpc("PushRollouts", Code::Unavailable).is_training_finished());
        assert!(!rpc("Register", Code::OutOfRange).is_training_finished());
        assert!(!ActorError::StreamEnded("weights").is_fatal());
        assert!(
            !ActorError::Deadline {
                call: "Register",
                after: Duration::from_secs(1)
            }
            .is_fatal()
        );
    }
}
