//! The learner connection: the channel (keepalives, TLS, limits), the bearer-token
//! interceptor, deadlines on unary calls, and what a registration reply means.

use std::future::Future;
use std::time::Duration;

use stride_common::env::EnvConfig;
use stride_proto::pb;
use stride_proto::pb::learner_client::LearnerClient;
use tonic::codec::CompressionEncoding;
use tonic::metadata::{Ascii, MetadataValue};
use tonic::service::Interceptor;
use tonic::service::interceptor::InterceptedService;
use tonic::transport::{Certificate, Channel, ClientTlsConfig, Endpoint};

use crate::config::ActorConfig;
use crate::error::ActorError;
use crate::stepper::StepperSettings;
use stride_common::sampler::SamplerSettings;

/// The generated client over a channel that carries the token on every call.
pub(crate) type Client = LearnerClient<InterceptedService<Channel, BearerToken>>;

/// Adds `authorization: Bearer <token>` to every request.
#[derive(Debug, Clone)]
pub(crate) struct BearerToken(MetadataValue<Ascii>);

impl BearerToken {
    pub(crate) fn new(token: &str) -> Result<Self, ActorError> {
        format!("Bearer {token}")
            .parse()
            .map(BearerToken)
            .map_err(|_| ActorError::InvalidConfig("token is not a valid header value".into()))
    }
}

impl Interceptor for BearerToken {
    fn call(
        &mut self,
        mut request: tonic::Request<()>,
    ) -> Result<tonic::Request<()>, tonic::Status> {
        request
            .metadata_mut()
            .insert("authorization", self.0.clone());
        Ok(request)
    }
}

/// Everything needed to open a channel, prepared once (the CA file is read at start-up).
#[derive(Debug, Clone)]
pub(crate) struct Connector {
    endpoint: Endpoint,
    token: BearerToken,
    url: String,
    connect_timeout: Duration,
    max_message_bytes: usize,
    zstd: bool,
}

impl Connector {
    /// Builds the endpoint from a validated config; `ca_pem` is the CA certificate for TLS.
    pub(crate) fn new(config: &ActorConfig, ca_pem: Option<Vec<u8>>) -> Result<Self, ActorError> {
        let url = config.learner_url.clone();
        let mut endpoint = Endpoint::from_shared(url.clone())
            .map_err(|e| ActorError::InvalidConfig(format!("learner_url `{url}`: {e}")))?
            .connect_timeout(config.connect_timeout)
            .tcp_nodelay(true)
            .http2_keep_alive_interval(config.keepalive_interval)
            .keep_alive_timeout(config.keepalive_timeout)
            .keep_alive_while_idle(true);
        if let Some(pem) = ca_pem {
            let mut tls = ClientTlsConfig::new()
                .ca_certificate(Certificate::from_pem(pem))
                .timeout(config.connect_timeout);
            if let Some(domain) = &config.tls_domain {
                tls = tls.domain_name(domain.clone());
            }
            endpoint = endpoint
                .tls_config(tls)
                .map_err(|e| ActorError::connect(&url, &e))?;
        }
        Ok(Self {
            endpoint,
            token: BearerToken::new(&config.token)?,
            url,
            connect_timeout: config.connect_timeout,
            max_message_bytes: config.max_message_bytes,
            zstd: config.zstd,
        })
    }

    /// Opens a channel (explicit message limits, zstd both ways if configured) within the
    /// connect timeout.
    pub(crate) async fn connect(&self) -> Result<Client, ActorError> {
        // The endpoint's own timeout covers TCP; this one also bounds DNS and TLS.
        let channel = tokio::time::timeout(self.connect_timeout * 2, self.endpoint.connect())
            .await
            .map_err(|_| ActorError::Deadline {
                call: "connect",
                after: self.connect_timeout * 2,
            })?
            .map_err(|e| ActorError::connect(&self.url, &e))?;
        let client = LearnerClient::with_interceptor(channel, self.token.clone())
            .max_decoding_message_size(self.max_message_bytes)
            .max_encoding_message_size(self.max_message_bytes);
        Ok(if self.zstd {
            client
                .send_compressed(CompressionEncoding::Zstd)
                .accept_compressed(CompressionEncoding::Zstd)
        } else {
            client
        })
    }
}

/// A request whose deadline travels to the learner (`grpc-timeout`).
pub(crate) fn with_deadline<T>(message: T, deadline: Duration) -> tonic::Request<T> {
    let mut request = tonic::Request::new(message);
    request.set_timeout(deadline);
    request
}

/// Awaits a call under `deadline` on this side too, so a learner that never answers cannot
/// hang the actor.
pub(crate) async fn within<T>(
    call: &'static str,
    deadline: Duration,
    fut: impl Future<Output = Result<tonic::Response<T>, tonic::Status>>,
) -> Result<T, ActorError> {
    match tokio::time::timeout(deadline, fut).await {
        Ok(Ok(response)) => Ok(response.into_inner()),
        Ok(Err(status)) if status.code() == tonic::Code::DeadlineExceeded => {
            Err(ActorError::Deadline {
                call,
                after: deadline,
            })
        }
        Ok(Err(status)) => Err(ActorError::rpc(call, status)),
        Err(_) => Err(ActorError::Deadline {
            call,
            after: deadline,
        }),
    }
}

/// What the learner assigned in a registration, checked against what this actor can run.
#[derive(Debug, Clone, PartialEq)]
pub(crate) struct Registration {
    /// The env id, for logs.
    pub(crate) env_id: String,
    /// Whether the learner runs reproducible rounds (its env slots are this actor's columns).
    pub(crate) reproducible: bool,
    /// Whether the learner runs synchronous rounds (reproducible or preempting): after each
    /// fragment the actor waits for a newer policy version.
    pub(crate) synchronous: bool,
    /// The stepper's settings.
    pub(crate) stepper: StepperSettings,
}

