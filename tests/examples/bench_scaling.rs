//! Scaling benchmark (prints figures; not a test): trained env steps per second of one real
//! `stride learner` fed by N emulated actor machines over links of one-way delay D, in the
//! synchronous and the asynchronous learner modes. Needs root (network namespaces) and
//! iproute2; docs/scaling.md explains the set-up and the results.
//!
//! The network: a "learner host" namespace and one namespace per actor machine, each actor
//! namespace joined to the learner's by its own veth pair (10.78.i.2 ↔ 10.78.i.1). The learner
//! runs in its namespace on 0.0.0.0. Each actor machine is a process in its namespace
//! (`bench_scaling actor-host`) running a [`Relay`] on its loopback, which forwards to the
//! learner over the veth with the one-way delay D each way, and one paced synthetic actor
//! ([`stride_e2e::paced`]) that connects through the relay: so every actor machine's link
//! has a round-trip time of 2D, as a remote machine's would. The window is measured by
//! `bench_scaling watch`, run inside the learner namespace, which polls GetStatus every
//! 25 ms and times the window between two update completions.
//!
//! Each cell of the matrix (mode × D × N, repeated) starts a fresh learner and fresh actor
//! hosts, waits for warm-up, measures a window, and appends a row to
//! `docs/results/scaling/raw.csv`; the medians over repeats go to `summary.csv`.
//!
//! `cargo build --release && cargo run --release -p stride-e2e --example bench_scaling --
//! [--machines 1,2,4,8,16] [--delays-ms 0,5,25] [--modes sync,async] [--repeats 3]
//! [--rate 20000] [--num-steps 512] [--warmup 3] [--window 6] [--out DIR]`
//! (the defaults). `--rate` is one actor machine's env steps per second; `--num-steps`
//! replaces the preset's 1024 steps per env per update (the preset's 32 envs, 10 epochs and
//! minibatch 64 stay; the learning rate is 1e-10, see [`Settings::config`]). The learner binary is `target/release/stride` beside this example's
//! (or `$STRIDE_BIN`).

use std::io::{Read, Write};
use std::net::SocketAddr;
use std::path::{Path, PathBuf};
use std::process::{Child, Command, Stdio};
use std::time::Duration;

use stride_common::config::TrainConfig;
use stride_e2e::paced::{PacedPlan, run_paced_actor};
use stride_e2e::relay::Relay;
use stride_e2e::synthetic::{BoxError, connect};
use stride_e2e::{Process, Scratch};
use stride_proto::pb;
use tokio::time::Instant;

const PRESET: &str = include_str!("../../deploy/configs/bipedal-walker.toml");
const TOKEN: &str = "bench-scaling-token";
/// Status polling interval of the window watcher.
const POLL: Duration = Duration::from_millis(25);
/// Updates the learner must have done before the window may start.
const WARM_UPDATES: u64 = 2;

fn main() -> Result<(), BoxError> {
    let args: Vec<String> = std::env::args().skip(1).collect();
    match args.first().map(String::as_str) {
        Some("actor-host") => actor_host(&Flags::parse(&args[1..])?),
        Some("watch") => watch(&Flags::parse(&args[1..])?),
        _ => run_matrix(&Settings::from_flags(&Flags::parse(&args)?)?),
    }
}

/// `--key value` pairs.
struct Flags(Vec<(String, String)>);

impl Flags {
    fn parse(args: &[String]) -> Result<Flags, BoxError> {
        let mut pairs = Vec::new();
        let mut it = args.iter();
        while let Some(key) = it.next() {
            let key = key
                .strip_prefix("--")
                .ok_or(format!("unexpected {key:?}"))?;
            let value = it.next().ok_or(format!("--{key} needs a value"))?;
            pairs.push((key.to_owned(), value.clone()));
        }
        Ok(Flags(pairs))
    }

    fn get(&self, key: &str) -> Option<&str> {
        self.0
            .iter()
            .rev()
            .find(|(k, _)| k == key)
            .map(|(_, v)| v.as_str())
    }

