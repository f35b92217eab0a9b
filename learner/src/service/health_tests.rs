//! The gRPC health service through shutdown: a real server on 127.0.0.1:0 and tonic-health's
//! client. Health checks need no token.

use std::time::Duration;

use stride_common::config::{PolicyConfig, PpoConfig, TrainConfig};
use stride_proto::pb::learner_server::SERVICE_NAME;
use tokio::net::TcpListener;
use tokio::time::timeout;
use tokio_util::sync::CancellationToken;
use tonic::transport::Endpoint;
use tonic_health::pb::health_check_response::ServingStatus;
use tonic_health::pb::health_client::HealthClient;
use tonic_health::pb::{HealthCheckRequest, HealthCheckResponse};

use super::{LearnerConfig, serve};

/// Every wait here; far above what any step needs.
const DEADLINE: Duration = Duration::from_secs(10);

fn config() -> LearnerConfig {
    let train = TrainConfig {
        num_envs: 2,
        num_steps: 16,
        policy: PolicyConfig {
            obs_stack: 1,
            action_repeat: 1,
            hidden_sizes: vec![8],
            log_std_init: 0.0,
        },
        ppo: PpoConfig {
            n_epochs: 1,
            minibatch_size: 16,
            ..PpoConfig::default()
        },
        ..TrainConfig::default()
    };
    LearnerConfig::new("127.0.0.1:0".parse().expect("address"), train, "health")
}

fn status(reply: Option<HealthCheckResponse>) -> Option<ServingStatus> {
    reply.and_then(|r| ServingStatus::try_from(r.status).ok())
}

/// The learner's service, and the server as a whole (service ""), report SERVING while it
/// runs; once shutdown starts, clients watching either see NOT_SERVING (so that a load
/// balancer stops sending it work), their watch streams end, and the server stops: an open
/// watch does not hold it open.
#[tokio::test]
async fn health_turns_not_serving_when_shutdown_starts() {
    let listener = TcpListener::bind("127.0.0.1:0").await.expect("bind");
    let addr = listener.local_addr().expect("address");
    let shutdown = CancellationToken::new();
    let server = tokio::spawn(serve(listener, config(), shutdown.clone()));
    let channel = Endpoint::from_shared(format!("http://{addr}"))
        .expect("uri")
        .connect_timeout(DEADLINE)
        .connect()
        .await
        .expect("connect");
    let mut health = HealthClient::new(channel);
    let mut watches = Vec::new();
    for service in [SERVICE_NAME, ""] {
        let request = || HealthCheckRequest {
            service: service.into(),
        };
        let checked = health.check(request()).await.expect("check").into_inner();
        assert_eq!(
            status(Some(checked)),
            Some(ServingStatus::Serving),
            "{service:?}"
        );
        let mut watch = health.watch(request()).await.expect("watch").into_inner();
        let first = timeout(DEADLINE, watch.message())
            .await
            .expect("first status in time")
            .expect("first status");
        assert_eq!(status(first), Some(ServingStatus::Serving), "{service:?}");
        watches.push((service, watch));
    }

    shutdown.cancel();
    for (service, watch) in &mut watches {
        let next = timeout(DEADLINE, watch.message())
            .await
            .unwrap_or_else(|_| panic!("{service:?}: no status change within {DEADLINE:?}"));
        assert_eq!(
            status(next.expect("the stream reports the change before it ends")),
            Some(ServingStatus::NotServing),
            "{service:?} once shutdown has started"
        );
        let end = timeout(DEADLINE, watch.message())
            .await
            .unwrap_or_else(|_| panic!("{service:?}: the watch stream did not end"));
        assert!(
            matches!(end, Ok(None)),
            "{service:?}: the watch ends cleanly: {end:?}"
        );
    }
    let stopped = timeout(DEADLINE, server)
        .await
        .expect("the server stops while health watches are open");
    stopped.expect("no panic").expect("clean shutdown");
}
