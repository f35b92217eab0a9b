//! The learner's gRPC service: actors register, follow the weights and upload rollouts; the
//! update thread turns them into PPO updates; operators query status.
//!
//! Layout:
//! - [`config`]: [`LearnerConfig`] (listen address, training config, token, TLS, limits) and
//!   the env spec.
//! - [`reject`]: [`Rejection`], why a request is refused, its one conversion to a gRPC status,
//!   and the per-reason counters.
//! - [`board`]: the books: registered actors and the run's counters.
//! - [`admission`]: what a fragment must pass (actor, shape, slots, version, sequence,
//!   per-actor rate limit, lag) and reproducible mode's env slots.
//! - [`status`]: the meters and windows status reports, and the snapshot in wire form.
//! - `round`: reproducible mode's synchronous round, one fragment column per env slot, merged
//!   in slot order.
//! - `worker`: the dedicated update thread that drives the batch assembler
//!   ([`crate::ppo::BatchAssembler`]) and publishes weights.
//! - `state`, `auth`, `rpc`: shared state, the bearer-token check, and the handlers.
//!
//! [`run`] binds the configured address; [`serve`] takes a bound listener (tests bind
//! `127.0.0.1:0` and read the address from the listener). Both return once the token is
//! cancelled, the server has stopped, every stream task has ended and the update thread has
//! been joined.

use std::sync::Arc;
use std::time::Instant;

use anyhow::Context;
use stride_proto::pb;
use stride_proto::pb::learner_server::LearnerServer;
use tokio::net::TcpListener;
use tokio::sync::mpsc;
use tokio_util::sync::CancellationToken;
use tokio_util::task::TaskTracker;
use tonic::codec::CompressionEncoding;
use tonic::server::NamedService;
use tonic::service::interceptor::InterceptedService;
use tonic::transport::server::TcpIncoming;
use tonic::transport::{Identity, Server, ServerTlsConfig};
use tonic_health::ServingStatus;
use tracing::info;

use crate::runs::{Recorder, RunDir, StartedFrom, load_init};

pub mod admission;
pub mod board;
pub mod config;
pub mod reject;
pub mod status;

mod auth;
mod round;
mod rpc;
mod state;
mod worker;

pub use config::{
    DEFAULT_FRAGMENT_STEPS, DEFAULT_MAX_POLICY_LAG, LearnerConfig, Preemption, TlsPaths,
};
pub use reject::Rejection;

use crate::ppo::BatchAssembler;
use auth::TokenCheck;
use board::Board;
use rpc::LearnerService;
use state::{Published, Settings, Shared};
use worker::Work;

/// Binds `config.listen` and serves until `shutdown` is cancelled; see [`serve`].
pub async fn run(config: LearnerConfig, shutdown: CancellationToken) -> anyhow::Result<()> {
    config.validate().context("invalid learner configuration")?;
    let listener = TcpListener::bind(config.listen)
        .await
        .with_context(|| format!("cannot listen on {}", config.listen))?;
    serve(listener, config, shutdown).await
}

