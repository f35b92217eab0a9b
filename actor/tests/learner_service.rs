//! The actor against a fake learner on 127.0.0.1: a tonic server implementing the contract
//! that registers actors, serves real policy bundles in chunks and records every fragment.
//! Each fake runs on its own runtime thread, so stopping it drops its connections the way a
//! crashing learner process would.

use std::net::SocketAddr;
use std::sync::atomic::{AtomicUsize, Ordering};
use std::sync::{Arc, Mutex};
use std::time::{Duration, Instant};

use stride_actor::{ActorConfig, ActorError, BackoffConfig, CancellationToken, run};
use stride_common::env::{ACT_DIM, OBS_DIM, VecEnv, WalkerConfig};
use stride_common::policy::{ActorCritic, ObsNormalizer, PolicyBundle, PolicySpec};
use stride_common::rollout::Fragment;
use stride_proto::convert::{fragment_from_pb, weights_to_chunks};
use stride_proto::pb;
use stride_proto::pb::learner_server::{Learner, LearnerServer};
use tokio::sync::{mpsc, oneshot, watch};
use tokio_stream::wrappers::{ReceiverStream, TcpListenerStream};
use tonic::codec::CompressionEncoding;
use tonic::service::interceptor::InterceptedService;
use tonic::transport::{Identity, Server, ServerTlsConfig};
use tonic::{Request, Response, Status, Streaming};

const TOKEN: &str = "test-token";
const TIME_LIMIT: u32 = 40;
const FRAGMENT_STEPS: u32 = 8;

fn walker() -> WalkerConfig {
    WalkerConfig {
        max_episode_steps: Some(TIME_LIMIT),
        ..WalkerConfig::normal()
    }
}

fn seed_start(actor_id: u64) -> u64 {
    actor_id * 1_000_000
}

/// A real bundle of the walker's 24 → 64 → 64 → 4 policy with observation statistics.
fn bundle_bytes(version: u64) -> Vec<u8> {
    let policy = ActorCritic::new(PolicySpec::new(OBS_DIM, ACT_DIM, vec![64, 64]), version)
        .expect("valid spec");
    let mut norm = ObsNormalizer::new(OBS_DIM, 10.0, 1e-8);
    let raw: Vec<f32> = (0..OBS_DIM * 8).map(|i| (i as f32 * 0.61).cos()).collect();
    norm.update(&raw).expect("shape");
    PolicyBundle {
        version,
        policy,
        obs_norm: Some(norm),
        return_stats: None,
    }
    .to_bytes()
}

#[derive(Default)]
struct Record {
    registered: Vec<pb::RegisterRequest>,
    register_calls: usize,
    deregistered: Vec<u64>,
    fragments: Vec<Fragment>,
    next_sequence: std::collections::HashMap<u64, u64>,
}

/// How the fake misbehaves.
#[derive(Clone, Copy, Default)]
struct Quirks {
    /// Fail the upload stream of the first actor after this many fragments.
    drop_first_stream_after: Option<usize>,
    /// Never answer Register.
    hang_register: bool,
}

#[derive(Clone)]
struct Fake {
    first_actor_id: u64,
    quirks: Quirks,
    record: Arc<Mutex<Record>>,
    weights: Arc<watch::Sender<(u64, Arc<Vec<u8>>)>>,
}

impl Fake {
    fn new(first_actor_id: u64, quirks: Quirks) -> Self {
        let (tx, _) = watch::channel((3, Arc::new(bundle_bytes(3))));
        Self {
            first_actor_id,
            quirks,
            record: Arc::default(),
            weights: Arc::new(tx),
        }
    }

    fn publish(&self, version: u64) {
        self.weights
            .send_replace((version, Arc::new(bundle_bytes(version))));
    }

    fn with<T>(&self, f: impl FnOnce(&mut Record) -> T) -> T {
        f(&mut self.record.lock().expect("not poisoned"))
    }

