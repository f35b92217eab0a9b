//! Synthetic actors for load tests: real gRPC clients that register, follow the weights
//! stream and upload valid fragments of random numbers as fast as the learner takes them,
//! without stepping any env. What they measure is the learner's service, not learning.

use std::sync::Arc;
use std::sync::atomic::{AtomicU64, Ordering};
use std::time::Duration;

use stride_common::policy::rng::{fill_standard_normal, rng_from_seed};
use stride_proto::PROTOCOL_VERSION;
use stride_proto::pb;
use stride_proto::pb::learner_client::LearnerClient;
use tokio::task::JoinHandle;
use tokio::time::Instant;
use tokio_stream::wrappers::ReceiverStream;
use tonic::codec::CompressionEncoding;
use tonic::metadata::{Ascii, MetadataValue};
use tonic::service::Interceptor;
use tonic::service::interceptor::InterceptedService;
use tonic::transport::{Channel, Endpoint};

/// Any error of a synthetic client.
pub type BoxError = Box<dyn std::error::Error + Send + Sync>;

/// Observation width of BipedalWalker.
const OBS_DIM: usize = 24;
/// Action width of BipedalWalker.
const ACT_DIM: usize = 4;
/// Deadline of the unary calls (connect, register).
const CALL_DEADLINE: Duration = Duration::from_secs(10);

/// Adds `authorization: Bearer <token>` to every request, as the real actor does.
#[derive(Clone)]
pub struct Bearer(MetadataValue<Ascii>);

impl Interceptor for Bearer {
    fn call(&mut self, mut r: tonic::Request<()>) -> Result<tonic::Request<()>, tonic::Status> {
        r.metadata_mut().insert("authorization", self.0.clone());
        Ok(r)
    }
}

/// A learner client with the bearer token.
pub type Client = LearnerClient<InterceptedService<Channel, Bearer>>;

/// Opens a connection of its own to `url` (zstd both ways when `zstd`, like the real actor).
pub async fn connect(url: &str, token: &str, zstd: bool) -> Result<Client, BoxError> {
    let channel = Endpoint::from_shared(url.to_owned())?
        .connect_timeout(CALL_DEADLINE)
        .tcp_nodelay(true)
        .connect()
        .await?;
    let auth = Bearer(format!("Bearer {token}").parse()?);
    let mut client = LearnerClient::with_interceptor(channel, auth)
        .max_decoding_message_size(64 << 20)
        .max_encoding_message_size(64 << 20);
    if zstd {
        client = client
            .send_compressed(CompressionEncoding::Zstd)
            .accept_compressed(CompressionEncoding::Zstd);
    }
    Ok(client)
}

/// A valid fragment of `envs × steps` random transitions with no episode ends, sequence 0,
/// version 0. Actions are standard normal and their log-probabilities are exact under
/// N(0, I), which is close to a fresh policy (log_std 0, means near 0), so PPO updates on
/// these fragments see sane ratios and stay finite.
pub fn fragment(actor_id: u64, envs: u32, steps: u32) -> pb::RolloutFragment {
    let n = (envs * steps) as usize;
    let mut rng = rng_from_seed(7, actor_id);
    let mut random = |len: usize| {
        let mut v = vec![0.0; len];
        fill_standard_normal(&mut rng, &mut v);
        v
    };
    let observations = random(n * OBS_DIM);
    let actions = random(n * ACT_DIM);
    let rewards = random(n);
    let bootstrap_observations = random(envs as usize * OBS_DIM);
    let half_log_two_pi = 0.5 * (2.0 * std::f32::consts::PI).ln();
    let log_probs = actions
        .chunks(ACT_DIM)
        .map(|a| a.iter().map(|x| -0.5 * x * x - half_log_two_pi).sum())
        .collect();
    pb::RolloutFragment {
        actor_id,
        sequence: 0,
        policy_version: 0,
        num_envs: envs,
        num_steps: steps,
        observations,
        actions,
        log_probs,
        rewards,
        terminated: vec![false; n],
        truncated: vec![false; n],
        final_observations: Vec::new(),
        bootstrap_observations,
        episodes: Vec::new(),
        slots: Vec::new(),
        env_frames: 0,
    }
}

