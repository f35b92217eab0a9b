//! Whole-system tests: the real `stride` binary, in separate processes.

use stride_common::policy::PolicyBundle;
use stride_e2e::cluster::{self, TwoHosts, connected_actors};
use stride_e2e::{Process, Scratch, run_stride};
use stride_learner::runs::{Checkpoint, RunDir, StartedFrom, load_policy};
use stride_tools::results::summary::TrainSummary;

const STRIDE: &str = env!("CARGO_BIN_EXE_stride");

#[test]
fn render_env_gives_the_same_frame_in_separate_processes() {
    let dir = Scratch::new("render");
    let frame = |name: &str, seed: &str| {
        let out = dir.path().join(name);
        let path = out.to_str().expect("utf-8 temp path");
        run_stride(
            STRIDE,
            &[
                "render-env",
                "--seed",
                seed,
                "--steps",
                "120",
                "--hardcore",
                "--out",
                path,
            ],
        );
        std::fs::read(&out).expect("frame written")
    };
    let a = frame("a.png", "5");
    let b = frame("b.png", "5");
    assert_eq!(&a[..8], b"\x89PNG\r\n\x1a\n");
    assert_eq!(a, b, "same seed, same pixels, whatever the process");
    assert_ne!(a, frame("c.png", "6"), "another seed draws another terrain");
}

#[test]
fn help_lists_the_commands() {
    let out = run_stride(STRIDE, &["--help"]);
    let text = String::from_utf8_lossy(&out.stdout);
    for command in [
        "render-env",
        "bench",
        "train",
        "learner",
        "actor",
        "status",
        "train-serial",
        "eval",
        "render",
        "plot",
        "export",
        "results",
    ] {
        let listed = text
            .lines()
            .any(|l| l.trim_start().starts_with(&format!("{command} ")));
        assert!(listed, "--help lacks {command}: {text}");
    }
}

fn status(url: &str, token: &str) -> serde_json::Value {
    cluster::status(STRIDE, url, token)
}

fn wait_until(
    url: &str,
    token: &str,
    secs: u64,
    what: &str,
    done: impl Fn(&serde_json::Value) -> bool,
) -> serde_json::Value {
    cluster::wait_until(STRIDE, url, token, secs, what, done)
}

/// A learner on a free loopback port with `config`, 32-step fragments and `extra` arguments.
fn tiny_learner(config: &str, extra: &[&str], env: &[(&str, &str)]) -> Process {
    let mut args = vec![
        "learner",
        "--listen",
        "127.0.0.1:0",
        "--config",
        config,
        "--fragment-steps",
        "32",
    ];
    args.extend_from_slice(extra);
    Process::start(STRIDE, &args, env)
}

/// An actor named `name` with 2 env copies, joining the learner at `url` with `extra`
/// arguments.
fn tiny_actor(url: &str, name: &str, extra: &[&str], env: &[(&str, &str)]) -> Process {
    let mut args = vec!["actor", "--learner", url, "--envs", "2", "--name", name];
    args.extend_from_slice(extra);
    Process::start(STRIDE, &args, env)
}

#[test]
fn a_learner_and_two_actor_processes_train_and_survive_a_killed_actor() {
    let dir = Scratch::new("train");
    let config = dir.write("tiny.toml", stride_e2e::TINY_CONFIG);
    let token = "e2e-secret";
    let env = [("STRIDE_TOKEN", token), ("RUST_LOG", "warn")];
    let mut learner = tiny_learner(&config, &[], &env);
    let url = learner.learner_url();
    let actor = |name: &str, compression: &str| {
        tiny_actor(&url, name, &["--compression", compression], &env)
    };
    // One actor talks zstd both ways, the other sends and receives plain messages.
    let mut a = actor("a", "zstd");
    let mut b = actor("b", "none");

    let s = wait_until(&url, token, 60, "3 updates from two actors", |s| {
        s["updates"].as_u64().unwrap_or(0) >= 3 && connected_actors(s).len() == 2
    });
    assert!(s["policy_version"].as_u64().unwrap_or(0) >= 3);
    assert!(
        s["episodes"]["total"].as_u64().unwrap_or(0) > 0,
        "episode statistics: {s}"
    );
    assert_eq!(s["actors"].as_array().map(Vec::len), Some(2));

    // SIGKILL one actor mid-stream: training goes on with the other.
    b.signal("KILL");
    b.wait_timeout(std::time::Duration::from_secs(5))
        .expect("killed actor exits");
    let before = s["updates"].as_u64().unwrap_or(0);
    let s = wait_until(
        &url,
        token,
        60,
        "training to continue after the kill",
        |s| s["updates"].as_u64().unwrap_or(0) >= before + 3 && connected_actors(s).len() == 1,
    );
    // A restarted actor rejoins under a new id.
    let old: Vec<u64> = s["actors"]
        .as_array()
        .expect("actors")
        .iter()
        .filter_map(|a| a["actor_id"].as_u64())
        .collect();
    let _c = actor("c", "none");
    wait_until(&url, token, 30, "the restarted actor to rejoin", |s| {
        connected_actors(s).iter().any(|id| !old.contains(id))
    });

    // SIGTERM: the actor deregisters and exits 0; so does the learner.
    a.terminate("actor", std::time::Duration::from_secs(15));
    learner.terminate("learner", std::time::Duration::from_secs(15));
}

#[test]
fn status_needs_the_token() {
    let dir = Scratch::new("token");
    let config = dir.write("tiny.toml", stride_e2e::TINY_CONFIG);
    let mut learner = Process::start(
        STRIDE,
        &["learner", "--listen", "127.0.0.1:0", "--config", &config],
        &[("STRIDE_TOKEN", "right"), ("RUST_LOG", "warn")],
    );
    let url = learner.learner_url();
    let out = std::process::Command::new(STRIDE)
        .args(["status", "--learner", &url])
        .env("STRIDE_TOKEN", "wrong")
        .output()
        .expect("running stride status");
    assert!(!out.status.success());
    let err = String::from_utf8_lossy(&out.stderr);
    assert!(
        err.contains("Unauthenticated") || err.contains("unauthenticated") || err.contains("token"),
        "{err}"
    );
    let no_token = std::process::Command::new(STRIDE)
        .args(["status", "--learner", &url])
        .env_remove("STRIDE_TOKEN")
        .output()
        .expect("running stride status");
    assert!(!no_token.status.success());
    assert!(String::from_utf8_lossy(&no_token.stderr).contains("token is required"));
    assert_eq!(status(&url, "right")["env_id"], "BipedalWalker-v3");
}

#[test]
fn actors_on_another_host_train_a_learner_across_a_veth_link() {
    let hosts = TwoHosts::create("e");
    let dir = Scratch::new("two-hosts");
    let config = dir.write("tiny.toml", stride_e2e::TINY_CONFIG);
    let token = "two-hosts";
    let env = [("STRIDE_TOKEN", token), ("RUST_LOG", "warn")];
    let start = |ns: &str, args: &[&str]| hosts.start(ns, STRIDE, args, &env);
    let mut learner = start(
        &hosts.learner_ns,
        &[
            "learner",
            "--listen",
            "10.77.0.1:50051",
            "--config",
            &config,
            "--fragment-steps",
            "32",
        ],
    );
    learner.wait_for_line("learner listening on ");
    let url = "http://10.77.0.1:50051";
    let _a = start(
        &hosts.actor_ns,
        &[
            "actor",
            "--learner",
            url,
            "--envs",
            "2",
            "--name",
            "remote-0",
        ],
    );
    let _b = start(
        &hosts.actor_ns,
        &[
            "actor",
            "--learner",
            url,
            "--envs",
            "2",
            "--name",
            "remote-1",
        ],
    );

    // Status queried from the actors' host, across the link.
    let deadline = std::time::Instant::now() + std::time::Duration::from_secs(60);
    loop {
        let out = hosts.output(
            &hosts.actor_ns,
            STRIDE,
            &["status", "--learner", url, "--json"],
            &[("STRIDE_TOKEN", token)],
        );
        if out.status.success() {
            let s: serde_json::Value = serde_json::from_slice(&out.stdout).expect("JSON");
            let remote = s["actors"]
                .as_array()
                .map(|a| {
                    a.iter()
                        .filter(|a| a["connected"].as_bool() == Some(true))
                        .filter(|a| {
                            a["peer"]
                                .as_str()
                                .is_some_and(|p| p.starts_with("10.77.0.2:"))
                        })
                        .count()
                })
                .unwrap_or(0);
            if remote == 2 && s["updates"].as_u64().unwrap_or(0) >= 3 {
                break;
            }
        }
        assert!(
            std::time::Instant::now() < deadline,
            "no training across the link: {}",
            String::from_utf8_lossy(&out.stdout)
        );
        std::thread::sleep(std::time::Duration::from_millis(300));
    }
    learner.terminate("learner", std::time::Duration::from_secs(15));
}