    fn fragments_of(&self, actor_id: u64) -> Vec<Fragment> {
        self.with(|r| {
            r.fragments
                .iter()
                .filter(|f| f.actor_id == actor_id)
                .cloned()
                .collect()
        })
    }
}

#[tonic::async_trait]
impl Learner for Fake {
    async fn get_info(
        &self,
        _: Request<pb::InfoRequest>,
    ) -> Result<Response<pb::InfoReply>, Status> {
        Ok(Response::new(pb::InfoReply {
            protocol_version: stride_proto::PROTOCOL_VERSION,
            env_id: "BipedalWalker-v3".into(),
        }))
    }

    async fn register(
        &self,
        request: Request<pb::RegisterRequest>,
    ) -> Result<Response<pb::RegisterReply>, Status> {
        self.with(|r| r.register_calls += 1);
        if self.quirks.hang_register {
            std::future::pending::<()>().await;
        }
        let req = request.into_inner();
        let num_envs = req.num_envs;
        let actor_id = self.with(|r| {
            r.registered.push(req);
            self.first_actor_id + r.registered.len() as u64 - 1
        });
        Ok(Response::new(pb::RegisterReply {
            actor_id,
            env: Some(pb::EnvSpec {
                env_id: "BipedalWalker-v3".into(),
                max_episode_steps: TIME_LIMIT,
                obs_dim: OBS_DIM as u32,
                act_dim: ACT_DIM as u32,
            }),
            rollout: Some(pb::RolloutSettings {
                fragment_steps: FRAGMENT_STEPS,
                max_policy_lag: 4,
            }),
            seed_start: seed_start(actor_id),
            seed_count: 1_000_000,
            slots: vec![],
            reproducible: false,
            num_envs,
            sampling_seed: actor_id,
            slot_count: 0,
            synchronous: false,
        }))
    }

    async fn deregister(
        &self,
        request: Request<pb::DeregisterRequest>,
    ) -> Result<Response<pb::DeregisterReply>, Status> {
        let id = request.into_inner().actor_id;
        self.with(|r| r.deregistered.push(id));
        Ok(Response::new(pb::DeregisterReply {}))
    }

    type SubscribeWeightsStream = ReceiverStream<Result<pb::WeightsChunk, Status>>;

    async fn subscribe_weights(
        &self,
        _: Request<pb::SubscribeWeightsRequest>,
    ) -> Result<Response<Self::SubscribeWeightsStream>, Status> {
        let (tx, rx) = mpsc::channel(4);
        let mut versions = self.weights.subscribe();
        tokio::spawn(async move {
            loop {
                let (version, bytes) = versions.borrow_and_update().clone();
                // Small chunks, so that reassembly is exercised.
                for chunk in weights_to_chunks(version, &bytes, 4096, &Default::default()) {
                    if tx.send(Ok(chunk)).await.is_err() {
                        return;
                    }
                }
                if versions.changed().await.is_err() {
                    return;
                }
            }
        });
        Ok(Response::new(ReceiverStream::new(rx)))
    }

    async fn push_rollouts(
        &self,
        request: Request<Streaming<pb::RolloutFragment>>,
    ) -> Result<Response<pb::PushRolloutsReply>, Status> {
        let mut stream = request.into_inner();
        let mut accepted = 0;
        while let Some(message) = stream.message().await? {
            let f =
                fragment_from_pb(message).map_err(|e| Status::invalid_argument(e.to_string()))?;
            f.validate(OBS_DIM, ACT_DIM, 10_000)
                .map_err(|e| Status::invalid_argument(e.to_string()))?;
            let first = self.first_actor_id;
            let drop_now = self.with(|r| {
                let expected = r.next_sequence.entry(f.actor_id).or_insert(0);
                if f.sequence != *expected {
                    return Err(Status::failed_precondition(format!(
                        "sequence {} where {} was expected",
                        f.sequence, expected
                    )));
                }
                *expected += 1;
                r.fragments.push(f.clone());
                let n = r.fragments.iter().filter(|g| g.actor_id == first).count();
                Ok(f.actor_id == first && self.quirks.drop_first_stream_after == Some(n))
            })?;
            accepted += 1;
            if drop_now {
                return Err(Status::unavailable("simulated stream failure"));
            }
        }
        Ok(Response::new(pb::PushRolloutsReply {
            accepted,
            dropped_stale: 0,
        }))
    }

