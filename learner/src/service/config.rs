//! The learner service's configuration ([`LearnerConfig`]) and the env it derives from the
//! training config ([`LearnerConfig::env`]); validated in one place.

use std::net::SocketAddr;
use std::path::PathBuf;
use std::time::Duration;

use stride_common::config::TrainConfig;
use stride_common::env::EnvConfig;

use super::admission::RateLimit;
use crate::error::Error;

/// Most env copies one actor may register; bounds the size of a fragment before its shape is
/// checked against the registration.
pub const MAX_ENVS_PER_ACTOR: u32 = 4096;

/// Steps per env in one rollout fragment unless configured otherwise.
pub const DEFAULT_FRAGMENT_STEPS: u32 = 256;

/// The policy lag limit unless configured otherwise: 0 keeps PPO on-policy (a fragment acted
/// by any older version is dropped). Why 0 is the default: docs/design-choices.md.
pub const DEFAULT_MAX_POLICY_LAG: u64 = 0;

/// Paths of the PEM certificate chain and private key the learner serves TLS with.
#[derive(Clone, Debug, PartialEq, Eq)]
pub struct TlsPaths {
    /// PEM certificate chain, leaf first.
    pub cert: PathBuf,
    /// PEM private key of the leaf certificate.
    pub key: PathBuf,
}

/// Preempting synchronous rounds (DD-PPO's preemption of stragglers): actors still act one
/// fragment per policy version and wait for the next, but the learner does not wait for every
/// actor. A round closes, and the update runs on what it holds, once fragments of the current
/// version hold `share` of what the round is owed (one fragment from each actor that is
/// streaming, or joining: registered within `deadline` and silent so far), once the PPO
/// batch is full (late fragments from previous versions, within the policy lag limit, count
/// there), or `deadline` after the round's first fragment arrived, whichever comes first. So
/// the batch follows the fleet: actors that join add to it, actors that leave stop being
/// waited for. A fragment that arrives after its
/// round closed is trained on in the next one with the stale-policy correction if it is within
/// the lag limit, and dropped and counted per actor otherwise. Not bit-reproducible: what a
/// round holds depends on arrival times.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Preemption {
    /// Share of the round's owed env steps that closes it once fresh samples hold it;
    /// 0 < share ≤ 1.
    pub share: f32,
    /// Longest a round stays open after its first fragment arrived; positive.
    pub deadline: Duration,
}

/// Everything the learner service needs. Build it with [`LearnerConfig::new`] and override
/// fields as needed; [`crate::service::serve`] validates it before binding anything.
#[derive(Clone, Debug, PartialEq)]
pub struct LearnerConfig {
    /// Address to listen on (used by [`crate::service::run`]; [`crate::service::serve`] takes a
    /// bound listener instead).
    pub listen: SocketAddr,
    /// The training run: env, PPO hyperparameters, batch size, step budget, seed.
    pub train: TrainConfig,
    /// Shared secret every Learner RPC must carry as `authorization: Bearer <token>`.
    pub token: String,
    /// Serve TLS with this certificate and key; plain-text HTTP/2 when absent.
    pub tls: Option<TlsPaths>,
    /// Fragments acted by a policy more than this many versions behind are dropped.
    pub max_policy_lag: u64,
    /// Fragments acted by an older policy whose estimated KL divergence from the current one
    /// exceeds this are dropped too ([`crate::ppo::Verdict::Diverged`]); `None` bounds only
    /// the lag.
    pub max_behaviour_kl: Option<f32>,
    /// Steps per env in one fragment, told to actors at registration; longer fragments are
    /// refused.
    pub fragment_steps: u32,
    /// Largest gRPC message, in bytes, the learner decodes or encodes.
    pub max_message_bytes: usize,
    /// Window over which steps per second are measured.
    pub status_window: Duration,
    /// Largest weights chunk, in bytes.
    pub weights_chunk_bytes: usize,
    /// Fragments that may wait for the update thread before uploads are slowed down.
    pub queue_fragments: usize,
    /// Env steps that may wait for the update thread before uploads are slowed down; `None`
    /// = one PPO batch of the training config. More lets actors run further ahead, and in
    /// asynchronous mode what they step ahead is older by the time it is trained on.
    pub queue_steps: Option<u32>,
    /// Interval of HTTP/2 keepalive pings.
    pub keepalive_interval: Duration,
    /// How long a keepalive ping may go unanswered before the connection is closed.
    pub keepalive_timeout: Duration,
    /// Most concurrent HTTP/2 streams per connection. A client that opens more is made to
    /// wait (a conforming HTTP/2 client such as tonic's queues the extra streams until one
    /// ends) or, if it ignores the advertised limit, has them reset with REFUSED_STREAM.
    pub max_concurrent_streams: u32,
    /// Per-actor rate limit: the env steps per second one actor may upload, sustained.
    /// Fragments beyond it are refused with RESOURCE_EXHAUSTED and counted as `rate_limited`.
    pub actor_steps_per_second: u64,
    /// Per-actor rate limit: how many whole fragments (registered envs × `fragment_steps`)
    /// an actor may upload at once above the sustained rate, e.g. after a pause.
    pub actor_burst_fragments: u32,
    /// The run directory (see [`crate::runs`]): config, metrics, TensorBoard events and
    /// checkpoints are written there, and a run found there is resumed. None keeps nothing
    /// on disk.
    pub run_dir: Option<PathBuf>,
    /// A fresh run (one the run directory does not resume) starts from this trained policy
    /// (a checkpoint, run directory or policy bundle; [`crate::runs::load_init`]) instead of
    /// a random one.
    pub init_from: Option<PathBuf>,
    /// With `init_from`: keep its optimiser's moments too, instead of a fresh optimiser.
    pub keep_optimizer: bool,
    /// Keep a periodic checkpoint every this many updates (besides `last` and `best`).
    pub checkpoint_every: u64,
    /// Threads of each PPO update (1, or 2 for the actor and the critic side by side; the
    /// weights are the same either way).
    pub learner_threads: usize,
    /// Synchronous, reproducible rounds: the learner owns `train.num_envs` env slots, hands
    /// slots to actors, waits for every slot's fragment of the current version and trains on
    /// them in slot order (see `worker`). Needs `fragment_steps == train.num_steps`.
    pub reproducible: bool,
    /// Preempting synchronous rounds instead (see [`Preemption`]); not with `reproducible`.
    /// Neither: asynchronous, actors step on without waiting for new versions.
    pub preempt: Option<Preemption>,
}