/// Serves the learner on an already bound listener (`config.listen` is ignored) until
/// `shutdown` is cancelled or the update thread fails. On the way out the health service
/// reports NOT_SERVING (for the learner and for the server as a whole, and then ends open
/// health Watch streams), the server stops accepting and finishes open calls, the stream
/// tasks end, and the update thread is joined; an update failure is returned as the error.
pub async fn serve(
    listener: TcpListener,
    config: LearnerConfig,
    shutdown: CancellationToken,
) -> anyhow::Result<()> {
    config.validate().context("invalid learner configuration")?;
    let env = config.env();
    let addr = listener.local_addr().context("reading the bound address")?;
    let run_dir = config.run_dir.as_ref().map(RunDir::new);
    let resumed = match &run_dir {
        Some(dir) => dir
            .prepare(&config.train)
            .with_context(|| format!("opening the run directory {}", dir.root().display()))?,
        None => None,
    };
    let mut assembler = match &resumed {
        Some(c) => BatchAssembler::resume(
            &config.train,
            env.id.obs_dim(),
            env.id.act_dim(),
            config.max_policy_lag,
            c.state.clone(),
        )
        .context("restoring the checkpoint")?,
        None => match &config.init_from {
            None => BatchAssembler::new(
                &config.train,
                env.id.obs_dim(),
                env.id.act_dim(),
                config.max_policy_lag,
            )?,
            Some(path) => {
                let init = load_init(path, config.keep_optimizer)?;
                info!(
                    from = %path.display(),
                    keep_optimizer = config.keep_optimizer,
                    "a fresh run starts from a trained policy"
                );
                BatchAssembler::init_from(
                    &config.train,
                    env.id.obs_dim(),
                    env.id.act_dim(),
                    config.max_policy_lag,
                    init,
                )
                .with_context(|| format!("starting from {}", path.display()))?
            }
        },
    };
    if resumed.is_some() && config.init_from.is_some() {
        info!("the run directory holds a checkpoint: it resumes, and --init-from is not used");
    }
    assembler.set_learner_threads(config.learner_threads);
    assembler.set_max_behaviour_kl(config.max_behaviour_kl);
    let recorder = match run_dir {
        Some(dir) => Some(Recorder::open(
            dir,
            resumed.as_ref(),
            config.checkpoint_every,
            config
                .init_from
                .as_deref()
                .map(|path| StartedFrom::new(path, config.keep_optimizer)),
        )?),
        None => None,
    };
    let generation = recorder.as_ref().map_or(0, |r| r.progress().generation);
    let version = assembler.version();
    let rounds = if config.reproducible {
        // One slot per env copy of the config, one round per PPO batch.
        worker::Rounds::Reproducible(
            round::Round::new(
                config.train.num_envs,
                config.train.num_steps,
                env.id.obs_dim() * config.train.policy.obs_stack,
                env.id.act_dim(),
            )
            .starting_at(version),
        )
    } else if let Some(rule) = config.preempt {
        worker::Rounds::Preempting(worker::Preempting::new(rule))
    } else {
        worker::Rounds::Asynchronous
    };
    let initial = Published {
        version,
        bytes: Arc::new(assembler.bundle().to_bytes()),
        variation: assembler.variation(),
    };
    // Validation checked that num_envs fits a u32 in reproducible mode.
    let num_slots = if config.reproducible {
        config.train.num_envs as u32
    } else {
        0
    };
    let mut board = Board::new(
        env.id.name(),
        config.train.total_timesteps,
        config.max_policy_lag,
        config.fragment_steps,
        config.status_window,
        Instant::now(),
    )
    .with_slots(num_slots)
    .with_synchronous_rounds(config.synchronous())
    .with_rate_limit(config.rate_limit());
    if let Some(c) = &resumed {
        board.restore(&c.books, version);
        info!(
            version,
            env_steps = assembler.env_steps(),
            generation,
            "resumed from the run directory"
        );
    }
    if assembler.finished() {
        board.set_finished();
    }
    let settings = Settings {
        env,
        seed: config.train.seed,
        fragment_steps: config.fragment_steps,
        obs_stack: config.train.policy.obs_stack,
        max_policy_lag: config.max_policy_lag,
        weights_chunk_bytes: config.weights_chunk_bytes,
        num_slots,
        synchronous: config.synchronous(),
        generation,
        queue_steps: config.queue_steps(),
    };
    let shared = Arc::new(Shared::new(settings, board, initial));

    // One child token stops everything; the update thread cancels it if it fails.
    let stop = shutdown.child_token();
    let (work_tx, work_rx) = mpsc::channel(config.queue_fragments);
    let worker = worker::spawn(
        assembler,
        rounds,
        Arc::clone(&shared),
        work_rx,
        stop.clone(),
        recorder,
    )
    .context("starting the update thread")?;
    let tasks = TaskTracker::new();
    let service = LearnerService::new(
        Arc::clone(&shared),
        work_tx.clone(),
        stop.clone(),
        tasks.clone(),
    );

    let served = serve_grpc(
        listener,
        &config,
        service,
        Arc::clone(&shared),
        stop.clone(),
    )
    .await;
    stop.cancel();
    tasks.close();
    tasks.wait().await;
    // The thread discards queued fragments now that `stop` is cancelled, then sees Stop. If
    // it already ended, the send fails, which is fine.
    let _ = work_tx.send(Work::Stop).await;
    drop(work_tx);
    let joined = tokio::task::spawn_blocking(move || worker.join())
        .await
        .context("joining the update thread")?;
    info!(%addr, "learner stopped");
    match joined {
        Err(_) => anyhow::bail!("the update thread panicked"),
        Ok(Err(e)) => Err(anyhow::Error::new(e).context("the update thread failed")),
        Ok(Ok(())) => served,
    }
}

