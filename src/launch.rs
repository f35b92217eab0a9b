//! `stride train`: the main job. Starts a learner in this process and N actor processes (this
//! same binary, `stride actor`) on loopback, trains in synchronous rounds (strict and
//! reproducible, or preempting with `--round-share`/`--round-deadline`, or asynchronously with
//! `--asynchronous`), shows progress, and stops them all cleanly when the step budget is
//! reached or on ctrl-c / SIGTERM; then evaluates the final policy. Besides its printed time
//! split it records the session in the run's `train-summary.json` (`closing_eval`).

use std::io::Read;
use std::process::Stdio;
use std::time::{Duration, Instant};

use anyhow::{Context, bail};
use clap::Args;
use nix::sys::signal::{Signal, kill};
use nix::unistd::Pid;
use stride_learner::runs::RunDir;
use stride_proto::pb;
use stride_tools::results::summary::TrainSession;
use tokio::process::{Child, Command};
use tokio_util::sync::CancellationToken;

use crate::closing_eval;

/// The nice increment of the actors `stride train` starts: on a machine they share with the
/// learner, its update thread gets the cores first when it has work (docs/design-choices.md).
const LOCAL_ACTOR_NICE: i32 = 10;
use crate::learner_cmd::{RunArgs, ServiceArgs};
use crate::status_cmd;

/// Options of `stride train`.
#[derive(Args, Clone, Debug)]
pub struct TrainArgs {
    #[command(flatten)]
    pub run: RunArgs,
    #[command(flatten)]
    pub service: ServiceArgs,
    /// Actor processes to start (default: the number of CPU cores).
    #[arg(long)]
    pub actors: Option<usize>,
    /// Env copies per actor (default: the config's num_envs shared among the actors).
    #[arg(long, value_parser = clap::builder::RangedU64ValueParser::<usize>::new().range(1..))]
    pub envs_per_actor: Option<usize>,
    /// Name of the run: it is kept in runs/<NAME> (default: <env>-seed<S>-<unix time>).
    /// A run of that name that has a checkpoint is resumed.
    #[arg(long, conflicts_with_all = ["run_dir", "resume"])]
    pub name: Option<String>,
    /// Episodes of the final evaluation of the last and the best checkpoint (mean action,
    /// frozen normalisation, the standard test seeds); 0 skips it.
    #[arg(long, default_value_t = 100)]
    pub eval_episodes: usize,
    /// Let the actors run ahead of the learner with --fragment-steps fragments, training on
    /// those up to --max-policy-lag versions old with importance weights (stale-tolerant
    /// PPO) and dropping older ones, instead of synchronous rounds; give it
    /// --max-policy-lag 1 or more, or the work stepped during an update is discarded. Without it every
    /// actor acts one num_steps fragment per policy version and waits for the next (on-policy
    /// PPO, reproducible, no discarded work; why it is the default: docs/design-choices.md).
    #[arg(long, conflicts_with_all = ["reproducible", "round_share", "round_deadline"])]
    pub asynchronous: bool,
    /// Sleep this many milliseconds after every env step in the actors: one value for all of
    /// them, or a comma-separated list with one per actor (e.g. 0,0,0,2 slows the fourth),
    /// to try how a mode copes with slow actors.
    #[arg(long, value_delimiter = ',', num_args = 1..)]
    pub step_delay_ms: Vec<u64>,
}

