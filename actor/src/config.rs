//! [`ActorConfig`]: everything an actor needs to find, authenticate to and follow a learner,
//! validated in one place.

use std::path::PathBuf;
use std::time::Duration;

use crate::backoff::BackoffConfig;
use crate::error::ActorError;

/// How to run one actor. Build it with [`ActorConfig::new`] and override fields as needed;
/// [`crate::run`] validates it before doing anything.
#[derive(Debug, Clone, PartialEq)]
pub struct ActorConfig {
    /// The learner's gRPC URL, `http://host:port` (or `https://` together with `ca_cert`).
    pub learner_url: String,
    /// The shared token, sent as `authorization: Bearer <token>` on every call.
    pub token: String,
    /// Env copies to step (the learner may override it in reproducible mode).
    pub num_envs: usize,
    /// A human-readable name shown in the learner's status, e.g. `host-3/pid-812`.
    pub name: String,
    /// PEM file of the CA that signed the learner's certificate; enables TLS.
    pub ca_cert: Option<PathBuf>,
    /// The name to check the learner's certificate against, when it differs from the URL's
    /// host (e.g. connecting by IP address).
    pub tls_domain: Option<String>,
    /// Limit on opening the connection (TCP and TLS).
    pub connect_timeout: Duration,
    /// Deadline of the unary calls made while joining (`GetInfo`, `Register`) and for the
    /// learner to start answering `SubscribeWeights`.
    pub rpc_timeout: Duration,
    /// Deadline of `Deregister`, kept short so that shutdown stays quick.
    pub deregister_timeout: Duration,
    /// On shutdown, how long to wait for the learner to acknowledge the fragments already
    /// queued before giving up on them.
    pub shutdown_grace: Duration,
    /// Interval of HTTP/2 keepalive pings on the channel (they detect a dead learner during
    /// long streams).
    pub keepalive_interval: Duration,
    /// How long a keepalive ping may go unanswered before the connection counts as dead.
    pub keepalive_timeout: Duration,
    /// Delays between reconnection attempts.
    pub backoff: BackoffConfig,
    /// Seed of the backoff jitter. It is mixed with `name` (see
    /// [`ActorConfig::backoff_seed`]), so actors with distinct names spread out their retries
    /// even when all leave this at its default of 0.
    pub jitter_seed: u64,
    /// Return [`ActorError::GaveUp`] once no session has made progress for this long; `None`
    /// retries until shutdown.
    pub give_up_after: Option<Duration>,
    /// Largest gRPC message sent or received, bytes.
    pub max_message_bytes: usize,
    /// Finished fragments buffered between the stepping thread and the upload stream. Small,
    /// so that a slow learner slows the actor down instead of piling up stale experience.
    pub fragment_queue: usize,
    /// Sleep this long after every env step: an artificially slow actor, for testing how the
    /// learner treats one. Zero in normal use.
    pub step_delay: Duration,
    /// Compress messages with zstd both ways (rollout uploads and weight broadcasts). Off by
    /// default: it pays only on links too thin for the uncompressed stream
    /// (docs/design-choices.md).
    pub zstd: bool,
}

impl ActorConfig {
    /// A configuration with the defaults: 8 envs, 5 s connect timeout, 10 s call deadline,
    /// 2 s deregistration deadline and shutdown grace, keepalive every 10 s (20 s timeout),
    /// backoff 100 ms doubling to 5 s, retry forever, 64 MiB messages, 2 queued fragments, no
    /// compression.
    pub fn new(learner_url: impl Into<String>, token: impl Into<String>) -> Self {
        Self {
            learner_url: learner_url.into(),
            token: token.into(),
            num_envs: 8,
            name: String::from("actor"),
            ca_cert: None,
            tls_domain: None,
            connect_timeout: Duration::from_secs(5),
            rpc_timeout: Duration::from_secs(10),
            deregister_timeout: Duration::from_secs(2),
            shutdown_grace: Duration::from_secs(2),
            keepalive_interval: Duration::from_secs(10),
            keepalive_timeout: Duration::from_secs(20),
            backoff: BackoffConfig::default(),
            jitter_seed: 0,
            give_up_after: None,
            max_message_bytes: 64 << 20,
            fragment_queue: 2,
            step_delay: Duration::ZERO,
            zstd: false,
        }
    }

