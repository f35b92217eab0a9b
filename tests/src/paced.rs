//! Paced synthetic actors: each emulates one actor *machine* of a given stepping speed
//! without stepping anything. It registers, follows the weights stream, and produces a
//! fragment of `envs × fragment_steps` random transitions (the shape the learner assigns)
//! every `envs · fragment_steps / steps_per_second` seconds, sleeping instead of stepping.
//! Each fragment is stamped with the policy version the actor held when it started the
//! fragment, as a real actor's is. Where the learner runs synchronous rounds
//! ([`waits_for_new_version`]), the actor waits after each fragment until a newer version
//! arrives before it starts the next, as a real actor does.
//!
//! What such actors measure is the learner's service and the network under a given supply
//! of env steps, on a machine too small to run the actor machines for real.

use std::time::Duration;

use stride_proto::pb;
use tokio::sync::watch;
use tokio::time::Instant;
use tokio_stream::wrappers::ReceiverStream;

use crate::synthetic::{BoxError, connect_and_register, fragment};

/// One emulated actor machine.
#[derive(Clone, Debug)]
pub struct PacedPlan {
    /// The learner's URL, `http://host:port` (a relay's, to add link delay).
    pub url: String,
    /// The shared token.
    pub token: String,
    /// Name shown in the learner's status.
    pub name: String,
    /// Env copies to ask for (in synchronous rounds, env slots; the learner may give fewer).
    pub envs: u32,
    /// Env steps per second the emulated machine steps (all its envs together).
    pub steps_per_second: f64,
    /// Compress with zstd, as `stride actor --compression zstd` does.
    pub zstd: bool,
}

/// What one paced actor did.
#[derive(Clone, Debug, Default)]
pub struct PacedReport {
    /// The id the learner assigned.
    pub actor_id: u64,
    /// Env copies the learner assigned.
    pub envs: u32,
    /// Steps per env in each fragment (the learner's fragment_steps).
    pub fragment_steps: u32,
    /// Whether it waited for a new version after each fragment.
    pub synchronous: bool,
    /// Fragments handed to the upload stream.
    pub sent: u64,
    /// The learner's summary of the upload stream.
    pub accepted: u64,
    /// Of the fragments sent, those the learner dropped as too old.
    pub dropped_stale: u64,
    /// Time spent "stepping" (sleeping for the emulated stepping time).
    pub stepping: Duration,
    /// Time spent waiting for the upload stream to take a fragment (backpressure).
    pub upload_blocked: Duration,
    /// Time spent waiting for a newer policy version after a fragment (synchronous rounds).
    pub waiting_for_weights: Duration,
    /// Time from registration to the end of the upload.
    pub elapsed: Duration,
}

/// Whether an actor with this registration waits for a policy version newer than its last
/// fragment's before it steps the next one: in synchronous rounds, reproducible or
/// preempting, it does (the round's update waits for the fragments, and the next round is
/// acted by its result).
pub fn waits_for_new_version(reply: &pb::RegisterReply) -> bool {
    reply.reproducible || reply.synchronous
}

/// Emulated stepping time of one fragment of `steps` env steps at `steps_per_second`.
pub fn stepping_time(steps: u64, steps_per_second: f64) -> Duration {
    Duration::from_secs_f64(steps as f64 / steps_per_second.max(1e-9))
}

/// Runs one paced actor (see the module docs) until `stop` completes, then closes the upload
/// stream and returns what it did with the learner's reply. A fragment being stepped or
/// waiting for the stream when `stop` completes is not sent.
pub async fn run_paced_actor(
    plan: PacedPlan,
    stop: impl Future<Output = ()>,
) -> Result<PacedReport, BoxError> {
    let (mut client, reg) =
        connect_and_register(&plan.url, &plan.token, plan.zstd, &plan.name, plan.envs).await?;
    let started = Instant::now();
    let synchronous = waits_for_new_version(&reg);
    let fragment_steps = reg.rollout.map_or(0, |r| r.fragment_steps);
    if fragment_steps == 0 || reg.num_envs == 0 {
        return Err("the learner assigned no envs or no fragment steps".into());
    }
    let mut report = PacedReport {
        actor_id: reg.actor_id,
        envs: reg.num_envs,
        fragment_steps,
        synchronous,
        ..PacedReport::default()
    };

    // Follow the weights: a version counts once its last chunk has arrived.
    let mut weights = client
        .subscribe_weights(pb::SubscribeWeightsRequest {
            actor_id: reg.actor_id,
            have_version: 0,
        })
        .await?
        .into_inner();
    let (held_tx, mut held) = watch::channel(None::<u64>);
    let follower = tokio::spawn(async move {
        while let Ok(Some(chunk)) = weights.message().await {
            if chunk.chunk_index + 1 == chunk.chunk_count {
                held_tx.send_if_modified(|v| {
                    let newer = v.is_none_or(|v| chunk.version > v);
                    if newer {
                        *v = Some(chunk.version);
                    }
                    newer
                });
            }
        }
    });

    // One slot of buffering, as the real actor's stepping thread has: the next fragment is
    // stepped while the previous one uploads, and a send waits while the slot is taken.
    let (tx, rx) = tokio::sync::mpsc::channel(1);
    let mut upload = client.clone();
    let push = tokio::spawn(async move { upload.push_rollouts(ReceiverStream::new(rx)).await });
    let mut template = fragment(reg.actor_id, reg.num_envs, fragment_steps);
    template.slots.clone_from(&reg.slots);
    let period = stepping_time(
        u64::from(reg.num_envs) * u64::from(fragment_steps),
        plan.steps_per_second,
    );

    tokio::pin!(stop);
    // The first fragment needs the first weights.
    let mut newer_than = None;
    'run: loop {
        let wait = Instant::now();
        let version = tokio::select! {
            r = held.wait_for(|v| match (v, newer_than) {
                (Some(v), Some(last)) => *v > last,
                (Some(_), None) => true,
                (None, _) => false,
            }) => match r {
                Ok(v) => (*v).unwrap_or_default(),
                Err(_) => break 'run,
            },
            _ = &mut stop => break 'run,
        };
        report.waiting_for_weights += wait.elapsed();

        let stepping = Instant::now();
        tokio::select! {
            _ = tokio::time::sleep(period) => {}
            _ = &mut stop => break 'run,
        }
        report.stepping += stepping.elapsed();

        let mut f = template.clone();
        f.sequence = report.sent;
        f.policy_version = version;
        let blocked = Instant::now();
        tokio::select! {
            r = tx.send(f) => if r.is_err() { break 'run },
            _ = &mut stop => break 'run,
        }
        report.upload_blocked += blocked.elapsed();
        report.sent += 1;
        // Asynchronous actors go on with whatever version they hold.
        newer_than = synchronous.then_some(version);
    }
    drop(tx);
    let reply = push.await??.into_inner();
    follower.abort();
    report.accepted = reply.accepted;
    report.dropped_stale = reply.dropped_stale;
    report.elapsed = started.elapsed();
    Ok(report)
}