/// Runs the whole job; returns once every process has stopped.
pub async fn run(args: &TrainArgs, shutdown: CancellationToken) -> anyhow::Result<()> {
    let train = args.run.train_config()?;
    let actors = args
        .actors
        .unwrap_or_else(|| std::thread::available_parallelism().map_or(1, |n| n.get()));
    if actors == 0 {
        bail!("--actors must be at least 1");
    }
    let envs = args
        .envs_per_actor
        .unwrap_or_else(|| train.num_envs.div_ceil(actors).max(1));
    let delays = match args.step_delay_ms.as_slice() {
        [] => vec![0; actors],
        &[one] => vec![one; actors],
        list if list.len() == actors => list.to_vec(),
        list => bail!(
            "--step-delay-ms has {} values for {actors} actors: give one for all or one per actor",
            list.len()
        ),
    };
    if let Some(steps) = args.service.fragment_steps
        && !args.asynchronous
        && steps as usize != train.num_steps
    {
        bail!(
            "--fragment-steps {steps} applies only with --asynchronous: synchronous rounds step \
             whole rollouts of the config's num_steps ({}) per env and policy version; drop \
             --fragment-steps, change num_steps in the config, or add --asynchronous",
            train.num_steps
        );
    }
    let out = args.run.run_dir_or_named(args.name.as_deref(), &train)?;
    let mut run = args.run.clone();
    if let Some(dir) = run.resume.take() {
        // The learner's config below must be the one resolved above: the saved one.
        run.config
            .get_or_insert_with(|| RunDir::new(dir).config_path());
    }
    run.run_dir = Some(out.clone());
    // Refuse a mismatched or unreadable run directory before any process starts.
    RunDir::new(&out)
        .prepare(&train)
        .with_context(|| format!("opening the run directory {}", out.display()))?;

    let token = random_token()?;
    let listen = "127.0.0.1:0".parse().context("loopback address")?;
    let mut service = args.service.clone();
    if !args.asynchronous && service.preemption().is_none() {
        // Synchronous rounds: one fragment of a whole rollout per env and version (the
        // fragment length reproducible mode defaults to).
        service.reproducible = true;
    }
    let config = service.learner_config(&run, listen, token.clone())?;
    let listener = tokio::net::TcpListener::bind(listen)
        .await
        .context("binding a loopback port for the learner")?;
    let addr = listener
        .local_addr()
        .context("reading the learner's address")?;
    let url = format!("http://{addr}");
    let learner_stop = CancellationToken::new();
    let mut learner = tokio::spawn(stride_learner::service::serve(
        listener,
        config,
        learner_stop.clone(),
    ));
    eprintln!(
        "stride train: learner on {addr}, {actors} actors x {envs} envs, {} steps, output {}",
        train.total_timesteps,
        out.display()
    );
    // The learner's figures before any actor runs: this session's work is what the status
    // adds to them (a resumed run's status counts the whole run).
    let (mut client, at_start) = match first_status(&url, &token, &mut learner).await {
        Ok(first) => first,
        Err(e) => {
            learner_stop.cancel();
            if !learner.is_finished() {
                let _ = learner.await;
            }
            return Err(e);
        }
    };

    let exe = std::env::current_exe().context("locating the stride binary")?;
    let mut children = Vec::with_capacity(actors);
    for (i, delay) in delays.iter().enumerate() {
        let child = Command::new(&exe)
            .args(["actor", "--learner", &url, "--envs", &envs.to_string()])
            .args(["--name", &format!("local-{i}")])
            .args(["--step-delay-ms", &delay.to_string()])
            .args(["--nice", &LOCAL_ACTOR_NICE.to_string()])
            .env("STRIDE_TOKEN", &token)
            // Keep the actors' logs to warnings so the progress lines stay readable.
            .env(
                "RUST_LOG",
                std::env::var("RUST_LOG").unwrap_or_else(|_| "warn".into()),
            )
            .stdin(Stdio::null())
            .stdout(Stdio::piped())
            .kill_on_drop(true)
            .spawn()
            .context("starting an actor process")?;
        children.push(child);
    }

    let started = Instant::now();
    let outcome = follow(&mut client, &mut learner, &mut children, &shutdown).await;
    let last_status = match status_cmd::connect(&url, &token, None).await {
        Ok(mut client) => client
            .get_status(pb::StatusRequest {})
            .await
            .ok()
            .map(tonic::Response::into_inner),
        Err(_) => None,
    };
    let wall = started.elapsed();
    let summaries = stop_actors(&mut children).await;
    learner_stop.cancel();
    if !learner.is_finished() {
        match learner.await {
            Ok(result) => result.context("the learner failed")?,
            Err(e) => bail!("the learner task panicked: {e}"),
        }
    }
    outcome?;
    if let Some(status) = &last_status {
        println!(
            "{}",
            time_split(&at_start, status, &summaries, wall, actors)
        );
        let trained = status.env_steps.saturating_sub(at_start.env_steps);
        let wall_s = wall.as_secs_f64().max(1e-9);
        closing_eval::record_session(
            &RunDir::new(&out),
            TrainSession {
                command: "train".to_string(),
                resumed_at_env_steps: at_start.env_steps,
                env_steps: trained,
                wall_seconds: wall_s,
                steps_per_second: trained as f64 / wall_s,
                actors: Some(actors),
            },
        );
        if let Some(lag) = &status.policy_lag {
            let diverged: u64 = status.actors.iter().map(|a| a.fragments_diverged).sum();
            println!(
                "policy lag of the fragments received, from 0 up (the last counts all larger): {:?}; dropped {} (past the KL bound {diverged})",
                lag.counts, lag.dropped
            );
        }
    }

    println!("run directory: {}", out.display());
    closing_eval::print(&RunDir::new(&out), train.env_id, args.eval_episodes)
}