impl LearnerConfig {
    /// A configuration with the defaults: policy lag 0, 256-step fragments, 64 MiB messages,
    /// a 10 s status window, 1 MiB weight chunks, keepalive every 10 s with a 20 s timeout,
    /// and a per-actor limit of 1M env steps per second with bursts of 64 fragments, far
    /// above what one actor steps and about one learner core's ingest (the measurements are
    /// in docs/design-choices.md).
    pub fn new(listen: SocketAddr, train: TrainConfig, token: impl Into<String>) -> Self {
        Self {
            listen,
            train,
            token: token.into(),
            tls: None,
            max_policy_lag: DEFAULT_MAX_POLICY_LAG,
            max_behaviour_kl: None,
            fragment_steps: DEFAULT_FRAGMENT_STEPS,
            max_message_bytes: 64 << 20,
            status_window: Duration::from_secs(10),
            weights_chunk_bytes: 1 << 20,
            queue_fragments: 64,
            queue_steps: None,
            keepalive_interval: Duration::from_secs(10),
            keepalive_timeout: Duration::from_secs(20),
            max_concurrent_streams: 256,
            actor_steps_per_second: 1_000_000,
            actor_burst_fragments: 64,
            run_dir: None,
            init_from: None,
            keep_optimizer: false,
            checkpoint_every: 10,
            learner_threads: 1,
            reproducible: false,
            preempt: None,
        }
    }

    /// Whether actors wait for a new policy version after each fragment (reproducible or
    /// preempting rounds).
    pub fn synchronous(&self) -> bool {
        self.reproducible || self.preempt.is_some()
    }

    /// Checks every field; the error names the first offending one.
    pub fn validate(&self) -> Result<(), Error> {
        self.train.validate()?;
        if self.token.trim().is_empty() {
            return Err(invalid("token", "must not be empty".into()));
        }
        if self.token.chars().any(|c| !c.is_ascii_graphic()) {
            return Err(invalid(
                "token",
                "must be printable ASCII without spaces (it travels in an HTTP header)".into(),
            ));
        }
        if self.fragment_steps == 0 {
            return Err(invalid("fragment_steps", "must be at least 1".into()));
        }
        if self.reproducible && self.fragment_steps as usize != self.train.num_steps {
            return Err(invalid(
                "fragment_steps",
                format!(
                    "reproducible mode trains one round of fragments as one PPO batch, so \
                     fragment_steps ({}) must equal the config's num_steps ({})",
                    self.fragment_steps, self.train.num_steps
                ),
            ));
        }
        if let Some(p) = self.preempt {
            if self.reproducible {
                return Err(invalid(
                    "preempt",
                    "preempting rounds are not reproducible; choose one of the two".into(),
                ));
            }
            if !(p.share > 0.0 && p.share <= 1.0) {
                return Err(invalid(
                    "preempt.share",
                    format!("must be in (0, 1], got {}", p.share),
                ));
            }
            if p.deadline.is_zero() {
                return Err(invalid("preempt.deadline", "must be positive".into()));
            }
        }
        if self.reproducible && u32::try_from(self.train.num_envs).is_err() {
            return Err(invalid("num_envs", "too many env slots".into()));
        }
        if self.max_message_bytes < 1024 {
            return Err(invalid(
                "max_message_bytes",
                format!("must be at least 1024, got {}", self.max_message_bytes),
            ));
        }
        if self.weights_chunk_bytes == 0 || self.weights_chunk_bytes > self.max_message_bytes / 2 {
            return Err(invalid(
                "weights_chunk_bytes",
                format!(
                    "must be between 1 and half of max_message_bytes ({}), got {}",
                    self.max_message_bytes / 2,
                    self.weights_chunk_bytes
                ),
            ));
        }
        if self.checkpoint_every == 0 {
            return Err(invalid("checkpoint_every", "must be at least 1".into()));
        }
        if self.learner_threads == 0 {
            return Err(invalid("learner_threads", "must be at least 1".into()));
        }
        if self.queue_fragments == 0 {
            return Err(invalid("queue_fragments", "must be at least 1".into()));
        }
        if let Some(kl) = self.max_behaviour_kl
            && !(kl > 0.0 && kl.is_finite())
        {
            return Err(invalid(
                "max_behaviour_kl",
                format!("{kl} is not a positive number"),
            ));
        }
        if self.queue_steps == Some(0) {
            return Err(invalid("queue_steps", "must be at least 1".into()));
        }
        if self.status_window.is_zero() {
            return Err(invalid("status_window", "must be positive".into()));
        }
        if self.keepalive_interval.is_zero() || self.keepalive_timeout.is_zero() {
            return Err(invalid(
                "keepalive",
                "interval and timeout must be positive".into(),
            ));
        }
        if self.max_concurrent_streams == 0 {
            return Err(invalid(
                "max_concurrent_streams",
                "must be at least 1".into(),
            ));
        }
        if self.actor_steps_per_second == 0 {
            return Err(invalid(
                "actor_steps_per_second",
                "must be at least 1".into(),
            ));
        }
        if self.actor_burst_fragments == 0 {
            return Err(invalid(
                "actor_burst_fragments",
                "must be at least 1 (a whole fragment must fit in the bucket)".into(),
            ));
        }
        Ok(())
    }

