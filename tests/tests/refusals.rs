//! Refusals: a config file or a command-line value out of range is refused by the real
//! binary with a message naming the offending field, before anything starts. Each case exits
//! non-zero within a few seconds, never binds a port ("listening" is never printed), starts
//! no process (none is left carrying the case's marker in its environment) and writes no
//! run directory.

use std::io::Read;
use std::path::Path;
use std::process::{Command, Stdio};
use std::time::{Duration, Instant};

use stride_e2e::{Scratch, TINY_CONFIG};

const STRIDE: &str = env!("CARGO_BIN_EXE_stride");
/// A refusal must come faster than this (the debug binary takes well under a second).
const QUICK: Duration = Duration::from_secs(5);
/// A case still running after this is killed and fails.
const KILL_AFTER: Duration = Duration::from_secs(20);
/// The environment variable that marks the processes of one case.
const MARK: &str = "STRIDE_REFUSAL_CASE";

/// Runs `stride args` in a fresh scratch directory (with a token in the environment unless
/// `token` is false) and checks that it is refused as described above, with stderr
/// containing every phrase of `expect`. Returns stderr.
fn refused_with(name: &str, args: &[&str], token: bool, expect: &[&str]) -> String {
    let dir = Scratch::new(&format!("refusal-{name}"));
    let marker = format!("{}-{name}", std::process::id());
    let mut command = Command::new(STRIDE);
    command
        .args(args)
        .current_dir(dir.path())
        .env(MARK, &marker)
        .env("RUST_LOG", "warn")
        .env_remove("RUST_BACKTRACE")
        .env_remove("RUST_LIB_BACKTRACE")
        .stdin(Stdio::null())
        .stdout(Stdio::piped())
        .stderr(Stdio::piped());
    if token {
        command.env("STRIDE_TOKEN", "refusal-token");
    } else {
        command.env_remove("STRIDE_TOKEN");
    }
    let started = Instant::now();
    let mut child = command.spawn().expect("starting stride");
    let drain = |mut pipe: Box<dyn Read + Send>| {
        std::thread::spawn(move || {
            let mut text = String::new();
            let _ = pipe.read_to_string(&mut text);
            text
        })
    };
    let stdout = drain(Box::new(child.stdout.take().expect("piped")));
    let stderr = drain(Box::new(child.stderr.take().expect("piped")));
    let status = loop {
        if let Some(status) = child.try_wait().expect("waiting for stride") {
            break status;
        }
        if started.elapsed() > KILL_AFTER {
            let _ = child.kill();
            let _ = child.wait();
            panic!("stride {args:?} was not refused: still running after {KILL_AFTER:?}");
        }
        std::thread::sleep(Duration::from_millis(20));
    };
    let elapsed = started.elapsed();
    let stdout = stdout.join().expect("stdout");
    let stderr = stderr.join().expect("stderr");
    let context = format!("stride {args:?}\nstdout: {stdout}\nstderr: {stderr}");
    assert!(!status.success(), "accepted: {context}");
    assert!(elapsed < QUICK, "refused only after {elapsed:?}: {context}");
    for phrase in expect {
        assert!(
            stderr.contains(phrase),
            "stderr lacks {phrase:?}: {context}"
        );
    }
    assert!(
        !stdout.contains("listening") && !stderr.contains("learner on"),
        "a learner started: {context}"
    );
    let left = processes_marked(&marker);
    assert!(
        left.is_empty(),
        "processes left running {left:?}: {context}"
    );
    assert!(
        !dir.path().join("runs").exists(),
        "a run directory was written: {context}"
    );
    stderr
}

fn refused(name: &str, args: &[&str], expect: &[&str]) -> String {
    refused_with(name, args, true, expect)
}

/// Pids of live processes whose environment carries `MARK=marker` (children inherit it).
fn processes_marked(marker: &str) -> Vec<u32> {
    let needle = format!("{MARK}={marker}\0");
    let Ok(entries) = std::fs::read_dir("/proc") else {
        return Vec::new();
    };
    entries
        .filter_map(Result::ok)
        .filter_map(|e| e.file_name().to_str()?.parse::<u32>().ok())
        .filter(|pid| {
            std::fs::read(Path::new("/proc").join(pid.to_string()).join("environ"))
                .map(|env| env.windows(needle.len()).any(|w| w == needle.as_bytes()))
                .unwrap_or(false)
        })
        .collect()
}