/// Connects to the learner this process started and returns the client and the learner's
/// status. A learner that failed at start-up (a bad run directory, say) closes its port: its
/// own error is the one reported then.
async fn first_status(
    url: &str,
    token: &str,
    learner: &mut tokio::task::JoinHandle<anyhow::Result<()>>,
) -> anyhow::Result<(status_cmd::Client, pb::TrainingStatus)> {
    let first = async {
        let mut client = status_cmd::connect(url, token, None).await?;
        let status = client
            .get_status(pb::StatusRequest {})
            .await
            .context("GetStatus failed")?
            .into_inner();
        anyhow::Ok((client, status))
    }
    .await;
    let Err(e) = first else {
        return first;
    };
    match tokio::time::timeout(Duration::from_secs(2), &mut *learner).await {
        Ok(Ok(Err(learner_error))) => Err(learner_error.context("the learner failed")),
        Ok(Err(panic)) => bail!("the learner task panicked: {panic}"),
        Ok(Ok(Ok(()))) | Err(_) => Err(e),
    }
}

/// Prints a progress line every two seconds until the run finishes, the learner stops, or
/// `shutdown` is cancelled.
async fn follow(
    client: &mut status_cmd::Client,
    learner: &mut tokio::task::JoinHandle<anyhow::Result<()>>,
    children: &mut [Child],
    shutdown: &CancellationToken,
) -> anyhow::Result<()> {
    let started = Instant::now();
    let mut ticker = tokio::time::interval(Duration::from_secs(2));
    loop {
        tokio::select! {
            _ = shutdown.cancelled() => {
                eprintln!("stride train: interrupted, stopping");
                return Ok(());
            }
            result = &mut *learner => {
                return match result {
                    Ok(Ok(())) => bail!("the learner stopped unexpectedly"),
                    Ok(Err(e)) => Err(e.context("the learner failed")),
                    Err(e) => bail!("the learner task panicked: {e}"),
                };
            }
            _ = ticker.tick() => {
                let status = client.get_status(pb::StatusRequest {}).await;
                if let Ok(status) = &status {
                    let s = status.get_ref();
                    eprintln!("{}", progress_line(s, started.elapsed()));
                    if s.finished {
                        return Ok(());
                    }
                }
                // With every actor gone (each failed: they exit early only on fatal errors)
                // nothing would ever train; say so instead of waiting forever.
                let exited: Vec<_> = children
                    .iter_mut()
                    .filter_map(|c| c.try_wait().ok().flatten())
                    .collect();
                if exited.len() == children.len() {
                    // Actors also leave when the run finishes: ask once more.
                    if let Ok(status) = client.get_status(pb::StatusRequest {}).await
                        && status.get_ref().finished
                    {
                        return Ok(());
                    }
                    bail!(
                        "every actor process exited ({}); see their errors above",
                        exited.iter().map(ToString::to_string).collect::<Vec<_>>().join(", ")
                    );
                }

            }
        }
    }
}

