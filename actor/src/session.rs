//! [`run`]: the actor's async shell. It connects, registers, follows the weights, streams the
//! stepping thread's fragments, and on any loss of the learner starts over with a fresh
//! registration after a backoff; the cancellation token ends it cleanly.

use std::sync::Arc;
use std::sync::atomic::{AtomicU64, Ordering};
use std::time::{Duration, Instant};

use stride_proto::{PROTOCOL_VERSION, pb};
use tokio::sync::{mpsc, watch};
use tokio_stream::StreamExt;
use tokio_stream::wrappers::ReceiverStream;
use tokio_util::sync::CancellationToken;
use tracing::{debug, error, info, warn};

use crate::backoff::Backoff;
use crate::client::{Client, Connector, Registration, with_deadline, within};
use crate::config::ActorConfig;
use crate::error::ActorError;
use crate::stepper::{self, Stepper, StepperStats, StepperThread};
use crate::weights;

/// What a cleanly stopped actor did. Returned by [`run`] after the cancellation token fired.
#[derive(Debug, Clone, Default, PartialEq)]
pub struct ActorExit {
    /// Successful registrations (1 + the number of times the actor rejoined).
    pub registrations: u64,
    /// Fragments handed to upload streams.
    pub fragments_sent: u64,
    /// Fragments the learner reported as accepted when an upload stream closed cleanly
    /// (a stream that ends in an error reports nothing).
    pub fragments_accepted: u64,
    /// Fragments the learner reported as dropped for policy lag on clean closes.
    pub fragments_dropped_stale: u64,
    /// Whether the last registration was ended with a successful `Deregister`.
    pub deregistered: bool,
    /// Stepping totals over all registrations.
    pub stepping: StepperStats,
    /// Whether the actor stopped because the learner's run reached its step budget.
    pub training_finished: bool,
}

/// How one registration ended.
enum Ended {
    /// The cancellation token fired.
    Shutdown,
    /// The learner was lost (or refused something); `progressed` if fragments were sent.
    Lost { error: ActorError, progressed: bool },
}

/// Runs an actor until `shutdown` fires: connects with capped exponential backoff,
/// registers, waits for the first policy, then steps and streams fragments; re-registers
/// after any connection or stream error, so it survives learner restarts.
///
/// Returns `Ok` when the learner reports that training is finished, or after a clean
/// shutdown (the fragment in flight discarded, queued ones given
/// `shutdown_grace` to be acknowledged, the registration ended with `Deregister`). Returns an
/// error only for what retrying cannot fix ([`ActorError::is_fatal`]): invalid config, an
/// unreadable CA file, a refused token, a protocol or environment mismatch, or
/// [`ActorError::GaveUp`] once `give_up_after` passes without progress.
pub async fn run(
    config: ActorConfig,
    shutdown: CancellationToken,
) -> Result<ActorExit, ActorError> {
    config.validate()?;
    let ca_pem = match &config.ca_cert {
        Some(path) => Some(
            tokio::fs::read(path)
                .await
                .map_err(|source| ActorError::Io {
                    path: path.clone(),
                    source,
                })?,
        ),
        None => None,
    };
    let connector = Connector::new(&config, ca_pem)?;
    let mut backoff = Backoff::new(config.backoff, config.backoff_seed());
    let mut exit = ActorExit::default();
    let mut last_progress = Instant::now();
    loop {
        let error = match session(&config, &connector, &shutdown, &mut exit).await {
            Ok(Ended::Shutdown) => {
                info!(
                    registrations = exit.registrations,
                    fragments_sent = exit.fragments_sent,
                    "actor stopped"
                );
                return Ok(exit);
            }
            Ok(Ended::Lost { error, progressed }) => {
                if progressed {
                    backoff.reset();
                    last_progress = Instant::now();
                }
                error
            }
            Err(error) => error,
        };
        if error.is_training_finished() {
            info!(error = %error, "the learner finished training; stopping");
            exit.training_finished = true;
            return Ok(exit);
        }
        if error.is_fatal() {
            error!(error = %error, "actor cannot continue");
            return Err(error);
        }
        if shutdown.is_cancelled() {
            return Ok(exit);
        }
        if let Some(limit) = config.give_up_after
            && last_progress.elapsed() >= limit
        {
            return Err(ActorError::GaveUp {
                after: limit,
                last: error.to_string(),
            });
        }
        let delay = backoff.next_delay();
        warn!(
            attempt = backoff.failures(),
            delay_ms = delay.as_millis() as u64,
            error = %error,
            "learner unavailable; retrying"
        );
        tokio::select! {
            _ = tokio::time::sleep(delay) => {}
            _ = shutdown.cancelled() => return Ok(exit),
        }
    }
}

