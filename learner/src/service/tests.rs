//! Service tests: a real server on 127.0.0.1:0 and a tonic client, with a tiny training
//! config (2 envs × 32 steps per batch, one epoch) so updates take milliseconds. The server and
//! client helpers are shared with `hostile_tests`.

use std::net::SocketAddr;
use std::time::Duration;

use stride_common::config::{
    NormalizeConfig, ObstacleCurriculum, PolicyConfig, PpoConfig, TrainConfig,
};
use stride_common::policy::PolicyBundle;
use stride_common::policy::rng::{fill_standard_normal, rng_from_seed};
use stride_proto::convert::{AssembledWeights, WeightsAssembler};
use stride_proto::pb;
use stride_proto::pb::learner_client::LearnerClient;
use tokio::net::TcpListener;
use tokio::task::JoinHandle;
use tokio::time::timeout;
use tokio_util::sync::CancellationToken;
use tonic::codec::CompressionEncoding;
use tonic::metadata::MetadataValue;
use tonic::service::Interceptor;
use tonic::service::interceptor::InterceptedService;
use tonic::transport::{Channel, Endpoint};
use tonic::{Code, Request, Status, Streaming};

use super::{LearnerConfig, serve};

pub(super) const TOKEN: &str = "test-token";
pub(super) const ENVS: u32 = 2;
pub(super) const STEPS: u32 = 16;
/// Every wait in these tests; far above what any step needs.
const DEADLINE: Duration = Duration::from_secs(10);

fn train_config(total_timesteps: u64) -> TrainConfig {
    TrainConfig {
        env_id: stride_common::env::EnvId::BipedalWalker,
        seed: 3,
        total_timesteps,
        num_envs: 2,
        num_steps: 32,
        policy: PolicyConfig {
            obs_stack: 1,
            action_repeat: 1,
            hidden_sizes: vec![16],
            log_std_init: 0.0,
        },
        ppo: PpoConfig {
            n_epochs: 1,
            minibatch_size: 16,
            ..PpoConfig::default()
        },
        normalize: NormalizeConfig {
            obs: true,
            reward: true,
            ..NormalizeConfig::default()
        },
        train_env: Default::default(),
    }
}

pub(super) fn learner_config(total_timesteps: u64) -> LearnerConfig {
    let mut c = LearnerConfig::new(
        "127.0.0.1:0".parse().expect("address"),
        train_config(total_timesteps),
        TOKEN,
    );
    c.fragment_steps = STEPS;
    c.max_policy_lag = 1;
    c.max_message_bytes = 64 << 10;
    c.weights_chunk_bytes = 1 << 10;
    c
}

pub(super) struct Running {
    pub(super) addr: SocketAddr,
    shutdown: CancellationToken,
    task: JoinHandle<anyhow::Result<()>>,
}

pub(super) async fn start(config: LearnerConfig) -> Running {
    let listener = TcpListener::bind("127.0.0.1:0").await.expect("bind");
    let addr = listener.local_addr().expect("bound address");
    let shutdown = CancellationToken::new();
    let task = tokio::spawn(serve(listener, config, shutdown.clone()));
    Running {
        addr,
        shutdown,
        task,
    }
}

impl Running {
    pub(super) async fn stop(self) {
        self.shutdown.cancel();
        let served = timeout(DEADLINE, self.task).await.expect("stops in time");
        served.expect("no panic").expect("clean shutdown");
    }
}

/// Adds the bearer token, if any, to every call.
#[derive(Clone)]
pub(super) struct Bearer(Option<MetadataValue<tonic::metadata::Ascii>>);

impl Interceptor for Bearer {
    fn call(&mut self, mut req: Request<()>) -> Result<Request<()>, Status> {
        if let Some(v) = &self.0 {
            req.metadata_mut().insert("authorization", v.clone());
        }
        Ok(req)
    }
}

pub(super) type Client = LearnerClient<InterceptedService<Channel, Bearer>>;

async fn channel(addr: SocketAddr) -> Channel {
    Endpoint::from_shared(format!("http://{addr}"))
        .expect("uri")
        .connect_timeout(DEADLINE)
        .connect()
        .await
        .expect("connect")
}

async fn client_with(addr: SocketAddr, token: Option<&str>) -> Client {
    let bearer = token.map(|t| format!("Bearer {t}").parse().expect("ascii"));
    LearnerClient::with_interceptor(channel(addr).await, Bearer(bearer))
        .send_compressed(CompressionEncoding::Zstd)
        .accept_compressed(CompressionEncoding::Zstd)
}

pub(super) async fn client(addr: SocketAddr) -> Client {
    client_with(addr, Some(TOKEN)).await
}

pub(super) async fn register(c: &mut Client, name: &str) -> pb::RegisterReply {
    c.register(pb::RegisterRequest {
        protocol_version: stride_proto::PROTOCOL_VERSION,
        name: name.into(),
        num_envs: ENVS,
    })
    .await
    .expect("register")
    .into_inner()
}