    /// Env steps that may wait for the update thread: `queue_steps`, or one PPO batch.
    pub fn queue_steps(&self) -> u32 {
        self.queue_steps
            .unwrap_or_else(|| u32::try_from(self.train.batch_size()).unwrap_or(u32::MAX))
    }

    /// The per-actor rate limit admission enforces.
    pub fn rate_limit(&self) -> RateLimit {
        RateLimit {
            steps_per_second: self.actor_steps_per_second,
            burst_fragments: self.actor_burst_fragments,
        }
    }

    /// The environment actors step: the config's env with its own time limit.
    pub fn env(&self) -> EnvConfig {
        EnvConfig::new(self.train.env_id)
    }
}

fn invalid(field: &str, reason: String) -> Error {
    Error::Common(stride_common::Error::InvalidConfig {
        field: field.into(),
        reason,
    })
}

#[cfg(test)]
mod tests {
    use super::*;

    fn config() -> LearnerConfig {
        LearnerConfig::new(
            "127.0.0.1:0".parse().expect("address"),
            TrainConfig::default(),
            "secret",
        )
    }

    #[test]
    fn defaults_are_valid_and_bad_fields_are_named() {
        config().validate().expect("defaults");
        let mut c = config();
        c.token = String::new();
        assert!(
            c.validate()
                .expect_err("empty")
                .to_string()
                .contains("token")
        );
        let mut c = config();
        c.token = "two words".into();
        assert!(c.validate().is_err());
        let mut c = config();
        c.weights_chunk_bytes = c.max_message_bytes;
        assert!(c.validate().is_err());
        let mut c = config();
        c.fragment_steps = 0;
        assert!(c.validate().is_err());
        let mut c = config();
        c.reproducible = true;
        c.fragment_steps = c.train.num_steps as u32 + 1;
        let err = c.validate().expect_err("round != batch").to_string();
        assert!(
            err.contains("fragment_steps") && err.contains("num_steps"),
            "{err}"
        );
        c.fragment_steps = c.train.num_steps as u32;
        c.validate().expect("one round is one batch");
        let preempt = |share: f32, deadline_ms: u64| Preemption {
            share,
            deadline: Duration::from_millis(deadline_ms),
        };
        let mut c = config();
        c.preempt = Some(preempt(0.75, 5000));
        c.validate().expect("preempting rounds");
        assert!(c.synchronous());
        c.reproducible = true;
        assert!(c.validate().is_err(), "both kinds of rounds");
        for (share, ms, field) in [
            (0.0, 1, "preempt.share"),
            (1.5, 1, "preempt.share"),
            (f32::NAN, 1, "preempt.share"),
            (1.0, 0, "preempt.deadline"),
        ] {
            let mut c = config();
            c.preempt = Some(preempt(share, ms));
            let err = c.validate().expect_err("out of range").to_string();
            assert!(err.contains(field), "{err}");
        }
    }

    #[test]
    fn the_env_follows_the_env_id() {
        use stride_common::env::EnvId;
        let mut c = config();
        assert_eq!(
            (c.env().id, c.env().time_limit()),
            (EnvId::BipedalWalker, 1600)
        );
        c.train.env_id = EnvId::BipedalWalkerHardcore;
        assert_eq!(c.env().time_limit(), 2000);
        c.train.env_id = EnvId::LunarLanderContinuous;
        assert_eq!(c.env().time_limit(), 1000);
    }
}