    fn or<T: std::str::FromStr>(&self, key: &str, default: T) -> Result<T, BoxError> {
        match self.get(key) {
            None => Ok(default),
            Some(v) => v
                .parse()
                .map_err(|_| format!("--{key}: bad value {v:?}").into()),
        }
    }

    fn required(&self, key: &str) -> Result<&str, BoxError> {
        self.get(key)
            .ok_or_else(|| format!("--{key} is required").into())
    }

    fn list<T: std::str::FromStr + Clone>(
        &self,
        key: &str,
        default: &[T],
    ) -> Result<Vec<T>, BoxError> {
        match self.get(key) {
            None => Ok(default.to_vec()),
            Some(v) => v
                .split(',')
                .map(|x| {
                    x.trim()
                        .parse()
                        .map_err(|_| format!("--{key}: bad item {x:?}"))
                })
                .collect::<Result<_, _>>()
                .map_err(Into::into),
        }
    }
}

/// The learner's training mode.
#[derive(Clone, Copy, Debug, PartialEq)]
enum Mode {
    /// `--reproducible`: synchronous rounds of whole num_steps fragments, one per env slot.
    Sync,
    /// `--max-policy-lag 1`: fragments of 256 steps trained on as they come.
    Async,
}

impl Mode {
    fn name(self) -> &'static str {
        match self {
            Mode::Sync => "sync",
            Mode::Async => "async",
        }
    }

    fn learner_flags(self) -> &'static [&'static str] {
        match self {
            Mode::Sync => &["--reproducible"],
            Mode::Async => &["--max-policy-lag", "1"],
        }
    }
}

impl std::str::FromStr for Mode {
    type Err = String;
    fn from_str(s: &str) -> Result<Mode, String> {
        match s {
            "sync" => Ok(Mode::Sync),
            "async" => Ok(Mode::Async),
            _ => Err(format!("unknown mode {s:?}")),
        }
    }
}

/// The matrix and its measurement settings.
struct Settings {
    machines: Vec<u32>,
    delays_ms: Vec<u64>,
    modes: Vec<Mode>,
    repeats: u32,
    rate: f64,
    num_envs: u32,
    num_steps: u32,
    warmup: f64,
    window: f64,
    out: PathBuf,
    stride: PathBuf,
}

impl Settings {
    fn from_flags(f: &Flags) -> Result<Settings, BoxError> {
        let here = std::env::current_exe()?;
        let beside = here
            .parent()
            .and_then(Path::parent)
            .map(|d| d.join("stride"))
            .ok_or("no directory above the example")?;
        let default_out = Path::new(env!("CARGO_MANIFEST_DIR")).join("../docs/results/scaling");
        let s = Settings {
            machines: f.list("machines", &[1, 2, 4, 8, 16])?,
            delays_ms: f.list("delays-ms", &[0, 5, 25])?,
            modes: f.list("modes", &[Mode::Sync, Mode::Async])?,
            repeats: f.or("repeats", 3)?,
            rate: f.or("rate", 20_000.0)?,
            num_envs: 32,
            num_steps: f.or("num-steps", 512)?,
            warmup: f.or("warmup", 3.0)?,
            window: f.or("window", 6.0)?,
            out: f.get("out").map_or(default_out, PathBuf::from),
            stride: std::env::var_os("STRIDE_BIN").map_or(beside, PathBuf::from),
        };
        if let Some(n) = s
            .machines
            .iter()
            .find(|&&n| n == 0 || !s.num_envs.is_multiple_of(n))
        {
            return Err(format!("{n} machines do not divide the {} envs", s.num_envs).into());
        }
        Ok(s)
    }