/// A valid fragment of random finite values: env 0 falls at step 5 (one episode summary),
/// env 1 hits the time limit at step 10 (a final observation and a summary).
fn fragment(actor: u64, sequence: u64, version: u64, seed: u64) -> pb::RolloutFragment {
    let (e, t) = (ENVS as usize, STEPS as usize);
    let n = e * t;
    let mut rng = rng_from_seed(seed, 77);
    let mut draw = |len: usize| {
        let mut v = vec![0.0; len];
        fill_standard_normal(&mut rng, &mut v);
        v
    };
    let mut terminated = vec![false; n];
    let mut truncated = vec![false; n];
    terminated[5 * e] = true;
    truncated[10 * e + 1] = true;
    let summary = |env: u32, ret: f64, length: u32, outcome: pb::Outcome| pb::EpisodeSummary {
        env,
        seed: 0,
        episode_return: ret,
        length,
        outcome: outcome as i32,
        final_x: 1.0,
    };
    pb::RolloutFragment {
        env_frames: 0,
        actor_id: actor,
        sequence,
        policy_version: version,
        num_envs: ENVS,
        num_steps: STEPS,
        observations: draw(n * 24),
        actions: draw(n * 4),
        log_probs: vec![-4.0; n],
        rewards: draw(n),
        terminated,
        truncated,
        final_observations: vec![pb::FinalObservation {
            step: 10,
            env: 1,
            observation: draw(24),
        }],
        bootstrap_observations: draw(e * 24),
        episodes: vec![
            summary(0, -100.0, 40, pb::Outcome::Fell),
            summary(1, 20.0, 1600, pb::Outcome::TimeLimit),
        ],
        slots: vec![],
    }
}

async fn push(
    c: &mut Client,
    fragments: Vec<pb::RolloutFragment>,
) -> Result<pb::PushRolloutsReply, Status> {
    push_within(DEADLINE, c, fragments).await
}

/// Streams `fragments` in one PushRollouts call, which must answer within `deadline`.
pub(super) async fn push_within(
    deadline: Duration,
    c: &mut Client,
    fragments: Vec<pb::RolloutFragment>,
) -> Result<pb::PushRolloutsReply, Status> {
    timeout(deadline, c.push_rollouts(tokio_stream::iter(fragments)))
        .await
        .expect("push answers in time")
        .map(|r| r.into_inner())
}

async fn status(c: &mut Client) -> pb::TrainingStatus {
    c.get_status(pb::StatusRequest {})
        .await
        .expect("status")
        .into_inner()
}

/// Polls status until `ready` holds.
async fn wait_for(
    c: &mut Client,
    ready: impl Fn(&pb::TrainingStatus) -> bool,
) -> pb::TrainingStatus {
    let polled = timeout(DEADLINE, async {
        loop {
            let s = status(c).await;
            if ready(&s) {
                return s;
            }
            tokio::time::sleep(Duration::from_millis(10)).await;
        }
    })
    .await;
    match polled {
        Ok(s) => s,
        Err(_) => panic!("condition not reached; status: {:?}", status(c).await),
    }
}

/// Subscribes actor `id` to the weights from version 0.
async fn subscribe(c: &mut Client, id: u64) -> Streaming<pb::WeightsChunk> {
    c.subscribe_weights(pb::SubscribeWeightsRequest {
        actor_id: id,
        have_version: 0,
    })
    .await
    .expect("subscribe")
    .into_inner()
}

/// Reads weight chunks until a whole version arrives.
async fn next_weights(stream: &mut Streaming<pb::WeightsChunk>) -> AssembledWeights {
    let mut asm = WeightsAssembler::default();
    loop {
        let chunk = timeout(DEADLINE, stream.message())
            .await
            .expect("weights in time")
            .expect("stream ok")
            .expect("stream open");
        if let Some(whole) = asm.push(chunk).expect("chunks in order") {
            return whole;
        }
    }
}

/// The next whole version's bundle.
async fn next_bundle(stream: &mut Streaming<pb::WeightsChunk>) -> PolicyBundle {
    let whole = next_weights(stream).await;
    let bundle = PolicyBundle::from_bytes(&whole.bytes).expect("a valid bundle");
    assert_eq!(bundle.version, whole.version);
    bundle
}

fn rejections(s: &pb::TrainingStatus) -> pb::RejectionCounts {
    s.rejections.expect("rejection counts")
}

