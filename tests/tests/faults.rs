//! Fault tests: real learner and actor processes killed, partitioned, slowed down and
//! stopped, with what each test proves in its doc comment. (Hostile input and load have
//! their own files: refusals.rs, soak.rs and the learner's unit tests.)

use std::time::{Duration, Instant};

use stride_e2e::cluster::{self, TwoHosts, connected_actors, field, free_port, try_status};
use stride_e2e::{Process, Scratch};
use stride_learner::runs::{Checkpoint, RunDir};

const STRIDE: &str = env!("CARGO_BIN_EXE_stride");
const TOKEN: &str = "faults-secret";
const ENV: [(&str, &str); 2] = [("STRIDE_TOKEN", TOKEN), ("RUST_LOG", "warn")];
/// Each actor runs 2 envs × 32-step fragments: 64 transitions a fragment.
const FRAGMENT: u64 = 64;

fn wait_until(
    url: &str,
    secs: u64,
    what: &str,
    done: impl Fn(&serde_json::Value) -> bool,
) -> serde_json::Value {
    cluster::wait_until(STRIDE, url, TOKEN, secs, what, done)
}

/// A learner on `listen` with the tiny config and 32-step fragments, plus `extra` flags.
fn learner(config: &str, listen: &str, extra: &[&str]) -> (Process, String) {
    let mut args = vec!["learner", "--listen", listen, "--config", config];
    args.extend(["--fragment-steps", "32"]);
    args.extend_from_slice(extra);
    let mut p = Process::start(STRIDE, &args, &ENV);
    let url = p.learner_url();
    (p, url)
}

fn actor(url: &str, name: &str, extra: &[&str]) -> Process {
    let mut args = vec!["actor", "--learner", url, "--envs", "2", "--name", name];
    args.extend_from_slice(extra);
    Process::start(STRIDE, &args, &ENV)
}

fn alive(p: &mut Process) -> bool {
    matches!(p.child.try_wait(), Ok(None))
}

/// Every listed actor's env steps are its accepted fragments times a fragment (no partial
/// fragment was booked), and they add up to the run's env steps (none was booked twice).
fn assert_whole_fragments_booked_once(s: &serde_json::Value) {
    let mut sum = 0;
    for a in s["actors"].as_array().expect("actors") {
        let steps = field(a, "env_steps");
        assert_eq!(steps, field(a, "fragments_accepted") * FRAGMENT, "{a}");
        sum += steps;
    }
    assert_eq!(
        field(s, "env_steps"),
        sum,
        "whole fragments, each booked once: {s}"
    );
}

/// A small deterministic sequence of delays in `lo..hi` ms (xorshift from `seed`), so the
/// kill moments vary between kills but a failure can be replayed.
fn delays(seed: u64, n: usize, lo: u64, hi: u64) -> Vec<Duration> {
    let mut x = seed | 1;
    (0..n)
        .map(|_| {
            x ^= x << 13;
            x ^= x >> 7;
            x ^= x << 17;
            Duration::from_millis(lo + x % (hi - lo))
        })
        .collect()
}