    /// The preset with `num_steps` replaced and a learning rate of 1e-10. The synthetic
    /// fragments' log-probabilities are those of N(0, I), close to the initial policy's; at
    /// the preset's rate, PPO on random data moves the policy away from that within a few
    /// dozen updates (approx_kl near 1), the ratios of lagged fragments overflow and the
    /// learner skips them, and the policy ends up NaN. At 1e-10 the weights stay where they
    /// started, while an update costs what it always costs.
    fn config(&self) -> Result<String, BoxError> {
        let mut cfg = TrainConfig::from_toml_str(PRESET)?;
        if cfg.num_envs != self.num_envs as usize {
            return Err(format!(
                "the preset has {} envs, not {}",
                cfg.num_envs, self.num_envs
            )
            .into());
        }
        cfg.num_steps = self.num_steps as usize;
        cfg.ppo.learning_rate = 1e-10;
        cfg.validate()?;
        Ok(toml::to_string(&cfg)?)
    }

    fn batch(&self) -> u64 {
        u64::from(self.num_envs) * u64::from(self.num_steps)
    }
}

/// `ip args`, failing with its stderr.
fn ip(args: &[&str]) -> Result<(), BoxError> {
    let out = Command::new("ip").args(args).output()?;
    if !out.status.success() {
        return Err(format!(
            "ip {args:?} failed (this benchmark needs root): {}",
            String::from_utf8_lossy(&out.stderr)
        )
        .into());
    }
    Ok(())
}

/// A learner host and actor-machine hosts: namespaces joined by one veth pair per actor host,
/// removed on drop.
struct Hosts {
    learner_ns: String,
    actor_ns: Vec<String>,
}

impl Hosts {
    /// `stride-sl-<pid>` and `stride-sa<i>-<pid>` for i < `machines`; actor host i is
    /// 10.78.i.2 and reaches the learner host at 10.78.i.1.
    fn create(machines: u32) -> Result<Hosts, BoxError> {
        let pid = std::process::id();
        let mut hosts = Hosts {
            learner_ns: format!("stride-sl-{pid}"),
            actor_ns: Vec::new(),
        };
        ip(&["netns", "add", &hosts.learner_ns])?;
        ip(&["-n", &hosts.learner_ns, "link", "set", "lo", "up"])?;
        for i in 0..machines {
            let ns = format!("stride-sa{i}-{pid}");
            ip(&["netns", "add", &ns])?;
            hosts.actor_ns.push(ns.clone());
            let (l, a) = (
                format!("sl{i}x{}", pid % 100_000),
                format!("sa{i}x{}", pid % 100_000),
            );
            ip(&["link", "add", &l, "type", "veth", "peer", "name", &a])?;
            ip(&["link", "set", &l, "netns", &hosts.learner_ns])?;
            ip(&["link", "set", &a, "netns", &ns])?;
            let (l_addr, a_addr) = (format!("10.78.{i}.1/24"), format!("10.78.{i}.2/24"));
            ip(&["-n", &hosts.learner_ns, "addr", "add", &l_addr, "dev", &l])?;
            ip(&["-n", &ns, "addr", "add", &a_addr, "dev", &a])?;
            ip(&["-n", &hosts.learner_ns, "link", "set", &l, "up"])?;
            ip(&["-n", &ns, "link", "set", &a, "up"])?;
            ip(&["-n", &ns, "link", "set", "lo", "up"])?;
        }
        Ok(hosts)
    }
}

impl Drop for Hosts {
    fn drop(&mut self) {
        // Deleting a namespace deletes the veth ends in it, and so the pairs.
        for ns in self.actor_ns.iter().chain([&self.learner_ns]) {
            let _ = Command::new("ip").args(["netns", "del", ns]).status();
        }
    }
}

/// An actor-host process: stops (and reports) when its stdin closes; killed on drop.
struct ActorHost {
    child: Child,
}

impl ActorHost {
    /// Reads the host's report after closing its stdin; `None` if it has none within 15 s.
    fn finish(mut self) -> Option<serde_json::Value> {
        drop(self.child.stdin.take());
        let mut stdout = self.child.stdout.take()?;
        let (tx, rx) = std::sync::mpsc::channel();
        std::thread::spawn(move || {
            let mut text = String::new();
            let _ = stdout.read_to_string(&mut text);
            let _ = tx.send(text);
        });
        let text = rx.recv_timeout(Duration::from_secs(15)).ok()?;
        text.lines()
            .find_map(|l| l.strip_prefix("report "))
            .and_then(|j| serde_json::from_str(j).ok())
    }
}