#[test]
fn stride_train_runs_a_small_job_to_completion() {
    let dir = Scratch::new("job");
    let budget = stride_e2e::TINY_CONFIG
        .replace("total_timesteps = 1_000_000_000", "total_timesteps = 2048");
    let config = dir.write("tiny.toml", &budget);
    let out = dir.path().join("run");
    let started = std::time::Instant::now();
    let output = run_stride(
        STRIDE,
        &[
            "train",
            "--config",
            &config,
            "--actors",
            "2",
            "--eval-episodes",
            "2",
            "--run-dir",
            out.to_str().expect("utf-8"),
        ],
    );
    let stdout = String::from_utf8_lossy(&output.stdout);
    assert!(stdout.contains("eval final (version 8)"), "{stdout}");
    assert!(
        stdout.contains("time split: ") && stdout.contains("(2 of 2 reported)"),
        "{stdout}"
    );
    let stderr = String::from_utf8_lossy(&output.stderr);
    assert!(
        stderr.contains("steps 2048/2048"),
        "progress reaches the budget: {stderr}"
    );
    for file in [
        "config.toml",
        "updates.csv",
        "episodes.csv",
        "checkpoints/last.ckpt",
    ] {
        assert!(out.join(file).exists(), "{file} written");
    }
    let updates = std::fs::read_to_string(out.join("updates.csv")).expect("updates.csv");
    assert_eq!(
        updates.lines().count(),
        1 + 8,
        "a header and a row per update"
    );
    // The closing evaluation and the session are kept beside the metrics.
    let json = |name: &str| -> serde_json::Value {
        let text =
            std::fs::read_to_string(out.join(name)).unwrap_or_else(|e| panic!("{name}: {e}"));
        serde_json::from_str(&text).unwrap_or_else(|e| panic!("{name}: {e}"))
    };
    let final_eval = json("eval-final.json");
    assert_eq!(
        (&final_eval["label"], &final_eval["version"]),
        (&serde_json::json!("final"), &serde_json::json!(8)),
        "{final_eval}"
    );
    assert_eq!(final_eval["report"]["episodes"], 2, "{final_eval}");
    assert_eq!(final_eval["episodes"].as_array().map(Vec::len), Some(2));
    let summary = json("train-summary.json");
    let session = &summary["sessions"][0];
    assert_eq!(session["command"], "train", "{summary}");
    assert_eq!(session["env_steps"], 2048, "{summary}");
    assert_eq!(session["actors"], 2, "{summary}");
    assert!(
        session["wall_seconds"].as_f64().is_some_and(|s| s > 0.0),
        "{summary}"
    );

    // Evaluating the checkpoint gives the same report however the episodes are spread.
    let last = out.join("checkpoints/last.ckpt");
    let eval = |threads: &str| -> serde_json::Value {
        let output = run_stride(
            STRIDE,
            &[
                "eval",
                "--checkpoint",
                last.to_str().expect("utf-8"),
                "--episodes",
                "3",
                "--seed",
                "5",
                "--threads",
                threads,
                "--json",
            ],
        );
        serde_json::from_slice(&output.stdout).expect("json")
    };
    let (one, two) = (eval("1"), eval("2"));
    assert_eq!(one, two);
    assert_eq!(one["report"]["episodes"], 3);
    assert_eq!(one["episodes"][2]["seed"], 7);
    assert!(
        one["report"]["mean"].as_f64().is_some_and(f64::is_finite),
        "{one}"
    );
    // The actors stop by themselves once the learner reports the run finished.
    assert!(started.elapsed() < std::time::Duration::from_secs(60));
}

#[test]
fn stride_train_runs_the_lander_and_eval_export_and_render_take_its_env_from_the_run() {
    let dir = Scratch::new("lander");
    let lander = stride_e2e::TINY_CONFIG
        .replace(
            "env_id = \"BipedalWalker-v3\"",
            "env_id = \"LunarLanderContinuous-v3\"",
        )
        .replace("total_timesteps = 1_000_000_000", "total_timesteps = 2048");
    let config = dir.write("lander.toml", &lander);
    let out = dir.path().join("run");
    let output = run_stride(
        STRIDE,
        &[
            "train",
            "--config",
            &config,
            "--actors",
            "2",
            "--eval-episodes",
            "2",
            "--run-dir",
            out.to_str().expect("utf-8"),
        ],
    );
    let stdout = String::from_utf8_lossy(&output.stdout);
    // The closing evaluation runs the lander and judges it by the lander's threshold.
    assert!(stdout.contains("eval final (version 8)"), "{stdout}");
    assert!(
        stdout.contains("(mean < 200)") || stdout.contains("(mean ≥ 200)"),
        "{stdout}"
    );

    let last = out.join("checkpoints/last.ckpt");
    let last = last.to_str().expect("utf-8");
    let output = run_stride(
        STRIDE,
        &["eval", "--checkpoint", last, "--episodes", "2", "--json"],
    );
    let report: serde_json::Value = serde_json::from_slice(&output.stdout).expect("json");
    assert_eq!(report["env"], "LunarLanderContinuous-v3", "{report}");
    assert_eq!(report["report"]["threshold"], 200.0);
    // Asked for the walker, the 8 x 2 policy is refused by name.
    let walker = std::process::Command::new(STRIDE)
        .args([
            "eval",
            "--checkpoint",
            last,
            "--env",
            "BipedalWalker-v3",
            "--episodes",
            "1",
        ])
        .output()
        .expect("runs");
    let stderr = String::from_utf8_lossy(&walker.stderr);
    assert!(
        !walker.status.success() && stderr.contains("8x2"),
        "{stderr}"
    );

    let header = export_header(last, &dir.path().join("lander.safetensors"));
    assert!(
        header.contains("\"env_id\":\"LunarLanderContinuous-v3\""),
        "{header}"
    );

    let render = std::process::Command::new(STRIDE)
        .args(["render", "--checkpoint", last, "--out"])
        .arg(dir.path().join("gifs"))
        .output()
        .expect("runs");
    let stderr = String::from_utf8_lossy(&render.stderr);
    assert!(
        !render.status.success() && stderr.contains("walker's envs only"),
        "{stderr}"
    );
}

/// The 6-slot config of [`reproducible_run`]: 6 envs x 32 steps per round, 4 rounds.
fn six_slot_config() -> String {
    stride_e2e::TINY_CONFIG
        .replace("total_timesteps = 1_000_000_000", "total_timesteps = 768")
        .replace("num_envs = 4", "num_envs = 6")
        .replace("num_steps = 64", "num_steps = 32")
}

