//! The `stride.v1.Learner` RPC handlers: registration, the weights stream, rollout upload
//! (decode, validate, admit, queue for the update thread) and status. Streams run as tracked
//! tasks that end when the client goes away or the learner shuts down.

use std::sync::Arc;
use std::time::{Duration, Instant};

use stride_common::rollout::Fragment;
use stride_proto::convert::{fragment_from_pb, weights_to_chunks};
use stride_proto::{PROTOCOL_VERSION, pb};
use tokio::sync::mpsc;
use tokio_stream::wrappers::ReceiverStream;
use tokio_util::sync::CancellationToken;
use tokio_util::task::TaskTracker;
use tonic::{Request, Response, Status, Streaming};
use tracing::{debug, info};

use super::admission::Admission;
use super::config::MAX_ENVS_PER_ACTOR;
use super::reject::Rejection;
use super::state::Shared;
use super::worker::Work;
use crate::seeds::{SEED_RANGE, sampling_seed, seed_start, slot_key};
use stride_common::env::EnvConfig;

/// Longest actor name kept; longer names are cut (they are only shown in status).
const MAX_NAME_CHARS: usize = 200;

/// The Learner service.
#[derive(Clone)]
pub struct LearnerService {
    shared: Arc<Shared>,
    work: mpsc::Sender<Work>,
    stop: CancellationToken,
    tasks: TaskTracker,
}

impl LearnerService {
    /// Handlers over `shared`, queueing fragments on `work`; stream tasks are spawned on
    /// `tasks` and end when `stop` is cancelled.
    pub fn new(
        shared: Arc<Shared>,
        work: mpsc::Sender<Work>,
        stop: CancellationToken,
        tasks: TaskTracker,
    ) -> Self {
        Self {
            shared,
            work,
            stop,
            tasks,
        }
    }

    fn refuse(&self, r: Rejection) -> Status {
        self.shared.refuse(r)
    }
}

/// Converts and validates one uploaded fragment against the env's widths, its observations
/// being `obs_stack` env observations wide.
pub fn decode_fragment(
    m: pb::RolloutFragment,
    env: &EnvConfig,
    fragment_steps: u32,
    obs_stack: usize,
) -> Result<Fragment, Rejection> {
    let f = fragment_from_pb(m)?;
    let max_steps = fragment_steps as usize * MAX_ENVS_PER_ACTOR as usize;
    f.validate(env.id.obs_dim() * obs_stack, env.id.act_dim(), max_steps)?;
    Ok(f)
}

/// Marks an actor's rollout stream as open until dropped, and then tells the update thread
/// (a preempting round may have been waiting for the stream's actor).
struct StreamGuard {
    shared: Arc<Shared>,
    work: mpsc::Sender<Work>,
    actors: Vec<u64>,
}

impl StreamGuard {
    fn note(&mut self, actor: u64) {
        if !self.actors.contains(&actor) {
            self.actors.push(actor);
            self.shared.board().stream_opened(actor, true);
        }
    }
}

impl Drop for StreamGuard {
    fn drop(&mut self) {
        {
            let mut board = self.shared.board();
            for &id in &self.actors {
                board.stream_opened(id, false);
            }
        }
        // A full queue holds fragments, after each of which the update thread checks the
        // round anyway, so a notice that does not fit is not needed.
        if !self.actors.is_empty() {
            let _ = self.work.try_send(Work::StreamClosed);
        }
    }
}

#[tonic::async_trait]
impl pb::learner_server::Learner for LearnerService {
    async fn get_info(
        &self,
        _request: Request<pb::InfoRequest>,
    ) -> Result<Response<pb::InfoReply>, Status> {
        Ok(Response::new(pb::InfoReply {
            protocol_version: PROTOCOL_VERSION,
            env_id: self.shared.settings.env.id.name().to_owned(),
        }))
    }

