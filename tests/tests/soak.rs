//! Load and soak test of the learner service: a real `stride learner` process on
//! loopback, 32 synthetic actors streaming valid fragments at it for 60 s.

use std::sync::atomic::Ordering;
use std::time::{Duration, Instant};

use stride_e2e::procfs;
use stride_e2e::synthetic::{self, ActorPlan, ActorReport};
use stride_e2e::{Process, Scratch};
use stride_proto::pb;

const STRIDE: &str = env!("CARGO_BIN_EXE_stride");
const TOKEN: &str = "soak-secret";

const ACTORS: usize = 32;
/// Each fragment: 8 env columns × 64 steps = 512 transitions (about 60 KB of protobuf).
const ENVS: u32 = 8;
const STEPS: u32 = 64;
const SOAK: Duration = Duration::from_secs(60);

/// Time between GetStatus calls.
const POLL_EVERY: Duration = Duration::from_millis(100);
/// A GetStatus call that takes longer than this counts as a failed call: 2 s is ten times
/// the p99 bound and forty times the p90 bound below, so only a hung runtime, a lock held
/// across long work, or a lost request reaches it.
const STATUS_DEADLINE: Duration = Duration::from_secs(2);
/// Bound on the 90th percentile of GetStatus latency. Healthy runs of the dev build on the
/// shared 2-core development machine (load average 4-6 from other work, one or two more
/// cores' worth of busy loops in some) measured p90 of 3.8-9.0 ms, earlier ones up to 40 ms.
/// PPO updates keep the update thread busy about half of the soak (0.1-0.3 s each), so a
/// status path that waited on an update, or on the upload queue, would delay far more than
/// a tenth of the calls by more than 50 ms and fail this, as would a tenfold slowdown of the
/// usual 5-9 ms.
const STATUS_P90_BOUND: Duration = Duration::from_millis(50);
/// Bound on the 99th percentile of GetStatus latency. The learner competes with the 32
/// synthetic actors, the poller and other processes for the same cores, so the slowest calls
/// wait behind whatever holds them: the same runs measured p99 of 18-47 ms (max 36-118 ms),
/// earlier ones up to 92 ms. 200 ms leaves twice the worst of those for a noisier CI machine
/// and fails a learner whose status is ten times slower than that range, or stalls for a
/// fifth of a second in one call of a hundred.
const STATUS_P99_BOUND: Duration = Duration::from_millis(200);
/// Bound on the learner's resident memory growth from the 20 s mark to the 60 s mark. By
/// 20 s the learner has filled and trained on its PPO batch dozens of times and every
/// buffer (the batch, the 64-fragment work queue, 32 connections' HTTP/2 windows and decode
/// buffers) has reached its working size; healthy runs then grew 1-10 MiB (allocator
/// arenas settling, in steps, then flat) from about 91-106 MiB. 24 MiB is over twice the
/// most seen, and less than what keeping one fragment in 30 (or an unbounded buffer of
/// them) adds within the 40 s at the measured rates (360-730 fragments of 62 KB per second).
/// Leaks of a few bytes of bookkeeping per fragment are below what this can see.
const RSS_GROWTH_BOUND_KIB: u64 = 24 * 1024;
/// Fewest PPO updates (65,536 samples each) by the 60 s mark: the same runs did 163-337
/// (177k-372k transitions per second), and the slowest figures quoted for this machine
/// (107k transitions per second) come to about 98. A tenfold drop in throughput from any of
/// them falls below 40.
const MIN_UPDATES: u64 = 40;
/// Fewest GetStatus calls answered in the 60 s, of the 600 the poll interval allows: the
/// same runs made 593-599. A slow call delays the next, so status slowed many times over
/// for a sixth of the soak, or a poller that stalls, falls below this.
const MIN_STATUS_CALLS: usize = 500;
/// Longest a SIGTERM may take to stop the learner with every connection open: measured
/// 0.05 s (0.3 s quoted), so 2 s fails a shutdown ten times slower than the slowest of those,
/// while leaving room for a PPO update in flight (0.1-0.3 s) on a loaded machine.
const SHUTDOWN_BOUND: Duration = Duration::from_secs(2);

/// The learner's training config: a tiny network, one epoch, and a 65,536-sample batch (128
/// fragments), so an update is cheap (0.2-0.3 s in the dev profile) and comes about every
/// half second of uploads; the budget is never reached.
const SOAK_CONFIG: &str = r#"
env_id = "BipedalWalker-v3"
seed = 11
total_timesteps = 1_000_000_000_000
num_envs = 64
num_steps = 1024