#[tokio::test]
async fn register_hands_out_ids_disjoint_seed_ranges_and_the_env() {
    let server = start(learner_config(10_000)).await;
    let mut c = client(server.addr).await;
    let replies = [
        register(&mut c, "a").await,
        register(&mut c, "b").await,
        register(&mut c, "c").await,
    ];
    let ids: Vec<u64> = replies.iter().map(|r| r.actor_id).collect();
    assert_eq!(ids, [1, 2, 3]);
    for (i, a) in replies.iter().enumerate() {
        for b in &replies[i + 1..] {
            let (a0, a1) = (a.seed_start, a.seed_start + (a.seed_count - 1));
            let (b0, b1) = (b.seed_start, b.seed_start + (b.seed_count - 1));
            assert!(
                a1 < b0 || b1 < a0,
                "ranges of {} and {} overlap",
                a.actor_id,
                b.actor_id
            );
            assert_ne!(a.sampling_seed, b.sampling_seed);
        }
    }
    let r = &replies[0];
    assert_eq!(r.seed_count, 1 << 32);
    assert_eq!((r.num_envs, r.reproducible), (ENVS, false));
    let env = r.env.clone().expect("env spec");
    assert_eq!(env.env_id, "BipedalWalker-v3");
    assert_eq!(
        (env.max_episode_steps, env.obs_dim, env.act_dim),
        (1600, 24, 4)
    );
    let rollout = r.rollout.expect("rollout settings");
    assert_eq!((rollout.fragment_steps, rollout.max_policy_lag), (STEPS, 1));

    let info = c
        .get_info(pb::InfoRequest {})
        .await
        .expect("info")
        .into_inner();
    assert_eq!(
        (info.protocol_version, info.env_id.as_str()),
        (stride_proto::PROTOCOL_VERSION, "BipedalWalker-v3")
    );
    let wrong = c
        .register(pb::RegisterRequest {
            protocol_version: stride_proto::PROTOCOL_VERSION + 1,
            name: "future".into(),
            num_envs: 1,
        })
        .await
        .expect_err("a newer protocol");
    assert_eq!(wrong.code(), Code::FailedPrecondition);
    let none = c
        .register(pb::RegisterRequest {
            protocol_version: stride_proto::PROTOCOL_VERSION,
            name: "empty".into(),
            num_envs: 0,
        })
        .await
        .expect_err("no envs");
    assert_eq!(none.code(), Code::InvalidArgument);
    c.deregister(pb::DeregisterRequest { actor_id: 2 })
        .await
        .expect("deregister");
    let gone = c
        .subscribe_weights(pb::SubscribeWeightsRequest {
            actor_id: 2,
            have_version: 0,
        })
        .await
        .expect_err("deregistered");
    assert_eq!(gone.code(), Code::FailedPrecondition);
    let s = status(&mut c).await;
    let ids: Vec<u64> = s.actors.iter().map(|a| a.actor_id).collect();
    assert_eq!(ids, [1, 3]);
    assert!(
        s.actors[0].peer.starts_with("127.0.0.1:"),
        "{}",
        s.actors[0].peer
    );
    let r = rejections(&s);
    assert_eq!((r.other, r.unknown_actor), (2, 1));
    server.stop().await;
}

#[tokio::test]
async fn each_version_is_streamed_with_the_obstacle_curriculums_difficulty() {
    let mut config = learner_config(128);
    config.train.env_id = stride_common::env::EnvId::BipedalWalkerHardcore;
    config.train.train_env.obstacle_curriculum = Some(ObstacleCurriculum {
        start_share: 0.0,
        full_at: 1.0,
    });
    let server = start(config).await;
    let mut c = client(server.addr).await;
    let id = register(&mut c, "worker").await.actor_id;
    let mut weights = subscribe(&mut c, id).await;
    let v0 = next_weights(&mut weights).await;
    assert_eq!((v0.version, v0.variation.difficulty), (0, 0.0));
    // One 64-sample batch is half the 128-step budget, so half the way to Hardcore.
    push(&mut c, vec![fragment(id, 0, 0, 1), fragment(id, 1, 0, 2)])
        .await
        .expect("valid fragments");
    let v1 = next_weights(&mut weights).await;
    assert_eq!((v1.version, v1.variation.difficulty), (1, 0.5));
    server.stop().await;
}