/// TINY_CONFIG with the line starting with `key =` replaced by `line`.
fn tiny_with(key: &str, line: &str) -> String {
    let mut replaced = false;
    let text: Vec<String> = TINY_CONFIG
        .lines()
        .map(|l| {
            if l.starts_with(&format!("{key} =")) {
                replaced = true;
                line.to_owned()
            } else {
                l.to_owned()
            }
        })
        .collect();
    assert!(replaced, "TINY_CONFIG has no {key}");
    text.join("\n")
}

/// Writes `contents` to a file outside the case's working directory and runs `stride
/// learner` and `stride train` on it; both are refused naming `expect`.
fn config_refused(name: &str, contents: &str, expect: &[&str]) {
    let files = Scratch::new(&format!("refusal-config-{name}"));
    let path = files.write("bad.toml", contents);
    refused(
        &format!("{name}-learner"),
        &["learner", "--listen", "127.0.0.1:0", "--config", &path],
        expect,
    );
    refused(
        &format!("{name}-train"),
        &["train", "--config", &path, "--eval-episodes", "0"],
        expect,
    );
}

/// A negative (or NaN) learning rate in the config is refused, naming `ppo.learning_rate`.
#[test]
fn a_negative_learning_rate_is_refused() {
    config_refused(
        "negative-lr",
        &tiny_with("learning_rate", "learning_rate = -3e-4"),
        &["ppo.learning_rate", "positive"],
    );
    config_refused(
        "nan-lr",
        &tiny_with("learning_rate", "learning_rate = nan"),
        &["ppo.learning_rate"],
    );
}

/// A minibatch larger than the rollout (num_envs × num_steps = 256 here) is refused, naming
/// `ppo.minibatch_size` and the batch size.
#[test]
fn a_minibatch_larger_than_the_batch_is_refused() {
    config_refused(
        "minibatch",
        &tiny_with("minibatch_size", "minibatch_size = 257"),
        &["ppo.minibatch_size", "257", "256"],
    );
}

/// An unknown key (a typo) is refused, naming the key and its line, at the top level and in
/// a table.
#[test]
fn an_unknown_key_is_refused() {
    config_refused(
        "unknown-key",
        &format!("learning_rat = 0.001\n{TINY_CONFIG}"),
        &["unknown field `learning_rat`", "line 1"],
    );
    config_refused(
        "unknown-ppo-key",
        &tiny_with("gamma", "gama = 0.99"),
        &["unknown field `gama`"],
    );
}

/// A zero-sized setting in the config (num_envs = 0) is refused, naming the field.
#[test]
fn zero_envs_in_the_config_are_refused() {
    config_refused(
        "zero-envs",
        &tiny_with("num_envs", "num_envs = 0"),
        &["num_envs", "at least 1"],
    );
}

/// A --config path that does not exist is refused, naming the path.
#[test]
fn a_missing_config_file_is_refused() {
    let missing = "/nonexistent/stride/config.toml";
    refused(
        "missing-config-learner",
        &["learner", "--listen", "127.0.0.1:0", "--config", missing],
        &[missing, "No such file"],
    );
    refused(
        "missing-config-train",
        &["train", "--config", missing],
        &[missing],
    );
}

/// An invalid --listen address (not an address, a port out of range) is refused by the
/// argument parser, naming --listen.
#[test]
fn an_invalid_listen_address_is_refused() {
    for (k, address) in ["nonsense", "127.0.0.1:99999", "localhost:50051"]
        .into_iter()
        .enumerate()
    {
        refused(
            &format!("listen-{k}"),
            &["learner", "--listen", address],
            &["--listen", address],
        );
    }
}

/// A --listen address that is already in use is refused, naming the address.
#[test]
fn a_listen_address_in_use_is_refused() {
    let taken = std::net::TcpListener::bind("127.0.0.1:0").expect("bind");
    let address = taken.local_addr().expect("address").to_string();
    refused(
        "listen-in-use",
        &["learner", "--listen", &address],
        &["cannot listen on", &address],
    );
}