async fn serve_grpc(
    listener: TcpListener,
    config: &LearnerConfig,
    service: LearnerService,
    shared: Arc<Shared>,
    stop: CancellationToken,
) -> anyhow::Result<()> {
    let addr = listener.local_addr().context("reading the bound address")?;
    let mut builder = Server::builder()
        .http2_keepalive_interval(Some(config.keepalive_interval))
        .http2_keepalive_timeout(Some(config.keepalive_timeout))
        .tcp_nodelay(true)
        .max_concurrent_streams(config.max_concurrent_streams);
    if let Some(tls) = &config.tls {
        let cert = tokio::fs::read(&tls.cert)
            .await
            .with_context(|| format!("reading the TLS certificate {}", tls.cert.display()))?;
        let key = tokio::fs::read(&tls.key)
            .await
            .with_context(|| format!("reading the TLS key {}", tls.key.display()))?;
        builder = builder
            .tls_config(ServerTlsConfig::new().identity(Identity::from_pem(cert, key)))
            .context("configuring TLS from the certificate and key")?;
    }

    let (health, health_service) = tonic_health::server::health_reporter();
    health.set_serving::<LearnerServer<LearnerService>>().await;
    let reflection = tonic_reflection::server::Builder::configure()
        .register_encoded_file_descriptor_set(pb::FILE_DESCRIPTOR_SET)
        .register_encoded_file_descriptor_set(tonic_health::pb::FILE_DESCRIPTOR_SET)
        .build_v1()
        .context("building the reflection service")?;
    let limit = config.max_message_bytes;
    let learner = LearnerServer::new(service)
        .accept_compressed(CompressionEncoding::Zstd)
        .send_compressed(CompressionEncoding::Zstd)
        .max_decoding_message_size(limit)
        .max_encoding_message_size(limit);
    // The token check wraps the configured server (not `with_interceptor`), so the limits
    // above stay in force; health and reflection stay outside it.
    let learner = InterceptedService::new(learner, TokenCheck::new(&config.token, shared));

    let incoming = TcpIncoming::from(listener).with_nodelay(Some(true));
    let signal = async move {
        stop.cancelled().await;
        let mut health = health;
        let learner_name = <LearnerServer<LearnerService> as NamedService>::NAME;
        // The learner and the server as a whole ("") stop serving. A health Watch stream
        // ends only when its status is removed, and the graceful stop below waits for every
        // open stream: removing the statuses (after watchers have been sent NOT_SERVING)
        // ends those streams, so that a client watching health cannot hold the learner open.
        for name in [learner_name, ""] {
            health
                .set_service_status(name, ServingStatus::NotServing)
                .await;
            health.clear_service_status(name).await;
        }
    };
    info!(%addr, tls = config.tls.is_some(), "learner listening");
    builder
        .add_service(health_service)
        .add_service(reflection)
        .add_service(learner)
        .serve_with_incoming_shutdown(incoming, signal)
        .await
        .with_context(|| format!("serving on {addr}"))
}

#[cfg(test)]
mod health_tests;
#[cfg(test)]
mod hostile_tests;
#[cfg(test)]
mod tests;