impl Drop for ActorHost {
    fn drop(&mut self) {
        let _ = self.child.kill();
        let _ = self.child.wait();
    }
}

/// One measured cell.
struct Row {
    mode: Mode,
    delay_ms: u64,
    machines: u32,
    repeat: u32,
    window: serde_json::Value,
    /// Mean over actors of the fractions of their time spent waiting for weights and
    /// blocked on the upload stream.
    actor_waiting: f64,
    actor_blocked: f64,
}

const CSV_HEADER: &str = "mode,delay_ms,machines,repeat,envs_per_machine,rate_per_machine,\
batch,window_s,updates,trained_steps_per_s,accepted_steps_per_s,update_s_mean,lag0,lag1,lag2plus,\
dropped_stale,actor_waiting_frac,actor_blocked_frac";

impl Row {
    fn num(&self, key: &str) -> f64 {
        self.window[key].as_f64().unwrap_or(0.0)
    }

    fn lag(&self, k: usize) -> u64 {
        let counts: Vec<u64> = self.window["lag_counts"]
            .as_array()
            .map(|a| a.iter().map(|v| v.as_u64().unwrap_or(0)).collect())
            .unwrap_or_default();
        if k < 2 {
            counts.get(k).copied().unwrap_or(0)
        } else {
            counts.iter().skip(2).sum()
        }
    }

    fn csv(&self, s: &Settings) -> String {
        format!(
            "{},{},{},{},{},{},{},{:.3},{},{:.0},{:.0},{:.4},{},{},{},{},{:.3},{:.3}",
            self.mode.name(),
            self.delay_ms,
            self.machines,
            self.repeat,
            s.num_envs / self.machines,
            s.rate,
            s.batch(),
            self.num("seconds"),
            self.num("updates"),
            self.num("trained_steps_per_s"),
            self.num("accepted_steps_per_s"),
            self.num("update_s_mean"),
            self.lag(0),
            self.lag(1),
            self.lag(2),
            self.num("dropped"),
            self.actor_waiting,
            self.actor_blocked,
        )
    }
}

fn run_matrix(s: &Settings) -> Result<(), BoxError> {
    if !s.stride.exists() {
        return Err(format!(
            "{} not found: run `cargo build --release`",
            s.stride.display()
        )
        .into());
    }
    let max = s.machines.iter().copied().max().unwrap_or(1);
    let hosts = Hosts::create(max)?;
    let scratch = Scratch::new("bench-scaling");
    let config = scratch.write("config.toml", &s.config()?);
    std::fs::create_dir_all(&s.out)?;
    let mut raw = std::fs::File::create(s.out.join("raw.csv"))?;
    writeln!(raw, "{CSV_HEADER}")?;
    println!(
        "scaling: {} envs x {} steps per update ({} samples, preset's 10 epochs, minibatch 64, \
         learning rate 1e-10); one actor machine = {} env steps/s; window {} s after a {} s warm-up; {} repeat(s)",
        s.num_envs,
        s.num_steps,
        s.batch(),
        s.rate,
        s.window,
        s.warmup,
        s.repeats
    );
    let mut rows = Vec::new();
    // Repeats outermost, so slow drift of the machine's load spreads over every cell.
    for repeat in 0..s.repeats {
        for &mode in &s.modes {
            for &delay_ms in &s.delays_ms {
                for &machines in &s.machines {
                    let row = run_cell(s, &hosts, &config, mode, delay_ms, machines, repeat)?;
                    println!(
                        "{:<5} D={:>3} ms N={:>2} rep {}: {:>7.0} trained steps/s ({:>7.0} accepted), \
                         {:>3.0} updates in {:.2} s, update {:.3} s, lag 0/1/2+ {}/{}/{}, \
                         actors waiting {:.0}% blocked {:.0}%",
                        mode.name(),
                        delay_ms,
                        machines,
                        repeat,
                        row.num("trained_steps_per_s"),
                        row.num("accepted_steps_per_s"),
                        row.num("updates"),
                        row.num("seconds"),
                        row.num("update_s_mean"),
                        row.lag(0),
                        row.lag(1),
                        row.lag(2),
                        row.actor_waiting * 100.0,
                        row.actor_blocked * 100.0,
                    );
                    writeln!(raw, "{}", row.csv(s))?;
                    raw.flush()?;
                    rows.push(row);
                }
            }
        }
    }
    write_summary(s, &rows)
}