/// Proves: SIGKILL of an actor at varied moments while it streams, four times over, never
/// stops training; the learner books only whole fragments (every actor's and the run's env
/// steps are multiples of a fragment, and match the accepted fragments); each restarted actor
/// rejoins under a new id within seconds; status keeps the killed actors as disconnected
/// entries, so the churn is visible.
#[test]
fn actors_killed_while_streaming_rejoin_and_training_goes_on() {
    let dir = Scratch::new("kill-actors");
    let config = dir.write("tiny.toml", stride_e2e::TINY_CONFIG);
    let (_learner, url) = learner(&config, "127.0.0.1:0", &[]);
    let _steady = actor(&url, "steady", &[]);
    let mut victim = actor(&url, "victim-0", &[]);
    let mut s = wait_until(&url, 60, "two actors training", |s| {
        connected_actors(s).len() == 2 && field(s, "updates") >= 2
    });
    for (i, delay) in delays(0x5eed, 4, 100, 1500).into_iter().enumerate() {
        std::thread::sleep(delay);
        victim.signal("KILL");
        victim
            .wait_timeout(Duration::from_secs(5))
            .expect("a killed actor exits");
        let known: Vec<u64> = s["actors"]
            .as_array()
            .map(|a| a.iter().filter_map(|a| a["actor_id"].as_u64()).collect())
            .unwrap_or_default();
        let updates = field(&s, "updates");
        victim = actor(&url, &format!("victim-{}", i + 1), &[]);
        let rejoined = Instant::now();
        s = wait_until(&url, 30, "the restarted actor to rejoin", |s| {
            connected_actors(s).iter().any(|id| !known.contains(id))
                && connected_actors(s).len() == 2
                && field(s, "updates") > updates
        });
        assert!(
            rejoined.elapsed() < Duration::from_secs(10),
            "rejoined after {:?}",
            rejoined.elapsed()
        );
    }
    let actors = s["actors"].as_array().expect("actors");
    assert!(actors.len() >= 6, "steady + 5 victims are listed: {s}");
    let disconnected = actors.iter().filter(|a| a["connected"] != true).count();
    assert!(
        disconnected >= 4,
        "the killed actors show as disconnected: {s}"
    );
    assert_whole_fragments_booked_once(&s);
}

/// Proves: a learner killed with SIGKILL at varied moments (mid-update, mid-checkpoint or
/// idle), three times, restarts from its last good checkpoint with `--run-dir`; the actors,
/// never restarted, reconnect by themselves (capped backoff) and re-register under new ids,
/// so nothing they produced for the dead learner is accepted by the new one (its fragments
/// carry ids the restarted learner does not know); training goes on; and the run's history
/// has every version exactly once (updates.csv is 1, 2, 3, ... with no gap or repeat).
#[test]
fn a_killed_learner_resumes_from_its_checkpoint_and_the_actors_follow() {
    let dir = Scratch::new("kill-learner");
    let config = dir.write("tiny.toml", stride_e2e::TINY_CONFIG);
    let run = dir.path().join("run");
    let run_arg = run.to_str().expect("utf-8").to_owned();
    let listen = format!("127.0.0.1:{}", free_port());
    let start = || learner(&config, &listen, &["--run-dir", &run_arg]);
    let (mut l, url) = start();
    let mut actors = [actor(&url, "a", &[]), actor(&url, "b", &[])];
    let mut s = wait_until(&url, 60, "two actors training", |s| {
        connected_actors(s).len() == 2 && field(s, "updates") >= 2
    });
    for delay in delays(0xdead, 3, 0, 400) {
        let before = field(&s, "policy_version");
        wait_until(&url, 60, "two more updates", |s| {
            field(s, "policy_version") >= before + 2
        });
        std::thread::sleep(delay);
        let old_ids = s["actors"]
            .as_array()
            .map(|a| a.iter().filter_map(|a| a["actor_id"].as_u64()).max())
            .unwrap_or_default()
            .unwrap_or(0);
        l.signal("KILL");
        l.wait_timeout(Duration::from_secs(5))
            .expect("a killed learner exits");
        let saved = Checkpoint::read(&RunDir::new(&run).last_path()).expect("a good checkpoint");
        (l, _) = start();
        s = cluster::wait_for(
            30,
            "the restarted learner to be reachable",
            || try_status(STRIDE, &url, TOKEN),
            |_| true,
        );
        assert!(
            field(&s, "policy_version") >= saved.version(),
            "restored at the checkpoint's version {}: {s}",
            saved.version()
        );
        assert_eq!(
            field(&s, "updates") - field(&s, "policy_version"),
            0,
            "updates are counted across restarts: {s}"
        );
        s = wait_until(&url, 30, "the actors to come back", |s| {
            let ids = connected_actors(s);
            ids.len() == 2
                && ids.iter().all(|&id| id > old_ids)
                && field(s, "policy_version") > saved.version()
        });
        for a in &mut actors {
            assert!(alive(a), "the actors ride out the learner's restarts");
        }
    }
    l.terminate("learner", Duration::from_secs(15));
    let versions = stride_e2e::updates_column(&run, 0);
    let expected: Vec<u64> = (1..=versions.len() as u64).collect();
    assert_eq!(versions, expected, "every version once, in order");
    let last = Checkpoint::read(&RunDir::new(&run).last_path()).expect("last");
    assert_eq!(last.version(), versions.len() as u64);
    assert_eq!(last.progress.generation, 3, "three resumes");
}