#[tokio::test]
async fn valid_fragments_train_and_the_new_version_is_streamed() {
    let server = start(learner_config(10_000)).await;
    let mut c = client(server.addr).await;
    let id = register(&mut c, "worker").await.actor_id;
    let mut weights = subscribe(&mut c, id).await;
    let v0 = next_bundle(&mut weights).await;
    assert_eq!(v0.version, 0);
    assert_eq!(v0.obs_norm.as_ref().map(|n| n.stats().count()), Some(0.0));

    // Two fragments of 2 × 16 steps fill the 64-sample batch.
    let reply = push(&mut c, vec![fragment(id, 0, 0, 1), fragment(id, 1, 0, 2)])
        .await
        .expect("valid fragments");
    assert_eq!((reply.accepted, reply.dropped_stale), (2, 0));
    let v1 = next_bundle(&mut weights).await;
    assert_eq!(v1.version, 1);
    assert_ne!(
        v1.policy.params(),
        v0.policy.params(),
        "the update changed the weights"
    );
    assert_eq!(v1.obs_norm.as_ref().map(|n| n.stats().count()), Some(64.0));
    assert!(v1.return_stats.is_some());

    // One version behind is within the lag limit of 1 set in learner_config.
    let reply = push(&mut c, vec![fragment(id, 2, 0, 3)])
        .await
        .expect("lag 1");
    assert_eq!(reply.accepted, 1);
    let s = wait_for(&mut c, |s| s.env_steps == 96).await;
    assert_eq!((s.policy_version, s.updates, s.total_steps), (1, 1, 10_000));
    assert!(!s.finished);
    assert!(s.steps_per_second > 0.0 && s.uptime_seconds > 0.0);
    let u = s.last_update.expect("an update ran");
    assert!(u.policy_loss.is_finite() && u.value_loss > 0.0 && u.seconds > 0.0);
    assert!(u.learning_rate > 0.0);
    let ep = s.episodes.expect("episode window");
    assert_eq!((ep.count, ep.total), (6, 6));
    assert_eq!(
        (ep.min_return, ep.max_return, ep.mean_return),
        (-100.0, 20.0, -40.0)
    );
    let a = &s.actors[0];
    assert_eq!(
        (a.actor_id, a.name.as_str(), a.num_envs),
        (id, "worker", ENVS)
    );
    assert_eq!(
        (
            a.env_steps,
            a.fragments_accepted,
            a.fragments_dropped,
            a.last_lag
        ),
        (96, 3, 0, 1)
    );
    assert!(a.steps_per_second > 0.0 && a.seconds_since_seen < 5.0);
    assert!(!a.connected, "the upload stream has ended");
    assert_eq!(s.policy_lag.expect("histogram").counts, vec![2, 1, 0]);
    server.stop().await;
}

/// Waits until `steps` env steps are trained on and returns the policy version.
async fn settled_version(c: &mut Client, steps: u64) -> u64 {
    wait_for(c, |s| s.env_steps == steps).await.policy_version
}

/// The well-behaved actor: one fragment with the newest version and the next sequence.
async fn push_good(c: &mut Client, id: u64, seq: &mut u64, sent: &mut u64) {
    let v = settled_version(c, *sent).await;
    let r = push(c, vec![fragment(id, *seq, v, 100 + *seq)]).await;
    assert_eq!(r.expect("the good actor is unaffected").accepted, 1);
    *seq += 1;
    *sent += 32;
}

#[tokio::test]
async fn bad_input_gets_its_code_and_counter_while_training_goes_on() {
    let server = start(learner_config(10_000)).await;
    let mut c = client(server.addr).await;
    let bad = register(&mut c, "bad").await.actor_id;
    let good = register(&mut c, "good").await.actor_id;
    // Valid env steps pushed so far; the good actor acts with the newest version, as a real
    // one would, so its fragments never go stale while the bad one's are refused.
    let (mut sent, mut good_seq) = (0u64, 0u64);
    let expect = async |c: &mut Client, f: pb::RolloutFragment, code: Code, text: &str| {
        let err = push(c, vec![f]).await.expect_err("refused");
        assert_eq!(err.code(), code, "{}", err.message());
        assert!(
            err.message().contains(text),
            "{:?} lacks {text:?}",
            err.message()
        );
    };

    let mut f = fragment(bad, 0, 0, 1);
    f.observations.pop();
    expect(
        &mut c,
        f,
        Code::InvalidArgument,
        "observations has 767 values, expected 768",
    )
    .await;
    assert_eq!(rejections(&status(&mut c).await).bad_shape, 1);
    push_good(&mut c, good, &mut good_seq, &mut sent).await;

    let mut f = fragment(bad, 0, 0, 1);
    f.rewards[3] = f32::NAN;
    expect(&mut c, f, Code::InvalidArgument, "rewards[3]").await;
    assert_eq!(rejections(&status(&mut c).await).non_finite, 1);

    expect(
        &mut c,
        fragment(999, 0, 0, 1),
        Code::FailedPrecondition,
        "actor id 999",
    )
    .await;
    assert_eq!(rejections(&status(&mut c).await).unknown_actor, 1);

    expect(
        &mut c,
        fragment(bad, 0, 5, 1),
        Code::FailedPrecondition,
        "policy version 5",
    )
    .await;
    assert_eq!(rejections(&status(&mut c).await).future_version, 1);
    push_good(&mut c, good, &mut good_seq, &mut sent).await;

    // None of the refused fragments used up sequence 0.
    let v = settled_version(&mut c, sent).await;
    sent += 32;
    assert_eq!(
        push(&mut c, vec![fragment(bad, 0, v, 1)])
            .await
            .expect("valid")
            .accepted,
        1
    );
    expect(
        &mut c,
        fragment(bad, 0, 0, 1),
        Code::FailedPrecondition,
        "sequence 0, expected 1",
    )
    .await;
    expect(
        &mut c,
        fragment(bad, 5, 0, 1),
        Code::FailedPrecondition,
        "sequence 5, expected 1",
    )
    .await;
    assert_eq!(rejections(&status(&mut c).await).bad_sequence, 2);

    // Over the 64 KiB limit on the wire (random values do not compress), and only once
    // decompressed (zeros do).
    let mut f = fragment(bad, 1, 0, 1);
    let mut big = vec![0.0; 20_000];
    fill_standard_normal(&mut rng_from_seed(4, 4), &mut big);
    f.observations = big;
    expect(&mut c, f, Code::ResourceExhausted, "too large").await;
    let mut f = fragment(bad, 1, 0, 1);
    f.observations = vec![0.0; 20_000];
    expect(&mut c, f, Code::ResourceExhausted, "size limit").await;
    assert_eq!(rejections(&status(&mut c).await).oversized, 2);
    push_good(&mut c, good, &mut good_seq, &mut sent).await;

    // A stream that starts well and turns bad keeps what came before the bad fragment.
    let v = settled_version(&mut c, sent).await;
    sent += 32;
    let mut nan = fragment(good, good_seq + 1, v, 9);
    nan.actions[0] = f32::INFINITY;
    let err = push(&mut c, vec![fragment(good, good_seq, v, 8), nan])
        .await
        .expect_err("second is bad");
    assert_eq!(err.code(), Code::InvalidArgument);

    // Valid: 3 + 1 good fragments and 1 from the bad actor, 32 steps each.
    assert_eq!(sent, 5 * 32);
    let s = wait_for(&mut c, |s| s.env_steps == sent).await;
    assert_eq!(s.policy_version, 2, "two full batches trained");
    let r = rejections(&s);
    let want = pb::RejectionCounts {
        bad_shape: 1,
        non_finite: 2,
        unknown_actor: 1,
        future_version: 1,
        bad_sequence: 2,
        oversized: 2,
        unauthenticated: 0,
        other: 0,
        rate_limited: 0,
    };
    assert_eq!(r, want);
    let bad_row = s
        .actors
        .iter()
        .find(|a| a.actor_id == bad)
        .expect("bad actor listed");
    assert_eq!(bad_row.fragments_accepted, 1);
    server.stop().await;
}