/// Medians over repeats, one line per (mode, delay, machines).
fn write_summary(s: &Settings, rows: &[Row]) -> Result<(), BoxError> {
    let mut out = std::fs::File::create(s.out.join("summary.csv"))?;
    writeln!(
        out,
        "mode,delay_ms,machines,repeats,trained_steps_per_s,min,max,update_s_mean,lag0_frac,lag1_frac,lag2plus_frac,actor_waiting_frac"
    )?;
    println!("\nmedians over repeats (trained env steps/s):");
    for &mode in &s.modes {
        for &delay_ms in &s.delays_ms {
            for &machines in &s.machines {
                let cell: Vec<&Row> = rows
                    .iter()
                    .filter(|r| r.mode == mode && r.delay_ms == delay_ms && r.machines == machines)
                    .collect();
                let median_of = |f: &dyn Fn(&Row) -> f64| {
                    let mut v: Vec<f64> = cell.iter().map(|r| f(r)).collect();
                    v.sort_by(f64::total_cmp);
                    (v[v.len() / 2], v[0], v[v.len() - 1])
                };
                let (rate, lo, hi) = median_of(&|r| r.num("trained_steps_per_s"));
                let (update, _, _) = median_of(&|r| r.num("update_s_mean"));
                let (waiting, _, _) = median_of(&|r| r.actor_waiting);
                let lags: Vec<u64> = (0..3)
                    .map(|k| cell.iter().map(|r| r.lag(k)).sum())
                    .collect();
                let total = lags.iter().sum::<u64>().max(1) as f64;
                writeln!(
                    out,
                    "{},{delay_ms},{machines},{},{rate:.0},{lo:.0},{hi:.0},{update:.4},{:.3},{:.3},{:.3},{waiting:.3}",
                    mode.name(),
                    cell.len(),
                    lags[0] as f64 / total,
                    lags[1] as f64 / total,
                    lags[2] as f64 / total,
                )?;
                println!(
                    "{:<5} D={delay_ms:>3} ms N={machines:>2}: {rate:>7.0} (range {lo:.0}-{hi:.0})",
                    mode.name()
                );
            }
        }
    }
    Ok(())
}