/// `stride train --reproducible` on 6 env slots for 4 rounds of 32 steps, with `actors`
/// actor processes of `6 / actors` slots each; returns the final policy bundle's bytes.
fn reproducible_run(dir: &Scratch, seed: u64, actors: usize) -> Vec<u8> {
    let config = dir.write(&format!("six-{seed}-{actors}.toml"), &six_slot_config());
    let out = dir.path().join(format!("run-{seed}-{actors}"));
    let envs = (6 / actors).to_string();
    let (actors, seed) = (actors.to_string(), seed.to_string());
    let output = run_stride(
        STRIDE,
        &[
            "train",
            "--reproducible",
            "--config",
            &config,
            "--seed",
            &seed,
            "--actors",
            &actors,
            "--envs-per-actor",
            &envs,
            "--fragment-steps",
            "32",
            "--eval-episodes",
            "0",
            "--run-dir",
            out.to_str().expect("utf-8"),
        ],
    );
    let stderr = String::from_utf8_lossy(&output.stderr);
    assert!(stderr.contains("steps 768/768"), "budget reached: {stderr}");
    load_policy(&out).expect("a checkpoint written").to_bytes()
}

/// The weights the learner starts the [`six_slot_config`] run of `seed` from (version 0).
fn initial_weights(seed: u64) -> Vec<f32> {
    use stride_common::env::{ACT_DIM, OBS_DIM};
    let mut cfg =
        stride_common::config::TrainConfig::from_toml_str(&six_slot_config()).expect("config");
    cfg.seed = seed;
    let start =
        stride_learner::ppo::BatchAssembler::new(&cfg, OBS_DIM, ACT_DIM, 0).expect("assembler");
    start.bundle().policy.params().to_vec()
}

/// The element-wise difference `after - before`.
fn delta(after: &[f32], before: &[f32]) -> Vec<f32> {
    assert_eq!(after.len(), before.len());
    after.iter().zip(before).map(|(a, b)| a - b).collect()
}

#[test]
fn reproducible_runs_give_identical_weights_with_one_two_or_three_actors() {
    let dir = Scratch::new("reproducible");
    let started = std::time::Instant::now();
    // All four runs at once: their processes compete for the CPUs, so arrival order and
    // thread timing differ from run to run, which the result must not notice.
    let (one, two, three, other) = std::thread::scope(|s| {
        let one = s.spawn(|| reproducible_run(&dir, 7, 1));
        let two = s.spawn(|| reproducible_run(&dir, 7, 2));
        let three = s.spawn(|| reproducible_run(&dir, 7, 3));
        let other = s.spawn(|| reproducible_run(&dir, 8, 2));
        let join = |h: std::thread::ScopedJoinHandle<'_, Vec<u8>>| h.join().expect("run");
        (join(one), join(two), join(three), join(other))
    });
    assert!(!one.is_empty());
    assert!(one == two, "1 and 2 actors trained different weights");
    assert!(one == three, "1 and 3 actors trained different weights");
    assert!(started.elapsed() < std::time::Duration::from_secs(60));

    // The identical results come from training: each run moved most weights from where
    // the learner started it (version 0 of that seed).
    let bundle = |bytes: &[u8]| PolicyBundle::from_bytes(bytes).expect("bundle");
    let (seven, eight) = (bundle(&one), bundle(&other));
    assert_eq!((seven.version, eight.version), (4, 4), "four rounds each");
    let (init7, init8) = (initial_weights(7), initial_weights(8));
    assert_ne!(init7, init8, "another seed starts from other weights");
    let (moved7, moved8) = (
        delta(seven.policy.params(), &init7),
        delta(eight.policy.params(), &init8),
    );
    for (seed, moved) in [(7, &moved7), (8, &moved8)] {
        let changed = moved.iter().filter(|d| **d != 0.0).count();
        assert!(
            changed > moved.len() / 2,
            "seed {seed}: training changed only {changed} of {} weights",
            moved.len()
        );
    }
    // After training the seeds still differ: in the weights, in what the updates did to
    // them, and in the observation statistics gathered from their episodes.
    assert_ne!(seven.policy.params(), eight.policy.params());
    assert_ne!(moved7, moved8, "the seeds' updates differ");
    let obs_mean = |b: &PolicyBundle| {
        b.obs_norm
            .as_ref()
            .expect("obs normalisation")
            .stats()
            .mean()
            .to_vec()
    };
    assert_ne!(
        obs_mean(&seven),
        obs_mean(&eight),
        "the seeds saw other episodes"
    );
}

/// `stride train-serial` (`serial`) or synchronous `stride train` with one actor on the
/// [`six_slot_config`] with seed 7 for `steps` env steps in `run` (resuming it if it holds a
/// checkpoint), with the updates on `threads` learner threads; returns the training state of
/// its last checkpoint.
fn six_slot_session(
    dir: &Scratch,
    run: &std::path::Path,
    serial: bool,
    steps: u64,
    threads: &str,
) -> stride_learner::training_state::AssemblerState {
    six_slot_session_with(&six_slot_config(), dir, run, serial, steps, threads, &[])
}

/// [`six_slot_session`] of another config text, with `extra` arguments.
fn six_slot_session_with(
    config: &str,
    dir: &Scratch,
    run: &std::path::Path,
    serial: bool,
    steps: u64,
    threads: &str,
    extra: &[&str],
) -> stride_learner::training_state::AssemblerState {
    let name = format!(
        "{}.toml",
        run.file_name()
            .and_then(|n| n.to_str())
            .expect("a run name")
    );
    let config = dir.write(&name, config);
    let (budget, path) = (steps.to_string(), run.to_str().expect("utf-8"));
    let mut args = if serial {
        vec!["train-serial"]
    } else {
        vec!["train", "--actors", "1"]
    };
    args.extend(["--config", &config, "--seed", "7", "--total-steps", &budget]);
    args.extend(["--eval-episodes", "0", "--run-dir", path]);
    args.extend(["--learner-threads", threads]);
    args.extend_from_slice(extra);
    let output = run_stride(STRIDE, &args);
    let stderr = String::from_utf8_lossy(&output.stderr);
    // With action repeat the last round may pass the budget by some frames.
    let of_budget = format!("/{budget} ");
    let reached = stderr.lines().any(|l| {
        l.strip_prefix("steps ")
            .and_then(|rest| rest.split_once(&of_budget))
            .and_then(|(done, _)| done.parse::<u64>().ok())
            .is_some_and(|done| done >= steps)
    });
    assert!(reached, "budget reached: {stderr}");
    let last = RunDir::new(run).last_path();
    Checkpoint::read(&last).expect("a checkpoint written").state
}

/// The serial trainer is the service's pipeline in one process: with the same config and
/// seed it trains the weights, critic, Adam moments, minibatch generator, observation and
/// reward statistics and reward-scaling streams of a synchronous `stride train` run, bit for
/// bit (here with its updates on two threads, the service's on one), and a serial run resumed
/// from its checkpoint matches a resumed service run.
#[test]
fn a_serial_run_trains_exactly_what_a_synchronous_service_run_trains() {
    let dir = Scratch::new("serial-service");
    let run = |name: &str, serial: bool, steps: u64| {
        six_slot_session(&dir, &dir.path().join(name), serial, steps, "1")
    };
    let serial = six_slot_session(&dir, &dir.path().join("serial"), true, 768, "2");
    let service = run("service", false, 768);
    assert_eq!(serial.bundle.version, 4, "four updates");
    assert_ne!(
        serial.bundle.policy.params(),
        initial_weights(7),
        "the weights were trained"
    );
    assert!(
        serial == service,
        "serial and service runs trained differently"
    );

    run("serial-resumed", true, 384);
    let serial_resumed = run("serial-resumed", true, 768);
    run("service-resumed", false, 384);
    let service_resumed = run("service-resumed", false, 768);
    assert_eq!(serial_resumed.bundle.version, 4);
    assert!(
        serial_resumed == service_resumed,
        "resumed serial and service runs trained differently"
    );
    // The resumed session drew fresh episodes, so it is not the uninterrupted run.
    assert_ne!(
        serial_resumed.bundle.policy.params(),
        serial.bundle.policy.params()
    );
}