    async fn get_status(
        &self,
        _: Request<pb::StatusRequest>,
    ) -> Result<Response<pb::TrainingStatus>, Status> {
        Err(Status::unimplemented("not in the fake"))
    }

    type WatchStatusStream = ReceiverStream<Result<pb::TrainingStatus, Status>>;

    async fn watch_status(
        &self,
        _: Request<pb::WatchStatusRequest>,
    ) -> Result<Response<Self::WatchStatusStream>, Status> {
        Err(Status::unimplemented("not in the fake"))
    }
}

fn check_token(request: Request<()>) -> Result<Request<()>, Status> {
    let expected = format!("Bearer {TOKEN}");
    match request.metadata().get("authorization") {
        Some(t) if t.to_str().ok() == Some(expected.as_str()) => Ok(request),
        _ => Err(Status::unauthenticated("missing or wrong token")),
    }
}

/// A fake learner serving on its own runtime thread.
struct Running {
    addr: SocketAddr,
    stop: oneshot::Sender<()>,
    thread: std::thread::JoinHandle<()>,
}

async fn serve(fake: Fake, port: u16) -> Running {
    serve_tls(fake, port, None).await
}

/// Serves the fake with TLS when `identity` is given.
async fn serve_tls(fake: Fake, port: u16, identity: Option<Identity>) -> Running {
    let (addr_tx, addr_rx) = oneshot::channel();
    let (stop, stop_rx) = oneshot::channel::<()>();
    let thread = std::thread::spawn(move || {
        let rt = tokio::runtime::Builder::new_multi_thread()
            .worker_threads(1)
            .enable_all()
            .build()
            .expect("runtime");
        rt.block_on(async move {
            let listener = tokio::net::TcpListener::bind(("127.0.0.1", port))
                .await
                .expect("bind");
            addr_tx
                .send(listener.local_addr().expect("addr"))
                .expect("test waits");
            let service = LearnerServer::new(fake)
                .accept_compressed(CompressionEncoding::Zstd)
                .send_compressed(CompressionEncoding::Zstd);
            let mut builder = Server::builder();
            if let Some(identity) = identity {
                builder = builder
                    .tls_config(ServerTlsConfig::new().identity(identity))
                    .expect("TLS config");
            }
            tokio::spawn(
                builder
                    .add_service(InterceptedService::new(service, check_token))
                    .serve_with_incoming(TcpListenerStream::new(listener)),
            );
            let _ = stop_rx.await;
        });
        // Dropping the runtime drops every connection task: the actor sees a dead learner.
        drop(rt);
    });
    let addr = addr_rx.await.expect("server started");
    Running { addr, stop, thread }
}

impl Running {
    async fn stop(self) {
        let _ = self.stop.send(());
        tokio::task::spawn_blocking(move || self.thread.join())
            .await
            .expect("join task")
            .expect("server thread");
    }
}

fn config(addr: SocketAddr) -> ActorConfig {
    ActorConfig {
        num_envs: 2,
        name: "test-actor".into(),
        rpc_timeout: Duration::from_secs(2),
        deregister_timeout: Duration::from_secs(1),
        shutdown_grace: Duration::from_secs(2),
        backoff: BackoffConfig {
            initial: Duration::from_millis(20),
            max: Duration::from_millis(200),
            jitter: true,
        },
        jitter_seed: 1,
        ..ActorConfig::new(format!("http://{addr}"), TOKEN)
    }
}

async fn wait_until(what: &str, limit: Duration, mut done: impl FnMut() -> bool) {
    let start = Instant::now();
    while !done() {
        assert!(start.elapsed() < limit, "timed out waiting for {what}");
        tokio::time::sleep(Duration::from_millis(10)).await;
    }
}