#[allow(clippy::too_many_arguments)]
fn run_cell(
    s: &Settings,
    hosts: &Hosts,
    config: &str,
    mode: Mode,
    delay_ms: u64,
    machines: u32,
    repeat: u32,
) -> Result<Row, BoxError> {
    let stride = s.stride.to_str().ok_or("the stride path is not UTF-8")?;
    let mut argv = vec![
        "netns",
        "exec",
        &hosts.learner_ns,
        stride,
        "learner",
        "--listen",
        "0.0.0.0:0",
        "--config",
        config,
        "--total-steps",
        "1000000000000",
    ];
    argv.extend_from_slice(mode.learner_flags());
    let mut learner = Process::start(
        "ip",
        &argv,
        &[("STRIDE_TOKEN", TOKEN), ("RUST_LOG", "warn")],
    );
    let addr: SocketAddr = learner.learner_address().parse()?;
    let here = std::env::current_exe()?;
    let here = here.to_str().ok_or("the example's path is not UTF-8")?;

    let envs = (s.num_envs / machines).to_string();
    let (rate, delay) = (s.rate.to_string(), delay_ms.to_string());
    let mut actor_hosts = Vec::new();
    for (i, ns) in hosts.actor_ns.iter().take(machines as usize).enumerate() {
        let target = format!("10.78.{i}.1:{}", addr.port());
        let name = format!("machine-{i}");
        let child = Command::new("ip")
            .args(["netns", "exec", ns, here, "actor-host"])
            .args(["--learner", &target, "--delay-ms", &delay, "--envs", &envs])
            .args(["--rate", &rate, "--name", &name])
            .stdin(Stdio::piped())
            .stdout(Stdio::piped())
            .spawn()?;
        actor_hosts.push(ActorHost { child });
    }

    let url = format!("http://127.0.0.1:{}", addr.port());
    let (batch, warmup, window) = (
        s.batch().to_string(),
        s.warmup.to_string(),
        s.window.to_string(),
    );
    let watched = Command::new("ip")
        .args(["netns", "exec", &hosts.learner_ns, here, "watch"])
        .args(["--learner", &url, "--batch", &batch])
        .args(["--warmup", &warmup, "--window", &window])
        .output()?;
    let text = String::from_utf8_lossy(&watched.stdout);
    let window: serde_json::Value = text
        .lines()
        .find_map(|l| l.strip_prefix("window "))
        .ok_or_else(|| {
            format!(
                "the watcher measured no window ({mode:?} D={delay_ms} N={machines}): {}",
                String::from_utf8_lossy(&watched.stderr)
            )
        })
        .and_then(|j| serde_json::from_str(j).map_err(|e| e.to_string()))?;

    let reports: Vec<serde_json::Value> = actor_hosts
        .into_iter()
        .filter_map(ActorHost::finish)
        .collect();
    let mean = |key: &str| {
        let fractions: Vec<f64> = reports
            .iter()
            .map(|r| r[key].as_f64().unwrap_or(0.0) / r["elapsed_s"].as_f64().unwrap_or(1.0))
            .collect();
        fractions.iter().sum::<f64>() / fractions.len().max(1) as f64
    };
    let row = Row {
        mode,
        delay_ms,
        machines,
        repeat,
        actor_waiting: mean("waiting_for_weights_s"),
        actor_blocked: mean("upload_blocked_s"),
        window,
    };
    learner.signal("TERM");
    let _ = learner.wait_timeout(Duration::from_secs(5));
    Ok(row)
}

/// The subcommands' runtime: two worker threads, as many as the machine has cores.
fn runtime() -> Result<tokio::runtime::Runtime, BoxError> {
    Ok(tokio::runtime::Builder::new_multi_thread()
        .worker_threads(2)
        .enable_all()
        .build()?)
}

/// `actor-host --learner ADDR --delay-ms D --envs E --rate R --name NAME`: one emulated actor
/// machine. Runs a relay on loopback to ADDR with one-way delay D and a paced actor through
/// it until stdin closes, then prints `report {json}`.
fn actor_host(f: &Flags) -> Result<(), BoxError> {
    let target: SocketAddr = f.required("learner")?.parse()?;
    let delay = Duration::from_millis(f.or("delay-ms", 0)?);
    let envs: u32 = f.or("envs", 1)?;
    let rate: f64 = f.or("rate", 20_000.0)?;
    let name = f.or("name", "machine".to_owned())?;
    let (stop_tx, stop_rx) = tokio::sync::oneshot::channel::<()>();
    std::thread::spawn(move || {
        let _ = std::io::stdin().read_to_end(&mut Vec::new());
        let _ = stop_tx.send(());
    });
    runtime()?.block_on(async move {
        let relay = Relay::start("127.0.0.1:0".parse()?, target, delay).await?;
        let plan = PacedPlan {
            url: format!("http://{}", relay.local_addr()),
            token: TOKEN.to_owned(),
            name,
            envs,
            steps_per_second: rate,
            zstd: false,
        };
        let r = run_paced_actor(plan, async {
            let _ = stop_rx.await;
        })
        .await?;
        let report = serde_json::json!({
            "actor_id": r.actor_id,
            "envs": r.envs,
            "fragment_steps": r.fragment_steps,
            "synchronous": r.synchronous,
            "sent": r.sent,
            "accepted": r.accepted,
            "dropped_stale": r.dropped_stale,
            "stepping_s": r.stepping.as_secs_f64(),
            "upload_blocked_s": r.upload_blocked.as_secs_f64(),
            "waiting_for_weights_s": r.waiting_for_weights.as_secs_f64(),
            "elapsed_s": r.elapsed.as_secs_f64(),
        });
        println!("report {report}");
        Ok(())
    })
}