/// `stride train --actors 0` is refused, naming --actors.
#[test]
fn zero_actors_are_refused() {
    refused(
        "zero-actors",
        &["train", "--actors", "0"],
        &["--actors", "at least 1"],
    );
}

/// `stride train --envs-per-actor 0` is refused by the argument parser, naming the flag;
/// before the fix it started a learner and actors that failed, and the job then waited
/// forever.
#[test]
fn zero_envs_per_actor_are_refused() {
    refused(
        "zero-envs-per-actor",
        &["train", "--envs-per-actor", "0"],
        &["--envs-per-actor"],
    );
}

/// `--fragment-steps 0` is refused by the argument parser, naming the flag, by `stride
/// learner` and by `stride train` (whose synchronous rounds used to ignore the value and
/// train anyway).
#[test]
fn zero_fragment_steps_are_refused() {
    refused(
        "fragment-steps-learner",
        &[
            "learner",
            "--listen",
            "127.0.0.1:0",
            "--fragment-steps",
            "0",
        ],
        &["--fragment-steps"],
    );
    refused(
        "fragment-steps-train",
        &["train", "--fragment-steps", "0"],
        &["--fragment-steps"],
    );
}

/// `stride train --fragment-steps N` in synchronous mode (no --asynchronous) with N other
/// than the config's num_steps (1024 in the embedded preset) is refused, naming the flag,
/// --asynchronous and num_steps: its rounds step whole num_steps rollouts, so the value
/// would be ignored.
#[test]
fn fragment_steps_without_asynchronous_are_refused() {
    refused(
        "fragment-steps-synchronous",
        &["train", "--fragment-steps", "32", "--eval-episodes", "0"],
        &["--fragment-steps 32", "--asynchronous", "num_steps (1024)"],
    );
    refused(
        "fragment-steps-reproducible",
        &["train", "--reproducible", "--fragment-steps", "256"],
        &["--fragment-steps 256", "--asynchronous"],
    );
}

/// `--checkpoint-every 0` is refused by the argument parser, naming the flag.
#[test]
fn zero_checkpoint_interval_is_refused() {
    refused(
        "checkpoint-every-learner",
        &[
            "learner",
            "--listen",
            "127.0.0.1:0",
            "--checkpoint-every",
            "0",
        ],
        &["--checkpoint-every"],
    );
    refused(
        "checkpoint-every-train",
        &["train", "--checkpoint-every", "0"],
        &["--checkpoint-every"],
    );
}

/// `--total-steps 0` is refused, naming total_timesteps.
#[test]
fn a_zero_step_budget_is_refused() {
    refused(
        "total-steps",
        &["learner", "--listen", "127.0.0.1:0", "--total-steps", "0"],
        &["total_timesteps"],
    );
}

/// `stride actor --envs 0` is refused before it tries to reach the learner (the address
/// here has nothing listening), naming num_envs.
#[test]
fn an_actor_with_zero_envs_is_refused() {
    refused(
        "actor-envs",
        &["actor", "--learner", "http://127.0.0.1:9", "--envs", "0"],
        &["num_envs", "at least 1"],
    );
}

/// A learner or actor without a token is refused, saying how to give one.
#[test]
fn a_missing_token_is_refused() {
    refused_with(
        "no-token-learner",
        &["learner", "--listen", "127.0.0.1:0"],
        false,
        &["shared token is required", "STRIDE_TOKEN"],
    );
    refused_with(
        "no-token-actor",
        &["actor", "--learner", "http://127.0.0.1:9"],
        false,
        &["shared token is required"],
    );
}