/// Checks one registration's fragments: numbered 0, 1, 2, ..., valid, and starting from the
/// registration's seeds.
fn check_stream(fragments: &[Fragment], actor_id: u64) {
    assert!(!fragments.is_empty());
    for (i, f) in fragments.iter().enumerate() {
        assert_eq!((f.actor_id, f.sequence), (actor_id, i as u64));
        assert_eq!((f.num_envs, f.num_steps), (2, FRAGMENT_STEPS as usize));
        assert_eq!(f.validate(OBS_DIM, ACT_DIM, 10_000), Ok(()));
    }
    let fresh = VecEnv::new(walker(), 2, seed_start(actor_id));
    assert_eq!(
        &fragments[0].observations[..2 * OBS_DIM],
        fresh.observations(),
        "actor {actor_id} starts its envs from its own seed range"
    );
}

const PATIENCE: Duration = Duration::from_secs(20);

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn streams_fragments_follows_new_weights_and_deregisters_on_shutdown() {
    let fake = Fake::new(1, Quirks::default());
    let server = serve(fake.clone(), 0).await;
    let shutdown = CancellationToken::new();
    let actor = tokio::spawn(run(config(server.addr), shutdown.clone()));

    wait_until("two fragments", PATIENCE, || {
        fake.fragments_of(1).len() >= 2
    })
    .await;
    fake.publish(4);
    wait_until("a fragment of version 4", PATIENCE, || {
        fake.fragments_of(1).iter().any(|f| f.policy_version == 4)
    })
    .await;
    shutdown.cancel();
    let stopped = Instant::now();
    let exit = tokio::time::timeout(Duration::from_secs(10), actor)
        .await
        .expect("stops promptly")
        .expect("task")
        .expect("clean exit");
    assert!(
        stopped.elapsed() < Duration::from_secs(5),
        "{:?}",
        stopped.elapsed()
    );

    let fragments = fake.fragments_of(1);
    check_stream(&fragments, 1);
    assert_eq!(
        fragments[0].policy_version, 3,
        "acts only once the first version is in"
    );
    let switch = fragments
        .iter()
        .position(|f| f.policy_version == 4)
        .expect("version 4 used");
    assert!(switch >= 2);
    assert!(fragments[..switch].iter().all(|f| f.policy_version == 3));
    assert!(fragments[switch..].iter().all(|f| f.policy_version == 4));
    assert_eq!(
        exit.registrations, 1,
        "no stream was lost, so no re-registration"
    );
    assert!(exit.deregistered);
    assert_eq!(exit.fragments_accepted, fragments.len() as u64);
    assert_eq!(exit.fragments_sent, fragments.len() as u64);
    assert!(exit.stepping.env_steps >= 2 * fragments.len() as u64 * FRAGMENT_STEPS as u64);
    fake.with(|r| {
        assert_eq!(r.deregistered, [1]);
        let req = &r.registered[0];
        assert_eq!(
            (req.name.as_str(), req.num_envs, req.protocol_version),
            ("test-actor", 2, stride_proto::PROTOCOL_VERSION)
        );
    });
    server.stop().await;
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn a_failed_upload_stream_makes_the_actor_register_again() {
    let quirks = Quirks {
        drop_first_stream_after: Some(2),
        ..Quirks::default()
    };
    let fake = Fake::new(1, quirks);
    let server = serve(fake.clone(), 0).await;
    let shutdown = CancellationToken::new();
    let actor = tokio::spawn(run(config(server.addr), shutdown.clone()));

    wait_until("two fragments after re-registering", PATIENCE, || {
        fake.fragments_of(2).len() >= 2
    })
    .await;
    shutdown.cancel();
    let exit = tokio::time::timeout(Duration::from_secs(10), actor)
        .await
        .expect("stops promptly")
        .expect("task")
        .expect("clean exit");

    let first = fake.fragments_of(1);
    assert_eq!(first.len(), 2, "the stream failed at its second fragment");
    check_stream(&first, 1);
    check_stream(&fake.fragments_of(2), 2);
    assert_eq!(exit.registrations, 2);
    assert!(exit.deregistered);
    fake.with(|r| assert_eq!(r.deregistered, [2], "only the clean shutdown deregisters"));
    server.stop().await;
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn the_actor_survives_a_learner_restart() {
    let before = Fake::new(1, Quirks::default());
    let server = serve(before.clone(), 0).await;
    let addr = server.addr;
    let shutdown = CancellationToken::new();
    let actor = tokio::spawn(run(config(addr), shutdown.clone()));
    wait_until("fragments before the restart", PATIENCE, || {
        before.fragments_of(1).len() >= 2
    })
    .await;
    server.stop().await;

    // A new learner process on the same port, knowing nothing of actor 1.
    let after = Fake::new(100, Quirks::default());
    let server = serve(after.clone(), addr.port()).await;
    wait_until("fragments after the restart", PATIENCE, || {
        after.fragments_of(100).len() >= 2
    })
    .await;
    shutdown.cancel();
    let exit = tokio::time::timeout(Duration::from_secs(10), actor)
        .await
        .expect("stops promptly")
        .expect("task")
        .expect("clean exit");
    check_stream(&before.fragments_of(1), 1);
    check_stream(&after.fragments_of(100), 100);
    assert_eq!(exit.registrations, 2);
    assert!(exit.deregistered);
    after.with(|r| assert_eq!(r.deregistered, [100], "no stale Deregister of id 1"));
    server.stop().await;
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn a_wrong_token_ends_the_actor_with_unauthenticated() {
    let fake = Fake::new(1, Quirks::default());
    let server = serve(fake.clone(), 0).await;
    let config = ActorConfig {
        token: "not-the-token".into(),
        ..config(server.addr)
    };
    let result = tokio::time::timeout(
        Duration::from_secs(10),
        run(config, CancellationToken::new()),
    )
    .await
    .expect("gives up at once");
    match result {
        Err(e @ ActorError::Rpc { .. }) => {
            assert!(e.is_fatal());
            assert!(e.to_string().contains("missing or wrong token"), "{e}");
        }
        other => panic!("expected Unauthenticated, got {other:?}"),
    }
    fake.with(|r| assert_eq!(r.register_calls, 0));
    server.stop().await;
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn unanswered_calls_hit_their_deadline_and_are_retried() {
    let quirks = Quirks {
        hang_register: true,
        ..Quirks::default()
    };
    let fake = Fake::new(1, quirks);
    let server = serve(fake.clone(), 0).await;
    let config = ActorConfig {
        rpc_timeout: Duration::from_millis(200),
        ..config(server.addr)
    };
    let shutdown = CancellationToken::new();
    let actor = tokio::spawn(run(config, shutdown.clone()));
    wait_until("a retried Register", PATIENCE, || {
        fake.with(|r| r.register_calls >= 3)
    })
    .await;
    shutdown.cancel();
    let exit = tokio::time::timeout(Duration::from_secs(5), actor)
        .await
        .expect("shutdown interrupts a pending call")
        .expect("task")
        .expect("clean exit");
    assert_eq!(exit.registrations, 0);
    server.stop().await;
}

/// A listener that accepts every connection and drops it at once, counting them: a learner
/// that is there but never answers.
async fn dropping_listener() -> (SocketAddr, Arc<AtomicUsize>) {
    let listener = tokio::net::TcpListener::bind("127.0.0.1:0")
        .await
        .expect("bind");
    let addr = listener.local_addr().expect("addr");
    let accepted = Arc::new(AtomicUsize::new(0));
    let count = Arc::clone(&accepted);
    tokio::spawn(async move {
        while let Ok((socket, _)) = listener.accept().await {
            count.fetch_add(1, Ordering::SeqCst);
            drop(socket);
        }
    });
    (addr, accepted)
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn an_unreachable_learner_is_retried_until_shutdown_or_the_limit() {
    // A learner that drops every connection: the actor connects again and again (each
    // attempt is one new connection) until it is shut down.
    let (addr, attempts) = dropping_listener().await;
    let shutdown = CancellationToken::new();
    let actor = tokio::spawn(run(config(addr), shutdown.clone()));
    wait_until("three connection attempts", PATIENCE, || {
        attempts.load(Ordering::SeqCst) >= 3
    })
    .await;
    shutdown.cancel();
    let exit = tokio::time::timeout(Duration::from_secs(5), actor)
        .await
        .expect("stops while backing off")
        .expect("task")
        .expect("clean exit");
    assert_eq!(exit, Default::default());

    // A port with nobody listening, and a limit on the time without progress.
    let addr = std::net::TcpListener::bind("127.0.0.1:0")
        .and_then(|l| l.local_addr())
        .expect("free port");
    let config = ActorConfig {
        give_up_after: Some(Duration::from_millis(300)),
        ..config(addr)
    };
    let result = tokio::time::timeout(
        Duration::from_secs(5),
        run(config, CancellationToken::new()),
    )
    .await
    .expect("gives up");
    assert!(
        matches!(result, Err(ActorError::GaveUp { .. })),
        "{result:?}"
    );
}

/// `testdata/` holds a test-only CA (`ca.pem`; its key was discarded), a P-256 server
/// certificate for `localhost` and 127.0.0.1 signed by it (`server.pem`, `server.key`), and
/// an unrelated CA (`other-ca.pem`), all valid for 100 years.
fn testdata(name: &str) -> std::path::PathBuf {
    std::path::Path::new(env!("CARGO_MANIFEST_DIR"))
        .join("tests/testdata")
        .join(name)
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn tls_learners_are_reached_with_the_right_ca_only() {
    let identity = Identity::from_pem(
        std::fs::read(testdata("server.pem")).expect("cert"),
        std::fs::read(testdata("server.key")).expect("key"),
    );
    let fake = Fake::new(1, Quirks::default());
    let server = serve_tls(fake.clone(), 0, Some(identity)).await;
    let port = server.addr.port();
    let tls = |ca: &str| ActorConfig {
        ca_cert: Some(testdata(ca)),
        // Connect by address, check the certificate's name.
        tls_domain: Some("localhost".into()),
        ..config(server.addr)
    };
    let https = |c: ActorConfig| ActorConfig {
        learner_url: format!("https://127.0.0.1:{port}"),
        ..c
    };

    let shutdown = CancellationToken::new();
    let actor = tokio::spawn(run(https(tls("ca.pem")), shutdown.clone()));
    wait_until("fragments over TLS", PATIENCE, || {
        fake.fragments_of(1).len() >= 2
    })
    .await;
    shutdown.cancel();
    let exit = tokio::time::timeout(Duration::from_secs(10), actor)
        .await
        .expect("stops promptly")
        .expect("task")
        .expect("clean exit");
    check_stream(&fake.fragments_of(1), 1);
    assert!(exit.deregistered);

    // A certificate from another CA is never trusted: the actor keeps retrying, then gives up.
    let untrusted = ActorConfig {
        give_up_after: Some(Duration::from_millis(400)),
        ..https(tls("other-ca.pem"))
    };
    let result = tokio::time::timeout(
        Duration::from_secs(10),
        run(untrusted, CancellationToken::new()),
    )
    .await
    .expect("gives up");
    match result {
        Err(ActorError::GaveUp { last, .. }) => {
            assert!(last.contains("certificate"), "the reason is named: {last}")
        }
        other => panic!("expected GaveUp, got {other:?}"),
    }
    fake.with(|r| assert_eq!(r.register_calls, 1, "only the trusting actor got through"));

    // A missing CA file is fatal at once.
    let missing = https(tls("absent.pem"));
    let result = run(missing, CancellationToken::new()).await;
    assert!(matches!(result, Err(ActorError::Io { .. })), "{result:?}");
    server.stop().await;
}