#[tokio::test]
async fn tokens_are_required_except_for_health_and_reflection() {
    let server = start(learner_config(10_000)).await;
    for token in [None, Some("wrong"), Some("test-tokenX")] {
        let mut c = client_with(server.addr, token).await;
        let err = c.get_info(pb::InfoRequest {}).await.expect_err("refused");
        assert_eq!(err.code(), Code::Unauthenticated, "token {token:?}");
        assert!(err.message().contains("Bearer"), "{}", err.message());
        assert!(
            !err.message().contains(TOKEN),
            "the expected token never leaks"
        );
    }
    let mut c = client_with(server.addr, None).await;
    let err = c
        .push_rollouts(tokio_stream::iter(vec![fragment(1, 0, 0, 1)]))
        .await
        .expect_err("refused");
    assert_eq!(err.code(), Code::Unauthenticated);
    let s = status(&mut client(server.addr).await).await;
    assert_eq!(rejections(&s).unauthenticated, 4);

    use tonic_health::pb::health_check_response::ServingStatus;
    use tonic_health::pb::{HealthCheckRequest, health_client::HealthClient};
    let mut health = HealthClient::new(channel(server.addr).await);
    let reply = health
        .check(HealthCheckRequest {
            service: "stride.v1.Learner".into(),
        })
        .await
        .expect("health needs no token")
        .into_inner();
    assert_eq!(reply.status(), ServingStatus::Serving);

    use tonic_reflection::pb::v1::ServerReflectionRequest;
    use tonic_reflection::pb::v1::server_reflection_client::ServerReflectionClient;
    use tonic_reflection::pb::v1::server_reflection_request::MessageRequest;
    use tonic_reflection::pb::v1::server_reflection_response::MessageResponse;
    let mut reflection = ServerReflectionClient::new(channel(server.addr).await);
    let ask = ServerReflectionRequest {
        host: String::new(),
        message_request: Some(MessageRequest::ListServices(String::new())),
    };
    let mut answers = reflection
        .server_reflection_info(tokio_stream::iter(vec![ask]))
        .await
        .expect("reflection needs no token")
        .into_inner();
    let answer = answers.message().await.expect("ok").expect("one answer");
    let Some(MessageResponse::ListServicesResponse(list)) = answer.message_response else {
        panic!("not a service list: {answer:?}");
    };
    let names: Vec<String> = list.service.into_iter().map(|s| s.name).collect();
    assert!(
        names.contains(&"stride.v1.Learner".to_string()),
        "{names:?}"
    );
    server.stop().await;
}

#[tokio::test]
async fn stale_fragments_are_dropped_and_counted() {
    let mut config = learner_config(10_000);
    config.max_policy_lag = 0;
    let server = start(config).await;
    let mut c = client(server.addr).await;
    let id = register(&mut c, "slow").await.actor_id;
    push(&mut c, vec![fragment(id, 0, 0, 1), fragment(id, 1, 0, 2)])
        .await
        .expect("valid");
    wait_for(&mut c, |s| s.policy_version == 1).await;
    let reply = push(&mut c, vec![fragment(id, 2, 0, 3)])
        .await
        .expect("stale is not an error");
    assert_eq!((reply.accepted, reply.dropped_stale), (0, 1));
    let s = status(&mut c).await;
    assert_eq!(s.env_steps, 64, "the stale fragment never reached a batch");
    let lag = s.policy_lag.expect("histogram");
    assert_eq!((lag.counts, lag.dropped), (vec![2, 1], 1));
    let a = &s.actors[0];
    assert_eq!(
        (a.fragments_accepted, a.fragments_dropped, a.last_lag),
        (2, 1, 1)
    );
    // The dropped fragment used its sequence number; a fresh one continues.
    let reply = push(&mut c, vec![fragment(id, 3, 1, 4)])
        .await
        .expect("current");
    assert_eq!(reply.accepted, 1);
    server.stop().await;
}