fn progress_line(s: &pb::TrainingStatus, elapsed: Duration) -> String {
    let (ret, eps) = s
        .episodes
        .as_ref()
        .map_or((f64::NAN, 0), |e| (e.mean_return, e.total));
    let connected = s.actors.iter().filter(|a| a.connected).count();
    format!(
        "steps {}/{}  version {}  {:.0} SPS  return(100) {ret:.1}  episodes {eps}  actors {connected}  {:.0}s",
        s.env_steps,
        s.total_steps,
        s.policy_version,
        s.steps_per_second,
        elapsed.as_secs_f64()
    )
}

/// SIGTERM to every actor (they deregister and exit 0), then up to 10 s for them to exit
/// before they are killed. Returns the summary line each actor printed, if any.
async fn stop_actors(children: &mut [Child]) -> Vec<ActorSummary> {
    for child in children.iter() {
        if let Some(pid) = child.id() {
            let _ = kill(Pid::from_raw(pid as i32), Signal::SIGTERM);
        }
    }
    let mut summaries = Vec::new();
    for child in children.iter_mut() {
        let stdout = child.stdout.take();
        match tokio::time::timeout(Duration::from_secs(10), child.wait()).await {
            Ok(Ok(status)) if !status.success() => {
                tracing::warn!(%status, "an actor exited with an error")
            }
            Ok(_) => {}
            Err(_) => {
                tracing::warn!("an actor did not stop within 10 s; killing it");
                let _ = child.kill().await;
            }
        }
        if let Some(mut out) = stdout {
            let mut text = String::new();
            let _ = tokio::io::AsyncReadExt::read_to_string(&mut out, &mut text).await;
            summaries.extend(text.lines().filter_map(ActorSummary::parse));
        }
    }
    summaries
}

/// What one actor reported on exit.
#[derive(Debug, Clone, Copy, PartialEq, Default)]
struct ActorSummary {
    env_steps: u64,
    env_seconds: f64,
    inference_seconds: f64,
}

impl ActorSummary {
    /// Parses an `actor summary: env_steps=.. env_seconds=.. inference_seconds=..` line.
    fn parse(line: &str) -> Option<ActorSummary> {
        let rest = line.strip_prefix(crate::actor_cmd::SUMMARY_PREFIX)?;
        let mut s = ActorSummary::default();
        for field in rest.split_whitespace() {
            let (key, value) = field.split_once('=')?;
            match key {
                "env_steps" => s.env_steps = value.parse().ok()?,
                "env_seconds" => s.env_seconds = value.parse().ok()?,
                "inference_seconds" => s.inference_seconds = value.parse().ok()?,
                _ => {}
            }
        }
        Some(s)
    }
}