/// How a synthetic actor streams.
#[derive(Clone, Debug)]
pub struct ActorPlan {
    /// The learner's URL, `http://host:port`.
    pub url: String,
    /// The shared token.
    pub token: String,
    /// Env columns per fragment.
    pub envs: u32,
    /// Steps per fragment.
    pub steps: u32,
    /// Compress with zstd, as the real actor does.
    pub zstd: bool,
    /// When to stop uploading.
    pub until: Instant,
}

/// What one synthetic actor did.
#[derive(Debug)]
pub struct ActorReport {
    /// The id the learner assigned.
    pub actor_id: u64,
    /// Fragments handed to the upload stream.
    pub sent: u64,
    /// The learner's summary of the upload stream.
    pub reply: pb::PushRolloutsReply,
    /// Time spent waiting for the upload stream to take the next fragment: the learner's
    /// backpressure, as the sender feels it.
    pub blocked: Duration,
    /// Time from registration to the end of the upload.
    pub elapsed: Duration,
    /// The newest policy version received on the weights stream.
    pub latest_version: Arc<AtomicU64>,
    /// The weights follower, still subscribed; it ends when the learner closes the stream.
    pub follower: JoinHandle<()>,
}

/// Connects to the learner at `url` and registers as `name` with `envs` env copies, each
/// step within the unary-call deadline.
pub async fn connect_and_register(
    url: &str,
    token: &str,
    zstd: bool,
    name: &str,
    envs: u32,
) -> Result<(Client, pb::RegisterReply), BoxError> {
    let mut client = tokio::time::timeout(CALL_DEADLINE, connect(url, token, zstd))
        .await
        .map_err(|_| "connect timed out")??;
    let mut request = tonic::Request::new(pb::RegisterRequest {
        protocol_version: PROTOCOL_VERSION,
        name: name.into(),
        num_envs: envs,
    });
    request.set_timeout(CALL_DEADLINE);
    let reg = client.register(request).await?.into_inner();
    Ok((client, reg))
}

/// Registers, follows the weights, and uploads copies of one fragment (sequence advancing,
/// tagged with the newest version received) on one upload stream until `plan.until`, then
/// closes the stream and returns the learner's reply. The connection and the weights
/// subscription stay open in the returned follower.
pub async fn run_actor(plan: ActorPlan) -> Result<ActorReport, BoxError> {
    let (mut client, reg) =
        connect_and_register(&plan.url, &plan.token, plan.zstd, "synthetic", plan.envs).await?;
    let actor_id = reg.actor_id;
    let started = Instant::now();

    // Follow the weights: the version counts once its last chunk has arrived.
    let latest_version = Arc::new(AtomicU64::new(0));
    let mut weights = client
        .subscribe_weights(pb::SubscribeWeightsRequest {
            actor_id,
            have_version: 0,
        })
        .await?
        .into_inner();
    let latest = Arc::clone(&latest_version);
    let follower = tokio::spawn(async move {
        while let Ok(Some(chunk)) = weights.message().await {
            if chunk.chunk_index + 1 == chunk.chunk_count {
                latest.fetch_max(chunk.version, Ordering::Relaxed);
            }
        }
    });

    // One slot of buffering: a send waits until the stream has taken the previous fragment,
    // which it does only as fast as HTTP/2 flow control (and so the learner) allows.
    let (tx, rx) = tokio::sync::mpsc::channel(1);
    let mut upload = client.clone();
    let push = tokio::spawn(async move { upload.push_rollouts(ReceiverStream::new(rx)).await });
    let template = fragment(actor_id, plan.envs, plan.steps);
    let (mut sent, mut blocked) = (0u64, Duration::ZERO);
    while Instant::now() < plan.until {
        let mut f = template.clone();
        f.sequence = sent;
        f.policy_version = latest_version.load(Ordering::Relaxed);
        let t = Instant::now();
        let until = tokio::time::sleep_until(plan.until);
        tokio::select! {
            r = tx.send(f) => if r.is_err() { break },
            _ = until => break,
        }
        blocked += t.elapsed();
        sent += 1;
    }
    drop(tx);
    let reply = push.await??.into_inner();
    Ok(ActorReport {
        actor_id,
        sent,
        reply,
        blocked,
        elapsed: started.elapsed(),
        latest_version,
        follower,
    })
}

/// The protobuf size of a fragment in bytes (before any compression).
pub fn encoded_bytes(f: &pb::RolloutFragment) -> usize {
    prost::Message::encoded_len(f)
}