/// Proves: cutting the link between the actors' host and the learner's for about 10 s (two
/// network namespaces, veth down, then up) neither crashes nor hangs the actors; after the
/// link returns both are streaming again and training goes on; and every fragment is booked
/// exactly once: each actor's env steps equal its accepted fragments, and they add up to the
/// run's env steps (a fragment sent twice would be refused by its sequence number).
#[test]
fn actors_ride_out_a_network_partition() {
    let hosts = TwoHosts::create("p");
    let dir = Scratch::new("partition");
    let config = dir.write("tiny.toml", stride_e2e::TINY_CONFIG);
    let mut l = hosts.start(
        &hosts.learner_ns,
        STRIDE,
        &[
            "learner",
            "--listen",
            "10.77.0.1:50051",
            "--config",
            &config,
            "--fragment-steps",
            "32",
        ],
        &ENV,
    );
    l.wait_for_line("learner listening on ");
    let url = "http://10.77.0.1:50051";
    let status = || {
        let out = hosts.output(
            &hosts.learner_ns,
            STRIDE,
            &["status", "--learner", url, "--json"],
            &[("STRIDE_TOKEN", TOKEN)],
        );
        out.status
            .success()
            .then(|| serde_json::from_slice::<serde_json::Value>(&out.stdout).ok())
            .flatten()
    };
    let mut actors: Vec<Process> = (0..2)
        .map(|i| {
            hosts.start(
                &hosts.actor_ns,
                STRIDE,
                &[
                    "actor",
                    "--learner",
                    url,
                    "--envs",
                    "2",
                    "--name",
                    &format!("remote-{i}"),
                ],
                &ENV,
            )
        })
        .collect();
    let s = cluster::wait_for(60, "two remote actors training", status, |s| {
        connected_actors(s).len() == 2 && field(s, "updates") >= 3
    });
    hosts.set_link(false);
    let cut = Instant::now();
    while cut.elapsed() < Duration::from_secs(10) {
        std::thread::sleep(Duration::from_millis(500));
        for a in &mut actors {
            assert!(alive(a), "an actor died during the partition");
        }
    }
    let during = status().expect("the learner answers locally during the partition");
    hosts.set_link(true);
    let before = field(&during, "updates").max(field(&s, "updates"));
    let s = cluster::wait_for(60, "training across the restored link", status, |s| {
        connected_actors(s).len() == 2 && field(s, "updates") >= before + 3
    });
    for a in &mut actors {
        assert!(alive(a), "an actor died after the partition");
    }
    assert_whole_fragments_booked_once(&s);
    l.terminate("learner", Duration::from_secs(15));
}

/// Proves: an artificially slow actor (20 ms sleep after every env step, so a fragment
/// takes over half a second) does not hold the learner back: with the default policy lag of
/// 0 the fast actor's fragments drive update after update, the slow actor's fragments
/// arrive stale and are dropped, and the drops are counted for that actor and in the lag
/// histogram.
#[test]
fn a_slow_actor_does_not_stall_the_learner() {
    let dir = Scratch::new("slow");
    let config = dir.write("tiny.toml", stride_e2e::TINY_CONFIG);
    let (_l, url) = learner(&config, "127.0.0.1:0", &[]);
    let _fast = actor(&url, "fast", &[]);
    let _slow = actor(&url, "slow", &["--step-delay-ms", "20"]);
    let s = wait_until(&url, 60, "both actors connected", |s| {
        connected_actors(s).len() == 2
    });
    let started = (field(&s, "updates"), Instant::now());
    let s = wait_until(&url, 60, "slow fragments dropped", |s| {
        s["actors"].as_array().is_some_and(|a| {
            a.iter()
                .any(|a| a["name"] == "slow" && field(a, "fragments_dropped") >= 2)
        })
    });
    let rate = (field(&s, "updates") - started.0) as f64 / started.1.elapsed().as_secs_f64();
    let slow = s["actors"]
        .as_array()
        .and_then(|a| a.iter().find(|a| a["name"] == "slow"))
        .expect("slow actor listed");
    let fast = s["actors"]
        .as_array()
        .and_then(|a| a.iter().find(|a| a["name"] == "fast"))
        .expect("fast actor listed");
    assert!(
        field(fast, "fragments_accepted") > 4 * field(slow, "fragments_accepted").max(1),
        "the fast actor does the training: {s}"
    );
    // One update needs 4 fast fragments (4 envs × 64 steps = 2 fragments of 2 envs × 32,
    // twice): a learner waiting on the slow actor would manage under one update a second.
    assert!(
        rate > 1.0,
        "{rate:.2} updates/s while the slow actor lags: {s}"
    );
    assert!(
        field(&s["policy_lag"], "dropped") >= 2,
        "lag histogram counts drops: {s}"
    );
}