/// Preempting rounds: a share outside (0, 1] or a deadline that is not positive is refused
/// by the argument parser, naming the flag; so is mixing them with --asynchronous or
/// --reproducible; and `stride train --step-delay-ms` with neither one value nor one per
/// actor is refused, saying what it needs.
#[test]
fn bad_preempting_rounds_and_step_delays_are_refused() {
    for (k, share) in ["0", "1.5", "-0.2", "half"].into_iter().enumerate() {
        refused(
            &format!("round-share-{k}"),
            &["train", &format!("--round-share={share}")],
            &["--round-share"],
        );
    }
    refused(
        "round-deadline",
        &[
            "learner",
            "--listen",
            "127.0.0.1:0",
            "--round-deadline",
            "0",
        ],
        &["--round-deadline"],
    );
    refused(
        "round-share-asynchronous",
        &["train", "--asynchronous", "--round-share", "0.5"],
        &["--asynchronous", "--round-share"],
    );
    refused(
        "round-deadline-reproducible",
        &["learner", "--reproducible", "--round-deadline", "5"],
        &["--reproducible", "--round-deadline"],
    );
    refused(
        "step-delays",
        &["train", "--actors", "3", "--step-delay-ms", "0,2"],
        &["--step-delay-ms has 2 values for 3 actors"],
    );
}

/// `--init-from` with a path that holds no policy is refused before training, naming the
/// path, and `--keep-optimizer` without `--init-from` is refused by the argument parser.
#[test]
fn a_missing_init_policy_and_a_lone_keep_optimizer_are_refused() {
    refused(
        "init-from-missing",
        &[
            "train-serial",
            "--init-from",
            "/nonexistent/best.ckpt",
            "--eval-episodes",
            "0",
        ],
        &["/nonexistent/best.ckpt"],
    );
    refused(
        "keep-optimizer-alone",
        &["train", "--keep-optimizer"],
        &["--init-from"],
    );
}

/// `stride results` names what is wrong with the directories and files it is given: a
/// missing directory, one that is not a run, an `--out` that is the run, a missing README,
/// and a README block that does not close.
#[test]
fn results_commands_refuse_missing_and_non_run_directories_clearly() {
    refused(
        "results-keep-missing",
        &["results", "keep", "no-such-run", "--out", "kept"],
        &["no-such-run: no such directory"],
    );
    // The case's scratch directory (the working directory) is not a run.
    refused(
        "results-keep-not-a-run",
        &["results", "keep", ".", "--out", "kept"],
        &["is not a run directory: it has no config.toml"],
    );
    refused(
        "results-keep-every-0",
        &["results", "keep", ".", "--out", "kept", "--every", "0"],
        &["--every"],
    );
    refused(
        "results-table-missing",
        &["results", "table", "sync=no-such-run"],
        &["no-such-run: no such directory"],
    );
    refused(
        "results-table-no-label",
        &["results", "table", "no-such-run"],
        &["is not LABEL=DIR,DIR,..."],
    );
    refused(
        "results-readme-missing",
        &["results", "readme", "--check", "NO-README.md"],
        &["reading NO-README.md"],
    );
}

/// A README block that disagrees with its kept data, or does not close, fails the check
/// with the file and line of the block.
#[test]
fn a_readme_block_that_disagrees_with_its_data_fails_the_check() {
    let dir = Scratch::new("refusal-readme-blocks");
    let run = dir.path().join("run");
    std::fs::create_dir_all(&run).expect("dir");
    std::fs::write(run.join("config.toml"), "seed = 5\n").expect("config");
    let readme = dir.write(
        "README.md",
        "# r\n\n<!-- results table: a=run -->\n| stale |\n<!-- /results -->\n",
    );
    let check = || {
        Command::new(STRIDE)
            .args(["results", "readme", "--check", &readme])
            .output()
            .expect("runs")
    };
    let out = check();
    let stderr = String::from_utf8_lossy(&out.stderr);
    assert!(!out.status.success(), "{stderr}");
    assert!(
        stderr
            .contains("README.md:3: results table block differs from `stride results table a=run`")
            && stderr.contains("line 1 of the block is \"| stale |\""),
        "{stderr}"
    );
    // Regenerating writes the table; the check passes then.
    let out = Command::new(STRIDE)
        .args(["results", "readme", &readme])
        .output()
        .expect("runs");
    assert!(
        out.status.success(),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
    let text = std::fs::read_to_string(&readme).expect("readme");
    assert!(text.contains("| a | run | 5 | not evaluated |"), "{text}");
    assert!(check().status.success());
    std::fs::write(&readme, "<!-- results table: a=run -->\n").expect("write");
    let stderr = String::from_utf8_lossy(&check().stderr).into_owned();
    assert!(
        stderr.contains("README.md:1: the results table block is not closed"),
        "{stderr}"
    );
}