impl Registration {
    pub(crate) fn from_reply(reply: pb::RegisterReply) -> Result<Self, ActorError> {
        let bad = |msg: String| Err(ActorError::UnsupportedRegistration(msg));
        let Some(env) = reply.env else {
            return bad("the reply has no env spec".into());
        };
        let env = match EnvConfig::try_from(&env) {
            Ok(env) => env,
            Err(e) => return bad(e.to_string()),
        };
        let fragment_steps = reply.rollout.map_or(0, |r| r.fragment_steps) as usize;
        if fragment_steps == 0 {
            return bad("fragment_steps is 0 (or rollout settings are missing)".into());
        }
        let num_envs = reply.num_envs as usize;
        if num_envs == 0 {
            return bad("the learner assigned 0 envs".into());
        }
        if reply.reproducible && reply.slots.len() != num_envs {
            return bad(format!(
                "{} slots for {num_envs} envs in reproducible mode",
                reply.slots.len()
            ));
        }
        if reply.reproducible && reply.slots.iter().any(|&s| s >= reply.slot_count) {
            return bad(format!(
                "slots {:?} out of range for a run of {} slots",
                reply.slots, reply.slot_count
            ));
        }
        if u128::from(reply.seed_start) + u128::from(reply.seed_count) > u128::from(u64::MAX) + 1
            || reply.seed_count < num_envs as u64
        {
            return bad(format!(
                "seed range [{}, +{}) does not hold one seed per env or overflows",
                reply.seed_start, reply.seed_count
            ));
        }
        Ok(Self {
            env_id: env.id.name().to_owned(),
            reproducible: reply.reproducible,
            synchronous: reply.synchronous || reply.reproducible,
            stepper: StepperSettings {
                env,
                sampler: SamplerSettings {
                    actor_id: reply.actor_id,
                    num_envs,
                    fragment_steps,
                    seed_start: reply.seed_start,
                    seed_count: reply.seed_count,
                    sampling_seed: reply.sampling_seed,
                    slots: if reply.reproducible {
                        reply.slots
                    } else {
                        Vec::new()
                    },
                    slot_count: u64::from(reply.slot_count),
                },
            },
        })
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn reply() -> pb::RegisterReply {
        pb::RegisterReply {
            actor_id: 4,
            env: Some(pb::EnvSpec {
                env_id: "BipedalWalkerHardcore-v3".into(),
                max_episode_steps: 2000,
                obs_dim: 24,
                act_dim: 4,
            }),
            rollout: Some(pb::RolloutSettings {
                fragment_steps: 64,
                max_policy_lag: 2,
            }),
            seed_start: 1 << 32,
            seed_count: 1 << 32,
            slots: vec![],
            reproducible: false,
            num_envs: 3,
            sampling_seed: 99,
            slot_count: 0,
            synchronous: false,
        }
    }

    #[test]
    fn a_reply_becomes_stepper_settings() {
        let r = Registration::from_reply(reply()).expect("supported");
        let (env, s) = (&r.stepper.env, &r.stepper.sampler);
        assert_eq!((s.actor_id, s.num_envs, s.fragment_steps), (4, 3, 64));
        assert_eq!((s.seed_start, s.sampling_seed), (1 << 32, 99));
        assert_eq!(env.id, stride_common::env::EnvId::BipedalWalkerHardcore);
        assert_eq!(env.time_limit(), 2000);
        assert!(!r.reproducible && !r.synchronous && s.slots.is_empty());
        let preempting = pb::RegisterReply {
            synchronous: true,
            ..reply()
        };
        let r = Registration::from_reply(preempting).expect("supported");
        assert!(r.synchronous && !r.reproducible && r.stepper.sampler.slots.is_empty());
    }

    #[test]
    fn unsupported_replies_say_why() {
        let why = |edit: fn(&mut pb::RegisterReply)| {
            let mut r = reply();
            edit(&mut r);
            match Registration::from_reply(r) {
                Err(ActorError::UnsupportedRegistration(m)) => m,
                other => panic!("expected a refusal, got {other:?}"),
            }
        };
        assert!(why(|r| r.env = None).contains("no env spec"));
        assert!(
            why(|r| r.env.as_mut().expect("env").env_id = "Pendulum-v1".into())
                .contains("Pendulum")
        );
        assert!(why(|r| r.env.as_mut().expect("env").obs_dim = 25).contains("says 25 and 4"));
        assert!(why(|r| r.rollout = None).contains("fragment_steps"));
        assert!(why(|r| r.num_envs = 0).contains("0 envs"));
        assert!(why(|r| r.seed_count = 2).contains("seed range"));
        assert!(why(|r| r.seed_start = u64::MAX).contains("overflows"));
        assert!(why(|r| r.reproducible = true).contains("slots"));
        assert!(
            why(|r| {
                r.reproducible = true;
                r.slots = vec![0, 1, 6];
                r.slot_count = 6;
            })
            .contains("out of range")
        );
    }

    #[test]
    fn the_token_travels_as_a_bearer_header() {
        let mut t = BearerToken::new("s3cret").expect("ascii");
        let r = t.call(tonic::Request::new(())).expect("never refuses");
        assert_eq!(
            r.metadata().get("authorization").map(|v| v.to_str().ok()),
            Some(Some("Bearer s3cret"))
        );
    }
}