/// One registration: join, follow, leave. `Err` only for failures before registering.
async fn session(
    config: &ActorConfig,
    connector: &Connector,
    shutdown: &CancellationToken,
    exit: &mut ActorExit,
) -> Result<Ended, ActorError> {
    let (mut client, registration) = tokio::select! {
        joined = join(config, connector) => joined?,
        _ = shutdown.cancelled() => return Ok(Ended::Shutdown),
    };
    exit.registrations += 1;
    let actor_id = registration.stepper.sampler.actor_id;
    let s = &registration.stepper;
    info!(
        actor_id,
        env_id = %registration.env_id,
        num_envs = s.sampler.num_envs,
        fragment_steps = s.sampler.fragment_steps,
        seed_start = s.sampler.seed_start,
        reproducible = registration.reproducible,
        synchronous = registration.synchronous,
        "registered"
    );
    let ended = follow(config, &mut client, registration, shutdown, exit).await;
    // Only a clean shutdown deregisters. After a lost session the learner has seen the
    // upload end already, and a learner that restarted may have given this id to another
    // actor, which a late Deregister would then remove.
    if matches!(ended, Ended::Shutdown) {
        let deadline = config.deregister_timeout;
        let request = with_deadline(pb::DeregisterRequest { actor_id }, deadline);
        match within("Deregister", deadline, client.deregister(request)).await {
            Ok(_) => {
                info!(actor_id, "deregistered");
                exit.deregistered = true;
            }
            Err(e) => warn!(actor_id, error = %e, "deregistration failed"),
        }
    }
    Ok(ended)
}

/// Connects, checks the contract version and registers.
async fn join(
    config: &ActorConfig,
    connector: &Connector,
) -> Result<(Client, Registration), ActorError> {
    debug!(url = %config.learner_url, "connecting");
    let mut client = connector.connect().await?;
    let t = config.rpc_timeout;
    let info = within(
        "GetInfo",
        t,
        client.get_info(with_deadline(pb::InfoRequest {}, t)),
    )
    .await?;
    if info.protocol_version != PROTOCOL_VERSION {
        return Err(ActorError::ProtocolMismatch {
            ours: PROTOCOL_VERSION,
            theirs: info.protocol_version,
        });
    }
    let request = pb::RegisterRequest {
        protocol_version: PROTOCOL_VERSION,
        name: config.name.clone(),
        num_envs: u32::try_from(config.num_envs).unwrap_or(u32::MAX),
    };
    let reply = within("Register", t, client.register(with_deadline(request, t))).await?;
    let actor_id = reply.actor_id;
    match Registration::from_reply(reply) {
        Ok(registration) => Ok((client, registration)),
        Err(e) => {
            // Leave rather than occupy a registration this actor cannot use.
            let d = config.deregister_timeout;
            let request = with_deadline(pb::DeregisterRequest { actor_id }, d);
            if let Err(de) = within("Deregister", d, client.deregister(request)).await {
                debug!(actor_id, error = %de, "deregistration of an unusable registration failed");
            }
            Err(e)
        }
    }
}

