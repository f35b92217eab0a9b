//! Benchmark of the learner's ingest capacity (prints figures; not a test).
//!
//! Starts the learner in-process with [`stride_learner::service::serve`] on `127.0.0.1:0`
//! and has K synthetic actors (the soak test's clients and fragments, from
//! `stride_e2e::synthetic`), each on its own connection with the bearer token (uncompressed,
//! like the real actor's default, or zstd as with `stride actor --compression zstd`), stream
//! one prebuilt valid fragment over and over
//! (sequence numbers advancing, policy version 0) as fast as the learner takes them. The
//! training config is `bipedal-walker.toml` with a batch too large ever to fill, so no PPO
//! update runs and version 0 never goes stale: what is measured is the path from the socket
//! through decoding, validation, admission and the update thread's batch assembly
//! (normalisation, reward scaling, critic values, GAE) to the books. Be aware that the batch
//! then grows for the whole run (about 128 bytes per transition).
//!
//! The learner and the actors run on separate tokio runtimes with named threads, so the
//! learner's CPU time (its runtime's threads plus the update thread, read from
//! `/proc/self/task/*/stat`) is reported apart from the synthetic actors'.
//!
//! `cargo run --release -p stride-learner --example bench_ingest [actors] [envs] [steps]
//! [seconds] [zstd|plain] [learner_threads]` (defaults: 4 actors, 8 envs and 64 steps per
//! fragment, 10 s measured after a 2 s warm-up, plain, 1 learner runtime thread).

use std::collections::HashMap;
use std::net::SocketAddr;
use std::time::{Duration, Instant};

use prost::Message;
use stride_common::config::TrainConfig;
use stride_e2e::procfs;
use stride_e2e::synthetic::{BoxError, Client, connect, fragment};
use stride_learner::service::{LearnerConfig, serve};
use stride_proto::PROTOCOL_VERSION;
use stride_proto::pb;
use tokio_util::sync::CancellationToken;

const PRESET: &str = include_str!("../../deploy/configs/bipedal-walker.toml");
const TOKEN: &str = "bench-ingest-token";
const WARM_UP: Duration = Duration::from_secs(2);
/// Thread-name prefixes (the kernel keeps 15 bytes of a name).
const LEARNER_THREADS: &str = "learner-rt";
const UPDATE_THREAD: &str = "stride-update";
const ACTOR_THREADS: &str = "actor-rt";

/// The benchmark's settings, from positional arguments.
struct Args {
    actors: usize,
    envs: u32,
    steps: u32,
    seconds: f64,
    zstd: bool,
    learner_threads: usize,
}

impl Args {
    fn parse() -> Result<Self, BoxError> {
        let mut it = std::env::args().skip(1);
        let mut next = || it.next();
        let actors = next().map(|s| s.parse()).transpose()?.unwrap_or(4);
        let envs = next().map(|s| s.parse()).transpose()?.unwrap_or(8);
        let steps = next().map(|s| s.parse()).transpose()?.unwrap_or(64);
        let seconds = next().map(|s| s.parse()).transpose()?.unwrap_or(10.0);
        let zstd = match next().as_deref() {
            Some("zstd") => true,
            None | Some("plain") => false,
            Some(other) => return Err(format!("expected `zstd` or `plain`, got `{other}`").into()),
        };
        let learner_threads = next().map(|s| s.parse()).transpose()?.unwrap_or(1);
        if actors == 0 || envs == 0 || steps == 0 || learner_threads == 0 || seconds <= 0.0 {
            return Err("actors, envs, steps, seconds and learner_threads must be positive".into());
        }
        Ok(Self {
            actors,
            envs,
            steps,
            seconds,
            zstd,
            learner_threads,
        })
    }
}

/// CPU seconds (user + system) of this process's live threads, summed by thread group
/// (learner runtime, update thread, actor runtime, other).
fn thread_cpu() -> HashMap<String, f64> {
    let mut by_group = HashMap::new();
    for (name, cpu) in procfs::thread_cpu_seconds("self") {
        let group = [LEARNER_THREADS, UPDATE_THREAD, ACTOR_THREADS]
            .into_iter()
            .find(|p| name.starts_with(p))
            .unwrap_or("other");
        *by_group.entry(group.to_string()).or_insert(0.0) += cpu;
    }
    by_group
}

/// Registers, then streams copies of one fragment until `end`; returns the reply.
async fn actor(
    addr: SocketAddr,
    args: (u32, u32, bool),
    end: Instant,
) -> Result<pb::PushRolloutsReply, BoxError> {
    let (envs, steps, zstd) = args;
    let mut client = connect(&format!("http://{addr}"), TOKEN, zstd).await?;
    let reg = client
        .register(pb::RegisterRequest {
            protocol_version: PROTOCOL_VERSION,
            name: "bench-ingest".into(),
            num_envs: envs,
        })
        .await?
        .into_inner();
    let template = fragment(reg.actor_id, envs, steps);
    let fragments = (0u64..)
        .map(move |sequence| {
            let mut f = template.clone();
            f.sequence = sequence;
            f
        })
        .take_while(move |_| Instant::now() < end);
    let reply = client
        .push_rollouts(tokio_stream::iter(fragments))
        .await?
        .into_inner();
    Ok(reply)
}