/// Runs `config` for 768 steps in `train-serial` (run directory `serial`) and in `stride
/// train` with one actor process (`service`), asserts that both trained the same bits, and
/// returns the serial run's state.
fn serial_run_matching_the_service(
    config: &str,
    dir: &Scratch,
) -> stride_learner::training_state::AssemblerState {
    let run = |name: &str, serial: bool| {
        six_slot_session_with(config, dir, &dir.path().join(name), serial, 768, "1", &[])
    };
    let serial = run("serial", true);
    let service = run("service", false);
    assert!(
        serial == service,
        "serial and service runs trained differently"
    );
    serial
}

/// An obstacle curriculum and physics randomisation each change the Hardcore episodes a run
/// trains on, and the serial trainer and `stride train`'s actors apply the same variation at
/// the same versions: with both, the two train the same bits.
#[test]
fn training_variations_are_applied_alike_by_the_serial_trainer_and_the_actors() {
    let dir = Scratch::new("curriculum");
    let hardcore = six_slot_config().replace(
        "env_id = \"BipedalWalker-v3\"",
        "env_id = \"BipedalWalkerHardcore-v3\"",
    );
    let curriculum = "[train_env.obstacle_curriculum]\nstart_share = 0.0\nfull_at = 1.0\n";
    let randomize = "[train_env.randomize]\nmass = 0.2\nfriction = 0.2\ntorque = 0.2\n";
    let with = |sections: &[&str]| format!("{hardcore}\n{}", sections.concat());
    let serial = serial_run_matching_the_service(&with(&[curriculum, randomize]), &dir);
    assert_eq!(serial.bundle.version, 4, "four updates");
    let serially = |sections: &[&str], name: &str| {
        six_slot_session_with(
            &with(sections),
            &dir,
            &dir.path().join(name),
            true,
            768,
            "1",
            &[],
        )
    };
    let plain = serially(&[], "plain").bundle.obs_norm;
    for (sections, what) in [([curriculum], "curriculum"), ([randomize], "randomisation")] {
        assert_ne!(
            serially(&sections, what).bundle.obs_norm,
            plain,
            "the {what} left Hardcore's episodes as they are"
        );
    }
}

/// A stacked, repeating policy trains through `stride train`'s actor processes exactly as
/// through the serial trainer (the actors stack observations, repeat actions and count frames
/// as it does), and `--init-from` refuses to start an unstacked run from it.
#[test]
fn a_stacked_policy_trains_alike_with_actors_and_serially_and_starts_only_stacked_runs() {
    let dir = Scratch::new("stack-service");
    let stacked = six_slot_config().replace(
        "log_std_init = 0.0",
        "log_std_init = 0.0\nobs_stack = 3\naction_repeat = 2",
    );
    assert!(stacked.contains("obs_stack = 3"));
    let serial = serial_run_matching_the_service(&stacked, &dir);
    let spec = serial.bundle.policy.spec();
    assert_eq!(
        (spec.obs_stack, spec.action_repeat, spec.obs_dim),
        (3, 2, 72)
    );
    assert!(serial.env_steps >= 768, "{} frames", serial.env_steps);

    let plain = dir.write("plain.toml", &six_slot_config());
    let from = dir.path().join("service/checkpoints/last.ckpt");
    let output = std::process::Command::new(STRIDE)
        .args(["train-serial", "--config", &plain, "--eval-episodes", "0"])
        .args([
            "--run-dir",
            dir.path().join("plain").to_str().expect("utf-8"),
        ])
        .arg("--init-from")
        .arg(&from)
        .output()
        .expect("runs");
    let stderr = String::from_utf8_lossy(&output.stderr);
    assert!(
        !output.status.success() && stderr.contains("obs_stack: 3"),
        "an unstacked run started from a stacked policy: {stderr}"
    );
}

/// `--init-from` starts a fresh run from a trained policy: `stride train-serial` and
/// synchronous `stride train` started from the same checkpoint train the same bits (so both
/// take the same state over); the new run's observation statistics continue the trained ones
/// (their count is the trained run's plus the new run's steps), its version and steps start
/// at 0 of its own budget, its weights differ from a run started at random, and
/// `--keep-optimizer` carries the Adam moments over (its Adam has taken the trained run's
/// steps plus its own), and each run's checkpoints and `train-summary.json` record what it
/// started from, also after a resume.
#[test]
fn a_run_started_from_a_trained_policy_continues_its_statistics() {
    let dir = Scratch::new("init-from");
    let trained = six_slot_session(&dir, &dir.path().join("trained"), true, 768, "1");
    let from = RunDir::new(dir.path().join("trained")).last_path();
    let from = from.to_str().expect("utf-8");
    let init = ["--init-from", from];
    let serial = six_slot_session_with(
        &six_slot_config(),
        &dir,
        &dir.path().join("s"),
        true,
        384,
        "1",
        &init,
    );
    let service = six_slot_session_with(
        &six_slot_config(),
        &dir,
        &dir.path().join("t"),
        false,
        384,
        "1",
        &init,
    );
    assert!(serial == service, "serial and service runs started alike");
    let count = |s: &stride_learner::training_state::AssemblerState| {
        s.bundle.obs_norm.as_ref().expect("stats").stats().count()
    };
    assert_eq!(count(&serial), count(&trained) + 384.0, "statistics go on");
    assert_eq!((serial.bundle.version, serial.env_steps), (2, 384));
    let scratch = six_slot_session(&dir, &dir.path().join("scratch"), true, 384, "1");
    assert_ne!(
        serial.bundle.policy.params(),
        scratch.bundle.policy.params()
    );
    assert_eq!(count(&scratch), 384.0);
    let keep = ["--init-from", from, "--keep-optimizer"];
    let kept = six_slot_session_with(
        &six_slot_config(),
        &dir,
        &dir.path().join("k"),
        true,
        384,
        "1",
        &keep,
    );
    assert_eq!(
        (serial.optimizer.adam_steps, kept.optimizer.adam_steps),
        (
            scratch.optimizer.adam_steps,
            trained.optimizer.adam_steps + scratch.optimizer.adam_steps
        )
    );
    // Each run's checkpoints and train-summary.json say what it started from, and a resumed
    // session (--init-from is then not used) keeps the run's record.
    six_slot_session_with(
        &six_slot_config(),
        &dir,
        &dir.path().join("t"),
        false,
        768,
        "1",
        &[],
    );
    let started_from = |run: &str| {
        let run = RunDir::new(dir.path().join(run));
        let checkpoint = Checkpoint::read(&run.last_path()).expect("a checkpoint");
        let summary = TrainSummary::read(&run.train_summary_path())
            .expect("reads")
            .expect("written");
        assert_eq!(summary.started_from, checkpoint.progress.started_from);
        (summary.sessions.len(), summary.started_from)
    };
    let given = |keep_optimizer| {
        Some(StartedFrom {
            path: from.to_string(),
            keep_optimizer,
        })
    };
    assert_eq!(started_from("s"), (1, given(false)));
    assert_eq!(started_from("t"), (2, given(false)));
    assert_eq!(started_from("k"), (1, given(true)));
    assert_eq!(started_from("scratch"), (1, None));
    // Another network shape is refused, naming both.
    let wide = dir.write(
        "wide.toml",
        &six_slot_config().replace("hidden_sizes = [16, 16]", "hidden_sizes = [32]"),
    );
    let out = dir.path().join("wide");
    let output = std::process::Command::new(STRIDE)
        .args(["train-serial", "--config", &wide, "--eval-episodes", "0"])
        .args([
            "--init-from",
            from,
            "--run-dir",
            out.to_str().expect("utf-8"),
        ])
        .output()
        .expect("runs");
    let stderr = String::from_utf8_lossy(&output.stderr);
    assert!(
        !output.status.success() && stderr.contains("the config asks for"),
        "{stderr}"
    );
    assert!(!out.exists(), "refused before the run directory was made");
}