/// Where this session's time went: the env steps it trained (what the learner's count grew
/// by since `start`, its status before the actors started; a resumed run's status counts the
/// whole run) per second of this session's wall time, and the actors' env and inference time
/// and the learner's update time in this session as shares of that wall time (actor figures
/// are summed over actors, so with N actors they can add up to N × 100 %). A resumed run's
/// totals follow on a line of their own.
fn time_split(
    start: &pb::TrainingStatus,
    end: &pb::TrainingStatus,
    actors: &[ActorSummary],
    wall: Duration,
    n: usize,
) -> String {
    let wall_s = wall.as_secs_f64().max(1e-9);
    let env: f64 = actors.iter().map(|a| a.env_seconds).sum();
    let inference: f64 = actors.iter().map(|a| a.inference_seconds).sum();
    let stepped: u64 = actors.iter().map(|a| a.env_steps).sum();
    let trained = end.env_steps.saturating_sub(start.env_steps);
    let updates = (end.update_seconds_total - start.update_seconds_total).max(0.0);
    let pct = |x: f64| 100.0 * x / wall_s;
    let mut split = format!(
        "time split: {trained} env steps trained in {wall_s:.1} s = {:.0} steps/s with {n} actors ({} of {n} reported); \
         actors stepped {stepped} (incl. discarded); env {env:.1} s ({:.0}%), inference {inference:.1} s ({:.0}%), \
         learner updates {updates:.1} s ({:.0}%); the rest is transport, batching and waiting",
        trained as f64 / wall_s,
        actors.len(),
        pct(env),
        pct(inference),
        pct(updates)
    );
    if start.env_steps > 0 || start.updates > 0 {
        split.push_str(&format!(
            "\nrun totals: {} env steps in {} updates, learner updates {:.1} s (this session resumed at {} env steps)",
            end.env_steps, end.updates, end.update_seconds_total, start.env_steps
        ));
    }
    split
}

/// 32 random hex digits from the operating system, for the run's private token.
fn random_token() -> anyhow::Result<String> {
    let mut bytes = [0u8; 16];
    std::fs::File::open("/dev/urandom")
        .and_then(|mut f| f.read_exact(&mut bytes))
        .context("reading /dev/urandom for a token")?;
    Ok(bytes.iter().map(|b| format!("{b:02x}")).collect())
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn actor_summaries_parse_and_other_lines_are_ignored() {
        let line = "actor summary: env_steps=640 env_seconds=1.250 inference_seconds=0.500 fragments_sent=10";
        assert_eq!(
            ActorSummary::parse(line),
            Some(ActorSummary {
                env_steps: 640,
                env_seconds: 1.25,
                inference_seconds: 0.5
            })
        );
        assert_eq!(
            ActorSummary::parse("learner listening on 127.0.0.1:1"),
            None
        );
        assert_eq!(ActorSummary::parse("actor summary: env_steps=x"), None);
    }

    #[test]
    fn the_time_split_counts_this_sessions_work_and_the_run_totals_apart() {
        let status = |env_steps, updates, update_seconds_total| pb::TrainingStatus {
            env_steps,
            updates,
            update_seconds_total,
            ..pb::TrainingStatus::default()
        };
        let actor = ActorSummary {
            env_steps: 600,
            env_seconds: 4.0,
            inference_seconds: 1.0,
        };
        let wall = Duration::from_secs(10);
        // A resumed run: 1000 steps and 50 s of updates before this session.
        let resumed = time_split(
            &status(1000, 10, 50.0),
            &status(1500, 12, 52.5),
            &[actor],
            wall,
            1,
        );
        let lines: Vec<&str> = resumed.lines().collect();
        assert_eq!(lines.len(), 2, "{resumed}");
        assert!(
            lines[0].starts_with(
                "time split: 500 env steps trained in 10.0 s = 50 steps/s with 1 actors (1 of 1 reported); \
                 actors stepped 600 (incl. discarded); env 4.0 s (40%), inference 1.0 s (10%), \
                 learner updates 2.5 s (25%);"
            ),
            "{resumed}"
        );
        assert_eq!(
            lines[1],
            "run totals: 1500 env steps in 12 updates, learner updates 52.5 s \
             (this session resumed at 1000 env steps)"
        );
        // A fresh run: the session is the run, and no totals line.
        let fresh = time_split(&status(0, 0, 0.0), &status(500, 2, 2.5), &[actor], wall, 1);
        assert!(
            fresh.starts_with("time split: 500 env steps trained in 10.0 s = 50 steps/s"),
            "{fresh}"
        );
        assert!(fresh.contains("learner updates 2.5 s (25%)"), "{fresh}");
        assert_eq!(fresh.lines().count(), 1, "{fresh}");
    }
}