[policy]
hidden_sizes = [16, 16]
log_std_init = 0.0

[ppo]
gamma = 0.99
gae_lambda = 0.95
n_epochs = 1
minibatch_size = 8192
learning_rate = 3e-4
anneal_lr = false
clip_range = 0.2
anneal_clip_range = false
normalize_advantage = true
ent_coef = 0.0
vf_coef = 0.5
max_grad_norm = 0.5
adam_eps = 1e-5

[normalize]
obs = true
reward = true
clip_obs = 10.0
clip_reward = 10.0
epsilon = 1e-8
"#;

/// One GetStatus call: when it started (from the soak's start), how long it took, and the
/// figures it returned (`None` if it failed or missed its deadline).
struct Poll {
    at: Duration,
    latency: Duration,
    reply: Option<(u64, u64)>,
}

/// Calls GetStatus every [`POLL_EVERY`] until `until`, on a connection and a runtime of its
/// own (so the synthetic actors' runtime cannot delay it), and returns every call plus the
/// last status received.
fn poll_status(url: String, start: Instant, until: Instant) -> (Vec<Poll>, pb::TrainingStatus) {
    let rt = tokio::runtime::Builder::new_current_thread()
        .enable_all()
        .build()
        .expect("poller runtime");
    rt.block_on(async move {
        let mut client = synthetic::connect(&url, TOKEN, false)
            .await
            .expect("status client connects");
        let mut polls = Vec::new();
        let mut last = pb::TrainingStatus::default();
        let mut tick = tokio::time::interval(POLL_EVERY);
        tick.set_missed_tick_behavior(tokio::time::MissedTickBehavior::Delay);
        while Instant::now() < until {
            tick.tick().await;
            let t = Instant::now();
            let mut request = tonic::Request::new(pb::StatusRequest {});
            request.set_timeout(STATUS_DEADLINE);
            let call = tokio::time::timeout(STATUS_DEADLINE, client.get_status(request)).await;
            let latency = t.elapsed();
            let reply = match call {
                Ok(Ok(r)) => {
                    let s = r.into_inner();
                    let figures = (s.env_steps, s.updates);
                    last = s;
                    Some(figures)
                }
                Ok(Err(status)) => {
                    eprintln!("GetStatus failed after {latency:?}: {status}");
                    None
                }
                Err(_) => None,
            };
            polls.push(Poll {
                at: t - start,
                latency,
                reply,
            });
        }
        (polls, last)
    })
}

/// Samples the learner's RSS at every whole second from 1 s to `seconds` after `start`.
fn sample_rss(pid: u32, start: Instant, seconds: u64) -> Vec<(u64, u64)> {
    let mut samples = Vec::new();
    for s in 1..=seconds {
        let due = start + Duration::from_secs(s);
        std::thread::sleep(due.saturating_duration_since(Instant::now()));
        if let Some(kib) = procfs::rss_kib(&pid.to_string()) {
            samples.push((s, kib));
        }
    }
    samples
}

/// CPU seconds (user + system) of `pid`'s live threads: (the update thread, all threads).
fn thread_cpu(pid: u32) -> (f64, f64) {
    procfs::thread_cpu_seconds(&pid.to_string())
        .into_iter()
        .fold((0.0, 0.0), |(update, all), (name, cpu)| {
            let update = if name == "stride-update" {
                update + cpu
            } else {
                update
            };
            (update, all + cpu)
        })
}

/// The `q`-quantile (0..=1) of sorted values, by the nearest-rank method.
fn quantile(sorted: &[Duration], q: f64) -> Duration {
    let rank = ((q * sorted.len() as f64).ceil() as usize).clamp(1, sorted.len());
    sorted[rank - 1]
}

/// The figures of the last successful poll at or before `t` (the first poll's if none).
fn figures_at(polls: &[Poll], t: Duration) -> (u64, u64) {
    let ok = || polls.iter().filter_map(|p| p.reply.map(|r| (p.at, r)));
    ok().take_while(|(at, _)| *at <= t)
        .last()
        .or_else(|| ok().next())
        .map(|(_, r)| r)
        .expect("at least one GetStatus call succeeded")
}