async fn env_steps(client: &mut Client) -> Result<u64, BoxError> {
    Ok(client
        .get_status(pb::StatusRequest {})
        .await?
        .into_inner()
        .env_steps)
}

fn main() -> Result<(), BoxError> {
    let args = Args::parse()?;

    // Training settings: the preset with a batch that never fills (no update, so version 0
    // never goes stale) and a budget that is never reached.
    let mut train = TrainConfig::from_toml_str(PRESET)?;
    train.num_steps = 1 << 30;
    train.total_timesteps = 1 << 60;
    let mut config = LearnerConfig::new(([127, 0, 0, 1], 0).into(), train, TOKEN);
    config.fragment_steps = args.steps;
    config.max_policy_lag = 1 << 20;

    let learner_rt = tokio::runtime::Builder::new_multi_thread()
        .worker_threads(args.learner_threads)
        .thread_name(LEARNER_THREADS)
        .enable_all()
        .build()?;
    let actor_rt = tokio::runtime::Builder::new_multi_thread()
        .worker_threads(2)
        .thread_name(ACTOR_THREADS)
        .enable_all()
        .build()?;

    let shutdown = CancellationToken::new();
    let listener = learner_rt.block_on(tokio::net::TcpListener::bind("127.0.0.1:0"))?;
    let addr = listener.local_addr()?;
    let server = learner_rt.spawn(serve(listener, config, shutdown.clone()));

    let sample = fragment(1, args.envs, args.steps);
    let plain_bytes = sample.encoded_len();
    let encoded = sample.encode_to_vec();
    let zstd_bytes = zstd::bulk::compress(&encoded, 0)?.len();
    let n = f64::from(args.envs * args.steps);
    println!(
        "ingest: {} actors x fragments of {} envs x {} steps, {}, {} learner runtime thread(s), \
         {:.0} s after {:.0} s warm-up",
        args.actors,
        args.envs,
        args.steps,
        if args.zstd { "zstd" } else { "uncompressed" },
        args.learner_threads,
        args.seconds,
        WARM_UP.as_secs_f64()
    );
    println!(
        "wire: {plain_bytes} B per fragment = {:.1} B per transition protobuf, {:.1} B with zstd \
         level 3 (random values barely compress)",
        plain_bytes as f64 / n,
        zstd_bytes as f64 / n
    );

    let (done, window) = actor_rt.block_on(async {
        let start = Instant::now();
        let end = start + WARM_UP + Duration::from_secs_f64(args.seconds);
        let mut actors = Vec::new();
        for _ in 0..args.actors {
            actors.push(tokio::spawn(actor(
                addr,
                (args.envs, args.steps, args.zstd),
                end,
            )));
        }
        let mut status = connect(&format!("http://{addr}"), TOKEN, false).await?;
        tokio::time::sleep_until((start + WARM_UP).into()).await;
        let (t0, s0, c0) = (Instant::now(), env_steps(&mut status).await?, thread_cpu());
        tokio::time::sleep_until((end - Duration::from_millis(50)).into()).await;
        let (t1, s1, c1) = (Instant::now(), env_steps(&mut status).await?, thread_cpu());
        let mut done = Vec::new();
        for a in actors {
            done.push(a.await??);
        }
        Ok::<_, BoxError>((done, (t1 - t0, s1 - s0, c0, c1)))
    })?;
    shutdown.cancel();
    learner_rt.block_on(server)??;

    let (elapsed, steps, c0, c1) = window;
    let secs = elapsed.as_secs_f64();
    let cpu = |k: &str| c1.get(k).copied().unwrap_or(0.0) - c0.get(k).copied().unwrap_or(0.0);
    let (rt_cpu, upd_cpu, act_cpu) = (cpu(LEARNER_THREADS), cpu(UPDATE_THREAD), cpu(ACTOR_THREADS));
    let learner_cpu = rt_cpu + upd_cpu;
    let rate = steps as f64 / secs;
    let accepted: u64 = done.iter().map(|r| r.accepted).sum();
    let stale: u64 = done.iter().map(|r| r.dropped_stale).sum();
    println!(
        "accepted: {rate:.0} transitions/s, {:.0} fragments/s over {secs:.2} s \
         ({accepted} fragments accepted in all, {stale} stale)",
        rate / n
    );
    println!(
        "learner CPU: {learner_cpu:.2} s ({rt_cpu:.2} s runtime, {upd_cpu:.2} s update thread) \
         = {:.2} cores; actors {act_cpu:.2} s",
        learner_cpu / secs
    );
    println!(
        "per learner core: {:.0} transitions per learner-CPU-second",
        steps as f64 / learner_cpu.max(1e-9)
    );
    Ok(())
}