/// Proves: SIGTERM to an actor deregisters it (it leaves the status) and it exits 0; SIGTERM
/// to the learner stops it with exit 0 after its final checkpoint (the checkpoint holds the
/// version the status last showed), and the actor still attached neither crashes nor hangs:
/// it keeps trying to reconnect and exits 0 on its own SIGTERM.
#[test]
fn sigterm_stops_actors_and_the_learner_cleanly() {
    let dir = Scratch::new("sigterm");
    let config = dir.write("tiny.toml", stride_e2e::TINY_CONFIG);
    let run = dir.path().join("run");
    let (mut l, url) = learner(
        &config,
        "127.0.0.1:0",
        &["--run-dir", run.to_str().expect("utf-8")],
    );
    let mut leaving = actor(&url, "leaving", &[]);
    let mut staying = actor(&url, "staying", &[]);
    wait_until(&url, 60, "two actors training", |s| {
        connected_actors(s).len() == 2 && field(s, "updates") >= 3
    });
    leaving.terminate("actor", Duration::from_secs(15));
    let s = wait_until(&url, 10, "the actor to be deregistered", |s| {
        s["actors"]
            .as_array()
            .is_some_and(|a| a.iter().all(|a| a["name"] != "leaving"))
    });
    assert_eq!(s["actors"].as_array().map(Vec::len), Some(1), "{s}");

    l.terminate("learner", Duration::from_secs(15));
    let last = Checkpoint::read(&RunDir::new(&run).last_path()).expect("final checkpoint");
    let rows = std::fs::read_to_string(run.join("updates.csv")).expect("updates.csv");
    assert_eq!(last.version() as usize, rows.lines().count() - 1, "{rows}");
    std::thread::sleep(Duration::from_secs(2));
    assert!(
        alive(&mut staying),
        "the actor waits for the learner to come back"
    );
    staying.terminate("actor", Duration::from_secs(15));
}

/// The actor named `name` in a status.
fn actor_named<'a>(s: &'a serde_json::Value, name: &str) -> &'a serde_json::Value {
    s["actors"]
        .as_array()
        .and_then(|a| a.iter().rev().find(|a| a["name"] == name))
        .unwrap_or_else(|| panic!("no actor {name} in {s}"))
}