#[tokio::test]
async fn the_budget_finishes_training_and_shutdown_ends_open_streams() {
    let server = start(learner_config(64)).await;
    let mut c = client(server.addr).await;
    let id = register(&mut c, "last").await.actor_id;
    let mut weights = subscribe(&mut c, id).await;
    assert_eq!(next_bundle(&mut weights).await.version, 0);
    let mut watch = c
        .watch_status(pb::WatchStatusRequest { interval_ms: 1 })
        .await
        .expect("watch")
        .into_inner();
    push(&mut c, vec![fragment(id, 0, 0, 1), fragment(id, 1, 0, 2)])
        .await
        .expect("valid");
    let s = wait_for(&mut c, |s| s.finished).await;
    assert_eq!((s.env_steps, s.policy_version), (64, 1));
    let err = push(&mut c, vec![fragment(id, 2, 1, 3)])
        .await
        .expect_err("finished");
    assert_eq!(err.code(), Code::OutOfRange);
    assert!(
        err.message().contains("training finished"),
        "{}",
        err.message()
    );
    // The watch stream delivers snapshots (at least 100 ms apart) until shutdown.
    let first = watch.message().await.expect("ok").expect("a snapshot");
    assert_eq!(first.env_id, "BipedalWalker-v3");
    assert_eq!(next_bundle(&mut weights).await.version, 1);
    // An upload stream that stays open without sending must not hold up the shutdown.
    let (_keep_open, pending) = tokio::sync::mpsc::channel::<pb::RolloutFragment>(1);
    let mut uploader = c.clone();
    let upload = tokio::spawn(async move {
        uploader
            .push_rollouts(tokio_stream::wrappers::ReceiverStream::new(pending))
            .await
    });
    tokio::time::sleep(Duration::from_millis(50)).await;

    server.shutdown.cancel();
    timeout(DEADLINE, server.task)
        .await
        .expect("stops in time")
        .expect("no panic")
        .expect("clean shutdown");
    let ended = timeout(DEADLINE, async {
        while let Ok(Some(_)) = watch.message().await {}
        while let Ok(Some(_)) = weights.message().await {}
    })
    .await;
    assert!(ended.is_ok(), "open streams end with the server");
    let upload = timeout(DEADLINE, upload)
        .await
        .expect("upload ends")
        .expect("no panic");
    assert!(upload.is_err(), "the open upload is ended, not answered");
}

/// `testdata/` holds a test-only CA (`ca.pem`, its key discarded) and a P-256 server
/// certificate for `localhost` and 127.0.0.1 signed by it (`server.pem`, `server.key`), made
/// with `openssl req -x509 ...` and `openssl x509 -req ...`, valid for 100 years.
fn testdata(name: &str) -> std::path::PathBuf {
    std::path::Path::new(env!("CARGO_MANIFEST_DIR"))
        .join("src/service/testdata")
        .join(name)
}

#[tokio::test]
async fn tls_serves_with_the_configured_certificate() {
    use tonic::transport::{Certificate, ClientTlsConfig};
    let mut config = learner_config(10_000);
    config.tls = Some(super::TlsPaths {
        cert: testdata("server.pem"),
        key: testdata("server.key"),
    });
    let server = start(config).await;
    // A plain-text client with the right token gets nowhere: only the missing TLS stops it.
    let plain = async {
        let ch = Endpoint::from_shared(format!("http://{}", server.addr))
            .expect("uri")
            .connect_timeout(DEADLINE)
            .connect()
            .await?;
        let bearer = format!("Bearer {TOKEN}").parse().expect("ascii");
        let mut c = LearnerClient::with_interceptor(ch, Bearer(Some(bearer)));
        c.get_info(pb::InfoRequest {}).await?;
        Ok::<_, Box<dyn std::error::Error>>(())
    };
    let refused = timeout(DEADLINE, plain).await.expect("fails in time");
    match refused {
        Ok(()) => panic!("a plain-text client with the right token was served"),
        Err(e) => assert!(
            e.downcast_ref::<Status>()
                .is_none_or(|s| s.code() != Code::Unauthenticated),
            "refused for its credentials, not for the missing TLS: {e}"
        ),
    }
    let ca = std::fs::read(testdata("ca.pem")).expect("test CA");
    let tls = ClientTlsConfig::new()
        .ca_certificate(Certificate::from_pem(ca))
        .domain_name("localhost");
    let ch = Endpoint::from_shared(format!("https://{}", server.addr))
        .expect("uri")
        .tls_config(tls)
        .expect("client TLS")
        .connect_timeout(DEADLINE)
        .connect()
        .await
        .expect("TLS handshake");
    let bearer = format!("Bearer {TOKEN}").parse().expect("ascii");
    let mut c = LearnerClient::with_interceptor(ch, Bearer(Some(bearer)));
    let info = c.get_info(pb::InfoRequest {}).await.expect("info over TLS");
    assert_eq!(
        info.into_inner().protocol_version,
        stride_proto::PROTOCOL_VERSION
    );
    server.stop().await;
}