    async fn register(
        &self,
        request: Request<pb::RegisterRequest>,
    ) -> Result<Response<pb::RegisterReply>, Status> {
        let peer = request
            .remote_addr()
            .map_or_else(|| "unknown".to_string(), |a| a.to_string());
        let req = request.into_inner();
        if req.protocol_version != PROTOCOL_VERSION {
            return Err(self.refuse(Rejection::WrongProtocol {
                got: req.protocol_version,
                supported: PROTOCOL_VERSION,
            }));
        }
        if req.num_envs == 0 || req.num_envs > MAX_ENVS_PER_ACTOR {
            return Err(self.refuse(Rejection::Invalid(format!(
                "num_envs must be between 1 and {MAX_ENVS_PER_ACTOR}, got {}",
                req.num_envs
            ))));
        }
        let name: String = req.name.chars().take(MAX_NAME_CHARS).collect();
        let s = &self.shared.settings;
        let reproducible = s.num_slots > 0;
        let (id, slots) = if reproducible {
            // The slots, not the actor, carry seeds and sampling streams: every actor gets
            // the run's block of seeds (actor ids start at 1, so block 0 is no actor's) and
            // the same sampling seed.
            let held = self.shared.board().register_slots(
                name.clone(),
                peer.clone(),
                req.num_envs,
                Instant::now(),
            );
            held.map_err(|r| self.refuse(r))?
        } else {
            let id = self.shared.board().register(
                name.clone(),
                peer.clone(),
                req.num_envs,
                Instant::now(),
            );
            (id, Vec::new())
        };
        let num_envs = if reproducible {
            slots.len() as u32
        } else {
            req.num_envs
        };
        // Slots draw under the session's slot key; actor ids continue across resumes, so
        // actors get fresh ranges anyway.
        let key = if reproducible {
            slot_key(s.generation)
        } else {
            id
        };
        info!(actor = id, name, peer, num_envs, ?slots, "actor registered");
        Ok(Response::new(pb::RegisterReply {
            actor_id: id,
            env: Some(pb::EnvSpec::from(&s.env)),
            rollout: Some(pb::RolloutSettings {
                fragment_steps: s.fragment_steps,
                max_policy_lag: s.max_policy_lag,
            }),
            seed_start: seed_start(s.seed, key),
            seed_count: SEED_RANGE,
            slots,
            reproducible,
            num_envs,
            sampling_seed: sampling_seed(s.seed, key),
            slot_count: s.num_slots,
            synchronous: s.synchronous,
        }))
    }

    async fn deregister(
        &self,
        request: Request<pb::DeregisterRequest>,
    ) -> Result<Response<pb::DeregisterReply>, Status> {
        let id = request.into_inner().actor_id;
        let gone = self.shared.board().deregister(id);
        gone.map_err(|r| self.refuse(r))?;
        // Only memory is at stake, so a full queue is not worth waiting for.
        let _ = self.work.try_send(Work::ActorLeft(id));
        info!(actor = id, "actor deregistered");
        Ok(Response::new(pb::DeregisterReply {}))
    }

    type SubscribeWeightsStream = ReceiverStream<Result<pb::WeightsChunk, Status>>;

    async fn subscribe_weights(
        &self,
        request: Request<pb::SubscribeWeightsRequest>,
    ) -> Result<Response<Self::SubscribeWeightsStream>, Status> {
        let req = request.into_inner();
        let seen = self.shared.board().touch(req.actor_id, Instant::now());
        seen.map_err(|r| self.refuse(r))?;
        let (tx, rx) = mpsc::channel(2);
        let mut versions = self.shared.weights.subscribe();
        let (stop, chunk_bytes) = (self.stop.clone(), self.shared.settings.weights_chunk_bytes);
        // Version 0 is the initial policy, which an actor with nothing ("0") still needs.
        let (actor, mut have) = (req.actor_id, req.have_version);
        let mut first = true;
        self.tasks.spawn(async move {
            loop {
                let latest = versions.borrow_and_update().clone();
                if latest.version > have || (first && have == 0) {
                    first = false;
                    have = latest.version;
                    for chunk in weights_to_chunks(
                        latest.version,
                        &latest.bytes,
                        chunk_bytes,
                        &latest.variation,
                    ) {
                        tokio::select! {
                            _ = stop.cancelled() => return,
                            sent = tx.send(Ok(chunk)) => if sent.is_err() { return },
                        }
                    }
                    debug!(actor, version = have, "sent weights");
                }
                tokio::select! {
                    _ = stop.cancelled() => return,
                    _ = tx.closed() => return,
                    changed = versions.changed() => if changed.is_err() { return },
                }
            }
        });
        Ok(Response::new(ReceiverStream::new(rx)))
    }