/// `stride train` for `steps` env steps on the tiny config in `run`, resuming it if asked.
fn train_tiny(dir: &Scratch, run: &std::path::Path, steps: u64, resume: bool) -> String {
    let config = dir.write("resume.toml", stride_e2e::TINY_CONFIG);
    let (steps, path) = (steps.to_string(), run.to_str().expect("utf-8"));
    let mut args = vec!["train", "--actors", "1", "--eval-episodes", "0"];
    args.extend(["--total-steps", &steps]);
    if resume {
        args.extend(["--resume", path]);
    } else {
        args.extend(["--config", &config, "--run-dir", path]);
    }
    let output = run_stride(STRIDE, &args);
    String::from_utf8_lossy(&output.stderr).into_owned()
}

#[test]
fn a_resumed_run_continues_its_versions_and_normalisation() {
    let dir = Scratch::new("resume");
    let run = dir.path().join("run");
    // 4 envs x 64 steps per update: 512 steps are versions 1 and 2.
    let first = train_tiny(&dir, &run, 512, false);
    assert!(first.contains("steps 512/512"), "{first}");
    let before = Checkpoint::read(&RunDir::new(&run).last_path()).expect("checkpoint");
    assert_eq!(before.version(), 2);

    let second = train_tiny(&dir, &run, 1024, true);
    assert!(second.contains("steps 1024/1024"), "{second}");
    let after = Checkpoint::read(&RunDir::new(&run).last_path()).expect("checkpoint");
    assert_eq!(after.version(), 4, "versions continue: 3 and 4 after 2");
    assert_eq!(after.progress.generation, 1);
    let count = |c: &Checkpoint| {
        c.state
            .bundle
            .obs_norm
            .as_ref()
            .expect("obs stats")
            .stats()
            .count()
    };
    assert_eq!(
        count(&after),
        count(&before) + 512.0,
        "the observation statistics went on from the checkpoint, not from zero"
    );
    let updates = std::fs::read_to_string(run.join("updates.csv")).expect("updates.csv");
    let versions: Vec<&str> = updates
        .lines()
        .skip(1)
        .map(|l| l.split(',').next().unwrap_or(""))
        .collect();
    assert_eq!(versions, ["1", "2", "3", "4"], "{updates}");
    // Episode rows are booked under the version that trained on them, none after the end.
    let episodes = std::fs::read_to_string(run.join("episodes.csv")).expect("episodes.csv");
    assert!(
        episodes.lines().count() > 1,
        "some episodes ended: {episodes}"
    );
}

#[test]
fn a_corrupt_last_checkpoint_resumes_from_the_previous_good_one() {
    let dir = Scratch::new("corrupt");
    let run = dir.path().join("run");
    let config = dir.write("c.toml", stride_e2e::TINY_CONFIG);
    let path = run.to_str().expect("utf-8");
    // A checkpoint every 2 updates: v000002 and v000004, and last = 5.
    let out = run_stride(
        STRIDE,
        &[
            "train",
            "--actors",
            "1",
            "--eval-episodes",
            "0",
            "--total-steps",
            "1280",
            "--checkpoint-every",
            "2",
            "--config",
            &config,
            "--run-dir",
            path,
        ],
    );
    assert!(out.status.success());
    let dirs = RunDir::new(&run);
    let last = dirs.last_path();
    let bytes = std::fs::read(&last).expect("last");
    std::fs::write(&last, &bytes[..bytes.len() - 100]).expect("truncate last");
    let second = train_tiny(&dir, &run, 1536, true);
    assert!(second.contains("skipping a bad checkpoint"), "{second}");
    assert!(
        second.contains("truncated"),
        "the reason is given: {second}"
    );
    let after = Checkpoint::read(&last).expect("a good last again");
    // Resumed at v4 (1024 steps), then two updates to 1536 steps.
    assert_eq!((after.version(), after.state.env_steps), (6, 1536));
}

/// The tags README.md documents for a run's TensorBoard file.
const DOCUMENTED_TAGS: [&str; 8] = [
    "charts/episodic_return",
    "charts/SPS",
    "losses/policy_loss",
    "losses/value_loss",
    "losses/entropy",
    "losses/approx_kl",
    "losses/clipfrac",
    "system/actors",
];

/// A real `stride train` run writes one `events.out.tfevents.*` file into its run directory
/// that an independent reader (TFRecord framing, CRCs, TensorFlow's Event and Summary
/// messages) parses: the `brain.Event:2` version record, then one event per update at that
/// update's env steps, each carrying the documented tags with finite values that match the
/// update's row in updates.csv.
#[test]
fn a_training_run_writes_the_documented_tensorboard_scalars() {
    use stride_e2e::tfrecord::{self, What};
    let dir = Scratch::new("tensorboard");
    let budget = stride_e2e::TINY_CONFIG
        .replace("total_timesteps = 1_000_000_000", "total_timesteps = 1024");
    let config = dir.write("tiny.toml", &budget);
    let run = dir.path().join("run");
    run_stride(
        STRIDE,
        &[
            "train",
            "--config",
            &config,
            "--actors",
            "1",
            "--eval-episodes",
            "0",
            "--run-dir",
            run.to_str().expect("utf-8"),
        ],
    );
    let files: Vec<_> = std::fs::read_dir(&run)
        .expect("run directory")
        .filter_map(Result::ok)
        .map(|e| e.path())
        .filter(|p| {
            p.file_name()
                .and_then(|n| n.to_str())
                .is_some_and(|n| n.starts_with("events.out.tfevents."))
        })
        .collect();
    assert_eq!(files.len(), 1, "one event file per session: {files:?}");
    let events = tfrecord::parse(&std::fs::read(&files[0]).expect("read")).expect("parses");
    assert_eq!(
        events.first().and_then(|e| e.what.clone()),
        Some(What::FileVersion("brain.Event:2".into())),
        "{events:?}"
    );
    let scalars: Vec<_> = events[1..]
        .iter()
        .filter(|e| !e.scalars().is_empty())
        .collect();
    // 4 envs x 64 steps per update: 1024 steps are updates 1 to 4.
    assert_eq!(
        scalars.iter().map(|e| e.step).collect::<Vec<_>>(),
        [256, 512, 768, 1024],
        "one event per update at its env steps"
    );
    let updates = std::fs::read_to_string(run.join("updates.csv")).expect("updates.csv");
    let header: Vec<&str> = updates.lines().next().expect("header").split(',').collect();
    let rows: Vec<Vec<&str>> = updates
        .lines()
        .skip(1)
        .map(|l| l.split(',').collect())
        .collect();
    assert_eq!(rows.len(), scalars.len(), "{updates}");
    for (event, row) in scalars.iter().zip(&rows) {
        let values = event.scalars();
        let value = |tag: &str| values.iter().find(|(t, _)| t == tag).map(|&(_, v)| v);
        let csv = |name: &str| -> f32 {
            let i = header.iter().position(|h| *h == name).expect(name);
            row[i].parse().expect("a number")
        };
        // The return of the recent episodes is there once an episode has ended.
        let returns = !row[header
            .iter()
            .position(|h| *h == "mean_return")
            .expect("column")]
        .is_empty();
        for tag in DOCUMENTED_TAGS {
            if tag == "charts/episodic_return" && !returns {
                assert_eq!(value(tag), None, "step {}: no episode yet", event.step);
                continue;
            }
            let v =
                value(tag).unwrap_or_else(|| panic!("step {}: no {tag}: {values:?}", event.step));
            assert!(v.is_finite(), "step {}: {tag} = {v}", event.step);
        }
        if returns {
            // updates.csv keeps three decimals.
            let v = value("charts/episodic_return").expect("checked above");
            assert!((v - csv("mean_return")).abs() < 1e-3, "step {}", event.step);
        }
        for (tag, column) in [
            ("losses/policy_loss", "policy_loss"),
            ("losses/value_loss", "value_loss"),
            ("losses/entropy", "entropy"),
            ("losses/approx_kl", "approx_kl"),
            ("losses/clipfrac", "clipfrac"),
            ("system/policy_version", "version"),
        ] {
            assert_eq!(value(tag), Some(csv(column)), "step {}: {tag}", event.step);
        }
        assert_eq!(value("system/actors"), Some(1.0), "step {}", event.step);
        assert!(value("charts/SPS").is_some_and(|v| v > 0.0), "{values:?}");
    }
    assert!(
        scalars.last().is_some_and(|e| {
            e.scalars()
                .iter()
                .any(|(t, _)| t == "charts/episodic_return")
        }),
        "episodes ended during the run, so the last update reports their return: {updates}"
    );
}