/// What the watcher samples.
struct Sample {
    at: Instant,
    status: pb::TrainingStatus,
}

/// `watch --learner URL --batch B --warmup W --window S`: waits W seconds and
/// [`WARM_UPDATES`] updates, then measures from one update's completion to the first one
/// at least S seconds later, and prints `window {json}`.
fn watch(f: &Flags) -> Result<(), BoxError> {
    let url = f.required("learner")?.to_owned();
    let batch: u64 = f.or("batch", 0)?;
    let warmup = Duration::from_secs_f64(f.or("warmup", 3.0)?);
    let window = Duration::from_secs_f64(f.or("window", 6.0)?);
    let give_up = warmup + window + Duration::from_secs(60);
    runtime()?.block_on(async move {
        let started = Instant::now();
        let mut client = connect(&url, TOKEN, false).await?;
        let mut poll = async || -> Result<Sample, BoxError> {
            if started.elapsed() > give_up {
                return Err("no window within the time limit".into());
            }
            tokio::time::sleep(POLL).await;
            let status = client.get_status(pb::StatusRequest {}).await?.into_inner();
            Ok(Sample {
                at: Instant::now(),
                status,
            })
        };
        let mut last = poll().await?;
        while started.elapsed() < warmup || last.status.updates < WARM_UPDATES {
            last = poll().await?;
        }
        let from = loop {
            let s = poll().await?;
            if s.status.updates > last.status.updates {
                break s;
            }
        };
        // The first completion at least `window` after `from`, so both ends are update
        // boundaries (to within one poll).
        let mut previous = from.status.updates;
        let to = loop {
            let s = poll().await?;
            if s.at.duration_since(from.at) >= window && s.status.updates > previous {
                break s;
            }
            previous = s.status.updates;
        };
        println!("window {}", measured(&from, &to, batch));
        Ok(())
    })
}

/// The window between two samples as JSON: its length, updates, trained (updates × batch)
/// and accepted env steps per second, mean update time, and the policy-lag histogram and
/// stale drops of the fragments received in it.
fn measured(from: &Sample, to: &Sample, batch: u64) -> serde_json::Value {
    let (a, b) = (&from.status, &to.status);
    let seconds = to.at.duration_since(from.at).as_secs_f64();
    let updates = b.updates - a.updates;
    let lag = |s: &pb::TrainingStatus| s.policy_lag.clone().unwrap_or_default();
    let (lag_a, lag_b) = (lag(a), lag(b));
    let lag_counts: Vec<u64> = lag_b
        .counts
        .iter()
        .enumerate()
        .map(|(k, &n)| n - lag_a.counts.get(k).copied().unwrap_or(0))
        .collect();
    serde_json::json!({
        "seconds": seconds,
        "updates": updates,
        "trained_steps_per_s": (updates * batch) as f64 / seconds,
        "accepted_steps_per_s": (b.env_steps - a.env_steps) as f64 / seconds,
        "update_s_mean": (b.update_seconds_total - a.update_seconds_total) / updates.max(1) as f64,
        "lag_counts": lag_counts,
        "dropped": lag_b.dropped - lag_a.dropped,
        "policy_version": b.policy_version,
    })
}