    /// Decodes, validates and admits each fragment in turn, queueing it for the update thread
    /// (waiting while the queue is full, which slows the sender through HTTP/2 flow control).
    /// `accepted` counts fragments queued: one whose lag grows past the limit while it waits
    /// (an update ran meanwhile) or that arrives after the budget is used up is still dropped
    /// by the update thread and booked there.
    async fn push_rollouts(
        &self,
        request: Request<Streaming<pb::RolloutFragment>>,
    ) -> Result<Response<pb::PushRolloutsReply>, Status> {
        let mut stream = request.into_inner();
        let mut guard = StreamGuard {
            shared: Arc::clone(&self.shared),
            work: self.work.clone(),
            actors: Vec::new(),
        };
        let s = &self.shared.settings;
        let (mut accepted, mut dropped_stale) = (0u64, 0u64);
        loop {
            let next = tokio::select! {
                _ = self.stop.cancelled() => return Err(Status::from(Rejection::ShuttingDown)),
                next = stream.message() => next,
            };
            let m = match next {
                Ok(Some(m)) => m,
                Ok(None) => break,
                Err(status) => match Rejection::from_transport(&status) {
                    Some(r) => return Err(self.refuse(r)),
                    None => {
                        debug!("rollout stream ended: {status}");
                        return Err(status);
                    }
                },
            };
            let f = decode_fragment(m, &s.env, s.fragment_steps, s.obs_stack)
                .map_err(|r| self.refuse(r))?;
            let admission = self.shared.board().admit(&f, Instant::now());
            let admission = admission.map_err(|r| self.refuse(r))?;
            // Admitted, even if stale: the actor is connected and streaming.
            guard.note(f.actor_id);
            match admission {
                Admission::Stale { lag } => {
                    debug!(actor = f.actor_id, lag, "dropped a stale fragment");
                    dropped_stale += 1;
                }
                Admission::Queue { .. } => {
                    let waiting = Instant::now();
                    let room = tokio::select! {
                        _ = self.stop.cancelled() => {
                            return Err(Status::from(Rejection::ShuttingDown));
                        }
                        room = self.shared.reserve_queue(f.steps() as u64) => room,
                    };
                    {
                        let now = Instant::now();
                        let mut board = self.shared.board();
                        board.add_idle(f.actor_id, now - waiting);
                        board.note_delivered(f.actor_id, f.policy_version, now);
                    }
                    tokio::select! {
                        _ = self.stop.cancelled() => {
                            return Err(Status::from(Rejection::ShuttingDown));
                        }
                        sent = self.work.send(Work::Fragment(Box::new(f), room)) => {
                            if sent.is_err() {
                                return Err(Status::from(Rejection::ShuttingDown));
                            }
                        }
                    }
                    accepted += 1;
                }
            }
        }
        Ok(Response::new(pb::PushRolloutsReply {
            accepted,
            dropped_stale,
        }))
    }

    async fn get_status(
        &self,
        _request: Request<pb::StatusRequest>,
    ) -> Result<Response<pb::TrainingStatus>, Status> {
        Ok(Response::new(self.shared.board().snapshot(Instant::now())))
    }

    type WatchStatusStream = ReceiverStream<Result<pb::TrainingStatus, Status>>;

    async fn watch_status(
        &self,
        request: Request<pb::WatchStatusRequest>,
    ) -> Result<Response<Self::WatchStatusStream>, Status> {
        let interval = match request.into_inner().interval_ms {
            0 => 1000,
            ms => ms.max(100),
        };
        let (tx, rx) = mpsc::channel(1);
        let (shared, stop) = (Arc::clone(&self.shared), self.stop.clone());
        self.tasks.spawn(async move {
            let mut tick = tokio::time::interval(Duration::from_millis(u64::from(interval)));
            tick.set_missed_tick_behavior(tokio::time::MissedTickBehavior::Skip);
            loop {
                tokio::select! {
                    _ = stop.cancelled() => return,
                    _ = tx.closed() => return,
                    _ = tick.tick() => {}
                }
                let status = shared.board().snapshot(Instant::now());
                tokio::select! {
                    _ = stop.cancelled() => return,
                    sent = tx.send(Ok(status)) => if sent.is_err() { return },
                }
            }
        });
        Ok(Response::new(ReceiverStream::new(rx)))
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use stride_proto::convert::fragment_to_pb;

    fn valid(envs: usize, steps: usize) -> Fragment {
        let n = envs * steps;
        Fragment {
            actor_id: 1,
            num_envs: envs,
            num_steps: steps,
            observations: vec![0.5; n * 24],
            actions: vec![0.1; n * 4],
            log_probs: vec![-3.0; n],
            rewards: vec![0.2; n],
            terminated: vec![false; n],
            truncated: vec![false; n],
            bootstrap_observations: vec![0.5; envs * 24],
            ..Fragment::default()
        }
    }

    #[test]
    fn decoding_sorts_damage_into_shape_and_value() {
        let env = EnvConfig::new(stride_common::env::EnvId::BipedalWalker);
        let f = valid(2, 3);
        assert_eq!(
            decode_fragment(fragment_to_pb(&f), &env, 8, 1),
            Ok(f.clone())
        );
        let mut short = fragment_to_pb(&f);
        short.observations.pop();
        assert!(matches!(
            decode_fragment(short, &env, 8, 1),
            Err(Rejection::BadShape(m)) if m.contains("observations has 143 values")
        ));
        let mut nan = fragment_to_pb(&f);
        nan.log_probs[4] = f32::NAN;
        assert!(matches!(
            decode_fragment(nan, &env, 8, 1),
            Err(Rejection::NonFinite(m)) if m.contains("log_probs[4]")
        ));
        let mut outcome = fragment_to_pb(&f);
        outcome.episodes.push(pb::EpisodeSummary {
            outcome: 0,
            ..Default::default()
        });
        assert!(matches!(
            decode_fragment(outcome, &env, 8, 1),
            Err(Rejection::BadShape(_))
        ));
    }
}