/// A test CA and a learner certificate it signed for `localhost` and 127.0.0.1, as PEM:
/// (CA certificate, learner certificate, learner key).
fn test_certificates() -> (String, String, String) {
    use rcgen::{
        BasicConstraints, CertificateParams, CertifiedIssuer, DnType, ExtendedKeyUsagePurpose,
        IsCa, KeyPair, KeyUsagePurpose,
    };
    let mut ca = CertificateParams::new(Vec::<String>::new()).expect("CA params");
    ca.is_ca = IsCa::Ca(BasicConstraints::Unconstrained);
    ca.key_usages = vec![KeyUsagePurpose::KeyCertSign, KeyUsagePurpose::CrlSign];
    ca.distinguished_name
        .push(DnType::CommonName, "stride e2e test CA");
    let ca = CertifiedIssuer::self_signed(ca, KeyPair::generate().expect("CA key")).expect("CA");
    let mut leaf = CertificateParams::new(vec!["localhost".to_owned(), "127.0.0.1".to_owned()])
        .expect("learner params");
    leaf.distinguished_name
        .push(DnType::CommonName, "stride learner");
    leaf.extended_key_usages = vec![ExtendedKeyUsagePurpose::ServerAuth];
    let key = KeyPair::generate().expect("learner key");
    let cert = leaf.signed_by(&key, &ca).expect("learner certificate");
    (ca.pem(), cert.pem(), key.serialize_pem())
}

/// `stride status --json` with `extra` flags (e.g. `--ca-cert`), or its stderr on failure.
fn status_with(url: &str, token: &str, extra: &[&str]) -> Result<serde_json::Value, String> {
    let out = std::process::Command::new(STRIDE)
        .args(["status", "--learner", url, "--json"])
        .args(extra)
        .env("STRIDE_TOKEN", token)
        .output()
        .expect("running stride status");
    if out.status.success() {
        serde_json::from_slice(&out.stdout).map_err(|e| e.to_string())
    } else {
        Err(String::from_utf8_lossy(&out.stderr).into_owned())
    }
}

/// TLS from the command line alone: a learner started with `--tls-cert` and `--tls-key`,
/// actors given `--ca-cert` and an https:// URL by IP address or by name (the certificate is
/// checked against the URL's host), and `stride status --ca-cert`, all separate processes on
/// loopback; two actors train the learner over TLS. Plain text, and a CA that did not sign
/// the learner's certificate, are refused.
#[test]
fn learner_actors_and_status_train_over_tls_from_the_command_line() {
    let dir = Scratch::new("tls");
    let (ca, cert, key) = test_certificates();
    let (other_ca, _, _) = test_certificates();
    let (ca, cert, key, other_ca) = (
        dir.write("ca.pem", &ca),
        dir.write("learner.pem", &cert),
        dir.write("learner.key", &key),
        dir.write("other-ca.pem", &other_ca),
    );
    let config = dir.write("tiny.toml", stride_e2e::TINY_CONFIG);
    let token = "tls-secret";
    let env = [("STRIDE_TOKEN", token), ("RUST_LOG", "warn")];
    let mut learner = tiny_learner(&config, &["--tls-cert", &cert, "--tls-key", &key], &env);
    let addr = learner.learner_address();
    let port = addr.rsplit(':').next().expect("a port").to_owned();
    let by_ip = format!("https://127.0.0.1:{port}");
    let by_name = format!("https://localhost:{port}");
    let actor = |url: &str, name: &str| tiny_actor(url, name, &["--ca-cert", &ca], &env);
    let _a = actor(&by_ip, "by-ip");
    let _b = actor(&by_name, "by-name");
    let s = cluster::wait_for(
        60,
        "two actors training over TLS",
        || status_with(&by_ip, token, &["--ca-cert", &ca]).ok(),
        |s| cluster::field(s, "updates") >= 3 && connected_actors(s).len() == 2,
    );
    assert!(cluster::field(&s, "env_steps") >= 3 * 256, "{s}");
    // The name in the certificate serves `stride status` too.
    status_with(&by_name, token, &["--ca-cert", &ca]).expect("status by name over TLS");

    let plain = status_with(&format!("http://127.0.0.1:{port}"), token, &[]);
    assert!(plain.is_err(), "plain text answered: {plain:?}");
    let stranger = status_with(&by_ip, token, &["--ca-cert", &other_ca]);
    assert!(
        stranger.is_err(),
        "another CA's client trusted the learner: {stranger:?}"
    );

    learner.terminate("learner", std::time::Duration::from_secs(15));
}

/// The value column of the table's `key` line (keys are padded to 22 characters).
fn table_value<'a>(table: &'a str, key: &str) -> &'a str {
    table
        .lines()
        .find(|l| l.len() > 22 && l[..22].trim_end() == key)
        .map(|l| l[22..].trim())
        .unwrap_or_else(|| panic!("no {key:?} line in:\n{table}"))
}