/// Proves: in preempting synchronous rounds (`--round-share 0.75`) with four actors, one of
/// them slowed to a fragment in over half a second (20 ms per step), rounds close on the
/// three fast actors' fragments: updates come well over twice as often as the slow actor
/// delivers, the slow actor's share of the batches stays below its quarter, and the fast
/// actors wait between rounds (idle time), as synchronous actors do.
#[test]
fn preempting_rounds_do_not_wait_for_a_slow_actor() {
    let dir = Scratch::new("preempt-slow");
    let config = dir.write("tiny.toml", stride_e2e::TINY_CONFIG);
    let (_l, url) = learner(
        &config,
        "127.0.0.1:0",
        &["--round-share", "0.75", "--max-policy-lag", "1"],
    );
    let _fast: Vec<Process> = (0..3)
        .map(|i| actor(&url, &format!("fast-{i}"), &[]))
        .collect();
    let _slow = actor(&url, "slow", &["--step-delay-ms", "20"]);
    let s = wait_until(&url, 60, "four actors connected", |s| {
        connected_actors(s).len() == 4 && field(s, "updates") >= 2
    });
    let (updates, slow_fragments, started) = (
        field(&s, "updates"),
        field(actor_named(&s, "slow"), "fragments_accepted")
            + field(actor_named(&s, "slow"), "fragments_dropped"),
        Instant::now(),
    );
    let s = wait_until(&url, 60, "the slow actor to deliver 3 more", |s| {
        let slow = actor_named(s, "slow");
        field(slow, "fragments_accepted") + field(slow, "fragments_dropped") >= slow_fragments + 3
    });
    let elapsed = started.elapsed().as_secs_f64();
    let rounds = field(&s, "updates") - updates;
    let slow = actor_named(&s, "slow");
    // Rounds that waited for the slow actor would number about one per fragment it sent.
    assert!(
        rounds >= 8,
        "{rounds} rounds while the slow actor sent 3 fragments in {elapsed:.1} s: {s}"
    );
    assert!(
        slow["batch_share"].as_f64().unwrap_or(1.0) < 0.25,
        "the slow actor's share: {slow}"
    );
    let fast_idle: f64 = (0..3)
        .map(|i| {
            actor_named(&s, &format!("fast-{i}"))["idle_seconds"]
                .as_f64()
                .unwrap_or(0.0)
        })
        .sum();
    assert!(fast_idle > 0.0, "fast actors wait between rounds: {s}");
}

/// Proves: a preempting round waits for a hung actor (SIGSTOP, its stream still open) no
/// longer than `--round-deadline` (1 s here): rounds go on about a second apart; once the
/// actor is SIGKILLed (its stream ends) it is no longer waited for and rounds come fast
/// again; and an actor that joins mid-run gets its share of the rounds.
#[test]
fn preempting_rounds_wait_out_a_hung_actor_for_the_deadline_and_take_in_new_ones() {
    let dir = Scratch::new("preempt-deadline");
    let config = dir.write("tiny.toml", stride_e2e::TINY_CONFIG);
    let deadline = 1.0;
    let (_l, url) = learner(
        &config,
        "127.0.0.1:0",
        &["--round-deadline", "1", "--max-policy-lag", "1"],
    );
    let _steady = actor(&url, "steady", &[]);
    let mut victim = actor(&url, "victim", &[]);
    let s = wait_until(&url, 60, "two actors training", |s| {
        connected_actors(s).len() == 2 && field(s, "updates") >= 3
    });
    // Hung: every round waits for it until its deadline.
    victim.signal("STOP");
    let from = field(&s, "updates") + 1;
    wait_until(&url, 30, "a round without the hung actor", |s| {
        field(s, "updates") >= from
    });
    let started = Instant::now();
    wait_until(&url, 30, "three rounds at the deadline", |s| {
        field(s, "updates") >= from + 3
    });
    let gap = started.elapsed().as_secs_f64() / 3.0;
    assert!(
        gap > 0.7 * deadline && gap < deadline + 1.0,
        "rounds {gap:.2} s apart for a deadline of {deadline} s"
    );
    // Dead: its stream ends and nobody waits for it.
    victim.signal("KILL");
    victim
        .wait_timeout(Duration::from_secs(5))
        .expect("a killed actor exits");
    let s = wait_until(&url, 30, "the dead actor disconnected", |s| {
        connected_actors(s).len() == 1
    });
    let (from, started) = (field(&s, "updates") + 1, Instant::now());
    wait_until(&url, 30, "five fast rounds", |s| {
        field(s, "updates") >= from + 5
    });
    assert!(
        started.elapsed().as_secs_f64() < 5.0 * 0.7 * deadline,
        "five rounds took {:?} after the kill",
        started.elapsed()
    );
    // Joining mid-run: the newcomer is trained on.
    let _joiner = actor(&url, "joiner", &[]);
    let s = wait_until(&url, 30, "the joiner in the rounds", |s| {
        s["actors"].as_array().is_some_and(|a| {
            a.iter().any(|a| {
                a["name"] == "joiner"
                    && field(a, "fragments_accepted") >= 3
                    && a["batch_share"].as_f64().is_some_and(|x| x > 0.0)
            })
        })
    });
    assert_eq!(connected_actors(&s).len(), 2, "{s}");
}