/// Follows one registration: weights in, fragments out, until shutdown or a failure.
async fn follow(
    config: &ActorConfig,
    client: &mut Client,
    registration: Registration,
    shutdown: &CancellationToken,
    exit: &mut ActorExit,
) -> Ended {
    let lost = |error| Ended::Lost {
        error,
        progressed: false,
    };
    let actor_id = registration.stepper.sampler.actor_id;
    // No grpc-timeout on the stream itself: it lasts as long as the registration. The
    // deadline bounds only the wait for the learner to start answering.
    let request = pb::SubscribeWeightsRequest {
        actor_id,
        have_version: 0,
    };
    let opened = tokio::select! {
        opened = within("SubscribeWeights", config.rpc_timeout, client.subscribe_weights(request)) => opened,
        _ = shutdown.cancelled() => return Ended::Shutdown,
    };
    let stream = match opened {
        Ok(stream) => stream,
        Err(e) => return lost(e),
    };
    let (policy_tx, mut policy_rx) = watch::channel(None);
    let weights = weights::follow(stream, policy_tx, registration.stepper.env.id);
    tokio::pin!(weights);
    tokio::select! {
        first = policy_rx.wait_for(Option::is_some) => {
            if first.is_err() {
                return lost(ActorError::StreamEnded("SubscribeWeights"));
            }
        }
        e = &mut weights => return lost(e),
        _ = shutdown.cancelled() => return Ended::Shutdown,
    }

    let stepper = match Stepper::new(registration.stepper, policy_rx.clone()) {
        Ok(s) => s.with_step_delay(config.step_delay),
        Err(e) => return lost(e),
    };
    let (fragments_tx, fragments_rx) = mpsc::channel(config.fragment_queue);
    let stop = shutdown.child_token();
    let mut thread = match stepper::spawn(
        stepper,
        fragments_tx,
        stop.clone(),
        registration.synchronous,
    ) {
        Ok(t) => t,
        Err(e) => return lost(e),
    };
    let sent = Arc::new(AtomicU64::new(0));
    let counter = Arc::clone(&sent);
    let outgoing = ReceiverStream::new(fragments_rx).map(move |fragment| {
        counter.fetch_add(1, Ordering::Relaxed);
        fragment
    });
    let mut thread_done = false;
    let mut thread_stats = None;
    let mut uploader = client.clone();
    let outcome = {
        let push = uploader.push_rollouts(outgoing);
        tokio::pin!(push);
        tokio::select! {
            // Shutdown first: once it fires, the thread's own exit is part of it.
            biased;
            _ = shutdown.cancelled() => {
                // The thread stops at its next step and drops its sender, which ends the
                // upload; the learner's reply then acknowledges what was already queued.
                match tokio::time::timeout(config.shutdown_grace, &mut push).await {
                    Ok(Ok(reply)) => count_reply(exit, &reply.into_inner()),
                    Ok(Err(status)) => warn!(actor_id, %status, "upload ended with an error on shutdown"),
                    Err(_) => warn!(actor_id, "learner did not acknowledge the upload in time; discarding it"),
                }
                Ok(())
            }
            pushed = &mut push => Err(match pushed {
                Ok(reply) => {
                    count_reply(exit, &reply.into_inner());
                    ActorError::StreamEnded("PushRollouts")
                }
                Err(status) => ActorError::rpc("PushRollouts", status),
            }),
            e = &mut weights => Err(e),
            report = &mut thread.done => {
                thread_done = true;
                Err(match report {
                    Ok(Err(e)) => e,
                    Ok(Ok(stats)) => {
                        thread_stats = Some(stats);
                        ActorError::Stepper("the stepping thread stopped unasked".into())
                    }
                    Err(_) => ActorError::Stepper("the stepping thread died".into()),
                })
            }
        }
        // Dropping the upload here closes the fragment queue, so a thread blocked on a full
        // queue wakes up and ends.
    };
    stop.cancel();
    if !thread_done {
        thread_stats = finish_thread(thread).await;
    } else {
        join_thread(thread.handle).await;
    }
    if let Some(stats) = thread_stats {
        add_stats(&mut exit.stepping, stats);
    }
    let sent = sent.load(Ordering::Relaxed);
    exit.fragments_sent += sent;
    match outcome {
        Ok(()) => Ended::Shutdown,
        Err(error) => Ended::Lost {
            error,
            progressed: sent > 0,
        },
    }
}

fn count_reply(exit: &mut ActorExit, reply: &pb::PushRolloutsReply) {
    exit.fragments_accepted += reply.accepted;
    exit.fragments_dropped_stale += reply.dropped_stale;
}

fn add_stats(total: &mut StepperStats, s: StepperStats) {
    total.env_steps += s.env_steps;
    total.env_time += s.env_time;
    total.inference_time += s.inference_time;
}

/// Waits for the stepping thread (told to stop) to report, then joins it off the runtime.
async fn finish_thread(thread: StepperThread) -> Option<StepperStats> {
    // One env step is well under a millisecond; ten seconds means something is stuck.
    const LIMIT: Duration = Duration::from_secs(10);
    let StepperThread { handle, done } = thread;
    let report = match tokio::time::timeout(LIMIT, done).await {
        Ok(Ok(report)) => report,
        Ok(Err(_)) => Err(ActorError::Stepper("the stepping thread died".into())),
        Err(_) => {
            error!("the stepping thread did not stop within {LIMIT:?}; leaving it behind");
            return None;
        }
    };
    join_thread(handle).await;
    match report {
        Ok(stats) => Some(stats),
        Err(e) => {
            debug!(error = %e, "stepping thread ended with an error");
            None
        }
    }
}

/// Joins a thread that has sent its report (its last act, so this returns at once), off
/// the runtime.
async fn join_thread(handle: std::thread::JoinHandle<()>) {
    match tokio::task::spawn_blocking(move || handle.join()).await {
        Ok(Ok(())) => {}
        Ok(Err(_)) => error!("the stepping thread panicked"),
        Err(e) => error!(error = %e, "joining the stepping thread failed"),
    }
}