    /// The seed the backoff jitter actually uses: `jitter_seed` mixed with an FNV-1a hash of
    /// `name`, so it is a function of the config and differs between differently named actors.
    pub fn backoff_seed(&self) -> u64 {
        let hash = self.name.bytes().fold(0xcbf2_9ce4_8422_2325u64, |h, b| {
            (h ^ u64::from(b)).wrapping_mul(0x0100_0000_01b3)
        });
        self.jitter_seed ^ hash
    }

    /// Checks every field; the error names the first bad one.
    pub fn validate(&self) -> Result<(), ActorError> {
        let bad = |msg: String| Err(ActorError::InvalidConfig(msg));
        let url = self.learner_url.as_str();
        let https = url.starts_with("https://");
        if !https && !url.starts_with("http://") {
            return bad(format!(
                "learner_url `{url}` must start with http:// or https://"
            ));
        }
        if https && self.ca_cert.is_none() {
            return bad(format!(
                "learner_url `{url}` uses https, which needs ca_cert (the CA's PEM file)"
            ));
        }
        if !https && self.ca_cert.is_some() {
            return bad(format!(
                "ca_cert is set but learner_url `{url}` is plain http; use https://"
            ));
        }
        if self.token.is_empty() {
            return bad("token is empty; the learner requires one".into());
        }
        if self
            .token
            .bytes()
            .any(|b| !(0x20..0x7f).contains(&b) || b == b' ')
        {
            return bad("token must be printable ASCII without spaces".into());
        }
        if self.num_envs == 0 {
            return bad("num_envs must be at least 1".into());
        }
        if self.fragment_queue == 0 {
            return bad("fragment_queue must be at least 1".into());
        }
        for (name, d) in [
            ("connect_timeout", self.connect_timeout),
            ("rpc_timeout", self.rpc_timeout),
            ("deregister_timeout", self.deregister_timeout),
            ("keepalive_interval", self.keepalive_interval),
            ("keepalive_timeout", self.keepalive_timeout),
        ] {
            if d.is_zero() {
                return bad(format!("{name} must be positive"));
            }
        }
        if self.max_message_bytes < 1024 {
            return bad(format!(
                "max_message_bytes {} is too small for any fragment",
                self.max_message_bytes
            ));
        }
        self.backoff.validate()
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn problem(edit: impl FnOnce(&mut ActorConfig)) -> String {
        let mut c = ActorConfig::new("http://127.0.0.1:1", "secret");
        edit(&mut c);
        match c.validate() {
            Err(ActorError::InvalidConfig(m)) => m,
            other => panic!("expected InvalidConfig, got {other:?}"),
        }
    }

    #[test]
    fn defaults_are_valid_and_each_bad_field_is_named() {
        assert!(
            ActorConfig::new("http://127.0.0.1:50051", "t")
                .validate()
                .is_ok()
        );
        assert!(problem(|c| c.learner_url = "127.0.0.1:1".into()).contains("http://"));
        assert!(problem(|c| c.learner_url = "https://h:1".into()).contains("ca_cert"));
        assert!(problem(|c| c.ca_cert = Some("ca.pem".into())).contains("plain http"));
        assert!(problem(|c| c.token.clear()).contains("token is empty"));
        assert!(problem(|c| c.token = "a b".into()).contains("printable ASCII"));
        assert!(problem(|c| c.num_envs = 0).contains("num_envs"));
        assert!(problem(|c| c.rpc_timeout = Duration::ZERO).contains("rpc_timeout"));
        assert!(problem(|c| c.backoff.initial = Duration::ZERO).contains("backoff"));
    }

    #[test]
    fn differently_named_actors_jitter_differently() {
        let named = |name: &str| ActorConfig {
            name: name.into(),
            ..ActorConfig::new("http://127.0.0.1:1", "t")
        };
        assert_eq!(
            named("h/pid-1").backoff_seed(),
            named("h/pid-1").backoff_seed()
        );
        assert_ne!(
            named("h/pid-1").backoff_seed(),
            named("h/pid-2").backoff_seed()
        );
    }
}