/// `stride status` against a real learner with one actor prints the documented table: the
/// run's figures (env, steps of the budget, version, updates, steps/s, episodes, the last
/// update's losses, rejections, the lag histogram), then a header row and one row per actor
/// with its id, name, peer, envs, steps, rate, last seen, lag, share of the last batch, idle
/// time, accepted and dropped fragments and whether it is connected, agreeing with `--json`. `--watch --count 3` prints three
/// frames with growing steps and exits 0; `--watch` alone prints frames until SIGTERM, and
/// then exits 0 at once.
#[test]
fn status_prints_the_table_and_watch_prints_frames_until_stopped() {
    use std::io::BufRead;
    let dir = Scratch::new("status-table");
    let config = dir.write("tiny.toml", stride_e2e::TINY_CONFIG);
    let token = "table-secret";
    let env = [("STRIDE_TOKEN", token), ("RUST_LOG", "warn")];
    let mut learner = tiny_learner(&config, &[], &env);
    let url = learner.learner_url();
    let _actor = tiny_actor(&url, "tabled", &[], &env);
    let before = wait_until(&url, token, 60, "two updates", |s| {
        cluster::field(s, "updates") >= 2 && connected_actors(s).len() == 1
    });
    let stride = |args: &[&str]| cluster::status_text(STRIDE, &url, token, args);

    let table = stride(&[]);
    let after = status(&url, token);
    assert_eq!(table_value(&table, "env"), "BipedalWalker-v3", "{table}");
    let steps: Vec<&str> = table_value(&table, "env steps").split(" / ").collect();
    let steps_now: u64 = steps[0].parse().expect("steps");
    assert_eq!(steps[1], "1000000000", "{table}");
    let (lo, hi) = (
        cluster::field(&before, "env_steps"),
        cluster::field(&after, "env_steps"),
    );
    assert!(
        lo <= steps_now && steps_now <= hi,
        "{lo} <= {steps_now} <= {hi}: {table}"
    );
    let version: u64 = table_value(&table, "policy version")
        .parse()
        .expect("version");
    let updates: u64 = table_value(&table, "updates").parse().expect("updates");
    assert!(version >= 2 && updates >= 2, "{table}");
    table_value(&table, "steps/s")
        .parse::<f64>()
        .expect("steps/s");
    assert!(table_value(&table, "uptime").ends_with(" s"), "{table}");
    assert!(
        table_value(&table, "episodes (last 100)").contains("return mean"),
        "{table}"
    );
    assert!(
        table_value(&table, "last update").starts_with("policy "),
        "{table}"
    );
    assert!(
        table_value(&table, "rejected").starts_with("shape 0 "),
        "{table}"
    );
    assert!(
        table_value(&table, "policy lag").contains("dropped"),
        "{table}"
    );

    let lines: Vec<&str> = table.lines().collect();
    let header_at = lines
        .iter()
        .position(|l| l.split_whitespace().next() == Some("id"))
        .unwrap_or_else(|| panic!("no actor header:\n{table}"));
    assert_eq!(
        lines[header_at].split_whitespace().collect::<Vec<_>>(),
        [
            "id",
            "name",
            "peer",
            "envs",
            "steps",
            "steps/s",
            "seen",
            "lag",
            "share",
            "idle",
            "accepted",
            "dropped",
            "diverged",
            "connected"
        ],
        "{table}"
    );
    let rows: Vec<Vec<&str>> = lines[header_at + 1..]
        .iter()
        .filter(|l| !l.trim().is_empty())
        .map(|l| l.split_whitespace().collect())
        .collect();
    assert_eq!(rows.len(), 1, "one actor row:\n{table}");
    let row = &rows[0];
    let json = &after["actors"][0];
    assert_eq!(row.len(), 14, "{table}");
    assert_eq!(row[0], json["actor_id"].to_string(), "{table}");
    assert_eq!(row[1], "tabled");
    assert!(row[2].starts_with("127.0.0.1:"), "the peer: {table}");
    assert_eq!(row[3], "2");
    let actor_steps: u64 = row[4].parse().expect("steps");
    assert_eq!(
        actor_steps % 64,
        0,
        "whole fragments of 2 envs x 32 steps: {table}"
    );
    assert!(actor_steps <= cluster::field(json, "env_steps"), "{table}");
    assert!(row[6].ends_with('s'), "seconds since seen: {table}");
    assert_eq!(
        row[8], "100.0%",
        "the one actor's share of each batch: {table}"
    );
    assert_eq!(json["batch_share"].as_f64(), Some(1.0), "{json}");
    assert!(row[9].ends_with('s'), "idle seconds: {table}");
    assert_eq!(row[12], "0", "no KL bound, nothing diverged: {table}");
    assert_eq!(row[13], "yes", "{table}");

    // Three frames, then a clean exit.
    let frames = stride(&["--watch", "--interval", "100", "--count", "3"]);
    let steps: Vec<u64> = frames
        .lines()
        .filter(|l| l.starts_with("env steps "))
        .map(|l| {
            table_value(l, "env steps")
                .split(' ')
                .next()
                .expect("n")
                .parse()
                .expect("n")
        })
        .collect();
    assert_eq!(steps.len(), 3, "three frames:\n{frames}");
    assert!(steps.windows(2).all(|w| w[0] <= w[1]), "{steps:?}");
    assert_eq!(frames.matches("connected\n").count(), 3, "{frames}");

    // Until stopped: SIGTERM after two frames ends it promptly with status 0.
    let mut watch = Process::start(
        STRIDE,
        &["status", "--learner", &url, "--watch", "--interval", "100"],
        &env,
    );
    let out = watch.child.stdout.take().expect("piped");
    let (tx, rx) = std::sync::mpsc::channel();
    std::thread::spawn(move || {
        for line in std::io::BufReader::new(out).lines().map_while(Result::ok) {
            if line.starts_with("env steps ") && tx.send(line).is_err() {
                break;
            }
        }
    });
    for frame in 0..2 {
        rx.recv_timeout(std::time::Duration::from_secs(10))
            .unwrap_or_else(|e| panic!("frame {frame} of --watch: {e}"));
    }
    watch.terminate("--watch", std::time::Duration::from_secs(5));
    learner.terminate("learner", std::time::Duration::from_secs(15));
}

/// `stride train` whose actors all fail (here each asks for more env copies than a learner
/// accepts, so the learner refuses its registration and the actor exits with an error)
/// stops with a non-zero status and says so, instead of waiting forever for steps.
#[test]
fn stride_train_fails_when_every_actor_exits() {
    let dir = Scratch::new("actors-fail");
    let config = dir.write("tiny.toml", stride_e2e::TINY_CONFIG);
    let run = dir.path().join("run");
    let log = |name: &str| std::fs::File::create(dir.path().join(name)).expect("log file");
    let started = std::time::Instant::now();
    let mut child = std::process::Command::new(STRIDE)
        .args([
            "train",
            "--config",
            &config,
            "--actors",
            "2",
            "--envs-per-actor",
            "5000",
            "--eval-episodes",
            "0",
            "--run-dir",
            run.to_str().expect("utf-8"),
        ])
        .stdout(log("stdout"))
        .stderr(log("stderr"))
        .spawn()
        .expect("starting stride train");
    let deadline = std::time::Duration::from_secs(60);
    let status = loop {
        if let Some(status) = child.try_wait().expect("waiting") {
            break status;
        }
        if started.elapsed() > deadline {
            let _ = child.kill();
            let _ = child.wait();
            panic!("stride train still running after {deadline:?} with every actor gone");
        }
        std::thread::sleep(std::time::Duration::from_millis(100));
    };
    let stderr = std::fs::read_to_string(dir.path().join("stderr")).expect("stderr");
    assert!(!status.success(), "exit status {status}: {stderr}");
    assert!(
        stderr.contains("every actor process exited") && stderr.contains("see their errors above"),
        "{stderr}"
    );
    assert!(
        stderr.contains("num_envs"),
        "the actors' own errors are shown: {stderr}"
    );
}

/// `stride train-serial` keeps its closing evaluation (`eval-final.json`, and `eval-best.json`
/// where the best checkpoint is another version) and its session (`train-summary.json`) in
/// the run directory; `stride results keep` copies the run compactly, and `stride results
/// table` and `stride plot` read the copy.
#[test]
fn a_run_is_kept_compactly_and_tabulated_and_plotted_from_the_copy() {
    let dir = Scratch::new("results");
    let config = dir.write("tiny.toml", stride_e2e::TINY_CONFIG);
    let run = dir.path().join("serial-s7");
    let path = run.to_str().expect("utf-8");
    let stdout =
        |args: &[&str]| String::from_utf8_lossy(&run_stride(STRIDE, args).stdout).into_owned();
    // 4 envs x 64 steps per update: 1024 steps are 4 updates.
    let trained = stdout(&[
        "train-serial",
        "--config",
        &config,
        "--total-steps",
        "1024",
        "--eval-episodes",
        "2",
        "--run-dir",
        path,
    ]);
    assert!(trained.contains("eval final (version 4)"), "{trained}");
    let summary: serde_json::Value = serde_json::from_str(
        &std::fs::read_to_string(run.join("train-summary.json")).expect("summary"),
    )
    .expect("json");
    let session = &summary["sessions"][0];
    assert_eq!(
        (
            &session["command"],
            &session["env_steps"],
            &session["actors"]
        ),
        (
            &serde_json::json!("train-serial"),
            &serde_json::json!(1024),
            &serde_json::Value::Null
        ),
        "{summary}"
    );
    let best = trained.lines().find(|l| l.starts_with("eval best"));
    assert_eq!(
        run.join("eval-best.json").exists(),
        best.is_some(),
        "eval-best.json exactly when a best line is printed: {trained}"
    );

    let kept = dir.path().join("kept").join("serial-s7");
    let kept_path = kept.to_str().expect("utf-8");
    let keep = stdout(&["results", "keep", path, "--out", kept_path, "--every", "3"]);
    assert!(
        keep.contains("kept 2 of 4 updates.csv rows (every 3)"),
        "{keep}"
    );
    for file in [
        "config.toml",
        "updates.csv",
        "episodes-summary.csv",
        "eval-final.json",
        "train-summary.json",
        "kept.json",
    ] {
        assert!(kept.join(file).is_file(), "{file} kept: {keep}");
    }
    assert!(!kept.join("episodes.csv").exists());
    let table = stdout(&["results", "table", &format!("tiny={kept_path},{path}")]);
    let rows: Vec<&str> = table.lines().collect();
    assert_eq!(rows.len(), 2 + 2 + 1, "{table}");
    assert!(rows[2].starts_with("| tiny | serial-s7 | 7 | "), "{table}");
    assert!(
        rows[2].contains("(v4; ") && rows[2].contains(" | 1,024 | "),
        "{table}"
    );
    assert_eq!(
        rows[2], rows[3],
        "the kept copy tabulates as the run: {table}"
    );
    assert!(rows[4].starts_with("| tiny | mean of 2 | | "), "{table}");
    let plots = dir.path().join("plots");
    let plotted = stdout(&["plot", kept_path, "--out", plots.to_str().expect("utf-8")]);
    assert!(plotted.contains("return.png"), "{plotted}");
    assert!(plots.join("return.png").is_file());
}