/// Proves that the learner service holds up under sustained load from many actors:
///
/// - it keeps training: env steps accepted grow in every 10 s window, PPO updates run, and
///   every actor receives new weights on its stream;
/// - it applies backpressure instead of failing or queueing without bound: all 32 upload
///   streams end cleanly, no valid fragment is rejected, and every fragment sent is booked
///   as accepted or dropped as stale, none lost;
/// - status stays responsive: no GetStatus call (one every 100 ms) fails or misses its 2 s
///   deadline, at least 500 of the 600 calls are made, the p90 latency is under 50 ms and
///   the p99 under 200 ms;
/// - it keeps its throughput: at least 40 PPO updates (2.6M transitions) by the 60 s mark;
/// - resident memory stays flat: it grows by less than 24 MiB from the 20 s to the 60 s mark;
/// - the learner is alive at the end and exits 0 within 2 s of SIGTERM while the 32
///   connections and weights streams are still open.
///
/// It prints the figures (`cargo test --test soak -- --nocapture`): transitions/s accepted,
/// bytes per transition, stale drops and rejections, the policy lag of what was trained on,
/// the fragments in flight when the uploads stopped, the learner's CPU time, status latency
/// p50/p90/p99/max, the actors' backpressure, and the RSS curve.
#[test]
fn the_learner_serves_32_actors_for_a_minute_with_responsive_status_and_flat_memory() {
    let dir = Scratch::new("soak");
    let config = dir.write("soak.toml", SOAK_CONFIG);
    let token_file = dir.write("token", &format!("{TOKEN}\n"));
    let mut learner = Process::start(
        STRIDE,
        &[
            "learner",
            "--listen",
            "127.0.0.1:0",
            "--config",
            &config,
            "--token-file",
            &token_file,
            "--fragment-steps",
            &STEPS.to_string(),
            // Under sustained load about 23 fragments per actor are on the way (its channel
            // and HTTP/2 send buffer, most in the learner's 1 MiB HTTP/2 receive window, its
            // handler and queue): about 6 PPO batches in all, so fragments are trained on
            // mostly 6-7 versions after they were tagged, some up to 14. A lag limit well
            // above that keeps them: every fragment takes the whole path to a PPO batch,
            // which is the load to test (stale ones are decoded and discarded, a cheaper path
            // that keeps the runtime busier and the status slower).
            "--max-policy-lag",
            "64",
        ],
        &[("RUST_LOG", "warn")],
    );
    let url = learner.learner_url();
    let pid = learner.child.id();

    let rt = tokio::runtime::Builder::new_multi_thread()
        .worker_threads(2)
        .thread_name("synthetic-actor")
        .enable_all()
        .build()
        .expect("actor runtime");
    let start = Instant::now();
    let until = start + SOAK;
    let actors: Vec<_> = (0..ACTORS)
        .map(|_| {
            rt.spawn(synthetic::run_actor(ActorPlan {
                url: url.clone(),
                token: TOKEN.into(),
                envs: ENVS,
                steps: STEPS,
                zstd: true,
                until: until.into(),
            }))
        })
        .collect();
    let poller = {
        let url = url.clone();
        std::thread::spawn(move || poll_status(url, start, until))
    };
    let sampler = std::thread::spawn(move || sample_rss(pid, start, SOAK.as_secs()));

    let reports: Vec<ActorReport> = rt.block_on(async {
        let mut reports = Vec::new();
        for a in actors {
            let r = a.await.expect("actor task");
            reports.push(r.unwrap_or_else(|e| panic!("a synthetic actor failed: {e}")));
        }
        reports
    });
    let closed = until.elapsed();
    let (polls, last_poll) = poller.join().expect("poller");
    let (cpu_update, cpu_all) = thread_cpu(pid);
    let rss = sampler.join().expect("RSS sampler");
    assert!(
        learner.child.try_wait().expect("learner state").is_none(),
        "the learner exited during the soak"
    );

    // Every fragment sent is booked once the update thread has drained its queue.
    let sent: u64 = reports.iter().map(|r| r.sent).sum();
    let accepted: u64 = reports.iter().map(|r| r.reply.accepted).sum();
    let stale_at_admission: u64 = reports.iter().map(|r| r.reply.dropped_stale).sum();
    assert_eq!(
        accepted + stale_at_admission,
        sent,
        "every fragment sent is accepted or dropped as stale"
    );
    // Fragments the actors had sent but the learner had not yet booked (accepted or dropped)
    // when the uploads ended, by the last status of the soak: in the actors' channels and
    // HTTP/2 buffers, the learner's HTTP/2 receive windows, its handlers and its queue.
    let booked_at_end: u64 = last_poll
        .actors
        .iter()
        .map(|a| a.fragments_accepted + a.fragments_dropped)
        .sum();
    let in_flight = sent.saturating_sub(booked_at_end);
    let final_status = rt.block_on(async {
        let mut client = synthetic::connect(&url, TOKEN, false)
            .await
            .expect("status client");
        let deadline = Instant::now() + Duration::from_secs(20);
        loop {
            let s = client
                .get_status(pb::StatusRequest {})
                .await
                .expect("GetStatus after the soak")
                .into_inner();
            let booked: u64 = s
                .actors
                .iter()
                .map(|a| a.fragments_accepted + a.fragments_dropped)
                .sum();
            if booked == sent || Instant::now() > deadline {
                return s;
            }
            tokio::time::sleep(Duration::from_millis(100)).await;
        }
    });
    let trained: u64 = final_status
        .actors
        .iter()
        .map(|a| a.fragments_accepted)
        .sum();
    let dropped: u64 = final_status
        .actors
        .iter()
        .map(|a| a.fragments_dropped)
        .sum();
    let per_fragment = u64::from(ENVS * STEPS);

    // Figures.
    let secs = |d: Duration| d.as_secs_f64();
    let ok_polls: Vec<&Poll> = polls.iter().filter(|p| p.reply.is_some()).collect();
    let mut latencies: Vec<Duration> = ok_polls.iter().map(|p| p.latency).collect();
    latencies.sort();
    assert!(!latencies.is_empty(), "no GetStatus call succeeded");
    let (p50, p90, p99, max) = (
        quantile(&latencies, 0.5),
        quantile(&latencies, 0.9),
        quantile(&latencies, 0.99),
        *latencies.last().expect("status latencies"),
    );
    let (steps_5, _) = figures_at(&polls, Duration::from_secs(5));
    let (steps_60, updates_60) = figures_at(&polls, SOAK);
    let rate = (steps_60 - steps_5) as f64 / 55.0;
    let wire = synthetic::encoded_bytes(&synthetic::fragment(1, ENVS, STEPS));
    let backpressure: f64 = reports
        .iter()
        .map(|r| secs(r.blocked) / secs(r.elapsed))
        .sum::<f64>()
        / reports.len() as f64;
    let rss_at = |s: u64| {
        rss.iter()
            .find(|(t, _)| *t == s)
            .map(|&(_, k)| k)
            .unwrap_or_else(|| panic!("no RSS sample at {s} s: {rss:?}"))
    };
    let (rss_5, rss_20, rss_60) = (rss_at(5), rss_at(20), rss_at(60));
    let late: Vec<u64> = rss
        .iter()
        .filter(|(t, _)| *t >= 20)
        .map(|&(_, k)| k)
        .collect();
    let (late_min, late_max) = (
        late.iter().copied().min().unwrap_or(0),
        late.iter().copied().max().unwrap_or(0),
    );
    let r = final_status.rejections.unwrap_or_default();
    let versions: Vec<u64> = reports
        .iter()
        .map(|r| r.latest_version.load(Ordering::Relaxed))
        .collect();
    println!(
        "soak: {ACTORS} actors x {ENVS} envs x {STEPS} steps per fragment, zstd, {} s",
        SOAK.as_secs()
    );
    println!(
        "accepted: {rate:.0} transitions/s (5-60 s, status env_steps); {wire} B per fragment = \
         {:.1} B per transition protobuf",
        wire as f64 / per_fragment as f64
    );
    let windows: Vec<String> = (0..6)
        .map(|k| {
            let a = figures_at(&polls, Duration::from_secs(10 * k)).0;
            let b = figures_at(&polls, Duration::from_secs(10 * k + 10)).0;
            format!("{:.0}", (b - a) as f64 / 10.0)
        })
        .collect();
    println!("transitions/s per 10 s window: {}", windows.join(", "));
    println!(
        "fragments: {sent} sent, {trained} trained on, {dropped} dropped as stale \
         ({stale_at_admission} at admission); {updates_60} updates by 60 s, \
         {:.1} s in updates; actors waited on backpressure {:.0}% of the time",
        final_status.update_seconds_total,
        100.0 * backpressure
    );
    let mut lag = final_status.policy_lag.clone().unwrap_or_default().counts;
    while lag.last() == Some(&0) {
        lag.pop();
    }
    println!("policy lag of fragments at admission or training (0, 1, 2, ...): {lag:?}");
    println!(
        "in flight when the uploads ended: {in_flight} fragments ({:.1} per actor, {:.1} MiB); \
         the upload streams closed {:.1} s after",
        in_flight as f64 / ACTORS as f64,
        (in_flight * wire as u64) as f64 / (1 << 20) as f64,
        secs(closed)
    );
    println!(
        "learner CPU over the soak: {cpu_all:.1} s = {:.2} cores (update thread {cpu_update:.1} s, \
         the others {:.1} s)",
        cpu_all / secs(SOAK),
        cpu_all - cpu_update
    );
    println!(
        "machine load average at the end: {}",
        std::fs::read_to_string("/proc/loadavg")
            .unwrap_or_default()
            .trim()
    );
    println!(
        "status: {} calls, {} failed, {} over 100 ms; latency p50 {:.1} ms, p90 {:.1} ms, \
         p99 {:.1} ms, max {:.1} ms",
        polls.len(),
        polls.len() - ok_polls.len(),
        latencies
            .iter()
            .filter(|l| **l > Duration::from_millis(100))
            .count(),
        1e3 * secs(p50),
        1e3 * secs(p90),
        1e3 * secs(p99),
        1e3 * secs(max)
    );
    let curve: Vec<String> = rss
        .iter()
        .filter(|(t, _)| t % 5 == 0)
        .map(|&(t, k)| format!("{t}s {:.1}", k as f64 / 1024.0))
        .collect();
    println!("RSS curve (MiB): {}", curve.join(", "));
    println!(
        "RSS: {:.1} MiB at 5 s, {:.1} MiB at 20 s, {:.1} MiB at 60 s; 20-60 s range \
         {:.1}-{:.1} MiB",
        rss_5 as f64 / 1024.0,
        rss_20 as f64 / 1024.0,
        rss_60 as f64 / 1024.0,
        late_min as f64 / 1024.0,
        late_max as f64 / 1024.0
    );

    // It kept training.
    for k in 0..6 {
        let a = figures_at(&polls, Duration::from_secs(10 * k)).0;
        let b = figures_at(&polls, Duration::from_secs(10 * k + 10)).0;
        assert!(
            b > a,
            "env_steps did not grow between {} s and {} s ({a} -> {b})",
            10 * k,
            10 * k + 10
        );
    }
    assert!(
        updates_60 >= MIN_UPDATES,
        "only {updates_60} PPO updates in 60 s (at least {MIN_UPDATES} expected)"
    );
    assert!(
        versions.iter().all(|&v| v >= 1),
        "every actor follows the weights stream: newest versions seen {versions:?}"
    );
    // It applied backpressure rather than failing: nothing valid rejected, nothing lost.
    assert_eq!(
        r,
        pb::RejectionCounts::default(),
        "no valid fragment is refused"
    );
    assert_eq!(
        trained + dropped,
        sent,
        "the learner booked every fragment sent"
    );
    assert_eq!(final_status.env_steps, trained * per_fragment);
    assert!(
        trained * 2 > sent,
        "most fragments are trained on ({trained} of {sent})"
    );
    // Status stayed responsive.
    assert_eq!(
        ok_polls.len(),
        polls.len(),
        "GetStatus calls failed or missed their {STATUS_DEADLINE:?} deadline"
    );
    assert!(
        polls.len() >= MIN_STATUS_CALLS,
        "only {} GetStatus calls in {} s",
        polls.len(),
        SOAK.as_secs()
    );
    assert!(
        p90 < STATUS_P90_BOUND,
        "GetStatus p90 {p90:?} is over {STATUS_P90_BOUND:?}"
    );
    assert!(
        p99 < STATUS_P99_BOUND,
        "GetStatus p99 {p99:?} is over {STATUS_P99_BOUND:?}"
    );
    // Memory stayed flat.
    assert!(
        rss_60 < rss_20 + RSS_GROWTH_BOUND_KIB && late_max < rss_20 + RSS_GROWTH_BOUND_KIB,
        "RSS grew from {rss_20} KiB at 20 s to {rss_60} KiB at 60 s (max {late_max} KiB): {rss:?}"
    );

    // A clean stop with every connection and weights stream still open.
    learner.signal("TERM");
    let t = Instant::now();
    let exit = learner
        .wait_timeout(Duration::from_secs(10))
        .expect("the learner stops within 10 s of SIGTERM");
    let stopping = t.elapsed();
    println!("shutdown: {exit} after {:.2} s", secs(stopping));
    assert!(exit.success(), "learner exit status {exit}");
    assert!(
        stopping < SHUTDOWN_BOUND,
        "the learner took {stopping:?} to stop, over {SHUTDOWN_BOUND:?}"
    );
    rt.block_on(async {
        for r in reports {
            tokio::time::timeout(Duration::from_secs(5), r.follower)
                .await
                .expect("weights streams end when the learner stops")
                .expect("weights follower");
        }
    });
}