#[tokio::test]
async fn a_missing_certificate_is_named() {
    let mut config = learner_config(10_000);
    config.tls = Some(super::TlsPaths {
        cert: testdata("absent.pem"),
        key: testdata("server.key"),
    });
    let listener = TcpListener::bind("127.0.0.1:0").await.expect("bind");
    let err = serve(listener, config, CancellationToken::new())
        .await
        .expect_err("no certificate");
    assert!(format!("{err:#}").contains("absent.pem"), "{err:#}");
}

/// An upload stream that stays open, as a real actor's does, until the sender is dropped.
struct Upload {
    tx: tokio::sync::mpsc::Sender<pb::RolloutFragment>,
    call: JoinHandle<Result<tonic::Response<pb::PushRolloutsReply>, Status>>,
}

impl Upload {
    async fn open(addr: SocketAddr) -> Upload {
        let (tx, rx) = tokio::sync::mpsc::channel(1);
        let mut c = client(addr).await;
        let call = tokio::spawn(async move {
            c.push_rollouts(tokio_stream::wrappers::ReceiverStream::new(rx))
                .await
        });
        Upload { tx, call }
    }

    async fn send(&self, f: pb::RolloutFragment) {
        self.tx.send(f).await.expect("stream open");
    }

    /// Ends the stream; the learner's reply.
    async fn close(self) -> pb::PushRolloutsReply {
        drop(self.tx);
        let reply = timeout(DEADLINE, self.call).await.expect("in time");
        reply.expect("no panic").expect("clean end").into_inner()
    }

    /// Drops the call and its connection mid-stream, as a killed actor's goes.
    fn kill(self) {
        self.call.abort();
    }
}

fn preempting(share: f32, deadline: Duration) -> LearnerConfig {
    let mut config = learner_config(10_000);
    config.preempt = Some(super::Preemption { share, deadline });
    config
}

#[tokio::test]
async fn a_preempting_round_closes_at_its_share_and_folds_late_fragments_into_the_next() {
    // Each actor owes a round one fragment of half a batch; a share of 0.5 closes a round
    // once one of them has delivered.
    let server = start(preempting(0.5, DEADLINE * 3)).await;
    let mut c = client(server.addr).await;
    let fast = register(&mut c, "fast").await;
    let slow = register(&mut c, "slow").await;
    assert!(fast.synchronous && !fast.reproducible && fast.slots.is_empty());
    let (fast_up, slow_up) = (
        Upload::open(server.addr).await,
        Upload::open(server.addr).await,
    );
    fast_up.send(fragment(fast.actor_id, 0, 0, 1)).await;
    wait_for(&mut c, |s| s.policy_version == 1).await;
    // The slow actor's fragment of version 0 comes after its round closed: lag 1, trained on
    // in the next round with the stale-policy correction, without closing that round.
    slow_up.send(fragment(slow.actor_id, 0, 0, 2)).await;
    wait_for(&mut c, |s| s.env_steps == 64).await;
    assert_eq!(status(&mut c).await.policy_version, 1);
    fast_up.send(fragment(fast.actor_id, 1, 1, 3)).await;
    let s = wait_for(&mut c, |s| s.policy_version == 2).await;
    assert_eq!(s.env_steps, 96);
    assert_eq!(s.policy_lag.expect("histogram").counts, vec![2, 1, 0]);
    let shares: Vec<f64> = s.actors.iter().map(|a| a.batch_share).collect();
    assert_eq!(shares, [0.5, 0.5], "round 2 held one fragment of each");
    // Past the lag limit a late fragment is dropped and counted against its actor.
    fast_up.send(fragment(fast.actor_id, 2, 2, 4)).await;
    wait_for(&mut c, |s| s.policy_version == 3).await;
    slow_up.send(fragment(slow.actor_id, 1, 1, 5)).await;
    let reply = slow_up.close().await;
    assert_eq!((reply.accepted, reply.dropped_stale), (1, 1));
    let s = status(&mut c).await;
    let a = s.actors.iter().find(|a| a.actor_id == slow.actor_id);
    assert_eq!(a.map(|a| (a.fragments_dropped, a.last_lag)), Some((1, 2)));
    fast_up.close().await;
    server.stop().await;
}