/// The figures of `stride train`'s time-split line: this session's env steps, wall seconds,
/// steps per second and learner update seconds, and the run-totals line's env steps, if any.
#[derive(Debug)]
struct TimeSplit {
    steps: u64,
    seconds: f64,
    rate: f64,
    updates_seconds: f64,
    run_total_steps: Option<u64>,
}

fn time_split(stdout: &str) -> TimeSplit {
    let line = stdout
        .lines()
        .find_map(|l| l.strip_prefix("time split: "))
        .unwrap_or_else(|| panic!("no time split: {stdout}"));
    let word_after = |text: &str, marker: &str| -> String {
        let at = text
            .find(marker)
            .unwrap_or_else(|| panic!("{marker:?} in {text}"));
        let rest = &text[at + marker.len()..];
        rest.split_whitespace().next().unwrap_or("").to_owned()
    };
    let number = |text: &str, marker: &str| -> f64 {
        word_after(text, marker)
            .parse()
            .unwrap_or_else(|e| panic!("{marker:?} in {text}: {e}"))
    };
    let steps: u64 = line
        .split(' ')
        .next()
        .and_then(|n| n.parse().ok())
        .unwrap_or_else(|| panic!("steps in {line}"));
    assert!(line.contains(" env steps trained in "), "{line}");
    TimeSplit {
        steps,
        seconds: number(line, " trained in "),
        rate: number(line, " s = "),
        updates_seconds: number(line, "learner updates "),
        run_total_steps: stdout
            .lines()
            .find_map(|l| l.strip_prefix("run totals: "))
            .map(|l| {
                l.split(' ')
                    .next()
                    .and_then(|n| n.parse().ok())
                    .expect("total steps")
            }),
    }
}

/// After `stride train --resume`, the time-split line reports this session alone: the env
/// steps trained since the resume, per second of this session's wall time, and the update
/// seconds of this session (which fit in its wall time); the run's totals come on their own
/// line. A fresh run prints no totals line.
#[test]
fn the_time_split_after_a_resume_counts_this_session() {
    let dir = Scratch::new("time-split");
    let config = dir.write("split.toml", stride_e2e::TINY_CONFIG);
    let run = dir.path().join("run");
    let path = run.to_str().expect("utf-8");
    let train = |steps: &str, how: &[&str]| {
        let mut args = vec!["train", "--actors", "1", "--eval-episodes", "0"];
        args.extend(["--total-steps", steps]);
        args.extend_from_slice(how);
        let out = run_stride(STRIDE, &args);
        String::from_utf8_lossy(&out.stdout).into_owned()
    };
    // 4 envs x 64 steps per update: 512 steps, then 1024 more.
    let first = time_split(&train("512", &["--config", &config, "--run-dir", path]));
    assert_eq!(
        (first.steps, first.run_total_steps),
        (512, None),
        "{first:?}"
    );
    let second = time_split(&train("1536", &["--resume", path]));
    assert_eq!(second.steps, 1024, "this session's steps: {second:?}");
    assert_eq!(second.run_total_steps, Some(1536), "{second:?}");
    // The line rounds the seconds to 0.1 and the rate to 1.
    let (fast, slow) = (second.seconds - 0.05, second.seconds + 0.05);
    let steps = second.steps as f64;
    assert!(
        steps / slow - 1.0 <= second.rate && second.rate <= steps / fast.max(1e-3) + 1.0,
        "steps/s is this session's steps over its wall time: {second:?}"
    );
    assert!(
        second.updates_seconds <= second.seconds + 0.1,
        "this session's update seconds fit in its wall time: {second:?}"
    );
}

/// `[policy] obs_stack = 2, action_repeat = 2`: `stride train-serial` counts env frames (each
/// update's rollout of 4 x 64 decisions takes more than 256 and at most 512 frames) and stops
/// at the first update that reaches its frame budget; the checkpoint keeps the stack and
/// repeat, and `stride eval` and `stride export` run it.
#[test]
fn a_stacked_repeating_policy_trains_on_frames_and_evaluates_and_exports() {
    let dir = Scratch::new("stack");
    let text = stride_e2e::TINY_CONFIG.replace(
        "log_std_init = 0.0",
        "log_std_init = 0.0\nobs_stack = 2\naction_repeat = 2",
    );
    assert!(text.contains("action_repeat = 2"));
    let config = dir.write("stack.toml", &text);
    let run = dir.path().join("run");
    let path = run.to_str().expect("utf-8");
    run_stride(
        STRIDE,
        &[
            "train-serial",
            "--config",
            &config,
            "--total-steps",
            "1024",
            "--eval-episodes",
            "1",
            "--run-dir",
            path,
        ],
    );
    let steps = stride_e2e::updates_column(&run, 1);
    let mut before = 0;
    for (i, &s) in steps.iter().enumerate() {
        let frames = s - before;
        assert!(
            (257..=512).contains(&frames),
            "update {i}: {frames} frames, {steps:?}"
        );
        assert!(before < 1024, "an update after the budget: {steps:?}");
        before = s;
    }
    assert!(before >= 1024, "{steps:?}");
    let last = run.join("checkpoints/last.ckpt");
    let policy = load_policy(&last).expect("checkpoint");
    let spec = policy.policy.spec();
    assert_eq!(
        (spec.obs_stack, spec.action_repeat, spec.obs_dim),
        (2, 2, 48)
    );
    let last = last.to_str().expect("utf-8");
    let output = run_stride(
        STRIDE,
        &["eval", "--checkpoint", last, "--episodes", "2", "--json"],
    );
    let report: serde_json::Value = serde_json::from_slice(&output.stdout).expect("json");
    assert_eq!(report["report"]["episodes"], 2, "{report}");
    let header = export_header(last, &dir.path().join("stack.safetensors"));
    assert!(
        header.contains("\"obs_stack\":\"2\"") && header.contains("\"action_repeat\":\"2\""),
        "{header}"
    );
}

/// Exports `checkpoint` to `out` with `stride export` and returns the start of the file's
/// safetensors header (its JSON, metadata included).
fn export_header(checkpoint: &str, out: &std::path::Path) -> String {
    run_stride(
        STRIDE,
        &[
            "export",
            "--checkpoint",
            checkpoint,
            "--out",
            out.to_str().expect("utf-8"),
        ],
    );
    let bytes = std::fs::read(out).expect("exported");
    String::from_utf8_lossy(&bytes[8..bytes.len().min(4096)]).into_owned()
}