#[tokio::test]
async fn a_preempting_round_waits_for_a_missing_actor_no_longer_than_its_deadline() {
    let deadline = Duration::from_millis(400);
    let server = start(preempting(1.0, deadline)).await;
    let mut c = client(server.addr).await;
    let alive = register(&mut c, "alive").await.actor_id;
    let _silent = register(&mut c, "silent").await.actor_id;
    let up = Upload::open(server.addr).await;
    let sent = tokio::time::Instant::now();
    up.send(fragment(alive, 0, 0, 1)).await;
    let s = wait_for(&mut c, |s| s.policy_version == 1).await;
    let waited = sent.elapsed();
    assert!(
        waited >= deadline && waited < deadline * 5,
        "the round closed after {waited:?} for a deadline of {deadline:?}"
    );
    assert_eq!(s.env_steps, 32, "trained on the half that arrived");
    let a = &s.actors[0];
    assert!(
        a.idle_seconds >= 0.9 * deadline.as_secs_f64() && a.batch_share == 1.0,
        "{a:?}"
    );
    // The silent actor has missed its chance to join: the live one alone is owed now, and
    // its next fragment closes the round at once.
    let sent = tokio::time::Instant::now();
    up.send(fragment(alive, 1, 1, 2)).await;
    wait_for(&mut c, |s| s.policy_version == 2).await;
    assert!(sent.elapsed() < deadline, "{:?}", sent.elapsed());
    up.close().await;
    server.stop().await;
}

#[tokio::test]
async fn a_preempting_round_closes_when_a_silent_joiners_grace_ends_not_at_its_deadline() {
    // A joining actor is owed for its grace (the deadline after it registered). The round
    // opens half a grace later, so its own deadline is half a grace after the grace ends.
    let grace = Duration::from_secs(4);
    let server = start(preempting(1.0, grace)).await;
    let mut c = client(server.addr).await;
    let alive = register(&mut c, "alive").await.actor_id;
    let joined = tokio::time::Instant::now();
    let _silent = register(&mut c, "silent").await.actor_id;
    let up = Upload::open(server.addr).await;
    tokio::time::sleep(grace / 2).await;
    let sent = tokio::time::Instant::now();
    up.send(fragment(alive, 0, 0, 1)).await;
    let s = wait_for(&mut c, |s| s.policy_version == 1).await;
    let (since_join, since_sent) = (joined.elapsed(), sent.elapsed());
    assert!(
        since_join >= grace,
        "closed {since_join:?} after the silent actor registered, inside its grace"
    );
    assert!(
        since_sent < grace * 3 / 4,
        "closed {since_sent:?} after it opened: at its deadline ({grace:?}), not when the grace ended"
    );
    assert_eq!(s.env_steps, 32, "trained on the live actor's fragment");
    up.close().await;
    server.stop().await;
}

/// How the actor a preempting round waits for goes.
#[derive(Clone, Copy, Debug)]
enum Leaving {
    Killed,
    Deregistered,
}

/// Two actors, a share of 1 and a deadline the test never comes near: round 1 holds the live
/// actor's fragment and waits for the other's, which goes as `leaving` says instead; only
/// that can close the round in time.
async fn round_closes_when_the_awaited_actor(leaving: Leaving) {
    let server = start(preempting(1.0, DEADLINE * 3)).await;
    let mut c = client(server.addr).await;
    let alive = register(&mut c, "alive").await.actor_id;
    let going = register(&mut c, "going").await.actor_id;
    let (alive_up, going_up) = (
        Upload::open(server.addr).await,
        Upload::open(server.addr).await,
    );
    alive_up.send(fragment(alive, 0, 0, 1)).await;
    going_up.send(fragment(going, 0, 0, 2)).await;
    wait_for(&mut c, |s| s.policy_version == 1).await;
    alive_up.send(fragment(alive, 1, 1, 3)).await;
    wait_for(&mut c, |s| s.env_steps == 96).await;
    tokio::time::sleep(Duration::from_millis(200)).await;
    assert_eq!(
        status(&mut c).await.policy_version,
        1,
        "the round waits while the streaming actor is owed its fragment"
    );
    let gone = tokio::time::Instant::now();
    match leaving {
        Leaving::Killed => going_up.kill(),
        Leaving::Deregistered => {
            c.deregister(pb::DeregisterRequest { actor_id: going })
                .await
                .expect("deregistered");
        }
    }
    let s = wait_for(&mut c, |s| s.policy_version == 2).await;
    assert!(
        gone.elapsed() < DEADLINE / 2,
        "{leaving:?}: {:?}",
        gone.elapsed()
    );
    assert_eq!(
        s.env_steps, 96,
        "trained on the live actor's fragment alone"
    );
    alive_up.close().await;
    server.stop().await;
}

#[tokio::test]
async fn a_preempting_round_closes_once_the_actor_it_waits_for_is_killed() {
    round_closes_when_the_awaited_actor(Leaving::Killed).await;
}

#[tokio::test]
async fn a_preempting_round_closes_once_the_actor_it_waits_for_deregisters() {
    round_closes_when_the_awaited_actor(Leaving::Deregistered).await;
}
